"""Trajectory-linearization roll autopilot and the fixed-gain PD baseline (paper §4, model.md §7).

Roll channel (paper eq. 18, corrected): γ̈ = f_f(γ, γ̇) + g_f r + d_s, with

    f_f = −ϑ̇ sec²ϑ (ω_y cos γ − ω_z sin γ)
          − tan ϑ (ω̇_y cos γ − ω_y γ̇ sin γ − ω̇_z sin γ − ω_z γ̇ cos γ),
    g_f = (m/(M+m)) F_y,b / J_s,xx.

The controller sees only its own nominal model (nominal aerodynamics and density) at the
measured flight condition; α, β and V come from the inertial velocity (it knows no wind).
"""

from __future__ import annotations

from typing import NamedTuple

import jax
import jax.numpy as jnp

from marv_jax.model import aero, dynamics
from marv_jax.model.kinematics import euler_rates

# The parameter types live in marv_jax.model.types.
from marv_jax.model.types import (
    AeroModel,
    Bandwidth,
    Controller,
    NominalModel,
    Vehicle,
)
from marv_jax.model.vehicle import mass_ratio, trim_alpha_rad
from marv_jax.numerics import trig

_MIN_GF = 1e-6  # rad/s² per m: |g_f| floor (no lift, no roll authority) — avoids 1/0


class Coupling(NamedTuple):
    """Measured quantities that f_f holds fixed (docs/model.md §7): ϑ, ϑ̇, ω_y, ω_z, ω̇_y, ω̇_z."""

    theta: jnp.ndarray
    theta_dot: jnp.ndarray
    wy: jnp.ndarray
    wz: jnp.ndarray
    wy_dot: jnp.ndarray
    wz_dot: jnp.ndarray


class Reference(NamedTuple):
    """Nominal trajectory (γ̄, γ̄̇, γ̄̈), rad, rad/s, rad/s²."""

    gamma: jnp.ndarray
    gamma_dot: jnp.ndarray
    gamma_ddot: jnp.ndarray


# --- roll-channel model ---------------------------------------------------------------------------

def roll_coupling(coupling: Coupling, gamma, gamma_dot):
    """f_f(γ, γ̇) of paper eq. (18), corrected (sec²ϑ, not csc²ϑ: docs/model.md §7), rad/s²."""
    tan_th = trig.tan(coupling.theta)
    sec2 = 1.0 + tan_th**2
    sg, cg = trig.sincos(gamma)
    return (-coupling.theta_dot * sec2 * (coupling.wy * cg - coupling.wz * sg)
            - tan_th * (coupling.wy_dot * cg - coupling.wy * gamma_dot * sg - coupling.wz_dot * sg
                        - coupling.wz * gamma_dot * cg))


def roll_coupling_jacobian(coupling: Coupling, gamma, gamma_dot):
    """(a1, a2) = (∂f_f/∂γ, ∂f_f/∂γ̇) by JAX autodiff (docs/model.md §7, eq. 23)."""
    return jax.grad(roll_coupling, argnums=(1, 2))(coupling, gamma, gamma_dot)


def roll_coupling_jacobian_hand(coupling: Coupling, gamma, gamma_dot):
    """The corrected hand-derived a1, a2 of model.md §7 (the paper prints γ̇ for ϑ̇, csc² for sec²).

    a1 = ϑ̇ sec²ϑ (ω_y sin γ + ω_z cos γ)
         + tan ϑ (ω̇_y sin γ + ω_y γ̇ cos γ + ω̇_z cos γ − ω_z γ̇ sin γ),
    a2 = tan ϑ (ω_y sin γ + ω_z cos γ).
    """
    tan_th = trig.tan(coupling.theta)
    sec2 = 1.0 + tan_th**2
    sg, cg = trig.sincos(gamma)
    a1 = (coupling.theta_dot * sec2 * (coupling.wy * sg + coupling.wz * cg)
          + tan_th * (coupling.wy_dot * sg + coupling.wy * gamma_dot * cg + coupling.wz_dot * cg
                      - coupling.wz * gamma_dot * sg))
    a2 = tan_th * (coupling.wy * sg + coupling.wz * cg)
    return a1, a2


def roll_effectiveness(v: Vehicle, F_b, P):
    """g_f = (m/(M+m)) F_y,b / J_s,xx (paper eq. 18, docs/model.md §5), rad/s² per m."""
    J_xx = dynamics.system_inertia(v, P)[0, 0]
    return mass_ratio(v) * F_b[1] / J_xx


def safe_gain(g_f):
    """g_f with its magnitude floored at _MIN_GF, keeping its sign (no lift → no division by 0)."""
    return jnp.where(jnp.abs(g_f) < _MIN_GF, jnp.where(g_f < 0, -_MIN_GF, _MIN_GF), g_f)


# --- reference generation -------------------------------------------------------------------------

def pseudo_differentiator(omega_diff, u, state):
    """G_diff(s) = ω_d s/(s + ω_d) (paper eq. 21) as one ODE state: (output, state rate)."""
    y = omega_diff * (u - state)
    return y, y


def bandwidth_schedule(ctrl: Controller, t_s, q_pa=None, q_dot_pa_s=None):
    """(ω_n, ω̇_n), rad/s and rad/s², of the configured schedule (see :class:`Controller`)."""
    if ctrl.bandwidth == Bandwidth.DYNAMIC_PRESSURE:
        q = jnp.maximum(q_pa, 1.0)
        raw = ctrl.omega_n * jnp.sqrt(q / ctrl.tvb_q_ref_pa)
        wn = jnp.clip(raw, ctrl.omega_n_min, ctrl.omega_n)
        inside = (raw > ctrl.omega_n_min) & (raw < ctrl.omega_n)
        wn_dot = jnp.where(inside, 0.5 * wn * q_dot_pa_s / q, 0.0)
        return wn, wn_dot
    if ctrl.bandwidth == Bandwidth.EXPONENTIAL:
        decay = jnp.exp(-t_s / ctrl.omega_n_tau_s)
        wn = ctrl.omega_n_final + (ctrl.omega_n - ctrl.omega_n_final) * decay
        return wn, -(ctrl.omega_n - ctrl.omega_n_final) / ctrl.omega_n_tau_s * decay
    wn = jnp.asarray(ctrl.omega_n)
    return wn, jnp.zeros_like(wn)


def pd_spectrum(ctrl: Controller, t_s, q_pa=None, q_dot_pa_s=None):
    """λ1 = ω_n², λ2 = 2ζω_n − ω̇_n/ω_n (paper eqs. 8, 9)."""
    wn, wn_dot = bandwidth_schedule(ctrl, t_s, q_pa, q_dot_pa_s)
    return wn**2, 2.0 * ctrl.zeta * wn - wn_dot / wn


# --- control laws ---------------------------------------------------------------------------------

def tlc_gains(lam1, lam2, a1, a2, g_f):
    """k1 = (−λ1 − a1)/g_f, k2 = (−λ2 − a2)/g_f (paper eq. 23), m/rad and m·s/rad."""
    return (-lam1 - a1) / g_f, (-lam2 - a2) / g_f


def nominal_control_m(coupling: Coupling, g_f, ref: Reference):
    """r̄ = [γ̄̈ − f_f(γ̄, γ̄̇)]/g_f (paper eq. 20), m."""
    return (ref.gamma_ddot - roll_coupling(coupling, ref.gamma, ref.gamma_dot)) / g_f


def tlc_command_m(ctrl: Controller, c: Coupling, g_f, ref: Reference, gamma, gamma_dot, t_s,
                  spectrum=None):
    """r_c = r̄ + k1 e1 + k2 e2 (paper eq. 24), m, with a1, a2 at (γ̄, γ̄̇).

    ``spectrum`` = (λ1, λ2) when the caller schedules them (dynamic pressure); else from t.
    """
    g = safe_gain(g_f)
    lam1, lam2 = pd_spectrum(ctrl, t_s) if spectrum is None else spectrum
    a1, a2 = roll_coupling_jacobian(c, ref.gamma, ref.gamma_dot)
    k1, k2 = tlc_gains(lam1, lam2, a1, a2, g)
    r_bar = nominal_control_m(c, g, ref) if ctrl.feedforward else 0.0
    return r_bar + k1 * (gamma - ref.gamma) + k2 * (gamma_dot - ref.gamma_dot)


def pd_design_gain(ctrl: Controller, model: NominalModel):
    """g_f at the PD design point: nominal trim α, β = 0, mass centred, q = ``pd_design_q_pa``."""
    if model.aero.model == AeroModel.TABLE:  # refused by the configuration (no design Mach)
        raise ValueError("controller.kind: pd has no design point with aero.model: table")
    alpha = trim_alpha_rad(model.aero)
    F_b = aero.aero_force_body(model.aero, model.vehicle, ctrl.pd_design_q_pa, alpha, 0.0 * alpha)
    P = jnp.zeros(3, dtype=jnp.result_type(alpha))
    return roll_effectiveness(model.vehicle, F_b, P)


def pd_command_m(ctrl: Controller, model: NominalModel, ref: Reference, gamma, gamma_dot, t_s,
                 spectrum=None):
    """Fixed-gain PD: r_c = −(λ1 e1 + λ2 e2)/g_f0 with g_f0 frozen at the design point."""
    g0 = safe_gain(pd_design_gain(ctrl, model))
    lam1, lam2 = pd_spectrum(ctrl, t_s) if spectrum is None else spectrum
    return -(lam1 * (gamma - ref.gamma) + lam2 * (gamma_dot - ref.gamma_dot)) / g0


def disturbance_observer_rates(ctrl: Controller, f_f_value, g_f, r_m, gamma_dot, z, d_hat):
    """Second-order extended-state observer of the roll channel (paper's future work (i)).

    Model γ̈ = f_f + g_f r + d_s with d_s constant: ż = f_f + g_f r + d̂ + 2ω_o(γ̇ − z),
    d̂̇ = ω_o²(γ̇ − z); the estimate d̂ converges with both poles at −ω_o. Returns (ż, d̂̇).
    """
    innovation = gamma_dot - z
    z_dot = f_f_value + g_f * r_m + d_hat + 2.0 * ctrl.dob_omega * innovation
    return z_dot, ctrl.dob_omega**2 * innovation


# --- what the controller computes from its measurements -----------------------------------------

def nominal_roll_model(model: NominalModel, euler, omega, vel_b_inertial, rho_std, P, P_dot,
                       sound_mps=None):
    """The controller's (Coupling, g_f) at the measured condition (docs/model.md §7).

    α, β, V from the inertial body velocity ``vel_b_inertial``, density = nominal factor ×
    ρ_std(h); ω̇_y, ω̇_z from eq. (13) with the nominal aerodynamics and P̈ = 0. The nominal
    table model (docs/model.md §4a) is read at Mach V/``sound_mps`` (a(h) of the reading, m/s).
    """
    v = model.vehicle
    speed, alpha, beta = aero.air_data(vel_b_inertial)
    q = aero.dynamic_pressure_pa(model.density_factor * rho_std, speed)
    table = model.aero.model == AeroModel.TABLE
    mach = speed / sound_mps if table and sound_mps is not None else None
    F_b = aero.aero_force_body(model.aero, v, q, alpha, beta, mach)
    M_b = aero.aero_moment_body(model.aero, v, q, speed, alpha, beta, omega, mach=mach)
    omega_dot = dynamics.angular_acceleration(v, omega, P, P_dot, jnp.zeros_like(P), M_b, F_b)
    th_dot = euler_rates(euler, omega)[0]
    c = Coupling(euler[0], th_dot, omega[1], omega[2], omega_dot[1], omega_dot[2])
    return c, roll_effectiveness(v, F_b, P)
