"""Autopilot plug-ins for the tests (docs/autopilot.md), imported by their entry
``plugin_laws:NAME`` (pytest puts this folder on ``sys.path`` for the tests beside it; a
subprocess gets it on PYTHONPATH).

``RollPID``: a PID on the roll error, scheduled on the controller's own g_f — r_c =
−(k_p e + k_d ė + k_i ∫e)/g_f with e = γ_m − γ̄, ė = γ̇_m − γ̄̇ — one integrator state (∫e,
rad·s). With k_p = ω², k_d = 2ζω and k_i = 0 it is the TLC without its feed-forward and its
a₁, a₂ terms. ``RollPD``: the same without the integrator (stateless: a sampled flight computer
may run it). The others are deliberately broken, for the bad-input tests.
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from marv_jax.model import autopilot, tlc
from marv_jax.numerics.tree import pytree_dataclass


@pytree_dataclass
class PIDGains:
    """k_p (1/s²), k_d (1/s), k_i (1/s³): the closed error loop's s³ + k_d s² + k_p s + k_i."""

    k_p: float = 2500.0
    k_d: float = 80.0
    k_i: float = 5000.0


def _pid_command_m(gains: PIDGains, law: autopilot.LawInput, integral):
    r = law.reading
    g_f = tlc.safe_gain(autopilot.roll_channel(law)[1])
    e = r.roll_rad - law.ref.gamma
    e_dot = r.roll_rate_radps - law.ref.gamma_dot
    return -(gains.k_p * e + gains.k_d * e_dot + gains.k_i * integral) / g_f, e


@dataclasses.dataclass(frozen=True)
class RollPID:
    n_states: int = 1
    Gains: type = PIDGains

    def init(self, gains: PIDGains, first: autopilot.FirstReading):
        return (0.0 * first.roll_rad,)  # bumpless: no integral yet

    def step(self, gains: PIDGains, law: autopilot.LawInput):
        r_c, e = _pid_command_m(gains, law, law.state[0])
        return r_c, jnp.stack([e])


@dataclasses.dataclass(frozen=True)
class RollPD:
    n_states: int = 0
    Gains: type = PIDGains

    def init(self, gains: PIDGains, first: autopilot.FirstReading):
        return ()

    def step(self, gains: PIDGains, law: autopilot.LawInput):
        r_c, _ = _pid_command_m(gains, law, 0.0)
        return r_c, jnp.zeros_like(law.state)


class NoStep:
    """Not an autopilot: no step."""

    n_states = 0
    Gains = PIDGains

    def init(self, gains, first):
        return ()


@dataclasses.dataclass(frozen=True)
class WrongShape:
    """An autopilot whose step returns a (2,) command."""

    n_states: int = 0
    Gains: type = PIDGains

    def init(self, gains, first):
        return ()

    def step(self, gains, law):
        return jnp.zeros(2), jnp.zeros_like(law.state)


@dataclasses.dataclass(frozen=True)
class NotJittable:
    """An autopilot with Python control flow on a traced value."""

    n_states: int = 0
    Gains: type = PIDGains

    def init(self, gains, first):
        return ()

    def step(self, gains, law):
        if law.reading.roll_rad > 0:  # a traced value: not jittable
            return jnp.zeros(()), jnp.zeros_like(law.state)
        return jnp.ones(()), jnp.zeros_like(law.state)
