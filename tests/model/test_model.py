"""Model tests (float64): invariants of the two-body dynamics, RK4 order, an independent
ODE reference, the atmosphere and the wind, trim and the short period, failure statuses,
attitude kinematics and the ``marv simulate`` command line (docs/model.md §1–6, §9).

Cost: every distinct static configuration of ``simulate.run`` costs one XLA compilation (several
seconds on CPU), so the runs below share a handful of module-level jitted functions and
module-scoped fixtures; parameters that are pytree leaves (amplitudes, initial values, inertias)
change without recompiling. The ``marv simulate`` subprocesses start in the background at the
beginning of the module (only when a CLI test is selected) and overlap the in-process work.
"""

from __future__ import annotations

import dataclasses
import math
import os
import subprocess
import sys
import threading
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import yaml
from jax.flatten_util import ravel_pytree
from scipy.integrate import cumulative_simpson, solve_ivp

import marv_jax  # noqa: F401  (enables float64)
from marv_jax import cli
from marv_jax.model import aero, atmosphere, columns, dynamics, kinematics, simulate, types, wind
from marv_jax.model.vehicle import mass_ratio, reduced_mass_kg, trim_alpha_rad
from marv_jax.numerics import integrate
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
FREE_FLIGHT = ROOT / "campaigns" / "checks" / "free_flight.yaml"
TRIM = ROOT / "campaigns" / "checks" / "trim_50km.yaml"

# --- Tolerances (each with the value measured when it was set) -----------------------------------
# Free flight, RK4 at 1 ms over 5 s (10 s with gravity):
_H_RTOL = 1e-9  # |ΔH_C|/|H_C| of the system angular momentum: 1.5e-10 measured (RK4 truncation)
# System CM vs its exact motion: 8e-11 m measured without gravity (5 s), 1.5e-10 m with gravity
# (10 s), flown at 1 km: at the YAML's 50 km the rounding of the altitude state alone (ulp(5e4 m)
# = 7e-12 m per step) reaches 5e-10 m, so the CM checks override initial.alt_m (nothing depends
# on the altitude without aerodynamics; a leaf, so no recompilation).
_CM_ATOL_M = 1e-9
_CM_ALT = "initial.alt_m=1000"
_CM_VEL_ATOL_MPS = 1e-9  # v_C(t) − v_C(0) from the state formula: 3.6e-11 m/s measured
_ENERGY_RTOL = 1e-12  # ½ωᵀJ_sω with the mass locked: 1.8e-14 measured (rounding level)
_LOCKED_H_RTOL = 1e-12  # H_C with the mass locked: 1.5e-14 measured
_HAND_RK4_RTOL = 1e-14  # integrate vs RK4 by hand: the same formulas; XLA may contract to FMA
# RK4 order: log-log slope of the final-state error over dt = 8, 4, 2, 1 ms: 4.02 measured.
_ORDER = 4.0
_ORDER_TOL = 0.3
_ROUNDOFF_REL = 2e-13  # 1000 steps × eps: the 1 ms errors (9.7e-12, 4e-10) must stay 10× above
# DOP853 (rtol = atol = 1e-12) vs RK4 at 1 ms, 2 s, aero + gravity + wind on, mass on a sine:
_DOP_RTOL = 1e-8  # of each state's scale: 1.75e-9 measured (worst: the mass rate, see the test)
_ZERO_ATOL = 1e-14  # states that stay exactly 0 (mass y, prefilter): 0 measured
# Atmosphere: ambiance implements the same standard with its own constants.
_US76_RTOL = 1e-4  # density, 0–80 km every 500 m: 8.3e-6 measured
_ISOTHERMAL_RTOL = 1e-12  # our extension vs the closed-form isothermal law: rounding only
_CONTINUITY_RTOL = 1e-8  # ρ(86 km ∓ 1 µm): the density itself changes by 3.6e-10 over 2 µm
_EXACT = 1e-12  # closed forms (gravity, wind table, kinematics): rounding only
# Trim at 50 km, 7000 m/s:
_TRIM_ALPHA_TOL_DEG = 0.1  # |α − 5°| over 10 s trimmed: 0.011° measured
_SP_RTOL_Q0 = 0.10  # first quarter period vs ω from q(0): 0.65 % measured
_SP_RTOL_LOCAL = 0.02  # each half period vs ω from q at its middle: 3e-4 measured
_ROLL_ACCEL_RTOL = 1e-6  # ω̇_x vs ε r F_y,b / J_s,xx: 0 measured (same formula, exact)
# Paper / docs/model.md constants, written out independently of the package:
_G0 = 9.80665  # m/s² (docs/model.md §3)
_R_E = 6_371_000.0  # m (docs/model.md §3)
_R_AIR = 8.31432 / 0.0289644  # J/(kg K): the standard's R*/M0
_R0_GEOPOTENTIAL = 6_356_766.0  # m: the standard's Earth radius for geopotential height
_T86_K = 186.946  # US76 molecular-scale temperature at 84.852 km geopotential (86 km geometric)
_TABLE1_ALT_KM = [1, 3, 5, 7, 9, 11, 12, 13, 14, 15, 20, 30, 40, 50, 80]
_TABLE1_W_MPS = [28, 38, 56, 68, 88, 88, 92, 88, 88, 70, 41, 60, 90, 120, 120]
_CLI_TIMEOUT_S = 600  # a `marv simulate` subprocess (≈ 10–20 s on 2 loaded cores)


# --- Compiled once per session --------------------------------------------------------------------
_run = jax.jit(simulate.run, static_argnames=("save_every",))
_, _unravel_state = ravel_pytree(simulate.initial_state(types.Params()))


@jax.jit
def _flat_field_jit(p, y, t, d):
    dx, _ = simulate.vector_field(p, _unravel_state(y), t, d)
    return ravel_pytree(dx)[0]


def _flat_field(p, y, t, d):
    """simulate.vector_field on a flat state vector (for SciPy); strong float64 arguments so
    that every call hits the same compilation."""
    return _flat_field_jit(p, np.asarray(y, np.float64), np.float64(t), d)


_ORDER_BLOCK = 125  # RK4 steps per call of the order-study block


@jax.jit
def _rk4_block(p, x, d, dt):
    """``_ORDER_BLOCK`` RK4 steps of the (autonomous) field with ``integrate.integrate``; dt is
    traced, so one compilation serves every step size."""
    x_f, _, _, _ = integrate.integrate(simulate.vector_field, None, p, x, d, dt=dt,
                                       n_steps=_ORDER_BLOCK)
    return x_f


# Small pure functions, jitted (eager op-by-op dispatch would compile every primitive anew).
_us76 = jax.jit(atmosphere.us76)
_gravity = jax.jit(atmosphere.gravity_mps2)
_wind_envelope = jax.jit(atmosphere.wind_speed_envelope_mps)
_wind_ground = jax.jit(lambda w, h: wind.profile_wind_g(w, types.Draws(), h))
_dcm = jax.jit(jax.vmap(kinematics.dcm_ground_to_body))
_dcm_dot = jax.jit(jax.vmap(lambda e, ed: jax.jacfwd(kinematics.dcm_ground_to_body)(e) @ ed))
_body_rates = jax.jit(jax.vmap(kinematics.body_rates_from_euler_rates))
_euler_rates = jax.jit(jax.vmap(kinematics.euler_rates))
_air_data = jax.jit(aero.air_data)
_aero_force = jax.jit(aero.aero_force_body)


@jax.jit
def _trim_air_data(alpha, roll, flight_path, heading):
    """attitude_for_trim, then (α, β) of the velocity along the flight path in those axes."""
    euler = kinematics.attitude_for_trim(alpha, roll, flight_path, heading)
    c = jnp.cos(flight_path)
    v_g = 7000.0 * jnp.stack([c * jnp.cos(heading), jnp.sin(flight_path), -c * jnp.sin(heading)])
    _, a, b = aero.air_data(kinematics.dcm_ground_to_body(euler) @ v_g)
    return euler, a, b


def _invariants_one(v, xs):
    """(C_b^g H_C, r_C, v_C, rotational energy) of one state (docs/model.md §5)."""
    C_bg = kinematics.dcm_ground_to_body(xs.euler_rad).T
    P = dynamics.mass_position_body(v, xs.mass_pos_m)
    P_dot = dynamics.lift_to_3(xs.mass_vel_mps)
    H_g = C_bg @ dynamics.angular_momentum_cm_body(v, xs.omega_radps, P, P_dot)
    r_C = dynamics.system_cm_ground(v, xs.pos_g_m, C_bg, P)
    v_C = xs.vel_g_mps + mass_ratio(v) * (C_bg @ (jnp.cross(xs.omega_radps, P) + P_dot))
    energy = dynamics.rotational_energy(v, xs.omega_radps, P)
    return H_g, r_C, v_C, energy


_invariants = jax.jit(jax.vmap(_invariants_one, in_axes=(None, 0)))


def _params(path, *overrides):
    return config.to_params(config.load_scenario(path, list(overrides)))


def _simulate(p, save_every):
    values, status, history = _run(p, save_every=save_every)
    return ({k: float(v) for k, v in jax.device_get(values).items()}, int(status),
            jax.device_get(history))


def _history_flat(states):
    """Stacked State history → (n_samples, n_states) array, in ravel_pytree order."""
    return np.asarray(jax.vmap(lambda s: ravel_pytree(s)[0])(states))


# --- Fixtures: the shared runs --------------------------------------------------------------------
@pytest.fixture(scope="module")
def free_flight():
    p = _params(FREE_FLIGHT)
    return p, *_simulate(p, save_every=1)


@pytest.fixture(scope="module")
def trim_run():
    p = _params(TRIM)
    return p, *_simulate(p, save_every=10)


def _invariant_series(p, history, save_every=1):
    H, r_C, v_C, E = (np.asarray(a) for a in _invariants(p.vehicle, history[0]))
    t = np.arange(H.shape[0]) * save_every * p.dt_s  # n_steps is a multiple of save_every
    return t, H, r_C, v_C, E


# === 1. Invariants (model.md §5) ==================================================================
def test_free_flight_angular_momentum_and_cm_line(free_flight):
    p, _, status, history = free_flight
    assert columns.STATUS_NAMES[status] == "ok"
    _, H, _, _, _ = _invariant_series(p, history)
    # the mass really moves on both axes and the vehicle rotates about all three
    assert np.ptp(history[0].mass_pos_m, axis=0).min() > 0.25
    assert np.all(np.abs(history[0].omega_radps[0]) > 0.1)
    assert np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]) < _H_RTOL
    # the system CM moves on the straight line r_C(0) + v_C(0) t (flown at 1 km: _CM_ATOL_M)
    p = _params(FREE_FLIGHT, _CM_ALT)
    _, status, history = _simulate(p, save_every=1)
    assert columns.STATUS_NAMES[status] == "ok"
    t, _, r_C, v_C, _ = _invariant_series(p, history)
    assert np.max(np.abs(r_C - (r_C[0] + v_C[0] * t[:, None]))) < _CM_ATOL_M
    # v_C from the state formula is the constant CM velocity at every sample
    assert np.max(np.abs(v_C - v_C[0])) < _CM_VEL_ATOL_MPS


def test_free_flight_with_gravity_cm_falls_freely():
    """The code applies g at O's altitude to the total mass (model.md §5, simulate.vector_field), so
    the exact CM motion is ÿ_C = −g(h_O(t)) with h_O = y_C − ε (C_b^g P)_y, straight in x and z.
    We integrate that twice with Simpson's rule along h_O(t) of the run (10 ms samples; g(h_O) is
    smooth, the quadrature error is ~1e-13 m). Using g at the CM's own altitude instead would
    miss by ~1e-7 m (8.5e-8 m measured) and a constant g by 1.2e-2 m: both far above the
    tolerance (the last assert checks the second).

    To share the trim runs' compilation (a static switch such as environment.gravity costs a
    compile), free_flight.yaml is run with the trim scenario's switches and the aerodynamics
    removed through a zero density factor instead (q = 0: F = M = 0 exactly), over 10 s."""
    p = _params(FREE_FLIGHT, "environment.aerodynamics=true", "environment.gravity=true",
                "environment.wind=true", "initial.trim=true", "sim.duration_s=10", _CM_ALT)
    p = dataclasses.replace(p, atmosphere=dataclasses.replace(
        p.atmosphere, density_factor=jnp.zeros_like(p.atmosphere.density_factor)))
    _, status, history = _simulate(p, save_every=10)
    assert columns.STATUS_NAMES[status] == "ok"
    assert np.all(np.asarray(history[1]["q_pa"]) == 0.0)
    t, H, r_C, v_C, _ = _invariant_series(p, history, save_every=10)
    # gravity is uniform across the two bodies at each instant: H_C is still conserved
    assert np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]) < _H_RTOL
    h_O = np.asarray(history[0].pos_g_m)[:, 1]
    g = _G0 * (_R_E / (_R_E + h_O)) ** 2
    v_y = v_C[0, 1] - cumulative_simpson(g, x=t, initial=0.0)
    y_C = r_C[0, 1] + cumulative_simpson(v_y, x=t, initial=0.0)
    assert np.max(np.abs(r_C[:, 1] - y_C)) < _CM_ATOL_M
    horizontal = r_C[0, [0, 2]] + v_C[0, [0, 2]] * t[:, None]
    assert np.max(np.abs(r_C[:, [0, 2]] - horizontal)) < _CM_ATOL_M
    # sensitivity: the altitude dependence of g is resolved by far
    constant_g = r_C[0, 1] + v_C[0, 1] * t - 0.5 * g[0] * t**2
    assert np.max(np.abs(r_C[:, 1] - constant_g)) > 1e5 * _CM_ATOL_M


def test_free_flight_locked_mass_energy_and_momentum():
    q0, r0 = 0.2, -0.3
    p = _params(FREE_FLIGHT, _CM_ALT, "mass_command.y.amplitude_m=0",
                "mass_command.z.amplitude_m=0", f"initial.mass_y_m={q0}", f"initial.mass_z_m={r0}",
                f"mass_command.y.offset_m={q0}", f"mass_command.z.offset_m={r0}")
    _, status, history = _simulate(p, save_every=1)
    assert columns.STATUS_NAMES[status] == "ok"
    mass = np.asarray(history[0].mass_pos_m)
    assert np.all(mass == np.array([q0, r0]))  # locked: command = position, rate 0
    assert np.all(np.asarray(history[0].mass_vel_mps) == 0.0)
    t, H, r_C, v_C, E = _invariant_series(p, history)
    assert np.max(np.abs(E - E[0])) / E[0] < _ENERGY_RTOL
    assert np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]) < _LOCKED_H_RTOL
    assert np.max(np.abs(r_C - (r_C[0] + v_C[0] * t[:, None]))) < _CM_ATOL_M
    # the off-centre mass makes J_s non-diagonal: the motion is a genuine 3-axis tumble
    assert np.ptp(np.asarray(history[0].omega_radps), axis=0).min() > 1e-3


# === 2. RK4 order =================================================================================
def _final_state(p, x0, d0, dt, duration_s):
    n_blocks = int(round(duration_s / (_ORDER_BLOCK * dt)))
    assert abs(n_blocks * _ORDER_BLOCK * dt - duration_s) < 1e-12
    x = x0
    for _ in range(n_blocks):
        x = _rk4_block(p, x, d0, np.float64(dt))
    return np.asarray(ravel_pytree(x)[0])


def test_rk4_fourth_order_convergence():
    """Trim scenario started 2° off trim, open loop, mass centred, no wind: a smooth right-hand
    side (no limit active, 1 s stays inside one atmosphere layer). Block integration restarts
    t at 0, which is exact here because the field does not depend on t (the raw command is
    constant for t ≥ 0 and the open-loop mass command is 0)."""
    p = _params(TRIM, "initial.alpha_offset_deg=2")
    x0, d0 = simulate.initial_state(p), simulate.initial_discrete(p)
    duration = 1.0
    ref = _final_state(p, x0, d0, 1e-3 / 16, duration)
    dts = np.array([8e-3, 4e-3, 2e-3, 1e-3])
    scale = np.maximum(np.abs(ref), np.abs(np.asarray(ravel_pytree(x0)[0])))
    live = scale > 0
    errors = np.array([np.abs(_final_state(p, x0, d0, dt, duration) - ref) for dt in dts])
    assert np.all(errors[:, ~live] <= _ZERO_ATOL)
    norm_all = np.max(errors[:, live] / scale[live], axis=1)
    # the attitude and body rates alone (the short-period motion), State order: euler = 6:9,
    # omega = 9:12
    att = np.zeros_like(live)
    att[6:12] = True
    att &= live
    norm_att = np.max(errors[:, att] / scale[att], axis=1)
    for norm in (norm_all, norm_att):
        assert norm[-1] > 10 * _ROUNDOFF_REL  # the smallest dt is still truncation-dominated
        slope = np.polyfit(np.log(dts), np.log(norm), 1)[0]
        assert abs(slope - _ORDER) < _ORDER_TOL, (slope, norm)


# === 3. Independent reference: SciPy DOP853 =======================================================
def test_rk4_matches_dop853_with_aero_gravity_wind():
    """Aerodynamics, gravity and wind (Table 1, azimuth 30°) all on, open loop, the mass on a
    small 0.5 Hz sine on z, 2 s from the paper's initial condition (stays within one wind segment
    and one atmosphere layer: smooth). The servo is slowed to ω_a = 30 rad/s: RK4's error on the
    forced servo response at 1 ms grows like ω_a³ (mass rate relative to its scale, measured on
    the servo alone: 1.4e-9 at 30, 1.2e-8 at 60, 5.4e-8 at 100 rad/s; the whole model at the
    default 300 rad/s: 1.5e-6), and this test is about the vector field and the integrator
    agreeing, not about the servo's step size. The mass starts at the
    sine's initial value (cosine phase) so the servo transient is small."""
    amp = 0.05
    p = _params(TRIM, "wind.scale=1", "wind.azimuth_deg=30", "actuator.omega_a=30",
                f"mass_command.z.amplitude_m={amp}", "mass_command.z.frequency_hz=0.5",
                "mass_command.z.phase_deg=90", f"initial.mass_z_m={amp}")
    assert p.env.aerodynamics and p.env.gravity and p.env.wind
    values, status, history = _simulate(p, save_every=10)
    assert columns.STATUS_NAMES[status] == "ok"
    assert values["rate_limit_time_s"] == 0.0 and values["saturation_time_s"] == 0.0
    t_eval = np.arange(201) * 10 * p.dt_s  # 0 … 2 s, the saved samples
    rk4 = _history_flat(history[0])[: t_eval.size]
    d0 = simulate.initial_discrete(p)
    y0 = np.asarray(ravel_pytree(simulate.initial_state(p))[0])
    np.testing.assert_array_equal(rk4[0], y0)
    sol = solve_ivp(lambda t, y: np.asarray(_flat_field(p, y, t, d0)), (0.0, t_eval[-1]), y0,
                    method="DOP853", rtol=1e-12, atol=1e-12, t_eval=t_eval)
    assert sol.success
    ref = sol.y.T
    scale = np.max(np.abs(ref), axis=0)
    err = np.max(np.abs(rk4 - ref), axis=0)
    # the wind really acts: a cross-range velocity builds up
    assert scale[5] > 0.1
    assert np.all(err <= _DOP_RTOL * scale + _ZERO_ATOL), err / np.where(scale > 0, scale, 1)


# === 4. Atmosphere, gravity, wind (model.md §3) ===================================================
def test_us76_density_matches_ambiance():
    ambiance = pytest.importorskip("ambiance")
    h = np.arange(0.0, 80_000.0 + 1.0, 500.0)
    rho = np.asarray(_us76(h)[0])
    ref = ambiance.Atmosphere(h).density
    assert np.max(np.abs(rho / ref - 1.0)) < _US76_RTOL


def test_us76_extension_above_86km():
    """Ours (atmosphere.us76 docstring): isothermal at the 86 km temperature above 86 km."""
    h86 = 86_000.0
    rho_lo, rho_hi = np.asarray(_us76(np.array([h86 - 1e-6, h86 + 1e-6]))[0])
    assert abs(rho_hi / rho_lo - 1.0) < _CONTINUITY_RTOL
    h = np.arange(h86, 150_000.0 + 1.0, 100.0)
    rho, temp, pres, _ = (np.asarray(a) for a in _us76(h))
    assert np.all(rho > 0.0)
    assert np.all(np.diff(rho) < 0.0)
    assert np.max(np.abs(temp - _T86_K)) < 1e-9  # held at the 86 km value
    rho86, t86 = rho[0], temp[0]
    hgp = _R0_GEOPOTENTIAL * h / (_R0_GEOPOTENTIAL + h)
    hgp86 = _R0_GEOPOTENTIAL * h86 / (_R0_GEOPOTENTIAL + h86)
    law = rho86 * np.exp(-_G0 * (hgp - hgp86) / (_R_AIR * t86))
    np.testing.assert_allclose(rho, law, rtol=_ISOTHERMAL_RTOL)
    np.testing.assert_allclose(pres, rho * _R_AIR * temp, rtol=_ISOTHERMAL_RTOL)


def test_gravity_model():
    h = np.array([0.0, 50_000.0, 150_000.0])
    g = np.asarray(_gravity(h))
    assert g[0] == _G0
    np.testing.assert_allclose(g, _G0 * (_R_E / (_R_E + h)) ** 2, rtol=_EXACT)


def test_wind_envelope_table1():
    alt = np.array(_TABLE1_ALT_KM, float) * 1000.0
    table = np.array(_TABLE1_W_MPS, float)
    mid = 0.5 * (alt[1:] + alt[:-1])
    below, above = np.array([0.0, 500.0, 999.0]), np.array([80_000.0, 100_000.0, 150_000.0])
    w = np.asarray(_wind_envelope(np.concatenate([alt, mid, below, above])))
    w_table, w_mid = w[: alt.size], w[alt.size: alt.size + mid.size]
    w_below, w_above = w[-6:-3], w[-3:]
    np.testing.assert_allclose(w_table, table, rtol=0, atol=_EXACT)
    np.testing.assert_allclose(w_mid, 0.5 * (table[1:] + table[:-1]), atol=_EXACT)  # linear
    np.testing.assert_allclose(w_below, 28.0, atol=_EXACT)  # end values held
    np.testing.assert_allclose(w_above, 120.0, atol=_EXACT)
    # azimuth rotates the vector in the x–z plane, magnitude scale·W(h); W(12 km) = 92 m/s
    for chi_deg, scale in [(0.0, 1.0), (30.0, 1.0), (90.0, 0.5), (-135.0, 2.0)]:
        chi = math.radians(chi_deg)
        w = types.Wind(np.float64(scale), np.float64(chi))
        wg = np.asarray(_wind_ground(w, np.float64(12_000.0)))
        np.testing.assert_allclose(wg, scale * 92.0 * np.array([math.cos(chi), 0.0,
                                                                 math.sin(chi)]), atol=_EXACT)


# === 5. Trim, short period, roll control authority ================================================
def test_trimmed_alpha_holds(trim_run):
    p, _, status, history = trim_run
    assert columns.STATUS_NAMES[status] == "ok"
    alpha_deg = np.rad2deg(np.asarray(history[1]["alpha_rad"]))
    assert alpha_deg.size == p.n_steps // 10 + 1  # the whole 10 s
    assert np.max(np.abs(alpha_deg - 5.0)) < _TRIM_ALPHA_TOL_DEG


def test_short_period_frequency():
    """Released 2° off trim, α oscillates about 5° at ω_sp = sqrt(−m_z^α q S L / J_z),
    ≈ 3.5 rad/s at 50 km (model.md §9). The vehicle descends at 1.2 km/s, so q grows by ~60 % over
    3 s and the frequency with it: the mean frequency over the first 3 s is 13 % above the
    t = 0 value (that is physics, not an error). So we check the first quarter period against
    ω(q(0)) and each half period against ω(q) at its middle."""
    p = _params(TRIM, "initial.alpha_offset_deg=2")
    _, status, history = _simulate(p, save_every=10)
    assert columns.STATUS_NAMES[status] == "ok"
    dt_save = 10 * p.dt_s
    alpha_trim = float(trim_alpha_rad(p.aero))
    a = np.rad2deg(np.asarray(history[1]["alpha_rad"]) - alpha_trim)
    q = np.asarray(history[1]["q_pa"])
    t = np.arange(a.size) * dt_save
    assert abs(a[0] - 2.0) < _EXACT
    i = np.nonzero(np.sign(a[1:]) * np.sign(a[:-1]) < 0)[0]
    crossings = t[i] - a[i] * dt_save / (a[i + 1] - a[i])
    crossings = crossings[crossings <= 3.2]
    assert crossings.size >= 3
    v = p.vehicle
    k = -float(p.aero.mz_alpha) * float(v.ref_area_m2) * float(v.length_m) / float(
        v.inertia_z_kgm2)
    omega0 = math.sqrt(k * q[0])
    assert 3.3 < omega0 < 3.7  # ≈ 3.5 rad/s at 50 km (docs/model.md §9)
    omega_first = (math.pi / 2) / crossings[0]  # released at the peak: a quarter period
    assert abs(omega_first / omega0 - 1.0) < _SP_RTOL_Q0
    omega_half = math.pi / np.diff(crossings)
    mid = 0.5 * (crossings[1:] + crossings[:-1])
    omega_local = np.sqrt(k * np.interp(mid, t, q))
    np.testing.assert_allclose(omega_half, omega_local, rtol=_SP_RTOL_LOCAL)
    assert np.all(np.diff(omega_half) > 0)  # q rises on the way down


def test_mass_offset_roll_acceleration():
    """docs/model.md §5: with P = (0, 0, r), ω = 0, Ṗ = P̈ = 0 and β = 0 the roll acceleration is
    ε r F_y,b / J_s,xx, J_s,xx = J_x + µ r²; F_y,b from aero.aero_force_body directly."""
    r = 0.3
    p = _params(TRIM, f"initial.mass_z_m={r}", f"mass_command.z.offset_m={r}")
    x0, d0 = simulate.initial_state(p), simulate.initial_discrete(p)
    dx = _unravel_state(_flat_field(p, ravel_pytree(x0)[0], 0.0, d0))
    assert np.all(np.asarray(dx.mass_vel_mps) == 0.0)  # the mass is held: P̈ = 0
    C_gb = np.asarray(_dcm(x0.euler_rad[None]))[0]
    speed, alpha, beta = _air_data(C_gb @ np.asarray(x0.vel_g_mps))
    assert abs(float(beta)) < _EXACT and abs(float(alpha) - float(trim_alpha_rad(p.aero))) < _EXACT
    rho = float(_us76(x0.pos_g_m[1])[0])
    q_pa = np.float64(0.5 * rho * float(speed) ** 2)
    v = p.vehicle
    F_b = np.asarray(_aero_force(p.aero, v, q_pa, alpha, beta))
    expected = (float(mass_ratio(v)) * r * F_b[1]
                / (float(v.inertia_x_kgm2) + float(reduced_mass_kg(v)) * r**2))
    assert expected > 0.0  # positive r with positive lift rolls positively
    assert abs(float(dx.omega_radps[0]) / expected - 1.0) < _ROLL_ACCEL_RTOL


# === 6. Failure is a status =======================================================================
def _assert_failed_run(values, status, history, name):
    assert columns.STATUS_NAMES[status] == name
    assert status != columns.STATUS["ok"]
    # every metric, the air summaries and the onset cause code (the kernel's whole row)
    assert set(values) == {*columns.METRIC_COLUMNS, *columns.AIR_COLUMNS, "onset_cause_code"}
    assert math.isfinite(values["status_time_s"])
    for leaf in jax.tree_util.tree_leaves(history):
        assert np.all(np.isfinite(np.asarray(leaf)))


def test_blow_up_is_a_status():
    """J_x = 1e-12 kg·m² with a small roll rate: the roll-damping eigenvalue
    q S L² m_x^ω̄x / (V J_x) ≈ −5e8 1/s puts RK4 at 1 ms (|λ dt| ≈ 5e5 ≫ 2.8) far outside its
    stability region; the state overflows to inf/NaN within two steps. (J_x = 1e-12 without a
    roll rate does not blow up: nothing excites the roll mode.)"""
    p = _params(TRIM, "vehicle.inertia_x_kgm2=1e-12", "initial.wx_dps=1")
    values, status, history = _simulate(p, save_every=10)
    _assert_failed_run(values, status, history, "nonfinite")
    assert values["status_time_s"] < 0.01
    # frozen at its last good value: every saved sample after the failure is the same state
    last = _history_flat(history[0])
    assert np.all(last[1:] == last[1])


def test_singular_attitude_is_a_status():
    p = _params(FREE_FLIGHT, "initial.pitch_deg=89.5")
    assert not p.initial.trim
    values, status, history = _simulate(p, save_every=1)
    _assert_failed_run(values, status, history, "singular_attitude")
    assert values["status_time_s"] == pytest.approx(p.dt_s)


# === 7. Kinematics (model.md §1) ==================================================================
def _random_attitudes(n=20, seed=0):
    rng = np.random.default_rng(seed)
    lo, hi = np.deg2rad([-80.0, -180.0, -180.0]), np.deg2rad([80.0, 180.0, 180.0])
    return rng.uniform(lo, hi, size=(n, 3)), rng.normal(size=(n, 3))


def test_euler_rates_invert_body_rates():
    euler, rates = _random_attitudes()
    omega = np.asarray(_body_rates(euler, rates))
    # |tan ϑ| ≤ 5.7 and 1/cos ϑ ≤ 5.8 at |ϑ| ≤ 80° amplify rounding by that much
    np.testing.assert_allclose(_euler_rates(euler, omega), rates, rtol=0, atol=10 * _EXACT)
    np.testing.assert_allclose(_body_rates(euler, _euler_rates(euler, omega)), omega, rtol=0,
                               atol=10 * _EXACT)


def test_dcm_orthonormal_and_consistent_with_body_rates():
    euler, rates = _random_attitudes()
    C = np.asarray(_dcm(euler))
    np.testing.assert_allclose(C @ np.swapaxes(C, 1, 2), np.broadcast_to(np.eye(3), C.shape),
                               atol=_EXACT)
    np.testing.assert_allclose(np.linalg.det(C), 1.0, atol=_EXACT)
    # Ċ_g^b = −[ω×] C_g^b: eq. (12) is the body rate of this DCM
    W = -np.asarray(_dcm_dot(euler, rates)) @ np.swapaxes(C, 1, 2)
    np.testing.assert_allclose(W, -np.swapaxes(W, 1, 2), atol=_EXACT)
    omega = np.stack([W[:, 2, 1], W[:, 0, 2], W[:, 1, 0]], axis=1)
    np.testing.assert_allclose(_body_rates(euler, rates), omega, atol=_EXACT)


@pytest.mark.parametrize(("alpha", "roll", "flight_path", "heading"),
                         [(5, 0, -10, 0), (5, 40, -10, 30), (12, -120, 20, -75),
                          (-3, 170, -60, 200), (8, 90, 0, 0)])
def test_attitude_for_trim(alpha, roll, flight_path, heading):
    args = np.deg2rad(np.array([alpha, roll, flight_path, heading], np.float64))
    euler, alpha_out, beta_out = (np.asarray(a) for a in _trim_air_data(*args))
    assert euler[2] == pytest.approx(args[1], abs=_EXACT)  # the requested roll
    assert alpha_out == pytest.approx(args[0], abs=_EXACT)
    assert beta_out == pytest.approx(0.0, abs=_EXACT)


# === 8. Command line ==============================================================================
_TRAJECTORY_COLUMNS = ("t_s x_m y_m z_m vx_mps vy_mps vz_mps pitch_deg yaw_deg roll_deg wx_radps "
                       "wy_radps wz_radps mass_y_m mass_z_m mass_vy_mps mass_vz_mps alt_m "
                       "speed_mps mach alpha_deg beta_deg q_pa").split()


def _marv(*args, env=None):
    return subprocess.run([sys.executable, "-m", "marv_jax.cli", *map(str, args)],
                          capture_output=True, text=True, timeout=_CLI_TIMEOUT_S, cwd=ROOT,
                          env=env)


class _CliRuns:
    """The successful ``marv simulate`` runs (3 in all), started in background threads:
    free_flight; trim_50km with --set actuator.omega_a=200; then the trim run's resolved.yaml
    again (sharing a private JAX compilation cache with the trim run, so it skips the compile;
    the parameters still come only from resolved.yaml). Plus one bad-input process."""

    def __init__(self, tmp: Path):
        self.tmp = tmp
        self.results: dict[str, subprocess.CompletedProcess] = {}
        env = dict(os.environ, JAX_COMPILATION_CACHE_DIR=str(tmp / "jax_cache"))

        def free():
            self.results["free"] = _marv("simulate", FREE_FLIGHT, "--out", tmp / "free")

        def trim():
            self.results["trim"] = _marv("simulate", TRIM, "--out", tmp / "trim", "--set",
                                         "actuator.omega_a=200", env=env)
            self.results["rerun"] = _marv("simulate", tmp / "trim" / "resolved.yaml", "--out",
                                          tmp / "rerun", env=env)

        def bad():
            path = tmp / "unknown_key.yaml"
            path.write_text("name: bad\nsim:\n  dt_s: 0.001\n  bogus: 3\n")
            self.results["bad"] = _marv("simulate", path, "--out", tmp / "bad")

        def guarded(job):
            def target():
                try:
                    job()
                except Exception as exc:  # reported by get(), in the test that needs it
                    self.errors.append(exc)
            return target

        self.errors: list[Exception] = []
        self.threads = [threading.Thread(target=guarded(f), daemon=True)
                        for f in (free, trim, bad)]
        for th in self.threads:
            th.start()

    def get(self, key) -> subprocess.CompletedProcess:
        for th in self.threads:
            th.join(_CLI_TIMEOUT_S * 2)
        assert key in self.results, f"`marv simulate` ({key}) did not finish: {self.errors}"
        res = self.results[key]
        assert res.returncode == (2 if key == "bad" else 0), res.stderr[-3000:]
        return res


@pytest.fixture(scope="module", autouse=True)
def _cli_runs_background(request, tmp_path_factory):
    """Start the CLI subprocesses early (only if a test of this module that reads them is
    selected: one that takes ``cli_runs``), so that they overlap the in-process compilations."""
    selected = any(item.module is request.module and "cli_runs" in item.fixturenames
                   for item in request.session.items)
    runs = _CliRuns(tmp_path_factory.mktemp("cli")) if selected else None
    yield runs
    if runs is not None:
        for th in runs.threads:
            th.join(_CLI_TIMEOUT_S * 2)


@pytest.fixture(scope="module")
def cli_runs(_cli_runs_background):
    assert _cli_runs_background is not None
    return _cli_runs_background


def _check_outputs(out: Path, n_rows: int):
    df = pd.read_parquet(out / "trajectory.parquet")
    missing = [c for c in _TRAJECTORY_COLUMNS if c not in df.columns]
    assert not missing
    assert len(df) == n_rows
    assert np.all(np.isfinite(df[_TRAJECTORY_COLUMNS].to_numpy()))
    assert (out / "trajectory.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    resolved = yaml.safe_load((out / "resolved.yaml").read_text())
    config.validate(config.Scenario, resolved, "resolved.yaml")  # a valid full scenario
    return df, resolved


@pytest.mark.slow
def test_cli_free_flight(cli_runs, free_flight):
    cli_runs.get("free")
    df, resolved = _check_outputs(cli_runs.tmp / "free", n_rows=5001)
    assert resolved["actuator"]["omega_a"] == 60.0
    # the file holds what the engine computes (same program, same parameters)
    p, _, _, history = free_flight
    np.testing.assert_allclose(df[["x_m", "y_m", "z_m"]].to_numpy(), history[0].pos_g_m,
                               rtol=1e-12, atol=1e-9)
    np.testing.assert_allclose(df["t_s"].to_numpy(), np.arange(5001) * p.dt_s, atol=1e-12)


@pytest.mark.slow
def test_cli_trim_set_and_resolved_rerun(cli_runs):
    cli_runs.get("trim")
    cli_runs.get("rerun")
    df, resolved = _check_outputs(cli_runs.tmp / "trim", n_rows=1001)
    assert resolved["actuator"]["omega_a"] == 200.0  # --set shows up in resolved.yaml
    assert np.max(np.abs(df["alpha_deg"] - 5.0)) < _TRIM_ALPHA_TOL_DEG
    df2, resolved2 = _check_outputs(cli_runs.tmp / "rerun", n_rows=1001)
    assert resolved2 == resolved
    pd.testing.assert_frame_equal(df, df2, check_exact=True)


@pytest.mark.slow
def test_cli_bad_input_process_exit_code(cli_runs):
    res = cli_runs.get("bad")
    assert "unknown_key.yaml" in res.stderr and "sim.bogus" in res.stderr


@pytest.mark.parametrize(("text", "sets", "words"), [
    ("sim:\n  dt_s: 0.001\n  bogus: 3\n", [], ["sim.bogus"]),  # unknown key
    ("sim: {dt_s: fast}\n", [], ["sim.dt_s"]),  # wrong type
    ("sim: {dt_s: -0.001}\n", [], ["sim.dt_s"]),  # negative step
    (None, [], []),  # missing file
    # a bad --set is blamed on the command line, not on the file (whose line the run never saw)
    ("name: ok\n", ["actuator.omega_a=fast"], ["--set actuator.omega_a=fast", "(command line)"]),
    ("name: ok\n", ["actuator.omega_a"], ["actuator.omega_a", "--set"]),  # --set without '='
    ("name: ok\n", ["actuator.bogus=1"], ["--set actuator.bogus=1", "key 'actuator.bogus'"]),
], ids=["unknown-key", "wrong-type", "negative-dt", "missing-file", "set-type", "set-syntax",
        "set-unknown"])
def test_cli_bad_input(tmp_path, capsys, text, sets, words):
    """Bad input fails before any compilation: exit code 2, the message names file and key.
    (``cli.main``'s return value is the process's exit code; one real process is checked in
    test_cli_bad_input_process_exit_code.)"""
    path = tmp_path / "scenario.yaml"
    if text is not None:
        path.write_text(text)
    argv = ["simulate", str(path), "--out", str(tmp_path / "out")]
    for s in sets:
        argv += ["--set", s]
    assert cli.main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith("marv: error:")
    if not any("--set" in w for w in words):
        assert str(path) in err
    for w in words:
        assert w in err
    assert not (tmp_path / "out").exists()


def test_duration_shorter_than_step_is_rejected():
    with pytest.raises(config.ConfigError, match="sim.duration_s"):
        config.load_scenario(FREE_FLIGHT, ["sim.duration_s=0.0001"])
    with pytest.raises(config.ConfigError, match="whole number of steps"):
        config.load_scenario(FREE_FLIGHT, ["sim.duration_s=1.0005"])



# === Speed rewrites: the same model, to round-off ======================================
_UNROLL_RTOL = 1e-12  # unrolled vs scanned RK4 stages: same formulas, 2e-14 measured
_PAPER_NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"


def test_compare_all_lookups_equal_interp_and_the_layer_formula():
    h = np.concatenate([np.linspace(-500.0, 120e3, 20001), _TABLE1_ALT_KM * np.array(1e3)])
    w = np.asarray(_wind_envelope(h))
    np.testing.assert_allclose(w, np.interp(h, np.array(_TABLE1_ALT_KM) * 1e3, _TABLE1_W_MPS),
                               rtol=0, atol=_EXACT * 120.0)
    # Temperature at the layer bases (and just below them) picks the right layer.
    bases = np.asarray(atmosphere._LAYER_BASE_M)
    hgp = np.concatenate([bases, bases[1:] - 1e-3])
    h_geo = _R0_GEOPOTENTIAL * hgp / (_R0_GEOPOTENTIAL - hgp)
    idx = np.clip(np.searchsorted(bases, hgp, side="right") - 1, 0, len(bases) - 1)
    t_ref = (np.asarray(atmosphere._LAYER_T_K)[idx]
             + np.asarray(atmosphere._LAYER_LAPSE_KPM)[idx] * (hgp - bases[idx]))
    np.testing.assert_allclose(np.asarray(_us76(h_geo)[1]), t_ref, rtol=1e-9)


@pytest.mark.slow
def test_unrolled_rk4_stages_match_the_stage_scan():
    p = _params(_PAPER_NOMINAL, "initial.alt_m=36000", "sim.duration_s=3.0")
    run = jax.jit(simulate.run, static_argnames=("stage_unroll",))
    (m1, s1, _), (m4, s4, _) = (jax.device_get(run(p, stage_unroll=k)) for k in (1, 4))
    assert int(s1) == int(s4) == 0
    assert np.isfinite(float(m1["overshoot_pct"]))  # the command fired and was flown
    for k in m1:
        np.testing.assert_allclose(float(m4[k]), float(m1[k]), rtol=_UNROLL_RTOL, atol=1e-12,
                                   err_msg=k)


def test_state_components_round_trip_every_leaf_shape():
    """integrate carries the state as scalar components: components → assembler is the
    identity on leaves of any shape, including zero-size ones and with a leading time axis."""
    x = {"v": jnp.arange(3.0), "m": jnp.arange(4.0).reshape(2, 2), "s": jnp.asarray(7.0),
         "e": jnp.zeros((0,))}
    comps = integrate.components(x)
    assert len(comps) == 3 + 4 + 1 + 1 and all(jnp.ndim(c) == 0 for c in comps if c.size)
    back = integrate.assembler(x)(comps)
    assert jax.tree_util.tree_structure(back) == jax.tree_util.tree_structure(x)
    for a, b in zip(jax.tree_util.tree_leaves(back), jax.tree_util.tree_leaves(x), strict=True):
        np.testing.assert_array_equal(a, b)  # exact: only indexing and stacking
    stacked = tuple(jnp.stack([c, 2 * c]) for c in comps)  # a history's leading time axis
    hist = integrate.assembler(x)(stacked)
    np.testing.assert_array_equal(hist["m"][1], 2 * x["m"])
    assert hist["e"].shape == (2, 0)


def test_integrate_on_a_pytree_state_equals_a_hand_written_rk4():
    """The component carry changes nothing: harmonic oscillator in a (2,) leaf plus a scalar
    leaf, 50 steps, against RK4 written out by hand (same formulas, same order)."""
    def f(p, x, t, c):
        return {"q": jnp.stack([x["q"][1], -p * x["q"][0]]), "z": -x["z"]}, {}

    x0 = {"q": jnp.asarray([1.0, 0.0]), "z": jnp.asarray(2.0)}
    x_f, _, _, _ = integrate.integrate(f, None, 4.0, x0, None, dt=0.01, n_steps=50)
    x = x0
    for _ in range(50):
        k1 = f(4.0, x, 0, None)[0]
        k = [k1]
        for node in (0.5, 0.5, 1.0):
            xs = jax.tree_util.tree_map(lambda a, b, h=node: a + h * 0.01 * b, x, k[-1])
            k.append(f(4.0, xs, 0, None)[0])
        w = (1 / 6, 1 / 3, 1 / 3, 1 / 6)
        acc = x
        for wi, ki in zip(w, k, strict=True):
            acc = jax.tree_util.tree_map(lambda a, b, wi=wi: a + wi * 0.01 * b, acc, ki)
        x = acc
    np.testing.assert_allclose(x_f["q"], x["q"], rtol=_HAND_RK4_RTOL)
    np.testing.assert_allclose(x_f["z"], x["z"], rtol=_HAND_RK4_RTOL)
