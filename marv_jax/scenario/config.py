"""Scenario configuration: the YAML boundary (model.md §8 of the guidelines: parse once, validate,
convert to parameters).

The schema is generated from the parameter dataclasses, so every scalar the model has is a YAML
key under the same section and name, with two unit rules at the boundary: a parameter ``*_rad``
is ``*_deg`` in YAML and ``*_radps`` is ``*_dps``. Static switches (enums, on/off) become
``Literal``/``bool`` fields. Unknown keys are errors. ``sim.duration_s`` and ``sim.dt_s`` set the
(static) step count.
"""

from __future__ import annotations

import codecs
import dataclasses
import difflib
import enum
import functools
import math
import typing
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pydantic
import yaml
from pydantic import BaseModel, ConfigDict, Field, create_model

# The parameter types, without JAX: validating a file does not start it (``to_params`` does).
from marv_jax.model.types import (
    CHANNELS,
    INS_GRADES,
    Actuator,
    Aero,
    Atmosphere,
    Bandwidth,
    Command,
    CommandProfile,
    Controller,
    ControllerKind,
    DensityModel,
    Draws,
    Environment,
    Gust,
    GustOnset,
    GustShape,
    Handover,
    Initial,
    InsGrade,
    MassAxisCommand,
    MassCommand,
    NominalModel,
    Params,
    ReferenceSource,
    SensorModel,
    Sensors,
    Turbulence,
    TurbulenceIntensity,
    Vehicle,
    Wind,
    WindModel,
    friction_stiffness_problem,
    spacing_problem,
)

_DEG = 180.0 / math.pi

# Sections of the scenario: YAML key → parameter dataclass (the attribute of Params).
SECTIONS: dict[str, type] = {
    "vehicle": Vehicle, "aero": Aero, "atmosphere": Atmosphere, "wind": Wind, "gust": Gust,
    "turbulence": Turbulence, "actuator": Actuator, "initial": Initial,
    "mass_command": MassCommand, "controller": Controller, "command": Command,
    "sensors": Sensors,
}
# Parameters that must stay positive (a relative dispersion may not cross zero for these).
POSITIVE = {
    "vehicle.mass_kg", "vehicle.moving_mass_kg", "vehicle.inertia_x_kgm2",
    "vehicle.inertia_y_kgm2", "vehicle.inertia_z_kgm2", "vehicle.length_m",
    "vehicle.ref_area_m2", "atmosphere.density_factor", "actuator.omega_a", "actuator.zeta_a",
    "actuator.rate_max_mps", "actuator.r_max_m", "actuator.r_stop_m", "controller.zeta",
    "controller.omega_n", "controller.omega_diff", "controller.omega_n_final",
    "controller.omega_n_tau_s", "controller.pd_design_q_pa", "command.shaping_omega",
    "command.shaping_zeta", "initial.speed_mps", "wind.correlation_length_m",
    "atmosphere.correlation_length_m", "gust.length_m", "turbulence.length_m",
}
NON_NEGATIVE = {"wind.scale", "vehicle.moving_mass_inertia_kgm2", "command.rate_dps",
                "wind.direction_std_deg", "atmosphere.layered_std", "gust.amplitude_mps",
                "turbulence.scale", "turbulence.sigma_mps", "controller.rate_hz",
                "controller.delay_s", "actuator.friction_mps2", "actuator.deadband_m",
                "actuator.quantum_m"}
POSITIVE |= {"controller.gain_factor", "actuator.friction_speed_mps",
             "controller.capture_authority", "controller.capture_omega_max"}
# every sensor channel's noise σ and lag τ (docs/model.md §7a)
NON_NEGATIVE |= {f"sensors.{ch}.{k}" for ch in ("roll", "pitch", "yaw") for k in
                 ("noise_deg", "lag_s")}
NON_NEGATIVE |= {f"sensors.{ch}.{k}" for ch in ("rate_x", "rate_y", "rate_z") for k in
                 ("noise_dps", "lag_s")}
NON_NEGATIVE |= {"sensors.velocity.noise_mps", "sensors.velocity.lag_s",
                 "sensors.altitude.noise_m", "sensors.altitude.lag_s"}
# The drive's limits (docs/model.md §6b): > 0, and +∞ (YAML .inf, the default) means no limit.
POSITIVE |= {"actuator.force_max_n", "actuator.power_max_w"}
MAY_BE_INFINITE = {"actuator.force_max_n", "actuator.power_max_w"}
# the INS's noise magnitudes and quantum, and the bias instability's correlation time (§7d)
NON_NEGATIVE |= {"sensors.ins.arw_deg_rthr", "sensors.ins.bias_instability_dph",
                 "sensors.ins.quantum_arcsec"}
POSITIVE |= {"sensors.ins.bias_tau_s"}
# Flight-computer paths whose values must fit the step grid (docs/model.md §7a).
GRID_TIMED = ("controller.rate_hz", "controller.delay_s")


class ConfigError(Exception):
    """A scenario or campaign that cannot be used; the message names the file and the key."""


def yaml_name(field_name: str, metadata=None) -> tuple[str, float]:
    """Parameter field name → (YAML key, factor from SI to YAML units). A field declared with
    ``types.yaml_unit`` (its ``metadata``) names its own suffix and factor."""
    if metadata and "yaml" in metadata:
        si_suffix, yaml_suffix, factor = metadata["yaml"]
        stem = field_name[: len(field_name) - len(si_suffix)] if si_suffix else field_name
        return stem + yaml_suffix, factor
    if field_name.endswith("_radps"):
        return field_name[: -len("_radps")] + "_dps", _DEG
    if field_name.endswith("_rad"):
        return field_name[: -len("_rad")] + "_deg", _DEG
    return field_name, 1.0


def _is_array_field(f: dataclasses.Field) -> bool:
    return f.default is dataclasses.MISSING and f.default_factory is not dataclasses.MISSING


def _default(f: dataclasses.Field):
    if f.default is not dataclasses.MISSING:
        return f.default
    return f.default_factory()


def _section_model(cls: type, path: str) -> type[BaseModel]:
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        key, factor = yaml_name(f.name, f.metadata)
        full = f"{path}.{key}"
        default = _default(f)
        if dataclasses.is_dataclass(default):
            sub = _section_model(type(default), full)
            fields[key] = (sub, Field(default_factory=sub))
            continue
        if f.metadata.get("static"):
            fields[key] = (type(default), default)  # an enum validates its values
            continue
        if _is_array_field(f):
            fields[key] = (list[float], [float(v) * factor for v in np.ravel(default)])
            continue
        kw: dict[str, Any] = {}
        if full in POSITIVE:
            kw["gt"] = 0.0
        elif full in NON_NEGATIVE:
            kw["ge"] = 0.0
        fields[key] = (float, Field(float(default) * factor,
                                    allow_inf_nan=full in MAY_BE_INFINITE, **kw))
    name = "".join(part.title().replace("_", "") for part in path.split(".")) + "Config"
    return create_model(name, __config__=ConfigDict(extra="forbid"), **fields)


class EnvironmentConfig(BaseModel):
    """Switches: aerodynamics, gravity and wind on/off."""

    model_config = ConfigDict(extra="forbid")
    aerodynamics: bool = True
    gravity: bool = True
    wind: bool = True


class SimConfig(BaseModel):
    """Run length and fixed RK4 step."""

    model_config = ConfigDict(extra="forbid")
    duration_s: float = Field(10.0, gt=0.0, allow_inf_nan=False)
    dt_s: float = Field(1e-3, gt=0.0, allow_inf_nan=False)
    save_every: int = Field(10, ge=1, description="history decimation for `marv simulate`")
    early_exit: bool = Field(False, description=(
        "a chunk stops stepping once every run in it has a terminal status (pays where whole "
        "chunks fail early; failed runs' metrics may then differ from a full-length run in "
        "the last digits, see docs/model.md §10a)"))

    @pydantic.model_validator(mode="after")
    def _whole_steps(self):
        steps = self.duration_s / self.dt_s
        if steps < 1.0 - 1e-9:
            raise ValueError("sim.duration_s must be at least one step (sim.dt_s)")
        if abs(steps - round(steps)) > 1e-6 * max(1.0, steps):
            raise ValueError(f"sim.duration_s = {self.duration_s} is not a whole number of "
                             f"steps of sim.dt_s = {self.dt_s}")
        return self

    @property
    def n_steps(self) -> int:
        return int(round(self.duration_s / self.dt_s))


_section_fields = {key: (_section_model(cls, key), Field(default_factory=_section_model(cls, key)))
                   for key, cls in SECTIONS.items()}


class AirNormalsConfig(BaseModel):
    """The standard normals ε of a run's layered profiles in place of its key's (one per knot
    of ``wind.knot_spacing_m``'s grid, 1 … 80 km: the innovations of the Gauss–Markov sequences
    of docs/model.md §3b). Written by ``marv rare`` into its ``failures.yaml``, so that a case
    flies the air of the point it lists; ``seed`` still draws the turbulence and sensor noise.
    An empty list for a profile that is not layered."""

    model_config = ConfigDict(extra="forbid")
    wind_speed: list[float] = Field(default_factory=list)
    wind_direction: list[float] = Field(default_factory=list)
    density: list[float] = Field(default_factory=list)


class _ScenarioBase(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str = "scenario"
    description: str = ""
    environment: EnvironmentConfig = Field(default_factory=EnvironmentConfig)
    sim: SimConfig = Field(default_factory=SimConfig)
    air_normals: AirNormalsConfig | None = Field(None, description=(
        "the layered profiles' standard normals in place of the key's (written by `marv rare`;"
        " absent: drawn from `seed`)"))

    @pydantic.model_validator(mode="after")
    def _consistent(self):
        ctrl = self.controller  # type: ignore[attr-defined]
        cmd = self.command  # type: ignore[attr-defined]
        if ctrl.reference == ReferenceSource.PREFILTER and not cmd.shaped:
            raise ValueError("controller.reference: 'prefilter' needs command.shaped: true")
        if cmd.profile == CommandProfile.STEPS:
            if len(cmd.step_times_s) != len(cmd.step_values_deg) or not cmd.step_times_s:
                raise ValueError("command.step_times_s and command.step_values_deg must be "
                                 "non-empty lists of the same length")
            if list(cmd.step_times_s) != sorted(cmd.step_times_s):
                raise ValueError("command.step_times_s must be increasing")
        act = self.actuator  # type: ignore[attr-defined]
        if act.r_stop_m < act.r_max_m:
            raise ValueError("actuator.r_stop_m must be ≥ actuator.r_max_m")
        ins = self.sensors.ins  # type: ignore[attr-defined]
        if self.sensors.model == SensorModel.INS and ins.grade != InsGrade.CUSTOM:  # type: ignore[attr-defined]
            # the grade's numbers where the file leaves them unset (docs/model.md §7d)
            for key, value in INS_GRADES[ins.grade].items():
                if key not in ins.model_fields_set:
                    setattr(ins, key, value)
        return self


Scenario = create_model(
    "Scenario", __base__=_ScenarioBase, **_section_fields,
    seed=(int, Field(0, ge=0, lt=2**63, description="key of the run's random environment: "
                     "a scenario flies the air of sample 0 of a campaign with this seed")))


def scenario_problems(sc) -> list[tuple[tuple, str]]:
    """Checks of the environment that need several keys, each located at the offending key:
    a gust longer than the flight, a noise tick or a knot spacing that does not fit."""
    problems: list[tuple[tuple, str]] = []
    g = sc.gust
    if g.shape != GustShape.OFF:
        extent = (2.0 if g.shape == GustShape.PULSE else 1.0) * g.length_m
        flown = sc.initial.speed_mps * sc.sim.duration_s
        if extent > flown:
            problems.append((("gust", "length_m"),
                             f"a {g.shape} gust of length {g.length_m:g} m spans {extent:g} m, "
                             f"longer than the flight (≈ {flown:g} m: initial.speed_mps × "
                             "sim.duration_s)"))
    if (g.shape != GustShape.OFF and g.onset == GustOnset.TIME
            and g.onset_time_s >= sc.sim.duration_s):
        problems.append((("gust", "onset_time_s"),
                         f"the gust starts at t = {g.onset_time_s:g} s, not before the flight "
                         f"ends (sim.duration_s = {sc.sim.duration_s:g} s): it is never met"))
    steps = sc.turbulence.tick_s / sc.sim.dt_s
    if sc.turbulence.intensity != TurbulenceIntensity.OFF and (
            sc.turbulence.tick_s <= 0 or abs(steps - round(steps)) > 1e-6 * max(1.0, steps)
            or round(steps) < 1):
        problems.append((("turbulence", "tick_s"),
                         f"{sc.turbulence.tick_s:g} s is not a whole number (≥ 1) of steps of "
                         f"sim.dt_s = {sc.sim.dt_s:g} s"))
    problem = spacing_problem(sc.wind.knot_spacing_m)
    if problem:
        problems.append((("wind", "knot_spacing_m"), f"{sc.wind.knot_spacing_m:g} m {problem}"))
    elif getattr(sc, "air_normals", None) is not None:
        n = int(round((80_000.0 - 1_000.0) / sc.wind.knot_spacing_m)) + 1
        wind = n if sc.wind.model == WindModel.LAYERED else 0
        want = {"wind_speed": wind, "wind_direction": wind,
                "density": n if sc.atmosphere.model == DensityModel.LAYERED else 0}
        for key, size in want.items():
            got = len(getattr(sc.air_normals, key))
            if got != size:
                problems.append((("air_normals", key),
                                 f"{got} values; the {key.split('_')[0]} profile needs {size} "
                                 f"(one per knot{' of its layered grid' if size else ''})"))
    return (problems + flight_computer_problems(sc) + hardware_problems(sc)
            + handover_problems(sc))


# the keys of each way of giving the hand-over state's rates (docs/model.md §3e)
_HANDOVER_ONLY = {Handover.CONING: ("beta_offset_deg", "alpha_rate_dps", "beta_rate_dps"),
                  Handover.BODY_RATES: ("wy_dps", "wz_dps")}


def handover_problems(sc, dispersed: typing.Iterable[str] = ()) -> list[tuple[tuple, str]]:
    """A key of the other ``initial.handover`` set or dispersed: with ``body_rates`` β and the
    α̇, β̇ of the coning state are not used, with ``coning`` the pitch and yaw body rates are
    derived (docs/model.md §3e)."""
    mode = sc.initial.handover
    other = Handover.BODY_RATES if mode == Handover.CONING else Handover.CONING
    dispersed = set(dispersed)
    problems = []
    for key in _HANDOVER_ONLY[other]:
        if getattr(sc.initial, key) != 0.0 or f"initial.{key}" in dispersed:
            problems.append((("initial", key),
                             f"is a key of initial.handover: {other.value} (this scenario has "
                             f"{mode.value}: "
                             + ("the pitch and yaw rates follow from alpha_rate_dps, "
                                "beta_rate_dps and wx_dps)" if mode == Handover.CONING else
                                "the body rates are wx_dps, wy_dps, wz_dps and β = 0)")))
    return problems


def _extreme(sc, path: str, high: bool) -> float:
    """The largest (``high``) or smallest value a path takes in a scenario or campaign."""
    value = nominal_value(sc, path)
    for d in getattr(sc, "dispersions", []):
        if path in d.targets:
            lo, hi = dispersion_range(d, value)
            return hi if high else lo
    return value


def hardware_problems(sc) -> list[tuple[tuple, str]]:
    """The hardware of docs/model.md §6a: the servo with friction stable for RK4 at the worst
    corner of the dispersions, and the shell's inertia tensor positive definite."""

    problems: list[tuple[tuple, str]] = []
    msg = friction_stiffness_problem(
        _extreme(sc, "actuator.omega_a", True), _extreme(sc, "actuator.zeta_a", True),
        _extreme(sc, "actuator.friction_mps2", True),
        _extreme(sc, "actuator.friction_speed_mps", False), sc.sim.dt_s)
    if msg and (sc.actuator.friction_mps2 > 0 or any(
            "actuator.friction_mps2" in d.targets for d in getattr(sc, "dispersions", []))):
        problems.append((("actuator", "friction_mps2"), msg))
    v = sc.vehicle
    J = np.array([[v.inertia_x_kgm2, -v.inertia_xy_kgm2, -v.inertia_xz_kgm2],
                  [-v.inertia_xy_kgm2, v.inertia_y_kgm2, -v.inertia_yz_kgm2],
                  [-v.inertia_xz_kgm2, -v.inertia_yz_kgm2, v.inertia_z_kgm2]])
    if np.linalg.eigvalsh(J).min() <= 0:
        problems.append((("vehicle", "inertia_xy_kgm2"),
                         "the shell's inertia tensor with these products of inertia is not "
                         "positive definite (docs/model.md §6a)"))
    return problems


def _whole_steps(x: float, dt: float) -> bool:
    steps = x / dt
    return abs(steps - round(steps)) <= 1e-6 * max(1.0, steps)


def timing_problem(path: str, value: float, dt: float) -> str | None:
    """Why a value of ``controller.rate_hz`` or ``controller.delay_s`` does not fit the step
    grid of ``dt`` (docs/model.md §7a), or None."""
    if path == "controller.rate_hz":
        if value > 0 and not (_whole_steps(1.0 / value, dt) and round(1.0 / (value * dt)) >= 1):
            return (f"{value:g} Hz: its period {1e3 / value:g} ms is not a whole number (≥ 1) "
                    f"of steps of sim.dt_s = {dt:g} s")
        return None
    if value > 0 and not _whole_steps(value, dt):
        return f"{value:g} s is not a whole number of steps of sim.dt_s = {dt:g} s"
    return None


def flight_computer_problems(sc) -> list[tuple[tuple, str]]:
    """The flight computer and sensors against the step grid (docs/model.md §7a): periods,
    delays and the continuous law's noise grid in whole steps, a delay only on a sampled
    computer, sensor lags either 0 or ≥ 2 steps (a shorter lag is a stiff state for RK4)."""
    problems: list[tuple[tuple, str]] = []
    k, dt = sc.controller, sc.sim.dt_s
    for path in GRID_TIMED:
        msg = timing_problem(path, nominal_value(sc, path), dt)
        if msg:
            problems.append((tuple(path.split(".")), msg))
    dispersed = {p for d in getattr(sc, "dispersions", []) for p in d.targets}
    sampled = k.rate_hz > 0 or "controller.rate_hz" in dispersed
    if sampled and k.kind in ("tlc_dob", "open_loop"):
        why = "a continuous observer" if k.kind == ControllerKind.TLC_DOB else "no roll law"
        problems.append((("controller", "rate_hz"),
                         f"a sampled flight computer runs the roll law; controller.kind "
                         f"'{k.kind}' has {why} (use rate_hz: 0)"))
    if not sampled and (k.delay_s > 0 or "controller.delay_s" in dispersed):
        problems.append((("controller", "delay_s"),
                         "a transport delay needs a sampled flight computer (controller.rate_hz "
                         "> 0; for a per-step law use rate_hz = 1/sim.dt_s)"))
    s = sc.sensors
    if not sampled and _noisy(sc, dispersed) and not (
            s.tick_s > 0 and _whole_steps(s.tick_s, dt) and round(s.tick_s / dt) >= 1):
        problems.append((("sensors", "tick_s"),
                         f"{s.tick_s:g} s is not a whole number (≥ 1) of steps of sim.dt_s = "
                         f"{dt:g} s"))
    problems += ins_problems(sc, dispersed)
    for ch in CHANNELS:
        lag = getattr(s, ch).lag_s
        if 0 < lag < 2 * dt:
            problems.append((("sensors", ch, "lag_s"),
                             f"{lag:g} s is shorter than 2 steps ({2 * dt:g} s): a stiff state "
                             "for RK4 (use 0 for no lag, or a smaller sim.dt_s)"))
    return problems


def ins_problems(sc, dispersed) -> list[tuple[tuple, str]]:
    """The INS (docs/model.md §7d): its driving noise needs a whole-step ``tick_s`` on either
    law; with ``model: ins`` the attitude and rate channels are the INS's (their own bias,
    noise and lag are refused); with ``model: white`` no ``sensors.ins`` key may be set."""
    s, dt = sc.sensors, sc.sim.dt_s
    problems: list[tuple[tuple, str]] = []
    if s.model != SensorModel.INS:
        for key in sorted(s.ins.model_fields_set):
            problems.append((("sensors", "ins", key), "an INS parameter needs sensors.model: "
                             "ins (the model is 'white')"))
        return problems
    if not (s.tick_s > 0 and _whole_steps(s.tick_s, dt) and round(s.tick_s / dt) >= 1):
        problems.append((("sensors", "tick_s"),
                         f"{s.tick_s:g} s is not a whole number (≥ 1) of steps of sim.dt_s = "
                         f"{dt:g} s (the INS's noise grid)"))
    for path in scalar_paths():
        parts = path.split(".")
        if (parts[0] == "sensors" and parts[1] in CHANNELS[:6]
                and (nominal_value(sc, path) != 0 or path in dispersed)):
            problems.append((tuple(parts), "with sensors.model: ins the attitude and body "
                             "rates are the INS's (set its errors under sensors.ins)"))
    return problems


def _sensor_paths(kind: str) -> list[str]:
    """YAML paths of every sensor channel's ``bias``, ``noise`` or ``lag`` parameter (the
    INS's parameters, ``sensors.ins.*``, are not channels)."""
    return [p for p in scalar_paths() if p.startswith("sensors.")
            and not p.startswith("sensors.ins.") and p.split(".")[2].startswith(kind)]


def _noisy(sc, dispersed) -> bool:
    return any(nominal_value(sc, p) != 0 or p in dispersed for p in _sensor_paths("noise"))


def sensors_on(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """Whether the sensor model runs (static): the INS is on (docs/model.md §7d), or some
    channel's parameter is set or dispersed."""
    dispersed = set(dispersed)
    if sc.sensors.model == SensorModel.INS:
        return True
    return any(nominal_value(sc, p) != 0 or p in dispersed for p in scalar_paths()
               if p.startswith("sensors.") and not p.startswith("sensors.ins."))


def max_delay_steps(sc) -> int:
    """The longest transport delay any sample of ``sc`` (a scenario or campaign) can have, in
    steps: the length of the flight computer's output buffer (static)."""
    worst = sc.controller.delay_s
    for d in getattr(sc, "dispersions", []):
        if "controller.delay_s" in d.targets:
            worst = max(worst, dispersion_range(d, sc.controller.delay_s)[1])
    return int(round(worst / sc.sim.dt_s)) if math.isfinite(worst) else 0


# --- YAML → validated host object ----------------------------------------------------------------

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


# YAML's angle units (yaml_name): a parameter's SI suffix → its YAML suffix
_ANGLE_TWINS = (("_radps", "_dps"), ("_rad", "_deg"))


def did_you_mean(key: str, known: typing.Iterable[str]) -> str:
    """The hint for an unknown ``key`` among ``known`` ('' when none is close): its degree twin
    for a ``*_rad`` / ``*_radps`` key (YAML angles are degrees), else the known keys a few
    edits away (difflib)."""
    known = list(known)
    for si, yaml_suffix in _ANGLE_TWINS:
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


class _UniqueKeyLoader(yaml.SafeLoader):
    """``yaml.SafeLoader`` that refuses a mapping with the same key twice (PyYAML keeps the
    last one silently)."""

    def construct_mapping(self, node, deep=False):
        seen: dict = {}
        for key_node, _ in node.value:
            key = self.construct_object(key_node, deep=True)
            if key in seen:
                raise yaml.constructor.ConstructorError(
                    None, None, f"key '{key}' appears twice (lines {seen[key]} and "
                    f"{key_node.start_mark.line + 1}): the second would silently win",
                    key_node.start_mark)
            seen[key] = key_node.start_mark.line + 1
        return super().construct_mapping(node, deep=deep)


def decode_utf8(raw: bytes, source: str) -> str:
    """A file's bytes as UTF-8 text (a leading byte-order mark dropped); any other encoding is a
    ConfigError naming the file, the byte offset of the first byte that is not UTF-8, its line
    and the bytes there (a file saved as cp1252 or Latin-1: re-save it as UTF-8)."""
    if raw.startswith((b"\xff\xfe", b"\xfe\xff")):
        raise ConfigError(f"{source}: a UTF-16 file (byte-order mark at byte 0): save it as "
                          "UTF-8")
    bom = len(codecs.BOM_UTF8) if raw.startswith(codecs.BOM_UTF8) else 0
    try:
        return raw[bom:].decode("utf-8")
    except UnicodeDecodeError as exc:
        at = bom + exc.start  # the offset in the file, byte-order mark included
        line = raw.count(b"\n", 0, at) + 1
        bad = raw[at:at + 4].hex(" ")
        raise ConfigError(f"{source}: not UTF-8 at byte offset {at} (line {line}, bytes "
                          f"{bad}): save the file as UTF-8 (it looks like another encoding, "
                          "e.g. cp1252 or Latin-1)") from None


def read_yaml(path: str | Path) -> tuple[dict, str]:
    """Read a YAML mapping (safe loading, duplicate keys refused); ConfigError names the file on
    failure."""
    path = Path(path)
    try:
        raw = path.read_bytes()
    except OSError as exc:
        raise ConfigError(f"{path}: cannot read file ({exc.strerror or exc})") from exc
    text = decode_utf8(raw, str(path))
    try:
        data = yaml.load(text, Loader=_UniqueKeyLoader)  # noqa: S506 (a SafeLoader)
    except yaml.YAMLError as exc:
        raise ConfigError(f"{path}: not valid YAML: {exc}") from exc
    if data is None:
        data = {}
    if not isinstance(data, dict):
        raise ConfigError(f"{path}: the top level must be a mapping of sections")
    return data, text


def apply_overrides(data: dict, overrides: list[str], source: str = "--set") -> dict:
    """Apply ``PATH=VALUE`` overrides (VALUE parsed as YAML) to a raw config mapping (copied:
    ``data`` is left as it was). A number in PATH indexes a list (``dispersions.0.pct=50``);
    one past the end of the list, or a name where the file has a list, is a ConfigError
    naming the ``--set`` item."""
    data = dict(data)
    for item in overrides or []:
        if "=" not in item:
            raise ConfigError(f"{source}: '{item}' is not PATH=VALUE")
        path, raw = item.split("=", 1)
        keys = path.strip().split(".")
        try:
            value = yaml.safe_load(raw)
        except yaml.YAMLError as exc:
            raise ConfigError(f"{source}: key '{path}': bad value {raw!r}") from exc
        node: Any = data
        for depth, k in enumerate(keys):
            last = depth == len(keys) - 1
            if isinstance(node, list):
                where = ".".join(keys[:depth])
                if not k.isdigit():
                    raise ConfigError(f"{source} {item} (command line): '{where}' is a list: "
                                      f"give an entry's index (e.g. {where}.0.{keys[-1]})")
                if int(k) >= len(node):
                    raise ConfigError(f"{source} {item} (command line): '{where}' has "
                                      f"{len(node)} entries (0 … {len(node) - 1}): no entry {k}")
                k = int(k)
                child = None if last else node[k]
            else:
                child = None if last else node.get(k)
            if last:
                node[k] = value
                break
            child = (dict(child) if isinstance(child, dict) else list(child)
                     if isinstance(child, list) else {})
            node[k] = child
            node = child
    return data


def validate(model: type[BaseModel], data: dict, source: str, text: str | None = None,
             overrides: typing.Sequence[str] = ()):
    """``model`` from ``data``; ConfigError names the file, key and line — or the ``--set``
    item of ``overrides`` that set the key."""
    try:
        out = model.model_validate(data)
    except pydantic.ValidationError as err:
        raise ConfigError(format_validation_error(err, source, text, overrides,
                                                  model)) from None
    if isinstance(out, Scenario) and (problems := scenario_problems(out)):
        raise config_error(problems, source, text, overrides)
    return out


def load_scenario(path: str | Path, overrides: list[str] | None = None):
    """Read, override and validate a scenario file → ``Scenario``.

    A top-level ``cases:`` list (see :func:`load_cases`) is ignored here: this is the base.
    """
    data, text = read_yaml(path)
    data.pop("cases", None)
    data = apply_overrides(data, overrides or [])
    return validate(Scenario, data, str(path), text, overrides or ())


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
    base = validate(Scenario, apply_overrides(data, overrides or []), str(path), text,
                    overrides or ())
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
        sc = validate(Scenario, merged, f"{path} (case '{case.name}')", text)
        sc = sc.model_copy(update={"name": case.name,
                                   "description": case.description or sc.description})
        out.append((case.name, sc, base))
    names = [n for n, _, _ in out]
    if len(set(names)) != len(names):
        raise ConfigError(f"{path}: key 'cases': case names must be unique")
    return out


# --- validated host object → parameters ---------------------------------------------------------

def _section_params(cls: type, cfg: BaseModel, dtype):
    import jax.numpy as jnp

    kwargs = {}
    for f in dataclasses.fields(cls):
        key, factor = yaml_name(f.name, f.metadata)
        value = getattr(cfg, key)
        default = _default(f)
        if dataclasses.is_dataclass(default):
            kwargs[f.name] = _section_params(type(default), value, dtype)
        elif f.metadata.get("static"):
            kwargs[f.name] = value
        else:
            kwargs[f.name] = jnp.asarray(np.asarray(value, dtype=float) / factor, dtype=dtype)
    return cls(**kwargs)


def unsteady_aero_needed(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """The α̇/β̇ moment terms are evaluated only if a scenario sets or disperses them."""
    return (sc.aero.mz_alphadot != 0.0 or sc.aero.my_betadot != 0.0
            or any(p in ("aero.mz_alphadot", "aero.my_betadot") for p in dispersed))


DRIVE_LIMIT_PATHS = ("actuator.force_max_n", "actuator.power_max_w")


def drive_limits_needed(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """The drive's force and power limits (docs/model.md §6b) are applied only if a scenario
    sets one finite or disperses one; at +∞ (the default) the servo is computed as before."""
    return (any(math.isfinite(nominal_value(sc, p)) for p in DRIVE_LIMIT_PATHS)
            or any(p in DRIVE_LIMIT_PATHS for p in dispersed))


def to_params(sc, dtype=np.float64, dispersed: typing.Iterable[str] = (), nominal=None) -> Params:
    """Scenario → ``Params`` (SI units, arrays of ``dtype``). The controller's nominal model is
    the (undispersed) vehicle, aerodynamics and density factor of ``nominal`` (default: ``sc``)."""
    import jax.numpy as jnp

    sections = {key: _section_params(cls, getattr(sc, key), dtype) for key, cls in SECTIONS.items()}
    nom = sc if nominal is None else nominal
    nominal_vehicle = _section_params(Vehicle, nom.vehicle, dtype)
    nominal_aero = _section_params(Aero, nom.aero, dtype)
    nominal_density = jnp.asarray(nom.atmosphere.density_factor, dtype=dtype)
    dispersed = tuple(dispersed)
    env = Environment(aerodynamics=sc.environment.aerodynamics, gravity=sc.environment.gravity,
                      wind=sc.environment.wind,
                      unsteady_aero=unsteady_aero_needed(sc, dispersed),
                      sampled=sc.controller.rate_hz > 0 or "controller.rate_hz" in dispersed,
                      sensors=sensors_on(sc, dispersed), delay_steps=max_delay_steps(sc),
                      drive_limits=drive_limits_needed(sc, dispersed))
    model = NominalModel(vehicle=nominal_vehicle, aero=nominal_aero,
                         density_factor=nominal_density)
    draws = Draws(np.zeros((0, 2), np.dtype(dtype)), np.zeros((0,), np.dtype(dtype)))
    if getattr(sc, "air_normals", None) is not None:
        a = sc.air_normals
        ws, wd = (np.asarray(v, dtype=np.dtype(dtype)) for v in (a.wind_speed, a.wind_direction))
        draws = Draws(np.stack([ws, wd], -1).reshape(len(ws), 2),
                      np.asarray(a.density, dtype=np.dtype(dtype)), normals=True)
    return Params(**sections, model=model, env=env, key=sample_key_data(sc.seed, 0),
                  draws=draws, dt_s=float(sc.sim.dt_s), n_steps=sc.sim.n_steps)


def sample_key_data(seed: int, sample_id: int) -> np.ndarray:
    """Raw key data (uint32 (2,)) of sample ``sample_id``: fold_in(key(seed), sample_id), the
    key the ``mc`` sampler also folds its dispersion indices into."""
    import jax

    key = jax.random.fold_in(jax.random.key(int(seed)), np.uint32(sample_id))
    return np.asarray(jax.random.key_data(key), dtype=np.uint32)


def resolved_dict(sc) -> dict:
    """The full resolved scenario as plain data (every number included): reproduces the run.
    ``air_normals`` appears only where it is set, and the drive's limits only where finite (so
    the dict, and every hash of it, is what it was before the keys existed)."""
    d = sc.model_dump(mode="json")
    if d.get("air_normals", 0) is None:
        d.pop("air_normals")
    for path in DRIVE_LIMIT_PATHS:  # +∞ (no limit, the default: docs/model.md §6b) is left out,
        section, key = path.split(".")  # as before the key existed (JSON has no ∞)
        if d[section][key] == math.inf:
            d[section].pop(key)
    if d.get("sensors", {}).get("model") == SensorModel.WHITE:  # likewise the INS (§7d)
        d["sensors"].pop("model")
        d["sensors"].pop("ins")
    return d


def scalar_paths() -> dict[str, float]:
    """Every dispersable YAML path → its factor from SI to YAML units (a fresh copy)."""
    return dict(_scalar_paths())


@functools.cache
def _scalar_paths() -> dict[str, float]:
    out: dict[str, float] = {}

    def walk(cls, prefix):
        for f in dataclasses.fields(cls):
            key, factor = yaml_name(f.name, f.metadata)
            default = _default(f)
            if dataclasses.is_dataclass(default):
                walk(type(default), f"{prefix}.{key}")
            elif not f.metadata.get("static") and not _is_array_field(f):
                out[f"{prefix}.{key}"] = factor

    for key, cls in SECTIONS.items():
        walk(cls, key)
    return out


def param_attr_path(yaml_path: str) -> tuple[tuple[str, ...], float]:
    """YAML path ('wind.azimuth_deg') → attribute path in Params (('wind', 'azimuth_rad')) and
    the factor SI → YAML."""
    paths = scalar_paths()
    if yaml_path not in paths:
        raise KeyError(yaml_path)
    parts = yaml_path.split(".")
    attrs = [parts[0]]
    cls: Any = SECTIONS[parts[0]]
    for part in parts[1:]:
        for f in dataclasses.fields(cls):
            if yaml_name(f.name, f.metadata)[0] == part:
                attrs.append(f.name)
                default = _default(f)
                cls = type(default) if dataclasses.is_dataclass(default) else None
                break
    return tuple(attrs), paths[yaml_path]


def with_leaf(obj: Any, attrs: tuple[str, ...], value: Any) -> Any:
    """Copy of a nested frozen dataclass with the leaf at ``attrs`` replaced."""
    if len(attrs) == 1:
        return dataclasses.replace(obj, **{attrs[0]: value})
    return dataclasses.replace(obj, **{attrs[0]: with_leaf(getattr(obj, attrs[0]), attrs[1:],
                                                          value)})


__all__ = ["ConfigError", "Scenario", "load_scenario", "to_params", "resolved_dict",
           "scalar_paths", "param_attr_path", "with_leaf", "apply_overrides", "validate",
           "read_yaml", "SimConfig", "EnvironmentConfig", "MassAxisCommand", "MassCommand"]


# --- campaigns: a scenario + seed, samples, sampler, dispersions, outputs -------------
#
# A dispersion names a parameter by its YAML path (``aero.cy_alpha``) and a distribution; values
# are in YAML units (degrees). ``paths`` with an optional ``group`` name makes several parameters
# share ONE draw (``relative`` then scales every one by the same factor 1 + s·pct/100):
#
#   dispersions:
#     - {path: aero.cy_alpha, dist: relative, pct: 30}             # uniform ±30 % of nominal
#     - {path: wind.azimuth_deg, dist: uniform, low: 0, high: 360}
#     - {path: vehicle.mass_kg, dist: normal, mean: 900, std: 10, truncate: 3}
#     - {path: vehicle.inertia_x_kgm2, dist: choice, values: [140, 150, 160]}
#     - {path: wind.scale, dist: fixed, value: 1.0}
#     - {group: aero_all, paths: [aero.cx0, aero.cy_alpha], dist: relative, pct: 30}
#
# ``sampler: grid`` (a full factorial with Monte-Carlo repeats): the ``dist: grid`` entries
# (``values: [v1, v2, ...]``, distinct) are the axes of the grid; every other entry is drawn as
# the ``mc`` sampler draws it, so each cell carries repeats of the other dispersions.
# ``samples`` is a whole multiple of the number of cells (sampling.py tells which sample goes
# to which cell); ``dist: grid`` needs ``sampler: grid`` and ``sampler: grid`` needs an axis:
#
#   sampler: grid
#   samples: 36                                                    # 9 cells × 4 repeats
#   dispersions:
#     - {path: controller.omega_n, dist: grid, values: [30, 50, 80]}
#     - {path: actuator.rate_max_mps, dist: grid, values: [1.0, 2.0, 4.0]}
#     - {path: aero.cy_alpha, dist: relative, pct: 30}             # drawn per sample (mc)
#
# ``relative`` with ``shape: normal`` has 1σ = pct/3 and is truncated at ±3σ, so its range is
# exactly ±pct, like the uniform shape. Cross-field checks that need the scenario (nominal values,
# positivity) run in ``check_campaign`` with the error located at the offending key.

from marv_jax.numerics import columns as _metrics  # noqa: E402


class SamplerKind(enum.StrEnum):
    """How a campaign's samples are drawn (docs/yaml.md ``sampler``): ``mc`` (sample i from the
    key fold_in(seed, i): grows in place), ``lhs`` and ``sobol`` (designs over all samples),
    ``grid`` (a full factorial of the ``grid`` dispersions, the others as ``mc``)."""

    MC = "mc"
    LHS = "lhs"
    SOBOL = "sobol"
    GRID = "grid"


class Precision(enum.StrEnum):
    """The kernel's floating-point type (``float64`` the default, ``float32`` compared to it)."""

    FLOAT64 = "float64"
    FLOAT32 = "float32"


SAMPLERS = tuple(s.value for s in SamplerKind)
PRECISIONS = tuple(s.value for s in Precision)
DISTRIBUTIONS = ("uniform", "normal", "relative", "choice", "fixed", "grid")
_FINITE = {"allow_inf_nan": False}


def _unknown_path(path: str) -> str:
    return (f"unknown parameter path '{path}' (a YAML path such as 'aero.cy_alpha'; every one "
            "is listed by config.scalar_paths())" + did_you_mean(path, scalar_paths()))


class _DispersionBase(BaseModel):
    model_config = ConfigDict(extra="forbid")
    path: str | None = Field(None, description="YAML path of one parameter (aero.cy_alpha)")
    paths: list[str] | None = Field(None, min_length=1,
                                    description="several parameters sharing one draw")
    group: str | None = Field(None, pattern=r"^[A-Za-z0-9_]+$",
                              description="name of a group of paths (a column group.<name>)")

    @pydantic.field_validator("path")
    @classmethod
    def _known_path(cls, v):
        if v is not None and v not in scalar_paths():
            raise ValueError(_unknown_path(v))
        return v

    @pydantic.field_validator("paths")
    @classmethod
    def _known_paths(cls, v):
        if v is None:
            return v
        known = scalar_paths()
        for p in v:
            if p not in known:
                raise ValueError(_unknown_path(p))
        if len(set(v)) != len(v):
            raise ValueError("a path appears twice in the group")
        return v

    @pydantic.model_validator(mode="after")
    def _one_target(self):
        if (self.path is None) == (self.paths is None):
            raise ValueError("give exactly one of 'path' (one parameter) or 'paths' (a group)")
        if self.group is not None and self.paths is None:
            raise ValueError("'group' names a list of 'paths'")
        return self

    @property
    def targets(self) -> list[str]:
        return [self.path] if self.path is not None else list(self.paths or [])


class UniformDispersion(_DispersionBase):
    """Uniform on [low, high) (YAML units)."""

    dist: Literal["uniform"]
    low: float = Field(..., **_FINITE)
    high: float = Field(..., **_FINITE)

    @pydantic.field_validator("high")
    @classmethod
    def _ordered(cls, v, info):
        low = info.data.get("low")
        if low is not None and low > v:
            raise ValueError(f"low ({low:g}) > high ({v:g})")
        return v


class NormalDispersion(_DispersionBase):
    """Normal N(mean, std²); ``truncate``: k (±k σ) or [low, high] (YAML units)."""

    dist: Literal["normal"]
    mean: float = Field(..., **_FINITE)
    std: float = Field(..., ge=0.0, **_FINITE)
    truncate: float | tuple[float, float] | None = None

    @pydantic.field_validator("truncate")
    @classmethod
    def _truncation(cls, v):
        if v is None:
            return v
        if isinstance(v, tuple):
            if not all(math.isfinite(x) for x in v) or v[0] >= v[1]:
                raise ValueError(f"truncate [low, high] needs finite low < high, got {list(v)}")
        elif not (math.isfinite(v) and v > 0):
            raise ValueError(f"truncate k (in σ) must be > 0, got {v:g}")
        return v


class RelativeDispersion(_DispersionBase):
    """nominal · (1 + s · pct/100), s uniform on [−1, 1) or normal (σ = 1/3) truncated to ±1."""

    dist: Literal["relative"]
    pct: float = Field(..., ge=0.0, **_FINITE)
    shape: Literal["uniform", "normal"] = "uniform"
    allow_sign_change: bool = Field(False, description="pct ≥ 100 reverses the parameter's sign "
                                    "in some draws: refused unless this says it is meant")


class ChoiceDispersion(_DispersionBase):
    """One of ``values``, equally likely."""

    dist: Literal["choice"]
    values: list[float] = Field(..., min_length=1)

    @pydantic.field_validator("values")
    @classmethod
    def _finite(cls, v):
        if not all(math.isfinite(x) for x in v):
            raise ValueError("values must be finite numbers")
        return v


class GridDispersion(ChoiceDispersion):
    """An axis of a ``grid`` campaign: every one of ``values`` (finite, distinct), in every cell
    of the full factorial of the axes (``sampler: grid`` only)."""

    dist: Literal["grid"]  # type: ignore[assignment]

    @pydantic.field_validator("values")
    @classmethod
    def _distinct(cls, v):
        if len(set(v)) != len(v):
            raise ValueError(f"the values of a grid axis must be distinct, got {list(v)}")
        return v


class FixedDispersion(_DispersionBase):
    """Always ``value`` (a column in the output, e.g. to pin a parameter in a sweep)."""

    dist: Literal["fixed"]
    value: float = Field(..., **_FINITE)


Dispersion = Annotated[
    UniformDispersion | NormalDispersion | RelativeDispersion | ChoiceDispersion
    | GridDispersion | FixedDispersion, Field(discriminator="dist")]


class HistoriesConfig(BaseModel):
    """Full histories re-run after the sweep: the first ``first`` samples and the ``worst``
    samples by ``metric`` (largest first; a NaN metric, i.e. a failed run, ranks worst)."""

    model_config = ConfigDict(extra="forbid")
    first: int = Field(4, ge=0)
    worst: int = Field(4, ge=0)
    metric: Literal[_metrics.METRIC_COLUMNS] = "overshoot_pct"  # type: ignore[valid-type]
    save_every: int = Field(10, ge=1)


class OutputsConfig(BaseModel):
    model_config = ConfigDict(extra="forbid")
    histories: HistoriesConfig = Field(default_factory=HistoriesConfig)


Campaign = create_model(
    "Campaign", __base__=Scenario,
    air_normals=(None, Field(None, description="not in a campaign: each sample draws its own")),
    name=(str, Field(..., pattern=r"^[A-Za-z0-9][A-Za-z0-9_.-]*$",
                     description="campaign name; the default output is results/<name>/")),
    seed=(int, Field(..., ge=0, lt=2**63)),
    samples=(int, Field(..., gt=0, lt=2**32)),
    sampler=(SamplerKind, SamplerKind.MC),
    dispersions=(list[Dispersion], Field(..., min_length=1)),
    outputs=(OutputsConfig, Field(default_factory=OutputsConfig)),
    chunk_size=(int, Field(1024, gt=0, description="samples per part file (and per kernel call)")),
    precision=(Precision, Precision.FLOAT64),
    bounds=(list[dict[str, Any]] | None,
            Field(None, description="requirements for `marv check` (opaque here)")),
)




def _clean_loc(loc: tuple) -> tuple:
    """Drop the discriminator tags pydantic inserts after a dispersion's index."""
    out: list = []
    for i, part in enumerate(loc):
        if (part in DISTRIBUTIONS and i >= 2 and out[:1] == ["dispersions"]
                and isinstance(loc[i - 1], int)):
            continue
        out.append(part)
    return tuple(out)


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


def nominal_value(sc, yaml_path: str) -> float:
    """The scenario's value of a scalar path, in YAML units."""
    node = sc
    for part in yaml_path.split("."):
        node = getattr(node, part)
    return float(node)


def dispersion_range(d, nominal: float) -> tuple[float, float]:
    """Smallest and largest value a dispersion can produce (YAML units)."""
    if d.dist == "uniform":
        return d.low, d.high
    if d.dist == "normal":
        if d.std == 0:
            return d.mean, d.mean
        if d.truncate is None:
            return -math.inf, math.inf
        if isinstance(d.truncate, tuple):
            return d.truncate
        return d.mean - d.truncate * d.std, d.mean + d.truncate * d.std
    if d.dist == "relative":
        a, b = nominal * (1 - d.pct / 100), nominal * (1 + d.pct / 100)
        return min(a, b), max(a, b)
    if d.dist in ("choice", "grid"):
        return min(d.values), max(d.values)
    return d.value, d.value


def _sign_flip_fraction(d) -> float:
    """P(1 + s·pct/100 < 0) for a relative dispersion: s uniform on [−1, 1), or z/3 with z a
    standard normal truncated to ±3."""
    s0 = -100.0 / d.pct
    if d.shape == "uniform":
        return max(0.0, (s0 + 1.0) / 2.0)
    from scipy.stats import truncnorm

    return float(truncnorm.cdf(3.0 * s0, -3.0, 3.0))


def check_campaign(c) -> list[tuple[tuple, str]]:
    """Checks that need the scenario: unique paths and groups, relative dispersions of a nonzero
    nominal, every attainable value inside the parameter's domain (positive, non-negative)."""
    problems: list[tuple[tuple, str]] = []
    seen: dict[str, int] = {}
    groups: set[str] = set()
    for i, d in enumerate(c.dispersions):
        key = "path" if d.path is not None else "paths"
        if d.group is not None:
            if d.group in groups:
                problems.append((("dispersions", i, "group"), f"group '{d.group}' is used twice"))
            groups.add(d.group)
        for path in d.targets:
            if path in seen:
                problems.append(((("dispersions", i, key)),
                                 f"'{path}' is already dispersed by dispersions.{seen[path]}"))
                continue
            seen[path] = i
            nominal = nominal_value(c, path)
            if d.dist == "relative" and nominal == 0.0:
                problems.append((("dispersions", i, key),
                                 f"'{path}' has nominal value 0: a relative dispersion of it "
                                 "does nothing (use uniform or normal)"))
                continue
            lo, hi = dispersion_range(d, nominal)
            if (d.dist == "relative" and d.pct >= 100.0 and not d.allow_sign_change
                    and path not in POSITIVE and path not in NON_NEGATIVE):
                problems.append((("dispersions", i, "pct"),
                                 f"relative ±{d.pct:g} % reverses the sign of '{path}' (nominal "
                                 f"{nominal:g}) in {100 * _sign_flip_fraction(d):.3g} % of the "
                                 "draws; write allow_sign_change: true if that is meant"))
                continue
            if d.dist == "normal":
                field = "truncate" if d.std > 0 else "mean"
            else:
                field = {"relative": "pct", "uniform": "low", "choice": "values",
                         "grid": "values", "fixed": "value"}[d.dist]
            what = (f"relative ±{d.pct:g} % of {nominal:g}" if d.dist == "relative"
                    else f"range [{lo:g}, {hi:g}]")
            if path in POSITIVE and not lo > 0:
                hint = (" (it needs a truncation: truncate: k or [low, high] with low > 0)"
                        if d.dist == "normal" and d.truncate is None else "")
                problems.append((("dispersions", i, field),
                                 f"{what} crosses zero for '{path}', which must stay > 0{hint}"))
            elif path in NON_NEGATIVE and not lo >= 0:
                problems.append((("dispersions", i, field),
                                 f"{what} goes below zero for '{path}', which must stay ≥ 0"))
            if path in GRID_TIMED:
                problems += _timed_dispersion_problems(c, d, i, path, field)
    scenario_keys = {loc for loc, _ in handover_problems(c)}
    problems += [p for p in handover_problems(c, seen) if p[0] not in scenario_keys]
    return problems


def grid_cells(c) -> tuple[int, ...]:
    """The shape of a campaign's grid: the number of values of each ``dist: grid`` entry, in
    list order (empty for a campaign without grid axes)."""
    return tuple(len(d.values) for d in c.dispersions if d.dist == "grid")


def _nearest_multiples(samples: int, n_cells: int) -> list[int]:
    below = (samples // n_cells) * n_cells
    return [m for m in (below, below + n_cells) if 0 < m < 2**32]


def grid_problems(c) -> list[tuple[tuple, str]]:
    """The sampler and the ``dist: grid`` entries agree: grid axes only with ``sampler: grid``,
    which needs at least one, and ``samples`` a whole multiple of the number of cells."""
    axes = [i for i, d in enumerate(c.dispersions) if d.dist == "grid"]
    if c.sampler != SamplerKind.GRID:
        return [(("dispersions", i, "dist"),
                 f"dist: grid is an axis of a grid campaign: it needs sampler: grid (this "
                 f"campaign's sampler is {c.sampler}; for a random pick of values use dist: "
                 "choice)") for i in axes]
    if not axes:
        return [(("sampler",), "sampler: grid needs at least one grid axis: a dispersion with "
                 "dist: grid and values: [v1, v2, ...]")]
    shape = grid_cells(c)
    n_cells = math.prod(shape)
    if c.samples % n_cells:
        valid = _nearest_multiples(c.samples, n_cells)
        nearest = (f"the nearest valid counts are {valid[0]} and {valid[1]}" if len(valid) == 2
                   else f"the nearest valid count is {valid[0]}")
        return [(("samples",), f"{c.samples} is not a whole multiple of the grid's {n_cells} "
                 f"cells ({' × '.join(map(str, shape))}): {nearest}")]
    return []


def _timed_dispersion_problems(c, d, i: int, path: str, field: str) -> list:
    """A dispersed flight-computer rate or delay takes values from a list, each fitting the
    step grid; rate 0 (the continuous law) is not mixed with sampled rates."""
    values = getattr(d, "values", None)
    if values is None and d.dist == "fixed":
        values = [d.value]
    if values is None:
        return [(("dispersions", i, "dist"),
                 f"'{path}' must fit the step grid: give its values as a list (dist: choice or "
                 f"grid), not a {d.dist} distribution")]
    out = []
    for v in values:
        msg = timing_problem(path, v, c.sim.dt_s)
        if msg:
            out.append((("dispersions", i, field), f"'{path}': {msg}"))
    if path == "controller.rate_hz" and 0 in values:
        out.append((("dispersions", i, field),
                    "rate 0 (the continuous law) cannot share a campaign with sampled rates: "
                    "run it as its own campaign"))
    return out


def _range_field(d, pick: int = 0) -> str:
    """The key of a dispersion entry that sets its smallest (``pick`` 0) or largest (1) value,
    where an error about that value points."""
    if d.dist == "normal":
        return "truncate" if d.std > 0 and d.truncate is not None else "mean"
    return {"relative": "pct", "uniform": ("low", "high")[pick], "choice": "values",
            "grid": "values", "fixed": "value"}[d.dist]


def _set_path(data: dict, path: str, value: float) -> None:
    node = data
    for key in path.split(".")[:-1]:
        child = node.get(key)
        node[key] = child = dict(child) if isinstance(child, dict) else {}
        node = child
    node[path.split(".")[-1]] = value


def support_problems(data: dict, c) -> list[tuple[tuple, str]]:
    """A dispersion's values are validated as a fixed value is (docs/yaml.md): the campaign
    with an entry's smallest values, then its largest (``dispersion_range``; a group's paths
    together, as they are drawn), written as the base values of its paths — and the entry
    a ``fixed`` one at them — must pass every check of the scenario and the campaign (the
    other entries as they are). Each problem is located at the entry's range key."""
    problems: list[tuple[tuple, str]] = []
    for i, d in enumerate(c.dispersions):
        for end, pick in (("smallest", 0), ("largest", 1)):
            values = {p: dispersion_range(d, nominal_value(c, p))[pick] for p in d.targets}
            if not all(math.isfinite(v) for v in values.values()):
                continue  # an untruncated normal: no end to check
            sub = {k: v for k, v in data.items()}
            for path, value in values.items():
                _set_path(sub, path, value)
            entries = list(sub["dispersions"])
            entries[i:i + 1] = [{"path": p, "dist": "fixed", "value": v} for p, v in
                                values.items()]
            sub["dispersions"] = entries
            try:
                c_end = Campaign.model_validate(sub)
            except pydantic.ValidationError as err:
                found = [(_clean_loc(tuple(e["loc"])), e["msg"]) for e in err.errors()]
            else:
                found = scenario_problems(c_end) + check_campaign(c_end)
            at = ", ".join(f"{p} = {v:g}" for p, v in values.items())
            for loc, msg in found:
                where = ".".join(str(x) for x in loc)
                problem = (("dispersions", i, _range_field(d, pick)),
                           f"its {end} value ({at}) is refused as a fixed value: key "
                           f"'{where}': {msg}")
                if problem not in problems:
                    problems.append(problem)
    return problems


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


# the paths the controller's nominal model takes from the base (to_params' NominalModel)
_NOMINAL_MODEL = ("vehicle.", "aero.", "atmosphere.density_factor")


def campaign_warnings(c) -> list[tuple[tuple, str]]:
    """What a campaign probably did not mean (warned, not refused; located like a problem): a
    dispersion's range implausible for its unit (``unit_slip``), and a base value written in
    the file outside the range of the dispersion that replaces it in every run (``relative``
    scales the base value instead)."""
    out: list[tuple[tuple, str]] = []
    for i, d in enumerate(c.dispersions):
        for path in d.targets:
            nominal = nominal_value(c, path)
            lo, hi = dispersion_range(d, nominal)
            if d.dist != "relative" and (slip := unit_slip(path, lo, hi, nominal)):
                out.append((("dispersions", i, _range_field(d, slip[0])), f"'{path}': {slip[1]}"))
            section = c
            for part in path.split(".")[:-1]:
                section = getattr(section, part)
            written = path.split(".")[-1] in section.model_fields_set
            if d.dist != "relative" and written and not lo <= nominal <= hi:
                keeps = ("; the controller's nominal model keeps it"
                         if path.startswith(_NOMINAL_MODEL) else "")
                out.append((tuple(path.split(".")),
                            f"the base value {nominal:g} is outside the range [{lo:g}, {hi:g}] "
                            f"of dispersions.{i}, which replaces it in every run{keeps}"))
    return out


def campaign_warning_lines(c, source: str, overrides: typing.Sequence[str] = ()) -> list[str]:
    """``campaign_warnings`` as lines naming the file, the key and its line (or the ``--set``
    item); ``source`` is the campaign file."""
    warnings = campaign_warnings(c)
    if not warnings:
        return []
    try:
        _, text = read_yaml(source)
    except ConfigError:
        text = None
    return str(config_error(warnings, source, text, overrides)).splitlines()


def campaign_from_dict(data: dict, source: str = "<campaign>", text: str | None = None,
                       overrides: typing.Sequence[str] = ()):
    """Validate a raw campaign mapping → ``Campaign`` (ConfigError names file/key/line, or the
    ``--set`` item of ``overrides`` that set the key)."""
    try:
        c = Campaign.model_validate(data)
    except pydantic.ValidationError as err:
        problems = []
        for e in err.errors():
            loc = _clean_loc(tuple(e["loc"]))
            if e["type"] in ("union_tag_invalid", "union_tag_not_found"):
                loc = loc + ("dist",) if e["type"] == "union_tag_invalid" else loc
                msg = (f"unknown distribution {e['input'].get('dist')!r} (one of "
                       f"{', '.join(DISTRIBUTIONS)})" if e["type"] == "union_tag_invalid"
                       else f"missing 'dist' (one of {', '.join(DISTRIBUTIONS)})")
            else:
                msg = error_message(Campaign, e, loc)
            problems.append((loc, msg))
        raise config_error(problems, source, text, overrides) from None
    problems = scenario_problems(c) + check_campaign(c) + grid_problems(c)
    problems = problems or support_problems(data, c)
    if problems:
        raise config_error(problems, source, text, overrides)
    return c


def load_campaign(path: str | Path, overrides: list[str] | None = None):
    """Read, override (``--set`` semantics of ``load_scenario``) and validate a campaign file."""
    data, text = read_yaml(path)
    data = apply_overrides(data, overrides or [])
    return campaign_from_dict(data, str(path), text, overrides or ())


def is_campaign_file(path: str | Path) -> bool:
    """Whether a YAML file looks like a campaign (has ``dispersions`` or ``samples``)."""
    data, _ = read_yaml(path)
    return "dispersions" in data or "samples" in data


__all__ += ["Campaign", "Dispersion", "HistoriesConfig", "OutputsConfig", "load_campaign",
            "campaign_from_dict", "check_campaign", "nominal_value", "dispersion_range",
            "is_campaign_file", "SAMPLERS", "PRECISIONS", "SamplerKind", "Precision",
            "DISTRIBUTIONS", "grid_cells", "grid_problems"]
