"""Moving-mass position servo with position and rate limits (docs/model.md §6)."""

from __future__ import annotations

import jax.numpy as jnp

from marv_jax.vehicle import Actuator

_SOFT_CORNER = 0.01  # soft clip: corner width as a fraction of the limit


def soft_clip(x, limit):
    """A C^∞ clip(x, ±limit): x − s(x − limit) + s(−x − limit), s a softplus whose corner is
    1 % of the limit wide. Used only by the smooth surrogate (``Actuator.smooth``)."""
    w = _SOFT_CORNER * limit
    return (x - w * jnp.logaddexp(0.0, (x - limit) / w)
            + w * jnp.logaddexp(0.0, (-x - limit) / w))


def _clip(a: Actuator, x, limit):
    return soft_clip(x, limit) if a.smooth else jnp.clip(x, -limit, limit)


def limited_command_m(a: Actuator, r_cmd_m):
    """clip(r_c, ±r_max), m (docs/model.md §6)."""
    return _clip(a, r_cmd_m, a.r_max_m)


def servo_rate_demand_mps(a: Actuator, r_cmd_m, r_m):
    """The servo's unlimited rate demand ω_a/(2ζ_a) (clip(r_c) − r), m/s."""
    return a.omega_a / (2.0 * a.zeta_a) * (limited_command_m(a, r_cmd_m) - r_m)


def servo_accel_mps2(a: Actuator, r_cmd_m, r_m, r_dot_mps):
    """r̈ = 2ζ_aω_a [clip(ω_a/(2ζ_a)(clip(r_c, ±r_max) − r), ±ṙ_max) − ṙ] (docs/model.md §6), m/s².

    Element-wise, so one call serves both moving axes (y, z). Equals the linear servo
    r̈ = ω_a²(r_c − r) − 2ζ_aω_aṙ whenever neither limit is active.
    """
    rate = _clip(a, servo_rate_demand_mps(a, r_cmd_m, r_m), a.rate_max_mps)
    return 2.0 * a.zeta_a * a.omega_a * (rate - r_dot_mps)


def at_position_limit(a: Actuator, r_cmd_m):
    """True where the command is clipped at ±r_max."""
    return jnp.abs(r_cmd_m) > a.r_max_m


def at_rate_limit(a: Actuator, r_cmd_m, r_m):
    """True where the servo's rate demand is clipped at ±ṙ_max."""
    return jnp.abs(servo_rate_demand_mps(a, r_cmd_m, r_m)) > a.rate_max_mps
