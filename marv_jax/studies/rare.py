"""Small failure probabilities: subset simulation, FORM + importance sampling, plain Monte Carlo
(``marv rare``).

A campaign of 10 000 samples cannot resolve P ≈ 10⁻⁴. This module estimates
P(F), F = {y(θ) > x}, y a metric of the run with failed runs counted as +∞, with far fewer
model runs, by working in **standard-normal space**: every dispersed input θ_d is a function of
one coordinate u_d ~ N(0, 1) through θ_d = F_d⁻¹(Φ(u_d)) (``sampling.inverse_cdf`` applied to
the uniform Φ(u_d), so a point has exactly the campaign's distribution).

Estimators (generic: they see a batched function ``limit_state(u, noise) → y`` with
u (N, d) float64 and noise (N,) int64 and know nothing of the vehicle)

* :func:`subset_simulation` — Au & Beck (2001): P(F) = P(F_1) ∏ P(F_{i+1} | F_i) with
  intermediate events F_i = {y > b_i}, b_i the (1 − p0) sample quantile of level i; the
  conditional samples of level i + 1 by conditional sampling scaled per coordinate by the
  seeds' spread (Papaioannou et al. 2015's aCS, ``proposal="acs"``, the default since
  2026-12-17, its spread adapted after every step) — or the modified (component-wise)
  Metropolis algorithm (MMA) of Au & Beck — started from the N·p0 seeds above b_i, each chain
  1/p0 long (the seed counted). Each Markov step of all chains of a level is one batched call
  of ``limit_state``. **The CoV** (since 2026-12-24) is that of clusters of common
  descent (:func:`genealogy_variance`): every sample of every level descends from one of the
  N level-0 samples, its *root*, and the N subtrees are independent, so a delete-one-root
  jackknife of ln p̂ sees the chains' dependence within a level (chains that share an ancestor,
  the adaptation included) and the covariance between levels (a deep subtree counts above the
  threshold at every level), which Au & Beck's δ² = Σ_i δ_i² (δ_1² = (1 − p_1)/(N p_1),
  δ_i² = (1 − p_i)/(N p_i)(1 + γ_i), γ_i = 2 Σ_{k=1}^{L−1} (1 − k/L) ρ_i(k); Au & Beck 2001,
  eqs. 27–29) ignores. The 95 % interval is p̂·exp(±1.96 σ), σ² the jackknife's variance of
  ln p̂ (a log-normal interval: it stays positive); measured coverage on the exact problems
  (benchmarks/RESULTS.md, 2026-12-24, 1 000 seeds a row): in 266 dimensions 96.0 % at
  P = 10⁻⁴ (N = 1 250, ≤ 5 000 runs) and 95.7 % at 10⁻⁶ (N = 2 700, ≤ 15 000 runs), 96.1 % and
  94.4 % with held noise (the campaign's analogue), against 93.6 %, 91.2 %, 92.6 % and 85.5 % for
  Au & Beck's δ; 91–97.5 % on the smaller exact problems, 91 % where half of the event's
  variance is the per-run noise (Au & Beck's 76 %); in 10 dimensions at 10⁻⁶ 94.9 % (N = 1 250,
  ≤ 7 000 runs; Au & Beck's 89.7 %) and 94.5 % (N = 2 700; 91.2 %). The result also gives Au &
  Beck's ``cov_au_beck`` (its interval under-covers) and their bound for fully correlated levels
  ``cov_upper`` = Σ_i δ_i (a number: its interval covered 99.5–100 %, twice as wide as needed,
  so no interval of it is given). The estimator has an O(1/N) bias (measured mean p̂/P 1.00–1.03).
* :func:`form_search` + :func:`importance_sampling` — the most probable point u* of a smooth
  surrogate's limit state (HL-RF iteration, the FORM search: Hasofer–Lind, Rackwitz–Fiessler)
  then n points from N(u*, I), weights w = φ(u)/φ(u − u*); p̂ = mean(w·1_F), its CoV and the
  Kish effective sample size of the weights of the failed points.
* :func:`monte_carlo` — p̂ = k/n with its Clopper–Pearson interval.

The air. The campaign's layered wind and density profiles are Gauss–Markov sequences of
standard normals ε drawn from each run's PRNG key (80 a profile on the 1 km grid); in
:class:`CampaignProblem` these ε are **coordinates** like the dispersions' (ε = u: exactly the
key's law, and bit for bit its profiles where u equals its draws), so the chains explore the
profiles locally. Randomness that is not a coordinate (``noise``): the turbulence's initial
state and white noise and the sensor noise, thousands of numbers a run. They are held as an
**independent per-point input**: a model run with noise seed s gets the key
``fold_in(key(s), 0)`` — the turbulence of a scenario with ``seed: s``, so a ``cases:`` file
(``seed`` and ``air_normals``) reproduces each listed failure. Every MCMC proposal gets a fresh
noise seed, drawn from the level's generator, or with ``noise_refresh`` q < 1 a fraction q of
them (the others keep the state's). The chain then moves on (u, ω) jointly: a fresh ω is an
independence proposal from its own prior (acceptance ratio 1), a held one leaves ω alone; either
is followed by the accept-if-in-F_i rejection, and both kernels, so their random mixture, are
reversible for p(u) p(ω) 1_F(u, ω). So p̂ estimates the **same P(F) as plain Monte Carlo** over
the whole distribution (coordinates and noise), for every q; only the coordinates are explored
locally. A small q raises the acceptance where F depends on ω, but ω then changes rarely along
a chain (≈ q(L − 1) times in a chain of L states), so the states of a level share their
seeds' turbulence: that correlation is within chains and between levels, and the stated CoV
(the genealogy's jackknife: a held seed travels down its root's subtree) sees both, where Au &
Beck's δ saw only the first. For importance sampling
the noise is drawn from its prior (weight 1), so p̂ is unbiased whatever the design point; the
design point itself is a property of the surrogate with the turbulence held at one noise seed.

``choice`` inputs: u ↦ values[⌊Φ(u)·n⌋], the campaign's own mapping (exact distribution; the
level function is piecewise constant along that coordinate, which the MCMC handles and the
gradient cannot see: FORM holds it). ``fixed`` entries are not coordinates. ``grid`` campaigns
are refused (a grid is a design, not a distribution).

The genealogy's variance is the subset-simulation form of the variance estimators of
interacting particle systems by common ancestry (H. P. Chan, T. L. Lai, Ann. Statist. 41 (2013)
2877–2904; A. Lee, N. Whiteley, Biometrika 105 (2018) 609–625), here by a delete-one-ancestor
jackknife.

References: S.-K. Au, J. L. Beck, "Estimation of small failure probabilities in high
dimensions by subset simulation", Probab. Eng. Mech. 16 (2001) 263–277; I. Papaioannou,
W. Betz, K. Zwirglmaier, D. Straub, "MCMC algorithms for subset simulation", Probab. Eng. Mech.
41 (2015) 89–103; R. Rackwitz, B. Fiessler, "Structural reliability under combined random
load sequences", Comput. Struct. 9 (1978) 489–494.
"""

from __future__ import annotations

import dataclasses
import enum
import hashlib
import json
import math
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
from scipy import special, stats

from marv_jax.model import types
from marv_jax.scenario.config import ConfigError
from marv_jax.store import layout

Z95 = 1.959963984540054
FAIL_ONLY_THRESHOLD = float(np.finfo(np.float64).max)  # y > this ⇔ y = +∞ ⇔ a failed run
NOISE_SEEDS = 2**31  # noise seeds are drawn in [0, 2³¹)
STATE_FORMAT = "marv_jax.rare/1"  # a file format name: it stays as first written

LimitState = Callable[[np.ndarray, np.ndarray], Any]  # (u (N, d), noise (N,)) → y (N,) [, rows]


# --- small statistics ----------------------------------------------------------------------------

def lognormal_interval(p: float, cov: float, z: float = Z95) -> tuple[float, float]:
    """p·exp(∓z σ), σ² = ln(1 + cov²): a positive interval for an estimate with that CoV."""
    if not (p > 0 and np.isfinite(cov)):
        return (0.0, math.nan) if p == 0 else (math.nan, math.nan)
    s = math.sqrt(math.log1p(cov * cov))
    return p * math.exp(-z * s), p * math.exp(z * s)


def clopper_pearson(k: int, n: int, conf: float = 0.95) -> tuple[float, float]:
    """Two-sided exact binomial interval for k successes in n trials."""
    a = (1 - conf) / 2
    lo = 0.0 if k == 0 else float(stats.beta.ppf(a, k, n - k + 1))
    hi = 1.0 if k == n else float(stats.beta.ppf(1 - a, k + 1, n - k))
    return lo, hi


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


def _to_y(out) -> tuple[np.ndarray, pd.DataFrame | None]:
    if isinstance(out, tuple):
        y, rows = out
    else:
        y, rows = out, None
    y = np.asarray(y, dtype=np.float64).ravel()
    y = np.where(np.isnan(y), np.inf, y)  # a NaN metric is a failed run: +∞
    return y, rows


# --- subset simulation ---------------------------------------------------------------------------

@dataclasses.dataclass
class Level:
    """One level: its N samples (conditional on y > ``conditioned_on``) and what they gave."""

    index: int
    conditioned_on: float  # b_{i−1} (−∞ for the Monte-Carlo level 0)
    u: np.ndarray  # (N, d)
    y: np.ndarray  # (N,)
    noise: np.ndarray  # (N,) int64
    chain: np.ndarray  # (N,) chain index (−1 at level 0)
    step: np.ndarray  # (N,) step in its chain (0: the seed)
    accepted: np.ndarray  # (N,) bool: the state was a newly accepted proposal
    runs: int  # model runs this level cost
    proposal_std: float
    rows: pd.DataFrame | None = None
    seconds: float = 0.0

    @property
    def n(self) -> int:
        return len(self.y)

    @property
    def acceptance_rate(self) -> float:
        moves = self.step > 0
        return float(np.mean(self.accepted[moves])) if moves.any() else math.nan


@dataclasses.dataclass
class SubsetResult:
    p: float
    cov: float
    interval: tuple[float, float]
    runs: int
    levels: list[dict]  # per level: threshold b_i, p_i, acceptance rate, γ_i, δ_i, runs
    last: Level  # the samples of the last level
    threshold: float
    reached: bool  # the last level's threshold reached the target (else max_levels / max_runs)
    p0: float
    n_per_level: int
    note: str = ""
    cov_upper: float = math.nan  # Σ δ_i: Au & Beck's bound for fully correlated levels
    cov_au_beck: float = math.nan  # √(Σ δ_i²): Au & Beck's CoV for independent levels
    cov_method: str = "jackknife"  # how ``cov`` was estimated (genealogy_variance)

    @property
    def interval_au_beck(self) -> tuple[float, float]:
        """The interval of Au & Beck's CoV, p̂·exp(±1.96 √ln(1 + δ²)) (it under-covers)."""
        return lognormal_interval(self.p, self.cov_au_beck)

    def summary(self) -> dict:
        return {"method": "subset", "p": self.p, "cov": self.cov, "cov_method": self.cov_method,
                "interval_95": list(self.interval), "cov_au_beck": self.cov_au_beck,
                "interval_95_au_beck": list(self.interval_au_beck),
                "cov_upper": self.cov_upper, "runs": self.runs,
                "reached": self.reached,
                "threshold": self.threshold, "p0": self.p0, "n_per_level": self.n_per_level,
                "levels": self.levels, "note": self.note}


def _level_threshold(y: np.ndarray, p0: float) -> tuple[float, int]:
    """b_i = midpoint of the N·p0-th and (N·p0 + 1)-th largest values (Au & Beck), and how many
    samples lie above it. +∞ when N·p0 or more are +∞ (failed runs: the next threshold is the
    target's). On a tie at the N·p0-th value, b moves down to the next distinct value so that
    at least N·p0 samples seed the next level."""
    n = len(y)
    nc = min(max(1, int(round(p0 * n))), n - 1)
    s = np.sort(y)[::-1]
    a, b = s[nc - 1], s[nc]
    if np.isposinf(a):
        return math.inf, int(np.sum(np.isposinf(y)))
    if a == b:
        lower = s[s < a]
        b = lower[0] if len(lower) else a
    level = float(0.5 * (a + b)) if a != b else float(a)
    return level, int(np.sum(y > level))


def _settings_hash(settings: dict) -> str:
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def _save_level(state_dir: Path, lev: Level, fingerprint: str) -> None:
    from marv_jax.store import io

    state_dir.mkdir(parents=True, exist_ok=True)
    tmp = state_dir / f".level-{lev.index:02d}.npz.tmp"
    with open(tmp, "wb") as fh:
        np.savez(fh, u=lev.u, y=lev.y, noise=lev.noise, chain=lev.chain, step=lev.step,
                 accepted=lev.accepted, conditioned_on=np.float64(lev.conditioned_on))
    tmp.replace(state_dir / f"level-{lev.index:02d}.npz")
    if lev.rows is not None:
        io.write_parquet(state_dir / f"level-{lev.index:02d}.parquet", lev.rows)
    io.write_json(state_dir / f"level-{lev.index:02d}.json",
                  {"format": STATE_FORMAT, "fingerprint": fingerprint, "index": lev.index,
                   "conditioned_on": str(lev.conditioned_on), "runs": lev.runs,
                   "proposal_std": lev.proposal_std, "seconds": lev.seconds})


def _load_level(state_dir: Path, index: int, fingerprint: str) -> Level | None:
    meta_p = state_dir / f"level-{index:02d}.json"
    data_p = state_dir / f"level-{index:02d}.npz"
    if not (meta_p.exists() and data_p.exists()):
        return None
    try:
        meta = json.loads(meta_p.read_text())
        if meta.get("fingerprint") != fingerprint:
            return None
        with np.load(data_p) as z:
            arrays = {k: z[k] for k in ("u", "y", "noise", "chain", "step", "accepted")}
            b = float(z["conditioned_on"])
        rows_p = state_dir / f"level-{index:02d}.parquet"
        rows = pd.read_parquet(rows_p) if rows_p.exists() else None
    except (OSError, ValueError, KeyError):
        return None
    return Level(index, b, rows=rows, runs=int(meta["runs"]),
                 proposal_std=float(meta["proposal_std"]), seconds=float(meta["seconds"]),
                 **arrays)


def _seed_order(y: np.ndarray, b: float) -> np.ndarray:
    """The indices of the samples y (N,) above b, largest first (ties in index order): the seeds
    of the next level, chain j starting from sample ``order[j]``."""
    seeds = np.flatnonzero(y > b)
    return seeds[np.argsort(-y[seeds], kind="stable")]


def level_roots(levels: list[Level]) -> list[np.ndarray]:
    """Each sample's level-0 ancestor (its *root*), per level: (N_i,) int arrays into level 0's
    samples. Level i's chain j starts from ``_seed_order(level i−1's y, b_{i−1})[j]``, so the
    genealogy is a function of the levels alone (nothing more is stored, and a resumed run has
    it too)."""
    roots = [np.arange(levels[0].n)]
    for prev, lev in zip(levels[:-1], levels[1:], strict=True):
        parent = _seed_order(prev.y, lev.conditioned_on)[lev.chain]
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


def _take_rows(rows: pd.DataFrame | None, idx: np.ndarray) -> pd.DataFrame | None:
    return None if rows is None else rows.iloc[np.asarray(idx)].reset_index(drop=True)


class Proposal(enum.StrEnum):
    """The chains' proposal of :func:`subset_simulation`: ``mma``, the modified (component-wise)
    Metropolis algorithm of Au & Beck (2001), or ``acs``, adaptive conditional sampling scaled
    per coordinate by the seeds' spread (Papaioannou et al. 2015)."""

    MMA = "mma"
    ACS = "acs"


PROPOSALS = tuple(Proposal)
START_SPREAD = {Proposal.MMA: 1.0, Proposal.ACS: 0.6}  # σ (mma) or λ (acs) at level 1
# the measured coverage of subset_simulation's stated 95 % interval, quoted in rare.md
# (benchmarks/rare_validation.py and rare_analogue.py; benchmarks/RESULTS.md, 2026-12-24)
COVERAGE_TEXT = ("in 266 dimensions 96.0 % at P = 1e-4 (N = 1250, ≤ 5 000 runs) and 95.7 % at "
                 "1e-6 (N = 2700, ≤ 15 000 runs), 96.1 % and 94.4 % where the event depends "
                 "on the held per-run noise (Au & Beck's interval: 93.6 %, 91.2 %, 92.6 %, "
                 "85.5 %); 91–97.5 % on the smaller exact problems")
# The defaults (2026-12-17): the settings that gave the smallest actual CoV at
# P = 1e-4 in 5 000 runs on the exact analogue (benchmarks/rare_analogue.py; docs/findings.md §5)
DEFAULT_P0 = 0.1
DEFAULT_N = 1250
DEFAULT_PROPOSAL = Proposal.ACS
DEFAULT_ADAPT_WITHIN = True
DEFAULT_NOISE_REFRESH = 0.5
# depth (2026-12-24): P ≈ 1e-6 in ≤ 15 000 runs: six levels of 2 700 (14 850 runs);
# measured on the 266-dimension problems (benchmarks/rare_validation.py; benchmarks/RESULTS.md)
DEPTH_N = 2700
DEPTH_MAX_RUNS = 15000


def _mma_level(limit_state: LimitState, prev: Level, b: float, index: int, p0: float,
               n: int, sigma: float, rng: np.random.Generator, noise: bool,
               refresh: float = 1.0, proposal: Proposal = Proposal.MMA,
               step_target: float | None = None) -> Level:
    """Level ``index``: Markov chains from the samples of ``prev`` above b, ⌈n / n_seeds⌉
    states each (the seed counted), all chains one batched call per step.

    ``proposal`` "mma": modified Metropolis (Au & Beck 2001 §4): per component k,
    ξ_k ~ N(u_k, σ²), kept with probability min(1, φ(ξ_k)/φ(u_k)). "acs": conditional sampling
    scaled by the seeds (Papaioannou et al. 2015 §4, their aCS with λ = ``sigma`` held for the
    level): σ_k = min(1, λ s_k), s_k the standard deviation of the seeds in coordinate k, and
    ξ_k = √(1 − σ_k²) u_k + σ_k ε_k, reversible for N(0, 1) per component — coordinates the
    event confines (s_k ≪ 1) move little, the others (s_k ≈ 1) far. Either way the candidate
    (with a fresh noise seed when ``noise``, per chain and step with probability ``refresh``)
    is accepted if y > b. Holding ω for a step is the kernel on u given ω, refreshing it the
    joint kernel; both are reversible for p(u) p(ω) 1_F, so is their random mixture.

    ``step_target`` a*: σ (λ) is adapted within the level, after each step k of all chains,
    σ ← σ·exp((a_k − a*)/√k) with a_k that step's acceptance rate (Papaioannou et al. 2015's
    rule, applied per batched step rather than per group of chains: each step's kernel is
    reversible for the target given σ, and σ depends on the chains' past only)."""
    order = _seed_order(prev.y, b)
    nc = len(order)
    length = max(1, math.ceil(n / nc))
    u, y, nz = prev.u[order].copy(), prev.y[order].copy(), prev.noise[order].copy()
    if proposal == Proposal.ACS:
        spread = prev.u[order].std(axis=0, ddof=1) if nc > 1 else np.ones(u.shape[1])
        step_k = np.minimum(1.0, sigma * spread)
        keep_k = np.sqrt(1.0 - step_k * step_k)
    frames = [prev.rows]  # evaluated row frames; a state points at (frame, row)
    ptr = np.stack([np.zeros(nc, int), order], axis=1)
    us, ys, nzs, ptrs = [u.copy()], [y.copy()], [nz.copy()], [ptr.copy()]
    steps, accs = [np.zeros(nc, int)], [np.zeros(nc, bool)]
    runs = 0
    d = u.shape[1]
    for k in range(1, length):
        if proposal == Proposal.ACS:
            cand = keep_k * u + step_k * rng.standard_normal((nc, d))
        else:
            xi = u + sigma * rng.standard_normal((nc, d))
            ratio = np.exp(-0.5 * (xi * xi - u * u))
            keep = rng.random((nc, d)) < np.minimum(1.0, ratio)
            cand = np.where(keep, xi, u)
        fresh = rng.integers(0, NOISE_SEEDS, nc)
        if noise and refresh < 1.0:
            fresh = np.where(rng.random(nc) < refresh, fresh, nz)
        cand_noise = fresh if noise else nz
        y_c, rows_c = _to_y(limit_state(cand, cand_noise))
        frames.append(rows_c)
        runs += nc
        acc = y_c > b
        u = np.where(acc[:, None], cand, u)
        y = np.where(acc, y_c, y)
        nz = np.where(acc, cand_noise, nz)
        ptr = np.where(acc[:, None], np.stack([np.full(nc, k), np.arange(nc)], axis=1), ptr)
        us.append(u.copy())
        ys.append(y.copy())
        nzs.append(nz.copy())
        ptrs.append(ptr.copy())
        steps.append(np.full(nc, k))
        accs.append(acc.copy())
        if step_target is not None:
            sigma = float(np.clip(sigma * math.exp((acc.mean() - step_target) / math.sqrt(k)),
                                  0.05, 3.0))
            if proposal == Proposal.ACS:
                step_k = np.minimum(1.0, sigma * spread)
                keep_k = np.sqrt(1.0 - step_k * step_k)
    # sample (chain j, step l) at position j·L + l (chain-major: the correlation factor reads it)
    stack = lambda xs: np.stack(xs, axis=1).reshape((nc * length,) + xs[0].shape[1:])  # noqa: E731
    all_rows = None
    if all(f is not None for f in frames):
        flat = stack(ptrs)
        all_rows = pd.concat([frames[f].iloc[[r]] for f, r in flat], ignore_index=True)
    return Level(index, b, stack(us), stack(ys), stack(nzs),
                 np.repeat(np.arange(nc), length), stack(steps), stack(accs), runs, sigma,
                 all_rows)


def check_subset_settings(p0: float, n_per_level: int, noise_refresh: float = 1.0) -> None:
    """ConfigError (exit 2) for a level probability outside (0, 0.5), fewer than 2 chains or a
    noise-refresh fraction outside (0, 1]."""
    if not 0 < p0 < 0.5:
        raise ConfigError(f"--level-probability: {p0} must be in (0, 0.5)")
    if n_per_level * p0 < 2 or n_per_level < 4:
        raise ConfigError(f"--per-level: {n_per_level} × {p0} gives fewer than 2 chains")
    if not (isinstance(noise_refresh, (int, float)) and 0 < noise_refresh <= 1):
        raise ConfigError(f"--noise-refresh: {noise_refresh} must be in (0, 1] (the fraction of "
                          "Markov proposals that redraw the noise seed)")


def subset_simulation(limit_state: LimitState, dim: int, seed: int = 0, p0: float = DEFAULT_P0,
                      n_per_level: int = DEFAULT_N, threshold: float = 0.0, *,
                      max_levels: int = 12, max_runs: int | None = None,
                      proposal_std: float | None = None, adapt: bool = True,
                      target_acceptance: float = 0.44, noise: bool = True,
                      noise_refresh: float = DEFAULT_NOISE_REFRESH,
                      proposal: Proposal = DEFAULT_PROPOSAL,
                      adapt_within: bool = DEFAULT_ADAPT_WITHIN,
                      state_dir: str | Path | None = None,
                      settings: dict | None = None,
                      progress: Callable[[str], None] | None = None) -> SubsetResult:
    """Subset simulation (Au & Beck 2001) of P(y(u, ω) > ``threshold``), u ~ N(0, I_dim).

    ``limit_state(u, noise)``: u (N, dim) float64, noise (N,) int64 seeds in [0, 2³¹) → y (N,)
    (NaN counts as +∞), or (y, rows DataFrame with one row per point: carried with the samples).
    Level 0 draws N = ``n_per_level`` points by plain Monte Carlo; level i + 1 runs
    ⌈N p0⌉ Markov chains of ⌈1/p0⌉ states conditioned on y > b_i: with ``proposal`` "acs"
    (the default) the seeds' conditional sampling of :func:`_mma_level`, λ = ``proposal_std``
    (default 0.6), with "mma" the component-wise proposal N(u_k, σ²), σ = ``proposal_std``
    (default 1). With ``adapt`` σ (λ) is rescaled after each level,
    σ ← σ·exp((a_i − a*)/√i) with a_i its acceptance rate and a* = ``target_acceptance``
    (the adaptive scaling of Papaioannou et al. 2015 §4, between levels rather than inside
    one, so every level is a plain Markov chain; with ``adapt_within`` inside the level instead,
    after every batched step, the default: :func:`_mma_level`). Stops when b_i ≥ ``threshold``
    (then p̂ = p0^i·P̂(y > threshold | F_i)), or when another level would exceed ``max_runs``
    model runs (its cost: the next level's seeds × (chain length − 1)) or ``max_levels``: if
    some of the last level's samples are above ``threshold``, p̂ = p0^i·P̂(y > threshold | F_i)
    with that conditional probability below p0 (the final level's estimator, stopped by the
    budget: the level's ``budget_final``, and ``note`` says so); if none, ``reached`` is false
    and p̂ is the probability of the last level's threshold, which the result says.
    The CoV ``cov`` and the interval are the jackknife over the levels' genealogy
    (:func:`genealogy_variance`: the dependence of the chains within a level and the
    covariance between levels, from the run itself; where that jackknife is undefined, the
    cluster sandwich estimate, ``cov_method`` says which); ``cov_au_beck`` is Au & Beck's
    δ = √(Σ δ_i²) (no correlation between levels: an under-estimate) and ``cov_upper`` = Σ δ_i
    their bound for fully correlated levels (to first order δ² = Σ_ij ρ_ij δ_i δ_j with
    |ρ_ij| ≤ 1).
    With ``noise`` a fraction ``noise_refresh`` q of the proposals (default 0.5; 1: all) get a
    fresh noise seed (see the module docstring) and the others keep the state's seed: a
    mixture of two valid kernels, for an event that depends strongly on the noise, where fresh
    noise at every step is rarely accepted; without ``noise``, the seed travels with the state
    for ever (the chains then never explore the noise: biased, for tests only).

    Resumable: with ``state_dir`` each finished level is saved (``level-NN.npz``/.json,
    ``.parquet`` for rows) under a fingerprint of the settings; a re-run with the same settings
    loads the levels it finds and continues. Level i's random numbers come from
    ``numpy.random.default_rng([seed, i])``, so a resumed run gives the same result as one that
    was never interrupted. Returns a :class:`SubsetResult`.
    """
    check_subset_settings(p0, n_per_level, noise_refresh)
    if proposal not in PROPOSALS:
        raise ConfigError(f"--proposal: '{proposal}' (choose {' or '.join(PROPOSALS)})")
    proposal = Proposal(proposal)
    if proposal_std is None:
        proposal_std = START_SPREAD[proposal]
    say = progress or (lambda _msg: None)
    fp = _settings_hash({"seed": int(seed), "p0": p0, "n": int(n_per_level), "dim": int(dim),
                         "threshold": float(threshold), "sigma": float(proposal_std),
                         "adapt": bool(adapt), "target": float(target_acceptance),
                         "noise": bool(noise), **(settings or {}),
                         **({"refresh": float(noise_refresh)} if noise_refresh != 1.0 else {}),
                         **({"proposal": proposal.value} if proposal != Proposal.MMA else {}),
                         **({"adapt_within": True} if adapt_within else {})})
    sdir = Path(state_dir) if state_dir is not None else None
    levels: list[Level] = []
    info: list[dict] = []
    runs = 0
    p_prod = 1.0
    cov2 = 0.0
    sigma = float(proposal_std)
    reached = False
    note = ""
    b = -math.inf
    for i in range(max_levels):
        lev = _load_level(sdir, i, fp) if sdir is not None else None
        if lev is None:
            rng = np.random.default_rng([int(seed), i])
            t0 = time.perf_counter()
            if i == 0:
                u = rng.standard_normal((n_per_level, dim))
                nz = rng.integers(0, NOISE_SEEDS, n_per_level)
                y, rows = _to_y(limit_state(u, nz))
                lev = Level(0, -math.inf, u, y, nz, np.full(n_per_level, -1),
                            np.zeros(n_per_level, int), np.zeros(n_per_level, bool),
                            n_per_level, sigma, rows)
            else:
                lev = _mma_level(limit_state, levels[-1], b, i, p0, n_per_level, sigma, rng,
                                 noise, noise_refresh, proposal,
                                 target_acceptance if adapt and adapt_within else None)
            lev.seconds = time.perf_counter() - t0
            if sdir is not None:
                _save_level(sdir, lev, fp)
        levels.append(lev)
        runs += lev.runs
        sigma = lev.proposal_std
        if adapt and not adapt_within and i > 0 and np.isfinite(lev.acceptance_rate):
            # Papaioannou et al. (2015) §4's scaling rule, applied between levels
            sigma = float(np.clip(sigma * math.exp((lev.acceptance_rate - target_acceptance)
                                                   / math.sqrt(i)), 0.05, 3.0))
        b, n_above = _level_threshold(lev.y, p0)
        final = b >= threshold
        # the next level costs n_above·(⌈N/n_above⌉ − 1) runs (its chains less their seeds:
        # more than N − n_above where tied states put more than N·p0 seeds above b)
        over_budget = (i == max_levels - 1 or (
            max_runs is not None and n_above > 0
            and runs + n_above * (math.ceil(n_per_level / n_above) - 1) > max_runs))
        n_hit = int(np.sum(lev.y > threshold))
        budget_final = not final and over_budget and n_hit > 0
        if budget_final:
            # no budget for another level, but the target is seen: P(F | F_i) from this
            # level's samples, below p0 (the estimator of the final level, stopped early)
            final = True
            note = (f"the budget ended the levels at level {i}: its conditional probability "
                    f"{n_hit / lev.n:.4g} (< p0 = {p0:g}) is estimated from its {lev.n} samples "
                    f"({n_hit} above the threshold)")
        if final:
            p_i = n_hit / lev.n
        else:
            p_i = n_above / lev.n
        if i == 0:
            gamma = 0.0
        else:
            nc = int(lev.chain.max()) + 1
            ind = (lev.y > (threshold if final else b)).reshape(nc, -1)
            gamma = correlation_factor(ind)
        d2 = (1 - p_i) / (lev.n * p_i) * (1 + gamma) if p_i > 0 else math.inf
        cov2 += d2
        p_prod *= p_i
        info.append({"level": i, "conditioned_on": lev.conditioned_on,
                     "threshold": float(threshold) if final else b, "p_conditional": p_i,
                     "n": lev.n, "chains": int(lev.chain.max()) + 1 if i else 0,
                     "acceptance_rate": lev.acceptance_rate, "gamma": gamma,
                     "cov": math.sqrt(d2), "runs": lev.runs, "seconds": round(lev.seconds, 2),
                     "final": final, **({"budget_final": True} if budget_final else {})})
        say(f"level {i}: b = {info[-1]['threshold']:.6g}, p_i = {p_i:.4g}, "
            f"acceptance {lev.acceptance_rate:.3f}, γ = {gamma:.2f}, {runs} runs")
        if final:
            reached = True
            break
        if n_above == 0:
            note = f"no sample above the level threshold at level {i} (b = {b:.6g})"
            break
        if over_budget:
            note = (f"stopped at {runs} model runs (max_runs {max_runs})" if i < max_levels - 1
                    else f"stopped after max_levels = {max_levels}")
            break
    if not reached:
        target = ("a failure (y = +∞)" if threshold >= FAIL_ONLY_THRESHOLD
                  else f"y > {threshold:.6g}")
        note += (f"; the target threshold was not reached: p̂ is P(y > {info[-1]['threshold']:.6g})"
                 f", the last level's threshold, and P({target}) is below it (that event lies "
                 "inside the last level's)")
    p = p_prod
    cov = math.sqrt(cov2)
    cov_upper = float(sum(lv["cov"] for lv in info))
    gen = genealogy_variance(levels, [float(lv["threshold"]) for lv in info])
    for lv, nr in zip(info, gen.roots, strict=False):
        lv["roots"] = nr
    if math.isfinite(gen.var_jackknife) or not math.isfinite(gen.var_sandwich):
        var = gen.var_jackknife
        cov_method = "jackknife"
    else:
        var = gen.var_sandwich
        cov_method = "sandwich"
        note += ("; one level-0 sample's descendants are all the samples above some level's "
                 "threshold, so the jackknife over roots is undefined: the CoV is the cluster "
                 "sandwich estimate (it under-states)")
    cov_g = math.sqrt(math.expm1(var)) if math.isfinite(var) else math.inf
    return SubsetResult(p, cov_g, lognormal_interval(p, cov_g), runs, info, levels[-1],
                        float(threshold) if reached else float(info[-1]["threshold"]), reached,
                        p0, n_per_level, note.lstrip("; "), cov_upper, cov, cov_method)


# --- FORM and importance sampling ----------------------------------------------------------------

@dataclasses.dataclass
class FormResult:
    u: np.ndarray  # design point (d,)
    beta: float
    converged: bool
    iterations: int
    value: float  # surrogate at u*
    grad_norm: float
    reason: str  # why the design point is not usable ('' when it is)
    trace: list

    @property
    def usable(self) -> bool:
        return self.converged and not self.reason


def form_search(value_and_grad: Callable[[np.ndarray], tuple[float, np.ndarray]], dim: int,
                threshold: float, *, u0: np.ndarray | None = None, iterations: int = 30,
                tol: float = 1e-3, max_step: float = 1.0) -> FormResult:
    """The most probable point of {s(u) ≥ threshold}: HL-RF iteration on G(u) = threshold −
    s(u), u_{k+1} = [(∇G·u_k − G(u_k))/|∇G|²] ∇G, each step limited to ``max_step`` in norm.

    ``value_and_grad(u (d,)) → (s, ∂s/∂u (d,))``. Converged when |Δu| < tol·max(1, |u|) and
    |G| < tol·max(1, |threshold|). The design point is refused (``reason`` set) when a gradient is
    not finite or vanishes (the surrogate is flat or saturated: no direction to follow), or when
    the iteration does not converge — importance sampling around it would then be a guess."""
    u = np.zeros(dim) if u0 is None else np.asarray(u0, dtype=np.float64).copy()
    trace = []
    reason = ""
    converged = False
    s, g = math.nan, np.full(dim, math.nan)
    k = 0
    for k in range(1, iterations + 1):
        s, g = value_and_grad(u)
        s, g = float(s), np.asarray(g, dtype=np.float64)
        gn = float(np.linalg.norm(g))
        trace.append({"iteration": k, "value": s, "grad_norm": gn,
                      "beta": float(np.linalg.norm(u))})
        if not (np.isfinite(s) and np.all(np.isfinite(g))):
            reason = f"the surrogate or its gradient is not finite at iteration {k}"
            break
        if gn < 1e-12 * max(1.0, abs(s)):
            reason = (f"the surrogate's gradient vanishes at iteration {k} (|∇s| = {gn:.3g}): "
                      "it is flat or saturated there")
            break
        G, dG = threshold - s, -g
        new = (dG @ u - G) / (dG @ dG) * dG
        step = new - u
        sn = float(np.linalg.norm(step))
        if sn > max_step:
            step *= max_step / sn
        u = u + step
        if sn < tol * max(1.0, float(np.linalg.norm(u))) and abs(G) < tol * max(1.0,
                                                                               abs(threshold)):
            converged = True
            break
    if not converged and not reason:
        reason = (f"the HL-RF iteration did not converge in {iterations} iterations "
                  f"(last surrogate {s:.6g} against {threshold:.6g})")
    return FormResult(u, float(np.linalg.norm(u)), converged, k, s,
                      float(np.linalg.norm(g)), reason, trace)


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
        y, r = _to_y(limit_state(u[a:a + batch], noise[a:a + batch]))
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
    """Plain Monte Carlo: p̂ = k/n, CoV √((1 − p̂)/(n p̂)), the Clopper–Pearson 95 % interval."""
    rng = np.random.default_rng([int(seed), 2_000_003])
    u = rng.standard_normal((n, dim))
    nz = rng.integers(0, NOISE_SEEDS, n)
    y, rows = _batched(limit_state, u, nz, batch)
    f = y > threshold
    k = int(f.sum())
    p = k / n
    cov = math.sqrt((1 - p) / (n * p)) if k else math.inf
    return SamplingResult("mc", p, cov, clopper_pearson(k, n), n, k, u=u, y=y, noise=nz,
                          rows=rows, threshold=float(threshold))


# --- the campaign adapter ------------------------------------------------------------------------

DEFAULT_SURROGATE = "rate_limit_time_s"
FORM_SURROGATE = "peak_mass_offset_m"


def _air_plant(c, n_wind: int, n_density: int):
    """The campaign's ``Plant`` whose runs take their layered profiles' standard normals as
    batched leaves (``Draws`` with ``normals`` set: (n_wind, 2) and (n_density,) per run, after
    the dispersed leaves and the key) instead of drawing them from the key."""
    import jax

    from marv_jax.engine import kernel
    from marv_jax.model.types import Draws
    from marv_jax.scenario import config

    class AirPlant(kernel.Plant):
        def __init__(self, c):
            super().__init__(c)
            z = Draws(np.zeros((n_wind, 2), self.np_dtype), np.zeros((n_density,), self.np_dtype),
                      normals=True)
            self.nominal = dataclasses.replace(self.nominal, draws=z)
            axes = jax.tree_util.tree_map(lambda _: None, self.nominal)
            for attrs, _ in self.attrs:
                axes = config.with_leaf(axes, attrs, 0)
            axes = config.with_leaf(axes, ("key",), 0)
            self.in_axes = dataclasses.replace(axes, draws=Draws(0, 0, normals=True))

        def params(self, leaves, nominal=None):
            *rest, wind_eps, density_eps = leaves
            p = super().params(rest, nominal)
            return dataclasses.replace(p, draws=Draws(wind_eps, density_eps, normals=True))

    return AirPlant(c)


class CampaignProblem:
    """A campaign as a limit state in standard-normal space.

    Coordinates: one per dispersion entry that is not ``fixed`` (a group is one coordinate), in
    list order (``names``). A point u (N, d) → uniforms Φ(u) (clipped to [2⁻⁵³, 1 − 2⁻⁵³]) →
    ``sampling.inverse_cdf`` → the input columns of ``kernel.rows_frame`` → the campaign's own
    compiled kernel (``kernel.get_kernel``, one program for every call, batches padded to it).

    **The air's coordinates** (``air``, where the wind or the density is layered): then the
    standard normals ε of the layered profiles (the innovations of their Gauss–Markov sequences,
    docs/model.md §3b; ``n_knots`` each for the wind speed, the wind direction and the density,
    80 on the default 1 km grid) are coordinates too, after the dispersions
    (``air.wind_speed[k]``, ``air.wind_direction[k]``, ``air.density[k]``): ε = u exactly,
    the campaign's own law (its key draws ε ~ N(0, 1) i.i.d.: ``wind.draw_normals``), so a
    point still has exactly the campaign's distribution, and the chains explore the profiles
    locally. The rest of the air (the turbulence's initial state and white noise, the sensor
    noise: thousands of numbers) stays the per-run noise seed s (N,): each run's key is
    ``fold_in(key(s), 0)`` (a scenario with ``seed: s``). Without ``air`` the profiles too come
    from s (the behaviour before the coordinates existed). ``__call__`` → (level values y (N,),
    rows): y = the metric, +∞ for a failed run (status not ``ok`` or a non-finite metric).
    """

    def __init__(self, c, metric: str, *, batch: int = 104, devices: int | None = None,
                 air: bool = True):
        from marv_jax.engine import kernel
        from marv_jax.model import wind
        from marv_jax.numerics.columns import METRIC_COLUMNS

        if metric not in METRIC_COLUMNS:
            raise ConfigError(f"--metric: '{metric}' is not a metric (one of "
                              f"{', '.join(METRIC_COLUMNS)})")
        c = layout.resolve(c)
        if c.sampler == "grid":
            raise ConfigError(f"{c.name}: key 'sampler': a grid campaign is a design, not a "
                              "distribution; rare events need mc (lhs/sobol: their marginals)")
        self.campaign = c
        self.metric = metric
        self.plant = kernel.Plant(c)
        self.dims = self.plant.sampler.dims
        self.coords = [d for d in self.dims if d.entry.dist != "fixed"]
        if not self.coords:
            raise ConfigError(f"{c.name}: no dispersed input: nothing to sample")
        self.names = [d.group_column or d.paths[0] for d in self.coords]
        nominal = self.plant.nominal
        n = wind.n_knots(nominal.wind)
        layered = self.plant.random and nominal.wind.model == types.WindModel.LAYERED
        self.n_wind = n if layered else 0
        self.n_density = (n if self.plant.random
                          and nominal.atmosphere.model == types.DensityModel.LAYERED else 0)
        self.air = bool(air and (self.n_wind or self.n_density))
        if not self.air:
            self.n_wind = self.n_density = 0
        self.air_names = ([f"air.wind_speed[{k}]" for k in range(self.n_wind)]
                          + [f"air.wind_direction[{k}]" for k in range(self.n_wind)]
                          + [f"air.density[{k}]" for k in range(self.n_density)])
        self.devs = kernel.select_devices(devices)
        self.batch = kernel.kernel_batch(batch, len(self.devs))
        self.run_plant = (_air_plant(c, self.n_wind, self.n_density) if self.air
                          else self.plant)
        self.kern = kernel.get_kernel(self.run_plant, self.batch, self.devs)
        self.runs = 0
        self.seconds = 0.0

    @property
    def dim(self) -> int:
        """Coordinates: the dispersions' and (``air``) the air's."""
        return len(self.coords) + len(self.air_names)

    @property
    def all_names(self) -> list[str]:
        return self.names + self.air_names

    def air_normals(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The layered profiles' ε of the points u (N, d): wind (N, n_wind, 2) (speed,
        direction) and density (N, n_density); both (N, 0, …) without ``air``."""
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        a, nw = len(self.coords), self.n_wind
        ws, wd = u[:, a:a + nw], u[:, a + nw:a + 2 * nw]
        return np.stack([ws, wd], axis=-1), u[:, a + 2 * nw:a + 2 * nw + self.n_density]

    def uniforms(self, u: np.ndarray) -> np.ndarray:
        """(N, n_dims) uniforms of the sampler's dimensions (fixed ones 0.5, unused)."""
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        out = np.full((len(u), len(self.dims)), 0.5)
        for j, d in enumerate(self.coords):
            out[:, d.index] = np.clip(special.ndtr(u[:, j]), 2.0**-53, 1 - 2.0**-53)
        return out

    def values(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Input columns (``Sampler.columns``, YAML units) of the points u (N, d)."""
        return self.plant.sampler.values_at(self.uniforms(u))

    def rows(self, u: np.ndarray, noise: np.ndarray) -> pd.DataFrame:
        """The campaign rows of the points (``sample_id`` = index in the call) with
        ``noise_seed`` and the coordinates ``u.<name>``."""
        import jax

        from marv_jax.engine import kernel
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        noise = np.asarray(noise, dtype=np.int64)
        frames = []
        t0 = time.perf_counter()
        for a in range(0, len(u), self.batch):
            part = np.arange(a, min(a + self.batch, len(u)))
            padded = kernel.pad_ids(part, self.batch)
            vals = self.values(u[padded])
            leaves = [(np.asarray(vals[p], dtype=np.float64) / f).astype(self.plant.np_dtype)
                      for p, (_, f) in zip(self.plant.paths, self.plant.attrs, strict=True)]
            if self.plant.random:
                leaves.append(noise_keys(noise[padded]))
            if self.air:
                leaves.extend(z.astype(self.plant.np_dtype) for z in self.air_normals(u[padded]))
            metrics, status = jax.device_get(self.kern.compiled(self.kern.put(self.run_plant,
                                                                               leaves)))
            fr = kernel.rows_frame(self.plant.sampler, part, {k: v[:len(part)]
                                                           for k, v in vals.items()},
                                 metrics, status)
            frames.append(fr)
        self.seconds += time.perf_counter() - t0
        self.runs += len(u)
        df = pd.concat(frames, ignore_index=True)
        df.insert(2, "noise_seed", noise)
        for j, name in enumerate(self.names):  # (the air's ε: the levels' u arrays, not here)
            df[f"u.{name}"] = u[:, j]
        return df

    def level_values(self, rows: pd.DataFrame) -> np.ndarray:
        y = rows[self.metric].to_numpy(dtype=np.float64)
        failed = (rows["status"].astype(str).to_numpy() != "ok") | ~np.isfinite(y)
        return np.where(failed, np.inf, y)

    def __call__(self, u, noise):
        rows = self.rows(u, noise)
        return self.level_values(rows), rows


_NOISE_KEYS: dict = {}


def noise_keys(seeds) -> np.ndarray:
    """Key data (n, 2) uint32 of fold_in(key(s), 0) per seed s: the air of a scenario with
    ``seed: s`` (the bits of ``config.sample_key_data(s, 0)``: the tests check them)."""
    import jax
    import jax.numpy as jnp

    seeds = np.asarray(seeds, dtype=np.int64)
    if not len(seeds):
        return np.zeros((0, 2), np.uint32)
    if "f" not in _NOISE_KEYS:
        _NOISE_KEYS["f"] = jax.jit(jax.vmap(lambda s: jax.random.key_data(
            jax.random.fold_in(jax.random.key(s), np.uint32(0)))))
    size = 1 << max(3, (len(seeds) - 1).bit_length())
    padded = np.concatenate([seeds, np.zeros(size - len(seeds), np.int64)])
    return np.asarray(_NOISE_KEYS["f"](jnp.asarray(padded)), dtype=np.uint32)[:len(seeds)]


# --- the smooth surrogate for FORM (jax.grad through the scan) ------------------------------------

class CampaignSurrogate:
    """s(u): the smooth surrogate of ``worst_case`` (soft-max through the scan, soft clips) of
    the peak mass offset |r| (m) over the whole flight, as a function of the coordinates u (the
    air's among them, where the problem has them), the rest of the air (the turbulence) held at
    the noise seed ``noise_seed``; ``value_and_grad(u (d,))`` by ``jax.grad``.
    ``choice`` coordinates are held at the values of ``u_hold`` (their gradient is 0)."""

    def __init__(self, problem: CampaignProblem, noise_seed: int, u_hold: np.ndarray,
                 temperature: float = 1e-4):
        import jax
        import jax.numpy as jnp
        import jax.scipy.special as jsp

        from marv_jax.model.types import Draws
        from marv_jax.studies import worst_case

        self.problem = problem
        plant = problem.plant
        if plant.nominal.env.sampled:
            raise ConfigError(f"{problem.campaign.name}: key 'controller.rate_hz': the gradient "
                              "search runs the continuous law only")
        held_vals = problem.values(np.asarray(u_hold)[None])
        smooth = worst_case.smooth_params(plant.nominal)
        key = noise_keys([noise_seed])[0] if plant.random else None
        eps = 2.0**-53
        col = {d.index: j for j, d in enumerate(problem.coords)}

        def mapped(entry, uj, nominal, held):
            dist = entry.dist
            phi = jnp.clip(jsp.ndtr(uj), eps, 1 - eps)
            if dist == "uniform":
                return entry.low + phi * (entry.high - entry.low)
            if dist == "normal":
                if entry.std == 0.0:
                    return jnp.asarray(entry.mean)
                if entry.truncate is None:
                    return entry.mean + entry.std * uj
                if isinstance(entry.truncate, tuple):
                    lo, hi = ((t - entry.mean) / entry.std for t in entry.truncate)
                else:
                    lo, hi = -entry.truncate, entry.truncate
                pa, pb = float(special.ndtr(lo)), float(special.ndtr(hi))
                return entry.mean + entry.std * jnp.clip(jsp.ndtri(pa + phi * (pb - pa)), lo, hi)
            if dist == "relative":
                if entry.shape == "uniform":
                    s = 2.0 * phi - 1.0
                else:
                    pa, pb = float(special.ndtr(-3.0)), float(special.ndtr(3.0))
                    s = jnp.clip(jsp.ndtri(pa + phi * (pb - pa)), -3.0, 3.0) / 3.0
                return nominal * (1.0 + s * (entry.pct / 100.0))
            return jnp.asarray(held)  # choice: held

        def surrogate(u):
            leaves = []
            for d in problem.dims:
                for path, nominal in zip(d.paths, d.nominal, strict=True):
                    held = float(held_vals[path][0])
                    v = (mapped(d.entry, u[col[d.index]], nominal, held)
                         if d.index in col else jnp.asarray(held))
                    leaves.append((path, v))
            by_path = dict(leaves)
            out = [by_path[p] / f for p, (_, f) in zip(plant.paths, plant.attrs, strict=True)]
            if key is not None:
                out.append(jnp.asarray(key))
            p = plant.params(out, smooth)
            if problem.air:  # the profiles from the air's coordinates (differentiable)
                a, nw, nd = len(problem.coords), problem.n_wind, problem.n_density
                z = Draws(jnp.stack([u[a:a + nw], u[a + nw:a + 2 * nw]], -1),
                          u[a + 2 * nw:a + 2 * nw + nd], normals=True)
                p = dataclasses.replace(p, draws=z)
            return worst_case.surrogate_run(p, FORM_SURROGATE, temperature,
                                             problem.campaign.sim.n_steps > 5000)

        self._vg = jax.jit(jax.value_and_grad(surrogate))

    def value_and_grad(self, u):
        import jax

        v, g = jax.device_get(self._vg(np.asarray(u, dtype=np.float64)))
        return float(v), np.asarray(g)


# --- the command ---------------------------------------------------------------------------------

def _most_probable(rows: pd.DataFrame, u: np.ndarray, failed: np.ndarray, k: int):
    """Indices of the k failed points of highest standard-normal density (smallest |u|),
    distinct (noise seed, u)."""
    idx = np.flatnonzero(failed)
    if not len(idx):
        return []
    r2 = np.sum(u[idx] ** 2, axis=1)
    order = idx[np.argsort(r2, kind="stable")]
    seen, out = set(), []
    for i in order:
        key = (int(rows["noise_seed"].iloc[i]), tuple(np.round(u[i], 12)))
        if key in seen:
            continue
        seen.add(key)
        out.append(int(i))
        if len(out) == k:
            break
    return out


def cases_file(c, problem: CampaignProblem, rows: pd.DataFrame, picks: list[int],
               u: np.ndarray) -> dict:
    """A scenario file (``cases:`` form) of the campaign's scenario with one case per pick:
    every dispersed path's value, ``seed`` = the point's noise seed (its turbulence and sensor
    noise; all its air without the air's coordinates) and, with them, ``air_normals``: the
    point's ε of the layered profiles (``config.AirNormalsConfig``, exact: floats round-trip
    through the YAML)."""
    from marv_jax.scenario import config

    base = {k: v for k, v in config.resolved_dict(c).items()
            if k in config.Scenario.model_fields}
    base["name"] = f"{c.name}_rare_failures"
    cases = []
    for rank, i in enumerate(picks):
        sets: dict[str, Any] = {p: float(rows[p].iloc[i]) for p in problem.plant.paths}
        if problem.plant.random:
            sets["seed"] = int(rows["noise_seed"].iloc[i])
        if problem.air:
            w, dn = problem.air_normals(u[i][None])
            sets["air_normals"] = {"wind_speed": w[0, :, 0].tolist(),
                                   "wind_direction": w[0, :, 1].tolist(),
                                   "density": dn[0].tolist()}
        cases.append({"name": f"failure_{rank}",
                      "description": f"|u| = {float(np.linalg.norm(u[i])):.4f}, status "
                                     f"{rows['status'].iloc[i]}, {problem.metric} = "
                                     f"{float(rows[problem.metric].iloc[i]):.6g}",
                      "set": sets})
    base["cases"] = cases
    return base


def verify_cases(path: Path, metric: str, threshold: float, expected: list[float]) -> list[dict]:
    """Run a written cases file (``cases.run_cases``: one unbatched run per case) → per case its
    status, its level value (metric, +∞ when failed) against the expected, and whether the
    event (level value > ``threshold``) is reproduced."""
    from marv_jax.studies import cases as cases_mod

    df, _ = cases_mod.run_cases(path)
    out = []
    for (_, r), e in zip(df.iterrows(), expected, strict=True):
        v = float(r[metric])
        lv = math.inf if str(r["status"]) != "ok" or not math.isfinite(v) else v
        out.append({"case": str(r["case"]), "status": str(r["status"]), "level_value": lv,
                    "expected_level_value": float(e), "reproduced": bool(lv > threshold)})
    return out


def run_rare(c, metric: str | None, threshold: float | None, out: str | Path, *,
             method: str = "subset", p0: float = DEFAULT_P0, n_per_level: int = DEFAULT_N,
             failed_only: bool = False, surrogate: str = DEFAULT_SURROGATE, seed: int = 0,
             max_levels: int = 12, max_runs: int | None = None, is_samples: int = 1000,
             mc_samples: int = 10000, n_cases: int = 3, verify: bool = True,
             noise_refresh: float | None = None, air: bool = True,
             proposal: Proposal = DEFAULT_PROPOSAL, adapt_within: bool = DEFAULT_ADAPT_WITHIN,
             devices: int | None = None, quiet: bool = False) -> dict:
    """``marv rare``: estimate P(metric > threshold) (failed runs +∞) or, with ``failed_only``,
    P(failure) with ``surrogate`` as the continuous level metric; write ``rare.json``,
    ``rare.md``, ``samples.parquet`` (the last level's / the sampled points' rows),
    ``failures.yaml`` (the most probable failure points as runnable cases) into ``out``;
    ``out/levels/`` holds the per-level state (subset: resumable). ``air``: the layered
    profiles' normals are coordinates (:class:`CampaignProblem`); ``noise_refresh`` (subset):
    the fraction of Markov proposals that redraw the noise seed (default 0.5; an explicit value
    with ``method`` mc or is is refused: their runs all draw fresh noise), ``proposal``
    (subset): "acs" (λ = 0.6 at level 1, Papaioannou et al.'s start; the default) or "mma"
    (σ = 1 at level 1), ``adapt_within`` (subset, default true): the spread adapted after every
    Markov step (:func:`subset_simulation`; the defaults' measured actual CoV and coverage:
    benchmarks/RESULTS.md, 2026-12-24, and docs/findings.md §5)."""
    from marv_jax.store import io

    if method not in ("subset", "is", "mc"):
        raise ConfigError(f"--method: '{method}' (choose subset, is or mc)")
    if noise_refresh is not None and method != "subset":
        raise ConfigError(f"--noise-refresh: only with --method subset (not {method})")
    if noise_refresh is None:  # subset's default; mc and is draw fresh noise for every run
        noise_refresh = DEFAULT_NOISE_REFRESH if method == "subset" else 1.0
    if method == "subset":
        check_subset_settings(p0, n_per_level, noise_refresh)
        if proposal not in PROPOSALS:
            raise ConfigError(f"--proposal: '{proposal}' (choose {' or '.join(PROPOSALS)})")
    if method == "is" and not failed_only:
        raise ConfigError("--method is: runs with --failed-only (its FORM search uses the "
                          "smooth peak-mass-offset surrogate of a failure)")
    if min(is_samples, mc_samples) < 2:
        raise ConfigError("--samples: needs at least 2 model runs")
    if failed_only:
        level_metric = surrogate
        x = FAIL_ONLY_THRESHOLD
    else:
        if metric is None or threshold is None:
            raise ConfigError("marv rare: --metric and --threshold are needed (or --failed-only)")
        if not np.isfinite(threshold):
            raise ConfigError(f"--threshold: {threshold} must be finite")
        level_metric, x = metric, float(threshold)
    outp = Path(out)
    if problem := io.writable_dir_problem(outp):
        raise ConfigError(f"{outp}: output directory not writable: {problem}")
    c = layout.resolve(c)
    say = (lambda m: None) if quiet else (lambda m: print(f"marv rare: {m}", flush=True))
    n_chains = max(2, math.ceil(n_per_level * p0))
    prob = CampaignProblem(c, level_metric, batch={"subset": n_chains, "is": 64}.get(method, 256),
                           devices=devices, air=air)
    event = ("failure (any status but ok)" if failed_only
             else f"{metric} > {threshold:g} (failed runs +∞)")
    settings = {"campaign": layout.config_hash(c), "metric": level_metric, "event": event,
                **({"air": "coordinates"} if prob.air else {})}
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if method == "subset":
        res = subset_simulation(prob, prob.dim, seed, p0, n_per_level, x,
                                max_levels=max_levels, max_runs=max_runs,
                                noise=prob.plant.random, noise_refresh=noise_refresh,
                                proposal=proposal, adapt_within=adapt_within,
                                state_dir=outp / "levels",
                                settings=settings, progress=say)
        summary = res.summary()
        u_last, y_last, rows_last = res.last.u, res.last.y, res.last.rows
    elif method == "mc":
        res = monte_carlo(prob, prob.dim, mc_samples, seed, x, batch=prob.batch)
        summary = res.summary()
        u_last, y_last, rows_last = res.u, res.y, res.rows
    else:
        res, form = _importance(prob, c, x, failed_only, is_samples, seed, say)
        extra["form"] = form
        if res is None:
            summary = {"method": "is", "p": None, "declined": True, "reason": form["reason"],
                       "runs": prob.runs}
            u_last = y_last = rows_last = None
        else:
            summary = res.summary()
            u_last, y_last, rows_last = res.u, res.y, res.rows
    wall = time.perf_counter() - t0
    summary.update({"campaign": c.name, "config_hash": layout.config_hash(c), "event": event,
                    "level_metric": level_metric, "seed": seed,
                    "model_runs_this_process": prob.runs,
                    "model_seconds_this_process": round(prob.seconds, 1),
                    "wall_s": round(wall, 1), "coordinates": prob.names,
                    "air_coordinates": len(prob.air_names),
                    "noise_refresh": noise_refresh, "noise": _noise_text(prob, noise_refresh),
                    **({"proposal": proposal, "adapt_within": adapt_within}
                       if method == "subset" else {}),
                    **extra})
    if method != "subset" and summary.get("p") is not None:
        summary["interval_95"] = list(summary["interval_95"])
    if rows_last is not None:
        rows_last = rows_last.copy()
        rows_last["level_value"] = y_last
        io.write_parquet(outp / "samples.parquet", rows_last)
        failed = y_last > x
        picks = _most_probable(rows_last, u_last, failed, n_cases)
        if picks:
            doc = cases_file(c, prob, rows_last, picks, u_last)
            io.write_yaml(outp / "failures.yaml", doc)
            summary["cases_file"] = str(outp / "failures.yaml")
            if verify:
                summary["cases_check"] = verify_cases(
                    outp / "failures.yaml", level_metric, x,
                    [float(y_last[i]) for i in picks])
    io.write_json(outp / "rare.json", _jsonable(summary))
    io.write_text(outp / "rare.md", markdown(summary))
    return summary


def _noise_text(prob: CampaignProblem, refresh: float) -> str:
    if not prob.plant.random:
        return "none (the campaign's air is deterministic)"
    air = (f"the layered profiles' {len(prob.air_names)} standard normals are coordinates; "
           "the turbulence and sensor noise are" if prob.air else "the air is")
    how = ("a fresh noise seed per model run" if refresh == 1.0 else
           f"a fresh noise seed for a fraction {refresh:g} of the Markov proposals (the others "
           "keep the state's)")
    return (f"{air} {how} (the air of fold_in(key(s), 0)): p̂ is over coordinates and noise "
            "jointly, the same P as plain Monte Carlo")


def _importance(prob: CampaignProblem, c, x: float, failed_only: bool, n: int, seed: int, say):
    """FORM on the smooth peak-mass-offset surrogate, then IS with the exact event."""
    r_max = float(c.actuator.r_max_m)
    s_threshold = 0.9 * r_max  # the surrogate's limit state: |r| reaches 90 % of its stroke
    noise_seed = 0
    surr = CampaignSurrogate(prob, noise_seed, np.zeros(prob.dim))
    say(f"FORM: HL-RF on the smooth peak mass offset ≥ {s_threshold:g} m (air of noise seed "
        f"{noise_seed})")
    form = form_search(surr.value_and_grad, prob.dim, s_threshold, iterations=20)
    info = {"surrogate": f"smooth {FORM_SURROGATE} ≥ {s_threshold:g} m",
            "noise_seed": noise_seed, "beta": form.beta, "converged": form.converged,
            "iterations": form.iterations, "value": form.value, "grad_norm": form.grad_norm,
            "reason": form.reason, "trace": form.trace,
            "design_point": dict(zip(prob.all_names, form.u.tolist(), strict=True))}
    if form.usable:
        y_star, rows_star = prob(form.u[None], np.array([noise_seed]))
        info["exact_at_design_point"] = {"status": str(rows_star["status"].iloc[0]),
                                         "level_value": float(y_star[0])}
        if not y_star[0] > x:
            form.reason = ("the exact model does not fail at the surrogate's design point "
                           f"(status {rows_star['status'].iloc[0]}): the surrogate's gradient "
                           "does not lead into the failure domain")
            info["reason"] = form.reason
    if not form.usable:
        say(f"importance sampling declined: {form.reason}")
        return None, info
    res = importance_sampling(prob, form.u, n, seed, x, batch=prob.batch)
    return res, info


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else str(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def markdown(s: dict) -> str:
    """``rare.md`` from a ``rare.json`` summary."""
    lines = [f"# Rare event: {s.get('campaign', '')}", "",
             f"Event: {s.get('event')}; level metric `{s.get('level_metric')}`; method "
             f"**{s['method']}**; noise: {s.get('noise')}.", ""]
    if s.get("declined"):
        lines += [f"**Declined**: {s['reason']}.", ""]
    else:
        lo, hi = s["interval_95"]
        lines += ["| p̂ | CoV | 95 % interval | model runs |", "|---|---|---|---|",
                  f"| {s['p']:.4g} | {s['cov']:.3g} | [{lo:.3g}, {hi:.3g}] | {s['runs']} |", ""]
        if s.get("cov_au_beck") is not None:
            al, ah = s["interval_95_au_beck"]
            lines += ["Au & Beck's CoV (levels taken as independent): "
                      f"{float(s['cov_au_beck']):.3g}, interval [{float(al):.3g}, "
                      f"{float(ah):.3g}] (it under-covers); their "
                      f"bound for fully correlated levels Σ δ_i = {float(s['cov_upper']):.3g} "
                      "(a bound on the CoV, not a 95 % interval).", ""]
    if s.get("levels"):
        lines += ["| level | threshold b_i | p_i | chains | roots | acceptance | γ_i | δ_i "
                  "| runs |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for lv in s["levels"]:
            b = ("failure" if float(lv["threshold"]) >= FAIL_ONLY_THRESHOLD
                 else f"{float(lv['threshold']):.6g}")
            lines.append(f"| {lv['level']} | {b} | {lv['p_conditional']:.4g} "
                         f"| {lv['chains']} | {lv.get('roots', '–')} "
                         f"| {float(lv['acceptance_rate']):.3f} "
                         f"| {float(lv['gamma']):.2f} | {float(lv['cov']):.3f} | {lv['runs']} |")
        how = ("the jackknife over the level-0 ancestors (roots) of the levels' samples"
               if s.get("cov_method", "jackknife") == "jackknife" else
               "the cluster sandwich estimate over the level-0 ancestors (the jackknife is "
               "undefined here: an under-estimate)")
        lines += ["", f"CoV: {how} (`genealogy_variance`): it counts the chains' dependence "
                  "within a level and the covariance between levels; the interval is "
                  "p̂·exp(±1.96 σ), σ² its variance of ln p̂. Measured coverage of the stated "
                  f"95 % interval on exact problems: {COVERAGE_TEXT}. \"roots\": the level-0 "
                  "samples with a descendant in the level; δ_i: Au & Beck's per-level CoV.",
                  ""]
    if s.get("ess") is not None:
        lines += [f"Importance sampling: {s['failures']} failed points, Kish ESS of their "
                  f"weights {s['ess']:.1f} (of all weights {s['ess_all']:.1f}).", ""]
    if s.get("note"):
        lines += [f"Note: {s['note']}.", ""]
    if s.get("cases_file"):
        lines += [f"Most probable failure points: `{s['cases_file']}` (run it with "
                  "`marv simulate FILE --out DIR`)."]
        for cc in s.get("cases_check", []):
            lines.append(f"- {cc['case']}: re-run status {cc['status']}, level value "
                         f"{float(cc['level_value']):.6g} (in the estimate: "
                         f"{float(cc['expected_level_value']):.6g}): event "
                         f"{'reproduced' if cc['reproduced'] else 'NOT reproduced'}")
    return "\n".join(lines) + "\n"


__all__ = ["subset_simulation", "importance_sampling", "monte_carlo", "form_search",
           "correlation_factor", "lognormal_interval", "clopper_pearson", "CampaignProblem",
           "CampaignSurrogate", "noise_keys", "run_rare", "markdown", "SubsetResult",
           "SamplingResult", "FormResult"]
