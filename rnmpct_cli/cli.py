"""``rnmpct``: the command line, a thin layer over the library.

Every user error (bad spec, missing or stale artifact, infeasible design) prints one line
on stderr and exits with code 2; failed verification checks exit with code 1.
"""

from __future__ import annotations

import shlex
import sys
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, TypeVar

import numpy as np
import typer
from rich.console import Console
from rich.table import Table
from rich.text import Text

from .errors import RnmpctError

app = typer.Typer(
    help="Robust nonlinear MPC for tracking: offline design (rnmpct design ...), checks "
    "(verify, inspect, diff) and closed-loop simulation (simulate).",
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

out = Console(width=None if sys.stdout.isatty() else 160)
err = Console(stderr=True, width=None if sys.stderr.isatty() else 160)
T = TypeVar("T")

SpecArg = Annotated[Path, typer.Argument(help="Plant spec (YAML).", show_default=False)]
ArtOpt = Annotated[Path, typer.Option("-o", "--output", help="Design artifact (HDF5).")]
ArtArg = Annotated[Path, typer.Argument(help="Design artifact (HDF5).", show_default=False)]


def _run(fn: Callable[[], T]) -> T:
    """Run ``fn``; a user error becomes one line on stderr and exit code 2."""
    try:
        return fn()
    except RnmpctError as exc:
        err.print(Text("error: ", style="bold red") + Text(str(exc)), soft_wrap=True)
        raise typer.Exit(2) from None


def _command() -> str:
    return " ".join(shlex.quote(a) for a in ["rnmpct", *sys.argv[1:]])


def _load_for_step(spec_path: Path, art: Path):  # -> (spec, plant, design)
    from .artifact import load_design
    from .pipeline import Design
    from .plant import build_plant
    from .spec import load_spec

    spec = load_spec(spec_path)
    design = load_design(art, spec_path) if art.exists() else Design(spec)
    return spec, build_plant(spec), design


def _save(art: Path, design) -> None:
    from .artifact import save_design

    sha = save_design(art, design, _command())
    out.print(f"wrote {art} (sha256 {sha[:12]}…)")


@design_app.command("terminal")
def design_terminal(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    regain: Annotated[bool, typer.Option(help="Recompute K, P (drops later steps).")] = False,
    zeta: Annotated[float | None, typer.Option(help="Contraction factor for the LMI.")] = None,
) -> None:
    """K and P from the LMIs (or the spec's fixed ones); then ρ and Ω once tubes and Y_t
    exist in the artifact."""
    from .pipeline import step_gain, step_level

    def go() -> None:
        _, plant, d = _load_for_step(spec, output)
        if d.gain is None or regain or zeta is not None:
            d = step_gain(d, plant, zeta)
            out.print(f"K, P: {d.gain.source} ({d.gain.status}), zeta = {d.gain.zeta:g}")
        if d.setpoints is not None:
            d = step_level(d, plant)
            out.print(
                f"rho = {d.level.rho:.6g}, rho_Omega = {d.level.rho_omega:.6g} ({d.level.status})"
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
) -> None:
    """Component-wise Lipschitz constants L_x, L_v, L_w under u = K x + c (needs K)."""
    from .pipeline import step_lipschitz

    def go() -> None:
        _, plant, d = _load_for_step(spec, output)
        with out.status("sampling the Jacobian blocks over X x U x W ..."):
            d = step_lipschitz(d, plant, method)
        _print_lipschitz(d)
        _save(output, d)

    _run(go)


@design_app.command("tubes")
def design_tubes(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    horizon: Annotated[int | None, typer.Option(help="Override mpc.horizon.")] = None,
) -> None:
    """F(j), R(j) and the tightened constraints Z_π(j), j = 0..N_p (needs the L tables)."""
    from .pipeline import step_tubes

    def go() -> None:
        _, _, d = _load_for_step(spec, output)
        d = step_tubes(d, horizon)
        _print_tubes(d)
        _save(output, d)

    _run(go)


@design_app.command("setpoints")
def design_setpoints(spec: SpecArg, output: ArtOpt = Path("design.h5")) -> None:
    """The convex polytope Y_t of feasible setpoints (needs K, P and the tubes)."""
    from .pipeline import step_setpoints

    def go() -> None:
        _, plant, d = _load_for_step(spec, output)
        with out.status("computing Y_t ..."):
            d = step_setpoints(d, plant, out.print)
        s = d.setpoints
        out.print(
            f"Y_t: {len(s.polytope.b)} faces, area {s.area:.4g} "
            f"({100 * s.area / s.admissible_area:.1f}% of the admissible region)"
        )
        _save(output, d)

    _run(go)


@design_app.command("all")
def design_all_cmd(
    spec: SpecArg,
    output: ArtOpt = Path("design.h5"),
    max_tries: Annotated[int | None, typer.Option(help="Bound on design iterations.")] = None,
) -> None:
    """The whole pipeline with the appendix's iteration (another ζ, a smaller candidate
    region, a longer horizon when a check fails), then verification. Exit 1 when a check
    fails (the artifact is still written, for inspection)."""
    from .pipeline import design_all
    from .plant import build_plant
    from .spec import load_spec
    from .verification import verify_design

    def go() -> int:
        s = load_spec(spec)
        with out.status("designing ...") as status:

            def report(msg: str) -> None:
                out.print(msg, highlight=False)
                status.update(msg.strip()[:80])

            d, _log = design_all(s, report=report, max_tries=max_tries)
        _save(output, d)
        plant = build_plant(s)
        checks = verify_design(d, plant)
        code = _print_checks(checks)
        if code:
            from .diagnostics import diagnose

            out.print("[bold]diagnosis:[/]")
            for line in diagnose(d, plant).advice:
                out.print(Text("- " + line))
        return code

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _print_checks(checks) -> int:
    table = Table(title="verification")
    for col in ("check", "reference", "result", "margin", "how"):
        table.add_column(col)
    for c in checks:
        res = "[green]PASS[/]" if c.passed else "[bold red]FAIL[/]"
        table.add_row(c.name, c.reference, res, f"{c.margin:.4g}", c.method)
    out.print(table)
    failed = [c.name for c in checks if not c.passed]
    if failed:
        err.print(f"[bold red]FAILED {len(failed)} check(s):[/] {', '.join(failed)}")
        return 1
    out.print(f"[green]all {len(checks)} checks pass[/]")
    return 0


@app.command()
def verify(
    artifact: ArtArg,
    spec: Annotated[Path | None, typer.Option(help="Refuse if made from another spec.")] = None,
    report: Annotated[Path | None, typer.Option(help="Write a Markdown certificate.")] = None,
    strict: Annotated[bool, typer.Option(help="Also fail checks that rest on sampling.")] = False,
) -> None:
    """Check every numerically checkable assumption of the paper; exit 1 if any fails."""
    from .artifact import load_design
    from .plant import build_plant
    from .verification import verify_design

    def go() -> int:
        d = load_design(artifact, spec)
        checks = verify_design(d, build_plant(d.spec))
        if strict:
            from dataclasses import replace

            checks = [
                replace(c, passed=False, detail=c.detail + " (sampled only: --strict)")
                if c.passed and "sampled" in c.method
                else c
                for c in checks
            ]
        if report is not None:
            _write_report(report, artifact, d, checks)
            out.print(f"wrote {report}")
        return _print_checks(checks)

    code = _run(go)
    if code:
        raise typer.Exit(code)


def _write_report(path: Path, artifact: Path, d, checks) -> None:
    lines = [
        f"# Verification certificate: {d.spec.name}",
        "",
        f"Artifact `{artifact}`, spec sha256 `{d.spec.sha256}`, horizon N_p = {d.N}.",
        "",
        "| check | reference | result | margin | how it was checked | detail |",
        "|---|---|---|---|---|---|",
    ]
    for c in checks:
        res = "PASS" if c.passed else "**FAIL**"
        lines.append(
            f"| {c.name} | {c.reference} | {res} | {c.margin:.4g} | {c.method} | {c.detail} |"
        )
    lines += [
        "",
        "A check marked *sampled* is evidence from the stated number of points, not a proof.",
    ]
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def _matrix_table(
    title: str, M: np.ndarray, rows: list[str], cols: list[str], fmt: str = "{:.4f}"
) -> Table:
    t = Table(title=title)
    t.add_column("")
    for c in cols:
        t.add_column(c, justify="right")
    for name, row in zip(rows, np.atleast_2d(M), strict=True):
        t.add_row(name, *[fmt.format(v) for v in row])
    return t


def _print_lipschitz(d) -> None:
    s, lt = d.spec, d.lipschitz
    xs = [v.name for v in s.states]
    out.print(_matrix_table(f"L_x ({lt.method}, margin {lt.margin:g})", lt.L_x, xs, xs))
    out.print(_matrix_table("L_v", lt.L_v, xs, [v.name for v in s.inputs]))
    out.print(_matrix_table("L_w", lt.L_w, xs, [v.name for v in s.perturbations]))
    out.print(
        f"{lt.n_samples} samples ({lt.n_vertices} vertices, {lt.n_grid} grid, "
        f"{lt.n_random} random), {lt.n_local} local maximisations, {lt.seconds:.1f} s"
    )


def _print_tubes(d) -> None:
    tb = d.tubes
    xs = [v.name for v in d.spec.states]
    js = [str(j) for j in range(tb.horizon + 1)]
    out.print(_matrix_table("F(j) half-widths", tb.F.T, xs, js, "{:.5f}"))
    out.print(_matrix_table("R(j) half-widths", tb.R.T, xs, js, "{:.5f}"))


@app.command()
def inspect(artifact: ArtArg) -> None:
    """Readable tables of everything in an artifact."""
    from .artifact import load_design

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
            out.print(_matrix_table(f"K ({g.source}, zeta={g.zeta:g}, {g.status})", g.K, us, xs))
            out.print(_matrix_table("P", g.P, xs, xs))
            out.print(
                f"LMI residuals (<= 0 holds): contraction {g.residual_contraction_vertices:.3g}"
                f" at {g.n_vertices} vertices, {g.residual_contraction_check:.3g} at "
                f"{g.n_check} check points; decrease {g.residual_decrease_vertices:.3g} / "
                f"{g.residual_decrease_check:.3g}"
            )
        if d.level is not None:
            lv = d.level
            out.print(
                f"rho = {lv.rho:.6g}, rho_Omega = {lv.rho_omega:.6g} ({lv.status}); "
                f"margins: Omega in Z {lv.margin_omega_in_Z:.3g}, X_f in Z "
                f"{lv.margin_xf_in_Z:.3g}, invariance {lv.margin_invariance:.3g}, "
                f"decrease {lv.margin_decrease:.3g}"
            )
        if d.setpoints is not None:
            sp = d.setpoints
            ys = [v.name for v in s.outputs]
            out.print(
                _matrix_table(
                    "Y_t vertices",
                    sp.polytope.vertices,
                    [str(i) for i in range(len(sp.polytope.vertices))],
                    ys,
                )
            )
            out.print(
                f"Y_t: {len(sp.polytope.b)} faces, area {sp.area:.4g}, admissible region "
                f"{sp.admissible_area:.4g} ({100 * sp.area / sp.admissible_area:.1f}%)"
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
    from .artifact import diff_artifacts

    def go() -> int:
        rows = diff_artifacts(a, b, rtol=rtol, atol=atol)
        if not rows:
            out.print(f"no difference (rtol={rtol:g}, atol={atol:g})")
            return 0
        for name, what in rows:
            err.print(Text(f"differs: {name}: {what}"))
        err.print(f"{len(rows)} dataset(s) differ")
        return 1

    code = _run(go)
    if code:
        raise typer.Exit(code)


def main() -> None:  # pragma: no cover
    app()
