"""A computation run in a forked process while the caller goes on: a future without threads.

The searches on the compiled fixed-step simulator run on one core, and beside them the exact
simulations and the other searches can use the second. A forked child inherits the loaded
compiled libraries, and since the parent starts no thread for it (a pool would), the forks
the parent makes later stay safe.
"""

from __future__ import annotations

import multiprocessing
from collections.abc import Callable
from typing import Generic, TypeVar

R = TypeVar("R")


class Forked(Generic[R]):
    """`function(*args)` started in a forked process; `result()` waits for its value (or
    raises its exception). As a context manager, a child whose result was never asked for
    is stopped when the block ends (a failure elsewhere)."""

    def __init__(self, function: Callable[..., R], *args: object) -> None:
        context = multiprocessing.get_context("fork")
        self._receive, send = context.Pipe(duplex=False)
        self._process = context.Process(target=_run, args=(send, function, args), daemon=True)
        self._process.start()
        send.close()
        self._outcome: tuple[bool, object] | None = None

    def result(self) -> R:
        if self._outcome is None:
            try:
                self._outcome = self._receive.recv()
            except EOFError:
                self._process.join()
                self._outcome = (False, RuntimeError(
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
        if self._outcome is None:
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
