"""The edges of the physics, each against an independent answer: a misalignment inside the
clearance touches nothing (the plan is the z axis's closed-form rest-to-rest move), a contact
too soft to overload leaves the paper's profile uncapped, a search that finds nothing safe
names the speed and the case and load that bind there, and a rigid plan that cannot be built
leaves the plans in the compliant contact to answer."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

import studies.min_time
from models.errors import InfeasibleError
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.moves import rest_to_rest_move, rest_to_rest_time
from ocp.contact_plan.recommended import recommended_plan
from ocp.contact_plan.strategies import (
    edge_of_safety,
    largest_safe_speed,
    stop_and_cross_strategy,
)
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline
from studies._cli import run

QUICK = ["--no-figures", "-N", "30", "--quiet"]


def summary_of(out) -> dict:
    return yaml.safe_load((out / "summary.yaml").read_text())


@pytest.mark.parametrize("edge, top", [(2.0, 0.5), (0.5, 0.5), (np.inf, 0.5)])
def test_a_family_safe_up_to_its_top_is_answered_by_its_top(edge, top):
    """A peak (v / edge)² that stays ≤ 1 up to the top speed: the edge of safety is the top
    itself, with no speed asked above it (the z axis's full speed, or the profile uncapped)."""
    asked = []

    def peak(v: float) -> float:
        asked.append(v)
        return (v / edge) ** 2

    assert edge_of_safety(peak, 1e-4, 1e-2, "in the test", top) == top
    assert max(asked) == top


def test_a_family_unsafe_at_every_speed_names_the_slowest_and_what_binds():
    """A peak that never falls to 1 (a quasi-static load over the allowable): the search gives
    up at start / 1.5^6 and the message names that speed and what `binding` says binds there,
    not the search's steps."""
    def peak(v: float) -> float:
        return 2.0 + v

    with pytest.raises(InfeasibleError) as err:
        edge_of_safety(peak, 1e-4, 1e-2, "at constant speed", 0.5,
                       lambda v: f"case a: N x+ at {peak(v):.3g} of the allowable")
    slowest = 1e-4 / 1.5**6
    assert str(err.value) == (f"even {slowest * 1e3:.3g} mm/s at constant speed overloads the "
                              f"parts (case a: N x+ at {peak(slowest):.3g} of the allowable), "
                              "the slowest speed tried: the allowable loads cannot be met")
    assert "factor" not in str(err.value)


@pytest.mark.parametrize("normal_max, where", [(5.0, "wall"), (15.0, "chamfer")])
def test_an_allowable_no_speed_meets_is_named_with_its_case_and_load(model, normal_max, where):
    """Case a alone, its allowable normal force lowered: even the slowest constant speed
    overloads it, and the message names the case and what binds at a ratio that statics gives
    independently. In the hole the peg rests on the wall, the hand deflected by d − c against
    its stiffness 1 / C_xx (C = J0 K⁻¹ J0ᵀ) in series with the wall's k_c tan² α: that force
    on the wall over 5 N; a crossing slow enough to be quasi-static ends on the face with the
    same lateral force, a normal force of it / sin α over 15 N."""
    task = load_task(**{"loads.normal_max_N": normal_max})
    insertion = InsertionTask.of(model, task, build_cases(task)[:1])
    from ocp.contact_plan.recommended import task_stepper

    with pytest.raises(InfeasibleError) as err:
        largest_safe_speed(insertion, stepper=task_stepper(insertion))
    text = str(err.value)
    assert text.startswith("even 0.00878 mm/s at constant speed overloads the parts (case a: ")
    C = model.J0 @ np.linalg.solve(model.K, model.J0.T)
    wall = task.contact_stiffness * task.tan_alpha**2
    lateral = (task.d - task.clearance) / (C[0, 0] + 1.0 / wall)
    if where == "wall":
        ratio = float(text.split("presses a wall with ")[1].split(" of")[0])
        assert ratio == pytest.approx(lateral / normal_max, rel=1e-2)
    else:
        assert "N x+ at " in text
        ratio = float(text.split("N x+ at ")[1].split(" of")[0])
        assert ratio == pytest.approx(lateral / np.sin(task.chamfer) / normal_max, rel=1e-2)
    assert ratio > 1.0


@pytest.mark.parametrize("changes", [{"misalignment": {"d_m": 1.0e-6, "dtheta_rad": 1.0e-6}},
                                     {"hole": {"clearance_m": 1.0e-4}}])
def test_a_task_that_touches_nothing_is_the_z_axis_rest_to_rest_move(tmp_path, changes, model):
    """Every misalignment inside the clearance: no case touches, and the recommended plan is
    the z axis's fastest move from the approach height to the final depth, whose cycle is the
    closed-form rest-to-rest time (trapezoid: D / v_max + v_max / a_max) to 1e-9 s, judged
    safe with every load 0, over the box too."""
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump(changes))
    out = tmp_path / "out"
    assert run(studies.min_time.main, ["--task", str(path), *QUICK, "--out", str(out)]) == 0
    plan = summary_of(out)["recommended"]
    task = load_task(path)
    distance = task.approach_height + task.insertion_depth   # every h_c <= 0: final depth L
    v, a = model.robot.v_max, model.robot.a_max
    assert distance > v**2 / a
    assert plan["cycle_s"] == pytest.approx(distance / v + v / a, abs=1e-9)
    assert plan["verdict"] == "safe" and plan["worst_ratio"] == 0.0
    assert set(plan["ratio_per_case"].values()) == {0.0}
    assert "fits the hole without touching" in plan["basis"]
    with (out / "recommended.csv").open() as fh:
        rows = np.loadtxt(fh, delimiter=",", skiprows=1)
    assert rows[-1, 0] == pytest.approx(distance / v + v / a, abs=1e-9)
    assert rows[0, 1] == pytest.approx(-task.approach_height)
    assert rows[-1, 1] == pytest.approx(task.insertion_depth, abs=1e-12)
    assert np.max(np.abs(np.diff(rows[:, 1]) / np.diff(rows[:, 0]))) <= v * (1 + 1e-9)


@pytest.mark.parametrize("through", [0.0, 0.01, 0.025, 0.03])
def test_the_rest_to_rest_move_passes_through_its_point_on_time(through):
    """The move's sample at the instant it passes `through` is that point, and the instant is
    the closed form's: accelerate at a_max to v_max, cruise, brake (0.11 s over 30 mm)."""
    v, a, D = 0.5, 10.0, 0.03
    t, z, at, speed = rest_to_rest_move(D, through, v, a, 1e-4)
    assert t[-1] == pytest.approx(rest_to_rest_time(D, v, a), rel=1e-15)
    t1, t2 = v / a, D / v - v / a
    d1 = v * v / (2 * a)
    if through <= d1:
        expected, speed_then = np.sqrt(2 * through / a), np.sqrt(2 * a * through)
    elif through <= D - d1:
        expected, speed_then = t1 + (through - d1) / v, v
    else:
        expected = t1 + t2 + (v - np.sqrt(v * v - 2 * a * (through - (D - d1)))) / a
        speed_then = np.sqrt(max(v * v - 2 * a * (through - (D - d1)), 0.0))
    assert at == pytest.approx(expected, abs=1e-12)
    assert speed == pytest.approx(speed_then, abs=1e-9)
    assert z[np.flatnonzero(t == at)[0]] == through


def test_a_contact_too_soft_to_overload_keeps_the_papers_profile_uncapped(model):
    """At k_c = 1e5 N/m the paper's min-curve is safe as published (its loads, the rule's own
    judgement of its exact simulation, stay under 1): the paper's strategy "made safe" is the
    min-curve itself, sample for sample, with no cap, and the recommended plan is no slower."""
    task = load_task(**{"contact.stiffness_N_m": 1.0e5})
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    b = plan_baseline(model, cases)
    published = stop_and_cross_strategy(insertion, b.min_curve)
    assert insertion.verdict(published.t, published.z).safe
    plan = recommended_plan(insertion, b, reference=False)
    assert plan.cap == np.inf and plan.parts["paper_made_safe"].startswith("built: safe as")
    np.testing.assert_array_equal(plan.paper_safe.t, published.t)
    np.testing.assert_array_equal(plan.paper_safe.z, published.z)
    assert plan.strategy.cycle_s <= plan.paper_safe.cycle_s
    assert plan.verdict.safe


def test_a_rigid_plan_that_cannot_be_built_leaves_the_contact_plans_to_answer(tmp_path):
    """A 10° chamfer: the allowable normal force's lateral part (35.4 N sin 10° = 6.1 N) can
    deflect the hand by 39.8 µm at most, short of the 50 µm the rigid plan asks (no
    clearance), so the rigid plan is infeasible; in the hole the peg needs only d − c = 40
    µm, and a constant crossing speed gets it there safely. The command exits 0, its summary
    says why the rigid plan failed, and the plan it hands out is safe in every case."""
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump({"chamfer_deg": 10.0}))
    out = tmp_path / "out"
    assert run(studies.min_time.main, ["--task", str(path), "--cases-only", *QUICK, "--out",
                                       str(out)]) == 0
    summary = summary_of(out)
    assert summary["rigid_plan"]["status"] == "infeasible"
    assert "larger than the largest deflection" in summary["rigid_plan"]["reason"]
    plan = summary["recommended"]
    assert plan["verdict"] == "safe" and plan["worst_ratio"] <= 1.0
    assert plan["parts"]["paper_made_safe"].startswith("not built")
    assert plan["parts"]["constant_speed"].startswith("built")
    assert not (out / "profiles.csv").exists() and (out / "recommended.csv").exists()


def test_a_task_of_one_case_plans_the_box_corner_with_it(tmp_path):
    """One case (dx only) in the default box ±50 µm ±50 µm ±0.2 mrad: a plan for it alone
    would speed up while the box's deepest point (its corner) is still on the chamfer, so the
    corner is planned beside it as a case (not refused); the plan handed out is verified on
    both (and on the scenarios the exchange adds), and its box search finds every sample
    within the allowable. At the nominal values, to keep it short."""
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump({"cases": {"a": {"label": "dx only", "dx": 1, "dy": 0,
                                                    "dtheta": 0}}}))
    out = tmp_path / "out"
    assert run(studies.min_time.main, ["--task", str(path), "--nominal", *QUICK,
                                       "--out", str(out)]) == 0
    plan = summary_of(out)["recommended"]
    assert {"a", "corner"} <= set(plan["ratio_per_case"])
    assert plan["verdict"] == "safe" and max(plan["ratio_per_case"].values()) <= 1.0
    assert plan["robustness"]["worst"]["ratio"] <= 1.0


def test_parts_that_press_a_wall_over_the_allowable_at_rest_refuse_every_motion(model):
    """With 5 N allowed, the peg resting on the wall (statics as above: 11.5 N) is over the
    allowable whatever the motion: the task is refused before any search, naming each case
    at its ratio, case a at the static estimate's."""
    task = load_task(**{"loads.normal_max_N": 5.0})
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    C = model.J0 @ np.linalg.solve(model.K, model.J0.T)
    wall = task.contact_stiffness * task.tan_alpha**2
    lateral = (task.d - task.clearance) / (C[0, 0] + 1.0 / wall)
    over = dict((c.name, r) for c, r in insertion.overloaded_at_rest())
    assert over["a"] == pytest.approx(lateral / 5.0, rel=1e-2)
    with pytest.raises(InfeasibleError, match=r"no motion can be safe: .* case a at 2\.3"):
        recommended_plan(insertion, None, reference=False)   # the rigid plan fails too
