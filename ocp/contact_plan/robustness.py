"""A strategy against the whole misalignment box in the compliant contact: the worst point
found by sampling and local climbs, and plans robust to the box by exchange.

Every point of the box is judged as one more case of the strategy's task, by the safety
rule's two numbers: the largest simulated load / allowable from first contact until the
strategy is below the chamfer of every point (the deeper of the task's deepest case and the
box's corner; the same instant for every point: the task's `crossing_s` when its cases hold
the corner), and the bound on every later load from the energy left in the arm then
(`models.wall_bound`); its ratio is the larger. The search:

1. Sobol points of the box (`ocp.problem.misalignments`), with the task's own cases and the
   box's lattice (corners, edge mid-points, face centres: the worst points found lay on or
   near the box's faces), through
   the compiled stepper (`models.contact_stepper`) in stacks of CHUNK cases (one compiled
   library for every stack), and the energy bound of each;
2. Nelder–Mead on −ratio within the box from the worst few samples and from the worst of
   the task's cases and the lattice (the contact is continuous across a sign change, so the
   climb is not confined to an orthant);
3. the worst point found through the exact simulation (CVODES, the nonlinear robot), with
   the deepest case beside it so that the rule's instant is the search's.

The exchange method plans with a cheap strategy on the cases, searches the box, adds the
worst point as a case if it is not safe, and plans again.
"""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import minimize

from models.contact_stepper import STEPS, ContactStepper, row_names, stepper_run
from models.processes import forked_map, process_count
from models.scara import arm_of
from models.wall_bound import WallBoundProblem, bound_functions
from models.wall_bound import bounds as wall_bounds
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.safety import Verdict, hand_compliance
from ocp.contact_plan.strategies import Strategy
from ocp.problem.cases import Case
from ocp.problem.misalignments import SAMPLES, SEED, sobol_points
from ocp.problem.uncertainty import UncertaintySet

CHUNK = 32          # cases per stacked run of the stepper (compiled once, 2.5 s; 256 at once
                    # take 24 s to compile); the stacks share the task's worker processes
REFINE_STARTS = 3   # the worst samples the local search climbs from
REFINE_EVALUATIONS = 60   # Nelder–Mead's budget per start
BOUND_PRECISION = 1e-3    # the energy bound's bracket (`WallBound.bound`): an upper bound at
                          # any precision; 1e-3 raises it by up to 8.3e-4 of the allowable


@dataclass
class Peaks:
    """Per point of the box: the largest simulated load / allowable per load row until the
    strategy is in the hole, the energy then, and the bound on every later load."""

    points: np.ndarray    # (n, dims) points of the set: signed misalignments, then values
    rows: np.ndarray      # (n, ROWS)
    energy: np.ndarray    # (n,), J
    bound: np.ndarray     # (n,) later bound / allowable

    @property
    def peak(self) -> np.ndarray:
        return self.rows.max(axis=1)

    @property
    def ratio(self) -> np.ndarray:
        """The safety rule's number: ≤ 1 safe."""
        return np.maximum(self.peak, self.bound)

    def take(self, pick) -> Peaks:
        return Peaks(self.points[pick], self.rows[pick], self.energy[pick], self.bound[pick])


class ContactChecker:
    """One strategy of an insertion task against any points of an uncertainty set (each
    point simulated with its own numbers: `UncertaintySet.scenario`). `bounds`: False
    leaves the later bound out (the ratio is then the simulated peak alone: for tests and
    quick looks, not for a verdict)."""

    def __init__(self, task: InsertionTask, space: UncertaintySet, strategy: Strategy,
                 chunk: int = CHUNK, bounds: bool = True):
        self.task, self.space, self.strategy, self.chunk = task, space, strategy, chunk
        self.bounds = bounds
        self.deepest = space.deepest(task.cases)
        self.end = float(strategy.crossing_s) if \
            self.deepest.chamfer_end <= task.chamfer_end else \
            task.crossing_time(strategy.t, strategy.z, self.deepest.chamfer_end)
        self.warm: dict | None = None   # within a climb: the last point's bound, a start
        self.evaluations = 0

    def z(self, t: np.ndarray) -> np.ndarray:
        return np.interp(t, self.strategy.t, self.strategy.z)

    def bound_ratios(self, cases: list[Case], energy: np.ndarray,
                     warm: list[dict] | None = None) -> np.ndarray:
        """Each case's later bound / allowable at its energy in the hole (all in one batch;
        `warm`: each case's warm start from its climb's last point, see `climb`)."""
        rule, model = self.task.rule, self.task.model
        problems = [WallBoundProblem(c, rule.law, hand_compliance(arm_of(c, model)), rule.limits,
                                     model.robot.gripper_compliance) for c in cases]
        if warm is None and len(cases) == 1 and self.warm is not None:
            warm = [self.warm]                       # a single climb's (`climb`)
        return np.array([b.ratio for b in wall_bounds(problems, energy, precision=BOUND_PRECISION,
                                                      warm=warm)])

    def _stack(self, cases: list[Case], size: int, bounds: bool,
               warm: list[dict] | None = None) -> tuple[np.ndarray, ...]:
        """One stack through the stepper (padded to `size` by repeating its last case) and
        each case's later bound (0 if not `bounds`)."""
        padded = cases + [cases[-1]] * (size - len(cases))
        stepper = ContactStepper(self.task.model, padded, self.task.law, self.task.limits)
        rows, energy = stepper.row_peaks(self.z, self.end)
        rows, energy = rows[:len(cases)], energy[:len(cases)]
        bound = self.bound_ratios(cases, energy, warm) if bounds else np.zeros(len(cases))
        return rows, energy, bound

    def peaks_of(self, cases: list[Case], bounds: bool | None = None) -> Peaks:
        """The cases through the stepper in stacks of `chunk`, and each one's later bound;
        the stacks in the task's worker processes (forked) when there are several."""
        bounds = self.bounds if bounds is None else bounds
        n = len(cases)
        size = min(self.chunk, n)
        stacks = [cases[lo:lo + size] for lo in range(0, n, size)]
        stepper_run(size, STEPS)          # compiled (or loaded) once, before any fork
        if bounds:
            bound_functions()
        _WORKER["checker"] = self
        parts = list(forked_map(_stack_in_worker, [(part, size, bounds) for part in stacks],
                                self.task.workers))
        rows, energy, bound = (np.concatenate([p[j] for p in parts]) for j in range(3))
        self.evaluations += n
        return Peaks(np.array([self.space.point_of(c) for c in cases]), rows, energy, bound)

    def peaks(self, points: np.ndarray, bounds: bool | None = None) -> Peaks:
        """`peaks_of` the points' cases; the aligned point (0, 0, 0) touches nothing: 0."""
        points = np.atleast_2d(np.asarray(points, float))
        moved = np.any(points[:, :3] != 0.0, axis=1)
        out = Peaks(points.copy(), np.zeros((len(points), len(row_names(self.task.limits.mode)))),
                    np.zeros(len(points)), np.zeros(len(points)))
        if moved.any():
            got = self.peaks_of(self.space.scenarios(points[moved]), bounds)
            out.rows[moved], out.energy[moved], out.bound[moved] = got.rows, got.energy, got.bound
        return out

    def ratio(self, point: np.ndarray) -> float:
        """The safety rule's number for one point (a stack of one)."""
        return float(self.peaks(np.asarray(point, float)[None]).ratio[0])

    def ratios(self, points: np.ndarray, warm: list[dict]) -> np.ndarray:
        """The safety rule's number for each point, in one stack here, each point's bound
        warm-started from `warm` (its climb's; `climbs_together`): each number is the one
        the point has alone with that warm start (the stack's cases and the bound's
        subproblems only share the calls)."""
        points = np.atleast_2d(np.asarray(points, float))
        out = np.zeros(len(points))        # the aligned point touches nothing
        moved = np.flatnonzero(np.any(points[:, :3] != 0.0, axis=1))
        if len(moved):
            rows, _, bound = self._stack(self.space.scenarios(points[moved]), len(moved),
                                         self.bounds, [warm[k] for k in moved])
            out[moved] = np.maximum(rows.max(axis=1), bound)
        self.evaluations += len(moved)
        return out


_WORKER: dict = {}   # what forked workers inherit


def _stack_in_worker(job: tuple[list[Case], int, bool]) -> tuple[np.ndarray, ...]:
    return _WORKER["checker"]._stack(*job)


@dataclass
class ContactSearch:
    """The uncertainty set (`box`: the misalignment box alone where nothing else is
    uncertain) searched against one strategy."""

    plan: str
    box: UncertaintySet
    rows: tuple[str, ...]        # the load rows' names
    samples: Peaks
    cases: Peaks                 # the task's own cases, through the same stacked runs
    case_names: list[str]
    worst: Peaks                 # the worst point found (one row)
    climbs: list[dict] = field(default_factory=list)
    verdict: Verdict | None = None   # the exact simulation's, of the worst point
    evaluations: int = 0

    @property
    def exceed(self) -> int:
        return int(np.sum(self.samples.ratio > 1.0))

    @property
    def worst_ratio(self) -> float:
        return float(self.worst.ratio[0])

    @property
    def exact_ratio(self) -> float | None:
        """The worst point's ratio by the exact simulation (the rule's), if checked."""
        if self.verdict is None:
            return None
        return float(self.verdict.peaks[0])

    @property
    def safe(self) -> bool:
        """No sample, no climb and the exact check of the worst exceed the allowable."""
        exact = self.exact_ratio
        return self.worst_ratio <= 1.0 and (exact is None or exact <= 1.0)

    def exceeding(self, most: int, spacing: float = 0.1, above: float = 1.0) -> np.ndarray:
        """Up to `most` points found over `above` of the allowable, worst first: the worst
        point (the exact simulation's ratio if it was checked, when higher), the climbs' ends
        and the samples, each at least `spacing` from those kept before it (in the set's unit
        coordinates), so that one round of an exchange can cover several exposed regions."""
        worst = max(self.worst_ratio, self.exact_ratio or 0.0)
        found = [(worst, self.worst.points[0])]
        found += [(c["ratio"], np.asarray(c["to"])) for c in self.climbs]
        found += list(zip(self.samples.ratio, self.samples.points))
        kept: list[np.ndarray] = []
        for ratio, p in sorted(found, key=lambda f: -f[0]):
            if ratio <= above or len(kept) == most:
                break
            if all(np.linalg.norm(self.box.unit(p) - self.box.unit(k)) >= spacing for k in kept):
                kept.append(p)
        return np.array(kept).reshape(-1, self.box.dims)

    def percentiles(self) -> dict[str, float]:
        """Where each of the task's cases stands among the samples: the share of samples
        whose ratio is at most the case's, %."""
        s = self.samples.ratio
        return {n: float(100.0 * np.mean(s <= r)) for n, r in zip(self.case_names, self.cases.ratio)}

    def summary(self) -> dict:
        w = self.worst
        v = self.verdict
        exact = None
        if v is not None:
            c = v.cases[0]
            exact = {"status": c.status, "peak_ratio": c.peak_ratio, "peak_load": c.peak_load,
                     "peak_time_s": c.peak_time, "later_bound_ratio": c.bound.ratio}
        s = self.samples.ratio
        return {
            "plan": self.plan,
            "box": {"d_m": self.box.box.d, "dtheta_rad": self.box.box.dtheta,
                    "every_sign": not self.box.positive},
            "over": self.box.describe(), "ranges": self.box.summary(),
            "samples": len(s), "exceed": self.exceed,
            "ratio_quantiles": {q: float(np.quantile(s, p)) for q, p in
                                (("min", 0.0), ("median", 0.5), ("p90", 0.9), ("max", 1.0))},
            "worst": {"dx_m": float(w.points[0, 0]), "dy_m": float(w.points[0, 1]),
                      "dtheta_rad": float(w.points[0, 2]), "ratio": self.worst_ratio,
                      "values": self.box.values(w.points[0]),
                      "simulated_peak_ratio": float(w.peak[0]),
                      "later_bound_ratio": float(w.bound[0]),
                      "peak_per_load": dict(zip(self.rows, map(float, w.rows[0]))),
                      "exact": exact},
            "cases": {n: {"ratio": float(r), "percentile": p} for n, r, p in
                      zip(self.case_names, self.cases.ratio, self.percentiles().values())},
            "climbs": self.climbs,
            "safe": self.safe,
            "stepper_cases_simulated": self.evaluations,
        }


def climb(checker: ContactChecker, box: UncertaintySet, start: np.ndarray,
          evaluations: int, ratio: Callable[[np.ndarray], float] | None = None
          ) -> tuple[np.ndarray, float, int]:
    """Bounded Nelder–Mead on −ratio from `start`, in the box's unit coordinates; the best
    point seen, its value, the evaluations spent. Each point's energy bound starts from the
    last point's of the same climb (nearby: a few Newton steps instead of a solve from the
    rest), so a climb's numbers depend on its own path only. `ratio`: the point's number
    (default: the checker's, warm-started on `checker.warm`)."""
    if ratio is None:
        checker.warm = {}
        ratio = checker.ratio
    seen: list[tuple[float, np.ndarray]] = []

    def f(u: np.ndarray) -> float:
        p = box.scaled(np.clip(u, 0.0, 1.0))
        value = ratio(p)
        seen.append((value, p))
        return -value

    u0 = box.unit(start)
    n = len(u0)
    simplex = [u0] + [np.where(np.arange(n) == j, u0[j] + (0.1 if u0[j] <= 0.9 else -0.1), u0)
                      for j in range(n)]
    try:
        minimize(f, u0, method="Nelder-Mead", bounds=[(0.0, 1.0)] * n,
                 options={"maxfev": evaluations, "xatol": 1e-3, "fatol": 1e-4,
                          "initial_simplex": np.array(simplex)})
    finally:
        checker.warm = None
    value, point = max(seen, key=lambda s: s[0])
    return point, value, len(seen)


def climbs_together(checker: ContactChecker, box: UncertaintySet, starts: np.ndarray,
                    evaluations: int) -> list[tuple[np.ndarray, float, int]]:
    """`climb` from each start, the climbs side by side: each runs in a thread, and every
    round the points all live climbs ask for are judged in one stack (`ContactChecker.ratios`,
    each with its own climb's warm start), which costs little more than one point's bound.
    Each climb's path and numbers are the ones it has alone."""
    n = len(starts)
    warm: list[dict] = [{} for _ in range(n)]
    asked: dict[int, np.ndarray] = {}
    answered: dict[int, float] = {}
    live = set(range(n))
    results: list = [None] * n
    failed: list[BaseException] = []
    turn = threading.Condition()

    def ratio_of(k: int) -> Callable[[np.ndarray], float]:
        def ratio(p: np.ndarray) -> float:
            with turn:
                asked[k] = p
                turn.notify_all()
                turn.wait_for(lambda: k in answered or bool(failed))
                if failed:
                    raise RuntimeError("another climb's evaluation failed")
                return answered.pop(k)
        return ratio

    def run(k: int) -> None:
        try:
            results[k] = climb(checker, box, starts[k], evaluations, ratio_of(k))
        except BaseException as exc:  # noqa: BLE001 - raised again by the caller's thread
            with turn:
                failed.append(exc)
        finally:
            with turn:
                live.discard(k)
                turn.notify_all()

    threads = [threading.Thread(target=run, args=(k,), daemon=True) for k in range(n)]
    for t in threads:
        t.start()
    try:
        while True:
            with turn:
                turn.wait_for(lambda: failed or live <= set(asked))
                if failed or not live:
                    break
                batch = sorted(asked)
                points = np.array([asked.pop(k) for k in batch])
            values = checker.ratios(points, [warm[k] for k in batch])
            with turn:
                answered.update(zip(batch, map(float, values)))
                turn.notify_all()
    except BaseException as exc:
        with turn:
            failed.append(exc)
            turn.notify_all()
        raise
    finally:
        for t in threads:
            t.join()
    if failed:
        raise failed[0]
    return results


def climbs_from(checker: ContactChecker, box: UncertaintySet, starts: np.ndarray,
                evaluations: int) -> list[tuple[np.ndarray, float, int]]:
    """`climb` on the checker's ratio from each start: the starts shared round-robin among
    the task's worker processes (forked), each worker's climbs side by side
    (`climbs_together`)."""
    if not len(starts):
        return []
    workers = min(process_count(checker.task.workers), len(starts))
    for size in range(1, -(-len(starts) // workers) + 1):
        stepper_run(size, STEPS)          # the stacks a worker's climbs make, and the bound,
    bound_functions()                     # loaded before any fork
    groups = [list(range(j, len(starts), workers)) for j in range(workers)]
    if workers <= 1:
        return climbs_together(checker, box, np.asarray(starts), evaluations)
    _WORKER["checker"], _WORKER["box"] = checker, box
    parts = list(forked_map(_climbs_in_worker, [(np.asarray(starts)[g], evaluations)
                                                for g in groups], workers))
    found: list = [None] * len(starts)
    for g, part in zip(groups, parts):
        for k, f in zip(g, part):
            found[k] = f
    checker.evaluations += sum(f[2] for f in found)   # the workers' counts are their own
    return found


def _climbs_in_worker(job: tuple[np.ndarray, int]) -> list[tuple[np.ndarray, float, int]]:
    return climbs_together(_WORKER["checker"], _WORKER["box"], *job)


@dataclass
class BoxSamples:
    """The first step of a search: the task's cases, the samples and the box's lattice
    through the stepper, against one strategy (`search_contact` goes on from here)."""

    checker: ContactChecker
    box: UncertaintySet
    plan: str
    stacked: Peaks               # the cases, then the samples, then the lattice points
    n_cases: int
    n_samples: int

    @property
    def worst_ratio(self) -> float:
        """The worst of every point judged so far: a lower bound of the search's worst."""
        return float(self.stacked.ratio.max())

    @property
    def own(self) -> Peaks:
        return self.stacked.take(slice(0, self.n_cases))

    @property
    def drawn(self) -> Peaks:
        """The samples alone."""
        return self.stacked.take(slice(self.n_cases, self.n_cases + self.n_samples))

    @property
    def exceed(self) -> int:
        """Samples over the allowable (`ContactSearch.exceed`: the climbs add none)."""
        return int(np.sum(self.drawn.ratio > 1.0))


def sample_box(checker: ContactChecker, box: UncertaintySet, plan: str = "",
               samples: int = SAMPLES, seed: int = SEED, points: np.ndarray | None = None,
               lattice_starts: bool = True) -> BoxSamples:
    """Step 1 of the module docstring (`points` instead of the Sobol ones, if given;
    `lattice_starts`: the box's 26 lattice points too, not counted among the samples)."""
    task = checker.task
    pts = sobol_points(box, samples, seed) if points is None else np.atleast_2d(points)
    lattice = box.lattice() if lattice_starts else np.zeros((0, box.dims))
    stacked = checker.peaks(np.vstack([[box.point_of(c) for c in task.cases], pts, lattice]))
    return BoxSamples(checker, box, plan, stacked, len(task.cases), len(pts))


def search_contact(checker: ContactChecker, box: UncertaintySet, plan: str = "",
                   samples: int = SAMPLES, seed: int = SEED, starts: int = REFINE_STARTS,
                   evaluations: int = REFINE_EVALUATIONS, exact: bool = True,
                   points: np.ndarray | None = None, lattice_starts: bool = True,
                   sampled: BoxSamples | None = None) -> ContactSearch:
    """Steps 1–3 of the module docstring (`points` instead of the Sobol ones, if given;
    `exact`: the final check by the exact simulation; `lattice_starts`: the box's 26 lattice
    points are evaluated too, and the worst of them and the task's cases starts one more
    climb; they are not counted among the samples). `sampled`: step 1 done already
    (`sample_box`, its checker, box and points are used)."""
    if sampled is None:
        sampled = sample_box(checker, box, plan, samples, seed, points, lattice_starts)
    checker, box, stacked = sampled.checker, sampled.box, sampled.stacked
    task = checker.task
    n, m = sampled.n_cases, sampled.n_samples
    own, drawn = sampled.own, sampled.drawn
    # climbs start from the `starts` worst samples and from the worst of the task's cases and
    # the box's lattice of corners, edge mid-points and face centres
    k = int(np.argmax(stacked.ratio))
    worst = stacked.take([k])
    others = np.r_[np.arange(n), np.arange(n + m, len(stacked.ratio))]
    chosen = list(n + np.argsort(-drawn.ratio)[:starts])
    if starts and len(others):
        chosen.append(int(others[np.argmax(stacked.ratio[others])]))
    climbs = []
    for k, (p, v, spent) in zip(chosen, climbs_from(checker, box, stacked.points[chosen],
                                                    evaluations)):
        climbs.append({"from": stacked.points[k].tolist(),
                       "from_ratio": float(stacked.ratio[k]), "to": p.tolist(), "ratio": v,
                       "evaluations": spent})
        if v > worst.ratio[0]:
            worst = checker.peaks(p[None])
    verdict = exact_check(task, box, worst.points[0], checker.strategy) if exact else None
    return ContactSearch(sampled.plan, box, row_names(task.limits.mode), drawn, own,
                         [c.name for c in task.cases], worst, climbs, verdict,
                         checker.evaluations)


def exact_check(task: InsertionTask, space: UncertaintySet, point: np.ndarray, s: Strategy
                ) -> Verdict:
    """The safety rule on the exact simulation for one point of the set, beside the deepest
    case (`UncertaintySet.deepest`: 'in the hole' is the search's instant); the point's
    verdict first."""
    deepest = space.deepest(task.cases)
    pair = InsertionTask(task.model, [space.scenario(point, "worst"), deepest],
                         task.law, task.limits, task.height, task.insertion_depth, task.v_max,
                         task.a_max, task.workers)
    return pair.verdict(s.t, s.z)


@dataclass
class ContactExchange:
    rounds: list[dict]
    converged: bool
    reason: str
    cases: list[Case]
    strategy: Strategy
    verdict: Verdict             # the final strategy on every case of the final list (exact)

    def summary(self) -> dict:
        first, last = self.rounds[0], self.rounds[-1]
        return {"converged": self.converged, "reason": self.reason, "rounds": self.rounds,
                "added": [r["added"] for r in self.rounds if r["added"]],
                "cycle_eight_s": first["cycle_s"], "cycle_robust_s": last["cycle_s"],
                "cost": last["cycle_s"] / first["cycle_s"] - 1.0,
                "final_verdict_on_its_cases": self.verdict.status}


def robust_strategy(model, problem, cases: list[Case],
                    plan: Callable[[InsertionTask, ContactStepper], Strategy],
                    box: UncertaintySet, rounds: int = 3, samples: int = SAMPLES,
                    seed: int = SEED, starts: int = REFINE_STARTS,
                    evaluations: int = REFINE_EVALUATIONS, say=lambda s: None,
                    first: tuple[Strategy, ContactSearch] | None = None,
                    added: int = 1) -> ContactExchange:
    """The exchange method with a strategy `plan(task, stepper)` (e.g. the paper's made safe
    by `strategies.largest_safe_cap`): plan on the cases, search the box, add the worst point
    (up to `added` points over the allowable, `ContactSearch.exceeding`) as cases while it is
    not safe, at most `rounds` plans. Every plan is verified on its cases by the exact
    simulation (the strategies' own `verified_edge`). `first`: the plan on the cases and its
    search, if already done."""
    cases = list(cases)
    history: list[dict] = []
    converged, reason = False, ""
    for k in range(rounds):
        task = InsertionTask.of(model, problem, cases)
        if k == 0 and first is not None:
            s, search = first
        else:
            s = plan(task, ContactStepper(model, cases, task.law, task.limits))
            search = search_contact(ContactChecker(task, box, s), box, s.name, samples,
                                    seed, starts, evaluations)
        entry = {"round": k + 1, "cases": [c.name for c in cases], "strategy": s.name,
                 "cycle_s": float(s.cycle_s), "crossing_s": float(s.crossing_s),
                 "worst": search.worst.points[0].tolist(), "worst_ratio": search.worst_ratio,
                 "worst_exact_ratio": search.exact_ratio, "exceed": search.exceed,
                 "added": None}
        history.append(entry)
        say(f"round {k + 1}: {len(cases)} cases, cycle {s.cycle_s * 1e3:.3f} ms, worst ratio "
            f"{search.worst_ratio:.3f} (exact {search.exact_ratio:.3f}), {search.exceed} of "
            f"{samples} samples exceed")
        if search.safe:
            converged, reason = True, "the worst point found is within the allowable"
            break
        if k + 1 == rounds:
            reason = f"stopped after {rounds} plans with an unsafe point left"
            break
        points = search.exceeding(added)
        if not len(points):            # the exact check alone found the worst unsafe
            points = search.worst.points
        suffix = "abcdefghijklmnopqrstuvwxyz" if len(points) > 1 else [""]
        new = [box.scenario(p, name=f"x{k + 1}{suffix[j]}", label="exchange")
               for j, p in enumerate(points)]
        entry["added"] = ", ".join(c.name for c in new)
        cases += new
    return ContactExchange(history, converged, reason, cases, s, task.verdict(s.t, s.z))
