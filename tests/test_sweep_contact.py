"""The compliant contact inside the sweep engine's workers: a Dask worker is a daemonic process,
which may not fork, so the work that spreads over processes in a command runs in the worker's
own process there, with the same numbers. A failure of the machine (a process that cannot
start, one that dies) is never recorded as a point's answer: the sweep stops and says so."""

from __future__ import annotations

import multiprocessing
import os
import subprocess
import sys

import numpy as np
import pyarrow.parquet as pq
import pytest
import yaml
from conftest import ROOT
from distributed import Client, LocalCluster

import ocp.sweep
import studies.min_time
import studies.sweep
from models.errors import EngineError
from models.processes import Forked, forked_map, process_count
from ocp.sweep import run_sweep
from studies._cli import EXIT_ENGINE, run

ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1",
       "OPENBLAS_NUM_THREADS": "1"}
CHAMFERS = (30.0, 45.0, 60.0)


def _pid(_: int) -> int:
    return os.getpid()


def _in_a_daemon(send) -> None:
    """In a daemonic process: the map and the single computation run here."""
    pids = list(forked_map(_pid, range(4), 2))
    send.send((process_count(2), pids, Forked(_pid, 0).result(), os.getpid()))


def test_a_daemonic_process_runs_the_work_itself():
    """Where forking is refused (a daemonic process, as a Dask worker is), the work runs in
    the process itself; elsewhere it is spread over forked children."""
    receive, send = multiprocessing.get_context("fork").Pipe(duplex=False)
    child = multiprocessing.get_context("fork").Process(target=_in_a_daemon, args=(send,),
                                                        daemon=True)
    child.start()
    count, pids, single, own = receive.recv()
    child.join()
    assert count == 1 and pids == [own] * 4 and single == own
    here = set(forked_map(_pid, range(4), 2))
    assert os.getpid() not in here and len(here) >= 1


def test_sweep_contact_gives_each_point_the_main_commands_verdict(tmp_path):
    """`studies.sweep --contact` over three chamfers on the local cluster of two workers: each
    point's contact verdict, worst case and peak ratio are those of `studies.min_time` for the
    same task (its `contact_validation.optimal`), the ratio to 1e-9 relative (the same
    integration of each case, in another process)."""
    out = tmp_path / "sweep"
    p = subprocess.run([sys.executable, "-m", "studies.sweep", "--param",
                        "chamfer_deg=" + ",".join(f"{c:g}" for c in CHAMFERS), "--contact",
                        "-N", "30", "--workers", "2", "--quiet", "--out", str(out)],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    rows = pq.read_table(out / "results.parquet").to_pylist()
    assert [r["status"] for r in rows] == ["ok"] * len(CHAMFERS), [r["message"] for r in rows]
    for chamfer, row in zip(CHAMFERS, rows):
        main = tmp_path / f"main{chamfer:g}"
        assert run(studies.min_time.main, ["--chamfer", f"{chamfer:g}", "-N", "30",
                                           "--no-recommended", "--no-figures", "--quiet",
                                           "--out", str(main)]) == 0
        optimal = yaml.safe_load((main / "summary.yaml").read_text())[
            "contact_validation"]["optimal"]
        ratios = {name: c["peak_ratio"] for name, c in optimal["cases"].items()}
        assert row["contact_verdict"] == optimal["verdict"]
        assert row["contact_worst_case"] == max(ratios, key=ratios.get)
        assert row["contact_peak_ratio"] == pytest.approx(max(ratios.values()), rel=1e-9)


def test_placement_contact_validates_its_best_places(tmp_path, robot):
    """`studies.placement --contact` on the local cluster: every place it validates has the
    verdict and peak ratio of the same validation run in this process, and none failed."""
    from models.scara import ScaraModel
    from ocp.contact_plan.insertion import InsertionTask
    from ocp.contact_plan.validation import validate_in_contact
    from ocp.problem.cases import build_cases
    from ocp.sweep import PointSolver, point_inputs

    task = tmp_path / "task.yaml"
    task.write_text(yaml.safe_dump({"workspace": {"x_m": [0.0, 0.1], "y_m": [0.36, 0.36],
                                                  "phi_deg": [134.0, 134.0], "elbow": 1}}))
    out = tmp_path / "pl"
    p = subprocess.run([sys.executable, "-m", "studies.placement", "--task", str(task), "-N",
                        "30", "--grid", "2,1,1", "--starts", "1", "--evals", "4", "--contact",
                        "--best", "2", "--workers", "2", "--quiet", "--out", str(out)],
                       cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr
    checked = yaml.safe_load((out / "summary.yaml").read_text())["contact"]
    assert len(checked) >= 2 and all(c["status"] == "ok" for c in checked)
    solver = PointSolver(task, N=30)
    for c in checked:
        point = {"hole.x_m": c["x_m"], "hole.y_m": c["y_m"], "hole.phi_deg": c["phi_deg"],
                 "hole.elbow": c["elbow"]}
        planned = solver.plan(point)
        t, r = point_inputs(point, task, None)
        model = ScaraModel(r)
        v = validate_in_contact(InsertionTask.of(model, t, build_cases(t)),
                                planned.result.profile)
        assert c["contact_verdict"] == v.verdict.status
        assert c["contact_peak_ratio"] == pytest.approx(float(np.max(v.peak_ratio)), rel=1e-9)


def test_a_failure_of_the_machine_stops_the_sweep_and_is_no_points_answer(tmp_path, capsys,
                                                                          monkeypatch):
    """A point whose work cannot start a process (injected) is not recorded as its answer: the
    sweep stops, the command exits 4 with one line naming the failure, and the output
    directory is not written (the rows done so far stay in in_progress/ for --resume)."""
    real = ocp.sweep.PointSolver.__call__

    def failing(self, point):
        if point["chamfer_deg"] == 45.0:
            raise EngineError("a worker process could not be started ([Errno 11] injected)")
        return real(self, point)

    monkeypatch.setattr(ocp.sweep.PointSolver, "__call__", failing)
    with LocalCluster(n_workers=1, threads_per_worker=1, processes=False,
                      dashboard_address=":0") as cluster, Client(cluster) as client:
        with pytest.raises(EngineError, match="chamfer_deg=45.0, on each of its 2 tries"):
            run_sweep([{"chamfer_deg": c} for c in CHAMFERS], N=20, client=client,
                      progress=False, stretch=1)

        class Here:
            def __init__(self, *args):
                pass

            def __enter__(self):
                return client

            def __exit__(self, *exc):
                return False

        monkeypatch.setattr(studies.sweep, "sweep_client", Here)
        out = tmp_path / "s"
        code = run(studies.sweep.main, ["--param", "chamfer_deg=30,45,60", "-N", "20",
                                        "--stretch", "1", "--quiet", "--out", str(out)])
    assert code == EXIT_ENGINE
    assert capsys.readouterr().err.splitlines() == [
        "failed: the sweep stopped at chamfer_deg=45.0, on each of its 2 tries: a worker "
        "process could not be started ([Errno 11] injected)"]
    assert not (out / "results.parquet").exists()
