"""Closed-loop simulation of the robust MPC for tracking.

Modules: :mod:`.scenarios` (initial state, setpoint schedule, perturbation; the paper's
grid), :mod:`.closed_loop` (one run: :func:`simulate`), :mod:`.sweep` (many runs in worker
processes or on dask: :func:`run_sweep`), :mod:`.results` (:class:`RunResult`, its
summary (:func:`summary`, :func:`summaries` of many runs at once) and the results file:
:class:`Results`, :func:`write_results`, :class:`RunWriter`
appending to one run sample by sample, :func:`read_results`), :mod:`.export` (the runs as
pandas, xarray, CSV, Parquet, NetCDF; its backends are the ``export`` extra, imported when
called), :mod:`.plots` (the paper's figures; imports matplotlib, so it is not imported
here).
"""

from .closed_loop import simulate
from .export import export_results, to_pandas, to_xarray
from .results import (
    RUN_ARRAYS,
    SCHEMA_VERSION,
    Results,
    RunResult,
    RunWriter,
    Signals,
    read_results,
    runs_identical,
    status_counts,
    summaries,
    summary,
    write_results,
)
from .scenarios import (
    PAPER_GRID_FRACTIONS,
    Scenario,
    constant_w_scenarios,
    expand_schedule,
    paper_grid,
    random_w_scenarios,
    scenario_set,
    spec_schedule,
    start_outside_box,
    unreachable_targets,
)
from .sweep import (
    SAMPLES_PER_WORKER,
    default_workers,
    design_fingerprint,
    idle_cores,
    run_sweep,
)

__all__ = [
    "PAPER_GRID_FRACTIONS",
    "RUN_ARRAYS",
    "SAMPLES_PER_WORKER",
    "SCHEMA_VERSION",
    "Results",
    "RunResult",
    "RunWriter",
    "Scenario",
    "Signals",
    "constant_w_scenarios",
    "default_workers",
    "design_fingerprint",
    "expand_schedule",
    "export_results",
    "idle_cores",
    "paper_grid",
    "random_w_scenarios",
    "read_results",
    "run_sweep",
    "runs_identical",
    "scenario_set",
    "simulate",
    "spec_schedule",
    "start_outside_box",
    "status_counts",
    "summaries",
    "summary",
    "to_pandas",
    "to_xarray",
    "unreachable_targets",
    "write_results",
]
