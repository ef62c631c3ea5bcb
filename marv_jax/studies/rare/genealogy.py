"""The CoV of subset simulation by clusters of common descent: every sample of every level descends
from one of the N level-0 samples, its *root*, and the N subtrees are independent, so a
delete-one-root jackknife of ln p̂ sees the chains' dependence within a level (chains that
share an ancestor, the adaptation included) and the covariance between levels (a deep subtree
counts above the threshold at every level), which Au & Beck's δ² = Σ_i δ_i² ignores.

This is the subset-simulation form of the variance estimators of interacting particle systems
by common ancestry (H. P. Chan, T. L. Lai, Ann. Statist. 41 (2013) 2877–2904; A. Lee,
N. Whiteley, Biometrika 105 (2018) 609–625), here by a delete-one-ancestor jackknife.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from marv_jax.studies.rare.levels import Level, seed_order


def level_roots(levels: list[Level]) -> list[np.ndarray]:
    """Each sample's level-0 ancestor (its *root*), per level: (N_i,) int arrays into level 0's
    samples. Level i's chain j starts from ``seed_order(level i−1's y, b_{i−1})[j]``, so the
    genealogy is a function of the levels alone (nothing more is stored, and a resumed run has
    it too)."""
    roots = [np.arange(levels[0].n)]
    for prev, lev in zip(levels[:-1], levels[1:], strict=True):
        parent = seed_order(prev.y, lev.conditioned_on)[lev.chain]
        roots.append(roots[-1][parent])
    return roots


@dataclasses.dataclass
class Genealogy:
    """The variance of ln p̂ by clusters of common descent (:func:`genealogy_variance`)."""

    var_jackknife: float  # delete-one-root jackknife of ln p̂ (∞ where it is undefined)
    var_sandwich: float  # the linearised cluster (sandwich) estimate
    roots: list[int]  # per level: how many level-0 samples have a descendant in it


def genealogy_variance(levels: list[Level], thresholds: list[float]) -> Genealogy:
    """The variance of ln p̂, p̂ = ∏_i P̂_i with P̂_i the fraction of level i's N_i samples above
    ``thresholds[i]``, by clusters of common descent. Every sample descends from one of the N
    level-0 samples (its root, :func:`level_roots`), and the N subtrees are independent given
    the thresholds and the proposal's spread. With n_ir of level i's samples descending from
    root r and A_ir of them above the threshold (A_i, N_i the level's totals):

    * the **jackknife** over roots: θ_(r) = Σ_i ln((A_i − A_ir)/(N_i − n_ir)) (p̂ without root r
      and its subtree), Var = (N − 1)/N Σ_r (θ_(r) − mean θ)²; undefined (∞) where one root
      carries every sample above some level's threshold;
    * the **sandwich**, its linearisation: Z_r = Σ_i (A_ir − P̂_i n_ir)/(N_i P̂_i),
      Var = N/(N − 1) Σ_r Z_r² (lower: it ignores how far p̂ moves when a big subtree goes).

    Both see what Au & Beck's δ² = Σ δ_i² misses: the chains of a level that share an ancestor
    (beyond a chain's own autocorrelation γ_i) and the covariance between levels (a root whose
    subtree lies deep counts above the threshold at every level). ``levels`` (m,) with their
    samples, ``thresholds`` (m,) the event of each level's conditional probability."""
    n0 = levels[0].n
    z = np.zeros(n0)
    theta = np.zeros(n0)
    roots = []
    for lev, r, t in zip(levels, level_roots(levels), thresholds, strict=True):
        ind = lev.y > t
        k = int(ind.sum())
        if k == 0:
            return Genealogy(math.inf, math.inf, roots + [len(np.unique(r))])
        a_r = np.bincount(r, weights=ind, minlength=n0)
        n_r = np.bincount(r, minlength=n0)
        z += (a_r - k / lev.n * n_r) / k
        with np.errstate(divide="ignore", invalid="ignore"):
            theta += np.log((k - a_r) / (lev.n - n_r))
        roots.append(int(np.count_nonzero(n_r)))
    var_sw = n0 / (n0 - 1) * float(np.sum(z * z))
    if np.all(np.isfinite(theta)):
        var_jk = (n0 - 1) / n0 * float(np.sum((theta - theta.mean()) ** 2))
    else:
        var_jk = math.inf
    return Genealogy(var_jk, var_sw, roots)
