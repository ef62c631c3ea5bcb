"""Two-body dynamics of the shell and the moving mass (paper eqs. 10, 13 corrected; model.md §5).

All vectors are in body axes unless the name ends in ``_g``. ``P`` is the mass's position
relative to O, Ṗ and P̈ its derivatives relative to the body.
"""

from __future__ import annotations

import jax.numpy as jnp

from marv_jax.model.types import Vehicle
from marv_jax.model.vehicle import mass_ratio, reduced_mass_kg
from marv_jax.numerics.tree import pytree_dataclass


@pytree_dataclass
class State:
    """Continuous state of one vehicle (docs/model.md §2); SI units, body axes for body quantities.

    pos_g_m (3,): position of O in ground axes (x down-range, y up, z cross-range).
    vel_g_mps (3,): velocity of O in ground axes.
    euler_rad (3,): (pitch ϑ, yaw ψ, roll γ).
    omega_radps (3,): body rates ω_b.
    mass_pos_m (2,): moving-mass position (q along body y, r along body z).
    mass_vel_mps (2,): their rates relative to the body.
    ctrl (4,): controller filter states (prefilter γ, γ̇; the two pseudo-differentiators).
    turb (5,) or (0,): the unit-σ Dryden filter states (docs/model.md §3d; empty when the
        turbulence is off).
    gust_dist_m () or (0,): distance flown through the air since the gust's onset (§3c; empty
        when there is no gust).
    sensor_lag (10,) or (0,): the sensors' first-order lag states in channel order (§7a,
        ``sensors.py``; empty when the sensor model is off).
    (The INS's error states are the flight software's, stepped once a step in the discrete
    carry: simulate.Discrete, docs/model.md §7d.)
    """

    pos_g_m: jnp.ndarray
    vel_g_mps: jnp.ndarray
    euler_rad: jnp.ndarray
    omega_radps: jnp.ndarray
    mass_pos_m: jnp.ndarray
    mass_vel_mps: jnp.ndarray
    ctrl: jnp.ndarray
    turb: jnp.ndarray
    gust_dist_m: jnp.ndarray
    sensor_lag: jnp.ndarray


def mass_position_body(v: Vehicle, mass_pos_m):
    """P_b = (l, q, r), m, shape (3,) (docs/model.md §2)."""
    return jnp.concatenate([jnp.reshape(v.track_x_m, (1,)) * jnp.ones_like(mass_pos_m[:1]),
                            mass_pos_m])


def lift_to_3(yz):
    """(q̇, ṙ) → (0, q̇, ṙ): the track is fixed along x."""
    return jnp.concatenate([jnp.zeros_like(yz[:1]), yz])


def hat_inertia(P):
    """Ĵ(P) = |P|² I − P Pᵀ, m², shape (3, 3) (docs/model.md §5)."""
    return jnp.dot(P, P) * jnp.eye(3, dtype=P.dtype) - jnp.outer(P, P)


def shell_inertia(v: Vehicle):
    """J + J_m0 I: the shell's full inertia tensor about O plus the mass's own (non-rotating,
    isotropic) inertia, kg·m², shape (3, 3) (docs/model.md §5, §6a):

        J = [[J_x, −J_xy, −J_xz], [−J_xy, J_y, −J_yz], [−J_xz, −J_yz, J_z]],  J_xy = ∫ x y dm, …

    Built as diag(J_x, J_y, J_z) + J_m0 I minus the symmetric matrix of the products, so that
    with the products 0 every entry is bitwise the diagonal tensor's (d − 0 = d, 0 − 0 = +0).
    Nothing downstream assumes a diagonal: eq. (13) is solved with the full J_s
    (``solve_sym3``), and H_C and the energy use J_s as a matrix.
    """
    jxy, jxz, jyz = v.inertia_xy_kgm2, v.inertia_xz_kgm2, v.inertia_yz_kgm2
    zero = jnp.zeros_like(jxy)
    products = jnp.stack([jnp.stack([zero, jxy, jxz]), jnp.stack([jxy, zero, jyz]),
                          jnp.stack([jxz, jyz, zero])])
    return jnp.diag(jnp.stack([v.inertia_x_kgm2, v.inertia_y_kgm2, v.inertia_z_kgm2])
                    + v.moving_mass_inertia_kgm2) - products


def system_inertia(v: Vehicle, P):
    """J_s = J + µ Ĵ(P), kg·m², shape (3, 3) (docs/model.md §5)."""
    return shell_inertia(v) + reduced_mass_kg(v) * hat_inertia(P)


def solve_sym3(A, b):
    """Solve the 3×3 system A x = b by the adjugate (cheaper than LU for one small solve)."""
    c00 = A[1, 1] * A[2, 2] - A[1, 2] * A[2, 1]
    c01 = A[1, 2] * A[2, 0] - A[1, 0] * A[2, 2]
    c02 = A[1, 0] * A[2, 1] - A[1, 1] * A[2, 0]
    c10 = A[0, 2] * A[2, 1] - A[0, 1] * A[2, 2]
    c11 = A[0, 0] * A[2, 2] - A[0, 2] * A[2, 0]
    c12 = A[0, 1] * A[2, 0] - A[0, 0] * A[2, 1]
    c20 = A[0, 1] * A[1, 2] - A[0, 2] * A[1, 1]
    c21 = A[0, 2] * A[1, 0] - A[0, 0] * A[1, 2]
    c22 = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    det = A[0, 0] * c00 + A[0, 1] * c01 + A[0, 2] * c02
    adj = jnp.array([[c00, c10, c20], [c01, c11, c21], [c02, c12, c22]])
    return adj @ b / det


def cm_offset_body(v: Vehicle):
    """c = (0, c_y, c_z): O, the shell's centre of mass, relative to the geometric axis, m."""
    return jnp.stack([jnp.zeros_like(v.cm_y_m), v.cm_y_m, v.cm_z_m])


def cm_moment_body(v: Vehicle, F_b):
    """c × F_b, N·m, shape (3,): what the offset c of the shell's centre of mass from the
    geometric axis takes away from the aerodynamic moment about O (docs/model.md §6a):

        M_O = M_b − c × F_b,   roll: M_O,x = M_b,x + c_z F_y,b − c_y F_z,b

    *Derivation.* M_b of eq. (14) is the moment about the point A of the geometric axis at O's
    axial station (the coefficients' reference point), and A = O − c. Moving a force system's
    moment from A to O adds (A − O) × F_b = (−c) × F_b. Written out, with
    c × F_b = (c_y F_z − c_z F_y, c_z F_x, −c_y F_x):

        M_O = M_b + (c_z F_y,b − c_y F_z,b,  −c_z F_x,b,  c_y F_x,b)

    With lift (F_y,b > 0) an offset c_z > 0 gives a positive roll trim torque c_z F_y,b, the
    same sign as the mass at +r (ε r F_y,b, §5): both move the system's centre of mass off the
    axis along +z. The axial force F_x,b (drag, < 0) adds the small moments c_y F_x,b in pitch
    (about z) and −c_z F_x,b in yaw (about y). The rest of eq. (13) is unchanged: the internal
    force between the shell and the mass still acts at P, and gravity at the centres of mass
    (O and P).

    Bitwise: with c = 0, c × F_b is a vector of signed zeros, and ``rotational_rhs`` subtracts
    it after all the other terms, so its output is exactly the one without the offset (up to
    the sign of a component that is exactly 0, which the solve of eq. 13 cannot tell apart).
    """
    return jnp.cross(cm_offset_body(v), F_b)


def rotational_rhs(v: Vehicle, omega, P, P_dot, P_ddot, M_b, F_b):
    """Right-hand side of paper eq. (13), corrected (docs/model.md §5, §6a), N·m, shape (3,):

    M_O − (m/(M+m)) P × F_b − µ P × P̈ − 2µ P × (ω × Ṗ) − ω × (J_s ω),  M_O = M_b − c × F_b.

    M_b is the aerodynamic moment of eq. (14) about the geometric axis; M_O moves it to O, the
    shell's centre of mass, offset by c = (0, c_y, c_z) from the axis (``cm_moment_body``).
    The derivation of §5 takes moments about O of the forces on the shell; only the aerodynamic
    moment's reference point changes with c. Both the plant and the controller's
    nominal model (``tlc.nominal_roll_model``) call this with their own vehicle, so each sees
    its own c.
    """
    mu = reduced_mass_kg(v)
    J_s = system_inertia(v, P)
    # −c × F_b is subtracted last, not folded into M_b: with c = 0 the sum of the §5 terms is
    # then computed by exactly the same operations as without the offset (XLA may contract a
    # product and the following subtraction into one FMA; an exact "M_b − 0" in front would
    # change which ones), and subtracting ±0 from it is exact.
    return (M_b - mass_ratio(v) * jnp.cross(P, F_b) - mu * jnp.cross(P, P_ddot)
            - 2.0 * mu * jnp.cross(P, jnp.cross(omega, P_dot)) - jnp.cross(omega, J_s @ omega)
            - cm_moment_body(v, F_b))


def angular_acceleration(v: Vehicle, omega, P, P_dot, P_ddot, M_b, F_b):
    """ω̇ solving J_s ω̇ = rotational_rhs (paper eq. 13, docs/model.md §5), rad/s², shape (3,)."""
    return solve_sym3(system_inertia(v, P),
                      rotational_rhs(v, omega, P, P_dot, P_ddot, M_b, F_b))


def relative_acceleration_body(omega, omega_dot, P, P_dot, P_ddot):
    """ω̇×P + ω×(ω×P) + 2ω×Ṗ + P̈: the mass's acceleration relative to O, body axes, m/s²."""
    return (jnp.cross(omega_dot, P) + jnp.cross(omega, jnp.cross(omega, P))
            + 2.0 * jnp.cross(omega, P_dot) + P_ddot)


def translational_acceleration(v: Vehicle, C_bg, omega, omega_dot, P, P_dot, P_ddot, F_g, G_g):
    """v̇_g of O from paper eq. (10), m/s², ground axes, shape (3,):

    (M+m) v̇_g = F_g + G_g − m C_b^g [ω̇×P + ω×(ω×P) + 2ω×Ṗ + P̈].
    """
    total = v.mass_kg + v.moving_mass_kg
    rel = relative_acceleration_body(omega, omega_dot, P, P_dot, P_ddot)
    return (F_g + G_g - v.moving_mass_kg * (C_bg @ rel)) / total


# --- Invariants (model.md §5): used by the tests, cheap enough to log -----------------------------

def angular_momentum_cm_body(v: Vehicle, omega, P, P_dot):
    """H_C = J ω + µ Ĵ(P) ω + µ P × Ṗ about the system centre of mass, body axes, kg·m²/s."""
    return system_inertia(v, P) @ omega + reduced_mass_kg(v) * jnp.cross(P, P_dot)


def system_cm_ground(v: Vehicle, pos_g, C_bg, P):
    """r_C = r_g + (m/(M+m)) C_b^g P, ground axes, m."""
    return pos_g + mass_ratio(v) * (C_bg @ P)


def rotational_energy(v: Vehicle, omega, P):
    """½ ωᵀ J_s ω (mass locked), J."""
    return 0.5 * omega @ (system_inertia(v, P) @ omega)
