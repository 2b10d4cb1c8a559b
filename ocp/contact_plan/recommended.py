"""The plan the main command hands out: the fastest insertion the safety rule verifies, from
rest at the approach height to rest at the final depth, and its profile as a controller
would follow it.

It is the contact-consistent optimum (`contact_optimum`), started from the paper's strategy
made safe (its crossing speed capped at the largest safe value) and from smooth shapes. Its
whole profile, approach included, is sampled for the controller; resampled at a servo rate
it is judged by the rule again, since the controller follows the samples linearly.

Safe for the parts as they are made (`robust_plan`): the plan is searched over the
uncertainty set, the misalignment box × the ranges of the task's and the robot's uncertain
numbers (`ocp.problem.uncertainty`). Where it overloads a point of it, the plan handed out is
the robust optimum: the contact-consistent optimum over scenarios of the set, by an
exchange (`ocp.contact_plan.robust`). The search samples and climbs: it finds the worst
points it can, it does not prove there are none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from models.contact_stepper import ContactStepper
from models.errors import InfeasibleError
from models.processes import Forked
from ocp.contact_plan.contact_optimum import ContactOptimum, contact_optimum
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import approach_profile, approach_time
from ocp.contact_plan.robust import (
    RobustPlan,
    binding_corners,
    robust_optimum,
    safe_over_the_set,
    scenario_task,
    uncertainty_costs,
    yardstick_strategy,
    yardsticks,
)
from ocp.contact_plan.robustness import (
    ContactSearch,
)
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import (
    Strategy,
    cap_edge,
    largest_safe_cap,
    largest_safe_speed,
    stepper_loads,
    stop_and_cross_strategy,
    untouched_strategy,
)
from ocp.problem.misalignments import SAMPLES
from ocp.problem.uncertainty import UncertaintySet
from ocp.rigid_plan.baseline import Baseline


@dataclass
class Recommendation:
    strategy: Strategy               # from first contact
    verdict: Verdict
    optimum: ContactOptimum | None   # None where nothing touches, or where it failed
    paper_safe: Strategy | None      # the paper's strategy made safe, None if not built
    cap: float | None                # its speed cap, m/s (inf: safe as published)
    t: np.ndarray                    # the whole motion from the approach's start, s
    z: np.ndarray                    # z from first contact (negative during the approach), m
    servo_hz: float | None = None    # the rate it was resampled at, if any
    basis: str = "the contact-consistent optimum of the task's cases"
    box: dict | None = None          # the search over the misalignment box, if searched
    parts: dict = field(default_factory=dict)   # each part of the plan: built, or why not
    planned: Strategy | None = None  # the strategy before resampling (default: `strategy`)
    scenarios: bool = False          # planned over scenarios of the uncertainty set too
    yardstick: tuple[str, float] | None = None   # what the saving compares with, and its cycle

    def __post_init__(self) -> None:
        if self.planned is None:
            self.planned = self.strategy

    @property
    def zdot(self) -> np.ndarray:
        """ż at each sample: the slope of the chord that leaves it (0 at the end)."""
        return np.r_[np.diff(self.z) / np.diff(self.t), 0.0]

    @property
    def saving(self) -> float | None:
        """The cycle saved against the paper's strategy made safe, relative (None if that
        strategy was not built)."""
        if self.paper_safe is None:
            return None
        return float(1.0 - self.strategy.cycle_s / self.paper_safe.cycle_s)

    def summary(self) -> dict:
        s = self.strategy
        paper = None if self.paper_safe is None else {
            "cycle_s": float(self.paper_safe.cycle_s),
            "cap_m_s": None if not np.isfinite(self.cap) else float(self.cap),
            "capped": bool(np.isfinite(self.cap))}
        return {"cycle_s": float(s.cycle_s), "approach_s": float(s.approach_s),
                "crossing_s": float(s.crossing_s), "insertion_s": float(s.insertion_s),
                "contact_speed_m_s": float(s.contact_speed), "verdict": self.verdict.status,
                "worst_ratio": float(self.verdict.peaks.max()),
                "ratio_per_case": {c.case: float(max(c.peak_ratio, c.bound.ratio))
                                   for c in self.verdict.cases},
                "servo_hz": self.servo_hz, "samples": int(len(self.t)),
                "paper_made_safe": paper,
                "saving_vs_paper_made_safe": self.saving,
                "basis": self.basis,
                "parts": self.parts,
                "optimum": None if self.optimum is None else self.optimum.report()}

    def instruction(self) -> str:
        """The one line a user acts on."""
        s = self.strategy
        n = len(self.verdict.cases)
        where = (f"in the {n} cases and scenarios it was planned over (verified)"
                 if self.scenarios else f"in the task's {n} case{'' if n == 1 else 's'} "
                                        "(verified)")
        searched = ("uncertainty set" if self.box is not None and self.box.get("ranges")
                    else "misalignment box")
        if self.box is not None and self.box.get("fits_without_touching"):
            where += f", and 0 over the {searched} (every point of it fits the hole)"
        elif self.box is not None:
            where += (f", and at most {self.box['worst']['ratio']:.3f} over the {searched} "
                      f"({self.box['samples']} samples and {len(self.box['climbs'])} "
                      f"climbs: searched, not proven)")
        if self.yardstick is not None:
            what, cycle = self.yardstick
            saving = 1.0 - s.cycle_s / cycle
            saving = (f", {saving:.1%} below" if saving >= 0.0 else
                      f", {-saving:.1%} above") + f" {what}"
        elif self.saving is None:
            saving = ""
        else:
            saving = (f", {self.saving:.1%} below" if self.saving >= 0.0 else
                      f", {-self.saving:.1%} above") + " the paper's strategy made safe for " \
                                                     "the task's cases"
        if s.crossing_s <= 0.0:
            motion = (f"the z axis's fastest move from rest to rest at {s.z[-1] * 1e3:.3f} mm "
                      f"(every case fits the hole without touching)")
        else:
            motion = (f"approach from rest, meet the chamfer at {s.contact_speed * 1e3:.3f} "
                      f"mm/s, through it in {s.crossing_s * 1e3:.2f} ms, stop at "
                      f"{s.z[-1] * 1e3:.3f} mm")
        return (f"recommended: program recommended.csv: {motion}; cycle {s.cycle_s * 1e3:.2f} "
                f"ms{saving}; every load at most {self.verdict.peaks.max():.3f} of its "
                f"allowable {where}")


def whole_motion(task: InsertionTask, s: Strategy, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The approach from rest at the start height, then the strategy's profile: t from the
    approach's start, z from first contact."""
    ta, za = approach_profile(task.height, s.contact_speed, task.v_max, task.a_max, dt)
    return np.r_[ta, ta[-1] + s.t[1:]], np.r_[za - task.height, s.z[1:]]


def resample(task: InsertionTask, s: Strategy, servo_hz: float) -> Strategy:
    """The strategy's contact profile at a controller's servo rate (linear in between, as the
    controller follows it), ending at the final depth."""
    dt = 1.0 / servo_hz
    t = np.r_[np.arange(0.0, s.t[-1], dt), s.t[-1]]
    return Strategy(f"{s.name} at {servo_hz:g} Hz", t, np.interp(t, s.t, s.z), s.contact_speed,
                    s.approach_s, s.crossing_s)


def paper_cap_search(task: InsertionTask, baseline: Baseline) -> Forked[float]:
    """The search for the paper's strategy's largest safe cap on the fast simulator
    (`strategies.cap_edge`), started in a forked process: one core's work, which the caller's
    can run beside (`recommended_plan(..., cap_search=)`)."""
    return Forked(cap_edge, task, baseline.min_curve, baseline.H, task_stepper(task))


def recommended_plan(task: InsertionTask, baseline: Baseline | None,
                     servo_hz: float | None = None, say: Callable[[str], None] = lambda s: None,
                     reference: bool = True, cap_search: Forked[float] | None = None
                     ) -> Recommendation:
    """The fastest insertion the rule verifies (module docstring). Each part is built on its
    own: where the paper's strategy made safe cannot be (no rigid plan: `baseline` None, or
    no safe cap), the largest safe constant speed starts the optimiser instead; where the
    optimiser finds nothing verified, the fastest safe heuristic is handed out; `parts` says
    which part failed and why. Where no case touches, the z axis's fastest move
    (`untouched_strategy`). InfeasibleError if no part finds a safe plan, or if the servo
    rate's samples break the rule. `reference`: each case's own optimum beside it;
    `cap_search`: the cap's search started already (`paper_cap_search`)."""
    if not task.touching:
        say("every case fits the hole without touching: the z axis's fastest move")
        s = untouched_strategy(task)
        paper = None if baseline is None else stop_and_cross_strategy(task, baseline.min_curve)
        return _handed_out(task, s, task.verdict(s.t, s.z), None, paper, np.inf, servo_hz,
                           UNTOUCHED, {"paper_made_safe": "as published: nothing touches",
                                       "contact_optimum": "not needed: " + UNTOUCHED})
    overloaded = task.overloaded_at_rest()
    if overloaded:
        raise InfeasibleError("no motion can be safe: at rest in the hole the parts already "
                              "press a wall (or turn the peg) with more than the allowable: "
                              + ", ".join(f"case {c.name} at {r:.3g} times it"
                                          for c, r in overloaded))
    parts: dict[str, str] = {}
    paper_safe = cap = None
    if baseline is None:
        parts["paper_made_safe"] = "not built: the rigid plan (its min-curve) is infeasible"
    else:
        say("the paper's strategy made safe: the largest safe cap on the min-curve's speed")
        try:
            edge = cap_search.result() if cap_search is not None else cap_edge(
                task, baseline.min_curve, baseline.H, task_stepper(task))
            paper_safe, cap = largest_safe_cap(task, baseline.min_curve, baseline.H, edge=edge)
            parts["paper_made_safe"] = ("built: safe as published, no cap" if not
                                        np.isfinite(cap) else f"built: capped at "
                                                              f"{cap * 1e3:.4g} mm/s")
        except InfeasibleError as exc:
            parts["paper_made_safe"] = f"failed: {exc}"
    safe = [] if paper_safe is None else [paper_safe]     # verified by the rule
    if paper_safe is None:
        say("the largest safe constant speed, to start the optimiser from")
        try:
            constant = largest_safe_speed(task, stepper=task_stepper(task))
            # the loads follow from the motion after first contact alone: the same crossing
            # after the fastest approach that meets the chamfer at its speed
            v = constant.contact_speed
            safe.append(replace(constant, name=f"full-speed approach, {v * 1e3:.4g} mm/s "
                                               "through the chamfer",
                                approach_s=approach_time(v, task.height, task.v_max,
                                                         task.a_max)))
            parts["constant_speed"] = f"built: {v * 1e3:.4g} mm/s, the optimiser's start"
        except InfeasibleError as exc:
            parts["constant_speed"] = f"failed: {exc}"
    # no safe heuristic: the optimiser may still find a plan from the paper's own profile,
    # which then needs to be made safe by it (the rule judges its answer as any other)
    starts = safe or ([] if baseline is None else
                      [stop_and_cross_strategy(task, baseline.min_curve)])
    if not starts:
        raise InfeasibleError("no safe plan: " + "; ".join(f"{k.replace('_', ' ')}: {v}"
                                                           for k, v in parts.items()))
    say(f"the contact-consistent optimum: {len(task.cases)} cases, SQP from "
        f"{starts[0].name} and smooth shapes")
    optimum = None
    try:
        optimum = contact_optimum(task, starts[0], say=say, reference=reference)
        parts["contact_optimum"] = "built"
    except InfeasibleError as exc:
        parts["contact_optimum"] = f"failed: {exc}"
    if optimum is None and not safe:
        raise InfeasibleError("no safe plan: " + "; ".join(f"{k.replace('_', ' ')}: {v}"
                                                           for k, v in parts.items()))
    # the plan handed out is never slower than a safe heuristic
    found = [(optimum.strategy, optimum.verdict)] if optimum is not None else []
    s, verdict = min(found + [(x, task.verdict(x.t, x.z)) for x in safe],
                     key=lambda f: f[0].cycle_s)
    basis = ("the contact-consistent optimum of the task's cases" if optimum is not None
             and s is optimum.strategy else f"{s.name} (the fastest safe plan found)")
    return _handed_out(task, s, verdict, optimum, paper_safe, cap, servo_hz, basis, parts)


UNTOUCHED = ("every case fits the hole without touching (its misalignment and corner "
             "excursion within the clearance): the z axis's fastest move from the approach "
             "height to the final depth")


def task_stepper(task: InsertionTask) -> ContactStepper:
    return ContactStepper(task.model, task.cases, task.law, task.limits)


def _handed_out(task: InsertionTask, s: Strategy, verdict: Verdict,
                optimum: ContactOptimum | None, paper_safe: Strategy | None, cap: float | None,
                servo_hz: float | None, basis: str, parts: dict) -> Recommendation:
    """The plan as handed out, with the rule's `verdict` on it: resampled at the servo rate
    if asked (and judged again: the controller follows the samples linearly), with its
    approach."""
    planned = s
    if servo_hz is not None:
        s = resample(task, s, servo_hz)
        verdict = task.verdict(s.t, s.z)
    if not verdict.safe:
        raise InfeasibleError(f"--servo-hz {servo_hz:g}: the plan sampled at that rate is "
                              f"{verdict.status}: {verdict.reason}" if servo_hz is not None
                              else f"the plan handed out is {verdict.status}: {verdict.reason}")
    dt = 1.0 / servo_hz if servo_hz else 1e-4
    t, z = whole_motion(task, s, dt)
    return Recommendation(s, verdict, optimum, paper_safe, cap, t, z, servo_hz, basis,
                          parts=parts, planned=planned)


def robust_plan(task: InsertionTask, space: UncertaintySet, baseline: Baseline | None,
                plan: Recommendation, say: Callable[[str], None] = lambda s: None,
                samples: int = SAMPLES) -> tuple[Recommendation, ContactSearch | None,
                                                 RobustPlan | None]:
    """The recommended plan safe over the uncertainty set (module docstring): `plan` (the
    task's cases') where the search finds it safe there, else the robust optimum of the
    exchange (`robust.robust_optimum`). Returns the plan handed out, the set's last search
    against it (None where no point of the set touches) and the exchange (None where it was
    not needed). InfeasibleError if the exchange ends without a plan."""
    deepest = space.deepest(task.cases)
    if deepest.chamfer_end <= 0.0:
        # the deepest point of the set fits the hole (h_c ≤ 0): so does every point, whose
        # chamfer end is no deeper
        box_fits = {"fits_without_touching": True, "over": space.describe(),
                    "ranges": space.summary(),
                    "deepest_point": space.point_of(deepest).tolist(),
                    "deepest_chamfer_end_m": float(deepest.chamfer_end)}
        return replace(plan, box=box_fits), None, None
    # the plan of the task's cases, where the values that bind do not overload it already
    corners, _ = binding_corners(task, space, plan.planned)
    probe = scenario_task(task, corners) if corners else None
    if probe is None or verdict_free_peak(probe, plan.planned) <= 1.0:
        say(f"the uncertainty set against the plan of the task's cases: {samples} samples "
            f"over {space.dims} dimensions and climbs")
        found, judged = safe_over_the_set(task, space, plan.strategy, samples)
        if judged is not None and judged.safe:
            return replace(plan, box=found.summary()), found, None
    robust = robust_optimum(task, space, plan.planned, say, samples=samples)
    say("the yardsticks (the nominal plan played slower, the paper's strategy capped, at the "
        "same points) beside what each uncertainty costs")
    paper = None if baseline is None else (baseline.min_curve, baseline.H)
    with Forked(yardsticks, task, robust, plan.planned, paper) as sticks:
        robust.costs = uncertainty_costs(task, space, robust, say, workers=1)
        robust.yardsticks = sticks.result()
    s, verdict, search = robust.strategy, robust.verdict, robust.search
    basis = ("the contact-consistent optimum over scenarios of the uncertainty set (the "
             "exchange: " + robust.reason + ")")
    # never worse than a yardstick: one faster and safe at the same points, searched and
    # judged as the exchange's plan was, is handed out instead
    for name, label in (("paper_made_safe", "the paper's strategy made safe over the set"),
                        ("nominal_played_slower", "the nominal plan played slower")):
        entry = robust.yardsticks.get(name, {})
        if not entry.get("safe_at_the_points") or entry["cycle_s"] >= s.cycle_s:
            continue
        other = yardstick_strategy(task, robust, plan.planned, paper, name)
        say(f"the yardstick {label} is faster ({other.cycle_s * 1e3:.2f} ms): the set "
            "against it")
        found, judged = safe_over_the_set(task, space, other, samples, robust.scenarios)
        if judged is not None and judged.safe:
            s, search, verdict = other, found, judged
            basis = (f"{label}: faster than the exchange's plan "
                     f"({robust.strategy.cycle_s * 1e3:.2f} ms) and safe over the set")
        else:
            why = (f"{judged.status} by the exact rule: {judged.reason}" if judged is not None
                   else f"the search finds {found.worst_ratio:.3f} of the allowable")
            say(f"  not safe over the set ({why}): the exchange's plan stands")
    planned = s
    if plan.servo_hz is not None:
        s = resample(task, s, plan.servo_hz)
        verdict = scenario_task(task, robust.scenarios).verdict(s.t, s.z)
        if not verdict.safe:
            raise InfeasibleError(f"--servo-hz {plan.servo_hz:g}: the robust plan sampled at "
                                  f"that rate is {verdict.status}: {verdict.reason}")
    dt = 1.0 / plan.servo_hz if plan.servo_hz else 1e-4
    t, z = whole_motion(task, s, dt)
    paper_stick = robust.yardsticks.get("paper_made_safe", {})
    # compared only with a yardstick the exact rule found safe at those points
    yardstick = None if not paper_stick.get("safe_at_the_points") else (
        "the paper's strategy made safe at the same points", paper_stick["cycle_s"])
    handed = Recommendation(s, verdict, robust.optimum, plan.paper_safe, plan.cap, t, z,
                            plan.servo_hz, basis, search.summary(), plan.parts,
                            planned=planned, scenarios=True, yardstick=yardstick)
    return handed, search, robust


def verdict_free_peak(task: InsertionTask, s: Strategy) -> float:
    """The stepper's largest ratio of s over the task's cases (a screen, not a verdict)."""
    rows, later = stepper_loads(task_stepper(task), task, s)
    return float(max(rows.max(), later.max()))
