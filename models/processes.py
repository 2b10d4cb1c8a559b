"""Work spread over forked processes: a map, and a single computation beside the caller's.

A forked child inherits the loaded compiled libraries, so the simulations it runs start at
once. A daemonic process may not have children (Python refuses the fork): a Dask worker is
one, and so is every child made here. There the work runs in the calling process, one item
after another, with the same numbers (every item is computed on its own either way).

What fails because of the machine rather than the problem (a process that cannot be started,
one that dies before it answers) is an `EngineError`: a caller that records each problem's
failure as its answer (a sweep) must not record this one.
"""

from __future__ import annotations

import multiprocessing
import os
from collections.abc import Callable, Iterable, Iterator
from concurrent.futures.process import BrokenProcessPool, ProcessPoolExecutor
from typing import Generic, TypeVar

from models.errors import EngineError

R = TypeVar("R")
T = TypeVar("T")


def can_fork() -> bool:
    """Whether this process may start children (a daemonic one, a Dask worker, may not)."""
    return not multiprocessing.current_process().daemon


def process_count(requested: int | None = None) -> int:
    """How many processes to spread work over: `requested` (default one per core), or 1 where
    this process may not fork."""
    if not can_fork():
        return 1
    return max(1, requested if requested is not None else os.cpu_count() or 1)


def forked_map(function: Callable[[T], R], items: Iterable[T], workers: int) -> Iterator[R]:
    """`function` over `items`, in order, in up to `workers` forked processes (they inherit
    this process's state), or here where one would do or none may be forked; each result is
    yielded as it arrives. EngineError if a process cannot be started or dies."""
    items = list(items)
    workers = min(process_count(workers), len(items))
    if workers <= 1:
        yield from map(function, items)
        return
    try:
        with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork")) as pool:
            yield from pool.map(function, items)
    except BrokenProcessPool as exc:
        raise EngineError(f"a worker process died before it answered ({exc})") from None
    except OSError as exc:
        if _raised_by_the_work(exc):
            raise
        raise EngineError(f"a worker process could not be started ({exc})") from None


def _raised_by_the_work(exc: BaseException) -> bool:
    """An exception the work raised in a child carries the child's traceback as its cause."""
    return type(exc.__cause__).__name__ == "_RemoteTraceback"


class Forked(Generic[R]):
    """`function(*args)` started in a forked process; `result()` waits for its value (or
    raises its exception). Where this process may not fork, it runs here when `result()` is
    first asked. As a context manager, a child whose result was never asked for is stopped
    when the block ends (a failure elsewhere). The parent starts no thread for it (a pool
    would), so the forks it makes later stay safe."""

    def __init__(self, function: Callable[..., R], *args: object) -> None:
        self._function, self._args = function, args
        self._outcome: tuple[bool, object] | None = None
        self._process = None
        if not can_fork():
            return
        context = multiprocessing.get_context("fork")
        self._receive, send = context.Pipe(duplex=False)
        self._process = context.Process(target=_run, args=(send, function, args), daemon=True)
        try:
            self._process.start()
        except OSError as exc:
            raise EngineError(f"a process could not be started ({exc})") from None
        finally:
            send.close()

    def result(self) -> R:
        if self._outcome is None and self._process is None:
            self._outcome = (True, self._function(*self._args))
        if self._outcome is None:
            try:
                self._outcome = self._receive.recv()
            except EOFError:
                self._process.join()
                self._outcome = (False, EngineError(
                    f"a forked computation ended with status {self._process.exitcode} "
                    "before its result"))
            finally:
                self._receive.close()
            self._process.join()
        ok, value = self._outcome
        if not ok:
            raise value
        return value

    def __enter__(self) -> Forked[R]:
        return self

    def __exit__(self, *exc: object) -> None:
        if self._outcome is None and self._process is not None:
            if self._process.is_alive():
                self._process.terminate()
            self._process.join()
            self._receive.close()


def _run(send, function: Callable, args: tuple) -> None:
    try:
        outcome = (True, function(*args))
    except Exception as exc:   # carried to the parent, raised there by `result`
        outcome = (False, exc)
    try:
        send.send(outcome)
    except Exception as exc:   # an unpicklable value or exception: its message instead
        send.send((False, RuntimeError(f"a forked computation's outcome could not be sent "
                                       f"back: {exc}")))
    finally:
        send.close()
