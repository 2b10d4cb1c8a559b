"""Faults injected, answered: IPOPT that fails or runs out of its
iteration or time limit falls back to the verified baseline and says why; a simulation that
fails mid-validation is one line naming the profile and the case, exit 3, nothing in --out;
a figure drawn aside that fails, or is abandoned, leaves nothing in the output; a sweep
point past its time limit is recorded as failed and the sweep completes. Each fault
is injected (a solver option, a monkeypatched call) so that nothing here runs long."""

from __future__ import annotations

import csv
import tempfile
import threading
import time
from pathlib import Path

import casadi
import numpy as np
import pytest
import yaml
from distributed import Client, LocalCluster

import ocp.rigid_plan.min_time as min_time
import ocp.rigid_plan.transcription as transcription
import ocp.sweep
import studies.min_time
import studies.sweep
from ocp.sweep import grid, run_sweep
from studies._cli import EXIT_INFEASIBLE, run
from studies._reports import drawn_aside

# the main command at its cheapest: rigid plan only, no figures, a coarse grid
RIGID = ["--no-contact", "--no-figures", "-N", "20", "--quiet"]


def columns(path: Path) -> dict[str, np.ndarray]:
    with path.open() as fh:
        rows = list(csv.DictReader(fh))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def planner_with(options: dict) -> type[min_time.MinTimePlanner]:
    """The command's planner with IPOPT options added (the fault's injection)."""
    class Limited(min_time.MinTimePlanner):
        def __init__(self, *args, **kwargs):
            super().__init__(*args, **{**kwargs, "options": options})
    return Limited


def failing_solver(real):
    """IPOPT run as usual, then reported as failed (as a restoration failure would be)."""
    def solve_opti(opti):
        sol, _, elapsed, stats = real(opti)
        return sol, False, elapsed, {**stats, "success": False,
                                     "return_status": "Restoration_Failed"}
    return solve_opti


@pytest.mark.parametrize("fault, status", [
    ({"ipopt.max_iter": 2}, "Maximum_Iterations_Exceeded"),
    ({"ipopt.max_cpu_time": 1e-6}, "Maximum_CpuTime_Exceeded"),
    ("failed", "Restoration_Failed"),
])
def test_ipopt_out_of_its_limits_or_failed_hands_out_the_baseline_and_says_why(
        tmp_path, monkeypatch, fault, status):
    if fault == "failed":
        monkeypatch.setattr(transcription, "solve_opti", failing_solver(transcription.solve_opti))
    else:
        monkeypatch.setattr(min_time, "MinTimePlanner", planner_with(fault))
    out = tmp_path / "out"
    assert run(studies.min_time.main, [*RIGID, "--out", str(out)]) == 0
    summary = yaml.safe_load((out / "summary.yaml").read_text())
    optimal = summary["optimal"]
    assert status in optimal["status"] and "baseline returned" in optimal["status"]
    assert optimal["fallback"] is True and optimal["baseline_certified_optimal"] is False
    # the profile handed out is the min-curve, sample for sample, and it is verified
    assert optimal["crossing_s"] == summary["min_curve"]["crossing_s"]
    profiles = columns(out / "profiles.csv")
    np.testing.assert_array_equal(profiles["z_optimal_m"], profiles["z_min_curve_m"])
    assert optimal["max_violation_m"] < 1e-9 and optimal["max_load_violation"] == 0.0


# --------------------------------------------------------------------------------------------
# A simulation that fails mid-validation
# --------------------------------------------------------------------------------------------

TWO_CASES = {"cases": {"a": {"label": "dx only", "dx": 1, "dy": 0, "dtheta": 0},
                       "b": {"label": "dy only", "dx": 0, "dy": 1, "dtheta": 0}}}


def test_a_contact_simulation_that_fails_mid_validation_is_one_line_exit_3_nothing_written(
        tmp_path, monkeypatch, capsys):
    """The second profile's case b is given a CVODES that may take only 3 steps (a real
    CV_TOO_MUCH_WORK, not a made-up message): the command says which profile and which case,
    exits 3, and --out holds what it held before."""
    real = casadi.integrator
    log = tmp_path / "integrators.log"    # the cases run in forked processes: count on disk

    def built() -> list[str]:
        return log.read_text().split() if log.exists() else []

    def integrator(name, plugin, *args):
        with log.open("a") as fh:
            fh.write(name + "\n")
        if name == "contact_b" and built().count(name) == 2:   # profiles: min_curve, then this
            dae, t0, grid, options = args
            return real(name, plugin, dae, t0, grid, {**options, "max_num_steps": 3})
        return real(name, plugin, *args)

    monkeypatch.setattr(casadi, "integrator", integrator)
    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump(TWO_CASES))
    out = tmp_path / "out"
    out.mkdir()
    (out / "earlier.txt").write_text("kept")
    code = run(studies.min_time.main, ["--task", str(task), "--no-recommended", "--no-figures",
                                       "-N", "20", "--quiet", "--out", str(out)])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == EXIT_INFEASIBLE, built()
    assert len(err) == 1, err
    assert err[0].startswith("infeasible: validating profile 'constant_speed'")
    assert "case b" in err[0] and "CV_TOO_MUCH_WORK" in err[0]
    assert built().count("contact_a") == 2         # it failed mid-validation, not before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["integrators.log", "out", "task.yaml"]
    assert [p.name for p in out.iterdir()] == ["earlier.txt"]


def test_a_strategy_whose_simulation_fails_is_named_with_its_case(tmp_path, monkeypatch,
                                                                  model):
    """Two constant-speed strategies through the exact contact at once, the second one's
    case b given a CVODES that may take only 3 steps: the error names that strategy and
    that case (CV_TOO_MUCH_WORK), not only the case."""
    from models.errors import SimulationError
    from ocp.contact_plan.comparison import simulate_strategies
    from ocp.contact_plan.insertion import InsertionTask
    from ocp.contact_plan.strategies import constant_speed_strategy
    from ocp.problem.cases import build_cases
    from ocp.problem.task import load_task

    real = casadi.integrator
    log = tmp_path / "integrators.log"    # the cases run in forked processes: count on disk

    def integrator(name, plugin, *args):
        with log.open("a") as fh:
            fh.write(name + "\n")
        if name == "contact_b" and log.read_text().split().count(name) == 2:
            dae, t0, grid, options = args
            return real(name, plugin, dae, t0, grid, {**options, "max_num_steps": 3})
        return real(name, plugin, *args)

    monkeypatch.setattr(casadi, "integrator", integrator)
    task = load_task(**{"cases": TWO_CASES["cases"]})
    insertion = InsertionTask.of(model, task, build_cases(task))
    insertion.workers = 1    # the cases in turn: a, b of the first strategy, then a, b
    slow, fast = (constant_speed_strategy(insertion, v) for v in (0.5e-3, 0.9e-3))
    slow.name, fast.name = "slow", "fast"
    with pytest.raises(SimulationError) as raised:
        simulate_strategies(insertion, [slow, fast])
    message = str(raised.value)
    assert message.startswith("simulating the strategy 'fast' through the exact contact")
    assert "case b" in message and "CV_TOO_MUCH_WORK" in message


def _write(path: Path, text: str) -> None:
    path.write_text(text)


def _fail(path: Path) -> None:
    raise ValueError("no data to draw")


def _hang(path: Path) -> None:
    time.sleep(60)


def test_figures_drawn_aside_enter_the_output_only_when_collected(tmp_path):
    """The figures drawn in a forked process: collected, they are in the output as drawn;
    one that fails raises at collection, naming it and its error, and leaves nothing; a
    process still drawing when the command fails is stopped, its files removed."""
    out = tmp_path / "out"
    out.mkdir()
    with drawn_aside([(_write, "a.txt", ("one",), {}), (_write, "b.txt", ("two",), {})]) as into:
        assert into(out) == ["a.txt", "b.txt"]
    assert (out / "a.txt").read_text() == "one" and (out / "b.txt").read_text() == "two"

    failed = tmp_path / "failed"
    failed.mkdir()
    failing = [(_fail, "c.txt", (), {})]
    with pytest.raises(RuntimeError, match=r"figures: c\.txt: ValueError: no data to draw"), \
            drawn_aside(failing) as into:
        into(failed)
    assert list(failed.iterdir()) == []

    hanging = [(_write, "d.txt", ("x",), {}), (_hang, "e.txt", (), {})]
    with pytest.raises(KeyError), drawn_aside(hanging):
        raise KeyError("the command failed before the figures were collected")
    assert not list(Path(tempfile.gettempdir()).glob("figures-*/d.txt"))


# --------------------------------------------------------------------------------------------
# A sweep point past its time limit
# --------------------------------------------------------------------------------------------


def test_a_sweep_point_past_its_time_limit_is_recorded_as_timeout_and_the_sweep_completes(
        monkeypatch):
    """The point at 50° hangs (an injected wait, on workers in this process so that the patch
    reaches them); with a 0.5 s limit it is recorded as `timeout` naming the limit, and the
    point after it in the same stretch is solved by a fresh solver (the hung thread keeps the
    old one)."""
    release = threading.Event()
    solved_by: dict[float, int] = {}

    def call(self, point: dict) -> dict:
        solved_by[point["chamfer_deg"]] = id(self)
        if point["chamfer_deg"] == 50.0:
            release.wait(60)
        return {**point, "status": "ok", "message": ""}

    monkeypatch.setattr(ocp.sweep.PointSolver, "__call__", call)
    monkeypatch.setattr(ocp.sweep, "_SOLVERS", {})
    points = grid({"chamfer_deg": [40.0, 45.0, 50.0, 55.0]})
    start = time.monotonic()
    try:
        with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                          dashboard_address=":0") as cluster, Client(cluster) as client:
            rows = run_sweep(points, progress=False, client=client, stretch=2,
                             point_timeout=0.5)
    finally:
        release.set()
    assert time.monotonic() - start < 20
    assert [r["status"] for r in rows] == ["ok", "ok", "timeout", "ok"]
    assert "time limit of 0.5 s" in rows[2]["message"]
    assert solved_by[55.0] != solved_by[50.0] and solved_by[45.0] == solved_by[40.0]


def test_a_point_timeout_that_is_not_positive_is_refused_before_any_work(tmp_path, capsys):
    out = tmp_path / "out"
    code = run(studies.sweep.main, ["--param", "chamfer_deg=45", "--point-timeout", "0",
                                    "--out", str(out)])
    assert code == 2 and not out.exists()
    assert capsys.readouterr().err.strip() == ("error: --point-timeout: must lie in (0, 86400] s, "
                                               "got 0")
