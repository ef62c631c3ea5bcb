"""The scenario's checks that need several keys (or a campaign's dispersions), each located at
the offending key: the gust and the turbulence against the flight, the wind's knot grid and the
air normals, the hardware (the servo with friction, the inertia tensor), the flight computer and
the sensors against the step grid, the INS, and the hand-over state's keys."""

from __future__ import annotations

import typing

import numpy as np

from marv_jax.model.types import (
    CHANNELS,
    AeroModel,
    ControllerKind,
    DensityModel,
    GustOnset,
    GustShape,
    Handover,
    SensorModel,
    TurbulenceIntensity,
    WindModel,
    friction_stiffness_problem,
    spacing_problem,
)
from marv_jax.scenario.config.plugins import plugin_problems, plugin_states
from marv_jax.scenario.config.requirements import requirement_problems
from marv_jax.scenario.config.units import nominal_value, scalar_paths

# Flight-computer paths whose values must fit the step grid (docs/model.md §7a).
GRID_TIMED = ("controller.rate_hz", "controller.delay_s")


def scenario_problems(sc) -> list[tuple[tuple, str]]:
    """Checks of the environment that need several keys, each located at the offending key:
    a gust longer than the flight, a noise tick or a knot spacing that does not fit."""
    problems: list[tuple[tuple, str]] = plugin_problems(sc)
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
    return (problems + noise_block_problems(sc) + flight_computer_problems(sc)
            + hardware_problems(sc) + handover_problems(sc) + requirement_problems(sc)
            + aero_problems(sc))


_TABLE_KEYS = ("table_factors", "table_offsets")


def aero_problems(sc) -> list[tuple[tuple, str]]:
    """The aerodynamics' keys against ``aero.model`` (docs/model.md §4a): a table model needs
    its file (``aero.table``) and no fixed-gain PD (its design point has no Mach); the keys and
    dispersions of the other model are refused (they would change nothing)."""
    problems: list[tuple[tuple, str]] = []
    a = sc.aero
    table = a.model == AeroModel.TABLE
    dispersed = [(i, p) for i, d in enumerate(getattr(sc, "dispersions", []))
                 for p in d.targets if p.startswith("aero.")]
    if table and a.table is None:
        problems.append((("aero", "model"), "'table' needs aero.table: the table file (CSV or "
                         "Parquet, relative to this file)"))
    if table and sc.controller.kind == ControllerKind.PD:
        problems.append((("controller", "kind"), "'pd' with aero.model: table is not supported "
                         "(the fixed gains' design point has no Mach)"))
    if not table:
        if a.table is not None:
            problems.append((("aero", "table"), "is used only with aero.model: table"))
        for key in _TABLE_KEYS:
            for name in getattr(a, key).model_fields_set:
                problems.append((("aero", key, name),
                                 "is used only with aero.model: table"))
    for i, path in dispersed:
        if path.split(".")[1] in _TABLE_KEYS and not table:
            problems.append((("dispersions", i), f"'{path}' is used only with aero.model: "
                             "table (this scenario is analytic)"))
        elif path.split(".")[1] not in _TABLE_KEYS and table:
            problems.append((("dispersions", i), f"'{path}' is a constant of the analytic "
                             "model; with aero.model: table disperse aero.table_factors.* or "
                             "aero.table_offsets.*"))
    return problems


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
            lo, hi = d.value_range(value)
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


def noise_block_problems(sc) -> list:
    """``noise_block_starts_s`` (docs/model.md §3d): only with ``noise_seeds``, one start per
    seed, 0 first, strictly increasing, whole steps of ``sim.dt_s``, inside the run."""
    starts = getattr(sc, "noise_block_starts_s", None)
    if starts is None:
        return []
    seeds = getattr(sc, "noise_seeds", None)
    key = ("noise_block_starts_s",)
    if seeds is None:
        return [(key, "needs noise_seeds (a seed per block)")]
    if len(starts) != len(seeds):
        return [(key, f"{len(starts)} starts for {len(seeds)} noise_seeds (one per block)")]
    dt = sc.sim.dt_s
    if starts[0] != 0 or any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
        return [(key, "must begin at 0 and increase strictly")]
    if not all(_whole_steps(t, dt) for t in starts) or starts[-1] / dt >= sc.sim.n_steps:
        return [(key, f"every start must be a whole number of steps of sim.dt_s = {dt:g} s "
                      f"inside the run's {sc.sim.duration_s:g} s")]
    return []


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
    if sampled and k.kind == ControllerKind.PLUGIN and (n := plugin_states(k)):
        problems.append((("controller", "rate_hz"),
                         f"a sampled flight computer holds the law's output and does not "
                         f"integrate its state: the autopilot '{k.entry}' has {n} continuous "
                         "states (use rate_hz: 0, or a stateless law: docs/autopilot.md)"))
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
