"""Speed of the main command and of its parts: medians over repeated runs.

    python -m studies.benchmark [--repeats 3] [-N 50 100 200] [--solvers ipopt fatrop ...]
                                [--dynamics nonlinear|linearised|both] [--command-repeats 3]
                                [--holes default s17 right near]
    python -m studies.benchmark --sweep [--points 100] [--repeats 1]
    python -m studies.benchmark --robustness [--repeats 3]
    python -m studies.benchmark --cycle [--repeats 3]

Side by side, in one run, for the default task and three moved holes (MODEL.md §17's at
(−0.082, 0.490) m, and two of this benchmark's: (0.30, 0.30) m, where the optimiser beats the
paper by 12 %, and (0.05, 0.26) m, where the baseline is optimal):

- the main command, `python -m studies.min_time --chamfer 45`, timed from process start to
  files written as a subprocess (a moved hole as a robot file with its θ0), its paper part
  (--no-recommended), with --no-contact and with --no-contact --no-figures (the whole
  command, with the recommended plan safe over the box, is timed by --cycle);
- its parts in this process, for each N: the baseline, the NLP build and the solve with each
  solver (iterations, T*, and T* against IPOPT's), the verification of every reported profile
  by DOP853, and the contact check of every distinct profile.

With --sweep: a chamfer × friction sweep (10 × 10 points by default) through the sweep
engine, with one worker and with one per core, cold and warm-started from a neighbour:
points per second, the median time per point, IPOPT's median solve time and iterations,
and the sweep command itself in a fresh process.
With --robustness: 256 points of the misalignment box through the contact for the paper's
strategy made safe, with and without the compile, the rigid claim's search, and (unless
--no-exchange) that strategy's robust plan by exchange from the eight cases.
With --cycle: the contact-consistent plan of the default task (the heuristic starts'
searches, the optimum from every start, with and without each case's own optimum beside it,
and COBYLA on the same NLP as a yardstick, its answer judged by the same rule),
then `studies.cycle` and the main command (`--cases-only`, and safe over the box) from process
start to files written, each beside its processes' CPU time over the cores.
A benchmark, not a test: it prints, it does not assert.
"""

from __future__ import annotations

import argparse
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import yaml

from models.robot import DEFAULT_ROBOT, load_robot
from models.scara import ScaraModel
from ocp.contact_plan.insertion import InsertionTask
from ocp.contact_plan.validation import validate_in_contact
from ocp.fork_server import SWEEP_WORKER, start_fork_server, wait_for_fork_server
from ocp.problem.cases import build_cases
from ocp.problem.task import load_task
from ocp.rigid_plan.baseline import plan_baseline
from ocp.rigid_plan.min_time import MinTimePlanner
from ocp.rigid_plan.transcription import SOLVERS
from ocp.rigid_plan.verification import verify
from ocp.sweep import grid, point_inputs, run_sweep
from studies._cli import Progress, run

# where the hole is: the sweep's hole parameters (θ0 by inverse kinematics, elbow +)
HOLES = {
    "default": {},
    "s17": {"hole.elbow": 1, "hole.x_m": -0.08201074796187513, "hole.y_m": 0.4902176005086436},
    "right": {"hole.elbow": 1, "hole.x_m": 0.30, "hole.y_m": 0.30},
    "near": {"hole.elbow": 1, "hole.x_m": 0.05, "hole.y_m": 0.26},
}
COMMAND = [sys.executable, "-m", "studies.min_time", "--chamfer", "45", "--quiet"]
VARIANTS = {"--no-recommended": ["--no-recommended"], "--no-contact": ["--no-contact"],
            "--no-contact --no-figures": ["--no-contact", "--no-figures"]}


def robot_file(hole: dict, folder: Path) -> Path | None:
    """The default robot file with θ0 set for the hole (None: the default robot)."""
    if not hole:
        return None
    _, robot = point_inputs(hole, None, None)
    data = yaml.safe_load(DEFAULT_ROBOT.read_text())
    data["configuration"]["theta0"] = {
        "value": [float(np.degrees(v)) for v in robot.theta0], "unit": "deg",
        "source": f"benchmark: hole at ({hole['hole.x_m']:g}, {hole['hole.y_m']:g}) m"}
    path = folder / "robot.yaml"
    path.write_text(yaml.safe_dump(data, sort_keys=False, allow_unicode=True))
    return path


def command_seconds(robot: Path | None, extra: list[str], repeats: int, folder: Path) -> float:
    """Median wall time of the main command as a subprocess, start to files written."""
    times = []
    for k in range(repeats):
        out = folder / f"out{k}"
        args = [*COMMAND, "--out", str(out), *extra] + (["--robot", str(robot)] if robot else [])
        start = time.perf_counter()
        subprocess.run(args, check=True, cwd=Path(__file__).resolve().parent.parent)
        times.append(time.perf_counter() - start)
    return float(np.median(times))


def command_benchmark(holes: list[str], repeats: int, say: Progress) -> None:
    print(f"main command `python -m studies.min_time --chamfer 45`, process start to files "
          f"written, median of {repeats}, s")
    print(f"{'hole':<8} " + " ".join(f"{name:>26}" for name in VARIANTS))
    for name in holes:
        with tempfile.TemporaryDirectory(prefix="benchmark-") as tmp:
            robot = robot_file(HOLES[name], Path(tmp))
            cells = []
            for variant, extra in VARIANTS.items():
                say(f"main command, hole {name}, {variant}")
                cells.append(command_seconds(robot, extra, repeats, Path(tmp)))
        print(f"{name:<8} " + " ".join(f"{c:26.2f}" for c in cells), flush=True)


def parts_benchmark(holes: list[str], Ns: list[int], solvers: list[str], dynamics: list[bool],
                    repeats: int, say: Progress) -> None:
    print(f"parts in one process, medians of {repeats}; T* of the NLP, dT* = T*/T*_ipopt - 1; "
          f"verify: DOP853 of every reported profile; contact: every distinct profile")
    print(f"{'hole':<8} {'robot':<10} {'N':>4} {'solver':<7} {'baseline':>8} {'build s':>8} "
          f"{'solve s':>8} {'iter':>5} {'T* ms':>13} {'dT*':>9} {'T ms':>11} {'verify s':>8} "
          f"{'contact s':>9}  status")
    for name in holes:
        task, robot = point_inputs(HOLES[name], None, None)
        model = ScaraModel(robot)
        cases = build_cases(task)
        insertion = InsertionTask.of(model, task, cases)
        baseline_s = []
        for _ in range(repeats):
            start = time.perf_counter()
            b = plan_baseline(model, cases)
            baseline_s.append(time.perf_counter() - start)
        for linear in dynamics:
            for N in Ns:
                T_ipopt = None
                for solver in solvers:
                    rows = []
                    for k in range(repeats):
                        say(f"hole {name}, {'linearised' if linear else 'nonlinear'}, N = {N}, "
                            f"{solver}, run {k + 1}")
                        start = time.perf_counter()
                        planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=N,
                                                 linear=linear, solver=solver)
                        build = time.perf_counter() - start
                        r = planner.plan(b)
                        profiles = [b.min_curve, b.constant_speed, r.profile]
                        start = time.perf_counter()
                        cache: dict = {}
                        for p in profiles:
                            verify(model, cases, p, cache=cache)
                        check = time.perf_counter() - start
                        contact = np.nan
                        if solver == solvers[0] and k == 0:   # the same profiles for all
                            start = time.perf_counter()
                            distinct = {p.t.tobytes() + p.z.tobytes(): p for p in profiles}
                            for p in distinct.values():
                                validate_in_contact(insertion, p)
                            contact = time.perf_counter() - start
                        s = r.solution
                        rows.append((build, s.solve_s, s.iterations, s.T, r.crossing, check,
                                     contact, s.status))
                    build, solve, iters, T, crossing, check = (
                        float(np.median([row[j] for row in rows])) for j in range(6))
                    contact = rows[0][6]
                    if solver == "ipopt":
                        T_ipopt = T
                    dT = f"{T / T_ipopt - 1:9.1e}" if T_ipopt else f"{'':>9}"
                    print(f"{name:<8} {'linearised' if linear else 'nonlinear':<10} {N:4d} "
                          f"{solver:<7} {np.median(baseline_s):8.3f} {build:8.3f} {solve:8.3f} "
                          f"{iters:5.0f} {T * 1e3:13.9f} {dT} {crossing * 1e3:11.7f} "
                          f"{check:8.3f} {'' if np.isnan(contact) else f'{contact:.2f}':>9}  {rows[-1][7]}",
                          flush=True)


def sweep_benchmark(points: int, repeats: int, say: Progress) -> int:
    """Points per second of a chamfer (30–75°) × friction (0–0.45) sweep on the Dask engine
    with one worker and one per core (cold and warm-started), beside the process pool it
    replaced (the same stretches of the walk through the same per-process solver, so only
    the scheduling differs); medians over `repeats` sweeps (each is minutes, so 1 by
    default). Totals include starting and stopping the cluster or the pool, as the command
    does; the last row is the command itself, `python -m studies.sweep` in a fresh process,
    from its start to its files written (imports, cluster and tables included). Then the
    scheduler's own cost per task, from many tiny tasks on the local cluster, and what it
    means for a cluster of 100 workers."""
    from concurrent.futures import ProcessPoolExecutor

    from ocp.sweep import STRETCH, SweepSettings, solve_stretch, stretches, sweep_client

    side = max(1, int(round(np.sqrt(points))))
    pts = grid({"chamfer_deg": list(np.linspace(30.0, 75.0, side)),
                "mu": list(np.linspace(0.0, 0.45, side))})
    cores = os.cpu_count() or 1

    def pool_sweep(n: int, warm: bool) -> list[dict]:
        settings = SweepSettings.of(warm_start=warm)
        with ProcessPoolExecutor(max_workers=n) as pool:
            futures = [pool.submit(solve_stretch, settings, run) for run in stretches(pts)]
            return [row for f in futures for _, row in f.result()]

    def dask_sweep(n: int, warm: bool) -> list[dict]:
        with sweep_client(workers=n) as client:    # started and stopped, as the command does
            return run_sweep(pts, progress=False, warm_start=warm, client=client)

    def command_sweep(n: int, warm: bool) -> list[dict]:
        with tempfile.TemporaryDirectory() as folder:
            subprocess.run([sys.executable, "-m", "studies.sweep", "--quiet", "--out", folder,
                            "--param", f"chamfer_deg=30:75:{side}", "--param",
                            f"mu=0:0.45:{side}", "--workers", str(n), "--stretch", str(STRETCH)]
                           + ([] if warm else ["--cold"]), check=True,
                           cwd=Path(__file__).resolve().parent.parent)
            return pq.read_table(Path(folder) / "results.parquet").to_pylist()

    # the Dask workers are forked from a fork server that imports the engine once a process;
    # the command starts it before its own imports (which take as long), so here it is
    # started, and waited for, before anything is timed: the rows compare the engines
    start = time.perf_counter()
    start_fork_server(SWEEP_WORKER)
    wait_for_fork_server()
    print(f"fork server of the Dask workers started in {time.perf_counter() - start:.2f} s "
          "(once a process; the command starts it beside its own imports)")
    configs = [("pool", cores, True), ("dask", cores, True), ("dask", cores, False),
               ("dask", 1, True), ("command", cores, True)]
    engines = {"pool": pool_sweep, "dask": dask_sweep, "command": command_sweep}
    print(f"sweep of {len(pts)} points (chamfer 30-75 deg x mu 0-0.45), N = 100, "
          f"{cores}-core machine, stretches of {STRETCH} points; medians of {repeats} "
          f"sweep(s); the built NLP reused per worker; load average before "
          f"{os.getloadavg()[0]:.1f} (other work on the machine slows every row)")
    print(f"{'engine':<7} {'workers':>7} {'warm start':>10} {'total s':>8} {'points/s':>9} "
          f"{'s/point':>8} {'solve s':>8} {'iter':>5} {'builds':>6} {'ok':>4} {'failed':>6}")
    runs: dict[tuple, list[tuple[float, list[dict]]]] = {c: [] for c in configs}
    for k in range(repeats):   # the configurations interleaved: a change of load hits all
        for engine, n, warm in configs:
            say(f"{engine} sweep with {n} worker(s), {'warm' if warm else 'cold'}, run {k + 1}")
            start = time.perf_counter()
            rows = engines[engine](n, warm)
            runs[(engine, n, warm)].append((time.perf_counter() - start, rows))
    per_point_s = {}
    for (engine, n, warm), done in runs.items():
        total = float(np.median([t for t, _ in done]))
        per_point = [r["elapsed_s"] for _, rows in done for r in rows]
        solved = [r for _, rows in done for r in rows if r["status"] == "ok"]
        last = [r for r in done[-1][1] if r["status"] == "ok"]
        per_point_s[(engine, n, warm)] = float(np.median(per_point))
        print(f"{engine:<7} {n:7d} {'yes' if warm else 'no':>10} {total:8.1f} "
              f"{len(pts) / total:9.2f} {np.median(per_point):8.2f} "
              f"{np.median([r['solve_s'] for r in solved]):8.2f} "
              f"{np.median([r['iterations'] for r in solved]):5.0f} "
              f"{sum(bool(r['nlp_built']) for r in last):6d} {len(last):4d} "
              f"{len(pts) - len(last):6d}", flush=True)
    pool_s = [t for t, _ in runs[("pool", cores, True)]]
    dask_s = [t for t, _ in runs[("dask", cores, True)]]
    ratios = [d / p for d, p in zip(dask_s, pool_s)]
    print("side by side, each repeat's pool run followed by its Dask run (warm, "
          f"{cores} workers): pool {' '.join(f'{t:.2f}' for t in pool_s)} s, Dask "
          f"{' '.join(f'{t:.2f}' for t in dask_s)} s; Dask / pool "
          f"{' '.join(f'{r:.3f}' for r in ratios)}, median {np.median(ratios):.3f}")
    print(f"load average after the sweeps: {os.getloadavg()[0]:.1f}")
    tasks = 2000
    say(f"scheduler overhead: {tasks} tiny tasks on a local cluster of {cores} workers")
    with sweep_client(workers=cores) as client:
        client.gather(client.map(abs, range(-50, 0), pure=False))   # workers warmed up
        start = time.perf_counter()
        client.gather(client.map(abs, range(tasks), pure=False))
        overhead = (time.perf_counter() - start) / tasks
    point_s = per_point_s[("dask", cores, True)]
    rate = 100 / point_s   # points per second of 100 workers
    print(f"scheduler overhead: {overhead * 1e3:.2f} ms per task ({tasks} tiny tasks, "
          f"{1 / overhead:.0f} tasks/s through the local scheduler)")
    print(f"a 100-worker cluster at {point_s:.2f} s/point finishes {rate:.0f} points/s: "
          f"{rate / STRETCH:.0f} tasks/s in stretches of {STRETCH}, the scheduler busy "
          f"{rate / STRETCH * overhead:.0%} of its time (one task per point: "
          f"{rate * overhead:.0%}); it keeps up while the overhead per task stays below "
          f"{STRETCH * point_s / 100 * 1e3:.0f} ms ({point_s / 100 * 1e3:.1f} ms per point)")
    return 0


def children_cpu_s() -> float:
    """User and system CPU seconds of this process's finished child processes (and theirs)."""
    used = resource.getrusage(resource.RUSAGE_CHILDREN)
    return used.ru_utime + used.ru_stime


def cycle_benchmark(repeats: int, say: Progress) -> int:
    """The contact-consistent plan: the optimum of the default task in this process (its
    parts: the heuristic starts' searches, the optimum from every start, the references), and
    `studies.cycle` and the main command with the recommended plan as subprocesses, start to
    files written, each beside its CPU time (its processes') over the cores: the least wall
    time its work can take here; medians of `repeats` (each is minutes, so 1 by default)."""
    import tempfile

    from models.contact_stepper import ContactStepper
    from ocp.contact_plan.comparison import safe_heuristics
    from ocp.contact_plan.contact_optimum import contact_optimum
    from ocp.contact_plan.insertion import InsertionTask

    task = load_task()
    model = ScaraModel(load_robot())
    cases = build_cases(task)
    rows: dict[str, list[float]] = {}
    for k in range(repeats):
        say(f"the contact optimum of the default task, run {k + 1}")
        insertion = InsertionTask.of(model, task, cases)
        b = plan_baseline(model, cases)
        t0 = time.perf_counter()
        stepper = ContactStepper(model, cases, insertion.law, insertion.limits)
        constant, paper, _, _ = safe_heuristics(insertion, b, stepper)   # as studies.cycle
        t1 = time.perf_counter()
        opt = contact_optimum(insertion, paper, [constant], reference=False)
        t2 = time.perf_counter()
        opt_ref = contact_optimum(insertion, paper, [constant])
        t3 = time.perf_counter()
        derivative_free = cobyla_answer(opt.ocp, paper)
        for name, value in (("heuristic starts' searches s", t1 - t0),
                            ("optimum, four starts verified s", t2 - t1),
                            ("optimum with the references s", t3 - t2),
                            ("cycle ms", opt.strategy.cycle_s * 1e3),
                            ("spread of the starts %", opt.spread * 100),
                            ("slowest case alone ms", opt_ref.reference["slowest_cycle_s"] * 1e3),
                            ("COBYLA on the same NLP, from the paper's made safe: cycle ms",
                             derivative_free["cycle_s"] * 1e3),
                            ("  its evaluations", derivative_free["evaluations"]),
                            ("  its time s", derivative_free["solve_s"]),
                            ("  its worst ratio by the rule (safe: <= 1)",
                             derivative_free["worst_ratio"])):
            rows.setdefault(name, []).append(value)
        with tempfile.TemporaryDirectory() as folder:
            for name, command in (("studies.cycle s", ["studies.cycle"]),
                                  ("studies.min_time --cases-only s",
                                   ["studies.min_time", "--chamfer", "45", "--cases-only"]),
                                  ("studies.min_time (safe over the box) s",
                                   ["studies.min_time", "--chamfer", "45"])):
                say(f"{name}, run {k + 1}")
                t0, used = time.perf_counter(), children_cpu_s()
                subprocess.run([sys.executable, "-m", *command, "--quiet", "--out",
                                str(Path(folder) / command[0])], check=True,
                               cwd=Path(__file__).resolve().parent.parent)
                rows.setdefault(name, []).append(time.perf_counter() - t0)
                # its processes' CPU over the cores: no schedule of this work is faster
                rows.setdefault(f"{name[:-2]}: its CPU / {os.cpu_count()} cores s", []).append(
                    (children_cpu_s() - used) / (os.cpu_count() or 1))
    print(f"the contact-consistent plan, default task, {os.cpu_count()}-core machine; medians "
          f"of {repeats} run(s); a command's CPU (user and system, with its worker processes) "
          "over the cores is the least wall time its work can take here")
    for name, values in rows.items():
        print(f"  {name:<58} {np.median(values):10.2f}   (runs: "
              + ", ".join(f"{v:.2f}" for v in values) + ")")
    return 0


def cobyla_answer(ocp, start) -> dict:
    """A yardstick for the contact optimum's SQP: scipy's COBYLA (derivative-free, the route
    the SQP replaced) on the same NLP (family, objective, limits) from the same first start,
    the load rows taken as their largest over time, one constraint (as the derivative-free
    route took them), and its answer judged by the same safety rule."""
    from scipy.optimize import minimize

    from ocp.contact_plan.contact_optimum import fitted_start

    n = ocp.shoot.n_rows
    lbx, ubx = ocp.bounds()
    evaluations = 0

    def limits(x: np.ndarray) -> np.ndarray:          # ≥ 0 within every limit
        nonlocal evaluations
        evaluations += 1
        out = np.array(ocp.shoot(x)).ravel()
        return np.r_[1.0 - ocp.margin - out[:n].max(), -ocp.energy_limits(out[n:]),
                     -np.array(ocp.motion_limits(x)).ravel(), x - lbx, ubx - x]

    t0 = time.perf_counter()
    found = minimize(lambda x: float(ocp.cycle(x)) / ocp.T_ref, fitted_start(ocp, start),
                     method="COBYLA", constraints=[{"type": "ineq", "fun": limits}],
                     options={"maxiter": 3000, "rhobeg": 0.05, "tol": 1e-7})
    solve_s = time.perf_counter() - t0
    s = ocp.strategy(found.x, "COBYLA")
    verdict = ocp.task.verdict(s.t, s.z)
    return {"cycle_s": s.cycle_s, "evaluations": evaluations, "solve_s": solve_s,
            "worst_ratio": float(verdict.peaks.max()), "safe": verdict.safe}


def robustness_benchmark(repeats: int, say: Progress, exchange: bool = True) -> int:
    """256 Sobol points of the box through the contact for the paper's strategy made safe
    (computed once, not timed): the compiled stepper in stacks and the energy bound of each,
    each run with an empty library cache (so the compile is counted), then warm (without the
    compile), and without the bounds; the rigid claim's search (the min-curve against 256
    points and the climbs); with `exchange`, the robust plan by exchange from the eight cases
    to convergence (`studies.robustness`'s contact exchange, nothing remembered from before;
    about a minute a run); medians of `repeats`."""
    from models import contact_stepper, wall_bound
    from models.contact_stepper import ContactStepper
    from ocp.contact_plan.robustness import ContactChecker, robust_strategy
    from ocp.contact_plan.strategies import capped_insertion, largest_safe_cap
    from ocp.problem.misalignments import MisalignmentBox, sobol_points
    from ocp.problem.uncertainty import UncertaintySet
    from ocp.rigid_plan.robustness import rigid_claim

    task = load_task()
    model = ScaraModel(load_robot())
    cases = build_cases(task)
    insertion = InsertionTask.of(model, task, cases)
    b = plan_baseline(model, cases)
    say("the paper's strategy made safe (not timed)")
    paper, _ = largest_safe_cap(insertion, b.min_curve, b.H,
                                stepper=ContactStepper(model, cases, insertion.law,
                                                       insertion.limits))
    box = UncertaintySet.nominal(task, model.robot)      # the misalignment box alone
    points = sobol_points(box, 256)

    def forget_compiled() -> None:
        """The loaded libraries forgotten: the next call loads (or compiles) them again."""
        for cached in (contact_stepper.stepper_run, contact_stepper.direct_run,
                       wall_bound.bound_functions, wall_bound.mapped):
            cached.cache_clear()

    def paper_safe(it: InsertionTask, stepper: ContactStepper):
        return largest_safe_cap(it, b.min_curve, b.H, stepper=stepper)[0]
    rows: dict[str, list[float]] = {}
    kept = os.environ.get("SCARA_CACHE")
    for k in range(repeats):
        say(f"256 points through the contact, run {k + 1}")
        with tempfile.TemporaryDirectory() as folder:
            os.environ["SCARA_CACHE"] = folder
            forget_compiled()
            checker = ContactChecker(insertion, box, paper)
            t0 = time.perf_counter()
            checker.peaks(points)
            rows.setdefault("256 points, stepper + bounds, with the compile s", []).append(
                time.perf_counter() - t0)
            t0 = time.perf_counter()
            checker.peaks(points)
            rows.setdefault("256 points, stepper + bounds, compiled s", []).append(
                time.perf_counter() - t0)
            t0 = time.perf_counter()
            checker.peaks(points, bounds=False)
            rows.setdefault("256 points, stepper alone, compiled s", []).append(
                time.perf_counter() - t0)
        if kept is None:
            os.environ.pop("SCARA_CACHE", None)
        else:
            os.environ["SCARA_CACHE"] = kept
        forget_compiled()
        t0 = time.perf_counter()
        rigid_claim(model, task, cases, MisalignmentBox.of(task, positive=True))
        rows.setdefault("rigid claim, paper's signs (256 points, 12 climbs) s", []).append(
            time.perf_counter() - t0)
        if exchange:
            say(f"the robust plan by exchange, run {k + 1}")
            contact_stepper.CASE_MEMO.clear()     # from nothing remembered, as a command
            capped_insertion.cache_clear()
            t0 = time.perf_counter()
            robust = robust_strategy(model, task, cases, paper_safe, box, rounds=12)
            rows.setdefault("robust plan by exchange, from the eight cases s", []).append(
                time.perf_counter() - t0)
            plans = (len(robust.rounds), robust.rounds[-1]["cycle_s"], robust.converged)
    print(f"the misalignment box, default task, the paper's strategy made safe, "
          f"{os.cpu_count()}-core machine (load average {os.getloadavg()[0]:.1f}); medians of "
          f"{repeats} run(s)")
    for name, values in rows.items():
        print(f"  {name:<56} {np.median(values):8.2f}   (runs: "
              + ", ".join(f"{v:.2f}" for v in values) + ")")
    if exchange:
        print(f"  the exchange: {plans[0]} plans, cycle {paper.cycle_s * 1e3:.2f} -> "
              f"{plans[1] * 1e3:.2f} ms, {'converged' if plans[2] else 'not converged'}")
    return 0


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m studies.benchmark", description=__doc__,
                                     formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--repeats", type=int, default=None,
                        help="runs per median of the parts (default 3; 1 with --sweep)")
    parser.add_argument("--command-repeats", type=int, default=3,
                        help="runs per median of the main command (default 3; 0: not timed)")
    parser.add_argument("-N", type=int, nargs="+", default=[50, 100, 200])
    parser.add_argument("--solvers", nargs="+", choices=SOLVERS,
                        default=["ipopt", "ipopt-stagewise"],
                        help="default: IPOPT and IPOPT with stage-wise derivatives; add fatrop "
                             "(minutes at N = 200: it takes the exact Hessian of the robot)")
    parser.add_argument("--holes", nargs="+", choices=list(HOLES), default=list(HOLES))
    parser.add_argument("--dynamics", choices=("both", "nonlinear", "linearised"),
                        default="nonlinear", help="robot model inside the optimiser")
    parser.add_argument("--quiet", action="store_true")
    parser.add_argument("--sweep", action="store_true", help="benchmark the sweep engine")
    parser.add_argument("--cycle", action="store_true",
                        help="benchmark the contact-consistent plan (minutes)")
    parser.add_argument("--robustness", action="store_true",
                        help="benchmark the search over the misalignment box")
    parser.add_argument("--no-exchange", action="store_true",
                        help="with --robustness: leave out the robust plan by exchange (about "
                             "a minute a run)")
    parser.add_argument("--points", type=int, default=100,
                        help="--sweep: points, as a square chamfer × friction grid")
    args = parser.parse_args(argv)
    say = Progress(args.quiet)
    if args.sweep:
        return sweep_benchmark(args.points, args.repeats or 1, say)
    if args.cycle:
        return cycle_benchmark(args.repeats or 1, say)
    if args.robustness:
        return robustness_benchmark(args.repeats or 3, say, not args.no_exchange)
    print(f"{os.cpu_count()}-core machine; holes: " + "; ".join(
        f"{name} " + (f"({h['hole.x_m']:.3f}, {h['hole.y_m']:.3f}) m" if h else "(the task's)")
        for name, h in HOLES.items() if name in args.holes))
    if args.command_repeats > 0:
        command_benchmark(args.holes, args.command_repeats, say)
    dynamics = {"both": [False, True], "nonlinear": [False], "linearised": [True]}[args.dynamics]
    solvers = sorted(args.solvers, key=lambda s: s != "ipopt")   # IPOPT first: the reference
    parts_benchmark(args.holes, args.N, solvers, dynamics, args.repeats or 3, say)
    return 0


if __name__ == "__main__":
    raise SystemExit(run(main))
