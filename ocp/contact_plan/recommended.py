"""The plan the main command hands out: the fastest insertion the safety rule verifies, from
rest at the approach height to rest at the final depth, and its profile as a controller
would follow it.

It is the contact-consistent optimum (`contact_optimum`), started from the paper's strategy
made safe (its crossing speed capped at the largest safe value) and from smooth shapes. Its
whole profile, approach included, is sampled for the controller; resampled at a servo rate
it is judged by the rule again, since the controller follows the samples linearly.

Safe for every part (`robust_plan`): the plan is searched over the whole misalignment box
(`ocp.contact_plan.robustness`). If the optimum of the task's cases is not safe there, the
optimiser's other verified answers (other local optima) are searched too (one safe there is
a candidate as it is), the one whose first slower step is fastest is played slower, and the
paper's strategy made safe is capped lower, each stepped by the worst ratio found until the
search finds nothing over the allowable, and the fastest candidate is handed out instead; if
none gets there, nothing is. The plan's own climbs are skipped where its samples already
decide (over the allowable, and its first slower step slower than another answer's). The
search samples and climbs: it finds the worst points it can, it does not prove there are
none.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from models.contact_stepper import ContactStepper
from models.errors import InfeasibleError, InputError
from models.processes import Forked
from ocp.contact_plan.contact_optimum import ContactOptimum, Run, contact_optimum
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import approach_profile, approach_time
from ocp.contact_plan.robustness import (
    REFINE_EVALUATIONS,
    REFINE_STARTS,
    BoxSamples,
    ContactChecker,
    ContactSearch,
    sample_box,
    search_contact,
)
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import (
    Strategy,
    cap_edge,
    fastest,
    largest_safe_cap,
    largest_safe_speed,
    speed_capped,
    stop_and_cross_strategy,
    strategy,
    untouched_strategy,
)
from ocp.problem.misalignments import SAMPLES, MisalignmentBox, deepest_case, signed
from ocp.problem.task import Task
from ocp.rigid_plan.baseline import Baseline

ROBUST_STEPS = 6      # steps of the cap down at most
ROBUST_MARGIN = 0.01  # each step aims this far below the allowable (the search's worst is a
                      # lower estimate of the box's worst)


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
        where = f"in the task's {n} case{'' if n == 1 else 's'} (verified)"
        if self.box is not None and self.box.get("fits_without_touching"):
            where += ", and 0 over the misalignment box (every point of it fits the hole)"
        elif self.box is not None:
            where += (f", and at most {self.box['worst']['ratio']:.3f} over the misalignment "
                      f"box ({self.box['samples']} samples and {len(self.box['climbs'])} "
                      f"climbs: searched, not proven)")
        if self.saving is None:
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


def slowed(task: InsertionTask, s: Strategy, factor: float) -> Strategy:
    """The strategy's crossing played `factor` (> 1) times slower: z(t / factor) from first
    contact to the chamfer's end, met at ż / factor, then the task's move to the final
    depth; the approach recomputed for the slower contact speed."""
    k = int(np.searchsorted(s.t, s.crossing_s, side="right"))
    v_c = s.contact_speed / factor
    return strategy(task, f"{s.name} slowed {factor:.4g}x", s.t[:k] * factor, s.z[:k], v_c,
                    float(approach_time(v_c, task.height, task.v_max, task.a_max)))


def _step_factor(found: ContactSearch) -> float:
    """How much slower the next step plays: the worst ratio found, aimed ROBUST_MARGIN below
    the allowable (the loads grow about linearly with the speed)."""
    return max(found.worst_ratio, found.exact_ratio or 0.0, 1.0) / (1.0 - ROBUST_MARGIN)


def _first_step(task: InsertionTask, s: Strategy, found: ContactSearch) -> Strategy:
    return slowed(task, s, _step_factor(found))


def _hand_out_last(taken: list[dict]) -> None:
    """Mark the last step taken as the one handed out (and no other)."""
    for step in taken:
        step.pop("handed_out", None)
    taken[-1]["handed_out"] = True


def _other_answers(plan: Recommendation) -> list[Run]:
    """The optimiser's verified answers other than the plan's, one per distinct cycle (1e-6
    relative), fastest first."""
    if plan.optimum is None:
        return []
    kept, out = [plan.optimum.strategy.cycle_s], []
    for r in sorted((r for r in plan.optimum.runs if r.safe), key=lambda r: r.strategy.cycle_s):
        if all(abs(r.strategy.cycle_s / k - 1.0) > 1e-6 for k in kept):
            kept.append(r.strategy.cycle_s)
            out.append(r)
    return out


def robust_plan(task: InsertionTask, problem: Task, baseline: Baseline,
                plan: Recommendation, box: MisalignmentBox, steps: int = ROBUST_STEPS,
                samples: int = SAMPLES, starts: int = REFINE_STARTS,
                evaluations: int = REFINE_EVALUATIONS,
                say: Callable[[str], None] = lambda s: None
                ) -> tuple[Recommendation, ContactSearch, list[dict]]:
    """The recommended plan safe over the misalignment box (module docstring): `plan` if
    the search finds it safe there; else the faster of two slower families, each stepped
    down by the worst ratio its last search found (the loads grow about linearly with the
    speed), at most `steps` times, until the search finds nothing over the allowable and the
    rule verifies it on the task's cases: the plan itself played slower (`slowed`), and the
    paper's strategy made safe with a lower speed cap. Returns the plan handed out, its
    search and every step taken. InfeasibleError if neither family gets there."""
    deepest = deepest_case(problem, task.cases)
    if deepest.chamfer_end <= 0.0:
        # the deepest point of the box fits the hole (h_c ≤ 0): so does every point, whose
        # chamfer end is no deeper (D tan α + z_r(|dθ|) − c tan α grows with each |d|)
        box_fits = {"fits_without_touching": True, "deepest_point": signed(deepest).tolist(),
                    "deepest_chamfer_end_m": float(deepest.chamfer_end)}
        return replace(plan, box=box_fits), None, [
            {"family": "as planned", "plan": plan.strategy.name,
             "cycle_s": float(plan.strategy.cycle_s), "verdict": plan.verdict.status,
             "worst_ratio": 0.0, "exceed": 0, "handed_out": True}]
    if deepest not in task.cases:
        d = signed(deepest)
        raise InputError(f"--robust: the task's cases are all shallower than the box's deepest "
                         f"point ({d[0]:g}, {d[1]:g}, {d[2]:g}) (chamfer end "
                         f"{deepest.chamfer_end * 1e6:.3f} µm): a plan for them speeds up while "
                         f"it is still on the chamfer; add it as a case, or --cases-only")

    def search(s: Strategy, sampled: BoxSamples | None = None) -> ContactSearch:
        """The box against s, or the search that `sampled` began (its checker) finished."""
        checker = sampled.checker if sampled is not None else ContactChecker(task, problem, s)
        return search_contact(checker, box, s.name, samples, starts=starts,
                              evaluations=evaluations, sampled=sampled)

    say(f"the misalignment box against the recommended plan: {samples} Sobol points and "
        f"climbs")
    others = _other_answers(plan)
    sampled = sample_box(ContactChecker(task, problem, plan.strategy), box, plan.strategy.name,
                         samples)
    # a sample already over the allowable rules the plan out as it is; its climbs can only
    # raise its worst ratio, and with it slow its first slower step, so where there are other
    # answers they are searched first and the plan's climbs run only if that step could
    # still be the fastest (the samples' worst bounds it below)
    found: ContactSearch | None = \
        search(plan.strategy, sampled) if sampled.worst_ratio <= 1.0 or not others else None
    taken = [{"family": "as planned", "plan": plan.strategy.name,
              "cycle_s": float(plan.strategy.cycle_s), "verdict": plan.verdict.status,
              "worst_ratio": (sampled if found is None else found).worst_ratio,
              "exceed": sampled.exceed}]
    if found is None:
        taken[0]["searched"] = "samples only (its climbs could not change the plan handed out)"
    elif found.safe:
        taken[0]["handed_out"] = True
        return replace(plan, box=found.summary()), found, taken

    def plan_found() -> ContactSearch:
        """The plan's search, its climbs run on first need."""
        nonlocal found
        if found is None:
            found = search(plan.strategy, sampled)
            taken[0].pop("searched")
            taken[0].update(worst_ratio=found.worst_ratio, exceed=found.exceed)
        return found

    at_least = max(sampled.worst_ratio, 1.0) / (1.0 - ROBUST_MARGIN)   # ≤ its _step_factor
    # slowed from the plan as optimised (not as resampled): each step is resampled anew
    base = plan.planned
    base_found = found
    # the optimiser's other verified answers (other local optima) can be more robust: each is
    # searched too, and the one whose first slower step would be fastest is played slower
    best: tuple[Strategy, Verdict, ContactSearch, str] | None = None
    for run in others:
        other, verdict = run.strategy, run.verdict
        s = other
        if plan.servo_hz is not None:
            s = resample(task, other, plan.servo_hz)
            verdict = task.verdict(s.t, s.z)
            if not verdict.safe:
                continue
        say(f"the misalignment box against another verified answer, cycle "
            f"{s.cycle_s * 1e3:.2f} ms")
        other_found = search(s)
        taken.append({"family": "another verified answer", "plan": s.name,
                      "cycle_s": float(s.cycle_s), "verdict": verdict.status,
                      "worst_ratio": other_found.worst_ratio, "exceed": other_found.exceed})
        if other_found.safe:
            if best is None or s.cycle_s < best[0].cycle_s:
                best = (s, verdict, other_found, "another verified answer")
                _hand_out_last(taken)
            continue
        step = _first_step(task, other, other_found).cycle_s
        if base_found is None:     # the plan's search unfinished: is its bound enough?
            if step < slowed(task, base, at_least).cycle_s:
                base, base_found = other, other_found
                continue
            base_found = plan_found()
        if step < _first_step(task, base, base_found).cycle_s:
            base, base_found = other, other_found
    if base_found is None:
        base_found = plan_found()
    families = {"the plan played slower": (1.0, lambda x: slowed(task, base, x), 1)}
    if plan.paper_safe is not None:
        families["the paper's strategy made safe, capped lower"] = (
            min(plan.cap, fastest(baseline.min_curve)), lambda x: stop_and_cross_strategy(
                task, speed_capped(baseline.min_curve, x, task.a_max, baseline.H)), -1)
    for family, (x, make, sense) in families.items():
        last = base_found if family == "the plan played slower" else found
        if last is None:          # the paper's first step from the plan's worst ratio:
            low = make(x * at_least ** sense)    # as fast as that step can be
            if plan.servo_hz is not None:
                low = resample(task, low, plan.servo_hz)
            if best is not None and low.cycle_s >= best[0].cycle_s:
                continue
            last = plan_found()
        for _ in range(steps):
            x = x * _step_factor(last) ** sense
            s = make(x)
            if plan.servo_hz is not None:
                s = resample(task, s, plan.servo_hz)
            if best is not None and s.cycle_s >= best[0].cycle_s:
                break                  # slower than a plan already safe over the box
            verdict = task.verdict(s.t, s.z)
            say(f"{family}: {s.name}, cycle {s.cycle_s * 1e3:.2f} ms, {verdict.status} in the "
                f"task's cases" + ("; the box against it" if verdict.safe else ""))
            last = search(s) if verdict.safe else last
            taken.append({"family": family, "plan": s.name, "cycle_s": float(s.cycle_s),
                          "verdict": verdict.status, "worst_ratio": last.worst_ratio,
                          "exceed": last.exceed})
            if verdict.safe and last.safe:
                _hand_out_last(taken)
                best = (s, verdict, last, family)
                break
    first = taken[0]["worst_ratio"]
    reaches = f"{first:.3f}" if found is not None else f"at least {first:.3f} (its samples)"
    if best is None:
        raise InfeasibleError(
            f"recommended plan: none found safe over the misalignment box: the optimum of the "
            f"task's cases reaches {reaches} of the allowable there, and neither it played "
            f"slower nor the paper's strategy made safe with a lower cap gets within it in "
            f"{steps} steps")
    s, verdict, found, family = best
    dt = 1.0 / plan.servo_hz if plan.servo_hz else 1e-4
    t, z = whole_motion(task, s, dt)
    origin = ""
    if family == "the plan played slower" and base is not plan.planned:
        origin = f", from the optimiser's other verified answer of {base.cycle_s * 1e3:.2f} ms"
    basis = (f"{family} ({s.name}{origin}) to be safe over the misalignment box; the plan "
             f"of the task's cases, {plan.strategy.cycle_s * 1e3:.2f} ms, reaches {reaches} "
             f"of the allowable there")
    robust = Recommendation(s, verdict, plan.optimum, plan.paper_safe, plan.cap, t, z,
                            plan.servo_hz, basis, found.summary(), plan.parts)
    return robust, found, taken
