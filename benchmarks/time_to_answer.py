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

from benchmarks.worktree import checked_out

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


def measure(tree: Path, label: str, work: Path, main_samples: int, quick: bool,
            camp: Path | None = None, report_args: tuple = ("--dgsm", "64"),
            main_warm: bool = False, main_only: bool = False, extra_sets: tuple = ()) -> dict:
    """One tree's times. ``camp``: the campaign folder (default this tree's); ``report_args``:
    the main job's ``marv report`` flags; ``main_warm``: the main job a second time on the same
    cache (``--force``), its times under ``main_warm_*``; ``main_only``: skip the command line
    and the quickstart; ``extra_sets``: ``--set`` overrides of the main job's ``marv run``."""
    cache = work / f"cache_{label}"
    env = {"MARV_CACHE_DIR": str(cache)}
    camp = ROOT / "campaigns" if camp is None else camp
    out: dict = {"tree": label}
    if main_only:
        return _main_job(tree, label, work, env, camp, main_samples, report_args, main_warm, out,
                         extra_sets)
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
    return _main_job(tree, label, work, env, camp, main_samples, report_args, main_warm, out)


def _main_job(tree, label, work, env, camp, main_samples, report_args, main_warm, out,
              extra_sets=()) -> dict:
    main = work / f"main_{label}"
    sets = ["--set", f"samples={main_samples}"]
    for s in extra_sets:
        sets += ["--set", s]
    for prefix in ("main", "main_warm") if main_warm else ("main",):
        t_run, rc, err = _run(tree, ["run", str(camp / "paper_dispersion.yaml"), "--out",
                                     str(main), "--quiet", "--force", *sets], env, work)
        assert rc == 0, err
        t_rep, rc, err = _run(tree, ["report", str(main), *report_args], env, work)
        assert rc == 0, err
        t_chk, rc, err = _run(tree, ["check", str(main), "--bounds",
                                     str(camp / "bounds" / "paper.yaml")], env, work)
        out.update({f"{prefix}_run_s": t_run, f"{prefix}_report_s": t_rep,
                    f"{prefix}_check_s": t_chk, f"{prefix}_check_rc": rc,
                    f"{prefix}_total_s": t_run + t_rep + t_chk,
                    f"{prefix}_timings": json.loads((main / "manifest.json").read_text())
                    .get("timings"), f"{prefix}_stats": _stats(main)})
    out["main_samples"] = main_samples
    return out


def _fmt(x) -> str:
    return f"{x:.1f}" if isinstance(x, float) else str(x)


def table(base: dict, new: dict, quick: bool, report: str = "--dgsm 64") -> str:
    main_only = "help_s" not in new
    rows = [] if main_only else [
        ("`marv --help`", "help_s"), ("validation error (exit 2)", "validation_error_s"),
        ("quickstart, cold (empty cache)", "quickstart_cold_s"),
        ("quickstart, warm (second run)", "quickstart_warm_s")]
    if not quick:
        for prefix, phase in (("main", "cold"), ("main_warm", "warm")):
            if f"{prefix}_run_s" not in new:
                continue
            rows += [(f"main job ({phase}): `marv run`", f"{prefix}_run_s"),
                     (f"main job ({phase}): `{' '.join(['marv report', *report.split()])}`",
                      f"{prefix}_report_s"),
                     (f"main job ({phase}): `marv check`", f"{prefix}_check_s"),
                     (f"main job ({phase}), end to end", f"{prefix}_total_s")]
    lines = ["| what (wall s, interpreter start included) | before | after | speed-up |",
             "|---|---|---|---|"]
    for name, key in rows:
        b, n = base[key], new[key]
        lines.append(f"| {name} | {b:.1f} | {n:.1f} | {b / n:.2f}× |")
    for label, d in (("before", base), ("after", new)) if not main_only else ():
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
    ap.add_argument("--campaigns", choices=("self", "baseline", "own", "both"), default="self",
                    help="whose campaign files both trees run: this tree's, the baseline's "
                         "(like for like on its main job), each tree its own (as shipped), or "
                         "both: the baseline once, this tree as shipped and like for like")
    ap.add_argument("--after-sets", default="",
                    help="--set overrides of this tree's main job when it runs the baseline's "
                         "campaign (e.g. 'sim.dt_s=0.002': the step marv converge chose)")
    ap.add_argument("--report-args", default="--dgsm 64",
                    help="the main job's report flags ('' = the README's command 1)")
    ap.add_argument("--baseline-report-args", default=None,
                    help="the baseline's report flags when its README's command differs "
                         "(default: --report-args)")
    ap.add_argument("--main-warm", action="store_true",
                    help="the main job a second time on the same cache (warm)")
    ap.add_argument("--main-only", action="store_true", help="skip the command line, quickstart")
    ap.add_argument("--json", help="write the raw times here (with --no-write too)")
    args = ap.parse_args(argv)
    work = Path(tempfile.mkdtemp(prefix="marv_tta_"))
    base_tree = work / "baseline"
    t0 = time.time()
    load0 = os.getloadavg()
    camps = {"self": (None, None), "baseline": (base_tree / "campaigns",) * 2,
             "own": (base_tree / "campaigns", None),
             "both": (base_tree / "campaigns", None)}[args.campaigns]
    opts = {"report_args": tuple(args.report_args.split()), "main_warm": args.main_warm,
            "main_only": args.main_only}
    base_opts = dict(opts)
    if args.baseline_report_args is not None:
        base_opts["report_args"] = tuple(args.baseline_report_args.split())
    with checked_out(args.baseline, base_tree):
        base = measure(base_tree, "before", work, args.main_samples, args.quick, camps[0],
                       **base_opts)
        new = measure(ROOT, "after", work, args.main_samples, args.quick, camps[1], **opts)
        like = None
        if args.campaigns == "both":
            like_opts = {**base_opts, "extra_sets": tuple(args.after_sets.split())}
            like = measure(ROOT, "after_like", work, args.main_samples, args.quick,
                           base_tree / "campaigns", **like_opts)
    load1 = os.getloadavg()
    head = subprocess.run(["git", "-C", str(ROOT), "rev-parse", "--short", "HEAD"],
                          capture_output=True, text=True).stdout.strip()
    text = (f"{MARK}\n## Time to an answer (`python -m benchmarks.time_to_answer`, issue 16)\n\n"
            f"{dt.date.today().isoformat()}, {platform.processor() or platform.machine()}, "
            f"{os.cpu_count()} cores, in {time.time() - t0:.0f} s; load average at start "
            f"{[round(x, 2) for x in load0]}, at end {[round(x, 2) for x in load1]}. "
            f"*Before*: {args.baseline}; *after*: this tree ({head} + working tree). Campaign "
            f"files: {args.campaigns}; a fresh cache folder for each tree. Main job: "
            f"{args.main_samples} samples.\n\n"
            f"{table(base, new, args.quick, args.report_args)}\n"
            + ("" if like is None else
               f"\nLike for like (this tree on the baseline's campaign files, its report "
               f"flags, and `{args.after_sets}`):\n\n"
               f"{table(base, like, args.quick, args.baseline_report_args or args.report_args)}\n")
            + f"{MARK}\n")
    print(text)
    raw = {"before": base, "after": new, "after_like": like}
    (work / "raw.json").write_text(json.dumps(raw, indent=1, default=str))
    if args.json:
        Path(args.json).write_text(json.dumps({**raw, "args": vars(args)}, indent=1, default=str))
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
            json.dumps(raw, indent=1, default=str))
    shutil.rmtree(work, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
