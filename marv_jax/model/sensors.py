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
from marv_jax.model.types import CHANNELS as CHANNELS
from marv_jax.model.types import N_CHANNELS as N_CHANNELS

# The parameter types live in marv_jax.model.types (re-exported here under their old names).
from marv_jax.model.types import AltitudeSensor as AltitudeSensor
from marv_jax.model.types import AngleSensor as AngleSensor
from marv_jax.model.types import RateSensor as RateSensor
from marv_jax.model.types import Sensors as Sensors
from marv_jax.model.types import VelocitySensor as VelocitySensor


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
    """(10,) array of one error parameter (``bias``, ``noise`` or ``lag``) in channel order
    (every sensor class declares its fields in that order)."""
    i = ("bias", "noise", "lag").index(name)

    def get(sensor):
        return jnp.asarray(getattr(sensor, dataclasses.fields(sensor)[i].name))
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


__all__ = ["AngleSensor", "RateSensor", "VelocitySensor", "AltitudeSensor", "Sensors",
           "Measurement", "CHANNELS", "N_CHANNELS", "true_vector", "as_measurement", "lagged",
           "lag_rates", "measure", "noise"]
