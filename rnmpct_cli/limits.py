"""Resource limits known up front: the maximum of every size option, and memory estimates.

Every option that sizes the work (a grid, a sample count, a number of integrator steps, a
horizon, a number of tries, of simulated samples, runs or workers) has a documented maximum
in :data:`LIMITS` (``docs/limits.md`` is :func:`limits_reference`); the spec validator and
the command line refuse a value above it. Below the maxima, the memory a request needs is
estimated before any work (:func:`design_memory`, :func:`simulate_memory`, pure functions of
the sizes) and refused by :func:`check_memory` when it exceeds the machine's memory or a
``--max-memory`` budget, with the estimate in the message.

The estimates are upper bounds of the numpy arrays the dominant step allocates (checked
against measured allocations, within a factor 3 above them), plus a fixed allowance for the
interpreter, CasADi and the solvers (:data:`BASE_BYTES`).
"""

from __future__ import annotations

import math
import os
import re
from dataclasses import dataclass
from typing import TYPE_CHECKING

from .errors import ResourceError

if TYPE_CHECKING:  # pragma: no cover
    from .model.spec import PlantSpec


@dataclass(frozen=True)
class Limit:
    """The maximum of one size option.

    Attributes
    ----------
    name : str
        The spec field (dotted, as in ``docs/spec.md``) or the command-line option
        (``"simulate --steps"``).
    maximum : int
        The largest value accepted.
    why : str
        What a larger value would cost (the reason for the bound).
    """

    name: str
    maximum: int
    why: str


_BIG_SEED = 2**63 - 1

LIMITS: tuple[Limit, ...] = (
    Limit("mpc.horizon", 200, "one OCP of N_p stages per sample; tubes and Z_pi(j) per step"),
    Limit("design.max_horizon", 200, "bound on N_p when a retry lengthens the horizon"),
    Limit("design.max_tries", 50, "each try re-runs the design steps"),
    Limit("dynamics.substeps", 1000, "the discretised map's expression graph grows with it"),
    Limit("design.lipschitz.grid", 1000, "per axis; the grid is cut to at most 1e6 points"),
    Limit("design.lipschitz.random", 50_000_000, "n (n+m+r) Jacobian values per sample"),
    Limit("design.lipschitz.local_starts", 100, "n (n+m+r) local maximisations per start"),
    Limit("design.lipschitz.seed", _BIG_SEED, "a 63-bit seed"),
    Limit("design.lipschitz.max_boxes", 10**9, "boxes of the certified branch and bound"),
    Limit("design.terminal.lmi_grid", 51, "lmi_grid^p linearisations, two LMIs each"),
    Limit("design.terminal.check_grid", 1001, "check_grid^p residual evaluations"),
    Limit("design.terminal.rho_samples", 10_000_000, "rejection sampling of Y_t"),
    Limit("design.setpoints.grid", 4001, "grid^p steady states (p <= 2)"),
    Limit("scenario.setpoints[].steps", 10_000_000, "one OCP solve per sample"),
    Limit("design tubes --horizon", 200, "as mpc.horizon"),
    Limit("design all --max-tries", 50, "as design.max_tries"),
    Limit("design diagnose --attempts", 1000, "one design per attempt"),
    Limit("verify --max-boxes", 10**9, "boxes of each branch and bound"),
    Limit("simulate --steps", 10_000_000, "one OCP solve per sample and run"),
    Limit("simulate --w-random", 100_000, "one run each"),
    Limit("simulate --w-vertices", 100_000, "one run each"),
    Limit("simulate runs", 100_000, "runs of one sweep: --w, 10^r of --w-grid, the others"),
    Limit("simulate samples", 100_000_000, "runs x steps: OCP solves of one sweep"),
    Limit("simulate --workers", 256, "one process (and one controller) each"),
    Limit("simulate --seed", _BIG_SEED, "a 63-bit seed"),
)
"""Every size option's maximum (see :class:`Limit`)."""

_BY_NAME = {lim.name: lim for lim in LIMITS}

MAX_BOUND = 1e150
"""Largest magnitude of a bound of X, U or W (and of a weight's entry): beyond it the widths,
products and squares of the design overflow (rescale the variable instead)."""

BASE_BYTES = 300 * 2**20
"""Fixed allowance (bytes) for the interpreter, numpy, CasADi and the solvers."""


def limit(name: str) -> int:
    """The maximum of the size option ``name``.

    Parameters
    ----------
    name : str
        A :attr:`Limit.name` of :data:`LIMITS`.

    Returns
    -------
    int

    Raises
    ------
    KeyError
        When ``name`` is not in :data:`LIMITS` (a bug, not a user error).
    """
    return _BY_NAME[name].maximum


def spec_limit(path: str) -> Limit | None:
    """The limit of the spec field at schema ``path`` (``[]`` for list items), if any.

    Parameters
    ----------
    path : str
        A dotted spec path, e.g. ``"design.lipschitz.grid"``.

    Returns
    -------
    Limit or None
    """
    return _BY_NAME.get(path)


def check_count(name: str, value: int, minimum: int = 0) -> int:
    """Refuse a size option outside ``[minimum, limit(name)]``.

    Parameters
    ----------
    name : str
        A :attr:`Limit.name` of :data:`LIMITS`; it names the option in the message.
    value : int
        The requested value.
    minimum : int
        The smallest value accepted.

    Returns
    -------
    int
        ``value``.

    Raises
    ------
    ResourceError
        When ``value`` is below ``minimum`` or above the maximum.
    """
    top = limit(name)
    if value < minimum:
        raise ResourceError(f"{name}: must be >= {minimum}, got {value}")
    if value > top:
        raise ResourceError(f"{name}: at most {top} ({_BY_NAME[name].why}), got {value}")
    return value


def limits_reference() -> str:
    """The table of :data:`LIMITS` as Markdown (the text of ``docs/limits.md``).

    Returns
    -------
    str
        One row per limit: option, maximum, reason.
    """
    lines = [
        "# Resource limits",
        "",
        "The maximum of every size option, generated from `rnmpct_cli/limits.py` (`LIMITS`,",
        "rendered by `limits_reference()`); a test keeps this file equal to it. A larger",
        "value is refused (exit code 2) before any work. Below these maxima, `rnmpct design`",
        "and `rnmpct simulate` estimate the memory of the request and refuse it, with the",
        "estimate in the message, when it exceeds the machine's physical memory or the",
        "`--max-memory` budget (e.g. `--max-memory 2G`). The bounds of X, U and W are at",
        f"most {MAX_BOUND:g} in magnitude (rescale a variable beyond it).",
        "",
        "| option | maximum | why |",
        "|---|---|---|",
    ]
    for lim in LIMITS:
        lines.append(f"| `{lim.name}` | {lim.maximum:_} | {lim.why} |")
    return "\n".join(lines) + "\n"


# ------------------------------------------------------------------ memory estimates


@dataclass(frozen=True)
class MemoryEstimate:
    """An upper estimate of the memory a request needs.

    Attributes
    ----------
    bytes : int
        The estimate, :data:`BASE_BYTES` included.
    what : str
        The dominant term, for the message (e.g. ``"Lipschitz samples: ..."``).
    option : str
        The option that sizes the dominant term (what to lower).
    """

    bytes: int
    what: str
    option: str


def lipschitz_sample_points(d: int, grid: int, n_random: int, max_vertices: int = 4096) -> int:
    """The number of sample points of the sampled Lipschitz step (vertices, grid, random).

    Mirrors ``rnmpct_cli.design.lipschitz.sample_points``: all 2^d vertices up to
    ``max_vertices``, the grid reduced until it has at most 10^6 points, the random points.

    Parameters
    ----------
    d : int
        Dimension of the box X x V x W, n + m + r.
    grid : int
        ``design.lipschitz.grid``.
    n_random : int
        ``design.lipschitz.random``.
    max_vertices : int
        The vertex cap.

    Returns
    -------
    int
    """
    vertices = 2**d if d <= math.log2(max_vertices) else max_vertices
    g = grid
    if d * math.log(max(g, 1)) > math.log(1_000_000):  # g^d > 1e6: the largest g that fits
        g = max(2, math.floor(1_000_000 ** (1 / d) * (1 + 1e-12)))
        while g > 2 and g**d > 1_000_000:
            g -= 1
    return vertices + g**d + n_random


def tape_rows(n: int, substeps: int) -> int:
    """An upper estimate of the work rows of the point tape of the Jacobian blocks.

    The tape of ``d f / d (x, v, w)`` grows linearly with the integrator steps; measured:
    14 rows per step and state (chemostat), 8 (four-tank); allowed: ``32 n substeps + 64``.

    Parameters
    ----------
    n : int
        Number of states.
    substeps : int
        ``dynamics.substeps`` (1 for discrete dynamics).

    Returns
    -------
    int
    """
    return 32 * n * substeps + 64


def lipschitz_sample_bytes(d: int, k_out: int, n_points: int, work_rows: int) -> int:
    """Peak bytes of the arrays of the sampled Lipschitz step.

    The largest of its phases: the random draw and the concatenation of the points
    (about 3 N d doubles at once); the evaluation, the points ``Z`` (N, d) and the values
    (K_out, N) beside the evaluation's work (``work_rows`` rows of a chunk of 16 384 points
    on the point tape, or the buffers of 100 000-point chunks of a mapped CasADi function);
    then the values beside a boolean mask of their shape. Plus 1 MiB of small temporaries.

    Parameters
    ----------
    d : int
        Dimension of the sample points, n + m + r.
    k_out : int
        Values per point, n (n + m + r) Jacobian entries.
    n_points : int
        N, :func:`lipschitz_sample_points`.
    work_rows : int
        Work rows of the evaluation (:func:`tape_rows`).

    Returns
    -------
    int
    """
    tape = 8 * (work_rows + d) * min(n_points, 16_384)
    work = max(tape, 16 * min(n_points, 100_000) * (d + k_out))
    arrays = 8 * n_points * (d + k_out)
    return 2**20 + max(24 * n_points * d, arrays + work, arrays + n_points * k_out)


def grid_bytes(n_points: int, per_point: int) -> int:
    """Bytes of ``n_points`` points of ``per_point`` doubles each, with a copy.

    Parameters
    ----------
    n_points : int
        Points of the grid or sample.
    per_point : int
        Doubles kept per point.

    Returns
    -------
    int
    """
    return 2 * 8 * n_points * per_point


def design_memory(spec: PlantSpec) -> MemoryEstimate:
    """The memory the design of ``spec`` needs (its largest step), estimated up front.

    Parameters
    ----------
    spec : PlantSpec
        The validated spec.

    Returns
    -------
    MemoryEstimate
    """
    n, m, r, p = spec.n, spec.m, spec.r, spec.p
    d = n + m + r
    lo, te, so = spec.design.lipschitz, spec.design.terminal, spec.design.setpoints
    n_lip = lipschitz_sample_points(d, lo.grid, lo.random)
    k_sp = so.grid if p <= 2 else max(5, round(200_000 ** (1 / p)))
    terms = [
        (
            lipschitz_sample_bytes(d, n * d, n_lip, tape_rows(n, spec.dynamics.substeps)),
            f"Lipschitz samples: {n_lip} points x {n * d + d} values",
            "design.lipschitz.random / grid",
        ),
        (
            grid_bytes(te.check_grid**p, n * (n + m + r) + n + m),
            f"LMI check grid: {te.check_grid**p} points x {n * d + n + m} values",
            "design.terminal.check_grid",
        ),
        (
            grid_bytes(te.lmi_grid**p, 64 * (n + m) ** 2),
            f"LMI linearisations: {te.lmi_grid**p} points",
            "design.terminal.lmi_grid",
        ),
        (
            grid_bytes(k_sp**p, 4 * (n + m + p)),
            f"setpoint grid: {k_sp**p} points x {4 * (n + m + p)} values",
            "design.setpoints.grid",
        ),
        (
            grid_bytes(te.rho_samples, 4 * (n + m + p)),
            f"level samples: {te.rho_samples} points x {4 * (n + m + p)} values",
            "design.terminal.rho_samples",
        ),
    ]
    size, what, option = max(terms, key=lambda t: t[0])
    return MemoryEstimate(BASE_BYTES + size, what, option)


def run_bytes(steps: int, n: int, m: int, p: int, r: int) -> int:
    """Bytes of one recorded closed-loop run of ``steps`` samples and its scenario.

    The run's arrays (x (T+1, n), u (T, m), y, y_s, y_t (T, p), w (T, r), status,
    solve_time, iterations (T,)) and the scenario's targets and perturbations (T, p + r),
    each twice (the list the loop appends to, and the final array).

    Parameters
    ----------
    steps : int
        T, samples of the run.
    n, m, p, r : int
        Numbers of states, inputs, outputs, perturbations.

    Returns
    -------
    int
    """
    return 2 * 8 * (steps + 1) * (n + m + 3 * p + r + 3 + p + r)


def simulate_memory(spec: PlantSpec, n_runs: int, steps: int, workers: int) -> MemoryEstimate:
    """The memory of ``rnmpct simulate``: every run kept until written, and the workers.

    Parameters
    ----------
    spec : PlantSpec
        The spec of the artifact.
    n_runs : int
        Runs of the sweep.
    steps : int
        Samples per run.
    workers : int
        Local worker processes (each a controller: :data:`BASE_BYTES`).

    Returns
    -------
    MemoryEstimate
    """
    runs = 2 * n_runs * run_bytes(steps, spec.n, spec.m, spec.p, spec.r)  # + the results file
    procs = max(0, workers - 1) * BASE_BYTES if workers > 1 else 0
    if runs >= procs:
        what, option = f"{n_runs} run(s) of {steps} samples", "--steps / the sweep size"
    else:
        what, option = f"{workers} worker processes", "--workers"
    return MemoryEstimate(BASE_BYTES + runs + procs, what, option)


def machine_memory() -> int | None:
    """The machine's physical memory in bytes (psutil if installed, else ``sysconf``);
    None where neither tells it.

    Returns
    -------
    int or None
    """
    try:
        import psutil

        return int(psutil.virtual_memory().total)
    except ImportError:
        pass
    try:
        return int(os.sysconf("SC_PAGE_SIZE")) * int(os.sysconf("SC_PHYS_PAGES"))
    except (AttributeError, ValueError, OSError):
        return None


_UNITS = {"": 1, "k": 2**10, "m": 2**20, "g": 2**30, "t": 2**40}


def parse_size(text: str, option: str = "--max-memory") -> int:
    """A size in bytes from ``"2G"``, ``"512M"``, ``"1.5GiB"``, ``"800k"`` or ``"1000000"``.

    Parameters
    ----------
    text : str
        A number with an optional unit k, M, G, T (powers of 1024; ``B``, ``iB`` allowed).
    option : str
        Names the option in the message.

    Returns
    -------
    int
        Bytes, >= 1.

    Raises
    ------
    ResourceError
        When ``text`` is not such a size.
    """
    match = re.fullmatch(r"\s*([0-9]+(?:\.[0-9]*)?)\s*([kKmMgGtT]?)(?:i?[bB])?\s*", text)
    if match is None:
        raise ResourceError(f"{option}: expected a size such as 2G or 512M, got {text!r}")
    value = float(match.group(1)) * _UNITS[match.group(2).lower()]
    if not 1 <= value < 2**63:
        raise ResourceError(f"{option}: expected a size of at least 1 byte, got {text!r}")
    return int(value)


def _gib(n_bytes: int) -> str:
    return f"{n_bytes / 2**30:.3g} GiB"


def check_memory(estimate: MemoryEstimate, max_memory: int | None = None) -> None:
    """Refuse a request whose estimate exceeds ``max_memory`` or the machine's memory.

    Parameters
    ----------
    estimate : MemoryEstimate
        From :func:`design_memory` or :func:`simulate_memory`.
    max_memory : int or None
        A budget in bytes (``--max-memory``); None: the machine's memory only.

    Raises
    ------
    ResourceError
        Naming the estimate, its dominant term, the bound it exceeds and what to lower.
    """
    bounds = []
    if max_memory is not None:
        bounds.append((max_memory, "the --max-memory budget"))
    machine = machine_memory()
    if machine is not None:
        bounds.append((machine, "the machine's memory"))
    for bound, name in bounds:
        if estimate.bytes > bound:
            raise ResourceError(
                f"needs about {_gib(estimate.bytes)} ({estimate.what}), above {name} "
                f"({_gib(bound)}): lower {estimate.option}"
            )


__all__ = [
    "BASE_BYTES",
    "LIMITS",
    "MAX_BOUND",
    "Limit",
    "MemoryEstimate",
    "check_count",
    "check_memory",
    "design_memory",
    "grid_bytes",
    "limit",
    "limits_reference",
    "lipschitz_sample_bytes",
    "lipschitz_sample_points",
    "machine_memory",
    "parse_size",
    "run_bytes",
    "simulate_memory",
    "spec_limit",
    "tape_rows",
]
