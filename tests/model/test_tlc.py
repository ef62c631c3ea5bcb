"""The TLC roll autopilot (model.md §7): linearisation, the analytic error dynamics, stability."""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax.model import command as cmd_mod
from marv_jax.model import simulate, tlc, types
from marv_jax.numerics import tree
from marv_jax.numerics.integrate import integrate
from marv_jax.scenario import config

_AUTODIFF_RTOL = 1e-12  # a1, a2 by autodiff vs by hand: same expression, float64 round-off
_ANALYTIC_TOL = 1e-6  # rad: RK4 at 0.1 ms on a 50 rad/s loop, error ≈ 1e-10 measured
_DT_FINE = 1e-4


def _coupling(theta=0.3, theta_dot=0.5, wy=0.4, wz=-0.3, wy_dot=2.0, wz_dot=-1.5):
    return tlc.Coupling(*(jnp.asarray(v) for v in (theta, theta_dot, wy, wz, wy_dot, wz_dot)))


@pytest.mark.parametrize("seed", range(5))
def test_linearisation_autodiff_matches_hand_derived(seed):
    rng = np.random.default_rng(seed)
    c = _coupling(*rng.uniform(-1.0, 1.0, 6))
    g, gd = rng.uniform(-1, 1, 2)
    a_auto = tlc.roll_coupling_jacobian(c, g, gd)
    a_hand = tlc.roll_coupling_jacobian_hand(c, g, gd)
    np.testing.assert_allclose(np.array(a_auto), np.array(a_hand), rtol=_AUTODIFF_RTOL)
    # and both are really the derivative: central differences
    h = 1e-6
    fd1 = (tlc.roll_coupling(c, g + h, gd) - tlc.roll_coupling(c, g - h, gd)) / (2 * h)
    fd2 = (tlc.roll_coupling(c, g, gd + h) - tlc.roll_coupling(c, g, gd - h)) / (2 * h)
    np.testing.assert_allclose([fd1, fd2], np.array(a_hand), rtol=1e-7, atol=1e-9)


def test_pd_spectrum_of_time_varying_bandwidth():
    ctrl = types.Controller(omega_n=20.0, omega_n_final=60.0, omega_n_tau_s=0.5,
                          bandwidth="exponential")
    t = 0.3
    wn = 60.0 + (20.0 - 60.0) * np.exp(-t / 0.5)
    wn_dot = (60.0 - 20.0) / 0.5 * np.exp(-t / 0.5)
    lam1, lam2 = tlc.pd_spectrum(ctrl, t)
    np.testing.assert_allclose([lam1, lam2], [wn**2, 2 * 0.8 * wn - wn_dot / wn], rtol=1e-14)


# --- the analytic check: roll-channel model, ideal actuator, consistent reference -----------------

@tree.pytree_dataclass
class _RollChannel:
    ctrl: types.Controller
    cmd: types.Command
    coupling: tlc.Coupling
    g_f: float


def _roll_channel_field(p: _RollChannel, x, t, c):
    """γ̈ = f_f(γ, γ̇) + g_f r_c with r_c of eq. (24), reference from the prefilter states."""
    gamma, gamma_dot, pf, pf_dot = x[0], x[1], x[2], x[3]
    u = cmd_mod.raw_command_rad(p.cmd, t, 0.0, 0.0)
    pf_ddot = cmd_mod.prefilter_accel(p.cmd, u, pf, pf_dot)
    ref = tlc.Reference(pf, pf_dot, pf_ddot)
    r_c = tlc.tlc_command_m(p.ctrl, p.coupling, p.g_f, ref, gamma, gamma_dot, t)
    gamma_ddot = tlc.roll_coupling(p.coupling, gamma, gamma_dot) + p.g_f * r_c
    return jnp.stack([gamma_dot, gamma_ddot, pf_dot, pf_ddot]), gamma - pf


_N_STEPS = 10_000  # 1 s at 0.1 ms


@jax.jit
def _error_history_jit(p, e0):
    x0 = jnp.stack([e0, 0.0 * e0, 0.0 * e0, 0.0 * e0])
    _, _, _, hist = integrate(_roll_channel_field, None, p, x0, None, dt=_DT_FINE,
                              n_steps=_N_STEPS, save_every=1)
    return hist[1]


def _run_channel(p, e0):
    t = np.concatenate([np.arange(_N_STEPS) * _DT_FINE, [_N_STEPS * _DT_FINE]])
    return t, np.asarray(_error_history_jit(p, jnp.asarray(e0)))


def _analytic_error(t, e0, zeta, wn_fn, big_omega_fn):
    """e(t) = exp(−ζΩ)(c1 cos νΩ + c2 sin νΩ), Ω = ∫ω_n dt, ν = √(1−ζ²), ė(0) = 0."""
    nu = np.sqrt(1 - zeta**2)
    om = big_omega_fn(t)
    c1 = e0
    c2 = zeta * e0 / nu  # from ė(0) = ω_n(0)(−ζ c1 + ν c2) = 0
    return np.exp(-zeta * om) * (c1 * np.cos(nu * om) + c2 * np.sin(nu * om))


def _channel(bandwidth="constant", coupling=None, **ctrl):
    return _RollChannel(
        ctrl=types.Controller(bandwidth=bandwidth, **ctrl),
        cmd=types.Command(profile="step", final_rad=np.deg2rad(40.0), shaped=True,
                            shaping_omega=8.0),
        coupling=coupling if coupling is not None else _coupling(0, 0, 0, 0, 0, 0),
        g_f=60.0)


def test_error_dynamics_constant_bandwidth_exact():
    e0 = 0.05
    t, e = _run_channel(_channel(), e0)
    expected = _analytic_error(t, e0, 0.8, None, lambda t: 50.0 * t)
    np.testing.assert_allclose(e, expected, atol=_ANALYTIC_TOL)


def test_error_dynamics_time_varying_bandwidth_exact():
    w0, wf, tau = 20.0, 60.0, 0.3
    e0 = 0.05
    p = _channel("exponential", omega_n=w0, omega_n_final=wf, omega_n_tau_s=tau)
    t, e = _run_channel(p, e0)
    big_omega = lambda t: wf * t + (w0 - wf) * tau * (1 - np.exp(-t / tau))  # noqa: E731
    expected = _analytic_error(t, e0, 0.8, None, big_omega)
    np.testing.assert_allclose(e, expected, atol=_ANALYTIC_TOL)
    # the envelope exp(−ζΩ) bounds the error (the frozen-time gains would not give this)
    envelope = np.abs(e0) / np.sqrt(1 - 0.8**2) * np.exp(-0.8 * big_omega(t))
    assert np.all(np.abs(e) <= envelope + _ANALYTIC_TOL)


@pytest.mark.slow
def test_error_dynamics_with_coupling_is_second_order_in_error():
    """With f_f ≠ 0 the loop is ë + λ2ė + λ1e = O(e²): halving e0 quarters the deviation."""
    c = _coupling(theta=0.6, theta_dot=4.0, wy=3.0, wz=-2.0, wy_dot=60.0, wz_dot=-40.0)
    p = _channel(coupling=c, omega_n=10.0, omega_n_final=10.0)
    devs = []
    for e0 in (0.2, 0.1, 0.05):
        t, e = _run_channel(p, e0)
        devs.append(np.max(np.abs(e - _analytic_error(t, e0, 0.8, None, lambda t: 10.0 * t))))
    print("deviations", devs)
    ratios = np.array(devs[:-1]) / np.array(devs[1:])
    assert devs[-1] > 100 * _ANALYTIC_TOL  # the nonlinearity is really there
    np.testing.assert_allclose(ratios, 4.0, rtol=0.15)  # O(e²): 4 per halving, ±15 %


# --- servo-bandwidth stability margin (model.md §6) -----------------------------------------------

def _critical_servo_bandwidth(zeta=0.8, wn=50.0, zeta_a=0.7):
    lam1, lam2 = wn**2, 2 * zeta * wn
    return (lam2**2 + 4 * zeta_a**2 * lam1) / (2 * zeta_a * lam2)


@pytest.fixture(scope="module")
def small_step_run():
    """Full 6-DOF closed loop at 30 km, level, a 0.2° step, no rate limit: the linear loop."""
    sc = config.validate(config.Scenario, config.apply_overrides({}, [
        "controller.kind=tlc", "initial.alt_m=30000", "initial.flight_path_deg=0",
        "command.final_deg=0.2", "actuator.rate_max_mps=1000", "sim.duration_s=2"]), "test")
    p = config.to_params(sc)
    return p, jax.jit(lambda p: simulate.run(p))


def test_critical_servo_bandwidth_value():
    assert _critical_servo_bandwidth() == pytest.approx(100.9, abs=0.1)  # docs/model.md §6: ≈ 101


@pytest.mark.parametrize("factor, stable", [(3.0, True), (1.15, True), (0.85, False)])
def test_loop_stability_against_servo_bandwidth(small_step_run, factor, stable):
    p, run = small_step_run
    omega_a = factor * _critical_servo_bandwidth()
    p = dataclasses.replace(p, actuator=dataclasses.replace(p.actuator,
                                                             omega_a=jnp.asarray(omega_a)))
    m, status, _ = run(p)
    final_err = abs(float(m["final_error_deg"]))
    if stable:
        assert final_err < 0.05 * 0.2 and int(status) == 0  # settled within 5 % of the step
    else:
        assert final_err > 0.2 or int(status) != 0  # grew past the step itself, or failed


# --- controller variants: disturbance observer and dynamic-pressure bandwidth --------------------

def test_disturbance_observer_converges_to_a_constant_disturbance():
    """γ̈ = g_f r + d with r = 0: d̂ → d with both observer poles at −ω_o."""
    ctrl = types.Controller(kind="tlc_dob", dob_omega=20.0)
    d, g_f = 3.0, 50.0
    zero = jnp.zeros(())
    coupling = tlc.Coupling(zero, zero, zero, zero, zero, zero)

    def field(p, x, t, c):
        gamma, gamma_dot, z, d_hat = x
        f_f = tlc.roll_coupling(coupling, gamma, gamma_dot)
        z_dot, d_hat_dot = tlc.disturbance_observer_rates(p, f_f, g_f, 0.0, gamma_dot, z, d_hat)
        return jnp.stack([gamma_dot, d + 0.0 * gamma, z_dot, d_hat_dot]), d_hat

    _, _, d_hat_final, _ = integrate(field, None, ctrl, jnp.zeros(4), None, dt=1e-3, n_steps=1000)
    assert float(d_hat_final) == pytest.approx(d, rel=1e-6)  # e^{−20·1 s}·(1+20) ≈ 4e-8


def test_dynamic_pressure_bandwidth_schedule():
    ctrl = types.Controller(bandwidth="dynamic_pressure", omega_n=50.0, omega_n_min=10.0,
                          tvb_q_ref_pa=4e5)
    wn, wn_dot = tlc.bandwidth_schedule(ctrl, 0.0, 1e5, 2e4)
    assert float(wn) == pytest.approx(25.0)  # 50 √(1/4)
    assert float(wn_dot) == pytest.approx(0.5 * 25.0 * 2e4 / 1e5)  # ω̇ = ω q̇ / (2q)
    assert float(tlc.bandwidth_schedule(ctrl, 0.0, 1e3, 1e3)[0]) == 10.0  # clipped below
    wn_hi, wn_dot_hi = tlc.bandwidth_schedule(ctrl, 0.0, 1e6, 1e5)
    assert (float(wn_hi), float(wn_dot_hi)) == (50.0, 0.0)  # clipped above: constant


@pytest.mark.slow
def test_scheduled_bandwidth_flies_the_shaped_step_that_the_paper_gains_do_not():
    """A 40° step through a 3 rad/s prefilter at 200 kPa: with the paper's ω_n = 50 rad/s the
    mass hits its rate limit and the loop diverges (status ``diverged``: lost roll control, its
    trouble began after the command with the rate limit); ω_n scheduled on q (16 rad/s there)
    flies."""
    path = "campaigns/paper_nominal.yaml"
    hard = ["command.profile=step", "command.shaping_omega=3"]
    paper = config.load_scenario(path, hard)
    tvb = config.load_scenario(path, hard + ["controller.bandwidth=dynamic_pressure"])
    from marv_jax.engine.problem import fly_scenario

    row_paper, _ = fly_scenario(paper, save_every=1000)
    row_tvb, _ = fly_scenario(tvb, save_every=1000)
    assert row_paper["status"] == "diverged" and row_paper["overshoot_pct"] > 100.0
    assert row_paper["onset_s"] >= row_paper["command_time_s"]
    assert row_tvb["status"] == "ok" and row_tvb["overshoot_pct"] < 1.0
