"""Command line: ``marv simulate``, ``marv run``, ``marv report``, ``marv check``, … .

Exit codes: 0 success, 1 a check that failed, 2 bad input (the message names the file and key).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def _simulate(args) -> int:
    """``marv simulate SCENARIO``: one run with its history. The file is validated before JAX
    is imported (a typo answers in ≈ 0.2 s, like ``marv run``)."""
    from marv_jax.scenario import config

    if getattr(args, "sample", None) is not None:
        return _simulate_sample(args)
    if config.is_campaign_file(args.scenario):
        raise config.ConfigError(f"{args.scenario}: a campaign file: run it with `marv run`, or "
                                 "re-run one of its samples with `marv simulate FILE --sample ID`")
    if config.has_cases(args.scenario):
        return _simulate_cases(args)
    sc = config.load_scenario(args.scenario, args.set)
    from marv_jax.analysis import run_plots
    from marv_jax.engine.problem import fly_scenario  # validated: JAX starts here
    from marv_jax.store import io

    row, df = fly_scenario(sc)
    out = Path(args.out)
    io.write_parquet(out / "trajectory.parquet", df)
    io.write_yaml(out / "resolved.yaml", config.resolved_dict(sc))
    io.write_json(out / "metrics.json", row)
    run_plots.plot_trajectory(df, out / "trajectory.png", title=f"{sc.name}: {row['status']}")
    _print_metrics(row)
    print(f"wrote {out}/trajectory.parquet, resolved.yaml, metrics.json, trajectory.png")
    return 0


def _simulate_cases(args) -> int:
    """A scenario file with ``cases:``: every case into ``OUT/<case>/`` (the files of a single
    run, its resolved.yaml reproducing it), plus ``OUT/cases.csv`` and ``OUT/overlay.png``."""
    from marv_jax.scenario import config

    loaded = config.load_cases(args.scenario, args.set)  # validated before JAX starts
    import pandas as pd

    from marv_jax.analysis import run_plots
    from marv_jax.engine.problem import fly_scenario
    from marv_jax.store import io

    out = Path(args.out)
    rows, trajectories = [], {}
    for name, sc, nominal in loaded:
        row, df = fly_scenario(sc, nominal)
        case_dir = out / name
        io.write_parquet(case_dir / "trajectory.parquet", df)
        resolved = config.resolved_dict(nominal)
        resolved["cases"] = [{"name": name, "set": config.case_difference(nominal, sc)}]
        io.write_yaml(case_dir / "resolved.yaml", resolved)
        io.write_json(case_dir / "metrics.json", row)
        run_plots.plot_trajectory(df, case_dir / "trajectory.png", title=f"{name}: {row['status']}")
        rows.append({"case": name, **row})
        trajectories[name] = df
        print(f"{name}: {row['status']}, overshoot {row['overshoot_pct']:.4g} %, "
              f"settling {row['settling_time_s']:.4g} s")
    io.write_text(out / "cases.csv", pd.DataFrame(rows).to_csv(index=False))
    run_plots.plot_case_overlay(trajectories, out / "overlay.png", title=Path(args.scenario).stem)
    print(f"wrote {len(rows)} cases, cases.csv and overlay.png in {out}")
    return 0


def _simulate_sample(args) -> int:
    """``marv simulate CAMPAIGN.yaml --sample ID``: one sample re-run with its full history
    (through the campaign's batched kernel, so its metrics equal the sample's row bitwise)."""
    from marv_jax.scenario import config
    from marv_jax.store import io, layout

    c = config.load_campaign(args.scenario, args.set)  # validated before JAX starts
    if not 0 <= args.sample < c.samples:
        raise config.ConfigError(f"--sample: {args.sample} is not a sample id of '{c.name}' "
                                 f"(0 … {c.samples - 1})")
    out = Path(args.out)
    if why := io.writable_dir_problem(out):
        raise config.ConfigError(f"{out}: output directory not writable: {why}")
    from marv_jax.analysis import run_plots
    from marv_jax.engine import problem

    row, df = problem.rerun_sample(c, args.sample)
    io.write_parquet(out / "trajectory.parquet", df,
                     metadata={layout.HASH_KEY: layout.config_hash(c),
                               "sample_id": str(args.sample)})
    io.write_yaml(out / "resolved.yaml", layout.resolved_campaign(c))
    io.write_json(out / "metrics.json", {**row, layout.HASH_KEY: layout.config_hash(c),
                                         "chunk_size": layout.resolve(c).chunk_size})
    (out / layout.STALE_NOTE).unlink(missing_ok=True)  # made now: not stale (layout.mark_stale)
    run_plots.plot_trajectory(df, out / "trajectory.png",
                           title=f"{c.name} sample {args.sample}: {row['status']}")
    _print_metrics(row)
    print(f"wrote {out}/trajectory.parquet, resolved.yaml, metrics.json, trajectory.png")
    return 0


def _run(args) -> int:
    from marv_jax.scenario import config

    overrides = config.run_overrides(args.set, args.samples, args.chunk_size)
    c = config.load_campaign(args.campaign, overrides)  # validated before JAX starts
    for line in config.campaign_warning_lines(c, args.campaign, overrides):
        print(f"marv: warning: {line}", file=sys.stderr)
    from marv_jax.store import layout

    shard = layout.parse_shard(args.shard) if args.shard else None
    out = Path(args.out) if args.out else Path("results") / c.name
    from marv_jax.engine import campaign
    if args.scheduler is not None or args.dask_workers is not None:
        return _run_dask(args, c, out, shard, overrides)
    result = campaign.run_campaign(c, out, shard=shard, force=args.force, quiet=args.quiet,
                                   devices=args.devices, overrides=overrides,
                                   source=args.campaign)
    t = result.timings
    rate = f", {t['samples_per_s']:.1f} samples/s" if t.get("samples_per_s") else ""
    print(f"{c.name}: {result.status}: {len(result.chunks_done)}/{result.chunks_total} chunks "
          f"in {out} (ran {result.chunks_run} chunk(s), {result.samples_run} samples{rate}; "
          f"compile {t['compile_s']:.1f} s)")
    if result.interrupted:
        print("marv: interrupted: finished chunks are kept; run the same command again to "
              "resume", file=sys.stderr)
        return 130
    _warn_common_failure(out)
    return 0


def _warn_common_failure(out: Path) -> None:
    """Warn when every run of the folder ended with the same failure (usually a wrong input)."""
    from marv_jax.store import results

    try:
        runs = results.load_runs(out)
    except results.ResultsError:  # no rows here (a shard without chunks): nothing to say
        return
    if status := results.common_failure(runs):
        print(f"marv: warning: all {len(runs)} runs in {out} ended '{status}': check the inputs "
              "(a unit? angles are degrees in YAML) before reading the statistics",
              file=sys.stderr)


def _run_dask(args, c, out: Path, shard, overrides=None) -> int:
    """``marv run --scheduler ADDRESS | --dask-workers N``: the chunks as Dask tasks
    (marv_jax.engine.cluster; dask is imported only here)."""
    from marv_jax.engine import cluster
    from marv_jax.scenario.config import ConfigError

    if args.scheduler is not None and args.dask_workers is not None:
        raise ConfigError("--scheduler and --dask-workers: give one of them")
    try:
        result = cluster.run_campaign_dask(
            c, out, scheduler=args.scheduler, workers=args.dask_workers, shard=shard,
            force=args.force, quiet=args.quiet, devices=args.devices,
            retries=args.retries, timeout_s=args.scheduler_timeout, overrides=overrides,
            source=args.campaign)
    except cluster.ClusterError as exc:
        print(f"marv: error: {exc}", file=sys.stderr)
        return 1
    cluster.print_summary(c, out, result)
    if result.interrupted:
        print("marv: interrupted: finished chunks are kept; run the same command again to "
              "resume", file=sys.stderr)
        return 130
    _warn_common_failure(out)
    return 0


def _merge(args) -> int:
    from marv_jax.engine import campaign
    info = campaign.merge(args.dirs, args.out, force=args.force)
    state = "complete" if info["complete"] else "INCOMPLETE (see `marv verify`)"
    print(f"merged {len(args.dirs)} folder(s) into {args.out}: copied {info['copied']} part "
          f"file(s), {info['chunks_done']}/{info['n_chunks']} chunks: {state}")
    return 0


def _verify(args) -> int:
    from marv_jax.scenario.config import ConfigError
    from marv_jax.store import results

    folder = Path(args.results_dir)
    if not (folder / "manifest.json").is_file():  # not a campaign folder: bad input, like the rest
        raise ConfigError(f"{folder}: not a campaign output folder (no manifest.json)")
    ok, lines = results.verify(args.results_dir)
    for line in lines:
        print(line if ok else f"marv verify: {line}", file=sys.stdout if ok else sys.stderr)
    return 0 if ok else 1


_DEVICES_HELP = "use N JAX devices (default: all; on CPU one host device per core)"


def _configure_devices(n: int | None) -> None:
    """Expose CPU cores as JAX host devices before JAX starts (only effective then).

    ``--devices N`` asks for N; without it, one host device per available core, unless
    XLA_FLAGS already sets ``--xla_force_host_platform_device_count``. One XLA:CPU device runs
    a chunk's element-wise loops on about one core, so a campaign shards its chunks over them
    (benchmarks/RESULTS.md). Accelerators are unaffected: the flag only shapes the CPU platform.
    """
    import os
    import re

    flags = os.environ.get("XLA_FLAGS", "")
    pattern = r"--xla_force_host_platform_device_count=\S+"
    if n is None:
        if re.search(pattern, flags):
            return
        n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    if not n or n < 1:
        return
    flags = re.sub(pattern, "", flags)
    os.environ["XLA_FLAGS"] = f"{flags} --xla_force_host_platform_device_count={n}".strip()


def _cores() -> int:
    import os

    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()


def _check_device_count(n: int | None, oversubscribe: bool) -> None:
    """``--devices N`` with more CPU devices than cores runs every device at a fraction of a
    core (99 devices on 2 cores: 0.5 samples/s): refused unless ``--oversubscribe``."""
    from marv_jax.scenario.config import ConfigError

    if n is None or oversubscribe:
        return
    cores = _cores()
    if cores and n > cores:
        raise ConfigError(f"--devices {n}: this machine has {cores} core(s); more CPU devices "
                          "than cores only slow a campaign down (--oversubscribe to insist)")


def _print_metrics(row: dict) -> None:
    width = max(len(k) for k in row)
    for key, value in row.items():
        text = f"{value:.6g}" if isinstance(value, float) else str(value)
        print(f"  {key:<{width}}  {text}")


def _parse_tolerance(text: str) -> tuple[float, float]:
    """'99/90' (percent, as summary.md writes it) or '0.99/0.90' (fractions, as a bounds file
    writes ``q`` and ``confidence``) → (0.99, 0.90). Each form is unambiguous: both numbers in
    (1, 100) are percent, both in (0, 1) are fractions; a mixture, a 1 (100 % or 1 %?) or a
    number outside (0, 100) is refused (exit 2)."""
    from marv_jax.scenario.config import ConfigError

    usage = "COVERAGE/CONFIDENCE in percent (99/90) or as fractions (0.99/0.90)"
    try:
        cov, conf = (float(v) for v in text.split("/"))
    except ValueError:
        raise ConfigError(f"--tolerance: {text!r} is not {usage}") from None
    if all(0.0 < v < 1.0 for v in (cov, conf)):
        return cov, conf
    if all(1.0 < v < 100.0 for v in (cov, conf)):
        return cov / 100.0, conf / 100.0
    raise ConfigError(f"--tolerance: {text!r} is not {usage}: both numbers must be percent in "
                      "(1, 100) or both fractions in (0, 1)")


def _report(args) -> int:
    from marv_jax.analysis import report, tables

    tolerance = ([_parse_tolerance(t) for t in args.tolerance] if args.tolerance
                 else tables.DEFAULT_TOLERANCE)
    if args.dgsm:  # the shorthand of `marv dgsm DIR --points N --metric M`, then the report
        from marv_jax.studies.dgsm import DERIVATIVE

        _dgsm_study(args.results_dir, args.dgsm, args.dgsm_metric, None, DERIVATIVE)
    path = report.write_report(args.results_dir, args.out, tolerance=tolerance,
                               sobol=args.sobol, map_axes=args.map,
                               map_metric=args.map_metric, map_stat=args.map_stat,
                               partial=args.partial)
    if args.partial:
        from marv_jax.store import results

        for problem in results.verify_results(results.resolve_dir(args.results_dir)):
            print(f"marv report: warning: {problem}", file=sys.stderr)
    print(f"wrote {path} and its plots in {path.parent}"
          + (f" (and {report.DGSM_FILE})" if args.dgsm else ""))
    return 0


def _dgsm_study(results_dir, points: int, metric: str, seed: int | None, derivative: str):
    from marv_jax.studies import dgsm

    result, folder = dgsm.run_study(results_dir, points, metric, seed=seed,
                                    derivative=derivative)
    print(f"wrote {folder} (DGSM of {metric}: {result.n_points} points, {result.n_dropped} "
          f"dropped, {result.timings['grad_s']:.1f} s; compile {result.timings['compile_s']:.1f} "
          f"s, cache {result.timings['cache']})")


def _dgsm(args) -> int:
    """``marv dgsm DIR``: derivative-based indices of the campaign a results directory ran,
    stored in DIR/dgsm/ (``marv report DIR`` shows them)."""
    _dgsm_study(args.results_dir, args.points, args.metric, args.seed, args.derivative)
    return 0


def _check(args) -> int:
    from marv_jax.analysis import check

    return check.main(args.results_dir, args.bounds)


def _compare(args) -> int:
    from marv_jax.studies import compare

    names = compare.parse_controllers(args.controllers)  # exit 2 before anything runs
    res = compare.run_compare(args.campaign, names, out=args.out, overrides=args.set,
                              samples=args.samples, force=args.force, quiet=args.quiet,
                              devices=args.devices, histories=args.histories)
    print(f"wrote {res.out_dir}/compare.md, compare.csv, overshoot_hist.png "
          f"({', '.join(res.rows)}: {len(next(iter(res.rows.values())))} samples each)")
    return 0


def _sobol(args) -> int:
    from marv_jax.scenario import config
    from marv_jax.studies import sensitivity

    c = config.load_campaign(args.campaign, config.run_overrides(args.set, None, args.chunk_size))
    res = sensitivity.run_sobol(c, args.base_samples, args.metric or ["overshoot_pct"],
                                devices=args.devices, mc_samples=args.mc_samples)
    out = Path(args.out) if args.out else Path("results") / f"{c.name}-sobol"
    path = sensitivity.write_sobol(res, out, args.campaign)
    print(f"wrote {path} and {out / 'sobol.csv'} ({res.n_runs} runs)")
    return 0


def _worst_case(args) -> int:
    """``marv worst-case CAMPAIGN.yaml``: gradient ascent over the dispersion box, in the
    sampler's coordinates u (the worst point printed in YAML units and in u)."""
    import numpy as np

    from marv_jax.scenario import config
    from marv_jax.store import io, results
    from marv_jax.studies import worst_case

    c = config.load_campaign(args.campaign, args.set)
    out = Path(args.out) if args.out else Path("results") / c.name / "worst_case"
    if problem := io.writable_dir_problem(out):
        raise config.ConfigError(f"{out}: output directory not writable: {problem}")
    mc_rows = results.load_runs(args.results) if args.results else None
    res = worst_case.search_worst_case(c, args.metric, mc_samples=args.mc_samples,
                                       starts=args.starts, iterations=args.iterations,
                                       mc_rows=mc_rows)
    io.write_yaml(out / "worst_case.yaml", worst_case.scenario_with_case(c, res))
    io.write_json(out / "worst_case.json", res)
    print(f"worst {args.metric}: {res['exact_metric']:.6g} (exact, status "
          f"{res['exact']['status']}); surrogate {res['surrogate_metric']:.6g} "
          f"(error {res['surrogate_error']:+.3g}); Monte-Carlo worst of {res['mc_samples']}: "
          f"{res['mc_worst']:.6g}; inside the box: {res['inside_box']}")
    top = sorted(res["parameters"].items(), key=lambda kv: kv[0])
    width = max(len(k) for k, _ in top)
    for key, value in top:
        lo_hi = res["box"][key]
        where = "held" if lo_hi == "held" else f"[{lo_hi[0]:.6g}, {lo_hi[1]:.6g}]"
        print(f"  {key:<{width}}  {value:.6g}  {where}")
    print("its uniforms u (the sampler's coordinates, one per dispersion entry or group):")
    width = max((len(k) for k in res["u"]), default=0)
    for key, value in res["u"].items():
        lo, hi = res["u_box"][key]
        print(f"  {key:<{width}}  {value:.6g}  [{lo:.6g}, {hi:.6g}]")
    print(f"wrote {out}/worst_case.yaml (run it: marv simulate {out}/worst_case.yaml --out DIR) "
          f"and worst_case.json")
    return 0 if np.isfinite(res["exact_metric"]) or res["found_failure"] else 1


def _margins(args) -> int:
    from marv_jax.studies import margins

    return margins.run_cli(args)


def _converge(args) -> int:
    """``marv converge CAMPAIGN.yaml --samples N --dt A,B,C``: the same samples at each step."""
    from marv_jax.studies import converge

    return converge.main(args)


def _rare(args) -> int:
    """``marv rare CAMPAIGN.yaml --metric M --threshold X | --failed-only``: P(event)."""
    from marv_jax.scenario import config
    from marv_jax.studies import rare

    if not args.failed_only and (args.metric is None or args.threshold is None):
        raise config.ConfigError("marv rare: give --metric and --threshold, or --failed-only")
    c = config.load_campaign(args.campaign, args.set)
    out = Path(args.out) if args.out else Path("results") / f"{c.name}-rare"
    s = rare.run_rare(c, args.metric, args.threshold, out, method=args.method,
                      p0=args.level_probability, n_per_level=args.per_level,
                      failed_only=args.failed_only, surrogate=args.surrogate, seed=args.seed,
                      max_levels=args.max_levels, max_runs=args.max_runs,
                      is_samples=args.samples, mc_samples=args.samples,
                      verify=not args.no_verify, noise_refresh=args.noise_refresh,
                      air=args.air == "coordinates", proposal=args.proposal,
                      adapt_within=args.adapt_within, depth=args.depth,
                      noise_blocks=args.noise_blocks, devices=args.devices)
    if s.get("declined"):
        print(f"{s['method']}: declined: {s['reason']}")
    else:
        lo, hi = s["interval_95"]
        print(f"{s['event']}: p = {s['p']:.4g} (CoV {s['cov']:.3g}, 95 % [{lo:.3g}, {hi:.3g}]) "
              f"with {s['runs']} model runs ({s['method']})")
        if s.get("cov_au_beck") is not None:
            print(f"  CoV by the levels' genealogy ({s['cov_method']}); Au & Beck's "
                  f"(independent levels) {s['cov_au_beck']:.3g}, their bound Σδ_i "
                  f"{s['cov_upper']:.3g}")
    print(f"wrote {out}/rare.json, rare.md, samples.parquet"
          + (", failures.yaml" if s.get("cases_file") else ""))
    return 0


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="marv", description=__doc__.splitlines()[0])
    parser.add_argument("--no-cache", action="store_true",
                        help="do not use the persistent compilation cache (it lives in "
                             "$MARV_CACHE_DIR, default ~/.cache/marv_jax/jax; MARV_CACHE_DIR=off "
                             "disables it too); accepted after the command as well")
    sub = parser.add_subparsers(dest="command", required=True)
    sim = sub.add_parser("simulate", help="one run from a scenario YAML, with its full history")
    sim.add_argument("scenario", help="scenario YAML file")
    sim.add_argument("--out", required=True, help="output directory")
    sim.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a scalar of the scenario (repeatable)")
    sim.set_defaults(func=_simulate)
    mar = sub.add_parser("margins", help="gain, phase and delay margins of the roll loop at a "
                         "flight condition, from the linearised 6-DOF model (docs/model.md §7b)")
    mar.add_argument("scenario", help="scenario YAML file")
    when = mar.add_mutually_exclusive_group(required=True)
    when.add_argument("--at-time", type=float, default=None, metavar="T",
                      help="the flight condition at time T (s) of the scenario's trajectory")
    when.add_argument("--at-q", type=float, default=None, metavar="Q",
                      help="the flight condition where the dynamic pressure first reaches Q (Pa)")
    mar.add_argument("--delay", type=float, default=0.0, metavar="S",
                     help="an extra pure delay in the loop, s (a flight computer at f_c with one "
                     "frame of delay: 1.5/f_c)")
    mar.add_argument("--out", default=None, metavar="FILE", help="also write the report as JSON")
    mar.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the scenario (repeatable)")
    mar.set_defaults(func=_margins)
    rep = sub.add_parser("report", help="statistics report of a results directory "
                         "(summary.md and plots in RESULTS_DIR/report)")
    rep.add_argument("results_dir", help="results directory written by `marv run`")
    rep.add_argument("--out", default=None, help="report directory (default RESULTS_DIR/report)")
    rep.add_argument("--tolerance", action="append", default=[], metavar="COV/CONF",
                     help="Wilks upper tolerance bound, in percent (99/90) or as fractions "
                          "(0.99/0.90) (repeatable; "
                          "default 95/95 and 99/90)")
    rep.add_argument("--dgsm", type=int, default=0, metavar="N",
                     help="first run `marv dgsm RESULTS_DIR --points N` (the report shows a "
                          "stored DGSM study whenever there is one; default: off)")
    rep.add_argument("--dgsm-metric", default="overshoot_pct",
                     help="metric of --dgsm (as `marv dgsm --metric`)")
    rep.add_argument("--sobol", default=None, metavar="SOBOL_DIR",
                     help="add the Sobol' indices of `marv sobol` (SOBOL_DIR/sobol.csv, the same "
                          "campaign) beside the Monte-Carlo ranking")
    rep.add_argument("--map", default=None, metavar="X,Y",
                     help="grid campaigns: the two grid axes (YAML paths) of the P(failure) map "
                          "(default the first two; one axis gives a line plot)")
    rep.add_argument("--map-metric", default=None, metavar="METRIC",
                     help="grid campaigns: also map this metric over each cell's healthy runs")
    rep.add_argument("--map-stat", default="mean", choices=("mean", "p50", "p90", "p99", "max"),
                     help="statistic of --map-metric per cell (default mean)")
    rep.add_argument("--partial", action="store_true",
                     help="report a folder that fails verification (missing sample ids: a run "
                          "still going or stopped) with a warning, instead of exit 2")
    rep.set_defaults(func=_report)
    dgs = sub.add_parser("dgsm", help="derivative-based sensitivity indices (the gradients of "
                         "a smooth surrogate) of the campaign a results directory ran, stored in "
                         "RESULTS_DIR/dgsm/ for `marv report`")
    dgs.add_argument("results_dir", help="results directory written by `marv run`")
    dgs.add_argument("--points", type=int, default=64, metavar="N",
                     help="scrambled Sobol' points of the dispersion box (default 64)")
    dgs.add_argument("--metric", default="overshoot_pct",
                     help="overshoot_pct | overshoot_deg | max_tracking_error_deg | "
                          "peak_mass_offset_m (default overshoot_pct)")
    dgs.add_argument("--seed", type=int, default=None,
                     help="seed of the points (default: the campaign's seed)")
    dgs.add_argument("--derivative", choices=("reverse", "central", "forward"),
                     default="reverse",
                     help="how the gradients are taken: reverse mode (jax.grad, default: an "
                          "input without effect gets exactly 0), central differences of the "
                          "surrogate's forward pass (≈ 2× less CPU for one call of 64 points, "
                          "inputs without effect ≈ 1e-23), forward mode (one JVP a coordinate)")
    dgs.set_defaults(func=_dgsm)
    chk = sub.add_parser("check", help="envelope gate: exit 0 when every bound holds, 1 when "
                         "one fails, 2 on bad input")
    chk.add_argument("results_dir", help="results directory written by `marv run`")
    chk.add_argument("--bounds", default=None, metavar="BOUNDS.yaml",
                     help="bounds file (default: the campaign's `bounds:` from manifest.json)")
    chk.set_defaults(func=_check)
    sim.add_argument("--sample", type=int, default=None, metavar="ID",
                     help="SCENARIO is a campaign file: re-run its sample ID with the full history")
    run = sub.add_parser("run", help="run (or resume) a dispersion campaign",
                         description="Run a campaign YAML into OUT/runs/part-NNNNN.parquet, "
                         "histories.parquet and manifest.json. Re-running into the same folder "
                         "resumes. On CPU, every core is a JAX device by default (--devices N "
                         "for N; XLA_FLAGS=--xla_force_host_platform_device_count=N); "
                         "JAX_COMPILATION_CACHE_DIR=DIR caches the compiled kernel on disk.")
    run.add_argument("campaign", help="campaign YAML file")
    run.add_argument("--out", default=None, help="output directory (default results/<name>)")
    run.add_argument("--samples", type=int, default=None, help="override `samples`")
    run.add_argument("--chunk-size", type=int, default=None, help="override `chunk_size`")
    run.add_argument("--force", action="store_true",
                     help="replace the results of another campaign in OUT")
    run.add_argument("--shard", default=None, metavar="K/N",
                     help="run only the chunks whose index is K modulo N (merge with `marv merge`)")
    run.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the campaign (repeatable)")
    run.add_argument("--quiet", action="store_true", help="no progress bar")
    run.add_argument("--oversubscribe", action="store_true",
                     help="allow --devices N above the number of cores (slow: for tests)")
    run.add_argument("--devices", type=int, default=None, metavar="N",
                     help=_DEVICES_HELP + "; with --dask-workers or --scheduler: per worker "
                     "(default 1 on a LocalCluster, all a worker sees on a scheduler)")
    run.add_argument("--scheduler", default=None, metavar="ADDRESS",
                     help="run the chunks as tasks on an existing dask.distributed cluster "
                     "(tcp://HOST:PORT, or a scheduler JSON file); needs the [cluster] extra, "
                     "see docs/cluster.md")
    run.add_argument("--dask-workers", type=int, default=None, metavar="N",
                     help="run the chunks on a new LocalCluster of N one-device worker "
                     "processes on this machine (the [cluster] extra)")
    run.add_argument("--retries", type=int, default=3, metavar="R",
                     help="with a Dask cluster: re-runs of a chunk whose task raised (default 3; "
                     "a chunk on a worker that died is re-run by the scheduler)")
    run.add_argument("--scheduler-timeout", type=float, default=10.0, metavar="S",
                     help="--scheduler: seconds to wait for the scheduler (default 10; "
                     "unreachable: exit 2)")
    run.set_defaults(func=_run)
    wc = sub.add_parser("worst-case", help="gradient worst-case search over the dispersion box")
    wc.add_argument("campaign", help="campaign YAML file")
    wc.add_argument("--metric", default="overshoot_pct",
                    help="overshoot_pct | overshoot_deg | max_tracking_error_deg | "
                         "peak_mass_offset_m")
    wc.add_argument("--out", default=None, help="default results/<name>/worst_case")
    wc.add_argument("--results", default=None,
                    help="results directory of a `marv run` of this campaign: start from its "
                         "worst samples (default: run --mc-samples samples first)")
    wc.add_argument("--mc-samples", type=int, default=64)
    wc.add_argument("--starts", type=int, default=4, help="Monte-Carlo starts (+2 corners)")
    wc.add_argument("--iterations", type=int, default=25)
    wc.add_argument("--set", action="append", default=[], metavar="PATH=VALUE")
    wc.set_defaults(func=_worst_case)
    mrg = sub.add_parser("merge", help="combine the output folders of campaign shards")
    mrg.add_argument("dirs", nargs="+", help="shard output folders")
    mrg.add_argument("--out", required=True, help="merged output folder")
    mrg.add_argument("--force", action="store_true",
                     help="replace the results of another campaign in OUT")
    mrg.set_defaults(func=_merge)
    ver = sub.add_parser("verify", help="every sample id present exactly once under one config "
                         "hash: exit 0 ok, 1 problems")
    ver.add_argument("results_dir", help="campaign output folder")
    ver.set_defaults(func=_verify)
    cmp = sub.add_parser("compare", help="run one campaign under several roll autopilots (same "
                         "samples) and compare them (OUT/compare.md, compare.csv, plots)")
    cmp.add_argument("campaign", help="campaign YAML file")
    cmp.add_argument("--controllers", default="tlc,tlc_dob,tlc_tvb,pd",
                     help="comma-separated variants among tlc, tlc_dob, tlc_tvb (TLC with "
                          "bandwidth dynamic_pressure), pd (default: these four), and "
                          "plugin:ENTRY (your own law: docs/autopilot.md)")
    cmp.add_argument("--samples", type=int, default=None, help="override `samples`")
    cmp.add_argument("--out", default=None,
                     help="output directory (default results/<name>-compare); each controller "
                          "is a results directory OUT/<controller>/")
    cmp.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the campaign (repeatable; the variant's own "
                          "controller settings win)")
    cmp.add_argument("--force", action="store_true",
                     help="replace the results of another campaign in OUT/<controller>/")
    cmp.add_argument("--histories", action="store_true",
                     help="also write each controller's histories.parquet (one more compile each)")
    cmp.add_argument("--quiet", action="store_true", help="no progress bar")
    cmp.add_argument("--oversubscribe", action="store_true",
                     help="allow --devices N above the number of cores (slow: for tests)")
    cmp.add_argument("--devices", type=int, default=None, metavar="N",
                     help=_DEVICES_HELP)
    cmp.set_defaults(func=_compare)
    sob = sub.add_parser("sobol", help="Sobol' first- and total-order indices of a campaign's "
                         "dispersions (Saltelli design, OUT/sobol.md and sobol.csv)")
    sob.add_argument("campaign", help="campaign YAML file")
    sob.add_argument("--base-samples", type=int, required=True, metavar="N",
                     help="base samples N, a power of two: N × (dispersions + 2) runs")
    sob.add_argument("--metric", action="append", default=[],
                     help="metric to analyse (repeatable; default overshoot_pct)")
    sob.add_argument("--out", default=None, help="output directory (default "
                     "results/<name>-sobol)")
    sob.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the campaign (repeatable)")
    sob.add_argument("--mc-samples", type=int, default=0, metavar="M",
                     help="also run M samples of the campaign itself (its sampler) and compare "
                          "the Sobol' ranking with their Spearman ρ (default: ρ on the design's "
                          "2N base points only)")
    sob.add_argument("--chunk-size", type=int, default=None,
                     help="runs per kernel call (default the campaign's chunk_size)")
    sob.add_argument("--oversubscribe", action="store_true",
                     help="allow --devices N above the number of cores (slow: for tests)")
    sob.add_argument("--devices", type=int, default=None, metavar="N",
                     help=_DEVICES_HELP)
    sob.set_defaults(func=_sobol)
    cnv = sub.add_parser("converge", help="the same samples at several step sizes, compared "
                         "with the finest (OUT/converge.md, converge.json): exit 1 when a "
                         "tolerance is broken, 2 on bad input")
    cnv.add_argument("campaign", help="campaign YAML file")
    cnv.add_argument("--samples", type=int, required=True, metavar="N",
                     help="sample ids 0 … N−1 (the campaign's seed and sampler)")
    cnv.add_argument("--dt", default="0.0005,0.001,0.002", metavar="DT,DT,…",
                     help="step sizes in s (default 0.0005,0.001,0.002); each must divide the "
                          "duration, the turbulence/sensor tick and the flight-computer period")
    cnv.add_argument("--tolerance", default=None, metavar="FILE",
                     help="YAML mapping metric: largest |difference| (none: report only); "
                          "default: marv_jax.studies.converge.DEFAULT_TOLERANCE")
    cnv.add_argument("--tol", action="append", default=[], metavar="METRIC=VALUE",
                     help="override one tolerance (repeatable; after --tolerance)")
    cnv.add_argument("--out", default=None, help="output directory (default "
                     "results/<name>-converge)")
    cnv.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the campaign (repeatable; not sim.dt_s)")
    cnv.add_argument("--quiet", action="store_true", help="no progress lines")
    cnv.add_argument("--oversubscribe", action="store_true",
                     help="allow --devices N above the number of cores (slow: for tests)")
    cnv.add_argument("--devices", type=int, default=None, metavar="N", help=_DEVICES_HELP)
    cnv.set_defaults(func=_converge)
    rar = sub.add_parser("rare", help="small probabilities P(METRIC > X) or P(failure) by "
                         "subset simulation, FORM + importance sampling or Monte Carlo "
                         "(OUT/rare.json, rare.md, samples.parquet, failures.yaml)")
    rar.add_argument("campaign", help="campaign YAML file (its dispersions are the inputs)")
    rar.add_argument("--metric", default=None, help="the event's metric (failed runs count +∞)")
    rar.add_argument("--threshold", type=float, default=None, metavar="X",
                     help="the event is METRIC > X")
    rar.add_argument("--failed-only", action="store_true",
                     help="the event is a failed run (any status but ok), levels on --surrogate")
    rar.add_argument("--surrogate", default="rate_limit_time_s",
                     help="continuous level metric of --failed-only (default rate_limit_time_s: "
                          "the time at the mass rate limit, interpolated between the steps, "
                          "where every failure began)")
    rar.add_argument("--method", default="subset", choices=("subset", "is", "mc"))
    rar.add_argument("--level-probability", type=float, default=0.1, metavar="P0",
                     help="subset: conditional probability of each level (default 0.1)")
    rar.add_argument("--per-level", type=int, default=1250, metavar="N",
                     help="subset: samples per level (default 1250: with --max-runs 5000, four "
                          "levels and the last one's estimate, P down to ≈ 1e-4; for P ≈ 1e-6 "
                          "measured: --per-level 2700 --max-runs 15000)")
    rar.add_argument("--max-levels", type=int, default=12)
    rar.add_argument("--max-runs", type=int, default=None, metavar="N",
                     help="subset: stop before a level that would exceed N model runs (the "
                          "last level then estimates P(event | level) itself if it sees the "
                          "event)")
    rar.add_argument("--samples", type=int, default=10000, metavar="N",
                     help="mc and is: model runs (default 10000)")
    rar.add_argument("--seed", type=int, default=0, help="seed of the estimator (default 0)")
    rar.add_argument("--air", default="coordinates", choices=("coordinates", "noise"),
                     help="coordinates (default): the layered wind/density profiles' standard "
                          "normals are coordinates the chains move locally; noise: they are "
                          "redrawn with the noise seed (as before 2026-12-16)")
    rar.add_argument("--noise-refresh", type=float, default=None, metavar="Q",
                     help="subset: the fraction 0 < Q ≤ 1 of Markov proposals that redraw the "
                          "noise seed (turbulence, sensor noise); the others keep the state's. "
                          "Any Q estimates the same P (default 0.5)")
    rar.add_argument("--noise-blocks", type=int, default=None, metavar="B",
                     help="subset: the run's noise (turbulence, sensors) in B blocks of its "
                          "steps, each its own seed, each redrawn on its own in a fraction Q "
                          "(--noise-refresh, default then 0.1) of the proposals; failures.yaml "
                          "lists a case's noise_seeds (docs/model.md §3d)")
    rar.add_argument("--proposal", default="acs", choices=("acs", "mma"),
                     help="subset: the chains' proposal: acs (conditional sampling scaled "
                          "per coordinate by the seeds' spread, Papaioannou et al. 2015; the "
                          "default) or mma (component-wise Metropolis, one spread for every "
                          "coordinate)")
    rar.add_argument("--depth", action="store_true",
                     help="subset: the setting for P ≈ 1e-6 (rare.DEPTH: level 0 of 2000, "
                          "then 2800 a level, --max-runs 15000 unless given, the noise in 64 "
                          "blocks each redrawn in 0.1 of the proposals; with --noise-blocks 1 "
                          "rare.DEPTH_HELD, the noise redrawn alone in 0.2; --per-level is not "
                          "used). Measured: benchmarks/RESULTS.md, 2026-12-25")
    rar.add_argument("--adapt-within", action=argparse.BooleanOptionalAction, default=True,
                     help="subset: adapt the proposal's spread after every Markov step of a "
                          "level (towards 44 %% acceptance; the default), or "
                          "(--no-adapt-within) only between levels")
    rar.add_argument("--no-verify", action="store_true",
                     help="do not re-run failures.yaml to check that it reproduces the failures")
    rar.add_argument("--out", default=None, help="output directory (default results/<name>-rare;"
                     " re-running a subset simulation there resumes it per level)")
    rar.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                     help="override a value of the campaign (repeatable)")
    rar.add_argument("--oversubscribe", action="store_true",
                     help="allow --devices N above the number of cores (slow: for tests)")
    rar.add_argument("--devices", type=int, default=None, metavar="N", help=_DEVICES_HELP)
    rar.set_defaults(func=_rare)
    return parser


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    no_cache = "--no-cache" in argv  # a global option, accepted anywhere on the line
    argv = [a for a in argv if a != "--no-cache"]
    parser = build_parser()
    args = parser.parse_args(argv)
    from marv_jax.scenario.config import ConfigError

    try:
        _check_device_count(getattr(args, "devices", None), getattr(args, "oversubscribe", False))
        _configure_devices(getattr(args, "devices", None))  # before JAX initialises its backends
        if no_cache:
            from marv_jax.engine import cache

            cache.disable()  # JAX is imported only by the commands that compute
        return args.func(args)
    except ConfigError as exc:
        print(f"marv: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("marv: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
