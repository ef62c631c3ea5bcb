"""What the flight computer reads: sensor bias, white noise and first-order lag (docs/model.md §7a).

Every quantity the roll autopilot reads is one *channel* of a (10,) measurement vector, in this
order (SI units):

    0 pitch ϑ, 1 yaw ψ, 2 roll γ (rad) · 3–5 body rates ω_x, ω_y, ω_z (rad/s)
    · 6–8 inertial velocity v_g (m/s, ground axes) · 9 altitude h (m)

and each channel reads ŷ = lag_τ(y) + b + σ n_k: a first-order lag τ (``lag_s``; 0 = none; a
continuous state, started settled ŷ(0) = y(0)), a constant bias b and a white-noise sample
σ n_k, n_k ~ N(0, 1). The velocity's bias is along the true velocity (a speed error); its noise
is per ground axis. What the controller derives — α, β, V from the measured velocity and
attitude, γ̇ from the measured rates and attitude, the density from the measured altitude —
inherits these errors (tlc.py).

Noise is counter based (like the turbulence, docs/model.md §3d): sample k draws from
``fold_in(fold_in(sample key, STREAM["sensor_noise"]), k)``. On a sampled flight computer k is
the frame index and σ is the standard deviation of each frame's reading. For the continuous law
(``controller.rate_hz: 0``) the noise is held over a fixed grid of ``tick_s`` (whole steps), so a
reading's noise does not depend on the step size; its two-sided spectral density is σ²·tick_s.
"""

from __future__ import annotations

import dataclasses
from typing import NamedTuple

import jax
import jax.numpy as jnp

from marv_jax.model import wind

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import (
    CHANNELS,
    N_CHANNELS,
    AltitudeSensor,
    AngleSensor,
    Ins,
    RateSensor,
    SensorModel,
    Sensors,
    VelocitySensor,
)
from marv_jax.numerics import trig


class Measurement(NamedTuple):
    """What the controller reads (docs/model.md §7a): attitude (pitch, yaw, roll) (3,) rad,
    body rates (3,) rad/s, inertial velocity (3,) m/s ground axes, altitude () m."""

    euler_rad: jnp.ndarray
    omega_radps: jnp.ndarray
    vel_g_mps: jnp.ndarray
    alt_m: jnp.ndarray


def true_vector(euler_rad, omega_radps, vel_g_mps, alt_m):
    """The (10,) vector of true channel values (order in the module docstring)."""
    return jnp.concatenate([euler_rad, omega_radps, vel_g_mps, jnp.reshape(alt_m, (1,))])


def as_measurement(y) -> Measurement:
    """(10,) channel vector → :class:`Measurement`."""
    return Measurement(y[0:3], y[3:6], y[6:9], y[9])


def _per_channel(s: Sensors, name: str):
    """(10,) array of one error parameter (``bias``, ``noise`` or ``lag``) in channel order: each
    sensor class's field named ``NAME_<unit>`` (``bias_rad``, ``noise_mps``, ``lag_s``), found by
    its name, whatever order the class declares its fields in."""
    def get(sensor):
        (field,) = [f.name for f in dataclasses.fields(sensor) if f.name.split("_")[0] == name]
        return jnp.asarray(getattr(sensor, field))
    one = [s.pitch, s.yaw, s.roll, s.rate_x, s.rate_y, s.rate_z]
    return jnp.stack([get(c) for c in one] + [get(s.velocity)] * 3 + [get(s.altitude)])


def lagged(s: Sensors, y_true, lag_state):
    """lag_τ(y): the lag states where τ > 0, the true value where τ = 0. (10,)."""
    return jnp.where(_per_channel(s, "lag") > 0.0, lag_state, y_true)


def lag_rates(s: Sensors, y_true, lag_state):
    """d/dt of the lag states, (y − ŷ)/τ (0 where τ = 0), (10,)."""
    tau = _per_channel(s, "lag")
    on = tau > 0.0
    return jnp.where(on, (y_true - lag_state) / jnp.where(on, tau, 1.0), 0.0)


def measure(s: Sensors, y_true, lag_state, noise) -> Measurement:
    """ŷ = lag_τ(y) + b + σ n (docs/model.md §7a); the velocity's bias along the true velocity."""
    y = lagged(s, y_true, lag_state)
    v = y_true[6:9]
    v_hat = v / jnp.maximum(jnp.sqrt(jnp.sum(v**2)), 1e-9)
    bias = _per_channel(s, "bias")
    bias = jnp.concatenate([bias[:6], s.velocity.bias_mps * v_hat, bias[9:]])
    return as_measurement(y + bias + _per_channel(s, "noise") * noise)


def noise(key_data, tick, dtype):
    """The standard-normal noise n_k (10,) of reading k (counter based)."""
    key = jax.random.fold_in(wind.stream_key(key_data, "sensor_noise"), tick)
    return jax.random.normal(key, (N_CHANNELS,), dtype)


# --- the strapdown INS (docs/model.md §7d) -----------------------------------------------------

# max over τ of σ_A(τ)/σ_GM for a first-order Gauss–Markov rate process (reached at
# τ = 1.8926 τ_BI): σ_A²(τ)/σ² = (2x − 3 + 4e^{−x} − e^{−2x})/x², x = τ/τ_BI (maximised
# numerically to 1e-12 in x)
GM_ALLAN_PEAK = 0.6173642831444414
GM_ALLAN_PEAK_TAU = 1.892617779198338  # in units of τ_BI
# IEEE Std 952 flicker floor: σ_A,min = √(2 ln 2/π) B = 0.664 B
FLICKER_FLOOR = 0.6642824702679601
N_INS_NOISE = 6  # per tick: ARW (3), then the Gauss–Markov driving noise (3)


def ins_on(s: Sensors) -> bool:
    """Whether the attitude and rates come from the INS (static; with ``env.sensors``)."""
    return s.model == SensorModel.INS


def gm_sigma_radps(ins: Ins):
    """σ_GM of the bias-instability process, rad/s: its Allan maximum is the flicker floor of
    B, σ_GM = (0.664/0.617) B (docs/model.md §7d)."""
    return ins.bias_instability_radps * (FLICKER_FLOOR / GM_ALLAN_PEAK)


def gyro_matrix(ins: Ins):
    """S (3, 3): scale factors on the diagonal, misalignments S_ij (gyro i, rate j) off it."""
    z = jnp.zeros_like(jnp.asarray(ins.scale_factor_x))
    return jnp.stack([
        jnp.stack([ins.scale_factor_x + z, ins.misalignment_xy_rad + z,
                   ins.misalignment_xz_rad + z]),
        jnp.stack([ins.misalignment_yx_rad + z, ins.scale_factor_y + z,
                   ins.misalignment_yz_rad + z]),
        jnp.stack([ins.misalignment_zx_rad + z, ins.misalignment_zy_rad + z,
                   ins.scale_factor_z + z])])


def turn_on_bias_radps(ins: Ins):
    """b₀ (3,), rad/s."""
    return jnp.stack([jnp.asarray(ins.turn_on_bias_x_radps), jnp.asarray(ins.turn_on_bias_y_radps),
                      jnp.asarray(ins.turn_on_bias_z_radps)])


# Every product in the INS's formulas passes through trig.materialize before it is summed: XLA:CPU
# contracts a·b + c into one fused multiply–add only inside a fusion, the sweep and history
# programs fuse the step differently, and with a dispersed alignment (|δφ| ~ 1e-3 rad) the
# difference reached the rows' last bits (measured: paper_flight, 500 Hz computer).
_m = trig.materialize


def gyro_matrix_times(ins: Ins, omega_radps):
    """S ω (3,), rad/s, as explicit sums of materialised products in a fixed order (no
    dot_general, no FMA contraction: the note above; flight_computer.matvec)."""
    w = omega_radps
    return jnp.stack([
        _m(ins.scale_factor_x * w[0]) + _m(ins.misalignment_xy_rad * w[1])
        + _m(ins.misalignment_xz_rad * w[2]),
        _m(ins.misalignment_yx_rad * w[0]) + _m(ins.scale_factor_y * w[1])
        + _m(ins.misalignment_yz_rad * w[2]),
        _m(ins.misalignment_zx_rad * w[0]) + _m(ins.misalignment_zy_rad * w[1])
        + _m(ins.scale_factor_z * w[2]),
    ])


def gyro_error_radps(ins: Ins, omega_radps, bias_gm_radps, noise, tick_s: float):
    """ε = S ω + b₀ + b_GM + N n_k/√tick_s (3,), rad/s: the gyro's error before quantisation
    (docs/model.md §7d); ``noise`` the (6,) held standard normals of the tick."""
    return (gyro_matrix_times(ins, omega_radps) + turn_on_bias_radps(ins) + bias_gm_radps
            + _m(ins.arw_rad_rts / jnp.sqrt(tick_s) * noise[:3]))


def _cross(a, b):
    """a × b (3,) of materialised products (the note above)."""
    return jnp.stack([_m(a[1] * b[2]) - _m(a[2] * b[1]), _m(a[2] * b[0]) - _m(a[0] * b[2]),
                      _m(a[0] * b[1]) - _m(a[1] * b[0])])


def gyro_reading_radps(ins: Ins, omega_radps, error_radps, tick_s: float):
    """ω_m = Q(ω + ε) (3,), rad/s: quantised to the rate quantum q/tick_s (q = ``quantum_rad``;
    0 = none)."""
    w = omega_radps + error_radps
    q = ins.quantum_rad / tick_s
    on = q > 0.0
    q_safe = jnp.where(on, q, 1.0)
    return jnp.where(on, q_safe * jnp.round(w / q_safe), w)


def ins_rates(ins: Ins, omega_radps, att_err_rad, bias_gm_radps, noise, tick_s: float):
    """d/dt of the INS's error states (docs/model.md §7d): the attitude error δφ (3,), rad,
    body axes, δφ̇ = ε − ω × δφ, and the Gauss–Markov bias (3,), rad/s,
    ḃ = −b/τ_BI + σ_GM √(2/τ_BI) w, w the held n_k/√tick_s (unit two-sided PSD)."""
    eps = gyro_error_radps(ins, omega_radps, bias_gm_radps, noise, tick_s)
    d_att = eps - _cross(omega_radps, att_err_rad)
    tau = ins.bias_tau_s
    d_bias = (-bias_gm_radps / tau
              + _m(gm_sigma_radps(ins) * jnp.sqrt(2.0 / tau) / jnp.sqrt(tick_s) * noise[3:]))
    return d_att, d_bias


def ins_step(ins: Ins, omega0_radps, omega1_radps, att_err_rad, bias_gm_radps, noise,
             tick_s: float, dt_s: float):
    """The INS's error states over one step of the run, (δφ, b_GM) at its end (docs/model.md
    §7d): the navigation computer's attitude update of one gyro increment, with the body rate
    ω0 at the step's start and ω1 at its end (Heun's rule on :func:`ins_rates`, the tick's held
    ``noise`` over the step). Second order in dt: its local error O(dt³ |ω|² |δφ|), against
    errors of O(|δφ||ε|) the first-order kinematics already drop. Products materialised (the
    note above)."""
    k0_att, k0_bias = ins_rates(ins, omega0_radps, att_err_rad, bias_gm_radps, noise, tick_s)
    att_p, bias_p = att_err_rad + _m(dt_s * k0_att), bias_gm_radps + _m(dt_s * k0_bias)
    k1_att, k1_bias = ins_rates(ins, omega1_radps, att_p, bias_p, noise, tick_s)
    half = 0.5 * dt_s
    return (att_err_rad + _m(half * (k0_att + k1_att)),
            bias_gm_radps + _m(half * (k0_bias + k1_bias)))


def _skew(v):
    z = jnp.zeros_like(v[0])
    return jnp.stack([jnp.stack([z, -v[2], v[1]]), jnp.stack([v[2], z, -v[0]]),
                      jnp.stack([-v[1], v[0], z])])


def error_rotation(att_err_rad):
    """exp(−[δφ×]) (3, 3), Rodrigues (series below |δφ|² = 1e-12; exactly I at δφ = 0)."""
    th2 = jnp.sum(att_err_rad**2)
    small = th2 < 1e-12
    th = jnp.sqrt(jnp.where(small, 1.0, th2))
    a = jnp.where(small, 1.0 - th2 / 6.0, jnp.sin(th) / th)
    b = jnp.where(small, 0.5 - th2 / 24.0, (1.0 - jnp.cos(th)) / jnp.where(small, 1.0, th2))
    K = _skew(att_err_rad)
    return jnp.eye(3, dtype=att_err_rad.dtype) - a * K + b * (K @ K)


def _wrap(x):
    return x - 2.0 * jnp.pi * jnp.round(x / (2.0 * jnp.pi))


def navigated_euler(euler_rad, att_err_rad):
    """The navigated (pitch, yaw, roll) (3,), rad, to first order in δφ (docs/model.md §7d):
    Θ̂ = Θ + E(Θ) δφ, E(Θ) the body-rate-to-Euler-rate map of paper eq. (16)
    (``kinematics.euler_rates``, linear in its rate argument; written out here with
    materialised products): Ĉ_g^b = exp(−[δφ×]) C_g^b is
    C_g^b turned by the body-axis rotation δφ, as Ċ_g^b = −[ω×] C_g^b turns it by ω dt. The
    neglected terms are O(|δφ|²/cos²ϑ), the order the first-order error kinematics already
    drop (exp(−[δφ×]) ≈ E to O(|δφ|²)); :func:`navigated_euler_exact` is the reference
    (tests/model/test_ins.py). No trig beyond that of the true angles, no 2π jumps."""
    sth, cth = trig.sincos(euler_rad[0])
    sga, cga = trig.sincos(euler_rad[2])
    d = att_err_rad
    lateral = _m(d[1] * cga) - _m(d[2] * sga)
    return euler_rad + jnp.stack([_m(d[1] * sga) + _m(d[2] * cga), lateral / cth,
                                  d[0] - _m(sth / cth * lateral)])


def navigated_euler_exact(C_gb, euler_rad, att_err_rad):
    """The navigated (pitch, yaw, roll) (3,), rad, exactly: the Euler angles of
    Ĉ_g^b = exp(−[δφ×]) C_g^b (``kinematics.dcm_ground_to_body``'s convention), each the true
    angle plus the wrapped difference (no 2π jumps). The reference of :func:`navigated_euler`
    (not used in the run: DCM products and libm trig per stage)."""
    C = error_rotation(att_err_rad) @ C_gb
    pitch = jnp.arcsin(jnp.clip(C[0, 1], -1.0, 1.0))
    yaw = jnp.arctan2(-C[0, 2], C[0, 0])
    roll = jnp.arctan2(-C[2, 1], C[1, 1])
    raw = jnp.stack([pitch, yaw, roll])
    return euler_rad + _wrap(raw - euler_rad)


def ins_noise(key_data, tick, dtype):
    """The (6,) standard normals of INS tick k (ARW, then the Gauss–Markov driving noise;
    counter based, stream ``ins_noise``)."""
    key = jax.random.fold_in(wind.stream_key(key_data, "ins_noise"), tick)
    return jax.random.normal(key, (N_INS_NOISE,), dtype)


# INS ticks drawn together (:func:`ins_noise_block`): the rolled threefry loops of one draw cost
# about as much as the rest of the INS per step, a block of them costs that once per block
INS_NOISE_BLOCK = 64


def ins_noise_block(key_data, first_tick, n: int, dtype):
    """The (n, 6) normals of INS ticks first_tick … first_tick + n − 1 in one batched draw: row
    j is :func:`ins_noise` of tick first_tick + j, bit for bit (counter based; docs/model.md
    §7d), with the run's key data (2,) or each tick's (n, 2) (noise blocks, §3d). ``n``
    static."""
    ticks = jnp.asarray(first_tick, jnp.uint32) + jnp.arange(n, dtype=jnp.uint32)
    if key_data.ndim == 2:
        return jax.vmap(lambda key, k: ins_noise(key, k, dtype))(key_data, ticks)
    return jax.vmap(lambda k: ins_noise(key_data, k, dtype))(ticks)


def ins_initial(ins: Ins, key_data, dtype):
    """(δφ(0), b_GM(0)): the alignment error (3,), rad, and the bias-instability state drawn
    stationary, σ_GM N(0, 1)³ (stream ``ins_initial``), rad/s."""
    att = jnp.stack([jnp.asarray(ins.alignment_x_rad), jnp.asarray(ins.alignment_y_rad),
                     jnp.asarray(ins.alignment_z_rad)]).astype(dtype)
    n = jax.random.normal(wind.stream_key(key_data, "ins_initial"), (3,), dtype)
    return att, (gm_sigma_radps(ins) * n).astype(dtype)


__all__ = ["AngleSensor", "RateSensor", "VelocitySensor", "AltitudeSensor", "Sensors",
           "Measurement", "CHANNELS", "N_CHANNELS", "true_vector", "as_measurement", "lagged",
           "lag_rates", "measure", "noise", "Ins", "SensorModel", "ins_on", "gm_sigma_radps",
           "gyro_matrix", "gyro_error_radps", "gyro_reading_radps", "ins_rates", "ins_step",
           "gyro_matrix_times", "error_rotation", "navigated_euler",
           "navigated_euler_exact", "ins_noise", "INS_NOISE_BLOCK", "ins_noise_block",
           "ins_initial"]
