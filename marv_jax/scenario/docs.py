"""The key reference of docs/yaml.md, generated from the pydantic schema.

Every key a file may hold is a field of a model (``config.Scenario``, ``config.Campaign``, a
dispersion entry, ``config.CaseConfig``, a bound of ``analysis.check``), so the reference is
read from them: its key, default, the values or constraint it is validated against, its unit
(from the key's suffix, ``UNITS``) and the field's description where it has one. The tables
stand between markers in docs/yaml.md; the prose around them is hand-written and kept.
``tools/yaml_reference.py`` rewrites them (``--check``: exit 1 when the file is not current).
"""

from __future__ import annotations

import enum
import json
import math
import re
import typing
from typing import Annotated, Any, Literal

from pydantic import BaseModel
from pydantic_core import PydanticUndefined

from marv_jax.scenario import config

# A key's unit from its suffix (the longest suffix that matches wins): the YAML units.
UNITS: dict[str, str] = {
    "_deg": "°", "_dps": "°/s", "_m": "m", "_mps": "m/s", "_mps2": "m/s²", "_s": "s",
    "_kg": "kg", "_kgm2": "kg·m²", "_m2": "m²", "_pa": "Pa", "_hz": "Hz", "_n": "N",
    "_w": "W", "_pct": "%", "_ppm": "ppm", "_urad": "µrad", "_arcsec": "″", "_dph": "°/h",
    "_deg_rthr": "°/√h",
}


def unit_of(key: str) -> str:
    """The unit a key's suffix names ('' for a dimensionless key or one without a suffix)."""
    best = ""
    for suffix in UNITS:
        if key.endswith(suffix) and len(suffix) > len(best):
            best = suffix
    return UNITS.get(best, "")


def _unwrap(tp: Any) -> Any:
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    return tp


def _submodel(tp: Any) -> type[BaseModel] | None:
    """The model a field holds (``Model`` or ``Model | None``), else None."""
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return tp
    models = [a for a in typing.get_args(tp) if isinstance(a, type) and issubclass(a, BaseModel)]
    return models[0] if len(models) == 1 and typing.get_origin(tp) is not list else None


def _type_text(tp: Any) -> str:
    """The values a field accepts, in words."""
    tp = _unwrap(tp)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        return " \\| ".join(f"`{m.value}`" for m in tp)
    origin, args = typing.get_origin(tp), typing.get_args(tp)
    if origin is Literal:
        return " \\| ".join(f"`{a}`" for a in args)
    if origin is list:
        return f"list of {_type_text(args[0])}" if args else "list"
    if origin is tuple:
        return "[" + ", ".join(_type_text(a) for a in args) + "]"
    if origin is dict:
        return "mapping"
    if args:  # a union
        return " or ".join(_type_text(a) for a in args if a is not type(None))
    return {float: "number", int: "integer", bool: "`true` \\| `false`", str: "text",
            type(None): "null"}.get(tp, getattr(tp, "__name__", str(tp)))


def _constraint(field) -> str:
    """The field's bounds (> 0, ≥ 0, < 2⁶³, …) and whether ``.inf`` is allowed."""
    parts = []
    for m in field.metadata:
        for attr, sign in (("gt", ">"), ("ge", "≥"), ("lt", "<"), ("le", "≤")):
            value = getattr(m, attr, None)
            if value is not None:
                parts.append(f"{sign} {_number(value)}")
        if getattr(m, "min_length", None):
            parts.append(f"≥ {m.min_length} item{'s' if m.min_length > 1 else ''}")
        if getattr(m, "pattern", None):
            parts.append(f"matches `{m.pattern}`")
        if getattr(m, "allow_inf_nan", None):
            parts.append("`.inf` allowed")
    return ", ".join(parts)


def _number(value: float) -> str:
    if isinstance(value, int) and value >= 2**32 and math.log2(value).is_integer():
        return f"2^{int(math.log2(value))}"
    return f"{value:g}" if isinstance(value, float) else str(value)


def _default_text(field) -> str:
    if field.is_required():
        return "**required**"
    value = field.default
    if value is PydanticUndefined and field.default_factory is not None:
        value = field.default_factory()
    if isinstance(value, BaseModel):
        return ""
    if isinstance(value, enum.Enum):
        value = value.value
    if isinstance(value, float):
        text = ".inf" if value == math.inf else f"{value:.10g}"
    elif isinstance(value, bool):
        text = "true" if value else "false"
    elif value is None:
        text = "(none)"
    elif isinstance(value, str):
        text = value if value else '""'
    else:
        text = json.dumps(value)
    return f"`{text}`"


def _cell(text: str) -> str:
    return re.sub(r"\s+", " ", text.replace("|", "\\|")).strip()


def key_rows(model: type[BaseModel], prefix: str = "", skip: typing.Container[str] = ()
             ) -> list[tuple[str, str, str, str, str]]:
    """(key, default, values, unit, description) of every key of ``model`` (its sections
    flattened into dotted keys), in the schema's order; keys in ``skip`` are left out."""
    rows = []
    for name, field in model.model_fields.items():
        key = f"{prefix}{name}"
        if key in skip:
            continue
        sub = _submodel(field.annotation)
        if sub is not None:
            if field.description:
                rows.append((key, _default_text(field), "mapping", "",
                             _cell(field.description)))
            rows += key_rows(sub, key + ".", skip)
            continue
        values = _type_text(field.annotation)
        constraint = _constraint(field)
        rows.append((key, _default_text(field), values + (f" ({constraint})" if constraint
                                                            else ""),
                     unit_of(name), _cell(field.description or "")))
    return rows


def table(rows: typing.Iterable[tuple[str, ...]],
          header: tuple[str, ...] = ("key", "default", "values", "unit", "description")) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for key, *rest in rows:
        lines.append("| " + " | ".join((f"`{key}`", *rest)) + " |")
    return "\n".join(lines)


def union_rows(members: typing.Sequence[type[BaseModel]], tag: str, prefix: str = ""
               ) -> list[tuple[str, str, str, str, str]]:
    """The keys of a discriminated union's members: the keys they share once, then each
    member's own (the description names the ``tag`` values that take the key)."""
    shared = set.intersection(*(set(m.model_fields) for m in members)) - {tag}
    rows, seen = [], set()
    tag_values = " \\| ".join(f"`{typing.get_args(m.model_fields[tag].annotation)[0]}`"
                              for m in members)
    rows.append((f"{prefix}{tag}", "**required**", tag_values, "", "the entry's kind"))
    for name in members[0].model_fields:
        if name in shared:
            rows += key_rows(members[0], prefix, skip=[f"{prefix}{k}" for k in
                                                        members[0].model_fields if k != name])
            seen.add(name)
    for m in members:
        value = typing.get_args(m.model_fields[tag].annotation)[0]
        doc = _cell((m.__doc__ or "").strip().split("\n\n")[0])
        for key, default, values, unit, desc in key_rows(m, prefix):
            name = key.removeprefix(prefix)
            if name in seen or name == tag:
                continue
            rows.append((key, default, values, unit,
                         _cell(f"{tag}: `{value}` — " + (desc or doc))))
    return rows


def union_members(tp: Any) -> list[type[BaseModel]]:
    """The models of a (list of a) discriminated union."""
    tp = _unwrap(tp)
    if typing.get_origin(tp) is list:
        tp = _unwrap(typing.get_args(tp)[0])
    return [a for a in typing.get_args(tp) if isinstance(a, type) and issubclass(a, BaseModel)]


def _first_paragraph(cls: type) -> str:
    return _cell((cls.__doc__ or "").strip().split("\n\n")[0])


def _docstring(cls: type) -> str:
    """A class's docstring as Markdown paragraphs (each reflowed to one line)."""
    text = re.sub(r":\w+:`", "`", (cls.__doc__ or "").strip())  # :class:`X` → `X`
    paragraphs = re.split(r"\n\s*\n", text)
    return "\n\n".join(re.sub(r"\s+", " ", p).strip() for p in paragraphs if p.strip())


def scenario_reference() -> str:
    """Every key of a scenario file (``config.Scenario``), one table per section (headed by
    its parameter class's docstring), and its ``cases:`` list."""
    top, parts = [], []
    for name, field in config.Scenario.model_fields.items():
        sub = _submodel(field.annotation)
        if sub is None:
            top += key_rows(config.Scenario, skip=[k for k in config.Scenario.model_fields
                                                   if k != name])
            continue
        cls = config.SECTIONS.get(name, sub)
        parts.append(f"### `{name}`\n\n{_docstring(cls)}\n\n"
                     + table(key_rows(config.Scenario,
                                      skip=[k for k in config.Scenario.model_fields
                                            if k != name])))
    cases: list[tuple[str, ...]] = [("cases", "(none)", "list of {name, description, set}", "",
              "scenarios only: named variants of the base, each its `set` of PATH: VALUE "
              "applied (like `--set`)")]
    cases += [(f"cases[].{k}", *rest) for k, *rest in key_rows(config.CaseConfig)]
    return "\n\n".join([f"### The top level\n\n{table(top)}", *parts,
                         f"### `requirements`\n\n{_first_paragraph(config.RequirementConfig)}"
                         "\n\n" + table(requirement_rows()),
                         f"### `cases`\n\n{_first_paragraph(config.CaseConfig)}\n\n"
                         + table(cases)])


def requirement_rows() -> list[tuple[str, str, str, str, str]]:
    """The keys of a ``requirements:`` entry, its span window's among them (``window``: a
    named window or the span's mapping)."""
    windows = " \\| ".join(f"`{w}`" for w in config.NAMED_WINDOWS)
    rows = []
    for key, default, values, unit, desc in key_rows(config.RequirementConfig,
                                                     "requirements[]."):
        if key == "requirements[].window":
            values = f"{windows} or {{from_s, to_s}}"
        rows.append((key, default, values, unit, desc))
    return rows


def campaign_table() -> str:
    """The keys a campaign adds to (or changes in) a scenario's, and its dispersion entries."""
    scenario = config.Scenario.model_fields
    rows = [r for r in key_rows(config.Campaign, skip=("dispersions",))
            if r[0].split(".")[0] not in scenario or r[0] in ("name", "seed", "air_normals",
                                                              "noise_seeds",
                                                              "noise_block_starts_s")]
    members = union_members(config.Campaign.model_fields["dispersions"].annotation)
    rows.append(("dispersions", "**required**", "list of entries (≥ 1 item)", "",
                 "the dispersed parameters (keys below, `dispersions[].…`)"))
    rows += union_rows(members, "dist", "dispersions[].")
    return table(rows)


def replace_between(text: str, name: str, body: str) -> str:
    """``text`` with what stands between ``<!-- BEGIN name … -->`` and ``<!-- END name -->``
    replaced by ``body`` (ValueError when a marker is missing)."""
    pattern = re.compile(rf"(<!-- BEGIN {name}\b[^>]*-->\n)(.*?)(<!-- END {name} -->)", re.S)
    if not pattern.search(text):
        raise ValueError(f"no <!-- BEGIN {name} --> … <!-- END {name} --> markers")
    return pattern.sub(lambda m: m.group(1) + body.rstrip("\n") + "\n" + m.group(3), text,
                       count=1)


__all__ = ["UNITS", "unit_of", "key_rows", "table", "union_rows", "union_members",
           "scenario_reference", "requirement_rows", "campaign_table", "replace_between"]
