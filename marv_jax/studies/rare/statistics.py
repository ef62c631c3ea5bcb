"""Small statistics of the estimates: the log-normal interval of an estimate with a CoV, Au &
Beck's correlation factor of a level's chains. (The exact binomial interval is
``analysis.stats.clopper_pearson``; the CoV of subset simulation by the levels' genealogy is in
:mod:`.genealogy`.)
"""

from __future__ import annotations

import math

import numpy as np

Z95 = 1.959963984540054


def lognormal_interval(p: float, cov: float, z: float = Z95) -> tuple[float, float]:
    """p·exp(∓z σ), σ² = ln(1 + cov²): a positive interval for an estimate with that CoV."""
    if not (p > 0 and np.isfinite(cov)):
        return (0.0, math.nan) if p == 0 else (math.nan, math.nan)
    s = math.sqrt(math.log1p(cov * cov))
    return p * math.exp(-z * s), p * math.exp(z * s)


def correlation_factor(indicator: np.ndarray) -> float:
    """Au & Beck (2001) eq. 29: γ = 2 Σ_{k=1}^{L−1} (1 − k/L) ρ(k) for the indicators of
    n_c chains of length L, ``indicator`` (n_c, L) bool; ρ(k) = R(k)/R(0) with
    R(k) = mean over lag-k pairs of I_j,l I_j,l+k − p². 0 where R(0) = 0 (all 0 or all 1)."""
    ind = np.asarray(indicator, dtype=np.float64)
    nc, length = ind.shape
    p = ind.mean()
    r0 = p * (1 - p)
    if r0 <= 0 or length < 2:
        return 0.0
    gamma = 0.0
    for k in range(1, length):
        rk = float(np.mean(ind[:, :length - k] * ind[:, k:])) - p * p
        gamma += 2.0 * (1.0 - k / length) * rk / r0
    return max(gamma, 0.0)
