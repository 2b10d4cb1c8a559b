"""One safety rule for every strategy, in one place.

A strategy is safe when, for every case, every contact load (each side's face or wall, the
corners' moment; each in the task's load mode, `models.contact.LoadLimits`) stays at or below
1.0 of its allowable for ever after first contact:

1. from first contact until every case is below the chamfer (z reaches the deepest case's
   chamfer end h_c), by the exact simulation (`models.contact.simulate_contact`); and
2. at every later instant, by the bound from the energy left in the arm at that moment
   (`models.wall_bound`): below the chamfer nothing adds energy to the contacted arm (the
   walls push laterally, z's travel does no lateral work), so no later load can exceed what
   that energy allows, however long one looks.

No tolerance above 1.0 anywhere; a margin belongs inside an optimiser. The late ringing
against the walls is chaotic with zero joint damping (its peaks move with the integrator's
tolerances), so the verdict does not rest on it: the exact simulation still runs on over the
insertion and a settle horizon of SETTLE_PERIODS slowest periods after it (83.0 ms for the
IBM 7545), read every 10 µs there (140 a period of the fastest mode; every 2 µs until every
case is in the hole), and its later peaks are reported beside the bound they must stay under
(a check of the bound). A strategy
whose bound exceeds the allowable is "not assessed": its loads may exceed the allowable
later, so it is never reported as safe.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.contact import SIDES, ContactLaw, ContactResponse, LoadLimits, law_parameters
from models.peg_hole import MisalignedPeg
from models.scara import ScaraModel, arm_of
from models.wall_bound import WallBound, WallBoundProblem, bounds

SETTLE_PERIODS = 2.0   # the horizon after the insertion ends, in periods of the slowest mode
SAFE, UNSAFE, NOT_ASSESSED = "safe", "unsafe", "not assessed"


def hand_compliance(model: ScaraModel) -> np.ndarray:
    """C = J0 K⁻¹ J0ᵀ: the hand's static compliance at the set-point."""
    return model.J0 @ np.linalg.solve(model.K, model.J0.T)


def settle_horizon(model: ScaraModel) -> float:
    """The simulated horizon after the insertion ends, s."""
    return SETTLE_PERIODS * 2.0 * np.pi / float(model.natural_frequencies().min())


def peak_load_name(r: ContactResponse, k: int) -> str:
    """Which load reaches the largest ratio at sample k: a side's normal force, the moment,
    Fx or Fy."""
    lim = r.limits
    moment = abs(r.w[k, 2]) / lim.tau_z
    if lim.mode == "contact":
        side = int(np.argmax(r.normal[k]))
        return "tau_z" if moment >= r.normal[k, side] / lim.normal_max else f"N {SIDES[side]}"
    lateral = np.abs(r.w[k, :2]) / np.array([lim.Fx, lim.Fy])
    return "tau_z" if moment >= lateral.max() else ("Fx", "Fy")[int(np.argmax(lateral))]


@dataclass
class CaseVerdict:
    case: str
    peak_ratio: float          # the largest simulated load / allowable until in the hole
    peak_time: float           # when, s from first contact
    peak_load: str             # which load
    bound: WallBound           # every load after that at most this, from the energy then
    later_peak_ratio: float    # the largest simulated load / allowable after it (a check)
    status: str

    def summary(self) -> dict:
        return {"status": self.status, "peak_ratio": self.peak_ratio,
                "peak_time_s": self.peak_time, "peak_load": self.peak_load,
                "later_bound_ratio": self.bound.ratio, "energy_in_hole_J": self.bound.energy,
                "later_simulated_peak_ratio": self.later_peak_ratio}


@dataclass
class Verdict:
    """The rule's answer for one strategy: safe, unsafe or not assessed, and why."""

    status: str
    cases: list[CaseVerdict]
    in_hole: float             # when every case is below the chamfer, s from first contact
    horizon: float             # the settle horizon simulated after the insertion, s
    reason: str = ""

    @property
    def safe(self) -> bool:
        return self.status == SAFE

    @property
    def peaks(self) -> np.ndarray:
        """Per case, the largest load / allowable for ever after first contact: the simulated
        peak until in the hole, the energy bound after."""
        return np.array([max(c.peak_ratio, c.bound.ratio) for c in self.cases])

    @property
    def worst(self) -> CaseVerdict:
        return max(self.cases, key=lambda c: max(c.peak_ratio, c.bound.ratio))

    def summary(self) -> dict:
        return {"status": self.status, "reason": self.reason, "in_hole_s": self.in_hole,
                "horizon_s": self.horizon,
                "cases": {c.case: c.summary() for c in self.cases}}


class SafetyRule:
    """The rule of the module docstring for one robot, task and set of cases; the energy
    bounds' problems are built once per case, on first use."""

    def __init__(self, model: ScaraModel, cases: list[MisalignedPeg], law: ContactLaw,
                 limits: LoadLimits):
        self.model, self.cases, self.law, self.limits = model, cases, law, limits
        # the slowest arm's: a case inserted by an arm of its own (an uncertain robot's)
        self.horizon = max([settle_horizon(model), *(settle_horizon(arm_of(c, model))
                                                     for c in cases)])
        self._bounds: dict[tuple, WallBoundProblem] = {}

    def bound_problem(self, case: MisalignedPeg) -> WallBoundProblem:
        """The case's energy-bound problem, built once per case and numbers (two cases of one
        name at other values are two problems)."""
        key = (case.name, law_parameters(case, self.law, self.model.robot.gripper_compliance)
               .tobytes(), case.robot)
        if key not in self._bounds:
            self._bounds[key] = WallBoundProblem(
                case, self.law, hand_compliance(arm_of(case, self.model)), self.limits,
                self.model.robot.gripper_compliance)
        return self._bounds[key]

    def allowed_energy(self, case: MisalignedPeg, ratio: float = 1.0) -> float:
        """The largest energy in the hole whose bound keeps every later load within `ratio`
        of its allowable (computed once per case and ratio)."""
        key = f"_allowed_{ratio!r}"
        problem = self.bound_problem(case)
        if not hasattr(problem, key):
            setattr(problem, key, problem.allowed_energy(ratio))
        return getattr(problem, key)

    def energy_ratio(self, case: MisalignedPeg, energy: float, ratio: float = 1.0) -> float:
        """How far an energy in the hole lies toward `allowed_energy`, on the scale of the
        loads it allows (≈ linear in the bound's excess over rest): ≤ 1 within it."""
        problem = self.bound_problem(case)
        room = self.allowed_energy(case, ratio) - problem.rest_energy
        if room <= 0.0:
            return np.inf
        return float(np.sqrt(max(energy - problem.rest_energy, 0.0) / room))

    def judge(self, responses: list[ContactResponse], in_hole: float) -> Verdict:
        """The verdict on responses simulated past `in_hole`, the time every case is below
        the chamfer."""
        verdicts, unsafe, unassessed, ends = [], [], [], []
        for r in responses:
            k = int(np.searchsorted(r.t, in_hole))
            if k >= len(r.t) or not r.z[k] >= r.case.chamfer_end:
                unassessed.append(f"case {r.case.name}: not simulated below the chamfer")
                k = len(r.t) - 1
            ends.append(k)
        later_bounds = bounds([self.bound_problem(r.case) for r in responses],
                              [float(r.energy[k]) for r, k in zip(responses, ends)])
        for r, k, bound in zip(responses, ends, later_bounds):
            ratio = r.load_ratio
            peak = int(np.argmax(ratio[:k + 1]))
            status = SAFE
            if ratio[peak] > 1.0:
                status = UNSAFE
                unsafe.append(f"case {r.case.name}: {peak_load_name(r, peak)} at "
                              f"{ratio[peak]:.3f} of the allowable at {r.t[peak] * 1e3:.2f} ms")
            elif bound.ratio > 1.0:
                status = NOT_ASSESSED
                unassessed.append(f"case {r.case.name}: the energy left in the hole allows "
                                  f"{bound.ratio:.3f} of the allowable later")
            later = float(ratio[k + 1:].max()) if k + 1 < len(ratio) else np.nan
            verdicts.append(CaseVerdict(r.case.name, float(ratio[peak]), float(r.t[peak]),
                                        peak_load_name(r, peak), bound, later, status))
        if unsafe:
            return Verdict(UNSAFE, verdicts, in_hole, self.horizon, "; ".join(unsafe))
        if unassessed:
            return Verdict(NOT_ASSESSED, verdicts, in_hole, self.horizon, "; ".join(unassessed))
        return Verdict(SAFE, verdicts, in_hole, self.horizon)
