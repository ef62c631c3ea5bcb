"""What the noise in blocks costs a ``marv rare`` model run: the campaign adapter's compiled
kernel with one key per run (B = 1) and with a key per noise block (B > 1), the same points,
interleaved rounds in one process (docs/model.md §3d; ``rare.CampaignProblem``).

Usage: python -m benchmarks.noise_blocks_cost [--campaign campaigns/paper_dispersion.yaml]
    [--blocks 64] [--points 64] [--rounds 5] [--batch 32]
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from marv_jax.scenario import config
from marv_jax.studies import rare


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default="campaigns/paper_dispersion.yaml")
    ap.add_argument("--blocks", type=int, default=64)
    ap.add_argument("--points", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--batch", type=int, default=32)
    ap.add_argument("--metric", default="max_alpha_deg")
    a = ap.parse_args(argv)
    c = config.load_campaign(a.campaign)
    probs = {}
    for b in (1, a.blocks):
        t0 = time.perf_counter()
        probs[b] = rare.CampaignProblem(c, a.metric, batch=a.batch, devices=1, noise_blocks=b)
        print(f"B = {b}: kernel ready in {time.perf_counter() - t0:.1f} s", flush=True)
    rng = np.random.default_rng(0)
    u = rng.standard_normal((a.points, probs[1].dim))
    seeds = rng.integers(0, rare.NOISE_SEEDS, (a.points, a.blocks))
    noise = {1: seeds[:, 0], a.blocks: seeds}
    for b in probs:  # warm (first call's transfers)
        probs[b](u[:a.batch], noise[b][:a.batch])
    times = {b: [] for b in probs}
    for r in range(a.rounds):
        for b in (probs if r % 2 == 0 else list(probs)[::-1]):
            t0 = time.perf_counter()
            probs[b](u, noise[b])
            times[b].append(time.perf_counter() - t0)
    t1, tb = np.array(times[1]), np.array(times[a.blocks])
    print(f"{a.points} points × {a.rounds} rounds, batch {a.batch}: B = 1 median "
          f"{np.median(t1):.2f} s (min {t1.min():.2f}), B = {a.blocks} median "
          f"{np.median(tb):.2f} s "
          f"(min {tb.min():.2f}); ratio (B/1) median {np.median(tb / t1):.3f}, "
          f"of minima {tb.min() / t1.min():.3f}")


if __name__ == "__main__":
    main()
