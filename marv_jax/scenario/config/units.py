"""Paths and units: every scalar parameter of the model as a YAML path, and each path's factor
from SI to YAML units.

The rules at the boundary: a parameter ``*_rad`` is ``*_deg`` in YAML and ``*_radps`` is
``*_dps`` (``ANGLE_UNITS``); a field declared with ``types.yaml_unit`` names its own suffix and
factor. The factors are defined here and applied YAML → SI in one place, ``params``. Also here:
the one table of the units a value is easily written in instead of its key's (``UNIT_SLIPS``).
"""

from __future__ import annotations

import dataclasses
import functools
import math

from marv_jax.model.types import (
    Actuator,
    Aero,
    Atmosphere,
    Command,
    Controller,
    Gust,
    Initial,
    MassCommand,
    Sensors,
    Turbulence,
    Vehicle,
    Wind,
)

_DEG = 180.0 / math.pi
# YAML's angle units: a parameter's SI suffix → its YAML suffix (the factor is 180/π)
ANGLE_UNITS = (("_radps", "_dps"), ("_rad", "_deg"))


# Sections of the scenario: YAML key → parameter dataclass (the attribute of Params).
SECTIONS: dict[str, type] = {
    "vehicle": Vehicle, "aero": Aero, "atmosphere": Atmosphere, "wind": Wind, "gust": Gust,
    "turbulence": Turbulence, "actuator": Actuator, "initial": Initial,
    "mass_command": MassCommand, "controller": Controller, "command": Command,
    "sensors": Sensors,
}


def yaml_name(field_name: str, metadata=None) -> tuple[str, float]:
    """Parameter field name → (YAML key, factor from SI to YAML units). A field declared with
    ``types.yaml_unit`` (its ``metadata``) names its own suffix and factor."""
    if metadata and "yaml" in metadata:
        si_suffix, yaml_suffix, factor = metadata["yaml"]
        stem = field_name[: len(field_name) - len(si_suffix)] if si_suffix else field_name
        return stem + yaml_suffix, factor
    for si_suffix, yaml_suffix in ANGLE_UNITS:
        if field_name.endswith(si_suffix):
            return field_name[: -len(si_suffix)] + yaml_suffix, _DEG
    return field_name, 1.0


def is_array_field(f: dataclasses.Field) -> bool:
    """Whether a parameter field is an array (a YAML list, not dispersable)."""
    return f.default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING


def field_default(f: dataclasses.Field):
    """A parameter field's default value (its factory's, for an array or a sub-dataclass)."""
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def scalar_paths() -> dict[str, float]:
    """Every dispersable YAML path → its factor from SI to YAML units (a fresh copy)."""
    return dict(_scalar_paths())


@functools.cache
def _scalar_paths() -> dict[str, float]:
    out: dict[str, float] = {}

    def walk(cls, prefix):
        for f in dataclasses.fields(cls):
            if f.metadata.get("plugin"):  # a plug-in's entry and gains: is_gain_path
                continue
            key, factor = yaml_name(f.name, f.metadata)
            default = field_default(f)
            if dataclasses.is_dataclass(default):
                walk(type(default), f"{prefix}.{key}")
            elif not f.metadata.get("static") and not is_array_field(f):
                out[f"{prefix}.{key}"] = factor

    for key, cls in SECTIONS.items():
        walk(cls, key)
    return out


GAIN_PREFIX = "controller.gains."  # a plug-in autopilot's gain (docs/autopilot.md)


def is_gain_path(yaml_path: str) -> bool:
    """Whether a path names a plug-in's gain, ``controller.gains.NAME`` (checked against the
    plug-in's gains by ``plugins.plugin_problems``; unitless: factor 1)."""
    name = yaml_path[len(GAIN_PREFIX):]
    return yaml_path.startswith(GAIN_PREFIX) and name.isidentifier()


def nominal_value(sc, yaml_path: str) -> float:
    """The scenario's value of a scalar path, in YAML units (a plug-in's gain: its given value
    or default, NaN for an unknown one)."""
    if is_gain_path(yaml_path):
        from marv_jax.scenario.config.plugins import gain_value

        return gain_value(sc, yaml_path[len(GAIN_PREFIX):])
    node = sc
    for part in yaml_path.split("."):
        node = getattr(node, part)
    return float(node)


@dataclasses.dataclass(frozen=True)
class UnitSlip:
    """A unit a YAML value is easily written in instead of its key's: a key ending in
    ``suffix`` (degrees, deg/s, metres) holds ``factor`` × the value in the ``other`` unit
    (radians, rad/s, km). ``telltales`` are values in the other unit that give it away (±π/2,
    ±π, ±2π for an angle)."""

    suffix: str
    other: str
    factor: float
    telltales: tuple[float, ...] = ()


_PI_TELLTALES = tuple(k * math.pi / 2 for k in (1, 2, 3, 4))
# The one table of implausible ranges: a dispersion's range is implausible for its
# key's unit when it excludes the base value but the range × factor covers it (the value was
# written in the other unit), or when one of its ends is a tell-tale of the other unit.
UNIT_SLIPS = (UnitSlip("_deg", "radians", _DEG, _PI_TELLTALES),
              UnitSlip("_dps", "rad/s", _DEG, _PI_TELLTALES),
              UnitSlip("_m", "km", 1e3))
_TELLTALE_RTOL = 1e-3  # an end within 0.1 % of ±π/2, ±π, … is taken for one


def unit_slip(path: str, lo: float, hi: float, nominal: float) -> tuple[int, str] | None:
    """Why the range [lo, hi] (YAML units) of a dispersion of ``path`` looks written in another
    unit (``UNIT_SLIPS``) — with the end it is about (0: lo or the whole range, 1: hi) — or
    None."""
    slip = next((u for u in UNIT_SLIPS if path.endswith(u.suffix)), None)
    if slip is None or not (math.isfinite(lo) and math.isfinite(hi)):
        return None
    unit = slip.suffix.removeprefix("_")
    if nominal != 0 and not lo <= nominal <= hi:
        margin = 0.5 * abs(nominal)
        if lo * slip.factor - margin <= nominal <= hi * slip.factor + margin:
            return 0, (f"its range [{lo:g}, {hi:g}] excludes the base value {nominal:g} "
                       f"{unit}, which the range × {slip.factor:.4g} covers: is it written in "
                       f"{slip.other}? (the key is in {unit})")
    for pick, end in enumerate((lo, hi)):
        for t in slip.telltales:
            if end != 0 and math.isclose(abs(end), t, rel_tol=_TELLTALE_RTOL):
                return pick, (f"its end {end:g} is ±{t:.4g} ({t / math.pi:g} π): is it written "
                              f"in {slip.other}? (the key is in {unit}: write "
                              f"{end * slip.factor:.4g})")
    return None
