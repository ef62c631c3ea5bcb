"""Roll command profiles, the command trigger and the second-order prefilter (docs/model.md §8).

The command is ``roll0`` until the command time t_c, then follows its profile in τ = t − t_c.
t_c is fixed (``trigger = "time"``) or latched by the simulation when the dynamic pressure rises
through, or the altitude falls through, a threshold; until then it is +∞.
"""

from __future__ import annotations

import jax.numpy as jnp
import numpy as np

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import Command, CommandProfile, CommandTrigger


def final_value_rad(cmd: Command):
    """γ_f, the command's final value, rad (metrics are measured against it, docs/model.md §10)."""
    if cmd.profile == CommandProfile.STEPS:
        return cmd.step_values_rad[-1]
    return cmd.final_rad


def span_rad(cmd: Command, roll0_rad):
    """The command's largest jump, rad: |γ_f − γ₀| for a step or ramp, the largest change
    between consecutive values (γ₀ first) of a ``steps`` profile."""
    if cmd.profile == CommandProfile.STEPS:
        values = jnp.concatenate([jnp.reshape(jnp.asarray(roll0_rad, cmd.step_values_rad.dtype),
                                              (1,)), jnp.asarray(cmd.step_values_rad)])
        return jnp.max(jnp.abs(jnp.diff(values)))
    return jnp.abs(cmd.final_rad - roll0_rad)


def initial_command_time_s(cmd: Command):
    """t_c before the run: ``time_s`` for a time trigger, +∞ for a latched one."""
    if cmd.trigger == CommandTrigger.TIME:
        return jnp.asarray(cmd.time_s)
    return jnp.asarray(jnp.inf)


def trigger_fired(cmd: Command, q_pa, alt_m):
    """Whether a dynamic-pressure or altitude trigger condition holds now (bool scalar)."""
    if cmd.trigger == CommandTrigger.DYNAMIC_PRESSURE:
        return q_pa >= cmd.trigger_q_pa
    if cmd.trigger == CommandTrigger.ALTITUDE:
        return alt_m <= cmd.trigger_alt_m
    return jnp.asarray(False)


def raw_command_rad(cmd: Command, t_s, t_cmd_s, roll0_rad):
    """The unshaped command γ_c(t), rad: ``roll0`` before t_c, the profile after."""
    tau = t_s - t_cmd_s
    if cmd.profile == CommandProfile.STEP:
        value = jnp.asarray(cmd.final_rad)
    elif cmd.profile == CommandProfile.RAMP:
        delta = cmd.final_rad - roll0_rad
        value = roll0_rad + jnp.sign(delta) * jnp.minimum(cmd.rate_radps * jnp.maximum(tau, 0.0),
                                                          jnp.abs(delta))
    else:  # "steps": a static number of breakpoints
        value = jnp.asarray(roll0_rad)
        for k in range(np.shape(cmd.step_times_s)[0]):
            value = jnp.where(tau >= cmd.step_times_s[k], cmd.step_values_rad[k], value)
    return jnp.where(tau >= 0.0, value, roll0_rad)


def second_order_accel(omega, zeta, u_rad, y_rad, y_dot_radps):
    """ÿ = ω² (u − y) − 2ζω ẏ, rad/s²: the second-order filter of the shaping prefilter and of
    the capture phase (docs/model.md §7c, §8)."""
    return omega**2 * (u_rad - y_rad) - 2.0 * zeta * omega * y_dot_radps


def prefilter_accel(cmd: Command, u_rad, y_rad, y_dot_radps):
    """ÿ = ω_c² (u − y) − 2ζ_cω_c ẏ: the shaping prefilter (docs/model.md §8), rad/s²."""
    return second_order_accel(cmd.shaping_omega, cmd.shaping_zeta, u_rad, y_rad, y_dot_radps)
