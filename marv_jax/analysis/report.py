"""The campaign report (``marv report``): summary.md with its figures and CSVs.

The campaign report reads a results directory (:mod:`marv_jax.store.results`) and writes
``DIR/report/summary.md`` with its PNGs and CSVs. Every number comes from
:mod:`marv_jax.analysis.stats`; the functions below also serve the notebooks, which compute nothing
of
their own. Failed runs (status other than ``'ok'``, or a non-finite metric) never enter a mean,
percentile or tolerance bound and are always shown beside them; exceedance probabilities count
them as exceedances; empirical CDFs put them at ``+inf`` (the curve ends below 1).

A grid campaign (``sampler: grid``) also gets a "Map" section: P(failure) per cell of two grid
axes with its one-sided Clopper–Pearson upper bound (``map.csv``, ``map_failure.png``; a line
plot for one axis), and optionally a metric's statistic per cell (``map_metric.png``). Its
overshoot histogram and ECDF are drawn cell by cell up to ``tables.PER_CELL_MAX`` cells of the
full factorial; above, they pool every cell, and their titles and summary.md say so.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from marv_jax.analysis import stats
from marv_jax.analysis.markdown import format_number, interval_text, md_table, pct_text
from marv_jax.analysis.plots import (
    plot_ecdf,
    plot_failure_map,
    plot_metric_map,
    plot_overshoot_histogram,
    plot_roll_envelope,
    plot_sensitivity_scatter,
)
from marv_jax.analysis.tables import (
    CONFIDENCE,
    DEFAULT_TOLERANCE,
    FAILURE_MODES_FILE,
    MAP_FAILURE_PNG,
    MAP_FILE,
    MAP_METRIC_PNG,
    MAP_STATS,
    MAP_TABLE_CELLS,
    ONSET_CAUSE,
    ONSET_PHASE,
    OVERSHOOT,
    PAPER_OVERSHOOT_LIMITS_PCT,
    PER_CELL_MAX,
    QUANTILES,
    GridAxis,
    GridCells,
    exceedance_table,
    failure_mode_counts,
    failure_modes_table,
    grid_axes,
    grid_cells,
    manifest_sampler,
    map_table,
    metric_summaries,
    numeric_metrics,
    percentile_table,
    select_map_axes,
    sensitivity_matrices,
    sensitivity_ranking,
    status_table,
    tolerance_metrics,
    tolerance_table,
    worst_runs,
)
from marv_jax.model.columns import requirement_label, requirement_upper_bounded
from marv_jax.store.io import write_json
from marv_jax.store.layout import REPORT_META, STALE_NOTE
from marv_jax.store.results import failed_mask

KEY_METRICS = ("overshoot_pct", "settling_time_s", "rise_time_s", "steady_state_error_deg",
               "peak_mass_offset_m", "saturation_time_s", "max_alpha_deg")
TOP_INPUTS = 5  # rows per key metric in the sensitivity tables of summary.md


def _failure_modes_markdown(runs: pd.DataFrame, table: pd.DataFrame | None) -> list[str]:
    """The "Failures by phase and mode" section of summary.md."""
    md = ["## Failures by phase and mode", ""]
    if table is None:
        return md + ["no `onset_phase` column in these results (written before the onset of "
                     "trouble was recorded): failure modes not available", ""]
    c = failure_mode_counts(runs)
    n = len(runs)
    ids = c["failed_before_ids"]
    shown = ", ".join(str(int(i)) for i in ids[:20]) + (f", … ({len(ids) - 20} more)"
                                                       if len(ids) > 20 else "")
    md += ["Runs per status against the phase and cause of the onset of trouble "
           "(docs/model.md §10a: `onset_s` is the first |γ − γ̄| > 5° or the start of the first "
           "rate-limit episode longer than 0.1 s; `onset_phase` places it against the command "
           "time t_c; `onset_cause` says which came first). 'any failure' covers the failed "
           "runs, 'all runs' every run with or without an onset; the columns other than "
           f"'none' count the runs with an onset. The table is `{FAILURE_MODES_FILE}`.", "",
           "An onset **before the command** means the vehicle lost roll control before the roll "
           "command came (or the command never came): the overshoot of such a run measures no "
           "response to the command.", "",
           "An onset in **capture** fell in the hand-over window (`capture_end_s`: the capture "
           "phase after the loop closure, at least its first second): the loop failed to "
           "capture the vehicle's residual motion, before any manoeuvre.", "",
           f"- failed runs: {c['failed']}; trouble began in the capture: "
           f"**{c['failed_capture']}**; trouble began before the command: "
           f"**{c['failed_before_command']}**"
           + (f" (sample {shown})" if ids else "")
           + f"; after the command: {c['failed_after_command']}; no onset: "
           f"{c['failed_no_onset']}",
           f"- runs with an onset: {c['with_onset']} of {n} (healthy: "
           f"{c['healthy_with_onset']})", ""]
    md += [md_table(["status", *table.columns],
               [(s, *[int(v) for v in r]) for s, r in table.iterrows()]), ""]
    return md


# --- derivative-based sensitivity (stored by marv dgsm) -------------------------------------------

DGSM_FILE = "dgsm.csv"


def _requirements_markdown(reqs: Sequence[dict], ptab: pd.DataFrame) -> list[str]:
    """The campaign's requirements (user metrics, docs/model.md §10b): each column, what it
    reduces, and its healthy runs' median and max (their rows of the metrics table)."""
    if not reqs:
        return []
    rows = []
    for r in reqs:
        stats_row = ptab.loc[r["name"]] if r["name"] in ptab.index else None
        med = stats_row["p50"] if stats_row is not None and "p50" in stats_row else float("nan")
        top = stats_row["max"] if stats_row is not None else float("nan")
        failed = int(stats_row["failed"]) if stats_row is not None else 0
        rows.append((f"`{r['name']}`", requirement_label(r), med, top, failed))
    return ["## Requirements (user metrics)", "",
            "The campaign's `requirements:`, each a reduction of a signal over a window computed "
            "in the scan (docs/model.md §10b) and a row column of its own; median and max over "
            "the healthy runs, as in the metrics table above. `marv check` gates them by name.",
            "", md_table(["column", "what", "median", "max", "failed"], rows), ""]


def dgsm_table(indices: pd.DataFrame, ranking: pd.DataFrame | None) -> pd.DataFrame:
    """DGSM indices (``marv dgsm``: ``studies.dgsm.dgsm_indices``, ν in the sampler's
    coordinates u, read from the store) beside the Monte-Carlo ranking of the same
    metric (:func:`sensitivity_ranking` of the results' rows): adds ``spearman``,
    ``rank_spearman`` (by |ρ|, 1 = largest), ``prcc`` and ``rank_prcc`` (the report's order, by
    |PRCC|); NaN where the rows lack the input or the coefficient. Sorted by the DGSM rank."""
    out = indices.copy()
    if ranking is None or ranking.empty:
        nan = np.full(len(out), np.nan)
        out = out.assign(spearman=nan, rank_spearman=pd.array([pd.NA] * len(out), "Int64"),
                         prcc=nan, rank_prcc=pd.array([pd.NA] * len(out), "Int64"))
    else:
        rk = ranking.reset_index(drop=True)
        rk = rk.assign(rank_prcc=pd.array(np.where(rk["prcc"].notna(), rk.index + 1, -1),
                                          "Int64"),
                       rank_spearman=rk["spearman"].abs().rank(method="min", ascending=False)
                       .astype("Int64"))
        rk.loc[rk["rank_prcc"] < 0, "rank_prcc"] = pd.NA
        out = out.merge(rk[["input", "spearman", "rank_spearman", "prcc", "rank_prcc"]],
                        on="input", how="left")
    return out.sort_values("rank", kind="mergesort", na_position="last").reset_index(drop=True)


def _rank_agreement(table: pd.DataFrame) -> float:
    """Spearman correlation, over the inputs, of the DGSM bound and |ρ| (NaN below 3 inputs)."""
    ok = table.dropna(subset=["bound_st", "spearman"])
    if len(ok) < 3:
        return float("nan")
    return float(stats.spearman(pd.DataFrame({"bound": ok["bound_st"].to_numpy()}),
                                pd.DataFrame({"rho": ok["spearman"].abs().to_numpy()}))
                 ["rho"].iloc[0])


def _dgsm_markdown(meta: dict, table: pd.DataFrame, n_rows: int) -> list[str]:
    """The "Derivative-based sensitivity" section of summary.md, from the study stored by
    ``marv dgsm`` (``meta``: its dgsm.json; ``table``: :func:`dgsm_table`)."""
    from marv_jax.store.results import DGSM_DIR

    m = meta["metric"]
    n_points, n_dropped = int(meta["n_points"]), int(meta["n_dropped"])
    kept = n_points - n_dropped
    md = ["## Derivative-based sensitivity", "",
          f"Derivative-based global sensitivity measures (DGSM; Sobol' & Kucherenko 2009, "
          f"Kucherenko et al. 2009) of the smooth surrogate f of `{m}` (`marv worst-case`'s: a "
          f"softmax-weighted maximum at τ = {meta['temperature']:.3g}, C^∞ soft servo clips), from "
          "`jax.grad` through the RK4 scan at scrambled Sobol' points in the sampler's own "
          "coordinates: one uniform u ∈ [0, 1] per dispersion entry (a group: its one shared "
          "draw), mapped to the inputs by the campaign's inverse CDFs, so every input is "
          "distributed as the campaign draws it (an untruncated normal: u on [Φ(−4), Φ(4)], "
          "mean ± 4σ, its bound × that length², 0.99987). ν = E[(∂f/∂u)²] in metric² (per "
          "unit u); 'S_T bound' is an upper bound on the input's total Sobol' index by a "
          "Poincaré inequality (a bound ≥ 1 says nothing): ν / (π² Var f) for an input "
          "uniform in u (1.22 S_T for an effect linear in u, far above S_T for a strongly "
          "non-linear one), σ² E[(∂f/∂x)²] / Var f for a normal input (constant 'gaussian': "
          "S_T itself for a linear effect, where the uniform constant on u would be 18 × S_T at "
          "±3σ); μ* = E|∂f/∂u| in metric units; "
          "lo, hi: the range of the input in its results column's units (a relative group: its "
          "factor), for reading. DGSM rank 1 = largest bound. Spearman ρ and the PRCC rank "
          f"are those of `{m}` over the "
          f"healthy runs among the {n_rows} Monte-Carlo rows (the campaign's own distribution, "
          "as in the Sensitivity section): the two rankings side by side. The surrogate is not "
          "re-run with the exact model, so a point where the exact run would fail is not "
          f"flagged. The full table is `{DGSM_FILE}`; the study is `marv dgsm` (its files: "
          f"`{DGSM_DIR}/`).", "",
          f"- points: {n_points} (seed {meta['seed']}); dropped (non-finite surrogate or "
          f"gradient): {n_dropped}; used: {kept}"]
    if meta.get("held"):
        md += [f"- held at the campaign's own draws (no gradient): {', '.join(meta['held'])}"]
    if meta.get("surrogate_mean") is not None:
        std = meta.get("surrogate_std")
        md += [f"- surrogate over the used points: mean {format_number(meta['surrogate_mean'])}"
               f", std {format_number(math.nan if std is None else std)}"]
    timings = meta.get("timings", {})
    if "grad_s" in timings:
        md += [f"- gradients: {n_points} points in {timings['grad_s']:.1f} s (batches of "
               f"{timings.get('chunk', n_points)}, including the compile)"]
    agree = _rank_agreement(table)
    if np.isfinite(agree):
        md += [f"- rank correlation of the S_T bound and |ρ| over the inputs: {agree:.2f}"]
    md += [f"- note: {n}" for n in meta.get("notes", [])]
    if n_dropped > 0.05 * n_points:
        md += [f"- **{n_dropped} of {n_points} points dropped (more than 5 %): the "
               "indices describe the rest of the box only**"]
    md += [""]
    if kept == 0:
        return md + ["no index: every point was dropped", ""]
    md += [md_table(["DGSM rank", "input", "lo", "hi", "ν", "S_T bound", "μ*", "Spearman ρ",
                "rank by \\|ρ\\|", "PRCC rank"],
               [("n/a" if pd.isna(r.rank) else int(r.rank), r.input, r.lo, r.hi, r.nu,
                 r.bound_st, r.mu_star, r.spearman,
                 "n/a" if pd.isna(r.rank_spearman) else int(r.rank_spearman),
                 "n/a" if pd.isna(r.rank_prcc) else int(r.rank_prcc))
                for r in table.itertuples()]), ""]
    return md


def _map_markdown(runs: pd.DataFrame, all_axes: Sequence[GridAxis], axes: Sequence[GridAxis],
                  table: pd.DataFrame, confidence: float, metric_column: str | None,
                  figures: Sequence[tuple[str, str]]) -> list[str]:
    """The "Map" section of summary.md (a grid campaign)."""
    pct = f"{confidence * 100:g} %"
    n_cells = math.prod(len(a.values) for a in all_axes)
    shape = " × ".join(f"`{a.label}` ({len(a.values)})" for a in all_axes)
    others = [a for a in all_axes if a not in axes]
    md = ["## Map", "",
          f"A grid campaign: {shape} = {n_cells} cells, {len(runs)} runs "
          f"({format_number(len(runs) / n_cells)} per cell). P(failure) per cell of "
          + " × ".join(f"`{a.label}`" for a in axes)
          + (", pooled over " + ", ".join(f"`{a.label}`" for a in others) if others else "")
          + f" and every repeat: failures/runs (a failure: status other than 'ok') and the "
          f"one-sided {pct} Clopper–Pearson upper bound. The cells are `{MAP_FILE}`."
          + (f" The map `{MAP_FAILURE_PNG}` colours p̂ on a fixed 0–100 % scale and writes in "
             f"each cell its failures/runs and the two-sided {pct} Clopper–Pearson interval."
             if len(axes) == 2 else ""), ""]
    outside = len(runs) - int(table["n"].sum())
    if outside:
        md += [f"- **{outside} runs hold axis values outside the manifest's grid** and are in "
               "no cell", ""]
    if metric_column:
        md += [f"- `{metric_column}`: over each cell's healthy runs (status 'ok', a finite "
               f"value); {int(table['n_excluded'].sum())} failed runs excluded in all", ""]
    if len(table) <= MAP_TABLE_CELLS:
        def cell(r):
            return (f"{r['failures']}/{r['n']} ≤ {pct_text(r['cp_upper'])}" if r["n"]
                    else "no runs")
        if len(axes) == 2:
            x, y = axes
            by = {(r[x.column], r[y.column]): r for r in table.to_dict("records")}
            md += [md_table([f"{y.label} \\ {x.label}", *[format_number(v) for v in x.values]],
                       [(format_number(yv), *[cell(by[(xv, yv)]) for xv in x.values])
                        for yv in y.values]), ""]
        else:
            (x,) = axes
            cols = [x.label, "failures/runs", "p̂", f"one-sided {pct} upper"]
            rows = [(format_number(r[x.column]), f"{r['failures']}/{r['n']}", r["p_hat"],
                     r["cp_upper"]) for r in table.to_dict("records")]
            if metric_column:
                cols += [metric_column, "excluded"]
                rows = [(*row, r[metric_column], int(r["n_excluded"]))
                        for row, r in zip(rows, table.to_dict("records"), strict=True)]
            md += [md_table(cols, rows), ""]
    md += [f"![{alt}]({name})" + "\n" for alt, name in figures]
    return md


def _per_cell_note(cells: GridCells | None) -> list[str]:
    """What the histogram and the ECDF of a grid campaign show: its cells one by one (up to
    :data:`PER_CELL_MAX`), or all of them pooled."""
    if cells is None:
        return []
    if len(cells) <= 1:
        return [f"A grid campaign of {len(cells)} cell: the figures below are its runs.", ""]
    if len(cells) <= PER_CELL_MAX:
        return [f"A grid campaign of {len(cells)} cells: the histogram has one panel per cell "
                "and the ECDF one curve per cell (each cell's failed runs at +∞).", ""]
    return [f"**The histogram and the ECDF below pool all {len(cells)} cells of the grid** "
            f"(more than {PER_CELL_MAX} to draw one by one): they mix the cells' distributions. "
            "Compare the cells in the Map section (`map_failure.png`, `map.csv`; "
            "`--map-metric` for a metric per cell).", ""]


# --- Sobol' indices from `marv sobol` (marv report --sobol) ---------------------------------------

SOBOL_FILE = "sobol.csv"
_SOBOL_COLUMNS = ("metric", "input", "S1", "S1_conf", "ST", "ST_conf")


def read_sobol(sobol_dir: str | Path, inputs: Sequence[str]) -> pd.DataFrame:
    """``SOBOL_DIR/sobol.csv`` of ``marv sobol``, checked against the campaign's inputs (the
    same dispersion paths, no more, no fewer); raises ResultsError otherwise."""
    from marv_jax.store.results import ResultsError

    path = Path(sobol_dir) / SOBOL_FILE
    if not path.is_file():
        raise ResultsError(f"--sobol: {path} not found (write it with `marv sobol`)")
    table = pd.read_csv(path)
    missing = [c for c in _SOBOL_COLUMNS if c not in table.columns]
    if missing:
        raise ResultsError(f"--sobol: {path} lacks the columns {missing}")
    if set(table["input"]) != set(inputs):
        raise ResultsError(f"--sobol: {path} analyses the inputs {sorted(set(table['input']))}, "
                           f"this campaign disperses {sorted(inputs)}")
    return table


def sobol_table(sobol: pd.DataFrame, ranking: pd.DataFrame | None) -> pd.DataFrame:
    """One metric's Sobol' indices ranked by S_T, beside the Monte-Carlo Spearman/PRCC ranks."""
    t = sobol.sort_values("ST", ascending=False).reset_index(drop=True)
    t.insert(0, "sobol_rank", np.arange(1, len(t) + 1))
    if ranking is not None:
        r = ranking.set_index("input")
        t["spearman_mc"] = t["input"].map(r["spearman"])
        t["rank_abs_rho"] = t["input"].map(r["spearman"].abs().rank(ascending=False))
        t["prcc_rank"] = t["input"].map(pd.Series(np.arange(1, len(r) + 1), index=r.index))
    return t


def _sobol_markdown(tables: dict[str, pd.DataFrame], source: Path) -> list[str]:
    md = ["## Sobol' indices", "",
          f"First- and total-order indices from `marv sobol` (`{source / SOBOL_FILE}`: SALib's "
          "Saltelli design over the same dispersions, its own runs), ranked by S_T, beside the "
          "Spearman ρ and PRCC ranks of this campaign's healthy Monte-Carlo rows. ± are the "
          "95 % bootstrap half-widths of `marv sobol`; S_T − S1 is the part of an input's "
          "effect that acts through interactions.", ""]
    for metric, t in tables.items():
        rows = [(r.sobol_rank, r.input, r.S1, r.S1_conf, r.ST, r.ST_conf,
                 getattr(r, "spearman_mc", np.nan), getattr(r, "rank_abs_rho", np.nan),
                 getattr(r, "prcc_rank", np.nan)) for r in t.itertuples()]
        md += [f"### {metric}", ""]
        if "spearman_mc" in t and t["spearman_mc"].notna().sum() > 2:
            corr = stats.spearman(t[["ST"]], t["spearman_mc"].abs().to_frame("r")).iloc[0, 0]
            md += [f"- rank correlation of S_T and |ρ| over the inputs: {corr:.2f}", ""]
        md += [md_table(["Sobol' rank", "input", "S1", "± S1", "S_T", "± S_T", "Spearman ρ",
                    "rank by \\|ρ\\|", "PRCC rank"], rows), ""]
    return md


def write_report(results_dir: str | Path, out: str | Path | None = None, *,
                 tolerance: Sequence[tuple[float, float]] = DEFAULT_TOLERANCE,
                 confidence: float = CONFIDENCE, sobol: str | Path | None = None,
                 map_axes: str | Sequence[str] | None = None, map_metric: str | None = None,
                 map_stat: str = "mean", partial: bool = False) -> Path:
    """Write ``summary.md``, the PNGs and the CSVs of a campaign into ``out``
    (default ``RESULTS_DIR/report``); returns the path of summary.md. A DGSM study stored
    in the folder (``marv dgsm``: ``DIR/dgsm/``) adds its indices beside the Monte-Carlo ranking
    of the same metric (``dgsm.csv`` and a section; a study of another campaign is refused).
    ``sobol`` = the output folder of ``marv sobol``
    for this campaign adds its indices beside the Monte-Carlo ranking (a section).

    A grid campaign (manifest sampler ``grid``) gets a "Map" section: P(failure) per cell of
    two grid axes (``map_axes`` 'X,Y' by YAML path, default the first two; one name, or a
    one-axis grid, gives a line plot) in ``map.csv`` and ``map_failure.png``; ``map_metric``
    adds that metric's ``map_stat`` (one of :data:`MAP_STATS`) over each cell's healthy runs
    (``map_metric.png``).

    A folder that fails verification (``results.verify_results``: missing sample ids, part
    files of another campaign, …) is refused with its problems — ResultsError, exit 2 — unless
    ``partial``: then the report is written with a warning on top. ``DIR/report/report.json``
    (:func:`report_meta`) records which rows the report was made from, so that a later run
    that changes them marks it stale (``store.layout.mark_stale``)."""
    from marv_jax import __version__
    from marv_jax.store import results as results_mod
    from marv_jax.store.io import write_text

    res = results_mod.load(results_dir)
    if res.problems and not partial:
        raise results_mod.ResultsError(
            f"{res.path}: not a complete results directory:\n  " + "\n  ".join(res.problems)
            + "\n(a run still going or stopped: finish it with `marv run`; `marv report "
            "--partial` reports the rows there anyway)")
    dgsm_in = results_mod.load_dgsm(res.path, res.manifest)  # bad input fails before writing
    sobol_in = read_sobol(sobol, res.inputs) if sobol is not None else None
    all_axes = grid_axes(res.manifest)
    if map_metric is not None and not all_axes:
        raise results_mod.ResultsError(f"--map-metric: these results are not a grid campaign "
                                       f"(sampler {manifest_sampler(res.manifest) or '?'})")
    map_on = select_map_axes(all_axes, map_axes, manifest_sampler(res.manifest))
    if map_stat not in MAP_STATS:
        raise results_mod.ResultsError(f"--map-stat: '{map_stat}' is not one of "
                                       f"{', '.join(MAP_STATS)}")
    if map_metric is not None and map_metric not in numeric_metrics(res.runs, res.metrics):
        raise results_mod.ResultsError(
            f"--map-metric: '{map_metric}' is not a metric of these results (one of "
            f"{', '.join(numeric_metrics(res.runs, res.metrics))})")
    missing = [a.column for a in map_on if a.column not in res.runs.columns]
    if missing:
        raise results_mod.ResultsError(f"{res.path / results_mod.RUNS}: no column for the grid "
                                       f"axis {', '.join(missing)}")
    out = Path(out) if out is not None else res.path / "report"
    out.mkdir(parents=True, exist_ok=True)
    runs, inputs = res.runs, res.inputs
    metrics = numeric_metrics(runs, res.metrics)
    n = len(runs)
    if n == 0:
        raise results_mod.ResultsError(f"{res.path / results_mod.RUNS}: the part files hold no "
                                       "runs")
    tolerance = tuple(tuple(map(float, t)) for t in tolerance)
    summaries = metric_summaries(runs, metrics, tolerance)
    ptab = percentile_table(runs, metrics, tolerance, summaries)
    reqs = results_mod.requirements(res.manifest)
    tol_metrics, tol_skipped = tolerance_metrics(
        runs, metrics, [r["name"] for r in reqs if requirement_upper_bounded(r)])
    ttab = tolerance_table(runs, tol_metrics, tolerance, confidence, summaries)
    stab = status_table(runs, confidence)
    ptab.to_csv(out / "metrics.csv")
    ttab.to_csv(out / "tolerance_bounds.csv", index=False)
    stab.to_csv(out / "status.csv")
    n_failed = int(failed_mask(runs).sum())
    pct = f"{confidence * 100:g} %"

    md = [f"# Campaign report: {res.name}", ""]
    md += [f"- results: `{res.path}`", f"- config hash: `{res.config_hash}`",
           f"- runs: {n} (manifest samples: {res.manifest.get('samples', '?')}); "
           f"healthy: {n - n_failed}; failed: {n_failed}",
           f"- dispersed inputs: {len(inputs)}", f"- marv_jax {__version__}"]
    meta = report_meta(res)
    md += [f"- made from: {meta['rows']} rows, sample ids sha256 `{meta['ids_sha256'][:16]}…`, "
           f"manifest updated {meta['manifest_updated_utc'] or '?'} (`{REPORT_META}`)", ""]
    md += what_ran_markdown(res.manifest)
    if res.problems:
        md += ["> **WARNING: this results directory fails verification; the numbers below may "
               "not describe the whole campaign.**", ">"]
        md += [f"> - {p}" for p in res.problems] + [""]

    md += ["## Run status", "",
           f"Probability of each status: exact two-sided {pct} Clopper–Pearson interval and the "
           f"one-sided {pct} upper bound.", ""]
    md += [md_table(["status", "runs", "fraction", f"{pct} CP interval", f"one-sided {pct} upper"],
               [(s, int(r.runs), r.fraction, interval_text(r.cp_low, r.cp_high), r.upper)
                for s, r in stab.iterrows()]), ""]

    ftab = failure_modes_table(runs)
    if ftab is not None:
        ftab.to_csv(out / FAILURE_MODES_FILE)
    md += _failure_modes_markdown(runs, ftab)

    if map_on:
        mtab = map_table(runs, map_on, map_metric, map_stat, confidence)
        mtab.to_csv(out / MAP_FILE, index=False)
        plot_failure_map(mtab, map_on, out / MAP_FAILURE_PNG, confidence=confidence)
        figures = [("P(failure) per cell", MAP_FAILURE_PNG)]
        metric_column = f"{map_metric}_{map_stat}" if map_metric else None
        if metric_column:
            plot_metric_map(mtab, map_on, metric_column, out / MAP_METRIC_PNG)
            figures.append((f"{metric_column} per cell", MAP_METRIC_PNG))
        md += _map_markdown(runs, all_axes, map_on, mtab, confidence, metric_column, figures)

    md += ["## Metrics", "",
           "Mean, std (ddof = 1), percentiles (linear interpolation) and max are over the "
           "**healthy runs** of each metric (status 'ok' and a finite value); the failed runs "
           "are counted beside them, by status, and never enter a percentile. The percentiles "
           "describe the metric given success; the failure rate is in the table above.", ""]
    qcols = [f"p{q * 100:g}" for q in QUANTILES]
    md += [md_table(["metric", "count", "failed", "failed by status", "mean", "std", *qcols, "max"],
               [(m, int(r["count"]), int(r["failed"]), r["failed_by_status"], r["mean"],
                 r["std"], *[r[c] for c in qcols], r["max"]) for m, r in ptab.iterrows()]), ""]

    md += _requirements_markdown(reqs, ptab)

    md += ["## Upper tolerance bounds (Wilks, one-sided, distribution-free)", "",
           "A cov/conf bound is the r-th largest healthy value (order r, 1 = the maximum): with "
           "probability ≥ conf it lies above the cov quantile of the metric. 'with failures' is "
           "the same bound with failed runs at +inf (what `marv check` gates on). "
           f"P(exceed) is the exact {pct} Clopper–Pearson interval of P(metric > bound or run "
           "failed) over all runs, failed runs counted as exceedances, with its one-sided upper "
           "bound.", ""]
    rows = []
    for _, r in ttab.iterrows():
        exc = (f"{int(r.k)}/{int(r.n_exc)} {interval_text(r.cp_low, r.cp_high)}"
               if np.isfinite(r.k) else "n/a")
        rows.append((r.metric, r.bound, r.text, format_number(r.value_with_failures)
                     if r.enough else "n/a", f"{r.achieved_confidence:.4f}" if r.enough else
                     f"{r.achieved_confidence:.4f} (of the max)", exc, r.upper))
    md += [md_table(["metric", "bound", "value (order of n)", "with failures",
                     "achieved confidence", f"P(exceed): k/n, {pct} CP",
                     f"one-sided {pct} upper"], rows), ""]
    if tol_skipped:
        md += ["Not shown (an upper bound would say nothing): "
               + "; ".join(f"`{m}`: {why}" for m, why in tol_skipped.items()) + ".", ""]

    if OVERSHOOT in metrics:
        etab = exceedance_table(runs, OVERSHOOT, PAPER_OVERSHOOT_LIMITS_PCT, confidence)
        etab.to_csv(out / "exceedance.csv", index=False)
        md += ["## Overshoot against the paper's limits", "",
               "The paper reports 1.75 % peak overshoot (nominal and with wind) and 2.25 % with "
               "±30 % aerodynamic and ±10 % density variations. P(overshoot_pct > limit), "
               "failed runs counted as exceedances.", ""]
        md += [md_table(["limit [%]", "exceed or failed", "of runs", "failed", "p̂", f"{pct} CP "
                    "interval", f"one-sided {pct} upper"],
                   [(r.limit, int(r.k), int(r.n), int(r.n_failed), r.p_hat,
                     interval_text(r.cp_low, r.cp_high), r.upper) for r in etab.itertuples()]), ""]

    ranking = None
    if inputs and metrics:
        rho, pr = sensitivity_matrices(runs, inputs, metrics)
        rho.to_csv(out / "spearman.csv")
        pr.to_csv(out / "prcc.csv")
        noise = 2.0 / math.sqrt(max(n - n_failed, 1))
        md += ["## Sensitivity", "",
               f"Spearman rank correlation ρ and partial rank correlation (PRCC) of each of the "
               f"{len(inputs)} dispersed inputs against each metric, over the healthy runs; the "
               "full matrices are in `spearman.csv` and `prcc.csv`. Inputs ranked by |PRCC|. "
               f"Coefficients below about 2/√n ≈ {noise:.2g} in magnitude are within sampling "
               "noise.", ""]
        for m in [k for k in KEY_METRICS if k in metrics]:
            rk = sensitivity_ranking(runs, inputs, m)
            if m == OVERSHOOT:
                ranking = rk
            if rk[["spearman", "prcc"]].isna().all().all():
                md += [f"### {m}", "", "no coefficient defined (constant metric or too few "
                       "healthy runs)", ""]
                continue
            md += [f"### {m}", "",
                   md_table(["rank", "input", "Spearman ρ", "PRCC"],
                       [(i + 1, r.input, r.spearman, r.prcc)
                        for i, r in enumerate(rk.head(TOP_INPUTS).itertuples())]), ""]
    else:
        md += ["## Sensitivity", "", "no dispersed inputs: sensitivity not computed", ""]

    if dgsm_in is not None:
        indices, meta = dgsm_in
        dgsm_metric = meta["metric"]
        mc_rank = (sensitivity_ranking(runs, inputs, dgsm_metric)
                   if inputs and dgsm_metric in metrics else None)
        dtab = dgsm_table(indices, mc_rank)
        dtab.assign(metric=dgsm_metric, n_points=meta["n_points"],
                    n_dropped=meta["n_dropped"]).to_csv(out / DGSM_FILE, index=False)
        md += _dgsm_markdown(meta, dtab, n)

    if sobol_in is not None:
        tables = {m: sobol_table(g.drop(columns="metric"),
                                 sensitivity_ranking(runs, inputs, m) if m in metrics else None)
                  for m, g in sobol_in.groupby("metric", sort=False)}
        md += _sobol_markdown(tables, Path(sobol))

    if OVERSHOOT in metrics:
        top = list(ranking["input"].head(3)) if ranking is not None else []
        onset = [c for c in (ONSET_PHASE, ONSET_CAUSE, "onset_s") if c in runs.columns]
        wr = worst_runs(runs, OVERSHOOT, 10, top, extra=onset)
        md += ["## Worst runs by overshoot", "", "Failed runs rank first (as +inf)."
               + (" Read the overshoot with `onset_phase`: a run whose trouble began before "
                  "the command measures no response to it." if onset else ""), "",
               md_table(list(wr.columns), wr.itertuples(index=False)), ""]

    md += ["## Plots", ""]
    if OVERSHOOT in metrics:
        cells = (grid_cells(runs, all_axes) if all_axes and all(
            a.column in runs.columns for a in all_axes) else None)
        plot_overshoot_histogram(runs, out / "overshoot_hist.png", cells=cells)
        plot_ecdf(runs, out / "overshoot_ecdf.png", confidence=confidence, cells=cells)
        md += _per_cell_note(cells)
        md += ["![overshoot histogram](overshoot_hist.png)", "",
               "![overshoot ECDF](overshoot_ecdf.png)", ""]
        if inputs and plot_sensitivity_scatter(runs, inputs, out / "overshoot_vs_inputs.png",
                                               ranking=ranking,
                                               confidence=confidence) is not None:
            md += ["![overshoot against the most influential inputs](overshoot_vs_inputs.png)",
                   ""]
            if n_failed:
                md += [f"The scatter's top row holds the {n - n_failed} healthy runs on their "
                       f"own scale; its second row is P(failure) against the same inputs, the "
                       f"runs binned, with the two-sided {pct} Clopper–Pearson interval of each "
                       "bin.", ""]
    if res.histories is not None and len(res.histories):
        plot_roll_envelope(res.histories, runs, out / "roll_envelope.png")
        md += ["![roll envelope](roll_envelope.png)", ""]
    else:
        md += [f"no `{results_mod.HISTORIES}`: the time-history envelope is skipped", ""]
    path = out / "summary.md"
    write_text(path, "\n".join(md))
    write_json(out / REPORT_META, {**meta, "out": str(out)})
    (out / STALE_NOTE).unlink(missing_ok=True)
    return path


def report_meta(res) -> dict:
    """Which rows a report is made from (``report.json``): the config hash and chunk size of
    the manifest, the row count and the digest of the sample ids (``layout.ids_digest``),
    the manifest's update time, and whether the folder verified."""
    from marv_jax.store.layout import HASH_KEY, ids_digest

    return {HASH_KEY: res.manifest.get(HASH_KEY), "chunk_size": res.manifest.get("chunk_size"),
            "rows": int(len(res.runs)), "ids_sha256": ids_digest(res.runs["sample_id"]),
            "manifest_updated_utc": res.manifest.get("updated_utc"),
            "complete": not res.problems, "problems": list(res.problems)}


def what_ran_markdown(manifest: dict) -> list[str]:
    """The "What ran" section: the campaign file, every command-line override, the design,
    the controller as resolved (from the manifest; "not recorded" for a folder written before
    they were)."""
    campaign = manifest.get("campaign") or {}
    sim = campaign.get("sim") or {}
    overrides = manifest.get("overrides")
    if overrides is None:
        over = ["- overrides: not recorded (a run from Python, or written before marv recorded "
                "them)"]
    elif not overrides:
        over = ["- overrides: none"]
    else:
        over = ["- overrides (`--set`, `--samples`, `--chunk-size`, in order): "
                + ", ".join(f"`{o}`" for o in overrides)]
    md = ["## What ran", "",
          f"- campaign file: `{manifest.get('campaign_file') or 'not recorded'}`", *over,
          f"- design: {campaign.get('sampler', '?')}, seed {campaign.get('seed', '?')}, "
          f"{manifest.get('samples', '?')} samples, {campaign.get('precision', '?')}; "
          f"dt {sim.get('dt_s', '?')} s, duration {sim.get('duration_s', '?')} s", ""]
    ctrl = manifest.get("controller") or campaign.get("controller")
    if isinstance(ctrl, dict) and ctrl:
        head = ", ".join(f"{k} `{ctrl[k]}`" for k in ("kind", "entry", "loop_closure", "bandwidth",
                                                       "reference", "capture") if k in ctrl)
        md += [f"Controller: {head}.", "",
               md_table(["controller key", "value"],
                        [(k, str(v)) for k, v in ctrl.items()]), ""]
    else:
        md += ["Controller: not recorded in the manifest.", ""]
    ap = manifest.get("autopilot")
    if isinstance(ap, dict) and not ap.get("built_in", True):
        version = (f"{ap.get('distribution')} {ap.get('version')}" if ap.get("version")
                   else "not installed as a distribution (a module on the path)")
        md += [f"Autopilot: the plug-in `{ap.get('object')}` (entry `{ap.get('entry')}`; "
               f"{version}; code sha256 `{str(ap.get('code_sha256'))[:16]}…`).", ""]
    return md
