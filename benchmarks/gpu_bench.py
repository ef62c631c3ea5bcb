"""GPU throughput of the campaign kernel, without pydantic (issue 16 item 8; ``benchmarks/gpu.sh``).

The GPU machine has JAX, NumPy, SciPy, pandas and pyarrow but not the campaign stack
(pydantic, PyYAML). The model (``marv_jax.model.simulate`` and what it imports) needs none of it;
only ``config`` builds ``Params`` from YAML. So the plant is prepared here, where the stack is:

    python -m benchmarks.gpu_bench --prepare        # → benchmarks/gpu_plant.pkl (a few kB)

pickles, per precision, the nominal ``Params`` of ``campaigns/paper_dispersion.yaml`` (NumPy
leaves; the controller's nominal model inside), the ``in_axes`` pytree of its dispersed leaves
and their box (``worst_case.build_box``: each leaf's [lo, hi] in SI). On the GPU,

    python benchmarks/gpu_bench.py [--quick] [--out DIR]

unpickles it (only the model modules are imported), draws every dispersed leaf uniformly in its
box (NumPy, seeded; not the campaign's sampler — throughput does not depend on the draws; each
sample's key, for the random air, is ``fold_in(key(seed), i)`` as in the campaign), builds the
campaign's kernel (``jit(vmap(simulate.run))``, one vmap, the campaign's ``batched_run``), and
times

* the kernel's sample-steps/s in float32 and float64 at N = 10⁴, 10⁵, 10⁶ samples, each the
  whole 18 s flight (18 000 RK4 steps; ``--steps`` for a shorter window), in chunks of at most
  ``--chunk`` = 10⁵ samples: two compiles per precision, timed apart;
* the main job's sweep: 10 000 samples of the paper_dispersion physics over the full flight,
  float64 (the campaign's precision): the float64 10⁴ kernel again, no compile.

It prints a table and writes ``gpu_bench.json`` and ``gpu_bench.md`` into ``$OUT`` (else
``--out``, default ``benchmarks/``), after every measurement (a run cut short keeps what it
measured); ``--budget-s`` skips what would start after that many seconds and times only the
chunks that fit in what is left. ``--quick`` is the CPU dry run of the tests: N = 8, 10 steps,
the sweep 8 samples × 10 steps.
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import os
import pickle
import platform
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
PLANT_FILE = HERE / "gpu_plant.pkl"
CAMPAIGN = ROOT / "campaigns" / "paper_dispersion.yaml"
FORMAT = "marv_jax.gpu_bench/1"
SIZES = (10_000, 100_000, 1_000_000)
QUICK_SIZES = (8,)
SEED = 16

if str(ROOT) not in sys.path:  # run as a script from anywhere: the package is the repo's
    sys.path.insert(0, str(ROOT))


# --- here: the plant, with the campaign stack ----------------------------------------------------

def prepare(path: Path = PLANT_FILE, campaign_file: Path = CAMPAIGN) -> dict:
    """Pickle the nominal Params, in_axes and box of the campaign for both precisions."""
    import jax
    import numpy as np

    from marv_jax.engine import kernel
    from marv_jax.scenario import config
    from marv_jax.store import layout
    from marv_jax.studies import worst_case

    c = config.load_campaign(campaign_file, [])
    plants = {}
    for precision in ("float32", "float64"):
        pl = kernel.Plant(c.model_copy(update={"precision": precision}))
        box = worst_case.build_box(pl)
        lo, hi = [], []
        for path_, (_, factor) in zip(pl.paths, pl.attrs, strict=True):
            j = box.paths.index(path_)
            if box.coord[j] >= 0:
                lo.append(box.lo[j] / factor)
                hi.append(box.hi[j] / factor)
            else:  # choice / fixed: held at the nominal
                lo.append(np.nan)
                hi.append(np.nan)
        nominal = jax.tree_util.tree_map(np.asarray, pl.nominal)
        plants[precision] = {"nominal": nominal, "in_axes": pl.in_axes,
                             "attrs": [a for a, _ in pl.attrs], "lo": lo, "hi": hi,
                             "random": bool(pl.random)}
    data = {"format": FORMAT, "campaign": c.name, "source": str(campaign_file.relative_to(ROOT)),
            "config_hash": layout.config_hash(c), "seed": int(c.seed),
            "n_steps": int(c.sim.n_steps), "dt_s": float(c.sim.dt_s), "plants": plants}
    path.write_bytes(pickle.dumps(data, protocol=4))
    return data


# --- there: the kernel, with the model only ------------------------------------------------------

def _with_leaf(obj, attrs, value):
    if len(attrs) == 1:
        return dataclasses.replace(obj, **{attrs[0]: value})
    return dataclasses.replace(obj, **{attrs[0]: _with_leaf(getattr(obj, attrs[0]), attrs[1:],
                                                            value)})


def _steps(tree, n_steps: int):
    return dataclasses.replace(tree, n_steps=int(n_steps))


class Bench:
    """The campaign kernel of one precision, on the default device."""

    def __init__(self, plant: dict, seed: int, precision: str):
        import jax
        import numpy as np

        self.jax, self.np = jax, np
        self.precision = precision
        self.np_dtype = np.dtype(precision)
        self.plant = plant
        self.seed = seed
        self.rng = np.random.default_rng(SEED)
        self._compiled = {}

    def leaves(self, n: int, start: int):
        np = self.np
        out = []
        for lo, hi in zip(self.plant["lo"], self.plant["hi"], strict=True):
            if np.isfinite(lo) and np.isfinite(hi):
                out.append(self.rng.uniform(lo, hi, n).astype(self.np_dtype))
            else:
                out.append(None)
        return out

    def params(self, n: int, start: int, n_steps: int):
        jax, np = self.jax, self.np
        p = _steps(self.plant["nominal"], n_steps)
        for attrs, leaf in zip(self.plant["attrs"], self.leaves(n, start), strict=True):
            if leaf is None:  # held: the nominal value, broadcast
                cur = np.asarray(functools.reduce(getattr, attrs, p))
                leaf = np.full((n,) + cur.shape, cur, dtype=cur.dtype)
            p = _with_leaf(p, attrs, leaf)
        if self.plant["random"]:
            root = jax.random.key(self.seed)
            ids = jax.numpy.arange(start, start + n, dtype=jax.numpy.uint32)
            keys = jax.vmap(lambda i: jax.random.key_data(jax.random.fold_in(root, i)))(ids)
            p = _with_leaf(p, ("key",), np.asarray(keys, dtype=np.uint32))
        return jax.device_put(p)

    def kernel(self, batch: int, n_steps: int):
        """AOT-compiled ``jit(vmap(simulate.run))`` for (batch, n_steps) → (compiled, compile s)."""
        key = (batch, n_steps)
        if key in self._compiled:
            return self._compiled[key], 0.0
        import contextlib

        from marv_jax.model import simulate

        jax, np = self.jax, self.np
        in_axes = _steps(self.plant["in_axes"], n_steps)
        dtype = jax.numpy.float32 if self.precision == "float32" else jax.numpy.float64
        run = functools.partial(simulate.run, save_every=0, dtype=dtype)

        def kernel(p):  # kernel.batched_run: the one vmap of the model
            return jax.vmap(run, in_axes=(in_axes,))(p)

        p = self.params(batch, 0, n_steps)
        abstract = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(np.shape(x), x.dtype), p)
        x64 = (jax.enable_x64(False) if self.precision == "float32"
               else contextlib.nullcontext())  # as kernel.get_kernel
        t0 = time.perf_counter()
        with x64:
            compiled = jax.jit(kernel).lower(abstract).compile()
        dt = time.perf_counter() - t0
        self._compiled[key] = compiled
        return compiled, dt

    def sweep(self, n: int, n_steps: int, chunk: int, deadline: float = float("inf")) -> dict:
        """n samples in chunks of ``batch`` = min(n, chunk): compile, one warm call, then the
        timed sweep (each chunk's inputs built and copied to the device before the clock). When
        the warm call says the whole sweep would end after ``deadline`` (``time.perf_counter``),
        only the chunks that fit are timed (``chunks_run`` < ``chunks``; the rate is per chunk
        anyway)."""
        jax, np = self.jax, self.np
        batch = min(n, chunk)
        n_chunks = -(-n // batch)
        compiled, compile_s = self.kernel(batch, n_steps)
        first = self.params(batch, 0, n_steps)
        t0 = time.perf_counter()
        jax.block_until_ready(compiled(first))  # warm: allocation, first transfer
        warm_s = time.perf_counter() - t0
        fit = max(1, min(n_chunks, int((deadline - time.perf_counter()) / max(warm_s, 1e-9))))
        chunks = [first] + [self.params(batch, s, n_steps)
                            for s in range(batch, fit * batch, batch)]
        t0 = time.perf_counter()
        outs = [compiled(p) for p in chunks]
        jax.block_until_ready(outs)
        wall = time.perf_counter() - t0
        done = batch * len(chunks)
        status = np.concatenate([np.asarray(o[1]) for o in outs])
        over = np.asarray(outs[0][0]["overshoot_pct"])
        return {"precision": self.precision, "samples": n, "steps": n_steps, "batch": batch,
                "chunks": n_chunks, "chunks_run": len(chunks), "samples_run": done,
                "compile_s": round(compile_s, 3), "warm_s": round(warm_s, 4),
                "wall_s": round(wall, 4), "sample_steps_per_s": done * n_steps / wall,
                "runs_per_s": done / wall,
                "est_full_wall_s": round(wall * n_chunks / len(chunks), 3),
                "ok_fraction": float(np.mean(status == 0)),
                "finite_overshoot_fraction": float(np.mean(np.isfinite(over)))}


def _device() -> dict:
    import jax

    d = jax.devices()[0]
    return {"platform": d.platform, "device_kind": d.device_kind, "count": jax.device_count(),
            "jax": jax.__version__, "python": platform.python_version()}


def markdown(res: dict) -> str:
    dev = res["device"]
    lines = [f"# GPU benchmark ({res['date']}): {dev['device_kind']} ({dev['platform']}), "
             f"jax {dev['jax']}, python {dev['python']}", "",
             f"plant: `{res['source']}` (config {res['config_hash'][:12]}), dispersed leaves "
             "uniform in the box; " + ("**quick mode (a dry run, not a measurement)**"
                                       if res["quick"] else "full mode"), "",
             "| what | precision | samples | steps | batch × chunks (timed) | compile [s] | "
             "wall [s] (all chunks) | sample-steps/s | runs/s | status ok |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in res["rows"]:
        lines.append(f"| {r['what']} | {r['precision']} | {r['samples']:,} | {r['steps']:,} | "
                     f"{r['batch']:,} × {r['chunks']} ({r['chunks_run']}) | "
                     f"{r['compile_s']:.1f} | {r['wall_s']:.3f} ({r['est_full_wall_s']:.3f}) | "
                     f"{r['sample_steps_per_s']:.3g} | {r['runs_per_s']:.4g} | "
                     f"{r['ok_fraction']:.3f} |")
    for s in res["skipped"]:
        lines.append(f"| {s} | | | | | | | skipped (budget) | | |")
    f32 = [r["sample_steps_per_s"] for r in res["rows"]
           if r["what"] == "throughput" and r["precision"] == "float32"]
    if f32:
        best = max(f32)
        lines += ["", f"best float32 throughput {best:.3g} sample-steps/s: target ≥ 1e9 "
                  f"{'met' if best >= 1e9 else 'missed'}" + (" (quick mode: not a measurement)"
                                                             if res["quick"] else "")]
    lines += ["", f"total wall {res['total_s']:.1f} s"]
    return "\n".join(lines) + "\n"


def run(args) -> dict:
    t_start = time.perf_counter()
    try:
        data = pickle.loads(Path(args.plant).read_bytes())
    except (OSError, AttributeError, ImportError, TypeError) as exc:
        raise SystemExit(f"{args.plant}: cannot load the prepared plant ({exc}); re-run "
                         "`python -m benchmarks.gpu_bench --prepare` where pydantic is "
                         "installed") from None
    if data.get("format") != FORMAT:
        raise SystemExit(f"{args.plant}: format {data.get('format')!r}, expected {FORMAT!r}")
    import marv_jax  # noqa: F401  (float64 on)

    quick = args.quick
    sizes = QUICK_SIZES if quick else tuple(args.sizes)
    steps = 10 if quick else (args.steps or data["n_steps"])
    sweep_n = 8 if quick else args.sweep_samples
    out_dir = Path(os.environ.get("OUT") or args.out)
    out_dir.mkdir(parents=True, exist_ok=True)
    res = {"format": FORMAT, "date": time.strftime("%Y-%m-%d %H:%M:%S %Z"), "quick": quick,
           "source": data["source"], "config_hash": data["config_hash"], "device": _device(),
           "rows": [], "skipped": [], "total_s": 0.0}
    # smallest first in each precision, then the main job (its own precision, float64, its
    # samples, the whole flight: with the default window the float64 10⁴ kernel again), then
    # the large sizes: what a tight budget skips is the least needed
    plan = [("throughput", prec, sizes[0], steps) for prec in args.precisions]
    plan.append(("main job sweep", "float64", sweep_n, steps if quick else data["n_steps"]))
    plan += [("throughput", prec, n, steps) for prec in args.precisions for n in sizes[1:]]
    benches = {}
    for what, prec, n, k in plan:
        elapsed = time.perf_counter() - t_start
        if elapsed > args.budget_s:
            res["skipped"].append(f"{what} {prec} N={n}")
            continue
        if prec not in benches:
            benches[prec] = Bench(data["plants"][prec], data["seed"], prec)
        row = {"what": what, **benches[prec].sweep(n, k, args.chunk, t_start + args.budget_s)}
        res["rows"].append(row)
        res["total_s"] = time.perf_counter() - t_start
        print(f"{what:>15} {prec} N={n:>9,} steps={k:>6,}: compile {row['compile_s']:6.1f} s, "
              f"{row['wall_s']:8.3f} s, {row['sample_steps_per_s']:.3g} sample-steps/s, "
              f"ok {row['ok_fraction']:.3f}", flush=True)
        _write(res, out_dir)
    res["total_s"] = time.perf_counter() - t_start
    _write(res, out_dir)
    print(markdown(res), end="")
    print(f"wrote {out_dir / 'gpu_bench.json'} and gpu_bench.md")
    return res


def _write(res: dict, out_dir: Path) -> None:
    (out_dir / "gpu_bench.json").write_text(json.dumps(res, indent=1) + "\n")
    (out_dir / "gpu_bench.md").write_text(markdown(res))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--prepare", action="store_true",
                    help="write the plant file (needs the campaign stack: pydantic, PyYAML)")
    ap.add_argument("--plant", default=str(PLANT_FILE))
    ap.add_argument("--quick", action="store_true", help="CPU dry run: tiny sizes")
    ap.add_argument("--sizes", type=int, nargs="+", default=list(SIZES))
    ap.add_argument("--steps", type=int, default=0,
                    help="RK4 steps of the throughput runs (default: the whole 18 s flight, so "
                    "that the main job's sweep reuses the float64 10⁴ kernel)")
    ap.add_argument("--chunk", type=int, default=100_000,
                    help="largest batch per kernel call (10⁶ samples run as 10 chunks of 10⁵: "
                    "one compile per precision and batch shape)")
    ap.add_argument("--precisions", nargs="+", default=["float32", "float64"],
                    choices=["float32", "float64"])
    ap.add_argument("--sweep-samples", type=int, default=10_000)
    ap.add_argument("--budget-s", type=float, default=400.0,
                    help="start nothing after this many seconds")
    ap.add_argument("--out", default=str(HERE), help="result folder when $OUT is not set")
    args = ap.parse_args(argv)
    if args.prepare:
        data = prepare(Path(args.plant))
        print(f"wrote {args.plant}: {data['campaign']} (config {data['config_hash'][:12]}), "
              f"{len(data['plants']['float64']['attrs'])} dispersed leaves")
        return 0
    run(args)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
