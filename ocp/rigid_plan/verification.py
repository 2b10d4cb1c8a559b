"""Verification of a profile by an independent simulation (SPEC §5).

The profile is read back as it is exported (samples, linear interpolation in between, as a
robot controller would follow it); every case is re-simulated under its loads with scipy's
DOP853 (an explicit 8th-order Runge–Kutta, independent of the CVODES integrator that planned
it) on a grid `refine` times finer than the samples; the crossing rule and the load
bounds are checked there.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.scara import ScaraModel, robot_numbers, robot_ode
from models.simulation import LoadHistory, state_scale
from ocp.problem.cases import Case
from ocp.rigid_plan.baseline import SampledProfile
from ocp.rigid_plan.profiles import crossing_check, split_intervals

RTOL = 1e-10
ATOL = 1e-12  # on states scaled to order one


@dataclass
class Verification:
    profile: str
    violation: np.ndarray        # per case, the largest excess of min(z, h_i) over g_i, m
    crossing: np.ndarray         # per case, the first fine-grid time with z ≥ h_i, s
    load_violation: np.ndarray   # per case, the largest excursion outside the load bounds
    grid_points: int

    @property
    def max_violation(self) -> float:
        return float(max(self.violation.max(), 0.0))

    @property
    def max_load_violation(self) -> float:
        return float(self.load_violation.max())


def simulate_dop853(model: ScaraModel, loads: list[LoadHistory], t: np.ndarray) -> np.ndarray:
    """States (n_cases, len(t), 6) of the nonlinear robot at rest at θ0 under each case's
    piecewise-constant loads. All cases are one stacked system (one CasADi call per right-
    hand side); it is integrated piece by piece between the union of the load changes (a
    load jump is a restart, not a step across)."""
    from scipy.integrate import solve_ivp  # here: only a verification needs it

    # cases under the same loads move alike: each distinct history is integrated once
    keys = [ld.t.tobytes() + np.asarray(ld.w, float).tobytes() for ld in loads]
    distinct = list(dict.fromkeys(keys))
    if len(distinct) < len(loads):
        unique = [loads[keys.index(k)] for k in distinct]
        states = simulate_dop853(model, unique, t)
        return states[[distinct.index(k) for k in keys]]
    n = len(loads)
    S = np.tile(state_scale(model), n)
    rhs = StackedRhs(stacked_ode(n), S, robot_numbers(model))
    x = np.empty((len(t), 6 * n))
    x[0] = 0.0
    changes = np.concatenate([ld.t for ld in loads])
    breaks = np.unique(np.r_[t[0], changes[(changes > t[0]) & (changes < t[-1])], t[-1]])
    state = np.zeros(6 * n)
    for a, b in zip(breaks[:-1], breaks[1:]):
        rhs.hold(np.column_stack([ld.at(a) for ld in loads]))          # (3, n)
        inside = (t > a) & (t <= b)
        sol = solve_ivp(rhs, (a, b), state / S, method="DOP853", rtol=RTOL, atol=ATOL,
                        dense_output=True)
        if not sol.success:
            raise RuntimeError(f"DOP853 failed on [{a:.6g}, {b:.6g}] s: {sol.message}")
        x[inside] = sol.sol(t[inside]).T * S   # DOP853's own 7th-order dense output
        state = sol.y[:, -1] * S
    return x.reshape(len(t), n, 6).transpose(1, 0, 2)


@functools.cache
def stacked_ode(n: int) -> ca.Function:
    """The compiled ode of n cases at once, (x (6, n), w (3, n), robot numbers) -> ẋ (6, n)."""
    return robot_ode().map(f"robot_ode_{n}", "serial", n, [2], [])


class StackedRhs:
    """The scaled right-hand side of the stacked cases, for solve_ivp, on one call buffer:
    the robot's numbers are set once, the loads once per load piece (`hold`), and each call
    only fills the state (DOP853 asks some 2000 times a verification; a general call's
    copies were half of it). The scaled state, case after case, is the (6, n) input in
    Fortran order, and the output likewise."""

    def __init__(self, ode: ca.Function, S: np.ndarray, r: np.ndarray):
        self.buffer, self.run = ode.buffer()
        self.S = S
        # the buffer holds pointers: these arrays live as long as it does, filled in place
        self.w = np.zeros(ode.nnz_in(1))
        self.r = np.asarray(r, float).ravel().copy()
        self.x, self.dx = np.empty(len(S)), np.empty(len(S))
        for k, a in enumerate((self.x, self.w, self.r)):
            self.buffer.set_arg(k, memoryview(a))
        self.buffer.set_res(0, memoryview(self.dx))

    def hold(self, w: np.ndarray) -> None:
        """The loads (3, n) acting from now on."""
        self.w[:] = np.asarray(w, float).ravel(order="F")

    def __call__(self, _s: float, xs: np.ndarray) -> np.ndarray:
        np.multiply(xs, self.S, out=self.x)
        self.run()
        return self.dx / self.S


def load_violation(case: Case, loads: LoadHistory) -> float:
    """How far the loads leave [0, allowable] in the acting directions, or 0 elsewhere."""
    lo, hi = case.load_bounds
    return float(np.max(np.maximum(lo - loads.w, loads.w - hi).clip(min=0.0)))


def verify(model: ScaraModel, cases: list[Case], profile: SampledProfile, refine: int = 10,
           cache: dict | None = None) -> Verification:
    """Re-simulate every case under the profile's loads and check the crossing rule.

    `cache` keeps simulations between calls: profiles planned with the same loads (the
    min-curve and constant speed) on the same grid are simulated once."""
    fine = split_intervals(profile.t, refine)
    z = profile.on(fine)
    g = np.empty((len(cases), len(fine)))
    cache = {} if cache is None else cache
    key = (tuple(id(ld) for ld in profile.loads), len(fine), fine[-1])
    if key not in cache:   # the loads are kept in the entry, so their ids stay unique
        cache[key] = (profile.loads, simulate_dop853(model, profile.loads, fine))
    states = cache[key][1]
    for i, case in enumerate(cases):
        delta = model.peg_deflection(states[i, :, :3] @ model.J0.T, profile.loads[i].at(fine))
        g[i] = case.allowable_insertion(delta)
    viol, tau = crossing_check(fine, z, g, np.array([c.depth for c in cases]))
    loads_viol = np.array([load_violation(c, ld) for c, ld in zip(cases, profile.loads)])
    return Verification(profile.name, viol, tau, loads_viol, len(fine))
