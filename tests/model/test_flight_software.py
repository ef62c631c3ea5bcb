"""Flight software (docs/model.md §7a): sensors, a sampled flight computer with delay, the
gain factor, and their validation at the YAML boundary."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import scipy.integrate
import scipy.signal
import scipy.stats

from marv_jax import cli
from marv_jax.model import flight_computer as fcomp
from marv_jax.model import sensors, simulate, types
from marv_jax.model.tlc import Reference
from marv_jax.numerics import integrate
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
# paper_nominal trimmed at 36 km for 2.5 s: the 200 kPa trigger fires at once and the ramp, the
# overshoot and most of the settling fit (as in benchmarks/scenario.py)
SHORT = ("initial.alt_m=36000", "sim.duration_s=2.5")

_ZOH_TOL = 1e-12  # float64 round-off of a 5×5 expm (Padé 13 with scaling and squaring)
_LAW_RTOL = 1e-12  # the same law on the same numbers; only the fusion of the two programs differs
_DOP853_TOL = 1e-9  # DOP853 at rtol = atol = 1e-12 over a 0.2 s horizon


def _params(*sets, dtype=jnp.float64):
    sc = config.load_scenario(NOMINAL, list(SHORT) + list(sets))
    return config.to_params(sc, dtype)


@jax.jit
def _run(p):
    return simulate.run(p)[:2]


# === the reference filters, discretised =========================================================
@pytest.mark.parametrize("sets", [(), ("command.shaped=false",),
                                  ("controller.reference=prefilter",)],
                         ids=["shaped+differentiator", "raw+differentiator", "prefilter"])
@pytest.mark.slow
def test_zoh_of_the_reference_filters_matches_scipy(sets):
    """Φ, Γ of the exact ZOH equal scipy.signal.cont2discrete's (a different algorithm: scipy
    takes expm of the same block matrix, but through its own code), and the jacfwd (A, B, C, D)
    reproduce the continuous filters exactly (they are linear)."""
    p = _params("controller.rate_hz=250", *sets)
    ref_fn = lambda xr, u: simulate.reference(p, xr, u)  # noqa: E731
    A, B, C, D = (np.asarray(m) for m in fcomp.linear_reference(ref_fn, jnp.float64))
    rng = np.random.default_rng(1)
    for _ in range(5):
        x, u = rng.normal(size=4), rng.normal()
        ref, rates = ref_fn(jnp.asarray(x), jnp.asarray(u))
        np.testing.assert_allclose(A @ x + B * u, np.asarray(rates), rtol=0, atol=1e-12)
        np.testing.assert_allclose(C @ x + D * u, np.asarray(jnp.stack(ref)), rtol=0, atol=1e-12)
    T = 1.0 / 250
    phi, gamma = fcomp.zoh(jnp.asarray(A), jnp.asarray(B), T)
    Ad, Bd, *_ = scipy.signal.cont2discrete((A, B[:, None], C, D[:, None]), T, method="zoh")
    np.testing.assert_allclose(np.asarray(phi), Ad, rtol=0, atol=_ZOH_TOL)
    np.testing.assert_allclose(np.asarray(gamma), Bd[:, 0], rtol=0, atol=_ZOH_TOL)


def test_discrete_reference_equals_the_continuous_filter_at_the_frames():
    """A command held over each frame: the ZOH recursion equals the continuous filters
    integrated by DOP853 at every frame instant (the defining property of the exact ZOH)."""
    p = _params("controller.rate_hz=100")
    ref_fn = lambda xr, u: simulate.reference(p, xr, u)  # noqa: E731
    A, B, C, D = (np.asarray(m) for m in fcomp.linear_reference(ref_fn, jnp.float64))
    T = 0.01
    phi, gamma = (np.asarray(m) for m in fcomp.zoh(jnp.asarray(A), jnp.asarray(B), T))
    u = np.deg2rad([0.0, 40.0, 40.0, 10.0, -30.0, -30.0, 5.0] * 3)
    x = np.zeros(4)
    for k, uk in enumerate(u):
        sol = scipy.integrate.solve_ivp(lambda t, y, uk=uk: A @ y + B * uk, (0, T), x,
                                        method="DOP853", rtol=1e-12, atol=1e-12)
        x_next = phi @ x + gamma * uk
        np.testing.assert_allclose(x_next, sol.y[:, -1], rtol=0, atol=_DOP853_TOL, err_msg=k)
        x = x_next


# === the sampled law: held, delayed, the law's own sample =========================================
@pytest.fixture(scope="module")
def sampled_history():
    """500 Hz (n_T = 2 steps) with a 5 ms delay (n_d = 5 > n_T: the delay line spans frames),
    every step saved."""
    p = _params("controller.rate_hz=500", "controller.delay_s=0.005")
    assert p.env.sampled and p.env.delay_steps == 5
    values, status, (xs, sig) = jax.jit(lambda p: simulate.run(p, save_every=1))(p)
    assert int(status) == 0
    return p, xs, {k: np.asarray(v) for k, v in sig.items()}


@pytest.mark.slow
def test_sampled_command_is_held_over_each_period_and_delayed_by_whole_steps(sampled_history):
    p, _, sig = sampled_history
    law, applied = sig["law_output_m"], sig["mass_cmd_z_m"]
    n_T, n_d = 2, 5
    i = np.arange(len(law))
    changes = np.flatnonzero(np.diff(law) != 0) + 1
    assert len(changes) > 100  # the law really moves
    assert np.all(changes % n_T == 0)  # piecewise constant over each period, new at frames
    np.testing.assert_array_equal(applied[n_d:], law[:-n_d])  # exactly the delay, bit for bit
    np.testing.assert_array_equal(applied[:n_d], np.full(n_d, law[0]))  # bumpless start
    assert np.all((np.flatnonzero(np.diff(applied) != 0) + 1 - n_d) % n_T == 0)
    assert i[-1] == p.n_steps


def test_held_output_is_the_law_evaluated_at_the_frame_instant(sampled_history):
    """Recompute the roll law from the saved state at each frame instant (and the frame's
    reference): the held output is that value."""
    p, xs, sig = sampled_history
    frames = np.arange(0, p.n_steps, 2)[::25]
    law = jax.jit(jax.vmap(lambda x, ref, t: simulate.controller_command_m(
        p, x, simulate.measurement(p, x), ref, t)[0][1]))
    x = jax.tree_util.tree_map(lambda a: a[frames], xs)
    ref = Reference(jnp.asarray(sig["roll_ref_rad"][frames]),
                    jnp.asarray(sig["ref_rate_radps"][frames]),
                    jnp.asarray(sig["ref_acc_radps2"][frames]))
    again = np.asarray(law(x, ref, jnp.asarray(frames * p.dt_s)))
    np.testing.assert_allclose(again, sig["law_output_m"][frames], rtol=_LAW_RTOL, atol=1e-15)


def test_gain_factor_multiplies_the_command_exactly():
    p1 = _params()
    p2 = _params("controller.gain_factor=2.0")
    x = simulate.initial_state(p1)
    ref = Reference(*(jnp.asarray(v) for v in (0.3, 0.1, 0.05)))  # a nonzero tracking error
    r1 = simulate.controller_command_m(p1, x, simulate.measurement(p1, x), ref, 0.0)[0][1]
    r2 = simulate.controller_command_m(p2, x, simulate.measurement(p2, x), ref, 0.0)[0][1]
    assert float(r1) != 0.0 and float(r2) == 2.0 * float(r1)


# === defaults: the continuous law, bitwise ========================================================
# Metrics of campaigns/paper_nominal.yaml at commit 90ab077 (before the flight software): the
# default settings must reproduce them bit for bit (rate 0, no sensors, gain 1). Update only
# for a change meant to move the nominal trajectory. Moved on 2026-12-16: the
# command starts at the interpolated trigger time 12.383236 s instead of the step boundary
# 12.385 s (docs/model.md §10): overshoot +2.9e-6°, final error +4.2e-5°, mass +1.6e-5 m,
# min altitude −0.083 m, max q +5.8 Pa.
# (overshoot and peak mass offset re-pinned on 2026-12-24, night, when the maxima came to be
# taken over each step's dense output: 5e-9° and 2e-9 m above the sampled ones; the final error,
# the least altitude and the largest q, which did not move, are still the parent's)
_PARENT_NOMINAL = {"overshoot_deg": 0.006750092178535114, "final_error_deg": -0.005768946929550542,
                   "peak_mass_offset_m": 0.0557988976259702, "min_alt_m": 29364.193638369834,
                   "max_q_pa": 462673.00931807765}


@pytest.mark.slow
def test_default_flight_software_is_the_continuous_law_bitwise():
    sc = config.load_scenario(NOMINAL)
    explicit = config.load_scenario(NOMINAL, [
        "controller.rate_hz=0", "controller.delay_s=0", "controller.gain_factor=1",
        "sensors.roll.bias_deg=0", "sensors.rate_x.noise_dps=0", "sensors.altitude.lag_s=0"])
    p, q = config.to_params(sc), config.to_params(explicit)
    assert not (q.env.sampled or q.env.sensors) and q.env.delay_steps == 0
    values, status = _run(p)
    assert int(status) == 0
    for k, v in _PARENT_NOMINAL.items():
        assert float(values[k]) == v, (k, float(values[k]), v)


# === sensors ======================================================================================
def test_sensor_channels_land_where_they_are_named():
    s = types.Sensors(roll=types.AngleSensor(bias_rad=1.0), rate_x=types.RateSensor(
        bias_radps=2.0), velocity=types.VelocitySensor(bias_mps=3.0),
        altitude=types.AltitudeSensor(bias_m=4.0), pitch=types.AngleSensor(noise_rad=5.0))
    y = jnp.concatenate([jnp.zeros(6), jnp.array([3.0, 4.0, 0.0]), jnp.array([10.0])])
    n = jnp.ones(10)
    m = sensors.measure(s, y, y, n)
    np.testing.assert_allclose(np.asarray(m.euler_rad), [5.0, 0.0, 1.0])  # (pitch, yaw, roll)
    np.testing.assert_allclose(np.asarray(m.omega_radps), [2.0, 0.0, 0.0])
    np.testing.assert_allclose(np.asarray(m.vel_g_mps), [3.0 + 1.8, 4.0 + 2.4, 0.0])  # along v
    assert float(m.alt_m) == 14.0


def test_sensor_lag_is_a_first_order_lag():
    """The lag states integrated by the package's RK4 follow 1 − e^{−t/τ} for a unit step."""
    tau = 0.02
    s = types.Sensors(roll=types.AngleSensor(lag_s=tau))
    y = jnp.zeros(10).at[2].set(1.0)
    f = lambda p, x, t, c: (sensors.lag_rates(s, y, x), None)  # noqa: E731
    x, *_ = integrate.integrate(f, None, None, jnp.zeros(10), None, dt=1e-3, n_steps=100)
    z = -1e-3 / tau
    rk4 = 1.0 + z + z**2 / 2 + z**3 / 6 + z**4 / 24  # RK4's amplification factor on ẏ = λy
    assert abs(float(x[2]) - (1.0 - rk4**100)) < 1e-14  # exactly RK4 (round-off)
    assert abs(float(x[2]) - (1.0 - np.exp(-0.1 / tau))) < 5e-9  # 4th order: measured 1.8e-9
    assert float(jnp.sum(jnp.abs(x))) == float(x[2])  # the other channels have no lag: untouched
    assert float(sensors.lagged(s, y, x)[0]) == 0.0 and float(sensors.lagged(s, y, x)[2]) == x[2]


def test_sensor_noise_is_standard_normal_white_and_its_own_stream():
    key = config.sample_key_data(7, 3)
    n = np.asarray(jax.vmap(lambda k: sensors.noise(key, k, jnp.float64))(
        jnp.arange(4000, dtype=jnp.uint32)))
    for ch in range(10):
        assert scipy.stats.kstest(n[:, ch], "norm").pvalue > 1e-4, ch
        r = np.corrcoef(n[:-1, ch], n[1:, ch])[0, 1]
        assert abs(r) < 4.0 / np.sqrt(4000), (ch, r)  # white: no lag-one correlation
    from marv_jax.model import wind
    turb = np.asarray(wind.turbulence_noise(key, 5, jnp.float64))
    assert not np.any(np.isin(turb, n[5]))  # another stream than the turbulence's


@pytest.mark.slow
def test_roll_bias_offsets_the_final_roll_by_the_bias():
    """The loop holds the *measured* roll on the command: the true roll settles short by the
    bias (and the start is bumpless: the filters start on the first reading)."""
    base, _ = _run(config.to_params(config.load_scenario(NOMINAL)))  # 18 s: settled
    biased, status = _run(config.to_params(config.load_scenario(NOMINAL,
                                                                ["sensors.roll.bias_deg=0.1"])))
    assert int(status) == 0
    shift = float(biased["final_error_deg"]) - float(base["final_error_deg"])
    assert abs(shift + 0.1) < 2e-3, shift  # the loop's nonlinearity: measured 1e-4 on 18 s


# === validation at the YAML boundary ==============================================================
_BASE = "controller:\n  kind: tlc\n"


@pytest.mark.parametrize("text, key, phrase", [
    (_BASE + "  rate_hz: 300.0\n", "controller.rate_hz", "not a whole number"),
    (_BASE + "  rate_hz: 500.0\n  delay_s: 0.0015\n", "controller.delay_s", "whole number"),
    (_BASE + "  delay_s: 0.002\n", "controller.delay_s", "needs a sampled flight computer"),
    (_BASE + "  delay_s: -0.002\n", "controller.delay_s", "greater than or equal to 0"),
    ("controller:\n  kind: tlc_dob\n  rate_hz: 100.0\n", "controller.rate_hz",
     "continuous observer"),
    ("sensors:\n  roll:\n    noise_deg: -0.1\n", "sensors.roll.noise_deg",
     "greater than or equal to 0"),
    ("sensors:\n  gyro:\n    noise_dps: 0.1\n", "sensors.gyro", "Extra inputs"),
    ("sensors:\n  rate_x:\n    lag_s: 0.0015\n", "sensors.rate_x.lag_s", "shorter than 2 steps"),
    ("sensors:\n  roll:\n    noise_deg: 0.01\n  tick_s: 0.0015\n", "sensors.tick_s",
     "not a whole number"),
])
def test_bad_flight_software_is_refused_at_its_key(tmp_path, text, key, phrase):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    line = 1 + next(i for i, t in enumerate(text.splitlines())
                    if t.strip().startswith(key.split(".")[-1] + ":"))
    assert f"key '{key}' (line {line})" in msg and phrase in msg, msg


_CAMPAIGN = """name: bad
seed: 1
samples: 4
controller: {kind: tlc, rate_hz: 100.0}
sim: {duration_s: 0.1}
dispersions:
  - {path: aero.cy_alpha, dist: relative, pct: 10}
"""


@pytest.mark.parametrize("entry, phrase", [
    ("{path: controller.rate_hz, dist: uniform, low: 50, high: 500}", "as a list"),
    ("{path: controller.rate_hz, dist: choice, values: [100, 300]}", "300 Hz"),
    ("{path: controller.rate_hz, dist: choice, values: [0, 100]}", "continuous law"),
    ("{path: controller.delay_s, dist: choice, values: [0.0, 0.0025]}", "whole number"),
])
def test_bad_dispersed_flight_computer_is_refused_and_nothing_written(tmp_path, capsys, entry,
                                                                     phrase):
    path = tmp_path / "bad.yaml"
    path.write_text(_CAMPAIGN + f"  - {entry}\n")
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "key 'dispersions.1." in err and "(line 8)" in err and phrase in err, err
    assert not out.exists()


def test_dispersed_delay_sizes_the_delay_line(tmp_path):
    path = tmp_path / "ok.yaml"
    path.write_text(_CAMPAIGN + "  - {path: controller.delay_s, dist: choice, "
                    "values: [0.0, 0.004, 0.012]}\n")
    c = config.load_campaign(path)
    assert config.to_params(c, dispersed=["controller.delay_s"]).env.delay_steps == 12
