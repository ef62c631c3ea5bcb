"""What the realistic environment costs: the sweep kernel with every new effect on (layered
wind and density, a gust, Dryden turbulence: campaigns/paper_realistic.yaml) against the same
samples and steps without them (campaigns/paper_dispersion_air_start.yaml, the envelope wind).

Both kernels run in this one process, on every core (one XLA device each, as ``marv run``),
compiled first and timed afterwards in alternating rounds (A, B, A, B, …) so that the machine's
drift enters both alike; the figure is the median over rounds of t_on / t_off. Compile times are
reported apart.

    python -m benchmarks.environment_cost [--samples 2048] [--duration 2.0] [--rounds 5]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
CAMPAIGNS = {"off": "campaigns/paper_dispersion_air_start.yaml",
             "on": "campaigns/paper_realistic.yaml"}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--samples", type=int, default=2048)
    ap.add_argument("--duration", type=float, default=2.0, help="flight seconds per sample")
    ap.add_argument("--start-alt", type=float, default=36_000.0,
                    help="initial altitude (m): the benchmark window flies the roll command")
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--out", default=str(ROOT / "benchmarks" / "environment_cost.json"))
    args = ap.parse_args(argv)
    ncores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={ncores}")

    import jax
    import numpy as np

    from marv_jax import campaign, config

    sets = [f"sim.duration_s={args.duration}", f"initial.alt_m={args.start_alt}",
            "command.trigger=time", "command.time_s=0.2", f"samples={args.samples}",
            "chunk_size=1024"]
    kernels, compile_s, inputs = {}, {}, {}
    for name, path in CAMPAIGNS.items():
        c = campaign.resolve(config.load_campaign(ROOT / path, sets))
        plant = campaign.Plant(c)
        devs = campaign.select_devices(None)
        kern = campaign.get_kernel(plant, campaign.kernel_batch(c.chunk_size, len(devs)), devs)
        compile_s[name] = kern.compile_s
        chunks = []
        for k in range(campaign.n_chunks(c)):
            ids = campaign._pad(campaign.chunk_ids(c, k), kern.batch)
            values = plant.sampler.values(ids)
            chunks.append(kern.put(plant, plant.leaves(values, ids)))
        kernels[name], inputs[name] = kern, chunks
        jax.block_until_ready(kern.compiled(chunks[0]))  # warm

    def sweep(name):
        t0 = time.perf_counter()
        for p in inputs[name]:
            jax.block_until_ready(kernels[name].compiled(p))
        return time.perf_counter() - t0

    times = {"off": [], "on": []}
    for _ in range(args.rounds):
        for name in ("off", "on"):
            times[name].append(sweep(name))
    ratios = [on / off for on, off in zip(times["on"], times["off"], strict=True)]
    steps = int(round(args.duration / 1e-3))
    result = {
        "samples": args.samples, "steps": steps, "devices": len(jax.devices()),
        "rounds": args.rounds, "seconds": times, "compile_s": compile_s,
        "ratio_on_over_off": {"median": statistics.median(ratios), "min": min(ratios),
                              "max": max(ratios), "rounds": ratios},
        "sample_steps_per_s": {k: args.samples * steps / float(np.median(v))
                               for k, v in times.items()},
        "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime()),
        "machine": f"{ncores} cores, {jax.devices()[0].platform}",
    }
    Path(args.out).write_text(json.dumps(result, indent=2) + "\n")
    print(f"environment on / off: median {result['ratio_on_over_off']['median']:.3f}× "
          f"(rounds {', '.join(f'{r:.3f}' for r in ratios)}); "
          f"sample-steps/s off {result['sample_steps_per_s']['off']:.3g}, "
          f"on {result['sample_steps_per_s']['on']:.3g}; compile off {compile_s['off']:.1f} s, "
          f"on {compile_s['on']:.1f} s")
    return 0


if __name__ == "__main__":
    sys.exit(main())
