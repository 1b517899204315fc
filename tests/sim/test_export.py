"""Tests of rnmpct_cli.sim.export: the runs of a results file as pandas and xarray objects
and as CSV, Parquet and NetCDF files, read back by pandas and xarray themselves and compared
with the RunResult arrays; the time axis is k*Ts."""

from __future__ import annotations

import os
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import xarray as xr
from conftest import CONFIGS
from test_results import fake_run

from rnmpct_cli.control import SolveStatus
from rnmpct_cli.errors import MissingDependencyError, ResultsError
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sim import Results, export_results, read_results, write_results

TS = 15.0  # dynamics.Ts of configs/four_tank.yaml
QUANTITIES = {"x": "state", "u": "input", "w": "perturbation", "y": "output"}
QUANTITIES |= {"y_s": "output", "y_t": "output"}


@pytest.fixture(scope="module")
def results(tmp_path_factory) -> Results:
    """Two runs of the four-tank's shapes, of different lengths, through a results file."""
    spec = load_spec(CONFIGS / "four_tank.yaml")
    spec = replace(spec, dynamics=replace(spec.dynamics, time_unit="s"))
    runs = [fake_run(10, T=14, name="w=[0.005, -0.005]"), fake_run(11, T=9, name="short")]
    path = tmp_path_factory.mktemp("export") / "results.h5"
    write_results(path, Results.from_spec(runs, spec), artifact_sha256="ab" * 32)
    back = read_results(path)
    assert back.Ts == TS
    return back


def _names(results: Results, dim: str) -> tuple[str, ...]:
    return results.signals(dim).names


def check_wide(df: pd.DataFrame, results: Results) -> None:
    """The wide table (index or columns run, time) against the RunResult arrays."""
    df = df.reset_index() if "run" not in df.columns else df
    assert len(df) == sum(r.steps + 1 for r in results.runs)
    for i, run in enumerate(results.runs):
        part = df[df["run"] == i]
        T = run.steps
        # the time axis is k*Ts, k = 0..T, computed here independently
        np.testing.assert_array_equal(part["time"].to_numpy(), [TS * k for k in range(T + 1)])
        np.testing.assert_array_equal(part["k"].to_numpy(), np.arange(T + 1))
        assert (part["scenario"] == run.name).all()
        for key, dim in QUANTITIES.items():
            a = getattr(run, key)
            for j, name in enumerate(_names(results, dim)):
                col = part[f"{key}.{name}"].to_numpy(dtype=float)
                np.testing.assert_array_equal(col[: a.shape[0]], a[:, j])
                if key != "x":
                    assert np.isnan(col[T])  # no input, output or target at k = T
        status = part["status"].tolist()
        assert status[:T] == [SolveStatus(int(c)).name for c in run.status]
        assert pd.isna(status[T])
        np.testing.assert_array_equal(part["solve_time"].to_numpy()[:T], run.solve_time)
        np.testing.assert_array_equal(part["iterations"].to_numpy(dtype=float)[:T], run.iterations)
        assert pd.isna(part["iterations"].iloc[T])


def test_to_pandas_wide(results: Results) -> None:
    df = results.to_pandas()
    assert df.index.names == ["run", "time"]
    check_wide(df, results)
    assert df.attrs["Ts"] == TS and df.attrs["time_unit"] == "s"
    assert df.attrs["units"]["u.qa"] == "m^3/h" and df.attrs["units"]["x.h3"] == "m"
    assert list(df["status"].cat.categories) == [s.name for s in SolveStatus]


def test_to_pandas_long(results: Results) -> None:
    df = results.to_pandas("long")
    assert list(df.columns) == [
        "run", "scenario", "k", "time", "quantity", "variable", "unit", "value"
    ]  # fmt: skip
    for i, run in enumerate(results.runs):
        for key, dim in QUANTITIES.items():
            a = getattr(run, key)
            for j, name in enumerate(_names(results, dim)):
                sel = df[(df["run"] == i) & (df["quantity"] == key) & (df["variable"] == name)]
                np.testing.assert_array_equal(sel["value"].to_numpy(), a[:, j])
                np.testing.assert_array_equal(sel["time"].to_numpy(), TS * np.arange(len(a)))
                assert set(sel["unit"]) == {results.signals(dim).units[j]}
    assert len(df) == sum(getattr(r, k).size for r in results.runs for k in QUANTITIES)
    with pytest.raises(ResultsError, match="layout"):
        results.to_pandas("tall")


def check_dataset(ds: xr.Dataset, results: Results) -> None:
    """The run x time x signal Dataset against the RunResult arrays."""
    T_max = max(r.steps for r in results.runs)
    assert ds.sizes["run"] == len(results.runs) and ds.sizes["time"] == T_max + 1
    np.testing.assert_array_equal(ds["time"].to_numpy(), [TS * k for k in range(T_max + 1)])
    assert ds["time"].attrs["units"] == "s" and ds.attrs["Ts"] == TS
    for dim in ("state", "input", "perturbation", "output"):
        assert tuple(ds[dim].to_numpy().tolist()) == _names(results, dim)
        assert tuple(ds[f"{dim}_unit"].to_numpy().tolist()) == results.signals(dim).units
    assert ds["x"].dims == ("run", "time", "state")
    assert ds["u"].dims == ("run", "time", "input")
    for i, run in enumerate(results.runs):
        T = run.steps
        assert ds["scenario"].to_numpy()[i] == run.name
        for key in QUANTITIES:
            a = getattr(run, key)
            v = ds[key].isel(run=i).to_numpy()
            np.testing.assert_array_equal(v[: a.shape[0]], a)
            assert np.isnan(v[a.shape[0] :]).all()
        np.testing.assert_array_equal(ds["status"].isel(run=i).to_numpy()[:T], run.status)
        assert (ds["status"].isel(run=i).to_numpy()[T:] == -1).all()
        np.testing.assert_array_equal(ds["iterations"].isel(run=i).to_numpy()[:T], run.iterations)
        np.testing.assert_array_equal(ds["solve_time"].isel(run=i).to_numpy()[:T], run.solve_time)
    # one named selection: the level of tank 2 of the first run at t = 3 Ts
    assert ds["x"].sel(run=0, time=3 * TS, state="h2").item() == results.runs[0].x[3, 1]
    meanings = ds["status"].attrs["flag_meanings"].split()
    assert meanings == [s.name for s in SolveStatus]
    assert list(ds["status"].attrs["flag_values"]) == [int(s) for s in SolveStatus]


def test_to_xarray(results: Results) -> None:
    check_dataset(results.to_xarray(), results)


def test_csv_export_reads_back_with_pandas(results: Results, tmp_path: Path) -> None:
    path = export_results(results, "csv", tmp_path / "r.csv")
    df = pd.read_csv(path)
    assert list(df.columns[:4]) == ["run", "time", "scenario", "k"]
    check_wide(df, results)


def test_parquet_export_reads_back_with_pandas(results: Results, tmp_path: Path) -> None:
    path = export_results(results, "parquet", tmp_path / "r.parquet")
    df = pd.read_parquet(path)
    check_wide(df, results)
    assert df.attrs["units"]["y_s.y1"] == "m" and df.attrs["time_unit"] == "s"


def test_netcdf_export_opens_with_xarray(results: Results, tmp_path: Path) -> None:
    path = export_results(results, "netcdf", tmp_path / "r.nc")
    with xr.open_dataset(path) as ds:
        check_dataset(ds.load(), results)
        assert ds.attrs["artifact_sha256"] == "ab" * 32


def test_export_from_a_file_and_file_modes(results: Results, tmp_path: Path) -> None:
    """Every output gets the mode of a new file under the umask (0644 under 022)."""
    src = tmp_path / "results.h5"
    old = os.umask(0o022)
    try:
        write_results(src, results, artifact_sha256="cd" * 32)
        paths = [
            export_results(src, fmt, tmp_path / "out" / f"r.{fmt}")
            for fmt in ("csv", "parquet", "netcdf")
        ]
    finally:
        os.umask(old)
    for p in [src, *paths]:
        assert p.stat().st_mode & 0o777 == 0o644, p
    assert sorted(os.listdir(tmp_path / "out")) == ["r.csv", "r.netcdf", "r.parquet"]
    check_wide(pd.read_csv(paths[0]), results)


def test_bad_requests_are_results_errors(results: Results, tmp_path: Path) -> None:
    with pytest.raises(ResultsError, match="format 'xlsx'"):
        export_results(results, "xlsx", tmp_path / "r.xlsx")
    with pytest.raises(ResultsError, match="no such results file"):
        export_results(tmp_path / "nope.h5", "csv", tmp_path / "r.csv")
    with pytest.raises(ResultsError, match="no runs"):
        export_results(replace(results, runs=()), "csv", tmp_path / "r.csv")
    assert not list(tmp_path.iterdir())


def test_a_missing_backend_names_the_extra(
    results: Results, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setitem(sys.modules, "xarray", None)  # import xarray now raises ImportError
    with pytest.raises(MissingDependencyError, match=r"'xarray'.*rnmpct\[export\]"):
        results.to_xarray()
    with pytest.raises(MissingDependencyError, match="xarray"):
        export_results(results, "netcdf", tmp_path / "r.nc")
    assert not (tmp_path / "r.nc").exists()


def test_xarray_opens_the_runs_of_the_results_file_with_named_dimensions(
    results: Results, tmp_path: Path
) -> None:
    """The stacked layout's /runs is one netCDF group: named dimensions run, time, ...;
    each run's rows are its own, the rows past them NaN."""
    path = write_results(tmp_path / "r.h5", results, artifact_sha256="00")
    with xr.open_dataset(path, group="runs", engine="h5netcdf") as ds:
        assert ds["x"].dims == ("run", "time", "state")
        assert ds["u"].dims == ("run", "step_time", "input")
        assert ds["y_s"].dims == ("run", "step_time", "output")
        assert not [d for d in ds.sizes if str(d).startswith("phony_dim")]
        T_max = max(r.steps for r in results.runs)
        np.testing.assert_array_equal(ds["time"], TS * np.arange(T_max + 1))
        for i, run in enumerate(results.runs):
            np.testing.assert_array_equal(ds["x"][i, : run.steps + 1], run.x)
            assert np.isnan(ds["x"][i, run.steps + 1 :]).all()
            assert int(ds["steps"][i]) == run.steps and str(ds["name"][i].values) == run.name


def test_a_run_without_final_state_exports_x_missing_at_T(results: Results) -> None:
    """An interrupted runtime log's run (x has T rows): every table still has k = 0..T, x
    is NaN at k = T like the per-sample columns; xarray pads it the same way."""
    run = results.runs[1]
    short = replace(run, x=run.x[:-1], final_state=False)
    res = Results(
        runs=(short,), Ts=results.Ts, time_unit=results.time_unit, states=results.states,
        inputs=results.inputs, perturbations=results.perturbations, outputs=results.outputs,
    )  # fmt: skip
    df = res.to_pandas().reset_index()
    T = run.steps
    np.testing.assert_array_equal(df["time"], TS * np.arange(T + 1))
    np.testing.assert_array_equal(df["x.h1"].to_numpy()[:T], run.x[:T, 0])
    assert np.isnan(df["x.h1"].to_numpy()[T]) and np.isnan(df["u.qa"].to_numpy()[T])
    long = res.to_pandas("long")
    assert long[long["quantity"] == "x"]["k"].max() == T - 1
    ds = res.to_xarray()
    assert ds.sizes["time"] == T + 1 and np.isnan(ds["x"].values[0, T]).all()
