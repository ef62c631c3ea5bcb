"""Command line: ``marv simulate``, ``marv run``, ``marv report``, ``marv check``, … .

Exit codes: 0 success, 1 a check that failed, 2 bad input (the message names the file and key).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def _simulate(args) -> int:
    import jax

    from marv_jax import config, io, report, simulate
    from marv_jax.metrics import STATUS_NAMES

    sc = config.load_scenario(args.scenario, args.set)
    p = config.to_params(sc)
    k = sc.sim.save_every
    metrics, status, history = jax.jit(lambda p: simulate.run(p, save_every=k))(p)
    n = p.n_steps
    t = np.concatenate([np.arange(n // k) * k * p.dt_s, [n * p.dt_s]])
    out = Path(args.out)
    df = io.trajectory_frame(jax.device_get(history), t)
    io.write_parquet(out / "trajectory.parquet", df)
    io.write_yaml(out / "resolved.yaml", config.resolved_dict(sc))
    row = {name: float(v) for name, v in jax.device_get(metrics).items()}
    row["status"] = STATUS_NAMES[int(status)]
    io.write_json(out / "metrics.json", row)
    report.plot_trajectory(df, out / "trajectory.png", title=f"{sc.name}: {row['status']}")
    _print_metrics(row)
    print(f"wrote {out}/trajectory.parquet, resolved.yaml, metrics.json, trajectory.png")
    return 0


def _print_metrics(row: dict) -> None:
    width = max(len(k) for k in row)
    for key, value in row.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {key:<{width}}  {text}")


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="marv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="one run from a scenario YAML, with its full history")
    sim.add_argument("scenario", help="scenario YAML file")
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a scalar of the scenario (repeatable)")
    sim.set_defaults(func=_simulate)
    return parser


def main(argv: list[str] | None = None) -> int:
    from marv_jax.config import ConfigError

    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return args.func(args)
    except ConfigError as exc:
        print(f"marv: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
