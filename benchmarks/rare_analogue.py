"""Subset simulation's stated and actual coefficient of variation on an exact analogue of the
real campaign's rare event (issue 17).

The analogue: y = √(1 − c²)·aᵀu + c·ω, u ~ N(0, I_d) (d = 266 by default: the main job's 26
dispersion coordinates and 240 air coordinates), |a| = 1, ω ~ N(0, 1) a function of the per-run
noise seed s (ω = Φ⁻¹((s + ½)/2³¹): a uniform seed gives a normal ω, to 2⁻³¹), so the noise
is held and refreshed exactly as the campaign's turbulence is. P(y > β) = Φ(−β) exactly,
for every c.

For each setting and each of ``--seeds`` estimator seeds, one ``rare.subset_simulation`` run at
``--max-runs``; per setting: the mean stated CoV (Au & Beck), the actual CoV (the standard
deviation of p̂/P over the seeds), the mean of p̂/P, the coverage of the stated 95 % interval
(since 2026-12-24 the genealogy's jackknife; and of Au & Beck's, ``cov_au_beck``; the bound for
fully correlated levels Σδ_i, ``cov_upper``, as a number), the mean model runs and
the fraction of runs that reached the target threshold (a run stopped by ``max_runs`` reports
the probability of its last level and is counted as it is).

Usage: python -m benchmarks.rare_analogue [--seeds 200] [--dim 266] [--beta 3.719] [--c 0]
    [--max-runs 5000] [--only NAME,...] [--json OUT.json]
"""

from __future__ import annotations

import argparse
import json
import math
import time

import numpy as np
from scipy import special, stats

from marv_jax.studies import rare


def _acs(p0: float, n: int, within: bool = True, **kw) -> dict:
    """aCS at p0 and N (its start spread λ = 0.6, rare.START_SPREAD), adapted within each level
    unless ``within`` is false."""
    return dict(p0=p0, n_per_level=n, proposal="acs", adapt_within=within, **kw)


def _mma(p0: float, n: int) -> dict:
    return dict(p0=p0, n_per_level=n, proposal="mma", adapt_within=False)


# name → subset_simulation keyword arguments (p0, N and the proposal's options)
SETTINGS = {
    "defaults": {},  # rare.subset_simulation's defaults (since 2026-12-17: aCS within, 0.1, 1250)
    "mma_p0.1_N1000": _mma(0.1, 1000),
    "acs_within_p0.1_N1080": _acs(0.1, 1080),
    "acs_within_p0.1_N1250": _acs(0.1, 1250),
    "acs_within_p0.1_N1200": _acs(0.1, 1200),
    "acs_within_a0.3_p0.1_N1250": _acs(0.1, 1250, target_acceptance=0.3),
    "acs_within_a0.6_p0.1_N1250": _acs(0.1, 1250, target_acceptance=0.6),
    "acs_p0.1_N1250": _acs(0.1, 1250, within=False),
    "mma_p0.1_N1250": _mma(0.1, 1250),
    "acs_within_p0.1_N1300": _acs(0.1, 1300),
    "acs_within_p0.1_N1350": _acs(0.1, 1350),
    "acs_within_p0.15_N1100": _acs(0.15, 1100),
    "acs_within_p0.2_N800": _acs(0.2, 800),
    "acs_within_p0.2_N850": _acs(0.2, 850),
    "acs_within_p0.2_N900": _acs(0.2, 900),
    "acs_within_p0.2_N950": _acs(0.2, 950),
    "acs_within_p0.2_N1000": _acs(0.2, 1000),
    "acs_within_p0.25_N900": _acs(0.25, 900),
    "acs_within_p0.3_N840": _acs(0.3, 840),
    # depth (issue 31): P = 1e-6 in ≤ 15 000 runs (--p 1e-6 --max-runs 15000)
    "depth_p0.1_N2700": _acs(0.1, 2700),
    "depth_p0.2_N2000": _acs(0.2, 2000),
    "depth_p0.15_N2300": _acs(0.15, 2300),
    # depth with the noise held (2026-12-25; --p 1e-6 --max-runs 15000 --c 0.4): λ adapted on
    # the held-noise moves (adapt_held), level 0 of 2 000 then 2 800 a level, the noise
    # refreshed on ω alone (noise_alone) in 0.2 of the proposals (a setting's own
    # "noise_refresh" overrides --refresh)
    "depth_held": _acs(0.1, rare.DEPTH_LEVEL_SIZES[-1],  # --depth --noise-blocks 1
                       **{k: v for k, v in rare.DEPTH_HELD.items() if k != "max_runs"}),
    # the noise in blocks (2026-12-25): 64 blocks of the run's steps with their own seeds,
    # each redrawn on its own in 0.1 of the proposals with the move of u (--noise-share says
    # how the event depends on the blocks)
    "depth_blocks": _acs(0.1, rare.DEPTH_LEVEL_SIZES[-1],  # --depth
                         **{k: v for k, v in rare.DEPTH.items() if k != "max_runs"}),
    "depth_blocks16": _acs(0.1, 2800, level_sizes=(2000, 2800), noise_blocks=16,
                           noise_refresh=0.2),
    "depth_blocks64_q0.2": _acs(0.1, 2800, level_sizes=(2000, 2800), noise_blocks=64,
                                noise_refresh=0.2),
    "depth_blocks64_q0.05": _acs(0.1, 2800, level_sizes=(2000, 2800), noise_blocks=64,
                                 noise_refresh=0.05),
    "depth_N2700_adapt_held": _acs(0.1, 2700, adapt_held=True),
    "depth_N2700_alone_held": _acs(0.1, 2700, adapt_held=True, noise_alone=True),
    "depth_2000_2800_adapt_held": _acs(0.1, 2800, adapt_held=True, level_sizes=(2000, 2800)),
    "depth_1800_2880_alone_held": _acs(0.1, 2880, adapt_held=True, noise_alone=True,
                                       level_sizes=(1800, 2880)),
}


def shares(blocks: int, share: str = "equal") -> np.ndarray:
    """The blocks' shares h (B,), |h| = 1, of ω = Σ_b h_b ω_b: ``equal`` (1/√B each) or
    ``geometric:R`` (h_b ∝ Rᵇ: the event hangs on the first blocks, R = 0 on block 0 only) or
    ``file:SHARES.json`` (a campaign's measured h_b², benchmarks/noise_shares.py)."""
    if share == "equal":
        h = np.ones(blocks)
    elif share.startswith("geometric:"):
        h = float(share.split(":", 1)[1]) ** np.arange(blocks, dtype=float)
    elif share.startswith("file:"):  # a campaign's own (benchmarks/noise_shares.py --json)
        with open(share.split(":", 1)[1]) as fh:
            h = np.sqrt(np.asarray(json.load(fh)["shares"], dtype=float))
        if len(h) != blocks:
            raise SystemExit(f"--noise-share: {share} has {len(h)} blocks, the setting {blocks}")
    else:
        raise SystemExit(f"--noise-share: '{share}' (equal, geometric:R or file:SHARES.json)")
    return h / np.linalg.norm(h)


def analogue(dim: int, c: float, share: str = "equal"):
    """y(u (N, dim), noise (N,) or (N, B) int) → (N,): √(1 − c²)·aᵀu + c·ω(noise), a = 1/√dim;
    with noise blocks ω = Σ_b h_b ω(s_b) (:func:`shares`), each ω(s_b) ~ N(0, 1): a campaign
    whose noise is B blocks of the run's steps with their own seeds (rare's ``noise_blocks``),
    the event depending on each block's noise by its share."""
    a = np.ones(dim) / math.sqrt(dim)
    w = math.sqrt(1.0 - c * c)

    def y(u, noise):
        out = w * (u @ a)
        if c:
            om = special.ndtri((np.asarray(noise, np.float64) + 0.5) / rare.NOISE_SEEDS)
            if om.ndim == 2:
                om = om @ shares(om.shape[1], share)
            out = out + c * om
        return out
    return y


def measure(kw: dict, seeds: int, dim: int, beta: float, c: float, max_runs: int,
            refresh: float, seed0: int = 0, share: str = "equal") -> dict:
    p = float(stats.norm.sf(beta))
    f = analogue(dim, c, share)
    kw = dict(kw)
    refresh = kw.pop("noise_refresh", refresh)  # a setting's own refresh wins
    ratio, covs, ups, hits, hits_up, runs, reached, gam = [], [], [], [], [], [], [], []
    abs_ = []
    for s in range(seed0, seed0 + seeds):
        res = rare.subset_simulation(f, dim, seed=s, threshold=beta, noise=c != 0,
                                     noise_refresh=refresh if c else 1.0,
                                     max_runs=max_runs, **kw)
        ratio.append(res.p / p)
        covs.append(res.cov)
        ups.append(res.cov_upper)  # Σ δ_i: the bound for fully correlated levels
        abs_.append(res.cov_au_beck)
        hits.append(bool(res.interval[0] <= p <= res.interval[1]))
        hits_up.append(bool(res.interval_au_beck[0] <= p <= res.interval_au_beck[1]))
        runs.append(res.runs)
        reached.append(bool(res.reached))
        gam.append([lv["gamma"] for lv in res.levels[1:]])
    r = np.array(ratio)
    ok = np.array(reached)
    return {"P": p, "seeds": seeds, "stated_cov": float(np.mean(covs)),
            "upper_cov": float(np.mean(ups)), "au_beck_cov": float(np.mean(abs_)),
            "actual_cov": float(np.std(r, ddof=1)), "mean_ratio": float(np.mean(r)),
            "median_ratio": float(np.median(r)), "coverage": float(np.mean(hits)),
            "coverage_au_beck": float(np.mean(hits_up)), "runs_mean": float(np.mean(runs)),
            "runs_max": int(np.max(runs)), "reached": float(np.mean(ok)),
            # the same over the runs that reached the threshold within max_runs
            "actual_cov_reached": float(np.std(r[ok], ddof=1)) if ok.sum() > 1 else math.nan,
            "mean_ratio_reached": float(np.mean(r[ok])) if ok.any() else math.nan,
            "coverage_reached": float(np.mean(np.array(hits)[ok])) if ok.any() else math.nan,
            "stated_cov_reached": float(np.mean(np.array(covs)[ok])) if ok.any() else math.nan,
            "gamma_mean": float(np.mean([g for gs in gam for g in gs])),
            # se of the actual CoV by the bootstrap over seeds
            "actual_cov_se": float(np.std([np.std(np.random.default_rng(b).choice(r, len(r)),
                                                  ddof=1) for b in range(200)]))}


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=200)
    ap.add_argument("--seed0", type=int, default=0, help="first estimator seed")
    ap.add_argument("--dim", type=int, default=266)
    ap.add_argument("--beta", type=float, default=None, help="default: Φ⁻¹(1 − P)")
    ap.add_argument("--p", type=float, default=1e-4, help="the exact P (sets β)")
    ap.add_argument("--c", type=float, default=0.0, help="the noise's share: y = √(1−c²)aᵀu + cω")
    ap.add_argument("--refresh", type=float, default=0.5, help="noise_refresh when c > 0")
    ap.add_argument("--max-runs", type=int, default=5000)
    ap.add_argument("--noise-share", default="equal",
                    help="with noise blocks: the blocks' shares of ω (equal, geometric:R, "
                         "file:SHARES.json)")
    ap.add_argument("--only", default=None)
    ap.add_argument("--json", default=None)
    a = ap.parse_args(argv)
    if a.beta is None:
        a.beta = float(stats.norm.isf(a.p))
    names = a.only.split(",") if a.only else list(SETTINGS)
    out = {}
    print(f"P = {stats.norm.sf(a.beta):.4g} (β = {a.beta:.4f}), d = {a.dim}, c = {a.c}, "
          f"refresh {a.refresh if a.c else 1.0}, max_runs {a.max_runs}, seeds {a.seed0}.."
          f"{a.seed0 + a.seeds - 1}")
    print("| setting | stated CoV | Au & Beck's | Σδ_i | actual CoV | mean p̂/P | coverage "
          "| coverage (Au & Beck) "
          "| runs (mean, max) | reached | mean γ_i | reached only: stated, actual CoV, mean p̂/P, "
          "coverage |")
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for n in names:
        t0 = time.perf_counter()
        m = measure(SETTINGS[n], a.seeds, a.dim, a.beta, a.c, a.max_runs, a.refresh, a.seed0,
                    a.noise_share)
        m["seconds"] = round(time.perf_counter() - t0, 1)
        out[n] = m
        print(f"| {n} | {m['stated_cov']:.3f} | {m['au_beck_cov']:.3f} | {m['upper_cov']:.3f} "
              f"| {m['actual_cov']:.3f} ± {m['actual_cov_se']:.3f}"
              f" | {m['mean_ratio']:.3f} | {100 * m['coverage']:.1f} % "
              f"| {100 * m['coverage_au_beck']:.1f} % | {m['runs_mean']:.0f}, {m['runs_max']} "
              f"| {100 * m['reached']:.1f} % | {m['gamma_mean']:.2f} "
              f"| {m['stated_cov_reached']:.3f}, {m['actual_cov_reached']:.3f}, "
              f"{m['mean_ratio_reached']:.3f}, {100 * m['coverage_reached']:.1f} % |", flush=True)
    if a.json:
        with open(a.json, "w") as fh:
            json.dump({"args": vars(a), "results": out}, fh, indent=1)


if __name__ == "__main__":
    main()
