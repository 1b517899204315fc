"""docs/spec.md is the schema of rnmpct_cli.model.spec rendered, and the defaults it states
are the values the parser uses when a field is absent."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml

from rnmpct_cli.model.spec import SPEC_FIELDS, _default, parse_spec, spec_reference

ROOT = Path(__file__).resolve().parents[2]


def test_docs_spec_md_is_the_rendered_schema() -> None:
    text = (ROOT / "docs" / "spec.md").read_text(encoding="utf-8")
    assert text == spec_reference(), "regenerate: docs/spec.md = spec_reference()"
    for f in SPEC_FIELDS:
        assert f"| `{f.path}` |" in text


def test_schema_paths_are_unique() -> None:
    paths = [f.path for f in SPEC_FIELDS]
    assert len(paths) == len(set(paths))


def _keys(data: Any, prefix: str = "") -> set[str]:
    """Dotted paths of every key in a YAML document, ``[]`` for list items."""
    out: set[str] = set()
    if isinstance(data, dict):
        for k, v in data.items():
            path = f"{prefix}.{k}" if prefix else str(k)
            out.add(path)
            if not path.endswith(("definitions", "parameters", "rhs", "next")) and not (
                path.startswith("steady_state.") and path.count(".") == 1 and k in ("x", "u")
            ):
                out |= _keys(v, path)
    elif isinstance(data, list):
        for item in data:
            if isinstance(item, dict):
                out |= _keys(item, prefix + "[]")
    return out


def test_every_field_of_the_shipped_configs_is_in_the_schema() -> None:
    schema = {f.path for f in SPEC_FIELDS}
    for cfg in sorted((ROOT / "configs").glob("*.yaml")):
        used = _keys(yaml.safe_load(cfg.read_text(encoding="utf-8")))
        assert used <= schema, (cfg.name, used - schema)


def _without_options(text: str) -> str:
    data = yaml.safe_load(text)
    data["design"] = {"setpoints": {"region": data["design"]["setpoints"]["region"]}}
    data["dynamics"].pop("integrator", None)
    data["dynamics"].pop("substeps", None)
    return yaml.safe_dump(data, sort_keys=False)


def test_the_stated_defaults_are_the_parsed_ones() -> None:
    text = (ROOT / "configs" / "four_tank.yaml").read_text(encoding="utf-8")
    spec = parse_spec(_without_options(text))
    checked = 0
    for f in SPEC_FIELDS:
        parts = f.path.split(".")
        if parts[0] not in ("design", "dynamics") or f.required or not f.default:
            continue
        obj: Any = spec
        for part in parts:
            obj = getattr(obj, part, None)
        if obj is None:
            continue  # no value when absent (K, P, rho: "computed")
        assert _default(obj) == f.default, f.path
        checked += 1
    # lipschitz 7, terminal 5 (zeta and slack_rule: from the plant), setpoints 4,
    # max_tries/max_horizon/invariance_retry 3, integrator/substeps/time_unit 3
    assert checked == 22
