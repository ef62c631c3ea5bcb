"""Hardware non-idealities (docs/model.md §6a, float64): the full inertia tensor of the shell, the
lateral offset of its centre of mass, and the servo's friction, dead zone and quantised position
feedback.

Each physical claim is checked against an independent reference: the invariants of §5 with
products of inertia, Euler's torque-free equations integrated by SciPy's DOP853, the roll moment
c_z F_y − c_y F_z by hand, the closed loop's trim mass offset −c_z/ε, a staircase, a dead band,
a friction-limited coast and RK4's real-axis stability limit. Each new term is also shown to
leave its function's output bitwise unchanged at its default 0, against a copy of the old
formula written here.

Cost: two compilations of ``simulate.run`` (the free-flight set-up of tests/model/test_model.py and
the paper's nominal case), shared by module-level jitted functions; the rest are small jitted
functions.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import support
from scipy.integrate import solve_ivp

import marv_jax  # noqa: F401  (enables float64)
from marv_jax.model import actuator as act
from marv_jax.model import columns, dynamics, kinematics, simulate, types
from marv_jax.model.types import Actuator, Vehicle
from marv_jax.model.vehicle import mass_ratio, reduced_mass_kg
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
FREE_FLIGHT = ROOT / "campaigns" / "checks" / "free_flight.yaml"
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"

# A shell with all three products of inertia (positive definite: eigenvalues 145, 570, 634 kg·m²)
# and an offset centre of mass. Without aerodynamics the offset has nothing to act on (F_b = 0);
# it is set to show that it leaks into nothing else.
_PRODUCTS = ("vehicle.inertia_xy_kgm2=40", "vehicle.inertia_xz_kgm2=-25",
             "vehicle.inertia_yz_kgm2=30", "vehicle.cm_y_m=0.01", "vehicle.cm_z_m=-0.02")
_CM_ALT = "initial.alt_m=1000"  # as tests/model/test_model.py: positions ~1e6 m would cost 1e-10 m

# --- Tolerances (each with the value measured when it was set) -----------------------------------
_H_RTOL = 1e-9  # |ΔH_C|/|H_C| with products of inertia, RK4 1 ms over 5 s: 1.2e-10 measured
_CM_ATOL_M = 1e-9  # system CM off its straight line at 1 km: 8.8e-11 m measured
_ENERGY_RTOL = 1e-12  # ½ωᵀJ_sω with the mass locked: rounding only (1.8e-14 measured)
_LOCKED_H_RTOL = 1e-12  # H_C with the mass locked: rounding only (1.8e-14 measured)
_EULER_ATOL_RADPS = 1e-10  # RK4 1 ms vs DOP853 (rtol 1e-11) over 5 s: 1.6e-11 rad/s measured
_PRODUCTS_MATTER_RADPS = 1e-2  # DOP853 with the diagonal of J departs by 0.21 rad/s
_TOL = 1e-12  # relative: float64 round-off of a difference of two eq. (13) right-hand sides
_TRIM_RTOL = 2e-3  # closed-loop trim mass offset vs −c_z/ε over 3–12 s: 4.9e-4 measured (the
#   loop's own transient at 3 s and the small gyroscopic and mass-motion coupling)
_STAIR_ATOL_MPS2 = 1e-10  # r̈ = ω_a²(r_c − r_q): ω_a² × round-off of r (9e4 × 1.4e-17 m)
_COAST_ATOL_MPS = 1e-6  # ṙ0 − f_c t while ṙ > 10 v_s: 3.1e-8 m/s measured (the residual servo
#   damping 2ζ_aω_aṙ at ω_a = 1e-6 rad/s; tanh(ṙ/v_s) = 1 − 4e-9 adds 1e-9)
_REST_ATOL_MPS = 1e-9  # |ṙ| after the stop: 5.6e-17 m/s measured (RK4 decays it by 0.67 a step)
_SOFT_DZ_ATOL_M = 1e-12  # smooth dead zone far outside its corners vs the hard one: e^(−30)·w


# --- Compiled once per module ---------------------------------------------------------------------
_run = jax.jit(simulate.run, static_argnames=("save_every",))


def _params(path, *overrides):
    return config.to_params(config.load_scenario(path, list(overrides)))


def _simulate(p, save_every):
    values, status, history = _run(p, save_every=save_every)
    return jax.device_get(values), int(status), jax.device_get(history)


def _invariants_one(v, xs):
    """(C_b^g H_C, r_C, v_C, rotational energy) of one state (docs/model.md §5), as in
    tests/model/test_model.py."""
    C_bg = kinematics.dcm_ground_to_body(xs.euler_rad).T
    P = dynamics.mass_position_body(v, xs.mass_pos_m)
    P_dot = dynamics.lift_to_3(xs.mass_vel_mps)
    H_g = C_bg @ dynamics.angular_momentum_cm_body(v, xs.omega_radps, P, P_dot)
    r_C = dynamics.system_cm_ground(v, xs.pos_g_m, C_bg, P)
    v_C = xs.vel_g_mps + mass_ratio(v) * (C_bg @ (jnp.cross(xs.omega_radps, P) + P_dot))
    return H_g, r_C, v_C, dynamics.rotational_energy(v, xs.omega_radps, P)


_invariants = jax.jit(jax.vmap(_invariants_one, in_axes=(None, 0)))


def _series(p, history):
    H, r_C, v_C, E = (np.asarray(a) for a in _invariants(p.vehicle, history[0]))
    return np.arange(H.shape[0]) * p.dt_s, H, r_C, v_C, E


def _bits(x):
    return np.asarray(x, np.float64).view(np.int64)


# --- The old formulas, copied from the parent commit (the bitwise references) ---------------------
def _old_shell_inertia(v):
    return jnp.diag(jnp.stack([v.inertia_x_kgm2, v.inertia_y_kgm2, v.inertia_z_kgm2])
                    + v.moving_mass_inertia_kgm2)


def _old_rotational_rhs(v, omega, P, P_dot, P_ddot, M_b, F_b):
    mu = reduced_mass_kg(v)
    J_s = _old_shell_inertia(v) + mu * dynamics.hat_inertia(P)
    return (M_b - mass_ratio(v) * jnp.cross(P, F_b) - mu * jnp.cross(P, P_ddot)
            - 2.0 * mu * jnp.cross(P, jnp.cross(omega, P_dot)) - jnp.cross(omega, J_s @ omega))


def _old_clip(a, x, limit):
    return act.soft_clip(x, limit) if a.smooth else jnp.clip(x, -limit, limit)


def _old_rate_demand(a, r_cmd, r):
    return a.omega_a / (2.0 * a.zeta_a) * (_old_clip(a, r_cmd, a.r_max_m) - r)


def _old_servo_accel(a, r_cmd, r, r_dot):
    rate = _old_clip(a, _old_rate_demand(a, r_cmd, r), a.rate_max_mps)
    return 2.0 * a.zeta_a * a.omega_a * (rate - r_dot)


def _servo_inputs(n=4001, seed=7):
    """Commands, positions and rates that visit both limits and the linear region."""
    rng = np.random.default_rng(seed)
    return (rng.uniform(-0.8, 0.8, n), rng.uniform(-0.55, 0.55, n), rng.uniform(-3.0, 3.0, n))


# === 1. Full inertia tensor =======================================================================
def test_shell_inertia_sign_convention():
    """J = [[J_x, −J_xy, −J_xz], [−J_xy, J_y, −J_yz], [−J_xz, −J_yz, J_z]] + J_m0 I, with
    J_xy = ∫ x y dm: two point masses at ±(1, 2, 3) m give J_xy = 2·m·1·2 and so on."""
    m = 0.5
    pts = np.array([[1.0, 2.0, 3.0], [-1.0, -2.0, -3.0]])
    direct = sum(m * (p @ p * np.eye(3) - np.outer(p, p)) for p in pts)  # ∫(|r|²I − r rᵀ) dm
    jxy, jxz, jyz = (2 * m * pts[0, i] * pts[0, j] for i, j in ((0, 1), (0, 2), (1, 2)))
    v = Vehicle(inertia_x_kgm2=direct[0, 0], inertia_y_kgm2=direct[1, 1],
                inertia_z_kgm2=direct[2, 2], inertia_xy_kgm2=jxy, inertia_xz_kgm2=jxz,
                inertia_yz_kgm2=jyz, moving_mass_inertia_kgm2=0.25)
    J = np.asarray(jax.jit(dynamics.shell_inertia)(v))
    np.testing.assert_array_equal(J, direct + 0.25 * np.eye(3))  # small integers: exact


def test_shell_inertia_default_products_bitwise():
    v = Vehicle(inertia_x_kgm2=151.3, inertia_y_kgm2=598.7, inertia_z_kgm2=603.1,
                moving_mass_inertia_kgm2=0.7)
    for wrap in (lambda f: f, jax.jit):
        np.testing.assert_array_equal(_bits(wrap(dynamics.shell_inertia)(v)),
                                      _bits(wrap(_old_shell_inertia)(v)))  # +0 off the diagonal


@pytest.mark.slow
def test_free_flight_products_of_inertia_invariants():
    """The §5 invariants with all three products of inertia and the mass moving on both axes:
    H_C constant in ground axes, the system CM on a straight line; with the mass locked off
    centre, ½ωᵀJ_sω constant (tests/model/test_model.py's set-up,
    campaigns/checks/free_flight.yaml)."""
    p = _params(FREE_FLIGHT, *_PRODUCTS, _CM_ALT)
    J = np.asarray(dynamics.shell_inertia(p.vehicle))
    assert np.min(np.abs(J[np.triu_indices(3, 1)])) >= 25.0  # a genuinely full tensor
    assert np.all(np.linalg.eigvalsh(J) > 0)
    _, status, history = _simulate(p, save_every=1)
    assert columns.STATUS_NAMES[status] == "ok"
    assert np.ptp(history[0].mass_pos_m, axis=0).min() > 0.25  # the mass really moves
    t, H, r_C, v_C, _ = _series(p, history)
    assert np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]) < _H_RTOL
    assert np.max(np.abs(r_C - (r_C[0] + v_C[0] * t[:, None]))) < _CM_ATOL_M
    # locked mass: rotational energy and H_C
    q0, r0 = 0.2, -0.3
    p = _params(FREE_FLIGHT, *_PRODUCTS, _CM_ALT, "mass_command.y.amplitude_m=0",
                "mass_command.z.amplitude_m=0", f"initial.mass_y_m={q0}",
                f"initial.mass_z_m={r0}", f"mass_command.y.offset_m={q0}",
                f"mass_command.z.offset_m={r0}")
    _, status, history = _simulate(p, save_every=1)
    assert columns.STATUS_NAMES[status] == "ok"
    assert np.all(np.asarray(history[0].mass_pos_m) == np.array([q0, r0]))
    _, H, _, _, E = _series(p, history)
    assert np.max(np.abs(E - E[0])) / E[0] < _ENERGY_RTOL
    assert np.max(np.linalg.norm(H - H[0], axis=1)) / np.linalg.norm(H[0]) < _LOCKED_H_RTOL


def test_torque_free_full_tensor_matches_dop853():
    """Mass locked at O (P = 0, J_s = J): the engine's ω(t) (RK4, 1 ms) against DOP853
    (rtol 1e-11) of Euler's equations ω̇ = J⁻¹(−ω × Jω) with the full tensor."""
    p = _params(FREE_FLIGHT, *_PRODUCTS, "mass_command.y.amplitude_m=0",
                "mass_command.z.amplitude_m=0")
    _, status, history = _simulate(p, save_every=1)
    assert columns.STATUS_NAMES[status] == "ok"
    assert np.all(np.asarray(history[0].mass_pos_m) == 0.0)  # P = 0 exactly throughout
    omega = np.asarray(history[0].omega_radps)
    t = np.arange(omega.shape[0]) * p.dt_s
    J = np.asarray(dynamics.shell_inertia(p.vehicle))

    def euler(J):
        return lambda _t, w: np.linalg.solve(J, -np.cross(w, J @ w))

    ref = solve_ivp(euler(J), (0.0, t[-1]), omega[0], method="DOP853", rtol=1e-11,
                    atol=1e-14, t_eval=t)
    assert ref.success
    assert np.max(np.abs(omega - ref.y.T)) < _EULER_ATOL_RADPS
    # the products matter: the diagonal tensor's motion is far away
    diag = solve_ivp(euler(np.diag(np.diag(J))), (0.0, t[-1]), omega[0], method="DOP853",
                     rtol=1e-11, atol=1e-14, t_eval=t)
    assert np.max(np.abs(omega - diag.y.T)) > _PRODUCTS_MATTER_RADPS


# === 2. Offset centre of mass =====================================================================
def _rhs_inputs(seed=3):
    rng = np.random.default_rng(seed)
    omega, P_dot, P_ddot = (rng.normal(size=3) for _ in range(3))
    P = np.array([0.0, 0.2, -0.3])
    M_b = rng.normal(size=3) * 3e3
    F_b = np.array([-4e4, 7e4, -5e3])  # drag, lift, side force, N
    return omega, P, P_dot, P_ddot, M_b, F_b


def test_cm_offset_roll_moment_by_hand():
    """rotational_rhs gains −c × F_b: c_z F_y − c_y F_z in roll, −c_z F_x about y, c_y F_x
    about z (docs/model.md §6a)."""
    c_y, c_z = 0.004, -0.007
    base = Vehicle(inertia_xy_kgm2=12.0, inertia_yz_kgm2=-5.0)
    off = dataclasses.replace(base, cm_y_m=c_y, cm_z_m=c_z)
    args = _rhs_inputs()
    rhs = jax.jit(dynamics.rotational_rhs)
    d = np.asarray(rhs(off, *args)) - np.asarray(rhs(base, *args))
    F = args[-1]
    hand = np.array([c_z * F[1] - c_y * F[2], -c_z * F[0], c_y * F[0]])
    scale = np.max(np.abs(np.asarray(rhs(base, *args))))
    np.testing.assert_allclose(d, hand, rtol=0, atol=_TOL * scale)
    assert abs(hand[0]) > 1e6 * _TOL * scale  # the roll torque is resolved far above round-off


def test_cm_offset_default_bitwise():
    """With c = 0 (and no products) rotational_rhs and angular_acceleration are bitwise the
    parent commit's formula, for many random inputs, eager and jitted."""
    rng = np.random.default_rng(11)
    n = 500
    omega, P_dot, P_ddot = (rng.normal(size=(n, 3)) for _ in range(3))
    P = np.concatenate([np.zeros((n, 1)), rng.uniform(-0.5, 0.5, (n, 2))], axis=1)
    M_b, F_b = rng.normal(size=(n, 3)) * 3e3, rng.normal(size=(n, 3)) * 5e4
    v = Vehicle()
    args = (omega, P, P_dot, P_ddot, M_b, F_b)
    new = jax.jit(jax.vmap(dynamics.rotational_rhs, in_axes=(None,) + (0,) * 6))(v, *args)
    old = jax.jit(jax.vmap(_old_rotational_rhs, in_axes=(None,) + (0,) * 6))(v, *args)
    np.testing.assert_array_equal(_bits(new), _bits(old))
    one = [a[0] for a in args]
    np.testing.assert_array_equal(_bits(dynamics.rotational_rhs(v, *one)),
                                  _bits(_old_rotational_rhs(v, *one)))
    acc_new = dynamics.angular_acceleration(v, *one)
    acc_old = dynamics.solve_sym3(_old_shell_inertia(v) + reduced_mass_kg(v)
                                  * dynamics.hat_inertia(one[1]), _old_rotational_rhs(v, *one))
    np.testing.assert_array_equal(_bits(acc_new), _bits(acc_old))


@pytest.fixture(scope="module")
def nominal_runs():
    def run(*sets):
        p = _params(NOMINAL, *sets)
        _, status, history = _simulate(p, save_every=100)
        assert columns.STATUS_NAMES[status] == "ok"
        return p, np.asarray(history[0].mass_pos_m[:, 1])
    return run(), run("vehicle.cm_z_m=0.002")


@pytest.mark.slow
def test_cm_offset_closed_loop_trims_with_mass_at_minus_cz_over_eps(nominal_runs):
    """Holding the roll before the command (t < 12.4 s), the autopilot cancels the trim torque
    c_z F_y with the mass: ε r F_y + c_z F_y = 0, so r = −c_z/ε (−20 mm for c_z = 2 mm): the
    sign convention of c and of the mass agree, and the plant sees c."""
    (p0, r0), (p1, r1) = nominal_runs
    expected = -float(p1.vehicle.cm_z_m) / float(mass_ratio(p1.vehicle))
    steady = slice(30, 120)  # 3 s to 12 s, before the command at 12.4 s
    np.testing.assert_allclose(r1[steady] - r0[steady], expected, rtol=_TRIM_RTOL)


# === 3. Actuator: quantisation, dead zone, friction ===============================================
def test_servo_defaults_bitwise():
    """With friction, dead zone and quantum at 0, servo_accel_mps2, servo_rate_demand_mps and
    at_rate_limit are bitwise the parent commit's, hard and smooth, eager and jitted."""
    r_cmd, r, r_dot = _servo_inputs()
    for smooth in (False, True):
        a = Actuator(smooth=smooth)
        for wrap in (lambda f: f, jax.jit):
            np.testing.assert_array_equal(
                _bits(wrap(act.servo_accel_mps2)(a, r_cmd, r, r_dot)),
                _bits(wrap(_old_servo_accel)(a, r_cmd, r, r_dot)))
            np.testing.assert_array_equal(
                _bits(wrap(act.servo_rate_demand_mps)(a, r_cmd, r)),
                _bits(wrap(_old_rate_demand)(a, r_cmd, r)))
    a = Actuator()
    np.testing.assert_array_equal(
        np.asarray(act.at_rate_limit(a, r_cmd, r)),
        np.abs(np.asarray(_old_rate_demand(a, r_cmd, r))) > a.rate_max_mps)


def test_servo_without_its_hardware_terms_is_bitwise_the_servo_with_them_at_zero():
    """``hardware=False`` (``Environment.servo_hardware`` off: every term at 0, undispersed)
    leaves the three terms out of the servo, and its numbers are bitwise those with the terms at
    0: r̈ (without and with the drive's limits), the rate demand and the rate-limit flag, hard
    and smooth, eager and jitted. ``config.to_params`` turns the terms off only where none is
    set or dispersed."""
    r_cmd, r, r_dot = _servo_inputs()
    for smooth in (False, True):
        a = Actuator(smooth=smooth, force_max_n=2000.0, power_max_w=3000.0)
        for wrap in (lambda f: f, jax.jit):
            for mass in (None, 90.0):
                off = functools.partial(act.servo_accel_mps2, mass_kg=mass, hardware=False)
                on = functools.partial(act.servo_accel_mps2, mass_kg=mass)
                np.testing.assert_array_equal(_bits(wrap(off)(a, r_cmd, r, r_dot)),
                                              _bits(wrap(on)(a, r_cmd, r, r_dot)))
            np.testing.assert_array_equal(
                _bits(act.servo_rate_demand_mps(a, r_cmd, r, False)),
                _bits(act.servo_rate_demand_mps(a, r_cmd, r)))
            np.testing.assert_array_equal(np.asarray(act.at_rate_limit(a, r_cmd, r, False)),
                                          np.asarray(act.at_rate_limit(a, r_cmd, r)))
    assert not config.to_params(config.load_scenario(NOMINAL)).env.servo_hardware
    for path in config.SERVO_HARDWARE_PATHS:
        assert config.to_params(config.load_scenario(NOMINAL, [f"{path}=0.001"])).env.servo_hardware
        p = config.to_params(config.load_scenario(NOMINAL), dispersed=(path,))
        assert p.env.servo_hardware, path
    assert types.Environment().servo_hardware  # a hand-built Params keeps every term


def test_servo_each_term_alone_changes_only_its_part():
    """Each term on its own: quantum and dead zone act through the position error only, the
    friction adds −f_c tanh(ṙ/v_s) to r̈ (to round-off of the 2ζ_aω_a factoring)."""
    r_cmd, r, r_dot = _servo_inputs()
    a0 = Actuator()
    base = np.asarray(act.servo_accel_mps2(a0, r_cmd, r, r_dot))
    a = dataclasses.replace(a0, friction_mps2=3.0)
    fr = np.asarray(act.servo_accel_mps2(a, r_cmd, r, r_dot))
    np.testing.assert_allclose(fr - base, -3.0 * np.tanh(r_dot / a.friction_speed_mps),
                               rtol=0, atol=_TOL * np.max(np.abs(base)))
    for field, value in (("quantum_m", 0.01), ("deadband_m", 0.02)):
        a = dataclasses.replace(a0, **{field: value})
        out = np.asarray(act.servo_accel_mps2(a, r_cmd, r, r_dot))
        assert np.any(out != base)
        # same formula with the changed error fed to the old rate clip
        rate = np.clip(np.asarray(act.servo_rate_demand_mps(a, r_cmd, r)), -a.rate_max_mps,
                       a.rate_max_mps)
        np.testing.assert_array_equal(out, 2.0 * a.zeta_a * a.omega_a * (rate - r_dot))


def test_quantised_feedback_is_a_staircase():
    """The servo reads r_q = Δq·round(r/Δq): with the mass at rest r̈ is constant across each
    quantum (bitwise) and steps by ω_a²Δq from one quantum to the next (linear region)."""
    dq, r_c = 1e-3, 0.1
    a = Actuator(quantum_m=dq)
    k = np.arange(-3, 4)
    u = np.linspace(-0.45, 0.45, 19) * dq  # inside each quantum, clear of the half-way ties
    r = (r_c + k[:, None] * dq + u[None, :]).ravel()
    acc = np.asarray(jax.jit(act.servo_accel_mps2)(a, r_c, r, np.zeros_like(r))).reshape(7, 19)
    assert np.all(acc == acc[:, :1])  # flat over each tread
    r_q = dq * np.round((r_c + k * dq) / dq)
    np.testing.assert_allclose(acc[:, 0], a.omega_a**2 * (r_c - r_q), rtol=0,
                               atol=_STAIR_ATOL_MPS2)
    np.testing.assert_allclose(np.diff(acc[:, 0]), -a.omega_a**2 * dq, rtol=0,
                               atol=2 * _STAIR_ATOL_MPS2)
    # the rate-limit flag reads the same feedback: a demand just past ṙ_max on the tread
    edge = r_c - (a.rate_max_mps * 2 * a.zeta_a / a.omega_a)  # r where |demand| = ṙ_max
    r_near = dq * np.round(edge / dq) + np.array([-0.3, 0.3]) * dq  # one tread, both sides
    flags = np.asarray(act.at_rate_limit(a, r_c, r_near))
    assert flags[0] == flags[1]


def test_dead_zone_holds_a_mass_at_rest():
    """Inside the band (|clip(r_c) − r| < b/2) a mass at rest gets no acceleration demand at
    all; outside it the error is reduced by b/2: r̈ = ω_a² sign(e)(|e| − b/2)."""
    b, r_c = 4e-3, 0.1
    a = Actuator(deadband_m=b)
    e = np.linspace(-0.999, 0.999, 41) * b / 2
    acc = np.asarray(act.servo_accel_mps2(a, r_c, r_c - e, np.zeros_like(e)))
    assert np.all(acc == 0.0)
    assert not np.any(np.asarray(act.at_rate_limit(a, r_c, r_c - e)))
    e_out = np.array([-3e-3, -2.5e-3, 2.5e-3, 3e-3])
    acc = np.asarray(act.servo_accel_mps2(a, r_c, r_c - e_out, np.zeros_like(e_out)))
    np.testing.assert_allclose(acc, a.omega_a**2 * np.sign(e_out) * (np.abs(e_out) - b / 2),
                               rtol=1e-9)
    # smooth surrogate: C^∞, 0 at e = 0, the hard zone far outside its corners (1 % of b/2)
    s = dataclasses.replace(a, smooth=True)
    e_far = np.array([-0.01, -3e-3, 0.0, 3e-3, 0.01])
    np.testing.assert_allclose(act.dead_zone_m(s, e_far), act.dead_zone_m(a, e_far), rtol=0,
                               atol=_SOFT_DZ_ATOL_M)


def _rk4_mass(a, r_dot0, dt, n):
    """RK4 of (r, ṙ) under servo_accel_mps2 with r_c = 0, ṙ(t) sampled at every step."""
    def f(y):
        return jnp.stack([y[1], act.servo_accel_mps2(a, 0.0, y[0], y[1])])

    return support.rk4_states(f, jnp.array([0.0, r_dot0]), dt, n)[1:, 1]


_rk4_mass_jitted = jax.jit(_rk4_mass, static_argnames=("n",))


def _rk4_mass_jit(a, r_dot0, dt, n):
    return np.asarray(_rk4_mass_jitted(a, r_dot0, dt, n=n))


def test_friction_decelerates_a_coasting_mass():
    """With the servo all but off (ω_a = 1e-6 rad/s), a mass launched at 0.3 m/s slows at
    f_c = 2 m/s² (tanh(ṙ/v_s) = 1 − 4e-9 while ṙ > 10 v_s), stops at ṙ0/f_c = 0.15 s and stays."""
    f_c, v_s, r_dot0, dt = 2.0, 0.005, 0.3, 1e-3
    a = Actuator(omega_a=1e-6, friction_mps2=f_c, friction_speed_mps=v_s)
    r_dot = _rk4_mass_jit(a, r_dot0, dt, n=300)
    t = np.arange(1, 301) * dt
    coasting = r_dot0 - f_c * t > 10 * v_s
    np.testing.assert_allclose(r_dot[coasting], r_dot0 - f_c * t[coasting], rtol=0,
                               atol=_COAST_ATOL_MPS)
    assert np.all(np.abs(r_dot[t > 0.25]) < _REST_ATOL_MPS)
    # monotone, no overshoot past 0 (it settles at −6e-17 m/s, where the servo's residual drive
    # towards r_c = 0 balances the friction's viscous slope f_c/v_s)
    assert np.all(np.diff(r_dot) <= 0) and np.all(r_dot > -_REST_ATOL_MPS)


def test_friction_stiffness_rule_is_rk4_real_axis_limit():
    """Near ṙ = 0 friction is a damper f_c/v_s; RK4 at dt damps it only for
    dt·(2ζ_aω_a + f_c/v_s) < 2.785 (``types.friction_stiffness_problem``)."""
    dt, v_s = 1e-3, 0.005
    a_off = Actuator(omega_a=1e-6)  # 2ζ_aω_a ≈ 1.4e-6 /s: the friction alone sets the stiffness
    finals = {}
    for kdt in (2.70, 2.87):
        a = dataclasses.replace(a_off, friction_mps2=kdt / dt * v_s, friction_speed_mps=v_s)
        r_dot = _rk4_mass_jit(a, 1e-4 * v_s, dt, n=40)  # deep in tanh's linear range
        finals[kdt] = abs(r_dot[-1]) / (1e-4 * v_s)
    assert finals[2.70] < 0.01  # 0.879 per step (the RK4 polynomial at −2.70)
    assert finals[2.87] > 10.0  # 1.14 per step: a coasting mass never comes to rest
    # the rule as a configuration check: the default servo at 1 ms allows f_c < 11.83 m/s²
    assert types.friction_stiffness_problem(300.0, 0.7, 11.8, v_s, dt) is None
    problem = types.friction_stiffness_problem(300.0, 0.7, 11.9, v_s, dt)
    assert problem is not None and "friction_speed_mps" in problem


def test_smooth_surrogate_gradients_with_hardware_terms():
    """Under ``smooth`` the new terms keep the surrogate differentiable: finite gradients at
    their defaults and with all three on; the quantiser passes the position loop's derivative
    straight through (∂r̈/∂r = −ω_a² in the linear region, as without it)."""
    r_c, r, r_dot = 0.1, 0.0995, 0.01
    for a in (Actuator(smooth=True),
              Actuator(smooth=True, friction_mps2=2.0, deadband_m=1e-4, quantum_m=1e-4)):
        g = jax.grad(lambda a, r: act.servo_accel_mps2(a, r_c, r, r_dot), argnums=(0, 1))(a, r)
        leaves = jax.tree_util.tree_leaves(g)
        assert all(np.all(np.isfinite(x)) for x in leaves)
    a = Actuator(smooth=True, quantum_m=1e-3)
    d_dr = jax.grad(lambda r: act.servo_accel_mps2(a, r_c, r, 0.0))(0.0997)
    np.testing.assert_allclose(d_dr, -a.omega_a**2, rtol=1e-9)
    hard = jax.grad(lambda r: act.servo_accel_mps2(dataclasses.replace(a, smooth=False),
                                                    r_c, r, 0.0))(0.0997)
    assert hard == 0.0  # the hard staircase has no slope: why the surrogate passes it through


def test_hardware_keys_are_dispersible_yaml_paths():
    """Every new field is a scalar YAML path (config generates them from the dataclasses)."""
    paths = config.scalar_paths()
    for path in ("vehicle.inertia_xy_kgm2", "vehicle.inertia_xz_kgm2", "vehicle.inertia_yz_kgm2",
                 "vehicle.cm_y_m", "vehicle.cm_z_m", "actuator.friction_mps2",
                 "actuator.friction_speed_mps", "actuator.deadband_m", "actuator.quantum_m"):
        assert path in paths, path
    p = _params(NOMINAL, "actuator.deadband_m=0.001", "vehicle.cm_z_m=0.003")
    assert float(p.actuator.deadband_m) == 0.001 and float(p.vehicle.cm_z_m) == 0.003
    assert float(p.model.vehicle.cm_z_m) == 0.003  # a scenario's own nominal model sees it too


@pytest.mark.parametrize("sets, key, phrase", [
    (["actuator.friction_mps2=20.0"], "actuator.friction_mps2", "stability limit"),
    (["vehicle.inertia_xy_kgm2=400.0"], "vehicle.inertia_xy_kgm2", "positive definite"),
])
def test_unstable_or_unphysical_hardware_is_refused_at_its_key(sets, key, phrase):
    """Friction that makes the servo stiffer than RK4's real-axis limit at dt (the rule of
    ``friction_stiffness_problem``) and a non-positive-definite tensor are exit-2 errors."""
    path = Path(__file__).resolve().parents[2] / "campaigns" / "paper_nominal.yaml"
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path, sets)
    assert f"key '{key}'" in str(err.value) and phrase in str(err.value), str(err.value)
    config.load_scenario(path, ["actuator.friction_mps2=5.0"])  # well inside the limit
