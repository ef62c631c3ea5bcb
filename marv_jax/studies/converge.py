"""``marv converge``: the same samples at several step sizes (docs/model.md §10).

Every variant is the campaign loaded with ``sim.dt_s`` overridden (``config.load_campaign``:
a step that does not divide the duration, the turbulence or sensor tick or the flight
computer's period into whole steps is refused there, exit 2), run over the same sample ids
(0 … N−1) through the campaign's kernel (``engine.problem.Problem.rows``, in memory). The
sample's dispersed inputs depend on (seed, id) only and its random air is drawn on the fixed
grid of ``tick_s``, so the rows differ by the integration error and nothing else. Each metric
is compared with the finest step over the samples healthy (``ok``) in both; the statuses are
compared sample by sample.

Default tolerances (:data:`DEFAULT_TOLERANCE`; ``--tolerance FILE`` or ``--tol M=V`` override
them, ``none`` reports a metric without checking it) and why:

* ``overshoot_pct`` 0.01 percentage points: the report quotes it to two decimals and the paper's
  bound is 2.25 %; ``overshoot_deg`` 0.004° (0.01 points of the 40° command);
* times (``rise_time_s``, ``settling_time_s``, ``command_time_s``, ``onset_s``) 1 ms: the
  default step, the quantum these times had before they were interpolated;
* angles (``steady_state_error_deg``, ``final_error_deg``, ``max_tracking_error_deg``,
  ``max_alpha_deg``, ``max_beta_deg``) 0.01°;
* ``peak_mass_offset_m`` 1 mm (the gates sit at 0.3 m); ``peak_mass_rate_mps`` 0.05 m/s
  (2.5 % of the 2 m/s rate limit): the maximum over each step's dense output of a signal the
  300 rad/s servo makes fast and the rate limit's clip makes kinked (docs/model.md §10; sampled
  at the step boundaries it was off by 0.08 m/s at 2 ms, with the dense output by 0.015 m/s on
  128 samples of the main job);
* ``saturation_time_s``, ``rate_limit_time_s`` 10 ms: interpolated at each episode's two
  edges (docs/model.md §10: O(dt²) there), but a servo that chatters at its limit under sensor
  noise has many short episodes, each resolved only by the samples (the tolerance was set when
  they were step counts: 2 × 4 ms, plus margin);
* ``max_q_pa`` 100 Pa (0.05 % of the 200 kPa trigger), ``min_alt_m`` 1 m;
* the air met, inputs of the sensitivity ranking rather than results: ``max_wind_mps``
  0.05 m/s (its maximum often sits on a knot of the layered profile, a corner that converges as
  O(dt) in shear of up to ≈ 40 m/s per s of flight: 0.02 m/s at 1 ms, 0.03 at 2 ms on the main
  job), ``wind_at_command_mps`` 0.1 m/s and ``wind_dir_at_command_deg`` 0.5° (interpolated to
  t_c; read at the first step boundary after it, they were off by 0.04 m/s and 0.06° at 1 ms);
* ``status_mismatches`` 0 and ``failure_difference`` 0: every sample has the same status at
  every step, and so the same failure count.

``status_time_s`` is not compared (NaN for the healthy runs). Outputs: ``converge.json`` and
``converge.md`` in ``--out``.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from marv_jax.model.columns import AIR_COLUMNS, METRIC_COLUMNS
from marv_jax.scenario.config import ConfigError
from marv_jax.store.results import failed_mask

_TIME_S = 1e-3
DEFAULT_TOLERANCE: dict[str, float | None] = {
    "overshoot_deg": 0.004, "overshoot_pct": 0.01, "rise_time_s": _TIME_S,
    "settling_time_s": _TIME_S, "steady_state_error_deg": 0.01, "final_error_deg": 0.01,
    "max_tracking_error_deg": 0.01, "peak_mass_offset_m": 1e-3, "peak_mass_rate_mps": 0.05,
    "saturation_time_s": 0.01, "rate_limit_time_s": 0.01, "max_alpha_deg": 0.01,
    "max_beta_deg": 0.01, "max_q_pa": 100.0, "min_alt_m": 1.0, "command_time_s": _TIME_S,
    "onset_s": _TIME_S, "max_wind_mps": 0.05, "wind_at_command_mps": 0.1,
    "wind_dir_at_command_deg": 0.5,
}
COUNT_KEYS = ("status_mismatches", "failure_difference")
DEFAULT_COUNTS = {"status_mismatches": 0, "failure_difference": 0}
COMPARED = tuple(m for m in METRIC_COLUMNS + AIR_COLUMNS if m != "status_time_s")
JSON_FILE, MD_FILE = "converge.json", "converge.md"


def parse_dts(text: str) -> list[float]:
    """'0.001,0.002,0.004' → [0.001, 0.002, 0.004] (s): at least two distinct positive steps."""
    try:
        dts = [float(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ConfigError(f"--dt: {text!r} is not a comma-separated list of steps in s, "
                          "e.g. 0.001,0.002,0.004") from None
    if len(dts) < 2 or any(not (math.isfinite(d) and d > 0) for d in dts):
        raise ConfigError(f"--dt: {text!r}: give at least two positive, finite steps (s)")
    if len(set(dts)) != len(dts):
        raise ConfigError(f"--dt: {text!r}: a step is repeated")
    return sorted(dts)


def _tolerance_value(key: str, value: Any, source: str):
    if value is None or (isinstance(value, str) and value.strip().lower() in ("none", "null")):
        return None
    try:
        v = float(value)
    except (TypeError, ValueError):
        raise ConfigError(f"{source}: {key}: {value!r} is not a number (or none)") from None
    if not (math.isfinite(v) and v >= 0):
        raise ConfigError(f"{source}: {key}: {value!r} must be a finite number ≥ 0")
    return int(v) if key in COUNT_KEYS else v


def tolerances(file: str | Path | None = None, flags: list[str] | None = None) -> dict:
    """The tolerances in force: the defaults, then a YAML/JSON mapping ``metric: value`` from
    ``file``, then ``METRIC=VALUE`` flags (``none``: report, do not check). Unknown keys are
    errors (ConfigError, exit 2)."""
    tol: dict[str, Any] = {**DEFAULT_TOLERANCE, **DEFAULT_COUNTS}
    known = set(tol)
    updates: list[tuple[str, Any, str]] = []
    if file is not None:
        from marv_jax.scenario import config

        data, _ = config.read_yaml(file)
        if not isinstance(data, dict):
            raise ConfigError(f"{file}: a tolerance file is a mapping metric: value")
        updates += [(str(k), v, str(file)) for k, v in data.items()]
    for flag in flags or []:
        key, sep, value = flag.partition("=")
        if not sep:
            raise ConfigError(f"--tol {flag!r}: expected METRIC=VALUE")
        updates.append((key.strip(), value.strip(), "--tol"))
    for key, value, source in updates:
        if key not in known:
            raise ConfigError(f"{source}: {key!r} is not a compared metric; one of "
                              f"{', '.join(sorted(known))}")
        tol[key] = _tolerance_value(key, value, source)
    return tol


def compare_rows(ref, rows, tol: dict) -> dict:
    """One variant's rows against the finest step's (both sorted by sample_id): per metric the
    largest |difference| over the samples ``ok`` in both (and which sample), the status
    mismatches and failure counts, and the tolerances broken."""
    ref = ref.sort_values("sample_id").reset_index(drop=True)
    rows = rows.sort_values("sample_id").reset_index(drop=True)
    if not np.array_equal(ref["sample_id"], rows["sample_id"]):
        raise ValueError("compare_rows: the two variants ran different sample ids")
    ok = ~failed_mask(ref) & ~failed_mask(rows)
    metrics: dict[str, dict] = {}
    broken: list[str] = []
    for m in COMPARED:
        a = rows[m].to_numpy(dtype=float)[ok]
        b = ref[m].to_numpy(dtype=float)[ok]
        nan_a, nan_b = np.isnan(a), np.isnan(b)
        both = ~nan_a & ~nan_b
        diff = np.abs(a - b)[both]
        nan_mismatch = int(np.sum(nan_a != nan_b))
        worst = float(diff.max()) if diff.size else 0.0
        where = (int(rows["sample_id"].to_numpy()[ok][both][int(np.argmax(diff))])
                 if diff.size else None)
        t = tol.get(m)
        fails = t is not None and (worst > t or nan_mismatch > 0)
        metrics[m] = {"max_abs_diff": worst, "sample_id": where, "nan_mismatch": nan_mismatch,
                      "compared": int(both.sum()), "tolerance": t, "ok": not fails}
        if fails:
            broken.append(m)
    status_mismatch = int(np.sum(ref["status"].to_numpy() != rows["status"].to_numpy()))
    failed = int(np.sum(failed_mask(rows)))
    failed_ref = int(np.sum(failed_mask(ref)))
    counts = {"status_mismatches": status_mismatch, "failure_difference": abs(failed - failed_ref)}
    for key, value in counts.items():
        t = tol.get(key)
        if t is not None and value > t:
            broken.append(key)
    differ = ref["status"].to_numpy() != rows["status"].to_numpy()
    changes = [{"sample_id": int(i), "finest": str(a), "this": str(b)}
               for i, a, b in zip(rows["sample_id"].to_numpy()[differ],
                                  ref["status"].to_numpy()[differ],
                                  rows["status"].to_numpy()[differ], strict=True)][:20]
    return {"metrics": metrics, **counts, "failed": failed, "healthy_in_both": int(ok.sum()),
            "status_mismatch_ids": [c["sample_id"] for c in changes], "status_changes": changes,
            "broken": broken}


def run_converge(path: str | Path, dts: list[float], samples: int, *,
                 overrides: list[str] | None = None, tol: dict | None = None,
                 devices: int | None = None, quiet: bool = True) -> dict:
    """Run ``samples`` samples of the campaign at ``path`` at each step of ``dts`` and compare
    them with the finest (docs/model.md §10). Returns the study as a dict (``converge.json``);
    ``result["ok"]`` is False when a tolerance is broken. ConfigError (exit 2) for a step the
    campaign refuses, before anything runs."""
    import sys

    from marv_jax.engine.problem import Problem
    from marv_jax.scenario import config

    if samples < 1:
        raise ConfigError(f"--samples {samples}: need at least one sample")
    tol = {**DEFAULT_TOLERANCE, **DEFAULT_COUNTS} if tol is None else tol
    dts = sorted(dts)
    base = list(overrides or []) + [f"samples={samples}"]
    # every variant is validated before any runs: a bad step is bad input, exit 2 at once
    variants = {}
    for dt in dts:
        try:
            variants[dt] = config.load_campaign(path, base + [f"sim.dt_s={dt!r}"])
        except ConfigError as exc:
            raise ConfigError(f"--dt {dt:g}: {exc}") from None
    ids = np.arange(samples, dtype=np.int64)
    rows, timing = {}, {}
    for dt, c in variants.items():
        problem = Problem(c)
        c = problem.campaign
        t0 = time.perf_counter()
        kern = problem.sweep_kernel(c.chunk_size, devices)
        compile_s = time.perf_counter() - t0
        t0 = time.perf_counter()
        rows[dt] = problem.rows(ids, devices=devices)
        sweep_s = time.perf_counter() - t0
        timing[dt] = {"compile_s": round(max(compile_s, kern.compile_s), 3),
                      "sweep_s": round(sweep_s, 3),
                      "steps": int(c.sim.n_steps), "samples_per_s": round(samples / sweep_s, 2)}
        if not quiet:
            failed = int(failed_mask(rows[dt]).sum())
            print(f"dt {dt:g} s: {samples} samples in {sweep_s:.1f} s (compile "
                  f"{timing[dt]['compile_s']:.1f} s), {failed} failed", file=sys.stderr,
                  flush=True)
    finest = dts[0]
    c0 = variants[finest]
    comparisons = {repr(dt): compare_rows(rows[finest], rows[dt], tol) for dt in dts[1:]}
    res = {
        "campaign": str(path), "name": c0.name, "samples": samples, "seed": c0.seed,
        "sampler": c0.sampler, "overrides": list(overrides or []), "dts": dts,
        "reference_dt": finest, "tolerance": tol,
        "failed": {repr(dt): int(failed_mask(r).sum()) for dt, r in rows.items()},
        "timing": {repr(dt): t for dt, t in timing.items()},
        "comparisons": comparisons,
        "ok": not any(cmp["broken"] for cmp in comparisons.values()),
    }
    res["largest_passing_dt"] = largest_passing_dt(res)
    return res


def largest_passing_dt(res: dict) -> float:
    """The largest step of a study whose comparison with the finest holds every tolerance,
    every step between them holding them too (s); the finest itself when the next one fails.
    What a campaign's ``sim.dt_s`` should be (benchmarks/step_choice.py)."""
    best = res["dts"][0]
    for dt in res["dts"][1:]:
        if res["comparisons"][repr(dt)]["broken"]:
            break
        best = dt
    return best


def accepted_dts(path: str | Path, candidates, overrides: list[str] | None = None) -> list[float]:
    """The steps of ``candidates`` (s) that the campaign at ``path`` accepts: those dividing its
    duration, ticks and the flight computer's period into whole steps (config.load_campaign)."""
    from marv_jax.scenario import config

    out = []
    for dt in sorted(candidates):
        try:
            config.load_campaign(path, list(overrides or []) + [f"sim.dt_s={dt!r}"])
        except ConfigError:
            continue
        out.append(dt)
    return out


def _fmt(v) -> str:
    if v is None:
        return "—"
    if isinstance(v, float):
        return "0" if v == 0 else f"{v:.3g}"
    return str(v)


def markdown(res: dict) -> str:
    """converge.md: one row per metric, one column per step against the finest."""
    dts = [repr(d) for d in res["dts"][1:]]
    ref = res["reference_dt"]
    head = [f"# {res['name']}: step convergence ({res['samples']} samples, against "
            f"dt = {ref:g} s)", "",
            f"Campaign `{res['campaign']}`" + (f", overrides {res['overrides']}"
                                               if res["overrides"] else "") + ". Largest "
            "|difference| against the finest step over the samples `ok` at both steps "
            f"(docs/model.md §10). Verdict: **{'pass' if res['ok'] else 'FAIL'}**. Largest "
            f"step holding every tolerance: **{largest_passing_dt(res):g} s**.", ""]
    cols = " | ".join(f"dt = {float(d):g} s" for d in dts)
    lines = [f"| metric | tolerance | {cols} |", "|---|---|" + "---|" * len(dts)]
    for m in COMPARED:
        cells = []
        for d in dts:
            e = res["comparisons"][d]["metrics"][m]
            text = _fmt(e["max_abs_diff"]) + (f" ({e['nan_mismatch']} NaN≠)"
                                              if e["nan_mismatch"] else "")
            cells.append(text if e["ok"] else f"**{text}** ✗")
        lines.append(f"| `{m}` | {_fmt(res['tolerance'].get(m))} | " + " | ".join(cells) + " |")
    for key in COUNT_KEYS:
        cells = []
        for d in dts:
            v = res["comparisons"][d][key]
            cells.append(str(v) if key not in res["comparisons"][d]["broken"] else f"**{v}** ✗")
        lines.append(f"| {key.replace('_', ' ')} | {_fmt(res['tolerance'].get(key))} | "
                     + " | ".join(cells) + " |")
    allc = [repr(d) for d in res["dts"]]
    lines += ["", "| dt (s) | steps | failed | compile (s) | sweep (s) | samples/s |",
              "|---|---|---|---|---|---|"]
    for d in allc:
        t = res["timing"][d]
        lines.append(f"| {float(d):g} | {t['steps']} | {res['failed'][d]} | {t['compile_s']:.1f} "
                     f"| {t['sweep_s']:.1f} | {t['samples_per_s']:.1f} |")
    mism = {d: res["comparisons"][d].get("status_changes") or
            [{"sample_id": i} for i in res["comparisons"][d]["status_mismatch_ids"]]
            for d in dts if res["comparisons"][d]["status_mismatch_ids"]}
    if mism:
        def change(c):
            return (f"{c['sample_id']} ({c['finest']} → {c['this']})" if "this" in c
                    else str(c["sample_id"]))
        lines += ["", "Samples whose status differs from the finest step's (first 20): "
                  + "; ".join(f"dt = {float(d):g} s: " + ", ".join(change(c) for c in cs)
                              for d, cs in mism.items()) + "."]
    return "\n".join(head + lines) + "\n"


def write(res: dict, out: str | Path) -> Path:
    """converge.json and converge.md in ``out``; returns the path of converge.md."""
    from marv_jax.store import io

    out = Path(out)
    if problem := io.writable_dir_problem(out):
        raise ConfigError(f"{out}: output directory not writable: {problem}")
    io.write_json(out / JSON_FILE, res)
    io.write_text(out / MD_FILE, markdown(res))
    return out / MD_FILE


def main(args) -> int:
    """The ``marv converge`` handler: exit 0 every tolerance holds, 1 one is broken."""
    from marv_jax.scenario import config
    from marv_jax.store import io

    dts = parse_dts(args.dt)
    tol = tolerances(args.tolerance, args.tol)
    name = config.load_campaign(args.campaign, list(args.set)).name
    out = Path(args.out) if args.out else Path("results") / f"{name}-converge"
    if problem := io.writable_dir_problem(out):  # before the runs, not after them
        raise ConfigError(f"{out}: output directory not writable: {problem}")
    res = run_converge(args.campaign, dts, args.samples, overrides=list(args.set), tol=tol,
                       devices=args.devices, quiet=args.quiet)
    path = write(res, out)
    print(markdown(res))
    print(f"wrote {path} and {out / JSON_FILE}")
    return 0 if res["ok"] else 1
