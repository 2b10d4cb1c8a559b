"""The minimum-time insertion over all cases at once (SPEC §5).

Physics (robot, cases) meets transcription here: each case becomes a `ShootingCase` with the
robot's ODE and the case's allowable-insertion branches, the baseline becomes the initial
guess, and the optimal loads are turned back into the profile handed to the user — the
largest admissible one for those loads (the min-curve construction on their responses).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np
from scipy.optimize import linprog

from models.scara import ScaraModel
from models.simulation import LoadHistory, simulator_for, state_scale
from ocp.baseline import Baseline, SampledProfile, largest_profile
from ocp.cases import Case
from ocp.profiles import respond
from ocp.transcription import Guess, MinTimeTranscription, ShootingCase, Solution

ACCEPT = 1e-6  # an optimum this close above T_min counts as equal (discretisation)


def shooting_cases(model: ScaraModel, cases: list[Case], linear: bool = False
                   ) -> list[ShootingCase]:
    """Each case as the transcription sees it: robot ODE, load bounds, Eq. 4 branches of x."""
    ode = model.ode_linear if linear else model.ode
    x = ca.SX.sym("x", 6)
    delta = ca.DM(model.J0) @ x[:3]
    out = []
    for c in cases:
        lo, hi = c.load_bounds
        branches = ca.Function(f"branches_{c.name}", [x], [c.branches(delta)])
        out.append(ShootingCase(c.name, ode, np.zeros(6), state_scale(model), lo, hi,
                                branches, c.depth))
    return out


def insertion_guess(t: np.ndarray, z_cap: np.ndarray, H: float, v_max: float = np.inf,
                    a_max: float = np.inf) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The largest double-integrator insertion on a grid below z_cap that ends at H (an LP).

    Maximises Σ z_k subject to z_k ≤ z_cap_k (k < N), z_N = H, z_0 = v_0 = 0, v ≥ 0 and the
    exact double-integrator update with piecewise-constant acceleration.
    """
    N = len(t) - 1
    h = t[1] - t[0]
    T = t[-1]
    zs, vs, us = H, H / T, H / T**2                 # scaled to order one
    nz, nv = N + 1, N + 1
    n = nz + nv + N
    A, b = [], []
    for k in range(N):
        row = np.zeros(n)
        row[k + 1], row[k], row[nz + k], row[nz + nv + k] = zs, -zs, -h * vs, -h**2 / 2 * us
        A.append(row)
        b.append(0.0)
        row = np.zeros(n)
        row[nz + k + 1], row[nz + k], row[nz + nv + k] = vs, -vs, -h * us
        A.append(row)
        b.append(0.0)
    bounds = [(0.0, 0.0)] + [(0.0, cap / zs) for cap in z_cap[1:-1]] + [(1.0, 1.0)]
    bounds += [(0.0, 0.0)] + [(0.0, min(v_max / vs, 1e9))] * N
    bounds += [(-min(a_max / us, 1e9), min(a_max / us, 1e9))] * N
    cost = np.r_[-np.ones(nz), np.zeros(nv + N)]
    res = linprog(cost, A_eq=np.array(A), b_eq=np.array(b), bounds=bounds, method="highs")
    if not res.success:
        raise RuntimeError(f"no double-integrator insertion below the baseline: {res.message}")
    x = res.x
    return x[:nz] * zs, x[nz:nz + nv] * vs, x[nz + nv:] * us


@dataclass
class MinTimeResult:
    solution: Solution
    profile: SampledProfile          # the optimal profile (or the baseline's, on fallback)
    loads: list[LoadHistory]         # per case, the optimal loads
    T_nlp: float                     # the transcription's end time
    crossing: float                  # the handed-out profile's crossing time
    fallback: bool
    status: str
    build_s: float
    solve_s: float


class MinTimePlanner:
    """Builds the NLP once for a robot and a case table; `plan` solves it from a baseline."""

    def __init__(self, model: ScaraModel, cases: list[Case], H: float, T_ref: float,
                 N: int = 100, substeps: int = 4, linear: bool = False):
        start = time.perf_counter()
        self.model, self.cases, self.N, self.linear = model, cases, N, linear
        self.shooting = shooting_cases(model, cases, linear)
        self.nlp = MinTimeTranscription(self.shooting, H, T_ref, N, substeps)
        self.H = H
        self.build_s = time.perf_counter() - start

    def guess(self, baseline: Baseline, v_max: float, a_max: float) -> tuple[Guess, list[int]]:
        """The baseline on the NLP grid: step loads, their responses, an insertion below the
        min-curve; and the node at which each case crosses."""
        T = baseline.curve.T
        t = np.linspace(0.0, T, self.N + 1)
        z, v, u = insertion_guess(t, baseline.min_curve.on(t), self.H, v_max, a_max)
        sim = simulator_for(self.model, self.linear)
        x, w = [], []
        for c in self.cases:
            loads = LoadHistory.step(c.load_step, T)
            x.append(sim.simulate(np.zeros(6), loads, t).x)
            w.append(np.repeat(c.load_step[None, :], self.N, axis=0))
        nodes = [int(np.flatnonzero(z >= c.depth * (1 - 1e-12))[0]) for c in self.cases]
        return Guess(T=T, z=z, v=v, u=u, x=x, w=w), nodes

    def plan(self, baseline: Baseline, v_max: float = np.inf, a_max: float = np.inf,
             dt_export: float = 1e-5, refine: int = 10) -> MinTimeResult:
        start = time.perf_counter()
        guess, nodes = self.guess(baseline, v_max, a_max)
        sol = self.nlp.solve(guess, nodes, v_max, a_max)
        T_min = baseline.curve.T
        fallback, status = False, sol.status
        profile, loads, crossing = baseline.min_curve, baseline.min_curve.loads, T_min
        if sol.success:
            tk = np.linspace(0.0, sol.T, self.N + 1)
            opt_loads = []
            for c, w in zip(self.cases, sol.w):
                lo, hi = c.load_bounds
                opt_loads.append(LoadHistory(tk, np.clip(w, lo, hi)))
            horizon = 1.25 * max(sol.T, T_min)
            grid = np.linspace(0.0, horizon, int(np.ceil(horizon / dt_export)) + 1)
            responses = [respond(self.model, c, ld, grid) for c, ld in zip(self.cases, opt_loads)]
            candidate, curve, _, _ = largest_profile("optimal", responses, self.H, dt_export,
                                                     refine, opt_loads, self.model)
            if curve.T <= T_min * (1 + ACCEPT):
                profile, loads, crossing = candidate, opt_loads, curve.T
            else:
                fallback = True
                status = (f"{sol.status}; the optimal loads' profile crosses at "
                          f"{curve.T * 1e3:.6f} ms > T_min: baseline returned")
        else:
            fallback = True
            status = f"{sol.status}: IPOPT failed, baseline returned"
        return MinTimeResult(solution=sol, profile=profile, loads=loads, T_nlp=sol.T,
                             crossing=crossing, fallback=fallback, status=status,
                             build_s=self.build_s, solve_s=time.perf_counter() - start)
