"""Minimum-time multiple shooting for several systems sharing one insertion z(t).

This module knows nothing of robots or chamfers. Each `ShootingCase` brings an ODE
ẋ = f(x, w), its start state, load bounds and "branches" b(x): smooth pieces whose minimum
is the allowable insertion. The transcription imposes, on a grid t_k = k T/N:

    shared insertion  z_{k+1} = z_k + h v_k + h²/2 u_k,  v_{k+1} = v_k + h u_k  (double
                      integrator, u piecewise constant), z_0 = v_0 = 0, v ≥ 0, z_N = H
    every case        x_{k+1} = RK4(x_k, w_k, h) with `substeps` steps, x_0 given,
                      w_k within its bounds (piecewise constant)
    crossing rule     z_k ≤ b(x_k) at the nodes before the case's crossing node κ, and at
                      κ: h ≤ b(x_κ), z_κ ≥ h (the case is in the hole, SPEC §5)
    objective         min T

The crossing nodes enter as parameters (0/1 masks), so one build serves every solve.
Everything is scaled to order one: states by their typical size, loads by their bound,
z by H, time by a reference time; constraints likewise.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

IPOPT_OPTIONS = {
    # Start at the feasible baseline: a small barrier parameter and small bound pushes keep
    # IPOPT from first walking away from it into the interior.
    "ipopt.mu_init": 1e-6,
    "ipopt.warm_start_init_point": "yes",
    "ipopt.warm_start_bound_push": 1e-9,
    "ipopt.warm_start_slack_bound_push": 1e-9,
    "ipopt.warm_start_mult_bound_push": 1e-9,
    "ipopt.bound_push": 1e-9,
    "ipopt.tol": 1e-10,
    "ipopt.constr_viol_tol": 1e-10,
    "ipopt.max_iter": 1000,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
}


@dataclass
class ShootingCase:
    name: str
    ode: ca.Function          # (x, w) -> ẋ, physical units
    x0: np.ndarray
    x_scale: np.ndarray
    w_lower: np.ndarray
    w_upper: np.ndarray
    branches: ca.Function     # x -> allowable-insertion pieces, m
    depth: float              # h, m


@dataclass
class Guess:
    T: float
    z: np.ndarray             # (N+1,)
    v: np.ndarray             # (N+1,)
    u: np.ndarray             # (N,)
    x: list[np.ndarray]       # per case (N+1, n_x)
    w: list[np.ndarray]       # per case (N, n_w)


@dataclass
class Solution(Guess):
    success: bool = False
    status: str = ""
    iterations: int = 0
    solve_s: float = 0.0


def rk4_step(ode: ca.Function, substeps: int) -> ca.Function:
    """x(t+h) under a constant load by `substeps` classical Runge–Kutta steps."""
    x = ca.SX.sym("x", ode.size1_in(0))  # SX: the step and its derivatives stay scalar graphs
    w = ca.SX.sym("w", ode.size1_in(1))
    h = ca.SX.sym("h")
    dt = h / substeps
    xk = x
    for _ in range(substeps):
        k1 = ode(xk, w)
        k2 = ode(xk + dt / 2 * k1, w)
        k3 = ode(xk + dt / 2 * k2, w)
        k4 = ode(xk + dt * k3, w)
        xk = xk + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4)
    return ca.Function("rk4", [x, w, h], [xk], ["x", "w", "h"], ["xf"])


class MinTimeTranscription:
    """The NLP, built once; `solve` takes a guess, crossing nodes and z-axis limits."""

    def __init__(self, cases: list[ShootingCase], H: float, T_ref: float, N: int = 100,
                 substeps: int = 4, options: dict | None = None):
        self.cases, self.H, self.N, self.T_ref = cases, H, N, T_ref
        opti = ca.Opti()
        self.opti = opti
        Ts = opti.variable()
        T = Ts * T_ref
        h = T / N
        z_s, v_s, u_s = H, H / T_ref, H / T_ref**2
        self.scales = (z_s, v_s, u_s)
        Z, V, U = opti.variable(N + 1), opti.variable(N + 1), opti.variable(N)
        z, v, u = Z * z_s, V * v_s, U * u_s
        opti.minimize(Ts)
        opti.subject_to(opti.bounded(0.05, Ts, 20.0))
        opti.subject_to([Z[0] == 0, V[0] == 0, Z[N] == 1.0])
        opti.subject_to((z[1:] - z[:-1] - h * v[:-1] - h**2 / 2 * u) / z_s == 0)
        opti.subject_to((v[1:] - v[:-1] - h * u) / v_s == 0)
        opti.subject_to(V >= 0)
        self.v_max = opti.parameter()
        self.a_max = opti.parameter()
        opti.subject_to(V <= self.v_max / v_s)
        opti.subject_to(opti.bounded(-self.a_max / u_s, U, self.a_max / u_s))

        steps: dict[int, ca.Function] = {}
        self.X, self.W, self.before, self.at, self.select = [], [], [], [], []
        for c in cases:
            n_x = c.ode.size1_in(0)
            step = steps.setdefault(id(c.ode), rk4_step(c.ode, substeps).map(N))
            # decision variables only for the loads that act; the others are fixed at 0
            free = np.flatnonzero(c.w_upper > c.w_lower)
            w_scale = np.maximum(np.abs(c.w_lower), np.abs(c.w_upper))[free]
            select = np.zeros((c.ode.size1_in(1), len(free)))
            select[free, np.arange(len(free))] = w_scale
            Xs, Ws = opti.variable(n_x, N + 1), opti.variable(len(free), N)
            S = ca.DM(c.x_scale)
            x = ca.repmat(S, 1, N + 1) * Xs
            w = ca.DM(select) @ Ws
            opti.subject_to(Xs[:, 0] == c.x0 / c.x_scale)
            xnext = step(x[:, :-1], w, ca.repmat(h, 1, N))
            opti.subject_to(ca.vec((x[:, 1:] - xnext) / ca.repmat(S, 1, N)) == 0)
            lo = np.repeat(c.w_lower[free] / w_scale, N)
            hi = np.repeat(c.w_upper[free] / w_scale, N)
            opti.subject_to(opti.bounded(lo, ca.vec(Ws.T), hi))
            b = c.branches.map(N + 1)(x) / H          # (n_branches, N+1), scaled by H
            before, at = opti.parameter(1, N + 1), opti.parameter(1, N + 1)
            zrow = ca.repmat(Z.T, b.shape[0], 1)
            hs = c.depth / H
            opti.subject_to(ca.vec(ca.repmat(before, b.shape[0], 1) * (zrow - b)) <= 0)
            opti.subject_to(ca.vec(ca.repmat(at, b.shape[0], 1) * (hs - b)) <= 0)
            opti.subject_to(ca.vec(at * (hs - Z.T)) <= 0)
            self.X.append(Xs)
            self.W.append(Ws)
            self.before.append(before)
            self.at.append(at)
            self.select.append(select)
        self.Ts, self.Z, self.V, self.U = Ts, Z, V, U
        opti.solver("ipopt", {**IPOPT_OPTIONS, **(options or {})})

    def crossing_masks(self, nodes: list[int]) -> list[tuple[np.ndarray, np.ndarray]]:
        masks = []
        for k in nodes:
            before = np.zeros(self.N + 1)
            before[:k] = 1.0
            at = np.zeros(self.N + 1)
            at[k] = 1.0
            masks.append((before, at))
        return masks

    def solve(self, guess: Guess, crossing_nodes: list[int],
              v_max: float = np.inf, a_max: float = np.inf) -> Solution:
        opti = self.opti
        z_s, v_s, u_s = self.scales
        big = 1e6  # "no limit", in scaled units
        opti.set_value(self.v_max, min(v_max, big * v_s))
        opti.set_value(self.a_max, min(a_max, big * u_s))
        for (before, at), pb, pa in zip(self.crossing_masks(crossing_nodes), self.before, self.at):
            opti.set_value(pb, before[None, :])
            opti.set_value(pa, at[None, :])
        opti.set_initial(self.Ts, guess.T / self.T_ref)
        opti.set_initial(self.Z, guess.z / z_s)
        opti.set_initial(self.V, guess.v / v_s)
        opti.set_initial(self.U, guess.u / u_s)
        for c, Xs, Ws, sel, x, w in zip(self.cases, self.X, self.W, self.select, guess.x, guess.w):
            opti.set_initial(Xs, (x / c.x_scale).T)
            opti.set_initial(Ws, np.linalg.pinv(sel) @ w.T)
        start = time.perf_counter()
        try:
            sol = opti.solve()
            success = True
        except RuntimeError:
            sol = opti.debug
            success = False
        elapsed = time.perf_counter() - start
        stats = opti.stats()
        value = sol.value
        return Solution(
            T=float(value(self.Ts)) * self.T_ref,
            z=np.array(value(self.Z)).ravel() * z_s,
            v=np.array(value(self.V)).ravel() * v_s,
            u=np.array(value(self.U)).ravel() * u_s,
            x=[np.array(value(Xs)).T * c.x_scale for c, Xs in zip(self.cases, self.X)],
            w=[(sel @ np.array(value(Ws)).reshape(sel.shape[1], self.N)).T
               for sel, Ws in zip(self.select, self.W)],
            success=success and stats.get("success", False),
            status=str(stats.get("return_status", "unknown")),
            iterations=int(stats.get("iter_count", 0)),
            solve_s=elapsed,
        )
