"""Tests of rnmpct_cli.sim.results: the results file (atomic write, exact read back, schema
version, stacked and groups layouts, time axis, names and units, dimension scales, file
mode) and the summary of a run (hard-constraint violations, statuses counted by name)."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import h5py
import numpy as np
import pytest
from conftest import CONFIGS, paper_design

from rnmpct_cli.control import SolveStatus
from rnmpct_cli.errors import ResultsError
from rnmpct_cli.io.digest import DIGEST_ATTR, MANIFEST_ATTR, write_digest
from rnmpct_cli.model.spec import load_spec
from rnmpct_cli.sim import (
    Results,
    RunResult,
    read_results,
    runs_identical,
    status_counts,
    summaries,
    summary,
    write_results,
)
from rnmpct_cli.sim.results import (
    INT_PADDING,
    MAX_BYTES,
    MAX_OBJECTS,
    RUN_ARRAYS,
    SCHEMA_VERSION,
    RunLayout,
    RunWriter,
)


def fake_run(seed: int, T: int = 30, name: str = "") -> RunResult:
    """A run with arbitrary numbers of the right shapes and dtypes (n = 4, m = p = r = 2)."""
    rng = np.random.default_rng(seed)
    status = rng.integers(0, 5, T).astype(np.int64)
    return RunResult(
        x=rng.uniform(0.2, 1.3, (T + 1, 4)),
        u=rng.uniform(0.0, 4.0, (T, 2)),
        y=rng.uniform(0.3, 1.0, (T, 2)),
        y_s=rng.uniform(0.3, 1.0, (T, 2)),
        y_t=np.tile(rng.uniform(0.3, 1.0, 2), (T, 1)),
        w=rng.uniform(-0.005, 0.005, (T, 2)),
        status=status,
        solve_time=rng.uniform(1e-4, 1e-3, T),
        iterations=rng.integers(1, 9, T).astype(np.int64),
        name=name,
    )


@pytest.fixture(scope="module")
def spec():
    """The four-tank spec, stating its time unit (the shipped config does not)."""
    s = load_spec(CONFIGS / "four_tank.yaml")
    return replace(s, dynamics=replace(s.dynamics, time_unit="s"))


def results_of(runs: list[RunResult], spec) -> Results:
    return Results.from_spec(runs, spec)


def test_results_file_roundtrip(tmp_path: Path, spec) -> None:
    runs = [fake_run(0, name="w=[0.005, -0.005]"), fake_run(1, T=12, name="uniform seed=0 #1")]
    path = tmp_path / "out" / "results.h5"
    write_results(
        path, results_of(runs, spec), artifact_sha256="ab" * 32, command_line="rnmpct simulate x"
    )
    assert sorted(os.listdir(path.parent)) == ["results.h5"]  # no temp file left behind
    back = read_results(path)
    attrs = back.attrs
    assert attrs["artifact_sha256"] == "ab" * 32
    assert attrs["command_line"] == "rnmpct simulate x"
    assert attrs["schema_version"] == 3 == SCHEMA_VERSION and "T" in attrs["created"]
    assert attrs["layout"] == RunLayout.STACKED.value
    assert attrs["spec_name"] == "four_tank" and attrs["rnmpct_version"]
    assert attrs["content_check"] == "ok" and not back.unfinished
    assert MANIFEST_ATTR not in attrs and len(attrs[DIGEST_ATTR]) == 64
    assert len(back.runs) == 2
    for a, b in zip(runs, back.runs, strict=True):
        assert runs_identical(a, b, include_time=True) and a.name == b.name
    # the time axis, names and units come back (Ts = 15 s in configs/four_tank.yaml)
    assert back.Ts == 15.0 and back.time_unit == "s"
    assert back.states.names == ("h1", "h2", "h3", "h4") and back.states.units == ("m",) * 4
    assert back.inputs.names == ("qa", "qb") and back.inputs.units == ("m^3/h",) * 2
    assert back.perturbations.names == ("w1", "w2") and back.outputs.names == ("y1", "y2")
    np.testing.assert_array_equal(back.time(1), 15.0 * np.arange(13))
    # overwrite atomically
    write_results(path, results_of(runs[:1], spec), artifact_sha256="cd" * 32)
    back = read_results(path)
    assert len(back.runs) == 1 and back.attrs["artifact_sha256"] == "cd" * 32
    with h5py.File(path) as h5:
        extra = ["run", "name", "steps", "time", "step_time"]
        assert sorted(h5["runs"].keys()) == sorted([*RUN_ARRAYS, *extra])
        assert h5.attrs["file_kind"] == "results" and h5.attrs["unfinished"] == 0
        assert len(h5.attrs[DIGEST_ATTR]) == 64
        assert sorted(RUN_ARRAYS) == sorted(
            ["x", "u", "y", "y_s", "y_t", "w", "status", "solve_time", "iterations"]
        )


def test_the_stacked_layout_pads_the_shorter_runs(tmp_path: Path, spec) -> None:
    """One dataset per variable, run axis first, as long as the longest run; a shorter
    run's rows are its own, the rows past them NaN (-1 in the integer datasets)."""
    runs = [fake_run(0, T=30, name="a"), fake_run(1, T=12, name="b")]
    path = write_results(tmp_path / "r.h5", results_of(runs, spec), "00")
    with h5py.File(path) as h5:
        g = h5["runs"]
        assert g["x"].shape == (2, 31, 4) and g["u"].shape == (2, 30, 2)
        assert g["status"].shape == (2, 30) and g["status"].dtype == np.int64
        np.testing.assert_array_equal(g["steps"][()], [30, 12])
        assert list(g["name"].asstr()[()]) == ["a", "b"]
        np.testing.assert_array_equal(g["x"][1, :13], runs[1].x)
        assert np.isnan(g["x"][1, 13:]).all() and np.isnan(g["solve_time"][1, 12:]).all()
        assert (g["status"][1, 12:] == INT_PADDING).all()
        assert (g["iterations"][1, 12:] == INT_PADDING).all()
        np.testing.assert_array_equal(g["iterations"][0], runs[0].iterations)


def _objects(path: Path) -> int:
    """Groups, datasets and attributes of a file (what the digest walk visits)."""
    count = [len(h5py.File(path).attrs)]
    with h5py.File(path) as h5:

        def visit(_name, obj) -> None:
            count[0] += 1 + len(obj.attrs)

        h5.visititems(visit)
    return count[0]


def test_the_stacked_files_objects_do_not_grow_with_the_runs(tmp_path: Path, spec) -> None:
    """The write and the digest walk touch the same objects for 2 runs as for 60."""
    few = write_results(tmp_path / "a.h5", results_of([fake_run(i) for i in range(2)], spec), "0")
    many = write_results(tmp_path / "b.h5", results_of([fake_run(i) for i in range(60)], spec), "0")
    assert _objects(few) == _objects(many) <= 100
    assert len(read_results(many).runs) == 60


def test_the_file_describes_itself(tmp_path: Path, spec) -> None:
    """Read with h5py alone: time axis k*Ts, dimension scales with the spec's names and
    units on every dataset, statuses by name (CF flag attributes)."""
    run = fake_run(5, T=9)
    path = write_results(tmp_path / "r.h5", results_of([run], spec), artifact_sha256="00")
    with h5py.File(path) as h5:
        assert h5.attrs["Ts"] == 15.0 and h5.attrs["time_unit"] == "s"
        assert "T+1 rows" in h5.attrs["conventions"]
        g = h5["runs"]
        np.testing.assert_array_equal(g["time"][()], [15.0 * k for k in range(10)])
        np.testing.assert_array_equal(g["step_time"][()], [15.0 * k for k in range(9)])
        assert g["time"].attrs["units"] == "s"
        x_run, x_time, x_state = (g["x"].dims[i][0] for i in range(3))
        assert x_run.name == "/runs/run" and x_time.name == "/runs/time"
        assert x_state.name == "/state"
        assert [s.decode() for s in x_state[()]] == [v.name for v in spec.states]
        assert list(x_state.attrs["units"]) == [v.unit for v in spec.states]
        for key, dim in (("u", "input"), ("w", "perturbation"), ("y_s", "output")):
            assert g[key].dims[1][0].name.endswith("/step_time")
            assert g[key].dims[2][0].name == f"/{dim}"
        assert g["status"].dims[1][0].name.endswith("/step_time")
        assert g["name"].dims[0][0].name == "/runs/run"
        meanings = g["status"].attrs["flag_meanings"].split()
        values = list(g["status"].attrs["flag_values"])
        assert dict(zip(meanings, values, strict=True)) == {s.name: int(s) for s in SolveStatus}


def test_the_results_file_respects_the_umask(tmp_path: Path, spec) -> None:
    old = os.umask(0o022)
    try:
        path = write_results(tmp_path / "r.h5", results_of([fake_run(0)], spec), "00")
    finally:
        os.umask(old)
    assert path.stat().st_mode & 0o777 == 0o644


def test_other_schema_versions_are_refused_in_one_line(tmp_path: Path, spec) -> None:
    path = write_results(tmp_path / "r.h5", results_of([fake_run(2)], spec), artifact_sha256="00")
    for version, word in ((1, "older"), (99, "newer")):
        with h5py.File(path, "a") as h5:
            h5.attrs["schema_version"] = version
        with pytest.raises(ResultsError, match=f"schema version {version} .*{word}") as exc:
            read_results(path)
        assert "\n" not in str(exc.value) and "rnmpct simulate" in str(exc.value)
    with pytest.raises(ResultsError, match="no such results file"):
        read_results(tmp_path / "nope.h5")
    with pytest.raises(ResultsError, match="not a results file"):
        read_results(Path(__file__).resolve().parents[2] / "artifacts" / "four_tank.h5")
    (tmp_path / "text.h5").write_text("not hdf5")
    with pytest.raises(ResultsError, match="not an HDF5 file"):
        read_results(tmp_path / "text.h5")


def test_results_check_the_shapes_against_the_spec(spec) -> None:
    run = fake_run(0)
    with pytest.raises(ValueError, match="x has shape"):
        Results.from_spec([replace(run, x=run.x[:-1])], spec)
    with pytest.raises(ValueError, match="u has shape"):
        Results.from_spec([replace(run, u=run.u[:, :1])], spec)


def test_runs_identical_sees_one_bit() -> None:
    a, b = fake_run(3), fake_run(3)
    assert runs_identical(a, b, include_time=True)
    b.u[5, 1] = np.nextafter(b.u[5, 1], np.inf)
    assert not runs_identical(a, b)
    c = fake_run(3)
    c.solve_time[0] += 1.0
    assert runs_identical(a, c) and not runs_identical(a, c, include_time=True)


def test_summary_counts_and_violations() -> None:
    design, _ = paper_design()
    spec = design.spec
    run = fake_run(4)
    s = summary(run, design)
    st = run.status
    fallbacks = int(np.isin(st, [1, 2, 5]).sum())  # the FALLBACK_* statuses, by value
    assert s["fallbacks"] == fallbacks and s["solved"] == int((st == 0).sum())
    assert s["infeasible_starts"] == int((st == int(SolveStatus.INFEASIBLE_START)).sum())
    assert s["status_counts"] == {
        "SOLVED": int((st == 0).sum()),
        "FALLBACK_SOLVER_FAILED": int((st == 1).sum()),
        "FALLBACK_CONSTRAINT_VIOLATION": int((st == 2).sum()),
        "INFEASIBLE_START": int((st == 3).sum()),
        "INVALID_INPUT": int((st == 4).sum()),
        "FALLBACK_DEADLINE": int((st == 5).sum()),
    }
    assert s["steps"] == 30
    worst_x = max((spec.x_min - run.x).max(), (run.x - spec.x_max).max())
    assert s["x_violation"] == worst_x
    assert s["solve_time_median"] == float(np.median(run.solve_time))
    A, b = design.setpoints.polytope.A, design.setpoints.polytope.b
    assert (A @ s["y_s_star"] <= b + 1e-9).all()
    assert s["final_output_distance"] == float(np.abs(run.y[-1] - s["y_s_star"]).max())


def _same_summary(a: dict, b: dict) -> bool:
    """Two summaries equal value for value (floats bit for bit)."""
    if a.keys() != b.keys():
        return False
    for key in a:
        x, y = a[key], b[key]
        if isinstance(x, np.ndarray):
            if x.tobytes() != np.asarray(y).tobytes():
                return False
        elif isinstance(x, float):
            if np.float64(x).tobytes() != np.float64(y).tobytes():
                return False
        elif x != y:
            return False
    return True


def test_summaries_of_many_runs_equal_each_runs_summary() -> None:
    """The stacked computation gives summary()'s dicts bit for bit: runs of one length
    (two final targets, one of them shared), and a ragged set (run by run)."""
    design, _ = paper_design()
    runs = [fake_run(s, T=40) for s in range(6)]
    runs[2] = replace(runs[2], y_t=runs[0].y_t.copy())
    got = summaries(runs, design)
    assert len(got) == 6
    for run, sm in zip(runs, got, strict=True):
        assert _same_summary(sm, summary(run, design))
    ragged = [fake_run(0, T=12), fake_run(1, T=5)]
    for run, sm in zip(ragged, summaries(ragged, design), strict=True):
        assert _same_summary(sm, summary(run, design))
    assert summaries([], design) == []
    bad = replace(runs[0], status=np.full(40, 9, dtype=np.int64))
    with pytest.raises(ValueError, match=r"\[9\]"):
        summaries([bad, runs[1]], design)


def test_status_counts_by_name() -> None:
    st = np.array([3, 3, 3, 0, 0, 1, 5])
    assert status_counts(st) == {
        "SOLVED": 2,
        "FALLBACK_SOLVER_FAILED": 1,
        "FALLBACK_CONSTRAINT_VIOLATION": 0,
        "INFEASIBLE_START": 3,
        "INVALID_INPUT": 0,
        "FALLBACK_DEADLINE": 1,
    }
    with pytest.raises(ValueError, match=r"\[7\]"):
        status_counts(np.array([0, 7]))


def test_the_schema_document_lists_every_dataset_and_status() -> None:
    text = (Path(__file__).resolve().parents[2] / "docs" / "results.md").read_text()
    assert f"schema version {SCHEMA_VERSION}" in text
    for key in RUN_ARRAYS:
        assert f"| `{key}` |" in text, key
    for status in SolveStatus:
        assert f"{int(status)} " in text.split("| `status` |")[1].splitlines()[0], status


@pytest.mark.parametrize(
    ("edit", "named"),
    [
        (lambda h: h["runs/x"].__setitem__((1, 3, 2), -h["runs/x"][1, 3, 2]), "/runs/x"),
        (
            lambda h: h["runs/status"].__setitem__((0, 0), (h["runs/status"][0, 0] + 1) % 5),
            "/runs/status",
        ),
        (lambda h: h["runs/u"].__setitem__((0, 6, 0), 1.0), "/runs/u"),  # in the padding
        (lambda h: h.attrs.__setitem__("Ts", 1.0), "/@Ts"),
        (lambda h: h["runs/name"].__setitem__(0, "other"), "/runs/name"),
        (lambda h: h["runs/steps"].__setitem__(0, 7), "/runs/steps"),
        (lambda h: h.attrs.__setitem__("layout", "groups"), "/@layout"),
        # the scales still list the removed datasets: refused before any digest is compared
        (lambda h: h.__delitem__("runs/u"), "/input@REFERENCE_LIST: a reference that does not"),
        (lambda h: h.attrs.__setitem__("unfinished", 1), "/@unfinished"),
    ],
)
def test_a_tampered_results_file_is_refused_in_one_line(tmp_path: Path, spec, edit, named) -> None:
    """One flipped value (or attribute, or a removed dataset) after writing: the content
    digest no longer matches and read_results names the item."""
    path = tmp_path / "r.h5"
    write_results(path, results_of([fake_run(0, T=5), fake_run(1, T=7)], spec), "00")
    read_results(path)
    with h5py.File(path, "a") as h5:
        edit(h5)
    with pytest.raises(ResultsError, match=r"content digest mismatch|does not resolve") as exc:
        read_results(path)
    assert named in str(exc.value) and "\n" not in str(exc.value)
    assert str(exc.value).startswith(str(path))


def test_a_results_file_without_digest_is_refused(tmp_path: Path, spec) -> None:
    """Removing the digest, even with the flag of an unfinished log, does not make a
    simulated file readable: only a runtime log may be unfinished."""
    path = write_results(tmp_path / "r.h5", results_of([fake_run(0, T=4)], spec), "00")
    with h5py.File(path, "a") as h5:
        del h5.attrs[DIGEST_ATTR]
    with pytest.raises(ResultsError, match=r"no content digest.*rnmpct simulate"):
        read_results(path)
    with h5py.File(path, "a") as h5:
        h5.attrs["unfinished"] = 1
    with pytest.raises(ResultsError, match="no content digest"):
        read_results(path)
    with h5py.File(path, "a") as h5:  # as the first schema-2 files were written
        del h5.attrs["unfinished"], h5.attrs["file_kind"], h5.attrs[MANIFEST_ATTR]
    with pytest.raises(ResultsError, match=r"no content digest.*rnmpct simulate` again$"):
        read_results(path)


def test_a_run_without_final_state_is_a_runtime_logs_only(tmp_path: Path, spec) -> None:
    run = fake_run(0, T=6)
    short = replace(run, x=run.x[:-1], final_state=False)
    results = results_of([short], spec)  # T rows are valid when flagged...
    assert results.time(0).shape == (6,)
    with pytest.raises(ValueError, match="x has shape"):
        results_of([replace(run, final_state=False)], spec)  # ...and only then
    with pytest.raises(ValueError, match="no final state"):
        write_results(tmp_path / "r.h5", results, "00")  # write_results writes whole runs


def _log(path: Path, spec, run: RunResult, final: bool, close: bool) -> RunWriter:
    """``run`` written sample by sample into a runtime log with one extra dataset."""
    log = RunWriter(path, Results.from_spec((), spec), "ab" * 32, "cmd", name=run.name,
                    attrs={"url": "opc.tcp://h:1"}, extra={"sample": "i8"})  # fmt: skip
    for k in range(run.steps):
        log.append(
            x=run.x[k], u=run.u[k], y=run.y[k], y_s=run.y_s[k], y_t=run.y_t[k], w=run.w[k],
            status=int(run.status[k]), solve_time=float(run.solve_time[k]),
            iterations=int(run.iterations[k]), extra={"sample": 10 + k},
        )  # fmt: skip
        log.flush()
    if final:
        assert log.append_final_state(run.x[run.steps])
        assert not log.append_final_state(run.x[0])  # once
    if close:
        log.close()
        log.close()  # idempotent
    return log


def _layout(path: Path) -> dict[str, tuple]:
    """Every dataset's shape and dtype and every attribute name, with the scales attached."""
    out = {}
    with h5py.File(path) as h5:

        def visit(name, obj) -> None:
            if isinstance(obj, h5py.Dataset):
                scales = tuple(tuple(s.name for s in d.values()) for d in obj.dims)
                out[name] = (obj.shape, obj.dtype.str, scales, tuple(sorted(obj.attrs)))
            else:
                out[name] = tuple(sorted(obj.attrs))

        h5.visititems(visit)
        out["/"] = tuple(sorted(h5.attrs))
    return out


def test_a_log_written_sample_by_sample_is_the_groups_layout(tmp_path: Path, spec) -> None:
    """RunWriter's file, closed, has write_results' root attributes and name scales (plus
    its own), its one run in the groups layout (/runs/000 with the datasets, shapes and
    scales of schema version 2), passes the digest, and reads back the same run as the
    stacked file of write_results."""
    run = fake_run(7, T=9, name="opc.tcp://h:1")
    log = tmp_path / "log.h5"
    _log(log, spec, run, final=True, close=True)
    ref = write_results(tmp_path / "r.h5", results_of([run], spec), "ab" * 32, "cmd")
    a, b = _layout(log), _layout(ref)
    assert set(a["/"]) - set(b["/"]) == {"url"} and set(b["/"]) <= set(a["/"])
    assert set(a) - {"runs/000"} - {k for k in a if k.startswith("runs/000/")} == set(
        k for k in b if not k.startswith("runs/")
    )
    for dim in ("state", "input", "perturbation", "output"):
        assert a[dim][:2] == b[dim][:2], dim  # shape and dtype (the references differ)
    group = {k.removeprefix("runs/000/") for k in a if k.startswith("runs/000/")}
    assert group == {*RUN_ARRAYS, "time", "step_time", "sample"}
    assert a["runs/000/x"][:3] == ((10, 4), "<f8", (("/runs/000/time",), ("/state",)))
    assert a["runs/000/u"][:3] == ((9, 2), "<f8", (("/runs/000/step_time",), ("/input",)))
    assert a["runs/000/status"][3] == b["runs/status"][3]  # the flag attributes
    back, again = read_results(log), read_results(ref)
    assert back.attrs["layout"] == RunLayout.GROUPS.value
    assert runs_identical(back.runs[0], run, include_time=True) and back.runs[0].final_state
    assert runs_identical(back.runs[0], again.runs[0], include_time=True)
    assert back.attrs["file_kind"] == "runtime_log" and back.attrs["content_check"] == "ok"
    assert not back.unfinished and back.attrs["url"] == "opc.tcp://h:1"
    np.testing.assert_array_equal(back.time(0), again.time(0))
    with h5py.File(log) as h5:
        np.testing.assert_array_equal(h5["runs/000/sample"][()], 10 + np.arange(9))
        np.testing.assert_array_equal(h5["runs/000/time"][()], 15.0 * np.arange(10))
    with h5py.File(log, "a") as h5:  # a closed log is stamped: tampering is refused
        h5["runs/000/u"][2, 0] += 1.0
    with pytest.raises(ResultsError, match=r"/runs/000/u changed"):
        read_results(log)


def test_a_schema_2_results_file_is_read_in_the_groups_layout(tmp_path: Path, spec) -> None:
    """A file as schema version 2 wrote it (runs in groups, no root attribute layout,
    file_kind results) reads back its runs; a version-3 file whose layout says otherwise
    is malformed, not misread."""
    run = fake_run(9, T=6, name="old")
    path = tmp_path / "v2.h5"
    _log(path, spec, run, final=True, close=True)
    with h5py.File(path, "a") as h5:  # what write_results of version 2 wrote
        h5.attrs["schema_version"] = 2
        h5.attrs["file_kind"] = "results"
        del h5.attrs["layout"], h5.attrs["url"], h5["runs/000/sample"]
        write_digest(h5, MAX_BYTES, MAX_OBJECTS)
    back = read_results(path)
    (got,) = back.runs
    assert runs_identical(got, run, include_time=True) and got.name == "old"
    for layout in ("groups", "other"):
        with h5py.File(path, "a") as h5:
            h5.attrs["schema_version"] = 3
            h5.attrs["layout"] = layout
            write_digest(h5, MAX_BYTES, MAX_OBJECTS)
        if layout == "groups":
            assert runs_identical(read_results(path).runs[0], run, include_time=True)
        else:
            with pytest.raises(ResultsError, match=r"malformed.*'layout' is 'other'"):
                read_results(path)


def test_a_stacked_file_of_inconsistent_shapes_is_malformed(tmp_path: Path, spec) -> None:
    """Stamped anew after the edit (the digest matches): the shapes are still checked."""
    path = write_results(tmp_path / "r.h5", results_of([fake_run(0, T=5)], spec), "00")
    with h5py.File(path, "a") as h5:
        h5["runs/steps"][0] = 6  # more samples than rows
        write_digest(h5, MAX_BYTES, MAX_OBJECTS)
    with pytest.raises(ResultsError, match=r"malformed.*/runs/steps: a run of 6 samples in 5"):
        read_results(path)
    with h5py.File(path, "a") as h5:
        h5["runs/steps"][0] = 5
        del h5["runs/y"]
        h5["runs"].create_dataset("y", data=np.zeros((1, 4, 2)))
        write_digest(h5, MAX_BYTES, MAX_OBJECTS)
    with pytest.raises(ResultsError, match=r"malformed.*/runs/y has shape \(1, 4, 2\)"):
        read_results(path)


def test_an_unfinished_log_is_readable_and_flagged(tmp_path: Path, spec) -> None:
    """A log never closed (its writer died): no digest, unfinished = 1; read as it is,
    flagged in Results.attrs, x with T rows (final_state 0), time one entry per row."""
    run = fake_run(8, T=5)
    path = tmp_path / "log.h5"
    writer = _log(path, spec, run, final=False, close=False)
    try:
        back = read_results(path)  # while still open for writing (SWMR is not needed)
    finally:
        writer.h5.close()  # as a crash would leave it: nothing stamped
    back = read_results(path)
    (got,) = back.runs
    assert back.unfinished and back.attrs["content_check"] == "unfinished"
    assert back.attrs["unfinished"] == 1 and DIGEST_ATTR not in back.attrs
    assert not got.final_state and got.x.shape == (5, 4) and got.steps == 5
    np.testing.assert_array_equal(got.x, run.x[:5])
    np.testing.assert_array_equal(got.u, run.u)
    np.testing.assert_array_equal(back.time(0), 15.0 * np.arange(5))
    with h5py.File(path, "a") as h5:  # an unfinished log is unverified: edits go unseen
        h5["runs/000"].attrs["final_state"] = 1
    with pytest.raises(ResultsError, match="x has shape"):  # but shapes are still checked
        read_results(path)
