"""What every study shares: the exit statuses, one-line errors, and all-or-nothing output."""

from __future__ import annotations

import argparse
import math
import os
import shutil
import signal
import sys
import tempfile
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

from models.errors import EngineError, InfeasibleError, InputError

EXIT_BAD_INPUT = 2
EXIT_INFEASIBLE = 3
EXIT_ENGINE = 4                 # the machine failed: a process could not start or was lost
EXIT_INTERRUPTED = 130          # the shell's 128 + SIGINT

# Sizes refused up front (MODEL.md §9, decision 37): each would otherwise run for hours or
# exhaust memory before saying anything.
MAX_INTERVALS = 1000            # -N: the NLP grows as cases x N (N = 200 solves in seconds)
DT_US_RANGE = (1.0, 1000.0)     # --dt-us: 1 µs is ~10^4 samples a profile (verified 10x finer)
MAX_SAMPLES = 1_000_000         # samples of one simulated series (studies.responses)
MAX_SERVO_HZ = 1.0e5            # --servo-hz: 100 kHz, past any servo loop
MAX_POINTS = 100_000            # points of a sweep or a placement grid
MAX_STIFFNESS_VALUES = 100      # --points of studies.contact_stiffness
MAX_WORKERS = 256               # --workers of a local cluster (each a process)


class Terminated(SystemExit):
    """SIGTERM as an exception, so that `finally` blocks (the staged output's) run."""


def _terminate(signum: int, _frame: object) -> None:
    raise Terminated(128 + signum)


def run(main: Callable[[list[str] | None], int], argv: list[str] | None = None) -> int:
    """Call a study's main; bad input exits 2, an infeasible task 3 and a failure of the
    machine (`EngineError`) 4, each with one line;
    SIGINT and SIGTERM end it with nothing left in --out (the scratch is removed on the way)."""
    handlers = {}
    if threading.current_thread() is threading.main_thread():
        # SIGINT explicitly too: a Python started with SIGINT ignored keeps it ignored
        handlers = {signal.SIGTERM: signal.signal(signal.SIGTERM, _terminate),
                    signal.SIGINT: signal.signal(signal.SIGINT, signal.default_int_handler)}
    try:
        return main(argv)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except InfeasibleError as exc:
        print(f"infeasible: {exc}", file=sys.stderr)
        return EXIT_INFEASIBLE
    except EngineError as exc:
        print(f"failed: {exc}", file=sys.stderr)
        return EXIT_ENGINE
    except KeyboardInterrupt:
        print("interrupted: nothing half-written", file=sys.stderr)
        return EXIT_INTERRUPTED
    except Terminated as exc:
        print("terminated: nothing half-written", file=sys.stderr)
        return int(exc.code)
    finally:
        for signum, handler in handlers.items():
            signal.signal(signum, handler)


def check_out(out: Path, flag: str = "--out") -> None:
    """Refuse, before any work, an output path that cannot become a directory to write in."""
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"{flag}: {str(out)!r} exists and is not a directory")
    if out.is_dir() and not os.access(out, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: {str(out)!r} is not writable")
    # the scratch goes beside `out`: its nearest existing ancestor must be a writable directory
    parent = out.absolute().parent
    while not parent.exists() and parent != parent.parent:
        parent = parent.parent
    if not parent.is_dir():
        raise InputError(f"{flag}: {str(out)!r} cannot be created: {str(parent)!r} is a file")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise InputError(f"{flag}: {str(out)!r} cannot be created: {str(parent)!r} is not "
                         "writable")


def check_range(value: float, flag: str, low: float, high: float, unit: str = "",
                low_open: bool = False) -> float:
    """A finite number in [low, high] (or (low, high]), else an InputError naming the limit."""
    above = value > low if low_open else value >= low
    inside = math.isfinite(value) and above and value <= high
    if not inside:
        u = f" {unit}" if unit else ""
        raise InputError(f"{flag}: must lie in {'(' if low_open else '['}{low:g}, {high:g}]{u}, "
                         f"got {value:g}")
    return value


def check_count(value: int, flag: str, low: int, high: int) -> int:
    """An integer size in [low, high], else an InputError naming the limit."""
    if not low <= value <= high:
        raise InputError(f"{flag}: must lie in [{low}, {high}], got {value}")
    return value


def check_arguments(args: argparse.Namespace) -> None:
    """What every command checks before any work: --out usable, and --dt-us and -N (where
    the command has them) within their limits."""
    check_out(args.out)
    if getattr(args, "dt_us", None) is not None:
        check_range(args.dt_us, "--dt-us", *DT_US_RANGE, unit="µs")
    if getattr(args, "N", None) is not None:
        check_count(args.N, "-N", 5, MAX_INTERVALS)


def common_arguments(parser: argparse.ArgumentParser, default_out: str) -> None:
    parser.add_argument("--robot", type=Path, default=None,
                        help="robot parameter file (default: models/ibm7545.yaml)")
    parser.add_argument("--out", type=Path, default=Path(default_out),
                        help=f"output directory (default: {default_out})")
    parser.add_argument("--quiet", action="store_true", help="print only errors")


@contextmanager
def staged_output(out: Path) -> Iterator[Path]:
    """A scratch directory whose files move into `out` only if the block succeeds."""
    out = Path(out)
    parent = out.resolve().parent
    parent.mkdir(parents=True, exist_ok=True)
    scratch = Path(tempfile.mkdtemp(prefix=f".{out.name}-", dir=parent))
    try:
        yield scratch
        with _signals_held():             # a signal waits until the files are all in
            if not out.exists():
                scratch.replace(out)
                umask = os.umask(0)
                os.umask(umask)
                out.chmod(0o777 & ~umask)     # mkdtemp's 0700 would hide the results
            else:
                for item in scratch.iterdir():
                    item.replace(out / item.name)
    finally:
        with _signals_held():
            shutil.rmtree(scratch, ignore_errors=True)


@contextmanager
def _signals_held() -> Iterator[None]:
    """SIGINT and SIGTERM wait while the output moves in or the scratch is removed (a signal
    there would leave half of either)."""
    held = {signal.SIGINT, signal.SIGTERM}
    main = threading.current_thread() is threading.main_thread()
    before = signal.pthread_sigmask(signal.SIG_BLOCK, held) if main else None
    try:
        yield
    finally:
        if before is not None:
            signal.pthread_sigmask(signal.SIG_SETMASK, before)


class Progress:
    """Progress lines on stderr for long work, silent with --quiet."""

    def __init__(self, quiet: bool):
        self.quiet = quiet

    def __call__(self, message: str) -> None:
        if not self.quiet:
            print(f"… {message}", file=sys.stderr, flush=True)


def task_inputs(args: argparse.Namespace) -> tuple:
    """The task, robot model and misalignment cases that `task_arguments` (and --robot)
    name. Imported here: the sweep commands load this module before the engine."""
    from models.robot import DEFAULT_ROBOT, load_robot
    from models.scara import ScaraModel
    from ocp.problem.cases import build_cases
    from ocp.problem.task import load_task

    task = load_task(args.task, chamfer_deg=args.chamfer, signs=args.signs)
    return task, ScaraModel(load_robot(args.robot or DEFAULT_ROBOT)), build_cases(task)


def task_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--chamfer", type=float, default=None,
                        help="chamfer angle α in degrees (default: the task's, 45)")
    parser.add_argument("--task", type=Path, default=None,
                        help="task file (default: ocp/problem/default_task.yaml)")
    parser.add_argument("--signs", choices=("paper", "all"), default=None,
                        help="paper: the cases as listed; all: every sign pattern")
    parser.add_argument("--dt-us", type=float, default=10.0,
                        help="spacing of the exported samples, µs (verified 10x finer)")
