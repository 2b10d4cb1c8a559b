"""A compiled fixed-step simulator of every case under the contact of the whole hole, for the
searches and the optimiser that need hundreds of evaluations and their derivatives.

One RK4 step of one case (the linearised robot, the contact law of `models.contact` with its
numbers as inputs, z linear within the step) is written once; it is mapped over the cases and
accumulated over the steps (`mapaccum`), and compiled with its Jacobian into a library kept
between runs (`models.compiled`). Since every case, task and robot enters as numbers, one
compiled library serves them all; only the number of cases, of steps and of outputs make
another. Per step and case it returns the loads against their limits as rows
(`load_rows`: every side's normal force and ±τz in contact mode, ±Fx, ±Fy, ±τz in lateral
mode), and at the end every case's energy (the arm's plus the walls').

It is a search tool, not the proof: every strategy reported is judged by the safety rule on
the exact simulation (`models.contact.simulate_contact`, CVODES, the nonlinear robot).
"""

from __future__ import annotations

import hashlib
import os
import threading
from collections import OrderedDict
from collections.abc import Callable
from functools import cache

import casadi as ca
import numpy as np

from models.compiled import Direct, compiled_as
from models.contact import LAW, PARAMETERS, SIDES, ContactLaw, LoadLimits, Outputs, law_parameters
from models.peg_hole import MisalignedPeg
from models.scara import ScaraModel, arm_of
from models.simulation import state_scale

STEPS = 3000     # per run of the compiled loop (longer runs take CasADi long to build)
DT_MAX = 1.2e-5  # s: the search stepper's longest step (1/120 of the wrist mode's period)
ROWS = 6         # load rows per case and step
N_ROBOT = 54     # numbers of the linearised robot (`robot_parameters`)
N_LIMITS = 5     # mode (1: contact, 0: lateral), Fx, Fy, τz, N_max
N_LAW = len(PARAMETERS)   # a case's contact-law numbers


def row_names(mode: str) -> tuple[str, ...]:
    """The load rows' names (`load_rows`) in a load mode."""
    if mode == "contact":
        return (*(f"N {side}" for side in SIDES), "+tau_z", "-tau_z")
    return ("+Fx", "-Fx", "+Fy", "-Fy", "+tau_z", "-tau_z")


def robot_parameters(model: ScaraModel) -> np.ndarray:
    """The linearised robot as numbers: M0⁻¹K, M0⁻¹C, M0⁻¹J0ᵀ, J0 (row-major), M0, diag K,
    and the state scale S (states enter scaled by it)."""
    Minv = np.linalg.inv(model.M0)
    return np.r_[(Minv @ model.K).ravel(), (Minv @ model.C).ravel(), (Minv @ model.J0.T).ravel(),
                 model.J0.ravel(), model.M0.ravel(), np.diag(model.K), state_scale(model)]


def arm_parameters(model: ScaraModel, cases: list[MisalignedPeg]) -> np.ndarray:
    """`robot_parameters` of each case's arm (`models.scara.arm_of`), a column each."""
    return np.column_stack([robot_parameters(arm_of(c, model)) for c in cases])


def limit_parameters(limits: LoadLimits) -> np.ndarray:
    return np.r_[1.0 if limits.mode == "contact" else 0.0, limits.Fx, limits.Fy, limits.tau_z,
                 limits.normal_max]


def load_rows(F: ca.SX, lim: ca.SX) -> ca.SX:
    """The loads of the law's outputs F against the limits, as ROWS numbers ≤ 1 within them:
    contact mode, the four sides' normal force / N_max and ±τz / τz,max; lateral mode,
    ±Fx, ±Fy, ±τz over theirs (the mode picks, so one Function serves both)."""
    mode, Fx, Fy, tau, N = (lim[i] for i in range(5))
    moment = ca.vertcat(F[2], -F[2]) / tau
    contact = ca.vertcat(F[Outputs.normal] / N, moment)
    lateral = ca.vertcat(F[0] / Fx, -F[0] / Fx, F[1] / Fy, -F[1] / Fy, moment)
    return mode * contact + (1.0 - mode) * lateral


@cache
def case_step() -> ca.Function:
    """step(X, [z0, z1], dt, p, r, lim) -> (X_next, rows at the step's start, energy at the
    step's start): one case, X scaled by r's S, p its contact numbers, r the robot's."""
    X, Z, dt = ca.SX.sym("X", 6), ca.SX.sym("Z", 2), ca.SX.sym("dt")
    p, r, lim = ca.SX.sym("p", N_LAW), ca.SX.sym("r", N_ROBOT), ca.SX.sym("lim", N_LIMITS)
    A, Bd, G = (ca.reshape(r[9 * k:9 * k + 9], 3, 3).T for k in range(3))
    J0, M0 = ca.reshape(r[27:36], 3, 3).T, ca.reshape(r[36:45], 3, 3).T
    K, S = r[45:48], r[48:54]
    zdot = (Z[1] - Z[0]) / dt

    def forces(x: ca.SX, z: ca.SX) -> ca.SX:
        return LAW["loads"](J0 @ x[:3], J0 @ x[3:], ca.vertcat(z, zdot), p)

    def rate(xs: ca.SX, z: ca.SX) -> ca.SX:
        x = xs * S
        w = forces(x, z)[Outputs.w]
        return ca.vertcat(x[3:], G @ w - A @ x[:3] - Bd @ x[3:]) / S

    z_mid = 0.5 * (Z[0] + Z[1])
    k1 = rate(X, Z[0])
    k2 = rate(X + dt / 2 * k1, z_mid)
    k3 = rate(X + dt / 2 * k2, z_mid)
    k4 = rate(X + dt * k3, Z[1])
    x = X * S
    energy = (0.5 * ca.dot(x[3:], M0 @ x[3:]) + 0.5 * ca.dot(x[:3], K * x[:3])
              + LAW["wall_energy"](J0 @ x[:3], p))
    # common subexpressions merged (the rows' forces are k1's): the same operations, so the
    # same bits, in 55 % of the instructions
    return ca.Function("case_step", [X, Z, dt, p, r, lim],
                       ca.cse([X + dt / 6 * (k1 + 2 * k2 + 2 * k3 + k4),
                               load_rows(forces(x, Z[0]), lim), energy]))


def carried_step(cases: int) -> tuple[ca.Function, int]:
    """The step of every case as one Function of a carried vector [X (6 cases), dt, P
    (N_LAW × cases), R (N_ROBOT × cases: each case's arm), lim] and the step's [z0, z1]: what
    does not change from step to step rides along in the carry, so that accumulating over the
    steps copies it instead of repeating it for every step. Returns it and the carry's
    length."""
    step = case_step()
    nX, nP, nR = 6 * cases, N_LAW * cases, N_ROBOT * cases
    size = nX + 1 + nP + nR + N_LIMITS
    # MX, so that the cases are a loop over one compiled case step (code of one case's size)
    carry, Z = ca.MX.sym("carry", size), ca.MX.sym("Z", 2)
    X = ca.reshape(carry[:nX], 6, cases)
    dt = carry[nX]
    P = ca.reshape(carry[nX + 1:nX + 1 + nP], N_LAW, cases)
    R = ca.reshape(carry[nX + 1 + nP:nX + 1 + nP + nR], N_ROBOT, cases)
    lim = carry[size - N_LIMITS:]
    X_next, rows, energy = step.map(cases)(X, Z, dt, P, R, lim)
    f = ca.Function("carried_step", [carry, Z],
                    [ca.vertcat(ca.vec(X_next), carry[nX:]), ca.vec(rows), energy.T])
    return f, size


def pack(X: np.ndarray, dt: float, P: np.ndarray, R: np.ndarray, lim: np.ndarray
         ) -> np.ndarray:
    return np.r_[np.ravel(X, order="F"), dt, np.ravel(P, order="F"), np.ravel(R, order="F"),
                 lim]


@cache
def stepper_run(cases: int, steps: int) -> ca.Function:
    """run(carry, Z (2, steps)) -> (carry at the end, rows (ROWS cases, steps), energies at
    the end (cases,)) for `cases` cases (`carried_step`), compiled (built only if not
    cached)."""
    return compiled_as(f"contact_run_{cases}_{steps}", lambda: [_stepper_run(cases, steps)])[0]


def _stepper_run(cases: int, steps: int) -> ca.Function:
    step, size = carried_step(cases)
    run = step.mapaccum("accumulated", steps, [0], [0])
    carry, Z = ca.MX.sym("carry", size), ca.MX.sym("Z", 2, steps)
    ends, rows, energies = run(carry, Z)
    f = ca.Function(f"contact_run_{cases}_{steps}", [carry, Z],
                    [ends[:, -1], rows, energies[:, -1]], ["carry", "Z"],
                    ["carry_end", "rows", "energy"])
    return f


class ContactStepper:
    """`peaks(z, end)`: per case, the largest load / allowable over [0, end] and the energy
    at `end`, by the compiled RK4 (steps of at most DT_MAX)."""

    def __init__(self, model: ScaraModel, cases: list[MisalignedPeg], law: ContactLaw,
                 limits: LoadLimits, steps: int = STEPS):
        self.cases, self.steps = cases, steps
        gripper = model.robot.gripper_compliance
        self.P = np.column_stack([law_parameters(c, law, gripper) for c in cases])
        self.R = arm_parameters(model, cases)
        self.lim = limit_parameters(limits)
        self._run = direct_run(len(cases), steps)

    def peaks(self, z: Callable[[np.ndarray], np.ndarray], end: float, remember: bool = False
              ) -> tuple[np.ndarray, np.ndarray]:
        """z(t) for t in [0, end]; the robot at rest at t = 0. Returns per case the largest
        load ratio and the energy at `end`, J. `remember`: see `row_peaks`."""
        rows, energy = self.row_peaks(z, end, remember)
        return rows.max(axis=1), energy

    def row_peaks(self, z: Callable[[np.ndarray], np.ndarray], end: float,
                  remember: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """As `peaks`, per case and load row (`row_names`): (cases, ROWS) and the energies.

        A case is a column of its own in the compiled loop, so its numbers do not depend on
        the other cases. With `remember`, a case simulated before (with `remember`) under
        the same samples of z, robot and limits is taken from `CASE_MEMO`, to the bit (an
        edge of safety searched again with one case more asks the same speeds again); up
        to `PARTIAL_MOST` others are simulated on their own, more all together."""
        n = len(self.cases)
        runs = max(1, int(np.ceil(end / (self.steps * DT_MAX))))
        total = runs * self.steps
        dt = end / total
        zs = np.asarray(z(np.arange(total + 1) * dt), float)
        if not remember:
            return self._simulate(self._run, self.P, self.R, zs, dt, runs)
        common = hashlib.blake2b(b"".join([zs.tobytes(), np.float64(dt).tobytes(),
                                           self.lim.tobytes(), np.int64(self.steps).tobytes()]),
                                 digest_size=16).digest()
        keys = [common + self.P[:, j].tobytes() + self.R[:, j].tobytes() for j in range(n)]
        found = CASE_MEMO.get(keys)
        missing = [j for j in range(n) if found[j] is None]
        if missing:
            columns = missing if len(missing) <= PARTIAL_MOST else list(range(n))
            run = self._run if len(columns) == n else direct_run(len(columns), self.steps)
            peak, energy = self._simulate(run, self.P[:, columns], self.R[:, columns], zs, dt,
                                          runs)
            for i, j in enumerate(columns):
                found[j] = (peak[i].copy(), float(energy[i]))
            CASE_MEMO.put([keys[j] for j in columns], [found[j] for j in columns])
        return (np.array([f[0] for f in found]).reshape(n, ROWS),
                np.array([f[1] for f in found], float))

    def _simulate(self, run: Direct, P: np.ndarray, R: np.ndarray, zs: np.ndarray, dt: float,
                  runs: int) -> tuple[np.ndarray, np.ndarray]:
        n = P.shape[1]
        Z = np.vstack([zs[:-1], zs[1:]])
        carry, peak, energy = pack(np.zeros((6, n)), dt, P, R, self.lim), None, None
        for k in range(runs):
            carry, rows, energy = run(carry, Z[:, k * self.steps:(k + 1) * self.steps])
            run_peak = rows.reshape(ROWS, n, -1, order="F").max(axis=2)
            peak = run_peak if peak is None else np.maximum(peak, run_peak)
        return peak.T, energy.ravel()


@cache
def direct_run(cases: int, steps: int) -> Direct:
    """`stepper_run` called on numpy memory (converting its rows through a DM took a third
    of a run)."""
    return Direct(stepper_run(cases, steps))


class CaseMemo:
    """The last `size` cases' stepper results (peak rows and energy), by a key of the z
    samples, the robot, the limits and the case's contact numbers; safe across threads."""

    def __init__(self, size: int):
        self.size, self._kept, self._lock = size, OrderedDict(), threading.Lock()
        # a process forked while another thread held the lock would wait for it for ever
        os.register_at_fork(after_in_child=self._new_lock)

    def _new_lock(self) -> None:
        self._lock = threading.Lock()

    def get(self, keys: list[bytes]) -> list[tuple[np.ndarray, float] | None]:
        with self._lock:
            found = [self._kept.get(k) for k in keys]
            for k, f in zip(keys, found):
                if f is not None:
                    self._kept.move_to_end(k)
            return found

    def put(self, keys: list[bytes], values: list[tuple[np.ndarray, float]]) -> None:
        with self._lock:
            for k, v in zip(keys, values):
                self._kept[k] = v
                self._kept.move_to_end(k)
            while len(self._kept) > self.size:
                self._kept.popitem(last=False)

    def clear(self) -> None:
        with self._lock:
            self._kept.clear()


PARTIAL_MOST = 4           # cases not remembered simulated on their own (a library per count)
CASE_MEMO = CaseMemo(20_000)


def clamped_basis(coefficients: int, points: np.ndarray, derivative: int = 0) -> np.ndarray:
    """The clamped cubic B-spline basis on [0, 1] with `coefficients` coefficients and
    equally spaced knots, evaluated at `points` (rows) (its `derivative`-th derivative)."""
    from scipy.interpolate import BSpline

    degree = 3
    knots = np.r_[np.zeros(degree), np.linspace(0.0, 1.0, coefficients - degree + 1),
                  np.ones(degree)]
    basis = np.empty((len(points), coefficients))
    for j in range(coefficients):
        unit = np.zeros(coefficients)
        unit[j] = 1.0
        basis[:, j] = BSpline(knots, unit, degree)(points, nu=derivative)
    return basis


@cache
def sensitivity_step(directions: int) -> ca.Function:
    """`case_step` with its forward sensitivities to `directions` parameters carried along:
    (X, S, Z, dZ, dt, ddt, p, r, lim) -> (X_next, S_next, rows, d rows, energy, d energy),
    S = dX/dθ (6, directions), dZ = d[z0, z1]/dθ, ddt = d dt/dθ; every derivative is the
    step's exact one (forward differentiation of the RK4 step, all directions in one pass)."""
    step = case_step()
    X, Z, dt = ca.SX.sym("X", 6), ca.SX.sym("Z", 2), ca.SX.sym("dt")
    S, dZ, ddt = (ca.SX.sym(n, m, directions) for n, m in (("S", 6), ("dZ", 2), ("ddt", 1)))
    p, r, lim = ca.SX.sym("p", N_LAW), ca.SX.sym("r", N_ROBOT), ca.SX.sym("lim", N_LIMITS)
    X_next, rows, energy = step(X, Z, dt, p, r, lim)
    state, seeds = ca.vertcat(X, Z, dt), ca.vertcat(S, dZ, ddt)
    derivative = ca.jtimes(ca.vertcat(X_next, rows, energy), state, seeds)
    return ca.Function("sensitivity_step", [X, S, Z, dZ, dt, ddt, p, r, lim],
                       ca.cse([X_next, derivative[:6, :], rows, derivative[6:6 + ROWS, :],
                               energy, derivative[6 + ROWS:, :]]))


@cache
def shooting(cases: int, steps: int, coefficients: int, every: int) -> ca.Function:
    """The insertion z(t) = h φ(t/T), φ = Σ c_j B_j a clamped cubic B-spline, driven through
    every case by `steps` RK4 steps of T/steps from rest, with its derivatives by [c; T]:

        shoot(c, T, h, P, r, lim) -> (rows (ROWS cases, steps/every): the load rows at every
            `every`-th step, rows_x (ROWS (K + 1) cases, steps/every): their derivatives,
            per step ordered (row, direction, case), energy (cases): at T, energy_x
            (K + 1, cases))

    compiled (built only if not cached). The sensitivities ride along with the states
    (`sensitivity_step`)."""
    name = f"shoot_{cases}_{steps}_{coefficients}_{every}"
    return compiled_as(name, lambda: [_shooting(cases, steps, coefficients, every, name)])[0]


@cache
def shooting_values(cases: int, steps: int, coefficients: int, every: int) -> ca.Function:
    """`shooting`'s rows and energies alone, without the sensitivities (a seventh of its
    work): what a line search's trial point needs. The same operations on the same numbers,
    so the same bits as `shooting`'s (a test compares them).

        shoot_values(c, T, h, P, r, lim) -> (rows (ROWS cases, steps/every), energy (cases))
    """
    name = f"shoot_values_{cases}_{steps}_{coefficients}_{every}"
    return compiled_as(name, lambda: [_shooting_values(cases, steps, coefficients, every,
                                                       name)])[0]


def _shooting_values(cases: int, steps: int, coefficients: int, every: int, name: str
                     ) -> ca.Function:
    step, size = carried_step(cases)
    run = step.mapaccum("accumulated", steps, [0], [0])
    B = clamped_basis(coefficients, np.linspace(0.0, 1.0, steps + 1))
    c, T, h = ca.MX.sym("c", coefficients), ca.MX.sym("T"), ca.MX.sym("h")
    Pm, rm, lm = (ca.MX.sym("P", N_LAW, cases), ca.MX.sym("R", N_ROBOT, cases),
                  ca.MX.sym("lim", N_LIMITS))
    z = h * (ca.DM(B) @ c)       # as in `_shooting`: the same samples to the bit
    carry0 = ca.vertcat(ca.MX.zeros(6 * cases), T / steps, ca.vec(Pm), ca.vec(rm), lm)
    ends, rows, _ = run(carry0, ca.vertcat(z[:-1].T, z[1:].T))
    _, _, energy = step(ends[:, -1], ca.DM.zeros(2))
    pick = list(range(0, steps, every))
    return ca.Function(name, [c, T, h, Pm, rm, lm], [rows[:, pick], energy.T],
                       ["c", "T", "h", "P", "R", "lim"], ["rows", "energy"])


def _shooting(cases: int, steps: int, coefficients: int, every: int, name: str) -> ca.Function:
    n = coefficients + 1
    step = sensitivity_step(n)
    nX, nS, nP, nR = 6 * cases, 6 * cases * n, N_LAW * cases, N_ROBOT * cases
    size = nX + nS + 1 + n + nP + nR + N_LIMITS
    carry, Zs = ca.MX.sym("carry", size), ca.MX.sym("Z", 2 + 2 * n)
    at = np.cumsum([0, nX, nS, 1, n, nP, nR, N_LIMITS])
    X = ca.reshape(carry[at[0]:at[1]], 6, cases)
    S = ca.reshape(carry[at[1]:at[2]], 6, cases * n)
    dt, ddt = carry[at[2]], ca.reshape(carry[at[3]:at[4]], 1, n)
    P = ca.reshape(carry[at[4]:at[5]], N_LAW, cases)
    r, lim = ca.reshape(carry[at[5]:at[6]], N_ROBOT, cases), carry[at[6]:at[7]]
    Z, dZ = Zs[:2], ca.reshape(Zs[2:], 2, n)
    X1, S1, rows, drows, energy, denergy = step.map(cases)(X, S, Z, dZ, dt, ddt, P, r, lim)
    carried = ca.Function("carried_sensitivity_step", [carry, Zs],
                          [ca.vertcat(ca.vec(X1), ca.vec(S1), carry[at[2]:]),
                           ca.vec(rows), ca.vec(drows), energy.T, ca.vec(denergy)])
    run = carried.mapaccum("accumulated", steps, [0], [0])
    B = clamped_basis(coefficients, np.linspace(0.0, 1.0, steps + 1))
    c, T, h = ca.MX.sym("c", coefficients), ca.MX.sym("T"), ca.MX.sym("h")
    Pm, rm, lm = (ca.MX.sym("P", N_LAW, cases), ca.MX.sym("R", N_ROBOT, cases),
                  ca.MX.sym("lim", N_LIMITS))
    z = h * (ca.DM(B) @ c)
    # per step, d[z0, z1]/d[c; T] column-major (2, n): z does not depend on T (its samples sit
    # at fixed fractions of T), dt = T / steps does
    seeds = np.zeros((2 * n, steps))
    seeds[0:2 * coefficients:2] = B[:-1].T
    seeds[1:2 * coefficients:2] = B[1:].T
    ddt0 = np.r_[np.zeros(coefficients), 1.0 / steps]
    carry0 = ca.vertcat(ca.MX.zeros(nX + nS), T / steps, ca.DM(ddt0), ca.vec(Pm), ca.vec(rm),
                        lm)
    ends, rows, drows, _, _ = run(carry0, ca.vertcat(z[:-1].T, z[1:].T, h * ca.DM(seeds)))
    pick = list(range(0, steps, every))
    _, _, _, energy, denergy = carried(ends[:, -1], ca.DM.zeros(2 + 2 * n))
    # rows_x: per picked step a column ordered (row, direction, case); energy_x: (n, cases)
    f = ca.Function(name, [c, T, h, Pm, rm, lm],
                    [rows[:, pick], drows[:, pick], energy, ca.reshape(denergy, n, cases)],
                    ["c", "T", "h", "P", "R", "lim"], ["rows", "rows_x", "energy", "energy_x"])
    return f
