"""Sampling estimators: importance sampling from N(u*, I) around a design point (weights
w = φ(u)/φ(u − u*); p̂ = mean(w·1_F), its CoV and the Kish effective sample size of the weights of
the failed points) and plain Monte Carlo (p̂ = k/n with its Clopper–Pearson interval). The noise
seeds are drawn from their prior (weight 1), so p̂ is unbiased whatever the design point.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd

from marv_jax.analysis.stats import clopper_pearson
from marv_jax.studies.rare.limit_state import NOISE_SEEDS, LimitState, to_y
from marv_jax.studies.rare.statistics import Z95


@dataclasses.dataclass
class SamplingResult:
    method: str
    p: float
    cov: float
    interval: tuple[float, float]
    runs: int
    failures: int
    ess: float | None = None  # Kish ESS of the weights of the failed points (IS)
    ess_all: float | None = None  # Kish ESS of all weights (IS)
    u: np.ndarray | None = None
    y: np.ndarray | None = None
    noise: np.ndarray | None = None
    weights: np.ndarray | None = None
    rows: pd.DataFrame | None = None
    threshold: float = 0.0
    note: str = ""

    def summary(self) -> dict:
        return {"method": self.method, "p": self.p, "cov": self.cov,
                "interval_95": list(self.interval), "runs": self.runs,
                "failures": self.failures, "ess": self.ess, "ess_all": self.ess_all,
                "threshold": self.threshold, "note": self.note}


def _kish(w: np.ndarray) -> float:
    s2 = float(np.sum(w * w))
    return float(np.sum(w) ** 2 / s2) if s2 > 0 else 0.0


def _batched(limit_state: LimitState, u: np.ndarray, noise: np.ndarray, batch: int):
    ys, rows = [], []
    for a in range(0, len(u), batch):
        y, r = to_y(limit_state(u[a:a + batch], noise[a:a + batch]))
        ys.append(y)
        rows.append(r)
    return np.concatenate(ys), (None if rows[0] is None else pd.concat(rows, ignore_index=True))


def importance_sampling(limit_state: LimitState, center: np.ndarray, n: int, seed: int = 0,
                        threshold: float = 0.0, *, batch: int = 1024) -> SamplingResult:
    """P(y > threshold) from n points u ~ N(center, I), weights w = φ(u)/φ(u − c) =
    exp(|c|²/2 − u·c); noise seeds from their prior (weight 1). p̂ = mean(w·1_F),
    CoV = std(w·1_F)/(√n p̂), a normal 95 % interval (clipped at 0), the Kish ESS."""
    c = np.asarray(center, dtype=np.float64)
    rng = np.random.default_rng([int(seed), 1_000_001])
    u = c + rng.standard_normal((n, len(c)))
    nz = rng.integers(0, NOISE_SEEDS, n)
    y, rows = _batched(limit_state, u, nz, batch)
    w = np.exp(0.5 * c @ c - u @ c)
    f = y > threshold
    wf = w * f
    p = float(wf.mean())
    sd = float(wf.std(ddof=1)) if n > 1 else math.nan
    cov = sd / (math.sqrt(n) * p) if p > 0 else math.inf
    half = Z95 * sd / math.sqrt(n)
    return SamplingResult("is", p, cov, (max(0.0, p - half), p + half), n, int(f.sum()),
                          _kish(wf[f]) if f.any() else 0.0, _kish(w), u, y, nz, w, rows,
                          float(threshold))


def monte_carlo(limit_state: LimitState, dim: int, n: int, seed: int = 0,
                threshold: float = 0.0, *, batch: int = 1024) -> SamplingResult:
    """Plain Monte Carlo: p̂ = k/n, CoV √((1 − p̂)/(n p̂)), the two-sided Clopper–Pearson 95 %
    interval (``analysis.stats.clopper_pearson``)."""
    rng = np.random.default_rng([int(seed), 2_000_003])
    u = rng.standard_normal((n, dim))
    nz = rng.integers(0, NOISE_SEEDS, n)
    y, rows = _batched(limit_state, u, nz, batch)
    f = y > threshold
    k = int(f.sum())
    p = k / n
    cov = math.sqrt((1 - p) / (n * p)) if k else math.inf
    return SamplingResult("mc", p, cov, clopper_pearson(k, n, two_sided=True), n, k, u=u, y=y,
                          noise=nz, rows=rows, threshold=float(threshold))
