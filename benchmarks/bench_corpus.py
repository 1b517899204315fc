"""Corpus benchmark: every plant of ``configs/corpus/`` designed at its source's uncertainty.

    python benchmarks/bench_corpus.py [SPEC ...] [--attempts N] [--results FILE] [--doc FILE]
    python benchmarks/bench_corpus.py --render-only

For each spec, one at a time: the design iteration of ``rnmpct design all SPEC`` (the library's
:func:`~rnmpct_cli.verify.design_and_verify`: ``design_all`` with the sampled checks as its
acceptance test and, where ``verify`` certifies with the y-box bounds alone (n + p > 6), the
certified level scan; the spec's own try budget ``design.max_tries``) at scale 1 of the
perturbation bounds; then, when it designed, ``rnmpct verify X.h5 --strict`` (certified
verification, every check resting on samples failed); and the perturbation capacity s*
(:func:`~rnmpct_cli.design.perturbation_capacity`, a budget of ``--attempts`` design attempts,
scale 1 being the first) with the binding failure reason. Each plant's row is merged into
``--results`` (JSON, keyed by plant name) as soon as it is measured, so plants can be run in
separate invocations; ``--doc`` is then rendered from every row in the results file (the
hand-written findings after the marker :data:`FINDINGS` are kept).
Seconds are wall time of this run on this machine (``uptime`` load recorded).

``--modes`` names the constructions (:data:`CONSTRUCTIONS`: the tube gain
``design.terminal.tube_gain`` and the retry after a failed Ass. 7.5
``design.invariance_retry``) whose capacity s* is measured besides the spec's own (the
row's main s*); the doc gets a table of s* by construction and the ratios against ``plain``
with their median (issue 9, item 6). ``--modes-only`` measures only those (keeping the rest
of a stored row).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from rnmpct_cli.design import perturbation_capacity  # noqa: E402
from rnmpct_cli.io.atomic import atomic_path  # noqa: E402
from rnmpct_cli.model import (  # noqa: E402
    InvarianceRetry,
    PlantSpec,
    TubeGainMode,
    build_plant,
    load_spec,
)
from rnmpct_cli.verify import failed_checks, run_verification  # noqa: E402
from rnmpct_cli.verify.level_scan import certified_level_scan  # noqa: E402

#: short citations of the sources (the full ones are in each spec's description and header)
SOURCES = {
    "van_de_vusse": "Chen, Kremling & Allgöwer, ECC 1995, Tab. 1; Klatt & Engell 1998",
    "vdv_isothermal": "Sistu & Bequette, Chem. Eng. Sci. 50, 1995",
    "fermenter": "Henson & Seborg, Chem. Eng. Sci. 47, 1992",
    "seborg_cstr_siso": "Seborg, Edgar, Mellichamp & Doyle; Henson & Seborg 1997",
    "kothare_antenna": "Kothare, Balakrishnan & Morari, Automatica 32, 1996, Ex. 1",
    "kothare_springs": "Kothare, Balakrishnan & Morari, Automatica 32, 1996, Ex. 2",
    "johansson_quadruple_tank": "Johansson, IEEE TCST 8, 2000, Tab. 1-2 (P-)",
    "double_pendulum_cart": "Bogdanov, OGI report CSE-04-006, 2004",
}


#: the hand-written part of docs/corpus.md from this marker on is kept when it is re-rendered
FINDINGS = "<!-- findings: written by hand, kept by bench_corpus.py -->"


def _fmt_w(w: np.ndarray) -> str:
    return "[" + ", ".join(f"{v:.4g}" for v in np.atleast_1d(w)) + "]"


@dataclass(frozen=True)
class Construction:
    """The options a construction of :data:`CONSTRUCTIONS` sets."""

    tube_gain: TubeGainMode
    invariance_retry: InvarianceRetry


#: the constructions whose s* the table compares; *plain* is the paper's (K of the LMI,
#: the next zeta after a failed Ass. 7.5, as the appendix says)
CONSTRUCTIONS = {
    "plain": Construction(TubeGainMode.PLAIN, InvarianceRetry.ZETA),
    "lp": Construction(TubeGainMode.LP, InvarianceRetry.ZETA),
    "auto": Construction(TubeGainMode.AUTO, InvarianceRetry.ZETA),
    "horizon": Construction(TubeGainMode.PLAIN, InvarianceRetry.HORIZON),
    "capacity": Construction(TubeGainMode.PLAIN, InvarianceRetry.CAPACITY),
    "default": Construction(TubeGainMode.AUTO, InvarianceRetry.CAPACITY),
}


def with_construction(spec: PlantSpec, c: Construction) -> PlantSpec:
    """The spec with the options of the construction ``c``."""
    term = replace(spec.design.terminal, tube_gain=c.tube_gain)
    opts = replace(spec.design, terminal=term, invariance_retry=c.invariance_retry)
    return replace(spec, design=opts)


def construction_of(spec: PlantSpec) -> str:
    """The name in :data:`CONSTRUCTIONS` of the spec's own options (else its tube gain)."""
    own = Construction(spec.design.terminal.tube_gain, spec.design.invariance_retry)
    return next((k for k, c in CONSTRUCTIONS.items() if c == own), own.tube_gain.value)


def run_mode(path: Path, mode: str, attempts: int) -> dict:
    """The capacity s* of one spec with the options of the construction ``mode``."""
    spec = with_construction(load_spec(path), CONSTRUCTIONS[mode])
    lines: list[str] = []
    t0 = time.perf_counter()
    cap = perturbation_capacity(
        spec,
        check=failed_checks,
        level_scan=certified_level_scan,
        max_attempts=attempts,
        report=lines.append,
    )
    return {
        "s_star": cap.s_star,
        "s_fail": None if not np.isfinite(cap.s_fail) else cap.s_fail,
        "binding": None if cap.reason is None else cap.reason.value,
        "converged": cap.converged,
        "independent_of_w": cap.independent_of_w,
        "attempts": cap.attempts,
        "log": lines,
        "seconds": time.perf_counter() - t0,
        "load": os.getloadavg()[0],
    }


def _progress(lines: list[str]) -> Callable[[str], None]:
    """A report sink keeping the lines and printing each as it comes (with the time)."""
    t0 = time.perf_counter()

    def report(line: str) -> None:
        lines.append(line)
        print(f"  [{time.perf_counter() - t0:6.0f} s] {line}", flush=True)

    return report


def run_plant(path: Path, attempts: int) -> dict:
    """Design, verify and measure the capacity of one spec; a JSON-ready row."""
    spec = load_spec(path)
    plant = build_plant(spec)
    lines: list[str] = []
    t0 = time.perf_counter()
    cap = perturbation_capacity(
        spec,
        check=failed_checks,
        level_scan=certified_level_scan,
        max_attempts=attempts,
        report=_progress(lines),
    )
    t_cap = time.perf_counter() - t0
    first = cap.trials[0]
    row: dict = {
        "plant": spec.name,
        "file": str(path.relative_to(ROOT)),
        "source": SOURCES.get(spec.name, spec.description),
        "n": spec.n,
        "m": spec.m,
        "r": spec.r,
        "p": spec.p,
        "w_bar": [float(v) for v in spec.w_bar],
        "designed": bool(first.designed),
        "reason": None if first.reason is None else first.reason.value,
        "message": first.message,
        "s_star": cap.s_star,
        "s_fail": None if not np.isfinite(cap.s_fail) else cap.s_fail,
        "binding": None if cap.reason is None else cap.reason.value,
        "binding_message": cap.message,
        "converged": cap.converged,
        "independent_of_w": cap.independent_of_w,
        "try_reasons": [r.value for r in first.try_reasons],
        "attempts": cap.attempts,
        "capacity_log": lines,
        "capacity_seconds": t_cap,
        "load": os.getloadavg()[0],
        "tube_gain": spec.design.terminal.tube_gain.value,
        "construction": construction_of(spec),
    }
    # the main search is that of the spec's own construction
    row["modes"] = {
        row["construction"]: {
            "s_star": row["s_star"],
            "s_fail": row["s_fail"],
            "binding": row["binding"],
            "converged": cap.converged,
            "independent_of_w": cap.independent_of_w,
            "attempts": cap.attempts,
            "log": lines,
            "seconds": t_cap,
            "load": row["load"],
        }
    }
    d = first.design
    if d is not None and d.setpoints is not None and d.level is not None:
        sp = d.setpoints
        row["area_ratio"] = float(sp.area / sp.admissible_area) if sp.admissible_area else None
        row["rho"] = float(d.level.rho)
        row["horizon"] = d.N
    if first.designed:
        t0 = time.perf_counter()
        v = run_verification(d, plant, certify=True, strict=True)
        row["verify_seconds"] = time.perf_counter() - t0
        row["verify_passed"] = bool(v.passed)
        row["verify_failed"] = v.failed
        row["verify_not_certified"] = [f"{c.name}: {c.not_certified}" for c in v.not_certified]
    return row


def _cell_designed(r: dict) -> str:
    if r["designed"]:
        return "yes"
    return f"no: `{r['reason']}`"


def _cell_sstar(r: dict) -> str:
    if r.get("independent_of_w"):
        return f"0 (every try fails at the LMI, `{r['binding']}`: no scale designs)"
    s = f"{r['s_star']:.3g}"
    if r["s_fail"] is not None:
        s += f" (fails at {r['s_fail']:.3g}: `{r['binding']}`)"
    else:
        s += " (cap designs)"
    if not r["converged"]:
        s += f", budget of {r['attempts']} attempts spent"
    return s


def _cell_verify(r: dict) -> str:
    if "verify_passed" not in r:
        return "-"
    if r["verify_passed"]:
        return "PASS"
    return "FAIL: " + ", ".join(r["verify_failed"])


def _mode_cell(m: dict | None) -> str:
    if m is None:
        return "not measured"
    if m["independent_of_w"]:
        return f"0 (`{m['binding']}` at every scale)"
    s = f"{m['s_star']:.3g}"
    if m["s_fail"] is not None:
        s += f" (fails at {m['s_fail']:.3g}: `{m['binding']}`)"
    else:
        s += " (cap designs)"
    if not m["converged"]:
        s += f", {m['attempts']} attempts, budget spent"
    return s + f", {m['seconds']:.0f} s"


def _ratio(m: dict | None, plain: dict | None) -> float | None:
    """s*(mode) / s*(plain); None when either is missing or both are 0 (0/0)."""
    if m is None or plain is None:
        return None
    if plain["s_star"] > 0:
        return m["s_star"] / plain["s_star"]
    return float("inf") if m["s_star"] > 0 else None


def _fmt_ratio(q: float | None) -> str:
    return "-" if q is None else ("inf" if q == float("inf") else f"{q:.3g}")


def _render_modes(rows: list[dict]) -> list[str]:
    """The table of s* by construction and the ratios against plain, with their medians."""
    if not any(r.get("modes") for r in rows):
        return []
    names = [k for k in CONSTRUCTIONS if any(k in r.get("modes", {}) for r in rows)]
    others = [k for k in names if k != "plain"]
    out = [
        "",
        "## s* by construction (issue 9, item 6)",
        "",
        "s* (as above, with the spec's try budget) for each construction: the tube gain",
        "`design.terminal.tube_gain` (*plain*: K of the terminal LMI; *lp*: K of the LP over",
        "sampled Jacobians on every try; *auto*: after a try that the tube bound) and the retry",
        "after a failed Ass. 7.5 `design.invariance_retry` (*zeta*: the next ζ, the appendix's",
        "advice; *horizon*: the horizon of the linearised invariance first; *capacity*: K and P",
        "chosen for the invariance first, then as *horizon*). *plain* = plain + zeta (the",
        "paper's construction), *lp* = lp + zeta, *auto* = auto + zeta, *horizon* = plain +",
        "horizon, *capacity* = plain + capacity, *default* = auto + capacity (the defaults).",
        "Ratios against plain; `-` where both are 0 (0/0) or a construction was not measured.",
        "Seconds: the capacity search of that construction.",
        "",
        "| plant | "
        + " | ".join(f"s* {k}" for k in names)
        + " | "
        + " | ".join(f"{k}/plain" for k in others)
        + " | load |",
        "|---|" + "---|" * (len(names) + len(others)) + "---|",
    ]
    ratios: dict[str, list[float]] = {k: [] for k in others}
    for r in rows:
        md = r.get("modes", {})
        plain = md.get("plain")
        qs = {k: _ratio(md.get(k), plain) for k in others}
        for k, q in qs.items():
            if q is not None:
                ratios[k].append(q)
        loads = [m["load"] for m in md.values()]
        load = f"{max(loads):.1f}" if loads else "-"
        cells = [_mode_cell(md.get(k)) for k in names] + [_fmt_ratio(qs[k]) for k in others]
        out.append(f"| {r['plant']} | " + " | ".join(cells) + f" | {load} |")
    out.append("")
    for key, qs in ratios.items():
        if qs:
            out.append(
                f"- median of {key}/plain over the {len(qs)} plants with a defined ratio: "
                f"**{_fmt_ratio(statistics.median(qs))}**"
            )
    out.append("")
    out.append("Plants where every construction gives s* = 0 have no ratio.")
    return out


def render(rows: list[dict]) -> str:
    """docs/corpus.md from the measured rows."""
    out = [
        "# Corpus of published plants",
        "",
        "Every plant of `configs/corpus/` (source, parameters, bounds and uncertainty in each",
        "spec's header and description), measured by `python benchmarks/bench_corpus.py`:",
        "`rnmpct design all SPEC -o X.h5` at the source's perturbation bound w̄ (the spec's own",
        "try budget), then `rnmpct verify X.h5 --strict` when it designed, and the perturbation",
        "capacity s* (`perturbation_capacity`: the largest scale s of w̄ that designs, on the grid",
        "(1.05)^k, with the binding failure reason at the next grid point). *area* is",
        "area(Y_t)/area(admissible steady outputs) of the design at scale 1 (also of the last",
        "finished try when the checks refused it), *rho* its terminal level. Seconds: wall time",
        "of design + capacity search, and of the strict verification, on a shared 2-core machine",
        "(1-minute load average in the last column).",
        "",
        "| plant | source | n/m/r | w̄ | designed | s* | area | rho | verify --strict | s | load |",
        "|---|---|---|---|---|---|---|---|---|---|---|",
    ]
    for r in rows:
        area = f"{r['area_ratio']:.3g}" if r.get("area_ratio") is not None else "-"
        rho = f"{r['rho']:.3g}" if r.get("rho") is not None else "-"
        secs = f"{r['capacity_seconds']:.0f}"
        if "verify_seconds" in r:
            secs += f" + {r['verify_seconds']:.0f}"
        out.append(
            f"| {r['plant']} | {r['source']} | {r['n']}/{r['m']}/{r['r']} | {_fmt_w(r['w_bar'])} "
            f"| {_cell_designed(r)} | {_cell_sstar(r)} | {area} | {rho} | {_cell_verify(r)} "
            f"| {secs} | {r['load']:.1f} |"
        )
    out += _render_modes(rows)
    out += ["", "## Messages", ""]
    for r in rows:
        out.append(f"### {r['plant']}")
        out.append("")
        if r["message"]:
            out.append(f"At scale 1: `{r['reason']}`: {r['message']}")
            out.append("")
        if r.get("try_reasons"):
            out.append("Reasons of the tries at scale 1: " + ", ".join(r["try_reasons"]))
            out.append("")
        if r.get("verify_not_certified"):
            out.append("Not certified: " + "; ".join(r["verify_not_certified"]))
            out.append("")
        out.append("Capacity search:")
        out.append("")
        out += [f"- {line}" for line in r["capacity_log"]]
        out.append("")
    return "\n".join(out)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("specs", nargs="*", type=Path)
    ap.add_argument("--attempts", type=int, default=6, help="design attempts of the s* search")
    ap.add_argument("--results", type=Path, default=ROOT / "docs" / "corpus.json")
    ap.add_argument("--doc", type=Path, default=ROOT / "docs" / "corpus.md")
    ap.add_argument("--render-only", action="store_true", help="only render --doc from --results")
    ap.add_argument(
        "--modes",
        default="",
        help="comma-separated constructions (" + ",".join(CONSTRUCTIONS) + ")",
    )
    ap.add_argument(
        "--modes-only", action="store_true", help="measure only --modes, keep the stored row"
    )
    args = ap.parse_args()
    modes = [m for m in args.modes.split(",") if m]
    unknown = [m for m in modes if m not in CONSTRUCTIONS]
    if unknown:
        ap.error(f"unknown construction(s) {unknown}; known: {', '.join(CONSTRUCTIONS)}")
    specs = [] if args.render_only else args.specs
    if not specs and not args.render_only:
        specs = sorted((ROOT / "configs" / "corpus").glob("*.yaml"))
    results = json.loads(args.results.read_text()) if args.results.exists() else {}
    for path in specs:
        path = path.resolve()
        print(f"{path.name}: ...", flush=True)
        name = load_spec(path).name
        if args.modes_only and name in results:
            row = results[name]
        else:
            row = run_plant(path, args.attempts)
            row["modes"] = {**results.get(name, {}).get("modes", {}), **row["modes"]}
        for mode in modes:
            if mode == row.get("construction") and not args.modes_only:
                continue  # the main search above was this construction's
            m = run_mode(path, mode, args.attempts)
            row.setdefault("modes", {})[mode] = m
            print(f"  {mode}: s*={m['s_star']:.3g} ({m['seconds']:.0f} s)", flush=True)
            results[row["plant"]] = row
            with atomic_path(args.results) as tmp:
                Path(tmp).write_text(json.dumps(results, indent=1))
        results[row["plant"]] = row
        with atomic_path(args.results) as tmp:
            Path(tmp).write_text(json.dumps(results, indent=1))
        print(
            f"{row['plant']}: designed={row['designed']} ({row['reason']}), "
            f"s*={row['s_star']:.3g}, verify={_cell_verify(row)}, "
            f"{row['capacity_seconds']:.0f} s",
            flush=True,
        )
    rows = [results[k] for k in sorted(results)]
    old = args.doc.read_text() if args.doc.exists() else ""
    kept = old[old.index(FINDINGS) :] if FINDINGS in old else FINDINGS + "\n"
    with atomic_path(args.doc) as tmp:
        Path(tmp).write_text(render(rows) + "\n" + kept)
    print(f"wrote {args.doc}")


if __name__ == "__main__":
    main()
