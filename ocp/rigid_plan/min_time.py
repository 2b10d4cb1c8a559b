"""The minimum-time insertion over all cases at once (SPEC §5).

Physics (robot, cases) meets transcription here: each case becomes a `ShootingCase` with the
robot's ODE and the case's allowable-insertion branches, the baseline becomes the initial
guess, and the optimal loads are turned back into the profile handed to the user — the
largest admissible one for those loads (the min-curve construction on their responses).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass

import casadi as ca
import numpy as np

from models.errors import InfeasibleError
from models.scara import N_DYNAMIC, PARAMETRIC, ScaraModel, dynamic_parameters, hand_jacobian_at_rest
from models.simulation import LoadHistory, state_scale
from ocp.problem.cases import Case
from ocp.problem.compatibility import PARAMETERS, branch_function
from ocp.rigid_plan.baseline import Baseline, SampledProfile, largest_profile, limit, limits_margin
from ocp.rigid_plan.profiles import insertion_below, respond
from ocp.rigid_plan.transcription import CollocatedCase, Guess, MinTimeTranscription, Solution

ACCEPT = 1e-6  # an optimum this close above T_min counts as equal (discretisation)
CERTIFY = 1e-5  # the NLP's T within this below T_min certifies the baseline (its resolution:
                # the linearised transcription's T differs from the exact one by 5e-6)
SNAP = 1e-6    # loads this close to a bound (relative to the range) are on it


def collocated_cases(model: ScaraModel, cases: list[Case], linear: bool = False
                     ) -> list[CollocatedCase]:
    """Each case as the transcription sees it: the robot's implicit ODE, load bounds and
    the Eq. 4 branches as functions of the state.

    The robot enters as numbers the NLP takes as parameters — its dynamic parameters m
    (`models.scara.dynamic_parameters`: inertia, stiffness, damping, θ0, J0), the state and
    residual scales and the gripper's compliance — so one build serves every robot; only a
    rigid against a compliant gripper changes the branches' form."""
    implicit = PARAMETRIC["implicit_linear" if linear else "implicit"]
    r_values = dynamic_parameters(model.robot)
    x = ca.SX.sym("x", 6)
    r = ca.SX.sym("m", N_DYNAMIC)
    delta = hand_jacobian_at_rest(r) @ x[:3]
    x_scale = state_scale(model)
    # residual scales: joint rates for the kinematic rows, spring torques for the dynamic ones
    residual_scale = np.r_[x_scale[3:], np.diag(model.K) * x_scale[:3]]
    C = model.robot.gripper_compliance
    w = ca.SX.sym("w", 3)
    p = ca.SX.sym("p", len(PARAMETERS))
    gripper = ca.SX.sym("C_g")
    out = []
    for c in cases:
        lo, hi = c.load_bounds
        pieces = branch_function(c.structure)
        name = f"{pieces.name()}_{''.join('p' if s > 0 else 'm' for s in c.signs)}"
        if C == 0.0:
            branches = ca.Function(name, [x, ca.vertcat(p, r)], [pieces(delta, p)])
            values = np.r_[c.parameters, r_values]
        else:   # the peg: the hand's deflection plus the gripper's give C_g [Fx, Fy, 0]
            peg = delta + gripper * ca.vertcat(w[0], w[1], 0.0)
            branches = ca.Function(name, [x, w, ca.vertcat(p, r, gripper)], [pieces(peg, p)])
            values = np.r_[c.parameters, r_values, C]
        out.append(CollocatedCase(c.name, implicit, np.zeros(6), x_scale, residual_scale,
                                  lo, hi, branches, c.depth, branches_take_load=C != 0.0,
                                  parameters=values, model_parameters=r_values))
    return out


def relaxation_applies(baseline: Baseline) -> bool:
    """Whether the worst case alone is worth solving first: the baseline crosses at the worst
    case's own step crossing (no other case holds the insertion back). That case's NLP, with
    the other cases' constraints dropped and the same end z = H, is a relaxation: its minimum
    time bounds the full problem's from below, so if it cannot beat the baseline (by more
    than CERTIFY) the full problem cannot either, at an eighth of the size."""
    return (len(baseline.cases) > 1
            and baseline.reference.crossing <= baseline.step_crossing[baseline.worst] * (1 + 1e-9))


@dataclass
class MinTimeResult:
    solution: Solution
    profile: SampledProfile          # the optimal profile (or the baseline's, on fallback)
    loads: list[LoadHistory]         # per case, the optimal loads
    T_nlp: float                     # the transcription's end time
    crossing: float                  # the handed-out profile's crossing time
    fallback: bool                   # IPOPT failed or did worse: the baseline is returned
    certified: bool                  # IPOPT confirmed the baseline optimal: it is returned
    status: str
    build_s: float
    solve_s: float
    nlp_cases: tuple[str, ...] = ()  # the cases of the NLP solved (one: a relaxation)


class MinTimePlanner:
    """Builds the NLP once for a robot and a case table; `plan` solves it from a baseline.
    `solver`: "ipopt" (the reference) or "fatrop" (`MinTimeTranscription`)."""

    def __init__(self, model: ScaraModel, cases: list[Case], H: float, T_ref: float,
                 N: int = 100, degree: int = 2, linear: bool = False,
                 options: dict | None = None, warm_start: bool = False,
                 expand_derivatives: bool = False, solver: str = "ipopt"):
        start = time.perf_counter()
        self.model, self.cases, self.N, self.linear = model, cases, N, linear
        self.collocated = collocated_cases(model, cases, linear)
        # For the nonlinear robot IPOPT takes the Hessian of the linearised one: the terms
        # it leaves out are of relative size |q| ≈ 1e-5, and the exact one costs 20x more
        # to evaluate (2.4 s of a 5.5 s solve); residuals and Jacobians stay exact.
        # (FATROP takes no Hessian from outside: it gets the exact one)
        partner = None if linear or solver == "fatrop" else MinTimeTranscription(
            collocated_cases(model, cases, linear=True), H, T_ref, N, degree, options,
            solver=solver)
        self.nlp = MinTimeTranscription(self.collocated, H, T_ref, N, degree, options,
                                        hessian_from=partner, warm_start=warm_start,
                                        expand_derivatives=expand_derivatives, solver=solver)
        self.H, self.degree = H, degree
        self.build_s = time.perf_counter() - start

    @staticmethod
    def key(model: ScaraModel, cases: list[Case], N: int = 100, degree: int = 2,
            linear: bool = False) -> tuple:
        """Planners of equal key share one NLP: same case structures (faces, rotation,
        signs), same kind of gripper (rigid or compliant), same grid. The robot's numbers
        and the task's (chamfer, friction, loads, misalignment sizes) are its parameters."""
        compliant = model.robot.gripper_compliance != 0.0
        shapes = tuple((c.structure, tuple(c.signs), tuple(c.acting)) for c in cases)
        return compliant, shapes, N, degree, linear

    def retarget(self, model: ScaraModel, cases: list[Case], H: float, T_ref: float) -> None:
        """Point the built NLP at another robot or task of the same key (ValueError
        otherwise): only its parameter values change, nothing is rebuilt."""
        if self.key(model, cases, self.N, self.degree, self.linear) != self.key(
                self.model, self.cases, self.N, self.degree, self.linear):
            raise ValueError("retarget: another case structure or kind of gripper needs its "
                             "own planner")
        self.nlp.set_problem(collocated_cases(model, cases, self.linear), H, T_ref)
        self.model, self.cases, self.H = model, cases, H
        self.collocated = self.nlp.cases

    def guess(self, baseline: Baseline, v_max: float, a_max: float) -> tuple[Guess, list[int]]:
        """The baseline on the NLP grid: step loads, their responses, the largest insertion
        below the baseline profile; and the node at which each case crosses."""
        T = baseline.reference.crossing
        t = np.linspace(0.0, T, self.N + 1)
        found = insertion_below(t, baseline.reference.on(t), self.H, v_max, a_max)
        if found is None:
            raise RuntimeError("no insertion on the NLP grid below the baseline")
        z, v, u = found
        t_inner = self.nlp.collocation_times(T)
        x, x_inner, w = [], [], []
        for c, r in zip(self.cases, baseline.responses):
            # the step responses, read between their samples by their dense output
            states = r.response
            x.append(states.states_at(t))
            x_inner.append(states.states_at(t_inner.ravel()).reshape(*t_inner.shape, -1))
            w.append(np.repeat(c.load_step[None, :], self.N, axis=0))
        nodes = [int(np.flatnonzero(z >= c.depth * (1 - 1e-12))[0]) for c in self.cases]
        return Guess(T=T, z=z, v=v, u=u, x=x, x_inner=x_inner, w=w), nodes

    def optimal_loads(self, sol: Solution) -> list[LoadHistory]:
        """The NLP's loads as histories, snapped onto their bounds where IPOPT's interior
        point leaves them a hair inside (1e-6 of the range: 25 µN on 25 N)."""
        tk = np.linspace(0.0, sol.T, self.N + 1)
        out = []
        for c, w in zip(self.cases, sol.w):
            lo, hi = c.load_bounds
            span = np.maximum(hi - lo, 1e-300)
            w = np.clip(w, lo, hi)
            w = np.where(np.abs(w - hi) <= SNAP * span, hi, w)
            w = np.where(np.abs(w - lo) <= SNAP * span, lo, w)
            if np.all(w == w[0]):
                out.append(LoadHistory.step(w[0], sol.T))
            else:
                out.append(LoadHistory(tk, w))
        return out

    def plan(self, baseline: Baseline, dt_export: float = 1e-5, refine: int = 10,
             multipliers: np.ndarray | None = None) -> MinTimeResult:
        """Solve from the baseline (under its z-axis limits) and hand out the largest
        admissible profile for the optimal loads; fall back to the baseline if IPOPT fails
        or that profile is not faster. `multipliers`: a neighbour's (`solution.multipliers`),
        for a planner built with `warm_start`; the primal start is always the baseline."""
        start = time.perf_counter()
        v_max, a_max = baseline.limits
        guess, nodes = self.guess(baseline, v_max, a_max)
        sol = self.nlp.solve(guess, nodes, v_max, a_max, multipliers)
        T_base = baseline.reference.crossing
        fallback, certified, status = False, False, sol.status
        profile, crossing = baseline.reference, T_base
        if sol.success and sol.T >= T_base * (1 - CERTIFY):
            # The optimiser cannot beat the baseline by more than the transcription resolves:
            # the step loads are optimal, and the baseline's profile is the answer. (Any
            # loads of the non-binding cases would be optimal too; IPOPT's are arbitrary.)
            certified = True
            status = f"{sol.status}; the baseline is optimal to {CERTIFY:g}"
        elif sol.success:
            loads = self.optimal_loads(sol)
            extra = limits_margin(self.H, v_max, a_max)
            horizon = 1.25 * max(sol.T, T_base) + extra
            grid = np.linspace(0.0, horizon, int(np.ceil(horizon / dt_export)) + 1)
            try:
                responses = [respond(self.model, c, ld, grid)
                             for c, ld in zip(self.cases, loads)]
                candidate, _, fine, fine_responses = largest_profile(
                    "optimal", responses, self.H, dt_export, refine, loads, self.model, extra)
            except (RuntimeError, InfeasibleError) as exc:
                # the optimal loads give no admissible sampled profile: never hand it out
                candidate, reason = None, str(exc)
            if candidate is None:
                pass
            elif np.isfinite(v_max) or np.isfinite(a_max):
                g = np.vstack([r.g for r in fine_responses])
                depths = np.array([c.depth for c in self.cases])
                candidate = limit(candidate, fine, g, depths, self.H, v_max, a_max)
                candidate.name = "optimal"
            if candidate is None:
                fallback = True
                status = (f"{sol.status}; the optimal loads' profile could not be sampled "
                          f"admissibly ({reason}): baseline returned")
            elif candidate.crossing <= T_base * (1 + ACCEPT):
                profile, crossing = candidate, candidate.crossing
            else:
                fallback = True
                status = (f"{sol.status}; the optimal loads' profile crosses at "
                          f"{candidate.crossing * 1e3:.6f} ms > the baseline's: baseline returned")
        else:
            fallback = True
            # failed, or out of its iteration or time limit: the status names which
            status = f"{sol.status}: the solver stopped without an optimum, baseline returned"
        if fallback or certified:
            profile = SampledProfile("optimal", profile.t, profile.z, profile.crossing,
                                     profile.loads)
        return MinTimeResult(solution=sol, profile=profile, loads=profile.loads, T_nlp=sol.T,
                             crossing=crossing, fallback=fallback, certified=certified,
                             status=status,
                             build_s=self.build_s, solve_s=time.perf_counter() - start,
                             nlp_cases=tuple(c.name for c in self.cases))


def rigid_optimum(model: ScaraModel, cases: list[Case], baseline: Baseline, N: int = 100,
                  linear: bool = False, dt_export: float = 1e-5,
                  say: Callable[[str], None] = lambda s: None) -> MinTimeResult:
    """The minimum-time plan of every case: the worst case alone first where that is a
    relaxation (`relaxation_applies`), whose certificate of the baseline holds for every
    case at an eighth of the size; else, or if it does not certify, all cases."""
    robot_kind = "linearised" if linear else "nonlinear"
    if relaxation_applies(baseline):
        worst = cases[baseline.worst]
        say(f"optimal control problem, relaxed: the worst case ({worst.name}) alone x {N} "
            f"intervals ({robot_kind} robot), IPOPT")
        alone = MinTimePlanner(model, [worst], baseline.H, baseline.reference.crossing, N=N,
                               linear=linear)
        relaxed = alone.plan(baseline.alone(baseline.worst), dt_export=dt_export)
        if relaxed.certified:
            return relaxed
    say(f"optimal control problem: {len(cases)} cases x {N} intervals ({robot_kind} robot), "
        "IPOPT")
    planner = MinTimePlanner(model, cases, baseline.H, baseline.reference.crossing, N=N,
                             linear=linear)
    return planner.plan(baseline, dt_export=dt_export)
