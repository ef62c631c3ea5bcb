"""Issue 6: cost linear in samples and in steps, and the memory of a 10⁶-sample campaign.

    python -m benchmarks.scale [--quick] [--no-write]

Runs ``marv run`` (the command line, in a fresh process per point, every core a JAX device as
by default) on the benchmark scenario of ``benchmarks/scenario.py`` with the campaign's
histories on (the first 100 samples re-run with their history)
and records, per point, the child's wall time, its peak RSS (``os.wait4``'s ru_maxrss of that
process alone), the manifest's compile and sweep times, and the number of rows written (read
from the Parquet footers). Two sweeps:

* samples N = 10⁴, 10⁵, 10⁶ at a fixed 20 RK4 steps (the memory of a million-row campaign; the
  metrics-only kernel holds one chunk of carries at a time, whatever the duration);
* steps S = 250, 500, 1000 at N = 10⁴ (the cost per step).

A point is linear when its sweep time per sample-step matches the others'. Writes
``benchmarks/scale.json`` and a section of ``benchmarks/RESULTS.md`` (between the markers
below, so that ``benchmarks.throughput`` keeps it). ``--quick``: N = 10⁴ and 10⁵, S = 250 and
500.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent
BEGIN, END = "<!-- scale:begin -->", "<!-- scale:end -->"
SAMPLE_SWEEP = ((10_000, 20), (100_000, 20), (1_000_000, 20))
STEP_SWEEP = ((10_000, 250), (10_000, 500), (10_000, 1000))
CHUNK = 1024
HISTORIES = {"first": 100, "worst": 0}  # 100 distinct samples (in these short windows
# every run is unfinished, so "worst" would tie with "first")
FULL_STEPS = 10_000  # the 10⁶-sample × 10 s campaign, extrapolated from the sweeps


def campaign_yaml(samples: int, steps: int, path: Path) -> None:
    """The benchmark scenario as a campaign file with ``samples`` samples of ``steps`` steps."""
    from benchmarks import scenario
    from marv_jax.scenario import config

    data, _ = config.read_yaml(scenario.SCENARIO_YAML)
    data = config.apply_overrides(
        data, list(scenario.OVERRIDES) + [f"sim.duration_s={steps * scenario.DT!r}"])
    data.update(name=f"scale_{samples}x{steps}", description="benchmarks/scale.py",
                seed=scenario.SEED, samples=samples, sampler="mc", chunk_size=CHUNK,
                precision="float64", dispersions=scenario.DISPERSIONS)
    data.setdefault("outputs", {})["histories"] = dict(HISTORIES)
    path.write_text(yaml.safe_dump(data, sort_keys=False))


def parquet_rows(runs: Path) -> int:
    import pyarrow.parquet as pq

    return sum(pq.ParquetFile(p).metadata.num_rows for p in sorted(runs.glob("*.parquet")))


def point(samples: int, steps: int, tmp: Path) -> dict:
    """One ``marv run`` in its own process → wall, peak RSS, manifest timings, rows."""
    yml = tmp / f"scale_{samples}x{steps}.yaml"
    out = tmp / f"out_{samples}x{steps}"
    campaign_yaml(samples, steps, yml)
    cmd = [sys.executable, "-m", "marv_jax.cli", "run", str(yml), "--out", str(out), "--quiet"]
    t0 = time.perf_counter()
    proc = subprocess.Popen(cmd, cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.STDOUT)
    _, status, usage = os.wait4(proc.pid, 0)
    wall = time.perf_counter() - t0
    log = proc.stdout.read().decode(errors="replace") if proc.stdout else ""
    if os.waitstatus_to_exitcode(status) != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed:\n{log}")
    manifest = json.loads((out / "manifest.json").read_text())
    timings = manifest.get("timings", {})
    rows = parquet_rows(out / "runs")
    hist = out / "histories.parquet"
    n_hist = 0
    if hist.exists():
        import pyarrow.parquet as pq

        n_hist = len(set(pq.read_table(hist, columns=["sample_id"]).column(0).to_pylist()))
    run_s = float(timings.get("run_s") or float("nan"))
    r = {"samples": samples, "steps": steps, "wall_s": round(wall, 2),
         "compile_s": timings.get("compile_s"), "run_s": run_s,
         "histories_s": timings.get("histories_s"), "rows": rows, "histories": n_hist,
         "peak_rss_mb": round(usage.ru_maxrss / 1024.0, 1),
         "sample_steps_per_s": samples * steps / run_s,
         "us_per_sample_step": run_s / (samples * steps) * 1e6,
         "devices": len(manifest.get("devices", [])) or None,
         "load_average": list(os.getloadavg())}
    print(json.dumps(r), flush=True)
    return r


def markdown(rows: list[dict], machine: str) -> str:
    lines = [BEGIN, "## Scaling and memory (`python -m benchmarks.scale`)", "",
             f"{machine}. Each row is one `marv run` of the benchmark scenario in a fresh "
             "process (every core a JAX device, chunks of "
             f"{CHUNK}, the first {HISTORIES['first']} samples re-run with their histories "
             "after the sweep). `sweep s` is the manifest's run "
             "time (sampling, kernels, Parquet writing; not the compile or the histories); "
             "peak RSS is the child process's own.", "",
             "| samples | steps | rows written | histories | compile s | sweep s | "
             "µs per sample-step | histories s | wall s | peak RSS MB |",
             "|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        lines.append(f"| {r['samples']:,} | {r['steps']} | {r['rows']:,} | {r['histories']} | "
                     f"{r['compile_s']} | {r['run_s']:.1f} | {r['us_per_sample_step']:.3f} | "
                     f"{r['histories_s']} | {r['wall_s']:.1f} | {r['peak_rss_mb']:.0f} |")
    big = max(rows, key=lambda r: r["samples"])
    by_steps = [r for r in rows if r["samples"] == 10_000 and r["steps"] >= 250]
    if by_steps:
        per = max(by_steps, key=lambda r: r["steps"])["us_per_sample_step"]
        hours = FULL_STEPS * 1_000_000 * per * 1e-6 / 3600
        lines += ["", f"A 10⁶-sample × 10 s campaign ({FULL_STEPS:,} steps) at the "
                  f"{max(r['steps'] for r in by_steps)}-step rate ({per:.3f} µs per "
                  f"sample-step) would take ≈ {hours:.1f} h on this machine; its memory is "
                  f"that of the {big['samples']:,}-sample row ({big['peak_rss_mb']:.0f} MB "
                  "peak): the metrics-only kernel carries one chunk of states whatever the "
                  "duration, rows stream to Parquet chunk by chunk; what grows with the "
                  "samples is the run table that the history selection reads back "
                  "(compare the rows above)."]
    lines.append(END)
    return "\n".join(lines)


def write_results_section(text: str, path: Path = HERE / "RESULTS.md", begin: str = BEGIN,
                          end: str = END) -> None:
    """Put ``text`` (which starts with ``begin`` and ends with ``end``) in RESULTS.md, in place
    of the section between those markers, or at the end."""
    old = path.read_text() if path.exists() else ""
    if begin in old and end in old:
        new = old[:old.index(begin)] + text + old[old.index(end) + len(end):]
    else:
        new = old.rstrip() + "\n\n" + text + "\n"
    path.write_text(new)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.scale", description=__doc__)
    ap.add_argument("--quick", action="store_true")
    ap.add_argument("--no-write", action="store_true", help="print only")
    args = ap.parse_args(argv)
    sweeps = list(SAMPLE_SWEEP) + list(STEP_SWEEP)
    if args.quick:
        sweeps = [(n, s) for n, s in sweeps if n <= 100_000 and s <= 500]
    from benchmarks.throughput import machine

    m = machine()
    desc = (f"Machine: {m.get('Model name', '?')}, {m.get('cores')} cores; load average "
            f"at start {list(os.getloadavg())}")
    rows = []
    with tempfile.TemporaryDirectory(prefix="marv-scale-") as tmp:
        for n, s in sweeps:
            rows.append(point(n, s, Path(tmp)))
    text = markdown(rows, desc)
    print(text)
    if not args.no_write:
        (HERE / "scale.json").write_text(json.dumps({"machine": m, "rows": rows}, indent=1))
        write_results_section(text)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
