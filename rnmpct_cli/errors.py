"""Error types. The CLI turns each into one line on stderr and exit code 2."""

from __future__ import annotations

from enum import Enum


class RnmpctError(Exception):
    """Base class of every error that is the user's to fix (exit code 2)."""


class SpecError(RnmpctError):
    """An invalid plant spec: names the file, the field and what was expected."""

    def __init__(self, field: str, message: str, source: str = "spec") -> None:
        self.field = field
        self.message = message
        self.source = source
        # one line on stderr, whatever the spec's keys hold: control characters escaped
        super().__init__(_printable(f"{source}: {field}: {message}"))


def _printable(text: str) -> str:
    """``text`` with every non-printable character written as its escape (``\\n``, ``\\x00``)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


class ArtifactError(RnmpctError):
    """A missing, stale, foreign, tampered or malformed design artifact."""


class IntegrityError(RnmpctError):
    """An HDF5 file that is unsafe to read (links to other files, a size beyond the cap,
    foreign types) or whose content digest does not match what was written."""


class OutputError(RnmpctError):
    """An output path that cannot be written: a directory, under a file, or in a missing
    directory."""


class ResultsError(RnmpctError):
    """A missing, malformed or older results file (``rnmpct simulate -o``), or a request
    the recorded runs cannot meet."""


class ResourceError(RnmpctError):
    """A size option above its documented maximum, or a request whose memory estimate
    exceeds the machine's memory or the ``--max-memory`` budget (refused before any work)."""


class MissingDependencyError(RnmpctError):
    """An optional package (an extra such as ``rnmpct[export]``) is not installed."""


class SchedulerError(RnmpctError):
    """A dask.distributed scheduler address (``--scheduler``) that is malformed or where no
    scheduler answers."""


class WorkerMismatch(Enum):
    """What differs between a worker of a cluster and the client (:class:`WorkerMismatchError`)."""

    ENVIRONMENT = "environment"
    """Another version of Python or of a package the results depend on (or of the compiled
    interval interpreter's availability)."""
    RECIPE = "recipe"
    """The worker reads another content from the recipe (the spec and matrices) than the
    client wrote: another definition of its classes."""


class WorkerMismatchError(SchedulerError):
    """A worker of a ``--scheduler`` cluster whose environment or reading of the spec differs
    from the client's: its results could differ from this machine's, so it is refused.

    Parameters
    ----------
    message : str
        What differs (the package and both versions, or the digests), for the user.
    mismatch : WorkerMismatch
        The typed kind of difference.
    """

    def __init__(self, message: str, mismatch: WorkerMismatch) -> None:
        self.mismatch = mismatch
        super().__init__(message)

    def __reduce__(self) -> tuple[type[WorkerMismatchError], tuple[str, WorkerMismatch]]:
        # raised on a worker, re-raised in the client: pickled with both arguments
        return (type(self), (str(self), self.mismatch))


class DesignFailure(Enum):
    """Why a design step (or a whole try of the design iteration) failed.

    The design iteration decides its next try by this reason, never by the message text.
    """

    LMI_INFEASIBLE = "lmi_infeasible"
    """The terminal LMIs of Algorithm ``alg:terminal_ingredients`` have no solution (the
    solver's infeasibility certificate)."""
    LMI_INACCURATE = "lmi_inaccurate"
    """The solver's point violates the LMIs even after the margin re-solves: numerically
    inaccurate, not proven infeasible."""
    LMI_SOLVER_FAILURE = "lmi_solver_failure"
    """The SDP solver stopped with neither a solution nor a certificate (numerical error,
    insufficient progress): numerically ill-conditioned, not proven infeasible."""
    NO_STEADY_STATE = "no_steady_state"
    """No steady state of the candidate setpoint region lies inside X x U."""
    TUBES_EMPTY = "tubes_empty"
    """A tightened constraint set Z_pi(j) is empty (the tube R(j) outgrows the constraints)."""
    NO_ADMISSIBLE_SETPOINT = "no_admissible_setpoint"
    """No steady output of the candidate region is admissible (Assumption 9)."""
    NO_TERMINAL_ROOM = "no_terminal_room"
    """No admissible steady state leaves room for a terminal set (Assumption 7.2-7.3)."""
    SETPOINT_POLYTOPE = "setpoint_polytope"
    """The convex polytope Y_t could not be built (empty, degenerate, too many cuts)."""
    LIPSCHITZ_UNBOUNDED = "lipschitz_unbounded"
    """A certified Lipschitz entry stays unbounded (the enclosures do not converge)."""
    DISCRETISATION = "discretisation"
    """The integrator steps (``dynamics.substeps``) are too coarse for the dynamics on X x U x W."""
    INVARIANCE = "invariance"
    """Every step succeeded but Assumption 7.5 (``f(Omega) in X_f``) fails: at every level the
    room of Assumption 7.2-7.3 allows (the level step), or in the check of the finished
    design."""
    CHECKS_FAILED = "checks_failed"
    """Every step succeeded but a check of the finished design failed."""
    NOT_CERTIFIED = "not_certified"
    """Every step and check succeeded, but the certified y-box bounds of Assumption 7.5 and
    eq. (rnmpct_lyap_ineq) fail at every level of the certified scan (a check made only when
    the directional certificate is not affordable, :mod:`rnmpct_cli.design.certified`)."""

    @property
    def is_lmi(self) -> bool:
        """True for the failures of the terminal LMI (infeasible, inaccurate, solver)."""
        return self in _LMI_FAILURES


_LMI_FAILURES = frozenset(
    {DesignFailure.LMI_INFEASIBLE, DesignFailure.LMI_INACCURATE, DesignFailure.LMI_SOLVER_FAILURE}
)


class DesignError(RnmpctError):
    """A design step that cannot produce a valid result (e.g. infeasible LMI).

    Parameters
    ----------
    message : str
        What failed and what to change, for the user.
    reason : DesignFailure
        The typed reason, on which the design iteration decides its next try.
    """

    def __init__(self, message: str, reason: DesignFailure) -> None:
        self.reason = reason
        super().__init__(message)
