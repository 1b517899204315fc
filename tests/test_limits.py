"""Resource limits: the table of maxima is the code's, every size option is bounded, and the
memory estimates bound (within a factor 3) what the dominant step really allocates."""

from __future__ import annotations

import dataclasses
import re
import tracemalloc
from pathlib import Path

import numpy as np
import pytest
import yaml

from rnmpct_cli.design.lipschitz import domain_box, jacobian_blocks, sampled_abs_max
from rnmpct_cli.design.pointwise import PointTape
from rnmpct_cli.errors import ResourceError, SpecError
from rnmpct_cli.limits import (
    BASE_BYTES,
    LIMITS,
    MemoryEstimate,
    check_count,
    check_memory,
    design_memory,
    limit,
    limits_reference,
    lipschitz_sample_bytes,
    lipschitz_sample_points,
    parse_size,
    run_bytes,
    simulate_memory,
    spec_limit,
    tape_rows,
)
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import SPEC_FIELDS, load_spec, parse_spec
from rnmpct_cli.sim.closed_loop import simulate

ROOT = Path(__file__).resolve().parents[1]
CHEMOSTAT = ROOT / "tests" / "data" / "chemostat_coarse.yaml"


def test_docs_table_is_generated_from_the_code() -> None:
    assert (ROOT / "docs" / "limits.md").read_text(encoding="utf-8") == limits_reference()
    for lim in LIMITS:  # every row, with its maximum as the code has it
        assert f"| `{lim.name}` | {lim.maximum:_} |" in limits_reference()


def test_every_spec_limit_names_an_integer_field_of_the_schema() -> None:
    paths = {f.path: f for f in SPEC_FIELDS}
    spec_limits = [lim for lim in LIMITS if " " not in lim.name]
    assert len(spec_limits) >= 12
    for lim in spec_limits:
        assert lim.name in paths, lim.name
        assert paths[lim.name].kind.startswith("integer"), lim.name
    # and every integer field of the schema has a maximum
    integer_fields = {f.path for f in SPEC_FIELDS if f.kind.startswith("integer")}
    assert integer_fields == {lim.name for lim in spec_limits}


def _set(tree: dict, path: str, value) -> None:
    keys = path.replace("[]", ".0").split(".")
    node = tree
    for k in keys[:-1]:
        node = node[int(k)] if k.isdigit() else node.setdefault(k, {})
    node[keys[-1]] = value


@pytest.mark.parametrize("lim", [lim for lim in LIMITS if " " not in lim.name], ids=str)
def test_spec_refuses_one_above_the_maximum_and_takes_the_maximum(lim) -> None:
    base = yaml.safe_load(CHEMOSTAT.read_text(encoding="utf-8"))
    too_big = yaml.safe_load(CHEMOSTAT.read_text(encoding="utf-8"))
    _set(too_big, lim.name, lim.maximum + 1)
    with pytest.raises(SpecError) as exc:
        parse_spec(yaml.safe_dump(too_big))
    assert str(lim.maximum) in str(exc.value)
    assert re.sub(r"\[\]", "[0]", lim.name) == exc.value.field
    _set(base, lim.name, lim.maximum)
    if lim.name == "mpc.horizon" or lim.name == "design.max_horizon":
        _set(base, "design.max_horizon", lim.maximum)
    parse_spec(yaml.safe_dump(base))  # the maximum itself is valid


def test_check_count_bounds_both_sides() -> None:
    top = limit("simulate --steps")
    assert check_count("simulate --steps", top, 1) == top
    with pytest.raises(ResourceError, match=r"at most 10000000"):
        check_count("simulate --steps", top + 1, 1)
    with pytest.raises(ResourceError, match=r">= 1"):
        check_count("simulate --steps", 0, 1)
    assert spec_limit("design.lipschitz.grid").maximum == 1000
    assert spec_limit("states[].name") is None


def test_parse_size() -> None:
    assert parse_size("2G") == 2 * 2**30
    assert parse_size("512M") == 512 * 2**20
    assert parse_size("1.5GiB") == int(1.5 * 2**30)
    assert parse_size("800k") == 800 * 1024
    assert parse_size("1000") == 1000
    for bad in ("", "x", "-1G", "2Q", "0", "1e3"):
        with pytest.raises(ResourceError):
            parse_size(bad)


def test_check_memory_names_the_estimate_and_the_budget() -> None:
    est = MemoryEstimate(3 * 2**30, "Lipschitz samples: 9 points", "design.lipschitz.random")
    check_memory(est, 4 * 2**30)
    with pytest.raises(ResourceError) as exc:
        check_memory(est, 2**30)
    msg = str(exc.value)
    assert "3 GiB" in msg and "--max-memory" in msg and "design.lipschitz.random" in msg
    assert "\n" not in msg
    with pytest.raises(ResourceError, match="machine's memory"):
        check_memory(MemoryEstimate(2**62, "x", "y"))


def test_sample_points_mirror_the_sampler() -> None:
    from rnmpct_cli.design.lipschitz import sample_points

    for d, grid, n_random in ((2, 5, 10), (8, 4, 3), (13, 1000, 0), (3, 200, 7)):
        lo, hi = np.zeros(d), np.ones(d)
        Z, *_ = sample_points(lo, hi, grid, n_random, 0)
        assert lipschitz_sample_points(d, grid, n_random) == Z.shape[0]


@pytest.mark.parametrize("n_random", [20_000, 200_000])
def test_lipschitz_estimate_bounds_the_measured_peak(n_random: int) -> None:
    spec = load_spec(CHEMOSTAT)
    plant = build_plant(spec)
    fun, _ = jacobian_blocks(plant, np.zeros((spec.m, spec.n)))
    lo, hi = domain_box(plant)
    opts = dataclasses.replace(spec.design.lipschitz, random=n_random, local_starts=0)
    d = spec.n + spec.m + spec.r
    tape = PointTape.build(fun)
    assert tape is not None and tape.n_work <= tape_rows(spec.n, spec.dynamics.substeps)
    tracemalloc.start()
    try:
        sampled_abs_max(fun, lo, hi, opts)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    n_pts = lipschitz_sample_points(d, opts.grid, n_random)
    est = lipschitz_sample_bytes(d, spec.n * d, n_pts, tape.n_work)
    assert peak <= est <= 3 * peak, (peak, est)
    # the spec-level estimate (a tape allowance instead of the tape) is larger still
    assert design_memory(spec).bytes >= BASE_BYTES + est


def test_run_estimate_bounds_a_measured_run(tmp_path: Path) -> None:
    from rnmpct_cli.io.artifact import load_design

    d = load_design(ROOT / "artifacts" / "four_tank.h5")
    spec = d.spec
    plant = build_plant(spec)
    steps = 200
    y_t = np.tile(spec.scenario.setpoints[0][0], (steps, 1))
    w = np.zeros((steps, spec.r))
    from rnmpct_cli.control.controller import TrackingMPC

    ctrl = TrackingMPC(d, plant)
    tracemalloc.start()
    try:
        base = tracemalloc.get_traced_memory()[0]
        run = simulate(d, plant, spec.scenario.x0, y_t, w, controller=ctrl)
        kept = tracemalloc.get_traced_memory()[0] - base
    finally:
        tracemalloc.stop()
    arrays = sum(getattr(run, a).nbytes for a in ("x", "u", "y", "y_s", "y_t", "w", "status"))
    est = run_bytes(steps, spec.n, spec.m, spec.p, spec.r)
    assert arrays <= est <= 3 * max(kept, arrays)
    total = simulate_memory(spec, 1000, steps, 1)
    assert total.bytes >= BASE_BYTES + 1000 * est


def test_design_memory_of_the_configs_fits_a_small_machine() -> None:
    for cfg in ("four_tank.yaml", "pendulum.yaml", "cstr.yaml"):
        est = design_memory(load_spec(ROOT / "configs" / cfg))
        assert BASE_BYTES < est.bytes < 2 * 2**30, (cfg, est)
    big = yaml.safe_load(CHEMOSTAT.read_text(encoding="utf-8"))
    big["design"]["lipschitz"] = {"random": 40_000_000}
    est = design_memory(parse_spec(yaml.safe_dump(big)))
    assert "Lipschitz" in est.what and est.bytes > 40_000_000 * 8 * (4 + 8)
