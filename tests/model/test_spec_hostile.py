"""Hostile specs: a mutation fuzzer with a fixed seed and hypothesis strategies.

Every malformed spec must be refused with a typed error (a :class:`RnmpctError`, which the
CLI turns into one line and exit code 2) or, when the mutation is harmless, accepted, and
then everything the design needs before its first step must pass (the plant builds, its
memory estimate is known and fits). Nothing else may escape: no other exception, no hang.
Most cases run the validator in this process; a sample runs the CLI (``design all``) to
see the one line on stderr, the exit code and that nothing is written.
"""

from __future__ import annotations

import copy
import enum
import math
import os
import random
import subprocess
import sys
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
import yaml
from hypothesis import HealthCheck, example, given, settings
from hypothesis import strategies as st

from rnmpct_cli.errors import RnmpctError, SpecError
from rnmpct_cli.limits import check_memory, design_memory
from rnmpct_cli.model.plant import build_plant
from rnmpct_cli.model.spec import parse_spec

ROOT = Path(__file__).resolve().parents[2]
BASES = {
    "chemostat": ROOT / "tests" / "data" / "chemostat_coarse.yaml",
    "four_tank": ROOT / "configs" / "four_tank.yaml",
    "pendulum": ROOT / "configs" / "pendulum.yaml",
}
SEED = 20261216
N_TREE = 170  # tree mutations; plus the text mutations below


class Outcome(enum.Enum):
    """What the validation made of a spec: decided by the type raised, never by the text."""

    REFUSED = "refused"  # a RnmpctError: the CLI says one line, exit 2
    ACCEPTED = "accepted"  # a PlantSpec whose plant builds and whose memory estimate fits


@dataclass(frozen=True)
class Case:
    name: str
    text: str


_DUMPER = getattr(yaml, "CSafeDumper", yaml.SafeDumper)  # libyaml: the same text, faster


def _dump(tree: Any) -> str:
    return yaml.dump(tree, Dumper=_DUMPER, sort_keys=False, allow_unicode=True)


def _base_trees() -> dict[str, Any]:
    return {k: yaml.safe_load(p.read_text(encoding="utf-8")) for k, p in BASES.items()}


def _paths(node: Any, path: tuple = ()) -> Iterator[tuple]:
    yield path
    if isinstance(node, dict):
        for k, v in node.items():
            yield from _paths(v, (*path, k))
    elif isinstance(node, list):
        for i, v in enumerate(node):
            yield from _paths(v, (*path, i))


def _get(tree: Any, path: tuple) -> Any:
    for k in path:
        tree = tree[k]
    return tree


def _set(tree: Any, path: tuple, value: Any) -> None:
    _get(tree, path[:-1])[path[-1]] = value


_JUNK = [
    "+",
    "*(",
    ")",
    " ** ",
    "__import__('os').system('true')",
    ".real",
    "lambda: 0",
    "[1, 2]",
    "'text'",
    " if 1 else 0",
    " + zz_unknown",
    "; 1",
    " + 1/0",
    " + 9**9**9**9",
    " + sqrt(-1)",
    " + exp(1e6)",
    "(" * 200,
    " + " + "+".join(["1"] * 3000),
]


def _mutators() -> dict[str, Callable[[Any, tuple, random.Random], Any]]:
    """name -> (tree, path, rng) -> new value at path, or _DELETE; None: does not apply."""

    def number(v: Any) -> bool:
        return isinstance(v, int | float) and not isinstance(v, bool)

    def delete(v, path, rng):
        return _DELETE if path else None

    def retype(v, path, rng):
        return rng.choice(["abc", [], {}, None, True, [[1]], {"a": 1}, "1e3"])

    def negate(v, path, rng):
        return -v if number(v) and v != 0 else None

    def nan(v, path, rng):
        return rng.choice([math.nan, math.inf, -math.inf]) if number(v) else None

    def huge(v, path, rng):
        if isinstance(v, int) and not isinstance(v, bool):
            return rng.choice([10**9, 10**12, 2**64, 10**400])
        return rng.choice([1e300, -1e300, 1e-320]) if number(v) else None

    def zero(v, path, rng):
        return 0 if number(v) and v != 0 else None

    def fraction(v, path, rng):
        return v + 0.5 if isinstance(v, int) and not isinstance(v, bool) else None

    def break_expr(v, path, rng):
        if not isinstance(v, str) or not path or path[0] in ("name", "description"):
            return None
        junk = rng.choice(_JUNK)
        return junk + v if junk.startswith("(") else v + junk

    def swap_bounds(v, path, rng):
        if isinstance(v, dict) and "min" in v and "max" in v:
            return {**v, "min": v["max"], "max": v["min"]}
        return None

    def length(v, path, rng):
        if isinstance(v, list) and v and all(number(e) for e in v):
            return v[:-1] if rng.random() < 0.5 else [*v, v[-1]]
        return None

    def unknown_key(v, path, rng):
        return (
            {**v, rng.choice(["extra", "Ts ", "mpc", "__class__"]): 1}
            if isinstance(v, dict)
            else None
        )

    def empty(v, path, rng):
        return type(v)() if isinstance(v, list | dict | str) else None

    def lookalike(v, path, rng):
        if isinstance(v, str) and v.isidentifier() and path and path[-1] == "name":
            return v[:-1] + {"a": "а", "e": "е", "o": "о"}.get(v[-1], "\uff41")
        return None

    return {
        f.__name__: f
        for f in (delete, retype, negate, nan, huge, zero, fraction, break_expr, swap_bounds,
                  length, unknown_key, empty, lookalike)
    }  # fmt: skip


_DELETE = object()


def tree_mutations(seed: int = SEED, count: int = N_TREE) -> list[Case]:
    """``count`` distinct malformed specs, each one mutation of a base spec's tree."""
    rng = random.Random(seed)
    bases = _base_trees()
    muts = _mutators()
    out: dict[str, Case] = {}
    tries = 0
    while len(out) < count and tries < 50 * count:
        tries += 1
        base_name = rng.choice(sorted(bases))
        tree = copy.deepcopy(bases[base_name])
        path = rng.choice(list(_paths(tree)))
        mut_name = rng.choice(sorted(muts))
        new = muts[mut_name](_get(tree, path), path, rng)
        if new is None:
            continue
        if new is _DELETE:
            parent = _get(tree, path[:-1])
            del parent[path[-1]]
        elif path:
            _set(tree, path, new)
        else:
            tree = new
        text = _dump(tree)
        out.setdefault(text, Case(f"{base_name}:{mut_name}:{'.'.join(map(str, path))}", text))
    return list(out.values())


def text_mutations() -> list[Case]:
    """Malformed texts a tree cannot express: YAML-level attacks."""
    four = BASES["four_tank"].read_text(encoding="utf-8")
    chem = BASES["chemostat"].read_text(encoding="utf-8")
    cases = [
        ("duplicate-key", chem.replace("  rhs:\n", "  rhs:\n    X: 0\n", 1)),
        ("nested-500", "a: " + "[" * 500 + "]" * 500),
        ("nested-maps", "".join(f"{' ' * i}k{i}:\n" for i in range(200)) + " " * 200 + "v: 1"),
        ("python-tag", "!!python/object/apply:os.system ['true']\n"),
        ("python-name", chem.replace("name: chemostat", "name: !!python/name:os.system", 1)),
        (
            "alias-bomb",
            "a: &a [1,1,1,1,1,1,1,1]\nb: &b [*a,*a,*a,*a,*a,*a,*a,*a]\n"
            "c: &c [*b,*b,*b,*b,*b,*b,*b,*b]\nd: &d [*c,*c,*c,*c,*c,*c,*c,*c]\n"
            "states: [*d,*d,*d,*d,*d,*d,*d,*d]\n",
        ),
        ("binary", "\x00\x01\x02"),
        ("tabs", chem.replace("  ", "\t")),
        ("not-a-mapping", "- 1\n- 2\n"),
        ("empty", ""),
        ("scalar", "42"),
        ("truncated", four[: len(four) // 2]),
        ("bom-and-crlf", "\ufeff" + chem.replace("\n", "\r\n")),
        ("fullwidth-key", chem.replace("dynamics:", "ｄynamics:", 1)),
        ("inf-constant", chem.replace("mumax: 0.53", "mumax: 1/0", 1)),
        ("huge-substeps", chem.replace("substeps: 2", "substeps: 1e9", 1)),
        ("huge-int-substeps", chem.replace("substeps: 2", "substeps: 1000000000", 1)),
        ("huge-grid", chem.replace("design:\n", "design:\n  lipschitz: {grid: 1000000000}\n", 1)),
        ("huge-random", chem.replace("design:\n", "design:\n  lipschitz: {random: 10**12}\n", 1)),
        ("huge-tries", chem.replace("design:\n", "design:\n  max_tries: 1000000000\n", 1)),
        ("w-bound-1e300", chem.replace("bound: 0.05", "bound: 1e300", 1)),
        ("horizon-1e9", chem.replace("horizon: 3", "horizon: 1000000000", 1)),
    ]
    return [Case(name, text) for name, text in cases]


def classify(text: str) -> Outcome:
    """The outcome of a spec text, by the type raised; anything else propagates."""
    try:
        spec = parse_spec(text, source="fuzz.yaml")
        build_plant(spec)
        check_memory(design_memory(spec))
    except RnmpctError as exc:
        assert "\n" not in str(exc), str(exc)  # one line on stderr
        if isinstance(exc, SpecError):
            assert exc.field and exc.source == "fuzz.yaml"
        return Outcome.REFUSED
    return Outcome.ACCEPTED


@pytest.fixture(scope="module")
def cases() -> list[Case]:
    return tree_mutations() + text_mutations()


@pytest.fixture(scope="module")
def outcomes(cases: list[Case]) -> dict[str, Outcome | str]:
    """Outcome per case; an escaped exception is recorded as its type and message."""
    res: dict[str, Outcome | str] = {}
    for case in cases:
        try:
            res[case.name] = classify(case.text)
        except Exception as exc:  # the failure the suite exists to find
            res[case.name] = f"{type(exc).__name__}: {exc}"[:300]
    return res


def test_the_fuzzer_is_reproducible_and_large_enough(cases: list[Case]) -> None:
    assert len(cases) >= 150 + len(text_mutations()) - 10
    assert len({c.text for c in cases}) == len(cases)
    again = tree_mutations()
    assert [c.text for c in again] == [c.text for c in cases[: len(again)]]
    kinds = {c.name.split(":")[1] for c in cases[: len(again)]}
    assert len(kinds) >= 12, kinds  # every kind of mutation occurs


def test_no_malformed_spec_escapes_as_an_untyped_exception(
    outcomes: dict[str, Outcome | str],
) -> None:
    escaped = {k: v for k, v in outcomes.items() if not isinstance(v, Outcome)}
    assert not escaped, escaped
    refused = sum(v is Outcome.REFUSED for v in outcomes.values())
    assert refused >= 120, refused  # most mutations are real errors


def test_the_text_attacks_are_all_refused(outcomes: dict[str, Outcome | str]) -> None:
    harmless = {"bom-and-crlf"}  # the same spec in another encoding of lines
    for case in text_mutations():
        want = Outcome.ACCEPTED if case.name in harmless else Outcome.REFUSED
        assert outcomes[case.name] is want, (case.name, outcomes[case.name])


def _rnmpct() -> list[str]:
    script = Path(sys.executable).with_name("rnmpct")
    return [str(script)] if script.is_file() else [sys.executable, "-m", "rnmpct_cli"]


def _cli_sample(cases: list[Case], outcomes: dict[str, Outcome | str], k: int) -> list[Case]:
    """``k`` refused cases, a fixed sample (the same on every run)."""
    refused = [c for c in cases if outcomes[c.name] is Outcome.REFUSED]
    return random.Random(SEED).sample(refused, 12)[:k] if k <= 4 else \
        random.Random(SEED).sample(refused, 12)[4:]  # fmt: skip


def _through_the_cli(sample: list[Case], tmp_path: Path) -> None:
    """``design all`` on each (two at a time): exit 2, exactly one line on stderr, no
    traceback, nothing written beside the spec."""
    env = {**os.environ, "COLUMNS": "200"}
    for i in range(0, len(sample), 2):
        procs = []
        for k, case in enumerate(sample[i : i + 2]):
            work = tmp_path / f"{i}-{k}"
            work.mkdir()
            (work / "spec.yaml").write_text(case.text, encoding="utf-8")
            cmd = [*_rnmpct(), "design", "all", "spec.yaml", "-o", "out/d.h5"]
            procs.append((case, work, subprocess.Popen(
                cmd, cwd=work, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                text=True,
            )))  # fmt: skip
        for case, work, proc in procs:
            out, err = proc.communicate(timeout=300)
            assert proc.returncode == 2, (case.name, err, out)
            assert "Traceback" not in out + err, (case.name, err)
            lines = err.strip().splitlines()
            assert len(lines) == 1 and lines[0].startswith("error: "), (case.name, err)
            assert sorted(p.name for p in work.iterdir()) == ["spec.yaml"], case.name


def test_a_sample_through_the_cli_is_one_line_exit_2_and_writes_nothing(
    cases: list[Case], outcomes: dict[str, Outcome | str], tmp_path: Path
) -> None:
    _through_the_cli(_cli_sample(cases, outcomes, 4), tmp_path)


@pytest.mark.slow
def test_a_larger_sample_through_the_cli(
    cases: list[Case], outcomes: dict[str, Outcome | str], tmp_path: Path
) -> None:
    _through_the_cli(_cli_sample(cases, outcomes, 8), tmp_path)


# ------------------------------------------------------------------ hypothesis

_leaf = (
    st.none()
    | st.booleans()
    | st.integers(min_value=-(10**30), max_value=10**30)
    | st.floats(allow_nan=True, allow_infinity=True)
    | st.text(max_size=30)
)
_value = st.recursive(
    _leaf, lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=8), c, max_size=4),
    max_leaves=12,
)  # fmt: skip
_CHEM = yaml.safe_load(BASES["chemostat"].read_text(encoding="utf-8"))
_CHEM_PATHS = [p for p in _paths(_CHEM) if p]


@settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(where=st.sampled_from(_CHEM_PATHS), value=_value)
@example(where=("states", 0), value={"\n": None})  # a key with a newline: one line still
def test_any_value_anywhere_is_refused_or_accepted(where: tuple, value: Any) -> None:
    tree = copy.deepcopy(_CHEM)
    _set(tree, where, value)
    assert isinstance(classify(_dump(tree)), Outcome)


@settings(max_examples=40, deadline=None)
@given(expr=st.text(alphabet="XSDw0123456789.+-*/()^, eE_abcsqrtxpn", min_size=1, max_size=40))
def test_any_rate_expression_is_refused_or_accepted(expr: str) -> None:
    tree = copy.deepcopy(_CHEM)
    tree["dynamics"]["rhs"]["X"] = expr
    assert isinstance(classify(_dump(tree)), Outcome)
