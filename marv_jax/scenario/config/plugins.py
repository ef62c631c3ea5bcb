"""Autopilot plug-ins at the YAML boundary (docs/autopilot.md): ``controller.entry`` → the
object (imported with importlib, or found in the entry-point group ``marv_jax.autopilots``),
its protocol checked without tracing it, its gains (``controller.gains.NAME``) checked against
its ``Gains`` dataclass, and the gains' values as arrays. JAX is not imported here (a plug-in's
own module may import it when it is loaded)."""

from __future__ import annotations

import dataclasses
import difflib
import importlib
import importlib.metadata
import math
from typing import Any

import numpy as np

from marv_jax.model.types import ControllerKind

ENTRY_POINT_GROUP = "marv_jax.autopilots"
GAIN_PREFIX = "controller.gains."

_INSTANCES: dict[type, Any] = {}  # a class named by an entry → its one instance (hashable, static)


class PluginError(Exception):
    """An entry that cannot be used: the message names the entry and the reason."""


def did_you_mean(name: str, known) -> str:
    """' (did you mean …?)' for the known gains close to ``name`` ('' when none is)."""
    close = difflib.get_close_matches(name, list(known), n=3, cutoff=0.6)
    return f" (did you mean {', '.join(close)}?)" if close else ""


def load_autopilot(entry: str) -> Any:
    """The autopilot an entry names: ``package.module:Name`` (``Name`` may be dotted), or the
    name of an entry point of the group ``marv_jax.autopilots``. A class is instantiated once
    (with no arguments), so that every load gives the same static object. PluginError says why
    not (an import that fails, a missing attribute, an unknown entry-point name)."""
    if ":" not in entry:
        found = [ep for ep in importlib.metadata.entry_points(group=ENTRY_POINT_GROUP)
                 if ep.name == entry]
        if not found:
            raise PluginError(f"'{entry}' is neither 'package.module:Name' nor an entry point of "
                              f"the group '{ENTRY_POINT_GROUP}'")
        entry = found[0].value
    module_name, _, attr = entry.partition(":")
    try:
        obj: Any = importlib.import_module(module_name)
    except Exception as exc:  # noqa: BLE001 — any failure of the user's module is reported
        raise PluginError(f"cannot import module '{module_name}' ({type(exc).__name__}: "
                          f"{exc})") from None
    for part in attr.split("."):
        if not hasattr(obj, part):
            raise PluginError(f"module '{module_name}' has no attribute '{attr}'")
        obj = getattr(obj, part)
    if isinstance(obj, type):
        if obj not in _INSTANCES:
            try:
                _INSTANCES[obj] = obj()
            except Exception as exc:  # noqa: BLE001
                raise PluginError(f"cannot instantiate '{attr}' with no arguments "
                                  f"({type(exc).__name__}: {exc})") from None
        obj = _INSTANCES[obj]
    return obj


def protocol_problem(obj: Any) -> str | None:
    """Why ``obj`` does not follow the autopilot protocol (model.autopilot.Autopilot), or None:
    ``n_states`` an int ≥ 0, ``Gains`` a frozen dataclass, ``init`` and ``step`` callable."""
    n = getattr(obj, "n_states", None)
    if isinstance(n, bool) or not isinstance(n, int) or n < 0:
        return f"its n_states must be an int ≥ 0 (the size of its state), not {n!r}"
    gains = getattr(obj, "Gains", None)
    if not (isinstance(gains, type) and dataclasses.is_dataclass(gains)
            and gains.__dataclass_params__.frozen):  # type: ignore[attr-defined]
        return ("its Gains must be a frozen dataclass type (decorate it with "
                "marv_jax.numerics.tree.pytree_dataclass)")
    for name in ("init", "step"):
        if not callable(getattr(obj, name, None)):
            return f"it has no callable '{name}'"
    try:
        hash(obj)
    except TypeError:
        return "it must be hashable (it is a static part of the parameters: a frozen dataclass)"
    return None


def gain_fields(obj: Any) -> dict[str, dataclasses.Field]:
    """The YAML gains of a plug-in: its ``Gains``' non-static fields by name."""
    return {f.name: f for f in dataclasses.fields(obj.Gains) if not f.metadata.get("static")}


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    if f.default_factory is not dataclasses.MISSING:
        return f.default_factory()
    return dataclasses.MISSING


def gain_problems(obj: Any, given: dict[str, Any]) -> list[tuple[str, str]]:
    """(gain name, why) for each gain of ``given`` (the YAML's) that ``obj`` does not have, of
    a shape other than its default's, or that the YAML must give and does not."""
    fields = gain_fields(obj)
    out = []
    for name, value in given.items():
        if name not in fields:
            out.append((name, f"unknown gain '{name}' of the autopilot (its gains: "
                              f"{', '.join(fields) or 'none'})" + did_you_mean(name, fields)))
            continue
        default = _default(fields[name])
        if default is not dataclasses.MISSING and np.shape(default) != np.shape(value):
            out.append((name, f"gain '{name}' has shape {np.shape(value)}, the autopilot's "
                              f"default {np.shape(default)}"))
        elif not np.all(np.isfinite(np.asarray(value, dtype=float))):
            out.append((name, f"gain '{name}' must be finite"))
    for name, f in fields.items():
        if name not in given and _default(f) is dataclasses.MISSING:
            out.append((name, f"the autopilot's gain '{name}' has no default: set it"))
    return out


def gain_value(sc, name: str) -> float:
    """The scenario's value of gain ``name`` (given, or the plug-in's default; NaN when the
    entry or the gain is unknown: the checks report those)."""
    k = sc.controller
    given = k.gains or {}
    if name in given:
        return float(given[name])
    try:
        f = gain_fields(load_autopilot(k.entry)).get(name)
    except (PluginError, TypeError, AttributeError):
        return math.nan
    value = None if f is None else _default(f)
    return math.nan if value is None or value is dataclasses.MISSING else float(value)


def gains_params(obj: Any, given: dict[str, Any] | None, dtype) -> Any:
    """The plug-in's ``Gains`` with every gain an array of ``dtype`` (the YAML's value or the
    default)."""
    import jax.numpy as jnp

    given = given or {}
    kwargs = {}
    for name, f in gain_fields(obj).items():
        value = given[name] if name in given else _default(f)
        kwargs[name] = jnp.asarray(np.asarray(value, dtype=float), dtype=dtype)
    return obj.Gains(**kwargs)


def plugin_states(k) -> int:
    """``n_states`` of the plug-in of a (validated) controller section; 0 if it cannot load."""
    try:
        return int(load_autopilot(k.entry).n_states)
    except (PluginError, TypeError, ValueError, AttributeError):
        return 0


def plugin_problems(sc) -> list[tuple[tuple, str]]:
    """The plug-in checks of a scenario or campaign, each at its key: an entry that is missing,
    cannot be loaded or does not follow the protocol, an unknown or misshapen gain, a dispersed
    gain the autopilot does not have; ``entry``/``gains`` given for a built-in kind."""
    k = sc.controller
    if k.kind != ControllerKind.PLUGIN:
        out = []
        if k.entry is not None:
            out.append((("controller", "entry"), f"controller.entry is for kind: plugin (the kind "
                                                 f"is '{k.kind}')"))
        if k.gains:
            out.append((("controller", "gains"), f"controller.gains is for kind: plugin (the "
                                                 f"kind is '{k.kind}'; its gains are "
                                                 "controller.zeta, controller.omega_n, …)"))
        for i, d in enumerate(getattr(sc, "dispersions", None) or ()):
            for path in d.targets:
                if path.startswith(GAIN_PREFIX):
                    out.append((("dispersions", i), f"'{path}' is a plug-in's gain: "
                                                    f"controller.kind is '{k.kind}'"))
        return out
    if k.entry is None:
        return [(("controller", "entry"), "kind: plugin needs controller.entry "
                                          "('package.module:Name')")]
    try:
        obj = load_autopilot(k.entry)
    except PluginError as exc:
        return [(("controller", "entry"), f"entry '{k.entry}': {exc}")]
    why = protocol_problem(obj)
    if why is not None:
        return [(("controller", "entry"), f"entry '{k.entry}' is not an autopilot "
                                          f"(docs/autopilot.md): {why}")]
    out = [(("controller", "gains", name), f"entry '{k.entry}': {msg}")
           for name, msg in gain_problems(obj, k.gains or {})]
    fields = gain_fields(obj)
    for i, d in enumerate(getattr(sc, "dispersions", None) or ()):
        for path in d.targets:
            name = path[len(GAIN_PREFIX):]
            if (path.startswith(GAIN_PREFIX) and name in fields
                    and np.shape(_default(fields[name]) if _default(fields[name])
                                 is not dataclasses.MISSING else 0.0) != ()):
                out.append((("dispersions", i), f"'{path}': entry '{k.entry}''s gain '{name}' "
                                                "is an array: only a scalar gain is dispersed"))
            if path.startswith(GAIN_PREFIX) and path[len(GAIN_PREFIX):] not in fields:
                name = path[len(GAIN_PREFIX):]
                out.append((("dispersions", i), f"'{path}': entry '{k.entry}' has no gain "
                                                f"'{name}' (its gains: "
                                                f"{', '.join(fields) or 'none'})"
                            + did_you_mean(name, fields)))
    return out


__all__ = ["ENTRY_POINT_GROUP", "GAIN_PREFIX", "PluginError", "load_autopilot",
           "protocol_problem", "gain_fields", "gain_problems", "gain_value", "gains_params",
           "plugin_states", "plugin_problems"]
