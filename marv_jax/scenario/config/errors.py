"""ConfigError and its messages: each problem located at the file, the key and its line (or the
``--set`` item that wrote the key), pydantic's messages with hints (the known keys an unknown key
is close to, an angle's degree twin, the right spelling of an enum value's alias)."""

from __future__ import annotations

import difflib
import typing
from typing import Annotated, Any, Literal

import pydantic
import yaml
from pydantic import BaseModel

from marv_jax.model.types import Bandwidth, ControllerKind
from marv_jax.scenario.config.units import ANGLE_UNITS


class ConfigError(Exception):
    """A scenario or campaign that cannot be used; the message names the file and the key."""


def yaml_line(text: str | None, loc: tuple) -> int | None:
    """1-based line of the deepest key/item of ``loc`` (mapping keys and list indices)."""
    if text is None:
        return None
    try:
        node = yaml.compose(text)
    except yaml.YAMLError:
        return None
    line = None
    for key in loc:
        if isinstance(node, yaml.MappingNode):
            for k, v in node.value:
                if k.value == str(key):
                    line, node = k.start_mark.line + 1, v
                    break
            else:
                break
        elif isinstance(node, yaml.SequenceNode) and str(key).isdigit():
            idx = int(key)
            if idx >= len(node.value):
                break
            node = node.value[idx]
            line = node.start_mark.line + 1
        else:
            break
    return line


def _step(tp: Any, part: Any) -> Any:
    """The type one step down pydantic's error location ``part`` (a field name, a list index or
    a union's tag) from the model or annotation ``tp``; None where it cannot tell."""
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        field = tp.model_fields.get(str(part))
        return None if field is None else field.annotation
    args = typing.get_args(tp)
    if isinstance(part, int):
        return args[0] if typing.get_origin(tp) is list and args else None
    members = [typing.get_args(a)[0] if typing.get_origin(a) is Annotated else a for a in args]
    models = [m for m in members if isinstance(m, type) and issubclass(m, BaseModel)]
    for m in models:  # a discriminated union's tag (a dispersion's dist, a bound's statistic)
        if any(typing.get_origin(f.annotation) is Literal
               and typing.get_args(f.annotation) == (part,) for f in m.model_fields.values()):
            return m
    for m in models:  # Model | None
        if str(part) in m.model_fields:
            return m.model_fields[str(part)].annotation
    return None


def known_keys(model: type[BaseModel], loc: typing.Sequence) -> list[str] | None:
    """The keys the mapping at pydantic's error location ``loc`` accepts (None: not a
    mapping of known keys)."""
    tp: Any = model
    for part in loc:
        tp = _step(tp, part)
        if tp is None:
            return None
    while typing.get_origin(tp) is Annotated:
        tp = typing.get_args(tp)[0]
    if isinstance(tp, type) and issubclass(tp, BaseModel):
        return list(tp.model_fields)
    models = [a for a in typing.get_args(tp) if isinstance(a, type) and issubclass(a, BaseModel)]
    return list(models[0].model_fields) if len(models) == 1 else None


def did_you_mean(key: str, known: typing.Iterable[str]) -> str:
    """The hint for an unknown ``key`` among ``known`` ('' when none is close): its degree twin
    for a ``*_rad`` / ``*_radps`` key (YAML angles are degrees), else the known keys a few
    edits away (difflib)."""
    known = list(known)
    for si, yaml_suffix in ANGLE_UNITS:
        if key.endswith(si) and (twin := key[: -len(si)] + yaml_suffix) in known:
            return (f"; did you mean '{twin}'? (angles are degrees in YAML, "
                    f"converted to radians once)")
    close = difflib.get_close_matches(key, known, n=3, cutoff=0.75)
    if close:
        return "; did you mean " + " or ".join(f"'{c}'" for c in close) + "?"
    return ""


# Values a user may write for a switch that it does not have: (section, key) → value → hint
_TVB = (f"TVB (the time-varying bandwidth) is kind: {ControllerKind.TLC.value} with bandwidth: "
        f"{Bandwidth.DYNAMIC_PRESSURE.value} (ω_n scheduled on q: tvb_q_ref_pa, omega_n_min); "
        "tlc_tvb is only `marv compare --controllers`'s name for it")
_ENUM_HINTS = {
    ("controller", "kind"): {
        "tlc_tvb": _TVB, "tvb": _TVB,
        "dob": f"the disturbance observer is kind: {ControllerKind.TLC_DOB.value} (its "
               "bandwidth: dob_omega)"},
    ("controller", "bandwidth"): {"tvb": _TVB, "tlc_tvb": _TVB},
}


def error_message(model: type[BaseModel], e: dict, loc: tuple) -> str:
    """pydantic's message of the error ``e`` (at the cleaned ``loc``) with a hint: the keys an
    unknown key is close to, the right spelling of a known alias of an enum value."""
    msg = e["msg"]
    if e["type"] == "extra_forbidden" and e["loc"]:
        known = known_keys(model, e["loc"][:-1])
        if known is not None:
            key = str(e["loc"][-1])
            where = f"'{'.'.join(str(x) for x in loc[:-1])}'" if loc[:-1] else "the top level"
            msg += f": {where} has no key '{key}'" + did_you_mean(key, known)
    elif e["type"] == "enum" and isinstance(e.get("input"), str):
        hint = _ENUM_HINTS.get(tuple(str(x) for x in loc[-2:]), {}).get(e["input"])
        if hint:
            msg += f" ({hint})"
    return msg


def format_validation_error(err: pydantic.ValidationError, source: str, text: str | None,
                            overrides: typing.Sequence[str] = (),
                            model: type[BaseModel] | None = None) -> str:
    problems = []
    for e in err.errors():
        loc = tuple(str(x) for x in e["loc"])
        problems.append((loc, e["msg"] if model is None else error_message(model, e, loc)))
    return str(config_error(problems, source, text, overrides))


def _override_for(key: str, overrides: typing.Sequence[str]) -> str | None:
    """The last ``--set PATH=VALUE`` item whose PATH is ``key`` or contains it."""
    for item in reversed(list(overrides)):
        path = item.split("=", 1)[0].strip()
        if key == path or key.startswith(path + "."):
            return item
    return None


def _override_under(key: str, overrides: typing.Sequence[str]) -> str | None:
    """The last ``--set PATH=VALUE`` item whose PATH lies under ``key`` (it wrote the key)."""
    for item in reversed(list(overrides)):
        if item.split("=", 1)[0].strip().startswith(key + "."):
            return item
    return None


def config_error(problems: list[tuple[tuple, str]], source: str, text: str | None,
                 overrides: typing.Sequence[str] = (), prefix: tuple = ()) -> ConfigError:
    """ConfigError naming, for each problem, the file, the key path and (when the YAML has it)
    the line — or the command-line ``--set`` item of ``overrides`` that set that key (the file's
    line holds a value the run never saw). The one formatter of validation errors (the
    campaign, the scenario, the bounds of ``marv check``); ``prefix`` is prepended to the key
    shown (a ``bounds:`` list inside a campaign), not to the path looked up in ``text``."""
    lines = []
    for loc, msg in problems:
        key = ".".join(str(x) for x in prefix + tuple(loc)) if (loc or prefix) else "(top level)"
        item = _override_for(key, overrides) if loc else None
        line = yaml_line(text, loc) if loc else None
        if item is None and loc and line is None:  # a key only the command line wrote into
            item = _override_under(key, overrides)
        if item is not None:
            lines.append(f"--set {item}: key '{key}' (command line): {msg}")
            continue
        where = f" (line {line})" if line is not None else ""
        lines.append(f"{source}: key '{key}'{where}: {msg}")
    return ConfigError("\n".join(lines))
