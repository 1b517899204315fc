"""The public API (``rnmpct_cli.__all__``): everything named exists, is documented, and every
public function or method documents every one of its parameters (numpydoc ``Parameters``)."""

from __future__ import annotations

import dataclasses
import enum
import importlib
import inspect
import re

import pytest

#: The top-level API and each sub-package's: every name in their ``__all__`` is public.
PACKAGES = ["rnmpct_cli"] + [
    f"rnmpct_cli.{sub}"
    for sub in ("model", "sets", "design", "certify", "verify", "control", "sim", "io", "runtime")
]

_HEADER = re.compile(r"^\s*(Parameters|Attributes)\s*\n\s*-{3,}\s*$", re.M)
_SECTION = re.compile(r"^\s*[A-Z][a-z]+( [A-Z]?[a-z]+)?\s*\n\s*-{3,}\s*$", re.M)


def documented_names(doc: str) -> set[str]:
    """Names in the ``Parameters`` and ``Attributes`` sections of a numpydoc docstring."""
    doc = inspect.cleandoc(doc)
    names: set[str] = set()
    for m in _HEADER.finditer(doc):
        rest = doc[m.end() :]
        nxt = _SECTION.search(rest)
        body = rest[: nxt.start()] if nxt else rest
        for line in body.splitlines():
            if line and not line[0].isspace():
                head = line.split(":")[0] if ":" in line else line
                names.update(n.strip().lstrip("*") for n in head.split(","))
    return names


def parameters(fn) -> list[str]:
    skip = {"self", "cls"}
    out = []
    for p in inspect.signature(fn).parameters.values():
        if p.name in skip or p.kind in (p.VAR_POSITIONAL, p.VAR_KEYWORD):
            continue
        out.append(p.name)
    return out


def public_objects():
    """``(qualified name, object)`` of every name in the ``__all__`` of :data:`PACKAGES`."""
    for pkg in PACKAGES:
        module = importlib.import_module(pkg)
        for name in module.__all__:
            yield f"{pkg}.{name}", getattr(module, name)


def public_callables():
    seen = set()
    for name, obj in public_objects():
        if id(obj) in seen:
            continue
        seen.add(id(obj))
        if inspect.isfunction(obj):
            yield name, obj, obj.__doc__
        elif inspect.isclass(obj) and not issubclass(obj, enum.Enum | Exception):
            if not dataclasses.is_dataclass(obj):
                # numpydoc puts constructor parameters in the class docstring
                yield name, obj.__init__, obj.__doc__
            for attr, member in vars(obj).items():
                if not attr.startswith("_") and inspect.isfunction(member):
                    yield f"{name}.{attr}", member, member.__doc__


def test_doc_parser_reads_numpydoc() -> None:
    doc = """Summary.

    Parameters
    ----------
    a, b : float
        Two numbers.
    c : (n,) array
        A vector.
    *args
        Rest.

    Returns
    -------
    x : float
    """
    assert documented_names(doc) == {"a", "b", "c", "args"}


def test_everything_in_all_exists_and_is_documented() -> None:
    for pkg in PACKAGES:
        names = importlib.import_module(pkg).__all__
        assert len(names) == len(set(names)), pkg
    for name, obj in public_objects():
        if callable(obj):
            assert (obj.__doc__ or "").strip(), f"{name} has no docstring"


@pytest.mark.parametrize(
    "name, fn, doc", list(public_callables()), ids=lambda v: v if isinstance(v, str) else ""
)
def test_public_function_documents_every_parameter(name, fn, doc) -> None:
    missing = [p for p in parameters(fn) if p not in documented_names(doc or "")]
    assert not missing, f"{name}: parameters not documented: {missing}"


def test_dataclasses_document_their_fields() -> None:
    for name, obj in public_objects():
        if inspect.isclass(obj) and dataclasses.is_dataclass(obj):
            doc = obj.__doc__ or ""
            undocumented = [
                f.name
                for f in dataclasses.fields(obj)
                if f.name not in documented_names(doc) and f"``{f.name}``" not in doc
            ]
            assert not undocumented, f"{name}: fields not documented: {undocumented}"


ROOT = __import__("pathlib").Path(__file__).resolve().parents[1]


def resolve(dotted: str):
    """Import the longest module prefix of ``dotted`` and walk the rest as attributes."""
    import importlib

    parts = dotted.split(".")
    for k in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module(".".join(parts[:k]))
        except ModuleNotFoundError:
            continue
        for attr in parts[k:]:
            obj = getattr(obj, attr)
        return obj
    raise ModuleNotFoundError(dotted)


def test_every_function_named_in_the_method_page_exists() -> None:
    """docs/method.md maps each equation to the function implementing it: none may be stale."""
    text = (ROOT / "docs" / "method.md").read_text()
    names = set(re.findall(r"`(rnmpct_cli(?:\.\w+)+)`", text))
    assert len(names) > 20
    for dotted in sorted(names):
        assert callable(resolve(dotted)), dotted


OUTSIDE = ("../" + "shared", "DESIGN" + ".md")  # spelled apart so this file does not match


def test_the_repository_stands_on_its_own() -> None:
    """No file of the project points at material outside the repository."""
    import subprocess

    files = subprocess.run(
        ["git", "ls-files"], cwd=ROOT, capture_output=True, text=True, check=True
    ).stdout.split()
    offenders = []
    for name in files:
        path = ROOT / name
        if not path.is_file():  # deleted in the work tree, not yet committed
            continue
        if path.suffix not in {".py", ".md", ".yaml", ".toml", ".txt"} and name != ".ci/run":
            continue
        text = path.read_text(encoding="utf-8", errors="replace")
        if any(word in text for word in OUTSIDE):
            offenders.append(name)
    assert not offenders, offenders


#: Which sub-packages each may import (relative imports, at any depth of a module).
ALLOWED = {
    "errors": set(),
    "_version": set(),
    "_format": set(),
    "_build": set(),  # a leaf: the cache directory and C compiler of compiled code
    "limits": {"errors"},  # a leaf beside errors.py: the maxima of the size options
    "executor": {"errors"},  # a leaf beside errors.py: where batches of evaluations run
    "model": {"errors", "_format", "limits"},
    "sets": {"errors", "_format"},
    "design": {"errors", "_format", "model", "sets", "executor"},
    "certify": {"errors", "_format", "_build", "model", "sets", "design", "executor"},
    "verify": {"errors", "_format", "_version", "model", "sets", "design", "certify", "executor"},
    "control": {"errors", "_format", "_build", "model", "sets", "design"},
    "io": {"errors", "_format", "_version", "model", "sets", "design"},
    "sim": {"errors", "_format", "_version", "model", "sets", "design", "control", "io"},
    "runtime": {
        "errors", "_format", "_version", "model", "sets", "design", "control", "io", "sim",
    },
}  # fmt: skip
#: The one upward edge, documented in the README: certified Lipschitz tables (Algorithm
#: alg:lipschitz) call the interval branch and bound, which needs nothing of design/.
EXCEPTIONS = {("design/lipschitz.py", "certify")}


def test_sub_packages_are_layered() -> None:
    import ast

    pkg = ROOT / "rnmpct_cli"
    bad = []
    for path in sorted(pkg.rglob("*.py")):
        rel = path.relative_to(pkg)
        if len(rel.parts) == 1:
            continue  # cli.py, errors.py, _version.py, __init__.py, __main__.py
        me = rel.parts[0]
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 2 and node.module:
                dep = node.module.split(".")[0]
                ok = dep in ALLOWED[me] or (rel.as_posix(), dep) in EXCEPTIONS
                if not ok:
                    bad.append(f"{rel}: imports {dep}")
    assert not bad, bad
