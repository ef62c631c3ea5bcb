"""What the default path costs against a baseline tree: the same no-wind campaign, every effect
added since the baseline switched off, side by side in interleaved rounds (issue 30, item 1).

    python -m benchmarks.default_path_cost [--baseline 41db241] [--samples 2000] [--rounds 5]
        [--baseline-file old|new] [--campaign FILE] [--json OUT.json]

The campaign is the baseline's ``campaigns/quickstart.yaml`` without its wind dispersions and
with ``wind.scale: 0`` (no wind, no gust, no turbulence), ``--samples`` samples in chunks of
half of them, no histories. This tree flies the same file with the loop closure of the
baseline's day (``controller.loop_closure: zero_rate``, ``controller.capture: none``); every
other new effect is off by default (no flight computer, no sensors, no hardware terms, no drive
limits, an ideal hand-over). ``--baseline-file new`` gives the baseline this tree's file too (a
baseline that knows the loop-closure keys: a commit after issue 26). Both trees keep the 1 ms
step the file states: this measures the cost of a step, not the step's size. ``--campaign FILE``
gives both trees that file instead (``--samples`` and its chunk size as above, no histories):
the same measurement for any campaign both trees can read, e.g. the main job's world.

Each round runs one ``marv run`` per tree (``python -m marv_jax.cli``, ``PYTHONPATH`` = the
tree, a fresh empty compilation cache folder each, so every process compiles), in the order
baseline, this tree on even rounds and the reverse on odd ones; the manifest's timings give the
compile time and the sweep's samples/s. Reported: per round the ratio this / baseline of
samples/s (> 1: this tree is faster) and of the compile time (< 1: faster), their median, min
and max. The baseline is checked out with ``git worktree`` into a temporary folder (removed
after). Nothing is written to RESULTS.md: the dated table goes there by hand, with the load.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from benchmarks.worktree import checked_out

ROOT = Path(__file__).resolve().parents[1]


def campaign_files(base_tree: Path, work: Path, samples: int) -> tuple[Path, Path]:
    """(baseline's file, this tree's file): the baseline's quickstart without wind."""
    doc = yaml.safe_load((base_tree / "campaigns" / "quickstart.yaml").read_text())
    doc.update(name="default_path", samples=samples, chunk_size=max(1, samples // 2))
    doc["dispersions"] = [d for d in doc["dispersions"] if not d["path"].startswith("wind.")]
    doc["wind"] = {"scale": 0.0}
    doc.pop("outputs", None)
    old = work / "default_path_old.yaml"
    old.write_text(yaml.safe_dump(doc, sort_keys=False))
    doc["controller"] = {**doc["controller"], "loop_closure": "zero_rate", "capture": "none"}
    new = work / "default_path_new.yaml"
    new.write_text(yaml.safe_dump(doc, sort_keys=False))
    return old, new


def given_file(campaign: Path, work: Path, samples: int) -> Path:
    """``campaign`` with ``samples`` samples in chunks of half of them and no histories."""
    doc = yaml.safe_load(Path(campaign).read_text())
    doc.update(samples=samples, chunk_size=max(1, samples // 2))
    doc.pop("outputs", None)
    out = work / "given.yaml"
    out.write_text(yaml.safe_dump(doc, sort_keys=False))
    return out


def one_run(tree: Path, campaign: Path, work: Path, tag: str) -> dict:
    """One ``marv run`` of ``campaign`` by ``tree`` with a fresh cache: its timings."""
    cache = Path(tempfile.mkdtemp(prefix=f"cache_{tag}_", dir=work))
    out = work / f"out_{tag}"
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "marv_jax.cli", "run", str(campaign), "--out",
                        str(out), "--force", "--quiet"], cwd=work, capture_output=True, text=True,
                       env={**os.environ, "PYTHONPATH": str(tree), "MARV_CACHE_DIR": str(cache)})
    wall = time.perf_counter() - t0
    if r.returncode != 0:
        raise RuntimeError(f"{tag}: marv run failed\n{r.stderr[-3000:]}")
    t = json.loads((out / "manifest.json").read_text())["timings"]
    shutil.rmtree(cache, ignore_errors=True)
    return {"wall_s": wall, "compile_s": float(t["compile_s"]), "run_s": float(t["run_s"]),
            "samples_per_s": float(t["samples_per_s"])}


def summarise(rounds: list[dict]) -> dict:
    speed = [r["new"]["samples_per_s"] / r["old"]["samples_per_s"] for r in rounds]
    compile_ = [r["new"]["compile_s"] / r["old"]["compile_s"] for r in rounds]
    stat = {"median": statistics.median, "min": min, "max": max}
    return {"speed_ratio": {k: f(speed) for k, f in stat.items()},
            "compile_ratio": {k: f(compile_) for k, f in stat.items()},
            "per_round_speed": speed, "per_round_compile": compile_}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="41db241")
    ap.add_argument("--samples", type=int, default=2000)
    ap.add_argument("--rounds", type=int, default=5)
    ap.add_argument("--baseline-file", choices=("old", "new"), default="old",
                    help="the baseline's campaign file: the baseline's quickstart without wind "
                         "(old), or this tree's, with the zero-rate closure (new)")
    ap.add_argument("--campaign", help="a campaign file both trees fly (instead of the "
                                       "no-wind quickstart)")
    ap.add_argument("--json")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="marv_dpc_"))
    base_tree = work / "baseline"
    load0 = os.getloadavg()
    rounds = []
    with checked_out(args.baseline, base_tree):
        old, new = campaign_files(base_tree, work, args.samples)
        if args.campaign:
            old = new = given_file(Path(args.campaign).resolve(), work, args.samples)
        for i in range(args.rounds):
            base_file = old if args.baseline_file == "old" else new
            order = (("old", base_tree, base_file), ("new", ROOT, new))
            r = {}
            for tag, tree, camp in order if i % 2 == 0 else order[::-1]:
                r[tag] = one_run(tree, camp, work, tag)
            rounds.append(r)
            print(f"round {i}: baseline {r['old']['samples_per_s']:.1f} samples/s "
                  f"(compile {r['old']['compile_s']:.1f} s), this tree "
                  f"{r['new']['samples_per_s']:.1f} samples/s (compile "
                  f"{r['new']['compile_s']:.1f} s): "
                  f"{r['new']['samples_per_s'] / r['old']['samples_per_s']:.3f}×", flush=True)
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    result = {"baseline": args.baseline, "head": head, "samples": args.samples,
              "campaign": args.campaign or "no-wind quickstart",
              "load_start": load0, "load_end": os.getloadavg(), "rounds": rounds,
              **summarise(rounds)}
    s, c = result["speed_ratio"], result["compile_ratio"]
    print(f"this tree ({head}) / {args.baseline}: samples/s median {s['median']:.3f}× "
          f"(min {s['min']:.3f}, max {s['max']:.3f}); compile time median {c['median']:.3f}× "
          f"(min {c['min']:.3f}, max {c['max']:.3f}); load {load0} → {result['load_end']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1))
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
