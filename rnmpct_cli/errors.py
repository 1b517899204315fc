"""Error types. The CLI turns each into one line on stderr and exit code 2."""

from __future__ import annotations


class RnmpctError(Exception):
    """Base class of every error that is the user's to fix (exit code 2)."""


class SpecError(RnmpctError):
    """An invalid plant spec: names the file, the field and what was expected."""

    def __init__(self, field: str, message: str, source: str = "spec") -> None:
        self.field = field
        self.message = message
        self.source = source
        super().__init__(f"{source}: {field}: {message}")


class ArtifactError(RnmpctError):
    """A missing, stale, foreign or malformed design artifact."""


class DesignError(RnmpctError):
    """A design step that cannot produce a valid result (e.g. infeasible LMI)."""
