"""Moving-mass position servo with position and rate limits (docs/model.md §6), its hardware
non-idealities: Coulomb friction, a dead zone (play) and a quantised position feedback (§6a), and
its drive's force and power limits (§6b)."""

from __future__ import annotations

import jax
import jax.numpy as jnp

from marv_jax.model.types import Actuator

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


def sensed_position_m(a: Actuator, r_m, hardware: bool = True):
    """The servo's position feedback r_q = Δq·round(r/Δq), Δq = ``quantum_m`` (docs/model.md §6a).

    Δq = 0 (the default) is an ideal sensor: r_q is r itself, bitwise (a ``where``, not a
    division by zero). ``hardware`` (static) False: r itself, nothing computed (the scenario
    has every hardware term at 0 and undispersed: ``Environment.servo_hardware``). Under
    ``smooth`` the reading is the same staircase but its derivative is passed straight through
    (dr_q/dr = 1 instead of the staircase's 0 almost everywhere), so that the surrogate's
    gradient still sees the position loop; the staircase itself is not smoothed.
    """
    if not hardware:
        return r_m
    q = a.quantum_m
    on = q > 0
    q_safe = jnp.where(on, q, 1.0)  # no 0/0 in the unselected branch (NaN-free gradients)
    stair = q_safe * jnp.round(r_m / q_safe)
    if a.smooth:
        stair = r_m + jax.lax.stop_gradient(stair - r_m)
    return jnp.where(on, stair, r_m)


def dead_zone_m(a: Actuator, e_m, hardware: bool = True):
    """The servo's position error through a dead zone of total width b = ``deadband_m``
    (docs/model.md §6a): e → sign(e)·max(|e| − b/2, 0), m.

    A memoryless dead-zone stand-in for backlash (play between the drive and the mass): the
    servo does not act on errors smaller than b/2. It is not a hysteresis model: the output does
    not depend on the direction from which the error arrived, and the mass is not free to
    wander inside the play. b = 0 (the default) leaves e bitwise unchanged (a ``where``). Under
    ``smooth`` the dead zone is e − soft_clip(e, b/2), C^∞ with corners 1 % of b/2 wide.
    ``hardware`` (static) False: e itself, nothing computed.
    """
    if not hardware:
        return e_m
    b = a.deadband_m
    on = b > 0
    half = jnp.where(on, 0.5 * b, 1.0)  # a soft clip of limit 0 would divide by 0
    if a.smooth:
        zone = e_m - soft_clip(e_m, half)
    else:
        zone = jnp.sign(e_m) * jnp.maximum(jnp.abs(e_m) - half, 0.0)
    return jnp.where(on, zone, e_m)


def friction_accel_mps2(a: Actuator, r_dot_mps):
    """The Coulomb friction deceleration f_c·tanh(ṙ/v_s) of the mass (docs/model.md §6a), m/s²,
    f_c = ``friction_mps2``, v_s = ``friction_speed_mps``.

    A smooth sign, because RK4 at dt = 1 ms integrates it: a true sign(ṙ) would switch inside
    the steps and make the mass chatter around ṙ = 0. The price is that this is regularised
    Coulomb friction without stiction: below v_s it acts as a viscous damper f_c/v_s, and a mass
    pushed by less than f_c still creeps. f_c = 0 (the default) gives 0·tanh(…) = ±0, and
    x − (±0) = x: the servo's acceleration is bitwise unchanged.

    *Stiffness.* Near ṙ = 0 the servo's acceleration has ∂r̈/∂ṙ = −(2ζ_aω_a + f_c/v_s) (the
    tanh's slope is at most 1/v_s). RK4 is stable only for dt·(2ζ_aω_a + f_c/v_s) < 2.785
    (``RK4_REAL_STABILITY_LIMIT``; past it a coasting mass never comes to rest: the step factor
    exceeds 1), and it is accurate (a 2 % error per step in the decay) only for a product ≲ 1.
    Keep f_c/v_s well below 2.8/dt: with the default servo (2ζ_aω_a = 420 /s) at dt = 1 ms and
    v_s = 5 mm/s, f_c < 11.8 m/s² (``friction_stiffness_problem``).
    """
    return a.friction_mps2 * jnp.tanh(r_dot_mps / a.friction_speed_mps)


def servo_rate_demand_mps(a: Actuator, r_cmd_m, r_m, hardware: bool = True):
    """The servo's unlimited rate demand ω_a/(2ζ_a)·dz(clip(r_c) − r_q), m/s: r_q the quantised
    position feedback (``sensed_position_m``), dz the dead zone (``dead_zone_m``). With both
    non-idealities at 0 this is ω_a/(2ζ_a)(clip(r_c) − r), bitwise; ``hardware`` (static)
    False computes that directly."""
    error = limited_command_m(a, r_cmd_m) - sensed_position_m(a, r_m, hardware)
    return a.omega_a / (2.0 * a.zeta_a) * dead_zone_m(a, error, hardware)


def drive_accel_limit_mps2(a: Actuator, mass_kg, r_dot_mps):
    """The largest acceleration the drive can give the mass, min(F_max/m, P_max/(m|ṙ|)), m/s²
    (docs/model.md §6b), element-wise; m = ``mass_kg`` (vehicle.moving_mass_kg).

    +∞ where neither limit binds: both at +∞ (the defaults), or ṙ = 0 with F_max = +∞ (the
    power bound P_max/(m|ṙ|) is +∞ at rest). Each bound is a ``where`` whose unselected branch
    divides finite numbers only, so there is no 0/0 and no ∞·0 in a gradient.
    """
    def bound(limit, per):
        on = jnp.isfinite(limit) & (per > 0)
        return jnp.where(on, jnp.where(on, limit, 1.0) / jnp.where(on, per, 1.0), jnp.inf)

    return jnp.minimum(bound(a.force_max_n, mass_kg),
                       bound(a.power_max_w, mass_kg * jnp.abs(r_dot_mps)))


def _clip_to(a: Actuator, x, limit):
    """clip(x, ±limit) for a limit that may be +∞. The hard clip is exact there (x itself);
    the soft clip of a +∞ limit would be NaN (its corner ∞ wide), so x is selected instead."""
    if not a.smooth:
        return jnp.clip(x, -limit, limit)
    finite = jnp.isfinite(limit)
    return jnp.where(finite, soft_clip(x, jnp.where(finite, limit, 1.0)), x)


def drive_accel_mps2(a: Actuator, r_cmd_m, r_m, r_dot_mps, mass_kg, hardware: bool = True):
    """The drive's acceleration of the mass a_d = clip(a_s, ±min(F_max/m, P_max/(m|ṙ|))), m/s²
    (docs/model.md §6b): a_s = 2ζ_aω_a [clip(ω_a/(2ζ_a) dz(clip(r_c) − r_q), ±ṙ_max) − ṙ] the
    servo's demand (§6, §6a), m = ``mass_kg``. Its force is F = m a_d and its power F ṙ; the
    mass's acceleration is r̈ = a_d − f_c tanh(ṙ/v_s) (``servo_accel_mps2``). Element-wise.
    ``hardware``: as for ``servo_rate_demand_mps``."""
    rate = _clip(a, servo_rate_demand_mps(a, r_cmd_m, r_m, hardware), a.rate_max_mps)
    demand = 2.0 * a.zeta_a * a.omega_a * (rate - r_dot_mps)
    return _clip_to(a, demand, drive_accel_limit_mps2(a, mass_kg, r_dot_mps))


def drive_limit_excess(a: Actuator, r_cmd_m, r_m, r_dot_mps, mass_kg, hardware: bool = True):
    """|a_s| / min(F_max/m, P_max/(m|ṙ|)) − 1 (dimensionless, ≥ −1; −1 where neither bound
    binds): positive where the servo's demand a_s exceeds the drive's bound (force or power,
    §6b). Element-wise. A ratio, not a difference, so that it stays finite where the bound is
    +∞ (the power bound at rest), as the time at the limit's interpolation needs
    (``metrics.time_above_s``)."""
    rate = jnp.clip(servo_rate_demand_mps(a, r_cmd_m, r_m, hardware), -a.rate_max_mps,
                    a.rate_max_mps)
    demand = 2.0 * a.zeta_a * a.omega_a * (rate - r_dot_mps)
    return jnp.abs(demand) / drive_accel_limit_mps2(a, mass_kg, r_dot_mps) - 1.0


def at_drive_limit(a: Actuator, r_cmd_m, r_m, r_dot_mps, mass_kg, hardware: bool = True):
    """True where the servo's demand a_s exceeds the drive's bound (force or power, §6b)."""
    return drive_limit_excess(a, r_cmd_m, r_m, r_dot_mps, mass_kg, hardware) > 0.0


def servo_accel_mps2(a: Actuator, r_cmd_m, r_m, r_dot_mps, mass_kg=None, hardware: bool = True):
    """r̈ = 2ζ_aω_a [clip(ω_a/(2ζ_a) dz(clip(r_c, ±r_max) − r_q), ±ṙ_max) − ṙ] − f_c tanh(ṙ/v_s)
    (docs/model.md §6, §6a), m/s²; with ``mass_kg`` (m, kg: vehicle.moving_mass_kg) the drive's
    part is clipped to its force and power limits first, r̈ = a_d − f_c tanh(ṙ/v_s)
    (``drive_accel_mps2``, §6b). Without ``mass_kg`` the drive is unlimited (the servo of §6a).

    Element-wise, so one call serves both moving axes (y, z). With the hardware terms at their
    defaults (r_q = r, no dead zone, f_c = 0, and no ``mass_kg``) it is bitwise the ideal servo
    of §6, which equals the linear servo r̈ = ω_a²(r_c − r) − 2ζ_aω_aṙ whenever neither limit is
    active. The rate feedback ṙ is exact (only the position is quantised).

    ``hardware`` (static) False: the scenario has the three hardware terms at 0 and undispersed
    (``Environment.servo_hardware``), and the servo of §6 is computed without them: the same
    numbers (each term at 0 leaves its operand bitwise unchanged), fewer operations.
    """
    if mass_kg is not None:
        drive = drive_accel_mps2(a, r_cmd_m, r_m, r_dot_mps, mass_kg, hardware)
        return drive - friction_accel_mps2(a, r_dot_mps) if hardware else drive
    rate = _clip(a, servo_rate_demand_mps(a, r_cmd_m, r_m, hardware), a.rate_max_mps)
    gain = 2.0 * a.zeta_a * a.omega_a
    if not hardware:
        return gain * (rate - r_dot_mps)
    # The friction enters as an addition to the rate feedback, ṙ + f_c tanh(ṙ/v_s)/(2ζ_aω_a), so
    # that with f_c = 0 the operations on the servo's path are exactly the ideal servo's
    # (ṙ + (±0) = ṙ). A trailing "− 0" would be exact too, but XLA contracts products into the
    # neighbouring sums (FMA) differently around it, here and where P̈ is used.
    return gain * (rate - (r_dot_mps + friction_accel_mps2(a, r_dot_mps) / gain))


def position_limit_excess_m(a: Actuator, r_cmd_m):
    """|r_c| − r_max, m: positive where the command is clipped at ±r_max."""
    return jnp.abs(r_cmd_m) - a.r_max_m


def at_position_limit(a: Actuator, r_cmd_m):
    """True where the command is clipped at ±r_max (its excess > 0: exactly |r_c| > r_max, as
    x − y > 0 ⇔ x > y in IEEE arithmetic with subnormals)."""
    return position_limit_excess_m(a, r_cmd_m) > 0.0


def rate_limit_excess_mps(a: Actuator, r_cmd_m, r_m, hardware: bool = True):
    """|ṙ_d| − ṙ_max, m/s, ṙ_d the servo's rate demand (with the quantised feedback and the dead
    zone, as ``servo_accel_mps2`` uses it): positive where it is clipped at ±ṙ_max."""
    return jnp.abs(servo_rate_demand_mps(a, r_cmd_m, r_m, hardware)) - a.rate_max_mps


def at_rate_limit(a: Actuator, r_cmd_m, r_m, hardware: bool = True):
    """True where the servo's rate demand is clipped at ±ṙ_max (its excess > 0)."""
    return rate_limit_excess_mps(a, r_cmd_m, r_m, hardware) > 0.0
