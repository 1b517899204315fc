"""Tests of rnmpct_cli.executor: the directional branch and bound, the y-box search, the
terminal certificate and the Lipschitz tables (sampled and certified) give the same results,
bit for bit, in this process and on a dask.distributed cluster of two worker processes
started here; a worker whose environment or reading of the spec differs is refused with a
typed error; a bad scheduler address is one line and exit code 2."""

from __future__ import annotations

import dataclasses
import math
import operator
import pickle
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_cli_errors import _rnmpct, assert_user_error, run

import rnmpct_cli.executor as executor_module
from rnmpct_cli.certify.bnb import Budget
from rnmpct_cli.certify.functions import TerminalFunctions, TerminalRecipe
from rnmpct_cli.certify.linear import certify_linear
from rnmpct_cli.certify.terminal import _directional_bnb, certify_terminal
from rnmpct_cli.certify.ybox import ybox_search
from rnmpct_cli.design.lipschitz import compute_lipschitz, jacobian_blocks
from rnmpct_cli.design.types import terminal_inflation
from rnmpct_cli.errors import SchedulerError, WorkerMismatch, WorkerMismatchError
from rnmpct_cli.executor import (
    DaskExecutor,
    LocalExecutor,
    connect_scheduler,
    content_digest,
    environment,
    fingerprint,
    open_executor,
)
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sets.ellipsoid import rho_omega

ROOT = Path(__file__).resolve().parents[1]
ARTIFACT = ROOT / "artifacts" / "four_tank.h5"


@pytest.fixture(scope="module")
def cluster():
    """A real cluster: two worker processes of one thread each, on this machine."""
    pytest.importorskip("dask.distributed")
    from dask.distributed import LocalCluster

    with LocalCluster(
        n_workers=2,
        threads_per_worker=1,
        processes=True,
        host="127.0.0.1",
        protocol="tcp",
        dashboard_address=None,
    ) as c:
        yield c


@pytest.fixture(scope="module")
def remote(cluster):
    with open_executor(cluster.scheduler_address) as ex:
        yield ex


@pytest.fixture(scope="module")
def small_pieces(cluster):
    """An executor on the cluster that cuts batches of 512 items and more in two."""
    from dask.distributed import Client

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        ex = DaskExecutor(client, min_piece=256)
        yield ex
        ex.close()


class _Counting:
    """An executor that records the pieces of each batch it hands on (function name,
    number of pieces)."""

    def __init__(self, inner: DaskExecutor) -> None:
        self.inner = inner
        self.calls: list[tuple[str, int]] = []

    @property
    def remote(self) -> bool:
        return True

    def pieces(self, n: int) -> int:
        return self.inner.pieces(n)

    def map(self, fn, obj, recipe, items):
        self.calls.append((fn.__name__, len(items)))
        return self.inner.map(fn, obj, recipe, items)


@pytest.fixture(scope="module")
def tiny_pieces(cluster):
    """An executor on the cluster that cuts batches of 32 items and more in two, and
    counts its pieces."""
    from dask.distributed import Client

    with Client(cluster.scheduler_address, set_as_default=False) as client:
        ex = DaskExecutor(client, min_piece=16)
        yield _Counting(ex)
        ex.close()


@pytest.fixture(scope="module")
def case(reference):
    design = reference
    plant = build_plant(design.spec)
    return design, plant, TerminalFunctions.for_design(design, plant)


def _fields(obj) -> dict:
    return {f.name: getattr(obj, f.name) for f in dataclasses.fields(obj) if f.name != "seconds"}


def _same(a, b) -> bool:
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        return bool(np.array_equal(a, b, equal_nan=True))
    return a == b


def test_local_executor_returns_in_order() -> None:
    items = list(range(7))
    for ex in (LocalExecutor(), LocalExecutor(threads=3)):
        assert ex.map(pow, 2, None, items) == [2**i for i in items]
        assert not ex.remote and ex.pieces(5) == min(ex.threads, 5) and ex.pieces(0) == 1


def test_recipe_key_is_a_hash_of_its_inputs(reference) -> None:
    a, b = TerminalRecipe.for_design(reference), TerminalRecipe.for_design(reference)
    assert a.key == b.key == fingerprint(reference.spec, a.K, a.P)
    other = TerminalRecipe(reference.spec, a.K, 2.0 * a.P)
    assert other.key != a.key


def test_directional_search_identical_on_the_cluster(case, small_pieces) -> None:
    """Several rounds of the directional branch and bound (four-tank, at the design's ρ, from
    the 2 × 2 cover of Y_t), each round's boxes bounded and its children's vertices
    evaluated on the workers: the same search result, bit for bit."""
    design, _, fns = case
    remote = small_pieces
    assert remote.remote and remote.pieces(511) == 1 and remote.pieces(2048) == 2
    rho = design.level.rho
    ro = rho_omega(rho, terminal_inflation(design))
    args = (fns, design.setpoints.polytope, math.sqrt(ro), rho / ro, 0.3, Budget(2500))
    here, ok_here = _directional_bnb(*args)
    recipe = TerminalRecipe.for_design(design)
    there, ok_there = _directional_bnb(*args, executor=remote, recipe=recipe)
    assert here.n_boxes >= 2500 and here.unsettled > 0  # more than one round ran
    assert (here, ok_here) == (there, ok_there)
    # a remote executor needs the recipe of the functions
    with pytest.raises(ValueError, match="recipe"):
        _directional_bnb(*args, executor=remote)


def test_lipschitz_sampling_identical_on_the_cluster(case, remote) -> None:
    design, plant, _ = case
    opts = replace(design.spec.design.lipschitz, grid=3, random=20_000, local_starts=2)
    here = compute_lipschitz(plant, design.gain.K, opts, "sampled")
    there = compute_lipschitz(plant, design.gain.K, opts, "sampled", executor=remote)
    a, b = _fields(here), _fields(there)
    assert here.n_local > 0 and here.n_samples == 3**8 + 2**8 + 20_000
    assert [k for k in a if not _same(a[k], b[k])] == []
    # the sampled maxima are those of the points themselves (an independent evaluation)
    assert np.all(here.lower >= 0) and np.all(here.upper >= here.lower)


def test_certified_lipschitz_identical_on_the_cluster(tiny_pieces) -> None:
    """The certified tables of the two sqrt-law tanks of tests/data (natural forms, then
    affine ones on the rest of the budget): the local maximisations and every round's
    enclosures on the workers, in pieces that cut the outputs' groups of boxes; the same
    tables, bit for bit."""
    spec = load_spec(ROOT / "tests" / "data" / "sqrt_tanks.yaml")
    plant = build_plant(spec)
    K = np.array([[-0.1, -0.05]])
    opts = replace(spec.design.lipschitz, grid=3, random=2000, local_starts=2, max_boxes=4000)
    here = compute_lipschitz(plant, K, opts, "certified")
    tiny_pieces.calls.clear()
    there = compute_lipschitz(plant, K, opts, "certified", executor=tiny_pieces)
    a, b = _fields(here), _fields(there)
    assert [k for k in a if not _same(a[k], b[k])] == []
    calls = dict.fromkeys(name for name, _ in tiny_pieces.calls)
    assert {"_local_piece", "_natural_piece", "_affine_piece"} <= set(calls)
    assert max(n for name, n in tiny_pieces.calls if name == "_natural_piece") >= 2
    # the natural search got a tenth of the budget; the affine one ran on the rest
    assert here.certified_boxes > opts.max_boxes // 10
    # sound: each upper bound at least |the Jacobian entry| at its sampled argmax
    fun, zero = jacobian_blocks(plant, K)
    for i, j in np.argwhere(~zero):
        val = abs(float(np.asarray(fun(here.argmax[i, j])).reshape(-1, plant.n).T[i, j]))
        assert here.upper[i, j] >= val


def test_ybox_search_identical_on_the_cluster(case, tiny_pieces) -> None:
    """Several rounds of the y-box search (four-tank, at the design's ρ, bisecting), each
    round's boxes bounded on the workers in pieces: the same result, bit for bit."""
    design, plant, fns = case
    lin = certify_linear(design, plant, functions=fns)
    rho = design.level.rho
    ro = rho_omega(rho, terminal_inflation(design))
    args = (fns, design.setpoints.polytope, math.sqrt(ro), rho / ro, (lin.box_lo, lin.box_hi))
    here = ybox_search(*args, max_boxes=400)
    tiny_pieces.calls.clear()
    there = ybox_search(
        *args, max_boxes=400, executor=tiny_pieces, recipe=TerminalRecipe.for_design(design)
    )
    assert here.n_boxes > lin.box_lo.shape[0]  # it bisected
    assert _fields(here).keys() == _fields(there).keys()
    assert [k for k, v in _fields(here).items() if not _same(v, getattr(there, k))] == []
    assert [n for name, n in tiny_pieces.calls if name == "_ybox_piece"] and all(
        name == "_ybox_piece" for name, _ in tiny_pieces.calls
    )
    assert max(n for _, n in tiny_pieces.calls) >= 2
    with pytest.raises(ValueError, match="recipe"):
        ybox_search(*args, max_boxes=400, executor=tiny_pieces)


def test_terminal_certificate_identical_on_the_cluster(case, small_pieces) -> None:
    """:func:`certify_terminal` at the design's ρ (y-box start boxes, then the directional
    branch and bound on the open ones, a small budget) with and without the cluster."""
    design, plant, fns = case
    kw = {"max_boxes": 1500, "functions": fns}
    here = certify_terminal(design, plant, design.level.rho, **kw)
    there = certify_terminal(design, plant, design.level.rho, executor=small_pieces, **kw)
    assert here.ybox_boxes > 0 and here.n_boxes > 0
    a, b = _fields(here), _fields(there)
    assert [k for k in a if not _same(a[k], b[k])] == []


def test_content_digest_reads_the_content() -> None:
    a = {"x": np.arange(3.0), "e": WorkerMismatch.RECIPE, "t": (1, "a", None, 0.1)}
    assert content_digest(a) == content_digest(dict(reversed(list(a.items()))))
    b = dict(a, x=np.array([0.0, 1.0, np.nextafter(2.0, 3.0)]))  # one ulp
    assert content_digest(b) != content_digest(a)
    assert content_digest(np.arange(3.0)) != content_digest(np.arange(3))  # dtype
    assert content_digest([1, 2]) != content_digest((1, 2))
    with pytest.raises(TypeError, match="cannot hash"):
        content_digest(object())


def test_recipe_digest_follows_the_spec_fields(reference) -> None:
    rec = TerminalRecipe.for_design(reference)
    assert content_digest(rec) == content_digest(TerminalRecipe.for_design(reference))
    spec2 = replace(reference.spec, w_bar=reference.spec.w_bar * (1 + 2**-52))
    assert content_digest(replace(rec, spec=spec2)) != content_digest(rec)


def test_worker_mismatch_error_travels_with_its_kind() -> None:
    err = WorkerMismatchError(
        "worker w: numpy 2.0 here, 2.1 in the client", WorkerMismatch.ENVIRONMENT
    )
    back = pickle.loads(pickle.dumps(err))
    assert isinstance(back, SchedulerError)
    assert back.mismatch is WorkerMismatch.ENVIRONMENT and str(back) == str(err)


@pytest.mark.parametrize("what", [WorkerMismatch.ENVIRONMENT, WorkerMismatch.RECIPE])
def test_mismatched_worker_is_refused(cluster, reference, monkeypatch, what) -> None:
    """The client stamps its recipes with another environment (a numpy version) or another
    digest than the workers compute: every piece is refused with the typed error, before
    the worker builds anything."""
    from dask.distributed import Client

    if what is WorkerMismatch.ENVIRONMENT:
        env = tuple((k, "0.0" if k == "numpy" else v) for k, v in environment())
        monkeypatch.setattr(executor_module, "environment", lambda: env)
        fragment = "numpy"
    else:
        monkeypatch.setattr(executor_module, "content_digest", lambda _obj: "0" * 64)
        fragment = "digest"
    recipe = TerminalRecipe.for_design(reference)
    with Client(cluster.scheduler_address, set_as_default=False) as client:
        ex = DaskExecutor(client)
        with pytest.raises(WorkerMismatchError, match=fragment) as info:
            ex.map(operator.add, None, recipe, [1, 2])
        ex.close()
    assert info.value.mismatch is what


@pytest.mark.parametrize(
    "address, fragment",
    [("foo", "not a scheduler address"), ("tcp://127.0.0.1:1", "no scheduler answers")],
)
def test_bad_address_is_a_scheduler_error(address: str, fragment: str) -> None:
    pytest.importorskip("dask.distributed")
    with pytest.raises(SchedulerError, match=fragment):
        connect_scheduler(address, timeout=2.0)


def test_cli_bad_scheduler_is_one_line_and_exit_2(tmp_path: Path) -> None:
    pytest.importorskip("dask.distributed")
    res = run("verify", ARTIFACT, "--scheduler", "tcp://127.0.0.1:1", cwd=tmp_path)
    assert_user_error(res, "--scheduler tcp://127.0.0.1:1", "no scheduler answers")
    spec = ROOT / "configs" / "four_tank.yaml"
    out = tmp_path / "d.h5"
    res = run("design", "all", spec, "-o", out, "--scheduler", "nonsense", cwd=tmp_path)
    assert_user_error(res, "not a scheduler address")
    assert not out.exists()


@pytest.mark.slow
def test_cli_verify_report_identical_on_the_cluster(cluster, tmp_path: Path) -> None:
    """The Markdown certificate of ``rnmpct verify`` with and without ``--scheduler``."""
    reports = []
    for extra in ((), ("--scheduler", cluster.scheduler_address)):
        rep = tmp_path / f"report{len(reports)}.md"
        args = ("verify", ARTIFACT, "--report", rep, *extra)
        cmd = [*_rnmpct(), *map(str, args)]  # minutes each on a loaded machine
        proc = subprocess.run(cmd, cwd=tmp_path, capture_output=True, text=True, timeout=3600)
        assert proc.returncode in (0, 1), proc.stderr
        text = rep.read_text(encoding="utf-8").splitlines()
        reports.append([ln for ln in text if not ln.startswith("Issued by")])
    assert reports[0] == reports[1]
    assert any("ass7.5_invariance" in ln for ln in reports[0])
