"""The plan the default main command hands out, judged a second time: its recommended.csv as
a controller reads it, every case and scenario it was planned over (the task's cases and the
points of the uncertainty set its exchange added, each rebuilt from the summary's values)
through a fresh exact simulation by another integrator (BDF at 1e-11, where the product's is
Adams at 1e-9), over four settle horizons. The verdict must be safe and the numbers the
summary's; the simulated loads after the insertion must stay under the energy bound however
long the simulation looks."""

from __future__ import annotations

import numpy as np
import pytest
import yaml

import studies.min_time
from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.contact_plan.insertion import InsertionTask
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.problem.uncertainty import UncertaintySet
from studies._cli import run

HORIZONS = 4


@pytest.fixture(scope="module")
def handed_out(tmp_path_factory):
    """The default main command's output (no figures): its directory and summary."""
    out = tmp_path_factory.mktemp("default") / "min_time"
    assert run(studies.min_time.main, ["--no-figures", "--quiet", "--out", str(out)]) == 0
    return out, yaml.safe_load((out / "summary.yaml").read_text())


def contact_part(path, approach_s: float) -> tuple[np.ndarray, np.ndarray]:
    """recommended.csv from first contact on (t from there, z ≥ 0), as the rule takes it."""
    t, z, _ = np.loadtxt(path, delimiter=",", skiprows=1).T
    keep = t >= approach_s - 1e-12
    return t[keep] - approach_s, np.maximum(z[keep], 0.0)


def test_the_default_hand_out_is_safe_by_a_second_judgement(handed_out):
    """Every case and scenario of the default plan, BDF at 1e-11 on a fresh task, the settle
    horizon four times the rule's: safe, each one's ratio the summary's to 1e-4, and every
    simulated load after the insertion under its energy bound."""
    out, summary = handed_out
    plan = summary["recommended"]
    task = load_task()
    model = ScaraModel(load_robot(DEFAULT_ROBOT))
    space = UncertaintySet(task, model.robot)
    points = plan["exchange"]["scenarios"]
    assert plan["exchange"]["dimensions"][3:] == space.fields
    cases = build_cases(task)
    cases += [space.scenario(np.array(p), name) for name, p in points.items()
              if name not in {c.name for c in cases}]
    assert sorted(c.name for c in cases) == sorted(plan["ratio_per_case"])
    base = InsertionTask.of(model, task, cases)
    fresh = InsertionTask(base.model, base.cases, base.law, base.limits, base.height,
                          base.insertion_depth, base.v_max, base.a_max, base.workers,
                          reltol=1e-11, method="bdf")
    fresh.rule.horizon *= HORIZONS
    t, z = contact_part(out / "recommended.csv", plan["approach_s"])
    assert z[-1] == pytest.approx(fresh.final_depth, rel=1e-9)
    verdict = fresh.verdict(t, z)
    assert verdict.safe, verdict.reason
    for c in verdict.cases:
        ratio = max(c.peak_ratio, c.bound.ratio)
        assert ratio == pytest.approx(plan["ratio_per_case"][c.case], rel=1e-4, abs=1e-6)
        assert ratio <= 1.0
    for r, c in zip(fresh.responses(t, z), verdict.cases):
        later = r.load_ratio[r.t > verdict.in_hole]
        assert r.t[-1] - verdict.in_hole >= 0.99 * fresh.rule.horizon
        assert later.max(initial=0.0) <= c.bound.ratio, c.case
