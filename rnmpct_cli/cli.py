"""``rnmpct``: the command line, a thin layer over the library.

Every user error (bad spec, missing or stale artifact, infeasible design) prints one line
on stderr and exits with code 2; failed verification checks exit with code 1.
"""

from __future__ import annotations

import contextlib
import shlex
import sys
import warnings
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Annotated, TypeVar

import numpy as np
import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table
from rich.text import Text

from ._format import number_text as num
from ._format import vector_text
from .errors import DesignError, RnmpctError

app = typer.Typer(
    help="Robust nonlinear MPC for tracking: offline design (rnmpct design ...), checks "
    "(verify, inspect, diff), closed-loop simulation (simulate) and its export (export). "
    "Add --debug anywhere to see the traceback of an internal error.",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)
design_app = typer.Typer(
    help="Offline design steps. Each reads the spec and the artifact, refuses when a "
    "prerequisite step is missing, and rewrites the artifact atomically.",
    no_args_is_help=True,
)
app.add_typer(design_app, name="design")
# a terminal's width (rich reads COLUMNS, then the terminal); 160 columns into a pipe or file
out = Console(width=None if sys.stdout.isatty() else 160)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 160)
T = TypeVar("T")

SpecArg = Annotated[Path, typer.Argument(help="Plant spec (YAML).", show_default=False)]
ArtOpt = Annotated[Path, typer.Option("-o", "--output", help="Design artifact (HDF5).")]
ArtArg = Annotated[Path, typer.Argument(help="Design artifact (HDF5).", show_default=False)]
WaitOpt = Annotated[
    int | None,
    typer.Option(
        "--max-waits",
        help="When other rnmpct processes are writing the same output: wait for at most N "
        "of them in turn (one line on stderr says so), then fail with exit 2; 0 fails at "
        "once. Default: wait as long as it takes. Counts writers, never seconds.",
        min=0,
        show_default=False,
    ),
]
MemOpt = Annotated[
    str | None,
    typer.Option(
        "--max-memory",
        help="Refuse, before any work, a request whose memory estimate exceeds this (e.g. 2G, "
        "512M); the machine's memory always bounds it (docs/limits.md).",
        show_default=False,
    ),
]

SchedOpt = Annotated[
    str | None,
    typer.Option(
        help="dask.distributed scheduler address (e.g. tcp://127.0.0.1:8786): evaluate the "
        "batches of the branch and bound and of the Lipschitz sampling on that cluster (its "
        "workers need rnmpct; the result is the same as without).",
        show_default=False,
    ),
]


def _version(value: bool) -> None:
    if value:
        from ._version import __version__

        out.print(f"rnmpct {__version__}", highlight=False)
        raise typer.Exit(0)


@app.callback()
def _main(
    version: Annotated[
        bool,
        typer.Option(
            "--version", callback=_version, is_eager=True, help="Print the version and exit."
        ),
    ] = False,
) -> None:
    """The options of ``rnmpct`` itself (``--version``)."""


def _run(fn: Callable[[], T]) -> T:
    """Run ``fn``; a user error becomes one line on stderr and exit code 2."""
    try:
        return fn()
    except RnmpctError as exc:
        err.print(Text("error: ", style="bold red") + Text(str(exc)), soft_wrap=True)
        raise typer.Exit(2) from None


def _command() -> str:
    return " ".join(shlex.quote(a) for a in ["rnmpct", *sys.argv[1:]])


@contextlib.contextmanager
def _writing(path: Path, max_waits: int | None, option: str = "--output") -> Iterator[None]:
    """Hold the lock of output ``path`` (wait for at most ``max_waits`` other writers)."""
    from .io.atomic import output_lock

    with output_lock(path, max_waits, notify=lambda msg: err.print(Text(msg)), option=option):
        yield


def _check_memory(estimate, max_memory: str | None) -> None:
    from .limits import check_memory, parse_size

    check_memory(estimate, None if max_memory is None else parse_size(max_memory))


@contextlib.contextmanager
def _load_for_step(
    spec_path: Path, art: Path, max_waits: int | None, max_memory: str | None
) -> Iterator[tuple]:  # (spec, plant, design), with the artifact's lock held
    from .design.types import Design
    from .io.artifact import load_design
    from .io.atomic import check_output
    from .limits import design_memory
    from .model.plant import build_plant
    from .model.spec import load_spec

    check_output(art, "--output", create_parents=True, not_same_as=(spec_path,))
    spec = load_spec(spec_path)
    _check_memory(design_memory(spec), max_memory)
    with _writing(art, max_waits):
        design = load_design(art, spec_path) if art.exists() else Design(spec)
        yield spec, build_plant(spec), design


def _save(art: Path, design) -> None:
    from .io.artifact import save_design

    sha = save_design(art, design, _command())
    out.print(f"wrote {art} (sha256 {sha[:12]}…)")


@design_app.command("terminal")
def design_terminal(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    regain: Annotated[bool, typer.Option(help="Recompute K, P (drops later steps).")] = False,
    zeta: Annotated[float | None, typer.Option(help="Contraction factor for the LMI.")] = None,
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
) -> None:
    """K and P from the LMIs (or the spec's fixed ones); then ρ and Ω once tubes and Y_t
    exist in the artifact."""
    from .design import step_gain, step_level

    def go() -> None:
        with _load_for_step(spec, output, max_waits, max_memory) as (_, plant, d):
            if d.gain is None or regain or zeta is not None:
                d = step_gain(d, plant, zeta)
                out.print(
                    f"K, P: {d.gain.source} ({d.gain.status}), zeta = {num(d.gain.zeta, 'g')}"
                )
            if d.setpoints is not None:
                d = step_level(d, plant)
                out.print(
                    f"rho = {num(d.level.rho, '.6g')}, rho_Omega = "
                    f"{num(d.level.rho_omega, '.6g')} ({d.level.status})"
                )
            else:
                out.print(
                    "rho not computed yet: run `rnmpct design tubes` and "
                    "`rnmpct design setpoints`, then `rnmpct design terminal` again"
                )
            _save(output, d)

    _run(go)


@design_app.command("lipschitz")
def design_lipschitz(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    method: Annotated[str | None, typer.Option(help="sampled | certified")] = None,
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
    scheduler: SchedOpt = None,
) -> None:
    """Component-wise Lipschitz constants L_x, L_v, L_w under u = K x + c (needs K)."""
    from .design import step_lipschitz
    from .executor import open_executor

    def go() -> None:
        with (
            _load_for_step(spec, output, max_waits, max_memory) as (_, plant, d),
            open_executor(scheduler) as ex,
        ):
            with out.status("sampling the Jacobian blocks over X x U x W ..."):
                d = step_lipschitz(d, plant, method, executor=ex)
            _print_lipschitz(d)
            _save(output, d)

    _run(go)


@design_app.command("tubes")
def design_tubes(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    horizon: Annotated[int | None, typer.Option(help="Override mpc.horizon.")] = None,
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
) -> None:
    """F(j), R(j) and the tightened constraints Z_π(j), j = 0..N_p (needs the L tables)."""
    from .design import step_tubes
    from .limits import check_count

    def go() -> None:
        if horizon is not None:
            check_count("design tubes --horizon", horizon, 1)
        with _load_for_step(spec, output, max_waits, max_memory) as (_, _, d):
            d = step_tubes(d, horizon)
            _print_tubes(d)
            _save(output, d)

    _run(go)


@design_app.command("setpoints")
def design_setpoints(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
) -> None:
    """The convex polytope Y_t of feasible setpoints (needs K, P and the tubes)."""
    from .design import step_setpoints

    def go() -> None:
        with _load_for_step(spec, output, max_waits, max_memory) as (_, plant, d):
            with out.status("computing Y_t ..."):
                d = step_setpoints(d, plant, out.print)
            s = d.setpoints
            out.print(
                f"Y_t: {len(s.polytope.b)} faces, area {num(s.area)} "
                f"({num(100 * s.area / s.admissible_area, '.1f')}% of the admissible region)"
            )
            _save(output, d)

    _run(go)


@design_app.command("all")
def design_all_cmd(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    max_tries: Annotated[int | None, typer.Option(help="Bound on design iterations.")] = None,
    certify: Annotated[
        bool,
        typer.Option(
            help="Verify with certified bounds (as `rnmpct verify` does; about a minute more "
            "on the four-tank) instead of the quick sampled checks."
        ),
    ] = False,
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
    scheduler: SchedOpt = None,
    w_scale: Annotated[
        float | None,
        typer.Option(
            help="Design for the spec's perturbation bounds w_bar times this factor (e.g. the "
            "s* of `rnmpct design diagnose`); the artifact embeds the scaled spec.",
            min=0.0,
        ),
    ] = None,
) -> None:
    """The whole pipeline with the appendix's iteration (another ζ, a smaller candidate
    region, a longer horizon when a check fails), then verification. Exit 1 when a check
    fails (the artifact is still written, for inspection)."""
    from .executor import open_executor
    from .model.plant import build_plant
    from .model.spec import load_spec
    from .verify import Evidence, design_and_verify, run_verification

    def go() -> int:
        with contextlib.ExitStack() as stack:
            return _design_all(stack)

    def _design_all(stack: contextlib.ExitStack) -> int:
        from .io.atomic import check_output
        from .limits import check_count, design_memory

        if max_tries is not None:
            check_count("design all --max-tries", max_tries, 1)
        check_output(output, "--output", create_parents=True, not_same_as=(spec,))
        s = load_spec(spec)
        if w_scale is not None:
            from .design import scaled_spec

            if not np.isfinite(w_scale):
                raise RnmpctError(f"--w-scale: must be finite, got {w_scale}")
            s = scaled_spec(s, w_scale)
            w = ", ".join(num(v) for v in s.w_bar)
            out.print(Text(f"w_bar scaled by {num(w_scale)}: [{w}]"))
        _check_memory(design_memory(s), max_memory)
        stack.enter_context(_writing(output, max_waits))
        ex = stack.enter_context(open_executor(scheduler))
        with out.status("designing ...") as status:

            def report(msg: str) -> None:
                out.print(msg, highlight=False)
                status.update(msg.strip()[:80])

            try:
                d, _log = design_and_verify(s, report=report, max_tries=max_tries, executor=ex)
            except DesignError:
                err.print(
                    Text(f"`rnmpct design diagnose {spec}` finds the largest scale s* of the "
                    "perturbation bounds that designs, and what binds above it")
                )  # fmt: skip
                raise
        _save(output, d)
        plant = build_plant(s)
        with out.status("verifying ...") as status:
            v = run_verification(d, plant, certify=certify, progress=status.update, executor=ex)
        _warn_not_certified(v)
        code = _print_checks(v)
        n_sampled = v.evidence_counts[Evidence.SAMPLED]
        if n_sampled:
            out.print(
                f"{n_sampled} of these rest on samples: `rnmpct verify {output}` certifies "
                "them (interval branch and bound, about a minute on the four-tank)"
            )
        if code:
            from .design import diagnose

            out.print("[bold]diagnosis:[/]")
            for line in diagnose(d, plant).advice:
                out.print(Text("- " + line))
        return code

    code = _run(go)
    if code:
        raise typer.Exit(code)


@design_app.command("diagnose")
def design_diagnose(
    spec: SpecArg,
    attempts: Annotated[
        int, typer.Option(help="Budget of design attempts of the search (work, not time).", min=1)
    ] = 8,
    tol: Annotated[float, typer.Option(help="Relative resolution of s*.", min=1e-3)] = 0.05,
    max_memory: MemOpt = None,
) -> None:
    """The largest scale s* of the perturbation bounds w_bar at which the spec designs (each
    attempt one `design all` with its checks and, where verify certifies with the y-box bounds
    alone, its certified level scan, searched on the grid (1 + tol)^k), and the
    binding condition just above it: what the method can carry when it cannot carry the
    spec's w_bar."""
    from .design import perturbation_capacity
    from .model.spec import load_spec
    from .verify import failed_checks
    from .verify.level_scan import certified_level_scan

    def go() -> None:
        from .limits import check_count, design_memory

        check_count("design diagnose --attempts", attempts, 1)
        s = load_spec(spec)
        _check_memory(design_memory(s), max_memory)
        with out.status("searching s* ...") as status:

            def report(msg: str) -> None:
                out.print(Text(msg))
                status.update(msg.strip()[:80])

            cap = perturbation_capacity(
                s,
                tol=tol,
                max_attempts=attempts,
                check=failed_checks,
                level_scan=certified_level_scan,
                report=report,
            )
        w = ", ".join(f"{num(v)}" for v in cap.s_star * cap.w_bar)
        done = (
            "" if cap.converged else f" (budget of {cap.attempts} attempts spent: raise --attempts)"
        )
        out.print(Text(f"s* = {num(cap.s_star)}: w_bar = [{w}] designs{done}"))
        if cap.reason is not None:
            out.print(Text(f"at s = {num(cap.s_fail)}: {cap.reason.value}: {cap.message}"))
        if cap.s_star > 0:
            out.print(
                Text(f"design it: rnmpct design all {spec} --w-scale {cap.s_star!r} -o OUT.h5")
            )

    _run(go)


def _warn_not_certified(v) -> None:
    """One loud line on stderr per check that certification could not settle."""
    for c in v.not_certified:
        err.print(Text(f"NOT CERTIFIED: {c.name}: {c.not_certified}"), style="bold yellow")


def _print_checks(v) -> int:
    """The table of the checks of a :class:`~rnmpct_cli.verify.Verification` and its
    summary; returns the exit code (1 if a check failed)."""
    from .verify import Evidence

    table = _table("verification", "check", "reference", "result", "margin", "evidence", "how")
    for c in v.checks:
        res = "[green]PASS[/]" if c.passed else "[bold red]FAIL[/]"
        ev = f"[yellow]{c.evidence}[/]" if c.evidence is Evidence.SAMPLED else str(c.evidence)
        table.add_row(escape(c.name), escape(c.reference), res, num(c.margin), ev, escape(c.method))
    out.print(table)
    if not v.passed:
        err.print(Text(v.summary(), style="bold red"))
        return 1
    out.print(Text(v.summary(), style="green"))
    return 0


@app.command()
def verify(
    artifact: ArtArg,
    spec: Annotated[Path | None, typer.Option(help="Refuse if made from another spec.")] = None,
    report: Annotated[Path | None, typer.Option(help="Write a Markdown certificate.")] = None,
    strict: Annotated[
        bool, typer.Option(help="Also fail every check that rests on sampling only.")
    ] = False,
    certify: Annotated[
        bool,
        typer.Option(
            help="Certify by interval branch and bound what sampling only suggests (Lipschitz "
            "tables, Ass. 3, the LMIs over Y_t, Ass. 7.2/7.3/7.5, the decrease, Ass. 9); "
            "--no-certify gives the quick sampled checks."
        ),
    ] = True,
    max_boxes: Annotated[
        int,
        typer.Option(
            help="Box budget of each directional branch and bound of the certification "
            "(work, not seconds: the same certificate on any machine), capped so that its "
            "boxes fit in 2 GiB.",
            min=1,
        ),
    ] = 5_000_000,
    max_waits: WaitOpt = None,
    scheduler: SchedOpt = None,
) -> None:
    """Check every numerically checkable assumption of the paper; exit 1 if any fails.

    Each check says how it was obtained: exact, by construction, certified (a sound bound
    over the whole set) or sampled (evidence from finitely many points). A condition that
    cannot be certified keeps its sampled margin and is flagged NOT CERTIFIED (with the
    largest certified rho); --strict then fails it.
    """
    from datetime import UTC, datetime

    from .executor import open_executor
    from .io.artifact import file_sha256, load_design
    from .io.atomic import atomic_path
    from .verify import render_report, run_verification

    def go() -> int:
        from .io.atomic import check_output
        from .limits import check_count

        check_count("verify --max-boxes", max_boxes, 1)
        if report is not None:
            check_output(report, "--report", not_same_as=(artifact, *([spec] if spec else [])))
        d = load_design(artifact, spec)
        with open_executor(scheduler) as ex, out.status("verifying ...") as status:
            v = run_verification(
                d,
                certify=certify,
                strict=strict,
                max_boxes=max_boxes,
                progress=status.update,
                executor=ex,
            )
        if report is not None:
            with _writing(report, max_waits, "--report"), atomic_path(report) as tmp:
                issued = datetime.now(UTC).strftime("%Y-%m-%d %H:%M:%S UTC")
                text = render_report(v, str(artifact), file_sha256(artifact), issued)
                tmp.write_text(text, encoding="utf-8")
            out.print(f"wrote {report}")
        _warn_not_certified(v)
        return _print_checks(v)

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _table(title: str, *columns: str, right: tuple[str, ...] = ()) -> Table:
    """A table whose cells wrap and fold at any width, never cut with an ellipsis; the
    columns named in ``right`` right-justified. The title and the headers are plain text
    (no rich markup)."""
    t = Table(title=escape(title))
    for c in columns:
        t.add_column(escape(c), justify="right" if c in right else "left", overflow="fold")
    return t


def _matrix_table(
    title: str, M: np.ndarray, rows: list[str], cols: list[str], spec: str = ".4f"
) -> Table:
    t = _table(title, "", *cols, right=tuple(cols))
    for name, row in zip(rows, np.atleast_2d(M), strict=True):
        t.add_row(escape(name), *[num(v, spec) for v in row])
    return t


#: Vertices of Y_t that ``inspect`` lists once: every coordinate within this fraction of the
#: largest side of the vertices' bounding box.
VERTEX_RTOL = 1e-6


def _print_lipschitz(d) -> None:
    s, lt = d.spec, d.lipschitz
    xs = [v.name for v in s.states]
    out.print(_matrix_table(f"L_x ({lt.method}, margin {num(lt.margin, 'g')})", lt.L_x, xs, xs))
    out.print(_matrix_table("L_v", lt.L_v, xs, [v.name for v in s.inputs]))
    out.print(_matrix_table("L_w", lt.L_w, xs, [v.name for v in s.perturbations]))
    out.print(
        f"{lt.n_samples} samples ({lt.n_vertices} vertices, {lt.n_grid} grid, "
        f"{lt.n_random} random), {lt.n_local} local maximisations, {num(lt.seconds, '.1f')} s"
    )


def _print_tubes(d) -> None:
    tb = d.tubes
    xs = [v.name for v in d.spec.states]
    js = [str(j) for j in range(tb.horizon + 1)]
    out.print(_matrix_table("F(j) half-widths", tb.F.T, xs, js, ".5f"))
    out.print(_matrix_table("R(j) half-widths", tb.R.T, xs, js, ".5f"))


@app.command()
def inspect(artifact: ArtArg) -> None:
    """Readable tables of everything in an artifact."""
    from .io.artifact import load_design

    def go() -> None:
        d = load_design(artifact)
        s = d.spec
        out.print(
            f"[bold]{s.name}[/]  n={s.n} m={s.m} r={s.r} p={s.p}  N_p={d.N}  created {d.created}"
        )
        xs, us = [v.name for v in s.states], [v.name for v in s.inputs]
        if d.lipschitz is not None:
            _print_lipschitz(d)
            out.print(
                _matrix_table(
                    "sampled lower bound of each entry [x u w]",
                    d.lipschitz.lower,
                    xs,
                    xs + us + [v.name for v in s.perturbations],
                )
            )
        if d.tubes is not None:
            _print_tubes(d)
        if d.gain is not None:
            g = d.gain
            out.print(
                _matrix_table(f"K ({g.source}, zeta={num(g.zeta, 'g')}, {g.status})", g.K, us, xs)
            )
            out.print(_matrix_table("P", g.P, xs, xs))
            out.print(
                "LMI residuals (<= 0 holds): contraction "
                f"{num(g.residual_contraction_vertices, '.3g')} at {g.n_vertices} vertices, "
                f"{num(g.residual_contraction_check, '.3g')} at "
                f"{g.n_check} check points; decrease {num(g.residual_decrease_vertices, '.3g')} / "
                f"{num(g.residual_decrease_check, '.3g')}"
            )
        if d.level is not None:
            lv = d.level
            out.print(
                f"rho = {num(lv.rho, '.6g')}, rho_Omega = {num(lv.rho_omega, '.6g')} "
                f"({lv.status}); "
                f"margins: Omega in Z {num(lv.margin_omega_in_Z, '.3g')}, X_f in Z "
                f"{num(lv.margin_xf_in_Z, '.3g')}, invariance {num(lv.margin_invariance, '.3g')}, "
                f"decrease {num(lv.margin_decrease, '.3g')}"
            )
        if d.setpoints is not None:
            sp = d.setpoints
            ys = [v.name for v in s.outputs]
            V = sp.polytope.distinct_vertices(VERTEX_RTOL)
            n_all = len(sp.polytope.vertices)
            out.print(
                _matrix_table(
                    "Y_t vertices",
                    V,
                    [str(i) for i in range(len(V))],
                    ys,
                )
            )
            out.print(
                f"{len(V)} distinct vertices of {n_all} stored (those within "
                f"{num(VERTEX_RTOL, 'g')} x the largest side of their bounding box listed once)"
            )
            out.print(
                f"Y_t: {len(sp.polytope.b)} faces, area {num(sp.area)}, admissible region "
                f"{num(sp.admissible_area)} ({num(100 * sp.area / sp.admissible_area, '.1f')}%)"
            )

    _run(go)


@app.command()
def diff(
    a: ArtArg,
    b: Annotated[Path, typer.Argument(help="Second artifact.", show_default=False)],
    rtol: Annotated[float, typer.Option(help="Relative tolerance.")] = 1e-6,
    atol: Annotated[float, typer.Option(help="Absolute tolerance.")] = 1e-9,
) -> None:
    """Compare two artifacts dataset by dataset; exit 1 on any difference."""
    from .io import diff_artifacts

    def go() -> int:
        rows = diff_artifacts(a, b, rtol=rtol, atol=atol)
        if not rows:
            out.print(f"no difference (rtol={num(rtol, 'g')}, atol={num(atol, 'g')})")
            return 0
        for name, what in rows:
            err.print(Text(f"differs: {name}: {what}"))
        err.print(f"{len(rows)} dataset(s) differ")
        return 1

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _floats(text: str, what: str, size: int) -> np.ndarray:
    from .errors import RnmpctError as _E

    try:
        vals = np.array([float(v) for v in text.split(",")], dtype=float)
    except ValueError:
        raise _E(f"{what}: expected {size} comma-separated numbers, got {text!r}") from None
    if vals.size != size or not np.isfinite(vals).all():
        raise _E(f"{what}: expected {size} finite comma-separated numbers, got {text!r}")
    return vals


def _parse_schedule(text: str, p: int) -> list[tuple[np.ndarray, int]]:
    """``"0.65,0.65:100;0.35,0.35:100"`` -> [(y, steps), ...]."""
    from .errors import RnmpctError as _E

    items = []
    for part in text.split(";"):
        if ":" not in part:
            raise _E(f"--setpoints: expected 'y1,...,y{p}:steps;...', got {part!r}")
        ys, steps = part.split(":", 1)
        try:
            k = int(steps)
        except ValueError:
            raise _E(f"--setpoints: steps must be an integer, got {steps!r}") from None
        if k < 1:
            raise _E(f"--setpoints: steps must be >= 1, got {k}")
        items.append((_floats(ys, "--setpoints", p), k))
    return items


@app.command()
def simulate(
    artifact: ArtArg,
    spec: Annotated[Path | None, typer.Option(help="Refuse if made from another spec.")] = None,
    w: Annotated[str | None, typer.Option(help="Constant perturbation 'w1,w2,...'.")] = None,
    w_grid: Annotated[
        bool,
        typer.Option(
            "--w-grid",
            help="The paper's 10^r grid of constant w (10 x 10 = 100 runs for the four-tank).",
        ),
    ] = False,
    w_random: Annotated[int, typer.Option(help="N runs with time-varying w uniform in W.")] = 0,
    w_vertices: Annotated[int, typer.Option(help="N runs with w at random vertices of W.")] = 0,
    seed: Annotated[int, typer.Option(help="Seed of --w-random / --w-vertices.")] = 0,
    setpoints: Annotated[
        str | None,
        typer.Option(
            help="Setpoint schedule 'y1,y2:steps;y1,y2:steps' (default: the spec's scenario)."
        ),
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Total samples (scales the schedule).")] = None,
    x0: Annotated[str | None, typer.Option(help="Initial state 'x1,...' (default: spec).")] = None,
    workers: Annotated[
        int,
        typer.Option(
            help="Local worker processes, this one included (0 = by the sweep's size: 1 more "
            "per 20,000 samples, at most the cores not busy with other work)."
        ),
    ] = 0,
    scheduler: Annotated[
        str | None,
        typer.Option(help="dask.distributed scheduler address: run the sweep on that cluster."),
    ] = None,
    output: Annotated[Path, typer.Option("-o", "--output", help="Results file (HDF5).")] = Path(
        "results.h5"
    ),
    plots: Annotated[Path | None, typer.Option(help="Write Fig. 1-4 PNGs to this folder.")] = None,
    max_waits: WaitOpt = None,
    max_memory: MemOpt = None,
) -> None:
    """Run the robust MPC for tracking in closed loop with the perturbed plant: one run (the
    spec's scenario by default) or sweeps over perturbations, with a summary per run."""
    import os

    from .design.types import require
    from .io.artifact import file_sha256, load_design
    from .io.atomic import check_output
    from .limits import check_count, simulate_memory
    from .sim import (
        Results,
        default_workers,
        expand_schedule,
        idle_cores,
        scenario_set,
        start_outside_box,
        unreachable_targets,
        write_results,
    )

    def go() -> int:
        with contextlib.ExitStack() as stack:
            return _simulate(stack)

    def _simulate(stack: contextlib.ExitStack) -> int:
        for name, val, low in (
            ("simulate --steps", steps, 1),
            ("simulate --w-random", w_random, 0),
            ("simulate --w-vertices", w_vertices, 0),
            ("simulate --workers", workers, 0),
            ("simulate --seed", seed, 0),
        ):
            if val is not None:
                check_count(name, val, low)
        inputs = (artifact, *([spec] if spec else []))
        check_output(output, "--output", not_same_as=inputs)
        if plots is not None:
            check_output(plots, "--plots", directory=True, not_same_as=inputs)
        d = load_design(artifact, spec)
        require(d, "gain", "lipschitz", "tubes", "setpoints", "level")
        s = d.spec
        if s.scenario is None and (setpoints is None or x0 is None):
            raise RnmpctError(f"{artifact}: the spec has no scenario: give --setpoints and --x0")
        if s.scenario is None and w is None and not (w_grid or w_random or w_vertices):
            raise RnmpctError(f"{artifact}: the spec has no scenario: give --w (or a sweep)")
        x_init = _floats(x0, "--x0", s.n) if x0 is not None else s.scenario.x0
        if setpoints is not None:
            sched = _parse_schedule(setpoints, s.p)
            if steps is not None:
                total = sum(k for _, k in sched)
                sched = [(y, max(1, round(k * steps / total))) for y, k in sched]
        else:
            total = sum(k for _, k in s.scenario.setpoints)
            scale = 1.0 if steps is None else steps / total
            sched = [(y, max(1, round(k * scale))) for y, k in s.scenario.setpoints]
        n_steps = check_count("simulate --steps", sum(k for _, k in sched), 1)
        sweeps = (10**s.r if w_grid else 0) + w_random + w_vertices
        n_runs = check_count("simulate runs", sweeps + (1 if w is not None or not sweeps else 0))
        check_count("simulate samples", n_runs * n_steps)
        if workers > 0:
            n_workers = min(workers, n_runs)
        else:
            n_workers = default_workers(n_runs, n_steps, idle_cores(os.cpu_count() or 1))
        _check_memory(simulate_memory(s, n_runs, n_steps, n_workers), max_memory)
        y_t = expand_schedule(sched, s.p)
        wv = _floats(w, "--w", s.r) if w is not None else None
        if wv is not None and (big := np.abs(wv) > s.w_bar * (1 + 1e-12)).any():
            i = int(np.flatnonzero(big)[0])
            raise RnmpctError(
                f"--w: |w[{i}]| = {num(abs(wv[i]), 'g')} exceeds its bound {num(s.w_bar[i], 'g')}"
            )
        why = start_outside_box(s, x_init)
        if why:
            raise RnmpctError(f"--x0: {why}: start inside X (the hard state constraints)")
        stack.enter_context(_writing(output, max_waits))  # before any output of the run
        for yt, ys in unreachable_targets(d, y_t):
            err.print(
                Text(
                    f"warning: the target y_t = {vector_text(yt)} lies outside Y_t: "
                    f"the loop tracks y_s* = {vector_text(ys)} instead (the closest "
                    "point of Y_t in the T-norm)"
                )
            )
        scen = scenario_set(
            s, x_init, y_t, w=wv, w_grid=w_grid, w_random=w_random, w_vertices=w_vertices, seed=seed
        )
        results = _sweep_with_progress(artifact, scen, n_workers, scheduler)
        write_results(output, Results.from_spec(results, s), file_sha256(artifact), _command())
        out.print(f"wrote {output} ({len(results)} run(s))")
        return _print_runs(d, results, plots)

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _sweep_with_progress(artifact: Path, scen, n_workers: int, scheduler: str | None):
    """``run_sweep`` with a progress bar; returns the runs."""
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeElapsedColumn

    from .sim import run_sweep

    where = f"dask {scheduler}" if scheduler else f"{n_workers} worker(s)"
    # no refresh thread (redrawn as runs finish): the sweep's helpers are forked from this
    # process, and a thread writing to the terminal at that moment would leave its lock
    # held in the children
    with Progress(
        "[progress.description]{task.description}",
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=out,
        auto_refresh=False,
    ) as bar:
        task = bar.add_task(f"{scen[0].steps}-sample runs on {where}", total=len(scen))

        def tick(k: int) -> None:
            bar.advance(task, k)
            bar.refresh()

        return run_sweep(artifact, scen, workers=n_workers, scheduler=scheduler, progress=tick)


def _statuses(counts: dict[str, int]) -> str:
    """``SOLVED 393, INFEASIBLE_START 7``: the statuses that occur, by name, in enum order."""
    return ", ".join(f"{name} {n}" for name, n in counts.items() if n) or "no samples"


def _print_runs(d, results, plots: Path | None) -> int:
    from .sim import summaries

    cols = (  # two-line headers: the numbers stay whole down to 80 columns
        "run",
        "max x\nviol.",
        "max u\nviol.",
        "|y(T) -\ny_s*|",
        "|y_s(T)\n- y_s*|",
        "mean\nms",
        "p95\nms",
        "statuses",
    )
    table = _table(
        "closed loop (violations of the hard constraints must be <= 0)", *cols, right=cols[1:-1]
    )
    worst = -np.inf
    rows = summaries(results, d)
    for r, sm in zip(results, rows, strict=True):
        worst = max(worst, sm["x_violation"], sm["u_violation"])
        table.add_row(
            escape(r.name),
            num(sm["x_violation"], ".3g"),
            num(sm["u_violation"], ".3g"),
            num(sm["final_output_distance"], ".2e"),
            num(sm["final_ys_distance"], ".2e"),
            num(1e3 * sm["solve_time_mean"], ".2f"),
            num(1e3 * sm["solve_time_p95"], ".2f"),
            _statuses(sm["status_counts"]),
        )
    if len(results) <= 20:
        out.print(table)
    else:
        dist = np.array([sm["final_output_distance"] for sm in rows])
        total = {k: sum(sm["status_counts"][k] for sm in rows) for k in rows[0]["status_counts"]}
        mean = np.mean([sm["solve_time_mean"] for sm in rows])
        out.print(
            f"{len(results)} runs: largest constraint violation {num(worst, '.3g')}, final "
            f"|y - y_s*| max {num(dist.max(), '.2e')} (median {num(np.median(dist), '.2e')}), mean "
            f"solve time {num(1e3 * mean, '.2f')} ms; samples by status: {_statuses(total)}",
            highlight=False,
        )
    if plots is not None:
        from .sim.plots import plot_inputs, plot_outputs, plot_setpoints, plot_states

        plots.mkdir(parents=True, exist_ok=True)
        for f in (
            plot_setpoints(d, plots / "fig1_setpoints.png", results),
            plot_states(d, results, plots / "fig2_states.png"),
            plot_inputs(d, results, plots / "fig3_inputs.png"),
            plot_outputs(d, results, plots / "fig4_outputs.png"),
        ):
            out.print(f"wrote {f}")
    if worst > 0:
        err.print(f"[bold red]constraint violated by {num(worst, '.3g')}[/]")
        return 1
    return 0


@app.command("export")
def export_cmd(
    results: Annotated[
        Path, typer.Argument(help="Results file of `rnmpct simulate -o`.", show_default=False)
    ],
    fmt: Annotated[
        str,
        typer.Option(
            "--format",
            "-f",
            help="csv | netcdf | parquet (the table of one row per run and sample, or the "
            "run x time x signal Dataset; docs/results.md).",
        ),
    ] = "csv",
    output: Annotated[
        Path, typer.Option("-o", "--output", help="File to write.", show_default=False)
    ] = Path("results.csv"),
) -> None:
    """Write the recorded runs as CSV, NetCDF or Parquet (needs the optional extra
    'export' of the rnmpct package)."""
    from .sim.export import export_results
    from .sim.results import read_results

    def go() -> None:
        runs = read_results(results)
        if runs.unfinished:
            err.print(
                Text(
                    f"warning: {results}: an unfinished runtime log (its writer did not close "
                    "it): no content digest, exported unverified"
                ),
                soft_wrap=True,
            )
        path = export_results(runs, fmt, output)
        out.print(f"wrote {path} ({fmt})")

    _run(go)


# ------------------------------------------------------------------ runtime (OPC UA)


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise RnmpctError(f"{name}: must be > 0, got {num(value, 'g')}")


@app.command("plant-server")
def plant_server(
    artifact: ArtArg,
    port: Annotated[int, typer.Option(help="TCP port to listen on.", min=1, max=65535)],
    host: Annotated[str, typer.Option(help="Address to listen on.")] = "127.0.0.1",
    time_scale: Annotated[float, typer.Option(help="Run X times faster than real time.")] = 1.0,
    x0: Annotated[str | None, typer.Option(help="Initial state 'x1,...' (default: spec).")] = None,
    setpoints: Annotated[
        str | None,
        typer.Option(help="Target schedule 'y1,y2:steps;...' (default: the spec's scenario)."),
    ] = None,
    w: Annotated[
        str | None, typer.Option(help="Constant perturbation 'w1,...' (default: spec).")
    ] = None,
    lockstep: Annotated[
        bool, typer.Option(help="Advance only once the controller acknowledged u_k.")
    ] = True,
    bad_sample: Annotated[
        list[int] | None,
        typer.Option(help="Publish a NaN state at this sample (fault injection; repeatable)."),
    ] = None,
) -> None:
    """Serve the spec's plant as an OPC UA server (a digital twin for commissioning): state,
    target and input nodes, one sample of x+ = f(x, u, w) every Ts / time-scale seconds."""
    from .io.artifact import load_design
    from .model.plant import build_plant
    from .runtime import PlantServer, serve_plant
    from .sim import expand_schedule, spec_schedule

    def go() -> None:
        _positive("--time-scale", time_scale)
        s = load_design(artifact).spec
        if s.scenario is None and (setpoints is None or x0 is None or w is None):
            raise RnmpctError(f"{artifact}: the spec has no scenario: give --setpoints, --x0, --w")
        x_init = _floats(x0, "--x0", s.n) if x0 is not None else s.scenario.x0
        targets = (
            expand_schedule(_parse_schedule(setpoints, s.p), s.p)
            if setpoints is not None
            else spec_schedule(s)
        )
        wv = _floats(w, "--w", s.r) if w is not None else s.scenario.w
        server = PlantServer(
            build_plant(s), port, x_init, targets, wv, host=host, time_scale=time_scale,
            lockstep=lockstep, bad_samples=bad_sample or (),
        )  # fmt: skip

        def ready(url: str) -> None:
            out.print(f"serving {url} ({s.name}: one sample every {num(server.period, 'g')} s)")
            sys.stdout.flush()

        serve_plant(server, on_ready=ready)

    _run(go)


@app.command("run")
def run(
    artifact: ArtArg,
    opcua: Annotated[str, typer.Option("--opcua", help="Server URL opc.tcp://HOST:PORT.")],
    nodes: Annotated[
        Path | None, typer.Option(help="Node map (YAML; default: plant-server's).")
    ] = None,
    steps: Annotated[int | None, typer.Option(help="Stop after N samples.", min=1)] = None,
    time_scale: Annotated[float, typer.Option(help="The plant runs X times faster.")] = 1.0,
    budget: Annotated[
        float, typer.Option(help="Share of the period a solve may take (inf: no deadline).")
    ] = 0.5,
    retries: Annotated[int, typer.Option(help="Reconnection attempts.", min=0)] = 5,
    backoff: Annotated[float, typer.Option(help="First reconnection delay (s), doubled.")] = 0.5,
    max_bad_samples: Annotated[
        int, typer.Option(help="Consecutive bad states tolerated (input held).", min=0)
    ] = 10,
    output: Annotated[Path, typer.Option("-o", "--output", help="Sample log (HDF5).")] = Path(
        "run.h5"
    ),
) -> None:
    """Run the controller on an OPC UA plant: every Ts read x and y_t, solve, write u, log the
    sample. Exit code 0 when done or stopped by SIGINT/SIGTERM, 3 when stopped by the failure
    policy (connection lost, too many bad states); docs/runtime.md."""
    from .io.artifact import file_sha256, load_design
    from .runtime import RuntimePolicy, load_node_map, run_opcua

    def go() -> int:
        _positive("--time-scale", time_scale)
        _positive("--budget", budget)
        _positive("--backoff", backoff)
        d = load_design(artifact)
        node_map = load_node_map(nodes, d.spec) if nodes is not None else None
        policy = RuntimePolicy(
            budget_fraction=budget, max_bad_samples=max_bad_samples, retries=retries,
            backoff_initial=backoff, backoff_max=max(backoff, 5.0),
        )  # fmt: skip
        res = run_opcua(
            d, opcua, output, node_map=node_map, steps=steps, time_scale=time_scale,
            policy=policy, artifact_sha256=file_sha256(artifact), command_line=_command(),
            notify=lambda msg: err.print(Text(msg)),
        )  # fmt: skip
        line = (
            f"wrote {res.output} ({res.samples} samples, {res.stop_reason.value}; deadline "
            f"misses {res.deadline_misses}, bad states {res.bad_states}, bad targets "
            f"{res.bad_targets}, reconnects {res.reconnects})"
        )
        if res.stop_reason.exit_code:
            err.print(Text(f"stopped: {res.message}; {line}"), soft_wrap=True)
        else:
            out.print(line)
        return res.stop_reason.exit_code

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _split_debug(argv: list[str]) -> tuple[list[str], bool]:
    """``argv`` without its ``--debug`` flags (anywhere before ``--``), and whether any."""
    end = argv.index("--") if "--" in argv else len(argv)
    kept = [a for a in argv[:end] if a != "--debug"] + argv[end:]
    return kept, len(kept) != len(argv)


def main(argv: list[str] | None = None) -> None:
    """The ``rnmpct`` entry point. A usage error (an unknown option, a value of the wrong type
    or out of range) becomes one line on stderr naming the option, and exit code 2, like
    every other user error; ``rnmpct`` alone prints the help. Any other exception is a bug:
    one line ``internal error: ...`` and exit code 1 (``--debug``, anywhere on the command
    line, prints its traceback too)."""
    try:  # recent typer vendors click; older ones use it directly
        from typer._click import exceptions as cx
    except ImportError:  # pragma: no cover
        from click import exceptions as cx  # type: ignore[no-redef]

    args, debug = _split_debug(list(sys.argv[1:] if argv is None else argv))
    try:
        with warnings.catch_warnings():
            # cvxpy warns "Solution may be inaccurate ... Try another solver" when Clarabel
            # ends at optimal_inaccurate: the design accepts or rejects that point by an exact
            # eigenvalue check (design/gain.py) and reports the status with the gain; the
            # warning's advice is not the user's to act on
            warnings.filterwarnings("ignore", message="Solution may be inaccurate")
            code = app(args=args, prog_name="rnmpct", standalone_mode=False)
    except cx.NoArgsIsHelpError as exc:
        out.print(exc.ctx.get_help() if exc.ctx is not None else exc.format_message())
        code = 0
    except cx.UsageError as exc:
        where = exc.ctx.command_path if exc.ctx is not None else "rnmpct"
        msg = " ".join(exc.format_message().split())
        err.print(
            Text("error: ", style="bold red") + Text(f"{msg} (see '{where} --help')"),
            soft_wrap=True,
        )
        code = 2
    except (typer.Abort, KeyboardInterrupt):
        err.print("aborted")
        code = 130
    except RnmpctError as exc:  # raised outside a command's guard
        err.print(Text("error: ", style="bold red") + Text(str(exc)), soft_wrap=True)
        code = 2
    except Exception as exc:  # a bug: one line, the traceback only on request
        if debug:
            import traceback

            traceback.print_exc()
        msg = " ".join(str(exc).split())
        msg = msg if len(msg) <= 300 else msg[:297] + "..."
        err.print(
            Text(
                f"internal error: {type(exc).__name__}: {msg} "
                "(please report; rerun with --debug for the traceback)"
            ),
            soft_wrap=True,
        )
        code = 1
    sys.exit(code if isinstance(code, int) else 0)
