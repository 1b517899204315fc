"""The design artifact: one HDF5 file, schema in ``docs/artifact.md``.

Every write goes to a temporary file in the target directory and replaces the target with
:func:`os.replace` only when complete, so an artifact is never half-written. The spec text
and its sha256 travel inside the file, and a content digest (:mod:`.digest`) over every
dataset and attribute is stamped last. Loading trusts nothing: it refuses foreign,
truncated or oversized files and links to other files, checks the digest, re-hashes and
re-validates the spec, and checks every dataset's shape, type and finiteness and every
invariant the controller relies on (:mod:`.validate`), naming the field that is wrong.
"""

from __future__ import annotations

import datetime as _dt
from dataclasses import fields
from pathlib import Path
from typing import Any

import h5py
import numpy as np

from .._version import __version__
from ..design.types import Design, LipschitzTables, SetpointDesign, Tubes
from ..errors import ArtifactError, IntegrityError
from .atomic import atomic_path, file_sha256
from .digest import DigestStatus, verify_digest, write_digest
from .validate import read_design

__all__ = ["MAX_BYTES", "SCHEMA_VERSION", "file_sha256", "load_design", "save_design"]

SCHEMA_VERSION = 2
"""Version 2 adds the content digest (``content_sha256``, ``content_manifest``)."""
MAX_BYTES = 256 << 20
"""Cap on the uncompressed bytes of an artifact's datasets and attributes (256 MiB)."""


def _ds(
    group: h5py.Group, name: str, value: Any, axes: str = "", unit: str = "", doc: str = ""
) -> None:
    d = group.create_dataset(name, data=np.asarray(value))
    if axes:
        d.attrs["axes"] = axes
    if unit:
        d.attrs["unit"] = unit
    if doc:
        d.attrs["description"] = doc


def _attrs(group: h5py.Group, obj: Any, skip: set[str]) -> None:
    for f in fields(obj):
        if f.name in skip:
            continue
        v = getattr(obj, f.name)
        if isinstance(v, str | int | float | bool | np.floating | np.integer):
            group.attrs[f.name] = v


def save_design(path: str | Path, design: Design, command: str = "") -> str:
    """Write ``design`` to ``path`` atomically (:func:`~rnmpct_cli.io.atomic.atomic_path`).

    Parameters
    ----------
    path : str or Path
        The artifact to write; its directory is created if missing.
    design : Design
        What the design has produced so far (steps not run are left out).
    command : str
        The command line that made it, recorded as the root attribute ``command``.

    Returns
    -------
    str
        The sha256 of the written file.

    Raises
    ------
    ValueError
        When the design's perturbation bounds are not those of its spec's text (w̄ changed
        in memory; :func:`~rnmpct_cli.design.scaled_spec` rewrites the text too): the
        artifact embeds the text, and reading it back would check the tubes against the
        text's w̄ and refuse the file. Nothing is written.
    """
    from ..model.spec import text_perturbation_bounds

    spec = design.spec
    if not np.array_equal(text_perturbation_bounds(spec.text), spec.w_bar):
        raise ValueError(
            f"{path}: the design's perturbation bounds w_bar {spec.w_bar.tolist()} are not "
            f"those of its spec's text ({spec.source}): an artifact embeds the spec's text; "
            "scale the bounds with rnmpct_cli.design.scaled_spec (or write them into the spec "
            "file) and design from that"
        )
    with atomic_path(path) as tmp, h5py.File(tmp, "w") as h:
        _write_header(h, design, command)
        if design.gain is not None:
            _write_terminal(h.create_group("terminal"), design)
        if design.lipschitz is not None:
            _write_lipschitz(h.create_group("lipschitz"), design.lipschitz)
        if design.tubes is not None:
            _write_tubes(h.create_group("tubes"), design.tubes)
        if design.setpoints is not None:
            _write_setpoints(h.create_group("setpoints"), design.setpoints)
        write_digest(h, MAX_BYTES)
    return file_sha256(path)


def _write_header(h: h5py.File, design: Design, command: str) -> None:
    """Root attributes: schema, versions, the spec (text and sha256), names and units."""
    spec = design.spec
    h.attrs["schema"] = "rnmpct-design"
    h.attrs["schema_version"] = SCHEMA_VERSION
    h.attrs["package_version"] = __version__
    h.attrs["spec_text"] = spec.text
    h.attrs["spec_sha256"] = spec.sha256
    h.attrs["spec_source"] = spec.source
    h.attrs["plant"] = spec.name
    h.attrs["horizon"] = design.N
    h.attrs["created"] = design.created or _dt.datetime.now(_dt.UTC).isoformat()
    h.attrs["command"] = command
    groups = {
        "x": spec.states,
        "u": spec.inputs,
        "w": spec.perturbations,
        "y": spec.outputs,
    }
    for k, variables in groups.items():
        h.attrs[f"names_{k}"] = np.array([v.name for v in variables], dtype=h5py.string_dtype())
        h.attrs[f"units_{k}"] = np.array([v.unit for v in variables], dtype=h5py.string_dtype())


def _write_terminal(g: h5py.Group, design: Design) -> None:
    gain = design.gain
    _ds(g, "K", gain.K, "u x", doc="prestabilising gain, u = K (x - x_s) + v")
    _ds(g, "P", gain.P, "x x", doc="terminal weight, V_f = (x - x_s)' P (x - x_s)")
    _ds(g, "lmi_points", gain.lmi_points, "point y", doc="steady outputs of the LMI vertices")
    _attrs(g, gain, {"K", "P", "lmi_points"})
    g.attrs["method"] = {
        "lmi": "LMI (contraction + decrease), cvxpy",
        "tube": "K: LP for the tube growth over box Jacobians; P: LMI for that K, cvxpy",
        "invariance": "K, P: LMI (contraction + decrease) minimising the inflation of Omega "
        "against the room of one steady state, zeta by the linearised capacity, cvxpy",
    }.get(gain.source, "fixed")
    if design.level is not None:
        lv = design.level
        _ds(g, "rho", lv.rho, doc="terminal level, X_f = {V_f <= rho}")
        _ds(g, "rho_omega", lv.rho_omega, doc="Omega = {V_f <= rho_omega}")
        lg = g.create_group("level")
        _attrs(lg, lv, set())
        lg.attrs["method"] = (
            "support functions on sampled Y_t; (7.5) and (rnmpct_lyap_ineq) by sampling + local max"
        )


def _write_lipschitz(g: h5py.Group, t: LipschitzTables) -> None:
    _ds(g, "L_x", t.L_x, "x x", doc="sup |(f_x + f_u K)[i,a]| bound")
    _ds(g, "L_v", t.L_v, "x u", doc="sup |f_u[i,b]| bound")
    _ds(g, "L_w", t.L_w, "x w", doc="sup |f_w[i,c]| bound")
    _ds(g, "lower", t.lower, "x z", doc="best sampled value per entry (a lower bound)")
    _ds(g, "upper", t.upper, "x z", doc="bound used per entry")
    _ds(g, "argmax", t.argmax, "x z z", doc="z = (x, u, w) where the sampled max was found")
    _ds(g, "structural_zero", t.structural_zero.astype(np.uint8), "x z")
    _ds(g, "K", t.K, "u x", doc="gain the tables were computed for")
    if t.certified_converged is not None:
        _ds(g, "certified_converged", t.certified_converged.astype(np.uint8), "x z")
    _attrs(g, t, {"L_x", "L_v", "L_w", "lower", "upper", "argmax", "structural_zero", "K"})


def _write_tubes(g: h5py.Group, t: Tubes) -> None:
    _ds(g, "F", t.F, "j x", doc="row j: half-widths of F(j)")
    _ds(g, "R", t.R, "j x", doc="row j: half-widths of R(j)")
    _ds(g, "x_lo", t.x_lo, "j x", doc="stage-j tightened state lower bound")
    _ds(g, "x_hi", t.x_hi, "j x")
    _ds(g, "u_lo", t.u_lo, "j u", doc="stage-j tightened input lower bound (|K| R(j))")
    _ds(g, "u_hi", t.u_hi, "j u")
    g.attrs["method"] = "F(0)=L_w w_bar, F(j)=L_x F(j-1), R(j)=R(j-1)+F(j-1)"
    g.attrs["horizon"] = t.horizon


def _write_setpoints(g: h5py.Group, s: SetpointDesign) -> None:
    _ds(g, "A", s.polytope.A, "face y", doc="Y_t = {y : A y <= b}")
    _ds(g, "b", s.polytope.b, "face")
    _ds(g, "vertices", s.polytope.vertices, "vertex y")
    _ds(g, "grid", s.grid, "point y", doc="samples of the candidate region")
    _ds(g, "admissible", s.admissible.astype(np.uint8), "point")
    _ds(g, "with_room", s.with_room.astype(np.uint8), "point")
    _attrs(g, s, {"polytope", "grid", "admissible", "with_room"})
    g.attrs["method"] = "cutting planes on a grid, vertices + dense samples re-checked"


# ---------------------------------------------------------------------------- load


def load_design(path: str | Path, spec_path: str | Path | None = None) -> Design:
    """Read an artifact written by :func:`save_design`, trusting nothing in it.

    In order: the file must be a complete HDF5 file with ``schema`` ``"rnmpct-design"``
    and ``schema_version`` exactly :data:`SCHEMA_VERSION` (an integer); no links to other
    files and no more than :data:`MAX_BYTES` of data (checked before reading); its content
    digest must match; the embedded spec must hash to ``spec_sha256`` and validate; every
    dataset and attribute must have its shape, type, finiteness and the invariants the
    controller relies on (:func:`~rnmpct_cli.io.validate.read_design`).

    Parameters
    ----------
    path : str or Path
        The artifact.
    spec_path : str or Path, optional
        A spec file the artifact must have been made from (its sha256 is compared).

    Returns
    -------
    Design

    Raises
    ------
    ArtifactError
        One line naming the file and what is wrong: missing, not HDF5 or truncated,
        foreign, stale schema, tampered (digest), unsafe (links, size), malformed (the
        field), a spec that no longer validates or differs from ``spec_path``'s.
    """
    path = Path(path)
    if not path.exists():
        raise ArtifactError(f"{path}: no such artifact")
    if not path.is_file():
        raise ArtifactError(f"{path}: not a file")
    try:
        h = h5py.File(path, "r")
    except OSError as exc:
        raise ArtifactError(f"{path}: {_unreadable(path, exc)}") from None
    with h:
        try:
            _check_schema(h, path)
            check = verify_digest(h, MAX_BYTES)
            if check.status is DigestStatus.MISSING:
                raise ArtifactError(f"{path}: {check.message}: re-run `rnmpct design all`")
            if check.status is DigestStatus.MISMATCH:
                raise ArtifactError(f"{path}: {check.message}")
            return read_design(h, str(path), spec_path)
        except IntegrityError as exc:
            raise ArtifactError(f"{path}: {exc}") from None


def _unreadable(path: Path, exc: OSError) -> str:
    """Why h5py could not open ``path``: not HDF5 at all, or damaged / truncated."""
    try:
        hdf5 = h5py.is_hdf5(path)
    except OSError:
        hdf5 = False
    if not hdf5:
        return "not an HDF5 file"
    return f"a damaged or truncated HDF5 file ({' '.join(str(exc).split())})"


def _check_schema(h: h5py.File, path: Path) -> None:
    """``schema`` is ours and ``schema_version`` is exactly :data:`SCHEMA_VERSION`."""
    schema = _root_attr(h, path, "schema")
    if not isinstance(schema, str) or schema != "rnmpct-design":
        raise ArtifactError(f"{path}: not an rnmpct design artifact")
    if "schema_version" not in h.attrs:
        raise ArtifactError(f"{path}: malformed artifact (no root attribute 'schema_version')")
    ver = _root_attr(h, path, "schema_version")
    if isinstance(ver, np.bool_ | bool) or not isinstance(ver, np.integer | int):
        raise ArtifactError(
            f"{path}: schema_version: expected the integer {SCHEMA_VERSION}, got {ver!r}"
        )
    if int(ver) != SCHEMA_VERSION:
        raise ArtifactError(
            f"{path}: schema version {int(ver)}, this rnmpct reads {SCHEMA_VERSION}: "
            "re-run `rnmpct design all`"
        )


def _root_attr(h: h5py.File, path: Path, name: str) -> Any:
    """A root attribute (None when absent); an unreadable one is an ArtifactError."""
    if name not in h.attrs:
        return None
    try:
        return h.attrs[name]
    except (OSError, TypeError, ValueError) as exc:
        raise ArtifactError(f"{path}: root attribute '{name}' cannot be read ({exc})") from None
