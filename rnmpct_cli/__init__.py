"""rnmpct: robust nonlinear MPC for tracking of constrained, perturbed nonlinear plants.

The public API, the one the command line, the tests and a notebook use::

    import rnmpct_cli as rn

    spec = rn.load_spec("configs/four_tank.yaml")          # or parse_spec(text), spec_from_casadi
    design, log = rn.design_and_verify(spec)                # every offline ingredient, checked
    rn.save_design("four_tank.h5", design)
    result = rn.run_verification(design, rn.build_plant(spec), certify=True)
    mpc = rn.TrackingMPC(design)                            # the runtime controller
    step = mpc.step(x, y_t)                                 # u = step.u

Offline (the paper's appendix): :func:`step_gain` (K, P from LMIs), :func:`step_lipschitz`
(component-wise Lipschitz constants, Assumption 1), :func:`step_tubes` (F(j), R(j),
Assumptions 5-6, and the tightened constraints), :func:`step_setpoints` (Y_t, Assumption 9),
:func:`step_level` (ρ, ρ_Ω, Assumption 7); :func:`design_all` iterates them;
:func:`perturbation_capacity` finds the largest scale of the perturbation bounds that designs.
Checks: :func:`verify_design`, :func:`run_verification` (certified evidence by interval
branch and bound). Online: :class:`TrackingMPC` solves the problem P_Np(x, y_t) every sample
and falls back on the shifted plan of Lemma 1; :func:`simulate` and :func:`run_sweep` run
the closed loop; :func:`read_results` gives :class:`Results` (``to_pandas()``,
``to_xarray()``), :func:`export_results` CSV, Parquet or NetCDF; :func:`run_opcua` runs
the controller on a plant behind OPC UA (``rnmpct run``) and :class:`PlantServer` serves a
spec's plant as one (``rnmpct plant-server``). :func:`design_all` and
:func:`run_verification` take an :class:`Executor`: by default their batches run in this
process; :func:`connect_scheduler` gives one that runs them on a dask.distributed cluster,
with the same results. ``docs/method.md`` maps every equation to the function implementing
it.
"""

from ._version import __version__
from .certify import certified_level, certify_design
from .control import ControllerOptions, SolveStatus, StepResult, TrackingMPC
from .design import (
    Capacity,
    Design,
    design_all,
    design_from_tables,
    diagnose,
    perturbation_capacity,
    step_gain,
    step_level,
    step_lipschitz,
    step_setpoints,
    step_tubes,
)
from .errors import (
    ArtifactError,
    DesignError,
    DesignFailure,
    MissingDependencyError,
    ResourceError,
    ResultsError,
    RnmpctError,
    SchedulerError,
    SpecError,
    WorkerMismatch,
    WorkerMismatchError,
)
from .executor import DaskExecutor, Executor, LocalExecutor, connect_scheduler
from .io import diff_artifacts, load_design, save_design
from .limits import LIMITS, check_memory, design_memory, simulate_memory
from .model import (
    Plant,
    PlantSpec,
    build_plant,
    load_spec,
    parse_spec,
    spec_from_casadi,
    spec_from_dict,
    spec_to_yaml,
    steady_state,
)
from .runtime import PlantServer, RunSummary, RuntimePolicy, run_opcua
from .sets import Polytope
from .sim import (
    Results,
    RunResult,
    Scenario,
    constant_w_scenarios,
    export_results,
    random_w_scenarios,
    read_results,
    run_sweep,
    simulate,
    summary,
    write_results,
)
from .verify import (
    Check,
    Evidence,
    Verification,
    design_and_verify,
    render_report,
    run_verification,
    verify_design,
)

__all__ = [
    "LIMITS",
    "ArtifactError",
    "Capacity",
    "Check",
    "ControllerOptions",
    "DaskExecutor",
    "Design",
    "DesignError",
    "DesignFailure",
    "Evidence",
    "Executor",
    "LocalExecutor",
    "MissingDependencyError",
    "Plant",
    "PlantServer",
    "PlantSpec",
    "Polytope",
    "ResourceError",
    "Results",
    "ResultsError",
    "RnmpctError",
    "RunResult",
    "RunSummary",
    "RuntimePolicy",
    "Scenario",
    "SchedulerError",
    "SolveStatus",
    "SpecError",
    "StepResult",
    "TrackingMPC",
    "Verification",
    "WorkerMismatch",
    "WorkerMismatchError",
    "__version__",
    "build_plant",
    "certified_level",
    "certify_design",
    "check_memory",
    "connect_scheduler",
    "constant_w_scenarios",
    "design_all",
    "design_and_verify",
    "design_from_tables",
    "design_memory",
    "diagnose",
    "diff_artifacts",
    "export_results",
    "load_design",
    "load_spec",
    "parse_spec",
    "perturbation_capacity",
    "random_w_scenarios",
    "read_results",
    "render_report",
    "run_opcua",
    "run_sweep",
    "run_verification",
    "save_design",
    "simulate",
    "simulate_memory",
    "spec_from_casadi",
    "spec_from_dict",
    "spec_to_yaml",
    "steady_state",
    "step_gain",
    "step_level",
    "step_lipschitz",
    "step_setpoints",
    "step_tubes",
    "summary",
    "verify_design",
    "write_results",
]
