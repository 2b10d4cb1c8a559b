"""The fastest safe insertion as an NLP: the contact-consistent minimum-time
cycle of every case at once, by direct single shooting through the compiled stepper.

    variables    T, the chamfer phase's duration, and z(t) = h_c φ(t/T), φ a clamped cubic
                 B-spline on COEFFICIENTS coefficients 0 = c_0 ≤ c_1 ≤ … ≤ c_K = 1 (so z rises
                 from first contact to the deepest chamfer end h_c; monotone by constraint;
                 the speed at first contact v_c = h_c φ'(0)/T is free)
    objective    approach_time(v_c) + T + the in-hole move from ż(T) to the final depth
    dynamics     every case's linearised robot through the contact of the whole hole,
                 smoothed over SMOOTH, RK4 on STEPS steps of T/STEPS from rest
                 (`models.contact_stepper.shooting`, compiled with its Jacobian)
    constraints  every case's every load row ≤ 1 − MARGIN at every EVERY-th step (a path
                 constraint, not a maximum over time); every case's energy at T within what
                 keeps its later wall loads within 1 − MARGIN (`SafetyRule.allowed_energy`);
                 ż ≤ v_max and |z̈| ≤ a_max at 101 points, v_c within what the approach
                 reaches and ż(T) within what can stop at the final depth; the coefficients
                 non-decreasing
    solver       an active-set SQP (CasADi's sqpmethod, its QPs by qpOASES; IPOPT as an
                 option, and for a round whose SQP fails) with exact first derivatives
                 (forward differentiation through the steps) and a limited-memory (BFGS)
                 Hessian; the load rows enter screened: those that reach SCREEN at the
                 start, then any that a solution breaks, re-solved from that solution until
                 none does

The answer is verified by the safety rule on the exact simulation (`ocp.contact_plan.safety`:
CVODES, the nonlinear robot, the unsmoothed law); only a verified answer is handed out.
"""

from __future__ import annotations

import contextlib
import os
import sys
import time
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field

import casadi as ca
import numpy as np

from models.compiled import Direct
from models.contact import law_parameters
from models.contact_stepper import (
    ROWS,
    arm_parameters,
    clamped_basis,
    limit_parameters,
    shooting,
    shooting_values,
)
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import approach_time
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import Strategy, strategy

COEFFICIENTS = 6     # of the B-spline φ: more make the path through the ringing erratic
STEPS = 500          # RK4 steps over the chamfer phase (54 µs at 27 ms; MODEL.md §18)
EVERY = 1            # load rows at every step
SMOOTH = 2e-8        # m: the contact's smoothing inside the optimiser (k_c ε/2 = 0.1 N)
MARGIN = 0.01        # the optimiser plans within 1 − MARGIN of every allowable; its in-loop
                     # simulation is within 0.58 % of the exact one where a case binds, 1.46 %
                     # where it does not (MODEL.md §18): a rejected answer is re-solved wider
SCREEN = 0.5         # a load row enters the NLP once it reaches this
GROUP = 4            # cases per compiled call of the shooting function at most
SAMPLES = 2001       # samples of the profile handed out (linear in between)
THREADS = min(2, os.cpu_count() or 1)   # the cases' shooting split over this many threads
                     # (the compiled calls run without the GIL): a start whose partner is done
                     # takes both cores
# The NLP has a handful of variables and thousands of path constraints, neighbouring steps'
# rows nearly parallel: an active-set SQP (CasADi's sqpmethod, each QP by qpOASES, whose
# online active set copes with the nearly dependent rows where DAQP's QPs failed) keeps the
# binding rows explicit and reaches the same optimum from every start, where IPOPT's interior
# point with a limited-memory Hessian wandered into different local optima, or none, with
# rounding-level changes of its start (MODEL.md §18)
SOLVER = "sqpmethod"
SQP_OPTIONS = {
    "hessian_approximation": "limited-memory",   # damped BFGS, dense: K variables
    # a step that the merit function rejects is corrected back onto the linearised rows
    # before the line search shortens it: the binding rows are curved in x, and without the
    # correction the search failed step after step until the iterate left the bounds
    "second_order_corrections": True,
    "qpsol": "qpoases",
    "qpsol_options": {"printLevel": "none", "error_on_fail": False},
    "max_iter": 300,
    "tol_pr": 1e-9,      # on the rows (order one) and the scaled energies
    "tol_du": 1e-7,      # on the cycle / T_ref: as IPOPT's tol
    "error_on_fail": False,
    "show_eval_warnings": False,   # NaN at a trial point is the line search's to reject
    "print_header": False,
    "print_iteration": False,
    "print_status": False,
    "print_time": False,
}
STALLED = "Search_Direction_Becomes_Too_Small"   # sqpmethod: the QP's step below 1e-10
STALLED_FEASIBLE = 1e-5  # a stalled solve counts as solved within this of every bound (of the
                         # allowable, inside the margin's 1e-2; the rule judges the answer)
IPOPT_OPTIONS = {        # solver="ipopt": the interior point, kept to compare with
    "ipopt.hessian_approximation": "limited-memory",
    "ipopt.tol": 1e-7,
    "ipopt.acceptable_tol": 1e-5,
    "ipopt.max_iter": 300,
    "ipopt.print_level": 0,
    "ipopt.sb": "yes",
    "print_time": False,
    "show_eval_warnings": False,
}


class Shooting(ca.Callback):
    """The compiled shooting function at one task's numbers, as a CasADi Function of
    x = [c_1 … c_{K−1}, T / T_ref]: every load row, then every case's energy at T. Its
    Jacobian comes from the compiled evaluation with the sensitivities riding along with the
    states, asked only where the solver asks for the Jacobian; a value alone (a line search's
    trial point) is the run without them, the same bits at a seventh of the work. The last
    x's of each are kept."""

    def __init__(self, task: InsertionTask, coefficients: int, steps: int, every: int,
                 smooth: float, T_ref: float, threads: int = THREADS):
        ca.Callback.__init__(self)
        self.T_ref, self.K = T_ref, coefficients
        n = len(task.cases)
        gripper = task.model.robot.gripper_compliance
        P = np.column_stack([law_parameters(c, task.law, gripper, smooth) for c in task.cases])
        R = arm_parameters(task.model, task.cases)
        # each case's steps are its own: the cases in consecutive groups, each group one
        # compiled call, give the same bits as one call of them all; groups of at most GROUP
        # (the last padded with its last case), so that one compiled library serves any
        # number of cases (an exchange's scenarios grow round by round)
        size = min(GROUP, -(-n // max(1, min(threads, n))))
        groups = [np.arange(k, min(k + size, n)) for k in range(0, n, size)]
        self.parts = []
        for g in groups:
            padded = np.r_[g, np.full(size - len(g), g[-1])]
            self.parts.append((Direct(shooting(size, steps, coefficients, every)),
                               Direct(shooting_values(size, steps, coefficients, every)),
                               P[:, padded], R[:, padded], len(g)))
        self.threads = threads
        self.lim = limit_parameters(task.limits)
        self.h = task.chamfer_end
        self.picked = len(range(0, steps, every))
        self.n_rows = ROWS * n * self.picked
        self.n_cases = n
        self._last: tuple[bytes, np.ndarray, np.ndarray] | None = None
        self._last_value: tuple[bytes, np.ndarray] | None = None
        self.construct("shooting", {})

    def _across(self, which: int, c: np.ndarray, T: float) -> list[np.ndarray]:
        """The compiled function `which` (0: with the sensitivities, 1: values) of every group
        of cases, each in its own thread, their outputs joined case after case."""
        axes = (0, 0, 0, 1) if which == 0 else (0, 1)

        def run(part: tuple) -> list[np.ndarray]:
            out = part[which](c, T, self.h, part[2], part[3], self.lim)
            real, size = part[4], part[2].shape[1]
            if real == size:
                return out
            # the padding's outputs dropped: along each output's case axis, its slowest
            return [a[:a.shape[0] // size * real] if axis == 0 else a[:, :real]
                    for a, axis in zip(out, axes)]

        if len(self.parts) == 1:
            out = [run(self.parts[0])]
        else:     # a pool per call: the Shooting is used in forked processes
            with ThreadPoolExecutor(min(len(self.parts), self.threads)) as pool:
                out = list(pool.map(run, self.parts))
        # joined along each output's case axis: the rows' and their derivatives' slowest
        # index; the energies (cases, 1) with the sensitivities, (1, cases) without; energy_x
        # (K + 1, cases)
        return [np.concatenate(parts, axis=a) for parts, a in zip(zip(*out), axes)]

    def get_n_in(self) -> int:
        return 1

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.K - 1, 1)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.n_rows + self.n_cases, 1)

    def value(self, x: np.ndarray) -> np.ndarray:
        """The rows and energies at x."""
        x = np.asarray(x, float).ravel()
        key = x.tobytes()
        if self._last is not None and self._last[0] == key:
            return self._last[1]
        if self._last_value is None or self._last_value[0] != key:
            c = np.r_[0.0, x[:-1], 1.0]
            rows, energy = self._across(1, c, x[-1] * self.T_ref)
            self._last_value = (key, np.r_[rows.ravel(order="F"), energy.ravel()])
        return self._last_value[1]

    def evaluate(self, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(rows and energies, their Jacobian by x) at x."""
        x = np.asarray(x, float).ravel()
        if self._last is None or self._last[0] != x.tobytes():
            c = np.r_[0.0, x[:-1], 1.0]
            rows, rows_x, energy, energy_x = self._across(0, c, x[-1] * self.T_ref)
            K = self.K
            n, cases = K + 1, self.n_cases
            # rows_x per step ordered (row, direction, case): to (row, case, step) by direction
            J_rows = rows_x.reshape(ROWS, n, cases, self.picked, order="F").transpose(
                0, 2, 3, 1).reshape(self.n_rows, n, order="F")
            J = np.vstack([J_rows, energy_x.T])
            # d/dx of [c(x); T]: drop the fixed ends' columns, scale T's by T_ref
            J = np.c_[J[:, 1:K - 1], J[:, K] * self.T_ref]
            self._last = (x.tobytes(), np.r_[rows.ravel(order="F"), energy.ravel()], J)
        return self._last[1], self._last[2]

    # The solver's calls pass their numbers as buffers: no DM is made of the rows or their
    # Jacobian (for eight cases, 36 000 rows by five columns at every iterate)
    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: tuple, res: tuple) -> int:
        np.frombuffer(res[0], dtype=np.float64)[:] = self.value(
            np.frombuffer(arg[0], dtype=np.float64))
        return 0

    def has_jacobian(self) -> bool:
        return True

    def get_jacobian(self, name: str, inames: list, onames: list, opts: dict) -> ca.Function:
        self._jacobian = ShootingJacobian(self, name, opts)
        return self._jacobian


class ShootingJacobian(ca.Callback):
    """The Jacobian of `Shooting`: (x, the nominal output) -> d output / d x."""

    def __init__(self, shoot: Shooting, name: str, opts: dict):
        ca.Callback.__init__(self)
        self.of = shoot
        self.construct(name, {})

    def get_n_in(self) -> int:
        return 2

    def get_n_out(self) -> int:
        return 1

    def get_sparsity_in(self, i: int) -> ca.Sparsity:
        return self.of.get_sparsity_in(0) if i == 0 else self.of.get_sparsity_out(0)

    def get_sparsity_out(self, i: int) -> ca.Sparsity:
        return ca.Sparsity.dense(self.of.n_rows + self.of.n_cases, self.of.K - 1)

    def has_eval_buffer(self) -> bool:
        return True

    def eval_buffer(self, arg: tuple, res: tuple) -> int:
        J = self.of.evaluate(np.frombuffer(arg[0], dtype=np.float64))[1]
        np.frombuffer(res[0], dtype=np.float64)[:] = J.ravel(order="F")
        return 0


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """The process's stdout closed to C code for a while: qpOASES prints its licence banner
    whenever a solver is made, whatever its print level (every other output of the solve is
    switched off)."""
    sys.stdout.flush()
    kept = os.dup(1)
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(kept, 1)
        os.close(kept)


@dataclass
class OCPSolution:
    start: str
    x: np.ndarray
    cycle_s: float
    status: str
    success: bool
    iterations: int
    solve_s: float
    screened_rows: int
    rounds: int
    strategy: Strategy | None = None
    verdict: Verdict | None = None
    margin: float = MARGIN       # the margin it was solved within (widened where measured)
    gap: dict | None = None      # per case, the exact simulation's ratio less the optimiser's

    def report(self) -> dict:
        return {"start": self.start, "status": self.status, "success": self.success,
                "margin": self.margin, "gap_to_exact": self.gap,
                "iterations": self.iterations, "solve_s": self.solve_s,
                "screened_rows": self.screened_rows, "screening_rounds": self.rounds,
                "cycle_s": self.cycle_s,
                "crossing_s": None if self.strategy is None else float(self.strategy.crossing_s),
                "verdict": None if self.verdict is None else self.verdict.status,
                "worst_ratio": None if self.verdict is None else float(self.verdict.peaks.max())}


@dataclass
class ContactOCP:
    """The module's NLP for one insertion task, chamfer phases up to `T_max` s."""

    task: InsertionTask
    T_max: float
    coefficients: int = COEFFICIENTS
    smooth: float = SMOOTH
    margin: float = MARGIN
    steps: int = STEPS
    every: int = EVERY
    solver: str = SOLVER      # "sqpmethod" or "ipopt"
    shoot: Shooting = field(init=False)

    def __post_init__(self) -> None:
        task, self.T_ref = self.task, self.T_max / 2.0
        K = self.coefficients
        self.shoot = Shooting(task, K, self.steps, self.every, self.smooth, self.T_ref)
        self.h = task.chamfer_end
        self.v_reach = min(task.v_max, np.sqrt(2.0 * task.a_max * task.height))
        # the in-hole move must be able to stop at the final depth
        self.v_stop = min(task.v_max, np.sqrt(2.0 * task.a_max * task.insertion_depth))
        s = np.linspace(0.0, 1.0, 101)
        self.B1 = clamped_basis(K, s, 1)
        self.B2 = clamped_basis(K, s, 2)
        rule = task.rule
        self.allowed = np.array([rule.allowed_energy(c, 1.0 - self.margin) for c in task.cases])

    # -- the profile of x ------------------------------------------------------------------

    def shape(self, x: np.ndarray) -> tuple[np.ndarray, float]:
        """φ's coefficients and T of x."""
        return np.r_[0.0, x[:-1], 1.0], float(x[-1]) * self.T_ref

    def speeds(self, x) -> tuple:
        """v_c, v_T: ż at first contact and at the chamfer's end (numbers or MX)."""
        c = ca.vertcat(0.0, x[:-1], 1.0)
        T = x[-1] * self.T_ref
        v = self.h * (ca.DM(self.B1[[0, -1]]) @ c) / T
        return v[0], v[1]

    def cycle(self, x):
        """approach(v_c) + T + the in-hole move from v_T (numbers or MX)."""
        v_c, v_T = self.speeds(x)
        task = self.task
        a, L = task.a_max, task.insertion_depth
        peak = ca.sqrt(a * L + 0.5 * v_T**2)
        triangle = (2.0 * peak - v_T) / a
        trapezoid = ((task.v_max - v_T) / a + task.v_max / a
                     + (L - (2 * task.v_max**2 - v_T**2) / (2 * a)) / task.v_max)
        hole = ca.if_else(peak <= task.v_max, triangle, trapezoid)
        return approach_time(v_c, task.height, task.v_max, a) + x[-1] * self.T_ref + hole

    def strategy(self, x: np.ndarray, name: str) -> Strategy:
        c, T = self.shape(x)
        s = np.linspace(0.0, 1.0, SAMPLES)
        z = self.h * clamped_basis(self.coefficients, s) @ c
        z[-1] = self.h
        v_c = float(self.speeds(x)[0])
        task = self.task
        return strategy(task, name, s * T, np.maximum.accumulate(z), v_c,
                        float(approach_time(v_c, task.height, task.v_max, task.a_max)))

    def fit(self, t: np.ndarray, z: np.ndarray, T: float) -> np.ndarray:
        """x of the family closest (least squares, non-decreasing) to a profile through the
        chamfer, given on [0, T]."""
        from scipy.optimize import lsq_linear

        s = np.linspace(0.0, 1.0, 201)
        target = np.interp(s * T, t, z) / self.h
        K = self.coefficients
        B = clamped_basis(K, s)
        # c = D u with u ≥ 0 the increments: non-decreasing by construction
        D = np.tril(np.ones((K - 1, K - 1)))
        A = B[:, 1:] @ D
        u = lsq_linear(A, target, bounds=(0.0, np.inf)).x
        c = D @ u
        c = c / c[-1]
        return np.r_[c[:-1], T / self.T_ref]

    # -- the NLP ---------------------------------------------------------------------------

    def rows(self, x: np.ndarray) -> np.ndarray:
        """Every load row (as `Shooting`) at x, without the energies."""
        return np.array(self.shoot(x)).ravel()[:self.shoot.n_rows]

    def energies(self, x: np.ndarray) -> np.ndarray:
        return np.array(self.shoot(x)).ravel()[self.shoot.n_rows:]

    def case_ratios(self, x: np.ndarray) -> np.ndarray:
        """Per case, what the optimiser sees of the rule's ratio at x: the in-loop
        simulation's largest load row, or its energy at T on the rule's scale
        (`SafetyRule.energy_ratio`), whichever is larger."""
        rows = self.rows(x).reshape(ROWS, self.shoot.n_cases, self.shoot.picked, order="F")
        later = [self.task.rule.energy_ratio(c, E) for c, E in zip(self.task.cases,
                                                                     self.energies(x))]
        return np.maximum(rows.max(axis=(0, 2)), later)

    @staticmethod
    def _within(x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray) -> bool:
        return bool(np.all(np.isfinite(x)) and np.all(x >= lbx - 1e-9) and np.all(x <= ubx + 1e-9))

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """x's bounds: the inner coefficients in [0, 1], T within (0, T_max]."""
        K = self.coefficients
        return (np.r_[np.full(K - 2, 0.0), 1e-3 * self.T_max / self.T_ref],
                np.r_[np.full(K - 2, 1.0), self.T_max / self.T_ref])

    def energy_limits(self, energy):
        """Each case's energy at T against what the rule allows, scaled: ≤ 0 within it."""
        return (energy - self.allowed) / np.maximum(self.allowed, 1e-12)

    def motion_limits(self, x):
        """The z axis's limits and the family's order at x (MX or numbers), scaled: each
        ≤ 0 within it (ż ≤ v_max and |z̈| ≤ a_max at 101 points, v_c within reach, ż(T)
        within what can stop, the coefficients non-decreasing)."""
        task = self.task
        c = ca.vertcat(0.0, x[:-1], 1.0)
        T = x[-1] * self.T_ref
        v = self.h * (ca.DM(self.B1) @ c)            # ż T
        acc = self.h * (ca.DM(self.B2) @ c)          # z̈ T²
        v_scale, a_scale = task.v_max * self.T_ref, task.a_max * self.T_ref**2
        return ca.vertcat(
            (v - task.v_max * T) / v_scale,
            (acc - task.a_max * T**2) / a_scale,
            (-acc - task.a_max * T**2) / a_scale,
            (v[0] - self.v_reach * T) / v_scale,
            (v[-1] - self.v_stop * T) / v_scale,
            c[:-1] - c[1:])

    def _solver(self, screened: np.ndarray, solver: str | None = None
                ) -> tuple[ca.Function, np.ndarray, np.ndarray]:
        x = ca.MX.sym("x", self.coefficients - 1)
        out = self.shoot(x)
        rows = out[screened.tolist()] if screened.size else ca.MX(0, 1)
        g = ca.vertcat(rows,                                             # ≤ 1 − margin
                       self.energy_limits(out[self.shoot.n_rows:]),      # ≤ 0
                       self.motion_limits(x))                            # ≤ 0
        n_rows = screened.size
        ubg = np.r_[np.full(n_rows, 1.0 - self.margin), np.zeros(g.shape[0] - n_rows)]
        nlp = {"x": x, "f": self.cycle(x) / self.T_ref, "g": g}
        solver = solver or self.solver
        options = IPOPT_OPTIONS if solver == "ipopt" else SQP_OPTIONS
        return ca.nlpsol("contact_ocp", solver, nlp, options), ubg, \
            np.full(g.shape[0], -np.inf)

    def _round(self, screened: np.ndarray, x: np.ndarray, lbx: np.ndarray, ubx: np.ndarray,
               solver: str | None = None) -> tuple[dict, dict, np.ndarray]:
        """One solve on the screened rows from x: (its result, its stats, the rows' ubg)."""
        with quiet_stdout():
            nlp, ubg, lbg = self._solver(screened, solver)
            sol = nlp(x0=np.clip(x, lbx, ubx), lbx=lbx, ubx=ubx, lbg=lbg, ubg=ubg)
        return sol, dict(nlp.stats()), ubg

    def solve(self, x0: np.ndarray, start: str, rounds: int = 5) -> OCPSolution:
        """The solver from x0, with the load rows screened (module docstring)."""
        began = time.perf_counter()
        screened = np.flatnonzero(self.rows(x0) >= SCREEN)
        x, iterations, stats = x0, 0, {}
        lbx, ubx = self.bounds()
        for round_ in range(1, rounds + 1):  # noqa: B007 - reported after the loop
            sol, stats, ubg = self._round(screened, x, lbx, ubx)
            iterations += int(stats.get("iter_count", 0))
            found = np.array(sol["x"]).ravel()
            if not self._within(found, lbx, ubx) and self.solver != "ipopt":
                # a failed QP can leave the SQP at a point outside the bounds: not an answer;
                # the round is solved again by IPOPT from its start
                failed = str(stats.get("return_status", ""))
                sol, stats, ubg = self._round(screened, x, lbx, ubx, "ipopt")
                stats["return_status"] = f"{stats.get('return_status', '')} (IPOPT, after " \
                                         f"the SQP's {failed})"
                iterations += int(stats.get("iter_count", 0))
                found = np.array(sol["x"]).ravel()
            if not self._within(found, lbx, ubx):
                stats = {**stats, "success": False, "return_status":
                         f"{stats.get('return_status', '')} (left the bounds; start kept)"}
                sol = None
                break
            x = found
            rows = self.rows(x)
            broken = np.flatnonzero(rows > 1.0 - self.margin + 1e-6)
            missing = np.setdiff1d(broken, screened)
            if missing.size == 0:
                break
            screened = np.union1d(screened, np.flatnonzero(rows >= SCREEN))
        success = bool(stats.get("success", False))
        if sol is not None and str(stats.get("return_status")) == STALLED:
            # the QP's step vanished: the QP's own KKT point at zero step is the NLP's
            # first-order one, if the point is feasible
            excess = float(np.max(np.array(sol["g"]).ravel() - ubg, initial=0.0))
            success = excess <= STALLED_FEASIBLE
        return OCPSolution(start, x, float(self.cycle(x)), str(stats.get("return_status", "")),
                           success, iterations, time.perf_counter() - began, int(screened.size),
                           round_)
