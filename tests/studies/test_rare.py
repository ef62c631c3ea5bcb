"""Rare-event estimators (``marv_jax.studies.rare``) on problems with exact answers, and one tiny
engine
check of the campaign adapter.

Tolerances. A single seeded estimate is required to lie within 3 of its own stated standard
deviations of the exact value, on the log scale (|ln(p̂/p)| ≤ 3 √ln(1 + δ²)): the seeds are fixed,
so these are deterministic checks, and 3σ leaves room for an estimate of δ that is itself
noisy. The coverage tests repeat a problem over many seeds and require the stated 95 % interval
(since 2026-12-24 the jackknife over the levels' genealogy) to cover the exact value in ≥ 90 %
of them (3.3 binomial standard deviations below 95 % at 200 repetitions), ≥ 83 % where half of
the event's variance is the per-run noise (its own measured 91 %, less 4 sd).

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
    assert res.cov_au_beck < res.cov_upper  # Σ δ_i ≥ √(Σ δ_i²) for two levels or more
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
# measured 91 % at the defaults with the genealogy's CoV (Au & Beck's interval: 76 %); 0.83 is
# 4 binomial sd (2 %) below 91 % at 200 seeds
_NOISE_COVERAGE_MIN = 0.83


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
    (≥ 0.90, see the module docstring; measured 93.5 %, Au & Beck's interval 90.5 %) and the
    mean stated CoV against the spread of the estimates (within a factor 1.5; measured 0.36
    against 0.38)."""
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
    assert coverage >= 0.90, coverage
    assert 1 / 1.5 < empirical_cov / np.mean(covs) < 1.5, (empirical_cov, np.mean(covs))


# The target setting on the exact analogue (docs/findings.md §5, 2026-12-17): P = 1e-4, a
# linear limit state in 30 dimensions, the defaults with max_runs = 5000, 200 seeds. Measured
# on these seeds (2026-12-24, the genealogy's CoV): mean p̂/P 1.01, actual CoV 0.26, mean
# stated 0.287 (Au & Beck's 0.25), coverage 98 % (Au & Beck's interval 96.5 %), 4 638 runs on
# average (≤ 4 706). In 266 dimensions (the campaign's), 1 000 seeds: benchmarks/RESULTS.md.
_TARGET_RUNS = 5000
_ACTUAL_COV_MAX = 0.36  # the 0.3, plus 3 sd of a 200-seed spread (≈ 0.02)
_COVERAGE_MIN = 0.90  # 3.3 binomial sd (1.5 %) below 95 % at 200 seeds
# the stated CoV's mean against the actual CoV: not an under-statement (Au & Beck's was 0.8×
# at depth) and not wastefully wide; a 200-seed actual CoV has a relative sd of ≈ 8 %, so
# 0.8–1.3 is ≈ 3 sd either side of the measured 1.10
_STATED_OVER_ACTUAL = (0.8, 1.3)


def _check_results(results: list, p: float, max_cov: float, max_runs: int) -> None:
    """Over one run per seed: every run ends at the target within ``max_runs`` (the jackknife's
    CoV), mean p̂/P within 3 standard errors of 1, the actual CoV (the spread of p̂/P) ≤
    ``max_cov``, coverage ≥ ``_COVERAGE_MIN``, the mean stated CoV over the actual within
    ``_STATED_OVER_ACTUAL``."""
    for seed, res in enumerate(results):
        assert res.reached and res.runs <= max_runs, (seed, res.runs, res.note)
        assert res.cov_method == "jackknife", (seed, res.note)
    r = np.array([res.p / p for res in results])
    actual = float(np.std(r, ddof=1))
    assert abs(r.mean() - 1) < 3 * actual / math.sqrt(len(r)), r.mean()
    assert actual <= max_cov, actual
    hit = sum(res.interval[0] <= p <= res.interval[1] for res in results)
    assert hit / len(results) >= _COVERAGE_MIN, hit / len(results)
    stated = np.mean([res.cov for res in results])
    lo, hi = _STATED_OVER_ACTUAL
    assert lo <= stated / actual <= hi, (stated, actual)


def _check_over_seeds(p: float, max_cov: float, seeds: int = 200, **settings) -> list:
    """Subset simulation of P = ``p`` (a linear limit state in 30 dimensions) over ``seeds``
    seeds with ``settings``: every run ends at the target within its budget, without bias (mean
    p̂/P within 3 standard errors of 1), its actual CoV (the spread of p̂/P) ≤ ``max_cov``, the
    stated interval covers ≥ ``_COVERAGE_MIN``, the mean stated CoV over the actual within
    ``_STATED_OVER_ACTUAL``. Returns the results."""
    d = 30
    f, _ = linear(0.0, d)
    beta = float(stats.norm.isf(p))
    results = [rare.subset_simulation(f, d, seed=seed, threshold=beta, noise=False, **settings)
               for seed in range(seeds)]
    _check_results(results, p, max_cov, settings["max_runs"])
    return results


def test_target_setting_on_the_exact_analogue():
    """The defaults at P = 1e-4 with max_runs = 5000 over 200 seeds (``_check_over_seeds``), and
    Au & Beck's bound Σ δ_i above the actual CoV."""
    results = _check_over_seeds(1e-4, _ACTUAL_COV_MAX, max_runs=_TARGET_RUNS)
    actual = float(np.std([res.p / 1e-4 for res in results], ddof=1))
    assert actual < np.mean([res.cov_upper for res in results])


# Depth: P = 1e-6 at the depth setting (rare.DEPTH_N = 2 700 a level, ≤ 15 000
# runs), a linear limit state in 30 dimensions, 200 seeds: measured on these seeds actual CoV
# 0.241, median stated 0.257, coverage 97.0 %, ≤ 14 994 runs. In 266 dimensions, 1 000 seeds:
# actual CoV 0.252, stated 0.264, coverage 95.7 % (benchmarks/RESULTS.md, 2026-12-24).
_DEPTH_ACTUAL_COV_MAX = 0.36  # the 0.3 plus 3 sd of a 200-seed spread (≈ 0.02)


def test_depth_setting_reaches_1e_6():
    """P = 1e-6 with ``DEPTH_N`` and ``DEPTH_MAX_RUNS`` over 200 seeds (``_check_over_seeds``,
    actual CoV ≤ ``_DEPTH_ACTUAL_COV_MAX``)."""
    _check_over_seeds(1e-6, _DEPTH_ACTUAL_COV_MAX, n_per_level=rare.DEPTH_N,
                      max_runs=rare.DEPTH_MAX_RUNS)


def test_depth_setting_reaches_1e_6_in_its_level_sizes():
    """P = 1e-6 with ``rare.DEPTH`` (levels of 2 000 then 2 800, ≤ 15 000 runs) over 200 seeds
    (``_check_over_seeds``, actual CoV ≤ ``_DEPTH_ACTUAL_COV_MAX``); without noise its noise
    options do nothing, so this is its level-size schedule alone (measured in 266 dimensions,
    1 000 seeds: 0.263, benchmarks/RESULTS.md, 2026-12-25)."""
    results = _check_over_seeds(1e-6, _DEPTH_ACTUAL_COV_MAX, **rare.DEPTH)
    # a level's size is ⌈N_i / seeds⌉ × seeds: N_i, or a few chains' lengths more where tied states
    # (rejected moves) put more than p0·N_{i-1} seeds above the threshold
    for res in results:
        for lv in res.levels:
            size = rare.DEPTH_LEVEL_SIZES[min(lv["level"], 1)]
            assert size <= lv["n"] <= 1.05 * size, (lv["level"], lv["n"])  # a few tied seeds


# The depth setting where the event depends on the held noise: the 266-dimension analogue of
# benchmarks/rare_analogue.py, y = √(1 − c²)·aᵀu + c·ω(seed), c = 0.4, P = 1e-6, 200 seeds.
# Held (``DEPTH_HELD``): measured (seeds 0–199) actual CoV 0.302, stated 0.296, coverage 96 %,
# ≤ 14 914 runs; 2 200 seeds: benchmarks/RESULTS.md, 2026-12-25. In blocks (``DEPTH``) with
# ω = Σ_b h_b ω(s_b) and shares h_b ∝ 0.7ᵇ (about three effective blocks: fewer than the main
# job's measured 7.4, so a harder case than the campaign's): measured 0.267, stated 0.277,
# coverage 96 %. The same bounds as the linear rows above.
_GEOMETRIC_SHARES = 0.7 ** np.arange(rare.DEPTH_NOISE_BLOCKS)
_GEOMETRIC_SHARES = _GEOMETRIC_SHARES / np.linalg.norm(_GEOMETRIC_SHARES)


@pytest.mark.slow
@pytest.mark.parametrize("setting", ["held", "blocks"])
def test_depth_setting_with_held_noise(setting):
    """``rare.DEPTH_HELD`` (one held seed) and ``rare.DEPTH`` (the noise in blocks) on the
    held-noise analogue over 200 seeds: every run reaches P = 1e-6 within 15 000 runs by the
    jackknife, mean p̂/P within 3 standard errors of 1, actual CoV ≤ ``_DEPTH_ACTUAL_COV_MAX``,
    coverage ≥ ``_COVERAGE_MIN``, stated over actual within ``_STATED_OVER_ACTUAL``."""
    d, c, p = 266, 0.4, 1e-6
    a = np.ones(d) / math.sqrt(d)

    def omega(nz):
        if nz.ndim == 1:
            return _noise_fast(nz)
        return special.ndtri((nz + 0.5) / rare.NOISE_SEEDS) @ _GEOMETRIC_SHARES

    f = lambda u, nz: math.sqrt(1 - c * c) * (u @ a) + c * omega(nz)  # noqa: E731
    beta = float(stats.norm.isf(p))
    kw = rare.DEPTH_HELD if setting == "held" else rare.DEPTH
    results = [rare.subset_simulation(f, d, seed=seed, threshold=beta, noise=True, **kw)
               for seed in range(200)]
    _check_results(results, p, _DEPTH_ACTUAL_COV_MAX, rare.DEPTH_MAX_RUNS)


def test_level_sizes_and_the_noise_moves():
    """``level_sizes``: level 0 has N_0 samples, every later level the last size (its chains
    the previous level's p0·N seeds); the estimate stays within 3σ; bad sizes are refused.
    ``noise_alone`` and ``adapt_held`` do nothing without noise (bitwise), with held noise a
    redrawn noise seed keeps the state's coordinates, and P(u₁ + ω > b) stays within 3σ."""
    f, _ = linear(3.0, 10)
    p = stats.norm.sf(3.0)
    res = rare.subset_simulation(f, 10, seed=4, threshold=3.0, noise=False,
                                 level_sizes=(300, 600))
    assert res.reached and [lv["n"] for lv in res.levels][:2] == [300, 600]
    assert all(600 <= lv["n"] < 630 for lv in res.levels[1:])  # ⌈600/seeds⌉·seeds
    assert res.levels[1]["chains"] == 30 and res.summary()["level_sizes"] == [300, 600]
    assert _within(res.p, res.cov, p), (res.p, res.cov)
    plain = rare.subset_simulation(f, 10, seed=4, threshold=3.0, noise=False, n_per_level=600)
    moves = rare.subset_simulation(f, 10, seed=4, threshold=3.0, noise=False, n_per_level=600,
                                   noise_alone=True, adapt_held=True)
    assert (plain.p, plain.cov, plain.runs) == (moves.p, moves.cov, moves.runs)
    for bad in ((), [1], (0,), (500, 10), ("a",), (True,), 500, (2.5,)):
        with pytest.raises(rare.ConfigError, match="level-sizes"):
            rare.subset_simulation(f, 10, level_sizes=bad)
    b = 3.0 * math.sqrt(2)
    g = lambda u, nz: u[:, 0] + _noise_fast(nz)  # noqa: E731
    res = rare.subset_simulation(g, 2, seed=3, n_per_level=500, threshold=b, noise=True,
                                 noise_refresh=0.3, noise_alone=True, adapt_held=True,
                                 level_sizes=(400, 500))
    assert res.reached and _within(res.p, res.cov, stats.norm.sf(3.0)), (res.p, res.cov)
    rng = np.random.default_rng(0)
    lev0 = rare.Level(0, -math.inf, rng.standard_normal((200, 2)), np.zeros(200),
                      rng.integers(0, rare.NOISE_SEEDS, 200), np.full(200, -1),
                      np.zeros(200, int), np.zeros(200, bool), 200, 0.6)
    lev0.y = g(lev0.u, lev0.noise)
    b0, _ = rare.level_threshold(lev0.y, 0.1)
    lev = rare.markov_level(g, lev0, b0, 1, 0.1, 200, 0.6, rng, True, 0.5, rare.Proposal.ACS,
                            0.44, noise_alone=True, adapt_held=True)
    prev = np.roll(np.arange(lev.n), 1)  # the previous state of the same chain
    step = lev.step > 0
    new_noise = step & (lev.noise != lev.noise[prev])
    moved_u = step & np.any(lev.u != lev.u[prev], axis=1)
    assert new_noise.any() and moved_u.any() and not np.any(new_noise & moved_u)
    assert np.all(lev.y > b0)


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
    assert res.cov_au_beck < res.cov_upper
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
    picks = rare.most_probable(rows, u, y > x, 3)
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
    assert cli.main(base + ["--depth", "--method", "mc"]) == 2  # --depth: subset only
    assert "--depth" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


def c_nominal(c, path):
    from marv_jax.scenario import config

    return config.nominal_value(c, path)


def test_genealogy_follows_the_seeds():
    """``level_roots``: every chain of level i starts from its seed in level i − 1 (the same
    point), so a sample's root is a level-0 sample, and each chain has one root."""
    f, _ = linear(3.0, 2)
    rng = np.random.default_rng(0)
    lev0 = rare.Level(0, -math.inf, rng.standard_normal((40, 2)), np.zeros(40),
                      np.zeros(40, np.int64), np.full(40, -1), np.zeros(40, int),
                      np.zeros(40, bool), 40, 1.0)
    lev0.y = lev0.u[:, 0]
    b, _ = rare.level_threshold(lev0.y, 0.1)
    lev1 = rare.markov_level(f, lev0, b, 1, 0.1, 40, 0.6, rng, False, 1.0, rare.Proposal.ACS)
    b1, _ = rare.level_threshold(lev1.y, 0.1)
    lev2 = rare.markov_level(f, lev1, b1, 2, 0.1, 40, 0.6, rng, False, 1.0, rare.Proposal.ACS)
    res_levels = [lev0, lev1, lev2]
    roots = rare.level_roots(res_levels)
    for prev, lev, r_prev, r in zip(res_levels[:-1], res_levels[1:], roots[:-1], roots[1:],
                                    strict=True):
        first = lev.step == 0
        parent = rare.seed_order(prev.y, lev.conditioned_on)[lev.chain[first]]
        np.testing.assert_array_equal(lev.u[first], prev.u[parent])
        np.testing.assert_array_equal(r[first], r_prev[parent])
        for j in range(int(lev.chain.max()) + 1):  # one root per chain
            assert len(np.unique(r[lev.chain == j])) == 1


def test_genealogy_variance_limits():
    """One level (plain Monte Carlo, every root its own sample): the sandwich is exactly
    (1 − p̂)/((N − 1) p̂) and the jackknife agrees with the binomial (1 − p̂)/(N p̂) to 1 %;
    chains that never move (every state its seed's) count as one sample each: the variance
    of level 1's P̂ is that of its n_c seeds' indicators, L times the independent-sample value
    (to 5 %: the jackknife's own O(1/n_c)). A root that carries every hit makes the jackknife
    undefined (∞)."""
    rng = np.random.default_rng(1)
    n = 20000
    u = rng.standard_normal((n, 1))
    lev0 = rare.Level(0, -math.inf, u, u[:, 0].copy(), np.zeros(n, np.int64), np.full(n, -1),
                      np.zeros(n, int), np.zeros(n, bool), n, 1.0)
    g = rare.genealogy_variance([lev0], [1.5])
    p = float(np.mean(u[:, 0] > 1.5))
    assert g.var_sandwich == pytest.approx((1 - p) / ((n - 1) * p), rel=1e-9)
    assert g.var_jackknife == pytest.approx((1 - p) / (n * p), rel=0.01)
    # frozen chains: level 1 = each of the n·p0 seeds repeated L times
    b, _ = rare.level_threshold(lev0.y, 0.1)
    order = rare.seed_order(lev0.y, b)
    nc, length = len(order), 10
    y1 = np.repeat(lev0.y[order], length)
    lev1 = rare.Level(1, b, np.repeat(u[order], length, axis=0), y1,
                      np.zeros(nc * length, np.int64), np.repeat(np.arange(nc), length),
                      np.tile(np.arange(length), nc), np.zeros(nc * length, bool),
                      nc * (length - 1), 1.0)
    t1 = float(np.quantile(lev0.y[order], 0.7))
    g1 = rare.genealogy_variance([lev0, lev1], [b, t1])
    q = float(np.mean(y1 > t1))
    # level 0's term plus level 1's (seeds' indicators, n_c of them) and their covariance
    # (zero: given b, which seeds lie above t1 does not change the count above b)
    expect = (1 - 0.1) / (n * 0.1) + (1 - q) / (nc * q)
    assert g1.var_jackknife == pytest.approx(expect, rel=0.05), (g1.var_jackknife, expect)
    assert g1.var_jackknife > 5 * ((1 - q) / (nc * length * q))  # not the independent value
    hit_one = rare.Level(1, b, lev1.u, np.where(lev1.chain == 0, 10.0, 0.0), lev1.noise,
                         lev1.chain, lev1.step, lev1.accepted, lev1.runs, 1.0)
    assert rare.genealogy_variance([lev0, hit_one], [b, 5.0]).var_jackknife == math.inf


def test_rare_md_states_the_interval_and_its_coverage():
    """``rare.md`` of a subset result: the genealogy's CoV and interval in the table, Au & Beck's
    CoV and Σ δ_i labelled as what they are (no Σ δ_i interval), the measured coverage
    (``rare.COVERAGE_TEXT``) and each level's roots; the summary is JSON-able."""
    import json

    f, _ = linear(3.0, 5)
    res = rare.subset_simulation(f, 5, seed=1, n_per_level=500, threshold=3.0, noise=False)
    s = rare.jsonable(res.summary())
    json.dumps(s)
    md = rare.markdown(s)
    lo, hi = res.interval
    assert f"[{lo:.3g}, {hi:.3g}]" in md and f"| {res.cov:.3g} |" in md
    assert rare.COVERAGE_TEXT in md and "jackknife" in md
    assert "not a 95 % interval" in md and "interval_95_upper" not in s
    assert all(lv["roots"] >= 1 for lv in s["levels"]) and s["levels"][0]["roots"] == 500


def test_openturns_reference_is_optional(monkeypatch):
    """benchmarks/rare_validation.py's OpenTURNS rows are an optional reference (the ``bench``
    extra): without the package they are empty, nothing is raised."""
    import sys
    from pathlib import Path

    monkeypatch.syspath_prepend(str(Path(__file__).resolve().parents[2]))  # the benchmarks
    monkeypatch.setitem(sys.modules, "openturns", None)  # import openturns → ImportError
    from benchmarks import rare_validation

    assert rare_validation.openturns_rows(2) == []


# --- pinned values: bitwise what the single module gave ------------------------------------------

# Computed from /work/main (commit 6cb7bc5, marv_jax/studies/rare.py as one module) before it
# became the package marv_jax/studies/rare/: the estimate, its jackknife CoV, Au & Beck's CoV,
# the model runs and the interval of fixed seeds on the exact problems. The split moved code,
# so these stay equal bit for bit (repr of a float64 round-trips exactly).
_PINNED_SUBSET = {
    "linear_3_20_seed7": (0.0011920000000000001, 0.20803080259850787, 0.19994061728215556, 3500,
                          (0.0007962918950908163, 0.0017843506994855852)),
    "series_7_seed3": (0.00204, 0.2099676794297725, 0.1977906813948621, 3509,
                       (0.0013577802923122283, 0.0030650025070794147)),
    "noise_3.5_seed5": (0.0006624000000000002, 1.3111676561804329, 0.292892723765404, 4625,
                        (9.327842862291992e-05, 0.004703914575724176)),
    "mma_4_20_seed7": (3.1400000000000004e-05, 0.42679210026101083, 0.31384856742153344, 4636,
                       (1.4084158545168057e-05, 7.000489215156271e-05)),
}


@pytest.mark.parametrize("name", sorted(_PINNED_SUBSET))
def test_subset_simulation_is_bitwise_the_pinned(name):
    """Subset simulation on the exact problems, fixed seeds: p̂, the jackknife CoV, Au & Beck's
    CoV, the runs and the interval equal the values pinned from the single module."""
    if name == "linear_3_20_seed7":
        res = rare.subset_simulation(linear(3.0, 20)[0], 20, seed=7, threshold=3.0, noise=False)
    elif name == "series_7_seed3":
        res = rare.subset_simulation(series_system(7.0), 2, seed=3, threshold=0.0, noise=False)
    elif name == "noise_3.5_seed5":
        res = rare.subset_simulation(lambda u, nz: u[:, 0] + _noise_fast(nz), 2, seed=5,
                                     threshold=3.5 * math.sqrt(2), noise=True)
    else:
        res = rare.subset_simulation(linear(4.0, 20)[0], 20, seed=7, threshold=4.0,
                                     noise=False, proposal="mma", adapt_within=False,
                                     n_per_level=1000)
    assert (res.p, res.cov, res.cov_au_beck, res.runs, res.interval) == _PINNED_SUBSET[name]
    assert res.cov_method == "jackknife"


def test_monte_carlo_and_importance_sampling_are_bitwise_the_pinned():
    """Plain Monte Carlo (its two-sided Clopper–Pearson interval) and importance sampling around
    the design point of the linear β = 3 problem in 5 dimensions, seed 1: the values pinned from
    the single module; the interval is ``analysis.stats``' (its one home)."""
    from marv_jax.analysis import stats as analysis_stats

    f, a = linear(3.0, 5)
    mc = rare.monte_carlo(f, 5, 20000, seed=1, threshold=3.0)
    assert (mc.p, mc.cov, mc.runs, mc.interval) == (
        0.0012, 0.2040016339803843, 20000, (0.0007690092283363044, 0.0017849821228609092))
    assert mc.interval == analysis_stats.clopper_pearson(mc.failures, mc.runs, two_sided=True)
    imp = rare.importance_sampling(f, 3.0 * a, 2000, seed=1, threshold=3.0)
    assert (imp.p, imp.cov, imp.runs, imp.interval) == (
        0.0013344062624208437, 0.04201420872751441, 2000,
        (0.0012245227960485897, 0.0014442897287930978))


def test_campaign_subset_is_bitwise_the_pinned(problem):
    """Subset simulation through the campaign adapter (the tiny campaign, 40 a level, seed 1,
    the held noise, the air's coordinates): the values pinned from the single module."""
    _, prob = problem
    x = 7.450624924814705  # the 97 % quantile of 16 points of the adapter, as pinned
    res = rare.subset_simulation(prob, prob.dim, seed=1, p0=0.1, n_per_level=40, threshold=x,
                                 noise=True, max_levels=3)
    assert (res.p, res.cov, res.cov_au_beck, res.runs, res.interval) == (
        0.03, 0.7923415500534547, 0.5676462121975467, 76,
        (0.0076377451300674686, 0.1178358251909945))


# The surrogate's value and gradient in the dispersions' 29 coordinates (and the norm of its
# gradient in the air's 240) at u = 0 and at a standard-normal point (default_rng(3)), the
# tiny campaign closed-loop, 0.5 s: pinned from the single module, whose surrogate mapped u
# through its own jnp copy of the inverse CDFs; now the sampler's (values and analytic slopes),
# equal to rounding. Re-pinned when the coning hand-over's rates moved onto the closure grid
# (their derivatives passed straight through: the hand-over's gradients are those before).
_PINNED_SURROGATE = {
    0: (0.0018673275818004266, 0.0014268662398265052, [
        -2.1106964040364045e-05, -1.8445588351727847e-06, -1.4389729609353074e-10,
        -0.00044346929503892227, -2.3249417223250483e-07, 0.0003978619790677172,
        3.1944810962465495e-09, 3.929572359427158e-05, -2.4574327893892174e-08,
        -0.0005199557114237164, 0.0005200550037296963, -1.306775794985212e-11,
        -9.805951310191636e-06, 0.00031230942517908837, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
        3.920911690764199e-06, -5.975698516765979e-06, -5.227309232015919e-06,
        1.0843473853349846e-06, -4.054921351428271e-05, -0.003877167077591744,
        -4.7052391962569555e-05, -0.004116134234666089, 0.0007852412833169778]),
    3: (0.007212063818797477, 0.0012011885621378007, [
        -9.957806387648086e-07, -3.886874270648244e-08, -3.2531935894693426e-10,
        -0.00013678863616240636, 2.3618599578173052e-08, 0.0002846007767681788,
        -2.7477491339233115e-08, 3.90603308839443e-05, -2.5613853886740875e-08,
        -1.1538671475867981e-05, 0.00346799623141523, -8.096951593307024e-10,
        5.3453250995532624e-05, 0.0016886138799171082, -0.00011461891166702828, 0.0, 0.0, 0.0, 0.0,
        0.0, -0.0001287769923330798, -2.9180597667605817e-05, -0.0001302112557895044,
        7.3231504192496116e-06, -0.00038051500169652877, 0.002640883046681186,
        -7.492792538845254e-06, -0.013715348750030226, -0.20061152427383222]),
}


@pytest.mark.slow
def test_campaign_surrogate_matches_the_pinned():
    """``CampaignSurrogate.value_and_grad`` (FORM's smooth peak mass offset) on the tiny
    campaign, closed loop: the values and gradients pinned from the single module, to 1e-10
    relative (the inverse CDFs are now the sampler's, rounded apart by ulps: measured 2e-14 on
    the values, 7e-12 on the gradients)."""
    from marv_jax.scenario import config

    # at the 1 ms the values were pinned at (the campaign ships 2 ms since 2026-12-24, night)
    c = config.load_campaign("campaigns/paper_continuous.yaml",
                             ["sim.duration_s=0.5", "samples=8", "chunk_size=8", "sim.dt_s=0.001"])
    prob = rare.CampaignProblem(c, "max_alpha_deg", batch=8, devices=1)
    surr = rare.CampaignSurrogate(prob, 0, np.zeros(prob.dim))
    n = len(prob.coords)
    for s, (value, air_norm, grad) in _PINNED_SURROGATE.items():
        u = np.random.default_rng(s).standard_normal(prob.dim) * (s > 0)
        v, g = surr.value_and_grad(u)
        assert v == pytest.approx(value, rel=1e-10)
        np.testing.assert_allclose(g[:n], grad, rtol=1e-10, atol=0)
        assert float(np.linalg.norm(g[n:])) == pytest.approx(air_norm, rel=1e-10)


@pytest.mark.slow
def test_marv_rare_is_bitwise_the_pinned(tmp_path):
    """``run_rare`` (``marv rare``) end to end on the tiny campaign, subset simulation, 40 a
    level, seed 1: p̂, its jackknife CoV, Au & Beck's, the runs and the interval pinned from the
    single module (its rare.md and samples were equal too), and the files it writes."""
    from marv_jax.scenario import config

    c = config.load_campaign("campaigns/paper_continuous.yaml", SHORT)
    s = rare.run_rare(c, "max_alpha_deg", 7.0, tmp_path, n_per_level=40, max_levels=3,
                      verify=False, seed=1, devices=1, quiet=True)
    assert (s["p"], s["cov"], s["cov_au_beck"], s["runs"], tuple(s["interval_95"])) == (
        0.05, 0.7565806452706495, 0.5385164807134504, 76,
        (0.013375553054577076, 0.1869081592214617))
    assert s["reached"] and s["cov_method"] == "jackknife"
    assert {p.name for p in tmp_path.iterdir()} == {"failures.yaml", "levels", "rare.json",
                                                    "rare.md", "samples.parquet"}
