"""The vehicle's parameters: shell and moving mass, aerodynamic coefficients, actuator.

The paper gives no vehicle data; the default vehicle is ours (model.md §9): a sharp 10° half-angle
cone sized to house ±0.5 m of lateral mass travel, with Newtonian-theory aerodynamics (closed
forms as in Grant & Braun, "Analytic Hypersonic Aerodynamics for Conceptual Design of Entry
Vehicles", AIAA 2010). Every number is a default that a scenario YAML can override or disperse.

| quantity | value | how it was chosen |
|---|---|---|
| length L (also the reference length) | 3.4 m | cone with base radius 0.6 m at 10° |
| base radius, reference area S | 0.60 m, πR² = 1.131 m² | must house ±0.5 m of travel |
| shell mass M | 900 kg | ballistic coefficient m/(C_D S) ≈ 10 t/m², typical of an RV |
| moving mass m | 100 kg | ε = m/(M+m) = 0.10, µ = mM/(M+m) = 90 kg |
| inertia about O: J_x, J_y = J_z | 150, 600 kg·m² | between solid-cone and thin-shell limits |
| c_x0, c_x^α (per rad²), c_x^β² | 0.08, 0.91, 0.91 | 2 sin²δ + friction/bluntness; 1 − 3 sin²δ |
| c_y^α, c_z^β (per rad) | 1.94, −1.94 | 2 cos²δ |
| c_y0, c_z0 | 0, 0 | |
| m_z^α, m_y^β (per rad, ref. S·L) | −0.078, −0.078 | static margin −m_z^α/c_y^α ≈ 4 % of L |
| m_z0 | +0.006807 | exactly 5° trim: α_trim = −m_z0/m_z^α |
| m_z^ω̄z, m_y^ω̄y | −0.12, −0.12 | Newtonian damping |
| m_x^ω̄x | −0.01 | Newtonian gives 0; a small friction value |
| m_x0, m_x^β, m_x^ω̄y | 0, −0.01, 0 | asymmetry terms, dispersed in campaigns |
| m_z^ᾱ̇, m_y^β̄̇ | 0, 0 | Newtonian gives 0 |
| mass track P_b = (l, q, r) | l = 0, q = 0 | paper §3 |
| actuator ω_a, ζ_a, ṙ_max, r_max, r_stop | 300 rad/s, 0.7, 2 m/s, 0.5 m, 0.55 m | model.md §6 |
| products of inertia J_xy, J_xz, J_yz; CM offset (c_y, c_z) | 0; 0 | model.md §6a: ideal shell |
| servo friction, v_s; deadband; quantum | 0, 5 mm/s; 0; 0 | model.md §6a: ideal servo |

With these values the short-period frequency is about 3.5 rad/s at 50 km, 15 rad/s at 30 km and
32 rad/s at 20 km with almost no aerodynamic damping; RK4 at dt = 1 ms is well inside its
stability limit for these, for the 50 rad/s loop and for the 300 rad/s servo.
"""

from __future__ import annotations

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import Aero, Vehicle


def reduced_mass_kg(v: Vehicle):
    """µ = mM/(M+m) (docs/model.md §5), kg."""
    return v.mass_kg * v.moving_mass_kg / (v.mass_kg + v.moving_mass_kg)


def mass_ratio(v: Vehicle):
    """ε = m/(M+m) (docs/model.md §5), dimensionless."""
    return v.moving_mass_kg / (v.mass_kg + v.moving_mass_kg)


def trim_alpha_rad(a: Aero):
    """α_trim solving m_z0 + m_z^α α = 0 (docs/model.md §4), rad."""
    return -a.mz0 / a.mz_alpha
