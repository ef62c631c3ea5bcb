"""Command line: ``marv simulate``, ``marv run``, ``marv report``, ``marv check``, … .

Exit codes: 0 success, 1 a check that failed, 2 bad input (the message names the file and key).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _simulate(args) -> int:
    import jax

    from marv_jax import config, io, report, simulate
    from marv_jax.integrate import history_times
    from marv_jax.metrics import STATUS_NAMES

    sc = config.load_scenario(args.scenario, args.set)
    p = config.to_params(sc)
    k = sc.sim.save_every
    metrics, status, history = jax.jit(lambda p: simulate.run(p, save_every=k))(p)
    t = history_times(p.n_steps, p.dt_s, k)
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


def _parse_tolerance(text: str) -> tuple[float, float]:
    """'99/90' (percent coverage/confidence) → (0.99, 0.90)."""
    from marv_jax.config import ConfigError

    try:
        cov, conf = (float(v) / 100.0 for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"--tolerance: {text!r} is not COVERAGE/CONFIDENCE in percent, "
                          "e.g. 99/90") from None
    if not (0.0 < cov < 1.0 and 0.0 < conf < 1.0):
        raise ConfigError(f"--tolerance: {text!r}: both percentages must be in (0, 100)")
    return cov, conf


def _report(args) -> int:
    from marv_jax import report

    tolerance = ([_parse_tolerance(t) for t in args.tolerance] if args.tolerance
                 else report.DEFAULT_TOLERANCE)
    path = report.write_report(args.results_dir, args.out, tolerance=tolerance)
    print(f"wrote {path} and its plots in {path.parent}")
    return 0


def _check(args) -> int:
    from marv_jax import check

    return check.main(args.results_dir, args.bounds)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="marv", description=__doc__.splitlines()[0])
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="one run from a scenario YAML, with its full history")
    sim.add_argument("scenario", help="scenario YAML file")
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a scalar of the scenario (repeatable)")
    sim.set_defaults(func=_simulate)
    rep = sub.add_parser("report", help="statistics report of a results directory "
                         "(summary.md and plots in RESULTS_DIR/report)")
    rep.add_argument("results_dir", help="results directory written by `marv run`")
    rep.add_argument("--out", default=None, help="report directory (default RESULTS_DIR/report)")
    rep.add_argument("--tolerance", action="append", default=[], metavar="COV/CONF",
                     help="Wilks upper tolerance bound in percent, e.g. 99/90 (repeatable; "
                          "default 95/95 and 99/90)")
    rep.set_defaults(func=_report)
    chk = sub.add_parser("check", help="envelope gate: exit 0 when every bound holds, 1 when "
                         "one fails, 2 on bad input")
    chk.add_argument("results_dir", help="results directory written by `marv run`")
    chk.add_argument("--bounds", default=None, metavar="BOUNDS.yaml",
                     help="bounds file (default: the campaign's `bounds:` from manifest.json)")
    chk.set_defaults(func=_check)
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
