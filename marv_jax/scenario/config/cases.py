"""Named cases: a scenario file's ``cases:`` list, each the base with its ``set`` applied (like
``--set``), and the paths by which a case differs from its base."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import yaml
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.scenario.config.aero_tables import resolve_table_path
from marv_jax.scenario.config.errors import ConfigError
from marv_jax.scenario.config.load import validate
from marv_jax.scenario.config.schema import Scenario, resolved_dict
from marv_jax.scenario.config.yamlio import apply_overrides, read_yaml


def has_cases(path: str | Path) -> bool:
    """Whether a scenario file holds a ``cases:`` list (unreadable files: False, the loader
    reports them)."""
    try:
        data, _ = read_yaml(path)
    except ConfigError:
        return False
    return "cases" in data


def case_difference(base, sc) -> dict[str, Any]:
    """The YAML paths whose values differ between two scenarios → the values in ``sc``."""
    out: dict[str, Any] = {}

    def walk(a, b, prefix):
        for key in b:
            va, vb = a.get(key), b[key]
            path = f"{prefix}{key}"
            if isinstance(vb, dict) and isinstance(va, dict):
                walk(va, vb, path + ".")
            elif va != vb and key not in ("name", "description"):
                out[path] = vb

    walk(resolved_dict(base), resolved_dict(sc), "")
    return out


class CaseConfig(BaseModel):
    """One named variant of a scenario: ``set`` maps YAML paths to values (like ``--set``)."""

    model_config = ConfigDict(extra="forbid")
    name: str = Field(pattern=r"^[A-Za-z0-9_.-]+$")
    description: str = ""
    set: dict[str, Any] = Field(default_factory=dict)


def load_cases(path: str | Path, overrides: list[str] | None = None):
    """A scenario file's ``cases:`` → [(name, Scenario, nominal Scenario)].

    Each case is the base with its ``set`` applied, then the command-line overrides. A case
    varies the *plant*: the controller's nominal model is the base's (pass the third element as
    ``nominal`` to :func:`to_params`). A file without ``cases`` is one case named after it.
    """
    data, text = read_yaml(path)
    raw_cases = data.pop("cases", None)
    here = Path(path).resolve().parent
    base = validate(Scenario, resolve_table_path(apply_overrides(data, overrides or []), here),
                    str(path), text, overrides or ())
    if raw_cases is None:
        return [(base.name, base, base)]
    if not isinstance(raw_cases, list) or not raw_cases:
        raise ConfigError(f"{path}: key 'cases': must be a non-empty list of {{name, set}}")
    out = []
    for i, raw in enumerate(raw_cases):
        case = validate(CaseConfig, raw if isinstance(raw, dict) else {"name": raw}, str(path))
        sets = [f"{k}={yaml.safe_dump(v, default_flow_style=True).strip().removesuffix('...')}"
                .strip() for k, v in case.set.items()]
        merged = apply_overrides(data, sets + list(overrides or []),
                                 source=f"{path}: cases[{i}]")
        sc = validate(Scenario, resolve_table_path(merged, here), f"{path} (case '{case.name}')",
                      text)
        sc = sc.model_copy(update={"name": case.name,
                                   "description": case.description or sc.description})
        out.append((case.name, sc, base))
    names = [n for n, _, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: key 'cases': case names must be unique")
    return out
