"""One closed-loop vehicle: parameters, initial state, the vector field, and a run.

The step function reads as a list of calls (docs/model.md §1–7): environment → air data → controller
→ actuator → aerodynamics → two-body dynamics → kinematics. Everything here is written for one
vehicle; the campaign runner is the one place that ``vmap``s it.
"""

from __future__ import annotations

import dataclasses
import functools
from typing import Any

import jax
import jax.numpy as jnp

from marv_jax.model import actuator as act
from marv_jax.model import (
    aero,
    aero_table,
    atmosphere,
    autopilot,
    columns,
    dynamics,
    metrics,
    sensors,
    tlc,
    types,
    wind,
)
from marv_jax.model import flight_computer as fcomp
from marv_jax.model.command import (
    final_value_rad,
    initial_command_time_s,
    prefilter_accel,
    raw_command_rad,
    second_order_accel,
    span_rad,
    trigger_fired,
)
from marv_jax.model.dynamics import State
from marv_jax.model.kinematics import attitude_for_trim, dcm_ground_to_body, euler_rates
from marv_jax.model.sensors import Measurement
from marv_jax.model.tlc import Reference

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import (
    AeroModel,
    Capture,
    CommandTrigger,
    Controller,
    ControllerKind,
    DensityModel,
    GustOnset,
    GustShape,
    Handover,
    Initial,
    LoopClosure,
    MassAxisCommand,
    MassCommand,
    Params,
    ReferenceSource,
    TrimTo,
)
from marv_jax.model.vehicle import trim_alpha_rad
from marv_jax.numerics import trig
from marv_jax.numerics.integrate import hermite_extrema, integrate
from marv_jax.numerics.tree import pytree_dataclass

_CAPTURE_GRID = 2.0**16  # ω_cap is rounded down to a multiple of 1/_CAPTURE_GRID rad/s
_SINGULAR_COS = 1e-2  # |cos ϑ| below this (ϑ within 0.57° of ±90°): attitude singularity


def random_environment(p: Params) -> bool:
    """Whether a run draws from its key (layered profiles or turbulence): static."""
    return (p.atmosphere.model == DensityModel.LAYERED
            or (p.env.wind and (p.wind.model == types.WindModel.LAYERED
                                or wind.turbulence_on(p.turbulence))))


def with_draws(p: Params, dtype=jnp.float64) -> Params:
    """``p`` with its sample's layered profiles drawn from its key (unchanged when the air is
    not random): what every run does first. Where ``p.draws.normals`` is set, the profiles'
    standard normals are ``p.draws``' own instead of the key's (``types.Draws``)."""
    if not random_environment(p):
        return p
    given = p.draws if p.draws.normals else None
    return dataclasses.replace(p, draws=wind.draw(p.wind, p.atmosphere, noise_key(p, 0), dtype,
                                                 given))


def gust_on(p: Params) -> bool:
    return p.env.wind and p.gust.shape != GustShape.OFF


def turbulence_on(p: Params) -> bool:
    return p.env.wind and wind.turbulence_on(p.turbulence)


@pytree_dataclass
class Discrete:
    """Discrete carry of a run: latched command and gust-onset times, whether the gust has begun
    by the start of the current step (held over the step, so that no RK4 stage inside it sees a
    different onset), the held turbulence noise of the current tick ((3,), or (0,) without
    turbulence), liveness, status, running metrics; the continuous law's held sensor noise
    ((10,), or (0,) without sensors or on a sampled computer), the roll the command holds
    before t_c (the first reading of the roll with sensors, else ``initial.roll_rad``), the
    INS's held driving noise of the current tick ((6,), or (0,) without the INS, either law;
    docs/model.md §7d) and the block of ticks it is read from ((INS_NOISE_BLOCK, 6), or (0,):
    :func:`held_ins_noise`), the INS's error states — the attitude error δφ (3,), rad, body
    axes (Ĉ_g^b = exp(−[δφ×]) C_g^b), and the gyros' Gauss–Markov bias (3,), rad/s, each (0,)
    without the INS: the navigation computer's, stepped once a step (sensors.ins_step) —, the
    flight computer's carry (None for the continuous law; §7a) and the
    capture filter's bandwidth ω_cap, rad/s (None without a capture phase; §7c)."""

    t_cmd_s: jnp.ndarray
    t_gust_s: jnp.ndarray
    gust_active: jnp.ndarray
    turb_noise: jnp.ndarray
    alive: jnp.ndarray
    status: jnp.ndarray
    status_t_s: jnp.ndarray
    running: metrics.Running
    sensor_noise: jnp.ndarray
    hold_rad: jnp.ndarray
    ins_noise: jnp.ndarray
    ins_noise_block: jnp.ndarray
    ins_att_rad: jnp.ndarray
    ins_bias_radps: jnp.ndarray
    fc: fcomp.Carry | None = None
    capture_omega_radps: jnp.ndarray | None = None


# --- initial state --------------------------------------------------------------------------------

def initial_velocity_g(ini: Initial):
    """v_g(0) along the flight path and heading: (cos θ cos χ, sin θ, −cos θ sin χ) V, m/s."""
    cth, sth = jnp.cos(ini.flight_path_rad), jnp.sin(ini.flight_path_rad)
    return ini.speed_mps * jnp.stack([cth * jnp.cos(ini.heading_rad), sth,
                                      -cth * jnp.sin(ini.heading_rad)])


def initial_turbulence(p: Params, dtype):
    """The Dryden filter states at t = 0, drawn stationary ((0,) without turbulence)."""
    if not turbulence_on(p):
        return jnp.zeros((0,), dtype)
    return wind.turbulence_initial_states(noise_key(p, 0), dtype)


def initial_trim_alpha_rad(p: Params):
    """α_trim (rad) of the plant's aerodynamics at t = 0: −m_z0/m_z^α (docs/model.md §4), or
    the table's trim at the initial Mach ``speed_mps``/a(h₀) (§4a)."""
    if p.aero.model == AeroModel.TABLE:
        ini = p.initial
        sound = atmosphere.us76(jnp.asarray(ini.alt_m))[3]
        return aero_table.trim_alpha_rad(p.aero, ini.speed_mps / sound)
    return trim_alpha_rad(p.aero)


def initial_euler(p: Params, turb0=None):
    """(pitch, yaw, roll) at t = 0, rad (docs/model.md §3a).

    With ``trim_to: air`` the trim is solved against v_a0 = v_g0 − w(h₀, 0), every wind
    component at t = 0 included (a gust is 0 at its own onset); where that wind is exactly 0 the
    given flight-path angle and heading are used unchanged (the ground trim, bit for bit).
    """
    ini = p.initial
    if not ini.trim:
        return jnp.stack([jnp.asarray(ini.pitch_rad), jnp.asarray(ini.yaw_rad),
                          jnp.asarray(ini.roll_rad)])
    alpha = initial_trim_alpha_rad(p) + ini.alpha_offset_rad
    theta, chi = jnp.asarray(ini.flight_path_rad), jnp.asarray(ini.heading_rad)
    if ini.trim_to == TrimTo.AIR and p.env.wind:
        # Each product is materialised before it is summed: XLA:CPU contracts a·b + c into one
        # fused multiply–add only inside a fusion, and the sweep and history programs fuse this
        # code differently, which moved the trim in its last bits between the two (measured).
        m = trig.materialize
        v_g = m(initial_velocity_g(ini))
        w0 = m(air_motion(p, jnp.asarray(ini.alt_m), v_g, turb0)[0])
        v_a = v_g - w0
        calm = jnp.all(w0 == 0.0)
        theta_a = jnp.arctan2(v_a[1], jnp.sqrt(m(v_a[0] ** 2) + m(v_a[2] ** 2)))
        chi_a = jnp.arctan2(-v_a[2], v_a[0])
        theta = jnp.where(calm, theta, theta_a)
        chi = jnp.where(calm, chi, chi_a)
    beta = ini.beta_offset_rad if ini.handover == Handover.CONING else None
    return attitude_for_trim(alpha, ini.roll_rad, theta, chi, beta)


def handover_body_rates(p: Params, euler_rad, v_air_g):
    """The body rates ω_b (3,) at t = 0, rad/s (docs/model.md §3e): ``body_rates`` as given;
    ``coning``: ω_x given, (ω_y, ω_z) the solution of α̇ = ``alpha_rate``, β̇ = ``beta_rate``
    for the air velocity ``v_air_g`` held (ground axes), v̇_b = −ω × v_b — linear in ω, solved
    with the Jacobian of aero.air_data_rates, the model's own air-data angles."""
    ini = p.initial
    if ini.handover != Handover.CONING:
        return jnp.stack([jnp.asarray(ini.wx_radps), jnp.asarray(ini.wy_radps),
                          jnp.asarray(ini.wz_radps)])
    v_b = dcm_ground_to_body(euler_rad) @ v_air_g

    def rates(omega):
        return jnp.stack(aero.air_data_rates(v_b, -jnp.cross(omega, v_b)))
    wx = jnp.asarray(ini.wx_radps, v_b.dtype)
    zero = jnp.zeros((3,), v_b.dtype).at[0].set(wx)
    J = jax.jacfwd(rates)(zero)  # (2, 3): rates(ω) = J ω exactly (linear)
    ta = ini.alpha_rate_radps - J[0, 0] * wx
    tb = ini.beta_rate_radps - J[1, 0] * wx
    # Cramer's rule, not jnp.linalg.solve: a batched and an unbatched LU round differently, and
    # the sweep and the history re-run must agree bit for bit
    det = J[0, 1] * J[1, 2] - J[0, 2] * J[1, 1]
    wy = (ta * J[1, 2] - J[0, 2] * tb) / det
    wz = (J[0, 1] * tb - ta * J[1, 1]) / det
    # on the closure grid (2⁻³² rad/s): computed before the scan, these products are fused (an
    # FMA contracted or not) differently by the programs of one and two devices, which moved
    # ω_y, ω_z in their last bits (quickstart samples 0, 9, 15 of 16); the rounding is passed
    # straight through by the derivatives (the gradient studies differentiate the hand-over)
    return jnp.stack([wx, _on_grid_straight_through(wy), _on_grid_straight_through(wz)])


def _on_grid_straight_through(v):
    """:func:`on_closure_grid`'s value, the identity's derivative: v + (g − v) with the
    difference held constant; g − v is exact (g within an ulp-sized step of v), so the sum is g
    bit for bit."""
    return v + jax.lax.stop_gradient(on_closure_grid(v) - v)


def ins_on(p: Params) -> bool:
    """Whether the controller reads attitude and rates from the INS (static, §7d)."""
    return p.env.sensors and sensors.ins_on(p.sensors)


def initial_ins_noise(p: Params, dtype):
    """The INS's driving noise of tick 0 ((6,), or (0,) without the INS)."""
    if not ins_on(p):
        return jnp.zeros((0,), dtype)
    return sensors.ins_noise(noise_key(p, 0), 0, dtype)


def initial_ins_states(p: Params, dtype):
    """(δφ(0), b_GM(0)), each (3,) (or (0,) without the INS): the alignment error and the
    bias-instability state drawn stationary (sensors.ins_initial; docs/model.md §7d)."""
    if not ins_on(p):
        return jnp.zeros((0,), dtype), jnp.zeros((0,), dtype)
    return sensors.ins_initial(p.sensors.ins, noise_key(p, 0), dtype)


def ins_of(d: Discrete) -> tuple:
    """What the INS's reading needs from the carry: (δφ, b_GM, the tick's held normals)."""
    return d.ins_att_rad, d.ins_bias_radps, d.ins_noise


def initial_ins_noise_block(p: Params, dtype):
    """The INS's driving noise of ticks 0 … INS_NOISE_BLOCK − 1 ((INS_NOISE_BLOCK, 6), or (0,)
    without the INS): :func:`held_ins_noise`'s first block."""
    if not ins_on(p):
        return jnp.zeros((0,), dtype)
    return ins_noise_block(p, 0, dtype)


def initial_state(p: Params, dtype=jnp.float64) -> State:
    """The continuous state at t = 0 (velocity along the flight path and heading; sensor lags
    settled on the true values; the controller's filters closed on the first reading — with
    the INS's errors at t = 0, :func:`initial_ins_states` — as ``controller.loop_closure``
    says: docs/model.md §7c)."""
    x = _initial_state(p, dtype)
    if p.env.sensors:
        x = dataclasses.replace(x, sensor_lag=true_channels(x))
    if p.env.sensors or bumpless(p):
        # the filters on the first reading: at rest on its roll (zero_rate, with sensors), or
        # on its roll and roll rate (bumpless). This runs before the scan, where the sweep's
        # and the history's programs (and those of one or two devices) fuse the reading's
        # arithmetic differently: the bumpless reading (and the INS's) is therefore taken on
        # the closure grid (on_closure_grid), which absorbs its last bits.
        first = first_reading(p, x, dtype)
        x = dataclasses.replace(x, ctrl=jnp.stack(controller_state0(p, x, first)).astype(dtype))
    return x


def bumpless(p: Params) -> bool:
    """Whether the loop closes bumpless (static; docs/model.md §7c)."""
    return (p.controller.loop_closure == LoopClosure.BUMPLESS
            and p.controller.kind != ControllerKind.OPEN_LOOP)


def first_reading(p: Params, x0: State, dtype=jnp.float64) -> Measurement:
    """The flight software's first reading at t = 0: the truth without sensors, else the
    reading of frame/tick 0 (the one the law reads at t = 0)."""
    if not p.env.sensors:
        return measurement(p, x0)
    return measurement(p, x0, sensors.noise(noise_key(p, 0), 0, dtype),
                       (*initial_ins_states(p, dtype), initial_ins_noise(p, dtype)))


def capture_on(p: Params) -> bool:
    """Whether the run has a capture phase (static; docs/model.md §7c)."""
    k = p.controller
    return (k.loop_closure == LoopClosure.BUMPLESS and k.capture == Capture.AUTHORITY
            and k.kind != ControllerKind.OPEN_LOOP)


def capture_omega_radps(p: Params, x0: State, m: Measurement):
    """ω_cap = min(ω_cap,max, κ γ̈_max / (2|γ̇_m|)), rad/s (docs/model.md §7c): γ̈_max = |g_f| r_max
    with g_f of the controller's own model at the first reading ``m`` (its mass where it is),
    γ̇_m the reading's Euler roll rate. A critically damped filter from (γ_m, γ̇_m) to rest
    starts at γ̄̈ = −2ω_cap γ̇_m: its feed-forward asks κ r_max at most, at t = 0."""
    k = p.controller
    C_gb = dcm_ground_to_body(m.euler_rad)
    P = dynamics.mass_position_body(p.model.vehicle, x0.mass_pos_m)
    P_dot = dynamics.lift_to_3(x0.mass_vel_mps)
    air = atmosphere.us76(m.alt_m)
    _, g_f = tlc.nominal_roll_model(p.model, m.euler_rad, m.omega_radps, C_gb @ m.vel_g_mps,
                                    air[0], P, P_dot, sound_mps=air[3])
    accel_max = jnp.abs(g_f) * p.actuator.r_max_m
    rate = jnp.abs(euler_rates(m.euler_rad, m.omega_radps)[2])
    sized = k.capture_authority * accel_max / (2.0 * jnp.maximum(rate, 1e-12))
    # on a grid of 2⁻¹⁶ rad/s: a sizing, not a measurement, and one that the sweep and history
    # programs (which fuse the model evaluation above differently, moving its last bits) agree
    # on to the bit unless it falls within an ulp of a grid point
    sized = jnp.floor(sized * _CAPTURE_GRID) / _CAPTURE_GRID
    return jnp.minimum(k.capture_omega_max, sized)


def _initial_state(p: Params, dtype) -> State:
    ini = p.initial
    f = lambda *xs: jnp.stack([jnp.asarray(x, dtype) for x in xs])  # noqa: E731
    roll0 = ini.roll_rad
    turb0 = initial_turbulence(p, dtype)
    euler0 = initial_euler(p, turb0).astype(dtype)
    v_g0 = initial_velocity_g(ini).astype(dtype)
    return State(
        pos_g_m=f(ini.x_m, ini.alt_m, ini.z_m),
        vel_g_mps=v_g0,
        euler_rad=euler0,
        omega_radps=(f(ini.wx_radps, ini.wy_radps, ini.wz_radps)
                     if ini.handover != Handover.CONING else
                     handover_body_rates(p, euler0, v_g0 - air_motion(p, jnp.asarray(ini.alt_m),
                                                                     v_g0, turb0)[0])
                     .astype(dtype)),
        mass_pos_m=f(ini.mass_y_m, ini.mass_z_m),
        mass_vel_mps=f(ini.mass_vy_mps, ini.mass_vz_mps),
        ctrl=f(*_zero_rate_state(p.controller, roll0)),
        turb=turb0,
        gust_dist_m=jnp.zeros((), dtype) if gust_on(p) else jnp.zeros((0,), dtype),
        sensor_lag=jnp.zeros((0,), dtype),
    )


def _zero_rate_state(k: Controller, roll_rad) -> tuple:
    """The filters at rest on ``roll_rad``: prefilter (γ, 0), pseudo-differentiators (γ, 0),
    then the law's own state from its ``init`` at rest (γ_m, 0) — for ``tlc_dob`` the observer
    at (0, 0) (``LoopClosure.ZERO_RATE``)."""
    base = (roll_rad, 0.0, roll_rad, 0.0)
    return base + law_state0(k, roll_rad, 0.0)


def law_state0(k: Controller, roll_rad, roll_rate_radps) -> tuple:
    """The autopilot's own state s(0) (docs/autopilot.md) from its ``init`` at the first
    reading's (γ_m, γ̇_m), as a tuple of ``n_states`` scalars; () for ``open_loop``."""
    if k.kind == ControllerKind.OPEN_LOOP:
        return ()
    law = autopilot.of(k)
    s0 = law.init(autopilot.gains_of(k), autopilot.FirstReading(roll_rad, roll_rate_radps))
    return tuple(s0) if isinstance(s0, (tuple, list)) else tuple(jnp.reshape(s0, (-1,)))


def bumpless_reference_state(p: Params, roll_rad, roll_rate_radps,
                             capture_omega=None) -> tuple:
    """The reference-filter states (prefilter γ, γ̇; pseudo-differentiators d₁, d₂) whose
    outputs at t = 0 are γ̄ = γ_m, γ̄̇ = γ̇_m and γ̄̈ = the filter's own acceleration there
    (docs/model.md §7c), for a command that holds γ_m until the manoeuvre.

    Shaped command: the prefilter starts at (γ_m, γ̇_m), so γ̄̈(0) = ω_c²(γ_m − γ_m) − 2ζ_cω_c γ̇_m.
    Raw command: γ̄ is the held command itself (no rate of its own), and γ̄̇ of the first
    pseudo-differentiator decays as ω_d(0 − γ̄̇): γ̄̈(0) = −ω_d γ̇_m. The differentiators
    y = ω_d(u − d) give their outputs with d₁ = γ̄ − γ̄̇/ω_d and d₂ = γ̄̇ − γ̄̈/ω_d. With
    ``reference: prefilter`` the differentiators are not used (left at (γ_m, 0)). With a
    capture phase (``capture_omega`` ω_cap) the prefilter's states are the capture filter's:
    (γ_m, γ̇_m) and γ̄̈(0) = −2ω_cap γ̇_m, shaped or not.
    rad, rad/s; a tuple of four scalars.
    """
    cmd, k = p.command, p.controller
    if capture_omega is not None:
        pf_dot = roll_rate_radps
        acc = capture_accel(capture_omega, roll_rad, roll_rad, roll_rate_radps)
    elif cmd.shaped:
        pf_dot = roll_rate_radps
        acc = prefilter_accel(cmd, roll_rad, roll_rad, roll_rate_radps)
    else:
        pf_dot = 0.0 * roll_rate_radps
        acc = -k.omega_diff * roll_rate_radps
    if k.reference == ReferenceSource.PREFILTER:
        return roll_rad, pf_dot, roll_rad, 0.0 * roll_rate_radps
    d1 = roll_rad - roll_rate_radps / k.omega_diff
    d2 = roll_rate_radps - acc / k.omega_diff
    return roll_rad, pf_dot, d1, d2


_CLOSURE_GRID = 2.0**32  # the bumpless start's γ_m, γ̇_m on a grid of 2⁻³² rad (rad/s)


def on_closure_grid(v):
    """``v`` rounded to the nearest multiple of 2⁻³² ≈ 2.3·10⁻¹⁰ (rad or rad/s): the reading the
    bumpless closure starts the filters on. The sweep's and the history's programs (and those of
    one or two devices) fuse the reading's arithmetic at t = 0 differently, which moved γ̇_m in
    its last bits (an FMA contracted or not, measured on two devices); on the grid they agree
    unless a reading falls within an ulp of a grid midpoint (≈ 10⁻⁷ of the runs). The feedback
    at t = 0 is then k₁e₁ + k₂e₂ with |e| ≤ 1.2·10⁻¹⁰: ≈ 10⁻⁷ m of mass command, not a step."""
    return jnp.round(v * _CLOSURE_GRID) / _CLOSURE_GRID


def controller_state0(p: Params, x0: State, m: Measurement) -> tuple:
    """The controller's filter states at t = 0 from its first reading ``m`` (docs/model.md
    §7c): prefilter (γ, γ̇), the two pseudo-differentiators, then the law's own state from its
    ``init`` (:func:`law_state0`; for ``tlc_dob`` the observer's ẑ = γ̇ estimate, d̂).
    ``bumpless`` (the default) starts them on the reading's roll and Euler roll rate
    γ̇_m = ω_x − tan ϑ (ω_y cos γ − ω_z sin γ); ``zero_rate`` at rest on its roll."""
    k = p.controller
    roll = m.euler_rad[2]
    if k.loop_closure == LoopClosure.ZERO_RATE:
        return _zero_rate_state(k, on_closure_grid(roll) if ins_on(p) else roll)
    rate = euler_rates(m.euler_rad, m.omega_radps)[2]
    w_cap = capture_omega_radps(p, x0, m) if capture_on(p) else None
    roll, rate = on_closure_grid(roll), on_closure_grid(rate)
    base = bumpless_reference_state(p, roll, rate, w_cap)
    return base + law_state0(k, roll, rate)


def _initial_gust_time_s(p: Params):
    """The gust's onset time if known at t = 0 (a time onset, or h₀ already below the onset
    altitude), else +∞ (latched later by :func:`post_step`)."""
    g = p.gust
    if g.onset == GustOnset.TIME:
        return jnp.asarray(g.onset_time_s)
    return jnp.where(p.initial.alt_m <= g.onset_alt_m, 0.0, jnp.inf)


def initial_discrete(p: Params, dtype=jnp.float64) -> Discrete:
    t_gust = (_initial_gust_time_s(p).astype(dtype) if gust_on(p)
              else jnp.asarray(jnp.inf, dtype))
    ins_att, ins_bias = initial_ins_states(p, dtype)
    return Discrete(
        t_cmd_s=initial_command_time_s(p.command).astype(dtype),
        t_gust_s=t_gust,
        gust_active=t_gust <= 0.0,
        turb_noise=(wind.turbulence_noise(noise_key(p, 0), 0, dtype) if turbulence_on(p)
                    else jnp.zeros((0,), dtype)),
        alive=jnp.asarray(True),
        status=jnp.asarray(columns.STATUS["ok"], jnp.int32),
        status_t_s=jnp.asarray(jnp.nan, dtype),
        running=metrics.init_running(dtype, p.requirements),
        sensor_noise=(sensors.noise(noise_key(p, 0), 0, dtype) if continuous_sensor_noise(p)
                      else jnp.zeros((0,), dtype)),
        hold_rad=jnp.asarray(p.initial.roll_rad, dtype),
        ins_noise=initial_ins_noise(p, dtype),
        ins_noise_block=initial_ins_noise_block(p, dtype),
        ins_att_rad=ins_att,
        ins_bias_radps=ins_bias,
    )


def held_roll_rad(p: Params, d: Discrete):
    """The roll the command holds before t_c (command.raw_command_rad's roll0)."""
    return d.hold_rad if p.env.sensors else p.initial.roll_rad


def continuous_sensor_noise(p: Params) -> bool:
    """Whether the continuous law reads held sensor noise (static)."""
    return p.env.sensors and not p.env.sampled


def start_flight_software(p: Params, x0: State, d0: Discrete) -> tuple[State, Discrete]:
    """t = 0 of the flight software (docs/model.md §7a): with sensors the command holds the
    first reading of the roll; a sampled computer gets its carry (the exact-ZOH reference
    filter, an empty delay line). Its first frame runs in :func:`pre_step`, inside the scan.
    Unchanged for the continuous law without sensors."""
    dtype = x0.vel_g_mps.dtype
    if p.env.sensors:
        d0 = dataclasses.replace(d0, hold_rad=x0.ctrl[0])
    if capture_on(p):
        d0 = dataclasses.replace(d0, capture_omega_radps=capture_omega_radps(
            p, x0, first_reading(p, x0, dtype)))
    if not p.env.sampled:
        return x0, d0
    ref_fn = lambda xr, u: reference(p, xr, u)  # noqa: E731
    fc = fcomp.initial_carry(ref_fn, p.controller.rate_hz, p.env.delay_steps, dtype)
    return x0, dataclasses.replace(d0, fc=fc)


def pre_step(p: Params, x: State, d: Discrete, t_s) -> tuple[State, Discrete]:
    """Before the first step (t = 0) of a sampled computer: its first frame — the first law
    output, held in every slot of the delay line — and its reference filter stepped once. It
    runs inside the scan (``lax.cond`` on t = 0, an unbatched predicate): evaluated before the
    scan, the law was fused with the surrounding code differently in the sweep and history
    programs and moved the runs in their last bits (measured)."""
    if not p.env.sampled:
        return x, d

    first = functools.partial(flight_computer_boundary, p, t_s=t_s, first=True)
    return jax.lax.cond(t_s == 0.0, first, lambda x, d: (x, d), x, d)


def flight_computer_boundary(p: Params, x: State, d: Discrete, t_s,
                             first: bool = False) -> tuple[State, Discrete]:
    """The flight computer at the step boundary t_s = i·dt: a frame when n_T divides i — read
    the sensors (the noise of frame i/n_T), evaluate the law (gain factor included), hold, step
    the reference filter — then the delay line (fcomp.advance; ``first``, static: the frame at
    t = 0, see :func:`pre_step`)."""
    k, fc = p.controller, d.fc
    i = fcomp.step_index(t_s, p.dt_s)
    n_T = fcomp.steps_per_period(k.rate_hz, p.dt_s)
    is_frame = (i % n_T) == 0
    u = raw_command_rad(p.command, t_s, d.t_cmd_s, held_roll_rad(p, d))
    ref = Reference(*fcomp.frame_reference(fc, x.ctrl[:4], u))
    capture = None
    if d.capture_omega_radps is not None:
        # the capture filter (docs/model.md §7c): its states run in continuous time
        # (vector_field) on the held command — which a frame samples exactly as an exact-ZOH
        # filter would, the command being constant — and the frame reads its output
        capture = t_s < d.t_cmd_s
        ref_c = reference(p, x.ctrl, u, d.capture_omega_radps)[0]
        ref = Reference(*(jnp.where(capture, a, b) for a, b in zip(ref_c, ref, strict=True)))
    noise = (sensors.noise(noise_key(p, (i // n_T) * n_T), (i // n_T).astype(jnp.uint32),
                           x.vel_g_mps.dtype)
             if p.env.sensors else None)
    law = controller_command_m(p, x, measurement(p, x, noise, ins_of(d)), ref, t_s)[0][1]
    n_d = fcomp.delay_steps(k.delay_s, p.dt_s, p.env.delay_steps)
    fc, x_ref = fcomp.advance(fc, is_frame, law, jnp.stack(ref), x.ctrl[:4], u, n_d, first)
    if capture is not None:
        x_ref = jnp.where(capture, x.ctrl[:4], x_ref)
    x_ref = jnp.concatenate([x_ref, x.ctrl[4:]]) if x.ctrl.shape[0] > 4 else x_ref
    return dataclasses.replace(x, ctrl=x_ref), dataclasses.replace(d, fc=fc)


# --- the pieces of one evaluation ----------------------------------------------------------------

def open_loop_mass_command_m(mc: MassCommand, t_s):
    """(q_c, r_c) of the open-loop command, m, shape (2,)."""
    def axis(a: MassAxisCommand):
        return (a.offset_m + a.step_m * (t_s >= a.step_time_s)
                + a.amplitude_m * trig.sin(2.0 * jnp.pi * a.frequency_hz * t_s + a.phase_rad))
    return jnp.stack([axis(mc.y), axis(mc.z)])


def capture_accel(omega_cap, u_rad, y_rad, y_dot_radps):
    """ÿ = ω_cap² (u − y) − 2ω_cap ẏ: the critically damped capture filter (docs/model.md §7c)."""
    return second_order_accel(omega_cap, 1.0, u_rad, y_rad, y_dot_radps)


def reference(p: Params, ctrl_state, u_rad, capture_omega=None, capture=True):
    """Nominal trajectory (γ̄, γ̄̇, γ̄̈) and the filter-state rates (docs/model.md §7, paper eq. 21).

    ``capture_omega`` ω_cap (rad/s): the run has a capture phase (docs/model.md §7c), and where
    ``capture`` (a traced bool, or True) the prefilter's states are driven by the critically
    damped capture filter whatever the command's shaping; elsewhere, and with None, the
    manoeuvre's. One evaluation either way: the capture and the shaping prefilter are the same
    second-order filter with another (ω, ζ)."""
    cmd, k = p.command, p.controller
    pf, pf_dot, d1, d2 = ctrl_state[0], ctrl_state[1], ctrl_state[2], ctrl_state[3]
    if capture_omega is not None:
        if cmd.shaped:
            w = jnp.where(capture, capture_omega, cmd.shaping_omega)
            z = jnp.where(capture, 1.0, cmd.shaping_zeta)
            pf_ddot = second_order_accel(w, z, u_rad, pf, pf_dot)
            gamma_bar = pf
        else:
            pf_ddot = jnp.where(capture, capture_accel(capture_omega, u_rad, pf, pf_dot), 0.0)
            gamma_bar = jnp.where(capture, pf, u_rad)
    elif cmd.shaped:
        pf_ddot = prefilter_accel(cmd, u_rad, pf, pf_dot)
        gamma_bar = pf
    else:
        pf_ddot = jnp.zeros_like(pf)
        gamma_bar = u_rad
    if k.reference == ReferenceSource.PREFILTER:
        ref = Reference(gamma_bar, pf_dot, pf_ddot)
        d1_dot, d2_dot = jnp.zeros_like(d1), jnp.zeros_like(d2)
    else:
        gamma_bar_dot, d1_dot = tlc.pseudo_differentiator(k.omega_diff, gamma_bar, d1)
        gamma_bar_ddot, d2_dot = tlc.pseudo_differentiator(k.omega_diff, gamma_bar_dot, d2)
        ref = Reference(gamma_bar, gamma_bar_dot, gamma_bar_ddot)
    return ref, jnp.stack([pf_dot, pf_ddot, d1_dot, d2_dot])


def current_reference(p: Params, x: State, d: Discrete, t_s, u_rad):
    """The continuous law's reference and filter-state rates at (x, t): the capture filter's
    before the command time where the run has a capture phase, the manoeuvre's after."""
    if d.capture_omega_radps is None:
        return reference(p, x.ctrl, u_rad)
    return reference(p, x.ctrl, u_rad, d.capture_omega_radps, t_s < d.t_cmd_s)


def scheduled_spectrum(p: Params, m: Measurement, t_s, rho_std):
    """(λ1, λ2) of ``p.controller``'s dynamic-pressure bandwidth schedule
    (:func:`autopilot.scheduled_spectrum`); None for the other schedules."""
    return autopilot.scheduled_spectrum(p.controller, p.model, m, t_s, rho_std)


def true_channels(x: State):
    """The (10,) true values of the channels the controller reads (sensors.py)."""
    return sensors.true_vector(x.euler_rad, x.omega_radps, x.vel_g_mps, x.pos_g_m[1])


def measurement(p: Params, x: State, noise=None, nav=None) -> Measurement:
    """What the controller reads at x (docs/model.md §7a): the truth when the sensor model is
    off, else lag + bias + σ·``noise``; with the INS (§7d) the attitude is the navigated one,
    that of exp(−[δφ×]) C_g^b to first order in δφ (sensors.navigated_euler), and the rates
    the quantised gyro reading. ``nav`` = (δφ (3,), b_GM (3,), the tick's (6,) held normals),
    :func:`ins_of` the carry's; None: the INS without its errors (the margins' linearisation,
    where they are exogenous like the noise)."""
    if not p.env.sensors:
        return Measurement(x.euler_rad, x.omega_radps, x.vel_g_mps, x.pos_g_m[1])
    dtype = x.vel_g_mps.dtype
    if noise is None:  # the reading without its noise (linearisation: margins.py)
        noise = jnp.zeros((sensors.N_CHANNELS,), dtype)
    m = sensors.measure(p.sensors, true_channels(x), x.sensor_lag, noise)
    if not ins_on(p):
        return m
    zero3 = jnp.zeros((3,), dtype)
    att, bias, ins_noise = ((zero3, zero3, jnp.zeros((sensors.N_INS_NOISE,), dtype))
                            if nav is None else nav)
    ins, tick = p.sensors.ins, p.sensors.tick_s
    err = sensors.gyro_error_radps(ins, x.omega_radps, bias, ins_noise, tick)
    return m._replace(euler_rad=sensors.navigated_euler(x.euler_rad, att),
                      omega_radps=sensors.gyro_reading_radps(ins, x.omega_radps, err, tick))


def controller_command_m(p: Params, x: State, m: Measurement, ref: Reference, t_s,
                         derived=None):
    """Mass command (q_c, r_c), m, and the law's own state rates ṡ (``ctrl[4:]``'s: empty
    for a stateless law).

    The roll autopilot (``autopilot.of(p.controller)``: a built-in or a plug-in,
    docs/autopilot.md) drives r from the reading ``m`` (its mass position and law state from
    x); q follows the open-loop command. ``derived`` = (γ̇, ρ_std(h), C_g^b, a(h)) of the
    reading, when the caller has them (the truth, without sensors); else computed from ``m``.
    r_c is multiplied by ``controller.gain_factor`` (docs/model.md §7a).
    """
    open_loop = open_loop_mass_command_m(p.mass_command, t_s)
    k = p.controller
    if k.kind == ControllerKind.OPEN_LOOP:
        return open_loop, jnp.zeros((0,), x.ctrl.dtype)
    if derived is None:
        air = atmosphere.us76(m.alt_m)
        derived = (euler_rates(m.euler_rad, m.omega_radps)[2], air[0],
                   dcm_ground_to_body(m.euler_rad), air[3])
    roll_dot, rho_std, C_gb, sound = derived
    reading = autopilot.Reading(
        measurement=m, roll_rad=m.euler_rad[2], roll_rate_radps=roll_dot,
        rho_std_kgpm3=rho_std, sound_mps=sound, C_gb=C_gb,
        mass_pos_body_m=dynamics.mass_position_body(p.model.vehicle, x.mass_pos_m),
        mass_vel_body_mps=dynamics.lift_to_3(x.mass_vel_mps), t_s=t_s)
    r_c, rates = autopilot.of(k).step(autopilot.gains_of(k),
                                      autopilot.LawInput(reading, ref, x.ctrl[4:], p.model))
    return jnp.stack([open_loop[0], k.gain_factor * r_c]), rates


def mass_motion(p: Params, x: State, r_cmd):
    """(P, Ṗ, P̈) in body axes and the mass-state rates, from the servo (or the ideal actuator)."""
    a = p.actuator
    if a.ideal:
        pos = r_cmd
        vel = jnp.zeros_like(r_cmd)
        acc = jnp.zeros_like(r_cmd)
        d_pos, d_vel = jnp.zeros_like(r_cmd), jnp.zeros_like(r_cmd)
    else:
        pos, vel = x.mass_pos_m, x.mass_vel_mps
        mass = p.vehicle.moving_mass_kg if p.env.drive_limits else None  # §6b
        acc = act.servo_accel_mps2(a, r_cmd, pos, vel, mass, p.env.servo_hardware)
        d_pos, d_vel = vel, acc
    v = p.vehicle
    return (dynamics.mass_position_body(v, pos), dynamics.lift_to_3(vel), dynamics.lift_to_3(acc),
            d_pos, d_vel)


def limit_signals(p: Params, r_cmd_m, r_m):
    """How far the z-axis command is past the stroke limit, |r_c| − r_max (m), and the servo's
    rate demand past the rate limit, |ṙ_d| − ṙ_max (m/s) (docs/model.md §6, §10: positive at the
    limit; their time above 0 is interpolated between the samples, ``metrics.time_above_s``);
    −1 for the ideal actuator, which has neither limit."""
    a = p.actuator
    if a.ideal:
        off = jnp.full_like(jnp.asarray(r_cmd_m), -1.0)
        return {"position_excess_m": off, "rate_excess_mps": off}
    return {"position_excess_m": act.position_limit_excess_m(a, r_cmd_m),
            "rate_excess_mps": act.rate_limit_excess_mps(a, r_cmd_m, r_m, p.env.servo_hardware)}


def drive_signals(p: Params, x: State, r_cmd):
    """The drive's force and power and whether it is at its limit (docs/model.md §6b, §10): the
    largest |F| = m|a_d| (N) and |F ṙ| (W) of the two axes' drives, and the larger of the two
    drives' excess over their force or power bound (``actuator.drive_limit_excess``: positive at
    the limit; −1 with the limits off); 0, 0 and −1 for the ideal actuator."""
    a = p.actuator
    zero = jnp.zeros_like(x.pos_g_m[1])
    off = jnp.full_like(zero, -1.0)
    if a.ideal:
        return {"mass_force_n": zero, "mass_power_w": zero, "drive_excess": off}
    m = p.vehicle.moving_mass_kg
    pos, vel = x.mass_pos_m, x.mass_vel_mps
    hw = p.env.servo_hardware
    if p.env.drive_limits:
        accel = act.drive_accel_mps2(a, r_cmd, pos, vel, m, hw)
        excess = jnp.max(act.drive_limit_excess(a, r_cmd, pos, vel, m, hw))
    else:  # the unlimited drive: r̈ + f_c tanh(ṙ/v_s), r̈ the very expression mass_motion uses
        accel = act.servo_accel_mps2(a, r_cmd, pos, vel, hardware=hw)
        if hw:
            accel = accel + act.friction_accel_mps2(a, vel)
        excess = off
    force = m * accel
    return {"mass_force_n": jnp.max(jnp.abs(force)), "mass_power_w": jnp.max(jnp.abs(force * vel)),
            "drive_excess": excess}


def air_motion(p: Params, alt_m, v_g, turb, gust_dist_m=None):
    """The air's velocity at the vehicle (docs/model.md §3–3d), ground axes, m/s:
    (w total, w_mean = profile + gust, turbulence (u, v, w) in flight-path axes or None).

    ``gust_dist_m`` None leaves the gust out (it is 0 at its onset anyway: t = 0).
    """
    zero3 = jnp.zeros_like(v_g)
    if not p.env.wind:
        return zero3, zero3, None
    w_mean = wind.profile_wind_g(p.wind, p.draws, alt_m)
    if gust_on(p) and gust_dist_m is not None:
        w_mean = w_mean + wind.gust_speed_mps(p.gust, gust_dist_m) * wind.gust_direction_g(p.gust)
    if not turbulence_on(p):
        return w_mean, w_mean, None
    axes = wind.flight_path_axes_g(v_g - w_mean)
    uvw = wind.turbulence_sigma_mps(p.turbulence, alt_m) * wind.turbulence_uvw(turb)
    return w_mean + axes @ uvw, w_mean, uvw


def air_state_rates(p: Params, x: State, t_s, d: Discrete, w_mean_g):
    """d/dt of the turbulence filters and of the gust's distance flown through the air (the
    mean air: profile + gust), each empty when its effect is off."""
    empty = jnp.zeros((0,), x.vel_g_mps.dtype)
    if not (turbulence_on(p) or gust_on(p)):
        return empty, empty
    speed = jnp.sqrt(jnp.sum((x.vel_g_mps - w_mean_g) ** 2))
    d_turb = (wind.turbulence_rates(p.turbulence, x.turb, d.turb_noise, speed)
              if turbulence_on(p) else empty)
    d_gust = jnp.where(d.gust_active, speed, 0.0) if gust_on(p) else empty
    return d_turb, d_gust


def vector_field(p: Params, x: State, t_s, d: Discrete):
    """dx/dt of the closed loop and the signals at (x, t). Signature f(p, x, t, c)."""
    env = p.env
    zero3 = jnp.zeros_like(x.vel_g_mps)
    C_gb = dcm_ground_to_body(x.euler_rad)
    C_bg = C_gb.T
    alt = x.pos_g_m[1]
    rho_std, _, _, sound = atmosphere.us76(alt)
    # Environment (docs/model.md §3–3d)
    w_g, w_mean_g, turb_uvw = air_motion(p, alt, x.vel_g_mps, x.turb, x.gust_dist_m)
    d_turb, d_gust = air_state_rates(p, x, t_s, d, w_mean_g)
    g = atmosphere.gravity_mps2(alt) if env.gravity else jnp.zeros_like(alt)
    G_g = (p.vehicle.mass_kg + p.vehicle.moving_mass_kg) * g * jnp.array([0.0, -1.0, 0.0])
    # Air data (docs/model.md §1, §4)
    v_air_b = C_gb @ (x.vel_g_mps - w_g)
    speed, alpha, beta = aero.air_data(v_air_b)
    rho = atmosphere.density_kgpm3(p.atmosphere, rho_std)
    if p.atmosphere.model == DensityModel.LAYERED:
        rho = rho * wind.layered_density_scale(p.wind.knot_spacing_m, p.draws, alt)
    q_pa = aero.dynamic_pressure_pa(rho, speed)
    # Controller (docs/model.md §7): reference, then the mass command
    euler_dot = euler_rates(x.euler_rad, x.omega_radps)
    u_rad = raw_command_rad(p.command, t_s, d.t_cmd_s, held_roll_rad(p, d))
    if env.sampled:
        # the flight computer's held, delayed output (docs/model.md §7a): no law in the stages
        ref = Reference(*d.fc.ref)
        d_ctrl, d_obs = jnp.zeros_like(x.ctrl), jnp.zeros((0,), x.ctrl.dtype)
        if d.capture_omega_radps is not None:  # the capture filter runs in continuous time
            rates = reference(p, x.ctrl, u_rad, d.capture_omega_radps)[1]
            # margins' linearisation runs this branch with an observer state (ctrl[4:])
            rates = jnp.concatenate([rates, jnp.zeros_like(x.ctrl[4:])])
            d_ctrl = jnp.where(t_s < d.t_cmd_s, rates, d_ctrl)
        r_cmd = jnp.stack([open_loop_mass_command_m(p.mass_command, t_s)[0], d.fc.applied_m])
    else:
        ref, d_ctrl = current_reference(p, x, d, t_s, u_rad)
        m = measurement(p, x, d.sensor_noise, ins_of(d))
        derived = None if env.sensors else (euler_dot[2], rho_std, C_gb, sound)
        r_cmd, d_obs = controller_command_m(p, x, m, ref, t_s, derived)
    d_lag = (sensors.lag_rates(p.sensors, true_channels(x), x.sensor_lag) if env.sensors
             else jnp.zeros((0,), x.vel_g_mps.dtype))
    # Actuator (docs/model.md §6)
    P, P_dot, P_ddot, d_mass_pos, d_mass_vel = mass_motion(p, x, r_cmd)
    # Aerodynamics (paper eqs. 11, 14)
    if env.aerodynamics:
        mach = speed / sound if p.aero.model == AeroModel.TABLE else None
        F_b = aero.aero_force_body(p.aero, p.vehicle, q_pa, alpha, beta, mach)
        M_b = aero.aero_moment_body(p.aero, p.vehicle, q_pa, speed, alpha, beta, x.omega_radps,
                                    mach=mach)
    else:
        F_b, M_b = zero3, zero3
    # Two-body dynamics (paper eqs. 13 then 10, docs/model.md §5)
    omega_dot = dynamics.angular_acceleration(p.vehicle, x.omega_radps, P, P_dot, P_ddot, M_b, F_b)
    vel_dot = dynamics.translational_acceleration(p.vehicle, C_bg, x.omega_radps, omega_dot, P,
                                                  P_dot, P_ddot, C_bg @ F_b, G_g)
    if env.aerodynamics and env.unsteady_aero:
        vel_dot, omega_dot = _unsteady_correction(p, x, C_gb, C_bg, v_air_b, q_pa, speed, P, P_dot,
                                                  P_ddot, M_b, F_b, G_g, omega_dot, vel_dot, w_g,
                                                  (mach, alpha, beta))
    dx = State(pos_g_m=x.vel_g_mps, vel_g_mps=vel_dot, euler_rad=euler_dot, omega_radps=omega_dot,
               mass_pos_m=d_mass_pos, mass_vel_mps=d_mass_vel,
               ctrl=jnp.concatenate([d_ctrl, d_obs]), turb=d_turb, gust_dist_m=d_gust,
               sensor_lag=d_lag)
    turb = zero3 if turb_uvw is None else turb_uvw
    if env.sampled:  # the held law output before the delay line (docs/model.md §7a)
        fc_signals = {"law_output_m": d.fc.outputs_m[0], "ref_rate_radps": d.fc.ref[1],
                      "ref_acc_radps2": d.fc.ref[2]}
    else:  # the reference's rate and acceleration (docs/model.md §7c: the loop closure)
        fc_signals = {"ref_rate_radps": ref.gamma_dot, "ref_acc_radps2": ref.gamma_ddot}
    signals = {
        "roll_rad": x.euler_rad[2],
        "roll_rate_radps": euler_dot[2],
        "roll_cmd_rad": u_rad,
        "roll_ref_rad": ref.gamma,
        "mass_cmd_z_m": r_cmd[1],
        "mass_z_m": P[2],
        "mass_vz_mps": P_dot[2],
        **limit_signals(p, r_cmd[1], P[2]),
        **drive_signals(p, x, r_cmd),
        "alpha_rad": alpha,
        "beta_rad": beta,
        "q_pa": q_pa,
        "alt_m": alt,
        "speed_mps": speed,
        "mach": speed / sound,
        "wind_x_mps": w_g[0],
        "wind_y_mps": w_g[1],
        "wind_z_mps": w_g[2],
        "turb_u_mps": turb[0],
        "turb_v_mps": turb[1],
        "turb_w_mps": turb[2],
        # the mean air's components; its speed and direction are taken once per step or at the
        # command (metrics.update_running), not in every RK4 stage
        "mean_wind_x_mps": w_mean_g[0],
        "mean_wind_y_mps": w_mean_g[1],
        "mean_wind_z_mps": w_mean_g[2],
        **fc_signals,
    }
    return dx, signals


def _unsteady_correction(p, x, C_gb, C_bg, v_air_b, q_pa, speed, P, P_dot, P_ddot, M_b, F_b,
                         G_g, omega_dot0, vel_dot0, w_g, condition=(None, None, None)):
    """Add the α̇, β̇ moment terms (docs/model.md §4): α̇, β̇ from v̇_a,b = C_g^b(v̇_g − ẇ_g) − ω × v_a,b
    with v̇_g of eq. (10) evaluated without them (no algebraic loop through ω̇ × P)."""
    alt_rate = x.vel_g_mps[1]
    # The profile's shear only: gusts and turbulence vary in time, and their α̇, β̇ are left out.
    dw_dh = jax.jacfwd(lambda h: wind.profile_wind_g(p.wind, p.draws, h))(x.pos_g_m[1])
    v_air_dot_b = C_gb @ (vel_dot0 - dw_dh * alt_rate) - jnp.cross(x.omega_radps, v_air_b)
    alpha_dot, beta_dot = aero.air_data_rates(v_air_b, v_air_dot_b)
    dM = aero.unsteady_moment_body(p.aero, p.vehicle, q_pa, speed, alpha_dot, beta_dot,
                                   *condition)
    omega_dot = dynamics.angular_acceleration(p.vehicle, x.omega_radps, P, P_dot, P_ddot,
                                              M_b + dM, F_b)
    vel_dot = dynamics.translational_acceleration(p.vehicle, C_bg, x.omega_radps, omega_dot, P,
                                                  P_dot, P_ddot, C_bg @ F_b, G_g)
    return vel_dot, omega_dot


# --- discrete updates after each step ------------------------------------------------------------

def _finite(x: State):
    leaves = jax.tree_util.tree_leaves(x)
    return jnp.all(jnp.stack([jnp.all(jnp.isfinite(leaf)) for leaf in leaves]))


def _closed_loop(p: Params) -> bool:
    return p.controller.kind != ControllerKind.OPEN_LOOP


def update_running(p: Params, d: Discrete, sig: dict, t_s) -> Discrete:
    """Fold the signals at t into the running metrics (only while the run is alive)."""
    t_end = p.n_steps * p.dt_s
    t_ss = (1.0 - metrics.STEADY_STATE_FRACTION) * t_end
    running = metrics.update_running(d.running, sig, t_s, d.t_cmd_s, p.initial.roll_rad,
                                     final_value_rad(p.command), t_ss, d.alive, _closed_loop(p),
                                     span_rad(p.command, p.initial.roll_rad))
    return dataclasses.replace(d, running=running)


def _update_requirements(p: Params, d: Discrete, sig: dict, t_s, t_cmd_s,
                         starts_step: bool) -> Discrete:
    """Fold the signals at t into the user requirements' reductions (docs/model.md §10b)."""
    user = metrics.update_requirements(p.requirements, d.running.user, sig, t_s, t_cmd_s,
                                       d.alive, starts_step)
    return dataclasses.replace(d, running=dataclasses.replace(d.running, user=user))


def steps_per_tick(p: Params, tick_s: float) -> int:
    """The steps of a noise tick of period ``tick_s`` (static: a whole number of steps)."""
    return max(1, int(round(tick_s / p.dt_s)))


def _noise_tick(p: Params, t_s, tick_s: float):
    """Index of the noise tick (period ``tick_s``, static) holding time ``t_s`` (a step
    boundary), uint32: the step index round(t/dt) divided by the steps per tick (tick_s is a
    whole number of steps)."""
    step = jnp.round(t_s / p.dt_s)
    return jnp.floor(step / steps_per_tick(p, tick_s)).astype(jnp.uint32)


def noise_key(p: Params, step) -> jnp.ndarray:
    """The key data (2,) uint32 of the noise of a tick that begins at step ``step`` (int):
    ``p.key`` itself where it is one key (2,) — every run but a ``marv rare`` point's or a
    case's ``noise_seeds`` — else the row of ``p.key`` (B, 2) of the block holding the step:
    the last of ``p.noise_block_starts`` (static, the blocks' first steps, 0 first) at or
    before it, or with no starts given block ⌊step·B/n_steps⌋ of B equal ones. Each block
    draws as a run with its key alone would (counter based; docs/model.md §3d). What is drawn
    at t = 0 (the turbulence's and the INS's initial states, the profiles from the key) is
    block 0's."""
    if p.key.ndim == 1:
        return p.key
    n_blocks = p.key.shape[0]
    step = jnp.asarray(step, jnp.int32)
    if p.noise_block_starts:
        later = jnp.asarray(p.noise_block_starts[1:], jnp.int32)
        b = jnp.searchsorted(later, step, side="right").astype(jnp.int32)
    else:
        b = jnp.minimum((step * n_blocks) // p.n_steps, n_blocks - 1)
    return jax.lax.dynamic_index_in_dim(p.key, b, keepdims=False)


def _tick_key(p: Params, tick, tick_s: float) -> jnp.ndarray:
    """:func:`noise_key` of noise tick ``tick`` of period ``tick_s`` (static, whole steps)."""
    return noise_key(p, tick.astype(jnp.int32) * steps_per_tick(p, tick_s))


def ins_noise_block(p: Params, first_tick, dtype):
    """``sensors.ins_noise_block`` of ticks first_tick … + INS_NOISE_BLOCK − 1 with each tick's
    :func:`noise_key` (the block may straddle two noise blocks)."""
    n = sensors.INS_NOISE_BLOCK
    keys = p.key
    if p.key.ndim == 2:  # noise blocks: each tick's own key (n, 2)
        ticks = jnp.asarray(first_tick, jnp.uint32) + jnp.arange(n, dtype=jnp.uint32)
        keys = jax.vmap(lambda k: _tick_key(p, k, p.sensors.tick_s))(ticks)
    return sensors.ins_noise_block(keys, first_tick, n, dtype)


def held_ins_noise(p: Params, block, t_s):
    """The INS's driving noise held over the step from the boundary ``t_s`` (docs/model.md
    §7d) and the block it is read from: (tick k's normals (6,), the block (K, 6)), K =
    ``sensors.INS_NOISE_BLOCK``. The block holds ticks K⌊k/K⌋ … K⌊k/K⌋ + K − 1, drawn at once
    at the step where the first of them begins (``lax.cond`` on the step index, the same for
    every lane, so a batch skips the draw in between: under ``vmap`` a draw in ``jnp.where``
    or a batched ``cond`` runs every step); ``block`` in between. The same numbers as a draw of
    tick k at every step (counter based): one draw's rolled hash loops cost about as much as
    the rest of the INS's step, K of them in one go cost that once (benchmarks/ins_cost.py)."""
    n = sensors.INS_NOISE_BLOCK
    tick = _noise_tick(p, t_s, p.sensors.tick_s)
    step = jnp.round(t_s / p.dt_s).astype(jnp.int32)
    block = jax.lax.cond(step % (steps_per_tick(p, p.sensors.tick_s) * n) == 0,
                         lambda: ins_noise_block(p, tick, block.dtype),
                         lambda: block)
    row = (tick % jnp.uint32(n)).astype(jnp.int32)
    return jax.lax.dynamic_index_in_dim(block, row, keepdims=False), block


def trigger_time_s(p: Params, prev: metrics.Running, sig: dict, t_s):
    """The command time t_c of a dynamic-pressure or altitude trigger that holds at ``t_s``
    (docs/model.md §10): where the straight line through the previous sample (``prev``, a step
    boundary earlier) and this one crosses the threshold, in (t − dt, t]; ``t_s`` itself when
    the condition already holds at the first sample. The command then acts from the next step
    boundary as the profile of t − t_c (command.raw_command_rad), so a ramp starts on its line
    (it misses the ≤ 2 dt before that boundary: an O(dt²) deficit; docs/model.md §10)."""
    cmd = p.command
    if cmd.trigger == CommandTrigger.DYNAMIC_PRESSURE:
        return metrics.crossing_time_s(prev.prev_t_s, prev.prev_q_pa, t_s, sig["q_pa"],
                                       cmd.trigger_q_pa)
    if cmd.trigger == CommandTrigger.ALTITUDE:  # h falls through h_c: −h rises through −h_c
        return metrics.crossing_time_s(prev.prev_t_s, -prev.prev_alt_m, t_s, -sig["alt_m"],
                                       -cmd.trigger_alt_m)
    return jnp.asarray(t_s)


def dense_states(x: State):
    """The state components whose extrema the metrics take over each step (docs/model.md §10):
    (γ, r, ṙ) — the roll, the mass's z offset and rate (scalars); of a derivative, theirs. What
    ``integrate(dense=...)`` selects from the step's first and last stage derivatives."""
    return x.euler_rad[2], x.mass_pos_m[1], x.mass_vel_mps[1]


def step_extrema(p: Params, x: State, x_next: State, sig: dict, dense) -> metrics.StepExtrema:
    """The extrema over the step [t, t + dt] of the states the metrics reduce (docs/model.md
    §10), from its dense output (integrate.hermite_extrema on x, x_next and the first and last
    stages' derivatives of :func:`dense_states`, ``dense`` = (k_1's, k_4's)): the roll γ, the
    mass's offset r and rate ṙ (NaN for the ideal actuator: no mass state), and |γ − γ̄| where
    the reference is held over the step (the sampled flight computer's; NaN otherwise: the
    continuous law's γ̄ is no single state, and its sampled maximum is within 10⁻⁴° of the
    0.5 ms one at 2 ms)."""
    # the three at once, element-wise on (3,) stacks: one set of fusions, not three
    y0, y1, f0, f1 = (jnp.stack(v) for v in (dense_states(x), dense_states(x_next), *dense))
    lows, highs = hermite_extrema(y0, y1, f0, f1, p.dt_s)
    lo, hi = lows[0], highs[0]
    nan = jnp.full_like(lo, jnp.nan)
    mass = rate = nan
    if not p.actuator.ideal:
        mass, rate = jnp.maximum(-lows[1], highs[1]), jnp.maximum(-lows[2], highs[2])
    track = nan
    if p.env.sampled:
        ref = sig["roll_ref_rad"]
        track = jnp.maximum(hi - ref, ref - lo)
    return metrics.StepExtrema(roll_lo_rad=lo, roll_hi_rad=hi, mass_m=mass, mass_rate_mps=rate,
                               track_rad=track)


def gust_lead_m(x: State, sig: dict, t_next_s, t_gust_s, begun):
    """The distance flown through the mean air between the gust's onset ``t_gust_s`` and the
    boundary ``t_next_s`` from which the gust acts (docs/model.md §3c), m, where it ``begun``
    at that boundary (else 0): |v_g − w_mean|·(t_next − t_onset), at the step's start. The gust
    then joins its line s(t) at the boundary instead of starting up to two steps late: an O(dt²)
    error where the latched onset was O(dt)."""
    m = trig.materialize  # the products once: the sweep and history programs round alike
    w_mean = jnp.stack([sig["mean_wind_x_mps"], sig["mean_wind_y_mps"], sig["mean_wind_z_mps"]])
    v_air = m(x.vel_g_mps - w_mean)
    speed = jnp.sqrt(jnp.sum(m(v_air * v_air)))
    flown = m(t_next_s - jnp.where(begun, t_gust_s, t_next_s))
    return jnp.where(begun, m(speed * flown), 0.0)


def post_step(p: Params, x: State, x_next: State, sig: dict, d: Discrete, t_s, dense=None):
    """Metrics at t, the command-trigger (interpolated: :func:`trigger_time_s`) and gust-onset
    latches, the next step's turbulence noise, failure checks on the new state (terminal ones
    freeze it); with ``dense`` (the step's (k_1, k_4), integrate's ``dense``) the maxima over the
    step's dense output too (:func:`step_extrema`), where the run is still alive after it."""
    prev = d.running  # the sample before t (for the interpolated trigger time)
    d = update_running(p, d, sig, t_s)
    t_next = t_s + p.dt_s
    fired = trigger_fired(p.command, sig["q_pa"], sig["alt_m"])
    t_cmd = jnp.where(jnp.isinf(d.t_cmd_s) & fired & d.alive,
                      trigger_time_s(p, prev, sig, t_s), d.t_cmd_s)
    if p.requirements:  # after the latch: the sample where a trigger fires is after t_c
        d = _update_requirements(p, d, sig, t_s, t_cmd, starts_step=True)
    t_gust = d.t_gust_s
    if gust_on(p) and p.gust.onset == GustOnset.ALTITUDE:
        # the onset where the line through the previous sample and this one crosses h_onset
        reached = sig["alt_m"] <= p.gust.onset_alt_m
        t_on = metrics.crossing_time_s(prev.prev_t_s, -prev.prev_alt_m, t_s, -sig["alt_m"],
                                       -p.gust.onset_alt_m)
        t_gust = jnp.where(jnp.isinf(t_gust) & reached & d.alive, t_on, t_gust)
    gust_active = t_next >= t_gust
    if gust_on(p):  # s was 0 over the step (the gust not yet begun): it starts at the lead
        begun = gust_active & ~d.gust_active
        x_next = dataclasses.replace(x_next, gust_dist_m=jnp.where(
            begun, gust_lead_m(x, sig, t_next, t_gust, begun), x_next.gust_dist_m))
    noise = d.turb_noise
    if turbulence_on(p):
        tick = _noise_tick(p, t_next, p.turbulence.tick_s)
        noise = wind.turbulence_noise(_tick_key(p, tick, p.turbulence.tick_s), tick, noise.dtype)
    sensor_noise = d.sensor_noise
    if continuous_sensor_noise(p):
        tick = _noise_tick(p, t_next, p.sensors.tick_s)
        sensor_noise = sensors.noise(_tick_key(p, tick, p.sensors.tick_s), tick,
                                     sensor_noise.dtype)
    ins_noise, ins_block = d.ins_noise, d.ins_noise_block
    ins_att, ins_bias = d.ins_att_rad, d.ins_bias_radps
    if ins_on(p):  # the navigation computer's step on this tick's noise, then the next tick's
        ins_att, ins_bias = sensors.ins_step(p.sensors.ins, x.omega_radps, x_next.omega_radps,
                                             ins_att, ins_bias, ins_noise, p.sensors.tick_s,
                                             p.dt_s)
        ins_noise, ins_block = held_ins_noise(p, ins_block, t_next)
    # Failure checks (docs/model.md §10, §10a): terminal ones freeze the state at its last good
    # value and override a non-terminal status recorded before.
    nonfinite = ~_finite(x_next)
    singular = jnp.abs(trig.cos(x_next.euler_rad[0])) < _SINGULAR_COS
    ground = x_next.pos_g_m[1] < 0.0
    diverged = (metrics.is_diverged(d.running, t_s) if _closed_loop(p)
                else jnp.asarray(False))
    stroke = jnp.abs(x_next.mass_pos_m[1]) > p.actuator.r_stop_m
    if p.actuator.ideal:
        stroke = jnp.asarray(False)
    S = columns.STATUS
    code = jnp.where(nonfinite, S["nonfinite"],
                     jnp.where(singular, S["singular_attitude"],
                               jnp.where(ground, S["below_ground"],
                                         jnp.where(diverged, S["diverged"],
                                                   jnp.where(stroke, S["mass_past_stroke"],
                                                             S["ok"])))))
    fatal = nonfinite | singular | ground | diverged
    was_fatal = functools.reduce(jnp.logical_or, [d.status == S[n] for n in columns.FATAL])
    first = (((d.status == S["ok"]) | (fatal & ~was_fatal)) & (code != S["ok"]) & d.alive)
    status = jnp.where(first, code, d.status).astype(jnp.int32)
    status_t = jnp.where(first, t_next, d.status_t_s)
    alive = d.alive & ~fatal
    x_out = jax.tree_util.tree_map(lambda new, old: jnp.where(alive, new, old), x_next, x)
    ins_att = jnp.where(alive, ins_att, d.ins_att_rad)
    ins_bias = jnp.where(alive, ins_bias, d.ins_bias_radps)
    if dense is not None:
        delta = final_value_rad(p.command) - p.initial.roll_rad
        running = metrics.fold_step_extrema(
            d.running, step_extrema(p, x, x_next, sig, dense), final_value_rad(p.command),
            jnp.where(delta >= 0, 1.0, -1.0), alive & (t_s >= t_cmd), alive)
        d = dataclasses.replace(d, running=running)
    d_out = dataclasses.replace(d, t_cmd_s=t_cmd, t_gust_s=t_gust, gust_active=gust_active,
                                turb_noise=noise, alive=alive, status=status,
                                status_t_s=status_t, sensor_noise=sensor_noise,
                                ins_noise=ins_noise, ins_noise_block=ins_block,
                                ins_att_rad=ins_att, ins_bias_radps=ins_bias)
    if p.env.sampled:
        x_out, d_out = flight_computer_boundary(p, x_out, d_out, t_next)
    return x_out, d_out


# --- one run --------------------------------------------------------------------------------------

# RK4 stages as an inner scan (1), not unrolled (4): unrolled is 1.3× faster, but XLA:CPU then
# compiles the step differently for different batch sizes (a sample's metrics changed in the
# last bits between chunks of 8 and 64, and between the sweep and its history re-run), which
# would break the bitwise reproducibility across chunking that the campaign promises.
STAGE_UNROLL = 1


def _finished(d: Discrete):
    """A run with a terminal status (docs/model.md §10a): its state and metrics are frozen, so
    stepping it further changes nothing that is reported."""
    return ~d.alive


def start(p: Params, dtype: Any = jnp.float64) -> tuple[State, Discrete]:
    """A run's t = 0, for ``p`` with its profiles drawn (:func:`with_draws`): the continuous
    state, the discrete carry, and the flight software's start on them (the loop closure on the
    first reading, a sampled computer's carry: docs/model.md §7a, §7c). Every closed-loop run
    starts here — :func:`run`, the margins' trajectory, the worst case's smooth surrogate."""
    x0 = initial_state(p, dtype)
    d0 = initial_discrete(p, dtype)
    return start_flight_software(p, x0, d0)


def run(p: Params, *, save_every: int = 0, dtype: Any = jnp.float64,
        stage_unroll: int = STAGE_UNROLL, early_exit: bool = False,
        batch_axis: str | None = None):
    """Simulate one vehicle. Returns (metrics dict, status code, history or None).

    The history (``save_every`` > 0) is ``(State, signals)`` stacked over the saved samples.
    ``stage_unroll`` (static) is :func:`integrate.integrate`'s: the same formulas either way
    (results agree to round-off, not bitwise); unrolled stages let XLA fuse across them.
    ``early_exit`` (static, no history): stop stepping once the run has a terminal status
    (``integrate``'s ``done``); under ``vmap`` pass the mapped axis's name as ``batch_axis``:
    the batch then stops once every run in it has one, bitwise the full-length rows
    (docs/model.md §10a).
    """
    p = with_draws(p, dtype)
    x0, d0 = start(p, dtype)
    x_f, d_f, out_f, history = integrate(vector_field, post_step, p, x0, d0, dt=p.dt_s,
                                         n_steps=p.n_steps, save_every=save_every,
                                         stage_unroll=stage_unroll, pre=pre_step,
                                         done=_finished if early_exit else None,
                                         done_axis=batch_axis, dense=dense_states)
    t_end = p.n_steps * p.dt_s
    d_f = update_running(p, d_f, out_f, jnp.asarray(t_end, dtype))
    if p.requirements:
        d_f = _update_requirements(p, d_f, out_f, jnp.asarray(t_end, dtype), d_f.t_cmd_s,
                                   starts_step=False)
    values, status = metrics.finalize(
        d_f.running, dt_s=p.dt_s, t_cmd_s=d_f.t_cmd_s, roll0_rad=p.initial.roll_rad,
        roll_final_rad=final_value_rad(p.command), status=d_f.status, status_t_s=d_f.status_t_s,
        t_end_s=t_end, closed_loop=p.controller.kind != ControllerKind.OPEN_LOOP,
        capture_omega_radps=d_f.capture_omega_radps, requirements=p.requirements)
    return values, status, history
