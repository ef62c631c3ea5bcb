"""Named scenario variants (a scenario file's ``cases:``) run one by one with full histories.

This is how the paper's cases are reproduced (``campaigns/paper_*.yaml``): each case is one
deterministic run; the controller keeps the base scenario's nominal model. One jitted function
serves every case whose static structure is the same (only leaves differ: no recompile).

``python -m marv_jax.cases FILE... [--controllers tlc,pd] [--out DIR]`` prints the metrics table
(Markdown) that the README shows.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import jax
import pandas as pd

from marv_jax import config, simulate
from marv_jax.integrate import history_times
from marv_jax.metrics import STATUS_NAMES

_run = jax.jit(simulate.run, static_argnames=("save_every", "dtype"))

TABLE_COLUMNS = ("overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s",
                 "steady_state_error_deg", "peak_mass_offset_m", "peak_mass_rate_mps",
                 "saturation_time_s", "rate_limit_time_s", "command_time_s")


def run_scenario(sc, nominal=None, save_every: int | None = None):
    """One run of a validated scenario → (metrics row dict, trajectory DataFrame)."""
    from marv_jax import io

    k = sc.sim.save_every if save_every is None else save_every
    p = config.to_params(sc, nominal=nominal)
    metrics, status, history = _run(p, save_every=k)
    row = {name: float(v) for name, v in jax.device_get(metrics).items()}
    row["status"] = STATUS_NAMES[int(status)]
    df = io.trajectory_frame(jax.device_get(history), history_times(p.n_steps, p.dt_s, k))
    return row, df


def run_cases(path, overrides=None, controllers=None):
    """Every case of ``path`` (and for each controller kind in ``controllers``, if given) →
    (metrics DataFrame, {label: trajectory DataFrame})."""
    rows, trajectories = [], {}
    for ctrl in controllers or [None]:
        extra = [f"controller.kind={ctrl}"] if ctrl else []
        for name, sc, nominal in config.load_cases(path, list(overrides or []) + extra):
            row, df = run_scenario(sc, nominal)
            label = name if ctrl is None else f"{name}/{ctrl}"
            rows.append({"file": Path(path).stem, "case": name,
                         "controller": sc.controller.kind, **row})
            trajectories[label] = df
    return pd.DataFrame(rows), trajectories


def markdown_table(df: pd.DataFrame) -> str:
    cols = ["file", "case", "controller", "status", *TABLE_COLUMNS]
    head = "| " + " | ".join(cols) + " |"
    sep = "|" + "---|" * len(cols)
    lines = [head, sep]
    for _, r in df[cols].iterrows():
        cells = []
        for c in cols:
            v = r[c]
            cells.append(f"{v:.4g}" if isinstance(v, float) else str(v))
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m marv_jax.cases", description=__doc__)
    ap.add_argument("files", nargs="+")
    ap.add_argument("--controllers", default="", help="e.g. tlc,pd (default: as in each file)")
    ap.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    ap.add_argument("--out", help="write cases.csv and overlay plots here")
    args = ap.parse_args(argv)
    ctrls = [c for c in args.controllers.split(",") if c] or None
    frames = []
    for f in args.files:
        df, trajs = run_cases(f, args.set, ctrls)
        frames.append(df)
        if args.out:
            from marv_jax import io, report

            out = Path(args.out) / Path(f).stem
            io.write_text(out / "cases.csv", df.to_csv(index=False))
            report.plot_case_overlay(trajs, out / "overlay.png", title=Path(f).stem,
                                     roll_final_deg=None)
    print(markdown_table(pd.concat(frames, ignore_index=True)))
    return 0


if __name__ == "__main__":
    sys.exit(main())
