"""The strapdown-INS navigation solution (docs/model.md §7d): the gyro model checked independently
(its Allan deviation with allantools), the attitude-error kinematics against the exact DCMs, the
error growth (ARW·√t, b·t), the zero-error INS against the truth, and the YAML boundary."""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import allantools
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax import cli
from marv_jax.model import sensors, simulate, types
from marv_jax.numerics import integrate
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
SHORT = ("initial.alt_m=36000", "sim.duration_s=2.5")  # as tests/model/test_flight_software.py
DEG = np.pi / 180.0
RTS = DEG / 60.0  # 1 °/√h in rad/√s
DPH = DEG / 3600.0  # 1 °/h in rad/s


def _ins(**kw) -> types.Ins:
    return dataclasses.replace(types.Ins(), **kw)


@functools.partial(jax.jit, static_argnames=("n", "tick_s"))
def _error_walk(ins, key, omega, n: int, tick_s: float):
    """The INS's error states over n ticks, one run step per tick (the noise held over it,
    drawn by the model's own counter-based ``sensors.ins_noise``), from ``ins_initial``:
    δφ (n, 3) at the end of each tick and the final bias. The model's own functions: the
    navigation computer's step ``sensors.ins_step``, as the run takes it."""
    att0, bias0 = sensors.ins_initial(ins, key, jnp.float64)

    def step(x, k):
        noise = sensors.ins_noise(key, k, jnp.float64)
        x_next = sensors.ins_step(ins, omega, omega, x[0], x[1], noise, tick_s, tick_s)
        return x_next, x_next[0]

    x, att = jax.lax.scan(step, (att0, bias0), jnp.arange(n, dtype=jnp.uint32))
    return att, x[1]


# === the gyro model, independently: Allan deviation (IEEE Std 952) ================================
# 2^19 ticks of 10 ms (87 min of data), seeded. The tolerances follow the overlapping estimator's
# spread at the cluster counts used: at τ ≤ 1 s there are ≥ 5000 independent clusters (relative
# σ ≤ 1.4 %: 5 % is 3.5 σ); at the bias-instability peak (τ ≈ 19 s, 276 clusters) the relative
# σ is ≈ 1/√(2·276)·√(~3) ≈ 7 % for a correlated process (15 % ≈ 2 σ of the non-overlapping
# worst case; measured 1–4 %).
_N_ALLAN = 2**19
_TICK = 0.01


def _oadev(att_rad, taus):
    """Overlapping Allan deviation of the rate error from the integrated angle (phase data)."""
    phase = np.concatenate([[0.0], np.asarray(att_rad)])
    t, dev, _, _ = allantools.oadev(phase, rate=1.0 / _TICK, data_type="phase", taus=taus)
    return t, dev


def test_allan_deviation_follows_the_angle_random_walk():
    """White rate noise of ARW N: σ_A(τ) = N/√τ (slope −½), at N = 0.15 °/√h (tactical)."""
    arw = 0.15 * RTS
    ins = _ins(arw_rad_rts=arw, bias_instability_radps=0.0)
    att, _ = _error_walk(ins, config.sample_key_data(11, 0), jnp.zeros(3), _N_ALLAN, _TICK)
    taus = np.array([0.01, 0.1, 1.0])
    for axis in range(3):
        t, dev = _oadev(att[:, axis], taus)
        np.testing.assert_allclose(dev, arw / np.sqrt(t), rtol=0.05, err_msg=f"axis {axis}")


def test_allan_deviation_has_the_bias_instability_floor():
    """The Gauss–Markov bias of B = 3 °/h, τ_BI = 10 s: the Allan deviation peaks at the flicker
    floor 0.664 B near τ = 1.89 τ_BI, and follows the GM's closed form at 2 s and 100 s."""
    B, tau_bi = 3.0 * DPH, 10.0
    ins = _ins(bias_instability_radps=B, bias_tau_s=tau_bi)
    att, _ = _error_walk(ins, config.sample_key_data(12, 0), jnp.zeros(3), _N_ALLAN, _TICK)
    sigma = float(sensors.gm_sigma_radps(ins))
    assert abs(sigma * sensors.GM_ALLAN_PEAK - sensors.FLICKER_FLOOR * B) < 1e-18
    taus = np.geomspace(2.0, 100.0, 25)
    x = taus / tau_bi
    gm = sigma * np.sqrt((2 * x - 3 + 4 * np.exp(-x) - np.exp(-2 * x)) / x**2)
    for axis in range(3):
        t, dev = _oadev(att[:, axis], taus)
        i = int(np.argmax(dev))
        assert abs(dev[i] / (0.664 * B) - 1.0) < 0.15, (axis, dev[i] / B)
        assert 1.0 < t[i] / tau_bi < 4.0, (axis, t[i])  # the peak is flat: a loose bracket
        np.testing.assert_allclose(dev, gm, rtol=0.15, err_msg=f"axis {axis}")


# === the attitude error ===========================================================================
def test_attitude_error_grows_like_bias_times_t():
    """A turn-on bias alone (no rotation): δφ = b₀ t, exact for the step's trapezoid on a
    constant rate (the only error is the sum's round-off: 1e-12 relative over 1000 steps)."""
    ins = _ins(turn_on_bias_x_radps=10 * DPH, turn_on_bias_y_radps=-3 * DPH,
               turn_on_bias_z_radps=1 * DPH, bias_instability_radps=0.0)
    att, _ = _error_walk(ins, config.sample_key_data(1, 0), jnp.zeros(3), 1000, _TICK)
    b0 = np.array([10.0, -3.0, 1.0]) * DPH
    np.testing.assert_allclose(np.asarray(att[-1]), b0 * 1000 * _TICK, rtol=1e-12)


def test_attitude_error_grows_like_arw_root_t():
    """ARW alone, 200 runs (keys), spinning at a constant ω (the −ω × δφ term rotates the error
    but keeps its norm): E|δφ(t)|² = 3 N² t at t = 5 s and 20 s. 600 pooled squares: the sample
    mean's relative σ is √(2/600) ≈ 5.8 %, the tolerance 20 % (3.4 σ)."""
    arw = 0.15 * RTS
    ins = _ins(arw_rad_rts=arw, bias_instability_radps=0.0)
    keys = jnp.stack([jnp.asarray(config.sample_key_data(3, i)) for i in range(200)])
    omega = jnp.array([2.0, 0.5, -1.0])
    att, _ = jax.vmap(lambda k: _error_walk(ins, k, omega, 2000, _TICK))(keys)
    for n in (500, 2000):
        msq = float(jnp.mean(jnp.sum(att[:, n - 1] ** 2, axis=-1)))
        assert abs(msq / (3 * arw**2 * n * _TICK) - 1.0) < 0.20, (n, msq)


def test_small_angle_error_kinematics_match_the_exact_dcms():
    """δφ̇ = ε − ω × δφ against the exact error DCM E = Ĉ_g^b (C_g^b)ᵀ, both attitudes integrated
    as DCMs (Ċ = −[ω×] C, the navigated one with ω + ε) through a coning motion: the model's
    exp(−[δφ×]) equals E to O(|δφ|²) (|δφ| ≈ 1e-3 rad here: the tolerance 2e-6), while dropping
    the −ω × δφ term is wrong at O(|δφ|) (checked, so the test can fail)."""
    ins = _ins(turn_on_bias_x_radps=2e-4, turn_on_bias_y_radps=-1e-4, turn_on_bias_z_radps=1.5e-4,
               scale_factor_x=1e-4, misalignment_yz_rad=2e-4, bias_instability_radps=0.0)
    sk = sensors._skew

    def omega(t):
        return jnp.stack([3.0 + 0.0 * t, 2.0 * jnp.sin(4.0 * t), 2.0 * jnp.cos(4.0 * t)])

    def f(_, x, t, c):
        C, C_hat, att = x
        w = omega(t)
        eps = sensors.gyro_error_radps(ins, w, jnp.zeros(3), jnp.zeros(6), 1.0)
        d_att, _ = sensors.ins_rates(ins, w, att, jnp.zeros(3), jnp.zeros(6), 1.0)
        return (-sk(w) @ C, -sk(w + eps) @ C_hat, d_att), None

    C0 = jnp.eye(3)
    x, *_ = integrate.integrate(f, None, None, (C0, C0, jnp.zeros(3)), None, dt=1e-3,
                                n_steps=5000)
    C, C_hat, att = (np.asarray(v) for v in x)
    E = C_hat @ C.T
    assert 5e-4 < np.linalg.norm(att) < 2e-3
    np.testing.assert_allclose(np.asarray(sensors.error_rotation(jnp.asarray(att))), E,
                               rtol=0, atol=2e-6)
    # without the transport term the error is the integral of ε alone: wrong at O(|δφ|)
    naive = np.asarray(sensors.error_rotation(jnp.asarray(
        np.array([2e-4, -1e-4, 1.5e-4]) * 5.0)))
    assert np.abs(naive - E).max() > 1e-4


# the navigation computer's step against RK4 at 1/20 of its step: second order, so halving
# dt quarters the error (ratio 4 ± 0.4: the next order's share at these steps is ≤ 5 %)
_ORDER_TOL = 0.4


def test_ins_step_is_second_order_through_a_coning_motion():
    """``sensors.ins_step`` (the run's once-a-step update, ω at both ends of the step) through
    the coning motion above, 5 s with scale-factor, misalignment and bias errors: against RK4
    of ``ins_rates`` at 0.1 ms its error falls by 4× per halving of dt (Heun's second order;
    measured 3.95, 3.97), and at the run's 2 ms, with |ω| ≈ 3.6 rad/s (five times the roll
    manoeuvre's), it is < 1e-7 rad on |δφ| ≈ 1e-3 rad (measured 3e-8): a tenth of the
    O(|δφ|²) ≈ 1e-6 rad the first-order kinematics drop."""
    ins = _ins(turn_on_bias_x_radps=2e-4, turn_on_bias_y_radps=-1e-4, turn_on_bias_z_radps=1.5e-4,
               scale_factor_x=1e-4, misalignment_yz_rad=2e-4, bias_instability_radps=0.0)
    T = 5.0

    def omega(t):
        return jnp.stack([3.0 + 0.0 * t, 2.0 * jnp.sin(4.0 * t), 2.0 * jnp.cos(4.0 * t)])

    def f(_, x, t, c):
        return sensors.ins_rates(ins, omega(t), x[0], x[1], jnp.zeros(6), 1.0), None

    zero = (jnp.zeros(3), jnp.zeros(3))
    ref, *_ = integrate.integrate(f, None, None, zero, None, dt=1e-4, n_steps=int(T / 1e-4))

    def stepped(dt):
        def step(x, i):
            t = i * dt
            return sensors.ins_step(ins, omega(t), omega(t + dt), x[0], x[1], jnp.zeros(6), 1.0,
                                    dt), None
        return jax.lax.scan(step, zero, jnp.arange(round(T / dt)))[0]

    errs = [float(np.linalg.norm(np.asarray(stepped(dt)[0]) - np.asarray(ref[0])))
            for dt in (4e-3, 2e-3, 1e-3)]
    assert 5e-4 < float(np.linalg.norm(np.asarray(ref[0]))) < 2e-3
    assert errs[1] < 1e-7, errs
    for coarse, fine in zip(errs[:-1], errs[1:], strict=True):
        assert abs(coarse / fine - 4.0) < _ORDER_TOL, errs


def test_navigated_euler_is_the_rotated_attitude():
    """The exact reference (navigated_euler_exact): zero error reads the true angles (round-off;
    roll past 180° without a 2π jump); a small roll-axis error δφ_x adds to the roll when pitch
    and yaw are 0. The model's first-order reading (navigated_euler) does the same exactly."""
    from marv_jax.model.kinematics import dcm_ground_to_body
    for euler in ([0.3, -0.2, 3.5], [-0.1, 0.4, -2.0], [0.0, 0.0, 0.7]):
        e = jnp.asarray(euler)
        got = sensors.navigated_euler_exact(dcm_ground_to_body(e), e, jnp.zeros(3))
        np.testing.assert_allclose(np.asarray(got), euler, rtol=0, atol=1e-15)
        assert np.array_equal(np.asarray(sensors.navigated_euler(e, jnp.zeros(3))), euler)
    e = jnp.array([0.0, 0.0, 0.7])
    got = sensors.navigated_euler_exact(dcm_ground_to_body(e), e, jnp.array([1e-3, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(got), [0.0, 0.0, 0.701], rtol=0, atol=1e-15)
    got = sensors.navigated_euler(e, jnp.array([1e-3, 0.0, 0.0]))
    np.testing.assert_allclose(np.asarray(got), [0.0, 0.0, 0.701], rtol=0, atol=1e-15)


def test_first_order_navigated_euler_is_within_the_error_models_order():
    """Θ + E(Θ) δφ against the Euler angles of exp(−[δφ×]) C_g^b, 300 random attitudes
    (|ϑ| ≤ 1.2 rad) and |δφ| from 1e-5 to 3e-3 rad (3σ of a 0.05° alignment and more): the
    difference is O(|δφ|²/cos²ϑ), bounded here by 1 × that (measured 0.45×) — the order the
    error kinematics already drop (exp(−[δφ×]) ≈ E to O(|δφ|²):
    test_small_angle_error_kinematics_match_the_exact_dcms); and the first-order term is
    really there: without it the error is |δφ|-sized (checked, so the test can fail)."""
    from marv_jax.model.kinematics import dcm_ground_to_body
    rng = np.random.default_rng(0)
    for _ in range(300):
        e = rng.uniform([-1.2, -3.0, -3.1], [1.2, 3.0, 3.1])
        d = rng.normal(size=3)
        d *= rng.uniform(1e-5, 3e-3) / np.linalg.norm(d)
        exact = np.asarray(sensors.navigated_euler_exact(dcm_ground_to_body(jnp.asarray(e)),
                                                         jnp.asarray(e), jnp.asarray(d)))
        first = np.asarray(sensors.navigated_euler(jnp.asarray(e), jnp.asarray(d)))
        bound = np.linalg.norm(d) ** 2 / np.cos(e[0]) ** 2
        assert np.abs(first - exact).max() <= bound, (e, d)
        assert np.abs(e - exact).max() > 0.3 * np.linalg.norm(d)


def test_gyro_quantisation_rounds_to_the_rate_quantum():
    ins = _ins(quantum_rad=1e-6)  # 1 µrad per count over a 1 ms tick: 1 mrad/s
    w = sensors.gyro_reading_radps(ins, jnp.array([0.01234, -0.00051, 0.0]), jnp.zeros(3), 1e-3)
    np.testing.assert_allclose(np.asarray(w), [0.012, -0.001, 0.0], rtol=0, atol=1e-15)
    none = sensors.gyro_reading_radps(_ins(), jnp.array([0.01234, 0.0, 0.0]), jnp.zeros(3), 1e-3)
    assert float(none[0]) == 0.01234


@pytest.mark.parametrize("tick_s", [0.001, 0.002])
def test_held_noise_is_each_ticks_own_draw_across_blocks(tick_s):
    """The carry's held noise, read from blocks of INS_NOISE_BLOCK ticks drawn at once
    (simulate.held_ins_noise), is bit for bit ``sensors.ins_noise`` of the step's tick, across
    block boundaries and with a tick of two steps (docs/model.md §7d)."""
    p = _params("sensors.model=ins", "sensors.ins.grade=tactical", f"sensors.tick_s={tick_s}")
    n_steps = int(2.5 * sensors.INS_NOISE_BLOCK * round(tick_s / p.dt_s))
    d0 = simulate.initial_discrete(p)
    assert np.array_equal(np.asarray(d0.ins_noise), np.asarray(d0.ins_noise_block[0]))

    @jax.jit
    def held(block):
        def step(block, i):
            noise, block = simulate.held_ins_noise(p, block, i * p.dt_s)
            return block, noise
        return jax.lax.scan(step, block, jnp.arange(1, n_steps + 1))[1]

    ticks = np.arange(1, n_steps + 1) // round(tick_s / p.dt_s)
    own = np.stack([np.asarray(sensors.ins_noise(p.key, int(k), jnp.float64)) for k in ticks])
    assert np.array_equal(np.asarray(held(d0.ins_noise_block)), own)


# === in the loop ==================================================================================
@jax.jit
def _run(p):
    return simulate.run(p)[:2]


def _params(*sets):
    return config.to_params(config.load_scenario(NOMINAL, list(SHORT) + list(sets)))


def test_ins_without_errors_reads_the_truth():
    """grade custom, every error 0: the reading is the truth to round-off at t = 0, and the run
    matches the one without sensors to round-off (the Euler angles pass through a DCM and back:
    measured 6e-15° on the final error; 1e-9 relative leaves room for the loop's amplification)."""
    p = _params("sensors.model=ins", "sensors.ins.grade=custom")
    assert p.env.sensors and simulate.ins_on(p)
    x = simulate.initial_state(p)
    m = simulate.measurement(p, x, jnp.zeros(10), simulate.ins_of(simulate.initial_discrete(p)))
    np.testing.assert_allclose(np.asarray(m.euler_rad), np.asarray(x.euler_rad), rtol=0,
                               atol=1e-15)
    assert np.array_equal(np.asarray(m.omega_radps), np.asarray(x.omega_radps))
    truth, _ = _run(_params())
    ins, status = _run(p)
    assert int(status) == 0
    for k in ("final_error_deg", "peak_mass_offset_m", "min_alt_m", "max_q_pa"):
        np.testing.assert_allclose(float(ins[k]), float(truth[k]), rtol=1e-9, atol=1e-12,
                                   err_msg=k)


def test_roll_gyro_bias_drifts_the_final_roll_by_b_t():
    """A roll-gyro turn-on bias of 100 °/h: the loop holds the navigated roll, so the true roll
    ends short by ≈ b·t (0.069° at 2.5 s; the tolerance 10 % covers the loop's lag behind a
    drifting reading and the cross-axis coupling through the coning rates)."""
    base, _ = _run(_params("sensors.model=ins", "sensors.ins.grade=custom"))
    biased, status = _run(_params("sensors.model=ins", "sensors.ins.grade=custom",
                                  "sensors.ins.turn_on_bias_x_dph=100"))
    assert int(status) == 0
    shift = float(biased["final_error_deg"]) - float(base["final_error_deg"])
    assert abs(shift / (-100.0 / 3600.0 * 2.5) - 1.0) < 0.10, shift


def test_ins_runs_on_the_sampled_flight_computer():
    p = _params("sensors.model=ins", "sensors.ins.grade=tactical", "controller.rate_hz=100")
    assert p.env.sampled and p.env.sensors
    values, status = _run(p)
    assert int(status) == 0 and np.isfinite(float(values["final_error_deg"]))


# === the YAML boundary ============================================================================
def test_grades_fill_what_the_file_leaves_unset():
    sc = config.load_scenario(NOMINAL, ["sensors.model=ins", "sensors.ins.grade=tactical",
                                        "sensors.ins.arw_deg_rthr=0.2"])
    assert sc.sensors.ins.arw_deg_rthr == 0.2  # the file's number wins
    assert sc.sensors.ins.bias_instability_dph == 3.0 and sc.sensors.ins.bias_tau_s == 300.0
    p = config.to_params(sc)
    assert abs(float(p.sensors.ins.arw_rad_rts) - 0.2 * RTS) < 1e-18
    assert abs(float(p.sensors.ins.bias_instability_radps) - 3.0 * DPH) < 1e-20
    nav = config.load_scenario(NOMINAL, ["sensors.model=ins"])  # the default grade
    assert (nav.sensors.ins.arw_deg_rthr, nav.sensors.ins.bias_instability_dph) == (0.003, 0.005)
    custom = config.load_scenario(NOMINAL, ["sensors.model=ins", "sensors.ins.grade=custom"])
    assert custom.sensors.ins.arw_deg_rthr == 0.0
    again = config.validate(config.Scenario, config.resolved_dict(sc), "<resolved>")
    assert config.resolved_dict(again) == config.resolved_dict(sc)  # reproducible


def test_white_is_the_default_and_its_resolved_dict_is_unchanged():
    """The default stays ``white`` with the sensors off, and its resolved scenario (and so every
    config hash) holds no INS key: what it was before the INS existed."""
    sc = config.load_scenario(NOMINAL)
    assert sc.sensors.model == "white" and not config.sensors_on(sc)
    assert set(config.resolved_dict(sc)["sensors"]) == {
        "roll", "pitch", "yaw", "rate_x", "rate_y", "rate_z", "velocity", "altitude", "tick_s"}
    assert config.sensors_on(config.load_scenario(NOMINAL, ["sensors.model=ins"]))


_INS = "sensors:\n  model: ins\n"


@pytest.mark.parametrize("text, key, phrase", [
    ("sensors:\n  model: kalman\n", "sensors.model", "Input should be"),
    (_INS + "  ins:\n    grade: strategic\n", "sensors.ins.grade", "Input should be"),
    (_INS + "  ins:\n    arw_deg_rthr: -0.1\n", "sensors.ins.arw_deg_rthr",
     "greater than or equal to 0"),
    (_INS + "  ins:\n    bias_instability_dph: -1\n", "sensors.ins.bias_instability_dph",
     "greater than or equal to 0"),
    (_INS + "  ins:\n    bias_tau_s: 0\n", "sensors.ins.bias_tau_s", "greater than 0"),
    (_INS + "  ins:\n    bias_tau_s: -5\n", "sensors.ins.bias_tau_s", "greater than 0"),
    (_INS + "  ins:\n    quantum_arcsec: -1\n", "sensors.ins.quantum_arcsec",
     "greater than or equal to 0"),
    ("sensors:\n  ins:\n    arw_deg_rthr: 0.1\n", "sensors.ins.arw_deg_rthr",
     "needs sensors.model: ins"),
    (_INS + "  roll:\n    bias_deg: 0.1\n", "sensors.roll.bias_deg", "are the INS's"),
    (_INS + "  tick_s: 0.0015\n", "sensors.tick_s", "not a whole number"),
])
def test_bad_ins_is_refused_at_its_key(tmp_path, text, key, phrase):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    line = 1 + max(i for i, t in enumerate(text.splitlines())
                   if t.strip().startswith(key.split(".")[-1] + ":"))
    assert f"key '{key}' (line {line})" in msg and phrase in msg, msg


def test_bad_ins_exits_2_naming_the_key(tmp_path, capsys):
    path = tmp_path / "bad.yaml"
    path.write_text("name: bad\nsim: {duration_s: 0.1}\n" + _INS + "  ins:\n    grade: gold\n")
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "key 'sensors.ins.grade' (line 6)" in err, err
