"""The sweep engine on real Dask clusters: a local one of two workers, a scheduler and two
workers started as separate processes (as on a cluster), a worker killed mid-sweep, and a
sweep killed and resumed. Tiny grids at N = 30 keep each test within a few tens of seconds."""

from __future__ import annotations

import logging
import os
import signal
import socket
import subprocess
import sys
import threading
import time

import pyarrow.parquet as pq
import pytest
from conftest import ROOT

from ocp.sweep import HEARTBEAT_FAILED, PointSolver, grid, run_sweep, stretches, sweep_client

GRID = ["--param", "chamfer_deg=40,45,50,55", "--param", "mu=0,0.1"]
POINTS = grid({"chamfer_deg": [40.0, 45.0, 50.0, 55.0], "mu": [0.0, 0.1]})
# what a point's answer is; the rest (timings, which worker built what, warm starts) may
# differ between runs that split the walk differently
ANSWER = ["chamfer_deg", "mu", "status", "message", "T_min_s", "T_opt_s", "gain", "worst_case",
          "H_m", "certified_by", "max_violation_m", "fallback"]
ENV = {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1",
       "OPENBLAS_NUM_THREADS": "1"}


def sweep(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "studies.sweep", *GRID, "-N", "30",
                           "--stretch", "2", "--quiet", *args], cwd=ROOT, env=ENV,
                          capture_output=True, text=True, timeout=timeout)


def answers(path) -> list[dict]:
    return [{k: r[k] for k in ANSWER} for r in pq.read_table(path).to_pylist()]


def same_table(a: list[dict], b: list[dict]) -> None:
    assert len(a) == len(b)
    for ra, rb in zip(a, b):
        for k in ANSWER:
            if isinstance(ra[k], float):
                assert ra[k] == pytest.approx(rb[k], rel=1e-9, abs=1e-15), (k, ra, rb)
            else:
                assert ra[k] == rb[k], (k, ra, rb)


@pytest.fixture(scope="module")
def reference(tmp_path_factory):
    """The grid swept without interruption on the local cluster (two workers)."""
    out = tmp_path_factory.mktemp("sweep") / "reference"
    p = sweep("--workers", "2", "--out", str(out))
    assert p.returncode == 0, p.stderr
    return out


def test_a_local_cluster_of_two_workers_solves_every_point_as_one_process_does(reference):
    """Each point's answer on the cluster is the one a solver in this process gives; each
    worker built its NLP once; within a stretch the second point is warm-started."""
    rows = pq.read_table(reference / "results.parquet").to_pylist()
    assert [(r["chamfer_deg"], r["mu"]) for r in rows] == [(p["chamfer_deg"], p["mu"])
                                                            for p in POINTS]
    solver = PointSolver(N=30)
    for r, p in zip(rows, POINTS):
        alone = solver(p)
        assert r["status"] == alone["status"] == "ok"
        assert r["T_opt_s"] == pytest.approx(alone["T_opt_s"], rel=1e-9)
        # never worse than the baseline, and not because the solve failed and fell back to it
        assert r["T_opt_s"] <= r["T_min_s"] * (1 + 1e-6) and r["max_violation_m"] < 1e-9
        assert not r["fallback"] and r["ipopt_status"] == "Solve_Succeeded"
    assert 1 <= sum(r["nlp_built"] for r in rows) <= 2
    firsts = {run[0][0] for run in stretches(POINTS, 2)}
    assert all(r["warm_started"] == (i not in firsts) for i, r in enumerate(rows))
    assert not (reference / "in_progress").exists()
    with (reference / "results.csv").open() as fh:
        assert len(fh.readlines()) == len(POINTS) + 1


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_a_scheduler_and_two_workers_started_as_processes_give_the_same_table(reference,
                                                                               tmp_path):
    """`dask scheduler` and `dask worker tcp://...` as a user starts them on a cluster; the
    command reaches them with --scheduler and writes the table the local cluster wrote."""
    port = free_port()
    address = f"tcp://127.0.0.1:{port}"
    env = {**ENV, "DASK_DISTRIBUTED__SCHEDULER__ALLOWED_FAILURES": "1"}
    started = [subprocess.Popen(["dask", "scheduler", "--host", "127.0.0.1", "--port",
                                 str(port), "--no-dashboard"], cwd=tmp_path, env=env,
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)]
    try:
        for _ in range(2):
            started.append(subprocess.Popen(["dask", "worker", address, "--nthreads", "1",
                                             "--no-dashboard"], cwd=tmp_path, env=env,
                                            stdout=subprocess.DEVNULL,
                                            stderr=subprocess.DEVNULL))
        out = tmp_path / "on_cluster"
        p = sweep("--scheduler", address, "--out", str(out))
        assert p.returncode == 0, p.stderr
        same_table(answers(out / "results.parquet"), answers(reference / "results.parquet"))
    finally:
        for proc in reversed(started):
            proc.terminate()
        for proc in started:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                proc.kill()


def test_an_unreachable_scheduler_is_bad_input(tmp_path):
    p = subprocess.run([sys.executable, "-m", "studies.sweep", *GRID, "--scheduler",
                        f"tcp://127.0.0.1:{free_port()}", "--out", str(tmp_path / "x")],
                       cwd=ROOT, env={**ENV, "DASK_DISTRIBUTED__COMM__TIMEOUTS__CONNECT": "2s"},
                       capture_output=True, text=True, timeout=120)
    assert p.returncode == 2 and "--scheduler" in p.stderr and len(p.stderr.splitlines()) == 1
    assert not (tmp_path / "x").exists()


def test_workers_of_several_threads_are_refused_before_anything_is_written(tmp_path):
    """A worker keeps one set of solvers: a cluster whose workers run two threads (Dask's
    default is one per core) is refused in one line, by the command before it writes
    anything and by the library before it submits a task."""
    import logging

    from distributed import Client, LocalCluster

    from models.errors import InputError

    with LocalCluster(n_workers=1, threads_per_worker=2, processes=True, dashboard_address=":0",
                      silence_logs=logging.ERROR) as cluster:
        p = subprocess.run([sys.executable, "-m", "studies.sweep", *GRID, "--scheduler",
                            cluster.scheduler_address, "--out", str(tmp_path / "x")],
                           cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=120)
        assert p.returncode == 2 and len(p.stderr.splitlines()) == 1, p.stderr
        assert "runs 2 threads" in p.stderr and "--nthreads 1" in p.stderr
        assert not (tmp_path / "x").exists()
        with Client(cluster, set_as_default=False) as client, \
                pytest.raises(InputError, match="runs 2 threads"):
            run_sweep(POINTS[:1], N=30, progress=False, client=client)


def test_a_sweep_killed_midway_and_resumed_gives_the_uninterrupted_table(reference, tmp_path):
    """The command is killed (SIGKILL, its workers with it) after a few stretches have
    reached the disk; --resume DIR solves only the rest, and the table is the same."""
    out = tmp_path / "killed"
    p = subprocess.Popen([sys.executable, "-m", "studies.sweep", *GRID, "-N", "30",
                          "--stretch", "2", "--workers", "2", "--quiet", "--out", str(out)],
                         cwd=ROOT, env=ENV, stdout=subprocess.DEVNULL,
                         stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        deadline = time.monotonic() + 180
        while len(list((out / "in_progress").glob("part-*.parquet"))) < 2:
            assert p.poll() is None and time.monotonic() < deadline
            time.sleep(0.05)
    finally:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait(timeout=30)
    assert not (out / "results.parquet").exists()
    kept = sum(pq.read_table(f).num_rows for f in (out / "in_progress").glob("part-*.parquet"))
    assert 4 <= kept < len(POINTS)
    again = subprocess.run([sys.executable, "-m", "studies.sweep", *GRID, "-N", "30",
                            "--stretch", "2", "--workers", "2", "--resume", str(out)],
                           cwd=ROOT, env=ENV, capture_output=True, text=True, timeout=240)
    assert again.returncode == 0, again.stderr
    assert f"{kept} of {len(POINTS)} points already there" in again.stdout
    same_table(answers(out / "results.parquet"), answers(reference / "results.parquet"))
    assert not (out / "in_progress").exists()
    changed = sweep("-N", "40", "--resume", str(out))
    assert changed.returncode == 2 and "N was 30" in changed.stderr


def worker_running(client, key: str, pids: dict) -> tuple[str, int] | None:
    """(address, pid) of the worker processing `key`, if any. Each worker is asked its pid
    once (`pids` keeps the answers): a worker just killed may still be listed, and asking
    it again would wait for the connection's timeout while its task runs elsewhere."""
    for address, keys in client.processing().items():
        if key in keys:
            if address not in pids:
                try:
                    pids[address] = client.run(os.getpid, workers=[address]).get(address)
                except Exception:  # noqa: BLE001 - the worker went while asked: look again
                    return None
            if pids[address] is not None:
                return address, pids[address]
    return None


def kill_while_running(client, key: str, times: int, stop: threading.Event) -> int:
    """Kill the worker processing `key`, `times` times (a worker killed is restarted by its
    nanny and the task handed out again); returns how many kills were made."""
    killed, last, pids = 0, None, {}
    deadline = time.monotonic() + 120
    while killed < times and not stop.is_set() and time.monotonic() < deadline:
        found = worker_running(client, key, pids)
        if found is not None and found != last:
            os.kill(found[1], signal.SIGKILL)
            killed, last = killed + 1, found
        time.sleep(0.05)
    return killed


@pytest.mark.parametrize("kills", [1, 2])
def test_a_worker_killed_midway_is_retried_once_then_its_points_are_recorded(kills):
    """Killed once, the stretch it was solving runs again elsewhere and every point solves;
    killed on both tries, that stretch's points are recorded as lost with the reason, and
    the sweep finishes all the others."""
    points = grid({"chamfer_deg": [40.0, 45.0, 50.0], "mu": [0.0, 0.1, 0.2]})
    runs = stretches(points, 3)
    with sweep_client(workers=2) as client:
        # the workers keep glibc's adaptive heap (see `sweep_client`)
        assert set(client.run(os.environ.get, "MALLOC_TRIM_THRESHOLD_").values()) == {None}
        # forked from a fork server that imported the engine and CasADi, before any task
        assert set(client.run(eval, "'casadi' in __import__('sys').modules").values()) == {True}
        result: dict = {}
        done = threading.Event()

        def sweep_in_background() -> None:
            try:
                result["rows"] = run_sweep(points, N=30, progress=False, client=client,
                                           stretch=3)
            finally:
                done.set()

        thread = threading.Thread(target=sweep_in_background)
        thread.start()
        target = None
        deadline = time.monotonic() + 120
        while target is None and time.monotonic() < deadline:
            target = next((k for keys in client.processing().values() for k in keys
                           if str(k).endswith("-stretch-1")), None)
            time.sleep(0.02)
        killed = kill_while_running(client, target, kills, done)
        thread.join(timeout=240)
    assert killed == kills and "rows" in result
    rows = result["rows"]
    lost = {i for i, _ in runs[1]}
    for i, r in enumerate(rows):
        if kills == 2 and i in lost:
            assert r["status"] == "lost" and "worker died" in r["message"]
            assert "KilledWorker" in r["message"]
        else:
            assert r["status"] == "ok", r
            assert r["T_opt_s"] <= r["T_min_s"] * (1 + 1e-6) and not r["fallback"]


def test_the_local_workers_leave_out_the_heartbeat_lost_to_the_stop_and_nothing_else():
    """Dask logs a heartbeat that fails as the cluster stops under a worker as an error with
    its traceback; on the local cluster's workers that one message is left out, and any
    other error still reaches their logs (and the terminal)."""
    worker_log = logging.getLogger("distributed.worker")
    with sweep_client(workers=1) as client:
        client.run(worker_log.error, f"{HEARTBEAT_FAILED}.")
        client.run(worker_log.error, "another error")
        logged = [m for w in client.get_worker_logs().values() for level, m in w
                  if level == "ERROR"]
    assert any("another error" in m for m in logged)
    assert not any(HEARTBEAT_FAILED in m for m in logged)
