"""The insertion strategies side by side under the compliant contact, each verified.

From rest at the start height to the end of the crossing, within the z axis's limits, every
case through the contact: the largest safe constant speed, the paper's strategy as published
and made safe, the rigid optimum, and the contact-consistent optimum started from the paper's
strategy made safe. The searches and the optimiser run on the compiled fixed-step simulator;
every strategy reported is verified by the exact simulation (CVODES, nonlinear robot).
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TypeVar

from models.contact import ContactResponse
from models.contact_stepper import ContactStepper
from models.processes import Forked
from ocp.contact_plan.contact_optimum import ContactOptimum, contact_optimum
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.safety import SETTLE_PERIODS, Verdict
from ocp.contact_plan.strategies import (
    Strategy,
    cap_edge,
    capped_speeds,
    constant_speed_strategy,
    largest_safe_cap,
    largest_safe_speed,
    speed_edge,
    stop_and_cross_strategy,
    untouched_strategy,
)
from ocp.rigid_plan.baseline import Baseline
from ocp.rigid_plan.min_time import MinTimeResult

R = TypeVar("R")


@dataclass
class StrategyComparison:
    """The strategies side by side: `summary` in plain numbers (summary.yaml's `cycle`
    section), the strategies themselves and their exact simulations (for the figures)."""

    summary: dict
    strategies: list[Strategy]
    task: InsertionTask
    optimum: ContactOptimum | None   # None where nothing touches

    def responses(self) -> list[tuple[Strategy, list[ContactResponse]]]:
        return [(s, self.task.responses(s.t, s.z)) for s in self.strategies]

    def add_references(self, say=lambda s: None) -> None:
        """Each case's own optimum beside the contact optimum, for a comparison made without
        (`compare_strategies(..., reference=False)`: so that other work can run beside it)."""
        if self.optimum is None:
            return
        self.optimum.add_reference(self.task, say=say)
        self.summary["contact_optimum"] = self.optimum.report()
        self.summary["timing_s"]["contact_optimum_s"] = self.optimum.solve_s


def compare_strategies(task: InsertionTask, b: Baseline, rigid: Callable[[], MinTimeResult],
                       say=lambda s: None, reference: bool = True) -> StrategyComparison:
    """The five strategies of the module docstring, each judged by the safety rule. `rigid`
    gives the rigid optimum: it is called (solved, say), and the paper's strategy as
    published and the rigid optimum are simulated, while the two heuristics' searches run in
    forked processes. `reference`: each case's own optimum beside the contact optimum (else
    `StrategyComparison.add_references` later)."""
    timing: dict[str, float] = {}
    t0 = time.perf_counter()
    stepper = ContactStepper(task.model, task.cases, task.law, task.limits)
    timing["simulator_build_s"] = time.perf_counter() - t0

    say("constant speed and the paper's strategy: the largest safe speed and the largest safe "
        "cap on the min-curve's speed (Brent's method on the fast simulation), side by side")
    t0 = time.perf_counter()
    constant, paper_safe, cap, (paper, unsafe) = safe_heuristics(
        task, b, stepper, lambda: published_strategies(task, b, rigid))
    timing["heuristic_searches_s"] = time.perf_counter() - t0
    if task.touching:
        say(f"contact-consistent optimum: {len(task.cases)} cases in the loop, from the "
            "paper's made safe")
        optimum = contact_optimum(task, paper_safe, [constant], say=say, reference=reference)
        best, report = optimum.strategy, optimum.report()
        timing["contact_optimum_s"] = optimum.solve_s
    else:   # nothing to optimise against: the z axis's own fastest move
        optimum, best = None, untouched_strategy(task)
        report = {"not_needed": "every case fits the hole without touching: the z axis's "
                                "fastest move from the start height to the final depth"}

    say("verification: every strategy through the exact contact, every case, the safety rule")
    t0 = time.perf_counter()
    strategies = [(constant, "constant speed"), (paper, "paper"), (paper_safe, "paper, safe"),
                  (unsafe, "rigid optimum"), (best, "contact optimum")]
    names = [c.name for c in task.cases]
    # the full simulations (the figures and the later peaks), every strategy's cases at once
    simulate_strategies(task, [s for s, _ in strategies])
    rows = [strategy_row(s, task.verdict(s.t, s.z), kind, names) for s, kind in strategies]
    timing["verification_s"] = time.perf_counter() - t0
    paper_cycle = rows[2]["cycle_s"]
    best_heuristic = min(r["cycle_s"] for r in rows[:3] if r["safe"])
    law = task.law
    summary = {
        "assumptions": {
            "start_height_m": task.height,
            "insertion_depth_m": task.insertion_depth,
            "final_depth_m": task.final_depth,
            "z_axis": {"v_max_m_s": task.v_max, "a_max_m_s2": task.a_max},
            "contact": {"stiffness_N_m": law.stiffness, "damping_s_m": law.damping,
                        "friction": law.friction},
            "clearance_m": task.cases[0].clearance,
            "load_mode": task.limits.mode,
            "safety_rule": "every load <= 1.0 of its allowable for ever: simulated until every "
                           "case is below the chamfer, bounded by the energy left in the arm "
                           "after that",
            "settle_horizon_s": task.rule.horizon,
            "settle_horizon": f"{task.rule.horizon * 1e3:.1f} ms ({SETTLE_PERIODS:g} slowest "
                              "periods) simulated after the insertion, as a check that the "
                              "later simulated peaks stay under the bound",
        },
        "strategies": rows,
        "contact_optimum": report,
        "saving_vs_paper_made_safe": float(1.0 - rows[4]["cycle_s"] / paper_cycle),
        "saving_vs_best_safe_heuristic": float(1.0 - rows[4]["cycle_s"] / best_heuristic),
        "timing_s": timing,
    }
    return StrategyComparison(summary, [s for s, _ in strategies], task, optimum)


def published_strategies(task: InsertionTask, b: Baseline, rigid: Callable[[], MinTimeResult]
                         ) -> tuple[Strategy, Strategy]:
    """The paper's strategy as published and the rigid optimum (solved by `rigid`), each
    through its full exact simulation (kept in `task`): neither depends on the heuristics'
    searches, which leave a core idle once the faster of them is done."""
    paper = stop_and_cross_strategy(task, b.min_curve)
    paper.name = "paper, as published (min-curve)"
    unsafe = stop_and_cross_strategy(task, rigid().profile)
    unsafe.name = "rigid optimum (min-time NLP)"
    simulate_strategies(task, [paper, unsafe])
    return paper, unsafe


def simulate_strategies(task: InsertionTask, strategies: list[Strategy]) -> None:
    """The strategies' full exact simulations, their cases sharing the processes at once
    (kept in `task`); a failure names the strategy as well as the case."""
    task.simulate_all([(s.t, s.z) for s in strategies], [s.name for s in strategies],
                      "simulating the strategy {!r} through the exact contact")


def safe_heuristics(task: InsertionTask, b: Baseline, stepper: ContactStepper,
                    meanwhile: Callable[[], R] = lambda: None
                    ) -> tuple[Strategy, Strategy, float, R]:
    """The largest safe constant speed and the paper's strategy made safe (with its cap, m/s):
    both edges searched on the `stepper` side by side (each search is one core's work: the
    cap's in a forked process, the speed's in another while this one runs `meanwhile`), then
    verified here by the exact simulation. Returns both, the cap and what `meanwhile` gave."""
    with Forked(speed_edge, task, stepper) as speed, \
            Forked(cap_edge, task, b.min_curve, b.H, stepper) as cap:
        value = meanwhile()
        speed, cap = speed.result(), cap.result()
    # both edges' full simulations at once: the checks below read their verdicts, and the
    # comparison their later loads
    simulate_strategies(task, [constant_speed_strategy(task, speed),
                               capped_speeds(task, b.min_curve, b.H)(cap)])
    constant = largest_safe_speed(task, edge=speed)
    constant.name = f"constant speed {constant.contact_speed * 1e3:.3f} mm/s"
    paper_safe, cap = largest_safe_cap(task, b.min_curve, b.H, edge=cap)
    paper_safe.name = ("paper, made safe (safe as published)" if cap == float("inf") else
                       f"paper, made safe (crossing capped at {cap * 1e3:.3f} mm/s)")
    return constant, paper_safe, cap, value


def strategy_row(s: Strategy, verdict: Verdict, kind: str, names: list[str]) -> dict:
    return {"strategy": s.name, "kind": kind, "cycle_s": float(s.cycle_s),
            "approach_s": float(s.approach_s), "crossing_s": float(s.crossing_s),
            "insertion_s": float(s.insertion_s),
            "contact_speed_m_s": float(s.contact_speed),
            "peak_ratio": dict(zip(names, (float(c.peak_ratio) for c in verdict.cases))),
            "later_bound_ratio": dict(zip(names, (float(c.bound.ratio) for c in verdict.cases))),
            "later_simulated_peak_ratio": dict(zip(names, (float(c.later_peak_ratio)
                                                            for c in verdict.cases))),
            "worst_ratio": float(verdict.peaks.max()),
            "verdict": verdict.status, "safe": verdict.safe, "reason": verdict.reason}
