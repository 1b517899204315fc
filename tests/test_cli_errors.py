"""CLI error handling for artifacts, and the help texts.

Every user error (missing, foreign, incomplete or stale artifact) must exit with code 2 and
print exactly one line on stderr, without a traceback, and must not touch the artifact.
"""

from __future__ import annotations

import hashlib
import os
import re
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import h5py
import pytest

ROOT = Path(__file__).resolve().parents[1]
FOUR_TANK = ROOT / "configs" / "four_tank.yaml"
TIMEOUT = 300


def _rnmpct() -> list[str]:
    """The console script next to the running interpreter (the venv's), else ``-c``."""
    script = Path(sys.executable).with_name("rnmpct")
    if script.is_file():
        return [str(script)]
    return [sys.executable, "-c", "from rnmpct_cli.cli import app; app()"]


@dataclass(frozen=True)
class Result:
    returncode: int
    stdout: str
    stderr: str

    def report(self) -> str:
        return f"exit {self.returncode}\nstderr:\n{self.stderr}\nstdout:\n{self.stdout}"


def run(*args: str | Path, cwd: Path, columns: int | None = None) -> Result:
    env = dict(os.environ)
    if columns is not None:
        env["COLUMNS"] = str(columns)
    proc = subprocess.run(
        [*_rnmpct(), *map(str, args)],
        cwd=cwd,
        capture_output=True,
        text=True,
        timeout=TIMEOUT,
        env=env,
    )
    return Result(proc.returncode, proc.stdout, proc.stderr)


def assert_user_error(res: Result, *fragments: str) -> str:
    """Exit 2, exactly one line on stderr containing every fragment, no traceback."""
    assert res.returncode == 2, res.report()
    assert "Traceback" not in res.stderr + res.stdout, res.report()
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.report()
    line = lines[0]
    assert line.startswith("error: "), res.report()
    for frag in fragments:
        assert frag in line, f"{frag!r} not in {line!r}"
    return line


def _sha(path: Path) -> str:
    return hashlib.sha256(path.read_bytes()).hexdigest()


def _listing(directory: Path) -> list[str]:
    return sorted(p.name for p in directory.iterdir())


# --------------------------------------------------------------------------------------
# artifacts that cannot be read
# --------------------------------------------------------------------------------------


def test_verify_missing_artifact(tmp_path: Path) -> None:
    res = run("verify", "missing.h5", cwd=tmp_path)
    assert_user_error(res, "missing.h5", "no such artifact")
    assert _listing(tmp_path) == []


def test_inspect_non_hdf5_file(tmp_path: Path) -> None:
    notes = tmp_path / "notes.h5"
    notes.write_text("this is not an HDF5 file\n", encoding="utf-8")
    before = _sha(notes)
    res = run("inspect", notes.name, cwd=tmp_path)
    assert_user_error(res, "notes.h5", "not an HDF5 file")
    assert _sha(notes) == before
    assert _listing(tmp_path) == ["notes.h5"]


def test_inspect_foreign_hdf5_file(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "foreign.h5", "w") as h:
        h.attrs["schema"] = "something-else"
        h.create_dataset("x", data=[1.0, 2.0])
    res = run("inspect", "foreign.h5", cwd=tmp_path)
    assert_user_error(res, "foreign.h5", "not an rnmpct design artifact")


def test_inspect_malformed_artifact_without_spec_text(tmp_path: Path) -> None:
    with h5py.File(tmp_path / "broken.h5", "w") as h:
        h.attrs["schema"] = "rnmpct-design"
        h.attrs["schema_version"] = 1
    res = run("inspect", "broken.h5", cwd=tmp_path)
    assert_user_error(res, "broken.h5")


def test_verify_missing_artifact_with_brackets_in_name(tmp_path: Path) -> None:
    res = run("verify", "run[/x].h5", cwd=tmp_path)
    assert_user_error(res, "run[/x].h5", "no such artifact")


# --------------------------------------------------------------------------------------
# a partial artifact: only the terminal step (K, P) has been run
# --------------------------------------------------------------------------------------


@pytest.fixture(scope="module")
def partial(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """``rnmpct design terminal four_tank.yaml -o art.h5`` in a fresh directory."""
    d = tmp_path_factory.mktemp("partial")
    spec = d / "four_tank.yaml"
    spec.write_bytes(FOUR_TANK.read_bytes())
    res = run("design", "terminal", spec.name, "-o", "art.h5", cwd=d)
    assert res.returncode == 0, res.report()
    art = d / "art.h5"
    assert art.is_file()
    with h5py.File(art, "r") as h:
        assert "terminal" in h and "lipschitz" not in h
    return spec, art


def test_tubes_without_lipschitz_names_the_missing_step(partial: tuple[Path, Path]) -> None:
    spec, art = partial
    before = _sha(art)
    listing = _listing(art.parent)
    res = run("design", "tubes", spec.name, "-o", art.name, cwd=art.parent)
    line = assert_user_error(res, "lipschitz", "rnmpct design lipschitz")
    assert "group" in line or "missing" in line or "no " in line, line
    assert _sha(art) == before, "a refused step rewrote the artifact"
    assert _listing(art.parent) == listing, "a refused step left a file behind"


def test_verify_with_another_spec_is_a_hash_mismatch(
    partial: tuple[Path, Path], tmp_path: Path
) -> None:
    spec, art = partial
    other = tmp_path / "other.yaml"
    # the same plant, but a different text: the artifact must still be refused
    other.write_text(spec.read_text(encoding="utf-8") + "# edited\n", encoding="utf-8")
    before = _sha(art)
    res = run("verify", art, "--spec", other, cwd=tmp_path)
    line = assert_user_error(res, "art.h5", "other.yaml", "sha256")
    assert re.search(r"another spec|differs|mismatch", line), line
    assert _sha(art) == before
    assert _listing(tmp_path) == ["other.yaml"]


def test_design_step_with_another_spec_is_a_hash_mismatch(
    partial: tuple[Path, Path], tmp_path: Path
) -> None:
    spec, art = partial
    other = tmp_path / "other.yaml"
    other.write_text(spec.read_text(encoding="utf-8").replace("horizon: 4", "horizon: 5"))
    before = _sha(art)
    listing = _listing(art.parent)
    res = run("design", "lipschitz", other, "-o", art, cwd=tmp_path)
    assert_user_error(res, "art.h5", "other.yaml", "sha256")
    assert _sha(art) == before
    assert _listing(art.parent) == listing


def test_verify_with_missing_spec_file(partial: tuple[Path, Path], tmp_path: Path) -> None:
    _, art = partial
    res = run("verify", art, "--spec", "nope.yaml", cwd=tmp_path)
    assert_user_error(res, "nope.yaml")


def test_simulate_refuses_an_incomplete_artifact(
    partial: tuple[Path, Path], tmp_path: Path
) -> None:
    _, art = partial
    res = run("simulate", art, "-o", "res.h5", cwd=tmp_path)
    assert_user_error(res, "lipschitz", "rnmpct design lipschitz")
    assert _listing(tmp_path) == []


def test_simulate_refuses_a_foreign_spec_and_a_stale_schema(tmp_path: Path) -> None:
    ref = ROOT / "artifacts" / "four_tank.h5"
    other = tmp_path / "other.yaml"
    other.write_text(FOUR_TANK.read_text(encoding="utf-8") + "# edited\n", encoding="utf-8")
    res = run("simulate", ref, "--spec", other, "-o", "res.h5", cwd=tmp_path)
    assert_user_error(res, "other.yaml", "sha256")
    stale = tmp_path / "stale.h5"
    stale.write_bytes(ref.read_bytes())
    with h5py.File(stale, "a") as h:
        h.attrs["schema_version"] = 99
    res = run("simulate", stale, "-o", "res.h5", cwd=tmp_path)
    assert_user_error(res, "schema version 99")
    assert sorted(_listing(tmp_path)) == ["other.yaml", "stale.h5"]


def test_simulate_rejects_a_perturbation_beyond_its_bound(tmp_path: Path) -> None:
    res = run(
        "simulate", ROOT / "artifacts" / "four_tank.h5", "--w", "0.01,0", "-o", "r.h5", cwd=tmp_path
    )
    assert_user_error(res, "--w", "exceeds its bound")
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        pytest.param(("--steps", "-3"), ["--steps", ">= 1", "-3"], id="steps-negative"),
        pytest.param(("--w-random", "-1"), ["--w-random", ">= 0"], id="w-random-negative"),
        pytest.param(("--workers", "abc"), ["--workers", "integer", "--help"], id="workers-type"),
        pytest.param(("--nope",), ["No such option", "--nope"], id="unknown-option"),
    ],
)
def test_simulate_bad_options_are_one_line_errors(
    args: tuple[str, ...], fragments: list[str], tmp_path: Path
) -> None:
    res = run("simulate", ROOT / "artifacts" / "four_tank.h5", *args, "-o", "r.h5", cwd=tmp_path)
    assert_user_error(res, *fragments)
    assert _listing(tmp_path) == []


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        pytest.param(("verify",), ["Missing argument", "rnmpct verify --help"], id="no-artifact"),
        pytest.param(
            ("verify", "x.h5", "--max-boxes", "0"),
            ["--max-boxes", "greater than or equal"],
            id="range",
        ),
        pytest.param(("design", "all", "--max-tries", "x"), ["--max-tries"], id="type"),
        pytest.param(("frobnicate",), ["No such command", "frobnicate"], id="no-command"),
    ],
)
def test_usage_errors_are_one_line(args: tuple[str, ...], fragments: list[str], tmp_path) -> None:
    """Wrong types, out-of-range values, unknown options and commands: the same one-line
    error and exit 2 as every other user error (not a usage box)."""
    assert_user_error(run(*args, cwd=tmp_path), *fragments)


def test_bare_command_prints_the_help(tmp_path: Path) -> None:
    res = run(cwd=tmp_path)
    assert res.returncode == 0, res.report()
    assert "Usage: rnmpct" in res.stdout and "simulate" in res.stdout


# --------------------------------------------------------------------------------------
# help
# --------------------------------------------------------------------------------------


def _flat(text: str) -> str:
    """Help text without the box drawing and line breaks of rich's panels."""
    text = re.sub(r"[│╭╮╰╯─┃━┏┓┗┛]", " ", text)
    return re.sub(r"\s+", " ", text)


@pytest.mark.parametrize(
    ("args", "phrases"),
    [
        pytest.param(
            ("--help",),
            ["Robust nonlinear MPC for tracking", "offline design", "design", "verify", "inspect"],
            id="rnmpct",
        ),
        pytest.param(
            ("design", "--help"),
            [
                "Offline design steps",
                "prerequisite step is missing",
                "terminal",
                "lipschitz",
                "tubes",
                "setpoints",
                "all",
            ],
            id="design",
        ),
        pytest.param(
            ("design", "all", "--help"),
            ["The whole pipeline", "verification", "--output", "--max-tries", "Plant spec"],
            id="design-all",
        ),
    ],
)
def test_help(args: tuple[str, ...], phrases: list[str], tmp_path: Path) -> None:
    res = run(*args, cwd=tmp_path, columns=120)
    assert res.returncode == 0, res.report()
    assert "Traceback" not in res.stderr, res.report()
    text = _flat(res.stdout)
    assert "Usage: rnmpct" in text, res.stdout
    for phrase in phrases:
        assert phrase in text, f"{phrase!r} not in help:\n{res.stdout}"
    assert _listing(tmp_path) == []


# --------------------------------------------------------------------------------------
# output paths that cannot be written: refused before any work
# --------------------------------------------------------------------------------------


def test_unwritable_outputs_are_one_line_before_work(tmp_path: Path) -> None:
    ref = ROOT / "artifacts" / "four_tank.h5"
    (tmp_path / "adir").mkdir()
    (tmp_path / "afile").write_text("x")
    cases = [
        (("simulate", ref, "-o", "adir"), ("--output", "is a directory")),
        (("simulate", ref, "-o", "afile/r.h5"), ("--output", "afile is not a directory")),
        (("simulate", ref, "-o", "r.h5", "--plots", "afile"), ("--plots", "not a directory")),
        (("simulate", ref, "-o", ref), ("--output", "an input")),
        (("verify", ref, "--no-certify", "--report", "nodir/x.md"), ("--report", "nodir")),
        (("design", "all", FOUR_TANK, "-o", "afile/x.h5"), ("--output", "not a directory")),
    ]
    for args, fragments in cases:
        assert_user_error(run(*args, cwd=tmp_path), *fragments)
    assert _listing(tmp_path) == ["adir", "afile"]
    assert _listing(tmp_path / "adir") == []


# --------------------------------------------------------------------------------------
# a bug: one line "internal error", exit 1; --debug shows the traceback
# --------------------------------------------------------------------------------------


def test_an_internal_error_is_one_line_and_debug_shows_the_traceback(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    import rnmpct_cli.io as rio
    from rnmpct_cli.cli import main

    def boom(*args: object, **kw: object) -> None:
        raise ZeroDivisionError("a bug\nover two lines")

    monkeypatch.setattr(rio, "diff_artifacts", boom)
    for argv, traceback in (
        (["diff", "a.h5", "b.h5"], False),
        (["diff", "--debug", "a", "b"], True),
    ):
        with pytest.raises(SystemExit) as info:
            main(argv)
        assert info.value.code == 1
        err = capsys.readouterr().err
        last = err.strip().splitlines()[-1]
        assert last == (
            "internal error: ZeroDivisionError: a bug over two lines "
            "(please report; rerun with --debug for the traceback)"
        )
        assert ("Traceback" in err) is traceback
        if not traceback:
            assert len(err.strip().splitlines()) == 1


def test_export_errors_are_one_line(tmp_path: Path) -> None:
    """An artifact instead of results, an old schema, an unknown format: exit 2, one line,
    nothing written (the other refusals: tests/sim/test_results.py, test_export.py)."""
    res = run("export", ROOT / "artifacts" / "four_tank.h5", "-o", "r.csv", cwd=tmp_path)
    assert_user_error(res, "not a results file")
    old = tmp_path / "old.h5"
    with h5py.File(old, "w") as h:
        h.attrs["schema_version"] = 1
        h.create_group("runs")
    res = run("export", old, "-o", "r.csv", cwd=tmp_path)
    assert_user_error(res, "schema version 1", "older", "rnmpct simulate")
    assert _listing(tmp_path) == ["old.h5"]


def test_export_refuses_a_tampered_results_file_and_flags_an_unfinished_log(
    tmp_path: Path,
) -> None:
    """A results file with one flipped value: exit 2, one line naming the dataset, nothing
    written. A runtime log never closed (no digest): exported, with one warning line."""
    import numpy as np

    from rnmpct_cli.model.spec import load_spec
    from rnmpct_cli.sim import Results, RunResult, RunWriter, write_results

    spec = load_spec(FOUR_TANK)
    T = 3
    run_ = RunResult(
        x=np.full((T + 1, 4), 0.5), u=np.ones((T, 2)), y=np.full((T, 2), 0.5),
        y_s=np.full((T, 2), 0.6), y_t=np.full((T, 2), 0.65), w=np.zeros((T, 2)),
        status=np.zeros(T, dtype=np.int64), solve_time=np.full(T, 1e-3),
        iterations=np.ones(T, dtype=np.int64), name="one",
    )  # fmt: skip
    good = write_results(tmp_path / "r.h5", Results.from_spec([run_], spec), "00", "test")
    with h5py.File(good, "a") as h:
        h["runs/x"][0, 2, 1] = 0.25
    res = run("export", good, "-o", "r.csv", cwd=tmp_path)
    assert_user_error(res, "r.h5", "content digest mismatch", "/runs/x changed")
    assert _listing(tmp_path) == ["r.h5"]
    log = RunWriter(tmp_path / "log.h5", Results.from_spec((), spec), "00", "test")
    for k in range(T):
        log.append(
            x=run_.x[k], u=run_.u[k], y=run_.y[k], y_s=run_.y_s[k], y_t=run_.y_t[k],
            w=run_.w[k], status=0, solve_time=1e-3, iterations=1,
        )  # fmt: skip
    log.flush()
    log.h5.close()  # as a killed writer leaves it: not stamped
    res = run("export", "log.h5", "-o", "log.csv", cwd=tmp_path)
    assert res.returncode == 0, res.report()
    (line,) = res.stderr.strip().splitlines()
    assert line.startswith("warning: log.h5: an unfinished runtime log"), line
    assert "log.csv" in _listing(tmp_path)


def test_a_start_outside_x_is_refused_and_an_unreachable_target_is_named(tmp_path: Path) -> None:
    ref = ROOT / "artifacts" / "four_tank.h5"
    res = run(
        "simulate", ref, "-o", "r.h5", "--x0", "-0.1,0.3,0.2,0.3", "--steps", "3", cwd=tmp_path
    )
    assert_user_error(res, "--x0", "h1 = -0.1 is below its bound 0.2 of X")
    assert _listing(tmp_path) == []
    res = run("simulate", ref, "-o", "r.h5", "--setpoints", "2.0,2.0:3", cwd=tmp_path)
    assert res.returncode == 0, res.report()
    warn = [ln for ln in res.stderr.splitlines() if ln.startswith("warning: ")]
    assert len(warn) == 1 and "y_t = [2, 2] lies outside Y_t" in warn[0]
    assert "the loop tracks y_s* = [" in warn[0]


# --------------------------------------------------------------------------------------
# resource limits and the output lock
# --------------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("args", "fragments"),
    [
        pytest.param(("--seed", "-1"), ["--seed", ">= 0"], id="seed"),
        pytest.param(
            ("--w-random", "90000", "--steps", "5000"),
            ["simulate samples", "at most 100000000"],
            id="samples",
        ),
        pytest.param(
            ("--w-random", "50", "--workers", "1", "--max-memory", "100M"),
            ["needs about", "50 run(s)", "--max-memory budget"],
            id="memory",
        ),
    ],
)
def test_simulate_refuses_requests_beyond_the_limits_before_work(
    args: tuple[str, ...], fragments: list[str], tmp_path: Path
) -> None:
    """A sample (every limit is checked by tests/test_limits.py): one line, exit 2, before
    any work and before any file is written."""
    res = run("simulate", ROOT / "artifacts" / "four_tank.h5", *args, "-o", "r.h5", cwd=tmp_path)
    assert_user_error(res, *fragments)
    assert _listing(tmp_path) == []


def test_design_refuses_sizes_beyond_the_limits_before_work(tmp_path: Path) -> None:
    text = FOUR_TANK.read_text(encoding="utf-8")
    big = tmp_path / "big.yaml"
    big.write_text(text.replace("substeps: 1", "substeps: 100000"), encoding="utf-8")
    res = run("design", "all", big, "-o", "d.h5", cwd=tmp_path)
    assert_user_error(res, "dynamics.substeps", "<= 1000", "100000")
    res = run("design", "all", FOUR_TANK, "-o", "d.h5", "--max-memory", "300M", cwd=tmp_path)
    assert_user_error(res, "needs about", "Lipschitz samples", "design.lipschitz.random")
    assert _listing(tmp_path) == ["big.yaml"]


def test_a_second_writer_of_one_output_waits_or_fails(tmp_path: Path) -> None:
    """While another process holds the lock of r.h5: --max-waits 0 fails at once (exit 2,
    one line, nothing written); the default waits, says so once, and writes once free."""
    import multiprocessing as mp

    from rnmpct_cli.io.atomic import output_lock

    ctx = mp.get_context("fork")
    mine, theirs = ctx.Pipe()

    def hold(conn) -> None:
        with output_lock(tmp_path / "r.h5"):
            conn.send("held")
            conn.recv()

    holder = ctx.Process(target=hold, args=(theirs,))
    holder.start()
    assert mine.recv() == "held"
    art = ROOT / "artifacts" / "four_tank.h5"
    try:
        res = run("simulate", art, "--steps", "3", "-o", "r.h5", "--max-waits", "0", cwd=tmp_path)
        assert_user_error(res, "r.h5", f"another process (pid {holder.pid})")
        assert _listing(tmp_path) == [".r.h5.lock"]  # the holder's
        proc = subprocess.Popen(
            [*_rnmpct(), "simulate", str(art), "--steps", "3", "-o", "r.h5"],
            cwd=tmp_path,
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        first = proc.stderr.readline()  # blocks until the waiter speaks
        assert f"waiting for pid {holder.pid}" in first and "r.h5" in first
        assert proc.poll() is None and not (tmp_path / "r.h5").exists()
    finally:
        mine.send("go")
        holder.join()
    out, rest = proc.communicate(timeout=TIMEOUT)
    assert proc.returncode == 0, rest + out
    assert "Traceback" not in rest
    assert all(line.startswith("warning: the target") for line in rest.strip().splitlines())
    assert _listing(tmp_path) == ["r.h5"]
