"""The fastest safe insertion: the contact-consistent minimum-time NLP (`contact_ocp`) solved by
an active-set SQP from several starts, each answer verified by the safety rule, the fastest
verified one handed out.

Starts: the paper's strategy made safe and the largest safe constant speed (each fitted to
the NLP's family of profiles), and smooth shapes over fractions of the former's crossing
time. Each is solved on a coarse family first (STAGES), then on the finer one from there;
starts whose coarse answers coincide (SAME_COARSE) are refined once, since the finer stages
are a function of the coarse answer alone. The starts' coarse solves run two at a time in
forked processes, then each distinct coarse answer's finer stages and the rule's verdict on
its answer (the exact simulation). The spread of the verified answers is reported: an
answer that depended on its start would show as a spread.

A reference beside it: each case's own contact-consistent optimum (the NLP with that case
alone, started from the answer), and their largest. A multi-case plan cannot be faster than
the slowest case alone; the ratio says how much sharing one z(t) between the cases costs.
Both are local optima of a restricted family: neither is a proof that no faster safe
insertion exists.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from models.contact import exact_functions
from models.errors import InfeasibleError
from models.processes import forked_map, process_count
from models.wall_bound import bound_functions
from ocp.contact_plan.contact_ocp import MARGIN, ContactOCP, OCPSolution
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import Strategy

START_FRACTIONS = (0.6, 0.9)   # smooth starts at these fractions of the first start's crossing
AGREE = 0.01                  # verified answers within this of the best: start-independent
STAGES = (4, 6)               # B-spline coefficients per stage: each solved from the last; the
                              # coarse family has fewer local optima, so the starts agree more
SAME_COARSE = 1e-9            # first-stage answers this close (max. norm of the scaled x, whose
                              # entries are of order one) are one coarse optimum: the later
                              # stages are a function of it, so they run once for all its starts


def smoothstep(s: np.ndarray) -> np.ndarray:
    return s * s * (3.0 - 2.0 * s)


@dataclass
class Run:
    """One start's solve and the verdict on its answer."""

    start: str
    start_cycle_s: float
    report: dict
    strategy: Strategy | None
    verdict: Verdict | None

    @property
    def safe(self) -> bool:
        return self.verdict is not None and self.verdict.safe


@dataclass
class ContactOptimum:
    strategy: Strategy
    verdict: Verdict                 # the safety rule's, on the exact simulation
    runs: list[Run]
    solve_s: float
    reference: dict = field(default_factory=dict)   # per case alone
    ocp: ContactOCP | None = field(default=None, repr=False)   # the last stage's NLP

    def add_reference(self, task: InsertionTask, workers: int | None = None,
                      say: Callable[[str], None] = lambda s: None) -> None:
        """Each case's own optimum beside the answer (`case_references`), its time added to
        `solve_s`."""
        began = time.perf_counter()
        self.reference = case_references(task, self.ocp, self.strategy, process_count(workers),
                                         say)
        self.solve_s += time.perf_counter() - began

    @property
    def spread(self) -> float:
        """How far the slowest verified answer lies above the fastest, relative."""
        cycles = [r.strategy.cycle_s for r in self.runs if r.safe]
        return float(max(cycles) / min(cycles) - 1.0)

    def report(self) -> dict:
        return {"method": "direct single shooting through the compiled stepper, SQP (qpOASES) with "
                          "exact first derivatives, load rows as path constraints, the energy "
                          "bound at the chamfer's end as a constraint; every start's answer "
                          "verified (starts that reach the same coarse optimum share its "
                          "refinement and verdict)",
                "crossing_s": float(self.strategy.crossing_s),
                "cycle_s": float(self.strategy.cycle_s),
                "contact_speed_m_s": float(self.strategy.contact_speed),
                "verdict": self.verdict.status,
                "worst_ratio": float(self.verdict.peaks.max()),
                "verified_ratio": {c.case: float(max(c.peak_ratio, c.bound.ratio))
                                   for c in self.verdict.cases},
                "starts": [{"start": r.start, "start_cycle_s": r.start_cycle_s, **r.report}
                           for r in self.runs],
                "spread_of_verified_answers": self.spread,
                "start_independent": self.spread <= AGREE,
                "solve_s": self.solve_s,
                "reference": self.reference}


def fitted_start(ocp: ContactOCP, s: Strategy) -> np.ndarray:
    """x of the NLP's family closest to a strategy's profile through the chamfer."""
    T = s.crossing_s
    keep = s.t <= T * (1 + 1e-12)
    t, z = np.r_[s.t[keep], T], np.r_[s.z[keep], ocp.h]
    return ocp.fit(t, np.minimum(z, ocp.h), T)


def starts_for(ocp: ContactOCP, first: Strategy, others: list[Strategy],
               fractions: tuple[float, ...] = START_FRACTIONS) -> list[tuple[str, np.ndarray]]:
    """The NLP's starts: the given strategies fitted to its family, then smooth shapes over
    `fractions` of the first's crossing."""
    out = [(s.name, fitted_start(ocp, s)) for s in [first, *others]]
    T0 = first.crossing_s
    for f in fractions:
        T = f * T0
        t = np.linspace(0.0, T, 201)
        out.append((f"smoothstep over {T * 1e3:.1f} ms", ocp.fit(t, ocp.h * smoothstep(t / T), T)))
    return out


_WORKER: dict = {}


@dataclass
class Coarse:
    """One start's first stage: its answer on the coarse family (None, with the reason, if
    the solve failed)."""

    start: str
    start_cycle_s: float
    solution: OCPSolution | None
    failure: str = ""


# what a start's solve or verification may fail with, which does not stop the other starts: a
# simulation that gives up (SimulationError is an InfeasibleError) or CasADi's solver errors
START_FAILURES = (InfeasibleError, RuntimeError)


def first_stage(ocps: list[ContactOCP], start: str, x0: np.ndarray) -> Coarse:
    """One start's solve on the first stage's family."""
    return Coarse(start, float(ocps[0].cycle(x0)), ocps[0].solve(x0, start))


def last_stages(ocps: list[ContactOCP], coarse: Coarse
                ) -> tuple[OCPSolution | None, Strategy]:
    """From a first stage's answer, the later stages, each from the last one's answer: their
    solve (iterations and time summed over the stages; None if there is one stage) and the
    final answer."""
    x, total = coarse.solution.x, None
    for k in range(1, len(ocps)):
        x = fitted_start(ocps[k], ocps[k - 1].strategy(x, "stage"))
        solution = ocps[k].solve(x, coarse.start)
        x = solution.x
        if total is not None:
            solution.iterations += total.iterations
            solution.solve_s += total.solve_s
            solution.rounds += total.rounds
        total = solution
    return total, ocps[-1].strategy(x, "contact optimum")


def _first_stage(item: tuple[str, np.ndarray]) -> Coarse:
    """In a worker process, or here; a failure is the start's, recorded with its reason."""
    ocps: list[ContactOCP] = _WORKER["ocps"]
    start, x0 = item
    try:
        return first_stage(ocps, start, x0)
    except START_FAILURES as exc:
        return Coarse(start, float(ocps[0].cycle(x0)), None, failure_reason(exc))


def _last_stages(coarse: Coarse) -> tuple[OCPSolution | None, Strategy, Verdict] | str:
    """The later stages, then the rule on the answer (in a worker process, or here); a
    failure's reason instead if they fail."""
    ocps: list[ContactOCP] = _WORKER["ocps"]
    task = ocps[0].task
    task.workers = _WORKER.get("inner_workers", task.workers)
    try:
        solution, s = last_stages(ocps, coarse)
        return verified(ocps[-1], solution, s, coarse)
    except START_FAILURES as exc:
        return failure_reason(exc)


GAP_RETRIES = 2       # solves again within a margin widened by the gap measured on its answer
GAP_PAD = 2e-3        # of the allowable, beyond the gap measured


def verified(ocp: ContactOCP, solution: OCPSolution | None, s: Strategy, coarse: Coarse
             ) -> tuple[OCPSolution | None, Strategy, Verdict]:
    """The rule's verdict on the later stages' answer (`solution`, None if the first stage
    was the last: `coarse`'s); where it is not safe and the exact simulation finds a case
    higher than the optimiser's own simulation did (`ContactOCP.case_ratios`), the last
    stage solved again from it within a margin widened to that gap, at most
    GAP_RETRIES times: the margin becomes the largest gap measured on the answer (and
    GAP_PAD), not an assumed one; the solution reports the margin it ended with and each
    case's gap."""
    task = ocp.task
    x = (solution or coarse.solution).x
    verdict = task.verdict(s.t, s.z)
    gap = verdict.peaks - ocp.case_ratios(x)
    for _ in range(GAP_RETRIES):
        # a case planned to 1 − margin lands at 1 − margin + its gap: the margin must cover
        # the largest gap; one already wider than that leaves nothing a margin mends
        need = float(gap.max()) + GAP_PAD
        if verdict.safe or need <= ocp.margin or need >= 0.5:
            break
        ocp = replace(ocp, margin=need)
        again = ocp.solve(x, coarse.start)
        if solution is not None:
            again.iterations += solution.iterations
            again.solve_s += solution.solve_s
            again.rounds += solution.rounds
        solution, x = again, again.x
        s = ocp.strategy(x, "contact optimum")
        verdict = task.verdict(s.t, s.z)
        gap = verdict.peaks - ocp.case_ratios(x)
    kept = solution or coarse.solution
    kept.margin = ocp.margin
    kept.gap = {c.name: float(g) for c, g in zip(task.cases, gap)}
    return solution, s, verdict


def failure_reason(exc: BaseException) -> str:
    """A failure's one line: CasADi's several-line errors as their last line."""
    lines = [line.strip() for line in str(exc).splitlines() if line.strip()]
    return lines[-1] if lines else type(exc).__name__


def same_coarse_answers(answers: list[np.ndarray], tol: float = SAME_COARSE) -> list[int]:
    """For each first-stage answer, the index of the first earlier one within `tol` of it
    (itself if there is none): starts that reach the same coarse optimum are refined and
    verified once."""
    kept: list[int] = []
    same: list[int] = []
    for i, x in enumerate(answers):
        j = next((k for k in kept if np.max(np.abs(x - answers[k])) <= tol), None)
        if j is None:
            kept.append(i)
            j = i
        same.append(j)
    return same


def _run(coarse: Coarse, fine: tuple[OCPSolution | None, Strategy, Verdict] | str | None,
         refined_with: str) -> Run:
    """A start's record: its own first stage, the later stages' solve (shared with the
    start `refined_with` if their coarse answers were the same) and the verdict; or where
    its solve failed, why (`fine` is then the reason, or None if its first stage failed)."""
    if coarse.solution is None or isinstance(fine, str):
        why = coarse.failure if coarse.solution is None else fine
        return Run(coarse.start, coarse.start_cycle_s,
                   {"status": f"failed: {why}", "success": False, "refined_with": refined_with,
                    "cycle_s": None, "verdict": None}, None, None)
    last, s, verdict = fine
    own = coarse.solution
    solution = replace(own) if last is None else replace(
        last, start=own.start, iterations=own.iterations + last.iterations,
        solve_s=own.solve_s + last.solve_s, rounds=own.rounds + last.rounds)
    solution.strategy, solution.verdict = s, verdict
    report = {**solution.report(), "first_stage_iterations": own.iterations,
              "first_stage_cycle_s": own.cycle_s, "refined_with": refined_with}
    return Run(coarse.start, coarse.start_cycle_s, report, s, verdict)


def in_parallel(function: Callable, items: list, workers: int) -> list:
    """`function` over `items`, in `workers` forked processes (they inherit `_WORKER`)."""
    if min(process_count(workers), len(items)) > 1:
        bound_functions()     # the verdicts' energy bound and exact simulation, loaded once
        exact_functions()     # for every worker (each worker's first verdict built them: 0.3 s)
    return list(forked_map(function, items, workers))


def contact_optimum(task: InsertionTask, start: Strategy, others: list[Strategy] = (),
                    workers: int | None = None, reference: bool = True,
                    say: Callable[[str], None] = lambda s: None,
                    fractions: tuple[float, ...] = START_FRACTIONS,
                    stages: tuple[int, ...] = STAGES, margin: float = MARGIN) -> ContactOptimum:
    """The module's answer for a task, started from `start` (the paper's strategy made safe),
    the `others` (e.g. the largest safe constant speed) and smooth shapes over `fractions` of
    the start's crossing (none: the given starts alone), on the families of `stages`, within
    `margin` of every allowable. InfeasibleError if no start's answer is verified safe:
    nothing unverified is handed out."""
    began = time.perf_counter()
    workers = process_count(workers)
    longest = max(s.crossing_s for s in [start, *others])
    ocps = [ContactOCP(task, T_max=2.0 * longest, coefficients=K, margin=margin)
            for K in stages]
    ocp = ocps[-1]
    items = starts_for(ocps[0], start, list(others), fractions)
    # the starts share the processes; within one, the exact simulation runs its cases in turn
    _WORKER["ocps"] = ocps
    coarse = in_parallel(_first_stage, items, workers)
    solved = [k for k, c in enumerate(coarse) if c.solution is not None]
    same = dict(zip(solved, (solved[j] for j in
                             same_coarse_answers([coarse[k].solution.x for k in solved]))))
    distinct = sorted(set(same.values()))
    # the distinct answers share the processes; within one, the exact simulation runs its
    # cases in turn (all of them if a single answer is left)
    _WORKER["inner_workers"] = 1 if min(workers, len(distinct)) > 1 else task.workers
    fine = dict(zip(distinct, in_parallel(_last_stages, [coarse[j] for j in distinct],
                                          workers)))
    runs = [_run(c, fine.get(same.get(k)), coarse[same.get(k, k)].start)
            for k, c in enumerate(coarse)]
    for r in runs:
        shared = "" if r.report["refined_with"] == r.start else \
            f" (the coarse optimum of {r.report['refined_with']}, refined once)"
        if r.strategy is None:
            say(f"  from {r.start}: {r.report['status']}")
            continue
        say(f"  from {r.start}: {r.report['status']}, {r.report['iterations']} iterations, "
            f"cycle {r.report['cycle_s'] * 1e3:.2f} ms, {r.verdict.status if r.verdict else '-'}"
            + shared)
    safe = [r for r in runs if r.safe]
    if not safe:
        reasons = "; ".join(f"{r.start}: {r.verdict.status if r.verdict else r.report['status']}"
                            for r in runs)
        raise InfeasibleError(f"contact optimum: no start's answer is verified safe ({reasons})")
    best = min(safe, key=lambda r: r.strategy.cycle_s)
    result = ContactOptimum(best.strategy, best.verdict, runs, time.perf_counter() - began,
                            ocp=ocp)
    if reference:
        result.add_reference(task, workers, say)
    return result


def _solve_alone(item: tuple[int, np.ndarray]) -> dict:
    """Case i alone (in a worker process): its own optimum as the NLP finds it, in the same
    stages, from the answer's profile; from a smooth shape over the answer's crossing only if
    that solve does not end within the margin (at the default task the smooth shape reached
    the same optimum in every case, at twice the iterations)."""
    i, _ = item
    task: InsertionTask = _WORKER["task"]
    alone = InsertionTask(task.model, [task.cases[i]], task.law, task.limits, task.height,
                          task.insertion_depth, task.v_max, task.a_max)
    ocps = [ContactOCP(alone, T_max=_WORKER["T_max"], coefficients=K) for K in STAGES]
    t, z, T = _WORKER["profile"]
    smooth = np.linspace(0.0, T, 201)
    for tried, profile in enumerate(((t, z, T), (smooth, ocps[0].h * smoothstep(smooth / T),
                                                 T)), start=1):
        first = first_stage(ocps, task.cases[i].name, ocps[0].fit(*profile))
        later, _ = last_stages(ocps, first)
        solution = later or first.solution
        x = solution.x
        last = ocps[-1]
        inside = (last.rows(x).max() <= 1.0 - last.margin + 1e-6
                  and np.all(last.energies(x) <= last.allowed * (1 + 1e-6)))
        if solution.success and inside:
            return {"case": task.cases[i].name, "cycle_s": solution.cycle_s,
                    "crossing_s": float(x[-1] * last.T_ref), "starts_tried": tried}
    return {"case": task.cases[i].name, "cycle_s": np.inf, "crossing_s": np.nan,
            "starts_tried": 2}


def case_references(task: InsertionTask, ocp: ContactOCP, s: Strategy, workers: int,
                    say: Callable[[str], None]) -> dict:
    """Each case's own optimum from the answer `s`'s profile, their largest, and the ratio of
    the answer's cycle to it (module docstring)."""
    T = s.crossing_s
    keep = s.t <= T
    _WORKER.update(task=task, T_max=ocp.T_max,
                   profile=(np.r_[s.t[keep], T], np.minimum(np.r_[s.z[keep], ocp.h], ocp.h), T))
    cases = [(i, None) for i, c in enumerate(task.cases) if c.chamfer_end > 0.0]
    alone = in_parallel(_solve_alone, cases, workers)
    # the answer is feasible for each case alone: a case-alone solve that ends slower found
    # a worse local optimum, and the answer bounds that case's optimum instead
    for r in alone:
        r["own_cycle_s"] = float(r["cycle_s"])      # the case-alone solve's own answer
        r["bounded_by_the_answer"] = not r["cycle_s"] <= s.cycle_s
        r["cycle_s"] = float(min(r["cycle_s"], s.cycle_s))
    slowest = max(alone, key=lambda r: r["cycle_s"])
    say(f"  each case alone: slowest {slowest['case']} at {slowest['cycle_s'] * 1e3:.2f} ms")
    return {"what": "each case's own contact-consistent optimum (the same NLP with that case "
                    "alone, a local optimum from the answer's profile, else from a smooth "
                    "shape): "
                    "no multi-case plan is faster than the slowest of them; not a proof of "
                    "optimality",
            "cases": alone, "slowest": slowest["case"],
            "slowest_cycle_s": slowest["cycle_s"],
            "ratio": float(s.cycle_s / slowest["cycle_s"])}
