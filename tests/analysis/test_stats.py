"""Tests for marv_jax.analysis.stats (order statistics, exact intervals, sensitivity)."""

from __future__ import annotations

import math

import numpy as np
import pandas as pd
import pytest
from scipy import stats as st

from marv_jax.analysis import stats

# Tolerances -----------------------------------------------------------------
_EXACT_TOL = 1e-12  # closed-form vs scipy special functions: rounding only
_CP_TOL = 1e-4  # the 0/59 value is quoted to 4 decimals (0.0495)
_CI_TOL = 1e-9  # two implementations of the same beta quantiles (root-finding)
_N_REP_1 = 20_000  # repeats for the first-order coverage simulation
# Monte-Carlo error of a proportion near 0.95 over 20 000 repeats:
# sd = sqrt(.95*.05/20000) = 0.0015; 4.5 sd -> false-alarm rate ~1e-5.
_MC_TOL_1 = 4.5 * math.sqrt(0.95 * 0.05 / _N_REP_1)
_N_REP_2 = 20_000  # repeats for the second-order (n = 388) simulation
# Monte-Carlo error of a proportion near 0.90 over 20 000 repeats:
# sd = sqrt(.9*.1/20000) = 0.0021; 4.5 sd.
_MC_TOL_2 = 4.5 * math.sqrt(0.90 * 0.10 / _N_REP_2)
_NOISE = 0.05  # noise sd in the synthetic linear model (signal sd ~ 3.2)
_PRCC_ZERO_TOL = 0.1  # |PRCC| of an irrelevant input: sampling sd ~ 1/sqrt(n) = 0.03 for n = 1000
_RHO_MONO_TOL = 1e-12  # strictly monotone map: ranks identical, rho = 1 up to rounding


# Wilks sample sizes -----------------------------------------------------------
@pytest.mark.parametrize(
    ("coverage", "confidence", "order", "expected"),
    [(0.95, 0.95, 1, 59), (0.99, 0.90, 1, 230), (0.99, 0.90, 2, 388), (0.99, 0.95, 1, 299)],
)
def test_wilks_sample_size_known_values(coverage, confidence, order, expected):
    n = stats.wilks_sample_size(coverage, confidence, order)
    assert n == expected
    # minimality: n - 1 runs are not enough
    assert 1 - st.binom.cdf(order - 1, n, 1 - coverage) >= confidence
    assert 1 - st.binom.cdf(order - 1, n - 1, 1 - coverage) < confidence


def test_wilks_first_order_closed_form():
    for cov, conf in [(0.9, 0.9), (0.95, 0.99), (0.999, 0.95)]:
        expected = math.ceil(math.log(1 - conf) / math.log(cov))
        assert stats.wilks_sample_size(cov, conf) == expected


@pytest.mark.parametrize("bad", [0.0, 1.0, -0.1, 1.5])
def test_wilks_rejects_bad_probabilities(bad):
    with pytest.raises(ValueError):
        stats.wilks_sample_size(bad, 0.95)
    with pytest.raises(ValueError):
        stats.wilks_sample_size(0.95, bad)


# Tolerance bounds --------------------------------------------------------------
def test_bound_picks_largest_valid_order():
    x = np.arange(500.0)
    b = stats.upper_tolerance_bound(x, 0.99, 0.90)
    assert b.enough and b.n == 500 and b.needed == 230
    r = b.order
    p = 0.01
    assert st.binom.sf(r - 1, 500, p) >= 0.90 > st.binom.sf(r, 500, p)
    assert b.value == x[-r]
    assert abs(b.achieved_confidence - st.binom.sf(r - 1, 500, p)) < _EXACT_TOL
    assert b.describe() == f"99/90 bound = {x[-r]:.4g} (order {r} of 500)"


def test_bound_at_exactly_needed_is_the_maximum():
    x = np.random.default_rng(1).normal(size=59)
    b = stats.upper_tolerance_bound(x, 0.95, 0.95)
    assert b.enough and b.order == 1 and b.value == x.max()
    assert abs(b.achieved_confidence - (1 - 0.95**59)) < _EXACT_TOL


def test_not_enough_runs():
    b = stats.upper_tolerance_bound(np.random.default_rng(0).normal(size=50), 0.95, 0.95)
    assert not b.enough
    assert math.isnan(b.value)
    assert b.needed == 59 and b.n == 50
    assert "needs 59" in b.describe()


def test_nan_rejected():
    x = np.r_[np.random.default_rng(0).normal(size=100), np.nan]
    with pytest.raises(ValueError):
        stats.upper_tolerance_bound(x, 0.95, 0.95)
    with pytest.raises(ValueError):
        stats.quantile_upper_bound(x, 0.95, 0.95)
    with pytest.raises(ValueError):
        stats.ecdf(x)
    with pytest.raises(ValueError):
        stats.exceedance(x, 1.0)


def test_quantile_upper_bound_alias():
    x = np.random.default_rng(2).normal(size=300)
    assert stats.quantile_upper_bound(x, 0.99, 0.9) == stats.upper_tolerance_bound(x, 0.99, 0.9)


def _coverage(n, coverage, confidence, n_rep, seed):
    rng = np.random.default_rng(seed)
    samples = rng.standard_normal((n_rep, n))
    true_q = st.norm.ppf(coverage)
    bounds = [stats.upper_tolerance_bound(row, coverage, confidence) for row in samples]
    assert all(b.enough for b in bounds)
    hits = np.array([b.value >= true_q for b in bounds])
    return hits.mean(), bounds[0]


def test_coverage_first_order_95_95():
    frac, b = _coverage(59, 0.95, 0.95, _N_REP_1, seed=12345)
    assert b.order == 1
    exact = 1 - 0.95**59  # 0.9515: exact confidence of the sample maximum
    assert frac >= 0.95 - _MC_TOL_1  # the bound is valid ...
    assert frac <= exact + _MC_TOL_1  # ... and not wildly conservative
    assert abs(frac - exact) <= _MC_TOL_1


def test_coverage_second_order_99_90():
    frac, b = _coverage(388, 0.99, 0.90, _N_REP_2, seed=54321)
    assert b.order == 2
    exact = st.binom.sf(1, 388, 0.01)
    assert frac >= 0.90 - _MC_TOL_2
    assert frac <= exact + _MC_TOL_2


# Clopper-Pearson ----------------------------------------------------------------
def test_clopper_pearson_zero_of_59():
    lo, up = stats.clopper_pearson(0, 59)
    assert lo == 0.0
    assert abs(up - 0.0495) < _CP_TOL
    assert abs(up - (1 - 0.05 ** (1 / 59))) < _EXACT_TOL


@pytest.mark.parametrize(("k", "n"), [(0, 20), (3, 50), (17, 40), (40, 40)])
def test_clopper_pearson_two_sided_matches_scipy(k, n):
    ref = st.binomtest(k, n).proportion_ci(confidence_level=0.95, method="exact")
    lo, up = stats.clopper_pearson(k, n, 0.95, two_sided=True)
    assert abs(lo - ref.low) < _CI_TOL
    assert abs(up - ref.high) < _CI_TOL


def test_clopper_pearson_one_sided_edges_and_validation():
    assert stats.clopper_pearson(10, 10) == (0.0, 1.0)
    with pytest.raises(ValueError):
        stats.clopper_pearson(5, 4)
    with pytest.raises(ValueError):
        stats.clopper_pearson(-1, 4)
    with pytest.raises(ValueError):
        stats.clopper_pearson(0, 0)
    with pytest.raises(ValueError):
        stats.clopper_pearson(1, 4, confidence=1.0)


# ECDF -----------------------------------------------------------------------------
def test_ecdf_and_dkw():
    x, F = stats.ecdf([3.0, 1.0, 2.0, 2.0])
    np.testing.assert_array_equal(x, [1.0, 2.0, 3.0])  # a tie is one step of its count
    np.testing.assert_allclose(F, [0.25, 0.75, 1.0], rtol=_EXACT_TOL)
    x, F = stats.ecdf([1.0, np.inf, np.inf, 0.5])  # failed runs at +inf are values too
    np.testing.assert_array_equal(x, [0.5, 1.0, np.inf])
    np.testing.assert_allclose(F, [0.25, 0.5, 1.0], rtol=_EXACT_TOL)
    eps = stats.ecdf_band(100, 0.95)
    assert abs(eps - math.sqrt(math.log(2 / 0.05) / 200)) < _EXACT_TOL


def test_ecdf_matches_scipy_with_ties():
    """Against scipy.stats.ecdf (which we did not write), on a sample with many ties (values
    rounded to a coarse grid, as crossing times on a 1 ms grid or a metric pinned at a limit)."""
    scipy_stats = pytest.importorskip("scipy.stats")
    rng = np.random.default_rng(3)
    sample = np.round(rng.normal(size=500), 1)
    x, F = stats.ecdf(sample)
    ref = scipy_stats.ecdf(sample).cdf
    np.testing.assert_array_equal(x, ref.quantiles)
    np.testing.assert_allclose(F, ref.probabilities, rtol=_EXACT_TOL)
    assert np.all(np.diff(x) > 0) and F[-1] == 1.0


# Sensitivity -----------------------------------------------------------------------
def _linear_model(n=1000, seed=7):
    rng = np.random.default_rng(seed)
    X = pd.DataFrame(rng.uniform(-1, 1, size=(n, 3)), columns=["x1", "x2", "x3"])
    y = 3 * X["x1"] - X["x2"] + 0 * X["x3"] + _NOISE * rng.standard_normal(n)
    return X, pd.DataFrame({"y": y, "ey": np.exp(X["x1"])})


def test_prcc_by_the_inverse_equals_the_residual_regressions():
    """The report's PRCC reads the partial correlations off the inverse correlation matrix; the
    definition regresses both ranks on the other inputs. Same numbers, to float64 round-off
    (1e-12: a (p+1)² inverse against QR least squares), on data with ties."""
    rng = np.random.default_rng(11)
    n, p = 2000, 6
    X = rng.uniform(size=(n, p))
    X[:, 3] = np.round(X[:, 3], 1)  # ties
    y = X[:, 0] - 2 * X[:, 1] ** 3 + 0.5 * X[:, 2] * X[:, 3] + 0.2 * rng.standard_normal(n)
    RX, ry = stats._rank(X), stats._rank(y)
    fast = stats._prcc_one(RX, ry)
    slow = stats._prcc_regressions(RX, ry, np.arange(p), np.full(p, np.nan))
    np.testing.assert_allclose(fast, slow, rtol=0, atol=1e-12)
    # an input that is a combination of others: ill-conditioned, so the regressions decide
    # (and say NaN for it and its partners, as the definition does)
    Xc = np.column_stack([X, X[:, 0] + X[:, 1]])
    out = stats._prcc_one(stats._rank(Xc), ry)
    RXc = np.column_stack([stats._rank(X), stats._rank(X[:, 0]) + stats._rank(X[:, 1])])
    ref = stats._prcc_regressions(RXc, ry, np.arange(p + 1), np.full(p + 1, np.nan))
    np.testing.assert_allclose(stats._prcc_one(RXc, ry), ref, rtol=0, atol=1e-12)
    assert np.isnan(ref[[0, 1, p]]).all() and np.isfinite(out[2])


def test_prcc_and_spearman_linear_model():
    X, Y = _linear_model()
    rho = stats.spearman(X, Y)
    pr = stats.prcc(X, Y)
    assert rho.shape == pr.shape == (3, 2)
    assert list(pr.index) == ["x1", "x2", "x3"] and list(pr.columns) == ["y", "ey"]
    p = pr["y"]
    assert p["x1"] > 0 and p["x2"] < 0
    assert rho.loc["x1", "y"] > 0 and rho.loc["x2", "y"] < 0
    assert abs(p["x1"]) > abs(p["x2"]) > abs(p["x3"])
    assert abs(p["x3"]) < _PRCC_ZERO_TOL
    # monotone nonlinear output: Spearman is exactly 1 for x1
    assert abs(rho.loc["x1", "ey"] - 1.0) < _RHO_MONO_TOL

    rank = stats.sensitivity_ranking(X, Y, "y")
    assert list(rank.columns) == ["input", "spearman", "prcc", "abs_prcc"]
    assert list(rank["input"]) == ["x1", "x2", "x3"]


def test_spearman_matches_scipy_and_ignores_nan_outputs():
    X, Y = _linear_model(n=200)
    Y = Y.copy()
    Y.loc[[3, 10, 50], "y"] = np.nan
    rho = stats.spearman(X, Y)
    m = Y["y"].notna()
    ref = st.spearmanr(X.loc[m, "x2"], Y.loc[m, "y"]).statistic
    assert abs(rho.loc["x2", "y"] - ref) < _EXACT_TOL
    assert np.isfinite(stats.prcc(X, Y)["y"].to_numpy()).all()


def test_constant_columns_give_nan():
    X, Y = _linear_model(n=300)
    X = X.assign(c=1.0)
    Y = Y.assign(k=2.0)
    rho = stats.spearman(X, Y)
    pr = stats.prcc(X, Y)
    assert rho.loc["c"].isna().all() and pr.loc["c"].isna().all()
    assert rho["k"].isna().all() and pr["k"].isna().all()
    # the constant input is dropped, the others are still estimated
    assert abs(pr.loc["x1", "y"]) > abs(pr.loc["x2", "y"]) > abs(pr.loc["x3", "y"])
    rank = stats.sensitivity_ranking(X, Y, "y")
    assert rank["input"].iloc[-1] == "c"


# summarize / exceedance ---------------------------------------------------------------
def test_summarize_with_failed_runs():
    rng = np.random.default_rng(3)
    n = 600
    v = rng.normal(1.0, 0.5, size=n)
    status = np.array(["ok"] * n, dtype=object)
    status[:7] = "diverged"
    status[7:10] = "timeout"
    v[:7] = 1e6  # garbage values of failed runs must not leak into statistics
    v[10:12] = np.nan  # status says ok but value is non-finite -> failed
    v[12] = np.inf
    s = stats.summarize(v, status)
    ok = v[13:]
    assert s["count"] == n
    assert s["failed"] == 13 and s["n_ok"] == n - 13
    assert s["failed_by_status"] == {"diverged": 7, "timeout": 3, "non-finite": 3}
    for key, q in [("p50", 50), ("p90", 90), ("p99", 99), ("p99.73", 99.73)]:
        assert s[key] == pytest.approx(np.percentile(ok, q), rel=_EXACT_TOL)
    assert s["max"] == ok.max()
    assert s["mean"] == pytest.approx(ok.mean(), rel=_EXACT_TOL)
    assert s["std"] == pytest.approx(ok.std(ddof=1), rel=_EXACT_TOL)
    assert s["ub_95/95"] == stats.upper_tolerance_bound(ok, 0.95, 0.95)
    assert s["ub_99/90"].enough and s["ub_99/90"].n == n - 13


def test_summarize_without_status_and_too_few():
    s = stats.summarize([1.0, np.nan, 3.0])
    assert s["failed"] == 1 and s["n_ok"] == 2
    assert not s["ub_95/95"].enough


def test_exceedance_counts_failures():
    v = np.arange(100.0)  # 10 values > 89.5
    e = stats.exceedance(v, 89.5, n_failed=5)
    assert e["k"] == 15 and e["n"] == 105
    assert e["p_hat"] == pytest.approx(15 / 105, rel=_EXACT_TOL)
    assert e["upper"] == stats.clopper_pearson(15, 105, 0.95)[1]


def test_tolerance_order_helper():
    assert stats.tolerance_order(388, 0.99, 0.90)[0] == 2
    r, c = stats.tolerance_order(50, 0.95, 0.95)
    assert r == 0 and abs(c - (1 - 0.95**50)) < _EXACT_TOL
