"""Order statistics, exact binomial intervals and sensitivity measures.

Pure numpy / scipy helpers used to turn a Monte-Carlo campaign into honest
statements about the population of runs:

* distribution-free (Wilks) upper tolerance bounds from order statistics,
* exact Clopper--Pearson intervals for exceedance / failure probabilities,
* the empirical CDF with its Dvoretzky--Kiefer--Wolfowitz (DKW) band,
* Spearman rank correlation and partial rank correlation coefficients (PRCC)
  for input-to-output sensitivity ranking,
* a per-metric summary that keeps failed runs out of every percentile and
  reports them beside it.

Conventions
-----------
*Failed runs are never dropped silently.*  Functions that compute order
statistics (:func:`upper_tolerance_bound`, :func:`ecdf`, :func:`exceedance`)
raise :class:`ValueError` on NaN; the caller must remove failed runs
explicitly and account for them (:func:`summarize` does this and reports
``failed``; :func:`exceedance` counts them as exceedances).  Infinite values
are legitimate ordered values (``+inf`` sorts last, so a diverged run inside
the top ``r`` makes the bound ``+inf``, which is conservative).

References
----------
.. [Wilks41] S. S. Wilks, "Determination of sample sizes for setting
   tolerance limits", Ann. Math. Statist. 12(1), 91-96, 1941.
.. [David03] H. A. David and H. N. Nagaraja, *Order Statistics*, 3rd ed.,
   Wiley, 2003, sec. 7.2 (distribution-free tolerance intervals).
.. [CP34] C. J. Clopper and E. S. Pearson, "The use of confidence or fiducial
   limits illustrated in the case of the binomial", Biometrika 26(4),
   404-413, 1934.
.. [DKW56] A. Dvoretzky, J. Kiefer, J. Wolfowitz, Ann. Math. Statist. 27(3),
   642-669, 1956; tight constant by P. Massart, Ann. Probab. 18(3),
   1269-1283, 1990.
.. [Marino08] S. Marino, I. B. Hogue, C. J. Ray, D. E. Kirschner, "A
   methodology for performing global uncertainty and sensitivity analysis in
   systems biology", J. Theor. Biol. 254(1), 178-196, 2008 (PRCC).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import Any

import numpy as np
import pandas as pd
from scipy import stats as _st

from marv_jax.model.columns import Status

__all__ = [
    "ToleranceBound",
    "wilks_sample_size",
    "tolerance_order",
    "upper_tolerance_bound",
    "quantile_upper_bound",
    "clopper_pearson",
    "ecdf",
    "ecdf_band",
    "spearman",
    "prcc",
    "sensitivity_ranking",
    "summarize",
    "exceedance",
]


# ---------------------------------------------------------------------------
# validation helpers
# ---------------------------------------------------------------------------
def _check_prob(name: str, p: float) -> float:
    p = float(p)
    if not (0.0 < p < 1.0):
        raise ValueError(f"{name} must be in the open interval (0, 1), got {p!r}")
    return p


def _check_int(name: str, v: Any, minimum: int) -> int:
    if isinstance(v, bool) or not isinstance(v, (int, np.integer)):
        raise ValueError(f"{name} must be an integer, got {v!r}")
    v = int(v)
    if v < minimum:
        raise ValueError(f"{name} must be >= {minimum}, got {v}")
    return v


def _as_1d(values: Any, name: str = "values") -> np.ndarray:
    """1-D float array; NaN is rejected (failed runs must be removed explicitly)."""
    x = np.asarray(values, dtype=float)
    if x.ndim != 1:
        raise ValueError(f"{name} must be one-dimensional, got shape {x.shape}")
    if np.isnan(x).any():
        raise ValueError(
            f"{name} contains {int(np.isnan(x).sum())} NaN value(s); remove failed "
            "runs explicitly (and account for them) before computing order statistics"
        )
    return x


def _pct(p: float) -> str:
    """0.95 -> '95', 0.9973 -> '99.73' (used in keys and descriptions)."""
    return f"{p * 100:g}"


# ---------------------------------------------------------------------------
# Wilks tolerance bounds
# ---------------------------------------------------------------------------
def _order_confidence(n: int, coverage: float, order: int) -> float:
    """P(at least ``order`` of ``n`` iid samples exceed the ``coverage`` quantile).

    The number of samples above the true quantile ``x_q`` (q = coverage) is
    ``K ~ Binomial(n, 1 - q)`` for a continuous distribution, and
    ``X_(n-r+1) >= x_q  <=>  K >= r``, so the confidence is
    ``P(K >= r) = 1 - F_Bin(r - 1; n, 1 - q)`` [Wilks41]_.
    """
    return float(_st.binom.sf(order - 1, n, 1.0 - coverage))


def wilks_sample_size(coverage: float, confidence: float, order: int = 1) -> int:
    """Smallest ``n`` for which the ``order``-th largest sample is a Wilks bound.

    Returns the smallest ``n`` such that the ``order``-th largest of ``n`` iid
    samples of a continuous variable is a one-sided upper tolerance bound that
    covers a fraction ``coverage`` of the population with probability at
    least ``confidence``:

    .. math::  P(K \\ge r) = 1 - \\sum_{i=0}^{r-1} \\binom{n}{i}
               (1-\\gamma)^i \\gamma^{n-i} \\ge \\beta,
               \\qquad K \\sim \\mathrm{Bin}(n, 1-\\gamma)

    with ``gamma = coverage``, ``beta = confidence`` and ``r = order``.  For
    ``r = 1`` this is ``1 - gamma**n >= beta``, i.e.
    ``n = ceil(ln(1 - beta) / ln(gamma))``.

    Classical values: 95/95 first order -> 59, 99/95 -> 299, 99/90 -> 230,
    99/90 second order -> 388 [Wilks41]_, [David03]_.
    """
    return _wilks_cached(_check_prob("coverage", coverage),
                         _check_prob("confidence", confidence),
                         _check_int("order", order, 1))


@lru_cache(maxsize=1024)
def _wilks_cached(coverage: float, confidence: float, order: int) -> int:
    # P(K >= r) is increasing in n: exponential search then bisection.
    lo, hi = order - 1, order
    while _order_confidence(hi, coverage, order) < confidence:
        lo, hi = hi, 2 * hi
        if hi > 10**12:  # pragma: no cover - absurd requests
            raise ValueError("required sample size exceeds 1e12")
    # invariant: conf(lo) < confidence (or lo < order), conf(hi) >= confidence
    while hi - lo > 1:
        mid = (lo + hi) // 2
        if mid >= order and _order_confidence(mid, coverage, order) >= confidence:
            hi = mid
        else:
            lo = mid
    return int(hi)


@lru_cache(maxsize=1024)
def _tolerance_order_cached(n: int, coverage: float, confidence: float) -> tuple[int, float]:
    if n < 1:
        return 0, 0.0
    k = np.arange(n)  # r - 1 for r = 1..n
    conf = _st.binom.sf(k, n, 1.0 - coverage)  # P(K >= r), decreasing in r
    ok = np.nonzero(conf >= confidence)[0]
    if ok.size == 0:
        return 0, float(conf[0])  # achieved confidence of the sample maximum
    r = int(ok[-1]) + 1
    return r, float(conf[r - 1])


def tolerance_order(n: int, coverage: float, confidence: float) -> tuple[int, float]:
    """Largest order ``r`` usable with ``n`` runs, and its exact confidence.

    ``r`` is the largest integer with ``P(Bin(n, 1 - coverage) >= r) >=
    confidence`` (largest ``r`` = tightest bound).  Returns ``(0, c1)`` when
    even the sample maximum is not enough, where ``c1 = 1 - coverage**n`` is
    the confidence the maximum would have.
    """
    n = _check_int("n", n, 0)
    return _tolerance_order_cached(n, _check_prob("coverage", coverage),
                                   _check_prob("confidence", confidence))


@dataclass(frozen=True)
class ToleranceBound:
    """One-sided, distribution-free upper tolerance bound (Wilks).

    Attributes
    ----------
    value : the ``order``-th largest sample (NaN when not ``enough``).
    order : rank from the top that was used (1 = the sample maximum; 0 when
        not enough runs).
    n : number of samples.
    needed : first-order sample size ``wilks_sample_size(coverage, confidence)``.
    achieved_confidence : exact ``P(Bin(n, 1-coverage) >= order)``; when not
        enough runs, the confidence the sample maximum would have had.
    enough : whether ``n >= needed``.
    coverage, confidence : the requested levels.
    """

    value: float
    order: int
    n: int
    needed: int
    achieved_confidence: float
    enough: bool
    coverage: float = float("nan")
    confidence: float = float("nan")

    @property
    def label(self) -> str:
        return f"{_pct(self.coverage)}/{_pct(self.confidence)}"

    def describe(self) -> str:
        """E.g. ``'99/90 bound = 2.1 (order 2 of 500)'`` or
        ``'not enough runs for 99/90: needs 230 (have 50)'``."""
        if not self.enough:
            return f"not enough runs for {self.label}: needs {self.needed} (have {self.n})"
        return f"{self.label} bound = {self.value:.4g} (order {self.order} of {self.n})"


def upper_tolerance_bound(values: Any, coverage: float, confidence: float) -> ToleranceBound:
    """Distribution-free one-sided upper tolerance bound from order statistics.

    With ``n`` iid samples the ``r``-th largest, ``X_(n-r+1)``, exceeds the
    true ``coverage`` quantile with probability ``P(Bin(n, 1-coverage) >= r)``
    for any continuous distribution [Wilks41]_, [David03]_.  The largest
    ``r`` meeting ``confidence`` is used (the tightest valid bound).  For a
    distribution with atoms the statement still holds conservatively
    (``P(X_(n-r+1) >= x_q) >= P(K >= r)``).

    Raises ``ValueError`` on NaN: failed runs must be removed explicitly by
    the caller (see :func:`summarize`).  With fewer than
    ``wilks_sample_size(coverage, confidence)`` samples the result has
    ``enough=False`` and ``value=NaN``.
    """
    coverage = _check_prob("coverage", coverage)
    confidence = _check_prob("confidence", confidence)
    x = _as_1d(values)
    n = int(x.size)
    needed = wilks_sample_size(coverage, confidence, 1)
    r, achieved = _tolerance_order_cached(n, coverage, confidence)
    if r == 0:
        return ToleranceBound(float("nan"), 0, n, needed, achieved, False, coverage, confidence)
    value = float(np.partition(x, n - r)[n - r])
    return ToleranceBound(value, r, n, needed, achieved, True, coverage, confidence)


def quantile_upper_bound(values: Any, q: float, confidence: float) -> ToleranceBound:
    """Upper confidence bound on the ``q`` quantile: same as
    :func:`upper_tolerance_bound` with ``coverage = q`` (an upper tolerance
    bound with coverage ``q`` *is* an upper confidence bound on ``x_q``)."""
    return upper_tolerance_bound(values, q, confidence)


# ---------------------------------------------------------------------------
# binomial proportions
# ---------------------------------------------------------------------------
def clopper_pearson(k: int, n: int, confidence: float = 0.95,
                    two_sided: bool = False) -> tuple[float, float]:
    """Exact (Clopper--Pearson) interval for a binomial probability [CP34]_.

    One-sided upper (default), ``alpha = 1 - confidence``::

        lower = 0,  upper = Beta^{-1}(1 - alpha; k + 1, n - k)   (1 if k = n)

    Two-sided::

        lower = Beta^{-1}(alpha/2; k, n - k + 1)       (0 if k = 0)
        upper = Beta^{-1}(1 - alpha/2; k + 1, n - k)   (1 if k = n)

    E.g. ``k = 0, n = 59`` one-sided 95 %: ``upper = 1 - 0.05**(1/59) = 0.0495``.
    The interval is conservative: coverage >= ``confidence`` for every p.
    """
    n = _check_int("n", n, 1)
    k = _check_int("k", k, 0)
    if k > n:
        raise ValueError(f"k must satisfy 0 <= k <= n, got k={k}, n={n}")
    confidence = _check_prob("confidence", confidence)
    alpha = 1.0 - confidence
    if two_sided:
        lower = 0.0 if k == 0 else float(_st.beta.ppf(alpha / 2, k, n - k + 1))
        upper = 1.0 if k == n else float(_st.beta.ppf(1 - alpha / 2, k + 1, n - k))
    else:
        lower = 0.0
        upper = 1.0 if k == n else float(_st.beta.ppf(confidence, k + 1, n - k))
    return lower, upper


# ---------------------------------------------------------------------------
# empirical CDF
# ---------------------------------------------------------------------------
def ecdf(values: Any) -> tuple[np.ndarray, np.ndarray]:
    """Empirical CDF F(x) = #{X_i ≤ x}/n at the distinct values: ``x`` (m,) sorted ascending,
    unique (tied values once, so F jumps by their count: F(x_k) is the fraction ≤ x_k, not an
    intermediate step), ``F`` (m,) in (0, 1], F[-1] = 1. +inf is a value (failed runs).

    NaN raises ``ValueError`` (remove failed runs explicitly)."""
    x = _as_1d(values)
    if x.size == 0:
        raise ValueError("ecdf of an empty sample")
    xs, counts = np.unique(x, return_counts=True)
    return xs, np.cumsum(counts, dtype=float) / x.size


def ecdf_band(n: int, confidence: float = 0.95) -> float:
    """DKW half-width of a simultaneous confidence band around the ECDF.

    ``P(sup_x |F_n(x) - F(x)| > eps) <= 2 exp(-2 n eps^2)`` [DKW56]_, so with
    ``alpha = 1 - confidence``::

        eps = sqrt(ln(2 / alpha) / (2 n))
    """
    n = _check_int("n", n, 1)
    alpha = 1.0 - _check_prob("confidence", confidence)
    return math.sqrt(math.log(2.0 / alpha) / (2.0 * n))


# ---------------------------------------------------------------------------
# sensitivity: Spearman and PRCC
# ---------------------------------------------------------------------------
def _check_frames(inputs: pd.DataFrame, outputs: pd.DataFrame) -> None:
    if not isinstance(inputs, pd.DataFrame) or not isinstance(outputs, pd.DataFrame):
        raise TypeError("inputs and outputs must be pandas DataFrames")
    if len(inputs) != len(outputs) or not inputs.index.equals(outputs.index):
        raise ValueError("inputs and outputs must have the same rows (identical index)")
    if inputs.isna().to_numpy().any():
        raise ValueError("inputs contain NaN; sampled inputs must be complete")


def _rank(a: np.ndarray) -> np.ndarray:
    """Average ranks along axis 0 (ties get the mean rank)."""
    return _st.rankdata(a, axis=0)


def _corr(a: np.ndarray, b: np.ndarray) -> float:
    """Pearson correlation; NaN when either vector is (numerically) constant."""
    a = a - a.mean()
    b = b - b.mean()
    na, nb = np.sqrt(a @ a), np.sqrt(b @ b)
    if na == 0.0 or nb == 0.0:
        return float("nan")
    return float(np.clip((a @ b) / (na * nb), -1.0, 1.0))


def _output_rows(outputs: pd.DataFrame, col: Any) -> tuple[np.ndarray, np.ndarray]:
    y = outputs[col].to_numpy(dtype=float)
    mask = ~np.isnan(y)
    return mask, y[mask]


def spearman(inputs: pd.DataFrame, outputs: pd.DataFrame) -> pd.DataFrame:
    """Spearman rank correlation of every input against every output.

    ``rho = corr(rank(x), rank(y))`` with average ranks for ties.  Returns a
    DataFrame with one row per input column and one column per output
    column.  For each output, rows where that output is NaN (failed runs)
    are excluded and the ranks are computed on the remaining rows only, so
    the coefficient describes the successful runs.  Constant columns (or
    fewer than 3 usable rows) give NaN.  Inputs must not contain NaN.
    """
    _check_frames(inputs, outputs)
    X = inputs.to_numpy(dtype=float)
    res = pd.DataFrame(np.nan, index=inputs.columns, columns=outputs.columns, dtype=float)
    for c, col in enumerate(outputs.columns):
        mask, y = _output_rows(outputs, col)
        if y.size < 3:
            continue
        ry = _rank(y)
        RX = _rank(X[mask])
        for j in range(X.shape[1]):
            res.iloc[j, c] = _corr(RX[:, j], ry)
    return res


_PRCC_COND_MAX = 1e10  # above this condition number of the rank correlation matrix: regressions


def _prcc_one(RX: np.ndarray, ry: np.ndarray) -> np.ndarray:
    """PRCC of each column of the rank matrix ``RX`` (n, p) with ranks ``ry`` (n,).

    The partial correlation of x_j and y given the other inputs is read off the inverse P of
    the correlation matrix of the centred columns [x_live…, y]: PRCC_j = −P_jy / √(P_jj P_yy),
    which equals the correlation of the two least-squares residuals (regressions on the other
    inputs with an intercept) exactly — one (p+1)² inverse instead of 2p regressions of n rows.
    Where that matrix is ill-conditioned (an input nearly a combination of others) the
    residuals are computed by the regressions (:func:`_prcc_regressions`), which flag an input
    fully explained by the others as NaN."""
    n, p = RX.shape
    out = np.full(p, np.nan)
    if np.ptp(ry) == 0.0:
        return out
    live = np.nonzero(np.ptp(RX, axis=0) > 0.0)[0]  # drop constant inputs
    if n < len(live) + 2:  # need residual degrees of freedom
        return out
    M = np.column_stack([RX[:, live], ry])
    M = M - M.mean(axis=0)
    M = M / np.sqrt(np.einsum("ij,ij->j", M, M))
    C = M.T @ M
    if not np.isfinite(C).all() or np.linalg.cond(C) > _PRCC_COND_MAX:
        return _prcc_regressions(RX, ry, live, out)
    P = np.linalg.inv(C)
    d = np.sqrt(np.diag(P))
    out[live] = np.clip(-P[:-1, -1] / (d[:-1] * d[-1]), -1.0, 1.0)
    return out


def _prcc_regressions(RX: np.ndarray, ry: np.ndarray, live: np.ndarray,
                      out: np.ndarray) -> np.ndarray:
    """PRCC by the residuals of least-squares regressions (the definition), for
    ill-conditioned inputs; fills ``out`` at ``live``."""
    n = RX.shape[0]
    for j in live:
        others = [i for i in live if i != j]
        Z = np.column_stack([np.ones(n), RX[:, others]])
        coef, *_ = np.linalg.lstsq(Z, np.column_stack([RX[:, j], ry]), rcond=None)
        e = np.column_stack([RX[:, j], ry]) - Z @ coef
        ex, ey = e[:, 0], e[:, 1]
        # residual ~ 0 relative to the rank scale -> input (or output) fully
        # explained by the other inputs: partial correlation undefined
        scale = math.sqrt(n) * n
        if np.sqrt(ex @ ex) <= 1e-10 * scale or np.sqrt(ey @ ey) <= 1e-10 * scale:
            continue
        out[j] = _corr(ex, ey)
    return out


def prcc(inputs: pd.DataFrame, outputs: pd.DataFrame) -> pd.DataFrame:
    """Partial rank correlation coefficients (PRCC) [Marino08]_.

    For each output and each input ``x_j``: rank-transform all inputs and
    the output (average ranks), regress ``rank(x_j)`` and ``rank(y)`` by
    least squares (with intercept) on the ranks of all *other* inputs, and
    return the Pearson correlation of the two residual vectors::

        PRCC_j = corr(R_xj - Z b_x, R_y - Z b_y),  Z = [1, R_x(-j)]

    It measures the monotone association of ``x_j`` with ``y`` once the
    (linear-in-ranks) effect of the other inputs is removed.  Same shape
    and NaN-row handling as :func:`spearman` (rows with NaN in an output are
    excluded for that output).  Constant input columns are dropped from the
    regressions and reported as NaN; a constant output gives an all-NaN
    column, as does having fewer rows than inputs + 2.
    """
    _check_frames(inputs, outputs)
    X = inputs.to_numpy(dtype=float)
    res = pd.DataFrame(np.nan, index=inputs.columns, columns=outputs.columns, dtype=float)
    for c, col in enumerate(outputs.columns):
        mask, y = _output_rows(outputs, col)
        if y.size < 3:
            continue
        res.iloc[:, c] = _prcc_one(_rank(X[mask]), _rank(y))
    return res


def sensitivity_ranking(inputs: pd.DataFrame, outputs: pd.DataFrame, metric: Any) -> pd.DataFrame:
    """Inputs ranked by influence on ``outputs[metric]``.

    One row per input with columns ``input, spearman, prcc, abs_prcc``,
    sorted by ``|PRCC|`` descending, ties broken by ``|spearman|``
    descending; NaN coefficients sort last.
    """
    if metric not in outputs.columns:
        raise KeyError(f"metric {metric!r} not in outputs columns")
    sub = outputs[[metric]]
    rho = spearman(inputs, sub)[metric]
    pr = prcc(inputs, sub)[metric]
    df = pd.DataFrame({
        "input": list(inputs.columns),
        "spearman": rho.to_numpy(),
        "prcc": pr.to_numpy(),
    })
    df["abs_prcc"] = df["prcc"].abs()
    df["_abs_rho"] = df["spearman"].abs()
    df = df.sort_values(["abs_prcc", "_abs_rho"], ascending=False, na_position="last",
                        kind="mergesort")
    return df.drop(columns="_abs_rho").reset_index(drop=True)


# ---------------------------------------------------------------------------
# per-metric summary and exceedance
# ---------------------------------------------------------------------------
def summarize(values: Any, status: Any = None, *,
              quantiles: Sequence[float] = (0.5, 0.9, 0.99, 0.9973),
              bounds: Sequence[tuple[float, float]] = ((0.95, 0.95), (0.99, 0.90)),
              ) -> dict[str, Any]:
    """Summary of one metric over a campaign, failed runs kept apart.

    A run is *failed* when ``status`` is given and its status is not
    ``'ok'``, or when its value is non-finite (NaN/inf).  Failed runs never
    enter a mean, percentile or tolerance bound; they are counted:

    * ``count`` -- all runs; ``failed`` -- failed runs; ``n_ok`` -- healthy runs;
    * ``failed_by_status`` -- ``{status: count}`` over failed runs; a run
      whose status is ``'ok'`` (or with no status) but a non-finite value is
      counted under ``'non-finite'``;
    * ``mean``, ``std`` (ddof=1), ``max`` over the healthy runs;
    * ``p<100 q>`` for each quantile (keys ``p50, p90, p99, p99.73`` by
      default), ``numpy.quantile`` linear interpolation on the healthy runs;
    * ``ub_<cov>/<conf>`` (e.g. ``ub_95/95``, ``ub_99/90``) -- a
      :class:`ToleranceBound` on the healthy runs.

    NaN is returned for statistics that need more healthy runs than there
    are.  Note that healthy-run percentiles describe the metric *given
    success*; the failure rate itself must be reported separately (e.g.
    :func:`clopper_pearson` on ``failed`` of ``count``).
    """
    x = np.asarray(values, dtype=float).ravel()
    count = int(x.size)
    nonfinite = ~np.isfinite(x)
    failed_by_status: dict[str, int] = {}
    if status is not None:
        st = np.asarray(status, dtype=object).ravel()
        if st.size != count:
            raise ValueError(f"status has {st.size} entries, values has {count}")
        st_str = np.array([str(s) for s in st], dtype=object)
        bad_status = st_str != Status.OK.value
        for s in st_str[bad_status]:
            failed_by_status[s] = failed_by_status.get(s, 0) + 1
        nf_only = nonfinite & ~bad_status
        failed = bad_status | nonfinite
    else:
        nf_only = nonfinite
        failed = nonfinite
    if nf_only.any():
        failed_by_status["non-finite"] = failed_by_status.get("non-finite", 0) + int(nf_only.sum())
    ok = x[~failed]
    n_ok = int(ok.size)
    out: dict[str, Any] = {
        "count": count,
        "failed": int(failed.sum()),
        "failed_by_status": failed_by_status,
        "n_ok": n_ok,
        "mean": float(ok.mean()) if n_ok else float("nan"),
        "std": float(ok.std(ddof=1)) if n_ok >= 2 else float("nan"),
    }
    for q in quantiles:
        q = float(q)
        if not (0.0 <= q <= 1.0):
            raise ValueError(f"quantile must be in [0, 1], got {q}")
        out[f"p{_pct(q)}"] = float(np.quantile(ok, q)) if n_ok else float("nan")
    out["max"] = float(ok.max()) if n_ok else float("nan")
    for cov, conf in bounds:
        out[f"ub_{_pct(cov)}/{_pct(conf)}"] = upper_tolerance_bound(ok, cov, conf)
    return out


def exceedance(values: Any, limit: float, confidence: float = 0.95,
               n_failed: int = 0) -> dict[str, Any]:
    """Probability that the metric exceeds ``limit``, with an exact upper bound.

    ``values`` are the healthy runs (NaN raises ``ValueError``).  Failed
    runs are passed as ``n_failed`` and are *counted as exceedances*
    (conservative: a run that did not finish cannot be shown to respect the
    limit)::

        k = #{values > limit} + n_failed,   n = len(values) + n_failed
        p_hat = k / n,   upper = one-sided Clopper-Pearson(k, n, confidence)

    Returns ``{'k', 'n', 'p_hat', 'upper', 'confidence', 'n_failed'}``.
    """
    x = _as_1d(values)
    n_failed = _check_int("n_failed", n_failed, 0)
    k = int(np.count_nonzero(x > limit)) + n_failed
    n = int(x.size) + n_failed
    if n == 0:
        raise ValueError("exceedance needs at least one run")
    _, upper = clopper_pearson(k, n, confidence)
    return {"k": k, "n": n, "p_hat": k / n, "upper": upper,
            "confidence": float(confidence), "n_failed": n_failed}
