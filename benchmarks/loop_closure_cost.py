"""What the bumpless loop closure (docs/model.md §7c) costs in the sweep, against the zero-rate
start, side by side in one process: the campaign kernel (engine.kernel, campaign.chunk_frame)
on campaigns/paper_continuous.yaml (the main job's continuous twin: entry and hand-over rates on
every axis, so the closure and its capture phase act), shortened to ``--duration`` seconds,
``--samples`` samples, interleaved rounds, each variant's compile timed apart. Also the 500 Hz
flight computer (``--set controller.rate_hz=500``), where the capture filter runs beside the
frames.

    python -m benchmarks.loop_closure_cost [--duration 3] [--samples 128] [--rounds 5]

Prints the medians and min per variant and the ratios bumpless / zero_rate; RESULTS.md keeps a
dated sitting.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def main(argv=None) -> None:
    from marv_jax.engine import campaign, kernel
    from marv_jax.engine.problem import Problem
    from marv_jax.scenario import config

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--samples", type=int, default=128)
    ap.add_argument("--rounds", type=int, default=5)
    a = ap.parse_args(argv)
    base = [f"samples={a.samples}", f"chunk_size={a.samples}", f"sim.duration_s={a.duration}"]
    sampled = ["controller.rate_hz=500", "controller.delay_s=0.002"]
    variants = {
        "continuous zero_rate": base + ["controller.loop_closure=zero_rate"],
        "continuous bumpless": base,
        "500 Hz zero_rate": base + sampled + ["controller.loop_closure=zero_rate"],
        "500 Hz bumpless": base + sampled,
    }
    setup = {}
    for name, sets in variants.items():
        c = config.load_campaign(ROOT / "campaigns" / "paper_continuous.yaml", sets)
        devs = kernel.select_devices(None)
        plant = Problem(c)
        t0 = time.perf_counter()
        kern = kernel.get_kernel(plant, kernel.kernel_batch(c.chunk_size, len(devs)), devs)
        frame = campaign.chunk_frame(c, plant, kern, 0)
        print(f"{name}: compile + first chunk {time.perf_counter() - t0:.1f} s, statuses "
              f"{frame['status'].astype(str).value_counts().to_dict()}", flush=True)
        setup[name] = (c, plant, kern)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(a.rounds):
        order = list(variants) if r % 2 == 0 else list(variants)[::-1]
        for name in order:
            c, plant, kern = setup[name]
            t0 = time.perf_counter()
            campaign.chunk_frame(c, plant, kern, 0)
            times[name].append(time.perf_counter() - t0)
    steps = a.samples * round(a.duration / 1e-3)
    for name, t in times.items():
        print(f"{name}: median {np.median(t):.3f} s, min {min(t):.3f} s, "
              f"{steps / np.median(t) / 1e6:.2f} M sample-steps/s")
    for law in ("continuous", "500 Hz"):
        z, b = times[f"{law} zero_rate"], times[f"{law} bumpless"]
        print(f"{law}: bumpless / zero_rate time, median {np.median(b) / np.median(z):.3f}, "
              f"min {min(b) / min(z):.3f}")


if __name__ == "__main__":
    main()
