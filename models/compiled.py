"""CasADi Functions compiled to machine code once, and kept.

A Function and the derivatives an optimiser asks of it are written as C by CasADi's code
generator, compiled with the system's C compiler into a shared library named by the hash of
that C code, and loaded back as `casadi.external` Functions; a later run (or another process)
with the same code loads the library without compiling. The library holds `jac_<name>` too,
so CasADi differentiates the loaded Function through the compiled Jacobian, when asked for. Without a C
compiler the Functions are returned as they are (CasADi's virtual machine evaluates them).

The cache lives in $SCARA_CACHE, else $XDG_CACHE_HOME/scara-insertion, else
~/.cache/scara-insertion.
"""

from __future__ import annotations

import hashlib
import os
import shutil
import subprocess
import tempfile
import threading
from collections.abc import Callable
from pathlib import Path

import casadi as ca
import numpy as np

FLAGS = ("-O2", "-shared", "-fPIC")


def cache_dir() -> Path:
    root = os.environ.get("SCARA_CACHE")
    if root:
        return Path(root)
    base = os.environ.get("XDG_CACHE_HOME") or str(Path.home() / ".cache")
    return Path(base) / "scara-insertion"


def compiled(functions: list[ca.Function], name: str,
             derived: Callable[[], list[ca.Function]] | None = None) -> list[ca.Function]:
    """The Functions as compiled code, loaded from the cache or compiled into it, followed
    by the `derived` ones (built from them, e.g. their derivatives, only when the library is
    compiled: they are fixed by the first). The key is the hash of the Functions'
    serialisation, CasADi's version and the flags. Unchanged if there is no C compiler."""
    key = "".join([*(f.serialize() for f in functions), str(derived is not None)])
    return _library(name, key, lambda: functions, derived)


def compiled_as(name: str, build: Callable[[], list[ca.Function]],
                derived: Callable[[list[ca.Function]], list[ca.Function]] | None = None
                ) -> list[ca.Function]:
    """As `compiled`, for Functions too large to build on every run: the key is `name` (which
    must say every size the Functions are built with) and the source of the `models`
    package, so that a cached library is loaded without building them at all."""
    key = name + "".join(path.read_text() for path in sorted(Path(__file__).parent.glob("*.py")))
    built: list[list[ca.Function]] = []

    def functions() -> list[ca.Function]:
        if not built:
            built.append(build())
        return built[0]

    more = (lambda: derived(functions())) if derived is not None else None
    return _library(name, key, functions, more)


def _library(name: str, key: str, functions: Callable[[], list[ca.Function]],
             derived: Callable[[], list[ca.Function]] | None) -> list[ca.Function]:
    compiler = shutil.which("gcc") or shutil.which("cc")
    extra = derived or (lambda: [])
    if compiler is None:
        return [*functions(), *extra()]
    digest = hashlib.sha256("".join([key, ca.__version__, " ".join(FLAGS)]).encode())
    library = cache_dir() / f"{name}_{digest.hexdigest()[:16]}.so"
    if not library.exists():
        generator = ca.CodeGenerator(f"{name}.c", {"with_header": False})
        listed = [*functions(), *extra()]
        for f in listed:
            generator.add(f)
        names = [f.name() for f in listed]
        library.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory() as scratch:
            source = generator.generate(str(Path(scratch)) + os.sep)
            partial = library.with_suffix(f".{os.getpid()}.tmp")
            subprocess.run([compiler, *FLAGS, source, "-o", str(partial), "-lm"], check=True,
                           capture_output=True)
            # the names first, then the library, each by an atomic rename: a concurrent run
            # that sees the library also sees its names
            names_file = library.with_suffix(f".names.{os.getpid()}.tmp")
            names_file.write_text("\n".join(names))
            names_file.replace(library.with_suffix(".names"))
            partial.replace(library)
    else:
        names = (library.with_suffix(".names")).read_text().split("\n")
    return [ca.external(n, str(library)) for n in names]


def per_thread_buffer(threads: threading.local, function: ca.Function) -> tuple:
    """`function`'s call buffer for the calling thread (made on its first call there): a
    buffer holds the pointers of one call, so two threads must not share one (a sweep leaves
    a timed-out point's thread running beside the next point's)."""
    made = getattr(threads, "buffer", None)
    if made is None:
        made = threads.buffer = function.buffer()
    return made


class Columns:
    """A Function of vectors evaluated at many points at once: `function` mapped over
    `batch` points (its `shared` inputs the same for every point), called through CasADi's
    buffer on numpy memory, batch by batch, so that nothing is copied through DMs.

        Columns(f, shared=[2, 3])(X, U, p, r) -> [Y₀, …]   (X: (n, rows) one point a row;
                                                       p, r: vectors; Y_k: (n, rows_k))

    With `compile_as`, `function` is the symbolic Function and the map itself is compiled
    under that name (`compiled`): its loop then calls the point's code directly, a third of
    the time of mapping an already compiled Function, which CasADi calls point by point
    through its general interface (measured: 153 against 493 ns a point for g, same bits).
    """

    def __init__(self, function: ca.Function, shared: list[int], batch: int = 4096,
                 compile_as: str | None = None):
        self.batch, self.shared = batch, list(shared)
        self.mapped = function.map(f"{function.name()}_columns", "serial", batch, self.shared,
                                   [])
        if compile_as is not None:
            self.mapped = compiled([self.mapped], f"{compile_as}_x{batch}")[0]
        self._threads = threading.local()
        self.sizes = [function.size1_out(k) for k in range(function.n_out())]
        self.inputs = function.n_in()

    def __call__(self, *args: np.ndarray) -> list[np.ndarray]:
        buffer, run = per_thread_buffer(self._threads, self.mapped)
        B = self.batch
        n = len(next(a for k, a in enumerate(args) if k not in self.shared))
        padded = -(-n // B) * B
        kept = []          # the buffer holds pointers: keep what they point to alive
        columns = {}
        for k, a in enumerate(args):
            a = np.ascontiguousarray(a, dtype=float)
            if k in self.shared:
                a = a.ravel().copy()
                buffer.set_arg(k, memoryview(a))
            elif len(a) == padded:
                columns[k] = a
            else:
                full = np.zeros((padded, a.shape[1]))
                full[:n] = a
                full[n:] = a[-1]          # padding repeats the last point (finite values)
                columns[k] = full
            kept.append(a)
        out = [np.empty((padded, size)) for size in self.sizes]
        for start in range(0, padded, B):
            for k, full in columns.items():
                buffer.set_arg(k, memoryview(full[start:start + B]))
            for j, res in enumerate(out):
                buffer.set_res(j, memoryview(res[start:start + B]))
            run()
        return [res[:n] for res in out]


class Direct:
    """A Function with dense inputs and outputs called on numpy memory through CasADi's
    buffer: nothing is copied through DMs (for large outputs, a tenth of the call or more).

        Direct(f)(a₀, a₁, …) -> [y₀, …]   (each y_k of f's output shape, Fortran order)
    """

    def __init__(self, function: ca.Function):
        for k in range(function.n_out()):
            if not function.sparsity_out(k).is_dense():
                raise ValueError(f"{function.name()}: output {k} is not dense")
        self.function, self._threads = function, threading.local()
        self.sizes = [function.nnz_in(k) for k in range(function.n_in())]
        self.shapes = [(function.size1_out(k), function.size2_out(k))
                       for k in range(function.n_out())]

    def __call__(self, *args: np.ndarray | float) -> list[np.ndarray]:
        buffer, run = per_thread_buffer(self._threads, self.function)
        kept = [np.asarray(a, dtype=float).ravel(order="F").copy() for a in args]
        for k, (a, size) in enumerate(zip(kept, self.sizes)):
            if a.size != size:
                raise ValueError(f"input {k}: {a.size} numbers, {size} expected")
            buffer.set_arg(k, memoryview(a))
        out = [np.empty(shape, order="F") for shape in self.shapes]
        for j, res in enumerate(out):
            buffer.set_res(j, memoryview(res.reshape(-1, order="F")))
        run()
        return out
