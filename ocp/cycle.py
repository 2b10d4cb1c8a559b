"""The whole insertion cycle with the contact inside the optimiser (issue 5).

From rest at the start height above the chamfer to the end of the crossing (z = H), all
cases at once: the loads are no longer decision variables but follow from each case's
compliant contact (`models.contact`, smoothed for IPOPT), so the cases are coupled through
the shared z(t), and the path constraint is that every case's contact load stays within the
allowable one. The approach before first contact touches nothing: it is a rigid z-axis move
whose shortest duration from rest to first contact at speed v_c is closed-form
(`approach_time`); the optimiser chooses v_c. The contact phase is transcribed here:

    variables    contact-phase interval length h (chained, one per interval), arrival speed
                 v_c, z, ż at the nodes, z̈ per interval; per case the robot state at the
                 nodes and at the inner Radau points
    objective    approach_time(v_c) + N h
    dynamics     z a double integrator (exact within an interval); per case the robot's
                 implicit dynamics F(x, ẋ, w(x, z, ż)) = 0 at the Radau points
    constraints  z(0) = 0, ż(0) = v_c, z(N) = H, 0 ≤ ż ≤ v_max, |z̈| ≤ a_max, the robot at
                 rest at first contact, |w_j| ≤ (1 − margin) allowable_j at every Radau point

The physics (`CyclePlant`) is separate from the transcription: another robot or another
contact law is another plant.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.contact import ContactLaw, contact_loads
from models.scara import ScaraModel
from models.simulation import state_scale
from ocp.cases import Case
from ocp.transcription import IPOPT_OPTIONS, collocation_matrix, radau_points, solve_opti

SMOOTH = 2e-9   # m: width of the smoothed contact switch: k_c ε / 2 = 0.01 N at 1e7 N/m
MARGIN = 5e-3   # the loads the optimiser plans with stay this fraction below the allowable


def approach_time(v_c, height: float, v_max: float, a_max: float):
    """The shortest rigid move from rest over `height` that ends at speed
    v_c ≤ min(v_max, √(2 a_max height)), with |ż| ≤ v_max, |z̈| ≤ a_max: accelerate, (cruise,)
    decelerate to v_c. Works on numbers and
    CasADi expressions (it is C¹ in v_c)."""
    if height <= 0.0:
        return 0.0 * v_c
    if not np.isfinite(a_max):
        return height / v_max + 0.0 * v_c
    peak = ca.sqrt((2.0 * a_max * height + v_c**2) / 2.0)
    short = (2.0 * peak - v_c) / a_max
    cruise = (2.0 * v_max - v_c) / a_max + (height - (2.0 * v_max**2 - v_c**2)
                                            / (2.0 * a_max)) / v_max
    out = ca.if_else(peak <= v_max, short, cruise) if np.isfinite(v_max) else short
    return float(out) if isinstance(v_c, (int, float)) else out


@dataclass(frozen=True)
class CyclePlant:
    """One case's physics for the cycle: dynamics, output and contact loads."""

    name: str
    implicit: ca.Function      # F(x, ẋ, w) = 0
    output: ca.Function        # x -> [Δ, Δ̇] (6)
    loads: ca.Function         # (Δ, Δ̇, [z, ż]) -> [w, ...]; w first
    allowable: np.ndarray      # |w_j| ≤ allowable_j; inf where the case has no load
    x_scale: np.ndarray
    residual_scale: np.ndarray


def robot_plants(model: ScaraModel, cases: list[Case], law: ContactLaw,
                 smooth: float = SMOOTH, linear: bool = True) -> list[CyclePlant]:
    """The robot's cases under the smoothed contact (linearised robot by default: its
    deflections are µrad, and it agrees with the nonlinear one to 5e-6 in T*)."""
    x = ca.SX.sym("x", 6)
    J0 = ca.DM(model.J0)
    output = ca.Function("output", [x], [ca.vertcat(J0 @ x[:3], J0 @ x[3:])])
    S = state_scale(model)
    residual_scale = np.r_[S[3:], model.K.diagonal() * S[:3]]
    implicit = model.implicit_linear if linear else model.implicit
    return [CyclePlant(name=c.name, implicit=implicit, output=output,
                       loads=contact_loads(c, law, smooth, model.robot.gripper_compliance),
                       allowable=np.where(c.acting, c.allowable, np.inf), x_scale=S,
                       residual_scale=residual_scale) for c in cases]


def interval_function(plant: CyclePlant, degree: int, scales: tuple[float, float, float]
                      ) -> ca.Function:
    """(xk, inner, xnext, zk, vk, uk, h) -> (residual (n_x, d), load ratio (n_acting, d)),
    all scaled.

    z within the interval is the double integrator's exact z_k + v_k τh + u_k (τh)²/2."""
    n_x = plant.implicit.size1_in(0)
    tau, D = collocation_matrix(degree)
    z_s, v_s, u_s = scales
    xk = ca.SX.sym("xk", n_x)
    inner = ca.SX.sym("inner", n_x, degree - 1)
    xnext = ca.SX.sym("xnext", n_x)
    zk, vk, uk, h = (ca.SX.sym(n) for n in ("zk", "vk", "uk", "h"))
    S = ca.DM(plant.x_scale)
    P = ca.horzcat(xk, inner, xnext) * ca.repmat(S, 1, degree + 1)
    acting = np.flatnonzero(np.isfinite(plant.allowable))   # bound only the loads that act
    res, ratio = [], []
    for j in range(1, degree + 1):
        t = tau[j] * h
        z = zk * z_s + vk * v_s * t + uk * u_s * t**2 / 2
        zdot = vk * v_s + uk * u_s * t
        y = plant.output(P[:, j])
        w = plant.loads(y[:3], y[3:], ca.vertcat(z, zdot))[:3]
        xdot = P @ ca.DM(D[:, j]) / h
        res.append(plant.implicit(P[:, j], xdot, w) / ca.DM(plant.residual_scale))
        ratio.append(w[acting] / ca.DM(plant.allowable[acting]))
    return ca.Function(f"cycle_interval_{plant.name}", [xk, inner, xnext, zk, vk, uk, h],
                       [ca.horzcat(*res), ca.horzcat(*ratio)])


@dataclass
class CycleGuess:
    h: float                   # contact-phase interval length, s
    v_c: float                 # speed at first contact, m/s
    z: np.ndarray              # (N+1,)
    v: np.ndarray              # (N+1,)
    u: np.ndarray              # (N,)
    x: list[np.ndarray]        # per case (N+1, n_x)
    x_inner: list[np.ndarray]  # per case (N, d−1, n_x)


@dataclass
class CycleSolution:
    success: bool
    status: str
    iterations: int
    solve_s: float
    build_s: float
    h: float
    v_c: float
    approach_s: float
    z: np.ndarray
    v: np.ndarray
    u: np.ndarray
    x: list[np.ndarray]
    x_inner: list[np.ndarray]

    @property
    def intervals(self) -> int:
        return len(self.u)

    @property
    def contact_s(self) -> float:
        return self.h * self.intervals

    @property
    def cycle_s(self) -> float:
        return self.approach_s + self.contact_s

    @property
    def t(self) -> np.ndarray:
        return np.arange(self.intervals + 1) * self.h

    def as_guess(self) -> CycleGuess:
        return CycleGuess(self.h, self.v_c, self.z, self.v, self.u, self.x, self.x_inner)


class CycleOCP:
    """The contact-consistent minimum-time cycle, built once; `solve` takes a guess."""

    def __init__(self, plants: list[CyclePlant], H: float, height: float, v_max: float,
                 a_max: float, T_ref: float, N: int = 100, degree: int = 3,
                 margin: float = MARGIN, options: dict | None = None):
        start = time.perf_counter()
        self.plants, self.H, self.N, self.degree, self.T_ref = plants, H, N, degree, T_ref
        self.height, self.v_max, self.a_max = height, v_max, a_max
        self.tau = radau_points(degree)
        opti = ca.Opti()
        self.opti = opti

        # variables, scaled: z by H, time by T_ref
        z_s, v_s, u_s = H, H / T_ref, H / T_ref**2
        self.scales = (z_s, v_s, u_s)
        Hs = opti.variable(1, N)            # h N / T_ref, one per interval, chained equal
        h = Hs * (T_ref / N)
        Vc = opti.variable()
        Z, V, U = opti.variable(N + 1), opti.variable(N + 1), opti.variable(N)
        z, v, u = Z * z_s, V * v_s, U * u_s

        # objective: approach (closed form in v_c) plus contact phase
        t_approach = approach_time(Vc * v_s, height, v_max, a_max)
        self.t_approach = t_approach
        opti.minimize((t_approach + N * h[0]) / T_ref)

        # the insertion: exact double integrator, limits
        opti.subject_to(opti.bounded(0.01, Hs[0], 100.0))
        opti.subject_to(Hs[1:] == Hs[:-1])
        opti.subject_to([Z[0] == 0, V[0] == Vc, Z[N] == 1.0])
        opti.subject_to((z[1:] - z[:-1] - h.T * v[:-1] - h.T**2 / 2 * u) / z_s == 0)
        opti.subject_to((v[1:] - v[:-1] - h.T * u) / v_s == 0)
        opti.subject_to(V >= 0)
        if height <= 0.0:
            opti.subject_to(Vc == 0)        # no approach: the peg starts at rest at contact
        elif np.isfinite(a_max):            # the approach can reach at most √(2 a h)
            opti.subject_to(Vc <= np.sqrt(2.0 * a_max * height) / v_s)
        if np.isfinite(v_max):
            opti.subject_to(V <= v_max / v_s)
        if np.isfinite(a_max):
            opti.subject_to(opti.bounded(-a_max / u_s, U, a_max / u_s))

        # every case: robot at rest at first contact, its dynamics, its contact loads bounded
        self.X, self.Xi = [], []
        built: dict[int, ca.Function] = {}
        for p in plants:
            key = id(p.loads)
            if key not in built:
                built[key] = interval_function(p, degree, self.scales).map(N)
            n_x = p.implicit.size1_in(0)
            Xs = opti.variable(n_x, N + 1)
            Xi = opti.variable(n_x, (degree - 1) * N)
            opti.subject_to(Xs[:, 0] == 0)
            R, W = built[key](Xs[:, :-1], Xi, Xs[:, 1:], Z[:-1].T, V[:-1].T, U.T, h)
            opti.subject_to(ca.vec(R) == 0)
            opti.subject_to(opti.bounded(-(1 - margin), ca.vec(W), 1 - margin))
            self.X.append(Xs)
            self.Xi.append(Xi)
        self.Hs, self.Vc, self.Z, self.V, self.U = Hs, Vc, Z, V, U
        opti.solver("ipopt", {**IPOPT_OPTIONS, "ipopt.mu_init": 1e-4, **(options or {})})
        self.build_s = time.perf_counter() - start

    def solve(self, guess: CycleGuess) -> CycleSolution:
        opti, N = self.opti, self.N
        z_s, v_s, u_s = self.scales
        opti.set_initial(self.Hs, np.full(N, guess.h * N / self.T_ref))
        opti.set_initial(self.Vc, guess.v_c / v_s)
        opti.set_initial(self.Z, guess.z / z_s)
        opti.set_initial(self.V, guess.v / v_s)
        opti.set_initial(self.U, guess.u / u_s)
        for p, Xs, Xi, x, xi in zip(self.plants, self.X, self.Xi, guess.x, guess.x_inner):
            opti.set_initial(Xs, (x / p.x_scale).T)
            opti.set_initial(Xi, (xi.reshape(-1, xi.shape[-1]) / p.x_scale).T)
        sol, success, solve_s, stats = solve_opti(opti)
        value = sol.value
        h = float(value(self.Hs[0])) * self.T_ref / N
        v_c = float(value(self.Vc)) * v_s
        d = self.degree
        return CycleSolution(
            success=success and stats.get("success", False),
            status=str(stats.get("return_status", "unknown")),
            iterations=int(stats.get("iter_count", -1)), solve_s=solve_s, build_s=self.build_s,
            h=h, v_c=v_c, approach_s=float(value(self.t_approach)) if self.height > 0 else 0.0,
            z=np.array(value(self.Z)).ravel() * z_s, v=np.array(value(self.V)).ravel() * v_s,
            u=np.array(value(self.U)).ravel() * u_s,
            x=[np.array(value(Xs)).T * p.x_scale for p, Xs in zip(self.plants, self.X)],
            x_inner=[(np.array(value(Xi)).T * p.x_scale).reshape(N, d - 1, -1)
                     for p, Xi in zip(self.plants, self.Xi)])

    def inner_times(self, h: float) -> np.ndarray:
        """The inner Radau times of every interval, (N, d − 1)."""
        return (np.arange(self.N)[:, None] + self.tau[None, :-1]) * h
