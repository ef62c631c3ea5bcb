"""``marv rare``: the campaign's problem, the chosen estimator, the files of the output folder
(``rare.json``, ``rare.md``, ``samples.parquet``, ``failures.yaml``, ``levels/``).
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from marv_jax.scenario.config import ConfigError
from marv_jax.store import layout
from marv_jax.studies.rare.campaign import CampaignProblem
from marv_jax.studies.rare.failures import cases_file, most_probable, verify_cases
from marv_jax.studies.rare.form import form_search
from marv_jax.studies.rare.limit_state import FAIL_ONLY_THRESHOLD
from marv_jax.studies.rare.montecarlo import importance_sampling, monte_carlo
from marv_jax.studies.rare.proposals import PROPOSALS, Proposal
from marv_jax.studies.rare.report import jsonable, markdown
from marv_jax.studies.rare.subset import (
    DEFAULT_ADAPT_WITHIN,
    DEFAULT_N,
    DEFAULT_NOISE_REFRESH,
    DEFAULT_P0,
    DEFAULT_PROPOSAL,
    DEPTH,
    DEPTH_HELD,
    DEPTH_NOISE_REFRESH,
    check_subset_settings,
    subset_simulation,
)
from marv_jax.studies.rare.surrogate import FORM_SURROGATE, CampaignSurrogate

DEFAULT_SURROGATE = "rate_limit_time_s"


def run_rare(c, metric: str | None, threshold: float | None, out: str | Path, *,
             method: str = "subset", p0: float = DEFAULT_P0, n_per_level: int = DEFAULT_N,
             failed_only: bool = False, surrogate: str = DEFAULT_SURROGATE, seed: int = 0,
             max_levels: int = 12, max_runs: int | None = None, is_samples: int = 1000,
             mc_samples: int = 10000, n_cases: int = 3, verify: bool = True,
             noise_refresh: float | None = None, air: bool = True,
             proposal: Proposal = DEFAULT_PROPOSAL, adapt_within: bool = DEFAULT_ADAPT_WITHIN,
             depth: bool = False, noise_blocks: int | None = None,
             devices: int | None = None, quiet: bool = False) -> dict:
    """``marv rare``: estimate P(metric > threshold) (failed runs +∞) or, with ``failed_only``,
    P(failure) with ``surrogate`` as the continuous level metric; write ``rare.json``,
    ``rare.md``, ``samples.parquet`` (the last level's / the sampled points' rows),
    ``failures.yaml`` (the most probable failure points as runnable cases) into ``out``;
    ``out/levels/`` holds the per-level state (subset: resumable). ``air``: the layered
    profiles' normals are coordinates (:class:`CampaignProblem`); ``noise_refresh`` (subset):
    the fraction of Markov proposals that redraw the noise seed (default 0.5; an explicit value
    with ``method`` mc or is is refused: their runs all draw fresh noise), ``proposal``
    (subset): "acs" (λ = 0.6 at level 1, Papaioannou et al.'s start; the default) or "mma"
    (σ = 1 at level 1), ``adapt_within`` (subset, default true): the spread adapted after every
    Markov step (:func:`subset_simulation`; the defaults' measured actual CoV and coverage:
    benchmarks/RESULTS.md, 2026-12-24, and docs/findings.md §5). ``depth`` (subset): the
    setting measured for P ≈ 1e-6 (:data:`DEPTH`: levels of 2 000 then 2 800 samples, the
    noise in 64 blocks each redrawn on its own in 0.1 of the proposals; with
    ``noise_blocks`` 1 :data:`DEPTH_HELD`, the noise refreshed on ω alone in 0.2 of the
    proposals, λ adapted on the held-noise moves; ``max_runs`` 15 000 unless given;
    ``n_per_level`` is then not used). ``noise_blocks``
    (subset): the run's noise in that many blocks of its steps, each with its own seed,
    redrawn on its own in a fraction ``noise_refresh`` of the proposals (default then 0.1,
    :data:`DEPTH_NOISE_REFRESH`; ``subset_simulation``; docs/model.md §3d)."""
    from marv_jax.store import io

    if method not in ("subset", "is", "mc"):
        raise ConfigError(f"--method: '{method}' (choose subset, is or mc)")
    if noise_refresh is not None and method != "subset":
        raise ConfigError(f"--noise-refresh: only with --method subset (not {method})")
    if depth and method != "subset":
        raise ConfigError(f"--depth: only with --method subset (not {method})")
    if noise_blocks is not None and method != "subset":
        raise ConfigError(f"--noise-blocks: only with --method subset (not {method})")
    depth_kw: dict[str, Any] = {}
    if depth:  # the measured setting of the noise's structure (blocks, or one held seed)
        base = DEPTH_HELD if noise_blocks == 1 else DEPTH
        depth_kw = {k: v for k, v in base.items()
                    if k not in ("noise_refresh", "max_runs", "noise_blocks")}
        n_per_level = int(base["level_sizes"][-1])
        noise_refresh = base["noise_refresh"] if noise_refresh is None else noise_refresh
        max_runs = base["max_runs"] if max_runs is None else max_runs
        noise_blocks = base.get("noise_blocks", 1) if noise_blocks is None else noise_blocks
    blocks = 1 if noise_blocks is None else noise_blocks
    if noise_refresh is None and method == "subset" and blocks != 1:
        noise_refresh = DEPTH_NOISE_REFRESH  # a block's own (the measured 0.1: RESULTS.md)
    if noise_refresh is None:  # subset's default; mc and is draw fresh noise for every run
        noise_refresh = DEFAULT_NOISE_REFRESH if method == "subset" else 1.0
    if method == "subset":
        check_subset_settings(p0, n_per_level, noise_refresh, depth_kw.get("level_sizes"),
                              blocks)
        if proposal not in PROPOSALS:
            raise ConfigError(f"--proposal: '{proposal}' (choose {' or '.join(PROPOSALS)})")
    if method == "is" and not failed_only:
        raise ConfigError("--method is: runs with --failed-only (its FORM search uses the "
                          "smooth peak-mass-offset surrogate of a failure)")
    if min(is_samples, mc_samples) < 2:
        raise ConfigError("--samples: needs at least 2 model runs")
    if failed_only:
        level_metric = surrogate
        x = FAIL_ONLY_THRESHOLD
    else:
        if metric is None or threshold is None:
            raise ConfigError("marv rare: --metric and --threshold are needed (or --failed-only)")
        if not np.isfinite(threshold):
            raise ConfigError(f"--threshold: {threshold} must be finite")
        level_metric, x = metric, float(threshold)
    outp = Path(out)
    if problem := io.writable_dir_problem(outp):
        raise ConfigError(f"{outp}: output directory not writable: {problem}")
    c = layout.resolve(c)
    say = (lambda m: None) if quiet else (lambda m: print(f"marv rare: {m}", flush=True))
    n_chains = max(2, math.ceil(n_per_level * p0))
    prob = CampaignProblem(c, level_metric, batch={"subset": n_chains, "is": 64}.get(method, 256),
                           devices=devices, air=air, noise_blocks=blocks)
    event = ("failure (any status but ok)" if failed_only
             else f"{metric} > {threshold:g} (failed runs +∞)")
    settings = {"campaign": layout.config_hash(c), "metric": level_metric, "event": event,
                **({"air": "coordinates"} if prob.air else {})}
    t0 = time.perf_counter()
    extra: dict[str, Any] = {}
    if method == "subset":
        res = subset_simulation(prob, prob.dim, seed, p0, n_per_level, x,
                                max_levels=max_levels, max_runs=max_runs,
                                noise=prob.plant.random, noise_refresh=noise_refresh,
                                proposal=proposal, adapt_within=adapt_within,
                                noise_blocks=prob.noise_blocks,
                                **depth_kw, state_dir=outp / "levels",
                                settings=settings, progress=say)
        summary = res.summary()
        u_last, y_last, rows_last = res.last.u, res.last.y, res.last.rows
    elif method == "mc":
        res = monte_carlo(prob, prob.dim, mc_samples, seed, x, batch=prob.batch)
        summary = res.summary()
        u_last, y_last, rows_last = res.u, res.y, res.rows
    else:
        res, form = _importance(prob, c, x, failed_only, is_samples, seed, say)
        extra["form"] = form
        if res is None:
            summary = {"method": "is", "p": None, "declined": True, "reason": form["reason"],
                       "runs": prob.runs}
            u_last = y_last = rows_last = None
        else:
            summary = res.summary()
            u_last, y_last, rows_last = res.u, res.y, res.rows
    wall = time.perf_counter() - t0
    summary.update({"campaign": c.name, "config_hash": layout.config_hash(c), "event": event,
                    "level_metric": level_metric, "seed": seed,
                    "model_runs_this_process": prob.runs,
                    "model_seconds_this_process": round(prob.seconds, 1),
                    "wall_s": round(wall, 1), "coordinates": prob.names,
                    "air_coordinates": len(prob.air_names),
                    "noise_refresh": noise_refresh, "noise": _noise_text(prob, noise_refresh),
                    **({"noise_blocks": prob.noise_blocks} if prob.noise_blocks > 1 else {}),
                    **({"proposal": proposal, "adapt_within": adapt_within}
                       if method == "subset" else {}),
                    **({"depth": True} if depth else {}),
                    **extra})
    if method != "subset" and summary.get("p") is not None:
        summary["interval_95"] = list(summary["interval_95"])
    if rows_last is not None:
        rows_last = rows_last.copy()
        rows_last["level_value"] = y_last
        io.write_parquet(outp / "samples.parquet", rows_last)
        failed = y_last > x
        picks = most_probable(rows_last, u_last, failed, n_cases)
        if picks:
            doc = cases_file(c, prob, rows_last, picks, u_last)
            io.write_yaml(outp / "failures.yaml", doc)
            summary["cases_file"] = str(outp / "failures.yaml")
            if verify:
                summary["cases_check"] = verify_cases(
                    outp / "failures.yaml", level_metric, x,
                    [float(y_last[i]) for i in picks])
    io.write_json(outp / "rare.json", jsonable(summary))
    io.write_text(outp / "rare.md", markdown(summary))
    return summary


def _noise_text(prob: CampaignProblem, refresh: float) -> str:
    if not prob.plant.random:
        return "none (the campaign's air is deterministic)"
    air = (f"the layered profiles' {len(prob.air_names)} standard normals are coordinates; "
           "the turbulence and sensor noise are" if prob.air else "the air is")
    how = ("a fresh noise seed per model run" if refresh == 1.0 else
           f"a fresh noise seed for a fraction {refresh:g} of the Markov proposals (the others "
           "keep the state's)")
    if prob.noise_blocks > 1:
        how = (f"{prob.noise_blocks} noise blocks of the run's steps, each its own seed, "
               f"redrawn on its own in a fraction {refresh:g} of the Markov proposals")
    return (f"{air} {how} (the air of fold_in(key(s), 0)): p̂ is over coordinates and noise "
            "jointly, the same P as plain Monte Carlo")


def _importance(prob: CampaignProblem, c, x: float, failed_only: bool, n: int, seed: int, say):
    """FORM on the smooth peak-mass-offset surrogate, then IS with the exact event."""
    r_max = float(c.actuator.r_max_m)
    s_threshold = 0.9 * r_max  # the surrogate's limit state: |r| reaches 90 % of its stroke
    noise_seed = 0
    surr = CampaignSurrogate(prob, noise_seed, np.zeros(prob.dim))
    say(f"FORM: HL-RF on the smooth peak mass offset ≥ {s_threshold:g} m (air of noise seed "
        f"{noise_seed})")
    t0 = time.perf_counter()
    surr.program()  # compiled, or loaded from the persistent cache
    compile_s = time.perf_counter() - t0
    say(f"FORM: its gradient program ready in {compile_s:.1f} s (cache: {surr.compile_state})")
    t0 = time.perf_counter()
    form = form_search(surr.value_and_grad, prob.dim, s_threshold, iterations=20)
    info = {"surrogate": f"smooth {FORM_SURROGATE} ≥ {s_threshold:g} m",
            "compile_s": compile_s, "cache": surr.compile_state,
            "search_s": time.perf_counter() - t0,
            "noise_seed": noise_seed, "beta": form.beta, "converged": form.converged,
            "iterations": form.iterations, "value": form.value, "grad_norm": form.grad_norm,
            "reason": form.reason, "trace": form.trace,
            "design_point": dict(zip(prob.all_names, form.u.tolist(), strict=True))}
    if form.usable:
        y_star, rows_star = prob(form.u[None], np.array([noise_seed]))
        info["exact_at_design_point"] = {"status": str(rows_star["status"].iloc[0]),
                                         "level_value": float(y_star[0])}
        if not y_star[0] > x:
            form.reason = ("the exact model does not fail at the surrogate's design point "
                           f"(status {rows_star['status'].iloc[0]}): the surrogate's gradient "
                           "does not lead into the failure domain")
            info["reason"] = form.reason
    if not form.usable:
        say(f"importance sampling declined: {form.reason}")
        return None, info
    res = importance_sampling(prob, form.u, n, seed, x, batch=prob.batch)
    return res, info
