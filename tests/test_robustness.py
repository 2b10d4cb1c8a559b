"""The misalignment box: sampling, the rigid check, the search through the contact,
and the exchange method, each against something computed another way (a brute-force grid,
the baseline's own responses, the exact simulation).

Reduced sizes throughout (CI time): 16 samples, short climbs, at most two cases through the
exact simulation, no contact optimum.
"""

from __future__ import annotations

import numpy as np
import pytest

from models.contact_stepper import CASE_MEMO, ContactStepper, row_names
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.robustness import (
    BOUND_PRECISION,
    ContactChecker,
    ContactSearch,
    Peaks,
    climb,
    climbs_together,
    robust_strategy,
    search_contact,
)
from ocp.contact_plan.strategies import constant_speed_strategy, largest_safe_speed, slowed
from ocp.problem.cases import build_cases, case_for
from ocp.problem.misalignments import (
    SEED,
    MisalignmentBox,
    cases_at,
    grid_points,
    signed,
    sobol_points,
)
from ocp.problem.task import load_task
from ocp.problem.uncertainty import UncertaintySet
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.profiles import crossing_check
from ocp.rigid_plan.robustness import TOLERANCE, RigidChecker, robust_rigid_plan, search_rigid


@pytest.fixture(scope="module")
def task():
    return load_task()


@pytest.fixture(scope="module")
def cases(task):
    return build_cases(task)


@pytest.fixture(scope="module")
def insertion(model, task, cases):
    return InsertionTask.of(model, task, cases)


@pytest.fixture(scope="module")
def space(task, model):
    """The misalignment box alone (every other number nominal): the contact search's set."""
    return UncertaintySet.nominal(task, model.robot)


@pytest.fixture(scope="module")
def fast(insertion):
    """A constant speed of 3 mm/s: through the chamfer in 17 ms, unsafe for some points."""
    return constant_speed_strategy(insertion, 3e-3)


def test_sobol_points_fill_the_box_the_same_on_every_run(task):
    box = MisalignmentBox.of(task)
    p = sobol_points(box, 256, seed=3)
    assert np.array_equal(p, sobol_points(box, 256, seed=3))
    assert not np.array_equal(p, sobol_points(box, 256, seed=4))
    assert box.contains(p).all()
    # a scrambled Sobol net of 256 points puts 32 in each of the 8 sign orthants
    orthant = (p < 0.0) @ np.array([1, 2, 4])
    assert np.bincount(orthant, minlength=8).tolist() == [32] * 8
    assert (sobol_points(MisalignmentBox.of(task, positive=True), 64) >= 0.0).all()


def test_a_point_is_a_case_with_its_signs_and_the_loads_of_its_directions(task, cases):
    c = case_for(task, -2e-5, 0.0, 1e-4, name="p")
    assert c.misalignment.tolist() == [2e-5, 0.0, 1e-4]
    assert c.signs.tolist() == [-1.0, 1.0, 1.0]
    Fx, _, tau = task.allowable_lateral()
    assert c.allowable.tolist() == [Fx, 0.0, tau]
    # the task's cases are points of the box: rebuilt from their points, the same cases
    for a, b in zip(cases, cases_at(task, [signed(c) for c in cases])):
        assert np.array_equal(a.misalignment, b.misalignment)
        assert np.array_equal(a.signs, b.signs) and np.array_equal(a.allowable, b.allowable)


def test_rigid_check_of_a_point_agrees_with_the_baseline_planned_with_it(model, task, cases):
    """A point's violation of the eight cases' min-curve, from the checker's one response per
    sign pattern, equals the crossing rule on the response `plan_baseline` simulates for that
    point's case; and the point's case in the plan makes it pass."""
    point = np.array([6.4e-6, 0.0, 2e-4])
    b8 = plan_baseline(model, cases)
    v = RigidChecker(model, task, b8.min_curve).violation(point)[0]
    b9 = plan_baseline(model, [*cases, case_for(task, *point, name="p")])
    g = b9.g_fine()[-1:]
    ref, _ = crossing_check(b9.fine, b8.min_curve.on(b9.fine), g, b9.depths[-1:])
    assert v > 1e-6                                    # a counter-example to the eight cases
    assert v == pytest.approx(ref[0], rel=1e-3)
    assert RigidChecker(model, task, b9.min_curve).violation(point)[0] <= TOLERANCE


def test_rigid_search_finds_the_worst_of_a_brute_force_grid(model, task, cases):
    """The paper's orthant against the eight cases' min-curve: 16 samples and the climbs
    reach at least the worst of a 7 × 7 × 5 grid (which holds the ridge at dy = 0)."""
    box = MisalignmentBox.of(task, positive=True)
    checker = RigidChecker(model, task, plan_baseline(model, cases).min_curve)
    grid = checker.violation(grid_points(box, 7, 7, 5))
    found = search_rigid(checker, box, samples=16, starts=3, evaluations=60,
                         extra=np.array([signed(c) for c in cases]))
    sampled = found.violation[:16].max()
    assert grid.max() > 1e-6 and sampled < 0.5 * grid.max()   # the samples alone miss it
    assert found.worst_violation >= grid.max() * (1 - 1e-3)
    assert checker.violation(found.worst)[0] == pytest.approx(found.worst_violation)
    assert box.contains(found.worst).all()


def test_climbs_side_by_side_are_each_the_climb_alone(insertion, space, fast):
    """Three climbs whose points are judged in shared stacks (the stepper's cases and the
    bound's subproblems in the same calls, each bound warm-started from its own climb) walk
    the paths of the three climbed one after the other, to the bit (the bound is on, so its
    warm starts are compared too)."""
    box = space
    checker = ContactChecker(insertion, space, fast)
    starts = np.array([[40e-6, -45e-6, 0.15e-3], [-30e-6, 20e-6, -0.1e-3],
                       [50e-6, 50e-6, 0.2e-3]])
    alone = [climb(checker, box, s, 12) for s in starts]
    together = climbs_together(checker, box, starts, 12)
    for (p, v, n), (q, w, m) in zip(alone, together):
        assert np.array_equal(p, q) and v == w and n == m
    assert max(v for _, v, _ in alone) > 1.0      # the climbs reach points over the allowable


class PlantedLandscape(ContactChecker):
    """A checker whose ratio is a landscape planted in the box's unit cube: a bump of height
    1.30 at `worst` and its mirror image across dy = 0 and dθz = 0, 1.10 high; nothing
    simulated. The search's machinery (samples, lattice, climbs side by side, stacks in
    forked workers) runs on it as on the real one."""

    WORST, MIRROR = 1.30, 1.10

    def __init__(self, insertion, space, fast, worst: np.ndarray):
        super().__init__(insertion, space, fast, bounds=False)
        self.worst_unit = np.asarray(worst, float)
        self.mirror_unit = np.array([worst[0], 1.0 - worst[1], 1.0 - worst[2]])
        self.box = space

    def landscape(self, points: np.ndarray) -> np.ndarray:
        u = self.box.unit(points)
        near = self.WORST - 4.0 * np.sum((u - self.worst_unit) ** 2, axis=1)
        far = self.MIRROR - 4.0 * np.sum((u - self.mirror_unit) ** 2, axis=1)
        return np.maximum(near, far)

    def _stack(self, cases, size, bounds, warm=None):
        ratio = self.landscape(np.array([signed(c) for c in cases]))
        rows = np.zeros((len(cases), len(row_names(self.task.limits.mode))))
        rows[:, 0] = ratio
        return rows, np.zeros(len(cases)), np.zeros(len(cases))


@pytest.mark.parametrize("worst", [(0.80, 0.15, 0.30), (0.25, 0.70, 0.90)])
def test_the_box_search_finds_a_planted_worst_point_not_its_mirror(insertion, space, fast,
                                                                   worst):
    """A worst point planted in a mixed-sign orthant (dx > 0, dy < 0, dθz < 0; and dx < 0,
    dy > 0, dθz > 0), its mirror image across dy = 0 and dθz = 0 a lower bump elsewhere: the
    real search (256 samples, the lattice, three climbs) ends within 0.02 of the box's unit
    size of the planted point, at its height to 1e-3, not at the mirror."""
    box = space
    checker = PlantedLandscape(insertion, space, fast, np.array(worst))
    found = search_contact(checker, box, exact=False)
    reached = box.unit(found.worst.points[0])
    assert np.linalg.norm(reached - checker.worst_unit) <= 0.02
    assert found.worst_ratio == pytest.approx(PlantedLandscape.WORST, abs=1e-3)
    assert np.sign(found.worst.points[0]).tolist() == np.sign(
        box.scaled(checker.worst_unit)).tolist()


def test_contact_search_finds_the_worst_of_a_brute_force_grid(insertion, space, fast):
    """Through the stepper, the simulated peak (no bound: cheap): 16 samples, the box's
    lattice and two climbs reach the worst of a 5 × 5 × 3 grid of the box to 1 %, which lies
    off the lattice (dy = ±d/2) and above every sample."""
    box = space
    checker = ContactChecker(insertion, space, fast, bounds=False)
    grid = checker.peaks(grid_points(box.box, 5, 5, 3)).ratio
    found = search_contact(checker, box, samples=16, starts=2, evaluations=40, exact=False)
    assert found.samples.ratio.max() < 0.97 * grid.max()
    assert found.worst_ratio >= 0.99 * grid.max()
    assert checker.ratio(found.worst.points[0]) == pytest.approx(found.worst_ratio, rel=1e-12)
    assert box.contains(found.worst.points).all()


def test_stacked_peaks_of_the_eight_cases_are_their_own(model, task, cases, insertion, fast,
                                                         space):
    """The eight cases as points of the box, stacked with 16 samples (two stacks, the last
    padded), give the peaks of the eight simulated alone; the bound is the rule's; and for
    case a and the deepest case the exact simulation (the per-case peaks the cycle study
    reports) agrees to three times the gap measured (peaks 0.1 %, bounds 0.04 %)."""
    checker = ContactChecker(insertion, space, fast, chunk=16)
    points = np.vstack([[signed(c) for c in cases],
                        sobol_points(MisalignmentBox.of(task), 16)])
    stacked = checker.peaks(points)
    own = ContactStepper(model, cases, insertion.law, insertion.limits)
    rows, energy = own.row_peaks(checker.z, fast.crossing_s)
    np.testing.assert_allclose(stacked.rows[:8], rows, rtol=0, atol=1e-12)
    np.testing.assert_allclose(stacked.energy[:8], energy, rtol=1e-12, atol=0)
    rule = insertion.rule
    for k in (0, 7):
        exact_bound = rule.bound_problem(cases[k]).bound(float(energy[k])).ratio
        assert stacked.bound[k] == pytest.approx(exact_bound, abs=1e-3)
        assert stacked.bound[k] >= exact_bound - 1e-12    # looser precision, still above
    pair = InsertionTask(insertion.model, [cases[0], cases[7]], insertion.law,
                         insertion.limits, insertion.height, insertion.insertion_depth,
                         insertion.v_max, insertion.a_max, insertion.workers)
    verdict = pair.verdict(fast.t, fast.z)
    for v, k in zip(verdict.cases, (0, 7)):     # measured: 1.05e-3 and 4.4e-4, times three
        assert stacked.peak[k] == pytest.approx(v.peak_ratio, rel=3e-3)
        assert stacked.bound[k] == pytest.approx(v.bound.ratio, rel=1.5e-3)


def test_a_remembered_case_is_the_case_simulated_with_the_others(model, task, cases,
                                                                 insertion, fast):
    """What the stepper's memo relies on: each case is a column of its own. The eight cases
    and a point of the box simulated in one run give, to the bit, the eight remembered from a
    run of their own with the point simulated alone; asked again, all from memory, the same."""
    point = case_for(task, -40e-6, 30e-6, 1e-4, name="p")
    nine = ContactStepper(model, [*cases, point], insertion.law, insertion.limits)

    def z(t):
        return np.interp(t, fast.t, fast.z)

    rows, energy = nine.row_peaks(z, fast.crossing_s)
    CASE_MEMO.clear()
    ContactStepper(model, cases, insertion.law, insertion.limits).row_peaks(
        z, fast.crossing_s, remember=True)
    for _ in range(2):   # the point alone, then nothing simulated
        again = nine.row_peaks(z, fast.crossing_s, remember=True)
        assert np.array_equal(again[0], rows) and np.array_equal(again[1], energy)
    assert rows[:8].max() > 0.1 and rows[8].max() > 0.1    # loaded, not zeros from memory


def test_rigid_exchange_ends_with_a_plan_that_passes_at_the_points_it_added(model, task, cases):
    """Planned on case a alone, the exchange adds points until the search finds none left
    (at most 4 plans); the final min-curve obeys the crossing rule for every case it was
    planned on, judged on `plan_baseline`'s own responses of them."""
    box = MisalignmentBox.of(task, positive=True)
    ex = robust_rigid_plan(model, task, [cases[0]], box, rounds=4, samples=16)
    added = [r.added for r in ex.rounds if r.added]
    assert 1 <= len(ex.rounds) <= 4 and added
    assert [c.name for c in ex.cases] == ["a", *added]
    b = plan_baseline(model, ex.cases)
    viol, _ = crossing_check(b.fine, ex.profile.on(b.fine), b.g_fine(), b.depths)
    assert viol.max() <= TOLERANCE
    if ex.converged:
        assert ex.rounds[-1].violation <= TOLERANCE


def test_contact_exchange_ends_with_a_plan_the_exact_simulation_finds_safe(model, task, cases):
    """The largest safe constant speed for case b alone overloads case a's side of the box;
    the exchange adds the worst point and plans again (at most 2 plans); the final plan is
    slower and the exact simulation finds it safe at every point it added."""
    box = UncertaintySet.nominal(task, model.robot)

    def constant(it, stepper):
        return largest_safe_speed(it, start=1e-3, rtol=5e-2, stepper=stepper)

    ex = robust_strategy(model, task, [cases[1]], constant, box, rounds=2, samples=8,
                         starts=1, evaluations=15)
    assert len(ex.rounds) <= 2 and ex.rounds[0]["worst_ratio"] > 1.0
    added = [r["added"] for r in ex.rounds if r["added"]]
    assert added and [c.name for c in ex.cases] == ["b", *added]
    assert ex.rounds[-1]["cycle_s"] > ex.rounds[0]["cycle_s"]
    by_name = {v.case: v for v in ex.verdict.cases}
    for name in added:
        assert by_name[name].status == "safe"
        assert max(by_name[name].peak_ratio, by_name[name].bound.ratio) <= 1.0


@pytest.mark.parametrize("argv, field", [(["--samples", "0"], "--samples"),
                                         (["--exchange-rounds", "-1"], "--exchange-rounds")])
def test_robustness_command_refuses_bad_counts(argv, field, capsys, tmp_path):
    from studies._cli import EXIT_BAD_INPUT, run
    from studies.robustness import main

    assert run(main, [*argv, "--out", str(tmp_path / "out")]) == EXIT_BAD_INPUT
    err = capsys.readouterr().err.strip()
    assert err.startswith(f"error: {field}:") and len(err.splitlines()) == 1
    assert not (tmp_path / "out").exists()


def test_robustness_command_runs_the_rigid_part_beside_the_contact_part(model, task, cases,
                                                                        tmp_path):
    """Reduced (16 samples, one climb, one rigid round, no contact exchange): the rigid
    claim and exchange, run in a forked process beside the contact part, are in the summary
    as this process computes them, and in the summary's order."""
    import yaml

    from studies._cli import run
    from studies.robustness import main, rigid_part

    out = tmp_path / "out"
    assert run(main, ["--samples", "16", "--starts", "1", "--rigid-rounds", "1",
                      "--exchange-rounds", "0", "--no-figures", "--quiet",
                      "--out", str(out)]) == 0
    summary = yaml.safe_load((out / "summary.yaml").read_text())
    assert list(summary) == ["box", "over", "ranges", "rigid_claim", "rigid_exchange",
                             "contact_search", "task", "wall_time_s"]
    here = yaml.safe_load(yaml.safe_dump(rigid_part(model, task, cases, 16, SEED, 1),
                                         sort_keys=False, allow_unicode=True))
    assert summary["rigid_claim"] == here["rigid_claim"]
    assert summary["rigid_exchange"] == here["rigid_exchange"]


def test_an_aligned_point_is_refused_as_a_case_and_passes_the_checks(model, task, cases,
                                                                    insertion, fast):
    from models.errors import InputError

    with pytest.raises(InputError, match="misalignment m0000: has no misalignment"):
        cases_at(task, np.zeros((1, 3)))
    b = plan_baseline(model, cases)
    assert RigidChecker(model, task, b.min_curve).violation(np.zeros(3))[0] == 0.0
    assert ContactChecker(insertion, UncertaintySet.nominal(task, model.robot), fast).ratio(
        np.zeros(3)) == 0.0


def test_exposed_points_are_the_worst_first_and_spaced(task, space):
    """`exceeding` keeps points over the allowable only, worst first, none closer than the
    spacing to one kept before it (in the set's unit coordinates)."""
    box = space
    d, th = task.d, task.dtheta
    points = np.array([[d, d, th], [0.99 * d, d, th], [-d, 0.0, 0.0], [0.0, -d, th],
                       [0.0, 0.0, -th]])
    ratio = np.array([1.3, 1.4, 1.2, 0.9, 1.1])
    zeros = np.zeros(len(points))
    samples = Peaks(points, ratio[:, None], zeros, zeros)
    search = ContactSearch("p", box, ("r",), samples, samples.take([0]), ["a"],
                           samples.take([1]), climbs=[{"to": [d, -d, 0.0], "ratio": 1.25}])
    kept = search.exceeding(3)
    np.testing.assert_array_equal(kept, [points[1], [d, -d, 0.0], points[2]])
    assert len(search.exceeding(10)) == 4          # 1.4, 1.25, 1.2, 1.1: not 0.9, not 1.3
    assert len(search.exceeding(10, spacing=0.0)) == 6   # the worst is a sample too


def test_slowed_strategy_is_the_same_path_later(insertion, fast):
    s = slowed(insertion, fast, 2.0)
    assert s.contact_speed == pytest.approx(fast.contact_speed / 2.0, rel=1e-12)
    assert s.crossing_s == pytest.approx(2.0 * fast.crossing_s, rel=1e-9)
    t = np.linspace(0.0, fast.crossing_s, 50)
    np.testing.assert_allclose(np.interp(2.0 * t, s.t, s.z), np.interp(t, fast.t, fast.z),
                               rtol=0, atol=1e-12)
    assert s.z[-1] == pytest.approx(fast.z[-1], rel=1e-12)


def test_a_climb_is_the_same_whatever_ran_before_and_its_warm_bounds_match_cold_ones(
        insertion, task, fast, space):
    """Within a climb each point's energy bound starts from the last point's: its value
    agrees with the bound solved from the rest to the box's precision, and the same climb
    run twice, with another climb between, gives the same numbers."""
    checker = ContactChecker(insertion, space, fast)
    box = space
    start = np.array([0.4 * task.d, -0.6 * task.d, 0.1 * task.dtheta])
    first = climb(checker, box, start, 12)
    climb(checker, box, -start, 12)
    again = climb(checker, box, start, 12)
    np.testing.assert_array_equal(first[0], again[0])
    assert first[1:] == again[1:]
    assert checker.warm is None                    # outside a climb: no warm start
    cold = checker.ratio(first[0])
    assert abs(first[1] - cold) <= 2 * BOUND_PRECISION * cold
