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
from dataclasses import dataclass, replace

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
    largest_safe_cap,
    speed_capped,
    stop_and_cross_strategy,
    strategy,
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
    optimum: ContactOptimum
    paper_safe: Strategy             # the paper's strategy made safe, its start
    cap: float                       # that strategy's speed cap, m/s
    t: np.ndarray                    # the whole motion from the approach's start, s
    z: np.ndarray                    # z from first contact (negative during the approach), m
    servo_hz: float | None = None    # the rate it was resampled at, if any
    basis: str = "the contact-consistent optimum of the task's cases"
    box: dict | None = None          # the search over the misalignment box, if searched

    @property
    def zdot(self) -> np.ndarray:
        """ż at each sample: the slope of the chord that leaves it (0 at the end)."""
        return np.r_[np.diff(self.z) / np.diff(self.t), 0.0]

    @property
    def saving(self) -> float:
        """The cycle saved against the paper's strategy made safe, relative."""
        return float(1.0 - self.strategy.cycle_s / self.paper_safe.cycle_s)

    def summary(self) -> dict:
        s = self.strategy
        return {"cycle_s": float(s.cycle_s), "approach_s": float(s.approach_s),
                "crossing_s": float(s.crossing_s), "insertion_s": float(s.insertion_s),
                "contact_speed_m_s": float(s.contact_speed), "verdict": self.verdict.status,
                "worst_ratio": float(self.verdict.peaks.max()),
                "ratio_per_case": {c.case: float(max(c.peak_ratio, c.bound.ratio))
                                   for c in self.verdict.cases},
                "servo_hz": self.servo_hz, "samples": int(len(self.t)),
                "paper_made_safe": {"cycle_s": float(self.paper_safe.cycle_s),
                                    "cap_m_s": float(self.cap)},
                "saving_vs_paper_made_safe": self.saving,
                "basis": self.basis,
                "optimum": self.optimum.report()}

    def instruction(self) -> str:
        """The one line a user acts on."""
        s = self.strategy
        n = len(self.verdict.cases)
        where = f"in the task's {n} case{'' if n == 1 else 's'} (verified)"
        if self.box is not None:
            where += (f", and at most {self.box['worst']['ratio']:.3f} over the misalignment "
                      f"box ({self.box['samples']} samples and {len(self.box['climbs'])} "
                      f"climbs: searched, not proven)")
        saving = (f"{self.saving:.1%} below" if self.saving >= 0.0 else
                  f"{-self.saving:.1%} above")
        return (f"recommended: program recommended.csv: approach from rest, meet the chamfer at "
                f"{s.contact_speed * 1e3:.3f} mm/s, through it in {s.crossing_s * 1e3:.2f} ms, "
                f"stop at {s.z[-1] * 1e3:.3f} mm; cycle {s.cycle_s * 1e3:.2f} ms, "
                f"{saving} the paper's strategy made safe for the task's cases; every load at "
                f"most {self.verdict.peaks.max():.3f} of its allowable {where}")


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
    return Forked(cap_edge, task, baseline.min_curve, baseline.H,
                  ContactStepper(task.model, task.cases, task.law, task.limits))


def recommended_plan(task: InsertionTask, baseline: Baseline, servo_hz: float | None = None,
                     say: Callable[[str], None] = lambda s: None,
                     reference: bool = True, cap_search: Forked[float] | None = None
                     ) -> Recommendation:
    """The fastest insertion the rule verifies (module docstring); InfeasibleError if the
    servo rate's samples break the rule. `reference`: each case's own optimum beside it;
    `cap_search`: the cap's search started already (`paper_cap_search`)."""
    say("the paper's strategy made safe: the largest safe cap on the min-curve's speed")
    edge = cap_search.result() if cap_search is not None else cap_edge(
        task, baseline.min_curve, baseline.H,
        ContactStepper(task.model, task.cases, task.law, task.limits))
    paper_safe, cap = largest_safe_cap(task, baseline.min_curve, baseline.H, edge=edge)
    say(f"the contact-consistent optimum: {len(task.cases)} cases, SQP from the paper's "
        "strategy made safe and smooth shapes")
    optimum = contact_optimum(task, paper_safe, say=say, reference=reference)
    s, verdict = optimum.strategy, optimum.verdict
    if servo_hz is not None:
        s = resample(task, s, servo_hz)
        verdict = task.verdict(s.t, s.z)
        if not verdict.safe:
            raise InfeasibleError(f"--servo-hz {servo_hz:g}: the plan sampled at that rate is "
                                  f"{verdict.status}: {verdict.reason}")
    dt = 1.0 / servo_hz if servo_hz else 1e-4
    t, z = whole_motion(task, s, dt)
    return Recommendation(s, verdict, optimum, paper_safe, cap, t, z, servo_hz)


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
    base = plan.optimum.strategy if plan.optimum is not None else plan.strategy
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
    families = {
        "the plan played slower": (1.0, lambda x: slowed(task, base, x), 1),
        "the paper's strategy made safe, capped lower": (
            plan.cap, lambda x: stop_and_cross_strategy(
                task, speed_capped(baseline.min_curve, x, task.a_max, baseline.H)), -1),
    }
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
    if family == "the plan played slower" and plan.optimum is not None \
            and base is not plan.optimum.strategy:
        origin = f", from the optimiser's other verified answer of {base.cycle_s * 1e3:.2f} ms"
    basis = (f"{family} ({s.name}{origin}) to be safe over the misalignment box; the optimum "
             f"of the task's cases, {plan.strategy.cycle_s * 1e3:.2f} ms, reaches {reaches} "
             f"of the allowable there")
    robust = Recommendation(s, verdict, plan.optimum, plan.paper_safe, plan.cap, t, z,
                            plan.servo_hz, basis, found.summary())
    return robust, found, taken
