"""Fast calls of CasADi functions: in place on numpy arrays, and compiled to C once.

:class:`InPlace` evaluates a function on preallocated numpy arrays (no conversion to and
from DM at each call). :func:`compiled` compiles functions to C in a shared library cached
on disk.

The online solver spends most of a warm-started SQP step evaluating the Hessian of the
Lagrangian and the constraint Jacobian; CasADi's SX virtual machine runs them at about
5 ns per instruction, the same expressions compiled to C about 6 times faster (four-tank,
N_p = 4: Hessian 40 → 7 µs, Jacobian 18 → 4 µs). Compiling costs about a second, so the
shared library is cached under a name derived from the SHA-256 of its generated C source
and of the compiler command: a design is compiled once per machine, not once per process.

The C code is what ``casadi.CodeGenerator`` writes for the same expression graph, and it
is compiled without floating-point contraction (``-ffp-contract=off``) and without any
fast-math flag, so it performs the same IEEE operations in the same order as the virtual
machine: the results are bit-for-bit those of the uncompiled functions (checked on load).

Cache directory: ``$RNMPCT_CACHE_DIR``, else ``$XDG_CACHE_HOME/rnmpct``, else
``~/.cache/rnmpct``. Any failure (no C compiler, unwritable cache, a compile error, a
library that does not reproduce the uncompiled values) returns ``None`` and the caller
keeps the uncompiled functions; nothing is raised.

There is no size limit. Compiling takes longer than linearly in the size of the code
(four-tank, gcc -O1: 22k instructions 2.4 s, 234k 23 s, 860k 200 s), so
:class:`BackgroundCompile` runs the compiler in a background thread (a subprocess: the
thread only waits for it and touches no CasADi object) while the caller keeps serving the
uncompiled functions; :meth:`BackgroundCompile.result` loads and checks the library once
the compiler has finished. A library already in the cache is loaded at once.
"""

from __future__ import annotations

import contextlib
import enum
import functools
import hashlib
import os
import shutil
import subprocess
import tempfile
import time
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

import casadi as ca
import numpy as np

from .._build import c_compiler, cache_dir


class InPlace:
    """A CasADi function evaluated in place on preallocated numpy arrays.

    Calling a CasADi function from Python converts every numpy argument to a DM and every
    result back, about 20 µs per argument here (more than a warm-started SQP step spends
    in its Hessian); ``Function.buffer()`` evaluates on the arrays' memory directly
    (< 1 µs): write ``ins[i]``, call, read ``outs[j]``. Arrays are the inputs' and
    outputs' entries in column-major order; a function with a structurally sparse input or
    output is called the ordinary way instead. The values are bit-for-bit those of
    ``fun(...)``. The buffer holds its own memory of ``fun``.

    Parameters
    ----------
    fun : the function; ``ins[i]`` has ``fun.numel_in(i)`` entries, ``outs[j]``
        ``fun.numel_out(j)``.
    """

    def __init__(self, fun: ca.Function) -> None:
        self.fun = fun
        self._name = fun.name()
        self.ins = [np.zeros(fun.numel_in(i)) for i in range(fun.n_in())]
        self.outs = [np.zeros(fun.numel_out(i)) for i in range(fun.n_out())]
        dense = all(fun.sparsity_in(i).is_dense() for i in range(fun.n_in())) and all(
            fun.sparsity_out(i).is_dense() for i in range(fun.n_out())
        )
        self._buf: Any = None
        if dense:
            self._buf, self._eval = fun.buffer()
            # the buffer's methods without their Python wrappers (a frame less a call)
            raw = getattr(ca, "_casadi", None)
            if hasattr(raw, "FunctionBuffer_ret") and hasattr(raw, "FunctionBuffer_stats"):
                self._ret = functools.partial(raw.FunctionBuffer_ret, self._buf)
                self._stats = functools.partial(raw.FunctionBuffer_stats, self._buf)
            else:  # pragma: no cover - another CasADi build
                self._ret, self._stats = self._buf.ret, self._buf.stats
            for i, a in enumerate(self.ins):
                self._buf.set_arg(i, memoryview(a))
            for i, a in enumerate(self.outs):
                self._buf.set_res(i, memoryview(a))

    def name(self) -> str:
        """The function's name."""
        return self._name

    def __call__(self) -> None:
        """Evaluate ``outs = fun(ins)``; raises RuntimeError when the evaluation fails."""
        if self._buf is None:
            res = self.fun.call(self.ins)
            for a, r in zip(self.outs, res, strict=True):
                a[:] = np.asarray(r, dtype=float).reshape(-1, order="F")
            return
        self._eval()
        if self._ret():
            raise RuntimeError(f"{self.fun.name()}: evaluation failed")

    def stats(self) -> dict[str, Any]:
        """The statistics of the last evaluation (a solver's ``success``, ``iter_count``)."""
        return self._stats() if self._buf is not None else self.fun.stats()


@contextlib.contextmanager
def quiet_stdout() -> Iterator[None]:
    """Silence C-level stdout (qpOASES prints its banner when a QP solver is created)."""
    try:
        fd = os.dup(1)
    except OSError:  # no usable stdout: nothing to silence
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            try:
                yield
            finally:
                os.dup2(fd, 1)
    finally:
        os.close(fd)


#: Compiler flags: optimised, but IEEE semantics preserved (no contraction into FMA).
CFLAGS = ("-O1", "-ffp-contract=off", "-fPIC", "-shared")


def _same_values(a: ca.Function, b: ca.Function, seed: int = 0) -> bool:
    """``a`` and ``b`` give bit-identical outputs at a few random inputs."""
    rng = np.random.default_rng(seed)
    for _ in range(3):
        args = [rng.uniform(0.1, 1.0, a.sparsity_in(i).shape) for i in range(a.n_in())]
        ra, rb = a.call(args), b.call(args)
        for x, y in zip(ra, rb, strict=True):
            if np.asarray(x).tobytes() != np.asarray(y).tobytes():
                return False
    return True


def _source(funs: Sequence[ca.Function], cc: str) -> tuple[str, Path]:
    """The C source of ``funs`` and the cache path of its library."""
    gen = ca.CodeGenerator("rnmpct_jit.c")
    for f in funs:
        gen.add(f)
    source = gen.dump()
    key = hashlib.sha256("\0".join([source, cc, *CFLAGS]).encode()).hexdigest()[:24]
    return source, cache_dir() / f"rnmpct_{key}.so"


def _build(source: str, lib: Path, cc: str, timeout: float) -> bool:
    """Compile ``source`` into ``lib`` (atomically); False on any failure. No CasADi call:
    safe in a background thread."""
    try:
        lib.parent.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryDirectory(dir=lib.parent, prefix=".build-") as tmp:
            c_file = Path(tmp) / "rnmpct_jit.c"
            c_file.write_text(source)
            out = Path(tmp) / lib.name
            subprocess.run(
                [cc, *CFLAGS, str(c_file), "-o", str(out), "-lm"],
                check=True,
                capture_output=True,
                timeout=timeout,
            )
            os.replace(out, lib)  # atomic: concurrent workers may race, same content
    except (OSError, subprocess.SubprocessError):
        return False
    return True


def _load(funs: Sequence[ca.Function], lib: Path) -> list[ca.Function] | None:
    """The functions of ``lib``, if they reproduce ``funs`` bit for bit, else None."""
    try:
        out_funs = [ca.external(f.name(), str(lib)) for f in funs]
    except (OSError, RuntimeError):
        return None
    if not all(_same_values(f, g) for f, g in zip(funs, out_funs, strict=True)):
        return None
    return out_funs


def compiled(funs: Sequence[ca.Function], timeout: float = 300.0) -> list[ca.Function] | None:
    """``funs`` compiled to C in one shared library (cached), or ``None`` on any failure.

    Parameters
    ----------
    funs : the functions to compile into one library.
    timeout : seconds allowed to the C compiler.

    Returns
    -------
    list of casadi.Function or None
        The functions with the names, signatures and sparsity patterns of ``funs``
        (``casadi.external`` of the library), reproducing their values bit for bit.
    """
    cc = c_compiler()
    if cc is None or not funs:
        return None
    try:
        source, lib = _source(funs, cc)
    except (OSError, RuntimeError):
        return None
    if not lib.exists() and not _build(source, lib, cc, timeout):
        return None
    return _load(funs, lib)


class CompileState(enum.Enum):
    """Where a :class:`BackgroundCompile` stands."""

    COMPILING = "compiling"
    """The compiler is running in the background thread."""
    READY = "ready"
    """The library is built (or was in the cache) and reproduces the functions."""
    FAILED = "failed"
    """No compiler, a compile error or a library that does not reproduce the functions."""


#: The background build: compile into a private folder, rename into the cache, clean up.
_BUILD_SCRIPT = (
    'cc="$1"; c="$2"; o="$3"; lib="$4"; d="$5"; shift 5; '
    '"$cc" "$@" "$c" -o "$o" -lm && mv -f "$o" "$lib"; rc=$?; rm -rf "$d"; exit $rc'
)


class BackgroundCompile:
    """``funs`` compiled to C by a background process, cached as by :func:`compiled`.

    The C source is generated in the calling process; a library already in the cache is
    loaded at once (state READY or FAILED on return). Otherwise the compiler starts as a
    detached child process (``sh``: compile into the folder ``.build-KEY`` of the cache,
    rename the library into place atomically, remove the folder) and the caller goes on
    with the uncompiled functions; :meth:`result` loads the library once the child has
    finished. The folder, created atomically, is the lock: a second process (or
    controller) wanting the same library while it is being built waits for that build
    instead of starting another (the folder holds the builder's pid: a build whose process
    is gone counts as failed and its folder is removed, so a later process builds again).
    No thread is involved and no CasADi object is shared. The child outlives its parent
    when that exits first, so the library lands in the cache for the next process. The
    loaded functions reproduce the uncompiled ones bit for bit (checked), so swapping them
    in changes no result.

    Parameters
    ----------
    funs : the functions to compile into one library.
    """

    def __init__(self, funs: Sequence[ca.Function]) -> None:
        self._funs = list(funs)
        self._result: list[ca.Function] | None = None
        self._proc: subprocess.Popen[bytes] | None = None
        self.state = CompileState.FAILED
        """The :class:`CompileState`."""
        cc = c_compiler()
        if cc is None or not self._funs:
            return
        try:
            source, self._lib = _source(self._funs, cc)
            if self._lib.exists():
                self._finish()
                return
            self._lib.parent.mkdir(parents=True, exist_ok=True)
            self._dir = self._lib.parent / f".build-{self._lib.stem}"
            try:
                self._dir.mkdir()
            except FileExistsError:  # built by another process: wait for that one
                self.state = CompileState.COMPILING
                self.result()
                return
            c_file = self._dir / "rnmpct_jit.c"
            c_file.write_text(source)
            out = self._dir / self._lib.name
            args = [cc, str(c_file), str(out), str(self._lib), str(self._dir), *CFLAGS]
            self._proc = subprocess.Popen(
                ["sh", "-c", _BUILD_SCRIPT, "sh", *args],
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
            with contextlib.suppress(OSError):  # the build may already be over
                (self._dir / "pid").write_text(str(self._proc.pid))
        except (OSError, RuntimeError, subprocess.SubprocessError):
            return
        self.state = CompileState.COMPILING

    def _finish(self) -> None:
        self._result = _load(self._funs, self._lib)
        self.state = CompileState.READY if self._result is not None else CompileState.FAILED

    def _other_builder_done(self) -> bool:
        """Another process's build: True once it is over (library there, or no builder)."""
        if self._lib.exists() or not self._dir.exists():
            return True
        try:
            pid = int((self._dir / "pid").read_text())
        except (OSError, ValueError):  # pid not written yet, or never (a crashed owner)
            try:
                young = time.time() - self._dir.stat().st_mtime < 60.0
            except OSError:
                return True
            if young:
                return False
            shutil.rmtree(self._dir, ignore_errors=True)
            return True
        try:
            os.kill(pid, 0)
        except ProcessLookupError:  # the builder is gone without a library
            shutil.rmtree(self._dir, ignore_errors=True)
            return True
        except OSError:  # alive (another user's process)
            return False
        return False

    def result(self, wait: bool = False) -> list[ca.Function] | None:
        """The compiled functions once ready, else None (still compiling, or failed).

        Parameters
        ----------
        wait : block until the compiler has finished.
        """
        if self.state is not CompileState.COMPILING:
            return self._result
        if self._proc is not None:
            code = self._proc.wait() if wait else self._proc.poll()
            done = code is not None
        else:
            done = self._other_builder_done()
            while wait and not done:
                time.sleep(0.2)
                done = self._other_builder_done()
        if done:
            if self._lib.exists():
                self._finish()
            else:
                self.state = CompileState.FAILED
        return self._result


__all__ = [
    "CFLAGS",
    "BackgroundCompile",
    "CompileState",
    "InPlace",
    "cache_dir",
    "compiled",
    "quiet_stdout",
]
