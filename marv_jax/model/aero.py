"""Air data and aerodynamic forces and moments (paper eqs. 11 and 14, docs/model.md §1 and §4).

The coefficients are the analytic model's constants or, with ``aero.model: table``, the
table's interpolated at the flight's Mach, α and β (``aero_table``, docs/model.md §4a): each
function that takes ``mach`` ignores it for the analytic model."""

from __future__ import annotations

import jax.numpy as jnp

from marv_jax.model import aero_table
from marv_jax.model.types import Aero, AeroModel, Vehicle
from marv_jax.numerics import trig

_MIN_SPEED_MPS = 1e-6  # guards ω̄ = ωL/V and α̇, β̇ at rest (no aerodynamics then anyway)


def air_data(v_air_b):
    """Speed |v_a| (m/s), α = −atan2(v_a,y, v_a,x) and β = asin(v_a,z/|v_a|) (rad), model.md §1.

    β is computed as atan2(v_a,z, √(v_a,x² + v_a,y²)), the same angle (0 at rest), with the
    vectorised ``trig.atan2``.
    """
    vx, vy, vz = v_air_b[0], v_air_b[1], v_air_b[2]
    vxy2 = vx**2 + vy**2
    speed = jnp.sqrt(vxy2 + vz**2)
    alpha = -trig.atan2(vy, vx)
    beta = trig.atan2(vz, jnp.sqrt(vxy2))
    return speed, alpha, beta


def dynamic_pressure_pa(rho_kgpm3, speed_mps):
    """q = ½ ρ |v_a|² (docs/model.md §4), Pa."""
    return 0.5 * rho_kgpm3 * speed_mps**2


def _table(a: Aero, mach, alpha, beta) -> aero_table.Coefficients:
    if mach is None:
        raise ValueError("aero.model: table needs the Mach number of the flight condition")
    return aero_table.coefficients(a, mach, alpha, beta)


def force_coefficients_velocity(a: Aero, alpha, beta, mach=None):
    """Paper eq. (11) in velocity axes: (−(c_x0 + c_x^α α² + c_x^β² β²), c_y0 + c_y^α α,
    c_z0 + c_z^β β) — drag along −x_v, lift +y_v, side force +z_v; shape (3,). With the table
    model (−c_x, c_y, c_z) at (``mach``, α, β) (docs/model.md §4a)."""
    if a.model == AeroModel.TABLE:
        c = _table(a, mach, alpha, beta)
        return jnp.stack([-c.cx, c.cy, c.cz])
    return jnp.stack([
        -(a.cx0 + a.cx_alpha2 * alpha**2 + a.cx_beta2 * beta**2),
        a.cy0 + a.cy_alpha * alpha,
        a.cz0 + a.cz_beta * beta,
    ])


def velocity_to_body(alpha, beta, vec_v):
    """Rotate a velocity-axes vector to body axes (docs/model.md §1).

    Velocity axes in body components: x_v = (cα cβ, −sα cβ, sβ) (along v_a), y_v = (sα, cα, 0)
    (lift, in the plane of symmetry), z_v = x_v × y_v = (−cα sβ, sα sβ, cβ).
    """
    sa, ca = trig.sincos(alpha)
    sb, cb = trig.sincos(beta)
    return jnp.stack([
        ca * cb * vec_v[0] + sa * vec_v[1] - ca * sb * vec_v[2],
        -sa * cb * vec_v[0] + ca * vec_v[1] + sa * sb * vec_v[2],
        sb * vec_v[0] + cb * vec_v[2],
    ])


def aero_force_body(a: Aero, v: Vehicle, q_pa, alpha, beta, mach=None):
    """F_b = q S C_F(α, β) rotated to body axes (paper eq. 11), N, shape (3,); ``mach`` for
    the table model (docs/model.md §4a)."""
    return q_pa * v.ref_area_m2 * velocity_to_body(
        alpha, beta, force_coefficients_velocity(a, alpha, beta, mach))


def aero_moment_body(a: Aero, v: Vehicle, q_pa, speed_mps, alpha, beta, omega_b,
                     alpha_dot=0.0, beta_dot=0.0, mach=None):
    """M_b about the shell's centre of mass O (paper eq. 14), N·m, shape (3,).

    ω̄ = ωL/|v_a|, ᾱ̇ = α̇L/|v_a|, β̄̇ = β̇L/|v_a| (docs/model.md §4); with the table model
    each coefficient is the table's at (``mach``, α, β) (§4a).
    """
    ell = v.length_m
    k = ell / jnp.maximum(speed_mps, _MIN_SPEED_MPS)
    wbar = omega_b * k
    if a.model == AeroModel.TABLE:
        c = _table(a, mach, alpha, beta)
        return q_pa * v.ref_area_m2 * ell * jnp.stack([
            c.mx + c.mx_wx * wbar[0] + c.mx_wy * wbar[1],
            c.my + c.my_wy * wbar[1] + c.my_betadot * beta_dot * k,
            c.mz + c.mz_wz * wbar[2] + c.mz_alphadot * alpha_dot * k,
        ])
    coeff = jnp.stack([
        a.mx0 + a.mx_beta * beta + a.mx_wx * wbar[0] + a.mx_wy * wbar[1],
        a.my_beta * beta + a.my_wy * wbar[1] + a.my_betadot * beta_dot * k,
        a.mz0 + a.mz_alpha * alpha + a.mz_wz * wbar[2] + a.mz_alphadot * alpha_dot * k,
    ])
    return q_pa * v.ref_area_m2 * ell * coeff


def unsteady_moment_body(a: Aero, v: Vehicle, q_pa, speed_mps, alpha_dot, beta_dot,
                         mach=None, alpha=None, beta=None):
    """The α̇, β̇ part of paper eq. (14) alone, N·m, shape (3,) (docs/model.md §4); the table
    model's derivatives at (``mach``, ``alpha``, ``beta``) (§4a)."""
    ell = v.length_m
    k = ell / jnp.maximum(speed_mps, _MIN_SPEED_MPS)
    zero = jnp.zeros_like(q_pa)
    my_betadot, mz_alphadot = a.my_betadot, a.mz_alphadot
    if a.model == AeroModel.TABLE:
        c = _table(a, mach, alpha, beta)
        my_betadot, mz_alphadot = c.my_betadot, c.mz_alphadot
    return q_pa * v.ref_area_m2 * ell * jnp.stack(
        [zero, my_betadot * beta_dot * k, mz_alphadot * alpha_dot * k])


def air_data_rates(v_air_b, v_air_dot_b):
    """α̇, β̇ (rad/s) from the body-axes air velocity and its body-relative derivative."""
    vx, vy, vz = v_air_b[0], v_air_b[1], v_air_b[2]
    dx, dy, dz = v_air_dot_b[0], v_air_dot_b[1], v_air_dot_b[2]
    vxy2 = jnp.maximum(vx**2 + vy**2, _MIN_SPEED_MPS**2)
    alpha_dot = -(vx * dy - vy * dx) / vxy2
    v2 = jnp.maximum(vx**2 + vy**2 + vz**2, _MIN_SPEED_MPS**2)
    vdot = (vx * dx + vy * dy + vz * dz) / jnp.sqrt(v2)
    beta_dot = (dz * jnp.sqrt(v2) - vz * vdot) / (v2 * jnp.sqrt(vxy2 / v2))
    return alpha_dot, beta_dot
