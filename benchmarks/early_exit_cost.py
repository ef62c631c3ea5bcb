"""What early exit (``sim.early_exit``, docs/model.md §10a) costs or saves in the sweep, against
the full-length scan, side by side in one process: the campaign kernel (engine.kernel,
campaign.chunk_frame) on a campaign file (default campaigns/quickstart.yaml, the main job's
physics with the continuous law), shortened to ``--duration`` seconds, ``--samples`` samples in
one chunk, interleaved rounds (ABBA order), each variant's compile timed apart. Every round's
rows of the two variants are compared bitwise (early exit's promise). ``--set`` adds overrides
(e.g. ``controller.gain_factor=8`` on the benchmark scenario to make runs fail).

    python -m benchmarks.early_exit_cost [--campaign campaigns/quickstart.yaml|benchmark]
        [--duration 3] [--samples 64] [--rounds 6] [--devices 1] [--set key=value ...]

Prints the statuses, the per-round times and ratios on/off, their median and min; RESULTS.md
keeps a dated sitting.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]


def _same(a, b) -> bool:
    """Bitwise equality of two row frames (NaN equal to NaN)."""
    if list(a.columns) != list(b.columns):
        return False
    for col in a.columns:
        x, y = a[col].to_numpy(), b[col].to_numpy()
        if x.dtype.kind == "f":
            ok = (x == y) | (np.isnan(x) & np.isnan(y))
        else:
            ok = x.astype(str) == y.astype(str)
        if not ok.all():
            return False
    return True


def main(argv=None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--campaign", default=str(ROOT / "campaigns" / "quickstart.yaml"),
                    help="a campaign file, or 'benchmark': benchmarks/scenario.py's campaign")
    ap.add_argument("--duration", type=float, default=3.0)
    ap.add_argument("--samples", type=int, default=64)
    ap.add_argument("--rounds", type=int, default=6)
    ap.add_argument("--devices", type=int, default=1)
    ap.add_argument("--set", action="append", default=[], dest="sets")
    a = ap.parse_args(argv)
    if a.devices > 1 and "jax" not in sys.modules:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") + " --xla_force_host_platform"
                                   f"_device_count={a.devices}")
    from marv_jax.engine import campaign, kernel
    from marv_jax.engine.problem import Problem
    from marv_jax.scenario import config

    base = [f"samples={a.samples}", f"chunk_size={a.samples}",
            f"sim.duration_s={a.duration}", *a.sets]
    variants = {"off": base + ["sim.early_exit=false"], "on": base + ["sim.early_exit=true"]}
    setup = {}
    devs = kernel.select_devices(a.devices)
    for name, sets in variants.items():
        if a.campaign == "benchmark":
            from benchmarks import scenario

            c = scenario.campaign_config(samples=a.samples, chunk_size=a.samples,
                                         steps=round(a.duration / scenario.DT),
                                         extra=[s for s in sets if not s.startswith(
                                             ("samples=", "chunk_size=", "sim.duration_s="))])
        else:
            c = config.load_campaign(Path(a.campaign), sets)
        plant = Problem(c)
        t0 = time.perf_counter()
        kern = kernel.get_kernel(plant, kernel.kernel_batch(c.chunk_size, len(devs)), devs)
        frame = campaign.chunk_frame(c, plant, kern, 0)
        print(f"early_exit {name}: compile + first chunk {time.perf_counter() - t0:.1f} s "
              f"(kernel compile {kern.compile_s:.1f} s, cache {kern.cache}), statuses "
              f"{frame['status'].astype(str).value_counts().to_dict()}", flush=True)
        setup[name] = (c, plant, kern, frame)
    print("first chunks bitwise equal:", _same(setup["off"][3], setup["on"][3]), flush=True)
    times: dict[str, list[float]] = {k: [] for k in variants}
    for r in range(a.rounds):
        order = ["off", "on"] if r % 2 == 0 else ["on", "off"]
        frames = {}
        for name in order:
            c, plant, kern, _ = setup[name]
            t0 = time.perf_counter()
            frames[name] = campaign.chunk_frame(c, plant, kern, 0)
            times[name].append(time.perf_counter() - t0)
        print(f"round {r}: off {times['off'][-1]:.3f} s, on {times['on'][-1]:.3f} s, "
              f"on/off {times['on'][-1] / times['off'][-1]:.3f}, bitwise "
              f"{_same(frames['off'], frames['on'])}", flush=True)
    ratios = np.asarray(times["on"]) / np.asarray(times["off"])
    for name, t in times.items():
        print(f"early_exit {name}: median {np.median(t):.3f} s, min {min(t):.3f} s")
    print(f"on/off time: per-round ratios median {np.median(ratios):.3f} "
          f"(range {ratios.min():.3f}–{ratios.max():.3f}), ratio of medians "
          f"{np.median(times['on']) / np.median(times['off']):.3f}, of mins "
          f"{min(times['on']) / min(times['off']):.3f}")


if __name__ == "__main__":
    main()
