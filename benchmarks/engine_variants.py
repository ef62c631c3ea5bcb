"""Copies of the engine's run and vector field with the speed-ups under study switched on.

Nothing in marv_jax is changed: ``run_variant`` is ``simulate.run``'s body calling
``integrate.integrate`` with its ``stage_unroll`` / ``unroll`` options, and ``vector_field_variant``
is ``simulate.vector_field`` (TLC / servo / aero-gravity-wind branch of the benchmark scenario)
with three optional rewrites, each a candidate change to the package:

* ``lookup``: the US76 layer search and the Table 1 interpolation by comparing against every
  breakpoint and selecting (``jnp.searchsorted(..., method="compare_all")`` and ``jnp.where``
  chains) instead of ``jnp.searchsorted``'s default binary-search while loop and gathers
  (atmosphere.us76, atmosphere.wind_speed_envelope_mps);
* ``matvec``: 3×3 matrix–vector products as three multiply-adds (``A[:, 0]*x[0] + …``) instead
  of ``A @ x``, which under ``vmap`` becomes a batched ``dot_general`` (kinematics / dynamics /
  simulate: C_g^b v, C_b^g F, J_s ω, adj(J_s) b);
* ``trig``: sin/cos of α and β from the air-velocity components (cos α cos β = v_x/V, …) instead
  of evaluating atan2/asin and then sin/cos of the angles (aero.air_data + velocity_to_body),
  for the plant and for the controller's nominal model: 8 of the 26 sin/cos per evaluation.

The variant agrees with the engine to round-off (checked in throughput.check_variants).
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from marv_jax.model import aero, atmosphere, dynamics, metrics, simulate, tlc
from marv_jax.model.command import final_value_rad, raw_command_rad
from marv_jax.model.kinematics import dcm_ground_to_body, euler_rates
from marv_jax.model.vehicle import mass_ratio, reduced_mass_kg
from marv_jax.numerics import integrate

_LAYER_BASE = np.asarray(atmosphere._LAYER_BASE_M)
_LAYER_LAPSE = np.asarray(atmosphere._LAYER_LAPSE_KPM)
_LAYER_T = np.asarray(atmosphere._LAYER_T_K)
_LAYER_P = np.asarray(atmosphere._LAYER_P_PA)


def _select(idx, table):
    out = jnp.full(jnp.shape(idx), table[0])
    for k in range(1, len(table)):
        out = jnp.where(idx == k, table[k], out)
    return out


def us76_lookup(alt_m):
    """atmosphere.us76 with the layer found by compare-all and the table read by selects."""
    h = jnp.asarray(alt_m)
    r0, r_air, g0 = atmosphere._R0_GEOPOTENTIAL_M, atmosphere._R_AIR, atmosphere.G0_MPS2
    hgp = r0 * h / (r0 + h)
    idx = jnp.clip(jnp.searchsorted(jnp.asarray(_LAYER_BASE), hgp, side="right",
                                    method="compare_all") - 1, 0, len(_LAYER_BASE) - 1)
    base, lapse = _select(idx, _LAYER_BASE), _select(idx, _LAYER_LAPSE)
    t_base, p_base = _select(idx, _LAYER_T), _select(idx, _LAYER_P)
    dh = hgp - base
    temp = t_base + lapse * dh
    isothermal = lapse == 0.0
    safe_lapse = jnp.where(isothermal, 1.0, lapse)
    log_ratio = jnp.where(isothermal, -g0 * dh / (r_air * t_base),
                          (-g0 / (r_air * safe_lapse)) * jnp.log(temp / t_base))
    pressure = p_base * jnp.exp(log_ratio)
    return pressure / (r_air * temp), temp, pressure, jnp.sqrt(atmosphere._GAMMA_AIR * r_air * temp)


def wind_envelope_lookup(alt_m):
    """jnp.interp of Table 1 with the interval found by compare-all and read by selects."""
    xp = np.asarray(atmosphere.WIND_TABLE_ALT_M)
    fp = np.asarray(atmosphere.WIND_TABLE_SPEED_MPS)
    i = jnp.clip(jnp.searchsorted(jnp.asarray(xp), alt_m, side="right", method="compare_all"),
                 1, len(xp) - 1)
    x0, x1 = _select(i - 1, xp), _select(i, xp)
    f0, f1 = _select(i - 1, fp), _select(i, fp)
    f = f0 + ((alt_m - x0) / (x1 - x0)) * (f1 - f0)
    f = jnp.where(alt_m < xp[0], fp[0], f)
    return jnp.where(alt_m > xp[-1], fp[-1], f)


def matvec(A, x):
    return A[:, 0] * x[0] + A[:, 1] * x[1] + A[:, 2] * x[2]


def _mv(flags):
    return matvec if flags["matvec"] else (lambda A, x: A @ x)


def air_data_trig(v_air_b, flags):
    """(speed, α, β, (sin α, cos α, sin β, cos β))."""
    speed, alpha, beta = aero.air_data(v_air_b)
    if not flags["trig"]:
        return speed, alpha, beta, (jnp.sin(alpha), jnp.cos(alpha), jnp.sin(beta), jnp.cos(beta))
    vx, vy, vz = v_air_b[0], v_air_b[1], v_air_b[2]
    vxy = jnp.sqrt(vx * vx + vy * vy)
    safe_xy = jnp.maximum(vxy, aero._MIN_SPEED_MPS)
    safe = jnp.maximum(speed, aero._MIN_SPEED_MPS)
    return speed, alpha, beta, (-vy / safe_xy, vx / safe_xy, vz / safe, vxy / safe)


def force_body(a, v, q_pa, alpha, beta, sc):
    sa, ca, sb, cb = sc
    f = aero.force_coefficients_velocity(a, alpha, beta)
    return q_pa * v.ref_area_m2 * jnp.stack([ca * cb * f[0] + sa * f[1] - ca * sb * f[2],
                                             -sa * cb * f[0] + ca * f[1] + sa * sb * f[2],
                                             sb * f[0] + cb * f[2]])


def solve3(A, b, flags):
    if not flags["matvec"]:
        return dynamics.solve_sym3(A, b)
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
    return jnp.stack([c00 * b[0] + c10 * b[1] + c20 * b[2], c01 * b[0] + c11 * b[1] + c21 * b[2],
                      c02 * b[0] + c12 * b[1] + c22 * b[2]]) / det


def angular_acceleration(v, omega, P, P_dot, P_ddot, M_b, F_b, flags):
    mu = reduced_mass_kg(v)
    J_s = dynamics.system_inertia(v, P)
    rhs = (M_b - mass_ratio(v) * jnp.cross(P, F_b) - mu * jnp.cross(P, P_ddot)
           - 2.0 * mu * jnp.cross(P, jnp.cross(omega, P_dot))
           - jnp.cross(omega, _mv(flags)(J_s, omega)))
    return solve3(J_s, rhs, flags)


def nominal_roll_model(model, euler, omega, vel_b_inertial, rho_std, P, P_dot, flags):
    v = model.vehicle
    speed, alpha, beta, sc = air_data_trig(vel_b_inertial, flags)
    q = aero.dynamic_pressure_pa(model.density_factor * rho_std, speed)
    F_b = force_body(model.aero, v, q, alpha, beta, sc)
    M_b = aero.aero_moment_body(model.aero, v, q, speed, alpha, beta, omega)
    omega_dot = angular_acceleration(v, omega, P, P_dot, jnp.zeros_like(P), M_b, F_b, flags)
    th_dot = euler_rates(euler, omega)[0]
    c = tlc.Coupling(euler[0], th_dot, omega[1], omega[2], omega_dot[1], omega_dot[2])
    return c, tlc.roll_effectiveness(v, F_b, P)


def vector_field_variant(p, x, t_s, d, *, lookup=False, matvec=False, trig=False):
    """simulate.vector_field (this scenario's static branch) with the rewrites of the docstring."""
    flags = dict(lookup=lookup, matvec=matvec, trig=trig)
    mv = _mv(flags)
    assert p.env.aerodynamics and p.env.gravity and p.env.wind and not p.env.unsteady_aero
    assert p.controller.kind == "tlc" and not p.actuator.ideal
    C_gb = dcm_ground_to_body(x.euler_rad)
    C_bg = C_gb.T
    alt = x.pos_g_m[1]
    rho_std, _, _, sound = (us76_lookup if lookup else atmosphere.us76)(alt)
    w_speed = (wind_envelope_lookup if lookup else atmosphere.wind_speed_envelope_mps)(alt)
    w = p.wind.scale * w_speed
    w_g = jnp.stack([w * jnp.cos(p.wind.azimuth_rad), jnp.zeros_like(w),
                     w * jnp.sin(p.wind.azimuth_rad)])
    g = atmosphere.gravity_mps2(alt)
    G_g = (p.vehicle.mass_kg + p.vehicle.moving_mass_kg) * g * jnp.array([0.0, -1.0, 0.0])
    v_air_b = mv(C_gb, x.vel_g_mps - w_g)
    speed, alpha, beta, sc = air_data_trig(v_air_b, flags)
    rho = atmosphere.density_kgpm3(p.atmosphere, rho_std)
    q_pa = aero.dynamic_pressure_pa(rho, speed)
    euler_dot = euler_rates(x.euler_rad, x.omega_radps)
    u_rad = raw_command_rad(p.command, t_s, d.t_cmd_s, p.initial.roll_rad)
    ref, d_ctrl = simulate.reference(p, x.ctrl, u_rad)
    # controller (simulate.controller_command_m, TLC branch)
    open_loop = simulate.open_loop_mass_command_m(p.mass_command, t_s)
    P_n = dynamics.mass_position_body(p.model.vehicle, x.mass_pos_m)
    P_dot_n = dynamics.lift_to_3(x.mass_vel_mps)
    coupling, g_f = nominal_roll_model(p.model, x.euler_rad, x.omega_radps, mv(C_gb, x.vel_g_mps),
                                       rho_std, P_n, P_dot_n, flags)
    r_c = tlc.tlc_command_m(p.controller, coupling, g_f, ref, x.euler_rad[2], euler_dot[2], t_s)
    r_cmd = jnp.stack([open_loop[0], r_c])
    P, P_dot, P_ddot, d_mass_pos, d_mass_vel = simulate.mass_motion(p, x, r_cmd)
    F_b = force_body(p.aero, p.vehicle, q_pa, alpha, beta, sc)
    M_b = aero.aero_moment_body(p.aero, p.vehicle, q_pa, speed, alpha, beta, x.omega_radps)
    omega_dot = angular_acceleration(p.vehicle, x.omega_radps, P, P_dot, P_ddot, M_b, F_b, flags)
    total = p.vehicle.mass_kg + p.vehicle.moving_mass_kg
    rel = dynamics.relative_acceleration_body(x.omega_radps, omega_dot, P, P_dot, P_ddot)
    vel_dot = (mv(C_bg, F_b) + G_g - p.vehicle.moving_mass_kg * mv(C_bg, rel)) / total
    dx = dynamics.State(pos_g_m=x.vel_g_mps, vel_g_mps=vel_dot, euler_rad=euler_dot,
                        omega_radps=omega_dot, mass_pos_m=d_mass_pos, mass_vel_mps=d_mass_vel,
                        ctrl=d_ctrl, turb=x.turb, gust_dist_m=x.gust_dist_m)  # both empty here
    signals = {
        "roll_rad": x.euler_rad[2], "roll_rate_radps": euler_dot[2], "roll_cmd_rad": u_rad,
        "roll_ref_rad": ref.gamma, "mass_cmd_z_m": r_cmd[1], "mass_z_m": P[2],
        "mass_vz_mps": P_dot[2],
        **simulate.limit_signals(p, r_cmd[1], P[2]),
        "alpha_rad": alpha, "beta_rad": beta, "q_pa": q_pa, "alt_m": alt, "speed_mps": speed,
        "mach": speed / sound,
    }
    return dx, signals


def run_variant(p, *, dtype=jnp.float64, stage_unroll: int = 1, unroll: int = 1,
                vector_field=None):
    """simulate.run (no history) with integrate's options and an optional vector field."""
    f = simulate.vector_field if vector_field is None else vector_field
    x0 = simulate.initial_state(p, dtype)
    d0 = simulate.initial_discrete(p, dtype)
    x_f, d_f, out_f, _ = integrate.integrate(f, simulate.post_step, p, x0, d0, dt=p.dt_s,
                                             n_steps=p.n_steps, unroll=unroll,
                                             stage_unroll=stage_unroll)
    t_end = p.n_steps * p.dt_s
    d_f = simulate.update_running(p, d_f, out_f, jnp.asarray(t_end, dtype))
    values, status = metrics.finalize(
        d_f.running, dt_s=p.dt_s, t_cmd_s=d_f.t_cmd_s, roll0_rad=p.initial.roll_rad,
        roll_final_rad=final_value_rad(p.command), status=d_f.status, status_t_s=d_f.status_t_s,
        t_end_s=t_end, closed_loop=p.controller.kind != "open_loop")
    return values, status, x_f


def variant_kernel(pl, batch: int, *, stage_unroll=1, unroll=1, lookup=False, matvec=False,
                   trig=False):
    """AOT-compiled jit(vmap(run_variant)) for a batch → (compiled, compile_s)."""
    import time

    vf = None
    if lookup or matvec or trig:
        vf = functools.partial(vector_field_variant, lookup=lookup, matvec=matvec, trig=trig)
    fn = functools.partial(run_variant, dtype=pl.dtype, stage_unroll=stage_unroll, unroll=unroll,
                           vector_field=vf)
    kernel = jax.jit(jax.vmap(fn, in_axes=(pl.in_axes,)))
    abstract = jax.tree_util.tree_map(
        lambda ax, leaf: jax.ShapeDtypeStruct((batch,) if ax == 0 else np.shape(leaf),
                                              np.asarray(leaf).dtype),
        pl.in_axes, pl.nominal, is_leaf=lambda x: x is None)
    t0 = time.perf_counter()
    compiled = kernel.lower(abstract).compile()
    return compiled, time.perf_counter() - t0
