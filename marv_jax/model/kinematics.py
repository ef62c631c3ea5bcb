"""Attitude kinematics: direction cosines and Euler-angle rates (model.md §1, paper eqs. 12, 16).

Euler angles ground→body in the order yaw ψ (about y), pitch ϑ (about the new z), roll γ (about
body x). The angle vector is always ordered ``euler = (pitch ϑ, yaw ψ, roll γ)``, rad.
"""

from __future__ import annotations

import jax.numpy as jnp

from marv_jax.numerics import trig


def dcm_ground_to_body(euler):
    """C_g^b = R_x(γ) R_z(ϑ) R_y(ψ) (docs/model.md §1); ``euler`` (3,) rad → (3, 3).

    A ground-axes vector v_g maps to body axes as v_b = C_g^b v_g; C_b^g is its transpose.
    """
    sth, cth = trig.sincos(euler[0])
    sps, cps = trig.sincos(euler[1])
    sga, cga = trig.sincos(euler[2])
    return jnp.array([
        [cth * cps, sth, -cth * sps],
        [-cga * sth * cps + sga * sps, cga * cth, cga * sth * sps + sga * cps],
        [sga * sth * cps + cga * sps, -sga * cth, -sga * sth * sps + cga * cps],
    ])


def body_rates_from_euler_rates(euler, euler_dot):
    """Paper eq. (12): ω_b from (ϑ̇, ψ̇, γ̇); both (3,) in the order (pitch, yaw, roll), rad/s."""
    sth, cth = trig.sincos(euler[0])
    sga, cga = trig.sincos(euler[2])
    th_d, ps_d, ga_d = euler_dot[0], euler_dot[1], euler_dot[2]
    return jnp.stack([
        ga_d + ps_d * sth,
        ps_d * cth * cga + th_d * sga,
        th_d * cga - ps_d * cth * sga,
    ])


def euler_rates(euler, omega_b):
    """Paper eq. (16), the inverse of eq. (12): (ϑ̇, ψ̇, γ̇) from ω_b, rad/s, shape (3,).

    γ̇ = ω_x − tan ϑ (ω_y cos γ − ω_z sin γ), ϑ̇ = ω_y sin γ + ω_z cos γ,
    ψ̇ = (ω_y cos γ − ω_z sin γ)/cos ϑ. Singular at ϑ = ±90° (the caller flags it).
    """
    sth, cth = trig.sincos(euler[0])
    sga, cga = trig.sincos(euler[2])
    tan_th = sth / cth
    lateral = omega_b[1] * cga - omega_b[2] * sga
    return jnp.stack([
        omega_b[1] * sga + omega_b[2] * cga,
        lateral / cth,
        omega_b[0] - tan_th * lateral,
    ])


def attitude_for_trim(alpha_rad, roll_rad, flight_path_rad, heading_rad, beta_rad=None):
    """Euler angles (pitch, yaw, roll) that put the velocity at angle of attack α and sideslip
    β (0 when ``beta_rad`` is None).

    The velocity direction is v̂_g = (cos θ cos χ, sin θ, −cos θ sin χ) (θ flight path, χ the
    heading, a yaw-like angle). Solving C_g^b v̂_g = (cos α cos β, −sin α cos β, sin β) (the
    air-data angles of docs/model.md §1) for ϑ, ψ at the given γ in closed form: the yaw rotation
    sets the z component, the pitch rotation the x–y angle.
    """
    # Body-fixed target, rotated back through the roll: u = R_x(−γ) (cos α, −sin α, 0).
    if beta_rad is None:
        u_z = -jnp.sin(alpha_rad) * jnp.sin(roll_rad)
        u_y = -jnp.sin(alpha_rad) * jnp.cos(roll_rad)
        u_x = jnp.cos(alpha_rad)
    else:
        b_x = jnp.cos(alpha_rad) * jnp.cos(beta_rad)
        b_y = -jnp.sin(alpha_rad) * jnp.cos(beta_rad)
        b_z = jnp.sin(beta_rad)
        sg, cg = jnp.sin(roll_rad), jnp.cos(roll_rad)
        u_x, u_y, u_z = b_x, cg * b_y - sg * b_z, sg * b_y + cg * b_z
    cth, sth = jnp.cos(flight_path_rad), jnp.sin(flight_path_rad)
    ratio = u_z / cth
    # No attitude exists when |sin α sin γ| > cos θ (near-vertical flight): NaN, so that the run
    # ends at once with status "nonfinite" rather than starting at a wrong α.
    yaw_rel = jnp.where(jnp.abs(ratio) <= 1.0, jnp.arcsin(jnp.clip(ratio, -1.0, 1.0)), jnp.nan)
    a = jnp.cos(yaw_rel) * cth
    pitch = jnp.arctan2(sth, a) - jnp.arctan2(u_y, u_x)
    return jnp.stack([pitch, heading_rad + yaw_rel, roll_rad])
