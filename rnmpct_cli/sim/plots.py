"""Figures like the paper's (matplotlib, PNG files, no display needed).

* :func:`plot_setpoints` — Fig. 1: Y_t inside the admissible steady outputs, the hard and
  the stage-N_p tightened bounds of the output states, the targets y_t, the tracked y_s and
  the output path of every run.
* :func:`plot_states` — Fig. 2: all runs' state trajectories with the hard and tightened
  bounds, the targets y_t and the tracked y_s (for the states that are outputs).
* :func:`plot_inputs` — Fig. 3: all runs' inputs with the hard and tightened bounds.
* :func:`plot_outputs` — Fig. 4: all runs' outputs with y_t and the tracked y_s.

Each ``plot_*`` writes the :class:`~matplotlib.figure.Figure` of its ``figure_*``
counterpart, which tests and notebooks can inspect. The time axis is ``k·Ts`` in the spec's
``dynamics.time_unit`` (seconds when it does not say; samples for a discrete-time spec);
units are typeset by :func:`unit_mathtext`. The tightened bounds are those of Z_π(N_p), the
tube-tightened constraints the steady states and the terminal set must satisfy. Legends
sit outside the axes, so they never cover the data. Figs. 2-4 shade the samples at which
some run was not SOLVED (fallback, infeasible start, invalid input), one colour per
:class:`~rnmpct_cli.control.SolveStatus`. Figures are written atomically
(:func:`~rnmpct_cli.io.atomic.atomic_path`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from itertools import pairwise
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.figure import Figure
from matplotlib.mathtext import MathTextParser
from matplotlib.patches import Polygon, Rectangle
from scipy.spatial import ConvexHull

from .._format import number_text as num
from ..control.types import SolveStatus
from ..design.types import Design
from ..io.atomic import atomic_path
from ..model.spec import PlantSpec

__all__ = [
    "axis_label",
    "figure_inputs",
    "figure_outputs",
    "figure_setpoints",
    "figure_states",
    "plot_inputs",
    "plot_outputs",
    "plot_setpoints",
    "plot_states",
    "status_spans",
    "time_axis",
    "unit_mathtext",
]

#: Shading of the samples of each status other than SOLVED.
_STATUS_COLOURS = {
    SolveStatus.FALLBACK_SOLVER_FAILED: "tab:orange",
    SolveStatus.FALLBACK_CONSTRAINT_VIOLATION: "tab:red",
    SolveStatus.FALLBACK_DEADLINE: "tab:brown",
    SolveStatus.INFEASIBLE_START: "tab:purple",
    SolveStatus.INVALID_INPUT: "tab:gray",
}

#: Line styles shared by every figure (one look for one meaning).
_HARD = {"c": "k", "ls": "--", "lw": 0.9}
_TIGHT = {"c": "tab:red", "ls": ":", "lw": 1.1}
_TARGET = {"c": "tab:red", "lw": 1.0}
_TRACKED = {"c": "tab:blue", "lw": 1.0, "ls": "-."}
_LEGEND = {"loc": "upper left", "bbox_to_anchor": (1.01, 1.0), "borderaxespad": 0.0}

# a sub- or superscript: ^3, ^-1, ^{...}, _a, _{...}
_SCRIPT = re.compile(r"([\^_])(\{[^{}]*\}|[-+]?\d+(?:\.\d+)?|\w)")
_ESCAPE = {
    "%": r"\%",
    "$": r"\$",
    "#": r"\#",
    "&": r"\&",
    "{": r"\{",
    "}": r"\}",
    "~": r"{\sim}",
    "\\": r"{\backslash}",
    "^": r"\^{}",
    "_": r"\_",
    "*": r"{\cdot}",
    "·": r"{\cdot}",
    " ": r"\ ",
}
_PARSER = MathTextParser("path")


def unit_mathtext(unit: str) -> str:
    """Typeset a unit string of the spec as matplotlib mathtext, upright.

    ``"m^3/h"`` -> ``r"$\\mathrm{m^3/h}$"``, ``"s^-1"`` -> ``r"$\\mathrm{s^{-1}}$"``,
    ``"kg*m"`` -> ``r"$\\mathrm{kg{\\cdot}m}$"``; the characters that mathtext reserves are
    escaped. A string that still does not parse is returned as plain text (its ``$``
    escaped), so a label never fails to render.

    Parameters
    ----------
    unit : str
        Free-text unit, as in the spec (``Variable.unit``, ``dynamics.time_unit``).

    Returns
    -------
    str
        ``""`` for an empty unit, else a ``$...$`` mathtext string.
    """
    unit = unit.strip()
    if not unit:
        return ""
    parts: list[str] = []
    pos = 0
    for m in _SCRIPT.finditer(unit):
        parts.append("".join(_ESCAPE.get(ch, ch) for ch in unit[pos : m.start()]))
        body = m.group(2).strip("{}")
        body = "".join(_ESCAPE.get(ch, ch) for ch in body)
        parts.append(f"{m.group(1)}{body}" if len(body) == 1 else f"{m.group(1)}{{{body}}}")
        pos = m.end()
    parts.append("".join(_ESCAPE.get(ch, ch) for ch in unit[pos:]))
    text = rf"$\mathrm{{{''.join(parts)}}}$"
    try:
        _PARSER.parse(text)
    except ValueError:
        return unit.replace("$", r"\$")
    return text


def axis_label(name: str, unit: str) -> str:
    """The label of an axis: ``"name [unit]"`` with the unit in mathtext.

    Parameters
    ----------
    name : str
        Name of the quantity (plain text; a ``$`` is escaped).
    unit : str
        Its unit as in the spec (``""``: no brackets).

    Returns
    -------
    str
    """
    name = name.replace("$", r"\$")
    tex = unit_mathtext(unit)
    return f"{name} [{tex}]" if tex else name


def time_axis(spec: PlantSpec) -> tuple[float, str]:
    """The sampling time and the label of the time axis of a spec's closed loops.

    Parameters
    ----------
    spec : PlantSpec
        The plant spec (``dynamics.kind``, ``Ts``, ``time_unit``).

    Returns
    -------
    Ts : float
        Time per sample: ``dynamics.Ts`` (1 for a discrete-time spec).
    label : str
        ``"time [unit]"`` with ``dynamics.time_unit`` (``"s"`` when the spec does not
        say), or ``"sample k"`` for a discrete-time spec.
    """
    if spec.dynamics.kind == "discrete":
        return 1.0, "sample k"
    return float(spec.dynamics.Ts), axis_label("time", spec.dynamics.time_unit or "s")


def _save(fig: Figure, path: Path) -> Path:
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=130, bbox_inches="tight", format=path.suffix[1:] or "png")
    finally:
        plt.close(fig)
    return path


def status_spans(runs: Sequence) -> dict[str, list[tuple[int, int]]]:
    """The samples at which some run has each status other than SOLVED, as ranges.

    Parameters
    ----------
    runs : sequence of RunResult
        The runs (their ``status``, (T,) codes).

    Returns
    -------
    dict
        ``{status name: [(k0, k1), ...]}``: half-open ranges ``k0 <= k < k1`` of samples at
        which at least one run has that status, in increasing order; statuses that never
        occur are left out.
    """
    out: dict[str, list[tuple[int, int]]] = {}
    T = max((len(r.status) for r in runs), default=0)
    for status in _STATUS_COLOURS:
        hit = np.zeros(T + 2, dtype=bool)
        for r in runs:
            hit[1 : len(r.status) + 1] |= np.asarray(r.status) == int(status)
        edges = np.flatnonzero(np.diff(hit.astype(np.int8)))
        if edges.size:
            out[status.name] = [
                (int(a), int(b)) for a, b in zip(edges[::2], edges[1::2], strict=True)
            ]
    return out


def _shade_statuses(axes: Sequence[plt.Axes], runs: Sequence, Ts: float) -> None:
    """Shade the samples of the non-SOLVED statuses on every axis; labelled on the first."""
    for name, spans in status_spans(runs).items():
        colour = _STATUS_COLOURS[SolveStatus[name]]
        n = sum(b - a for a, b in spans)
        for i, ax in enumerate(axes):
            for j, (a, b) in enumerate(spans):
                label = f"{name} ({n} sample(s))" if i == 0 and j == 0 else None
                ax.axvspan(a * Ts, b * Ts, color=colour, alpha=0.15, lw=0, label=label)


def _bounds(ax: plt.Axes, lo: float, hi: float, tlo: float, thi: float, N: int) -> None:
    """The hard bounds (lo, hi) and the stage-N tightened bounds (tlo, thi) of one signal."""
    ax.axhline(lo, **_HARD, gid="hard", label="hard bound")
    ax.axhline(hi, **_HARD, gid="hard")
    ax.axhline(tlo, **_TIGHT, gid="tightened", label=rf"tightened bound $\mathcal{{Z}}_\pi({N})$")
    ax.axhline(thi, **_TIGHT, gid="tightened")


def _step(ax: plt.Axes, t: np.ndarray, v: np.ndarray, **kw) -> None:
    """``v[k]`` held over ``[t[k], t[k+1])``, the last sample held for one more period."""
    if v.shape[0] == 0:
        return
    dt = t[1] - t[0] if t.shape[0] > 1 else 1.0
    ax.step(np.append(t, t[-1] + dt), np.append(v, v[-1]), where="post", **kw)


def _run_label(runs: Sequence) -> str:
    return (runs[0].name or "closed loop") if len(runs) == 1 else f"{len(runs)} runs"


def _targets_and_tracked(ax: plt.Axes, runs: Sequence, j: int, Ts: float) -> None:
    """y_t and the tracked y_s of output j of the first run (the schedule of every run)."""
    r = runs[0]
    t = Ts * np.arange(r.y_t.shape[0])
    _step(ax, t, r.y_t[:, j], **_TARGET, gid="target", label="target $y_t$")
    _step(ax, t, r.y_s[:, j], **_TRACKED, gid="tracked", label="tracked $y_s$")


def _legends(axes: Sequence[plt.Axes]) -> None:
    for ax in axes:
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=7, **_LEGEND)


def _time_panels(count: int, height: float) -> tuple[Figure, list[plt.Axes]]:
    """A figure of ``count`` stacked axes sharing the time axis, ``height`` inches each."""
    fig, axes = plt.subplots(count, 1, figsize=(8, height * count), sharex=True, squeeze=False)
    return fig, list(axes[:, 0])


def _finish_time_panels(
    fig: Figure, axs: list[plt.Axes], runs: Sequence, Ts: float, tlabel: str, title: str
) -> Figure:
    """Shade the non-SOLVED samples, place the legends, label time and title the figure."""
    _shade_statuses(axs, runs, Ts)
    _legends(axs)
    axs[-1].set_xlabel(tlabel)
    fig.suptitle(title)
    return fig


def _output_states(design: Design) -> dict[int, int]:
    """State index -> output index for outputs that are plain states (``expr: h1``)."""
    names = [v.name for v in design.spec.states]
    found = {}
    for j, e in enumerate(design.spec.output_exprs):
        if e.strip() in names:
            found[names.index(e.strip())] = j
    return found


def _segments(y_t: np.ndarray) -> list[tuple[int, int]]:
    """The ranges ``[k0, k1)`` over which the target ``y_t`` (T, p) is constant."""
    change = np.flatnonzero(np.any(np.diff(y_t, axis=0) != 0, axis=1)) + 1
    edges = [0, *change.tolist(), y_t.shape[0]]
    return [(a, b) for a, b in pairwise(edges) if b > a]


def _output_bounds(ax: plt.Axes, design: Design) -> None:
    """Fig. 1: the hard and the Z_π(N_p) tightened bounds of the outputs that are states.

    A box when both plotted outputs are states, else lines across the axis of the one
    that is (vertical for the first output, horizontal for the second).
    """
    spec, tb = design.spec, design.tubes
    N = tb.horizon
    inv = {j: i for i, j in _output_states(design).items() if j < 2}
    bounds = (
        (spec.x_min, spec.x_max, _HARD, "hard", r"hard bound $\mathcal{X}$"),
        (tb.x_lo[N], tb.x_hi[N], _TIGHT, "tightened", rf"tightened bound $\mathcal{{Z}}_\pi({N})$"),
    )
    if 0 in inv and 1 in inv:
        i0, i1 = inv[0], inv[1]
        for lo, hi, style, gid, label in bounds:
            ax.add_patch(
                Rectangle(
                    (lo[i0], lo[i1]),
                    hi[i0] - lo[i0],
                    hi[i1] - lo[i1],
                    fill=False,
                    ec=style["c"],
                    ls=style["ls"],
                    lw=style["lw"],
                    gid=gid,
                    label=f"{label} (on {spec.states[i0].name}, {spec.states[i1].name})",
                )
            )
        return
    for j, i in inv.items():
        line = ax.axvline if j == 0 else ax.axhline
        for lo, hi, style, gid, label in bounds:
            line(lo[i], **style, gid=gid, label=f"{label} (on {spec.states[i].name})")
            line(hi[i], **style, gid=gid)


def figure_setpoints(design: Design, runs: Sequence = ()) -> Figure:
    """Fig. 1 as a figure: Y_t in the admissible steady outputs, with the runs on it.

    Draws the grid of candidate steady outputs (admissible, with room for the terminal
    set), Y_t, where the outputs are states the hard and the Z_π(N_p) tightened bounds of
    those states, and for the runs their output path, the targets y_t of the schedule and
    the y_s tracked at the end of each target's segment. The title states the design's
    terminal level ρ (``design.level.rho``), the only ρ in the figure.

    Parameters
    ----------
    design : Design
        The design (needs ``setpoints`` and ``tubes``).
    runs : sequence of RunResult, optional
        Closed-loop runs to draw over Y_t (their ``y``, ``y_t``, ``y_s``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    spec, sp = design.spec, design.setpoints
    fig, ax = plt.subplots(figsize=(6, 5.2))
    G = sp.grid
    ys = spec.outputs
    if spec.p >= 2:
        ax.scatter(*G[~sp.admissible, :2].T, s=3, c="0.85", label="not admissible")
        ax.scatter(
            *G[sp.admissible, :2].T,
            s=3,
            c="tab:green",
            alpha=0.35,
            label="admissible steady outputs",
        )
        ax.scatter(
            *G[sp.with_room, :2].T,
            s=3,
            c="tab:olive",
            label=r"... with room for $X_f$, $\Omega$ (the level $\mathcal{Y}_t$ was cut for)",
        )
        V = sp.polytope.vertices[:, :2]
        V = V[ConvexHull(V).vertices]  # in order around the hull (the projection for p > 2)
        ax.add_patch(
            Polygon(V, closed=True, fill=False, lw=2, ec="tab:blue", label=r"$\mathcal{Y}_t$")
        )
        _output_bounds(ax, design)
        for i, r in enumerate(runs):
            ax.plot(
                r.y[:, 0],
                r.y[:, 1],
                c="0.2",
                lw=0.7,
                alpha=0.7,
                gid="path",
                label=f"output path ({_run_label(runs)})" if i == 0 else None,
            )
        if runs:
            segs = _segments(runs[0].y_t)
            yt = np.array([runs[0].y_t[a] for a, _ in segs])
            yss = np.array([runs[0].y_s[b - 1] for _, b in segs])
            ax.plot(
                *yt[:, :2].T,
                "x",
                c="tab:red",
                ms=8,
                mew=2,
                ls="",
                gid="targets",
                label="targets $y_t$",
            )
            ax.plot(
                *yss[:, :2].T,
                "o",
                mfc="none",
                mec="tab:blue",
                ms=8,
                mew=1.5,
                ls="",
                gid="tracked",
                label="tracked $y_s$ (end of each target)",
            )
        ax.set_xlabel(axis_label(ys[0].name, ys[0].unit))
        ax.set_ylabel(axis_label(ys[1].name, ys[1].unit))
    else:
        # one output: Y_t and the bounds across, the output path against time upwards
        Ts, tlabel = time_axis(spec)
        ax.axvspan(
            sp.polytope.vertices.min(),
            sp.polytope.vertices.max(),
            alpha=0.3,
            label=r"$\mathcal{Y}_t$",
        )
        ax.plot(
            G[sp.admissible, 0],
            np.zeros(int(sp.admissible.sum())),
            "|",
            c="tab:green",
            label="admissible steady outputs",
        )
        _output_bounds(ax, design)
        for i, r in enumerate(runs):
            ax.plot(
                r.y[:, 0],
                Ts * np.arange(r.y.shape[0]),
                c="0.2",
                lw=0.7,
                alpha=0.7,
                gid="path",
                label=f"output path ({_run_label(runs)})" if i == 0 else None,
            )
        if runs:
            t = Ts * np.arange(runs[0].y_s.shape[0])
            ax.plot(runs[0].y_s[:, 0], t, **_TRACKED, gid="tracked", label="tracked $y_s$")
            for k, (a, _) in enumerate(_segments(runs[0].y_t)):
                ax.axvline(
                    runs[0].y_t[a, 0],
                    **_TARGET,
                    gid="targets",
                    label="targets $y_t$" if k == 0 else None,
                )
        ax.set_ylabel(tlabel)
        ax.set_xlabel(axis_label(ys[0].name, ys[0].unit))
    rho = rf", terminal level $\rho$ = {num(design.level.rho)}" if design.level else ""
    ax.set_title(rf"{spec.name}: $\mathcal{{Y}}_t${rho}")
    ax.legend(fontsize=8, **_LEGEND)
    return fig


def plot_setpoints(design: Design, path: str | Path, runs: Sequence = ()) -> Path:
    """Write Fig. 1 (:func:`figure_setpoints`).

    Parameters
    ----------
    design : Design
        The design (needs ``setpoints`` and ``tubes``).
    path : str or Path
        The image file (its suffix names the format, e.g. ``.png``).
    runs : sequence of RunResult, optional
        Closed-loop runs to draw over Y_t.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(figure_setpoints(design, runs), Path(path))


def figure_states(design: Design, runs: Sequence) -> Figure:
    """Fig. 2 as a figure: every run's states against time.

    One axis per state: the runs, the hard bounds of X, the stage-N_p tightened bounds of
    Z_π(N_p), and for the states that are outputs the target y_t and the tracked y_s of the
    first run; the non-SOLVED samples shaded.

    Parameters
    ----------
    design : Design
        The design (needs ``tubes``).
    runs : sequence of RunResult
        The runs (``x`` (T+1, n), ``y_t``, ``y_s``, ``status``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    spec, tb = design.spec, design.tubes
    N = tb.horizon
    Ts, tlabel = time_axis(spec)
    fig, axs = _time_panels(spec.n, 1.9)
    out_state = _output_states(design)
    for i, ax in enumerate(axs):
        for k, run in enumerate(runs):
            ax.plot(
                Ts * np.arange(run.x.shape[0]),
                run.x[:, i],
                lw=0.7,
                alpha=0.7,
                label=_run_label(runs) if k == 0 else None,
            )
        _bounds(ax, spec.x_min[i], spec.x_max[i], tb.x_lo[N, i], tb.x_hi[N, i], N)
        if i in out_state and runs:
            _targets_and_tracked(ax, runs, out_state[i], Ts)
        ax.set_ylabel(axis_label(spec.states[i].name, spec.states[i].unit))
    return _finish_time_panels(
        fig, axs, runs, Ts, tlabel, f"{spec.name}: states of {len(runs)} run(s)"
    )


def plot_states(design: Design, runs: Sequence, path: str | Path) -> Path:
    """Write Fig. 2 (:func:`figure_states`).

    Parameters
    ----------
    design : Design
        The design (needs ``tubes``).
    runs : sequence of RunResult
        The runs.
    path : str or Path
        The image file.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(figure_states(design, runs), Path(path))


def figure_inputs(design: Design, runs: Sequence) -> Figure:
    """Fig. 3 as a figure: every run's inputs against time (held over each sample).

    One axis per input: the runs, the hard bounds of U and the stage-N_p tightened bounds
    of Z_π(N_p) (tightened by ``|K| R(N_p)``); the non-SOLVED samples shaded.

    Parameters
    ----------
    design : Design
        The design (needs ``tubes``).
    runs : sequence of RunResult
        The runs (``u`` (T, m), ``status``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    spec, tb = design.spec, design.tubes
    N = tb.horizon
    Ts, tlabel = time_axis(spec)
    fig, axs = _time_panels(spec.m, 2.0)
    for i, ax in enumerate(axs):
        for k, run in enumerate(runs):
            _step(
                ax,
                Ts * np.arange(run.u.shape[0]),
                run.u[:, i],
                lw=0.7,
                alpha=0.7,
                label=_run_label(runs) if k == 0 else None,
            )
        _bounds(ax, spec.u_min[i], spec.u_max[i], tb.u_lo[N, i], tb.u_hi[N, i], N)
        ax.set_ylabel(axis_label(spec.inputs[i].name, spec.inputs[i].unit))
    return _finish_time_panels(
        fig, axs, runs, Ts, tlabel, f"{spec.name}: inputs of {len(runs)} run(s)"
    )


def plot_inputs(design: Design, runs: Sequence, path: str | Path) -> Path:
    """Write Fig. 3 (:func:`figure_inputs`).

    Parameters
    ----------
    design : Design
        The design (needs ``tubes``).
    runs : sequence of RunResult
        The runs.
    path : str or Path
        The image file.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(figure_inputs(design, runs), Path(path))


def figure_outputs(design: Design, runs: Sequence) -> Figure:
    """Fig. 4 as a figure: every run's outputs against time, with y_t and the tracked y_s.

    Parameters
    ----------
    design : Design
        The design.
    runs : sequence of RunResult
        The runs (``y`` (T, p), ``y_t``, ``y_s``, ``status``).

    Returns
    -------
    matplotlib.figure.Figure
    """
    spec = design.spec
    Ts, tlabel = time_axis(spec)
    fig, axs = _time_panels(spec.p, 2.0)
    for j, ax in enumerate(axs):
        for k, run in enumerate(runs):
            ax.plot(
                Ts * np.arange(run.y.shape[0]),
                run.y[:, j],
                lw=0.7,
                alpha=0.7,
                label=_run_label(runs) if k == 0 else None,
            )
        if runs:
            _targets_and_tracked(ax, runs, j, Ts)
        ax.set_ylabel(axis_label(spec.outputs[j].name, spec.outputs[j].unit))
    return _finish_time_panels(
        fig, axs, runs, Ts, tlabel, f"{spec.name}: outputs of {len(runs)} run(s)"
    )


def plot_outputs(design: Design, runs: Sequence, path: str | Path) -> Path:
    """Write Fig. 4 (:func:`figure_outputs`).

    Parameters
    ----------
    design : Design
        The design.
    runs : sequence of RunResult
        The runs.
    path : str or Path
        The image file.

    Returns
    -------
    Path
        ``path``.
    """
    return _save(figure_outputs(design, runs), Path(path))
