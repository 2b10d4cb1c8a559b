"""The uncertainty set: the misalignment box × the ranges the task and robot files state. A
point's scenario carries its own numbers (geometry, contact law, arm) and reads them back;
without ranges the set is the box, with the box's very points; the search finds a worst point
planted among the numbers; the exchange ends with a plan the exact rule finds safe at every
corner of the ranges; and a range no motion can meet is named with how far it must shrink."""

from __future__ import annotations

import numpy as np
import pytest
import yaml
from conftest import lift_up

import ocp.contact_plan.robust as robust
from models.contact_stepper import ContactStepper, row_names
from models.errors import InfeasibleError
from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.robust import overloaded_at_rest, robust_optimum, scenario_task
from ocp.contact_plan.robustness import ContactChecker, search_contact
from ocp.contact_plan.strategies import constant_speed_strategy, slowed
from ocp.problem.cases import build_cases
from ocp.problem.misalignments import MisalignmentBox, sobol_points
from ocp.problem.task import load_task
from ocp.problem.uncertainty import UncertaintySet


@pytest.fixture(scope="module")
def space():
    return UncertaintySet(load_task(), load_robot())


def test_the_default_files_state_the_ranges_an_engineer_would(space):
    """The fit's clearance (ISO 286 H7/g6 at 20 mm: 7–41 µm diametral), the contact
    stiffness a factor of two either way, the damping 0.1–0.5 s/m, the joints ±30 %, I2 over
    ERRATA 1's span and a gripper from rigid to 0.1 µm/N; each with its source; the nominal
    values the files' values."""
    ranges = {u.field: (u.lo, u.nominal, u.hi) for u in space.numbers}
    assert ranges["hole.clearance_m"] == (3.5e-6, 1e-5, 2.05e-5)
    assert ranges["contact.stiffness_N_m"] == (5e6, 1e7, 2e7)
    assert ranges["contact.damping_s_m"] == (0.1, 0.2, 0.5)
    assert ranges["robot.links.I2"] == (0.02, 0.06, 0.10)
    k = load_robot().k
    for j in range(3):
        lo, nominal, hi = ranges[f"robot.joints.k[{j}]"]
        assert nominal == k[j]
        assert lo == pytest.approx(0.7 * k[j], rel=1e-4) and hi == pytest.approx(1.3 * k[j],
                                                                                  rel=1e-4)
    assert ranges["robot.gripper.lateral_compliance"] == (0.0, 0.0, 1e-7)
    assert all(u.source.strip() for u in space.numbers)
    assert space.dims == 3 + 8


def test_a_scenario_carries_its_numbers_and_reads_them_back(space):
    """A point's scenario has the point's clearance, contact law and joint stiffness (its
    arm's), reads back as the point, and its chamfer ends where Eq. 2 and the clearance say:
    h_c = D tan α + z_r(dθ) − c tan α (the conftest's Eq. 2)."""
    task = space.task
    points = space.scaled(np.random.default_rng(3).random((20, space.dims)))
    for p in points:
        c = space.scenario(p, "p")
        values = space.values(p)
        np.testing.assert_allclose(space.point_of(c), p, rtol=1e-12, atol=1e-18)
        assert c.clearance == values["hole.clearance_m"]
        assert (c.contact or space.law).stiffness == values["contact.stiffness_N_m"]
        assert (c.robot or space.robot).k[0] == values["robot.joints.k[0]"]
        D = max(abs(p[0]), abs(p[1]))
        expected = (D * task.tan_alpha + lift_up(abs(p[2]), task.peg_width, task.tan_alpha)
                    - values["hole.clearance_m"] * task.tan_alpha)
        assert c.chamfer_end == pytest.approx(expected, rel=1e-12)
    deepest = space.deepest([])
    assert deepest.clearance == 3.5e-6
    assert deepest.chamfer_end == pytest.approx(
        (5e-5 + 0.0) * task.tan_alpha + lift_up(2e-4, task.peg_width, task.tan_alpha)
        - 3.5e-6 * task.tan_alpha, rel=1e-12)


def test_without_ranges_the_set_is_the_box_with_the_same_points(tmp_path, model):
    """Files that state no range: the set is the misalignment box, its samples the box's to
    the bit, and a point's stepper numbers those of the task's own case at that misalignment
    (a nominal scenario is the case itself)."""
    data = yaml.safe_load(DEFAULT_ROBOT.read_text())
    for section, name in (("links", "I2"), ("joints", "k"), ("gripper", "lateral_compliance")):
        data[section][name].pop("range")
    robot_file = tmp_path / "robot.yaml"
    robot_file.write_text(yaml.safe_dump(data))
    task_file = tmp_path / "task.yaml"
    task_file.write_text(yaml.safe_dump({"hole": {"clearance_m": 1e-5},
                                         "contact": {"stiffness_N_m": 1e7,
                                                     "damping_s_m": 0.2}}))
    task, robot = load_task(task_file), load_robot(robot_file)
    assert task.ranges == () and robot.ranges == ()
    plain = UncertaintySet(task, robot)
    assert plain.dims == 3
    box = MisalignmentBox.of(task)
    np.testing.assert_array_equal(sobol_points(plain, 64), sobol_points(box, 64))
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    s = constant_speed_strategy(insertion, 1e-3)
    own = ContactStepper(model, cases, insertion.law, insertion.limits).row_peaks(
        lambda t: np.interp(t, s.t, s.z), s.crossing_s)[0]
    through = ContactChecker(insertion, plain, s, bounds=False)
    through.end = s.crossing_s
    points = np.array([plain.point_of(c) for c in cases])
    np.testing.assert_array_equal(through.peaks(points).rows, own)


class PlantedOverTheSet(ContactChecker):
    """A checker whose ratio is a landscape planted in the set's unit cube: a bump of 1.30 at
    `worst` (a misalignment of mixed signs, the numbers at no corner) and its mirror image
    across dy = 0 and dθz = 0, 1.10; nothing simulated."""

    WORST, MIRROR = 1.30, 1.10

    def __init__(self, insertion, space, fast, worst: np.ndarray):
        super().__init__(insertion, space, fast, bounds=False)
        self.worst_unit = np.asarray(worst, float)
        self.mirror_unit = self.worst_unit.copy()
        self.mirror_unit[1:3] = 1.0 - self.mirror_unit[1:3]

    def landscape(self, points: np.ndarray) -> np.ndarray:
        u = self.space.unit(points)
        near = self.WORST - 2.0 * np.sum((u - self.worst_unit) ** 2, axis=1)
        far = self.MIRROR - 2.0 * np.sum((u - self.mirror_unit) ** 2, axis=1)
        return np.maximum(near, far)

    def _stack(self, cases, size, bounds, warm=None):
        ratio = self.landscape(np.array([self.space.point_of(c) for c in cases]))
        rows = np.zeros((len(cases), len(row_names(self.task.limits.mode))))
        rows[:, 0] = ratio
        return rows, np.zeros(len(cases)), np.zeros(len(cases))


def test_the_set_search_finds_a_planted_worst_combination(space, model):
    """A worst point planted among the misalignment and the eight numbers (clearance at 0.2
    of its range, the contact stiffness at 0.9, the joints at 0.3, 0.7 and 0.6 …), its
    mirror a lower bump: the real search over the set (256 samples, climbs of 100 Nelder–Mead
    evaluations in eleven dimensions) ends in its orthant, not at the mirror, within 0.18 of
    the set's unit size of it and 4e-2 of its height (measured: 0.12 and 2.9e-2: in eleven
    dimensions a climb closes in slower than in the box's three)."""
    task = space.task
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    fast = constant_speed_strategy(insertion, 3e-3)
    worst = np.array([0.85, 0.2, 0.25, 0.9, 0.4, 0.2, 0.55, 0.3, 0.7, 0.6, 0.35])
    checker = PlantedOverTheSet(insertion, space, fast, worst)
    found = search_contact(checker, space, exact=False, evaluations=100)
    reached = space.unit(found.worst.points[0])
    assert np.linalg.norm(reached - worst) <= 0.18
    assert found.worst_ratio == pytest.approx(PlantedOverTheSet.WORST, abs=4e-2)
    assert found.worst_ratio > PlantedOverTheSet.MIRROR + 0.1
    assert np.sign(found.worst.points[0][:3]).tolist() == np.sign(
        space.scaled(worst)[:3]).tolist()


class PlantedVertices(ContactChecker):
    """A checker whose ratio is planted over the ranges' unit cube (u = 0 at each low end):
    linear in each number, raised by u0 and u1 alone and lowered by the two together, so
    that each end chosen alone (u0 = u1 = 1) is not the worst vertex; nothing simulated."""

    def _stack(self, cases, size, bounds, warm=None):
        u = self.space.unit(np.array([self.space.point_of(c) for c in cases]))[:, 3:]
        x = u - 0.5
        ratio = (1.0 + 0.10 * x[:, 0] + 0.12 * x[:, 1] - 0.8 * x[:, 0] * x[:, 1]
                 + 0.05 * x[:, 2:].sum(axis=1))
        rows = np.zeros((len(cases), len(row_names(self.task.limits.mode))))
        rows[:, 0] = ratio
        return rows, np.zeros(len(cases)), np.zeros(len(cases))


def test_each_case_is_found_at_its_worst_vertex_not_at_its_corner_of_ends_alone(
        space, model, monkeypatch):
    """On the planted ratio the corner of ends chosen one at a time (every number high)
    gives 1.06; the worst vertex (u0 low, u1 high, the others high) 1.36, found for every
    case by the flips, and no single flip from it raises the ratio (brute force over the 8
    neighbours); the same as the maximum over all 256 vertices."""
    monkeypatch.setattr(robust, "ContactChecker",
                        lambda task, space, s: PlantedVertices(task, space, s, bounds=False))
    task = space.task
    insertion = InsertionTask.of(model, task, build_cases(task))
    fast = constant_speed_strategy(insertion, 3e-3)
    corners, _ = robust.binding_corners(insertion, space, fast)
    vertices, ratio = robust.worst_vertices(insertion, space, fast)
    checker = PlantedVertices(insertion, space, fast, bounds=False)
    lo = np.array([u.lo for u in space.numbers])
    hi = np.array([u.hi for u in space.numbers])
    every = space.vertices()
    for corner, vertex, r in zip(corners, vertices, ratio):
        start = checker.peaks(space.point_of(corner)[None]).ratio[0]
        point = space.point_of(vertex)
        assert start == pytest.approx(1.0 + 0.05 + 0.06 - 0.2 + 0.15, abs=1e-12)
        assert r == pytest.approx(1.0 - 0.05 + 0.06 + 0.2 + 0.15, abs=1e-12)
        flips = np.repeat(point[None], len(lo), axis=0)
        for j in range(len(lo)):
            flips[j, 3 + j] = lo[j] if point[3 + j] == hi[j] else hi[j]
        assert checker.peaks(flips).ratio.max() < r
        grid = np.c_[np.repeat(point[None, :3], len(every), axis=0), every]
        assert r == pytest.approx(checker.peaks(grid).ratio.max(), abs=1e-12)


def test_a_range_no_motion_can_meet_is_named_with_how_far_it_must_shrink(model):
    """With 13 N allowed on a wall, the peg at rest in the hole at the fit's tightest (3.5 µm
    a side) presses harder than that, whatever the motion: the set is refused before any
    search, the clearance named and the end its range would need, where the rest press
    equals the allowable (by statics: the hand deflected by d − c against 1 / C_xx in series
    with the wall, case h the worst)."""
    task = load_task(**{"loads.normal_max_N": 13.0})
    robot = load_robot()
    insertion = InsertionTask.of(model, task, build_cases(task))
    space = UncertaintySet(task, robot)
    text = overloaded_at_rest(insertion, space)
    assert text is not None and text.startswith("at clearance 3.5 µm the parts at rest")
    edge = float(text.split("would have to stop at ")[1].split(" µm")[0]) * 1e-6
    assert 3.5e-6 < edge < 1e-5
    # at that edge the rest press of case h is the allowable, to the bisection's 1e-3
    edge_task = load_task(**{"loads.normal_max_N": 13.0, "hole.clearance_m": edge})
    h = next(c for c in build_cases(edge_task) if c.name == "h")
    rest = InsertionTask.of(model, edge_task, [h]).rule.bound_problem(h).rest_ratio()
    assert rest == pytest.approx(1.0, abs=2e-3)
    with pytest.raises(InfeasibleError, match="at clearance 3.5 µm"):
        robust_optimum(insertion, space, constant_speed_strategy(insertion, 1e-4))


def test_the_exchange_ends_with_a_plan_safe_at_every_corner_of_the_ranges(tmp_path, model):
    """Case a alone, with the clearance and the contact stiffness uncertain (two ranges: four
    corners): the exchange ends, and the plan it hands out is safe by the exact rule at every
    corner with case a's misalignment, at the set's worst point its search found, and at the
    nominal values; it is no slower than needed: played 5 % faster, some corner or the worst
    point is over the allowable (or the plan is the start's speed limit)."""
    task_file = tmp_path / "task.yaml"
    task_file.write_text(yaml.safe_dump({
        "cases": {"a": {"label": "dx only", "dx": 1, "dy": 0, "dtheta": 0}},
        "misalignment": {"d_m": 5e-5, "dtheta_rad": 0.0},
        "contact": {"damping_s_m": 0.2},
    }))
    data = yaml.safe_load(DEFAULT_ROBOT.read_text())
    for section, name in (("links", "I2"), ("joints", "k"), ("gripper", "lateral_compliance")):
        data[section][name].pop("range")
    robot_file = tmp_path / "robot.yaml"
    robot_file.write_text(yaml.safe_dump(data))
    task, robot = load_task(task_file), load_robot(robot_file)
    model = ScaraModel(robot)
    space = UncertaintySet(task, robot)
    assert [u.field for u in space.numbers] == ["contact.stiffness_N_m", "hole.clearance_m"]
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    nominal = constant_speed_strategy(insertion, 0.5e-3)
    robust = robust_optimum(insertion, space, nominal, samples=64)
    assert robust.rounds and (robust.converged or "played slower" in robust.reason)
    corners = [np.r_[5e-5, 0.0, 0.0, v] for v in space.vertices()]
    points = np.array([*corners, robust.search.worst.points[0],
                       np.r_[5e-5, 0.0, 0.0, space.nominal_values]])
    judged = scenario_task(insertion, space.scenarios(points, "v"))
    verdict = judged.verdict(robust.strategy.t, robust.strategy.z)
    assert verdict.safe, verdict.reason
    faster = slowed(judged, robust.strategy, 0.95)
    assert not judged.verdict(faster.t, faster.z).safe or robust.margin > 0.01
