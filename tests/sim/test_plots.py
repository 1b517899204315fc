"""Tests of rnmpct_cli.sim.plots: the shading of the samples that were not SOLVED, and the
figures written atomically with the mode of a new file."""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import matplotlib.pyplot as plt
import numpy as np
import pytest
from conftest import paper_design
from test_results import fake_run

from rnmpct_cli.sim.plots import (
    axis_label,
    figure_inputs,
    figure_outputs,
    figure_setpoints,
    figure_states,
    plot_inputs,
    plot_states,
    status_spans,
    time_axis,
    unit_mathtext,
)


def test_status_spans_are_the_samples_of_each_status() -> None:
    a = replace(fake_run(0, T=10), status=np.array([3, 3, 3, 0, 0, 1, 1, 0, 4, 0]))
    b = replace(fake_run(1, T=8), status=np.array([0, 0, 0, 0, 3, 0, 0, 2]))
    spans = status_spans([a, b])
    assert spans == {
        "FALLBACK_SOLVER_FAILED": [(5, 7)],
        "FALLBACK_CONSTRAINT_VIOLATION": [(7, 8)],
        "INFEASIBLE_START": [(0, 3), (4, 5)],
        "INVALID_INPUT": [(8, 9)],
    }
    # independently: every sample k in a span has that status in some run, and no other
    for name, code in (("INFEASIBLE_START", 3), ("FALLBACK_SOLVER_FAILED", 1)):
        ks = {k for k0, k1 in spans[name] for k in range(k0, k1)}
        hits = {k for r in (a, b) for k in np.flatnonzero(r.status == code).tolist()}
        assert ks == hits
    solved = replace(a, status=np.zeros(10, dtype=np.int64))
    assert status_spans([solved]) == {}


def test_figures_are_written_with_the_umask(tmp_path: Path) -> None:
    design, _ = paper_design()
    runs = [replace(fake_run(2, T=12), status=np.array([3] * 4 + [0] * 8))]
    old = os.umask(0o022)
    try:
        paths = [
            plot_states(design, runs, tmp_path / "fig2.png"),
            plot_inputs(design, runs, tmp_path / "fig3.png"),
        ]
    finally:
        os.umask(old)
    for p in paths:
        assert p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
        assert p.stat().st_mode & 0o777 == 0o644
    assert sorted(os.listdir(tmp_path)) == ["fig2.png", "fig3.png"]  # no temporary left


# ---------------------------------------------------------------- the figures' content

ARTIFACT = Path(__file__).resolve().parents[2] / "artifacts" / "four_tank.h5"


def _h5(name: str) -> np.ndarray:
    """A dataset of the committed artifact, read with h5py (not through load_design)."""
    import h5py

    with h5py.File(ARTIFACT, "r") as f:
        return np.asarray(f[name][()])


@pytest.fixture(scope="module")
def design_min(reference):
    """The reference design with its spec stating minutes as its time unit."""
    s = reference.spec
    return replace(reference, spec=replace(s, dynamics=replace(s.dynamics, time_unit="min")))


@pytest.fixture(scope="module")
def runs() -> list:
    """Two runs over a two-target schedule: (0.65, 0.65) for 6 samples, (0.9, 0.75) for 4."""
    y_t = np.array([[0.65, 0.65]] * 6 + [[0.9, 0.75]] * 4)
    a = replace(fake_run(3, T=10), y_t=y_t, status=np.array([3, 3] + [0] * 8))
    b = replace(fake_run(4, T=10), y_t=y_t, status=np.zeros(10, dtype=np.int64))
    return [a, b]


def _legend_texts(fig) -> list[str]:
    return [t.get_text() for ax in fig.axes if ax.get_legend() for t in ax.get_legend().texts]


def _lines(ax, label_start: str) -> list:
    """The lines of ax whose gid (what the line shows) starts with label_start."""
    return [ln for ln in ax.get_lines() if (ln.get_gid() or "").startswith(label_start)]


def _legend_clear_of_data(fig) -> None:
    fig.canvas.draw()
    for ax in fig.axes:
        leg = ax.get_legend()
        if leg is not None:
            assert not leg.get_window_extent().overlaps(ax.get_window_extent()), ax.get_ylabel()


def test_unit_mathtext_typesets_and_always_parses() -> None:
    from matplotlib.mathtext import MathTextParser

    assert unit_mathtext("m^3/h") == r"$\mathrm{m^3/h}$"
    assert unit_mathtext("s^-1") == r"$\mathrm{s^{-1}}$"
    assert unit_mathtext("") == ""
    assert axis_label("qa", "m^3/h") == r"qa [$\mathrm{m^3/h}$]"
    assert axis_label("w1", "") == "w1"
    parser = MathTextParser("path")
    for unit in ("kg*m", "%", "$", "mol/(m^3 s)", "°C", "a_b", "{", "x^", "a\\b", "~", "µm"):
        text = unit_mathtext(unit)
        if text.startswith("$"):
            parser.parse(text)  # raises ValueError on a mathtext error
        fig, ax = plt.subplots()
        ax.set_ylabel(axis_label("v", unit))
        fig.canvas.draw()  # renders
        plt.close(fig)


def test_time_axis_is_in_the_spec_time_unit(reference, design_min) -> None:
    assert time_axis(design_min.spec) == (15.0, r"time [$\mathrm{min}$]")
    assert reference.spec.dynamics.time_unit == ""
    assert time_axis(reference.spec) == (15.0, r"time [$\mathrm{s}$]")  # unstated: seconds
    d = replace(reference.spec.dynamics, kind="discrete")
    assert time_axis(replace(reference.spec, dynamics=d)) == (1.0, "sample k")


def test_states_figure_time_units_bounds_targets_legend(design_min, runs) -> None:
    fig = figure_states(design_min, runs)
    try:
        axes = fig.axes[: design_min.spec.n]
        N = int(_h5("tubes/x_lo").shape[0]) - 1
        x_lo, x_hi = _h5("tubes/x_lo")[N], _h5("tubes/x_hi")[N]
        assert axes[-1].get_xlabel() == r"time [$\mathrm{min}$]"
        for i, ax in enumerate(axes):
            assert ax.get_ylabel() == rf"h{i + 1} [$\mathrm{{m}}$]"
            tight = sorted(float(ln.get_ydata()[0]) for ln in _lines(ax, "tightened"))
            assert tight == [x_lo[i], x_hi[i]]  # the artifact's numbers, exactly
            hard = sorted(float(ln.get_ydata()[0]) for ln in _lines(ax, "hard"))
            assert hard == [design_min.spec.x_min[i], design_min.spec.x_max[i]]
            assert x_lo[i] > hard[0] and x_hi[i] < hard[1]  # tightened inside the hard box
            labels = ax.get_legend_handles_labels()[1]
            assert any("tightened" in lb for lb in labels) and "hard bound" in labels
            traj = [ln for ln in ax.get_lines() if ln.get_gid() is None]
            assert len(traj) == len(runs)
            np.testing.assert_array_equal(traj[0].get_xdata(), 15.0 * np.arange(11))
            np.testing.assert_array_equal(traj[1].get_ydata(), runs[1].x[:, i])
        # y1 = h1, y2 = h2: the target and the tracked y_s on the first two axes only
        for i, ax in enumerate(axes):
            (yt,) = _lines(ax, "target") or [None]
            assert (yt is not None) == (i < 2)
            if yt is not None:
                k, v = yt.get_xdata(), yt.get_ydata()
                assert v[np.searchsorted(k, 5 * 15.0, side="right") - 1] == runs[0].y_t[5, i]
                assert v[np.searchsorted(k, 6 * 15.0, side="right") - 1] == runs[0].y_t[6, i]
        assert any("INFEASIBLE_START (2 sample(s))" in t for t in _legend_texts(fig))
        _legend_clear_of_data(fig)
    finally:
        plt.close(fig)


def test_inputs_figure_tightened_input_bounds(design_min, runs) -> None:
    fig = figure_inputs(design_min, runs)
    try:
        N = int(_h5("tubes/u_lo").shape[0]) - 1
        u_lo, u_hi = _h5("tubes/u_lo")[N], _h5("tubes/u_hi")[N]
        for i, ax in enumerate(fig.axes[: design_min.spec.m]):
            assert ax.get_ylabel() == f"q{'ab'[i]} " + r"[$\mathrm{m^3/h}$]"
            tight = sorted(float(ln.get_ydata()[0]) for ln in _lines(ax, "tightened"))
            assert tight == [u_lo[i], u_hi[i]]
            assert any("tightened" in lb for lb in ax.get_legend_handles_labels()[1])
        assert fig.axes[design_min.spec.m - 1].get_xlabel() == r"time [$\mathrm{min}$]"
        _legend_clear_of_data(fig)
    finally:
        plt.close(fig)


def test_outputs_figure_targets_and_tracked(design_min, runs) -> None:
    fig = figure_outputs(design_min, runs)
    try:
        for j, ax in enumerate(fig.axes[: design_min.spec.p]):
            assert ax.get_ylabel() == rf"y{j + 1} [$\mathrm{{m}}$]"
            (yt,) = _lines(ax, "target")
            (ys,) = _lines(ax, "tracked")
            # step data: sample k held over [k Ts, (k+1) Ts), the last one repeated
            np.testing.assert_array_equal(yt.get_ydata()[:-1], runs[0].y_t[:, j])
            np.testing.assert_array_equal(ys.get_ydata()[:-1], runs[0].y_s[:, j])
            np.testing.assert_array_equal(yt.get_xdata(), 15.0 * np.arange(11))
        _legend_clear_of_data(fig)
    finally:
        plt.close(fig)


def test_setpoints_figure_targets_path_rho(design_min, runs) -> None:
    import re

    fig = figure_setpoints(design_min, runs)
    try:
        ax = fig.axes[0]
        (targets,) = _lines(ax, "targets")
        xy = np.column_stack([targets.get_xdata(), targets.get_ydata()])
        np.testing.assert_array_equal(xy, [[0.65, 0.65], [0.9, 0.75]])  # the schedule's values
        (tracked,) = _lines(ax, "tracked")
        xy = np.column_stack([tracked.get_xdata(), tracked.get_ydata()])
        np.testing.assert_array_equal(xy, runs[0].y_s[[5, 9]])
        paths = _lines(ax, "path")
        assert len(paths) == len(runs)
        np.testing.assert_array_equal(paths[1].get_xdata(), runs[1].y[:, 0])
        np.testing.assert_array_equal(paths[1].get_ydata(), runs[1].y[:, 1])
        texts = _legend_texts(fig)
        assert any("tightened" in t for t in texts) and any("hard bound" in t for t in texts)
        # the projection of Z_pi(N) on (h1, h2): the artifact's tightened numbers
        N = int(_h5("tubes/x_lo").shape[0]) - 1
        (rect,) = [p for p in ax.patches if (p.get_gid() or "").startswith("tightened")]
        np.testing.assert_array_equal(rect.get_xy(), _h5("tubes/x_lo")[N, :2])
        assert rect.get_width() == _h5("tubes/x_hi")[N, 0] - _h5("tubes/x_lo")[N, 0]
        # one rho in title and legend: the artifact's
        rho = float(_h5("terminal/rho"))
        numbers = re.findall(r"\\rho\$?\s*=\s*([0-9.eE+-]+)", " ".join([ax.get_title(), *texts]))
        assert numbers == [f"{rho:.4g}"]
        assert ax.get_xlabel() == r"y1 [$\mathrm{m}$]" and ax.get_ylabel() == r"y2 [$\mathrm{m}$]"
        _legend_clear_of_data(fig)
    finally:
        plt.close(fig)


def test_setpoints_figure_bounds_of_the_one_output_that_is_a_state(design_min, runs) -> None:
    s = design_min.spec
    d = replace(design_min, spec=replace(s, output_exprs=("2 * h1", s.output_exprs[1])))
    fig = figure_setpoints(d, runs)
    try:
        ax = fig.axes[0]
        assert not [p for p in ax.patches if p.get_gid() in ("hard", "tightened")]  # no box
        N = int(_h5("tubes/x_lo").shape[0]) - 1
        tight = _lines(ax, "tightened")
        # y2 = h2 only: horizontal lines (constant y) at h2's tightened bounds
        assert all(ln.get_ydata()[0] == ln.get_ydata()[1] for ln in tight)
        assert sorted(float(ln.get_ydata()[0]) for ln in tight) == [
            _h5("tubes/x_lo")[N, 1],
            _h5("tubes/x_hi")[N, 1],
        ]
        assert any("tightened" in t and "h2" in t for t in _legend_texts(fig))
    finally:
        plt.close(fig)
