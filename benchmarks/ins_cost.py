"""Cost of sensors.model: ins (docs/model.md §7d) against white. Usage, from the repo root:
``PYTHONPATH=$PWD python benchmarks/ins_cost.py [duration_s] [rounds]``.

INS on vs white: the campaign kernel (engine.kernel, campaign.chunk_frame) on quickstart,
64 samples (2 chunks of 32), interleaved rounds, compile excluded. Prints the ratios of the
INS to white without sensors and to white with a sensor on (the INS's target: ≤ 1.10×).

Measured on a shared 2-core host: before the per-tick draw and the first-order navigated
attitude, ins/white_sensors_on 1.29× and ins/white 2×; after (commit 1df8c3d, 1 s, 3 rounds):
ins/white_sensors_on 1.20× (min) / 1.15× (median), ins/white 1.78× / 1.75×. 2026-12-24, side by
side with that code (6cb7bc5) in one sitting, 1 s, 3 fresh processes × 5 rounds each: 6cb7bc5
1.20–1.24× (min) / 1.17–1.21× (median); with the noise drawn 64 ticks at a time (66315da)
1.16–1.18× (min) / 1.15–1.16× (median; one process 1.27×, its white rounds spread 0.37–0.51 s)
— the 1.10× target is not reached (benchmarks/RESULTS.md, 2026-12-24 INS section)."""
import sys
import time

import numpy as np

from marv_jax.engine import campaign, kernel
from marv_jax.engine.problem import Problem
from marv_jax.scenario import config

DUR = sys.argv[1] if len(sys.argv) > 1 else "3.0"
ROUNDS = int(sys.argv[2]) if len(sys.argv) > 2 else 3
# the noise grid on the campaign's step (the quickstart flies 2 ms since 2026-12-24, night)
base = ["samples=64", f"sim.duration_s={DUR}", "sensors.tick_s=0.002"]
variants = {"white": base, "ins": base + ["sensors.model=ins", "sensors.ins.grade=tactical"],
            "white_sensors_on": base + ["sensors.velocity.noise_mps=0.1"]}
setup = {}
for name, sets in variants.items():
    c = config.load_campaign("campaigns/quickstart.yaml", sets)
    devs = kernel.select_devices(None)
    plant = Problem(c)
    t0 = time.perf_counter()
    kern = kernel.get_kernel(plant, kernel.kernel_batch(c.chunk_size, len(devs)), devs)
    frame = campaign.chunk_frame(c, plant, kern, 0)  # warm
    print(name, "compile+first", round(time.perf_counter() - t0, 1), "s; devices", len(devs),
          "batch", kern.batch, "status", frame["status"].astype(str).value_counts().to_dict(),
          flush=True)
    setup[name] = (c, plant, kern)
times = {k: [] for k in variants}
for r in range(ROUNDS):
    for name in (variants if r % 2 == 0 else list(variants)[::-1]):
        c, plant, kern = setup[name]
        t0 = time.perf_counter()
        for k in range(2):  # 64 samples
            campaign.chunk_frame(c, plant, kern, k)
        times[name].append(time.perf_counter() - t0)
        print(r, name, round(times[name][-1], 3), flush=True)
steps = 64 * round(float(DUR) / setup["white"][0].sim.dt_s)
for name, t in times.items():
    print(name, "min", round(min(t), 3), "median", round(float(np.median(t)), 3), "s;",
          "µs per sample-step (min)", round(1e6 * min(t) / steps, 3))
for ref in ("white", "white_sensors_on"):
    print(f"ratio ins/{ref}: min", round(min(times["ins"]) / min(times[ref]), 3),
          "median", round(float(np.median(times["ins"])) / float(np.median(times[ref])), 3))
