"""The campaign report's figures (matplotlib, headless): the overshoot histogram and ECDF,
zoomed on the healthy runs, with both Wilks bounds labelled; the roll envelope of the saved
histories; the inputs scatter (the healthy runs, and P(failure) against each input in a
second row); the P(failure) map of a grid campaign (a fixed 0–100 % scale) and its metric map.
Failed runs never set an axis: they are counted in the legend (or drawn on their own panel)."""

from __future__ import annotations

import sys
import warnings
from collections.abc import Sequence
from typing import Any

import matplotlib

if "ipykernel" not in sys.modules:  # files from the command line; a notebook keeps its backend
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
from matplotlib.ticker import MaxNLocator, PercentFormatter  # noqa: E402

from marv_jax.analysis import stats  # noqa: E402
from marv_jax.analysis.markdown import failed_text, format_number, pct_text  # noqa: E402
from marv_jax.analysis.tables import (  # noqa: E402
    CONFIDENCE,
    OVERSHOOT,
    PAPER_OVERSHOOT_LIMITS_PCT,
    PER_CELL_MAX,
    GridAxis,
    GridCells,
    binned_failures,
    sensitivity_ranking,
)
from marv_jax.model.columns import METRIC_LABELS  # noqa: E402
from marv_jax.store.results import failed_mask  # noqa: E402

# --- plots ----------------------------------------------------------------------------------------

def finish_figure(fig, path) -> Any:
    fig.tight_layout()
    if path is not None:
        fig.savefig(path, dpi=110)
        plt.close(fig)
    return fig


def metric_label(metric: str) -> str:
    """A figure's name for a metric: what it is, with its unit (``columns.METRIC_LABELS``)."""
    return METRIC_LABELS.get(metric, metric)


def _unit(metric: str) -> str:
    return " %" if metric.endswith("_pct") else ""


def _zoom(ax, healthy: np.ndarray, marks: Sequence[float], limits: Sequence[float],
          metric: str, *, show_limits: bool) -> None:
    """x range from the healthy runs and the bounds drawn (``marks``), never from the failed
    runs; a paper limit inside it is a line, one far off-scale is said in a note at the right
    edge (with its ratio to the largest mark)."""
    finite = [float(v) for v in [*healthy.tolist(), *marks] if np.isfinite(v)]
    if not finite:
        return
    lo, hi = min(min(finite), 0.0), max(finite)
    hi = hi + 0.06 * ((hi - lo) or abs(hi) or 1.0)
    ax.set_xlim(lo, hi)
    if not show_limits:
        return
    inside = [v for v in limits if v <= hi]
    outside = [v for v in limits if v > hi]
    for limit, style in zip(limits, ("--", "-"), strict=False):
        if limit in inside:
            ax.axvline(limit, color="k", ls=style, lw=1.2, label=f"paper: {limit:g}{_unit(metric)}")
    if outside:
        ref = max(finite)
        ratio = " and ".join(f"{v:g}{_unit(metric)}" for v in outside)
        times = (" (×" + ", ×".join(f"{v / ref:.0f}" for v in outside) + " the largest value "
                 "shown)") if ref > 0 else ""
        ax.text(0.98, 0.5, f"paper limits {ratio}: off-scale{times} →", transform=ax.transAxes,
                ha="right", va="center", fontsize=8, color="0.2",
                bbox={"boxstyle": "round", "fc": "white", "ec": "0.6", "alpha": 0.9})


def _bound_labels(runs: pd.DataFrame, metric: str, tolerance: tuple[float, float]):
    """The cov/conf Wilks bound over the healthy runs and with the failed runs at +∞ (the
    numbers of summary.md's tolerance table): (bound, bound_with_failures, text, text_all)."""
    x = runs[metric].to_numpy(dtype=float).copy()
    bad = failed_mask(runs, metric)
    tb = stats.upper_tolerance_bound(x[~bad], *tolerance)
    x[bad] = np.inf
    tb_all = stats.upper_tolerance_bound(x, *tolerance)
    u = _unit(metric)
    text = (f"{tb.label} bound, healthy runs: {format_number(tb.value)}{u} (order {tb.order} "
            f"of {tb.n})" if tb.enough else
            f"{tb.label} bound, healthy runs: not enough runs (needs {tb.needed}, has {tb.n})")
    text_all = (f"{tb.label} bound, failed runs at +∞: {format_number(tb_all.value)}{u} "
                f"(order {tb_all.order} of {tb_all.n})" if tb_all.enough else
                f"{tb.label} bound, failed runs at +∞: not enough runs")
    return tb, tb_all, text, text_all


def _draw_bounds(ax, bounds, labels, any_failed: bool) -> list[float]:
    """The two cov/conf bounds of :func:`_bound_labels` as vertical lines (healthy runs solid,
    failed runs at +∞ dashed — only when some run failed), or as a legend entry when a bound
    is missing or +∞; returns the finite values drawn (for :func:`_zoom`)."""
    marks = []
    for bound, label, style in zip(bounds, labels, ("-", "--"), strict=True):
        if style == "--" and not any_failed:
            continue
        if bound.enough and np.isfinite(bound.value):
            ax.axvline(bound.value, color="C3", ls=style, lw=1.4, label=label)
            marks.append(bound.value)
        else:
            ax.plot([], [], color="C3", ls=style, label=label + (" (+∞: too many failures)"
                                                                 if bound.enough else ""))
    return marks


def _pooled_note(cells: GridCells | None) -> str:
    """A pooled figure's title line for a grid campaign of more cells than are drawn."""
    if cells is None or len(cells) <= PER_CELL_MAX:
        return ""
    return (f"\npooled over all {len(cells)} grid cells (more than {PER_CELL_MAX} to draw one by "
            "one): per cell, see the map")


def _per_cell(cells: GridCells | None) -> bool:
    return cells is not None and 1 < len(cells) <= PER_CELL_MAX


def plot_overshoot_histogram(runs: pd.DataFrame, path=None, *, metric: str = OVERSHOOT,
                             limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT,
                             tolerance: tuple[float, float] = (0.99, 0.90),
                             cells: GridCells | None = None):
    """Histogram of the healthy runs, zoomed on them, with the Wilks bound over the healthy runs
    and with the failed runs at +∞ (both labelled, the numbers of summary.md), the paper's
    limits as lines when in range or as a note when far off-scale; the failed runs are counted
    in the legend and never set an axis. A grid campaign's ``cells`` (:func:`tables.grid_cells`)
    up to :data:`tables.PER_CELL_MAX`: one panel per cell (:func:`plot_histogram_per_cell`);
    more: the pooled histogram, its title saying so. Returns the figure (saved and closed when
    ``path``)."""
    if _per_cell(cells):
        return plot_histogram_per_cell(runs, cells, path, metric=metric, limits=limits)
    bad = failed_mask(runs, metric)
    ok = runs[metric].to_numpy(dtype=float)[~bad]
    tb, tb_all, text, text_all = _bound_labels(runs, metric, tolerance)
    fig, ax = plt.subplots(figsize=(8, 4.8))
    if ok.size:
        ax.hist(ok, bins=min(60, max(10, int(np.sqrt(ok.size)) * 2)), color="C0", alpha=0.8,
                edgecolor="white", label=f"healthy runs (n = {ok.size})")
    marks = _draw_bounds(ax, (tb, tb_all), (text, text_all), bool(bad.any()))
    if bad.any():
        by = stats.summarize(runs[metric].to_numpy(dtype=float),
                             runs["status"].to_numpy())["failed_by_status"]
        ax.plot([], [], ls="none", marker="x", color="C3",
                label=f"{int(bad.sum())} failed runs, not drawn ({failed_text(by)})")
    _zoom(ax, ok, marks, limits, metric, show_limits=True)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("runs")
    ax.set_title(f"{metric}: {len(runs)} runs, {int(bad.sum())} failed" + _pooled_note(cells),
                 fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return finish_figure(fig, path)


def plot_histogram_per_cell(runs: pd.DataFrame, cells: GridCells, path=None, *,
                            metric: str = OVERSHOOT,
                            limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT):
    """Small multiples: one histogram of the healthy runs per grid cell, on one shared x range
    (the healthy runs of every cell, :func:`_zoom`), the paper's limits as lines when in range;
    each panel's title names its cell and counts its runs and failed runs (never drawn)."""
    bad = failed_mask(runs, metric)
    x = runs[metric].to_numpy(dtype=float)
    ncols = min(4, len(cells))
    nrows = -(-len(cells) // ncols)
    fig, axes = plt.subplots(nrows, ncols, figsize=(3.4 * ncols, 2.5 * nrows + 0.6),
                             sharex=True, squeeze=False)
    healthy = x[~bad & (cells.index >= 0)]
    edges = (np.histogram_bin_edges(healthy, bins=min(30, max(8, int(np.sqrt(healthy.size)))))
             if healthy.size else 10)
    for i, ax in enumerate(axes.ravel()):
        if i >= len(cells):
            ax.set_visible(False)
            continue
        sel = cells.index == i
        ok = x[sel & ~bad]
        if ok.size:
            ax.hist(ok, bins=edges, color="C0", alpha=0.8, edgecolor="white")
        ax.set_title(f"{cells.labels[i]}\n{int(sel.sum())} runs, {int((sel & bad).sum())} failed"
                     " (not drawn)", fontsize=7)
        ax.tick_params(labelsize=7)
        ax.yaxis.set_major_locator(MaxNLocator(integer=True))
        ax.grid(alpha=0.3)
    first = axes[0][0]
    _zoom(first, healthy, [], limits, metric, show_limits=False)
    lo, hi = first.get_xlim()
    for ax in axes.ravel()[:len(cells)]:
        for limit, style in zip(limits, ("--", "-"), strict=False):
            if lo <= limit <= hi:
                ax.axvline(limit, color="k", ls=style, lw=1.0)
    for ax in axes[-1]:
        ax.set_xlabel(metric_label(metric), fontsize=8)
    for row in axes:
        row[0].set_ylabel("runs", fontsize=8)
    shown = [f"{v:g}{_unit(metric)}" for v in limits if lo <= v <= hi]
    fig.suptitle(f"{metric} per grid cell: {len(runs)} runs in {len(cells)} cells, "
                 f"{int(bad.sum())} failed" + (f"; paper limits {', '.join(shown)} (black)"
                                               if shown else ""), fontsize=10)
    return finish_figure(fig, path)


def plot_ecdf(runs: pd.DataFrame, path=None, *, metric: str = OVERSHOOT,
              confidence: float = CONFIDENCE,
              limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT,
              tolerance: tuple[float, float] = (0.99, 0.90),
              cells: GridCells | None = None):
    """Empirical CDF over *all* runs, failed runs at +∞ (the curve ends at 1 − failed/n, a
    labelled line), with the simultaneous DKW band at ``confidence``; zoomed on the healthy
    runs and the cov/conf bounds, the paper's limits as lines or an off-scale note. A grid
    campaign's ``cells`` up to :data:`tables.PER_CELL_MAX`: one curve per cell
    (:func:`plot_ecdf_per_cell`); more: the pooled curve, its title saying so."""
    if _per_cell(cells):
        return plot_ecdf_per_cell(runs, cells, path, metric=metric, confidence=confidence,
                                  limits=limits)
    x = runs[metric].to_numpy(dtype=float).copy()
    bad = failed_mask(runs, metric)
    x[bad] = np.inf
    xs, F = stats.ecdf(x)
    eps = stats.ecdf_band(len(x), confidence)
    fin = np.isfinite(xs)
    tb, tb_all, text, text_all = _bound_labels(runs, metric, tolerance)
    fig, ax = plt.subplots(figsize=(8, 4.8))
    if fin.any():
        xf, Ff = xs[fin], F[fin]
        ax.step(np.r_[min(xf[0], 0.0), xf], np.r_[0.0, Ff], where="post", color="C0",
                label=f"ECDF of all {len(x)} runs (failed at +∞)")
        ax.fill_between(xf, np.clip(Ff - eps, 0, 1), np.clip(Ff + eps, 0, 1), step="post",
                        color="C0", alpha=0.2,
                        label=f"{confidence * 100:g} % DKW band (±{eps:.3f})")
    marks = _draw_bounds(ax, (tb, tb_all), (text, text_all), bool(bad.any()))
    if bad.any():
        ax.axhline(1 - bad.sum() / len(x), color="C3", ls=":", lw=1.2,
                   label=f"1 − failed/n = {1 - bad.sum() / len(x):.4f} "
                         f"({int(bad.sum())} failed runs at +∞)")
    _zoom(ax, x[~bad], marks, limits, metric, show_limits=metric == OVERSHOOT)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("fraction of runs ≤ x")
    ax.set_title(f"{metric}: empirical CDF" + _pooled_note(cells), fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    return finish_figure(fig, path)


def plot_ecdf_per_cell(runs: pd.DataFrame, cells: GridCells, path=None, *,
                       metric: str = OVERSHOOT, confidence: float = CONFIDENCE,
                       limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT):
    """One empirical CDF per grid cell over all its runs, its failed runs at +∞ (each curve ends
    at 1 − failed/n of its cell, said in its legend entry); zoomed on the healthy runs, the
    paper's limits as lines or an off-scale note. No DKW band is drawn: the title gives its
    half-width at the smallest cell's n."""
    x = runs[metric].to_numpy(dtype=float).copy()
    bad = failed_mask(runs, metric)
    x[bad] = np.inf
    fig, ax = plt.subplots(figsize=(8.5, 5.2))
    colors = matplotlib.colormaps["tab20" if len(cells) > 10 else "tab10"]
    counts = cells.counts()
    for i, label in enumerate(cells.labels):
        sel = cells.index == i
        if not sel.any():
            ax.plot([], [], color="0.6", label=f"{label}: no runs")
            continue
        xs, F = stats.ecdf(x[sel])
        fin = np.isfinite(xs)
        k = int((sel & bad).sum())
        text = f"{label}: {k}/{int(sel.sum())} failed"
        if fin.any():
            ax.step(np.r_[min(xs[fin][0], 0.0), xs[fin]], np.r_[0.0, F[fin]], where="post",
                    color=colors(i % colors.N), lw=1.2, label=text)
        else:
            ax.plot([], [], color=colors(i % colors.N), label=text + " (every run)")
    _zoom(ax, x[~bad & (cells.index >= 0)], [], limits, metric,
          show_limits=metric == OVERSHOOT)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("fraction of the cell's runs ≤ x")
    small = int(counts[counts > 0].min()) if (counts > 0).any() else 0
    band = (f"; {confidence * 100:g} % DKW half-width at the smallest cell's n = {small}: "
            f"±{stats.ecdf_band(small, confidence):.2f}") if small else ""
    ax.set_title(f"{metric}: empirical CDF per grid cell ({len(cells)} cells, failed runs at "
                 f"+∞){band}", fontsize=9)
    ax.legend(loc="lower right", fontsize=7, ncol=2 if len(cells) > 6 else 1)
    ax.grid(alpha=0.3)
    return finish_figure(fig, path)


def _history_matrix(h: pd.DataFrame, column: str) -> pd.DataFrame:
    """Long histories → time × sample matrix of ``column`` (NaN where a run ended early)."""
    h = h.drop_duplicates(["sample_id", "t_s"])
    return h.pivot(index="t_s", columns="sample_id", values=column).sort_index()


ENVELOPE_MIN_RUNS = 20  # saved runs below which a percentile band is not drawn (5–95 % of 20)


def plot_roll_envelope(histories: pd.DataFrame | None, runs: pd.DataFrame | None = None,
                       path=None, *, worst: int = 5, band: tuple[float, float] = (5.0, 95.0),
                       metric: str = OVERSHOOT):
    """Roll angle and tracking error γ − γ̄ (against the reference the autopilot tracks) over
    the saved histories, as in the paper's Figs. 7–8.

    The k 'first' (unselected) histories: with k ≥ :data:`ENVELOPE_MIN_RUNS`, their
    ``band`` percentile band, min–max envelope and median, labelled "of k saved runs"; with
    fewer, each run drawn as a thin line (k runs are no percentile: raise
    ``outputs.histories.first``). Up to ``worst`` of the 'worst' histories on top. The axes
    follow the first runs and the healthy worst runs: a failed run (diverged, ±180°) is drawn
    but does not set the scale (its legend entry says so). None when there are none."""
    if histories is None or len(histories) == 0:
        return None
    h = histories.copy()
    h["track_err_deg"] = h["roll_deg"] - h["roll_ref_deg"]
    sel = h["selection"].astype(str) if "selection" in h.columns else pd.Series("first", h.index)
    base = h[sel == "first"] if (sel == "first").any() else h
    worst_ids = list(dict.fromkeys(h.loc[sel == "worst", "sample_id"]))
    failed_ids: set = set()
    if runs is not None and "status" in runs.columns:
        failed_ids = set(runs.loc[failed_mask(runs), "sample_id"].tolist())
    if runs is not None and worst_ids and metric in runs.columns:
        key = runs.set_index("sample_id")[metric].astype(float)
        bad = pd.Series(failed_mask(runs, metric), index=runs["sample_id"])
        key[bad] = np.inf
        worst_ids = sorted(worst_ids, key=lambda i: -key.get(i, -np.inf))
    worst_ids = worst_ids[:worst]
    failed_worst = [sid for sid in worst_ids if sid in failed_ids]
    fig, axes = plt.subplots(3 if failed_worst else 2, 1, figsize=(9, 9.5 if failed_worst else 7),
                             sharex=True, squeeze=True)
    n_base = base["sample_id"].nunique()
    percentile = n_base >= ENVELOPE_MIN_RUNS
    for ax, column, ylabel in ((axes[0], "roll_deg", "roll γ [deg]"),
                               (axes[1], "track_err_deg", "tracking error γ − γ̄ [deg]")):
        M = _history_matrix(base, column)
        t = M.index.to_numpy()
        A = M.to_numpy(dtype=float)
        scale = [A[np.isfinite(A)]]
        if percentile:
            with warnings.catch_warnings():  # all-NaN time rows (every run ended) stay NaN
                warnings.simplefilter("ignore", RuntimeWarning)
                lo, hi = np.nanmin(A, axis=1), np.nanmax(A, axis=1)
                p_lo, p_hi = np.nanpercentile(A, band, axis=1)
                med = np.nanmedian(A, axis=1)
            ax.fill_between(t, lo, hi, color="C0", alpha=0.15,
                            label=f"min–max of {n_base} saved runs")
            ax.fill_between(t, p_lo, p_hi, color="C0", alpha=0.35,
                            label=f"{band[0]:g}–{band[1]:g} percentile of {n_base} saved runs")
            ax.plot(t, med, color="C0", lw=1.0, label="median")
        else:
            for j in range(A.shape[1]):
                ax.plot(t, A[:, j], color="C0", lw=0.8, alpha=0.7,
                        label=(f"{n_base} saved runs, each drawn (a percentile band needs "
                               f"≥ {ENVELOPE_MIN_RUNS}: outputs.histories.first)")
                        if j == 0 else None)
        for j, sid in enumerate(worst_ids):
            w = h[(h["sample_id"] == sid)].drop_duplicates("t_s").sort_values("t_s")
            text = f"worst #{sid}"
            if runs is not None and metric in runs.columns:
                r = runs.loc[runs["sample_id"] == sid]
                if len(r):
                    text += f" ({metric} {format_number(r[metric].iloc[0])}, " \
                            f"{r['status'].iloc[0]})"
            if sid in failed_ids:  # drawn in the panel below, on their own scale
                continue
            scale.append(w[column].to_numpy(dtype=float))
            ax.plot(w["t_s"], w[column], color=f"C{(j + 1) % 10}", lw=1.1, label=text)
        if column == "roll_deg":
            cmd = _history_matrix(base, "roll_cmd_deg")
            ax.plot(cmd.index, cmd.iloc[:, 0], "k--", lw=1.0, label="command γ_c (first run)")
            ref = _history_matrix(base, "roll_ref_deg")
            ax.plot(ref.index, ref.iloc[:, 0], "k:", lw=1.0, label="reference γ̄ (first run)")
            scale.append(cmd.to_numpy(dtype=float).ravel())
        values = np.concatenate([v[np.isfinite(v)] for v in scale]) if scale else np.array([])
        if values.size:
            lo_y, hi_y = float(values.min()), float(values.max())
            pad = 0.08 * ((hi_y - lo_y) or abs(hi_y) or 1.0)
            ax.set_ylim(lo_y - pad, hi_y + pad)
        ax.set_ylabel(ylabel)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    if failed_worst:
        ax = axes[2]
        for j, sid in enumerate(worst_ids):
            if sid not in failed_ids:
                continue
            w = h[(h["sample_id"] == sid)].drop_duplicates("t_s").sort_values("t_s")
            status = (runs.loc[runs["sample_id"] == sid, "status"].iloc[0]
                      if runs is not None and (runs["sample_id"] == sid).any() else "failed")
            ax.plot(w["t_s"], w["roll_deg"], color=f"C{(j + 1) % 10}", lw=1.1,
                    label=f"worst #{sid} ({status})")
        ax.set_ylabel("roll γ of the failed\nworst runs [deg]")
        ax.set_title(f"{len(failed_worst)} failed runs among the worst, on their own scale "
                     "(they set no axis above)", fontsize=9)
        ax.grid(alpha=0.3)
        ax.legend(loc="best", fontsize=7)
    axes[-1].set_xlabel("t [s]")
    axes[0].set_title(f"roll time histories: {n_base} saved runs"
                      + (f" and the {len(worst_ids)} worst" if worst_ids else ""), fontsize=10)
    return finish_figure(fig, path)


def _healthy_ylim(ax, y: np.ndarray) -> None:
    """y range from the healthy values ``y`` only (a failed run's 500 % sets no axis)."""
    y = y[np.isfinite(y)]
    if y.size:
        lo, hi = float(y.min()), float(y.max())
        pad = 0.06 * ((hi - lo) or abs(hi) or 1.0)
        ax.set_ylim(lo - pad, hi + pad)


def plot_sensitivity_scatter(runs: pd.DataFrame, inputs: Sequence[str], path=None, *,
                             metric: str = OVERSHOOT, k: int = 3,
                             ranking: pd.DataFrame | None = None,
                             confidence: float = CONFIDENCE):
    """``metric`` against the ``k`` most influential inputs (by |PRCC|), top row: the healthy
    runs only, on their own scale. When some run failed (``failed_mask(runs, metric)``), a
    second row: P(failure) against each of the same inputs, the runs binned
    (:func:`tables.binned_failures`: equal counts, or one bin per value of a grid axis), p̂ with
    its two-sided Clopper–Pearson interval at ``confidence``, in percent. The failed runs set no
    axis of the top row. None when there are no inputs."""
    if not inputs:
        return None
    ranking = sensitivity_ranking(runs, inputs, metric) if ranking is None else ranking
    top = ranking.dropna(subset=["prcc"]).head(k)
    if top.empty:
        top = ranking.head(k)
    bad = failed_mask(runs, metric)
    y = runs[metric].to_numpy(dtype=float)
    rows = 2 if bad.any() else 1
    fig, axes = plt.subplots(rows, len(top), figsize=(4.2 * len(top), 4 * rows), squeeze=False)
    conf = f"{confidence * 100:g} %"
    for j, (_, row) in enumerate(top.iterrows()):
        ax = axes[0][j]
        x = runs[row["input"]].to_numpy(dtype=float)
        ax.scatter(x[~bad], y[~bad], s=8, alpha=0.6, color="C0",
                   label=f"healthy runs (n = {int((~bad).sum())})")
        _healthy_ylim(ax, y[~bad])
        ax.set_xlabel(row["input"])
        ax.set_title(f"ρ = {format_number(row['spearman'])}, PRCC = "
                     f"{format_number(row['prcc'])} (healthy runs)", fontsize=9)
        ax.grid(alpha=0.3)
        if rows == 1:
            continue
        ax2 = axes[1][j]
        b = binned_failures(runs, row["input"], metric, confidence)
        p = b["p_hat"].to_numpy(float)
        ax2.errorbar(b["x_mid"], p, yerr=[p - b["cp_low"].to_numpy(float),
                                          b["cp_high"].to_numpy(float) - p],
                     xerr=[b["x_mid"] - b["x_lo"], b["x_hi"] - b["x_mid"]], fmt="o", ms=4,
                     color="C3", ecolor="C3", elinewidth=1.0, capsize=3,
                     label=f"p̂ per bin, two-sided {conf} CP interval")
        for r in b.itertuples():
            ax2.annotate(f"{r.failures}/{r.n}", (r.x_mid, r.p_hat), textcoords="offset points",
                         xytext=(4, 4), fontsize=7)
        top_y = float(b["cp_high"].max()) if len(b) else 1.0
        ax2.set_ylim(0.0, min(1.0, max(top_y, 1e-3) * 1.12))
        ax2.yaxis.set_major_formatter(PercentFormatter(xmax=1.0))
        ax2.set_xlim(ax.get_xlim())
        ax2.set_xlabel(row["input"])
        ax2.grid(alpha=0.3)
    axes[0][0].set_ylabel(metric_label(metric))
    if bad.any():
        axes[0][0].plot([], [], ls="none", marker="x", color="C3",
                        label=f"{int(bad.sum())} failed runs: not drawn, P(failure) below")
        axes[1][0].set_ylabel(f"P(failure) [{int(bad.sum())} of {len(runs)} runs]")
        axes[1][0].legend(fontsize=8, loc="upper left")
    axes[0][0].legend(fontsize=8)
    return finish_figure(fig, path)


def cell_text(k: int, n: int, confidence: float = CONFIDENCE) -> str:
    """A P(failure) map cell: 'failures/runs' and the two-sided Clopper–Pearson interval at
    ``confidence`` (``stats.clopper_pearson``), in percent."""
    if not n:
        return "no runs"
    lo, hi = stats.clopper_pearson(int(k), int(n), confidence, two_sided=True)
    return f"{k}/{n}\n{pct_text(lo).removesuffix(' %')}–{pct_text(hi)}"


def _grid_image(table: pd.DataFrame, x: GridAxis, y: GridAxis, column: str) -> np.ndarray:
    """``table[column]`` as an (len(y.values), len(x.values)) array."""
    z = np.full((len(y.values), len(x.values)), np.nan)
    ix = {v: i for i, v in enumerate(x.values)}
    iy = {v: i for i, v in enumerate(y.values)}
    for xv, yv, v in zip(table[x.column], table[y.column], table[column], strict=True):
        z[iy[yv], ix[xv]] = v
    return z


def _heat_map(table, x: GridAxis, y: GridAxis, column: str, texts: np.ndarray, *, cmap: str,
              vmin: float | None, vmax: float | None, cbar: str, title: str, path,
              dark_high: bool = True, percent: bool = False):
    """``table[column]`` over two axes, each cell written ``texts``; ``percent``: a fraction,
    its colour bar in percent."""
    z = _grid_image(table, x, y, column)
    fig, ax = plt.subplots(figsize=(max(5.5, 1.05 * len(x.values) + 2.5),
                                    max(4.0, 0.8 * len(y.values) + 2.0)))
    masked = np.ma.masked_invalid(z)
    colors = matplotlib.colormaps[cmap].with_extremes(bad="0.85")
    im = ax.imshow(masked, origin="lower", cmap=colors, vmin=vmin, vmax=vmax, aspect="auto")
    lo, hi = im.get_clim()
    for iy in range(z.shape[0]):
        for ix in range(z.shape[1]):
            frac = (z[iy, ix] - lo) / (hi - lo) if hi > lo else 0.0
            dark = np.isfinite(z[iy, ix]) and (frac > 0.6 if dark_high else frac < 0.45)
            ax.text(ix, iy, texts[iy, ix], ha="center", va="center", fontsize=8,
                    color="white" if dark else "black")
    ax.set_xticks(range(len(x.values)), [format_number(v) for v in x.values])
    ax.set_yticks(range(len(y.values)), [format_number(v) for v in y.values])
    ax.set_xlabel(x.label)
    ax.set_ylabel(y.label)
    bar = fig.colorbar(im, ax=ax, label=cbar)
    if percent:
        bar.ax.yaxis.set_major_formatter(PercentFormatter(xmax=1.0, decimals=0))
    ax.set_title(title, fontsize=9)
    return finish_figure(fig, path)


def _texts(table, x: GridAxis, y: GridAxis, fmt) -> np.ndarray:
    out = np.full((len(y.values), len(x.values)), "", dtype=object)
    ix = {v: i for i, v in enumerate(x.values)}
    iy = {v: i for i, v in enumerate(y.values)}
    for r in table.to_dict("records"):
        out[iy[r[y.column]], ix[r[x.column]]] = fmt(r)
    return out


def plot_failure_map(table: pd.DataFrame, axes: Sequence[GridAxis], path=None, *,
                     confidence: float = CONFIDENCE):
    """P(failure) per cell of :func:`map_table`: a heat map over two axes (x = ``axes[0]``,
    y = ``axes[1]``) of p̂ on a fixed 0–100 % colour scale (one failure in 20 is a pale
    5 %, never the darkest red), each cell annotated 'failures/runs' and its two-sided
    Clopper–Pearson interval at ``confidence`` (:func:`cell_text`); over one axis, p̂ against
    the axis values with bars up to the one-sided bound (``cp_upper``), in percent. Returns the
    figure (saved and closed when ``path``)."""
    conf = f"{confidence * 100:g} %"
    if len(axes) == 2:
        x, y = axes
        texts = _texts(table, x, y, lambda r: cell_text(r["failures"], r["n"], confidence))
        return _heat_map(table, x, y, "p_hat", texts, cmap="Reds", vmin=0.0, vmax=1.0,
                         cbar="P(failure) estimate p̂ (fixed 0–100 % scale)", percent=True,
                         title=f"P(failure) per cell: failures/runs and the two-sided\n"
                               f"{conf} Clopper–Pearson interval", path=path)
    (x,) = axes
    t = table.sort_values(x.column, kind="mergesort")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    p, up = t["p_hat"].to_numpy(float), t["cp_upper"].to_numpy(float)
    xv = t[x.column].to_numpy(float)
    ax.errorbar(xv, p, yerr=[np.zeros_like(p), np.where(np.isfinite(up), up - p, 0.0)],
                fmt="o-", capsize=4, label=f"p̂, bar up to the one-sided {conf} CP bound")
    for xi, pi, r in zip(xv, p, t.to_dict("records"), strict=True):
        if np.isfinite(pi):
            ax.annotate(f"{r['failures']}/{r['n']}", (xi, pi), textcoords="offset points",
                        xytext=(5, -12), fontsize=7)
    ax.set_ylim(0.0, min(1.0, max(float(np.nanmax(up)) if np.isfinite(up).any() else 1.0,
                                  1e-3) * 1.15))
    ax.yaxis.set_major_formatter(PercentFormatter(xmax=1.0))
    ax.set_xlabel(x.label)
    ax.set_ylabel("P(failure)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return finish_figure(fig, path)


def plot_metric_map(table: pd.DataFrame, axes: Sequence[GridAxis], column: str, path=None):
    """``table[column]`` (a metric's statistic over each cell's healthy runs) as a heat map over
    two axes, each cell annotated with the value and the failed runs it excludes; over one
    axis, the value against the axis values."""
    if len(axes) == 2:
        x, y = axes

        def fmt(r):
            excl = f"\n({r['n_excluded']} failed excl.)" if r["n_excluded"] else ""
            return (format_number(r[column]) + excl) if r["n"] else "no runs"

        return _heat_map(table, x, y, column, _texts(table, x, y, fmt), cmap="viridis",
                         vmin=None, vmax=None, cbar=column, dark_high=False,
                         title=f"{column} per cell over its healthy runs\n(failed runs "
                               "excluded and counted)", path=path)
    (x,) = axes
    t = table.sort_values(x.column, kind="mergesort")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    xv, v = t[x.column].to_numpy(float), t[column].to_numpy(float)
    ax.plot(xv, v, "o-")
    for xi, vi, e in zip(xv, v, t["n_excluded"], strict=True):
        if e and np.isfinite(vi):
            ax.annotate(f"{e} excl.", (xi, vi), textcoords="offset points", xytext=(5, 5),
                        fontsize=7)
    ax.set_xlabel(x.label)
    ax.set_ylabel(f"{column} (healthy runs)")
    ax.grid(alpha=0.3)
    return finish_figure(fig, path)
