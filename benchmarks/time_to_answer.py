"""What the user waits for, this tree against the commit before issue 16, in one sitting.

    python -m benchmarks.time_to_answer [--baseline 9efdbc7] [--main-samples 10000] [--quick]

Both trees run the *same campaign files* (this tree's ``campaigns/``) through their own
``python -m marv_jax.cli`` (``PYTHONPATH`` = the tree), one after the other on the same
machine, each with a fresh, empty compilation cache folder (``MARV_CACHE_DIR``; the baseline
ignores it and has no cache):

* ``marv --help`` and a validation error (a key given twice is refused at the YAML boundary);
* the quickstart cold (first run, empty cache) and warm (the same command again);
* the main job end to end — ``marv run campaigns/paper_dispersion.yaml`` + ``marv report
  --dgsm 64`` + ``marv check --bounds campaigns/bounds/paper.yaml`` — cold, with
  ``--main-samples`` samples (10 000 is the README's job);
* the statistics of both main-job stores: failed runs and the 99/90 upper bound of the
  overshoot (healthy runs, and with failures at +∞).

The baseline is checked out with ``git worktree`` into a temporary folder (removed after).
A section between ``<!-- time_to_answer -->`` markers in ``benchmarks/RESULTS.md`` is replaced
(``--no-write`` prints only). Wall times include the interpreter start: what the user waits for.
"""

from __future__ import annotations

import argparse
import datetime as dt
import json
import os
import platform
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MARK = "<!-- time_to_answer -->"


def _run(tree: Path, args: list[str], env: dict, cwd: Path) -> tuple[float, int, str]:
    t0 = time.perf_counter()
    r = subprocess.run([sys.executable, "-m", "marv_jax.cli", *args], cwd=cwd,
                       env={**os.environ, "PYTHONPATH": str(tree), **env},
                       capture_output=True, text=True)
    return time.perf_counter() - t0, r.returncode, r.stderr[-3000:]


def _stats(store: Path) -> dict:
    import numpy as np
    import pandas as pd

    from marv_jax.analysis import stats

    rows = pd.read_parquet(store / "runs")
    failed = rows["status"].astype(str) != "ok"
    ov = rows["overshoot_pct"].to_numpy(dtype=float)
    healthy = ov[~failed.to_numpy() & np.isfinite(ov)]
    worst = np.where(failed.to_numpy() | ~np.isfinite(ov), np.inf, ov)
    return {"n": int(len(rows)), "failed": int(failed.sum()),
            "q99_90_healthy": float(stats.quantile_upper_bound(healthy, 0.99, 0.90).value),
            "q99_90_all": float(stats.quantile_upper_bound(worst, 0.99, 0.90).value)}


def measure(tree: Path, label: str, work: Path, main_samples: int, quick: bool) -> dict:
    cache = work / f"cache_{label}"
    env = {"MARV_CACHE_DIR": str(cache)}
    camp = ROOT / "campaigns"
    out: dict = {"tree": label}
    bad = work / "bad.yaml"
    text = (camp / "quickstart.yaml").read_text()
    bad.write_text(text + "\nseed: 1\n")  # a key given twice
    out["help_s"], _, _ = _run(tree, ["--help"], env, work)
    out["validation_error_s"], rc, _ = _run(tree, ["run", str(bad), "--out", str(work / "x")],
                                            env, work)
    out["validation_rc"] = rc
    qs = work / f"qs_{label}"
    for phase in ("cold", "warm"):
        t, rc, err = _run(tree, ["run", str(camp / "quickstart.yaml"), "--out", str(qs),
                                 "--force", "--quiet"], env, work)
        assert rc == 0, err
        timings = json.loads((qs / "manifest.json").read_text()).get("timings", {})
        out[f"quickstart_{phase}_s"] = t
        out[f"quickstart_{phase}_timings"] = timings
    if quick:
        return out
    main = work / f"main_{label}"
    sets = ["--set", f"samples={main_samples}"]
    t_run, rc, err = _run(tree, ["run", str(camp / "paper_dispersion.yaml"), "--out", str(main),
                                 "--quiet", *sets], env, work)
    assert rc == 0, err
    t_rep, rc, err = _run(tree, ["report", str(main), "--dgsm", "64"], env, work)
    assert rc == 0, err
    t_chk, rc, err = _run(tree, ["check", str(main), "--bounds",
                                 str(camp / "bounds" / "paper.yaml")], env, work)
    out.update(main_run_s=t_run, main_report_s=t_rep, main_check_s=t_chk, main_check_rc=rc,
               main_total_s=t_run + t_rep + t_chk, main_samples=main_samples,
               main_timings=json.loads((main / "manifest.json").read_text()).get("timings"),
               main_stats=_stats(main))
    return out


def _fmt(x) -> str:
    return f"{x:.1f}" if isinstance(x, float) else str(x)


def table(base: dict, new: dict, quick: bool) -> str:
    rows = [("`marv --help`", "help_s"), ("validation error (exit 2)", "validation_error_s"),
            ("quickstart, cold (empty cache)", "quickstart_cold_s"),
            ("quickstart, warm (second run)", "quickstart_warm_s")]
    if not quick:
        rows += [("main job: `marv run`", "main_run_s"), ("main job: `marv report --dgsm 64`",
                                                         "main_report_s"),
                 ("main job: `marv check`", "main_check_s"), ("main job, end to end",
                                                              "main_total_s")]
    lines = ["| what (wall s, interpreter start included) | before | after | speed-up |",
             "|---|---|---|---|"]
    for name, key in rows:
        b, n = base[key], new[key]
        lines.append(f"| {name} | {b:.1f} | {n:.1f} | {b / n:.2f}× |")
    for label, d in (("before", base), ("after", new)):
        for phase in ("cold", "warm"):
            t = d[f"quickstart_{phase}_timings"]
            lines.append("")
            lines.append(f"- quickstart {phase}, {label}: compile {_fmt(t.get('compile_s'))} s, "
                         f"sweep {_fmt(t.get('run_s'))} s, histories {_fmt(t.get('histories_s'))}"
                         f" s, cache {t.get('cache', 'n/a')}")
    if not quick:
        lines += ["", "| main-job statistics | before | after |", "|---|---|---|"]
        for key in ("n", "failed", "q99_90_healthy", "q99_90_all"):
            b, n = base["main_stats"][key], new["main_stats"][key]
            lines.append(f"| {key} | {_fmt(b) if not isinstance(b, float) else f'{b:.6g}'} | "
                         f"{_fmt(n) if not isinstance(n, float) else f'{n:.6g}'} |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--baseline", default="9efdbc7", help="commit before issue 16")
    ap.add_argument("--main-samples", type=int, default=10_000)
    ap.add_argument("--quick", action="store_true", help="the command line and quickstart only")
    ap.add_argument("--no-write", action="store_true")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="marv_tta_"))
    base_tree = work / "baseline"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(base_tree),
                    args.baseline], check=True, capture_output=True)
    t0 = time.time()
    load0 = os.getloadavg()
    try:
        base = measure(base_tree, "before", work, args.main_samples, args.quick)
        new = measure(ROOT, "after", work, args.main_samples, args.quick)
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(base_tree)],
                       capture_output=True)
    load1 = os.getloadavg()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    text = (f"{MARK}\n## Time to an answer (`python -m benchmarks.time_to_answer`, issue 16)\n\n"
            f"{dt.date.today().isoformat()}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, in {time.time() - t0:.0f} s; load average at start "
            f"{[round(x, 2) for x in load0]}, at end {[round(x, 2) for x in load1]}. "
            f"*Before*: {args.baseline}; *after*: this tree ({head} + working tree). The same "
            f"campaign files; a fresh cache folder for each tree. Main job: "
            f"{args.main_samples} samples.\n\n{table(base, new, args.quick)}\n{MARK}\n")
    print(text)
    (work / "raw.json").write_text(json.dumps({"before": base, "after": new}, indent=1))
    if not args.no_write:
        path = ROOT / "benchmarks" / "RESULTS.md"
        old = path.read_text()
        if MARK in old:
            a = old.index(MARK)
            b = old.index(MARK, a + len(MARK)) + len(MARK) + 1
            new_text = old[:a] + text + old[b:]
        else:
            new_text = old.rstrip() + "\n\n" + text
        path.write_text(new_text)
        (ROOT / "benchmarks" / "time_to_answer.json").write_text(
            json.dumps({"before": base, "after": new}, indent=1, default=str))
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
