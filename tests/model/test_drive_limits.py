"""The moving mass's drive limits (docs/model.md §6b, float64): force |m a_d| ≤ F_max and power
|m a_d ṙ| ≤ P_max, applied to the servo's acceleration before the friction.

Checked against things we did not write: a step with the force limit active and the rate limit
lifted is the constant-acceleration motion r = ½at², ṙ = at (a = F_max/m) up to the switching
time solved from the servo's law by hand; with a power limit the motion is the constant-power one
ṙ² = ṙ₀² + 2(P_max/m)(t − t₀), and the power never exceeds P_max; at +∞ (the default) the
acceleration is bitwise the servo of §6a, and whole runs are too (the limits are then not
compiled in: ``Environment.drive_limits``). Bad limits are exit-2 errors at their key and line.

Cost: one compilation of ``simulate.run`` (the paper's nominal case with a 2 kN drive) and small
jitted functions.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import support

import marv_jax  # noqa: F401  (enables float64)
from marv_jax import cli
from marv_jax.model import actuator as act
from marv_jax.model import simulate
from marv_jax.model.types import Actuator
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
MASS_KG = 100.0  # vehicle.moving_mass_kg, the default vehicle's
DT_S = 1e-3

# --- Tolerances (each with the value measured when it was set) -----------------------------------
_ROUND = 1e-12  # relative: float64 round-off of F_max/m, P_max/(m|ṙ|) and their products
_CONST_ACC_ATOL_M = 1e-12  # RK4 integrates r̈ = const exactly: r vs ½at² to round-off (measured
#   2.8e-17 m over 0.1 s); ṙ vs at likewise (_CONST_ACC_ATOL_MPS, measured 1.3e-15 m/s)
_CONST_ACC_ATOL_MPS = 1e-12
_CONST_POWER_RTOL = 1e-6  # RK4 on ṙ' = P/(mṙ) vs the exact constant-power ṙ(t), 8–200 ms:
#   4.5e-7 measured, all of it from the one step across the kink at 8 ms (force limit → power
#   limit: the field is continuous there but its slope jumps; RK4's O(dt⁴) applies only to
#   smooth fields), carried along after it
_STEP_POWER_RTOL = 1e-5  # the step-mean power m(Δṙ/dt)(ṙ₀+ṙ₁)/2 over P_max: RK4 evaluates the
#   clipped field only at its stages, so the step across that kink overshoots P_max slightly
#   (measured 1 + 3.8e-6); at the samples themselves the power is ≤ P_max to round-off (_ROUND)
_JIT_RTOL = 1e-12  # the limited path at +∞ jitted vs the plain servo: XLA contracts the
#   products into FMAs differently around the clip (measured 2.1e-13 relative, 29 ulp where
#   rate − ṙ cancels); eager it is bitwise. Whole runs at the defaults are bitwise because the
#   limited path is then not compiled at all (Environment.drive_limits).


def _step_inputs():
    rng = np.random.default_rng(11)
    n = 4001
    return (rng.uniform(-0.8, 0.8, n), rng.uniform(-0.55, 0.55, n), rng.uniform(-3.0, 3.0, n))


def _bits(x):
    return np.asarray(x, np.float64).view(np.int64)


def _rk4(a, r_cmd, dt, n, mass_kg=MASS_KG):
    """RK4 of (r, ṙ) from rest at 0 under servo_accel_mps2 with the drive limits, step command
    r_cmd; returns (t, r, ṙ, a_d) at the n + 1 step boundaries (a_d: the drive's acceleration)."""
    def f(y):
        return jnp.stack([y[1], act.servo_accel_mps2(a, r_cmd, y[0], y[1], mass_kg)])

    ys = support.rk4_states(f, jnp.zeros(2), dt, n)
    acc = act.drive_accel_mps2(a, r_cmd, ys[:, 0], ys[:, 1], mass_kg)
    return ys[:, 0], ys[:, 1], acc


_rk4_jitted = jax.jit(_rk4, static_argnames=("n",))


def _rk4_jit(a, r_cmd, dt, n):
    r, r_dot, acc = (np.asarray(v) for v in _rk4_jitted(a, r_cmd, dt, n=n))
    return np.arange(n + 1) * dt, r, r_dot, acc


def test_limits_off_are_bitwise_the_old_servo():
    """At F_max = P_max = +∞ the limited servo is the servo of §6a: bitwise eager, to
    ``_JIT_RTOL`` jitted (hard and smooth); the bound is +∞ everywhere, also at ṙ = 0 (no 0/0).
    A default scenario does not compile the limits in (the servo of §6a itself, bitwise: its
    copy of the parent's formula is in tests/model/test_hardware.py)."""
    r_cmd, r, r_dot = _step_inputs()
    r_dot[::7] = 0.0
    for smooth in (False, True):
        a = Actuator(smooth=smooth)
        np.testing.assert_array_equal(_bits(act.servo_accel_mps2(a, r_cmd, r, r_dot, MASS_KG)),
                                      _bits(act.servo_accel_mps2(a, r_cmd, r, r_dot)))
        limited = np.asarray(jax.jit(act.servo_accel_mps2)(a, r_cmd, r, r_dot, MASS_KG))
        plain = np.asarray(jax.jit(act.servo_accel_mps2)(a, r_cmd, r, r_dot))
        np.testing.assert_allclose(limited, plain, rtol=0,
                                   atol=_JIT_RTOL * np.max(np.abs(plain)))
    assert np.all(np.isinf(act.drive_accel_limit_mps2(Actuator(), MASS_KG, r_dot)))
    assert not np.any(act.at_drive_limit(Actuator(), r_cmd, r, r_dot, MASS_KG))
    # a default scenario does not compile the limits in; a finite one does
    assert not config.to_params(config.load_scenario(NOMINAL)).env.drive_limits
    p = config.to_params(config.load_scenario(NOMINAL, ["actuator.power_max_w=5000"]))
    assert p.env.drive_limits


def test_force_limited_step_is_constant_acceleration_then_switches_where_the_law_says():
    """Rate limit lifted (ṙ_max = 100 m/s), F_max = 2 kN on 100 kg: a = 20 m/s². A 0.2 m step
    asks for ω_a²·0.2 = 18 000 m/s², so the drive gives exactly +a: r = ½at², ṙ = at, until the
    servo's demand ω_a²(r_c − ½at²) − 2ζ_aω_a·at falls to a (the root t_s of that quadratic);
    the peak |m a_d| over the run is F_max (to round-off)."""
    f_max, r_c = 2000.0, 0.2
    a = Actuator(rate_max_mps=100.0, force_max_n=f_max)
    acc_max = f_max / MASS_KG
    w, z = a.omega_a, a.zeta_a
    # ω²(r_c − ½ a t²) − 2ζω a t − a = 0  →  (½ω² a) t² + (2ζω a) t − (ω² r_c − a) = 0
    qa, qb, qc = 0.5 * w**2 * acc_max, 2 * z * w * acc_max, -(w**2 * r_c - acc_max)
    t_s = (-qb + np.sqrt(qb**2 - 4 * qa * qc)) / (2 * qa)
    t, r, r_dot, acc = _rk4_jit(a, r_c, DT_S, n=600)
    before = t < t_s - DT_S  # whole steps inside the constant-acceleration phase
    assert before.sum() > 50
    np.testing.assert_allclose(r[before], 0.5 * acc_max * t[before] ** 2, rtol=0,
                               atol=_CONST_ACC_ATOL_M)
    np.testing.assert_allclose(r_dot[before], acc_max * t[before], rtol=0,
                               atol=_CONST_ACC_ATOL_MPS)
    np.testing.assert_array_equal(acc[before], acc_max)
    # the switch: the first sample off the limit lies within one step after t_s
    t_off = t[np.argmax(acc < acc_max)]
    assert t_s <= t_off <= t_s + DT_S, (t_s, t_off)
    # the whole response never exceeds the limit, and reaches it in both directions
    assert np.max(np.abs(acc)) * MASS_KG <= f_max * (1 + _ROUND)
    assert np.min(acc) == -acc_max
    # the unlimited servo would have demanded far more (the 84 kN of §6b's motivation scaled)
    _, _, _, acc0 = _rk4_jit(dataclasses.replace(a, force_max_n=np.inf), r_c, DT_S, n=10)
    assert np.max(np.abs(acc0)) * MASS_KG > 100 * f_max


def test_power_limited_motion_is_constant_power_and_never_exceeds_it():
    """F_max = 5 kN (a = 50 m/s²), P_max = 2 kW, rate limit lifted, a 0.4 m step: the drive
    accelerates at 50 m/s² until ṙ = P/F = 0.4 m/s, then at constant power,
    ṙ² = ṙ₁² + 2(P/m)(t − t₁) (t₁ = 8 ms, ṙ₁ = 0.4 m/s). The drive's power |m a_d ṙ| at every
    sample is ≤ P_max to round-off; the step-mean power m(Δṙ/dt)(ṙ₀ + ṙ₁)/2 to the RK4 tolerance
    of a kink (``_STEP_POWER_RTOL``)."""
    f_max, p_max, r_c = 5000.0, 2000.0, 0.4
    a = Actuator(rate_max_mps=100.0, force_max_n=f_max, power_max_w=p_max)
    t, r, r_dot, acc = _rk4_jit(a, r_c, DT_S, n=400)
    t1 = (p_max / f_max) / (f_max / MASS_KG)  # 8 ms, a whole number of steps
    power = MASS_KG * np.abs(acc * r_dot)
    assert np.max(power) <= p_max * (1 + _ROUND)
    assert np.max(power) >= p_max * (1 - _ROUND)  # it does reach the limit
    mean_power = MASS_KG * np.abs(np.diff(r_dot) / DT_S * 0.5 * (r_dot[1:] + r_dot[:-1]))
    assert np.max(mean_power) <= p_max * (1 + _STEP_POWER_RTOL), np.max(mean_power) / p_max
    # the constant-power phase, while the servo's demand stays above the power bound
    on = (t >= t1) & (t <= 0.2)
    assert np.all(acc[on] * r_dot[on] * MASS_KG >= p_max * (1 - _ROUND))
    expected = np.sqrt((p_max / f_max) ** 2 + 2 * p_max / MASS_KG * (t[on] - t1))
    np.testing.assert_allclose(r_dot[on], expected, rtol=_CONST_POWER_RTOL, atol=0)


def test_smooth_surrogate_with_drive_limits_is_differentiable():
    """Under ``smooth`` the limits use the soft clip: finite gradients with the limits off (+∞),
    on, and at ṙ = 0 (where the power bound is +∞); far inside the limit it is the hard value."""
    for a in (Actuator(smooth=True), Actuator(smooth=True, force_max_n=2000.0, power_max_w=3e3)):
        for r_dot in (0.0, 0.3):
            g = jax.grad(lambda a, r, v: act.servo_accel_mps2(a, 0.2, r, v, MASS_KG),
                         argnums=(0, 1, 2))(a, 0.1, r_dot)
            assert all(np.all(np.isfinite(x)) for x in jax.tree_util.tree_leaves(g))
    s = Actuator(smooth=True, force_max_n=2000.0)
    h = dataclasses.replace(s, smooth=False)
    np.testing.assert_allclose(act.servo_accel_mps2(s, 0.2, 0.1999, 0.0, MASS_KG),
                               act.servo_accel_mps2(h, 0.2, 0.1999, 0.0, MASS_KG), rtol=1e-9)


_run = jax.jit(simulate.run, static_argnames=("save_every",))


@pytest.mark.slow
def test_closed_loop_run_respects_the_drive_and_reports_it():
    """The paper's nominal case with a 2 kN, 2 kW drive: the rows' peak force and power stay
    within the limits (to round-off: they are the sampled |m a_d|, |m a_d ṙ|), the drive spends
    time at its limit, and the history's signals agree with the row's maxima."""
    p = config.to_params(config.load_scenario(
        NOMINAL, ["actuator.force_max_n=2000", "actuator.power_max_w=2000"]))
    values, status, hist = jax.device_get(_run(p, save_every=1))
    force, power = float(values["peak_mass_force_n"]), float(values["peak_mass_power_w"])
    assert force <= 2000.0 * (1 + _ROUND) and power <= 2000.0 * (1 + _ROUND)
    assert float(values["drive_limit_time_s"]) > 0.0
    sig = hist[1]
    np.testing.assert_array_equal(np.max(sig["mass_force_n"]), force)
    np.testing.assert_array_equal(np.max(sig["mass_power_w"]), power)


@pytest.mark.parametrize("key, value", [("force_max_n", "0.0"), ("force_max_n", "-2000.0"),
                                        ("power_max_w", "0.0"), ("power_max_w", "-1.0")])
def test_non_positive_limit_is_refused_at_its_key_and_line(tmp_path, key, value):
    path = tmp_path / "bad.yaml"
    path.write_text(f"name: bad\nactuator:\n  omega_a: 300.0\n  {key}: {value}\n")
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    assert f"key 'actuator.{key}' (line 4)" in msg and "greater than 0" in msg, msg
    path.write_text(f"name: ok\nactuator:\n  {key}: .inf\n")  # +∞: no limit, allowed
    assert config.load_scenario(path).actuator.model_dump()[key] == np.inf


_CAMPAIGN = """name: bad
seed: 1
samples: 4
sim: {duration_s: 0.1}
dispersions:
  - {path: aero.cy_alpha, dist: relative, pct: 10}
"""


@pytest.mark.parametrize("entry, field", [
    ("{path: actuator.force_max_n, dist: uniform, low: 0.0, high: 5000.0}", "low"),
    ("{path: actuator.power_max_w, dist: normal, mean: 3000.0, std: 1000.0}", "truncate"),
    ("{path: actuator.force_max_n, dist: choice, values: [-1.0, 2000.0]}", "values"),
])
def test_dispersion_reaching_zero_is_refused_and_nothing_written(tmp_path, capsys, entry, field):
    path = tmp_path / "bad.yaml"
    path.write_text(_CAMPAIGN + f"  - {entry}\n")
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert f"key 'dispersions.1.{field}' (line 7)" in err and "must stay > 0" in err, err
    assert not out.exists()
