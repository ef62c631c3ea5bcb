"""Subset simulation (Au & Beck 2001): P(F) = P(F_1) ∏ P(F_{i+1} | F_i) with intermediate events
F_i = {y > b_i}, b_i the (1 − p0) sample quantile of level i; the conditional samples of level
i + 1 by the Markov chains of :mod:`.proposals` (aCS by default, its spread adapted after every
step), started from the N·p0 seeds above b_i, each chain 1/p0 long (the seed counted).

**The CoV** is that of clusters of common descent (:func:`.genealogy.genealogy_variance`): the
delete-one-root jackknife of ln p̂, which sees the chains' dependence within a level and the
covariance between levels that Au & Beck's δ² = Σ_i δ_i² (δ_1² = (1 − p_1)/(N p_1),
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

Randomness that is not a coordinate (``noise``, the per-run seed): every Markov proposal gets a
fresh noise seed, drawn from the level's generator, or with ``noise_refresh`` q < 1 a fraction
q of them (the others keep the state's). The chain then moves on (u, ω) jointly: a fresh ω is
an independence proposal from its own prior (acceptance ratio 1), a held one leaves ω alone;
either is followed by the accept-if-in-F_i rejection, and both kernels, so their random
mixture, are reversible for p(u) p(ω) 1_F(u, ω). So p̂ estimates the **same P(F) as plain
Monte Carlo** over the whole distribution (coordinates and noise), for every q; only the
coordinates are explored locally. A small q raises the acceptance where F depends on ω, but ω
then changes rarely along a chain (≈ q(L − 1) times in a chain of L states), so the states of a
level share their seeds' noise: that correlation is within chains and between levels, and the
stated CoV (the genealogy's jackknife: a held seed travels down its root's subtree) sees both,
where Au & Beck's δ saw only the first.

**The noise in blocks** (``noise_blocks`` B): the noise of a point is B seeds, one per block of
the run's steps (a campaign's ``noise_seeds``, docs/model.md §3d), and each proposal redraws
each block on its own with probability q, with the move of u: the noise then moves by small
steps, as the coordinates do, where a fresh seed for the whole run is rarely accepted deep in
an event that hangs on it. Each block's redraw is an independence proposal from its prior, so
the mixture is reversible for the same law and p̂ estimates the same P. Measured at P = 10⁻⁶
with the main job's own block shares: actual CoV 0.27 against 0.30 held (benchmarks/RESULTS.md,
2026-12-25 09:00).
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from marv_jax.scenario.config import ConfigError
from marv_jax.studies.rare.genealogy import genealogy_variance
from marv_jax.studies.rare.levels import Level, level_threshold
from marv_jax.studies.rare.limit_state import FAIL_ONLY_THRESHOLD, NOISE_SEEDS, LimitState, to_y
from marv_jax.studies.rare.proposals import PROPOSALS, START_SPREAD, Proposal, markov_level
from marv_jax.studies.rare.state import load_level, save_level, settings_hash
from marv_jax.studies.rare.statistics import correlation_factor, lognormal_interval

# the measured coverage of subset_simulation's stated 95 % interval, quoted in rare.md
# (benchmarks/rare_validation.py and rare_analogue.py; benchmarks/RESULTS.md, 2026-12-24)
COVERAGE_TEXT = ("in 266 dimensions 96.0 % at P = 1e-4 (N = 1250, ≤ 5 000 runs) and 95.7 % at "
                 "1e-6 (N = 2700, ≤ 15 000 runs), 96.1 % and 94.4 % where the event depends "
                 "on the held per-run noise (Au & Beck's interval: 93.6 %, 91.2 %, 92.6 %, "
                 "85.5 %); at the depth setting with the noise in blocks (--depth, the main "
                 "job's block shares) 94.7 % at 1e-6 (2 000 seeds, 2026-12-25); 91–97.5 % on "
                 "the smaller exact problems")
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
# depth with the noise held (2026-12-25): the same budget, level 0 of 2 000 (plain
# Monte Carlo, γ = 0: the cheapest level to shrink) and 2 800 at every later level (chains of
# 14 at level 1, 10 after), a noise refresh of 0.2 on ω alone and λ adapted on the held-noise
# moves; 14 680 runs for six levels. Measured on the 266-dimension analogue with held noise
# (c = 0.4, P = 1e-6; benchmarks/rare_analogue.py --only depth_held; benchmarks/RESULTS.md,
# 2026-12-25), 2 200 seeds: actual CoV 0.302 ± 0.007 (0.348 at DEPTH_N), coverage 94.3 %,
# ≤ 14 986 runs; the linear problem 0.263 (1 000 seeds; the noise options then do nothing).
# Since the noise blocks, the setting of ``--depth --noise-blocks 1``.
DEPTH_LEVEL_SIZES = (2000, 2800)
DEPTH_HELD_NOISE_REFRESH = 0.2
DEPTH_HELD = {"level_sizes": DEPTH_LEVEL_SIZES, "noise_refresh": DEPTH_HELD_NOISE_REFRESH,
              "noise_alone": True, "adapt_held": True, "max_runs": DEPTH_MAX_RUNS}
# depth with the noise in blocks (2026-12-25 09:00): the same levels, the noise in 64 blocks of
# the run's steps (a seed each; the campaign lays them out short where the flight starts,
# rare.NOISE_BLOCK_POWER), each redrawn on its own in 0.1 of the proposals with the move of u.
# Measured on the analogue whose noise has the main job's own block shares (c = 0.4,
# P = 1e-6, benchmarks/noise_shares_main.json; benchmarks/RESULTS.md, 2026-12-25 09:00),
# 2 000 seeds: actual CoV 0.266 ± 0.005 (held: 0.302 ± 0.007), stated 0.266, coverage 94.7 %,
# ≤ 14 995 runs; with equal shares 0.255, with all on block 0 (the worst case) 0.31, as held.
DEPTH_NOISE_REFRESH = 0.1
DEPTH_NOISE_BLOCKS = 64
MAX_NOISE_BLOCKS = 1024  # a seed per block and point: more blocks than steps would be idle
DEPTH = {"level_sizes": DEPTH_LEVEL_SIZES, "noise_refresh": DEPTH_NOISE_REFRESH,
         "noise_blocks": DEPTH_NOISE_BLOCKS, "max_runs": DEPTH_MAX_RUNS}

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
    level_sizes: tuple[int, ...] | None = None  # N_0, N_1, … (the last repeats) if not N each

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
                **({"level_sizes": list(self.level_sizes)} if self.level_sizes else {}),
                "levels": self.levels, "note": self.note}


def check_subset_settings(p0: float, n_per_level: int, noise_refresh: float = 1.0,
                          level_sizes: Sequence[int] | None = None,
                          noise_blocks: int = 1) -> None:
    """ConfigError (exit 2) for a level probability outside (0, 0.5), fewer than 2 chains (at
    any level of ``level_sizes`` too), a noise-refresh fraction outside (0, 1], level sizes
    that are not a non-empty sequence of integers or a noise-block count that is not an
    integer in [1, MAX_NOISE_BLOCKS]."""
    if (not isinstance(noise_blocks, (int, np.integer)) or isinstance(noise_blocks, bool)
            or not 1 <= noise_blocks <= MAX_NOISE_BLOCKS):
        raise ConfigError(f"--noise-blocks: {noise_blocks!r} must be an integer in "
                          f"[1, {MAX_NOISE_BLOCKS}] (the run's noise in that many blocks)")
    if not 0 < p0 < 0.5:
        raise ConfigError(f"--level-probability: {p0} must be in (0, 0.5)")
    if n_per_level * p0 < 2 or n_per_level < 4:
        raise ConfigError(f"--per-level: {n_per_level} × {p0} gives fewer than 2 chains")
    if not (isinstance(noise_refresh, (int, float)) and 0 < noise_refresh <= 1):
        raise ConfigError(f"--noise-refresh: {noise_refresh} must be in (0, 1] (the fraction of "
                          "Markov proposals that redraw the noise seed)")
    if level_sizes is not None:
        sizes = list(level_sizes) if isinstance(level_sizes, (list, tuple)) else None
        if not sizes or not all(isinstance(x, (int, np.integer)) and not isinstance(x, bool)
                                for x in sizes):
            raise ConfigError(f"--level-sizes: {level_sizes!r} must be a non-empty list of "
                              "integers (the samples of levels 0, 1, …; the last repeats)")
        for x in sizes:
            if x * p0 < 2 or x < 4:
                raise ConfigError(f"--level-sizes: {x} × {p0} gives fewer than 2 chains")


def subset_simulation(limit_state: LimitState, dim: int, seed: int = 0, p0: float = DEFAULT_P0,
                      n_per_level: int = DEFAULT_N, threshold: float = 0.0, *,
                      max_levels: int = 12, max_runs: int | None = None,
                      proposal_std: float | None = None, adapt: bool = True,
                      target_acceptance: float = 0.44, noise: bool = True,
                      noise_refresh: float = DEFAULT_NOISE_REFRESH,
                      proposal: Proposal = DEFAULT_PROPOSAL,
                      adapt_within: bool = DEFAULT_ADAPT_WITHIN,
                      noise_alone: bool = False, adapt_held: bool = False,
                      noise_blocks: int = 1,
                      level_sizes: Sequence[int] | None = None,
                      state_dir: str | Path | None = None,
                      settings: dict | None = None,
                      progress: Callable[[str], None] | None = None) -> SubsetResult:
    """Subset simulation (Au & Beck 2001) of P(y(u, ω) > ``threshold``), u ~ N(0, I_dim).

    ``limit_state(u, noise)``: u (N, dim) float64, noise (N,) int64 seeds in [0, 2³¹) → y (N,)
    (NaN counts as +∞), or (y, rows DataFrame with one row per point: carried with the samples).
    Level 0 draws N = ``n_per_level`` points by plain Monte Carlo; level i + 1 runs
    ⌈N p0⌉ Markov chains of ⌈1/p0⌉ states conditioned on y > b_i: with ``proposal`` "acs"
    (the default) the seeds' conditional sampling of :func:`markov_level`, λ = ``proposal_std``
    (default 0.6), with "mma" the component-wise proposal N(u_k, σ²), σ = ``proposal_std``
    (default 1). With ``adapt`` σ (λ) is rescaled after each level,
    σ ← σ·exp((a_i − a*)/√i) with a_i its acceptance rate and a* = ``target_acceptance``
    (the adaptive scaling of Papaioannou et al. 2015 §4, between levels rather than inside
    one, so every level is a plain Markov chain; with ``adapt_within`` inside the level instead,
    after every batched step, the default: :func:`markov_level`). Stops when b_i ≥ ``threshold``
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

    ``level_sizes`` (N_0, N_1, …; the last repeats): the samples of each level instead of
    ``n_per_level`` at every one (level i + 1 runs the p0·N_i seeds of level i, chains of
    ⌈N_{i+1}/(p0 N_i)⌉);
    ``noise_alone``: a proposal that redraws the noise holds the coordinates (a move on ω
    alone; the held-noise proposals move u alone: a random scan of the two blocks);
    ``adapt_held``: the within-level adaptation counts the acceptance of the held-noise
    proposals only (a refresh that fails for the noise does not shrink λ);
    ``noise_blocks`` B > 1: the noise of a point is B seeds (noise (N, B)), one per block of
    the run's steps (the campaign's ``noise_seeds``, docs/model.md §3d), and a Markov proposal
    redraws each block on its own with probability ``noise_refresh``, with the move of u
    (:func:`markov_level`). All four keep the
    chains reversible for the level's conditional law (a fixed size, a fixed mixture of
    reversible kernels), so the estimator and its genealogy jackknife are unchanged (measured
    at P = 1e-6 with held noise: benchmarks/RESULTS.md, 2026-12-25).

    Resumable: with ``state_dir`` each finished level is saved (``level-NN.npz``/.json,
    ``.parquet`` for rows) under a fingerprint of the settings; a re-run with the same settings
    loads the levels it finds and continues. Level i's random numbers come from
    ``numpy.random.default_rng([seed, i])``, so a resumed run gives the same result as one that
    was never interrupted. Returns a :class:`SubsetResult`.
    """
    check_subset_settings(p0, n_per_level, noise_refresh, level_sizes, noise_blocks)
    if level_sizes:  # n_per_level is the sizes' last (repeated) one
        n_per_level = int(level_sizes[-1])
    if proposal not in PROPOSALS:
        raise ConfigError(f"--proposal: '{proposal}' (choose {' or '.join(PROPOSALS)})")
    proposal = Proposal(proposal)
    if proposal_std is None:
        proposal_std = START_SPREAD[proposal]
    say = progress or (lambda _msg: None)
    fp = settings_hash({"seed": int(seed), "p0": p0, "n": int(n_per_level), "dim": int(dim),
                        "threshold": float(threshold), "sigma": float(proposal_std),
                        "adapt": bool(adapt), "target": float(target_acceptance),
                        "noise": bool(noise), **(settings or {}),
                        **({"noise_alone": True} if noise_alone else {}),
                        **({"noise_blocks": int(noise_blocks)} if noise_blocks != 1 else {}),
                        **({"adapt_held": True} if adapt_held else {}),
                        **({"level_sizes": [int(x) for x in level_sizes]} if level_sizes else {}),
                        **({"refresh": float(noise_refresh)} if noise_refresh != 1.0 else {}),
                        **({"proposal": proposal.value} if proposal != Proposal.MMA else {}),
                        **({"adapt_within": True} if adapt_within else {})})
    sdir = Path(state_dir) if state_dir is not None else None
    n_at = ((lambda j: int(level_sizes[min(j, len(level_sizes) - 1)])) if level_sizes
            else (lambda j: int(n_per_level)))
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
        lev = load_level(sdir, i, fp) if sdir is not None else None
        if lev is None:
            rng = np.random.default_rng([int(seed), i])
            t0 = time.perf_counter()
            if i == 0:
                n0 = n_at(0)
                u = rng.standard_normal((n0, dim))
                blocks = noise_blocks if noise else 1  # (without noise: inert, bitwise)
                nz = rng.integers(0, NOISE_SEEDS, (n0,) if blocks == 1 else (n0, blocks))
                y, rows = to_y(limit_state(u, nz))
                lev = Level(0, -math.inf, u, y, nz, np.full(n0, -1),
                            np.zeros(n0, int), np.zeros(n0, bool),
                            n0, sigma, rows)
            else:
                lev = markov_level(limit_state, levels[-1], b, i, p0, n_at(i), sigma, rng,
                                   noise, noise_refresh, proposal,
                                   target_acceptance if adapt and adapt_within else None,
                                   noise_alone, adapt_held)
            lev.seconds = time.perf_counter() - t0
            if sdir is not None:
                save_level(sdir, lev, fp)
        levels.append(lev)
        runs += lev.runs
        sigma = lev.proposal_std
        if adapt and not adapt_within and i > 0 and np.isfinite(lev.acceptance_rate):
            # Papaioannou et al. (2015) §4's scaling rule, applied between levels
            sigma = float(np.clip(sigma * math.exp((lev.acceptance_rate - target_acceptance)
                                                   / math.sqrt(i)), 0.05, 3.0))
        b, n_above = level_threshold(lev.y, p0)
        final = b >= threshold
        # the next level costs n_above·(⌈N/n_above⌉ − 1) runs (its chains less their seeds:
        # more than N − n_above where tied states put more than N·p0 seeds above b)
        over_budget = (i == max_levels - 1 or (
            max_runs is not None and n_above > 0
            and runs + n_above * (math.ceil(n_at(i + 1) / n_above) - 1) > max_runs))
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
                        p0, n_per_level, note.lstrip("; "), cov_upper, cov, cov_method,
                        tuple(int(x) for x in level_sizes) if level_sizes else None)
