"""Cost of sensors.model: ins (docs/model.md §7d) against white. Usage, from the repo root:
``PYTHONPATH=$PWD python benchmarks/ins_cost.py [duration_s] [rounds] [campaign]``
(env ``SAMPLES``, ``CHUNK``: the samples and chunk of a campaign other than the quickstart;
64 and 32 unless given).

The campaign kernel (engine.kernel, campaign.chunk_frame), interleaved rounds, compile
excluded; wall and CPU time per round, and each round's INS/white ratio (the rounds paired,
their median: on a noisy machine the steadier figure). Two set-ups:

- ``campaigns/quickstart.yaml`` (the default): the continuous law, which reads the sensors in
  every RK4 stage; 64 samples in 2 chunks of 32; white without sensors, white with a velocity
  sensor on, and the tactical INS;
- a campaign that flies the INS itself (the main job, ``campaigns/paper_dispersion.yaml``, a
  500 Hz computer that reads at its frames): the INS against the same campaign with
  ``sensors.model: white`` (the INS's keys and dispersions taken out, its other sensors kept).

The INS's target is ≤ 1.10× of white with the sensors on. History: benchmarks/RESULTS.md
(2026-12-24 INS section; 2026-12-25 "The INS stepped once a step").
"""
import os
import sys
import tempfile
import time

import numpy as np
import yaml

from marv_jax.engine import campaign, kernel
from marv_jax.engine.problem import Problem
from marv_jax.scenario import config

DUR = sys.argv[1] if len(sys.argv) > 1 else "3.0"
ROUNDS = int(sys.argv[2]) if len(sys.argv) > 2 else 3
CAMPAIGN = sys.argv[3] if len(sys.argv) > 3 else "campaigns/quickstart.yaml"
# the noise grid on the campaign's step (the quickstart flies 2 ms since 2026-12-24, night)
base = ["samples=64", f"sim.duration_s={DUR}", "sensors.tick_s=0.002"]
if CAMPAIGN.endswith("quickstart.yaml"):  # the continuous law, no sensors of its own
    variants = {"white": base,
                "ins": base + ["sensors.model=ins", "sensors.ins.grade=tactical"],
                "white_sensors_on": base + ["sensors.velocity.noise_mps=0.1"]}
else:  # a campaign with its own sensors and INS (the main job): the INS against its twin
    # with the white model (the INS's keys and dispersions taken out), one chunk of 32
    raw = yaml.safe_load(open(CAMPAIGN))
    raw["sensors"] = {k: v for k, v in raw["sensors"].items() if k not in ("ins", "model")}
    raw["dispersions"] = [d for d in raw["dispersions"]
                          if not d["path"].startswith("sensors.ins.")]
    WHITE = os.path.join(tempfile.mkdtemp(), "white.yaml")
    yaml.safe_dump(raw, open(WHITE, "w"))
    base = [b for b in base if not b.startswith("samples=")] + [
        f"samples={os.environ.get('SAMPLES', '64')}", f"chunk_size={os.environ.get('CHUNK', '32')}"]
    variants = {"ins": (CAMPAIGN, base), "white_sensors_on": (WHITE, base)}
variants = {k: v if isinstance(v, tuple) else (CAMPAIGN, v) for k, v in variants.items()}
setup = {}
for name, (path, sets) in variants.items():
    c = config.load_campaign(path, sets)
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
cpu = {k: [] for k in variants}
for r in range(ROUNDS):
    for name in (variants if r % 2 == 0 else list(variants)[::-1]):
        c, plant, kern = setup[name]
        t0, c0 = time.perf_counter(), time.process_time()
        for k in range(-(-c.samples // c.chunk_size)):  # every chunk
            campaign.chunk_frame(c, plant, kern, k)
        times[name].append(time.perf_counter() - t0)
        cpu[name].append(time.process_time() - c0)
        print(r, name, round(times[name][-1], 3), "s wall", round(cpu[name][-1], 3), "s CPU",
              flush=True)
steps = setup["ins"][0].samples * round(float(DUR) / setup["ins"][0].sim.dt_s)
for name, t in times.items():
    print(name, "min", round(min(t), 3), "median", round(float(np.median(t)), 3), "s;",
          "µs per sample-step (min)", round(1e6 * min(t) / steps, 3))
for ref in [v for v in ("white", "white_sensors_on") if v in variants]:
    print(f"ratio ins/{ref}: min", round(min(times["ins"]) / min(times[ref]), 3),
          "median", round(float(np.median(times["ins"])) / float(np.median(times[ref])), 3),
          "| paired by round, median: wall", round(float(np.median(
              np.divide(times["ins"], times[ref]))), 3),
          "CPU", round(float(np.median(np.divide(cpu["ins"], cpu[ref]))), 3))
