"""Where the engine's time goes and what speeds it up (issue 6), measured on this machine.

    python -m benchmarks.explore --parts integrate      # ≈ 5 min
    python -m benchmarks.explore --parts flags,top      # ≈ 6 min
    python -m benchmarks.explore                        # chunks,devices,phase: ≈ 4 min

Writes ``benchmarks/explore.json`` (merged part by part) and re-renders RESULTS.md when
``summary.json``/``results.json`` exist. Parts (each well under 10 minutes, ≈ 6 min in all):

* ``integrate``: ``integrate.integrate``'s ``stage_unroll`` (1, 4) and ``lax.scan(unroll=k)``
  (1, 2, 4), and the rewrites of ``engine_variants`` (compare-all lookups, elementwise 3×3
  products, sin/cos of α, β from the velocity components), on a copy of ``simulate.run``'s body;
  batch 1024, 300 steps; kernels compiled first, then timed round-robin (3 rounds, best of 3),
  with the XLA transcendental count of one vector-field evaluation for each rewrite;
* ``top``: the best candidates of ``integrate`` head to head (5 kernels, 5 interleaved
  rounds, ≈ 3 min);
* ``chunks``: the campaign sweep of 16384 samples with chunk sizes 256 … 16384;
* ``devices``: two XLA CPU devices (``--xla_force_host_platform_device_count=2``, the batch
  sharded with NamedSharding by ``kernel.get_kernel``) against one, in a subprocess;
* ``flags``: XLA CPU flags, one subprocess each;
* ``phase``: the per-step cost of a window with and without the manoeuvre (steps 0–300 vs
  0–3000), engine and Numba.
"""

from __future__ import annotations

import argparse
import datetime as _dt
import json
import os
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
B = 1024
STEPS = 300


def _best(fn, reps=3):
    best = np.inf
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def part_integrate():
    import jax

    from benchmarks import engine_variants as ev
    from benchmarks import scenario

    pl = scenario.plant(steps=STEPS)
    pb = jax.device_put(scenario.host_params(pl, B))
    variants = [
        ("stage_unroll=1, unroll=1 (as marv_jax today)", {}),
        ("stage_unroll=4", dict(stage_unroll=4)),
        ("unroll=2", dict(unroll=2)),
        ("unroll=4", dict(unroll=4)),
        ("stage_unroll=4, unroll=2", dict(stage_unroll=4, unroll=2)),
        ("lookup (compare-all + select)", dict(lookup=True)),
        ("matvec (elementwise 3×3 products)", dict(matvec=True)),
        ("trig (sin/cos α, β from v_air)", dict(trig=True)),
        ("stage_unroll=4 + trig", dict(stage_unroll=4, trig=True)),
        ("stage_unroll=4 + trig + lookup", dict(stage_unroll=4, trig=True, lookup=True)),
        ("stage_unroll=4 + trig + lookup + matvec",
         dict(stage_unroll=4, trig=True, lookup=True, matvec=True)),
    ]
    kernels = []
    for name, kw in variants:
        compiled, cs = ev.variant_kernel(pl, B, **kw)
        out = compiled(pb)
        jax.block_until_ready(out)
        kernels.append((name, kw, compiled, cs, out))
        print(f"  compiled {name} ({cs:.1f} s)", flush=True)
    ref_x = _flat(kernels[0][4][2])
    best = {name: np.inf for name, *_ in kernels}
    for _ in range(3):  # round-robin: drift in the machine's load hits every variant alike
        for name, _kw, compiled, _cs, _ in kernels:
            t = _best(lambda c=compiled: jax.block_until_ready(c(pb)), reps=1)
            best[name] = min(best[name], t)
    trans = _transcendentals(pl, B)
    base = B * STEPS / best[kernels[0][0]]
    rows = []
    for name, kw, _c, cs, out in kernels:
        rate = B * STEPS / best[name]
        x = _flat(out[2])
        scale = np.max(np.abs(ref_x), axis=0)
        err = float(np.max(np.abs(x - ref_x) / np.where(scale > 0, scale, 1.0)))
        key = tuple(k for k in ("lookup", "matvec", "trig") if kw.get(k))
        rows.append({"variant": name, "sample_steps_per_s": rate, "speed_up": rate / base,
                     "compile_s": cs, "transcendentals_per_eval": trans.get(key, np.nan),
                     "max_rel_state_diff_vs_first": err})
    return {"title": "Integrator options and vector-field rewrites (float64, batch 1024, 300 "
                     "steps, one device)",
            "text": "A copy of `simulate.run`'s body (`benchmarks/engine_variants.py`) calling "
                    "`integrate.integrate` with `stage_unroll` / `unroll`, and with the "
                    "vector-field rewrites described there; `transcendentals_per_eval` is XLA's "
                    "count for one vector-field evaluation with that rewrite (per sample). Every "
                    "variant reproduces the first one's final states to round-off "
                    "(`max_rel_state_diff_vs_first`).",
            "rows": rows}


def part_top(rounds: int = 5):
    """The candidate changes head to head: fewer kernels, more interleaved rounds."""
    import jax

    from benchmarks import engine_variants as ev
    from benchmarks import scenario

    pl = scenario.plant(steps=STEPS)
    pb = jax.device_put(scenario.host_params(pl, B))
    variants = [
        ("as marv_jax today", {}),
        ("stage_unroll=4", dict(stage_unroll=4)),
        ("trig", dict(trig=True)),
        ("stage_unroll=4 + trig", dict(stage_unroll=4, trig=True)),
        ("stage_unroll=4 + trig + lookup", dict(stage_unroll=4, trig=True, lookup=True)),
    ]
    kernels = []
    for name, kw in variants:
        compiled, cs = ev.variant_kernel(pl, B, **kw)
        jax.block_until_ready(compiled(pb))
        kernels.append((name, compiled, cs))
    times = {name: [] for name, *_ in kernels}
    for _ in range(rounds):
        for name, compiled, _cs in kernels:
            times[name].append(_best(lambda c=compiled: jax.block_until_ready(c(pb)), reps=1))
    base = min(times[kernels[0][0]])
    rows = [{"variant": name, "sample_steps_per_s": B * STEPS / min(times[name]),
             "speed_up": base / min(times[name]),
             "speed_up_median": float(np.median(times[kernels[0][0]]) / np.median(times[name])),
             "compile_s": cs} for name, _c, cs in kernels]
    return {"title": f"Top candidates head to head (float64, batch {B}, {STEPS} steps, "
                     f"{rounds} interleaved rounds)",
            "text": "`speed_up` from the best round of each, `speed_up_median` from the medians.",
            "rows": rows}


def _flat(states):
    import jax

    leaves = jax.tree_util.tree_leaves(jax.device_get(states))
    n = leaves[0].shape[0]
    return np.concatenate([np.asarray(a).reshape(n, -1) for a in leaves], axis=1)


def _transcendentals(pl, batch):
    import functools

    import jax
    import jax.numpy as jnp

    from benchmarks import engine_variants as ev
    from benchmarks import scenario
    from marv_jax.model import simulate

    pb = scenario.host_params(pl, batch)
    x0 = simulate.initial_state(pl.nominal)
    d0 = simulate.initial_discrete(pl.nominal)
    rng = np.random.default_rng(1)
    xb = jax.tree_util.tree_map(lambda a: jnp.asarray(np.asarray(a)[None] * (
        1 + 1e-3 * rng.standard_normal((batch,) + np.shape(a)))), x0)
    db = jax.tree_util.tree_map(lambda a: jnp.broadcast_to(a, (batch,) + jnp.shape(a)), d0)
    out = {}
    for key in [(), ("lookup",), ("matvec",), ("trig",), ("lookup", "trig"),
                ("lookup", "matvec", "trig")]:
        vf = (simulate.vector_field if not key else
              functools.partial(ev.vector_field_variant, **{k: True for k in key}))
        fn = jax.vmap(lambda p, x, d, vf=vf: vf(p, x, jnp.asarray(0.5), d)[0],
                      in_axes=(pl.in_axes, 0, 0))
        ca = jax.jit(fn).lower(pb, xb, db).compile().cost_analysis()
        ca = ca[0] if isinstance(ca, list) else ca
        out[key] = float(ca["transcendentals"]) / batch
    return out


def part_chunks():
    from benchmarks import scenario

    n, steps = 16384, 30
    pl = scenario.plant(steps=steps)
    kernels = {}
    for chunk in (256, 1024, 4096, 16384):
        kernels[chunk] = scenario.sweep_kernel(pl, chunk)
        scenario.sweep(pl, kernels[chunk], chunk, chunk)
        print(f"  compiled chunk {chunk} ({kernels[chunk].compile_s:.1f} s)", flush=True)
    best = {c: np.inf for c in kernels}
    for _ in range(2):
        for chunk, kern in kernels.items():
            best[chunk] = min(best[chunk], _best(lambda k=kern, c=chunk: scenario.sweep(
                pl, k, n, c), reps=1))
    base = n * steps / best[256]
    rows = [{"chunk_size": c, "sample_steps_per_s": n * steps / t,
             "speed_up_vs_256": n * steps / t / base, "compile_s": kernels[c].compile_s}
            for c, t in best.items()]
    return {"title": "Batch per device: campaign chunk size (float64, 16384 samples, 30 steps)",
            "text": "`marv run`'s sweep (`benchmarks/scenario.sweep`: the campaign kernel, chunk "
                    "k+1 dispatched before chunk k is fetched, sampling included), one device.",
            "rows": rows}


_DEVICES_CHILD = r'''
import json, time, jax, numpy as np
from benchmarks import scenario
n, steps = 8192, 30
pl = scenario.plant(steps=steps)
devs = jax.local_devices()
rows = []
for chunk in (1024, 4096):
    for nd in (1, 2):
        kern = scenario.sweep_kernel(pl, chunk, devs[:nd])
        scenario.sweep(pl, kern, chunk, chunk)
        best = np.inf
        for _ in range(3):
            t0 = time.perf_counter(); scenario.sweep(pl, kern, n, chunk)
            best = min(best, time.perf_counter() - t0)
        rows.append({"devices": nd, "chunk_size": chunk, "sample_steps_per_s": n * steps / best,
                     "compile_s": kern.compile_s})
print("ROWS" + json.dumps(rows))
'''


def part_devices():
    env = {**os.environ, "XLA_FLAGS": "--xla_force_host_platform_device_count=2"}
    out = subprocess.run([sys.executable, "-c", _DEVICES_CHILD], cwd=ROOT, env=env,
                         capture_output=True, text=True, timeout=580)
    if out.returncode:
        raise RuntimeError(out.stderr[-3000:])
    rows = json.loads(out.stdout.split("ROWS", 1)[1])
    one = {r["chunk_size"]: r["sample_steps_per_s"] for r in rows if r["devices"] == 1}
    for r in rows:
        r["speed_up_vs_1_device"] = r["sample_steps_per_s"] / one[r["chunk_size"]]
    # Numba with 1 and 2 threads on the same machine, for scale
    from benchmarks import baselines_numba, scenario

    baselines_numba.compile_kernel()
    pl = scenario.plant()
    pb = scenario.host_params(pl, 4096)
    prep = baselines_numba.prepare(pb, 4096)
    for th in (1, 2):
        baselines_numba.set_threads(th)
        t = _best(lambda: baselines_numba.run(pb, 4096, n_steps=100, prepared=prep))
        rows.append({"devices": f"Numba {th} thread(s)", "chunk_size": 4096,
                     "sample_steps_per_s": 4096 * 100 / t, "compile_s": np.nan,
                     "speed_up_vs_1_device": np.nan})
    return {"title": "Two XLA CPU devices (float64, 8192 samples, 30 steps)",
            "text": "`XLA_FLAGS=--xla_force_host_platform_device_count=2` in a subprocess; "
                    "`kernel.get_kernel` shards each chunk over the devices with "
                    "`NamedSharding(mesh, P('batch'))` (what `marv run --devices 2` does). Numba "
                    "rows: the same machine's two cores used by `prange` (4096 samples, 100 "
                    "steps).",
            "rows": rows}


_FLAG_CHILD = r'''
import json, time, jax, numpy as np
from benchmarks import scenario
steps, n = 300, 1024
pl = scenario.plant(steps=steps)
kern = scenario.sweep_kernel(pl, n)
m, s = scenario.sweep(pl, kern, n, n)
best = np.inf
for _ in range(3):
    t0 = time.perf_counter(); scenario.sweep(pl, kern, n, n)
    best = min(best, time.perf_counter() - t0)
print("ROW" + json.dumps({"sample_steps_per_s": n * steps / best, "compile_s": kern.compile_s,
                          "max_alpha_deg_sum": float(np.sum(m["max_alpha_deg"])),
                          "status_counts": np.bincount(s, minlength=7).tolist()}))
'''

FLAGS = [
    "",
    "--xla_cpu_enable_fast_math=true --xla_cpu_fast_math_honor_nans=true "
    "--xla_cpu_fast_math_honor_infs=true",
    "--xla_cpu_prefer_vector_width=512",
    "--xla_cpu_use_fusion_emitters=false",
    "--xla_cpu_use_thunk_runtime=false",
    "--xla_cpu_multi_thread_eigen=false",
    "--xla_cpu_enable_fast_min_max=true",
]


def part_flags():
    rows = []
    for flags in FLAGS:
        env = {**os.environ, "XLA_FLAGS": flags}
        out = subprocess.run([sys.executable, "-c", _FLAG_CHILD], cwd=ROOT, env=env,
                             capture_output=True, text=True, timeout=300)
        if out.returncode or "ROW" not in out.stdout:
            err = (out.stderr.strip().splitlines() or ["?"])[-1][:160]
            rows.append({"XLA_FLAGS": flags or "(none)", "sample_steps_per_s": np.nan,
                         "speed_up": np.nan, "compile_s": np.nan, "same_results": f"error: {err}"})
            continue
        r = json.loads(out.stdout.split("ROW", 1)[1])
        rows.append({"XLA_FLAGS": flags or "(none)", **r})
        print(f"  {flags or '(none)'}: {r['sample_steps_per_s']:.3g}", flush=True)
    base = dict(rows[0])
    for r in rows:
        if "max_alpha_deg_sum" in r:
            r["speed_up"] = r["sample_steps_per_s"] / base["sample_steps_per_s"]
            r["same_results"] = (r.pop("max_alpha_deg_sum") == base.get("max_alpha_deg_sum")
                                 and r.pop("status_counts") == base.get("status_counts"))
    return {"title": "XLA CPU flags (float64, batch 1024, 300 steps, one subprocess each)",
            "text": "`same_results`: the status counts and the sum of `max_alpha_deg` over the "
                    "1024 samples are bitwise those of the run without flags.", "rows": rows}


def part_phase():
    from benchmarks import baselines_numba, scenario

    rows = []
    for steps in (300, 3000):
        pl = scenario.plant(steps=steps)
        kern = scenario.sweep_kernel(pl, 256)
        scenario.sweep(pl, kern, 256, 256)
        t = _best(lambda pl=pl, kern=kern: scenario.sweep(pl, kern, 256, 256), reps=2)
        rows.append({"impl": "engine f64, batch 256", "steps": steps,
                     "window": "t = 0–0.3 s (before most triggers)" if steps == 300 else
                     "t = 0–3 s (whole manoeuvre)", "sample_steps_per_s": 256 * steps / t})
    baselines_numba.set_threads(2)
    baselines_numba.compile_kernel()
    pl = scenario.plant()
    pb = scenario.host_params(pl, 1024)
    prep = baselines_numba.prepare(pb, 1024)
    for steps in (300, 3000):
        t = _best(lambda s=steps: baselines_numba.run(pb, 1024, n_steps=s, prepared=prep), 2)
        rows.append({"impl": "Numba, 1024 samples", "steps": steps,
                     "window": "t = 0–0.3 s" if steps == 300 else "t = 0–3 s",
                     "sample_steps_per_s": 1024 * steps / t})
    return {"title": "Per-step cost with and without the manoeuvre in the window",
            "text": "Why timing the first steps of the run at large N is representative.",
            "rows": rows}


PARTS = {"integrate": part_integrate, "top": part_top, "chunks": part_chunks,
         "devices": part_devices,
         "flags": part_flags, "phase": part_phase}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.explore", description=__doc__)
    ap.add_argument("--parts", default="chunks,devices,phase",
                    help="comma-separated; integrate (≈ 5 min) and flags (≈ 3 min) run alone")
    args = ap.parse_args(argv)
    path = HERE / "explore.json"
    ex = json.loads(path.read_text()) if path.exists() else {"parts": {}}
    ex["started"] = _dt.datetime.now().isoformat(timespec="seconds")
    ex["load_average_start"] = [round(x, 2) for x in os.getloadavg()]
    for name in args.parts.split(","):
        t0 = time.perf_counter()
        print(f"part {name}", flush=True)
        part = PARTS[name]()
        part["wall_s"] = round(time.perf_counter() - t0, 1)
        part["measured"] = _dt.datetime.now().isoformat(timespec="seconds")
        part["load_average"] = [round(x, 2) for x in os.getloadavg()]
        ex["parts"][name] = part
        ex["load_average_end"] = part["load_average"]
        path.write_text(json.dumps(ex, indent=1, default=float))
        for r in part["rows"]:
            print("   ", {k: (round(v, 4) if isinstance(v, float) else v) for k, v in r.items()})
    summary, rows = HERE / "summary.json", HERE / "results.json"
    if summary.exists() and rows.exists():
        from benchmarks import report

        res = json.loads(summary.read_text())
        res["rows"] = json.loads(rows.read_text())
        (HERE / "RESULTS.md").write_text(report.render(res, ex))
        print(f"re-rendered {HERE / 'RESULTS.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
