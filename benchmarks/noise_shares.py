"""How a campaign's rare event depends on the noise of each block of its steps: the share h_b²
of block b is the variance of the level metric when only block b's seed changes (the other
blocks and the coordinates held), normalised over the blocks, at points deep in the event —
the campaign's own ``--noise-share`` for the analogue of benchmarks/rare_analogue.py
(docs/model.md §3d, noise blocks).

The points: a short subset simulation of the event (``--levels`` levels of ``--per-level``,
the noise in ``--blocks`` blocks laid out as ``marv rare --noise-blocks`` lays them), its last
level's ``--points`` highest finite level values (distinct points). At each, ``--draws`` fresh
seeds of each block in turn: B × draws + 1 runs a point. Writes the shares (the mean over the
points of each point's normalised variances), the effective number of blocks 1/Σ h_b⁴ and the
blocks' first steps to ``--json``.

Usage: python -m benchmarks.noise_shares [--campaign campaigns/paper_dispersion.yaml]
    [--metric rate_limit_time_s] [--failed-only] [--blocks 64] [--power 3] [--points 3]
    [--draws 4] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time

import numpy as np

from marv_jax.scenario import config
from marv_jax.studies import rare


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default="campaigns/paper_dispersion.yaml")
    ap.add_argument("--metric", default="rate_limit_time_s")
    ap.add_argument("--threshold", type=float, default=None,
                    help="the event metric > X (default: failure, as --failed-only)")
    ap.add_argument("--blocks", type=int, default=64)
    ap.add_argument("--power", type=float, default=rare.NOISE_BLOCK_POWER)
    ap.add_argument("--per-level", type=int, default=400)
    ap.add_argument("--levels", type=int, default=3)
    ap.add_argument("--points", type=int, default=3)
    ap.add_argument("--draws", type=int, default=4)
    ap.add_argument("--batch", type=int, default=40)
    ap.add_argument("--json", default=None)
    ap.add_argument("--set", action="append", default=[])
    a = ap.parse_args(argv)
    c = config.load_campaign(a.campaign, a.set)
    B, k = a.blocks, a.draws
    prob = rare.CampaignProblem(c, a.metric, batch=a.batch, noise_blocks=B,
                                noise_block_power=a.power)
    t0 = time.perf_counter()
    x = rare.FAIL_ONLY_THRESHOLD if a.threshold is None else a.threshold
    res = rare.subset_simulation(prob, prob.dim, seed=0, n_per_level=a.per_level, threshold=x,
                                 max_levels=a.levels, noise_blocks=B, noise_refresh=0.1,
                                 progress=lambda m: print(m, flush=True))
    lev = res.last
    order = np.argsort(np.where(np.isfinite(lev.y), lev.y, -np.inf))[::-1]
    picks: list[int] = []
    for i in order:
        if np.isfinite(lev.y[i]) and not any(np.array_equal(lev.u[i], lev.u[j]) for j in picks):
            picks.append(int(i))
        if len(picks) == a.points:
            break
    rng = np.random.default_rng(1)
    shares, per_point = [], []
    for i in picks:
        seeds = np.tile(lev.noise[i], (B * k + 1, 1))  # row 0: the point itself
        for b in range(B):
            seeds[1 + b * k:1 + (b + 1) * k, b] = rng.integers(0, rare.NOISE_SEEDS, k)
        y, rows = prob(np.tile(lev.u[i], (B * k + 1, 1)), seeds)
        m = np.where(np.isfinite(y), y, np.nan)  # a failed run: not a value (counted below)
        per_block = np.concatenate([np.full((B, 1), m[0]), m[1:].reshape(B, k)], axis=1)
        var = np.nan_to_num(np.nanvar(per_block, axis=1, ddof=1))
        h2 = var / var.sum() if var.sum() > 0 else np.full(B, 1.0 / B)
        shares.append(h2)
        top = np.argsort(var)[::-1][:8]
        sds = ", ".join(f"{x:.3g}" for x in np.sqrt(var[top]))
        per_point.append({"level_value": float(lev.y[i]), "failed": float(np.mean(np.isnan(m))),
                          "block_sd": np.sqrt(var).tolist()})
        print(f"point: level value {lev.y[i]:.4g}, failed re-runs {np.mean(np.isnan(m)):.3f}, "
              f"blocks of largest sd {top.tolist()} ({sds}), "
              f"effective blocks {1 / np.sum(h2 ** 2):.1f} ({time.perf_counter() - t0:.0f} s)",
              flush=True)
    h2 = np.mean(shares, axis=0)
    out = {"campaign": str(a.campaign), "metric": a.metric, "blocks": B, "power": a.power,
           "draws": k, "sets": a.set, "block_starts": list(prob.noise_block_starts),
           "shares": h2.tolist(), "effective_blocks": float(1 / np.sum(h2 ** 2)),
           "points": per_point, "seconds": round(time.perf_counter() - t0, 1)}
    print("shares h_b² (%):", " ".join(f"{100 * x:.1f}" for x in h2))
    print(f"effective blocks 1/Σh⁴: {out['effective_blocks']:.1f} of {B}")
    if a.json:
        with open(a.json, "w") as fh:
            json.dump(out, fh, indent=1)


if __name__ == "__main__":
    main()
