"""The scenario's schema: a pydantic model per parameter section, generated from the parameter
dataclasses (every scalar a YAML key, in YAML units, bounded where its domain is), the
environment switches, the run length, and the scenario's own checks of one model; and the
scenario as the plain data a run's identity is hashed from (``resolved_dict``)."""

from __future__ import annotations

import dataclasses
import math
from typing import Annotated, Any

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field, Strict, create_model

from marv_jax.model.types import (
    INS_GRADES,
    AeroModel,
    CommandProfile,
    InsGrade,
    ReferenceSource,
    SensorModel,
)
from marv_jax.scenario.config.aero_tables import TableFile
from marv_jax.scenario.config.requirements import RequirementConfig
from marv_jax.scenario.config.units import SECTIONS, field_default, is_array_field, yaml_name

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
# the drive's limits, each left out of ``resolved_dict`` at +∞ (the default: no limit)
DRIVE_LIMIT_PATHS = ("actuator.force_max_n", "actuator.power_max_w")
# the servo's hardware terms (docs/model.md §6a): all at 0 and undispersed, the sweep leaves them
# out (params.servo_hardware_needed, Environment.servo_hardware)
SERVO_HARDWARE_PATHS = ("actuator.friction_mps2", "actuator.deadband_m", "actuator.quantum_m")


def _section_model(cls: type, path: str) -> type[BaseModel]:
    fields: dict[str, Any] = {}
    for f in dataclasses.fields(cls):
        key, factor = yaml_name(f.name, f.metadata)
        full = f"{path}.{key}"
        default = field_default(f)
        if f.metadata.get("plugin") == "entry":  # a plug-in autopilot (docs/autopilot.md)
            fields["entry"] = (str | None, Field(None, description=(
                "kind: plugin — the autopilot, 'package.module:Name' or an entry point of "
                "the group marv_jax.autopilots (docs/autopilot.md)")))
            continue
        if f.metadata.get("plugin") == "gains":
            fields["gains"] = (dict[str, Annotated[float, Strict()]] | None, Field(
                None, description="kind: plugin — the autopilot's gains by name "
                                  "(controller.gains.NAME; its defaults where left out)"))
            continue
        if f.metadata.get("file"):  # data read from a file the key names (aero.table)
            fields[key] = (TableFile | None, None)
            continue
        if dataclasses.is_dataclass(default):
            sub = _section_model(type(default), full)
            fields[key] = (sub, Field(default_factory=sub))
            continue
        if f.metadata.get("static"):
            fields[key] = (type(default), default)  # an enum validates its values
            continue
        if is_array_field(f):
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
    early_exit: bool = Field(True, description=(
        "a chunk stops stepping once every run in it has a terminal status (pays where whole "
        "chunks fail early; the rows are bitwise the full-length run's, see docs/model.md "
        "§10a; not part of the config hash)"))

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
    noise_seeds: list[Annotated[int, Field(ge=0, lt=2**63)]] | None = Field(
        None, min_length=1, description=(
            "the run's turbulence and sensor noise in as many blocks of equal steps, block b "
            "drawn as a run with `seed` s_b draws it, and what is drawn at t = 0 from s_0 "
            "(written by `marv rare --noise-blocks`; absent: all from `seed`)"))
    noise_block_starts_s: list[float] | None = Field(None, description=(
        "with `noise_seeds`: each block's start time, s (0 first, increasing, whole steps of "
        "`sim.dt_s`); absent: blocks of equal steps"))
    requirements: list[RequirementConfig] = Field(default_factory=list, description=(
        "user metrics: a reduction of a signal over a window, each a row column "
        "(docs/model.md §10b; keys below, `requirements[].…`)"))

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


def resolved_dict(sc) -> dict:
    """The full resolved scenario as plain data (every number included): reproduces the run.
    ``air_normals`` and ``noise_seeds`` appear only where set, the drive's limits only where
    finite, the INS only with ``sensors.model: ins``, ``requirements`` only where there are
    some and the table model's keys only with ``aero.model: table`` or where set (so the dict, and
    every hash of it, is what it was before the keys existed). ``aero.table`` is {file,
    sha256}: the file's content is in the hash."""
    d = sc.model_dump(mode="json")
    ctrl = d.get("controller", {})
    for key in ("entry", "gains"):  # a plug-in's keys only with kind: plugin (as before them)
        if ctrl.get(key, 0) is None:
            ctrl.pop(key)
    if not d.get("requirements", 0):
        d.pop("requirements", None)
    for key in ("air_normals", "noise_seeds", "noise_block_starts_s"):  # only where set
        if d.get(key, 0) is None:
            d.pop(key)
    for path in DRIVE_LIMIT_PATHS:  # +∞ (no limit, the default: docs/model.md §6b) is left out,
        section, key = path.split(".")  # as before the key existed (JSON has no ∞)
        if d[section][key] == math.inf:
            d[section].pop(key)
    if d.get("sensors", {}).get("model") == SensorModel.WHITE:  # likewise the INS (§7d)
        d["sensors"].pop("model")
        d["sensors"].pop("ins")
    aero = d.get("aero", {})
    if aero.get("model") == AeroModel.ANALYTIC:  # likewise the table model (§4a)
        aero.pop("model")
        if aero.get("table", 0) is None:
            aero.pop("table")
        for key, default in (("table_factors", 1.0), ("table_offsets", 0.0)):
            if all(v == default for v in aero.get(key, {}).values()):
                aero.pop(key, None)
    return d
