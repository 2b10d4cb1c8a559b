"""Multiprocessing's fork server, started early: Dask's local workers are forked from it.

A fork server is a fresh interpreter that imports the given modules once and then forks a
worker process per request, each starting with those modules imported (a spawned worker
imports them itself, at its first task). Started before the caller's own heavy imports, its
imports run on the other core meanwhile.
"""

from __future__ import annotations

import contextlib
import importlib.machinery
import multiprocessing
import multiprocessing.forkserver
import sys
import time
from collections.abc import Iterator

# what a sweep's worker imports before its first point: the engine, and the parts of SciPy its
# points use, which the models import where they are used (a command's start does not need
# them; a worker that imports them at its first point loses 0.4 s there)
SWEEP_WORKER = ["ocp.sweep", "scipy.integrate", "scipy.interpolate", "scipy.linalg",
                "scipy.optimize"]


def start_fork_server(preload: list[str]) -> None:
    """Start this process's fork server, importing `preload`, and return at once (the server
    imports in the background; a fork asked for meanwhile waits for it). Nothing if the
    server runs already: its imports are those it was started with."""
    multiprocessing.set_forkserver_preload(preload)
    multiprocessing.forkserver.ensure_running()


def wait_for_fork_server() -> None:
    """Return once the fork server has done its imports (it forks a process that does
    nothing); start it first if it is not running."""
    with main_module_not_reimported():
        ready = multiprocessing.get_context("forkserver").Process(target=time.sleep, args=(0,))
        ready.start()
        ready.join()


@contextlib.contextmanager
def main_module_not_reimported() -> Iterator[None]:
    """Worker processes are forked from a fork server or spawned, and either way the child
    imports the parent's main module again: a script runs again unless it guards its top
    level (the notebooks, run as scripts, do not), and the module of `python -m` is imported
    with all it imports (a second each for `studies.benchmark`). While the block runs (for a
    local cluster: while it lives, its nanny may restart a worker), the main module is named
    by a spec of its own name, which `multiprocessing` skips: the children import only the
    modules of the tasks they run."""
    main = sys.modules.get("__main__")
    if main is None:
        yield
        return
    kept = getattr(main, "__spec__", None)
    main.__spec__ = importlib.machinery.ModuleSpec("__main__", None)
    try:
        yield
    finally:
        main.__spec__ = kept
