"""The commands that compare the strategies of the whole cycle: `python -m studies.cycle` and
`studies.min_time --start-height` (in a file of their own so that the test workers share the
load with the contact optimum's tests)."""

from __future__ import annotations

import csv
import subprocess
import sys

import numpy as np
import pytest
import yaml
from conftest import ROOT


def one_case_task(tmp_path) -> str:
    path = tmp_path / "task.yaml"
    path.write_text(yaml.safe_dump({"cases": {
        "a": {"label": "dx only", "dx": 1, "dy": 0, "dtheta": 0}}}))
    return str(path)


def profiles_of(path) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    names = dict.fromkeys(r["strategy"] for r in rows)
    return {n: tuple(np.array([float(r[k]) for r in rows if r["strategy"] == n])
                     for k in ("t_s", "z_m")) for n in names}


def bdf_task(task_file: str):
    """The task's insertion judged by BDF at 1e-11 (the product's exact simulation is Adams
    at 1e-9), nothing simulated shared with the command."""
    from models.robot import load_robot
    from models.scara import ScaraModel
    from ocp.contact_plan.insertion import InsertionTask
    from ocp.problem.cases import build_cases
    from ocp.problem.task import load_task

    task = load_task(task_file)
    base = InsertionTask.of(ScaraModel(load_robot()), task, build_cases(task))
    return InsertionTask(base.model, base.cases, base.law, base.limits, base.height,
                         base.insertion_depth, base.v_max, base.a_max, base.workers,
                         reltol=1e-11, method="bdf")


def test_cycle_study_compares_the_strategies(tmp_path):
    """`python -m studies.cycle` (case a alone, to keep it short): the contact optimum is
    safe and no slower than any safe strategy it is compared with; every strategy's verdict
    and worst ratio are those a second judgement gives its written profile (BDF at 1e-11 on
    a fresh task); the rigid plans are flagged as overloading."""
    out = tmp_path / "cycle"
    p = subprocess.run([sys.executable, "-m", "studies.cycle", "--task", one_case_task(tmp_path),
                        "--out", str(out)], cwd=ROOT, capture_output=True, text=True,
                       timeout=900)
    assert p.returncode == 0, p.stderr
    data = yaml.safe_load((out / "summary.yaml").read_text())
    rows = {r["kind"]: r for r in data["strategies"]}
    optimum = rows["contact optimum"]
    assert optimum["safe"] and optimum["worst_ratio"] <= 1.0
    profiles = profiles_of(out / "cycle_profiles.csv")
    fresh = bdf_task(one_case_task(tmp_path))
    for r in data["strategies"]:
        # judged again from the written profile, by BDF at 1e-11 on a fresh task
        t, z = profiles[r["strategy"]]
        again = fresh.verdict(t, z)
        assert again.status == r["verdict"], r["strategy"]
        assert again.peaks.max() == pytest.approx(r["worst_ratio"], rel=1e-4)
        for name, later in r["later_simulated_peak_ratio"].items():
            assert later <= r["later_bound_ratio"][name] * (1 + 1e-9)
        if r["safe"]:
            assert optimum["cycle_s"] <= r["cycle_s"]
    assert not rows["paper"]["safe"] and not rows["rigid optimum"]["safe"]
    assert data["saving_vs_paper_made_safe"] == pytest.approx(
        1 - optimum["cycle_s"] / rows["paper, safe"]["cycle_s"])
    for name in ("strategies.csv", "cycle_profiles.csv", "fig_cycle_profiles.png",
                 "fig_cycle_loads.png"):
        assert (out / name).exists()


def test_min_time_with_a_start_height_adds_the_cycle(tmp_path):
    """The main command with --start-height: its summary gains the cycle section (case a
    alone, to keep it short); a start height that is not positive is refused in one line."""
    out = tmp_path / "mt"
    p = subprocess.run([sys.executable, "-m", "studies.min_time", "--task", one_case_task(tmp_path),
                        "--start-height", "0.01", "--no-recommended", "--out", str(out)], cwd=ROOT,
                       capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr
    data = yaml.safe_load((out / "summary.yaml").read_text())
    assert data["cycle"]["assumptions"]["start_height_m"] == 0.01
    kinds = [r["kind"] for r in data["cycle"]["strategies"]]
    assert kinds[-1] == "contact optimum" and data["cycle"]["strategies"][-1]["safe"]
    assert (out / "strategies.csv").exists()
    bad = subprocess.run([sys.executable, "-m", "studies.min_time", "--start-height", "-1",
                          "--out", str(tmp_path / "bad")], cwd=ROOT, capture_output=True,
                         text=True, timeout=60)
    assert bad.returncode == 2 and "--start-height" in bad.stderr
    assert len(bad.stderr.strip().splitlines()) == 1 and not (tmp_path / "bad").exists()
