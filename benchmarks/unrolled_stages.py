"""Issue 16's lead: the campaign kernel with its RK4 stages unrolled, with a warm cache.

    python -m benchmarks.unrolled_stages [--campaign campaigns/paper_dispersion.yaml]
        [--duration 3] [--samples 1024] [--rounds 2]

The engine traces the four RK4 stages as an inner ``lax.scan`` (``simulate.STAGE_UNROLL = 1``);
unrolled (4) it ran ≈ 1.3× faster but XLA:CPU then compiled the step differently for different
batch sizes, so a sample's metrics changed in the last bits with the chunk size — against the
bitwise promise — and its compile took 11–19 s. With the persistent cache the compile is paid
once per campaign shape, so this measures, on one device and the campaign's own plant
(``engine.problem.Problem``, the same vmap as ``batched_run``):

1. the compile of each variant with an empty cache folder (miss) and again from it (hit);
2. the sweep's time per sample-step at ``--samples`` (one batch), alternating the variants
   over ``--rounds`` rounds (the machine's speed drifts: ratios, not absolute numbers);
3. whether the unrolled kernel is bitwise the same for one sample at batches 8, 64 and
   ``--samples`` (the property the engine needs), and whether it equals the scan's.

Writes ``benchmarks/unrolled_stages.json`` and prints a table. Nothing in marv_jax changes.
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import platform
import tempfile
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def _kernel(plant, batch: int, stage_unroll: int):
    """jit(vmap(simulate.run)) for one device at ``batch``, lowered and compiled: (compiled,
    compile seconds)."""
    import jax
    import numpy as np

    from marv_jax.model import simulate

    run = functools.partial(simulate.run, save_every=0, dtype=plant.dtype,
                            stage_unroll=stage_unroll)
    fn = jax.jit(jax.vmap(run, in_axes=(plant.in_axes,)))
    is_none = lambda x: x is None  # noqa: E731
    abstract = jax.tree_util.tree_map(
        lambda ax, leaf: jax.ShapeDtypeStruct(((batch,) if ax == 0 else ()) + np.shape(leaf),
                                              np.asarray(leaf).dtype),
        plant.in_axes, plant.nominal, is_leaf=is_none)
    t0 = time.perf_counter()
    compiled = fn.lower(abstract).compile()
    return compiled, time.perf_counter() - t0


def _params(plant, ids):
    import numpy as np

    values = plant.sampler.values(np.asarray(ids))
    return plant.params(plant.leaves(values, ids))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.unrolled_stages",
                                 description=__doc__.split("\n\n")[0])
    ap.add_argument("--campaign", default=str(ROOT / "campaigns" / "paper_dispersion.yaml"))
    ap.add_argument("--duration", type=float, default=3.0, help="sim.duration_s [s]")
    ap.add_argument("--samples", type=int, default=1024, help="the timed batch")
    ap.add_argument("--rounds", type=int, default=2)
    ap.add_argument("--out", default=str(HERE / "unrolled_stages.json"))
    args = ap.parse_args(argv)

    cache_dir = tempfile.mkdtemp(prefix="marv_unroll_cache_")
    os.environ["MARV_CACHE_DIR"] = cache_dir  # an empty cache folder: the first compile misses
    import jax
    import numpy as np

    from marv_jax.engine import cache
    from marv_jax.engine.problem import Problem
    from marv_jax.scenario import config

    cache.ensure_configured()
    c = config.load_campaign(args.campaign, [f"sim.duration_s={args.duration}",
                                             f"samples={max(args.samples, 64)}"])
    plant = Problem(c)
    n_steps = c.sim.n_steps
    load0 = os.getloadavg()
    out = {"date": time.strftime("%Y-%m-%dT%H:%M:%S"), "campaign": c.name,
           "duration_s": args.duration, "steps": int(n_steps), "samples": args.samples,
           "machine": {"cpu_count": os.cpu_count(), "python": platform.python_version(),
                       "jax": jax.__version__}, "load_start": load0, "variants": {}}
    ids = np.arange(args.samples)
    p = jax.device_put(_params(plant, ids))
    for k in (1, 4):
        compiled, miss_s = _kernel(plant, args.samples, k)
        _, hit_s = _kernel(plant, args.samples, k)  # a new lowering: loaded from the cache
        out["variants"][k] = {"compile_miss_s": round(miss_s, 2), "compile_hit_s": round(hit_s, 2),
                              "run_s": []}
        jax.block_until_ready(compiled(p))  # warm-up
        out["variants"][k]["_compiled"] = compiled
    for _ in range(args.rounds):
        for k in (1, 4):
            compiled = out["variants"][k]["_compiled"]
            t0 = time.perf_counter()
            jax.block_until_ready(compiled(p))
            out["variants"][k]["run_s"].append(round(time.perf_counter() - t0, 3))
    # bitwise: one sample (id 3) at batches 8, 64 and the timed batch, per variant
    results = {}
    for k in (1, 4):
        rows = []
        for batch in (8, 64, args.samples):
            compiled = (out["variants"][k]["_compiled"] if batch == args.samples
                        else _kernel(plant, batch, k)[0])
            metrics, status = jax.device_get(compiled(jax.device_put(_params(plant,
                                                                           np.arange(batch)))))[:2]
            rows.append(np.array([np.asarray(v)[3] for _, v in sorted(metrics.items())]
                                 + [np.asarray(status)[3]], dtype=np.float64))
        results[k] = rows
        out["variants"][k]["bitwise_across_batches"] = bool(all(
            np.array_equal(rows[0], r, equal_nan=True) for r in rows[1:]))
        out["variants"][k]["max_rel_diff_across_batches"] = float(max(
            np.nanmax(np.abs(r - rows[0]) / np.maximum(np.abs(rows[0]), 1e-300))
            for r in rows[1:]))
    out["unrolled_equals_scan"] = bool(np.array_equal(results[1][0], results[4][0],
                                                      equal_nan=True))
    for k in (1, 4):
        v = out["variants"][k]
        del v["_compiled"]
        v["sample_steps_per_s"] = round(args.samples * n_steps / min(v["run_s"]), 0)
    out["speedup_unrolled"] = round(min(out["variants"][1]["run_s"])
                                    / min(out["variants"][4]["run_s"]), 3)
    out["load_end"] = os.getloadavg()
    Path(args.out).write_text(json.dumps(out, indent=2) + "\n")
    print(f"{c.name}: {args.samples} samples × {n_steps} steps, load {load0[0]:.1f} → "
          f"{out['load_end'][0]:.1f}")
    print("| stage unroll | compile, empty cache | compile, cache hit | run (best) | "
          "sample-steps/s | bitwise across batches 8/64/N |")
    print("|---|---|---|---|---|---|")
    for k in (1, 4):
        v = out["variants"][k]
        print(f"| {k} | {v['compile_miss_s']} s | {v['compile_hit_s']} s | {min(v['run_s'])} s "
              f"| {v['sample_steps_per_s']:.3g} | {v['bitwise_across_batches']} (max rel "
              f"{v['max_rel_diff_across_batches']:.1e}) |")
    print(f"unrolled / scan speed-up: {out['speedup_unrolled']}×; unrolled equals the scan "
          f"bitwise: {out['unrolled_equals_scan']}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
