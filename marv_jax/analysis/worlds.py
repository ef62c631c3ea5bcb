"""The re-answer's tables (docs/findings.md): the paper campaign in several worlds, each flown by
several controllers on the same samples, compared from their stored results.

Analysis only: it reads results directories (``marv compare`` writes ``ROOT/<world>/<controller>/``)
and never runs the engine. Per world and controller: the runs, the failed runs and P(failure)
with its one-sided 95 % Clopper–Pearson upper bound, the failures by phase (trouble began before
or after the roll command, docs/model.md §10a) and by mode (status × onset cause), and the 99/90
Wilks bound on the overshoot twice — over the healthy runs, and with the failed runs at +∞ (the
figure ``marv check`` gates on).

    python -m marv_jax.analysis.worlds results/worlds [--out docs/figures/worlds]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np
import pandas as pd

from marv_jax.analysis import stats
from marv_jax.store import io, results

CONFIDENCE = 0.95
TOLERANCE = (0.99, 0.90)
OVERSHOOT = "overshoot_pct"


def world_row(runs: pd.DataFrame) -> dict:
    """The statistics of one world × controller (one results directory's rows)."""
    n = len(runs)
    failed = results.failed_mask(runs)
    k = int(failed.sum())
    _, upper = stats.clopper_pearson(k, n, CONFIDENCE)
    phase = runs["onset_phase"].astype(str) if "onset_phase" in runs else pd.Series("?", runs.index)
    cause = runs["onset_cause"].astype(str) if "onset_cause" in runs else pd.Series("?", runs.index)
    status = runs["status"].astype(str)
    modes = (status[failed] + "/" + cause[failed]).value_counts().to_dict()
    healthy = runs.loc[~failed, OVERSHOOT].to_numpy(dtype=float)
    healthy = healthy[np.isfinite(healthy)]
    with_inf = runs[OVERSHOOT].to_numpy(dtype=float).copy()
    with_inf[failed | ~np.isfinite(with_inf)] = np.inf
    b_healthy = stats.upper_tolerance_bound(healthy, *TOLERANCE) if healthy.size else None
    b_all = stats.upper_tolerance_bound(with_inf, *TOLERANCE)
    return {
        "runs": n, "failed": k, "p_failure": k / n, "p_failure_upper95": upper,
        "failed_capture": int((failed & (phase == "capture")).sum()),
        "failed_before_command": int((failed & (phase == "before_command")).sum()),
        "failed_after_command": int((failed & (phase == "after_command")).sum()),
        "failed_no_onset": int((failed & (phase == "none")).sum()),
        "modes": "; ".join(f"{m} {c}" for m, c in sorted(modes.items())) or "–",
        "overshoot_9990_healthy_pct": b_healthy.value if b_healthy else float("nan"),
        "overshoot_9990_failed_inf_pct": b_all.value,
        "overshoot_max_healthy_pct": float(healthy.max()) if healthy.size else float("nan"),
        "rate_limit_time_p99_s": float(np.nanquantile(
            runs.loc[~failed, "rate_limit_time_s"].to_numpy(dtype=float), 0.99))
        if (~failed).any() else float("nan"),
    }


def worlds_table(root: str | Path, worlds: list[str] | None = None) -> pd.DataFrame:
    """One row per (world, controller) found under ``root`` (``root/<world>/<controller>/``)."""
    root = Path(root)
    names = worlds or sorted(p.name for p in root.iterdir() if p.is_dir())
    rows = []
    for w in names:
        for ctrl_dir in sorted((root / w).iterdir()):
            if not (ctrl_dir / "manifest.json").exists():
                continue
            runs = results.load_runs(ctrl_dir)
            rows.append({"world": w, "controller": ctrl_dir.name, **world_row(runs)})
    return pd.DataFrame(rows)


def failure_by_bins(runs: pd.DataFrame, column: str, edges, *, absolute: bool = True
                    ) -> pd.DataFrame:
    """P(failure) of the runs binned by an input (|input| with ``absolute``), with the two-sided
    95 % Clopper–Pearson interval of each bin: columns lo, hi, failed, runs, p, p_low, p_high."""
    x = runs[column].to_numpy(dtype=float)
    x = np.abs(x) if absolute else x
    failed = results.failed_mask(runs)
    rows = []
    for lo, hi in zip(edges[:-1], edges[1:], strict=True):
        inside = (x > lo) & (x <= hi) if lo > edges[0] else (x >= lo) & (x <= hi)
        n, k = int(inside.sum()), int((failed & inside).sum())
        p_lo, p_hi = stats.clopper_pearson(k, n, CONFIDENCE, two_sided=True) if n else (
            float("nan"), float("nan"))
        rows.append({"lo": lo, "hi": hi, "failed": k, "runs": n, "p": k / n if n else np.nan,
                     "p_low": p_lo, "p_high": p_hi})
    return pd.DataFrame(rows)


def _fmt(v) -> str:
    if isinstance(v, float):
        if not np.isfinite(v):
            return "∞" if v > 0 else "n/a"
        return f"{v:.3g}"
    return str(v)


def markdown(table: pd.DataFrame) -> str:
    """The table as GitHub Markdown: P(failure) as p̂ (≤ upper 95 %), overshoot bounds in %."""
    head = ("| world | controller | failed / runs | P(failure) (95 % upper) | capture / before / "
            "after command | modes | 99/90 overshoot % (healthy) | 99/90 with failures at +∞ |")
    lines = [head, "|" + "---|" * 8]
    for r in table.itertuples(index=False):
        lines.append(
            f"| {r.world} | {r.controller} | {r.failed} / {r.runs} | "
            f"{100 * r.p_failure:.2f} % (≤ {100 * r.p_failure_upper95:.2f} %) | "
            f"{r.failed_capture} / {r.failed_before_command} / {r.failed_after_command} | "
            f"{r.modes} | "
            f"{_fmt(r.overshoot_9990_healthy_pct)} | {_fmt(r.overshoot_9990_failed_inf_pct)} |")
    return "\n".join(lines) + "\n"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("root", help="folder of marv compare outputs, one per world")
    ap.add_argument("--out", default=None, help="write worlds.csv and worlds.md here")
    ap.add_argument("--worlds", default=None, help="comma-separated order of the worlds")
    ap.add_argument("--bins", default=None, metavar="WORLD:COLUMN:E0,E1,…",
                    help="also print P(failure) per controller against |COLUMN| of WORLD, "
                         "binned at the edges E0 < E1 < …")
    args = ap.parse_args(argv)
    table = worlds_table(args.root, args.worlds.split(",") if args.worlds else None)
    md = markdown(table)
    print(md)
    if args.out:
        io.write_text(Path(args.out) / "worlds.csv", table.to_csv(index=False))
        io.write_text(Path(args.out) / "worlds.md", md)
    if args.bins:
        world, column, edges = args.bins.split(":")
        edges = [float(e) for e in edges.split(",")]
        lines = [f"| abs({column}) | " + " | ".join(
            d.name for d in sorted((Path(args.root) / world).iterdir())
            if (d / "manifest.json").exists()) + " |"]
        tables = {d.name: failure_by_bins(results.load_runs(d), column, edges)
                  for d in sorted((Path(args.root) / world).iterdir())
                  if (d / "manifest.json").exists()}
        lines.append("|" + "---|" * (len(tables) + 1))
        for i in range(len(edges) - 1):
            cells = [f"{t.p[i] * 100:.0f} % ({t.failed[i]}/{t.runs[i]}; "
                     f"{t.p_low[i] * 100:.0f}–{t.p_high[i] * 100:.0f} %)" for t in tables.values()]
            lines.append(f"| {edges[i]:g}–{edges[i + 1]:g} | " + " | ".join(cells) + " |")
        bins_md = "\n".join(lines) + "\n"
        print(bins_md)
        if args.out:
            io.write_text(Path(args.out) / f"{world}_by_{column}.md", bins_md)
    return 0


if __name__ == "__main__":
    sys.exit(main())
