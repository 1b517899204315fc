"""Where an interval enclosure of a tape fails, and which variable to bisect about it.

Every operation with a restricted domain or a pole (``sqrt``, ``log``, ``pow``, a
division, ``1/x``, ``asin``, ...) has a *guard*: the sub-expression that must stay positive
(``sqrt``, ``log``: the argument; ``asin``: ``1 - a^2``) or away from 0 (the denominator of a
division). On a box where the natural enclosure of a guard violates that condition the
enclosure of everything downstream is infinite or domain-flagged, and neither the
mean-value form nor the gradient-based split rule has anything to work with.

* :class:`DomainGuards` picks the coordinate to bisect on such a box: the first guard (in
  tape order) whose enclosure is violated, and among the coordinates the coordinate with
  the largest ``|d guard / d z_j| * width_j`` (the smear rule of Ratz applied to the guard,
  with the guard's interval gradient on the box), so that the search refines the variable
  that drives the failure and not every coordinate in turn.
* :func:`first_failure` names the first tape instruction whose enclosure (affine ∩
  natural, :mod:`.affine`) becomes infinite, domain-flagged or singular on a box
  (:class:`EnclosureFailure`), for messages.
"""

from __future__ import annotations

import enum
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import casadi as ca
import numpy as np
import numpy.typing as npt

from .affine import AffineEvaluator
from .interval import OP_NAMES, IntervalEvaluator
from .rounding import BoolArray, FloatArray

IntArray = npt.NDArray[np.intp]

__all__ = ["DomainGuards", "EnclosureFailure", "FailureKind", "GuardKind", "first_failure"]

_OPERAND_CHARS = 160


class GuardKind(enum.Enum):
    """The condition a guard must meet for the guarded operation to be smooth."""

    POSITIVE = "positive"
    """The guard must be ``> 0`` (``sqrt``, ``log``, ``pow`` of its base)."""
    NONZERO = "nonzero"
    """The guard must not contain 0 (a denominator, ``1/x``, ``cos`` under ``tan``)."""


class FailureKind(enum.Enum):
    """How the enclosure of an instruction failed on a box."""

    DOMAIN = "domain"
    """The operand left the operation's domain (e.g. ``sqrt`` of an interval below 0)."""
    POLE = "pole"
    """The operand contains a pole (a denominator interval containing 0, ``tan``, ...)."""
    OVERFLOW = "overflow"
    """The enclosure overflowed to an infinite bound with finite, regular operands."""


_WORDS = {
    "OP_SQRT": "sqrt",
    "OP_LOG": "log",
    "OP_LOG1P": "log1p",
    "OP_POW": "pow",
    "OP_CONSTPOW": "pow",
    "OP_DIV": "division",
    "OP_INV": "1/x",
    "OP_TAN": "tan",
    "OP_ASIN": "asin",
    "OP_ACOS": "acos",
    "OP_ATANH": "atanh",
    "OP_ACOSH": "acosh",
    "OP_ATAN2": "atan2",
    "OP_EXP": "exp",
}


def _guard_of(e: ca.SX) -> tuple[ca.SX, GuardKind] | None:
    """The guard of the instruction whose result is ``e``, or None (no restricted domain)."""
    if e.n_dep() == 0:
        return None
    op = e.op()
    if op in (ca.OP_SQRT, ca.OP_LOG, ca.OP_POW, ca.OP_CONSTPOW):
        return e.dep(0), GuardKind.POSITIVE
    if op == ca.OP_DIV:
        return e.dep(1), GuardKind.NONZERO
    if op == ca.OP_INV:
        return e.dep(0), GuardKind.NONZERO
    if op == ca.OP_TAN:
        return ca.cos(e.dep(0)), GuardKind.NONZERO
    if op == ca.OP_LOG1P:
        return 1 + e.dep(0), GuardKind.POSITIVE
    if op in (ca.OP_ASIN, ca.OP_ACOS, ca.OP_ATANH):
        return 1 - e.dep(0) * e.dep(0), GuardKind.POSITIVE
    if op == ca.OP_ACOSH:
        return e.dep(0) - 1, GuardKind.POSITIVE
    return None


def _violated(lo: FloatArray, hi: FloatArray, positive: BoolArray) -> BoolArray:
    """Where a guard enclosure ``[lo, hi]`` (N, G) misses its condition (``positive`` (G,))."""
    bad_pos = ~(lo > 0.0)
    bad_nz = ~((lo > 0.0) | (hi < 0.0))
    return np.where(positive[None, :], bad_pos, bad_nz)


class DomainGuards:
    """The guards of a tape and the split rule they give (see the module docstring).

    Parameters
    ----------
    fun : casadi.Function
        An SX function of one dense input ``z`` (d entries).
    """

    def __init__(self, fun: ca.Function) -> None:
        z = fun.sx_in(0)
        self.d = int(z.numel())
        guards: list[ca.SX] = []
        kinds: list[GuardKind] = []
        seen: set[int] = set()
        sx = fun.instructions_sx()
        for k in range(int(fun.n_instructions())):
            g = _guard_of(sx[k])
            if g is None:
                continue
            h = g[0].element_hash()
            if h in seen or g[0].is_constant():
                continue
            seen.add(h)
            guards.append(g[0])
            kinds.append(g[1])
        self.n_guards = len(guards)
        self.positive = np.array([k is GuardKind.POSITIVE for k in kinds], dtype=bool)
        if not guards:
            self.evaluator: IntervalEvaluator | None = None
            self.depends = np.zeros((0, self.d), dtype=bool)
            return
        q = ca.vertcat(*guards)
        jac = ca.jacobian(q, z)
        rows, cols = jac.sparsity().get_triplet()
        self.depends = np.zeros((self.n_guards, self.d), dtype=bool)
        self.depends[np.asarray(rows, dtype=np.intp), np.asarray(cols, dtype=np.intp)] = True
        jac = ca.densify(jac)
        self.evaluator = IntervalEvaluator(ca.Function("guards", [z], [q, jac]))

    def split_dims(self, lo: FloatArray, hi: FloatArray, splittable: BoolArray) -> IntArray:
        """The coordinate to bisect on each box, from its first violated guard.

        Parameters
        ----------
        lo, hi : numpy.ndarray
            Shape (N, d): the boxes.
        splittable : numpy.ndarray
            Shape (N, d), bool: the coordinates that can still be bisected.

        Returns
        -------
        numpy.ndarray
            Shape (N,), int: the coordinate, or -1 where no guard is violated (or none of
            the coordinates the violated guard depends on can be bisected).
        """
        n, d, g = lo.shape[0], self.d, self.n_guards
        out = np.full(n, -1, dtype=np.intp)
        if self.evaluator is None or n == 0:
            return out
        res = self.evaluator.evaluate_flat_detailed(lo, hi)
        qlo, qhi = res.lo[:, :g], res.hi[:, :g]
        viol = _violated(qlo, qhi, self.positive) | res.domain[:, :g] | res.singular[:, :g]
        has = viol.any(axis=1)
        first = np.argmax(viol, axis=1)
        rows = np.arange(n)
        # column j*g + i of the Jacobian block holds d q_i / d z_j (column-major vec)
        cols = g + np.arange(d)[None, :] * g + first[:, None]
        jlo = res.lo[rows[:, None], cols]
        jhi = res.hi[rows[:, None], cols]
        jbad = res.domain[rows[:, None], cols] | res.singular[rows[:, None], cols]
        width = hi - lo
        with np.errstate(all="ignore"):
            mag = np.maximum(np.abs(jlo), np.abs(jhi))
            score = np.where(splittable & ~jbad & np.isfinite(mag), mag * width, 0.0)
        score = np.where(np.isfinite(score), score, 0.0)
        dep = self.depends[first] & splittable
        scale = np.where(width > 0.0, width, 1.0)
        rel = np.where(dep, width / np.max(scale, axis=1, keepdims=True), -1.0)
        by_grad = score.max(axis=1) > 0.0
        pick = np.where(by_grad, np.argmax(score, axis=1), np.argmax(rel, axis=1))
        ok = has & (by_grad | dep.any(axis=1))
        out[ok] = pick[ok]
        return out


@dataclass(frozen=True)
class EnclosureFailure:
    """The first tape instruction whose interval enclosure fails on a box.

    Attributes
    ----------
    instruction : int
        Its index in the tape of the function (0-based).
    n_instructions : int
        Length of the tape.
    operation : str
        The CasADi operation (``"OP_SQRT"``, ``"OP_DIV"``, ...).
    kind : FailureKind
        Domain violation, pole, or overflow.
    operand : str
        The guarded operand (the argument; for a division, the denominator) as an
        expression in the box coordinates ``z_0, z_1, ...`` (five levels deep, then
        ``...``; at most 160 characters).
    operand_lo, operand_hi : float
        Its enclosure on the box (finite: every earlier instruction was finite).
    box_lo, box_hi : numpy.ndarray
        Shape (d,): the box.
    """

    instruction: int
    n_instructions: int
    operation: str
    kind: FailureKind
    operand: str
    operand_lo: float
    operand_hi: float
    box_lo: FloatArray
    box_hi: FloatArray

    def describe(self, names: Sequence[str] | None = None) -> str:
        """One line: the operation, its operand and the operand's enclosure.

        Parameters
        ----------
        names : sequence of str, optional
            Names of the box coordinates ``z_0, z_1, ...`` to write in the operand.

        Returns
        -------
        str
        """
        word = _WORDS.get(self.operation, self.operation)
        what = {
            FailureKind.DOMAIN: "leaves the domain of",
            FailureKind.POLE: "reaches the pole of",
            FailureKind.OVERFLOW: "overflows in",
        }[self.kind]
        operand = self.operand
        if names is not None:
            operand = re.sub(r"\bz(?:_(\d+))?\b", lambda mt: _name(mt, names), operand)
        if math.isfinite(self.operand_lo) and math.isfinite(self.operand_hi):
            enc = f"enclosed in [{self.operand_lo:.4g}, {self.operand_hi:.4g}]"
        else:
            enc = "its enclosure unbounded"
        return (
            f"the operand {operand} ({enc}) {what} {word} (tape instruction "
            f"{self.instruction} of {self.n_instructions})"
        )


_INFIX = {ca.OP_ADD: "+", ca.OP_SUB: "-", ca.OP_MUL: "*", ca.OP_DIV: "/"}


def _render(e: ca.SX, depth: int) -> str:
    """``e`` as text, sub-expressions below ``depth`` levels shown as ``...``."""
    if e.is_symbolic():
        return str(e.name())
    if e.is_constant():
        return f"{float(e):.6g}"
    if depth == 0:
        return "..."
    op = int(e.op())
    args = [_render(e.dep(i), depth - 1) for i in range(e.n_dep())]
    if op in _INFIX:
        return f"({args[0]}{_INFIX[op]}{args[1]})"
    if op == ca.OP_NEG:
        return f"(-{args[0]})"
    if op == ca.OP_TWICE:
        return f"(2*{args[0]})"
    name = OP_NAMES.get(op, "op").removeprefix("OP_").lower()
    return f"{name}({', '.join(args)})"


def _name(mt: re.Match[str], names: Sequence[str]) -> str:
    """The name of the coordinate ``z_i`` (``z`` alone: ``z_0``) matched by ``mt``."""
    i = int(mt.group(1) or 0)
    return names[i] if i < len(names) else mt[0]


def _short(e: ca.SX) -> str:
    s = _render(e, 5)
    return s if len(s) <= _OPERAND_CHARS else s[: _OPERAND_CHARS - 3] + "..."


def first_failure(fun: ca.Function, lo: FloatArray, hi: FloatArray) -> EnclosureFailure | None:
    """The first instruction of ``fun``'s tape whose enclosure on the box fails.

    Parameters
    ----------
    fun : casadi.Function
        An SX function of one dense input ``z`` (d entries).
    lo, hi : numpy.ndarray
        Shape (d,): the box.

    Returns
    -------
    EnclosureFailure or None
        None when every instruction has a finite, unflagged enclosure on the box.
    """
    z = fun.sx_in(0)
    sx = fun.instructions_sx()
    n_instr = int(fun.n_instructions())
    idx = [
        k
        for k in range(n_instr)
        if fun.instruction_id(k) not in (ca.OP_INPUT, ca.OP_OUTPUT, ca.OP_CONST)
    ]
    if not idx:
        return None
    ev = AffineEvaluator(ca.Function("trace", [z], [ca.vertcat(*[sx[k] for k in idx])]))
    box_lo = np.asarray(lo, dtype=float).reshape(1, -1)
    box_hi = np.asarray(hi, dtype=float).reshape(1, -1)
    res = ev.evaluate_flat_detailed(box_lo, box_hi)
    lo_v, hi_v = res.lo[0], res.hi[0]
    failed = res.domain[0] | res.singular[0] | ~np.isfinite(lo_v) | ~np.isfinite(hi_v)
    if not failed.any():
        return None
    i = int(np.argmax(failed))
    e = sx[idx[i]]
    guard = _guard_of(e)
    operand = guard[0] if guard is not None else (e.dep(0) if e.n_dep() else e)
    oev = AffineEvaluator(ca.Function("operand", [z], [operand]))
    ores = oev.evaluate_flat_detailed(box_lo, box_hi)
    if res.domain[0, i]:
        kind = FailureKind.DOMAIN
    elif guard is not None and guard[1] is GuardKind.NONZERO:
        kind = FailureKind.POLE
    elif guard is not None:
        kind = FailureKind.DOMAIN
    else:
        kind = FailureKind.OVERFLOW
    return EnclosureFailure(
        instruction=idx[i],
        n_instructions=n_instr,
        operation=OP_NAMES.get(int(e.op()), str(e.op())),
        kind=kind,
        operand=_short(operand),
        operand_lo=float(ores.lo[0, 0]),
        operand_hi=float(ores.hi[0, 0]),
        box_lo=np.asarray(lo, dtype=float).copy(),
        box_hi=np.asarray(hi, dtype=float).copy(),
    )
