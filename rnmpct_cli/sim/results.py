"""Recorded closed-loop runs: the result types, their summary and the results file (HDF5).

The file's schema is described in ``docs/results.md`` (schema version :data:`SCHEMA_VERSION`).
:func:`write_results` writes a whole file at once in the *stacked* layout (one dataset per
variable with a run axis, :attr:`RunLayout.STACKED`); :class:`RunWriter` appends one
sample at a time to a single run in the *groups* layout (``/runs/000``, the sample log of
``rnmpct run``, :attr:`RunLayout.GROUPS`, also the layout of schema version 2). Both write
the root attributes through the same function. A finished file carries a content digest
(:mod:`rnmpct_cli.io.digest`) that :func:`read_results` checks; it reads both layouts.
"""

from __future__ import annotations

import datetime as _dt
import enum
import os
import shlex
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .._version import __version__
from ..control.projection import project_to_polytope
from ..control.types import FALLBACK_STATUSES, SolveStatus
from ..design.types import Design
from ..errors import IntegrityError, ResultsError
from ..io.atomic import atomic_path
from ..io.digest import DIGEST_ATTR, MANIFEST_ATTR, check_digest, write_digest
from ..model.spec import PlantSpec

if TYPE_CHECKING:  # pragma: no cover
    import pandas
    import xarray

#: Version of the results file's layout (root attribute ``schema_version``).
SCHEMA_VERSION = 3

#: The versions :func:`read_results` reads: 2 (every file in the groups layout) and 3.
READABLE_VERSIONS = (2, 3)


class RunLayout(enum.StrEnum):
    """How the runs of a results file are stored (root attribute ``layout``, version 3).

    A file of schema version 2 has no ``layout`` attribute: its runs are ``GROUPS``.
    """

    STACKED = "stacked"
    """``/runs/<variable>``: one dataset per variable with a run axis first (runs × rows ×
    columns), rows past a run's ``steps`` padded (:func:`write_results`)."""
    GROUPS = "groups"
    """``/runs/NNN/<variable>``: one group per run (:class:`RunWriter`'s runtime log)."""


#: Padding of the stacked layout past a run's rows: NaN in float datasets, this in the
#: integer ones (``status``, ``iterations``; not a :class:`SolveStatus` value).
INT_PADDING = -1

#: The one-line statement of the length conventions (root attribute ``conventions``).
CONVENTIONS = (
    "x has T+1 rows (k = 0..T, x[k+1] = f(x[k], u[k], w[k])), or T rows in a run whose "
    "attribute final_state is 0 (a runtime log that ended without the state after its last "
    "input); u, w, y, y_s, y_t, status, solve_time, iterations have T rows (k = 0..T-1); "
    "time = k*Ts has one entry per row of x, step_time = time[:T]"
)

#: Root attribute ``file_kind``: a file of :func:`write_results`, or the sample log of
#: ``rnmpct run`` (:class:`RunWriter` through ``rnmpct_cli.runtime.SampleLog``).
FILE_KINDS = ("results", "runtime_log")

#: Cap on the uncompressed bytes of a results file's datasets and attributes (8 GiB), for
#: its content digest (checked from metadata before anything is read).
MAX_BYTES = 8 << 30

#: Cap on the groups, datasets and attributes of a results file (about 48 per run in the
#: groups layout, about 50 in all in the stacked one).
MAX_OBJECTS = 1_000_000

#: Root attributes a writer sets itself (never copied from ``Results.attrs``).
_OWN_ATTRS = frozenset(
    {
        "schema_version",
        "file_kind",
        "layout",
        "unfinished",
        "content_check",
        DIGEST_ATTR,
        MANIFEST_ATTR,
    }
)

#: The signal group (dimension) of each two-dimensional dataset of a run.
SIGNAL_DIMS = {
    "x": "state",
    "u": "input",
    "w": "perturbation",
    "y": "output",
    "y_s": "output",
    "y_t": "output",
}


@dataclass(frozen=True, eq=False)
class RunResult:
    """A recorded closed-loop run of T samples.

    Attributes
    ----------
    x : (T+1, n) states, ``x[k+1] = f(x[k], u[k], w[k])``.
    u : (T, m) applied inputs.
    y : (T, p) outputs ``y[k] = h(x[k], u[k])``.
    y_s : (T, p) artificial steady outputs of the applied plans.
    y_t : (T, p) targets.
    w : (T, r) perturbations.
    status : (T,) int codes of :class:`~rnmpct_cli.control.controller.SolveStatus`.
    solve_time : (T,) seconds in the solver per sample.
    iterations : (T,) solver iterations per sample.
    name : the scenario's label.
    final_state : ``x`` ends with the state after the last input (T+1 rows, always for a
        simulated run); False for a runtime log that ended without reading it (``x`` has
        T rows, ``x[k]`` for k = 0..T−1).
    """

    x: np.ndarray
    u: np.ndarray
    y: np.ndarray
    y_s: np.ndarray
    y_t: np.ndarray
    w: np.ndarray
    status: np.ndarray
    solve_time: np.ndarray
    iterations: np.ndarray
    name: str = ""
    final_state: bool = True

    @property
    def steps(self) -> int:
        """T, the number of samples (rows of ``u``; ``x`` has T+1, or T without the final
        state)."""
        return int(self.u.shape[0])


#: The datasets of a run, in the results file and in :func:`runs_identical`.
RUN_ARRAYS = ("x", "u", "y", "y_s", "y_t", "w", "status", "solve_time", "iterations")


def runs_identical(a: RunResult, b: RunResult, *, include_time: bool = False) -> bool:
    """Bit-for-bit equality of two runs' arrays.

    Parameters
    ----------
    a, b : RunResult
        The runs.
    include_time : bool
        Compare ``solve_time`` too (wall-clock: it differs between otherwise equal runs).
    """
    if a.final_state != b.final_state:
        return False
    for key in RUN_ARRAYS:
        if key == "solve_time" and not include_time:
            continue
        x, y = getattr(a, key), getattr(b, key)
        if x.shape != y.shape or x.dtype != y.dtype:
            return False
        if x.tobytes() != y.tobytes():
            return False
    return True


def status_counts(status: np.ndarray) -> dict[str, int]:
    """How many samples have each :class:`~rnmpct_cli.control.SolveStatus`, by name.

    Parameters
    ----------
    status : (T,) int
        Status codes of a run (``RunResult.status``).

    Returns
    -------
    dict
        ``{name: count}`` for every member of ``SolveStatus``, in the enum's order (zero
        counts included); the counts add up to T.

    Raises
    ------
    ValueError
        When a code is not a ``SolveStatus`` value.
    """
    st = np.asarray(status).reshape(-1)
    codes = [int(s) for s in SolveStatus]
    if not np.isin(st, codes).all():
        bad = sorted(set(st[~np.isin(st, codes)].tolist()))
        raise ValueError(f"status codes {bad} are not SolveStatus values {codes}")
    return {s.name: int((st == int(s)).sum()) for s in SolveStatus}


def summary(result: RunResult, design: Design) -> dict[str, Any]:
    """Figures of one run against the HARD constraints and the best admissible output.

    Parameters
    ----------
    result : RunResult
        The run.
    design : Design
        Its design (X, U, T and Y_t).

    Returns
    -------
    dict with
      ``x_violation``, ``u_violation``: ``max_k max(x_min − x[k], x[k] − x_max)`` (and for u),
      ≤ 0 when X and U hold at every sample;
      ``y_s_star`` (p,) ``argmin_{y ∈ Y_t} (y − y_t)ᵀ T (y − y_t)`` for the final target;
      ``final_output_distance``: ``‖y[T−1] − y_s*‖_∞``;
      ``final_ys_distance``: ``‖y_s[T−1] − y_s*‖_∞``;
      ``solve_time_mean``, ``solve_time_median``, ``solve_time_p95`` (s);
      ``status_counts``: samples per :class:`SolveStatus` name (:func:`status_counts`);
      ``fallbacks`` (samples with a FALLBACK_* status), ``infeasible_starts``,
      ``solved`` (samples with status SOLVED), ``steps``.
    """
    spec = design.spec
    xv = float(np.max(np.maximum(spec.x_min - result.x, result.x - spec.x_max)))
    uv = float(np.max(np.maximum(spec.u_min - result.u, result.u - spec.u_max)))
    poly = design.setpoints.polytope
    ystar = project_to_polytope(poly.A, poly.b, spec.T, result.y_t[-1])
    counts = status_counts(result.status)
    return {
        "x_violation": xv,
        "u_violation": uv,
        "y_s_star": ystar,
        "final_output_distance": float(np.max(np.abs(result.y[-1] - ystar))),
        "final_ys_distance": float(np.max(np.abs(result.y_s[-1] - ystar))),
        "solve_time_mean": float(np.mean(result.solve_time)),
        "solve_time_median": float(np.median(result.solve_time)),
        "solve_time_p95": float(np.percentile(result.solve_time, 95)),
        "status_counts": counts,
        "fallbacks": sum(counts[s.name] for s in FALLBACK_STATUSES),
        "infeasible_starts": counts[SolveStatus.INFEASIBLE_START.name],
        "solved": counts[SolveStatus.SOLVED.name],
        "steps": result.steps,
    }


def summaries(runs: Sequence[RunResult], design: Design) -> list[dict[str, Any]]:
    """:func:`summary` of every run, computed over all runs at once: the same dicts, value
    for value (one projection on Y_t per distinct final target, the reductions over a
    stack of the runs when they have the same length).

    Parameters
    ----------
    runs : sequence of RunResult
        The runs.
    design : Design
        Their design.

    Returns
    -------
    list of dict
        ``summary(run, design)`` for each run, in order.
    """
    runs = list(runs)
    if not runs:
        return []
    shapes = {(r.x.shape, r.u.shape, r.steps) for r in runs}
    if len(shapes) > 1 or runs[0].steps == 0:  # ragged: run by run
        return [summary(r, design) for r in runs]
    spec = design.spec
    poly = design.setpoints.polytope
    X = np.stack([r.x for r in runs])
    U = np.stack([r.u for r in runs])
    st = np.stack([r.solve_time for r in runs])
    status = np.stack([r.status for r in runs])
    xv = np.maximum(spec.x_min - X, X - spec.x_max).max(axis=(1, 2))
    uv = np.maximum(spec.u_min - U, U - spec.u_max).max(axis=(1, 2))
    stars: dict[bytes, np.ndarray] = {}
    for r in runs:
        key = r.y_t[-1].tobytes()
        if key not in stars:
            stars[key] = project_to_polytope(poly.A, poly.b, spec.T, r.y_t[-1])
    ystar = np.stack([stars[r.y_t[-1].tobytes()] for r in runs])
    dist_y = np.abs(np.stack([r.y[-1] for r in runs]) - ystar).max(axis=1)
    dist_ys = np.abs(np.stack([r.y_s[-1] for r in runs]) - ystar).max(axis=1)
    mean = np.mean(st, axis=1)
    median = np.median(st, axis=1)
    p95 = np.percentile(st, 95, axis=1)
    codes = [int(s) for s in SolveStatus]
    if not np.isin(status, codes).all():
        status_counts(status.reshape(-1))  # raises, naming the bad codes
    counts = (status[:, :, None] == np.array(codes)).sum(axis=1)
    fallback = [codes.index(int(s)) for s in FALLBACK_STATUSES]
    out = []
    for i, r in enumerate(runs):
        by_name = {s.name: int(counts[i, j]) for j, s in enumerate(SolveStatus)}
        out.append(
            {
                "x_violation": float(xv[i]),
                "u_violation": float(uv[i]),
                "y_s_star": stars[r.y_t[-1].tobytes()].copy(),
                "final_output_distance": float(dist_y[i]),
                "final_ys_distance": float(dist_ys[i]),
                "solve_time_mean": float(mean[i]),
                "solve_time_median": float(median[i]),
                "solve_time_p95": float(p95[i]),
                "status_counts": by_name,
                "fallbacks": int(counts[i, fallback].sum()),
                "infeasible_starts": by_name[SolveStatus.INFEASIBLE_START.name],
                "solved": by_name[SolveStatus.SOLVED.name],
                "steps": r.steps,
            }
        )
    return out


@dataclass(frozen=True)
class Signals:
    """Names and units of one group of signals (the states, inputs, perturbations or
    outputs), in the order of the columns of the run arrays.

    Attributes
    ----------
    names : the signals' names (from the spec).
    units : their units (free text, from the spec), one per name.
    """

    names: tuple[str, ...]
    units: tuple[str, ...]

    def __post_init__(self) -> None:
        if len(self.names) != len(self.units):
            raise ValueError(f"{len(self.names)} names but {len(self.units)} units")


def _signals(variables: Sequence[Any]) -> Signals:
    return Signals(tuple(v.name for v in variables), tuple(v.unit for v in variables))


@dataclass(frozen=True, eq=False)
class Results:
    """Recorded runs with what it takes to read them: the time axis, names and units.

    What :func:`read_results` returns and :func:`write_results` writes. The time of sample
    ``k`` is ``k * Ts`` (:meth:`time`); ``x`` has T+1 rows (k = 0..T; T rows for a run
    without ``final_state``), every other array of a run T rows (k = 0..T−1).

    Attributes
    ----------
    runs : the runs, in scenario order.
    Ts : sampling time, in ``time_unit`` (1 for a discrete-time spec).
    time_unit : unit of ``Ts`` (the spec's ``dynamics.time_unit``; ``"sample"`` for a
        discrete-time spec; ``""`` when the spec does not say).
    states, inputs, perturbations, outputs : names and units of the columns of ``x``,
        ``u``, ``w`` and of ``y``, ``y_s``, ``y_t``.
    attrs : the file's root attributes (``artifact_sha256``, ``command_line``, ``created``,
        ``schema_version``, ``rnmpct_version``, ``spec_name``, ``file_kind``,
        ``unfinished``, ``content_sha256``, ...; not ``content_manifest``), and from
        :func:`read_results` ``content_check``: ``"ok"`` (the digest matched) or
        ``"unfinished"`` (a runtime log whose writer never closed it: no digest, read as
        it is; :attr:`unfinished`).
    """

    runs: tuple[RunResult, ...]
    Ts: float
    time_unit: str
    states: Signals
    inputs: Signals
    perturbations: Signals
    outputs: Signals
    attrs: Mapping[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        object.__setattr__(self, "runs", tuple(self.runs))
        for i, run in enumerate(self.runs):
            T = run.steps
            for key in RUN_ARRAYS:
                a = getattr(run, key)
                rows = T + int(run.final_state) if key == "x" else T
                dim = SIGNAL_DIMS.get(key)
                shape = (rows, len(self.signals(dim).names)) if dim else (rows,)
                if a.shape != shape:
                    raise ValueError(
                        f"run {i} ({run.name!r}): {key} has shape {a.shape}, expected {shape}"
                    )

    @classmethod
    def from_spec(
        cls,
        runs: Sequence[RunResult],
        spec: PlantSpec,
        attrs: Mapping[str, Any] | None = None,
    ) -> Results:
        """The runs with the time axis, names and units of the spec they were run on.

        Parameters
        ----------
        runs : sequence of RunResult
            The runs, in order.
        spec : PlantSpec
            The plant spec of their design (``Design.spec``).
        attrs : mapping, optional
            Root attributes to carry (besides ``spec_name`` and ``spec_sha256``).

        Returns
        -------
        Results
        """
        discrete = spec.dynamics.kind == "discrete"
        return cls(
            runs=tuple(runs),
            Ts=1.0 if discrete else float(spec.dynamics.Ts),
            time_unit="sample" if discrete else spec.dynamics.time_unit,
            states=_signals(spec.states),
            inputs=_signals(spec.inputs),
            perturbations=_signals(spec.perturbations),
            outputs=_signals(spec.outputs),
            attrs={"spec_name": spec.name, "spec_sha256": spec.sha256, **(attrs or {})},
        )

    @property
    def unfinished(self) -> bool:
        """True for a runtime log read without a content digest because its writer never
        closed it (root attribute ``unfinished`` = 1): its content is unverified."""
        return bool(self.attrs.get("unfinished", 0))

    def signals(self, dim: str) -> Signals:
        """The names and units of a signal group.

        Parameters
        ----------
        dim : str
            ``"state"``, ``"input"``, ``"perturbation"`` or ``"output"`` (the values of
            :data:`SIGNAL_DIMS`).

        Returns
        -------
        Signals
        """
        groups = {
            "state": self.states,
            "input": self.inputs,
            "perturbation": self.perturbations,
            "output": self.outputs,
        }
        if dim not in groups:
            raise ValueError(f"unknown signal group {dim!r} (one of {', '.join(groups)})")
        return groups[dim]

    def time(self, run: int = 0) -> np.ndarray:
        """The time axis of a run: ``k * Ts`` for the rows of ``x`` (k = 0..T, or 0..T−1
        without the final state; the other arrays use its first T entries).

        Parameters
        ----------
        run : int
            Index of the run.

        Returns
        -------
        (T+1,) float, or (T,) without the final state
        """
        return np.arange(self.runs[run].x.shape[0]) * self.Ts

    def to_pandas(self, layout: str = "wide") -> pandas.DataFrame:
        """The runs as one pandas DataFrame (needs the ``export`` extra).

        Parameters
        ----------
        layout : str
            ``"wide"`` (default): one row per run and sample, index ``(run, time)``,
            columns ``scenario``, ``k``, ``x.<state>``, ``u.<input>``, ``w.<perturbation>``,
            ``y.<output>``, ``y_s.<output>``, ``y_t.<output>``, ``status`` (the SolveStatus
            name, categorical), ``solve_time``, ``iterations``; the row k = T holds x only.
            ``"long"``: one row per run, sample and signal value, columns ``run``,
            ``scenario``, ``k``, ``time``, ``quantity`` (x, u, w, y, y_s, y_t),
            ``variable`` (its name), ``unit``, ``value``.

        Returns
        -------
        pandas.DataFrame
            See :func:`rnmpct_cli.sim.export.to_pandas`.
        """
        from .export import to_pandas

        return to_pandas(self, layout)

    def to_xarray(self) -> xarray.Dataset:
        """The runs as one xarray Dataset (needs the ``export`` extra).

        Returns
        -------
        xarray.Dataset
            Dimensions ``run``, ``time`` (T+1), ``state``, ``input``, ``perturbation``,
            ``output`` with the names as coordinates; see
            :func:`rnmpct_cli.sim.export.to_xarray`.
        """
        from .export import to_xarray

        return to_xarray(self)


def _strings(values: Sequence[str]) -> np.ndarray:
    import h5py

    return np.array(list(values), dtype=h5py.string_dtype())


#: Row dtypes of the datasets of a run that are not signals.
_SCALAR_DTYPES = {"status": "i8", "solve_time": "f8", "iterations": "i8"}


def _write_root(
    h5: Any,
    header: Results,
    artifact_sha256: str,
    command_line: str | None,
    attrs: Mapping[str, Any] | None,
    file_kind: str,
    layout: RunLayout,
) -> None:
    """The root of a results file: its attributes and the name datasets (dimension scales).

    Shared by :func:`write_results` and :class:`RunWriter`'s files (the runtime log).
    ``unfinished`` is written 1 for a runtime log (set to 0 when it is closed), else 0.
    """
    root = {k: v for k, v in header.attrs.items() if k not in _OWN_ATTRS}
    root.update({k: v for k, v in (attrs or {}).items() if k not in _OWN_ATTRS})
    for k, v in root.items():
        h5.attrs[k] = v
    h5.attrs["artifact_sha256"] = str(artifact_sha256)
    h5.attrs["command_line"] = command_line if command_line is not None else shlex.join(sys.argv)
    h5.attrs["created"] = _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds")
    h5.attrs["schema_version"] = SCHEMA_VERSION
    h5.attrs["rnmpct_version"] = __version__
    h5.attrs["Ts"] = float(header.Ts)
    h5.attrs["time_unit"] = header.time_unit
    h5.attrs["conventions"] = CONVENTIONS
    h5.attrs["file_kind"] = file_kind
    h5.attrs["layout"] = layout.value
    h5.attrs["unfinished"] = int(file_kind == "runtime_log")
    for dim in ("state", "input", "perturbation", "output"):
        sig = header.signals(dim)
        d = h5.create_dataset(dim, data=_strings(sig.names))
        d.attrs["units"] = _strings(sig.units)
        d.make_scale(dim)
    h5.create_group("runs")


def _write_run(
    h5: Any,
    name: str,
    arrays: Mapping[str, np.ndarray],
    Ts: float,
    time_unit: str,
) -> Any:
    """The group ``/runs/000`` of the groups layout (:class:`RunWriter`): the datasets of
    :data:`RUN_ARRAYS` with the time axes ``time`` (one entry per row of ``x``) and
    ``step_time`` (T) as dimension scales, the names attached to axis 1, the status flags,
    attributes ``name``, ``steps`` and ``final_state`` (0); every dataset chunked with an
    unlimited axis 0 (the runtime log appends to them). Returns the group."""
    g = h5["runs"].create_group("000")
    g.attrs["name"] = name
    g.attrs["steps"] = int(arrays["u"].shape[0])
    g.attrs["final_state"] = 0

    def dataset(key: str, data: np.ndarray) -> Any:
        rows = 64 if data.ndim == 2 else 256
        chunks = (rows, *(max(w, 1) for w in data.shape[1:]))
        return g.create_dataset(key, data=data, maxshape=(None, *data.shape[1:]), chunks=chunks)

    rows_x = arrays["x"].shape[0]
    time = dataset("time", np.arange(rows_x) * float(Ts))
    step_time = dataset("step_time", np.arange(arrays["u"].shape[0]) * float(Ts))
    for t, what in ((time, "k*Ts, one per row of x"), (step_time, "k*Ts, k = 0..T-1")):
        t.attrs["units"] = time_unit
        t.attrs["long_name"] = what
    time.make_scale("time")
    step_time.make_scale("step_time")
    for key in RUN_ARRAYS:
        d = dataset(key, arrays[key])
        d.dims[0].attach_scale(time if key == "x" else step_time)
        if key in SIGNAL_DIMS:
            d.dims[1].attach_scale(h5[SIGNAL_DIMS[key]])
    g["status"].attrs["flag_values"] = np.array([int(s) for s in SolveStatus])
    g["status"].attrs["flag_meanings"] = " ".join(s.name for s in SolveStatus)
    g["solve_time"].attrs["units"] = "s"
    return g


def _pad_value(dtype: np.dtype) -> float | int:
    """The padding of the stacked layout for a dataset of ``dtype``."""
    return np.nan if np.dtype(dtype).kind == "f" else INT_PADDING


def _stacked(runs: Sequence[RunResult], key: str, width: int | None) -> np.ndarray:
    """``(R, rows, width)`` (or ``(R, rows)``) array of one variable of every run, rows past
    a run's own padded (:func:`_pad_value`); ``rows`` is the longest run's."""
    extra = int(key == "x")  # x has T+1 rows (write_results writes whole runs only)
    rows = max((r.steps for r in runs), default=0) + extra
    dtype = np.dtype(_SCALAR_DTYPES.get(key, "f8"))
    shape = (len(runs), rows) if width is None else (len(runs), rows, width)
    out = np.full(shape, _pad_value(dtype), dtype=dtype)
    for i, r in enumerate(runs):
        out[i, : r.steps + extra] = getattr(r, key)
    return out


def _write_stacked(h5: Any, results: Results) -> None:
    """The runs of :func:`write_results` in the stacked layout (:attr:`RunLayout.STACKED`):
    in ``/runs``, the run axis ``run`` (0..R−1) with ``name`` and ``steps`` on it, the
    time axes ``time`` (T_max+1) and ``step_time`` (T_max) and one dataset per variable of
    :data:`RUN_ARRAYS` (R, rows, columns), every axis with its dimension scale."""
    runs = results.runs
    g = h5["runs"]
    g.attrs["padding"] = (
        "rows past a run's steps (past steps+1 in x) hold NaN in float datasets and "
        f"{INT_PADDING} in status and iterations"
    )
    T = max((r.steps for r in runs), default=0)
    run = g.create_dataset("run", data=np.arange(len(runs), dtype=np.int64))
    run.attrs["long_name"] = "index of the run, in scenario order"
    run.make_scale("run")
    names = g.create_dataset("name", data=_strings([r.name for r in runs]))
    steps = g.create_dataset("steps", data=np.array([r.steps for r in runs], dtype=np.int64))
    steps.attrs["long_name"] = "T of each run (x has T+1 rows)"
    for d in (names, steps):
        d.dims[0].attach_scale(run)
    time = g.create_dataset("time", data=np.arange(T + 1) * float(results.Ts))
    step_time = g.create_dataset("step_time", data=np.arange(T) * float(results.Ts))
    for t, what in ((time, "k*Ts, one per row of x"), (step_time, "k*Ts, k = 0..T-1")):
        t.attrs["units"] = results.time_unit
        t.attrs["long_name"] = what
    time.make_scale("time")
    step_time.make_scale("step_time")
    for key in RUN_ARRAYS:
        dim = SIGNAL_DIMS.get(key)
        width = len(results.signals(dim).names) if dim else None
        d = g.create_dataset(key, data=_stacked(runs, key, width))
        d.dims[0].attach_scale(run)
        d.dims[1].attach_scale(time if key == "x" else step_time)
        if dim:
            d.dims[2].attach_scale(h5[dim])
    g["status"].attrs["flag_values"] = np.array([int(s) for s in SolveStatus])
    g["status"].attrs["flag_meanings"] = " ".join(s.name for s in SolveStatus)
    g["solve_time"].attrs["units"] = "s"


def _stamp(h5: Any, path: Path) -> None:
    """Mark a file finished and stamp its content digest (last, after everything else)."""
    h5.attrs["unfinished"] = 0
    try:
        write_digest(h5, MAX_BYTES, MAX_OBJECTS)
    except IntegrityError as exc:
        raise ResultsError(f"{path}: cannot stamp the content digest: {exc}") from None


class RunWriter:
    """A results file with one run, written in place one sample at a time.

    The layout is the groups layout (:attr:`RunLayout.GROUPS`: root attributes and name
    scales as :func:`write_results` writes them, the run in ``/runs/000``) with root
    attributes ``file_kind = "runtime_log"`` and ``unfinished = 1`` until
    :meth:`close` stamps the content digest; every dataset of the run is chunked with an
    unlimited first axis. ``x`` gets one row per :meth:`append` (so T rows and
    ``final_state = 0``) until :meth:`append_final_state`. Nothing is flushed here: the
    owner flushes (:meth:`flush`) when a sample is complete.

    Parameters
    ----------
    path : path-like
        The file (created anew; its folder is created).
    header : Results
        Time axis, names, units and root attributes (``Results.from_spec((), spec)``).
    artifact_sha256 : str
        SHA-256 of the design artifact.
    command_line : str, optional
        The command that made the run (default: this process's argv).
    name : str
        The run's label (attribute ``name`` of ``/runs/000``).
    attrs : mapping, optional
        Further root attributes.
    extra : mapping, optional
        Further per-sample datasets of the run: name -> numpy dtype (one value a sample).
    """

    def __init__(
        self,
        path: str | os.PathLike[str],
        header: Results,
        artifact_sha256: str,
        command_line: str | None = None,
        name: str = "",
        attrs: Mapping[str, Any] | None = None,
        extra: Mapping[str, str] | None = None,
    ) -> None:
        import h5py

        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self.h5 = h5py.File(self.path, "w")
        """The open file (for the owner's own root attributes)."""
        _write_root(
            self.h5, header, artifact_sha256, command_line, attrs, "runtime_log", RunLayout.GROUPS
        )
        widths = {k: len(header.signals(d).names) for k, d in SIGNAL_DIMS.items()}
        empty = {k: np.zeros((0, w)) for k, w in widths.items()}
        empty.update({k: np.zeros(0, dtype=dt) for k, dt in _SCALAR_DTYPES.items()})
        self.group = _write_run(self.h5, name, empty, header.Ts, header.time_unit)
        """The group ``/runs/000``."""
        for key, dtype in (extra or {}).items():
            self.group.create_dataset(key, shape=(0,), maxshape=(None,), chunks=(256,), dtype=dtype)
        self.extra = tuple(extra or ())
        self.Ts = float(header.Ts)
        self.steps = 0
        """Samples appended so far (T)."""

    def _append(self, key: str, row: Any) -> None:
        ds = self.group[key]
        k = ds.shape[0]
        ds.resize(k + 1, axis=0)
        ds[k] = row

    def append(
        self,
        *,
        x: np.ndarray,
        u: np.ndarray,
        y: np.ndarray,
        y_s: np.ndarray,
        y_t: np.ndarray,
        w: np.ndarray,
        status: int,
        solve_time: float,
        iterations: int,
        extra: Mapping[str, Any] | None = None,
    ) -> None:
        """Append sample k = T: one row to every dataset of the run (``x[k]`` included).

        Parameters
        ----------
        x : (n,) state at sample k.
        u : (m,) applied input.
        y : (p,) output.
        y_s : (p,) artificial steady output of the applied plan.
        y_t : (p,) target.
        w : (r,) perturbation (NaN when unknown).
        status : ``SolveStatus`` code.
        solve_time : seconds in the solver.
        iterations : solver iterations.
        extra : mapping, optional
            A value for each dataset named in the constructor's ``extra``.
        """
        if self.group["x"].shape[0] != self.steps:
            raise ResultsError(f"{self.path}: the final state is written: no more samples")
        values = extra or {}
        missing = set(self.extra) - set(values)
        if missing:
            raise ValueError(f"append: no value for {', '.join(sorted(missing))}")
        k = self.steps
        for key, val in (("x", x), ("u", u), ("y", y), ("y_s", y_s), ("y_t", y_t), ("w", w)):
            self._append(key, np.asarray(val, dtype=float).reshape(-1))
        for key, val in (("status", status), ("solve_time", solve_time),
                         ("iterations", iterations)):  # fmt: skip
            self._append(key, val)
        self._append("time", k * self.Ts)
        self._append("step_time", k * self.Ts)
        for key in self.extra:
            self._append(key, values[key])
        self.steps = k + 1
        self.group.attrs["steps"] = self.steps

    def append_final_state(self, x: np.ndarray) -> bool:
        """Append the state after the last input (``x`` gets T+1 rows, ``final_state`` 1).

        Parameters
        ----------
        x : (n,) the state.

        Returns
        -------
        bool
            False when it was written already (nothing changes).
        """
        if self.group["x"].shape[0] != self.steps:
            return False
        self._append("x", np.asarray(x, dtype=float).reshape(-1))
        self._append("time", self.steps * self.Ts)
        self.group.attrs["final_state"] = 1
        return True

    def flush(self) -> None:
        """Write what is buffered to the file (a crash after this loses nothing of it)."""
        self.h5.flush()

    @property
    def closed(self) -> bool:
        """The file is closed."""
        return not self.h5.id.valid

    def close(self) -> None:
        """Stamp the content digest (``unfinished`` = 0) and close the file (idempotent)."""
        if self.closed:
            return
        try:
            _stamp(self.h5, self.path)
            self.h5.flush()
        finally:
            self.h5.close()


def write_results(
    path: str | os.PathLike[str],
    results: Results,
    artifact_sha256: str,
    command_line: str | None = None,
    attrs: dict[str, Any] | None = None,
) -> Path:
    """Write runs to an HDF5 file atomically (:func:`~rnmpct_cli.io.atomic.atomic_path`;
    the file gets the mode of a new file, ``0o666 & ~umask``), stamped with its content
    digest (:func:`~rnmpct_cli.io.digest.write_digest`).

    Schema (``schema_version`` 3, ``docs/results.md``): root attributes ``artifact_sha256``,
    ``command_line`` (default: this process's argv), ``created`` (ISO 8601 UTC),
    ``schema_version``, ``rnmpct_version``, ``Ts``, ``time_unit``, ``conventions``,
    ``file_kind`` (``"results"``), ``layout`` (``"stacked"``), ``unfinished`` (0), plus
    ``results.attrs`` (``spec_name``, ``spec_sha256``) and ``attrs``, and last
    ``content_sha256`` and ``content_manifest``; root dimension scales ``state``,
    ``input``, ``perturbation``, ``output`` (the names; attribute ``units``); in ``/runs``
    the dimension scales ``run`` (R), ``time`` (T_max+1) and ``step_time`` (T_max), the
    datasets ``name`` and ``steps`` (R,) and one dataset per variable with the run axis
    first: ``x`` (R, T_max+1, n), ``u``, ``y``, ``y_s``, ``y_t``, ``w`` (R, T_max, ·),
    ``status``, ``solve_time``, ``iterations`` (R, T_max); rows past a run's own T (T+1
    in ``x``) hold NaN, or :data:`INT_PADDING` in the integer datasets. A few large
    datasets instead of a group per run: the write and the digest walk touch about 20
    objects whatever the number of runs.

    Parameters
    ----------
    path : path-like
        The file (its folder is created).
    results : Results
        The runs with their time axis, names and units (:meth:`Results.from_spec`).
    artifact_sha256 : str
        SHA-256 of the design artifact the runs used.
    command_line : str, optional
        The command that made the runs (default: this process's argv).
    attrs : dict, optional
        Further root attributes.

    Returns
    -------
    Path
        ``path``.

    Raises
    ------
    ValueError
        A run without its final state (only :class:`RunWriter`'s runtime log holds one).
    """
    import h5py

    if not isinstance(results, Results):
        raise TypeError(
            "write_results takes a Results: Results.from_spec(runs, design.spec) gives the "
            "runs their time axis, names and units"
        )
    for i, res in enumerate(results.runs):
        if not res.final_state:
            raise ValueError(
                f"run {i} ({res.name!r}) has no final state: only a runtime log (RunWriter) "
                "records one"
            )
    path = Path(path)
    with atomic_path(path) as tmp:
        with h5py.File(tmp, "w") as h5:
            _write_root(
                h5, results, artifact_sha256, command_line, attrs, "results", RunLayout.STACKED
            )
            _write_stacked(h5, results)
            _stamp(h5, path)
            h5.flush()
        with open(tmp, "rb") as fh:
            os.fsync(fh.fileno())
    return path


def _check_content(h5: Any, path: Path, attrs: Mapping[str, Any]) -> str:
    """The rule of ``docs/results.md``: a file with a digest must match it; a file without
    one is read only as an unfinished runtime log (``file_kind`` ``runtime_log`` and
    ``unfinished`` 1). Returns ``content_check``: ``"ok"`` or ``"unfinished"``."""
    unfinished = attrs.get("unfinished")
    flag = isinstance(unfinished, int | np.integer) and not isinstance(unfinished, bool)
    kind = attrs.get("file_kind")
    stamped = DIGEST_ATTR in h5.attrs
    if not stamped and kind == "runtime_log" and flag and unfinished == 1:
        return "unfinished"
    try:
        check_digest(h5, MAX_BYTES, MAX_OBJECTS)
    except IntegrityError as exc:
        rerun = "" if stamped or kind == "runtime_log" else ": run `rnmpct simulate` again"
        raise ResultsError(f"{path}: {exc}{rerun}") from None
    # what the digest covers is what our writers wrote; anything else is not ours
    if kind not in FILE_KINDS:
        raise ResultsError(f"{path}: root attribute 'file_kind': expected one of {FILE_KINDS}")
    if not flag or unfinished != 0:
        raise ResultsError(
            f"{path}: root attribute 'unfinished' is {unfinished!r} in a stamped file"
        )
    return "ok"


def _layout_of(attrs: Mapping[str, Any], version: int) -> RunLayout:
    """The layout of a file of ``version``: its root attribute ``layout`` (version 3), the
    groups layout for version 2 (which has none)."""
    if version == 2:
        return RunLayout.GROUPS
    value = attrs.get("layout")
    try:
        return RunLayout(value)
    except ValueError:
        raise ValueError(
            f"root attribute 'layout' is {value!r}, not one of "
            f"{', '.join(v.value for v in RunLayout)}"
        ) from None


def _read_groups(h5: Any, file_kind: str) -> list[RunResult]:
    """The runs of the groups layout: one group ``/runs/NNN`` per run, in name order."""
    out = []
    for key in sorted(h5["runs"].keys()):
        g = h5["runs"][key]
        data = {k: np.asarray(g[k][()]) for k in RUN_ARRAYS}
        final = g.attrs["final_state"]
        if final not in (0, 1):
            raise ValueError(f"run {key}: attribute final_state is {final!r}, not 0 or 1")
        if file_kind != "runtime_log" and final == 0:
            raise ValueError(f"run {key}: without its final state in a simulated file")
        if int(g.attrs["steps"]) != data["u"].shape[0]:
            raise ValueError(f"run {key}: attribute steps differs from the rows of u")
        out.append(RunResult(**data, name=str(g.attrs.get("name", "")), final_state=bool(final)))
    return out


def _read_stacked(h5: Any) -> list[RunResult]:
    """The runs of the stacked layout: each run's rows of the datasets of ``/runs``
    (views of one array per variable, the padding past its ``steps`` left out)."""
    g = h5["runs"]
    steps = np.asarray(g["steps"][()])
    names = g["name"].asstr()[()]
    if steps.ndim != 1 or steps.dtype.kind not in "iu" or names.shape != steps.shape:
        raise ValueError("/runs/steps and /runs/name: expected one integer and one name per run")
    R = steps.shape[0]
    data = {k: np.asarray(g[k][()]) for k in RUN_ARRAYS}
    T = data["u"].shape[1] if data["u"].ndim == 3 else -1
    for key, a in data.items():
        ndim = 3 if key in SIGNAL_DIMS else 2
        rows = T + 1 if key == "x" else T
        if a.ndim != ndim or a.shape[:2] != (R, rows):
            raise ValueError(f"/runs/{key} has shape {a.shape}: expected {R} runs of {rows} rows")
    if R and (steps.min() < 0 or steps.max() > T):
        raise ValueError(f"/runs/steps: a run of {int(steps.max())} samples in {T} rows")
    return [
        RunResult(
            **{k: a[i, : int(steps[i]) + (k == "x")] for k, a in data.items()},
            name=str(names[i]),
            final_state=True,
        )
        for i in range(R)
    ]


def read_results(path: str | os.PathLike[str]) -> Results:
    """Read a file of :func:`write_results` (or the sample log of ``rnmpct run``).

    Its content digest must match (a file modified after it was written is refused). A
    file without a digest is read only when it is a runtime log whose writer never closed
    it (root attributes ``file_kind`` ``"runtime_log"`` and ``unfinished`` 1): then
    ``Results.attrs["content_check"]`` is ``"unfinished"`` (:attr:`Results.unfinished`),
    else ``"ok"``. Both layouts are read (:class:`RunLayout`: the stacked one of
    :func:`write_results`, the groups one of :class:`RunWriter` and of every file of
    schema version 2).

    Parameters
    ----------
    path : path-like
        The file; its ``schema_version`` must be one of :data:`READABLE_VERSIONS`.

    Returns
    -------
    Results
        The runs in order, their time axis, names and units, and the root attributes
        (without ``content_manifest``).

    Raises
    ------
    ResultsError
        A missing file, not a results file, another schema version, a missing or
        mismatching content digest, or datasets of the wrong shape (one line).
    """
    import h5py

    path = Path(path)
    if not path.is_file():
        raise ResultsError(f"{path}: no such results file")
    try:
        h5 = h5py.File(path, "r")
    except OSError:
        raise ResultsError(f"{path}: not an HDF5 file") from None
    with h5:
        if "runs" not in h5 or "schema_version" not in h5.attrs:
            raise ResultsError(f"{path}: not a results file of rnmpct simulate")
        attrs = {
            k: (v.item() if isinstance(v, np.generic) else v)
            for k, v in h5.attrs.items()
            if k != MANIFEST_ATTR
        }
        version = int(attrs["schema_version"])
        if version not in READABLE_VERSIONS:
            older = "an older" if version < min(READABLE_VERSIONS) else "a newer"
            readable = " and ".join(str(v) for v in READABLE_VERSIONS)
            raise ResultsError(
                f"{path}: results schema version {version} (written by {older} rnmpct); this "
                f"rnmpct reads versions {readable}: run `rnmpct simulate` again"
            )
        attrs["content_check"] = _check_content(h5, path, attrs)
        try:
            sig = {
                dim: Signals(
                    tuple(h5[dim].asstr()[()].tolist()),
                    tuple(h5[dim].attrs["units"].astype(str).tolist()),
                )
                for dim in ("state", "input", "perturbation", "output")
            }
            if _layout_of(attrs, version) is RunLayout.STACKED:
                if attrs["file_kind"] != "results":
                    raise ValueError("a stacked layout in a runtime log")
                out = _read_stacked(h5)
            else:
                out = _read_groups(h5, attrs["file_kind"])
            return Results(
                runs=tuple(out),
                Ts=float(attrs["Ts"]),
                time_unit=str(attrs["time_unit"]),
                states=sig["state"],
                inputs=sig["input"],
                perturbations=sig["perturbation"],
                outputs=sig["output"],
                attrs=attrs,
            )
        except (KeyError, ValueError, TypeError, AttributeError) as exc:
            what = exc.args[0] if isinstance(exc, KeyError) and exc.args else exc
            raise ResultsError(f"{path}: malformed results file: {what}") from None


__all__ = [
    "CONVENTIONS",
    "FILE_KINDS",
    "INT_PADDING",
    "MAX_BYTES",
    "MAX_OBJECTS",
    "READABLE_VERSIONS",
    "RUN_ARRAYS",
    "SCHEMA_VERSION",
    "SIGNAL_DIMS",
    "Results",
    "RunLayout",
    "RunResult",
    "RunWriter",
    "Signals",
    "read_results",
    "runs_identical",
    "status_counts",
    "summaries",
    "summary",
    "write_results",
]
