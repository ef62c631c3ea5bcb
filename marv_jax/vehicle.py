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

import math

from marv_jax.tree import pytree_dataclass, static_field

_CONE_BASE_RADIUS_M = 0.60


@pytree_dataclass
class Vehicle:
    """Mass properties and reference geometry (docs/model.md §5, §6a, §9). All scalars.

    The shell's inertia tensor about O is (docs/model.md §6a, ``dynamics.shell_inertia``)

        J = [[J_x, −J_xy, −J_xz], [−J_xy, J_y, −J_yz], [−J_xz, −J_yz, J_z]]

    with the products of inertia J_xy = ∫ x y dm, J_xz = ∫ x z dm, J_yz = ∫ y z dm (J_xy > 0
    when more of the shell's mass lies where x y > 0, and so on). J must be positive definite;
    nothing here checks it.

    O is the shell's centre of mass; the aerodynamic moment coefficients (eq. 14) are referenced
    to the geometric (symmetry) axis at the axial station of O. ``cm_y_m``, ``cm_z_m`` place O
    off that axis: the axis point is at −c from O, c = (0, c_y, c_z) in body axes, and the
    moment about O gains −c × F_b (``dynamics.rotational_rhs``).
    """

    mass_kg: float = 900.0  # shell mass M
    moving_mass_kg: float = 100.0  # moving mass m
    inertia_x_kgm2: float = 150.0  # J_x of the shell about O
    inertia_y_kgm2: float = 600.0
    inertia_z_kgm2: float = 600.0
    moving_mass_inertia_kgm2: float = 0.0  # J_m0 (isotropic) of the mass about its own centre
    length_m: float = 3.4  # reference length L
    ref_area_m2: float = math.pi * _CONE_BASE_RADIUS_M**2  # reference area S
    track_x_m: float = 0.0  # fixed axial offset l of the mass track
    # Hardware non-idealities (docs/model.md §6a); 0 = the ideal shell, bitwise the old model.
    inertia_xy_kgm2: float = 0.0  # J_xy = ∫ x y dm of the shell about O (enters J as −J_xy)
    inertia_xz_kgm2: float = 0.0  # J_xz = ∫ x z dm
    inertia_yz_kgm2: float = 0.0  # J_yz = ∫ y z dm
    cm_y_m: float = 0.0  # c_y: the shell's centre of mass O off the geometric axis, body y
    cm_z_m: float = 0.0  # c_z: ... body z


@pytree_dataclass
class Aero:
    """Aerodynamic coefficients of paper eqs. (11) and (14); angles in rad, rates normalised."""

    cx0: float = 0.08
    cx_alpha2: float = 0.91  # per rad²
    cx_beta2: float = 0.91  # per rad²
    cy0: float = 0.0
    cy_alpha: float = 1.94  # per rad
    cz0: float = 0.0
    cz_beta: float = -1.94  # per rad
    mx0: float = 0.0
    mx_beta: float = -0.01
    mx_wx: float = -0.01  # per unit ω̄_x = ω_x L / V
    mx_wy: float = 0.0
    my_beta: float = -0.078
    my_wy: float = -0.12
    my_betadot: float = 0.0
    mz0: float = 0.006807
    mz_alpha: float = -0.078
    mz_wz: float = -0.12
    mz_alphadot: float = 0.0


@pytree_dataclass
class Actuator:
    """Moving-mass position servo of docs/model.md §6 (one servo per moving axis, same parameters).

    ``ideal`` (static) replaces the servo by r ≡ r_c with no limits and no mass-motion reaction
    terms (Ṗ = P̈ = 0): what the paper's controller does when authority is unlimited.
    ``smooth`` (static) replaces both clips by a C^∞ soft clip (corner width 1 % of the limit):
    the differentiable surrogate that the worst-case search climbs (``marv worst-case``).
    Under ``smooth`` the dead zone uses the same soft clip and the quantiser passes the gradient
    straight through (docs/model.md §6a); friction is smooth (tanh) in both modes.
    Stability of the friction term under RK4: dt·(2ζ_aω_a + friction/friction_speed) < 2.78
    (``actuator.friction_stiffness_problem``).
    """

    omega_a: float = 300.0  # rad/s
    zeta_a: float = 0.7
    rate_max_mps: float = 2.0
    r_max_m: float = 0.5  # command limit
    r_stop_m: float = 0.55  # physical stroke: past it a run gets a status
    # Hardware non-idealities (docs/model.md §6a, ``actuator.servo_accel_mps2``); 0 = ideal, and
    # at 0 each leaves the servo's output bitwise unchanged.
    friction_mps2: float = 0.0  # Coulomb friction deceleration of the mass f_c, m/s²
    friction_speed_mps: float = 0.005  # v_s of the smooth sign tanh(ṙ/v_s), m/s
    deadband_m: float = 0.0  # total width of the position-error dead zone (play), m
    quantum_m: float = 0.0  # resolution of the servo's position feedback, m
    ideal: bool = static_field(False)
    smooth: bool = static_field(False)


def reduced_mass_kg(v: Vehicle):
    """µ = mM/(M+m) (docs/model.md §5), kg."""
    return v.mass_kg * v.moving_mass_kg / (v.mass_kg + v.moving_mass_kg)


def mass_ratio(v: Vehicle):
    """ε = m/(M+m) (docs/model.md §5), dimensionless."""
    return v.moving_mass_kg / (v.mass_kg + v.moving_mass_kg)


def trim_alpha_rad(a: Aero):
    """α_trim solving m_z0 + m_z^α α = 0 (docs/model.md §4), rad."""
    return -a.mz0 / a.mz_alpha
