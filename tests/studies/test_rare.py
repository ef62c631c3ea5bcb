"""Rare-event estimators (``marv_jax.studies.rare``) on problems with exact answers, and one tiny
engine
check of the campaign adapter.

Tolerances. A single seeded estimate is required to lie within 3 of its own stated standard
deviations of the exact value, on the log scale (|ln(p̂/p)| ≤ 3 √ln(1 + δ²)): the seeds are fixed,
so these are deterministic checks, and 3σ leaves room for the known under-statement of δ (Au &
Beck's CoV ignores the correlation between levels). The coverage test repeats a problem over
many seeds and requires the stated 95 % interval to cover the exact value in ≥ 85 % of them
(the interval is approximate: see the module docstring; 85 % is 4 binomial standard deviations
below 95 % at 200 repetitions, and what we want to catch is an interval that is badly wrong).

Unless a test names them, the estimator's settings are the defaults (since 2026-12-17: aCS with
the spread adapted after every step, p0 = 0.1, N = 1250, noise refresh 0.5).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import integrate, special, stats

from marv_jax.studies import rare


def _within(p_hat: float, cov: float, p: float, k: float = 3.0) -> bool:
    return abs(math.log(p_hat / p)) <= k * math.sqrt(math.log1p(cov * cov))


def linear(beta: float, d: int):
    a = np.ones(d) / math.sqrt(d)
    return (lambda u, _noise: u @ a), a


@pytest.mark.parametrize("beta", [2.0, 3.0, 4.0, 5.0])
def test_linear_limit_state(beta):
    """y = aᵀu, |a| = 1, in 20 dimensions: P(y > β) = Φ(−β) exactly."""
    f, _ = linear(beta, 20)
    res = rare.subset_simulation(f, 20, seed=7, threshold=beta, noise=False)
    p = stats.norm.sf(beta)
    assert res.reached
    assert _within(res.p, res.cov, p), (res.p, p, res.cov)
    assert res.cov < res.cov_upper  # Σ δ_i ≥ √(Σ δ_i²) for two levels or more
    n_levels = len(res.levels)
    n = rare.DEFAULT_N
    # 0.9 N new runs a level, a few more where tied (repeated) chain states put > 0.1 N seeds
    # above b_i
    assert n + (n_levels - 1) * 0.9 * n <= res.runs <= n + (n_levels - 1) * n
    assert n_levels == math.ceil(-math.log10(p))  # one level per decade at p0 = 0.1


@pytest.mark.parametrize("problem", ["linear_acs_between", "linear_mma", "linear_mma_within",
                                     "series_acs_between", "series_mma"])
def test_other_proposals(problem):
    """The settings that are not the defaults: the seeds-scaled conditional sampling adapted
    only between levels, and the component-wise Metropolis (MMA, the default before 2026-12-17)
    with and without the within-level adaptation: the linear β = 4 problem in 20 dimensions
    and the series system (k = 7, quadrature) within 3σ; another name is refused."""
    kw = {"proposal": "mma" if "mma" in problem else "acs",
          "adapt_within": problem.endswith("within"), "n_per_level": 1000}
    if problem.startswith("linear"):
        f, _ = linear(4.0, 20)
        res = rare.subset_simulation(f, 20, seed=7, threshold=4.0, noise=False, **kw)
        p = stats.norm.sf(4.0)
    else:
        res = rare.subset_simulation(series_system(7.0), 2, seed=7, threshold=0.0, noise=False,
                                     **kw)
        p = series_system_reference(7.0)
    assert res.reached and _within(res.p, res.cov, p), (res.p, p, res.cov)
    with pytest.raises(rare.ConfigError, match="--proposal"):
        rare.subset_simulation(linear(2.0, 2)[0], 2, proposal="amh")


def series_system_reference(k: float) -> float:
    """P(min(g1..g4) ≤ 0) of the four-branch series system, by quadrature: with
    s = (x1 + x2)/√2, t = (x1 − x2)/√2 (independent standard normals) the failure domain is
    |s| ≥ 3 + 0.2 t² or |t| ≥ k/2, so P = 2Φ(−k/2) + ∫_{|t|<k/2} φ(t) 2Φ(−3 − 0.2 t²) dt."""
    inner, _ = integrate.quad(lambda t: stats.norm.pdf(t) * 2 * stats.norm.cdf(-3 - 0.2 * t * t),
                              -k / 2, k / 2, epsabs=1e-14, epsrel=1e-12)
    return 2 * stats.norm.cdf(-k / 2) + inner


def series_system(k: float):
    def y(u, _noise):
        x1, x2 = u[:, 0], u[:, 1]
        g = np.minimum.reduce([3 + 0.1 * (x1 - x2) ** 2 - (x1 + x2) / math.sqrt(2),
                               3 + 0.1 * (x1 - x2) ** 2 + (x1 + x2) / math.sqrt(2),
                               (x1 - x2) + k / math.sqrt(2), (x2 - x1) + k / math.sqrt(2)])
        return -g
    return y


def test_series_system_against_quadrature():
    """Four-branch series system with k = 7: the reference by quadrature (≈ 2.2e-3), not the
    literature's Monte-Carlo value; and a 2-D Monte-Carlo check of the quadrature itself."""
    p = series_system_reference(7.0)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((2_000_000, 2))
    mc = float(np.mean(series_system(7.0)(u, None) > 0))
    assert abs(mc - p) < 4 * math.sqrt(p / 2e6)  # the quadrature, within 4 MC sd
    res = rare.subset_simulation(series_system(7.0), 2, seed=3, threshold=0.0, noise=False)
    assert _within(res.p, res.cov, p), (res.p, p, res.cov)


def irwin_hall_sf(c: float, d: int) -> float:
    """P(Σ x_i > c) for d independent U(0, 1) (Irwin–Hall; by symmetry P(S < d − c))."""
    x = d - c
    return sum((-1) ** j * math.comb(d, j) * (x - j) ** d
               for j in range(int(math.floor(x)) + 1)) / math.factorial(d)


def test_uniform_inputs():
    """Six uniform inputs through x = Φ(u): P(Σ x_i > 5.2) = 3.64e-4 exactly (Irwin–Hall)."""
    d, c = 6, 5.2
    p = irwin_hall_sf(c, d)
    res = rare.subset_simulation(lambda u, _n: special.ndtr(u).sum(axis=1), d, seed=11,
                                 threshold=c, noise=False)
    assert 1e-5 < p < 1e-3
    assert _within(res.p, res.cov, p), (res.p, p, res.cov)


def _noise_normal(seeds):
    return np.array([np.random.default_rng(int(s)).standard_normal() for s in seeds])


def _noise_fast(seeds):
    """ω ~ N(0, 1) of the noise seed s as Φ⁻¹((s + ½)/2³¹): the seeds are uniform in
    [0, 2³¹), so this is a standard normal to 2⁻³¹ (a fast stand-in for ``_noise_normal``)."""
    return special.ndtri((np.asarray(seeds, np.float64) + 0.5) / rare.NOISE_SEEDS)


_NOISE_SEEDS = 200
_NOISE_COVERAGE_MIN = 0.65  # measured 76 % at the defaults (67 % with the old MMA, q = 1)


def test_noise_held_as_independent_input():
    """y = u₁ + ω with ω ~ N(0, 1) drawn from the per-run noise seed (not a coordinate): the
    estimate is of the joint probability P(u₁ + ω > b) = Φ(−b/√2), b = 3.5√2 (2.3e-4). One
    seeded run within 3 of its stated σ held for 94.5 % of the 200 seeds below (with
    ``_noise_fast``), and seed 5 with ``_noise_normal`` is one of the others (p̂/P = 2.5,
    so it is checked to the order only): half of y's variance is the noise,
    which the chains redraw rather than move, and the stated CoV is half the actual one. So,
    over ``_NOISE_SEEDS`` seeds: the mean of p̂/P is 1 within 3 standard errors (no bias), and
    the stated interval covers P in at least ``_NOISE_COVERAGE_MIN`` of them (a known
    shortfall: docs/findings.md §5)."""
    b = 3.5 * math.sqrt(2)
    p = stats.norm.sf(3.5)
    res = rare.subset_simulation(lambda u, nz: u[:, 0] + _noise_normal(nz), 2, seed=5,
                                 threshold=b, noise=True)
    assert res.reached and 0.1 < res.p / p < 10, (res.p, res.cov)  # one run: the order
    r, hit = [], 0
    for seed in range(_NOISE_SEEDS):
        res = rare.subset_simulation(lambda u, nz: u[:, 0] + _noise_fast(nz), 2, seed=seed,
                                     threshold=b, noise=True)
        r.append(res.p / p)
        hit += res.interval[0] <= p <= res.interval[1]
    r = np.array(r)
    assert abs(r.mean() - 1) < 3 * r.std(ddof=1) / math.sqrt(len(r)), (r.mean(), r.std())
    assert hit / _NOISE_SEEDS >= _NOISE_COVERAGE_MIN, hit / _NOISE_SEEDS


def test_coverage_of_the_stated_interval():
    """β = 3 in 10 dimensions, N = 500, 200 seeds: the 95 % interval's empirical coverage
    (≥ 0.85, see the module docstring) and the stated CoV against the spread of the estimates
    (within a factor 2)."""
    f, _ = linear(3.0, 10)
    p = stats.norm.sf(3.0)
    hits, ests, covs = 0, [], []
    for seed in range(200):
        res = rare.subset_simulation(f, 10, seed=seed, n_per_level=500, threshold=3.0,
                                     noise=False)
        hits += res.interval[0] <= p <= res.interval[1]
        ests.append(res.p)
        covs.append(res.cov)
    coverage = hits / 200
    empirical_cov = np.std(ests) / p
    assert coverage >= 0.85, coverage
    assert 0.5 < empirical_cov / np.mean(covs) < 2.0, (empirical_cov, np.mean(covs))


# The target setting on the exact analogue (docs/findings.md §5, 2026-12-17): P = 1e-4, a
# linear limit state in 30 dimensions, the defaults with max_runs = 5000, 200 seeds. Measured
# on these seeds: mean p̂/P 1.01, actual CoV 0.26, mean stated 0.25, mean Σδ_i 0.49, coverage
# 96.5 % (Σδ_i: 100 %), 4 638 runs on average (≤ 4 706). In 266 dimensions (the campaign's),
# 400 seeds a set, the actual CoV was 0.28–0.31 (benchmarks/rare_analogue.py).
_TARGET_RUNS = 5000
_ACTUAL_COV_MAX = 0.36  # the 0.3, plus 3 sd of a 200-seed spread (≈ 0.02)
_COVERAGE_MIN = 0.85  # 4 binomial sd (1.5 %) below 95 % at 200 seeds, as above
_UPPER_COVERAGE_MIN = 0.95  # the Σδ_i interval is conservative (measured 98–100 %)


def test_target_setting_on_the_exact_analogue():
    """The defaults at P = 1e-4 with max_runs = 5000 over 200 seeds: every run ends at the
    target within the budget, without bias (mean p̂/P within 3 standard errors of 1), its
    actual CoV (the spread of p̂/P) ≤ ``_ACTUAL_COV_MAX``, the stated interval covers ≥
    ``_COVERAGE_MIN`` and the interval of the bound for fully correlated levels ≥
    ``_UPPER_COVERAGE_MIN``, and the bound's mean is above the actual CoV."""
    d = 30
    f, _ = linear(0.0, d)
    beta = float(stats.norm.isf(1e-4))
    p = 1e-4
    ratio, stated, upper, hit, hit_up = [], [], [], 0, 0
    for seed in range(200):
        res = rare.subset_simulation(f, d, seed=seed, threshold=beta, noise=False,
                                     max_runs=_TARGET_RUNS)
        assert res.reached and res.runs <= _TARGET_RUNS, (seed, res.runs, res.note)
        ratio.append(res.p / p)
        stated.append(res.cov)
        upper.append(res.cov_upper)
        hit += res.interval[0] <= p <= res.interval[1]
        lo, hi = res.interval_upper
        hit_up += lo <= p <= hi
    r = np.array(ratio)
    actual = float(np.std(r, ddof=1))
    assert abs(r.mean() - 1) < 3 * actual / math.sqrt(len(r)), r.mean()
    assert actual <= _ACTUAL_COV_MAX, actual
    assert hit / 200 >= _COVERAGE_MIN, hit / 200
    assert hit_up / 200 >= _UPPER_COVERAGE_MIN, hit_up / 200
    assert actual < np.mean(upper), (np.mean(stated), actual, np.mean(upper))


def test_budget_ends_the_levels():
    """``max_runs``: a true cap on the model runs; where it leaves no room for another level
    and the last level sees the event, P(F | F_m) < p0 is estimated from that level (reached,
    ``budget_final``, within 3σ of the exact value); where it sees none, ``reached`` is false
    and p̂ is the last level's threshold's probability (above the exact one)."""
    f, _ = linear(4.0, 20)
    p = stats.norm.sf(4.0)  # 3.2e-5: levels 0–3 reach 1e-3, the event needs a fifth
    res = rare.subset_simulation(f, 20, seed=7, n_per_level=1000, threshold=4.0, noise=False,
                                 max_runs=3750)
    assert res.reached and res.runs <= 3750 and len(res.levels) == 4, (res.runs, res.note)
    assert res.levels[-1].get("budget_final") and res.levels[-1]["p_conditional"] < 0.1
    assert "budget ended the levels" in res.note
    assert _within(res.p, res.cov, p), (res.p, p, res.cov)
    assert res.cov < res.cov_upper
    short = rare.subset_simulation(f, 20, seed=7, n_per_level=1000, threshold=4.0,
                                   noise=False, max_runs=2000)
    assert not short.reached and short.runs <= 2000 and short.p > p, (short.runs, short.note)


def test_correlation_factor_limits():
    """γ = 0 for independent indicators (to sampling error), L − 1 for chains that never move."""
    rng = np.random.default_rng(0)
    assert abs(rare.correlation_factor(rng.random((2000, 10)) < 0.3)) < 0.2
    frozen = np.repeat(rng.random((200, 1)) < 0.3, 10, axis=1)
    assert rare.correlation_factor(frozen) == pytest.approx(9.0)


def test_resume_continues_and_repeats_no_level(tmp_path):
    """A run killed after level 1 resumes there: same estimate, only the missing levels run."""
    f, _ = linear(4.0, 5)
    calls = {"n": 0}

    def counted(u, nz):
        calls["n"] += len(u)
        return f(u, nz)

    full = rare.subset_simulation(counted, 5, seed=2, n_per_level=1000, threshold=4.0,
                                  noise=False, state_dir=tmp_path)
    total = calls["n"]
    for path in tmp_path.glob("level-0[2-9].*"):
        path.unlink()
    calls["n"] = 0
    again = rare.subset_simulation(counted, 5, seed=2, n_per_level=1000, threshold=4.0,
                                   noise=False, state_dir=tmp_path)
    assert again.p == full.p and again.cov == full.cov
    assert calls["n"] == total - 1000 - 900  # levels 0 and 1 were loaded, not re-run
    other = rare.subset_simulation(counted, 5, seed=3, n_per_level=1000, threshold=4.0,
                                   noise=False, state_dir=tmp_path)  # other seed: nothing reused
    assert other.p != full.p


def test_form_and_importance_sampling_linear():
    """FORM finds β of a linear limit state; IS around it is within 3σ, with its ESS."""
    d, beta = 8, 4.5
    f, a = linear(beta, d)
    form = rare.form_search(lambda u: (float(u @ a), a), d, beta)
    assert form.usable and form.beta == pytest.approx(beta, rel=1e-6)
    res = rare.importance_sampling(f, form.u, 2000, seed=1, threshold=beta)
    assert _within(res.p, res.cov, stats.norm.sf(beta))
    assert res.ess > 100


def test_form_declines_a_flat_surrogate():
    """A saturated surrogate (zero gradient) has no design point: FORM says so."""
    form = rare.form_search(lambda u: (1.0, np.zeros(3)), 3, 2.0)
    assert not form.usable and "vanishes" in form.reason


def test_noise_keys_are_a_scenarios_air():
    """The noise seed s gives the key of a scenario with ``seed: s`` (config.sample_key_data)."""
    from marv_jax.scenario import config

    seeds = [0, 1, 20240601, 2**31 - 1]
    keys = rare.noise_keys(seeds)
    for s, k in zip(seeds, keys, strict=True):
        np.testing.assert_array_equal(k, config.sample_key_data(s, 0))


def test_noise_refresh_estimates_the_same_probability():
    """With ``noise_refresh`` q < 1 (a fraction q of the proposals redraw the noise) the
    estimate of P(u₁ + ω > b) is still within 3σ of Φ(−b/√2); q outside (0, 1] is refused."""
    b = 3.0 * math.sqrt(2)
    res = rare.subset_simulation(lambda u, nz: u[:, 0] + _noise_normal(nz), 2, seed=3,
                                 n_per_level=500, threshold=b, noise=True, noise_refresh=0.3)
    assert res.reached and _within(res.p, res.cov, stats.norm.sf(3.0)), (res.p, res.cov)
    for q in (0.0, -0.5, 1.5, math.nan):
        with pytest.raises(rare.ConfigError, match="noise-refresh"):
            rare.subset_simulation(lambda u, nz: u[:, 0], 2, noise_refresh=q)


# --- the campaign adapter (one tiny campaign, one compiled kernel for the module) ---------------

# 0.3 s of the main job's flight, open loop (so that every run is ``ok`` and its level value
# finite: the roll-tracking statuses need a closed loop and a triggered command); its α peak
# depends on the air (the trim to the wind at entry, the turbulence)
SHORT = ["sim.duration_s=0.5", "samples=8", "chunk_size=8", "controller.kind=open_loop"]
KS_ALPHA = 1e-3  # the KS tests' level: a correct map fails one with probability 0.1 %


@pytest.fixture(scope="module")
def problem():
    from marv_jax.scenario import config

    c = config.load_campaign("campaigns/paper_continuous.yaml", SHORT)
    return c, rare.CampaignProblem(c, "max_alpha_deg", batch=8, devices=1)


def _key_normals(c, prob, ids):
    """The campaign's own ε of samples ``ids`` (its keys' draws): (n, n_air) in the order of
    ``prob.air_names``."""
    import jax

    from marv_jax.engine import kernel
    from marv_jax.model import wind

    p = prob.plant.nominal
    z = jax.vmap(lambda k: wind.draw_normals(p.wind, p.atmosphere, k, np.float64))(
        kernel.sample_keys(c.seed, ids))
    w, dn = np.asarray(z.wind_knots_mps), np.asarray(z.log_density_knots)
    return np.concatenate([w[:, :, 0], w[:, :, 1], dn], axis=1)


def _knots(prob, normals):
    """Layered knots (wind (n, k, 2), log density (n, k)) of ε ``normals`` (n, n_air) through
    ``simulate.with_draws`` (the kernel's own path), correlation length at its nominal."""
    import dataclasses

    import jax
    import jax.numpy as jnp

    from marv_jax.model import simulate
    from marv_jax.model.types import Draws

    p, nw = prob.plant.nominal, prob.n_wind

    def one(e):
        z = Draws(jnp.stack([e[:nw], e[nw:2 * nw]], -1), e[2 * nw:], normals=True)
        return simulate.with_draws(dataclasses.replace(p, draws=z)).draws

    d = jax.jit(jax.vmap(one))(normals)
    return np.asarray(d.wind_knots_mps), np.asarray(d.log_density_knots)


def test_air_coordinates_have_the_campaigns_law(problem):
    """The air's coordinates ε = u map to exactly the campaign's profiles: (1) where u equals a
    sample's key draws, ``with_draws`` gives that sample's knots bit for bit; (2) the knots of
    u ~ N(0, I) and of 2 000 campaign samples agree in law (two-sample KS at each of three
    knots, level ``KS_ALPHA``), and the same test rejects a map shifted by 0.25σ (it can fail)."""
    import dataclasses

    import jax

    from marv_jax.engine import kernel
    from marv_jax.model import simulate

    c, prob = problem
    assert prob.air and prob.n_wind == prob.n_density == 80
    assert len(prob.air_names) == prob.dim - len(prob.coords) == 240
    ids = np.arange(2000)
    eps = _key_normals(c, prob, ids)
    w_key, d_key = _knots(prob, eps)
    ref = jax.jit(jax.vmap(lambda k: simulate.with_draws(
        dataclasses.replace(prob.plant.nominal, key=k)).draws))(
        kernel.sample_keys(c.seed, ids[:50]))
    np.testing.assert_array_equal(w_key[:50], np.asarray(ref.wind_knots_mps))
    np.testing.assert_array_equal(d_key[:50], np.asarray(ref.log_density_knots))
    u = np.random.default_rng(11).standard_normal(eps.shape)
    for shift, ok in ((0.0, True), (0.25, False)):
        w_u, d_u = _knots(prob, u + shift)
        for k in (10, 40, 49):  # 11 km, 41 km (the flight's air), 50 km (the entry)
            for a, b in ((w_u[:, k, 0], w_key[:, k, 0]), (d_u[:, k], d_key[:, k])):
                pv = stats.ks_2samp(a, b).pvalue
                assert (pv > KS_ALPHA) == ok, (shift, k, pv)


@pytest.mark.slow
def test_campaign_adapter_matches_the_campaign_kernel(problem):
    """The one engine test: a point of the adapter (coordinates → Φ → the sampler's inverse
    CDFs → the kernel; the air's coordinates → the profiles) gives bitwise the row of
    ``compute_rows_from_values`` for the same values and air (noise seed = the campaign's seed
    ⇔ point 0's key, the air's coordinates = that key's ε), through one compiled kernel."""
    from marv_jax.engine import kernel
    c, prob = problem
    u = np.random.default_rng(0).standard_normal((3, prob.dim))
    u[1, 0] = 9.0  # far in the tail: Φ(u) clipped below 1
    u[0, len(prob.coords):] = _key_normals(c, prob, np.array([0]))[0]
    y, rows = prob(u, np.array([c.seed, 5, 6]))
    values = {k: v[:1] for k, v in prob.values(u).items()}
    ref = kernel.compute_rows_from_values(c, values, devices=1, chunk_size=8)
    cols = [k for k in ref.columns if ref[k].dtype.kind == "f"]
    assert len(cols) > 40
    for k in cols:
        np.testing.assert_array_equal(ref[k].to_numpy(), rows[k].to_numpy()[:1], err_msg=k)
    assert rows["aero.cx0"].iloc[1] == pytest.approx(c_nominal(c, "aero.cx0") * 1.3)
    assert np.all(np.isinf(y) == (rows["status"] != "ok").to_numpy())
    u2 = u[:1].copy()
    u2[0, len(prob.coords) + 49] += 2.0  # the wind speed's ε at 50 km: another air
    assert prob(u2, np.array([c.seed]))[1]["max_wind_mps"].iloc[0] != \
        rows["max_wind_mps"].iloc[0]


def test_cases_file_reproduces_its_failures(problem, tmp_path):
    """``failures.yaml`` (``cases_file``): each listed point, re-run as a scenario from the file
    alone (its values, its noise seed and its ``air_normals``: 80 ε per profile), gives the
    level value it had in the estimate (relative 1e-9) and so reproduces the event."""
    from marv_jax.store import io

    c, prob = problem
    u = np.random.default_rng(4).standard_normal((8, prob.dim))
    y, rows = prob(u, np.random.default_rng(5).integers(0, rare.NOISE_SEEDS, 8))
    x = float(np.median(y))
    picks = rare._most_probable(rows, u, y > x, 3)
    doc = rare.cases_file(c, prob, rows, picks, u)
    assert all(len(case["set"]["air_normals"]["wind_speed"]) == 80 for case in doc["cases"])
    io.write_yaml(tmp_path / "failures.yaml", doc)
    check = rare.verify_cases(tmp_path / "failures.yaml", prob.metric, x, list(y[picks]))
    assert [cc["reproduced"] for cc in check] == [True] * 3
    for cc in check:  # (another air moves α's peak by ~1e-3 relative: the adapter test)
        assert cc["level_value"] == pytest.approx(cc["expected_level_value"], rel=1e-9)


def test_rare_cli_refuses_a_bad_noise_refresh(tmp_path, capsys):
    """``marv rare --noise-refresh Q``: Q outside (0, 1], or with a method that has no chains,
    exits 2 with the flag named (before anything is compiled)."""
    from marv_jax import cli

    base = ["rare", "campaigns/paper_continuous.yaml", "--metric", "overshoot_pct",
            "--threshold", "0.5", "--out", str(tmp_path / "r")]
    for q in ("0", "-0.1", "1.01", "nan"):
        assert cli.main(base + ["--noise-refresh", q]) == 2
        assert "--noise-refresh" in capsys.readouterr().err
    assert cli.main(base + ["--noise-refresh", "0.5", "--method", "mc"]) == 2
    assert "--noise-refresh" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def c_nominal(c, path):
    from marv_jax.scenario import config

    return config.nominal_value(c, path)
