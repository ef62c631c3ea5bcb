"""Validated scenario → parameters: YAML → SI in exactly one place. ``to_params`` builds the
``Params`` pytree (the static switches of ``Environment`` derived from what a scenario sets or
disperses); ``param_attr_path`` gives a dispersed path's attribute in ``Params`` and its factor,
which the engine's plant applies to each sample's value. JAX is imported only when called."""

from __future__ import annotations

import dataclasses
import math
import typing
from typing import Any

import numpy as np
from pydantic import BaseModel

from marv_jax.model.types import (
    SIGNAL_UNITS,
    TABLE_COEFFICIENTS,
    Aero,
    AeroModel,
    AeroTable,
    Controller,
    ControllerKind,
    Draws,
    Environment,
    NominalModel,
    Params,
    Requirement,
    SensorModel,
    Vehicle,
)
from marv_jax.scenario.config.aero_tables import deg_to_rad, file_sha256, read_table
from marv_jax.scenario.config.errors import ConfigError
from marv_jax.scenario.config.schema import DRIVE_LIMIT_PATHS, SERVO_HARDWARE_PATHS
from marv_jax.scenario.config.units import (
    SECTIONS,
    field_default,
    is_gain_path,
    nominal_value,
    scalar_paths,
    yaml_name,
)


def _section_params(cls: type, cfg: BaseModel, dtype):
    import jax.numpy as jnp

    kwargs = {}
    for f in dataclasses.fields(cls):
        if f.metadata.get("plugin"):  # a plug-in's entry and gains: _with_plugin
            continue
        key, factor = yaml_name(f.name, f.metadata)
        value = getattr(cfg, key)
        default = field_default(f)
        if f.metadata.get("file"):
            kwargs[f.name] = _table_params(value, dtype)
        elif dataclasses.is_dataclass(default):
            kwargs[f.name] = _section_params(type(default), value, dtype)
        elif f.metadata.get("static"):
            kwargs[f.name] = value
        else:
            kwargs[f.name] = jnp.asarray(np.asarray(value, dtype=float) / factor, dtype=dtype)
    return cls(**kwargs)


def _table_params(table, dtype) -> AeroTable:
    """The ``AeroTable`` of the file of ``aero.table`` (α, β in rad), or the empty one."""
    import jax.numpy as jnp

    if table is None:
        empty = AeroTable()
        return AeroTable(*(jnp.asarray(getattr(empty, f.name), dtype=dtype)
                           for f in dataclasses.fields(AeroTable)))
    (mach, alpha_deg, beta_deg), values = read_table(table.file)
    if file_sha256(table.file) != table.sha256:
        raise ConfigError(f"{table.file}: the table changed on disk since the campaign was "
                          "loaded (its sha256 differs): load it again")
    return AeroTable(mach=jnp.asarray(mach, dtype=dtype),
                     alpha_rad=jnp.asarray(deg_to_rad(alpha_deg), dtype=dtype),
                     beta_rad=jnp.asarray(deg_to_rad(beta_deg), dtype=dtype),
                     values=jnp.asarray(values, dtype=dtype))


_UNSTEADY = ("my_betadot", "mz_alphadot")


def unsteady_aero_needed(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """The α̇/β̇ moment terms are evaluated only if a scenario sets or disperses them: the
    analytic model's constants, or with a table its columns (non-zero anywhere) or their
    offsets."""
    dispersed = tuple(dispersed)
    if sc.aero.model == AeroModel.TABLE:
        values = read_table(sc.aero.table.file)[1]
        return any(np.any(values[TABLE_COEFFICIENTS.index(c)] != 0.0)
                   or getattr(sc.aero.table_offsets, c) != 0.0
                   or f"aero.table_offsets.{c}" in dispersed for c in _UNSTEADY)
    return (sc.aero.mz_alphadot != 0.0 or sc.aero.my_betadot != 0.0
            or any(p in ("aero.mz_alphadot", "aero.my_betadot") for p in dispersed))


def drive_limits_needed(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """The drive's force and power limits (docs/model.md §6b) are applied only if a scenario
    sets one finite or disperses one; at +∞ (the default) the servo is computed as before."""
    return (any(math.isfinite(nominal_value(sc, p)) for p in DRIVE_LIMIT_PATHS)
            or any(p in DRIVE_LIMIT_PATHS for p in dispersed))


def servo_hardware_needed(sc, dispersed: typing.Iterable[str] = ()) -> bool:
    """The servo's hardware terms (docs/model.md §6a) are evaluated only if a scenario sets one
    non-zero or disperses one; at 0 (the default) each leaves the servo's numbers unchanged, so
    the sweep computes the servo without them (``Environment.servo_hardware``)."""
    dispersed = tuple(dispersed)
    return (any(nominal_value(sc, p) != 0.0 for p in SERVO_HARDWARE_PATHS)
            or any(p in SERVO_HARDWARE_PATHS for p in dispersed))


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
            worst = max(worst, d.value_range(sc.controller.delay_s)[1])
    return int(round(worst / sc.sim.dt_s)) if math.isfinite(worst) else 0


def to_params(sc, dtype=np.float64, dispersed: typing.Iterable[str] = (), nominal=None) -> Params:
    """Scenario → ``Params`` (SI units, arrays of ``dtype``). The controller's nominal model is
    the (undispersed) vehicle, aerodynamics and density factor of ``nominal`` (default: ``sc``)."""
    import jax.numpy as jnp

    sections = {key: _section_params(cls, getattr(sc, key), dtype) for key, cls in SECTIONS.items()}
    sections["controller"] = _with_plugin(sections["controller"], sc.controller, dtype)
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
                      drive_limits=drive_limits_needed(sc, dispersed),
                      servo_hardware=servo_hardware_needed(sc, dispersed))
    model = NominalModel(vehicle=nominal_vehicle, aero=nominal_aero,
                         density_factor=nominal_density)
    draws = Draws(np.zeros((0, 2), np.dtype(dtype)), np.zeros((0,), np.dtype(dtype)))
    if getattr(sc, "air_normals", None) is not None:
        a = sc.air_normals
        ws, wd = (np.asarray(v, dtype=np.dtype(dtype)) for v in (a.wind_speed, a.wind_direction))
        draws = Draws(np.stack([ws, wd], -1).reshape(len(ws), 2),
                      np.asarray(a.density, dtype=np.dtype(dtype)), normals=True)
    seeds = getattr(sc, "noise_seeds", None)
    key = (sample_key_data(sc.seed, 0) if seeds is None  # one key, or one per noise block
           else np.stack([sample_key_data(s, 0) for s in seeds]))
    starts = getattr(sc, "noise_block_starts_s", None)  # only with noise_seeds (checks.py)
    p = Params(**sections, model=model, env=env, key=key,
               noise_block_starts=(tuple(int(round(t / sc.sim.dt_s)) for t in starts)
                                   if starts else ()),
               draws=draws, dt_s=float(sc.sim.dt_s), n_steps=sc.sim.n_steps,
               requirements=requirements(sc, dtype))
    if p.controller.kind == ControllerKind.PLUGIN:
        _check_plugin_shapes(p, sc.controller.entry)
    return p


def _with_plugin(k: Controller, cfg, dtype) -> Controller:
    """``controller`` with its plug-in (kind: plugin, docs/autopilot.md): the object the entry
    names (static) and its gains as arrays of ``dtype``; the shapes its ``init`` and ``step``
    return checked once, abstractly (ConfigError naming the entry: never an error from inside
    the run's trace)."""
    if k.kind != ControllerKind.PLUGIN:
        return k
    from marv_jax.scenario.config.plugins import PluginError, gains_params, load_autopilot

    try:
        obj = load_autopilot(cfg.entry)
    except PluginError as exc:
        raise ConfigError(f"controller.entry '{cfg.entry}': {exc}") from None
    try:
        gains = gains_params(obj, cfg.gains, dtype)
    except Exception as exc:  # noqa: BLE001 — the user's Gains class
        raise ConfigError(f"controller.gains: entry '{cfg.entry}': its Gains cannot be built "
                          f"({type(exc).__name__}: {exc})") from None
    return dataclasses.replace(k, plugin=obj, gains=gains)


def _check_plugin_shapes(p: Params, entry: str) -> None:
    from marv_jax.model.autopilot import shape_problem

    why = shape_problem(p.controller, p.model, p.dt_s)
    if why is not None:
        raise ConfigError(f"controller.entry '{entry}': {why} (docs/autopilot.md)")


def requirements(sc, dtype=np.float64) -> tuple[Requirement, ...]:
    """A scenario's ``requirements:`` → ``Requirement`` pytrees (docs/model.md §10b): the kinds
    static, the span's times (s) and the threshold (YAML unit → SI: degrees → radians for an
    angle) arrays of ``dtype``; () without requirements."""
    import jax.numpy as jnp

    out = []
    for r in getattr(sc, "requirements", None) or ():
        lo, hi = r.span_s
        threshold = 0.0 if r.threshold is None else r.threshold / SIGNAL_UNITS[r.signal][2]
        out.append(Requirement(name=r.name, signal=r.signal, reduce=r.reduce,
                               window=r.window_kind, from_s=jnp.asarray(lo, dtype),
                               to_s=jnp.asarray(hi, dtype),
                               threshold_si=jnp.asarray(threshold, dtype)))
    return tuple(out)


def sample_key_data(seed: int, sample_id: int) -> np.ndarray:
    """Raw key data (uint32 (2,)) of sample ``sample_id``: fold_in(key(seed), sample_id), the
    key the ``mc`` sampler also folds its dispersion indices into."""
    import jax

    key = jax.random.fold_in(jax.random.key(int(seed)), np.uint32(sample_id))
    return np.asarray(jax.random.key_data(key), dtype=np.uint32)


def param_attr_path(yaml_path: str) -> tuple[tuple[str, ...], float]:
    """YAML path ('wind.azimuth_deg') → attribute path in Params (('wind', 'azimuth_rad')) and
    the factor SI → YAML."""
    if is_gain_path(yaml_path):  # a plug-in's gain (docs/autopilot.md): unitless
        return ("controller", "gains", yaml_path.split(".")[2]), 1.0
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
                default = field_default(f)
                cls = type(default) if dataclasses.is_dataclass(default) else None
                break
    return tuple(attrs), paths[yaml_path]


def with_leaf(obj: Any, attrs: tuple[str, ...], value: Any) -> Any:
    """Copy of a nested frozen dataclass with the leaf at ``attrs`` replaced."""
    if len(attrs) == 1:
        return dataclasses.replace(obj, **{attrs[0]: value})
    return dataclasses.replace(obj, **{attrs[0]: with_leaf(getattr(obj, attrs[0]), attrs[1:],
                                                          value)})
