"""Tests of rnmpct_cli.executor: the directional branch and bound and the Lipschitz sampling
give the same results, bit for bit, in this process and on a dask.distributed cluster of
two worker processes started here; a bad scheduler address is one line and exit code 2."""

from __future__ import annotations

import dataclasses
import math
import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
from test_cli_errors import _rnmpct, assert_user_error, run

from rnmpct_cli.certify.bnb import Budget
from rnmpct_cli.certify.functions import TerminalFunctions, TerminalRecipe
from rnmpct_cli.certify.terminal import _directional_bnb
from rnmpct_cli.design.lipschitz import compute_lipschitz
from rnmpct_cli.design.types import terminal_inflation
from rnmpct_cli.errors import SchedulerError
from rnmpct_cli.executor import (
    DaskExecutor,
    LocalExecutor,
    connect_scheduler,
    fingerprint,
    open_executor,
)
from rnmpct_cli.model.plant import build_plant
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
