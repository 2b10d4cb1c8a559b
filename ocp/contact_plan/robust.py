"""The fastest plan safe for the parts as they are made: the contact-consistent optimum over
scenarios of the uncertainty set (`ocp.problem.uncertainty`), found by an exchange.

Planning against every point of the set at once is a semi-infinite problem. The exchange
replaces the set by finitely many scenarios, plans over them, searches the set for the points
the plan overloads, adds them, and plans again, with the restriction of the right-hand side
(Mitsos 2011, "Global optimization of semi-infinite programs via restriction of the
right-hand side"): each plan keeps a margin below the allowable on its scenarios, widened by
what the search measures between them and the set, and relaxed once a plan is found safe:

1. Scenarios to begin with: each of the task's cases at the corner of the ranges where the
   nominal plan loads it most (each uncertain number at the end that raises that case's
   ratio, one number at a time, by the stepper): the cases at the values that bind; the
   worst of QUICK_SAMPLES Sobol points of the set against the nominal plan (up to ADD,
   separated: the worst points lie inside the box, between the eight cases); and the set's
   deepest point (so the plan crosses every chamfer end). The task's cases at the nominal
   values are not planned over (their corners load them more); the plan is verified on them.
2. The contact-consistent optimum over the scenarios within the margin (`contact_optimum`
   on the coarse family, STAGES; every answer verified by the exact simulation on every
   scenario), started from the last plan (the nominal one, first) played slower until the
   optimiser's own simulation finds it inside the margin: the SQP then begins inside its
   constraints, and needs a tenth of the iterations it takes from outside them.
3. The set searched against it (`robustness.search_contact`: Sobol samples over every
   dimension, climbs from the worst, the worst point through the exact simulation): a light
   search (QUICK_SAMPLES, QUICK_CLIMBS), and where it finds nothing, the full one (SAMPLES,
   REFINE_STARTS), which decides. Beside it, each case at the worst vertex of the ranges a
   local search over the vertices finds (`worst_vertices`: flips of one number at a time
   from the case's binding corner, by the stepper, the exact rule where it finds it safe):
   the samples seldom reach a vertex, and the ranges act together there (measured: a plan
   the search found safe was 1.048 at the vertex of every stiffness high, I2 high, the
   damping low and the fit tight, for case c).
4. Over the allowable: up to ADD points within NEAR of it or over it, separated (the worst,
   the climbs' ends: local maximisers, as local reduction adds them) and the vertices within
   NEAR of it become scenarios; the margin widens by WIDEN of the excess the samples found
   (the plans sat on their scenarios' bounds and the search found the set's worst that far
   above: without it each round's plan found a new worst some 8 % over). Safe with room
   (more than SHRINK_SLACK): the margin relaxes by SHRINK of the room, SHRINKS times; a
   relaxed plan the search finds over the allowable leaves the last safe one standing.

The plan handed out is the fastest the full search found safe. If none is after ROUNDS plans,
the last plan is played slower (`strategies.slowed`) by the worst ratio found until the search
finds nothing, and the summary says so: the exchange always ends with a plan the search finds
safe, or with InfeasibleError.

Each scenario is a case with its own numbers (`UncertaintySet.scenario`): its geometry, its
contact law and its arm. The search samples and climbs: it finds the worst points it can,
it does not prove there are none (the summary says "searched").
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace

import numpy as np

from models.errors import InfeasibleError
from models.processes import forked_map, process_count
from ocp.contact_plan.contact_ocp import MARGIN, ContactOCP
from ocp.contact_plan.contact_optimum import ContactOptimum, contact_optimum, fitted_start
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.robustness import (
    ContactChecker,
    ContactSearch,
    exact_check,
    search_contact,
)
from ocp.contact_plan.safety import Verdict
from ocp.contact_plan.strategies import (
    Strategy,
    capped_speeds,
    edge_of_safety,
    fastest,
    slowed,
)
from ocp.problem.cases import Case
from ocp.problem.misalignments import SAMPLES
from ocp.problem.uncertainty import UncertaintySet, shown
from ocp.rigid_plan.baseline import SampledProfile

ROUNDS = 5                    # plans of the exchange at most
QUICK_SAMPLES = 128           # the rounds' searches (the plan handed out: SAMPLES)
QUICK_CLIMBS = 2
WIDEN = 0.5                   # of the excess found, the next round's margin widens by
SHRINKS = 1                   # rounds that relax the margin of a plan found safe
SHRINK = 0.8                  # of the slack a safe plan leaves, the next margin relaxes by
SHRINK_SLACK = 0.02           # a plan this close to the limit is not relaxed further
ADD = 8                       # points added a round at most
SPACING = 0.15                # apart at least, in the set's unit coordinates
NEAR = 0.03                   # a round adds points within this of the allowable, or over it
MAX_MARGIN = 0.3              # the planning margin is widened to this at most
SLOWEST_START = 8.0           # the optimiser's start is the last plan at most this much slower
STAGES = (4,)                 # the optimiser's families: the coarse one alone (the finer one
                              # took ten times the iterations over many scenarios, and its
                              # plans fitted the scenarios more and the set no better)
SLOWER_STEPS = 3              # after ROUNDS: the last plan played slower this often at most
VERTEX_PASSES = 4             # flips of one number a case's vertex search makes at most
CLIMB_EVALUATIONS = 60        # Nelder–Mead's budget per climb, plus 5 per uncertain number


@dataclass
class RobustPlan:
    """The exchange's answer: the plan, the rule's verdict on every scenario, the last
    search of the set against it, every round."""

    strategy: Strategy
    verdict: Verdict
    search: ContactSearch
    scenarios: list[Case]
    space: UncertaintySet
    optimum: ContactOptimum | None
    rounds: list[dict] = field(default_factory=list)
    converged: bool = True
    reason: str = ""
    solve_s: float = 0.0
    margin: float = MARGIN       # the margin the last plan was planned within
    costs: list[dict] = field(default_factory=list)   # `uncertainty_costs`
    yardsticks: dict = field(default_factory=dict)    # `yardsticks`

    def summary(self) -> dict:
        return {"over": self.space.describe(), "ranges": self.space.summary(),
                "converged": self.converged, "reason": self.reason, "rounds": self.rounds,
                "scenarios": {c.name: self.space.point_of(c).tolist() for c in self.scenarios},
                "dimensions": ["dx_m", "dy_m", "dtheta_rad", *self.space.fields],
                "cycle_s": float(self.strategy.cycle_s), "solve_s": self.solve_s,
                "cost_of_each_uncertainty": self.costs, "yardsticks": self.yardsticks}


def binding_corners(task: InsertionTask, space: UncertaintySet, s: Strategy
                    ) -> tuple[list[Case], np.ndarray]:
    """Each of the task's cases at the corner of the ranges where `s` loads it most: every
    uncertain number at the end (of its two, the others nominal) that gives that case the
    higher ratio by the stepper; a case whose corner is its nominal point left out. Also
    returns the corner that binds the cases together: each number at the end the cases
    choose most, weighted by their ratios there."""
    m = len(space.numbers)
    if not m:
        return [], space.nominal_values
    nominal = [space.point_of(c) for c in task.cases]
    trial = []
    for p in nominal:
        for j, u in enumerate(space.numbers):
            for end in (u.lo, u.hi):
                q = p.copy()
                q[3 + j] = end
                trial.append(q)
    ratio = ContactChecker(task, space, s).peaks(np.array(trial)).ratio.reshape(len(nominal),
                                                                                 m, 2)
    corners, votes = [], np.zeros(m)
    for i, (c, p) in enumerate(zip(task.cases, nominal)):
        q = p.copy()
        for j, u in enumerate(space.numbers):
            high = ratio[i, j, 1] > ratio[i, j, 0]
            q[3 + j] = u.hi if high else u.lo
            votes[j] += (1.0 if high else -1.0) * abs(ratio[i, j, 1] - ratio[i, j, 0])
        if not np.array_equal(q, p):
            corners.append(space.scenario(q, f"{c.name}_corner", "the values that bind it"))
    common = np.array([u.hi if v > 0 else u.lo for u, v in zip(space.numbers, votes)])
    return corners, common


def worst_vertices(task: InsertionTask, space: UncertaintySet, s: Strategy
                   ) -> tuple[list[Case], np.ndarray]:
    """Each of the task's cases at the vertex of the ranges where `s` loads it most, as far
    as a local search over the vertices finds it: from the case's binding corner
    (`binding_corners`, each number's end chosen alone), the flip of one number to its other
    end that raises the stepper's ratio most, while one does, VERTEX_PASSES times at most.
    The numbers act together (a heavier forearm turns a stiffer contact's load into a larger
    one), so the corner chosen one number at a time can lie several flips from the worst
    vertex. Returns the cases and their ratios."""
    corners, _ = binding_corners(task, space, s)
    if not corners:
        return [], np.zeros(0)
    checker = ContactChecker(task, space, s)
    points = np.array([space.point_of(c) for c in corners])
    ratio = checker.peaks(points).ratio
    m = len(space.numbers)
    lo = np.array([u.lo for u in space.numbers])
    hi = np.array([u.hi for u in space.numbers])
    for _ in range(VERTEX_PASSES):
        live = np.flatnonzero(ratio > 0.0)          # a case that touches nothing stays
        if not len(live):
            break
        trial = np.repeat(points[live], m, axis=0).reshape(len(live), m, -1)
        for j in range(m):
            values = trial[:, j, 3 + j]
            trial[:, j, 3 + j] = np.where(values == hi[j], lo[j], hi[j])
        r = checker.peaks(trial.reshape(len(live) * m, -1)).ratio.reshape(len(live), m)
        best = r.argmax(axis=1)
        gain = r[np.arange(len(live)), best] > ratio[live]
        if not gain.any():
            break
        for i, b in zip(live[gain], best[gain]):
            k = int(np.flatnonzero(live == i)[0])
            points[i], ratio[i] = trial[k, b], r[k, b]
    cases = [space.scenario(p, c.name.replace("_corner", "_vertex"), "the vertex that binds it")
             for p, c in zip(points, corners)]
    return cases, ratio


def scenario_task(task: InsertionTask, scenarios: list[Case]) -> InsertionTask:
    return InsertionTask(task.model, scenarios, task.law, task.limits, task.height,
                         task.insertion_depth, task.v_max, task.a_max, task.workers)


def separated(points: np.ndarray, ratio: np.ndarray, space: UncertaintySet, most: int,
              above: float) -> np.ndarray:
    """Up to `most` points over `above`, worst first, each SPACING from those kept before
    (in the set's unit coordinates)."""
    kept: list[np.ndarray] = []
    for k in np.argsort(-ratio):
        if ratio[k] <= above or len(kept) == most:
            break
        if all(np.linalg.norm(space.unit(points[k]) - space.unit(q)) >= SPACING for q in kept):
            kept.append(points[k])
    return np.array(kept).reshape(-1, space.dims)


def first_scenarios(task: InsertionTask, space: UncertaintySet, nominal: Strategy,
                    samples: int, evaluations: int) -> tuple[list[Case], ContactSearch]:
    """The exchange's first scenarios: each case at the values that bind it
    (`binding_corners`); the worst of `samples` Sobol points of the set against the nominal
    plan (up to ADD, separated: regions any plan must be safe in; no climbs: the nominal
    plan overloads it in many places); and the set's deepest point. Returns them and that
    search."""
    corners, _ = binding_corners(task, space, nominal)
    found = search_contact(ContactChecker(task, space, nominal), space, nominal.name,
                           samples, starts=0, evaluations=evaluations, exact=False,
                           lattice_starts=False)
    worst = found.exceeding(ADD, SPACING, 1.0 - NEAR)
    scenarios = corners + space.scenarios(worst, "u0_", "the nominal plan's worst")
    deepest = space.deepest(task.cases)
    if deepest.chamfer_end > max(c.chamfer_end for c in scenarios):
        scenarios.append(deepest)
    return scenarios, found


def feasible_start(planning: InsertionTask, s: Strategy, margin: float = MARGIN,
                   rtol: float = 0.01) -> Strategy:
    """The optimiser's start: s in its family (STAGES[0]'s B-spline, fitted), played slower
    by the least factor (to `rtol`, by bisection: T scaled, the shape kept) at which the
    optimiser's own simulation finds every scenario within 1 − margin of the allowable (its
    rows and energies): the SQP then begins inside its constraints, close to them, and needs
    a fraction of the iterations it takes from outside them."""
    ocp = ContactOCP(planning, T_max=2.0 * SLOWEST_START * s.crossing_s,
                     coefficients=STAGES[0], margin=margin)
    x = fitted_start(ocp, s)

    def inside(f: float) -> bool:
        y = np.r_[x[:-1], x[-1] * f]
        return bool(ocp.rows(y).max() <= 1.0 - margin
                    and np.all(ocp.energy_limits(ocp.energies(y)) <= 0.0))

    if inside(1.0):
        return ocp.strategy(x, s.name)
    lo, hi = 1.0, 2.0
    while not inside(hi):
        lo, hi = hi, 2.0 * hi
        if hi >= SLOWEST_START:
            return ocp.strategy(np.r_[x[:-1], x[-1] * SLOWEST_START],
                                f"{s.name} slowed {SLOWEST_START:g}x")
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if inside(mid) else (mid, hi)
    return ocp.strategy(np.r_[x[:-1], x[-1] * hi], f"{s.name} slowed {hi:.4g}x")


def overloaded_at_rest(task: InsertionTask, space: UncertaintySet) -> str | None:
    """Where parts of the set, at rest in the hole, already press a wall (or turn the peg)
    with more than the allowable, so that no motion is safe over the set: which range's end
    does it (each end alone, the other numbers nominal, or all the ends that raise it
    together) and how far that range would have to shrink (bisected to 1e-3 of it); None
    where no point of the set does."""
    from scipy.optimize import brentq

    if not space.numbers:
        return None
    rule = task.rule

    def worst(values: np.ndarray) -> tuple[float, str]:
        cases = [space.scenario(np.r_[space.point_of(c)[:3], values], c.name, c.label)
                 for c in task.touching]
        ratios = [rule.bound_problem(c).rest_ratio() for c in cases]
        k = int(np.argmax(ratios))
        return float(ratios[k]), cases[k].name

    nominal = space.nominal_values
    r, case = worst(nominal)
    if r > 1.0:
        return (f"even at the nominal values the parts at rest in the hole press a wall with "
                f"{r:.3g} of the allowable (case {case})")
    rising = nominal.copy()
    for j, u in enumerate(space.numbers):
        ends = []
        for end in (u.lo, u.hi):
            values = nominal.copy()
            values[j] = end
            ends.append(worst(values))
        rising[j] = u.hi if ends[1][0] > ends[0][0] else u.lo
        (r, case), end = max(zip(ends, (u.lo, u.hi)), key=lambda e: e[0][0])
        if r > 1.0:
            def excess(v: float, j: int = j) -> float:
                values = nominal.copy()
                values[j] = v
                return worst(values)[0] - 1.0
            edge = brentq(excess, u.nominal, end, xtol=1e-3 * abs(u.hi - u.lo))
            unit, factor, name = shown(u)
            return (f"at {name} {end * factor:.4g}{' ' + unit if unit else ''} the parts at "
                    f"rest in the hole already press a wall with {r:.3g} of the allowable "
                    f"(case {case}), at any speed: the range would have to stop at "
                    f"{edge * factor:.4g}{' ' + unit if unit else ''}")
    r, case = worst(rising)
    if r > 1.0:
        return (f"at the ends of the ranges that raise it together ({space.describe()}) the "
                f"parts at rest in the hole already press a wall with {r:.3g} of the "
                f"allowable (case {case}), at any speed: the ranges must shrink")
    return None


def robust_optimum(task: InsertionTask, space: UncertaintySet, nominal: Strategy,
                   say: Callable[[str], None] = lambda s: None, rounds: int = ROUNDS,
                   samples: int = SAMPLES) -> RobustPlan:
    """The module's exchange for the task's cases over the uncertainty set, from the plan for
    the nominal values (`nominal`, the contact-consistent optimum of the task's cases). The
    plan is verified on the scenarios and on the task's cases."""
    began = time.perf_counter()
    evaluations = CLIMB_EVALUATIONS + 5 * len(space.numbers)
    over = overloaded_at_rest(task, space)
    if over is not None:
        raise InfeasibleError(f"no plan is safe over the uncertainty set: {over}")
    # the nominal plan crosses the nominal chamfer ends: on at its last speed to the set's
    # deepest (a tighter fit ends its chamfer deeper), not on at the z axis's full speed
    deep = scenario_task(task, [*task.cases, space.deepest(task.cases)])
    nominal = slowed(deep, nominal, 1.0)
    say(f"robust plan: the set against the nominal plan ({QUICK_SAMPLES} samples over "
        f"{space.dims} dimensions)")
    scenarios, _ = first_scenarios(task, space, nominal, QUICK_SAMPLES, evaluations)
    plan, margin = nominal, MARGIN
    history: list[dict] = []
    optimum: ContactOptimum | None = None
    best: tuple | None = None          # the fastest plan the full search found safe so far
    reason, last, shrunk = "", None, 0
    for k in range(rounds):
        planning = scenario_task(task, scenarios)
        start = feasible_start(planning, plan, margin)
        say(f"robust plan, round {k + 1}: the contact-consistent optimum over "
            f"{len(scenarios)} scenarios, within {margin:.3f} of every allowable")
        try:
            optimum = contact_optimum(planning, start, reference=False, say=say, fractions=(),
                                      stages=STAGES, margin=margin)
        except InfeasibleError as exc:
            if last is None:
                raise InfeasibleError(f"robust plan: no plan over the {len(scenarios)} "
                                      f"scenarios is verified safe ({exc})") from None
            reason = f"round {k + 1} found no verified plan over its scenarios ({exc})"
            break
        plan = optimum.strategy
        # the rounds' searches sample lighter; a plan found safe is searched in full
        say(f"  the set against it: {QUICK_SAMPLES} samples over {space.dims} dimensions "
            "and climbs")
        last = search_contact(ContactChecker(planning, space, plan), space, plan.name,
                              QUICK_SAMPLES, starts=QUICK_CLIMBS, evaluations=evaluations)
        # the vertices of the ranges, where the samples seldom reach: each case's worst
        vertices, vertex_ratio = worst_vertices(task, space, plan)
        vertex_worst = float(vertex_ratio.max(initial=0.0))
        if vertex_worst <= 1.0 and vertices:         # the exact rule has the last word
            exact = scenario_task(task, vertices).verdict(plan.t, plan.z)
            vertex_worst = max(vertex_worst, float(exact.peaks.max(initial=0.0)),
                               max(c.bound.ratio for c in exact.cases))
        if last.safe and vertex_worst <= 1.0:
            last = search_contact(ContactChecker(planning, space, plan), space, plan.name,
                                  samples, evaluations=evaluations)
        worst = max(last.worst_ratio, last.exact_ratio or 0.0, vertex_worst)
        safe = last.safe and vertex_worst <= 1.0
        history.append({"round": k + 1, "scenarios": len(scenarios), "margin": margin,
                        "cycle_s": float(plan.cycle_s), "worst_ratio": last.worst_ratio,
                        "worst_exact_ratio": last.exact_ratio, "exceed": last.exceed,
                        "samples": int(len(last.samples.ratio)),
                        "worst": last.worst.points[0].tolist(),
                        "worst_vertex_ratio": vertex_worst, "added": []})
        say(f"  round {k + 1}: cycle {plan.cycle_s * 1e3:.2f} ms; the worst point found "
            f"{worst:.3f} of its allowable, {last.exceed} of {len(last.samples.ratio)} "
            f"samples over; the cases' worst vertices at most {vertex_worst:.3f}")
        if safe:
            if best is None or plan.cycle_s < best[0].cycle_s:
                best = (plan, last, planning, margin, vertices)
            slack = 1.0 - worst
            if shrunk == SHRINKS or slack <= SHRINK_SLACK or margin <= MARGIN:
                break
            # safe with room: the restriction relaxed, planned again closer to the limit
            shrunk += 1
            margin = max(MARGIN, margin - SHRINK * slack)
            continue
        if best is not None:                # a relaxed plan over the allowable: the last
            break                           # safe one stands
        points = last.exceeding(ADD, SPACING, 1.0 - NEAR)
        if not len(points):
            points = last.worst.points
        added = space.scenarios(points, f"u{k + 1}_", "the search's worst")
        added += [replace(c, name=f"{c.name}_v{k + 1}") for c, r in zip(vertices, vertex_ratio)
                  if r > 1.0 - NEAR]
        history[-1]["added"] = [c.name for c in added]
        scenarios = scenarios + added
        # the set's worst lies this far above the allowable while the plan sits 1 − margin
        # on its scenarios: the next plan sits further inside by half that (the restriction
        # of the right-hand side; the points added take the rest)
        # (the vertices added are the worst of their neighbourhoods: no widening for them)
        sampled = max(last.worst_ratio, last.exact_ratio or 0.0)
        margin = min(margin + WIDEN * max(sampled - 1.0, 0.0), MAX_MARGIN)
    converged = best is not None
    if converged:
        plan, last, planning, planned_margin, vertices = best
        reason = reason or "the search finds no point over the allowable"
    else:
        reason = reason or (f"the search still finds points over the allowable after "
                            f"{rounds} plans")
        plan, last = _played_slower(planning, space, plan, last, samples, evaluations, say,
                                    history)
        planned_margin = margin
        reason += "; the last plan played slower until the search finds none"
    # the rule on the task's own cases too (the scenarios hold them at other values)
    # and at each case's worst vertex of the ranges (the played-slower plan's found anew)
    if not converged:
        vertices, _ = worst_vertices(task, space, plan)
    planned = {c.name for c in scenarios}
    judged = [*task.cases, *scenarios, *(c for c in vertices if c.name not in planned)]
    verdict = scenario_task(task, judged).verdict(plan.t, plan.z)
    if not verdict.safe:
        raise InfeasibleError(f"robust plan: the plan of the exchange is {verdict.status} on "
                              f"its cases: {verdict.reason}")
    return RobustPlan(plan, verdict, last, judged[len(task.cases):], space, optimum, history,
                      converged,
                      reason, time.perf_counter() - began, margin=planned_margin)


def _played_slower(task: InsertionTask, space: UncertaintySet, s: Strategy,
                   search: ContactSearch, samples: int, evaluations: int,
                   say: Callable[[str], None], history: list[dict]
                   ) -> tuple[Strategy, ContactSearch]:
    """The exchange's last resort: `s` played slower by the worst ratio found (aimed 1 %
    below the allowable), searched again, at most SLOWER_STEPS times."""
    for _ in range(SLOWER_STEPS):
        factor = max(search.worst_ratio, search.exact_ratio or 0.0, 1.0) / 0.99
        s = slowed(task, s, factor)
        verdict = task.verdict(s.t, s.z)
        search = search_contact(ContactChecker(task, space, s), space, s.name, samples,
                                evaluations=evaluations)
        history.append({"round": "played slower", "factor": factor,
                        "cycle_s": float(s.cycle_s), "worst_ratio": search.worst_ratio,
                        "worst_exact_ratio": search.exact_ratio, "exceed": search.exceed})
        say(f"  played {factor:.3f}x slower: cycle {s.cycle_s * 1e3:.2f} ms, worst "
            f"{search.worst_ratio:.3f}")
        if verdict.safe and search.safe:
            return s, search
    raise InfeasibleError(f"robust plan: not safe over the uncertainty set after the exchange "
                          f"and {SLOWER_STEPS} slower steps (worst found "
                          f"{search.worst_ratio:.3f} of the allowable)")


def collapsed(space: UncertaintySet, scenarios: list[Case], field: str) -> list[Case]:
    """The scenarios with one uncertain number at its nominal value (duplicates dropped)."""
    j = space.fields.index(field)
    nominal = space.numbers[j].nominal
    out, seen = [], set()
    for c in scenarios:
        p = space.point_of(c)
        p[3 + j] = nominal
        key = p.tobytes()
        if key not in seen:
            seen.add(key)
            out.append(space.scenario(p, c.name, c.label))
    return out


_COSTS: dict = {}   # what the forked workers of `uncertainty_costs` inherit


def _cost_of(field: str, rtol: float = 0.01) -> float:
    """The robust plan played faster (by bisection on its time scale) until the scenarios,
    with `field` at its nominal value, reach the plan's own level on its scenarios."""
    task, space, robust = _COSTS["task"], _COSTS["space"], _COSTS["robust"]
    scenarios = collapsed(space, robust.scenarios, field)
    planning = scenario_task(task, scenarios)
    planning.workers = 1      # one core each: the numbers share the processes
    limit = _COSTS["level"]

    def within(f: float) -> bool:
        played = slowed(planning, robust.strategy, f)
        return bool(ContactChecker(planning, space, played).peaks_of(scenarios).ratio.max()
                    <= limit)

    lo, hi = FASTEST_PLAY, 1.0
    if within(lo):
        return float(slowed(planning, robust.strategy, lo).cycle_s)
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        lo, hi = (mid, hi) if not within(mid) else (lo, mid)
    return float(slowed(planning, robust.strategy, hi).cycle_s)


FASTEST_PLAY = 0.5   # the cost estimate plays the robust plan at most twice as fast


def uncertainty_costs(task: InsertionTask, space: UncertaintySet, robust: RobustPlan,
                      say: Callable[[str], None] = lambda s: None,
                      workers: int | None = None) -> list[dict]:
    """What each uncertain number costs, at least: the cycle of the robust plan played
    faster (its time scale shrunk, its shape kept) until its scenarios with that number at
    the nominal value reach the level the plan reaches on its own scenarios (both by the
    stepper; a re-plan over them could be faster still, so the saving is a lower bound)."""
    say(f"what each uncertainty costs: the robust plan played faster with each of the "
        f"{len(space.numbers)} ranges at its nominal value")
    # the level the robust plan reaches on its own scenarios, by the same stepper
    planning = scenario_task(task, robust.scenarios)
    level = float(ContactChecker(planning, space, robust.strategy).peaks_of(robust.scenarios)
                  .ratio.max())
    _COSTS.update(task=task, space=space, robust=robust, level=level)
    workers = process_count(workers)
    cycles = list(forked_map(_cost_of, [u.field for u in space.numbers], workers))
    return [{"field": u.field, "cycle_if_nominal_s": T,
             "saving_at_least_s": float(robust.strategy.cycle_s - T)}
            for u, T in zip(space.numbers, cycles)]


YARDSTICK_POINTS = 16   # the worst points of the robust plan's last search the yardsticks face


def yardstick_points(robust: RobustPlan) -> np.ndarray:
    """The points the yardsticks are made safe at: the robust plan's scenarios, the worst
    point, the climbs' ends and the YARDSTICK_POINTS worst samples of its last search."""
    found = robust.search
    order = np.argsort(-found.samples.ratio)[:YARDSTICK_POINTS]
    return np.vstack([[robust.space.point_of(c) for c in robust.scenarios],
                      found.worst.points, [c["to"] for c in found.climbs],
                      found.samples.points[order]])


def yardsticks(task: InsertionTask, robust: RobustPlan, nominal: Strategy,
               paper: tuple[SampledProfile, float] | None, rtol: float = 0.02) -> dict:
    """The plans the robust optimum must beat, made safe at the same points
    (`yardstick_points`, by the stepper) and judged by the exact simulation at the worst of
    them: the nominal plan played slower (the least factor, by bisection), and the paper's
    strategy (full-speed approach, stop, the min-curve; `paper`: its profile and H) with its
    crossing's speed capped (the largest cap, `strategies.edge_of_safety`)."""
    space = robust.space
    points = yardstick_points(robust)
    deep = scenario_task(task, [*task.cases, space.deepest(task.cases)])

    def worst(s: Strategy) -> float:
        return float(ContactChecker(deep, space, s).peaks(points).ratio.max())

    def judged(s: Strategy) -> dict:
        ratio = ContactChecker(deep, space, s).peaks(points)
        k = int(np.argmax(ratio.ratio))
        exact = exact_check(deep, space, ratio.points[k], s)
        return {"plan": s.name, "cycle_s": float(s.cycle_s), "worst_ratio": float(ratio.ratio[k]),
                "worst_exact_ratio": float(exact.peaks[0]), "exact_verdict": exact.status,
                "safe_at_the_points": bool(ratio.ratio[k] <= 1.0 and exact.safe)}

    out = {"points": int(len(points)), "robust": {"cycle_s": float(robust.strategy.cycle_s)}}
    lo, hi = 1.0, 2.0
    while worst(slowed(deep, nominal, hi)) > 1.0 and hi < SLOWEST_START:
        lo, hi = hi, 2.0 * hi
    while hi / lo - 1.0 > rtol:
        mid = np.sqrt(lo * hi)
        lo, hi = (lo, mid) if worst(slowed(deep, nominal, mid)) <= 1.0 else (mid, hi)
    out["nominal_played_slower"] = {"factor": float(hi), **judged(slowed(deep, nominal, hi))}
    if paper is not None:
        profile, H = paper
        family = capped_speeds(deep, profile, H)
        try:
            cap = edge_of_safety(lambda v: worst(family(v)), 1e-4, rtol, "capped", fastest(profile))
            out["paper_made_safe"] = {"cap_m_s": float(cap), **judged(family(cap))}
        except InfeasibleError as exc:
            out["paper_made_safe"] = {"failed": str(exc)}
    return out


def yardstick_strategy(task: InsertionTask, robust: RobustPlan, nominal: Strategy,
                       paper: tuple[SampledProfile, float] | None, name: str) -> Strategy:
    """The plan behind one of `yardsticks`' entries ("nominal_played_slower",
    "paper_made_safe"), rebuilt from its factor or cap."""
    deep = scenario_task(task, [*task.cases, robust.space.deepest(task.cases)])
    entry = robust.yardsticks[name]
    if name == "nominal_played_slower":
        return slowed(deep, nominal, entry["factor"])
    profile, H = paper
    return capped_speeds(deep, profile, H)(entry["cap_m_s"])


def safe_over_the_set(task: InsertionTask, space: UncertaintySet, s: Strategy, samples: int,
                      scenarios: list[Case] = ()) -> tuple[ContactSearch, Verdict | None]:
    """The judgement a plan handed out over the set passes: the full search of the set (which
    must find nothing over the allowable), then the exact rule on the task's cases, the given
    scenarios and each case's worst vertex (None where the search found a point over: not
    judged)."""
    found = search_contact(ContactChecker(task, space, s), space, s.name, samples,
                           evaluations=CLIMB_EVALUATIONS + 5 * len(space.numbers))
    if not found.safe:
        return found, None
    vertices, _ = worst_vertices(task, space, s)
    planned = {c.name for c in scenarios}
    judged = [*task.cases, *scenarios, *(c for c in vertices if c.name not in planned)]
    return found, scenario_task(task, judged).verdict(s.t, s.z)
