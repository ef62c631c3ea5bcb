"""What the realistic environment costs: the sweep kernel with every new effect on (layered
wind and density, a gust, Dryden turbulence: campaigns/paper_realistic.yaml) against the same
samples and steps without them (campaigns/paper_dispersion_air_start.yaml, the envelope wind).

Both kernels run in this one process, on every core (one XLA device each, as ``marv run``),
compiled first and timed afterwards in alternating rounds (A, B, A, B, …) so that the machine's
drift enters both alike; the figure is the median over rounds of t_on / t_off. Compile times are
reported apart.

``--baseline-tree DIR`` adds the engine of another checkout (e.g. the commit before the
environment: ``git worktree add /tmp/parent <commit>``) on *its* ``campaigns/paper_dispersion.yaml``
with the same overrides, each round in fresh subprocesses (two versions of the package cannot
share a process): the figure t_on / t_baseline then counts everything the new engine added.

    python -m benchmarks.environment_cost [--samples 2048] [--duration 2.0] [--rounds 5]
                                          [--baseline-tree DIR]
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
HERE = Path(__file__).resolve().parent
BEGIN, END = "<!-- environment_cost:begin -->", "<!-- environment_cost:end -->"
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
    ap.add_argument("--baseline-tree", default=None, metavar="DIR")
    ap.add_argument("--worker", default=None, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.baseline_tree:
        return _subprocess_rounds(args)
    ncores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    os.environ.setdefault("XLA_FLAGS", f"--xla_force_host_platform_device_count={ncores}")

    import jax
    import numpy as np

    from marv_jax.engine import kernel
    from marv_jax.engine.problem import Problem
    from marv_jax.scenario import config
    from marv_jax.store import layout

    sets = _sets(args)
    campaigns = CAMPAIGNS if args.worker is None else {args.worker: args.worker}
    kernels, compile_s, inputs = {}, {}, {}
    for name, path in campaigns.items():
        c = layout.resolve(config.load_campaign(ROOT / path, sets))
        plant = Problem(c)
        devs = kernel.select_devices(None)
        kern = kernel.get_kernel(plant, kernel.kernel_batch(c.chunk_size, len(devs)), devs)
        compile_s[name] = kern.compile_s
        chunks = []
        for k in range(layout.n_chunks(c)):
            ids = kernel.pad_ids(layout.chunk_ids(c, k), kern.batch)
            values = plant.sampler.values(ids)
            try:
                leaves = plant.leaves(values, ids)
            except TypeError:  # a baseline tree from before the sample keys
                leaves = plant.leaves(values)
            chunks.append(kern.put(plant, leaves))
        kernels[name], inputs[name] = kern, chunks
        jax.block_until_ready(kern.compiled(chunks[0]))  # warm

    def sweep(name):
        t0 = time.perf_counter()
        for p in inputs[name]:
            jax.block_until_ready(kernels[name].compiled(p))
        return time.perf_counter() - t0

    if args.worker is not None:  # one timed sweep of one campaign file, for _subprocess_rounds
        print(json.dumps({"seconds": sweep(args.worker), "compile_s": compile_s[args.worker]}))
        return 0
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
    _write_section()
    print(f"environment on / off: median {result['ratio_on_over_off']['median']:.3f}× "
          f"(rounds {', '.join(f'{r:.3f}' for r in ratios)}); "
          f"sample-steps/s off {result['sample_steps_per_s']['off']:.3g}, "
          f"on {result['sample_steps_per_s']['on']:.3g}; compile off {compile_s['off']:.1f} s, "
          f"on {compile_s['on']:.1f} s")
    return 0


def results_section() -> str:
    """The RESULTS.md section of the last in-process and baseline-tree runs (their JSON files)."""
    lines = [BEGIN, "", "## What the realistic air costs (`python -m benchmarks.environment_cost`)",
             "", "The sweep kernel of `campaigns/paper_realistic.yaml` (layered wind and density, "
             "a gust, severe Dryden turbulence: every new effect on) against "
             "`campaigns/paper_dispersion_air_start.yaml` (the envelope wind), the same samples "
             "and steps (2048 samples × 3 s from 36 km, the command at 0.2 s), every core a "
             "device, timed in alternating rounds; the ratio is the median of the rounds' "
             "ratios. `--baseline-tree` times the engine of another checkout on its own "
             "`campaigns/paper_dispersion.yaml` (there: the ground-trimmed envelope world), each "
             "run in a fresh process.", ""]
    inproc = HERE / "environment_cost.json"
    if inproc.exists():
        d = json.loads(inproc.read_text())
        r = d["ratio_on_over_off"]
        lines += [f"- {d['date_utc']} UTC, {d['machine']}, {d['rounds']} rounds in one process: "
                  f"on / off **{r['median']:.2f}×** (rounds {r['min']:.2f}–{r['max']:.2f}); "
                  f"{d['sample_steps_per_s']['off']:.3g} against "
                  f"{d['sample_steps_per_s']['on']:.3g} sample-steps/s; compile "
                  f"{d['compile_s']['off']:.1f} s against {d['compile_s']['on']:.1f} s."]
    base = HERE / "environment_cost_baseline.json"
    if base.exists():
        d = json.loads(base.read_text())
        r = d["ratio_over_baseline"]
        lines += [f"- {d['date_utc']} UTC, {d['rounds']} rounds of fresh processes against "
                  f"commit {d.get('baseline_commit', d['baseline_tree'])} (the engine before "
                  "the environment): "
                  f"effects off **{r['off']['median']:.2f}×**, every effect on "
                  f"**{r['on']['median']:.2f}×** (rounds "
                  f"{min(r['on']['rounds']):.2f}–{max(r['on']['rounds']):.2f})."]
    lines += ["", END]
    return "\n".join(lines)


def _sets(args) -> list[str]:
    return [f"sim.duration_s={args.duration}", f"initial.alt_m={args.start_alt}",
            "command.trigger=time", "command.time_s=0.2", f"samples={args.samples}",
            "chunk_size=1024"]


def _write_section() -> None:
    from benchmarks import scale

    scale.write_results_section(results_section(), begin=BEGIN, end=END)


def _subprocess_rounds(args) -> int:
    """Rounds of (baseline tree, off, on), each one sweep in a fresh process."""
    import subprocess

    runs = {"baseline": (Path(args.baseline_tree), "campaigns/paper_dispersion.yaml"),
            "off": (ROOT, CAMPAIGNS["off"]), "on": (ROOT, CAMPAIGNS["on"])}
    times: dict[str, list[float]] = {k: [] for k in runs}
    compile_s: dict[str, list[float]] = {k: [] for k in runs}
    script = Path(__file__).resolve()
    for _ in range(args.rounds):
        for name, (tree, path) in runs.items():
            env = dict(os.environ, PYTHONPATH=str(tree))
            cmd = [sys.executable, str(script), "--worker", str(tree / path), "--samples",
                   str(args.samples), "--duration", str(args.duration), "--start-alt",
                   str(args.start_alt)]
            out = subprocess.run(cmd, env=env, cwd=tree, capture_output=True, text=True)
            if out.returncode:
                raise RuntimeError(f"{name} worker failed:\n{out.stderr[-2000:]}")
            got = json.loads(out.stdout.strip().splitlines()[-1])
            times[name].append(got["seconds"])
            compile_s[name].append(got["compile_s"])
    ratio = {k: [a / b for a, b in zip(times[k], times["baseline"], strict=True)]
             for k in ("off", "on")}
    commit = subprocess.run(["git", "-C", str(args.baseline_tree), "rev-parse", "--short",
                             "HEAD"], capture_output=True, text=True).stdout.strip()
    result = {"samples": args.samples, "steps": int(round(args.duration / 1e-3)),
              "rounds": args.rounds, "baseline_tree": str(args.baseline_tree),
              "baseline_commit": commit,
              "seconds": times, "compile_s": compile_s,
              "ratio_over_baseline": {k: {"median": statistics.median(v), "rounds": v}
                                      for k, v in ratio.items()},
              "date_utc": time.strftime("%Y-%m-%d %H:%M", time.gmtime())}
    out_path = Path(args.out).with_name(Path(args.out).stem + "_baseline.json")
    out_path.write_text(json.dumps(result, indent=2) + "\n")
    _write_section()
    print(f"over the baseline tree: off {statistics.median(ratio['off']):.3f}×, "
          f"on {statistics.median(ratio['on']):.3f}× (median of {args.rounds} rounds; on: "
          f"{', '.join(f'{r:.3f}' for r in ratio['on'])})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
