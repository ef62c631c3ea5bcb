"""Environment tests (docs/model.md §3a–3d, §10a): the trim to the air, layered wind and density
profiles, the 1 − cosine gust, Dryden turbulence, failure onset, bad input and the sample keys.

Independent references: closed forms (the Table 1 envelope, the gust shape, the crosswind
sideslip), scipy.stats (uniform and normal marginals), scipy.signal.welch and scipy.integrate.quad
(the Dryden spectra, written out below from docs/model.md §3d), and the statistics of a
Gauss–Markov sequence.

Cost: each static structure of ``simulate.run`` is one XLA compilation (5–15 s on 2 cores), so
the flights share five of them. The nominal case (``_NOMINAL_EXTRAS``) switches a layered density
and a pulse gust on with zero-effect leaves (σ_ρ = 0: the factor is exp(0) = 1 exactly; A = 0:
the gust adds 0 · ê), so one compilation serves the trim comparison (§3a), the layered density
(§3b) and the gust (§3c) by changing leaves only; its ground-trimmed twin has the same extras.
The turbulence statistics come from one vmapped run over sample keys (the third); the paper's
literal case is the fourth, the 2 ms turbulence run the fifth (dt and the step count are static).
"""

from __future__ import annotations

import dataclasses
import functools
import math
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy import signal, stats
from scipy.integrate import cumulative_simpson, quad
from scipy.linalg import solve_discrete_lyapunov

import marv_jax  # noqa: F401  (enables float64)
from marv_jax import cli
from marv_jax.engine import kernel, sampling
from marv_jax.model import aero, atmosphere, columns, kinematics, metrics, simulate, types, wind
from marv_jax.model.vehicle import trim_alpha_rad
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
LITERAL = ROOT / "campaigns" / "paper_literal.yaml"
TRIM = ROOT / "campaigns" / "checks" / "trim_50km.yaml"
TURBULENCE = ROOT / "campaigns" / "checks" / "turbulence.yaml"

# --- Tolerances (each with the value measured when it was set) -----------------------------------
# Trim (§3a): a closed-form attitude, then a DCM and two atan2: float64 round-off only.
_TRIM_TOL_RAD = 1e-12  # |α_air − α_trim − offset|, |β_air|: ≤ 7e-17 measured
_DCM_TOL = 1e-15  # C_g^b of kinematics (trig's fdlibm polynomials) vs numpy's: a few ulp
_WIND_EXACT_MPS = 1e-12  # winds at h0 from two evaluations (120·cos 90°, jit vs numpy): rounding
_SENSITIVE_RAD = 1e-4  # a trim that missed part of the wind is off by more (≥ 8e-3 measured)
# Nominal case in a 90° envelope crosswind (§3a): the 2 m/s rate limit of the servo.
_RATE_FRACTION = 0.5  # peak |ṙ| < half the limit with the air trim: 0.750 m/s measured
# Layered profiles (§3b): sample statistics over _N_KEYS independent profiles. Each check allows
# _N_SE standard errors, estimated from the spread of the per-profile estimates (profiles are
# independent; the knots inside one are not). The draws are deterministic, so so is the verdict.
_N_KEYS = 20_000
_N_SE = 4.0
_KS_P_MIN = 1e-3  # uniform speed factor: p = 0.21 measured; the first latent knot: p = 0.43
_ENVELOPE_RTOL = 1e-12  # |w| ≤ k_w W(h) between knots: convexity, so round-off only
# Gust (§3c): trig.cos is fdlibm's polynomial, within 1–2 ulp of libm's cos; times A/2 = 15 m/s
# that is ≤ 1e-14 m/s, so 1e-12 leaves a 100× margin and still catches any wrong shape.
_GUST_TOL_MPS = 1e-12  # 3.6e-15 measured
_WIND_SIGNAL_TOL_MPS = 1e-11  # recorded wind vs profile + gust(s) ê: 2.8e-14 measured
# s(t) − s(t_on) vs Simpson's rule on the recorded |v_a| (1 ms samples): the quadrature error
# where the pulse's second derivative jumps (its start and end) is ~dt³·A(πV/d)²/2 ≈ 3e-5 m; RK4's
# own error on s is far below that.
_GUST_DIST_TOL_M = 1e-3  # 1.3e-7 m measured
# Dryden turbulence (§3d) on campaigns/checks/turbulence.yaml: _N_TURB samples of its duration,
# saved every _TURB_SAVE_EVERY steps (2 ms: Nyquist 1571 rad/s, where Φ_u is 7e-5 of Φ_u(0)).
_N_TURB = 32
_TURB_SAVE_EVERY = 2
# Mean square about the known mean 0: relative standard error √(2 I/T), T the total time flown
# and I = ∫ρ(t)² dt over all lags: τ for u (ρ = e^{−|t|/τ}), 0.625 τ for v and w
# (ρ = (1 − |t|/2τ) e^{−|t|/τ}). 32 × 16 s = 512 s = 6700 τ: 1.7 % (u), 1.4 % (v, w).
_VAR_INTEGRAL_TAU = {"u": 1.0, "v": 0.625, "w": 0.625}
# The white noise is held over a tick T_n (§3d): the variance dips inside each tick and is ≈ σ²
# only at its start. Its exact value at the saved phases (0 and 2 ms of the 4 ms tick) follows
# from the filter ODEs of §3d with piecewise-constant noise (exact discretisation, below): 0.987 σ²
# for u, 0.981 σ² for v and w. That is the value compared. (The time average over the whole
# tick, 1 − T_n/3τ for u, equals ∫Φ(ω) sinc²(ωT_n/2) dω: checked too.)
_HELD_AVERAGE_RTOL = 1e-6  # exact discretisation vs quad of Φ sinc², 2000 phases: 1e-8 measured
# Welch (one-sided, per rad/s), segments of _NPERSEG samples (2.048 s: Δω = 3.07 rad/s), no
# detrending (the mean is known to be 0; subtracting each segment's mean biases the first bins
# low), averaged over bands from the first bin to 7× the corner V/L = 13.1 rad/s. Below 3 rad/s
# Φ is flat to 5 % and would need 30 s segments to resolve. A band of width B averages about
# B·T/2π independent spectral cells: standard errors 3.7 % ([3, 12) rad/s), 3.2 %, 2.2 %, 1.6 %
# (the spread of the 32 samples gives 3.4 %, 3.8 %, 2.5 %, 1.7 % at most). Bias: Hann leakage at
# Δω ≪ V/L, and the held noise (sinc² ≥ 0.988 at 96 rad/s), ≤ 1.2 %. ±15 % is ≈ 4 standard
# errors of the widest-spread band plus the bias.
_NPERSEG = 1024
_PSD_BANDS_RADPS = (3.0, 12.0, 24.0, 48.0, 96.0)
_PSD_RTOL = 0.15  # band ratios 0.950 … 1.030 measured (worst: v, 3–12 rad/s)
# Cross-correlation of independent components: standard error √(I_ab/T), I_ab = ∫ρ_a ρ_b dt:
# 0.75 τ (u with v or w), 0.625 τ (v with w).
_CROSS_INTEGRAL_TAU = {("u", "v"): 0.75, ("u", "w"): 0.75, ("v", "w"): 0.625}
# dt = 1 ms vs 2 ms (tick 4 ms, a whole number of both): the same noise, so only RK4's error on a
# linear filter remains, ~(aΔt)⁴/120 × |x − drive| ≈ 4e-9 σ-units at 2 ms (a = V/L).
_DT_TOL_MPS = 1e-6  # 5.5e-8 m/s measured; another seed differs by ~σ = 2 m/s
_AXES_TOL_MPS = 1e-12  # turbulence in ground axes vs (u, −w, v) for level flight along x_g
_QUAD_TOL = 1e-9  # ∫Φ dω = σ²: quad's own accuracy
_PSD_FORMULA_RTOL = 1e-14  # wind.dryden_psd vs the formula written here: rounding only
# Layered density: ρ = k_ρ exp(σ_ρ z(h)) ρ_US76(h) inside the run, recomputed here from the draws.
_Q_RTOL = 1e-12  # 4.4e-16 measured
# Paper Table 1 (docs/model.md §3), written out independently of the package.
_TABLE1_ALT_KM = [1, 3, 5, 7, 9, 11, 12, 13, 14, 15, 20, 30, 40, 50, 80]
_TABLE1_W_MPS = [28, 38, 56, 68, 88, 88, 92, 88, 88, 70, 41, 60, 90, 120, 120]

# The nominal case in the paper's 90° crosswind, 1 s (the trigger at 200 kPa comes at ≈ 12 s, so
# the roll is held at 0: the mass only fights the start), with the zero-effect extras above.
_CROSSWIND = ["wind.scale=1", "wind.azimuth_deg=90", "sim.duration_s=1.0"]
_NOMINAL_EXTRAS = ["atmosphere.model=layered", "atmosphere.layered_std=0", "gust.shape=pulse",
                   "gust.onset=time", "gust.amplitude_mps=0", "gust.onset_time_s=0.2"]


# --- Compiled once per session --------------------------------------------------------------------
_run = jax.jit(simulate.run, static_argnames=("save_every",))


def _with_draws(p):
    """``p`` with its layered knots drawn, as ``simulate.run`` does before it integrates."""
    if simulate.random_environment(p):
        p = dataclasses.replace(p, draws=wind.draw(p.wind, p.atmosphere, p.key, jnp.float64))
    return p


@jax.jit
def _start(p):
    """The state at t = 0 and the air it meets: (euler, v_g, w total, w mean, C_g^b (v_g − w))."""
    p = _with_draws(p)
    x = simulate.initial_state(p)
    gust = x.gust_dist_m if simulate.gust_on(p) else None
    w, w_mean, _ = simulate.air_motion(p, x.pos_g_m[1], x.vel_g_mps, x.turb, gust)
    C = kinematics.dcm_ground_to_body(x.euler_rad)
    return x.euler_rad, x.vel_g_mps, w, w_mean, C @ (x.vel_g_mps - w)


_draw_batch = jax.jit(jax.vmap(lambda key, w, a: wind.draw(w, a, key, jnp.float64),
                               in_axes=(0, None, None)))
_profile_batch = jax.jit(jax.vmap(jax.vmap(lambda w, d, h: wind.profile_wind_g(w, d, h),
                                           in_axes=(None, None, 0)), in_axes=(None, 0, None)))
_gauss_markov_batch = jax.jit(jax.vmap(lambda k, rho: wind.gauss_markov(
    wind.sample_key(k), 80, rho, jnp.float64), in_axes=(0, None)))
_gust_speed = jax.jit(jax.vmap(wind.gust_speed_mps, in_axes=(None, 0)))
_us76_density = jax.jit(lambda h: atmosphere.us76(h)[0])
_dcm = jax.jit(kinematics.dcm_ground_to_body)
_air_data = jax.jit(aero.air_data)
_draw_one = jax.jit(lambda p: wind.draw(p.wind, p.atmosphere, p.key, jnp.float64))
_profile_one = jax.jit(wind.profile_wind_g)
_sigma = jax.jit(wind.turbulence_sigma_mps)


@jax.jit
def _q_at_start(p):
    """q of the first evaluation of the vector field (t = 0)."""
    p = _with_draws(p)
    _, sig = simulate.vector_field(p, simulate.initial_state(p), 0.0, simulate.initial_discrete(p))
    return sig["q_pa"]


def _same_leaves(a, b):
    la, lb = jax.tree_util.tree_leaves(a), jax.tree_util.tree_leaves(b)
    return (jax.tree_util.tree_structure(a) == jax.tree_util.tree_structure(b)
            and all(np.array_equal(x, y) for x, y in zip(la, lb, strict=True)))


def _params(path, *overrides, nominal=None):
    return config.to_params(config.load_scenario(path, list(overrides)), nominal=nominal)


def _flight(p, save_every=1):
    values, status, history = jax.device_get(_run(p, save_every=save_every))
    return {k: float(v) for k, v in values.items()}, columns.STATUS_NAMES[int(status)], history


def _angles(v_b):
    """(α, β) of a body-axes air velocity, numpy (docs/model.md §1)."""
    v = np.asarray(v_b)
    return -np.arctan2(v[1], v[0]), np.arcsin(v[2] / np.linalg.norm(v))


def _dcm_numpy(euler):
    """C_g^b = R_x(γ) R_z(ϑ) R_y(ψ), euler = (ϑ, ψ, γ), from docs/model.md §1."""
    th, ps, ga = (float(a) for a in euler)
    ry = np.array([[np.cos(ps), 0, -np.sin(ps)], [0, 1, 0], [np.sin(ps), 0, np.cos(ps)]])
    rz = np.array([[np.cos(th), np.sin(th), 0], [-np.sin(th), np.cos(th), 0], [0, 0, 1]])
    rx = np.array([[1, 0, 0], [0, np.cos(ga), np.sin(ga)], [0, -np.sin(ga), np.cos(ga)]])
    return rx @ rz @ ry


def _envelope(alt_m):
    return np.interp(np.asarray(alt_m) / 1000.0, _TABLE1_ALT_KM, _TABLE1_W_MPS)


# === 1. The trim to the air (§3a) ===============================================================
_ROLLED = ["initial.roll_deg=20", "initial.alpha_offset_deg=1.5"]


def _check_trimmed_to_air(p):
    euler, v_g, w, w_mean, v_b = jax.device_get(_start(p))
    np.testing.assert_allclose(_dcm_numpy(euler), np.asarray(_dcm(euler)), rtol=0, atol=_DCM_TOL)
    alpha, beta = _angles(_dcm_numpy(euler) @ (v_g - w))
    alpha_code, beta_code = (float(a) for a in _air_data(v_b)[1:])
    target = float(trim_alpha_rad(p.aero) + p.initial.alpha_offset_rad)
    for a, b in ((alpha, beta), (alpha_code, beta_code)):
        assert abs(a - target) < _TRIM_TOL_RAD and abs(b) < _TRIM_TOL_RAD, (a - target, b)
    return euler, v_g, w, w_mean


def test_trim_to_air_in_steady_crosswind():
    p = _params(TRIM, "wind.scale=1", "wind.azimuth_deg=90", *_ROLLED)
    assert p.initial.trim_to == types.TrimTo.AIR
    euler, v_g, w, _ = _check_trimmed_to_air(p)
    np.testing.assert_allclose(w, [0.0, 0.0, 120.0], rtol=0, atol=_WIND_EXACT_MPS)
    # against the ground velocity the same attitude has a sideslip of ≈ W/V = 1°
    _, beta_ground = _angles(_dcm_numpy(euler) @ v_g)
    assert abs(beta_ground) > 100 * _SENSITIVE_RAD


def test_trim_to_air_includes_turbulence():
    """Severe turbulence × 50 at 50 km (σ = 78 m/s): its value at t = 0 is part of the trim."""
    p = _params(TRIM, "wind.scale=1", "wind.azimuth_deg=90", "turbulence.intensity=severe",
                "turbulence.scale=50", *_ROLLED)
    euler, v_g, w, w_mean = _check_trimmed_to_air(p)
    # above the table's 80 000 ft the severe σ is held at 5.1 ft/s (§3d)
    assert abs(float(_sigma(p.turbulence, p.initial.alt_m)) - 50 * 5.1 * 0.3048) < 1e-12
    assert np.linalg.norm(w - w_mean) > 10.0  # the turbulence at t = 0 is not negligible
    alpha, beta = _angles(_dcm_numpy(euler) @ (v_g - w_mean))  # the trim without it
    target = float(trim_alpha_rad(p.aero) + p.initial.alpha_offset_rad)
    assert max(abs(alpha - target), abs(beta)) > _SENSITIVE_RAD


def test_trim_to_air_includes_a_layered_profile():
    p = _params(TRIM, "wind.model=layered", "wind.scale=1", "wind.azimuth_deg=90",
                "wind.direction_std_deg=30", *_ROLLED)
    euler, v_g, w, _ = _check_trimmed_to_air(p)
    assert np.linalg.norm(w) > 1.0 and w[1] == 0.0  # a horizontal wind was drawn for this key
    # it is the sample's own profile at h0, not the envelope
    draws = _draw_one(p)
    np.testing.assert_allclose(w, np.asarray(_profile_one(p.wind, draws, p.initial.alt_m)),
                               rtol=0, atol=_WIND_EXACT_MPS)
    assert abs(np.linalg.norm(w) - 120.0) > 1.0
    _, beta_ground = _angles(_dcm_numpy(euler) @ v_g)
    assert abs(beta_ground) > _SENSITIVE_RAD


def test_trim_to_ground_is_a_step_gust_and_calm_air_is_bitwise_the_same():
    """With trim_to ground in a 120 m/s crosswind at roll 0 and heading 0, the body axes hold
    v_g at (V cos α, −V sin α, 0) and the wind at (0, 0, 120 m/s), so the air-relative sideslip is
    exactly −atan(120/V) (≈ −0.98°) and α is untouched."""
    p = _params(TRIM, "wind.scale=1", "wind.azimuth_deg=90", "initial.trim_to=ground")
    euler, v_g, w, _, v_b = jax.device_get(_start(p))
    alpha, beta = _angles(v_b)
    speed = float(p.initial.speed_mps)
    assert abs(alpha - float(trim_alpha_rad(p.aero))) < _TRIM_TOL_RAD
    assert abs(beta + math.atan(120.0 / speed)) < _TRIM_TOL_RAD, beta
    assert 0.9 < abs(math.degrees(beta)) < 1.1
    # zero wind: both trims give the same Euler angles, bit for bit
    calm_air = _params(TRIM, "wind.scale=0", *_ROLLED)
    calm_ground = _params(TRIM, "wind.scale=0", "initial.trim_to=ground", *_ROLLED)
    e_air, e_ground = (np.asarray(_start(q)[0]) for q in (calm_air, calm_ground))
    np.testing.assert_array_equal(e_air, e_ground)
    assert not np.array_equal(e_air, np.asarray(_start(
        dataclasses.replace(calm_air, wind=p.wind))[0]))  # ... which the wind would change


# === 2. The nominal case in a crosswind: no rate-limit transient with the air trim (§3a) ==========
@pytest.fixture(scope="module")
def nominal_air():
    p = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS)
    return p, *_flight(p)


@pytest.mark.slow
def test_air_trim_keeps_the_mass_rate_off_its_limit(nominal_air):
    p, values, _, history = nominal_air
    rate_max = float(p.actuator.rate_max_mps)
    assert values["rate_limit_time_s"] == 0.0
    assert values["peak_mass_rate_mps"] < _RATE_FRACTION * rate_max, values["peak_mass_rate_mps"]
    # the peak is over each step's dense output (docs/model.md §10): at or above the largest
    # sample, by less than one step's change of ṙ (a peak between two samples)
    rate = np.abs(np.asarray(history[1]["mass_vz_mps"]))
    above = values["peak_mass_rate_mps"] - np.max(rate)
    assert 0.0 <= above < np.max(np.abs(np.diff(rate))), above
    p_ground = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, "initial.trim_to=ground")
    ground, _, _ = _flight(p_ground, save_every=0)
    assert ground["rate_limit_time_s"] > 0.0, ground
    assert ground["peak_mass_rate_mps"] > 0.99 * rate_max
    assert ground["max_beta_deg"] > 0.9 > 10 * values["max_beta_deg"]  # the ≈ 1° step gust


# === 3. Layered wind and density profiles (§3b) ===================================================
_LAYERED = ["wind.model=layered", "wind.scale=0.8", "wind.azimuth_deg=90",
            "wind.direction_std_deg=20", "atmosphere.model=layered", "atmosphere.layered_std=0.1",
            "atmosphere.correlation_length_m=3000"]
_SEED = 7


@pytest.fixture(scope="module")
def layered():
    p = _params(TRIM, *_LAYERED)
    keys = kernel.sample_keys(_SEED, np.arange(_N_KEYS))
    d = jax.device_get(_draw_batch(jnp.asarray(keys), p.wind, p.atmosphere))
    return p, keys, d


def _mean_and_se(per_profile):
    """Mean over independent profiles and its standard error."""
    per_profile = np.asarray(per_profile)
    return per_profile.mean(), per_profile.std(ddof=1) / math.sqrt(per_profile.size)


def test_layered_wind_stays_below_the_envelope(layered):
    p, keys, d = layered
    scale = float(p.wind.scale)
    h = wind.knot_altitudes_m(p.wind.knot_spacing_m)
    assert h[0] == 1000.0 and h[-1] == 80000.0 and np.all(np.isin(
        np.array(_TABLE1_ALT_KM) * 1000.0, h))
    speed = np.linalg.norm(d.wind_knots_mps, axis=-1)
    bound = scale * _envelope(h)
    assert speed.min() >= 0.0 and np.all(speed <= bound * (1 + _ENVELOPE_RTOL))
    assert np.max(speed / bound) > 0.999  # the bound is approached, not vacuous
    # between the knots (midpoints, random altitudes, and beyond both ends)
    rng = np.random.default_rng(0)
    alts = np.concatenate([h[:-1] + 0.5 * np.diff(h), rng.uniform(0.0, 90_000.0, 400)])
    sub = jax.tree_util.tree_map(lambda a: a[:500], d)
    w = np.asarray(_profile_batch(p.wind, sub, jnp.asarray(alts)))
    assert np.all(w[..., 1] == 0.0)
    ratio = np.linalg.norm(w, axis=-1) / (scale * _envelope(alts))
    assert ratio.max() <= 1 + _ENVELOPE_RTOL and ratio.max() > 0.99, ratio.max()


def test_gauss_markov_sequence_has_its_correlation_and_unit_variance(layered):
    _, keys, _ = layered
    spacing, length = 1000.0, 5000.0
    z = np.asarray(_gauss_markov_batch(jnp.asarray(keys), math.exp(-spacing / length)))
    m, se = _mean_and_se(np.mean(z**2, axis=1))
    assert abs(m - 1.0) < _N_SE * se, (m, se)
    for lag in (1, 2, 5):
        m, se = _mean_and_se(np.mean(z[:, lag:] * z[:, :-lag], axis=1))
        assert abs(m - math.exp(-lag * spacing / length)) < _N_SE * se, (lag, m, se)
    # the first knot is a standard normal
    assert stats.kstest(z[:, 0], "norm").pvalue > _KS_P_MIN


def test_speed_factor_is_uniform_with_the_arcsine_correlation(layered):
    p, keys, d = layered
    h = wind.knot_altitudes_m(p.wind.knot_spacing_m)
    k = np.linalg.norm(d.wind_knots_mps, axis=-1) / (float(p.wind.scale) * _envelope(h))
    # one knot per profile (cycling through the altitudes): independent uniforms
    pick = k[np.arange(_N_KEYS), np.arange(_N_KEYS) % h.size]
    assert stats.kstest(pick, "uniform").pvalue > _KS_P_MIN
    rho = math.exp(-p.wind.knot_spacing_m / float(p.wind.correlation_length_m))
    for lag in (1, 3):
        # Pearson with the known moments of U(0, 1): mean ½, variance 1/12
        m, se = _mean_and_se(12.0 * np.mean((k[:, lag:] - 0.5) * (k[:, :-lag] - 0.5), axis=1))
        expected = 6.0 / math.pi * math.asin(rho**lag / 2.0)
        assert abs(m - expected) < _N_SE * se, (lag, m, expected, se)
        assert abs(m - rho**lag) > _N_SE * se  # the latent correlation is told apart


def test_layered_profile_depends_on_seed_and_sample_id_only(layered):
    p, keys, d = layered
    ids = np.array([17, 3, 19_999])
    again = jax.device_get(_draw_batch(jnp.asarray(kernel.sample_keys(_SEED, ids)), p.wind,
                                       p.atmosphere))
    np.testing.assert_array_equal(again.wind_knots_mps, d.wind_knots_mps[ids])
    np.testing.assert_array_equal(again.log_density_knots, d.log_density_knots[ids])
    # the same keys built one by one by config.sample_key_data (what a single run uses)
    single = np.stack([config.sample_key_data(_SEED, int(i)) for i in ids])
    alone = jax.device_get(_draw_batch(jnp.asarray(single), p.wind, p.atmosphere))
    np.testing.assert_array_equal(alone.wind_knots_mps, d.wind_knots_mps[ids])
    other = jax.device_get(_draw_batch(jnp.asarray(kernel.sample_keys(_SEED + 1, ids)),
                                       p.wind, p.atmosphere))
    assert not np.any(other.wind_knots_mps == d.wind_knots_mps[ids])


def test_layered_density_factor_statistics(layered):
    """ρ factor = exp(σ_ρ z): z = log-knots / σ_ρ is a unit Gauss–Markov sequence with the
    density's own correlation length (3 km here, the wind's is 5 km)."""
    p, _, d = layered
    sigma = float(p.atmosphere.layered_std)
    z = d.log_density_knots / sigma
    m, se = _mean_and_se(np.mean(z**2, axis=1))
    assert abs(m - 1.0) < _N_SE * se, (m, se)
    m, se = _mean_and_se(np.mean(z[:, 1:] * z[:, :-1], axis=1))
    expected = math.exp(-p.wind.knot_spacing_m / float(p.atmosphere.correlation_length_m))
    assert abs(m - expected) < _N_SE * se, (m, expected, se)
    assert abs(m - math.exp(-p.wind.knot_spacing_m / float(p.wind.correlation_length_m))) > \
        _N_SE * se
    # the median factor is 1 (σ z symmetric)
    assert abs(np.median(np.exp(d.log_density_knots[:, 40])) - 1.0) < 0.01


def test_layered_density_changes_q_but_not_the_controller(nominal_air):
    """The same compiled nominal flight with σ_ρ = 0.1 instead of 0, a 0.5°/s initial roll rate so
    that the autopilot commands the mass at once. The first step starts from the same state
    (the trim does not depend on density): q differs by exp(σ_ρ z(h0)), the mass command is the
    same to the bit (the controller's model knows the nominal density only), and the model's
    density factor does change it (so the comparison can fail)."""
    base = nominal_air[0]
    spin = ["initial.wx_dps=0.5"]
    p0 = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, *spin)
    p1 = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, *spin, "atmosphere.layered_std=0.1")
    assert _same_leaves(p1.model, p0.model)
    assert jax.tree_util.tree_structure(p1) == jax.tree_util.tree_structure(base)
    _, _, (x0, s0) = _flight(p0)
    _, _, (x1, s1) = _flight(p1)
    assert _same_leaves(jax.tree_util.tree_map(lambda a: a[0], x0),
                        jax.tree_util.tree_map(lambda a: a[0], x1))
    p2 = dataclasses.replace(p0, model=dataclasses.replace(
        p0.model, density_factor=jnp.asarray(1.1, jnp.float64)))  # a leaf: no recompilation
    _, _, (_, s2) = _flight(p2)
    assert s0["mass_cmd_z_m"][0] != 0.0
    assert s1["mass_cmd_z_m"][0] == s0["mass_cmd_z_m"][0]
    assert s2["mass_cmd_z_m"][0] != s0["mass_cmd_z_m"][0]
    assert abs(s1["q_pa"][0] / s0["q_pa"][0] - 1.0) > 1e-3
    # q over the whole layered flight: ½ k_ρ exp(σ_ρ z(h)) ρ_US76(h) V_a², z from the draws
    draws = _draw_one(p1)
    h = np.asarray(s1["alt_m"])
    assert h.max() - h.min() > 1000.0 and np.floor(h.min() / 1000) < np.floor(h.max() / 1000)
    knots = wind.knot_altitudes_m(p1.wind.knot_spacing_m)
    factor = np.exp(np.interp(h, knots, np.asarray(draws.log_density_knots)))
    q = 0.5 * float(p1.atmosphere.density_factor) * np.asarray(_us76_density(h)) * factor \
        * np.asarray(s1["speed_mps"]) ** 2
    np.testing.assert_allclose(s1["q_pa"], q, rtol=_Q_RTOL, atol=0)


def test_layered_density_applies_with_the_wind_switched_off():
    """docs/model.md §3b notes that the present code applies the layered density only with
    ``environment.wind`` on; the code no longer does (``simulate.random_environment`` draws the
    density knots and ``vector_field`` applies them either way), which is what the model asks."""
    calm = ["environment.wind=false", "atmosphere.model=layered"]
    q0 = float(_q_at_start(_params(TRIM, *calm, "atmosphere.layered_std=0")))
    p1 = _params(TRIM, *calm, "atmosphere.layered_std=0.1")
    assert simulate.random_environment(p1)
    q1 = float(_q_at_start(p1))
    draws = _draw_one(p1)
    knots = wind.knot_altitudes_m(p1.wind.knot_spacing_m)
    factor = math.exp(np.interp(float(p1.initial.alt_m), knots,
                                np.asarray(draws.log_density_knots)))
    assert abs(factor - 1.0) > 1e-3
    assert abs(q1 / q0 - factor) < _Q_RTOL * factor, (q1 / q0, factor)


# === 4. The discrete gust (§3c) ===================================================================
def _gust_closed_form(amplitude, length, s, shape):
    s = np.asarray(s, dtype=np.float64)
    bump = 0.5 * amplitude * (1.0 - np.cos(np.pi * s / length))
    if shape == "pulse":
        return np.where((s >= 0.0) & (s <= 2.0 * length), bump, 0.0)
    return np.where(s < 0.0, 0.0, np.where(s <= length, bump, amplitude))


@pytest.mark.parametrize("shape", ["pulse", "ramp"])
def test_gust_speed_is_the_one_minus_cosine(shape):
    amplitude, length = 30.0, 500.0
    g = types.Gust(amplitude_mps=amplitude, length_m=length, shape=types.GustShape(shape))
    s = np.concatenate([np.linspace(-200.0, 3.0 * length, 1301), [0.0, length, 2.0 * length,
                                                                  2.0 * length + 1e-9]])
    got = np.asarray(_gust_speed(g, jnp.asarray(s)))
    np.testing.assert_allclose(got, _gust_closed_form(amplitude, length, s, shape), rtol=0,
                               atol=_GUST_TOL_MPS)
    assert abs(got[-3] - amplitude) < _GUST_TOL_MPS  # the peak (pulse) or the top (ramp) at d
    if shape == "pulse":
        assert np.all(got[s > 2.0 * length] == 0.0) and np.all(got[s < 0.0] == 0.0)
    else:
        assert np.all(got[s < 0.0] == 0.0)
        np.testing.assert_allclose(got[s >= length], amplitude, rtol=0, atol=_GUST_TOL_MPS)


_GUST = ["gust.amplitude_mps=30", "gust.elevation_deg=30", "gust.length_m=500"]
_ONSET_S = 0.2


@pytest.fixture(scope="module")
def gust_flight(nominal_air):
    p = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, *_GUST)
    assert jax.tree_util.tree_structure(p) == jax.tree_util.tree_structure(nominal_air[0])
    _, status, (states, sig) = _flight(p)
    assert status != "nonfinite"
    t = np.arange(p.n_steps + 1) * p.dt_s
    return p, t, states, sig


def test_recorded_wind_is_profile_plus_gust(gust_flight):
    p, t, states, sig = gust_flight
    s = np.asarray(states.gust_dist_m)
    a, e = float(p.gust.azimuth_rad), float(p.gust.elevation_rad)
    e_hat = np.array([np.cos(e) * np.cos(a), np.sin(e), np.cos(e) * np.sin(a)])
    h = np.asarray(sig["alt_m"])
    profile = _envelope(h)[:, None] * np.array([np.cos(np.pi / 2), 0.0, 1.0])
    expected = profile + _gust_closed_form(30.0, 500.0, s, "pulse")[:, None] * e_hat
    got = np.stack([sig["wind_x_mps"], sig["wind_y_mps"], sig["wind_z_mps"]], axis=-1)
    np.testing.assert_allclose(got, expected, rtol=0, atol=_WIND_SIGNAL_TOL_MPS)
    # the pulse was flown through entirely: it starts at the onset and is over after 2d
    on = t >= _ONSET_S
    assert np.all(s[~on] == 0.0) and s[-1] > 2.0 * 500.0
    assert np.max(got[:, 1]) > 0.99 * 30.0 * np.sin(e)


def test_gust_distance_grows_with_the_airspeed(gust_flight):
    """ṡ = |v_g − w_mean| after the onset: the increments of s against Simpson's rule on the
    recorded airspeed (no turbulence here, so |v_a| is that speed)."""
    p, t, states, sig = gust_flight
    s = np.asarray(states.gust_dist_m)
    i0 = int(round(_ONSET_S / p.dt_s))
    flown = cumulative_simpson(np.asarray(sig["speed_mps"])[i0:], dx=p.dt_s, initial=0.0)
    err = np.max(np.abs((s[i0:] - s[i0]) - flown))
    assert err < _GUST_DIST_TOL_M, err


def test_gust_distance_is_zero_at_a_time_onset(gust_flight):
    """s = 0 up to the onset and grows after it: the onset is held per step (Discrete.gust_active),
    so no RK4 stage of the step ending at t_on counts (it once added V dt/6 ≈ 1.17 m)."""
    p, t, states, sig = gust_flight
    s = np.asarray(states.gust_dist_m)
    i0 = int(round(_ONSET_S / p.dt_s))
    assert t[i0] == _ONSET_S
    assert s[i0] < _GUST_DIST_TOL_M, s[i0 - 1: i0 + 2]


_LEAD_TOL_M = 1e-9  # the lead against speed·(t − t_onset) recomputed here: float round-off


def _first_active(states, sig, t):
    """(index of the first boundary where s > 0, the mean-air speed at the step before it)."""
    s = np.asarray(states.gust_dist_m).reshape(len(t))
    k = int(np.argmax(s > 0))
    w_mean = np.stack([sig[f"mean_wind_{a}_mps"] for a in "xyz"], axis=-1)
    speed = np.linalg.norm(np.asarray(states.vel_g_mps)[k - 1] - w_mean[k - 1])
    return k, s[k], speed


def test_an_onset_between_steps_starts_the_gust_on_its_line(nominal_air):
    """docs/model.md §3c: an onset between two step boundaries (a time onset 0.4 ms past a
    step; an altitude onset crossed between two samples) starts s at the next boundary at
    |v_g − w_mean|·(t − t_onset), the distance flown since the onset, not at 0 up to two steps
    late. The altitude onset t_onset is recomputed here by linear interpolation of the recorded
    altitudes."""
    p = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, *_GUST, "gust.onset_time_s=0.2004")
    _, _, (states, sig) = _flight(p)
    t = np.arange(p.n_steps + 1) * p.dt_s
    k, s_k, speed = _first_active(states, sig, t)
    assert t[k] == pytest.approx(0.201, abs=1e-12)
    assert s_k == pytest.approx(speed * (0.201 - 0.2004), abs=_LEAD_TOL_M)

    h = np.asarray(_flight(_params(NOMINAL, *_CROSSWIND))[2][1]["alt_m"])
    h_on = 0.5 * (h[300] + h[301]) + 0.123 * (h[301] - h[300])  # between samples 300 and 301
    p = _params(NOMINAL, *_CROSSWIND, *_NOMINAL_EXTRAS, *_GUST, "gust.onset=altitude",
                f"gust.onset_alt_m={float(h_on)!r}")
    _, _, (states, sig) = _flight(p)
    alt = np.asarray(sig["alt_m"])
    j = int(np.argmax(alt <= h_on))  # the first sample at or below the onset altitude
    t_on = t[j - 1] + (h_on - alt[j - 1]) / (alt[j] - alt[j - 1]) * p.dt_s
    k, s_k, speed = _first_active(states, sig, t)
    assert j == 301 and k == j + 1  # latched at the sample that shows it, acting from the next
    assert t[j - 1] < t_on < t[j]
    assert s_k == pytest.approx(speed * (t[k] - t_on), abs=_LEAD_TOL_M)


# === 5. Dryden turbulence (§3d) ===================================================================
def _dryden(omega, sigma, length, speed, component):
    """One-sided Dryden spectra in time (MIL-F-8785C, docs/model.md §3d), (m/s)²/(rad/s)."""
    big_omega = np.asarray(omega) / speed
    x = length * big_omega
    if component == "u":
        phi = sigma**2 * (2.0 * length / np.pi) / (1.0 + x**2)
    else:
        phi = sigma**2 * (length / np.pi) * (1.0 + 3.0 * x**2) / (1.0 + x**2) ** 2
    return phi / speed


_COMPONENTS = ("u", "v", "w")


@pytest.fixture(scope="module")
def turbulence():
    p = _params(TURBULENCE)
    keys = kernel.sample_keys(int(config.load_scenario(TURBULENCE).seed), np.arange(_N_TURB))
    axes = dataclasses.replace(jax.tree_util.tree_map(lambda _: None, p), key=0)
    batched = jax.jit(jax.vmap(functools.partial(simulate.run, save_every=_TURB_SAVE_EVERY),
                               in_axes=(axes,)))
    _, status, (_, sig) = jax.device_get(batched(dataclasses.replace(p, key=jnp.asarray(keys))))
    assert [columns.STATUS_NAMES[s] for s in status] == ["ok"] * _N_TURB
    series = {c: np.asarray(sig[f"turb_{c}_mps"]) for c in _COMPONENTS}
    return p, keys, series, sig


def _held_noise_variance(a, tick, phases, component):
    """E[output²] of the unit-σ filter of §3d (a = V/L) driven by white noise held over each tick
    (n_k/√T_n, n_k ~ N(0, 1)), stationary, at the given phases inside a tick, averaged over them.

    Exact discretisation of ẋ = A x + B n: u: A = −a, B = √(2a); v, w: states (x₁, x₂) with
    A = [[−a, 0], [a, −a]], B = (√(2a), 0), output (x₂ + √3 (x₁ − x₂))/√2. Over a time s,
    e^{As} = e^{−as} [[1, 0], [as, 1]] and ∫₀ˢ e^{Ar} B dr = (√(2a)/a) (1 − e^{−as},
    1 − e^{−as}(1 + as)); the tick-start covariance P solves P = Φ P Φᵀ + Γ Γᵀ/T_n."""
    b = math.sqrt(2.0 * a)

    def over(s):  # state transition and noise gain over a time s ≤ T_n
        e = math.exp(-a * s)
        if component == "u":
            return np.array([[e]]), np.array([[b * (1.0 - e) / a]])
        return (e * np.array([[1.0, 0.0], [a * s, 1.0]]),
                (b / a) * np.array([[1.0 - e], [1.0 - e * (1.0 + a * s)]]))

    C = (np.array([[1.0]]) if component == "u"
         else np.array([[math.sqrt(3.0), 1.0 - math.sqrt(3.0)]]) / math.sqrt(2.0))
    Phi, G = over(tick)
    P0 = solve_discrete_lyapunov(Phi, G @ G.T / tick)  # at the start of every tick
    out = []
    for s in phases:
        F, Gs = over(s)
        out.append((C @ (F @ P0 @ F.T + Gs @ Gs.T / tick) @ C.T).item())
    return float(np.mean(out))


def _turbulence_constants(p):
    t = p.turbulence
    return (float(t.scale * t.sigma_mps), float(t.length_m), float(p.initial.speed_mps),
            float(t.tick_s))


def test_dryden_psd_is_the_documented_spectrum():
    sigma, length, speed = 2.0, 533.4, 7000.0
    omega = np.geomspace(1e-3, 1e4, 200)
    for c in ("u", "v"):
        np.testing.assert_allclose(wind.dryden_psd(omega, sigma, length, speed, c),
                                   _dryden(omega, sigma, length, speed, c), rtol=_PSD_FORMULA_RTOL)
        total = quad(lambda w, c=c: _dryden(w, sigma, length, speed, c), 0, np.inf)[0]
        assert abs(total - sigma**2) < _QUAD_TOL * sigma**2


@pytest.mark.slow
def test_turbulence_variance(turbulence):
    p, _, series, sig = turbulence
    sigma, length, speed, tick = _turbulence_constants(p)
    tau, step = length / speed, _TURB_SAVE_EVERY * p.dt_s
    # the flight really is level at constant airspeed through otherwise still air
    assert np.all(np.asarray(sig["alt_m"]) == float(p.initial.alt_m))
    assert all(np.all(np.asarray(sig[f"mean_wind_{c}_mps"]) == 0.0) for c in "xyz")
    n, m = series["u"].shape
    total_s = n * (m - 1) * step
    steps_per_tick = int(round(tick / p.dt_s))
    phases = np.unique(np.arange(m) * _TURB_SAVE_EVERY % steps_per_tick) * p.dt_s
    np.testing.assert_allclose(phases, [0.0, 0.002], rtol=0, atol=1e-15)
    expected = {}
    for spec in ("u", "v"):
        expected[spec] = _held_noise_variance(1 / tau, tick, phases, spec)
        # cross-check of the model of the hold: its time average over a tick is ∫Φ sinc²
        average = _held_noise_variance(1 / tau, tick, (np.arange(2000) + 0.5) * tick / 2000, spec)
        held = quad(lambda w, s=spec: _dryden(w, sigma, length, speed, s)
                    * np.sinc(w * tick / (2 * np.pi)) ** 2, 0, np.inf, limit=500)[0] / sigma**2
        assert abs(average - held) < _HELD_AVERAGE_RTOL and 0.97 < held < 0.99, (average, held)
    for c in _COMPONENTS:
        expected_c = expected["u" if c == "u" else "v"]
        got = np.mean(series[c] ** 2) / sigma**2
        se = math.sqrt(2.0 * _VAR_INTEGRAL_TAU[c] * tau / total_s)
        assert abs(got - expected_c) < _N_SE * se, (c, got, expected_c, se)


def test_turbulence_spectra_match_dryden(turbulence):
    p, _, series, _ = turbulence
    sigma, length, speed, _ = _turbulence_constants(p)
    for c in _COMPONENTS:
        f, psd = signal.welch(series[c], fs=1.0 / (_TURB_SAVE_EVERY * p.dt_s), nperseg=_NPERSEG,
                              detrend=False,
                              axis=-1)
        omega, psd = 2 * np.pi * f, psd / (2 * np.pi)  # per Hz → per rad/s (one-sided both)
        mean = psd.mean(axis=0)
        ref = wind.dryden_psd(omega, sigma, length, speed, "u" if c == "u" else "v")
        for lo, hi in zip(_PSD_BANDS_RADPS[:-1], _PSD_BANDS_RADPS[1:], strict=True):
            band = (omega >= lo) & (omega < hi)
            assert band.any()
            ratio = mean[band].mean() / ref[band].mean()
            assert abs(ratio - 1.0) < _PSD_RTOL, (c, lo, hi, ratio)


def test_turbulence_components_are_uncorrelated_and_in_flight_path_axes(turbulence):
    p, _, series, sig = turbulence
    _, length, speed, _ = _turbulence_constants(p)
    n, m = series["u"].shape
    total_s = n * (m - 1) * _TURB_SAVE_EVERY * p.dt_s
    for (a, b), integral in _CROSS_INTEGRAL_TAU.items():
        r = np.mean(series[a] * series[b]) / math.sqrt(np.mean(series[a] ** 2)
                                                      * np.mean(series[b] ** 2))
        se = math.sqrt(integral * length / speed / total_s)
        assert abs(r) < _N_SE * se, (a, b, r, se)
    # level flight along x_g: u along x_g, v horizontal to the right (+z_g), w = u × v down
    np.testing.assert_allclose(sig["wind_x_mps"], series["u"], rtol=0, atol=_AXES_TOL_MPS)
    np.testing.assert_allclose(sig["wind_z_mps"], series["v"], rtol=0, atol=_AXES_TOL_MPS)
    np.testing.assert_allclose(sig["wind_y_mps"], -series["w"], rtol=0, atol=_AXES_TOL_MPS)


@pytest.mark.slow
def test_turbulence_realisation_does_not_depend_on_dt(turbulence):
    """Sample 0 of the batch (seed 0: the scenario's own key) against the same scenario at
    dt = 2 ms over its first second; then another top-level seed."""
    p, keys, series, _ = turbulence
    np.testing.assert_array_equal(keys[0], p.key)
    fine = np.stack([series[c][0, :501] for c in _COMPONENTS])  # every 2 ms of 1 s
    coarse_p = _params(TURBULENCE, "sim.dt_s=0.002", "sim.duration_s=1.0")
    _, _, (_, sig) = _flight(coarse_p)
    coarse = np.stack([sig[f"turb_{c}_mps"] for c in _COMPONENTS])
    assert coarse.shape == fine.shape
    assert np.max(np.abs(coarse - fine)) < _DT_TOL_MPS, np.max(np.abs(coarse - fine))
    other_p = _params(TURBULENCE, "sim.dt_s=0.002", "sim.duration_s=1.0", "seed=1")
    assert not np.array_equal(other_p.key, coarse_p.key)
    _, _, (_, sig) = _flight(other_p)
    other = np.stack([sig[f"turb_{c}_mps"] for c in _COMPONENTS])
    assert np.sqrt(np.mean((other - coarse) ** 2)) > 0.5  # ~σ√2 apart


# === 6. Failures explain themselves (§10a) ========================================================
@pytest.mark.slow
def test_literal_case_diverges_and_its_rate_unlimited_twin_settles():
    """The file's 10 s (the literal case loses control at ≈ 9.3 s: a shorter run ends
    not_settled, so it is not shortened). Both cases share one compilation."""
    cases = {name: (sc, nominal) for name, sc, nominal in config.load_cases(LITERAL)}
    rows = {}
    for name in ("literal", "literal_no_rate_limit"):
        sc, nominal = cases[name]
        values, status, _ = _flight(config.to_params(sc, nominal=nominal), save_every=0)
        labels = metrics.labels({k: np.array([v]) for k, v in values.items()})
        rows[name] = (values, status, {k: str(v[0]) for k, v in labels.items()})
    values, status, labels = rows["literal_no_rate_limit"]
    assert status == "ok" and np.isfinite(values["settling_time_s"])
    # the raw step starts 40° off (|Δγ| < the 130° bound): not diverged
    bound = math.degrees(metrics.diverged_bound_rad(math.radians(40.0)))
    assert values["max_tracking_error_deg"] < bound
    values, status, labels = rows["literal"]
    assert status == "diverged", status
    assert values["command_time_s"] == 0.0 and values["onset_s"] == 0.0
    assert labels == {"onset_cause": "tracking", "onset_phase": "after_command"}
    assert values["max_tracking_error_deg"] > bound
    assert metrics.DIVERGED_TIME_S <= values["status_time_s"] < 10.0


def test_onset_phase_labels():
    values = {"onset_s": np.array([np.nan, 1.0, 2.0, 3.0, 0.5]),
              "command_time_s": np.array([1.0, 2.0, 2.0, np.nan, 0.5]),
              "onset_cause_code": np.array([0.0, 1.0, 2.0, 2.0, 1.0])}
    got = metrics.labels(values)
    assert list(got["onset_phase"]) == ["none", "before_command", "after_command",
                                        "before_command", "after_command"]
    assert list(got["onset_cause"]) == ["none", "tracking", "rate_limit", "rate_limit",
                                        "tracking"]


# === 7. Bad input names its key and line ==========================================================
_BAD_BASE = """\
name: bad
sim: {duration_s: 1.0, dt_s: 0.001}
turbulence:
  intensity: custom
  sigma_mps: 1.0
"""
_BAD = {  # YAML lines appended to _BAD_BASE (line 6 on), the key named, and a phrase
    "long_pulse": ("gust:\n  shape: pulse\n  length_m: 1.0e6\n", "gust.length_m", 8,
                   "longer than the flight"),
    "long_ramp": ("gust:\n  shape: ramp\n  length_m: 8000\n", "gust.length_m", 8,
                  "longer than the flight"),
    "zero_correlation": ("wind:\n  correlation_length_m: 0\n", "wind.correlation_length_m", 7,
                         "greater than 0"),
    "knot_spacing": ("wind:\n  knot_spacing_m: 300\n", "wind.knot_spacing_m", 7,
                     "must divide 1000 m"),
}


def _bad_file(tmp_path, text):
    path = tmp_path / "bad.yaml"
    path.write_text(text)
    return path


@pytest.mark.parametrize("case", ["long_pulse", "long_ramp", "zero_correlation", "knot_spacing"])
def test_bad_environment_is_refused_at_its_key(tmp_path, case):
    extra, key, line, phrase = _BAD[case]
    path = _bad_file(tmp_path, _BAD_BASE + extra)
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    assert f"key '{key}' (line {line})" in msg and phrase in msg and str(path) in msg, msg


@pytest.mark.parametrize("line_text, key, phrase", [
    ("  scale: -1.0\n", "turbulence.scale", "greater than or equal to 0"),
    ("  tick_s: 0.0015\n", "turbulence.tick_s", "not a whole number"),
])
def test_bad_turbulence_is_refused_at_its_key(tmp_path, line_text, key, phrase):
    path = _bad_file(tmp_path, _BAD_BASE + line_text)
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    assert f"key '{key}' (line 6)" in msg and phrase in msg, msg


def test_unknown_turbulence_intensity_is_refused(tmp_path):
    path = _bad_file(tmp_path, _BAD_BASE.replace("custom", "extreme"))
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(path)
    msg = str(err.value)
    assert "key 'turbulence.intensity' (line 4)" in msg and "'severe'" in msg, msg
    # overrides name the key too (with no line when the file does not hold it); the valid file
    # loads
    ok = _bad_file(tmp_path, _BAD_BASE)
    config.load_scenario(ok)
    with pytest.raises(config.ConfigError, match=r"key 'turbulence\.intensity'"):
        config.load_scenario(ok, ["turbulence.intensity=extreme"])
    # a --set value is blamed on the command line, not on the file
    with pytest.raises(config.ConfigError,
                       match=r"--set gust\.length_m=4000: key 'gust\.length_m' \(command line\)"):
        config.load_scenario(ok, ["gust.shape=pulse", "gust.length_m=4000"])
    config.load_scenario(ok, ["gust.shape=pulse", "gust.length_m=3000"])  # 6 km < 7 km flown


def test_cli_simulate_returns_2_on_bad_environment(tmp_path, capsys):
    path = _bad_file(tmp_path, _BAD_BASE + "  tick_s: 0.0015\n")
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert "turbulence.tick_s" in err and "(line 6)" in err
    assert not (tmp_path / "out").exists()


# === 8. Sample keys (§3b reproducibility) =========================================================
def test_sample_key_is_fold_in_of_seed_and_id():
    for seed in (0, 11, 2**40 + 3):
        ids = np.array([0, 1, 7, 1023, 2**31 - 1, 2**32 - 1])
        batch = kernel.sample_keys(seed, ids)
        u = sampling.mc_uniforms(seed, ids, 2)
        for j, i in enumerate(ids):
            key = config.sample_key_data(seed, int(i))
            assert key.dtype == np.uint32 and key.shape == (2,)
            np.testing.assert_array_equal(key, batch[j])
            np.testing.assert_array_equal(key, kernel.sample_keys(seed, [i])[0])
            direct = jax.random.key_data(jax.random.fold_in(jax.random.key(seed), np.uint32(i)))
            np.testing.assert_array_equal(key, np.asarray(direct))
            # the mc sampler folds its dimension d into the same per-sample key
            for d in range(2):
                ud = jax.random.uniform(jax.random.fold_in(wind.sample_key(key), d),
                                        dtype=jnp.float64)
                assert float(ud) == u[j, d]
    assert not np.array_equal(config.sample_key_data(0, 1), config.sample_key_data(1, 0))
    # a scenario flies the air of sample 0 of its seed
    p = _params(TURBULENCE, "seed=5")
    np.testing.assert_array_equal(p.key, config.sample_key_data(5, 0))
