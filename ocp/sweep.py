"""The sweep engine: the minimum-time insertion over a grid of task and robot parameters
(`python -m studies.sweep` is its command line).

Every point of the grid (the product of the parameters' values) is the main command's job:
the baseline (step responses, min-curve), the minimum-time problem solved from it, the
verification by DOP853 and, with --contact, the validation under the compliant contact. A
parameter is a task field by its dotted name (`loads.mu`, `misalignment.d_m`; the short
names `chamfer_deg`, `mu`, `d_m`, `rho`, `dtheta_rad`, `normal_max_N` are accepted) or a
robot field as `robot.<name>` (`robot.I2`, `robot.k2` for one joint stiffness), or the hole's
place in the workspace, `hole.x_m`, `hole.y_m`, `hole.phi_deg`, `hole.elbow` (±1), which
sets the configuration θ0 by inverse kinematics. Values are
`start:stop:count` (evenly spaced, both ends included) or a comma list.

Points run on Dask (dask.distributed): a local cluster of single-threaded worker processes,
one per core, or any cluster reached by its scheduler's address. The grid is walked in
serpentine order and cut into stretches of neighbouring points, one task each. Each worker
process keeps the NLPs it built (`worker_solver`): a point with the same case structure only
changes the NLP's parameter values (the task's chamfer, friction, loads and misalignment
sizes, and the robot's inertia, stiffness, damping and configuration); only a change of case
structure or of gripper kind (rigid or compliant) builds a new one. Each solve starts from
its own baseline and, unless --cold, from the multipliers of the neighbour solved before it
in its stretch. Before the full problem, the worst case alone is solved: a relaxation, whose
minimum time bounds the point's from below; if it cannot beat the baseline either, the
baseline is certified without the full solve.

A point that fails — bad input (a chamfer on which the peg wedges, say), an infeasible
task, a solver error — is recorded with its status and message and does not stop the sweep;
so is a stretch whose worker died on both of its tries (`lost`), and a point not finished
within its time limit (`timeout`, `SweepSettings.point_timeout`).
"""

from __future__ import annotations

import atexit
import concurrent.futures
import contextlib
import functools
import itertools
import logging
import os
import shutil
import sys
import tempfile
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from concurrent.futures import CancelledError
from dataclasses import dataclass, replace
from pathlib import Path

import dask
import numpy as np
from distributed import Client, LocalCluster, as_completed, get_worker
from distributed.diagnostics.plugin import WorkerPlugin
from distributed.scheduler import KilledWorker
from tqdm import tqdm

from models.errors import EngineError, InfeasibleError, InputError
from models.kinematics import hand_position, joint_angles
from models.robot import DEFAULT_ROBOT, RobotParameters, load_robot
from models.scara import ScaraModel
from ocp.fork_server import SWEEP_WORKER, main_module_not_reimported, start_fork_server
from ocp.problem.cases import build_cases
from ocp.problem.task import Task, is_range, load_task
from ocp.rigid_plan.baseline import Baseline, plan_baseline
from ocp.rigid_plan.min_time import MinTimePlanner, MinTimeResult, relaxation_applies
from ocp.rigid_plan.verification import verify

ALIASES = {"chamfer_deg": "chamfer_deg", "mu": "loads.mu", "d_m": "misalignment.d_m",
           "rho": "misalignment.rho", "dtheta_rad": "misalignment.dtheta_rad",
           "normal_max_N": "loads.normal_max_N", "mode": "loads.mode"}
MAX_VALUES = 100_000   # of one parameter's start:stop:count (refused before linspace fills memory)
ROBOT_VECTORS = {"k1": ("k", 0), "k2": ("k", 1), "k3": ("k", 2),
                 "c1": ("c", 0), "c2": ("c", 1), "c3": ("c", 2)}


def parse_values(spec: str, name: str) -> list:
    """`start:stop:count` or a comma list; numbers where they parse, text otherwise."""
    if ":" in spec:
        parts = spec.split(":")
        try:
            start, stop, count = float(parts[0]), float(parts[1]), int(parts[2])
        except (ValueError, IndexError):
            raise InputError(f"--param {name}: expected start:stop:count, got {spec!r}") from None
        if len(parts) != 3 or count < 1:
            raise InputError(f"--param {name}: expected start:stop:count, got {spec!r}")
        if count > MAX_VALUES:
            raise InputError(f"--param {name}: {count} values is more than the limit of "
                             f"{MAX_VALUES}")
        return [float(v) for v in np.linspace(start, stop, count)]
    out = []
    for item in spec.split(","):
        item = item.strip()
        try:
            out.append(float(item))
        except ValueError:
            out.append(item)
    if not out or any(v == "" for v in out):
        raise InputError(f"--param {name}: empty value in {spec!r}")
    return out


def parse_param(text: str) -> tuple[str, list]:
    if "=" not in text:
        raise InputError(f"--param: expected name=values, got {text!r}")
    name, spec = text.split("=", 1)
    return name.strip(), parse_values(spec.strip(), name.strip())


def grid(params: dict[str, list]) -> list[dict]:
    """Every combination, the first parameter varying slowest."""
    names = list(params)
    return [dict(zip(names, combo)) for combo in itertools.product(*params.values())]


def base_robot(path: Path) -> RobotParameters:
    """The robot file, read and checked once per process while it is unchanged (its checks
    cost 10 ms, a sweep asks at every point; the parameters are immutable)."""
    return _read_robot(path.resolve(), path.stat().st_mtime_ns)


@functools.lru_cache(maxsize=16)
def _read_robot(path: Path, mtime_ns: int) -> RobotParameters:
    return load_robot(path)


PLACE = {"x_m", "y_m", "phi_deg", "elbow"}   # hole.<these> set the hole's place (θ0); other
                                            # hole.<fields> are the task's (clearance, depth)


def _is_place(name: str) -> bool:
    return name.startswith("hole.") and name[len("hole."):] in PLACE


def point_inputs(point: dict, task_path: Path | None, robot_path: Path | None):
    """The task and robot of one point (InputError for a bad name or value)."""
    task_overrides, robot_changes, hole = {}, {}, {}
    for name, value in point.items():
        if _is_place(name):
            hole[name[len("hole."):]] = value
        elif name.startswith("robot."):
            field = name[len("robot."):]
            robot_changes[field] = value
        else:
            task_overrides[ALIASES.get(name, name)] = value
    task = load_task(task_path, **task_overrides)
    robot = base_robot(Path(robot_path or DEFAULT_ROBOT))
    if robot_changes:
        changes = {}
        for field, value in robot_changes.items():
            if field in ROBOT_VECTORS:
                vec, j = ROBOT_VECTORS[field]
                current = list(changes.get(vec, getattr(robot, vec)))
                current[j] = float(value)
                changes[vec] = tuple(current)
            elif field in robot.as_dict() and field != "name":
                changes[field] = float(value)
            else:
                raise InputError(f"--param robot.{field}: unknown robot field")
        robot = robot.replace(**changes)
    if hole:
        x0, y0, phi0 = hand_position(robot, np.array(robot.theta0))
        theta = joint_angles(robot, float(hole.get("x_m", x0)), float(hole.get("y_m", y0)),
                             np.radians(float(hole["phi_deg"])) if "phi_deg" in hole else phi0,
                             int(hole.get("elbow", 1 if robot.theta0[1] > 0 else -1)))
        robot = robot.replace(theta0=tuple(float(v) for v in theta))
    return task, robot


@functools.lru_cache(maxsize=8)
def model_of(robot: RobotParameters) -> ScaraModel:
    """The robot's model, built once per process while its parameters recur (a sweep over the
    task keeps one robot: 11 ms a point, and the model keeps its simulators)."""
    return ScaraModel(robot)


def check_names(names: list[str], task_path: Path | None, robot_path: Path | None) -> None:
    """Every parameter names a task field, a robot field or a hole coordinate (InputError
    otherwise); the values are judged point by point."""
    raw = load_task(task_path).raw
    robot = load_robot(robot_path or DEFAULT_ROBOT).as_dict()
    for name in names:
        if _is_place(name):
            known = True
        elif name.startswith("robot."):
            field = name[len("robot."):]
            known = field in ROBOT_VECTORS or (field in robot and field != "name")
        else:
            target = raw
            for part in ALIASES.get(name, name).split("."):
                target = target.get(part) if isinstance(target, dict) else None
            # a field with a range is a value too (the sweep sets it: its range is dropped)
            known = target is not None and (not isinstance(target, dict) or is_range(target))
        if not known:
            raise InputError(f"--param {name}: unknown parameter (a task field such as "
                             "hole.clearance_m, robot.<field> or hole.x_m/y_m/phi_deg/elbow)")


class PointSolver:
    """Solves points one after another in one process, reusing built NLPs.

    A planner is kept per `MinTimePlanner.key` (case structures, gripper kind, N): a point of
    the same key only sets the NLP's parameter values. With `warm_start`, each solve starts from
    the multipliers of the last point solved with the same planner — along the sweep's
    serpentine order, its nearest solved neighbour — and its own baseline as primal start
    (the neighbour's states are not feasible for another chamfer; the baseline is)."""

    def __init__(self, task_path: Path | None = None, robot_path: Path | None = None,
                 N: int = 100, contact: bool = False, warm_start: bool = True,
                 relax: bool = True, verify: bool = True, full: bool = True,
                 solve_limit_s: float | None = None, robust: bool = False):
        self.task_path, self.robot_path, self.N = task_path, robot_path, N
        # IPOPT's own wall-time limit: a solve past a point's limit stops by itself, and
        # returns the baseline (the abandoned point's thread ends, `timed_point`)
        self.options = None if solve_limit_s is None else {"ipopt.max_wall_time": solve_limit_s}
        self.contact, self.warm_start, self.relax = contact, warm_start, relax
        self.robust = robust
        self.verify, self.full = verify, full
        self.planners: dict[tuple, MinTimePlanner] = {}
        self.multipliers: dict[tuple, np.ndarray] = {}

    def planner(self, model: ScaraModel, cases: list, b) -> tuple[MinTimePlanner, tuple, bool]:
        """The planner for this point (built if its key is new) and whether it was built."""
        key = MinTimePlanner.key(model, cases, self.N)
        planner = self.planners.get(key)
        if planner is None:
            planner = MinTimePlanner(model, cases, b.H, b.reference.crossing, N=self.N,
                                     options=self.options, warm_start=self.warm_start,
                                     expand_derivatives=True)
            self.planners[key] = planner
            return planner, key, True
        planner.retarget(model, cases, b.H, b.reference.crossing)
        return planner, key, False

    def solve(self, model: ScaraModel, cases: list, b) -> tuple:
        """The point's NLP solved from its baseline: (result, NLP built, multipliers used)."""
        planner, key, built = self.planner(model, cases, b)
        warm = self.multipliers.get(key) if self.warm_start else None
        result = planner.plan(b, multipliers=warm)
        if result.solution.success:
            self.multipliers[key] = result.solution.multipliers
        return result, built, warm

    def relaxation(self, model: ScaraModel, cases: list, b) -> tuple:
        """(The relaxation's result, or None where it is not tried; NLP built; multipliers
        used): the worst case alone (`relaxation_applies`); if it certifies the baseline
        (`result.certified`), the baseline is the point's answer."""
        if not self.relax or not relaxation_applies(b):
            return None, False, None
        return self.solve(model, [cases[b.worst]], b.alone(b.worst))

    def plan(self, point: dict, full: bool = True) -> PlannedPoint:
        """One point's baseline and minimum-time result, without the verification (the
        placement search's objective); raises InputError or InfeasibleError. With `full`
        False the full NLP is not solved where the relaxation does not certify the baseline
        (`result` is then None; `lower` bounds the point's minimum time from below)."""
        task, robot = point_inputs(point, self.task_path, self.robot_path)
        model = model_of(robot)
        cases = build_cases(task)
        b = plan_baseline(model, cases)
        relaxed, built, warm = self.relaxation(model, cases, b)
        lower = relaxed.T_nlp if relaxed is not None and relaxed.solution.success else 0.0
        certified = relaxed is not None and relaxed.certified
        result = relaxed if certified else None
        if not certified and full:
            result, built_full, warm = self.solve(model, cases, b)
            built = built or built_full
        return PlannedPoint(task, model, cases, b, result, certified, built, warm is not None,
                            lower)

    def __call__(self, point: dict) -> dict:
        """One point: the main command's numbers, or its status and message if it fails."""
        start = time.perf_counter()
        row: dict = {**point, "status": "ok", "message": ""}
        try:
            p = self.plan(point, self.full)
            model, cases, b, result = p.model, p.cases, p.baseline, p.result
            row.update({"T_min_s": b.reference.crossing, "T_lower_s": p.lower,
                        "worst_case": cases[b.worst].name, "H_m": b.H})
            if result is None:   # not certified, and the full NLP not asked for
                row["elapsed_s"] = time.perf_counter() - start
                return plain(row)
            row.update({
                "T_opt_s": result.crossing,
                "gain": 1.0 - result.crossing / b.reference.crossing,
                "vertical_reaction_N": p.task.vertical_reaction(),
                "allowable_lateral_N": p.task.allowable_lateral()[0],
                "ipopt_status": result.solution.status,
                "iterations": result.solution.iterations,
                "solve_s": result.solution.solve_s, "nlp_built": p.built,
                "warm_started": p.warm_started,
                "certified_by": ("the worst case alone" if p.relaxed else
                                 "all cases" if result.certified else ""),
                "fallback": result.fallback})
            if self.verify:
                row["max_violation_m"] = verify(model, cases, result.profile).max_violation
            if self.contact or self.robust:
                # here: a sweep without the contact check does not load it (nor scipy.optimize)
                from ocp.contact_plan.insertion import InsertionTask
                from ocp.contact_plan.validation import validate_in_contact

                insertion = InsertionTask.of(model, p.task, cases)
                v = validate_in_contact(insertion, result.profile)
                row.update({"contact_verdict": v.verdict.status,
                            "contact_peak_ratio": float(v.peak_ratio.max()),
                            "contact_worst_case": cases[v.worst].name})
                if self.robust:
                    row.update(robust_row(insertion, p.task, model, b))
        except InputError as exc:
            row.update(status="bad_input", message=str(exc))
        except InfeasibleError as exc:
            row.update(status="infeasible", message=str(exc))
        except EngineError:
            raise      # the machine's failure, not the point's answer: the task fails
        except Exception as exc:  # noqa: BLE001 - a sweep records any failure and goes on
            row.update(status="error", message=f"{type(exc).__name__}: {exc}")
        row["elapsed_s"] = time.perf_counter() - start
        return plain(row)


@dataclass
class PlannedPoint:
    """What `PointSolver.plan` found at one point."""

    task: Task
    model: ScaraModel
    cases: list
    baseline: Baseline
    result: MinTimeResult
    relaxed: bool         # certified by the worst case alone
    built: bool           # a new NLP was built for it
    warm_started: bool
    lower: float          # the worst case alone's minimum time (0: not known), a lower bound


def robust_row(insertion, task: Task, model: ScaraModel, b: Baseline) -> dict:
    """The point's recommended plan, as the main command hands it out: the contact-consistent
    optimum of its cases, made safe over its uncertainty set (the box × the ranges its task
    and robot state) by the exchange where it overloads a point of it."""
    from ocp.contact_plan.recommended import recommended_plan, robust_plan
    from ocp.problem.uncertainty import UncertaintySet

    plan = recommended_plan(insertion, b, reference=False)
    space = UncertaintySet(task, model.robot)
    handed, found, exchange = robust_plan(insertion, space, b, plan)
    return {"recommended_cycle_s": float(handed.strategy.cycle_s),
            "recommended_over": space.describe(),
            "recommended_worst_ratio": None if found is None else float(found.worst_ratio),
            "recommended_by_exchange": exchange is not None}


def plain(row: dict) -> dict:
    """numpy scalars as Python ones (rows travel through msgpack and into Arrow)."""
    return {k: (v.item() if isinstance(v, np.generic) else v) for k, v in row.items()}


def serpentine(shape: tuple[int, ...]) -> list[tuple[int, ...]]:
    """Grid indices in an order where each point is a neighbour of the one before (the
    inner parameters run back and forth)."""
    if len(shape) == 1:
        return [(i,) for i in range(shape[0])]
    rest = serpentine(shape[1:])
    return [(i, *r) for i in range(shape[0]) for r in (rest if i % 2 == 0 else rest[::-1])]


def walk_order(points: list[dict]) -> list[int]:
    """The points' positions in serpentine order if they form a full grid (as `grid`
    makes them), else as given."""
    if not points:
        return []
    names = list(points[0])
    if any(list(p) != names for p in points):
        return list(range(len(points)))
    values = [list(dict.fromkeys(p[n] for p in points)) for n in names]
    shape = tuple(len(v) for v in values)
    if int(np.prod(shape)) != len(points) or grid(dict(zip(names, values))) != points:
        return list(range(len(points)))
    strides = np.cumprod((1, *shape[:0:-1]))[::-1]
    return [int(np.dot(idx, strides)) for idx in serpentine(shape)]


# --------------------------------------------------------------------------------------------
# The engine: stretches of the walk as Dask tasks, planners kept per worker process
# --------------------------------------------------------------------------------------------

STRETCH = 5   # points per task at most: neighbours along the walk, solved in order on one worker
POINT_TIMEOUT_S = 600.0   # a point's time limit: 100x a contact-validated point at N = 100
RETRIES = 1   # a stretch whose task fails, or whose worker is lost, runs once more
QUIET_WORKERS = {"distributed.admin.tick.interval": "1s",
                 "distributed.admin.system-monitor.interval": "10s",
                 "distributed.worker.memory.monitor-interval": "1s"}
WAIT_FOR_WORKERS_S = 60.0


@dataclass(frozen=True)
class SweepSettings:
    """What every point of a sweep shares. The task and robot files travel as their text,
    so that workers on other machines need no copy of them."""

    task_text: str | None
    robot_text: str | None
    N: int = 100
    contact: bool = False
    warm_start: bool = True
    relax: bool = True
    verify: bool = True          # re-simulate each point's profile by DOP853
    full: bool = True            # solve the full NLP where the relaxation does not certify
    point_timeout: float = POINT_TIMEOUT_S   # s per point; past it the point is `timeout`
    robust: bool = False         # the recommended plan, safe over the point's uncertainty set

    @classmethod
    def of(cls, task_path: Path | None = None, robot_path: Path | None = None, N: int = 100,
           contact: bool = False, warm_start: bool = True, relax: bool = True,
           verify: bool = True, full: bool = True,
           point_timeout: float = POINT_TIMEOUT_S, robust: bool = False) -> SweepSettings:
        def text(path: Path | None, what: str) -> str | None:
            if path is None:
                return None
            if not Path(path).is_file():
                raise InputError(f"--{what}: file {str(path)!r} does not exist")
            return Path(path).read_text()
        return cls(text(task_path, "task"), text(robot_path, "robot"), N, contact, warm_start,
                   relax, verify, full, point_timeout, robust)


_SOLVERS: dict[SweepSettings, PointSolver] = {}   # per worker process, reused across tasks


def worker_solver(settings: SweepSettings) -> PointSolver:
    """This process's solver for these settings, built on first use: its planners (one per
    `MinTimePlanner.key`) outlive the task, so a worker builds each NLP once per sweep.
    Whether to verify and to solve the full NLP are set per call, on the same planners."""
    shared = replace(settings, verify=True, full=True)
    solver = _SOLVERS.get(shared)
    if solver is None:
        files = Path(tempfile.mkdtemp(prefix="sweep-inputs-"))
        atexit.register(shutil.rmtree, files, True)
        paths = []
        for name, text in (("task", settings.task_text), ("robot", settings.robot_text)):
            if text is None:
                paths.append(None)
            else:
                paths.append(files / f"{name}.yaml")
                paths[-1].write_text(text)
        solver = PointSolver(paths[0], paths[1], settings.N, settings.contact,
                             settings.warm_start, settings.relax,
                             solve_limit_s=settings.point_timeout, robust=settings.robust)
        _SOLVERS[shared] = solver
    solver.verify, solver.full = settings.verify, settings.full
    return solver


def solve_stretch(settings: SweepSettings, stretch: list[tuple[int, dict]]
                  ) -> list[tuple[int, dict]]:
    """One task: consecutive points of the walk, each warm-started from the one before. The
    first starts from its baseline alone, so that a row depends on its stretch only, not on
    which worker ran which stretch before (the same numbers on any cluster)."""
    threads = _worker_threads()
    if threads > 1:   # a worker that joined after the check (`check_single_threaded`)
        raise RuntimeError(too_many_threads("this worker", threads))
    solver = worker_solver(settings)
    solver.multipliers.clear()
    rows = []
    for i, point in stretch:
        row = timed_point(solver, point, settings.point_timeout)
        if row is None:
            # its thread may still be inside this solver's planners: the rest of the stretch
            # (and later tasks on this worker) build their own
            _SOLVERS.pop(replace(settings, verify=True, full=True), None)
            solver = worker_solver(settings)
            row = {**point, "status": "timeout",
                   "message": f"not finished within the per-point time limit of "
                              f"{settings.point_timeout:g} s (--point-timeout); abandoned"}
        rows.append((i, row))
    return rows


def _worker_threads() -> int:
    """The threads of the Dask worker running this task (1 outside a worker)."""
    try:
        return int(get_worker().state.nthreads)
    except ValueError:
        return 1


def timed_point(solver: PointSolver, point: dict, limit: float) -> dict | None:
    """The point's row, or None if it is not done within `limit` seconds. The solve runs in
    a daemon thread (CasADi releases the GIL while it computes) that is left behind on a
    timeout: a thread cannot be stopped from outside, and IPOPT's own wall-time limit
    (`PointSolver`) ends the solve part of it."""
    done: concurrent.futures.Future = concurrent.futures.Future()

    def work() -> None:
        try:
            done.set_result(solver(point))
        except BaseException as exc:  # noqa: BLE001 - handed to the waiting thread
            done.set_exception(exc)

    threading.Thread(target=work, name="sweep-point", daemon=True).start()
    try:
        return done.result(timeout=limit)
    except concurrent.futures.TimeoutError:
        return None


def stretches(points: list[dict], size: int = STRETCH) -> list[list[tuple[int, dict]]]:
    """The serpentine walk over the points cut into consecutive runs of `size` points."""
    order = walk_order(points)
    return [[(i, points[i]) for i in order[k:k + size]] for k in range(0, len(order), size)]


@contextlib.contextmanager
def sweep_client(scheduler: str | None = None, workers: int | None = None) -> Iterator[Client]:
    """A Dask client: on the cluster at `scheduler` (`dask scheduler` / `dask worker`), or on
    a local cluster of `workers` single-threaded processes (default: one per core) started
    here and stopped on leaving."""
    if scheduler:
        try:
            # how long to try: Dask's distributed.comm.timeouts.connect (30 s by default)
            client = Client(scheduler, set_as_default=False)
        except (OSError, TimeoutError, ValueError) as exc:
            raise InputError(f"--scheduler: cannot reach {scheduler!r} ({exc})") from None
        with client:
            try:
                client.wait_for_workers(1, timeout=WAIT_FOR_WORKERS_S)
            except TimeoutError:
                raise InputError(f"--scheduler: no worker joined {scheduler!r} within "
                                 f"{WAIT_FOR_WORKERS_S:g} s") from None
            check_single_threaded(client, "--scheduler")
            yield client
        return
    n = workers or os.cpu_count() or 1
    # allowed-failures: a task whose worker dies is tried on another once, then it is lost;
    # no statistical profiler on the workers (it samples the solver's deep stacks every
    # 10 ms for the dashboard this cluster does not serve: 5-10 % of a worker's time), and
    # the workers' monitors woken seldom (the event loop's blocking check 50 times a second,
    # the system and memory monitors 2 and 10 times: each wake takes the GIL from the solve);
    # and glibc's own heap management (the nanny's MALLOC_TRIM_THRESHOLD_ fixes the heap's
    # thresholds: every larger array is mapped afresh, 60 times the page faults and twice
    # the system time of a point, about 10 % of it); the workers forked from a fork server
    # (started once, single-threaded, Dask and numpy imported) rather than each spawned
    # afresh: 0.5-1 s less a sweep, most of it in stopping the workers, the same rows
    start_fork_server(SWEEP_WORKER)    # if not started yet: the workers import the engine once
    with dask.config.set({"distributed.scheduler.allowed-failures": RETRIES,
                          "distributed.worker.profile.enabled": False,
                          "distributed.nanny.pre-spawn-environ.MALLOC_TRIM_THRESHOLD_": None,
                          "distributed.worker.multiprocessing-method": "forkserver",
                          **QUIET_WORKERS}), \
            _unset("MALLOC_TRIM_THRESHOLD_"), main_module_not_reimported(), \
            LocalCluster(n_workers=n, threads_per_worker=1, processes=True,
                         dashboard_address=":0", silence_logs=logging.ERROR) as cluster, \
            Client(cluster, set_as_default=False) as client:
        client.register_plugin(QuietStop())
        yield client


HEARTBEAT_FAILED = "Failed to communicate with scheduler during heartbeat"


def _not_a_stop_heartbeat(record: logging.LogRecord) -> bool:
    return not record.getMessage().startswith(HEARTBEAT_FAILED)


class QuietStop(WorkerPlugin):
    """On the local cluster's workers: a heartbeat that fails because the cluster is being
    stopped is not logged. Dask logs it as an error with its traceback when the scheduler
    drops a worker's connection before the worker has heard that it is closing
    (dask/distributed#7105, #9032), after a sweep that went well. The scheduler lives in
    the command's process, so it is never lost otherwise."""

    name = "quiet-stop"

    def setup(self, worker) -> None:
        logging.getLogger("distributed.worker").addFilter(_not_a_stop_heartbeat)


def check_single_threaded(client: Client, what: str) -> None:
    """InputError naming the first worker that runs more than one thread: a worker keeps one
    set of built solvers (and their compiled buffers), which two of its threads would use at
    once, mixing their numbers."""
    for address, threads in sorted(client.nthreads().items()):
        if threads > 1:
            raise InputError(f"{what}: " + too_many_threads(f"the worker {address}", threads))


def too_many_threads(worker: str, threads: int) -> str:
    return (f"{worker} runs {threads} threads; start the workers with --nthreads 1 (a "
            "worker's solvers are used by one thread at a time)")


@contextlib.contextmanager
def _unset(name: str) -> Iterator[None]:
    """The variable out of this process's environment while the block runs (the workers
    spawned then do not inherit it), put back after: another cluster's nanny started in this
    process sets the trim threshold here for good."""
    kept = os.environ.pop(name, None)
    try:
        yield
    finally:
        if kept is not None:
            os.environ[name] = kept


_KEPT: dict[int, tuple[contextlib.ExitStack, Client]] = {}


def kept_local_client(workers: int | None = None) -> Client:
    """A local cluster kept for the rest of this process, for library callers that run
    several sweeps (the notebooks): started on first use, closed at exit, its workers'
    planners reused from one sweep to the next. The commands start and stop their own."""
    n = workers or os.cpu_count() or 1
    kept = _KEPT.get(n)
    if kept is not None and kept[1].status == "running":
        return kept[1]
    _close_kept()
    stack = contextlib.ExitStack()
    _KEPT[n] = (stack, stack.enter_context(sweep_client(workers=n)))
    return _KEPT[n][1]


@atexit.register
def _close_kept() -> None:
    while _KEPT:
        _, (stack, _client) = _KEPT.popitem()
        with contextlib.suppress(Exception):
            stack.close()


def lost_row(point: dict, exc: BaseException | None) -> dict:
    """The row of a point whose task failed for good (its worker lost, or an exception
    outside the point's own solve, each tried RETRIES + 1 times)."""
    if isinstance(exc, KilledWorker):
        status, reason = "lost", "its worker died while solving it, on every try"
    elif isinstance(exc, CancelledError) or exc is None:
        status, reason = "lost", "its task was cancelled"
    else:
        status, reason = "error", f"{type(exc).__name__}: {exc}"
    return {**point, "status": status,
            "message": " ".join(f"{reason} ({type(exc).__name__})".split())}


def run_sweep(points: list[dict], task_path: Path | None = None, robot_path: Path | None = None,
              N: int = 100, contact: bool = False, workers: int | None = None,
              progress: bool = True, warm_start: bool = True, *, scheduler: str | None = None,
              client: Client | None = None, on_rows: Callable[[list[dict]], None] | None = None,
              stretch: int | None = None, settings: SweepSettings | None = None,
              point_timeout: float = POINT_TIMEOUT_S, robust: bool = False) -> list[dict]:
    """All points, in the given order in the result, solved on Dask: on `client`, else on
    the cluster at `scheduler`, else on a local cluster of `workers` processes kept for
    this process (`kept_local_client`). The serpentine walk is cut into stretches of
    `stretch` points (default `stretch_for`), one task each, handed out by the scheduler as
    workers come free. `on_rows` receives each
    stretch's rows as it arrives (to stream them to disk); a progress bar shows the points
    done, failed and the rate. `settings`, if given, stands for the files and options; a
    point not done within `point_timeout` seconds is recorded as `timeout`."""
    if not points:
        return []
    settings = settings or SweepSettings.of(task_path, robot_path, N, contact, warm_start,
                                            point_timeout=point_timeout, robust=robust)
    if client is None and scheduler:
        with sweep_client(scheduler) as own:
            return _run(points, settings, own, progress, on_rows, stretch)
    return _run(points, settings, client or kept_local_client(workers), progress, on_rows,
                stretch)


def stretch_for(count: int) -> int:
    """Points per task for a sweep of `count` points: STRETCH, or fewer for a small sweep,
    so that it is cut into at least 8 tasks (a few slow points do not end up on one worker).
    It depends on the count alone: the rows do not depend on the cluster's size."""
    return max(1, min(STRETCH, count // 8))


def _run(points: list[dict], settings: SweepSettings, client: Client, progress: bool,
         on_rows: Callable[[list[dict]], None] | None, stretch: int | None) -> list[dict]:
    check_single_threaded(client, "the sweep's cluster")
    tag = uuid.uuid4().hex[:8]
    runs = stretches(points, max(1, stretch or stretch_for(len(points))))
    # one graph for every stretch, and the results gathered as they complete, in batches:
    # a submission and a gather per stretch cost the scheduler (in this process, on the
    # cores the workers use) 10 ms of CPU each
    futures = client.map(solve_stretch, [settings] * len(runs), runs, retries=RETRIES,
                         pure=False, key=[f"sweep-{tag}-stretch-{k}" for k in range(len(runs))])
    run_of = dict(zip(futures, runs))
    rows: list[dict | None] = [None] * len(points)
    failed = 0
    with tqdm(total=len(points), unit="pt", desc="sweep", disable=not progress,
              file=sys.stderr, smoothing=0.1) as bar:
        for future, got in as_completed(futures, loop=client.loop, with_results=True,
                                        raise_errors=False):
            run = run_of[future]
            if future.status != "finished":
                exc = future.exception() if future.status == "error" else None
                if isinstance(exc, EngineError):
                    where = ", ".join(f"{k}={v}" for k, v in run[0][1].items())
                    raise EngineError(f"the sweep stopped at {where}, on each of its "
                                      f"{RETRIES + 1} tries: {exc}") from None
                got = [(i, lost_row(point, exc)) for i, point in run]
            future.release()
            for i, row in got:
                rows[i] = row
            failed += sum(row["status"] != "ok" for _, row in got)
            if on_rows is not None:
                on_rows([row for _, row in got])
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(len(got))
    return rows  # type: ignore[return-value]
