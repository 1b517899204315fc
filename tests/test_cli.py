"""The command line end to end on the four-tank: design all -> verify -> inspect -> diff."""

from __future__ import annotations

import inspect
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ARTIFACT, CONFIGS

from rnmpct_cli.certify import MAX_BOXES
from rnmpct_cli.cli import verify


def rnmpct(*args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "rnmpct_cli", *args], capture_output=True, text=True, cwd=cwd
    )


@pytest.fixture(scope="module")
def designed(tmp_path_factory) -> Path:
    art = tmp_path_factory.mktemp("cli") / "four_tank.h5"
    res = rnmpct("design", "all", str(CONFIGS / "four_tank.yaml"), "-o", str(art))
    assert res.returncode == 0, res.stderr
    # six of the 21 checks hold by construction: not counted as evidence
    assert "all 15 checks pass; 6 more hold by construction" in res.stdout
    return art


#: The reference was designed on another CPU: its BLAS kernels round differently in the last
#: bits, and the log-det LMI optimum moves by up to about 1.5e-5 relative (K, P; measured on an
#: AMD EPYC against the committed artifact). Same machine, same result: bit for bit (below).
REFERENCE_RTOL = "1e-4"


def test_design_all_reproduces_the_reference_artifact(designed) -> None:
    res = rnmpct("diff", str(designed), str(ARTIFACT), "--rtol", REFERENCE_RTOL)
    assert res.returncode == 0, res.stderr
    res = rnmpct("diff", str(designed), str(designed), "--rtol", "0", "--atol", "0")
    assert res.returncode == 0 and "no difference" in res.stdout


@pytest.mark.slow  # about a minute: the certified branch and bound
def test_verify_certifies_the_reference_and_strict_refuses_sampled_only(designed, tmp_path):
    """The four-tank reference design is certified: under --strict no check may rest on
    samples, and the certificate names how each was obtained."""
    report = tmp_path / "cert.md"
    spec = str(CONFIGS / "four_tank.yaml")
    res = rnmpct("verify", str(designed), "--spec", spec, "--strict", "--report", str(report))
    assert res.returncode == 0, res.stdout + res.stderr
    text = report.read_text()
    rows = {ln.split("|")[1].strip(): ln for ln in text.splitlines() if ln.startswith("| ")}
    for name in (
        "ass1.lipschitz_upper_bound",
        "ass7.5_invariance",
        "ass7.lyapunov_decrease",
        "ass9.setpoints_admissible",
        "ass7.2_omega_in_Z",
        "ass3.steady_state_jacobian",
    ):
        assert "| PASS | " in rows[name] and "| certified |" in rows[name], rows[name]
    assert "sampled 0." in text
    assert "all 15 checks pass; 6 more hold by construction (strict mode" in text
    assert "np." not in text and "| -0 |" not in text  # plain numbers
    # the quick sampled verification passes, but --strict refuses what rests on sampling
    res = rnmpct("verify", str(designed), "--no-certify")
    assert res.returncode == 0, res.stderr
    res = rnmpct("verify", str(designed), "--no-certify", "--strict")
    assert res.returncode == 1
    assert "FAILED" in res.stderr and "ass7.5_invariance" in res.stderr


def test_verify_box_budget_defaults_to_the_library_one() -> None:
    assert inspect.signature(verify).parameters["max_boxes"].default == MAX_BOXES


def test_inspect_shows_every_group(designed) -> None:
    res = rnmpct("inspect", str(designed))
    assert res.returncode == 0, res.stderr
    for word in ("L_x", "L_v", "L_w", "F(j)", "R(j)", "rho =", "Y_t vertices", "P"):
        assert word in res.stdout, word


def test_step_by_step_equals_design_all_prerequisites(tmp_path) -> None:
    art = tmp_path / "steps.h5"
    spec = str(CONFIGS / "four_tank.yaml")
    res = rnmpct("design", "tubes", spec, "-o", str(art))
    assert res.returncode == 2 and "rnmpct design terminal" in res.stderr
    assert not art.exists()
    assert rnmpct("design", "terminal", spec, "-o", str(art)).returncode == 0
    res = rnmpct("design", "setpoints", spec, "-o", str(art))
    assert res.returncode == 2 and "rnmpct design lipschitz" in res.stderr


def test_diff_detects_a_change(designed, tmp_path) -> None:
    import h5py

    other = tmp_path / "changed.h5"
    other.write_bytes(designed.read_bytes())
    with h5py.File(other, "a") as h:
        h["terminal/rho"][()] = float(h["terminal/rho"][()]) * 1.01
    res = rnmpct("diff", str(designed), str(other))
    assert res.returncode == 1
    assert "/terminal/rho" in res.stderr


def test_design_all_certify_on_a_pendulum(tmp_path) -> None:
    """`design all --certify` verifies with certified bounds: nothing rests on samples."""
    art = tmp_path / "pendulum.h5"
    res = rnmpct("design", "all", str(CONFIGS / "pendulum.yaml"), "-o", str(art), "--certify")
    assert res.returncode == 0, res.stdout + res.stderr
    assert "all 15 checks pass; 6 more hold by construction" in res.stdout
    assert "rest on samples" not in res.stdout
    rows = [ln.split("│") for ln in res.stdout.splitlines() if ln.startswith("│ ")]
    evidence = [r[5].strip() for r in rows if r[1].strip()]  # column "evidence"
    assert len(evidence) == 21 and set(evidence) <= {"exact", "by construction", "certified"}


def test_version_prints_the_package_version(tmp_path) -> None:
    from rnmpct_cli._version import __version__

    res = rnmpct("--version", cwd=tmp_path)
    assert res.returncode == 0, res.stderr
    assert res.stdout.strip() == f"rnmpct {__version__}"


def test_simulate_then_export_counts_statuses_and_keeps_the_umask(tmp_path) -> None:
    """A short default run (the paper's x0 starts outside the feasible region: 7 samples
    INFEASIBLE_START), its summary by status name, the file modes of the results and of the
    exports, and the exports read back by pandas and xarray against the results file."""
    import os

    import numpy as np
    import pandas as pd
    import xarray as xr

    from rnmpct_cli.sim import export_results, read_results

    old = os.umask(0o022)  # inherited by the subprocesses
    try:
        sim = rnmpct("simulate", str(ARTIFACT), "--steps", "12", "--workers", "1", cwd=tmp_path)
        assert sim.returncode == 0, sim.stderr
        res = rnmpct("export", "results.h5", "--format", "csv", "-o", "r.csv", cwd=tmp_path)
        assert res.returncode == 0, res.stderr
        assert "wrote r.csv" in res.stdout
        outs = {"csv": tmp_path / "r.csv"}
        for fmt, name in (("parquet", "r.parquet"), ("netcdf", "r.nc")):  # what export calls
            outs[fmt] = export_results(tmp_path / "results.h5", fmt, tmp_path / name)
    finally:
        os.umask(old)
    results = read_results(tmp_path / "results.h5")
    (run,) = results.runs
    assert list(run.status) == [3] * 7 + [0] * 5, run.status
    assert "SOLVED 5, INFEASIBLE_START 7" in " ".join(sim.stdout.split()), sim.stdout
    for p in [tmp_path / "results.h5", *outs.values()]:
        assert p.stat().st_mode & 0o777 == 0o644, p
    # the CSV and Parquet tables and the NetCDF dataset hold the run's arrays, at k * Ts
    t = 15.0 * np.arange(13)
    for df in (pd.read_csv(outs["csv"]), pd.read_parquet(outs["parquet"]).reset_index()):
        np.testing.assert_array_equal(df["time"], t)
        np.testing.assert_array_equal(df[["x.h1", "x.h2", "x.h3", "x.h4"]], run.x)
        np.testing.assert_array_equal(df[["u.qa", "u.qb"]].to_numpy()[:12], run.u)
        np.testing.assert_array_equal(df[["y_s.y1", "y_s.y2"]].to_numpy()[:12], run.y_s)
        assert list(df["status"][:12]) == ["INFEASIBLE_START"] * 7 + ["SOLVED"] * 5
    with xr.open_dataset(outs["netcdf"]) as ds:
        np.testing.assert_array_equal(ds["time"], t)
        np.testing.assert_array_equal(ds["y_t"].isel(run=0)[:12], run.y_t)
        np.testing.assert_array_equal(ds["x"].sel(state="h4").isel(run=0), run.x[:, 3])


def _rnmpct_at(columns: int, *args: str, cwd: Path | None = None) -> subprocess.CompletedProcess:
    """``rnmpct ARGS`` on a pseudo-terminal ``columns`` wide (``COLUMNS``, as a user's
    terminal; ``TERM=dumb``: no colours); its terminal output as plain text."""
    import os
    import pty
    import re

    master, slave = pty.openpty()
    env = {**os.environ, "COLUMNS": str(columns), "TERM": "dumb", "NO_COLOR": "1"}
    proc = subprocess.Popen(
        [sys.executable, "-m", "rnmpct_cli", *args],
        stdin=subprocess.DEVNULL, stdout=slave, stderr=subprocess.PIPE, cwd=cwd, env=env,
    )  # fmt: skip
    os.close(slave)
    chunks = []
    while True:
        try:
            data = os.read(master, 65536)
        except OSError:  # EIO: the child closed the terminal
            break
        if not data:
            break
        chunks.append(data)
    stderr = proc.stderr.read().decode()
    proc.wait()
    os.close(master)
    text = re.sub(r"\x1b\[[0-9;?]*[A-Za-z]", "", b"".join(chunks).decode())
    # a line redrawn in place (a spinner) keeps what was drawn last
    lines = [ln.split("\r")[-1] for ln in text.replace("\r\n", "\n").split("\n")]
    return subprocess.CompletedProcess(args, proc.returncode, "\n".join(lines), stderr)


#: A negative zero as printed text: -0, -0.0, -0.000, -0e+00 (not -0.5 or -0.0012)
NEGATIVE_ZERO = r"(?<![\w.])-0(?:\.0*)?(?:e[+-]?0+)?(?![\w.])"


def _plain(text: str) -> None:
    import re

    assert "…" not in text  # folded or wrapped, never cut
    assert "np." not in text and not re.search(NEGATIVE_ZERO, text), text
    assert max(len(line) for line in text.splitlines()) <= 80


def _column(text: str, col: int) -> str:
    """The cells of column ``col`` of the rich tables in ``text``, concatenated in order."""
    return "".join(
        line.split("│")[col + 1].strip() for line in text.splitlines() if line.startswith("│")
    )


def test_tables_fold_at_80_columns_with_plain_numbers(tmp_path) -> None:
    import re

    ver = _rnmpct_at(
        80, "verify", str(ARTIFACT), "--no-certify", "--report", "cert.md", cwd=tmp_path
    )
    assert ver.returncode == 0, ver.stderr
    _plain(ver.stdout)
    cert = (tmp_path / "cert.md").read_text()
    assert "np." not in cert and not re.search(NEGATIVE_ZERO, cert)
    # every check name of the (unwrapped) certificate, whole in the folded first column
    names = [ln.split(" | ")[0][2:] for ln in cert.splitlines() if re.match(r"\| \w+\.", ln)]
    assert len(names) == 21 and "ass1.lipschitz_upper_bound" in names
    assert _column(ver.stdout, 0) == "".join(names)
    ins = _rnmpct_at(80, "inspect", str(ARTIFACT))
    assert ins.returncode == 0, ins.stderr
    _plain(ins.stdout)
    sim = _rnmpct_at(80, "simulate", str(ARTIFACT), "--steps", "12", "--workers", "1", cwd=tmp_path)
    assert sim.returncode == 0, sim.stderr
    _plain(sim.stdout)
    assert _column(sim.stdout, 0).replace(" ", "") == "w=[0.0,0.0]"  # the run's name
    assert _column(sim.stdout, 7).replace(" ", "") == "SOLVED5,INFEASIBLE_START7"


def test_inspect_lists_the_distinct_vertices_of_Yt() -> None:
    import h5py
    import numpy as np

    with h5py.File(ARTIFACT, "r") as f:
        V = f["setpoints/vertices"][()]
    side = (V.max(axis=0) - V.min(axis=0)).max()
    dup = {
        j
        for i in range(len(V))
        for j in range(i + 1, len(V))
        if np.abs(V[i] - V[j]).max() <= 1e-6 * side
    }
    res = rnmpct("inspect", str(ARTIFACT))
    assert res.returncode == 0, res.stderr
    assert f"{len(V) - len(dup)} distinct vertices of {len(V)} stored" in res.stdout
    text = res.stdout[res.stdout.index("Y_t vertices") :]
    rows = [ln.split("│")[2:4] for ln in text.splitlines() if ln.startswith("│")]
    printed = [(float(a), float(b)) for a, b in rows]
    expected = [tuple(v) for j, v in enumerate(V) if j not in dup]
    assert len(printed) == len(expected) == len(set(printed))  # no row printed twice
    np.testing.assert_allclose(printed, expected, atol=5e-5)


def test_cvxpy_inaccuracy_warnings_are_not_printed_and_filters_are_restored(
    monkeypatch, capsys
) -> None:
    """cvxpy's "Solution may be inaccurate. Try another solver ..." (Clarabel's
    optimal_inaccurate, which the design checks and reports itself) never reaches the
    terminal; another warning still does, and the caller's warning filters are unchanged."""
    import warnings

    import rnmpct_cli.io
    from rnmpct_cli.cli import main

    def noisy(*args, **kwargs):
        warnings.warn("Solution may be inaccurate. Try another solver, ...", stacklevel=1)
        warnings.warn("something else", stacklevel=1)
        return []

    monkeypatch.setattr(rnmpct_cli.io, "diff_artifacts", noisy)
    before = list(warnings.filters)
    with warnings.catch_warnings(record=True) as seen:
        warnings.simplefilter("always")
        with pytest.raises(SystemExit) as exit_info:
            main(["diff", str(ARTIFACT), str(ARTIFACT)])
    assert exit_info.value.code == 0
    texts = [str(w.message) for w in seen]
    assert "something else" in texts
    assert not [t for t in texts if t.startswith("Solution may be inaccurate")]
    assert list(warnings.filters) == before
    capsys.readouterr()
