"""A CasADi way in: a plant spec from CasADi functions or expressions.

:func:`spec_from_casadi` takes ``f`` and ``h`` (and optionally the closed form ``g_x``,
``g_u`` of the steady states) as :class:`casadi.Function` objects or as SX/MX expressions
with their symbols, turns each into expression text of the whitelist grammar of
:mod:`rnmpct_cli.model.expr`, puts that text with the names, bounds and options into the
tree a YAML file gives, writes it as YAML (:func:`~rnmpct_cli.model.spec.dump_spec_tree`,
as :func:`~rnmpct_cli.model.spec.spec_from_dict` does) and validates that text with
:func:`~rnmpct_cli.model.spec.parse_spec`: the same code path as a YAML file, so the
same checks and the same messages, and the spec carries its YAML text (:func:`spec_to_yaml`)
into every artifact.

The text is made by walking the SX algorithm of the function instruction by instruction
(an MX function is first evaluated on SX symbols, which expands it). Every operation maps
to one construct of the grammar whose CasADi operation is the same, with every constant
written as its shortest round-trip decimal, so the parsed text evaluates to the same
floating-point numbers. A value used more than once, or nested too deeply, becomes a named
definition (``t1``, ``t2``, ... for the plant, ``s1``, ... for the steady state). An
operation outside the grammar (``floor``, ``if_else``, ``erf``, a call of another function,
...) is refused with a :class:`~rnmpct_cli.errors.SpecError` naming it.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import casadi as ca
import numpy as np

from ..errors import SpecError
from .expr import FUNCTIONS
from .spec import PlantSpec, dump_spec_tree, parse_spec

Model = ca.Function | ca.SX | ca.MX
"""What :func:`spec_from_casadi` accepts for f, h, g_x and g_u."""

_OP_NAMES: dict[int, str] = {
    int(getattr(ca, k)): k for k in dir(ca) if k.startswith("OP_") and k[3:].isupper()
}

HEADER = "# plant spec written by rnmpct_cli.spec_from_casadi from a CasADi model\n"
"""The first line of the YAML text of a spec built by :func:`spec_from_casadi`."""
MAX_INLINE_DEPTH = 40
"""Deepest nesting of one expression text before a sub-expression becomes a definition."""
MAX_INLINE_LENGTH = 2000
"""Longest text of a sub-expression before it becomes a definition."""

# precedence of a text: what it may stand next to without parentheses
_ADD, _MUL, _UNARY, _POW, _ATOM = 1, 2, 3, 4, 5

_BINARY: dict[int, tuple[str, int]] = {
    ca.OP_ADD: ("+", _ADD),
    ca.OP_SUB: ("-", _ADD),
    ca.OP_MUL: ("*", _MUL),
    ca.OP_DIV: ("/", _MUL),
}


def _call_ops() -> dict[int, tuple[str, int]]:
    """CasADi operation -> (name, arity) of the whitelisted function that is exactly it.

    Read off :data:`~rnmpct_cli.model.expr.FUNCTIONS` by applying each to fresh symbols,
    so the two can never disagree; ``log10`` (a product) and ``pow`` (written ``**``)
    are not single operations here.
    """
    out: dict[int, tuple[str, int]] = {}
    for name, (arity, impl) in FUNCTIONS.items():
        args = [ca.SX.sym(f"a{i}") for i in range(arity)]
        expr = impl(*args)
        if expr.n_dep() != arity or expr.op() in (ca.OP_POW, ca.OP_CONSTPOW):
            continue
        if all(ca.is_equal(expr.dep(i), args[i]) for i in range(arity)):
            out.setdefault(int(expr.op()), (name, arity))
    return out


_CALLS = _call_ops()


def _allowed() -> str:
    names = sorted({name for name, _ in _CALLS.values()})
    return "+ - * / ** and " + ", ".join(names)


@dataclass(frozen=True)
class _Text:
    """Expression text of one value: ``prec`` its binding, ``depth`` its nesting."""

    text: str
    prec: int
    depth: int


def _number(value: float) -> _Text:
    """A constant as the shortest decimal that reads back as the same float."""
    if value == 0:
        text = "0"
    elif value.is_integer() and abs(value) < 1e15:
        text = str(int(value))
    else:
        text = repr(value)
    return _Text(text, _UNARY if text.startswith("-") else _ATOM, 0)


def _paren(t: _Text) -> str:
    return f"({t.text})"


def _binary(op: str, prec: int, a: _Text, b: _Text) -> _Text:
    """``a op b`` for a left-associative operator: the right operand keeps its grouping."""
    left = a.text if a.prec >= prec else _paren(a)
    right = b.text if b.prec > prec and b.prec != _UNARY else _paren(b)
    sep = " " if prec == _ADD else ""
    return _Text(f"{left}{sep}{op}{sep}{right}", prec, 1 + max(a.depth, b.depth))


def _power(a: _Text, b: _Text) -> _Text:
    base = a.text if a.prec == _ATOM else _paren(a)
    exponent = b.text if b.prec == _ATOM else _paren(b)
    return _Text(f"{base}**{exponent}", _POW, 1 + max(a.depth, b.depth))


def _negate(a: _Text) -> _Text:
    return _Text("-" + (a.text if a.prec > _UNARY else _paren(a)), _UNARY, 1 + a.depth)


def _call(name: str, args: list[_Text]) -> _Text:
    depth = 1 + max(a.depth for a in args)
    return _Text(f"{name}({', '.join(a.text for a in args)})", _ATOM, depth)


class _Unsupported(Exception):
    """An operation of the SX algorithm that the grammar does not have."""

    def __init__(self, op: int) -> None:
        self.op = op
        name = _OP_NAMES.get(op, f"operation {op}")
        hint = " (a call of another Function)" if op == ca.OP_CALL else ""
        super().__init__(
            f"the operation {name}{hint} is outside the expression whitelist "
            f"(allowed: {_allowed()}); rewrite the model with these"
        )


class _NonFinite(Exception):
    """A constant of the algorithm that is inf or nan."""


def _apply(op: int, args: list[_Text], constant: float) -> _Text:
    """The text of one SX operation of ``args``."""
    if op == ca.OP_CONST:
        if not math.isfinite(constant):
            raise _NonFinite(f"the model contains the non-finite constant {constant}")
        return _number(constant)
    if op == ca.OP_ASSIGN:
        return args[0]
    if op in _BINARY:
        sym, prec = _BINARY[op]
        return _binary(sym, prec, args[0], args[1])
    if op in (ca.OP_POW, ca.OP_CONSTPOW):
        return _power(args[0], args[1])
    if op == ca.OP_SQ:
        return _power(args[0], _number(2.0))
    if op == ca.OP_TWICE:
        return _binary("*", _MUL, _number(2.0), args[0])
    if op == ca.OP_INV:
        return _binary("/", _MUL, _number(1.0), args[0])
    if op == ca.OP_NEG:
        return _negate(args[0])
    if op in _CALLS:
        name, arity = _CALLS[op]
        return _call(name, args[:arity])
    raise _Unsupported(op)


def _arity(op: int) -> int:
    if op in (ca.OP_CONST, ca.OP_INPUT):
        return 0
    if op in _BINARY or op in (ca.OP_POW, ca.OP_CONSTPOW):
        return 2
    if op in _CALLS:
        return _CALLS[op][1]
    if op in (ca.OP_ASSIGN, ca.OP_SQ, ca.OP_TWICE, ca.OP_INV, ca.OP_NEG):
        return 1
    raise _Unsupported(op)


def _to_text(
    fun: ca.Function, names: Sequence[str], taken: set[str], prefix: str
) -> tuple[list[tuple[str, str]], list[str]]:
    """Expression text of every output entry of the SX function ``fun``.

    Parameters
    ----------
    fun : casadi.Function
        An SX function of one dense input of ``len(names)`` entries and one dense output.
    names : sequence of str
        The name of each input entry in the text.
    taken : set of str
        Names in use; the definitions get new ones (added to it).
    prefix : str
        Start of the definitions' names.

    Returns
    -------
    definitions : list of (name, text)
        In order; each uses only the inputs and the definitions before it.
    outputs : list of str
        One text per output entry.
    """
    # pass 1: the algorithm as a DAG of nodes (work vector slots are reused, so each
    # instruction's result is a node of its own)
    slot: dict[int, int] = {}
    nodes: list[tuple[int, list[int], float, int]] = []  # op, operand nodes, constant, input
    roots: dict[int, int] = {}
    for k in range(fun.n_instructions()):
        op = int(fun.instruction_id(k))
        ins = [int(i) for i in fun.instruction_input(k)]
        outs = [int(i) for i in fun.instruction_output(k)]
        if op == ca.OP_OUTPUT:
            roots[outs[1]] = slot[ins[0]]
            continue
        if op == ca.OP_INPUT:
            nodes.append((op, [], 0.0, ins[1]))
        else:
            const = float(fun.instruction_constant(k)) if op == ca.OP_CONST else 0.0
            nodes.append((op, [slot[i] for i in ins[: _arity(op)]], const, -1))
        slot[outs[0]] = len(nodes) - 1
    uses = [0] * len(nodes)
    for _, operands, _, _ in nodes:
        for i in operands:
            uses[i] += 1
    # pass 2: text, naming the shared and the deep values
    texts: list[_Text] = []
    definitions: list[tuple[str, str]] = []
    counter = 0
    for i, (op, operands, const, index) in enumerate(nodes):
        if op == ca.OP_INPUT:
            texts.append(_Text(names[index], _ATOM, 0))
            continue
        t = _apply(op, [texts[j] for j in operands], const)
        simple = op in (ca.OP_CONST, ca.OP_ASSIGN)
        if not simple and (
            uses[i] > 1 or t.depth > MAX_INLINE_DEPTH or len(t.text) > MAX_INLINE_LENGTH
        ):
            counter += 1
            while f"{prefix}{counter}" in taken:
                counter += 1
            name = f"{prefix}{counter}"
            taken.add(name)
            definitions.append((name, t.text))
            t = _Text(name, _ATOM, 0)
        texts.append(t)
    n_out = fun.nnz_out(0)
    return definitions, [texts[roots[j]].text if j in roots else "0" for j in range(n_out)]


# --------------------------------------------------------------------------------------
# from what the user gives to SX functions of named scalar symbols


def _entries(value: Any, what: str, field: str, source: str) -> int:
    """The number of entries of a vector-shaped CasADi value (refusing a matrix)."""
    rows, cols = value.shape
    if min(rows, cols) > 1:
        raise SpecError(field, f"{what} must be a vector, got a {rows}x{cols} matrix", source)
    return rows * cols


def _evaluate(
    model: Any,
    what: str,
    field: str,
    args: Sequence[ca.SX],
    symbols: Sequence[Any] | None,
    parameters: Mapping[str, float],
    params: Mapping[str, ca.SX],
    size: int,
    size_name: str,
    source: str,
) -> ca.SX:
    """``model`` evaluated on the SX symbols ``args``: a dense column of ``size`` entries.

    A :class:`casadi.Function` must take ``len(args)`` inputs of the sizes of ``args`` and
    give one output; an SX/MX expression needs ``symbols`` (one per argument), and its
    other free symbols must be named in ``parameters``.
    """
    labels = ("x", "u", "w")[: len(args)] if len(args) > 1 else ("y",)
    sig = "(" + ", ".join(labels) + ")"
    if isinstance(model, ca.Function):
        if model.n_in() != len(args) or model.n_out() != 1:
            raise SpecError(
                field,
                f"{what} must be a Function {sig} -> one output, got one of {model.n_in()} "
                f"input(s) and {model.n_out()} output(s)",
                source,
            )
        for i, a in enumerate(args):
            if model.numel_in(i) != a.numel():
                raise SpecError(
                    field,
                    f"input {i} ({labels[i]}) of {what} has {model.numel_in(i)} entries, "
                    f"expected {a.numel()}",
                    source,
                )
        try:
            out = model(*[ca.reshape(a, model.size_in(i)) for i, a in enumerate(args)])
        except RuntimeError as exc:
            raise SpecError(
                field, f"{what} cannot be expanded to SX: {_first(exc)}", source
            ) from None
    elif isinstance(model, ca.SX | ca.MX | ca.DM | int | float | list | tuple):
        if symbols is None or len(symbols) != len(args):
            raise SpecError(
                field, f"{what} is an expression: give its symbols {sig} as well", source
            )
        try:
            if isinstance(model, list | tuple):  # entries one by one
                model = ca.vertcat(*model)
            kind = ca.MX if isinstance(model, ca.MX) else ca.SX
            model = kind(model)
            syms = [kind(s) for s in symbols]
        except (NotImplementedError, TypeError, RuntimeError):
            raise SpecError(
                field,
                f"{what} and its symbols must be CasADi SX or MX of one kind (no mix)",
                source,
            ) from None
        for s, a, label in zip(syms, args, labels, strict=True):
            if s.numel() != a.numel():
                raise SpecError(
                    field,
                    f"the symbol {label} has {s.numel()} entries, expected {a.numel()}",
                    source,
                )
        own_syms = [v for s in syms for v in ca.symvar(s)]
        own = [str(v) for v in own_syms]
        free = [v for v in ca.symvar(model) if not any(ca.is_equal(v, s) for s in own_syms)]
        extra = []
        for v in free:
            name = str(v)
            if name not in parameters or name in own:
                raise SpecError(
                    field,
                    f"{what} depends on the symbol '{name}', which is neither in {sig} nor "
                    "a key of parameters",
                    source,
                )
            if v.numel() != 1:
                raise SpecError(field, f"the parameter symbol '{name}' must be a scalar", source)
            extra.append(v)
        try:
            fun = ca.Function(what, [*syms, *extra], [model])
            out = fun(*args, *[params[str(v)] for v in extra])
        except RuntimeError as exc:
            raise SpecError(
                field, f"{what} cannot be expanded to SX: {_first(exc)}", source
            ) from None
    else:
        raise SpecError(
            field,
            f"{what} must be a casadi.Function or an SX/MX expression, got {type(model).__name__}",
            source,
        )
    got = _entries(out, what, field, source)
    if got != size:
        raise SpecError(
            field, f"{what} returns {got} value(s), expected {size} ({size_name})", source
        )
    return ca.densify(ca.reshape(ca.SX(out), size, 1))


def _first(exc: Exception) -> str:
    lines = [ln.strip() for ln in str(exc).splitlines() if ln.strip()]
    return lines[-1] if lines else type(exc).__name__


def _convert(
    parts: Sequence[tuple[str, str, ca.SX]],
    inputs: ca.SX,
    names: Sequence[str],
    taken: set[str],
    prefix: str,
    source: str,
) -> tuple[list[tuple[str, str]], list[list[str]]]:
    """Text of each ``(what, field, column)`` part over the named scalars ``inputs``,
    sharing one set of definitions; an unsupported operation names the part it is in."""
    fun = ca.Function("spec", [inputs], [ca.vertcat(*[p[2] for p in parts])])
    try:
        defs, texts = _to_text(fun, names, taken, prefix)
    except (_Unsupported, _NonFinite) as exc:
        for what, field, column in parts:
            try:
                _to_text(ca.Function("part", [inputs], [column]), names, set(taken), prefix)
            except (_Unsupported, _NonFinite) as inner:
                raise SpecError(field, f"{what}: {inner}", source) from None
        raise SpecError(parts[0][1], str(exc), source) from None
    out, start = [], 0
    for _, _, column in parts:
        out.append(texts[start : start + column.numel()])
        start += column.numel()
    return defs, out


def _variables(items: Sequence[Any], group: str, source: str) -> list[dict[str, Any]]:
    """Each item a name (unit ``""``) or a mapping with the YAML fields of the group."""
    if isinstance(items, str | bytes) or not isinstance(items, Sequence):
        raise SpecError(group, f"expected a list of names or mappings, got {items!r}", source)
    out = []
    for item in items:
        if isinstance(item, str):
            out.append({"name": item, "unit": ""})
        elif isinstance(item, Mapping):
            out.append(dict(item))
        else:
            out.append(item)  # refused by the validator, with its path
    return out


def _name_list(items: list[Any]) -> list[str]:
    names = []
    for item in items:
        name = item.get("name") if isinstance(item, dict) else None
        names.append(name if isinstance(name, str) else "_")
    return names


def _vector(value: Any) -> Any:
    """A numeric vector (list, numpy array, casadi DM) as a list of floats; anything else
    as given, for the validator to refuse."""
    if isinstance(value, ca.DM):
        value = np.array(value)
    try:
        arr = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        return value
    return arr.reshape(-1).tolist() if arr.ndim <= 2 else value


def spec_from_casadi(
    f: Model,
    h: Model,
    *,
    name: str,
    states: Sequence[str | Mapping[str, Any]],
    inputs: Sequence[str | Mapping[str, Any]],
    perturbations: Sequence[str | Mapping[str, Any]],
    outputs: Sequence[str | Mapping[str, Any]],
    x_min: Any,
    x_max: Any,
    u_min: Any,
    u_max: Any,
    w_bar: Any,
    mpc: Mapping[str, Any],
    design: Mapping[str, Any],
    symbols: Sequence[Any] | None = None,
    parameters: Mapping[str, float] | None = None,
    continuous: bool = True,
    Ts: float | None = None,
    integrator: str | None = None,
    substeps: int | None = None,
    time_unit: str | None = None,
    steady_state: tuple[Model, Model] | None = None,
    steady_symbol: Any = None,
    steady_guess: Mapping[str, Any] | None = None,
    scenario: Mapping[str, Any] | None = None,
    description: str = "",
    source: str | None = None,
) -> PlantSpec:
    """Build and validate a spec from a CasADi model; the result is what YAML gives.

    ``f`` and ``h`` become expression text of the whitelist grammar (see the module
    docstring), everything is put into the tree of a spec file, written as YAML and
    validated by :func:`~rnmpct_cli.model.spec.parse_spec`: names, bounds, weights, options and
    the expressions are checked by the code that checks a YAML file. The spec's ``text``
    (:func:`spec_to_yaml`) is that YAML; parsed again it gives the same spec.

    Parameters
    ----------
    f : casadi.Function or casadi.SX or casadi.MX
        The dynamics: ``dx/dt`` (``continuous=True``) or ``x+`` (``continuous=False``),
        n values. A Function of ``(x (n,), u (m,), w (r,))`` with one output, or an
        expression (a column, or a list of scalar expressions) in ``symbols``.
    h : casadi.Function or casadi.SX or casadi.MX
        The outputs ``y = h(x, u)``, p values: a Function of ``(x, u)`` or an expression in
        the ``x`` and ``u`` of ``symbols`` (the perturbations are refused in it).
    name : str
        Name of the plant (the spec's ``name``).
    states, inputs, perturbations, outputs : sequence of str or mapping
        The variables in order: a name (unit ``""``) or a mapping with the fields of the
        spec (``name``, ``unit``, ``description``); ``outputs`` get their ``expr`` from
        ``h`` and ``perturbations`` their ``bound`` from ``w_bar``.
    x_min, x_max : (n,) array_like
        The box X.
    u_min, u_max : (m,) array_like
        The box U.
    w_bar : (r,) array_like
        The bounds of the perturbation box W = {|w| <= w_bar}.
    mpc : mapping
        The spec's ``mpc`` (``horizon``, ``Q``, ``R``, ``T``).
    design : mapping
        The spec's ``design`` (at least ``setpoints.region``).
    symbols : sequence of casadi.SX or casadi.MX, optional
        ``(x, u, w)``: the symbol vectors of ``f`` and ``h`` when they are expressions
        (an expression ``h`` may be given with ``(x, u)`` only). Not used for Functions.
    parameters : mapping of str to float, optional
        Named constants. A free scalar symbol of an expression whose name is a key is
        written as that name (its value comes from here).
    continuous : bool
        ``dx/dt = f`` discretised by the spec's integrator (True) or ``x+ = f`` (False).
    Ts : float, optional
        Sampling time (required when continuous).
    integrator : str, optional
        ``"rk4"`` (default) or ``"euler"`` (continuous only).
    substeps : int, optional
        Integrator steps per sample (continuous only; default 1).
    time_unit : str, optional
        Unit of ``Ts`` (continuous only).
    steady_state : (g_x, g_u), optional
        Closed form of the steady states: Functions of ``y_s (p,)`` (or expressions in
        ``steady_symbol``) giving ``x_s`` (n,) and ``u_s`` (m,). Without it a Newton method
        finds them (and p must equal m).
    steady_symbol : casadi.SX or casadi.MX, optional
        The symbol ``y_s`` (p,) of ``steady_state`` given as expressions.
    steady_guess : mapping, optional
        The spec's ``steady_state.guess`` (``x``, ``u``) for the Newton method.
    scenario : mapping, optional
        The spec's ``scenario`` (``x0``, ``setpoints``, ``w``).
    description : str
        Free text.
    source : str, optional
        Names the spec in error messages and artifacts (default: ``name``).

    Returns
    -------
    PlantSpec
        The validated spec; ``spec.text`` is its YAML.

    Raises
    ------
    SpecError
        As for a YAML file (the dotted field and what was expected), and when ``f`` or
        ``h`` has the wrong number of values or inputs, a free symbol that is not a
        parameter, a non-finite constant, or an operation outside the grammar (named).
    """
    source = source or (name if isinstance(name, str) and name else "casadi")
    svars = _variables(states, "states", source)
    ivars = _variables(inputs, "inputs", source)
    pvars = _variables(perturbations, "perturbations", source)
    ovars = _variables(outputs, "outputs", source)
    params = dict(parameters or {})
    wb = _vector(w_bar)
    if isinstance(wb, list) and len(wb) != len(pvars):
        raise SpecError(
            "perturbations", f"w_bar has {len(wb)} entries for {len(pvars)} perturbations", source
        )
    for i, item in enumerate(pvars):
        if isinstance(item, dict):
            if "bound" in item:
                raise SpecError(
                    f"perturbations[{i}].bound", "give the bounds as w_bar only", source
                )
            item["bound"] = wb[i] if isinstance(wb, list) else wb
    for i, item in enumerate(ovars):
        if isinstance(item, dict) and "expr" in item:
            raise SpecError(f"outputs[{i}].expr", "the expressions come from h", source)
    n, m, r, p = len(svars), len(ivars), len(pvars), len(ovars)
    key = "rhs" if continuous else "next"
    x_names, u_names = _name_list(svars), _name_list(ivars)
    w_names, y_names = _name_list(pvars), _name_list(ovars)
    taken = {*x_names, *u_names, *w_names, *y_names, *(str(k) for k in params)}

    # the plant: f and h over the named scalars of x, u, w and the parameters
    psym = {str(k): ca.SX.sym(str(k)) for k in params}
    X = ca.vertcat(*[ca.SX.sym(s) for s in x_names]) if n else ca.SX(0, 1)
    U = ca.vertcat(*[ca.SX.sym(s) for s in u_names]) if m else ca.SX(0, 1)
    W = ca.vertcat(*[ca.SX.sym(s) for s in w_names]) if r else ca.SX(0, 1)
    field_f = f"dynamics.{key}"
    f_col = _evaluate(f, "f", field_f, (X, U, W), symbols, params, psym, n, "the states", source)
    # an expression h sees w too, so that the validator refuses it by the perturbation's name
    three = symbols is not None and len(symbols) == 3 and not isinstance(h, ca.Function)
    h_args = (X, U, W) if three else (X, U)
    h_col = _evaluate(h, "h", "outputs", h_args, symbols, params, psym, p, "the outputs", source)
    P = list(psym.values())
    inputs_sx = ca.vertcat(X, U, W, *P)
    names = [*x_names, *u_names, *w_names, *psym]
    defs, (f_text, h_text) = _convert(
        [("f", field_f, f_col), ("h", "outputs", h_col)], inputs_sx, names, taken, "t", source
    )
    for item, text in zip(ovars, h_text, strict=True):
        if isinstance(item, dict):
            item["expr"] = text

    dynamics: dict[str, Any] = {"type": "continuous" if continuous else "discrete"}
    for k, v in (("integrator", integrator), ("Ts", Ts), ("substeps", substeps)):
        if v is not None:
            dynamics[k] = v
    if time_unit is not None:
        dynamics["time_unit"] = time_unit
    dynamics[key] = dict(zip(x_names, f_text, strict=True))

    data: dict[str, Any] = {"name": name}
    if description:
        data["description"] = description
    data.update(states=svars, inputs=ivars, perturbations=pvars, outputs=ovars)
    if params:
        data["parameters"] = params
    if defs:
        data["definitions"] = dict(defs)
    data["dynamics"] = dynamics
    data["constraints"] = {
        "x": {"min": _vector(x_min), "max": _vector(x_max)},
        "u": {"min": _vector(u_min), "max": _vector(u_max)},
    }
    data["mpc"] = mpc
    if steady_state is not None or steady_guess is not None:
        data["steady_state"] = _steady(
            steady_state,
            steady_symbol,
            steady_guess,
            y_names,
            x_names,
            u_names,
            params,
            psym,
            taken,
            source,
        )
    data["design"] = design
    if scenario is not None:
        data["scenario"] = scenario
    return parse_spec(HEADER + dump_spec_tree(data, source), source=source)


def _steady(
    closed: tuple[Model, Model] | None,
    symbol: Any,
    guess: Mapping[str, Any] | None,
    y_names: list[str],
    x_names: list[str],
    u_names: list[str],
    params: Mapping[str, float],
    psym: Mapping[str, ca.SX],
    taken: set[str],
    source: str,
) -> dict[str, Any]:
    """The spec's ``steady_state`` mapping from ``(g_x, g_u)`` and the guess."""
    out: dict[str, Any] = {}
    if closed is not None:
        if not isinstance(closed, tuple | list) or len(closed) != 2:
            raise SpecError("steady_state", "expected the pair (g_x, g_u)", source)
        Y = ca.vertcat(*[ca.SX.sym(s) for s in y_names])
        syms = None if symbol is None else (symbol,)
        n, m = len(x_names), len(u_names)
        gx = _evaluate(
            closed[0], "g_x", "steady_state.x", (Y,), syms, params, psym, n, "the states", source
        )
        gu = _evaluate(
            closed[1], "g_u", "steady_state.u", (Y,), syms, params, psym, m, "the inputs", source
        )
        defs, (x_text, u_text) = _convert(
            [("g_x", "steady_state.x", gx), ("g_u", "steady_state.u", gu)],
            ca.vertcat(Y, *psym.values()),
            [*y_names, *psym],
            taken,
            "s",
            source,
        )
        if defs:
            out["definitions"] = dict(defs)
        out["x"] = dict(zip(x_names, x_text, strict=True))
        out["u"] = dict(zip(u_names, u_text, strict=True))
    if guess is not None:
        out["guess"] = {k: _vector(v) for k, v in dict(guess).items()}
    return out


def spec_to_yaml(spec: PlantSpec) -> str:
    """The YAML text of ``spec``: the file it was read from, or the text a Python-built
    spec (:func:`spec_from_casadi`, :func:`~rnmpct_cli.model.spec.spec_from_dict`) was
    validated as. :func:`~rnmpct_cli.model.spec.parse_spec` of it gives the same spec.

    Parameters
    ----------
    spec : PlantSpec
        A validated spec.

    Returns
    -------
    str
    """
    return spec.to_yaml()
