"""Tests of rnmpct_cli.control.jit (CasADi functions compiled to C, cached) and of the in-place
evaluation of CasADi functions (rnmpct_cli.control.jit.InPlace).

The claims: a compiled function gives bit-for-bit the values of the uncompiled one; the
library is built once and found again in the cache; any failure (here: no compiler)
returns None instead of raising; InPlace evaluates to the same bits as a Python call,
including functions with structurally sparse outputs (called the ordinary way).
"""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import casadi as ca
import numpy as np
import pytest

from rnmpct_cli.control import jit
from rnmpct_cli.control.jit import InPlace


def _functions() -> list[ca.Function]:
    x = ca.SX.sym("x", 3)
    p = ca.SX.sym("p", 2)
    e = ca.vertcat(ca.sqrt(x[0]) * p[0] - ca.exp(x[1] * p[1]), x[2] ** 3 / (1 + x[0] ** 2))
    f = ca.Function("jit_test_f", [x, p], [e, ca.sumsqr(e)], ["x", "p"], ["e", "s"])
    g = ca.Function("jit_test_g", [x, p], [ca.jacobian(e, x)], ["x", "p"], ["J"])
    return [f, g]


needs_cc = pytest.mark.skipif(jit.c_compiler() is None, reason="no C compiler")


@needs_cc
def test_compiled_functions_reproduce_the_uncompiled_values_and_are_cached(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    funs = _functions()
    fast = jit.compiled(funs)
    assert fast is not None
    libs = sorted((tmp_path / "cache").glob("rnmpct_*.so"))
    assert len(libs) == 1
    rng = np.random.default_rng(0)
    for _ in range(20):
        args = [rng.uniform(0.05, 2.0, 3), rng.uniform(-1.0, 1.0, 2)]
        for f, g in zip(funs, fast, strict=True):
            assert f.name() == g.name() and f.n_out() == g.n_out()
            for a, b in zip(f.call(args), g.call(args), strict=True):
                assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    stamp = libs[0].stat().st_mtime_ns
    again = jit.compiled(_functions())  # same source: the cached library, not rebuilt
    assert again is not None
    assert sorted((tmp_path / "cache").glob("rnmpct_*.so")) == libs
    assert libs[0].stat().st_mtime_ns == stamp
    assert not list((tmp_path / "cache").glob(".build-*"))  # no build folder left behind


def test_no_compiler_returns_none(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(jit, "c_compiler", lambda: None)
    assert jit.compiled(_functions()) is None


@needs_cc
def test_failed_compilation_returns_none(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(jit, "CFLAGS", (*jit.CFLAGS, "--no-such-flag-rnmpct"))
    assert jit.compiled(_functions()) is None
    assert not list((tmp_path / "cache").glob("rnmpct_*.so"))


@needs_cc
def test_background_compile_serves_once_ready_and_is_cached(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    funs = _functions()
    job = jit.BackgroundCompile(funs)
    assert job.state is jit.CompileState.COMPILING  # nothing in this cache yet
    second = jit.BackgroundCompile(_functions())  # the same library: waits for that build
    assert second.state is jit.CompileState.COMPILING and second._proc is None
    assert second.result(wait=True) is not None and second.state is jit.CompileState.READY
    fast = job.result(wait=True)
    assert job.state is jit.CompileState.READY and fast is not None
    rng = np.random.default_rng(2)
    for _ in range(10):
        args = [rng.uniform(0.05, 2.0, 3), rng.uniform(-1.0, 1.0, 2)]
        for f, g in zip(funs, fast, strict=True):
            for a, b in zip(f.call(args), g.call(args), strict=True):
                assert np.asarray(a).tobytes() == np.asarray(b).tobytes()
    assert len(list((tmp_path / "cache").glob("rnmpct_*.so"))) == 1
    assert not list((tmp_path / "cache").glob(".build-*"))  # build folder removed
    again = jit.BackgroundCompile(_functions())  # in the cache: loaded at once
    assert again.state is jit.CompileState.READY and again.result() is not None


@needs_cc
def test_background_compile_failure_is_a_state(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    monkeypatch.setattr(jit, "CFLAGS", (*jit.CFLAGS, "--no-such-flag-rnmpct"))
    job = jit.BackgroundCompile(_functions())
    assert job.result(wait=True) is None and job.state is jit.CompileState.FAILED
    assert not list((tmp_path / "cache").glob("rnmpct_*.so"))
    assert not list((tmp_path / "cache").glob(".build-*"))
    monkeypatch.setattr(jit, "c_compiler", lambda: None)
    assert jit.BackgroundCompile(_functions()).state is jit.CompileState.FAILED


def test_in_place_matches_a_python_call() -> None:
    f, g = _functions()
    x = ca.SX.sym("x", 2)
    sparse = ca.Function("sparse_out", [x], [ca.vertcat(x[0] * x[1], ca.SX(1, 1), x[1])])
    assert not sparse.sparsity_out(0).is_dense()
    rng = np.random.default_rng(1)
    for fun in (f, g, sparse):
        ev = InPlace(fun)
        for _ in range(5):
            args = [rng.uniform(0.1, 1.5, fun.numel_in(i)) for i in range(fun.n_in())]
            for a, v in zip(ev.ins, args, strict=True):
                a[:] = v
            ev()
            ref = fun.call(args)
            for out, r in zip(ev.outs, ref, strict=True):
                dense = np.asarray(ca.densify(r), dtype=float).reshape(-1, order="F")
                assert out.tobytes() == dense.tobytes()


def test_cache_dir_follows_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("RNMPCT_CACHE_DIR", "/some/where")
    assert jit.cache_dir() == Path("/some/where")
    monkeypatch.delenv("RNMPCT_CACHE_DIR")
    monkeypatch.setenv("XDG_CACHE_HOME", "/xdg")
    assert jit.cache_dir() == Path("/xdg/rnmpct")


def test_compiler_lookup_prefers_cc_variable(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CC", "no-such-compiler-rnmpct")
    found = jit.c_compiler()
    assert found != "no-such-compiler-rnmpct"
    assert found is None or shutil.which(found)


@needs_cc
def test_background_compile_of_a_vanished_builder_fails_and_unlocks(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A build folder whose builder process is gone (killed) is no lock: the waiter fails
    and removes it, and the next compile builds."""
    monkeypatch.setenv("RNMPCT_CACHE_DIR", str(tmp_path / "cache"))
    job = jit.BackgroundCompile(_functions())
    assert job.result(wait=True) is not None
    lib = next((tmp_path / "cache").glob("rnmpct_*.so"))
    lib.unlink()
    stale = lib.parent / f".build-{lib.stem}"
    stale.mkdir()
    dead = subprocess.Popen(["true"])
    dead.wait()
    (stale / "pid").write_text(str(dead.pid))  # a pid that no longer runs
    waiter = jit.BackgroundCompile(_functions())
    assert waiter.result(wait=True) is None and waiter.state is jit.CompileState.FAILED
    assert not stale.exists()
    again = jit.BackgroundCompile(_functions())
    assert again.result(wait=True) is not None and lib.exists()
