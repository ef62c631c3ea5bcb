"""A roll autopilot marv_jax does not ship: an LQR on the roll error, scheduled on dynamic
pressure through the roll channel's control effectiveness.

The design model is the roll error's double integrator at the current flight condition: with
e = γ − γ̄ and the mass offset split as r = r̄ + δr, where r̄ = (γ̄̈ − f_f)/g_f is the nominal
control of paper eq. (20) (f_f the roll coupling, g_f the control effectiveness in rad/s² per m,
both of the controller's own nominal model),

    ë = g_f δr,    x = (e, ė),    J = ∫ (w_e e² + w_ė ė² + w_r δr²) dt.

Its algebraic Riccati equation has a closed form (:func:`lqr_gains`; checked against
python-control's ``lqr`` in ``tests/test_lqr.py``), so the law solves it at every evaluation
for the g_f it reads: δr = −(k_e e + k_ė ė), with

    k_e = sgn(g_f) √(w_e / w_r),    k_ė = sgn(g_f) √((w_ė + 2 √(w_e w_r)/|g_f|) / w_r).

The closed loop is ë + 2ζω ė + ω² e = 0 with ω = (g_f² w_e/w_r)^¼ and 2ζω = √(2ω² + g_f² w_ė/w_r):
the bandwidth grows as √|g_f|, and g_f as the dynamic pressure — at 50 km (g_f ≈ 3 rad/s²/m) the
defaults give ω ≈ 12 rad/s, at the command's 200 kPa (g_f ≈ 53) ω ≈ 50 rad/s, the paper's. A
fixed weight on the mass offset is what makes the law lower its bandwidth where the mass has
little authority (the TLC keeps ω = 50 rad/s everywhere; its TVB variant schedules ω on q by
rule, this one by the cost).

Stateless: a sampled flight computer may run it (``controller.rate_hz``).
"""

from __future__ import annotations

import dataclasses

import jax.numpy as jnp

from marv_jax.model import autopilot, tlc
from marv_jax.numerics.tree import pytree_dataclass


@pytree_dataclass
class LQRGains:
    """The cost's weights (YAML ``controller.gains.NAME``): ``w_error`` on e² (1/rad²),
    ``w_rate`` on ė² (s²/rad²), ``w_mass`` on δr² (1/m²). Only their ratios matter."""

    w_error: float = 2225.0
    w_rate: float = 0.5
    w_mass: float = 1.0


def lqr_gains(g_f, w_error, w_rate, w_mass):
    """(k_e, k_ė): the LQR gains of ë = g_f δr for the weights (module docstring), m/rad and
    m/(rad/s); element-wise, any g_f ≠ 0 (rad/s² per m)."""
    b = jnp.abs(g_f)
    sgn = jnp.where(g_f >= 0, 1.0, -1.0)
    k_e = jnp.sqrt(w_error / w_mass)
    k_rate = jnp.sqrt((w_rate + 2.0 * jnp.sqrt(w_error * w_mass) / b) / w_mass)
    return sgn * k_e, sgn * k_rate


@dataclasses.dataclass(frozen=True)
class ScheduledLQR:
    """The plug-in (marv_jax docs/autopilot.md): no state of its own; r_c = r̄ − k_e e − k_ė ė,
    m, with r̄ = (γ̄̈ − f_f)/g_f and (k_e, k_ė) from :func:`lqr_gains` at the reading's g_f."""

    n_states: int = 0
    Gains: type = LQRGains

    def init(self, gains: LQRGains, first: autopilot.FirstReading):
        return ()

    def step(self, gains: LQRGains, law: autopilot.LawInput):
        r = law.reading
        coupling, g_f = autopilot.roll_channel(law)
        g = tlc.safe_gain(g_f)
        f_f = tlc.roll_coupling(coupling, r.roll_rad, r.roll_rate_radps)
        nominal = (law.ref.gamma_ddot - f_f) / g
        e = r.roll_rad - law.ref.gamma
        e_dot = r.roll_rate_radps - law.ref.gamma_dot
        k_e, k_rate = lqr_gains(g, gains.w_error, gains.w_rate, gains.w_mass)
        return nominal - (k_e * e + k_rate * e_dot), jnp.zeros_like(law.state)
