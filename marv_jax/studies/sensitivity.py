"""Variance-based (Sobol') sensitivity of a campaign's metrics (``marv sobol``).

Design. Every entry of the campaign's ``dispersions`` is one sampling dimension (``sampling``), so
the unit hypercube of the analysis is the sampler's: SALib's Saltelli/Sobol' design
(``SALib.sample.sobol.sample``, scrambled, ``calc_second_order=False``: N (D + 2) points for N
base samples and D dimensions, N a power of two) gives u ∈ [0, 1)^D, and column d goes through
the inverse CDF of dispersion d (the entry's ``inverse_cdf``; a group's paths all take the same u,
as in the sampler) — :func:`design_values` is ``Sampler.values`` with the design's u in place of
the sampler's. The points run through the campaign's own compiled kernel
(``kernel.compute_rows_from_values``, in chunks of ``chunk_size``); the campaign's ``seed``
seeds the design (and the bootstrap of the confidence intervals), its ``samples`` and
``sampler`` are not used.

Analysis. ``SALib.analyze.sobol.analyze`` (Saltelli 2010 estimators of the first-order S1 and
total-order ST indices, bootstrap confidence intervals at ``conf_level``) → one DataFrame per
metric with columns input, S1, S1_conf, ST, ST_conf (:func:`sobol_indices`). An input is named
by its dispersed path, or ``group.<name>`` for a group.

Failed runs. The estimators need an output for every point. A failed run (status other than
'ok', or a non-finite metric; the convention of ``marv report``) gets the **largest healthy
value** of that metric (a worst-case imputation: failures count as "large" outcomes, which is
what they are for an overshoot or a settling time); the count is reported beside the indices
(``n_failed``), and the indices then describe the imputed output — treat them with care when
more than a few percent of the runs failed. A metric that is constant over the design has no
variance to apportion: its indices are NaN.

Spearman. For comparison, :func:`run_sobol` also computes Spearman's ρ of each input against
the metric on the 2N base points of the design (its A and B matrices: a scrambled Sobol' sample
of the campaign's distribution) and, with ``mc_samples`` > 0, on a plain Monte-Carlo run of the
campaign (its own sampler, through the same compiled kernel), over the healthy runs, with input
values in YAML units (a group by its factor), as ``marv report`` does. ``sobol.md`` compares the
rankings (:func:`compare_rankings`): ρ measures monotone trends only, S1 all of an input's main
effect (ρ² ≈ S1 for a near-linear effect), ST − S1 its interactions; a difference is explained
only where it stands out of the estimators' noise, and a design too small to resolve the
indices is said to be so.

The derivative-based measures (DGSM) are ``marv_jax.studies.dgsm``.

References: I. M. Sobol', S. Kucherenko, "Derivative based global sensitivity measures and
their link with global sensitivity indices", Math. Comput. Simul. 79 (2009) 3009–3017;
S. Kucherenko, M. Rodriguez-Fernandez, C. Pantelides, N. Shah, "Monte Carlo evaluation of
derivative-based global sensitivity measures", Reliab. Eng. Syst. Saf. 94 (2009) 1135–1148.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from marv_jax.analysis import stats
from marv_jax.engine import sampling
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io
from marv_jax.store.results import failed_mask

INDEX_COLUMNS = ("input", "S1", "S1_conf", "ST", "ST_conf")
NUM_RESAMPLES = 100
CONF_LEVEL = 0.95


# --- the design ----------------------------------------------------------------------------------

def problem(names: Sequence[str]) -> dict:
    """SALib problem on the unit hypercube, one variable per name."""
    names = list(names)
    return {"num_vars": len(names), "names": names, "bounds": [[0.0, 1.0]] * len(names)}


def check_base_samples(n: int) -> int:
    n = int(n)
    if n < 2 or n & (n - 1):
        raise ConfigError(f"--base-samples: {n} must be a power of two ≥ 2 (Sobol' sequence "
                          "balance), e.g. 64, 256, 1024")
    return n


def saltelli_design(n_dims: int, base_samples: int, seed: int) -> np.ndarray:
    """SALib's Saltelli/Sobol' design in [0, 1)^n_dims, first and total order only:
    (base_samples · (n_dims + 2), n_dims), rows in SALib's order (A, AB_1 … AB_D, B per base
    sample)."""
    from SALib.sample import sobol as sobol_sample

    n = check_base_samples(base_samples)
    return np.asarray(sobol_sample.sample(problem([f"u{d}" for d in range(n_dims)]), n,
                                          calc_second_order=False, scramble=True,
                                          seed=int(seed)), dtype=np.float64)


def base_rows(n_dims: int, base_samples: int) -> np.ndarray:
    """Row indices of the A and B matrices of a design (2N points of the input distribution)."""
    step = n_dims + 2
    starts = np.arange(base_samples) * step
    return np.sort(np.concatenate([starts, starts + step - 1]))


def input_names(c) -> list[str]:
    """One name per sampling dimension: its path, or ``group.<name>`` for a group."""
    return [d.group_column or d.paths[0] for d in sampling.dimensions(c)]


def design_values(c, u: np.ndarray) -> dict[str, np.ndarray]:
    """Input columns (``Problem.columns``, YAML units) of the points ``u`` (n, D) in [0, 1):
    ``Problem.values_at`` (the sampler's inverse CDFs at these uniforms)."""
    from marv_jax.engine.problem import Problem

    return Problem(c).values_at(u)


# --- the analysis --------------------------------------------------------------------------------

def fill_failed(y, failed=None) -> tuple[np.ndarray, int, float]:
    """Outputs with failed runs (``failed`` or non-finite) set to the largest healthy value →
    (filled outputs, number filled, the fill value; NaN when no run is healthy)."""
    y = np.asarray(y, dtype=np.float64).copy()
    bad = ~np.isfinite(y)
    if failed is not None:
        bad |= np.asarray(failed, dtype=bool)
    if bad.all():
        return np.full_like(y, np.nan), int(bad.sum()), float("nan")
    fill = float(np.max(y[~bad]))
    y[bad] = fill
    return y, int(bad.sum()), fill


def sobol_indices(y, names: Sequence[str], *, seed: int = 1,
                  num_resamples: int = NUM_RESAMPLES,
                  conf_level: float = CONF_LEVEL) -> pd.DataFrame:
    """First- and total-order Sobol' indices of outputs ``y`` of a :func:`saltelli_design`
    (``SALib.analyze.sobol.analyze``) → DataFrame (input, S1, S1_conf, ST, ST_conf). NaN
    indices for a constant output; ValueError on a non-finite output (see :func:`fill_failed`).
    """
    from SALib.analyze import sobol as sobol_analyze

    names = list(names)
    y = np.asarray(y, dtype=np.float64).ravel()
    if y.size % (len(names) + 2):
        raise ValueError(f"{y.size} outputs is not N·(D + 2) for D = {len(names)}")
    if not np.all(np.isfinite(y)):
        raise ValueError("sobol_indices: non-finite outputs (replace failed runs first)")
    if np.ptp(y) <= np.finfo(float).eps * max(1.0, float(np.max(np.abs(y)))):
        nan = np.full(len(names), np.nan)
        return pd.DataFrame({"input": names, "S1": nan, "S1_conf": nan, "ST": nan,
                             "ST_conf": nan})
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        # SALib treats seed 0 as "no seed"
        res = sobol_analyze.analyze(problem(names), y, calc_second_order=False,
                                    num_resamples=int(num_resamples),
                                    conf_level=float(conf_level), seed=int(seed) or 1)
    return pd.DataFrame({"input": names, **{k: np.asarray(res[k], dtype=np.float64)
                                            for k in INDEX_COLUMNS[1:]}})


@dataclasses.dataclass
class SobolResult:
    campaign: object
    base_samples: int
    names: list  # one per dimension
    design: np.ndarray  # u, (N (D + 2), D)
    rows: pd.DataFrame  # the engine's rows of the design points (sample_id = design row)
    indices: dict  # metric → DataFrame(input, S1, S1_conf, ST, ST_conf, spearman[, spearman_mc])
    failed: dict  # metric → {"n_failed", "fill_value", "by_status"}
    timings: dict
    mc_rows: pd.DataFrame | None = None  # rows of the plain Monte-Carlo run, if one was asked

    @property
    def n_runs(self) -> int:
        return len(self.rows)


def _input_matrix(c, rows: pd.DataFrame) -> pd.DataFrame:
    """One column per dimension (its path's values, or its group factor), named by input."""
    dims = sampling.dimensions(c)
    return pd.DataFrame({name: rows[d.group_column or d.paths[0]].to_numpy(dtype=float)
                         for name, d in zip(input_names(c), dims, strict=True)},
                        index=rows.index)


def _healthy_spearman(c, rows: pd.DataFrame, metric: str) -> np.ndarray:
    """Spearman ρ of each input against ``metric`` over the healthy rows (as ``marv report``)."""
    y = rows[metric].to_numpy(dtype=float)
    bad = failed_mask(rows, metric)
    X = _input_matrix(c, rows)
    yb = pd.DataFrame({metric: np.where(bad, np.nan, y)}, index=X.index)
    return stats.spearman(X, yb)[metric].to_numpy()


def run_sobol(c, base_samples: int, metrics: Sequence[str] = ("overshoot_pct",), *,
              seed: int | None = None, chunk_size: int | None = None, devices=None,
              num_resamples: int = NUM_RESAMPLES, conf_level: float = CONF_LEVEL,
              mc_samples: int = 0) -> SobolResult:
    """Sobol' indices of ``metrics`` over the campaign's dispersions (see the module doc).

    ``mc_samples`` > 0 also runs the campaign itself with ``samples = mc_samples`` (its own
    sampler, sample ids 0 … mc_samples − 1, what ``marv run --samples`` computes) through the
    same kernel, and adds its Spearman ρ as ``spearman_mc``."""
    from marv_jax.engine.problem import Problem
    from marv_jax.model.columns import METRIC_COLUMNS

    metrics = list(metrics)
    known = [*METRIC_COLUMNS, *config.requirement_columns(c)]  # the campaign's requirements too
    bad = [m for m in metrics if m not in known]
    if bad:
        raise ConfigError(f"--metric: unknown metric(s) {bad} (one of {', '.join(known)})")
    n = check_base_samples(base_samples)
    if mc_samples < 0:
        raise ConfigError(f"--mc-samples: {mc_samples} must be ≥ 0")
    seed = int(c.seed if seed is None else seed)
    names = input_names(c)
    d = len(names)
    u = saltelli_design(d, n, seed)
    cs = min(chunk_size or c.chunk_size, len(u))  # one kernel for the design and the MC run
    problem = Problem(c)
    kern = problem.sweep_kernel(cs, devices)  # (cached) compile, not timed as the run
    t0 = time.perf_counter()
    rows = problem.rows(values=problem.values_at(u), devices=devices, chunk_size=cs)
    run_s = time.perf_counter() - t0
    mc_rows, mc_s = None, 0.0
    if mc_samples:
        t0 = time.perf_counter()
        mc_rows = Problem(c.model_copy(update={"samples": int(mc_samples)})).rows(
            np.arange(mc_samples), devices=devices, chunk_size=cs)
        mc_s = time.perf_counter() - t0
    status = rows["status"].astype(str).to_numpy()
    base = base_rows(d, n)
    indices, failed = {}, {}
    for m in metrics:
        y = rows[m].to_numpy(dtype=float)
        is_bad = failed_mask(rows, m)
        filled, n_bad, fill = fill_failed(y, is_bad)
        by = pd.Series(status[is_bad]).value_counts().to_dict() if n_bad else {}
        failed[m] = {"n_failed": n_bad, "fill_value": fill, "by_status": by}
        if n_bad == len(y):
            nan = np.full(d, np.nan)
            df = pd.DataFrame({"input": names, "S1": nan, "S1_conf": nan, "ST": nan,
                               "ST_conf": nan})
        else:
            df = sobol_indices(filled, names, seed=seed, num_resamples=num_resamples,
                               conf_level=conf_level)
        df["spearman"] = _healthy_spearman(c, rows.iloc[base], m)
        if mc_rows is not None:
            df["spearman_mc"] = _healthy_spearman(c, mc_rows, m)
        indices[m] = df
    timings = {"compile_s": round(kern.compile_s, 3), "runs": len(rows), "run_s": round(run_s, 3),
               "runs_per_s": round(len(rows) / run_s, 3) if run_s > 0 else None,
               "mc_runs": int(mc_samples), "mc_s": round(mc_s, 3)}
    return SobolResult(c, n, names, u, rows, indices, failed, timings, mc_rows)


# --- Sobol' against Spearman ---------------------------------------------------------------------

NOISY_CONF = 0.1  # a ± half-width above this on an index: the ranking is not resolved


def compare_rankings(df: pd.DataFrame, n_points: int, rho: str = "spearman",
                     top: int = 3) -> dict:
    """How the ST ranking compares with the |ρ| ranking (column ``rho``, from ``n_points``
    healthy runs) and why they may differ; a reason is given only where it stands out of both
    estimators' noise (the bootstrap ± of S1 and ST; about 2/√n for ρ).
    Returns {'verdict', 'top_st', 'top_rho', 'rank_corr', 'overlap', 'noise', 's1_sum',
    'noisy', 'reasons'}."""
    ok = df.dropna(subset=["ST"])
    k = min(top, max(1, len(ok) - 1))  # not every input: that "agrees" trivially
    by_st = ok.sort_values("ST", ascending=False, kind="mergesort")
    by_rho = ok.assign(a=ok[rho].abs()).sort_values("a", ascending=False,
                                                    na_position="last", kind="mergesort")
    top_st, top_rho = list(by_st["input"][:k]), list(by_rho["input"][:k])
    noise = 2.0 / math.sqrt(max(n_points, 1))
    rank_corr = float("nan")
    if len(ok) >= 3:
        rank_corr = float(stats.spearman(
            pd.DataFrame({"ST": ok["ST"].to_numpy()}),
            pd.DataFrame({"rho": ok[rho].abs().to_numpy()}))["rho"].iloc[0])
    overlap = len(set(top_st) & set(top_rho))
    if k == 0:
        verdict = "undefined (no index: constant metric or every run failed)"
    elif top_st == top_rho:
        verdict = "agree"
    elif set(top_st) == set(top_rho):
        verdict = "agree on the top inputs (not on their order)"
    elif top_st[:1] == top_rho[:1] or overlap >= max(1, k - 1):
        verdict = "partly agree"
    else:
        verdict = "disagree"
    s1_sum = float(ok["S1"].clip(lower=0).sum()) if len(ok) else float("nan")
    head = by_st.head(max(k, 1))
    worst_conf = float(np.nanmax(head[["S1_conf", "ST_conf"]].to_numpy())) if len(ok) else 0.0
    noisy = worst_conf > NOISY_CONF
    reasons = []
    if len(ok) and s1_sum < 0.8 and not noisy:
        reasons.append(f"ΣS1 = {s1_sum:.2f} < 1: about {max(0.0, 1 - s1_sum):.0%} of the "
                       "variance comes from interactions, which no one-input-at-a-time "
                       "correlation can see")
    for r in by_st.itertuples():
        st, s1, r_ = r.ST, r.S1, getattr(r, rho)
        s1c = r.S1_conf if np.isfinite(r.S1_conf) else 0.0
        stc = r.ST_conf if np.isfinite(r.ST_conf) else 0.0
        if not np.isfinite(st) or st < 0.05:
            continue
        if np.isfinite(r_) and s1 - s1c > (abs(r_) + noise) ** 2:
            kind = ("a non-monotone main effect (U-shaped or periodic, e.g. an azimuth), "
                    "invisible to a rank correlation" if abs(r_) < noise else
                    "a main effect that is partly non-monotone")
            reasons.append(f"{r.input}: S1 = {s1:.2f} ± {s1c:.2f} but |ρ| = {abs(r_):.2f} "
                           f"(noise {noise:.2f}): {kind}")
        if st - max(s1, 0.0) > max(0.05, math.hypot(s1c, stc)):
            reasons.append(f"{r.input}: ST − S1 = {st - max(s1, 0.0):.2f} (± about "
                           f"{math.hypot(s1c, stc):.2f}): acts through interactions with other "
                           "inputs")
    return {"verdict": verdict, "top_st": top_st, "top_rho": top_rho, "rank_corr": rank_corr,
            "overlap": overlap, "noise": noise, "s1_sum": s1_sum, "noisy": noisy,
            "worst_conf": worst_conf, "reasons": reasons}


def write_sobol(result: SobolResult, out: str | Path, source: str | Path = "") -> Path:
    """``sobol.md`` (tables, the comparison with Spearman) and ``sobol.csv`` (one row per
    metric and input) in ``out``; returns the path of sobol.md."""
    from marv_jax.analysis.markdown import md_table

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    c = result.campaign
    n, d = result.base_samples, len(result.names)
    mc = result.mc_rows is not None
    table = pd.concat([df.assign(metric=m, n_failed=result.failed[m]["n_failed"])
                       for m, df in result.indices.items()], ignore_index=True)
    table = table[["metric", *INDEX_COLUMNS, "spearman", *(["spearman_mc"] if mc else []),
                   "n_failed"]]
    table.to_csv(out / "sobol.csv", index=False)
    t = result.timings
    md = [f"# Sobol' sensitivity: {c.name}", "",
          f"- campaign: `{source}` (seed {c.seed})",
          f"- design: SALib Saltelli/Sobol' (scrambled, first and total order), N = {n} base "
          f"samples × (D + 2) = {result.n_runs} runs over D = {d} dispersions (one dimension "
          "per `dispersions` entry, mapped through its inverse CDF; a group is one input)",
          f"- engine: compile {t['compile_s']:.1f} s, then {t['runs']} runs in "
          f"{t['run_s']:.1f} s"
          + (f" ({t['runs_per_s']:.1f} runs/s)" if t.get("runs_per_s") else "")
          + (f"; plain Monte-Carlo run of the campaign: {t['mc_runs']} samples in "
             f"{t['mc_s']:.1f} s" if mc else ""),
          f"- indices: `SALib.analyze.sobol`, ± = {CONF_LEVEL:.0%} bootstrap half-width "
          f"({NUM_RESAMPLES} resamples). Spearman ρ over the healthy runs, input values in "
          f"YAML units (a group by its factor): 'ρ base' on the design's 2N = {2 * n} base "
          "points (its A and B matrices, a scrambled Sobol' sample of the campaign's "
          "distribution)"
          + (f", 'ρ MC' on the plain Monte-Carlo run ({t['mc_runs']} samples of the campaign's "
             "own sampler, as `marv report` computes it)" if mc else ""),
          "- failed runs (status other than 'ok', or a non-finite metric) get the largest "
          "healthy value of the metric (worst-case imputation; Sobol' needs every output); "
          "Spearman leaves them out", ""]
    for m, df in result.indices.items():
        f = result.failed[m]
        rho = "spearman_mc" if mc else "spearman"
        n_rho = int(result.mc_rows["status"].astype(str).eq("ok").sum()) if mc else 2 * n
        cmp = compare_rankings(df, n_rho, rho)
        md += [f"## {m}", ""]
        if f["n_failed"]:
            by = ", ".join(f"{k}: {v}" for k, v in f["by_status"].items())
            md += [f"{f['n_failed']} of {result.n_runs} runs failed ({by}) and were set to "
                   f"{f['fill_value']:.4g}"
                   + (" — **more than 5 % of the runs: the indices describe the imputed "
                      "output**" if f["n_failed"] > 0.05 * result.n_runs else "") + ".", ""]
        else:
            md += [f"no failed run among the {result.n_runs}.", ""]
        if df["ST"].isna().all():
            md += ["no index: the metric is constant over the design (or every run failed).",
                   ""]
            continue
        srt = df.sort_values("ST", ascending=False, kind="mergesort")
        heads = ["rank", "input", "S1", "± S1", "ST", "± ST", "ST − S1", "ρ base"]
        heads += ["ρ MC"] if mc else []
        md += [md_table(heads, [(i + 1, r.input, r.S1, r.S1_conf, r.ST, r.ST_conf, r.ST - r.S1,
                            r.spearman, *([r.spearman_mc] if mc else []))
                           for i, r in enumerate(srt.itertuples())]), ""]
        which = "ρ MC" if mc else "ρ base"
        md += ["### Sobol' against Spearman", "",
               f"- top {len(cmp['top_st'])} by ST: {', '.join(cmp['top_st'])}",
               f"- top {len(cmp['top_rho'])} by |{which}|: {', '.join(cmp['top_rho'])}",
               f"- rank correlation of ST and |{which}| over the inputs: "
               f"{cmp['rank_corr']:.2f}; ΣS1 = {cmp['s1_sum']:.2f}; |ρ| below about "
               f"2/√n = {cmp['noise']:.2f} is noise (n = {n_rho})",
               f"- the rankings **{cmp['verdict']}**."]
        if cmp["noisy"]:
            md += [f"- at N = {n} the indices are not resolved (± up to {cmp['worst_conf']:.2f} "
                   "on the leading inputs" + ("; ΣS1 > 1 is estimator noise" if
                                              cmp["s1_sum"] > 1 else "")
                   + "): differences between the rankings within these bands mean nothing; "
                   "raise --base-samples (the ± shrink as 1/√N)"]
        if cmp["reasons"]:
            md += ["- where they differ beyond the noise:"] + [f"  - {r}"
                                                                for r in cmp["reasons"]]
        elif cmp["verdict"] != "agree" and not cmp["noisy"]:
            md += ["- no interaction or non-monotone effect stands out of the noise: the "
                   "difference is within the estimators' uncertainty at this N"]
        md += [""]
    path = out / "sobol.md"
    io.write_text(path, "\n".join(md))
    return path


__all__ = ["problem", "saltelli_design", "base_rows", "input_names", "design_values",
           "fill_failed", "sobol_indices", "run_sobol", "compare_rankings", "write_sobol",
           "SobolResult", "check_base_samples"]
