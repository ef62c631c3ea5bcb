"""Plots (matplotlib, headless) of single runs, and the campaign report (``marv report``).

The campaign report reads a results directory (:mod:`marv_jax.store.results`) and writes
``DIR/report/summary.md`` with its PNGs and CSVs. Every number comes from
:mod:`marv_jax.analysis.stats`; the functions below also serve the notebooks, which compute nothing
of
their own. Failed runs (status other than ``'ok'``, or a non-finite metric) never enter a mean,
percentile or tolerance bound and are always shown beside them; exceedance probabilities count
them as exceedances; empirical CDFs put them at ``+inf`` (the curve ends below 1).

A grid campaign (``sampler: grid``) also gets a "Map" section: P(failure) per cell of two grid
axes with its one-sided Clopper–Pearson upper bound (``map.csv``, ``map_failure.png``; a line
plot for one axis), and optionally a metric's statistic per cell (``map_metric.png``).
"""

from __future__ import annotations

import itertools
import math
import sys
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

if "ipykernel" not in sys.modules:  # files from the command line; a notebook keeps its backend
    matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402

from marv_jax.analysis import stats  # noqa: E402
from marv_jax.numerics.columns import METRIC_LABELS, UPPER_BOUNDED  # noqa: E402
from marv_jax.store.results import failed_mask  # noqa: E402

WIND_COLUMNS = ("wind_x_mps", "wind_y_mps", "wind_z_mps")
TURBULENCE_COLUMNS = ("turb_u_mps", "turb_v_mps", "turb_w_mps")
STROKE_M = 0.55  # actuator.r_stop_m by default: the physical stroke of the moving mass
STROKE_COLUMNS = ("stroke_m", "r_stop_m")  # a trajectory frame may carry its own stroke


def _spans(t: np.ndarray, mask: np.ndarray) -> list[tuple[float, float]]:
    """(start, width) of each run of True in ``mask``, widened by half a sample on each side
    (so that a single clipped sample still shows)."""
    if not mask.any():
        return []
    half = 0.5 * float(np.median(np.diff(t))) if t.size > 1 else 0.5
    edges = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    starts, stops = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0] - 1
    return [(t[a] - half, t[b] - t[a] + 2 * half) for a, b in zip(starts, stops, strict=True)]


def _command_time(df: pd.DataFrame) -> float:
    """The first sample where the roll command moves (NaN when it never does)."""
    cmd = df["roll_cmd_deg"].to_numpy(dtype=float)
    moved = np.nonzero(np.abs(cmd - cmd[0]) > 1e-12)[0]
    return float(df["t_s"].to_numpy()[moved[0]]) if moved.size else math.nan


def plot_trajectory(df: pd.DataFrame, path=None, title: str = "", *,
                    stroke_m: float = STROKE_M):
    """Main signals of one run: roll, its reference and command; tracking error γ − γ̄; mass
    position; α/β; q; altitude; and, when the frame has them (``io.trajectory_frame``), the
    total wind (ground axes) and the turbulence u, v, w. Returns the figure (saved and closed
    when ``path``).

    The mass panel shows r and r_c clipped to the stroke ±``stroke_m`` (a ``stroke_m`` or
    ``r_stop_m`` column of ``df`` takes precedence), with the stretches where r_c was clipped
    shaded: a run that loses control commands r_c of hundreds of metres, which would flatten
    the rest of the plot.
    """
    for col in STROKE_COLUMNS:
        if col in df.columns and np.isfinite(df[col].to_numpy(dtype=float)).any():
            stroke_m = float(np.nanmax(np.abs(df[col].to_numpy(dtype=float))))
            break
    windy = all(c in df.columns for c in WIND_COLUMNS + TURBULENCE_COLUMNS)
    rows = 4 if windy else 3
    fig, ax = plt.subplots(rows, 2, figsize=(11, 2.9 * rows + 0.4), sharex=True)
    t = df["t_s"].to_numpy(dtype=float)
    t_cmd = _command_time(df)
    ax[0, 0].plot(t, df["roll_deg"], label="roll γ")
    ax[0, 0].plot(t, df["roll_ref_deg"], "--", label="reference γ̄")
    ax[0, 0].plot(t, df["roll_cmd_deg"], ":", label="command γ_c")
    ax[0, 0].set_ylabel("roll [deg]")
    track = (df["roll_deg"] - df["roll_ref_deg"]).to_numpy(dtype=float)
    after = t >= t_cmd if np.isfinite(t_cmd) else np.zeros(t.shape, bool)
    peak = float(np.nanmax(np.abs(track[after]))) if after.any() else math.nan
    ax[0, 1].plot(t, track, color="C0",
                  label=f"max |γ − γ̄| after t_c: {format_number(peak)}°")
    ax[0, 1].axhline(0.0, color="k", lw=0.6)
    ax[0, 1].set_ylabel("tracking error γ − γ̄ [deg]\n(max_tracking_error_deg)")
    for a in ax[0]:
        if np.isfinite(t_cmd):
            a.axvline(t_cmd, color="0.4", ls="-.", lw=0.8, label=f"t_c = {t_cmd:.3g} s")
        a.legend(loc="best", fontsize=7)

    m = ax[1, 0]
    r = df["mass_z_m"].to_numpy(dtype=float)
    rc = df["mass_cmd_z_m"].to_numpy(dtype=float)
    q = df["mass_y_m"].to_numpy(dtype=float)
    clipped = ~(np.abs(rc) <= stroke_m)  # NaN counts as clipped
    r_out = ~(np.abs(r) <= stroke_m)
    m.plot(t, np.clip(r, -stroke_m, stroke_m), label="r (z)")
    m.plot(t, np.clip(rc, -stroke_m, stroke_m), ":", label="r_c")
    m.plot(t, np.clip(q, -stroke_m, stroke_m), label="q (y)")
    if clipped.any() or r_out.any() or (np.abs(q) > stroke_m).any():
        for s in (-stroke_m, stroke_m):
            m.axhline(s, color="k", ls="--", lw=0.7,
                      label=f"stroke ±{stroke_m:g} m" if s > 0 else None)
        m.set_ylim(-1.15 * stroke_m, 2.0 * stroke_m)  # headroom above for the legend
    spans = _spans(t, clipped)
    if spans:
        finite = np.abs(rc[np.isfinite(rc)])
        worst = f" (max |r_c| {format_number(float(finite.max()))} m)" if finite.size else ""
        m.broken_barh(spans, (0, 1), transform=m.get_xaxis_transform(), color="C3",
                      alpha=0.15, label=f"r_c clipped to the stroke{worst}")
    if r_out.any():
        m.plot(t[r_out], np.clip(r[r_out], -stroke_m, stroke_m), "x", color="C3", ms=3,
               label="r past the stroke (clipped)")
    m.set_ylabel("mass position [m]")
    m.legend(loc="upper center" if spans or r_out.any() else "best", fontsize=7, ncol=2,
             framealpha=0.9)

    ax[1, 1].plot(t, df["alpha_deg"], label="α")
    ax[1, 1].plot(t, df["beta_deg"], label="β")
    ax[1, 1].set_ylabel("[deg]")
    ax[1, 1].legend(loc="best", fontsize=7)
    ax[2, 0].plot(t, df["q_pa"] / 1e3)
    ax[2, 0].set_ylabel("q [kPa]")
    ax[2, 1].plot(t, df["alt_m"] / 1e3)
    ax[2, 1].set_ylabel("altitude [km]")
    if windy:
        for a, cols, names, ylabel in (
                (ax[3, 0], WIND_COLUMNS, ("w_x", "w_y", "w_z"), "total wind, ground axes [m/s]"),
                (ax[3, 1], TURBULENCE_COLUMNS, ("u", "v", "w"), "turbulence [m/s]")):
            calm = True
            for c, name in zip(cols, names, strict=True):
                v = df[c].to_numpy(dtype=float)
                calm &= not np.any(np.abs(v) > 0)
                a.plot(t, v, lw=1.0, label=name)
            a.set_ylabel(ylabel)
            a.legend(loc="best", fontsize=7, ncol=3)
            if calm:
                a.text(0.5, 0.75, "none (zero throughout)", transform=a.transAxes, ha="center",
                       va="center", fontsize=9, color="0.4")
    for a in ax[-1]:
        a.set_xlabel("t [s]")
    for a in ax.flat:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    return _finish(fig, path)


# =================================================================================================
# Campaign report
# =================================================================================================

PAPER_OVERSHOOT_LIMITS_PCT = (1.75, 2.25)  # the paper's nominal/wind and dispersed peaks (§5)
def plot_case_overlay(trajectories: dict[str, pd.DataFrame], path, title: str = "",
                      window_s: float = 8.0) -> None:
    """Roll response and tracking error γ − γ̄ of several cases overlaid (paper Figs. 3–8).

    Time is measured from each case's command time (its first sample where the command moves),
    so cases triggered at different times line up; ``window_s`` seconds are shown.
    """
    fig, ax = plt.subplots(2, 1, figsize=(9, 7), sharex=True)
    for label, df in trajectories.items():
        cmd = df["roll_cmd_deg"].to_numpy()
        moved = np.nonzero(np.abs(cmd - cmd[0]) > 1e-12)[0]
        t0 = df["t_s"].to_numpy()[moved[0] - 1] if moved.size and moved[0] > 0 else 0.0
        t = df["t_s"].to_numpy() - t0
        keep = (t >= -0.2) & (t <= window_s)
        ax[0].plot(t[keep], df["roll_deg"].to_numpy()[keep], lw=1, label=label)
        ax[1].plot(t[keep], (df["roll_deg"] - df["roll_ref_deg"]).to_numpy()[keep], lw=1)
    ax[0].set_ylabel("roll γ [deg]")
    ax[1].set_ylabel("tracking error γ − γ̄ [deg]")
    ax[1].set_xlabel("time from command [s]")
    if len(trajectories) <= 12:
        ax[0].legend(fontsize=7, ncol=2)
    for a in ax:
        a.grid(alpha=0.3)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


DEFAULT_TOLERANCE = ((0.95, 0.95), (0.99, 0.90))  # (coverage, confidence) of the Wilks bounds
QUANTILES = (0.5, 0.9, 0.99, 0.9973)
KEY_METRICS = ("overshoot_pct", "settling_time_s", "rise_time_s", "steady_state_error_deg",
               "peak_mass_offset_m", "saturation_time_s", "max_alpha_deg")
CONFIDENCE = 0.95  # of the Clopper–Pearson intervals and the DKW band
TOP_INPUTS = 5  # rows per key metric in the sensitivity tables of summary.md
OVERSHOOT = "overshoot_pct"


def _label(cov: float, conf: float) -> str:
    return f"{cov * 100:g}/{conf * 100:g}"


def format_number(v: Any) -> str:
    """How summary.md writes a number: 4 significant digits, 'n/a' for NaN, '+inf'."""
    if v is None:
        return "n/a"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:.4g}"


def _failed_text(by_status: dict[str, int]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted(by_status.items(), key=lambda kv: -kv[1])) \
        or "none"


# --- tables ---------------------------------------------------------------------------------------

# Per-run columns that are not statistics: the time of the failure and of the onset of trouble
# (NaN for healthy runs by design) and the onset labels (strings). results.metric_columns leaves
# the times out; the report checks again, so that none of them is ever summarised.
NOT_METRICS = ("status_time_s", "onset_s", "onset_phase", "onset_cause", "onset_cause_code")


def numeric_metrics(runs: pd.DataFrame, metrics: Sequence[str]) -> list[str]:
    """``metrics`` without :data:`NOT_METRICS` and without non-numeric (or boolean) columns."""
    return [m for m in metrics if m not in NOT_METRICS and m in runs.columns
            and pd.api.types.is_numeric_dtype(runs[m])
            and not pd.api.types.is_bool_dtype(runs[m])]

def metric_summaries(runs: pd.DataFrame, metrics: Sequence[str],
                     tolerance: Sequence[tuple[float, float]] = DEFAULT_TOLERANCE
                     ) -> dict[str, dict]:
    """:func:`stats.summarize` of every metric (failed runs kept apart, counted by status)."""
    return {m: stats.summarize(runs[m].to_numpy(dtype=float), runs["status"].to_numpy(),
                               quantiles=QUANTILES, bounds=tuple(tolerance))
            for m in metrics}


def percentile_table(runs: pd.DataFrame, metrics: Sequence[str],
                     tolerance: Sequence[tuple[float, float]] = DEFAULT_TOLERANCE,
                     summaries: dict[str, dict] | None = None) -> pd.DataFrame:
    """One row per metric: count, failed (and by status), healthy-run mean, std, percentiles,
    max, and each Wilks bound with its order (NaN value and order 0 when not enough runs)."""
    summaries = summaries or metric_summaries(runs, metrics, tolerance)
    rows = []
    for m, s in summaries.items():
        row = {"metric": m, "count": s["count"], "failed": s["failed"],
               "failed_by_status": _failed_text(s["failed_by_status"]), "n_ok": s["n_ok"]}
        for key in ("mean", "std", *[f"p{q * 100:g}" for q in QUANTILES], "max"):
            row[key] = s[key]
        for cov, conf in tolerance:
            tb = s[f"ub_{_label(cov, conf)}"]
            row[f"ub_{_label(cov, conf)}"] = tb.value
            row[f"order_{_label(cov, conf)}"] = tb.order
        rows.append(row)
    return pd.DataFrame(rows).set_index("metric")


def status_table(runs: pd.DataFrame, confidence: float = CONFIDENCE) -> pd.DataFrame:
    """Runs per status with the two-sided Clopper–Pearson interval of each status's probability
    and the one-sided upper bound; the last row, ``any failure``, pools every status but 'ok'."""
    n = len(runs)
    counts = runs["status"].astype(str).value_counts()
    order = (["ok"] if "ok" in counts else []) + [s for s in counts.index if s != "ok"]
    rows = [(s, int(counts[s])) for s in order]
    rows.append(("any failure", int(failed_mask(runs).sum())))
    out = []
    for name, k in rows:
        lo, hi = stats.clopper_pearson(k, n, confidence, two_sided=True)
        _, up = stats.clopper_pearson(k, n, confidence)
        out.append({"status": name, "runs": k, "fraction": k / n, "cp_low": lo, "cp_high": hi,
                    "upper": up})
    return pd.DataFrame(out).set_index("status")


def exceedance_table(runs: pd.DataFrame, metric: str, limits: Sequence[float],
                     confidence: float = CONFIDENCE, labels: Sequence[str] | None = None
                     ) -> pd.DataFrame:
    """P(metric > limit) for each limit, failed runs counted as exceedances
    (:func:`stats.exceedance`), with the two-sided Clopper–Pearson interval and the one-sided
    upper bound at ``confidence``."""
    bad = failed_mask(runs, metric)
    ok = runs[metric].to_numpy(dtype=float)[~bad]
    out = []
    for i, limit in enumerate(limits):
        if not np.isfinite(limit):
            continue
        ex = stats.exceedance(ok, float(limit), confidence, n_failed=int(bad.sum()))
        lo, hi = stats.clopper_pearson(ex["k"], ex["n"], confidence, two_sided=True)
        out.append({"limit": labels[i] if labels else format_number(limit),
                    "value": float(limit), "k": ex["k"], "n": ex["n"],
                    "n_failed": ex["n_failed"], "p_hat": ex["p_hat"], "cp_low": lo,
                    "cp_high": hi, "upper": ex["upper"]})
    return pd.DataFrame(out)


def tolerance_metrics(runs: pd.DataFrame, metrics: Sequence[str]
                      ) -> tuple[list[str], dict[str, str]]:
    """The metrics whose upper tolerance bound means something, and why each other is left out:
    not bounded above as a requirement (``columns.UPPER_BOUNDED``: ``min_alt_m`` is bounded
    below, ``command_time_s`` is a condition of the run), or the same value in every healthy run
    (a bound of a constant says nothing: e.g. no run reached the mass-offset limit)."""
    shown, skipped = [], {}
    for m in metrics:
        ok = runs[m].to_numpy(dtype=float)[~failed_mask(runs, m)]
        if m not in UPPER_BOUNDED:
            skipped[m] = "not an upper-bounded requirement"
        elif ok.size and np.all(ok == ok[0]):
            skipped[m] = f"the same value in every healthy run ({format_number(ok[0])})"
        else:
            shown.append(m)
    return shown, skipped


def tolerance_table(runs: pd.DataFrame, metrics: Sequence[str],
                    tolerance: Sequence[tuple[float, float]] = DEFAULT_TOLERANCE,
                    confidence: float = CONFIDENCE,
                    summaries: dict[str, dict] | None = None) -> pd.DataFrame:
    """One row per (metric, bound): the Wilks bound on the healthy runs (as in
    :func:`stats.summarize`), its order, the same bound with failed runs counted as +inf (what
    ``marv check`` gates on), and the exact interval of P(metric > bound or failed)."""
    summaries = summaries or metric_summaries(runs, metrics, tolerance)
    rows = []
    for m in metrics:
        s = summaries[m]
        bad = failed_mask(runs, m)
        x_all = runs[m].to_numpy(dtype=float).copy()
        x_all[bad] = np.inf
        ok = x_all[~bad]
        for cov, conf in tolerance:
            tb = s[f"ub_{_label(cov, conf)}"]
            tb_all = stats.upper_tolerance_bound(x_all, cov, conf)
            row = {"metric": m, "bound": _label(cov, conf), "value": tb.value,
                   "order": tb.order, "n": tb.n, "needed": tb.needed,
                   "achieved_confidence": tb.achieved_confidence, "enough": tb.enough,
                   "text": (f"{format_number(tb.value)} (order {tb.order} of {tb.n})"
                            if tb.enough else f"not enough runs: needs {tb.needed} (have "
                            f"{tb.n})"),
                   "value_with_failures": tb_all.value,
                   "k": np.nan, "n_exc": np.nan, "p_hat": np.nan, "cp_low": np.nan,
                   "cp_high": np.nan, "upper": np.nan}
            if tb.enough and np.isfinite(tb.value):
                ex = stats.exceedance(ok, tb.value, confidence, n_failed=int(bad.sum()))
                lo, hi = stats.clopper_pearson(ex["k"], ex["n"], confidence, two_sided=True)
                row.update(k=ex["k"], n_exc=ex["n"], p_hat=ex["p_hat"], cp_low=lo, cp_high=hi,
                           upper=ex["upper"])
            rows.append(row)
    return pd.DataFrame(rows)


def _healthy_outputs(runs: pd.DataFrame, metrics: Sequence[str]) -> pd.DataFrame:
    """Metric columns with failed runs (any status but 'ok') and non-finite values as NaN."""
    out = runs[list(metrics)].astype(float).copy()
    out[~np.isfinite(out.to_numpy())] = np.nan
    out.loc[failed_mask(runs)] = np.nan
    return out


def sensitivity_matrices(runs: pd.DataFrame, inputs: Sequence[str], metrics: Sequence[str]
                         ) -> tuple[pd.DataFrame, pd.DataFrame]:
    """Spearman ρ and PRCC of every input (rows) against every metric (columns), on the
    healthy runs of each metric."""
    X = runs[list(inputs)].astype(float)
    Y = _healthy_outputs(runs, metrics)
    return stats.spearman(X, Y), stats.prcc(X, Y)


def sensitivity_ranking(runs: pd.DataFrame, inputs: Sequence[str], metric: str = OVERSHOOT
                        ) -> pd.DataFrame:
    """Inputs ranked by |PRCC| on ``metric`` over the healthy runs
    (:func:`stats.sensitivity_ranking`); an empty table when there are no inputs."""
    if not inputs:
        return pd.DataFrame(columns=["input", "spearman", "prcc", "abs_prcc"])
    X = runs[list(inputs)].astype(float)
    return stats.sensitivity_ranking(X, _healthy_outputs(runs, [metric]), metric)


def worst_runs(runs: pd.DataFrame, metric: str = OVERSHOOT, n: int = 10,
               inputs: Sequence[str] = (), *, extra: Sequence[str] = ()) -> pd.DataFrame:
    """The ``n`` worst runs by ``metric``, failed runs ranked first (as +inf, the convention of
    ``marv check``): sample_id, status, the ``extra`` columns (e.g. the onset labels), the
    metric and the given inputs."""
    key = runs[metric].to_numpy(dtype=float).copy()
    key[failed_mask(runs, metric)] = np.inf
    idx = np.argsort(-key, kind="mergesort")[:n]
    cols = ["sample_id", "status", *[c for c in extra if c != metric], metric]
    cols += [c for c in inputs if c not in cols]
    return runs.iloc[idx][cols].reset_index(drop=True)


# --- failure modes: status × onset (docs/model.md §10a) -------------------------------------------

ONSET_PHASE, ONSET_CAUSE = "onset_phase", "onset_cause"
BEFORE_COMMAND = "before_command"
_PHASE_ORDER = ("before_command", "after_command", "none")  # metrics.ONSET_PHASES, this order
_CAUSE_ORDER = ("tracking", "rate_limit", "none")
FAILURE_MODES_FILE = "failure_modes.csv"


def _labels(runs: pd.DataFrame, column: str) -> pd.Series:
    """A string label column (missing values and absent columns read 'none')."""
    if column not in runs.columns:
        return pd.Series("none", index=runs.index)
    return runs[column].astype(object).where(runs[column].notna(), "none").astype(str)


def _ordered(values, order: Sequence[str]) -> list[str]:
    present = list(dict.fromkeys(values))
    return [v for v in order if v in present] + sorted(v for v in present if v not in order)


def failure_modes_table(runs: pd.DataFrame) -> pd.DataFrame | None:
    """Runs per status (rows) and onset phase × cause (columns ``phase: cause``; ``none`` when
    no trouble began), with a ``runs`` total, the failed statuses first (most runs first), then
    ``ok``, then the rows ``any failure`` and ``all runs``. Only the combinations that occur
    are columns. None when ``runs`` has no ``onset_phase`` column (results written before the
    onset was recorded). Without ``onset_cause`` the columns are the phases alone."""
    if ONSET_PHASE not in runs.columns:
        return None
    status = runs["status"].astype(str)
    phase = _labels(runs, ONSET_PHASE)
    if ONSET_CAUSE in runs.columns:
        cause = _labels(runs, ONSET_CAUSE)
        key = np.where(phase == "none", "none", phase + ": " + cause)
        combos = [(p, c) for p in _ordered(phase, _PHASE_ORDER)
                  for c in _ordered(cause, _CAUSE_ORDER)]
        columns = [p if p == "none" else f"{p}: {c}" for p, c in combos]
        columns = list(dict.fromkeys(c for c in columns if (key == c).any()))
    else:
        key = phase.to_numpy()
        columns = _ordered(phase, _PHASE_ORDER)
    table = pd.crosstab(status, pd.Series(key, index=runs.index, name="onset"))
    table = table.reindex(columns=columns, fill_value=0)
    counts = status.value_counts()
    order = [s for s in counts.index if s != "ok"] + (["ok"] if "ok" in counts else [])
    table = table.reindex(order, fill_value=0)
    failed = table.loc[[s for s in order if s != "ok"]].sum()
    table.loc["any failure"] = failed
    table.loc["all runs"] = table.loc[order].sum()
    table["runs"] = table.sum(axis=1)
    table.index.name = "status"
    table.columns.name = None
    return table.astype(int)


def failure_mode_counts(runs: pd.DataFrame) -> dict[str, Any] | None:
    """The headline numbers of the failure-modes section: ``failed``, ``failed_before_command``
    (failed runs whose trouble began before the command), ``failed_after_command``,
    ``failed_no_onset``, ``with_onset`` (all runs), ``healthy_with_onset`` and the sample ids
    of ``failed_before_ids``. None without an ``onset_phase`` column."""
    if ONSET_PHASE not in runs.columns:
        return None
    bad = failed_mask(runs)
    phase = _labels(runs, ONSET_PHASE).to_numpy()
    onset = phase != "none"
    before = bad & (phase == BEFORE_COMMAND)
    return {"failed": int(bad.sum()), "failed_before_command": int(before.sum()),
            "failed_after_command": int((bad & (phase == "after_command")).sum()),
            "failed_no_onset": int((bad & ~onset).sum()), "with_onset": int(onset.sum()),
            "healthy_with_onset": int((~bad & onset).sum()),
            "failed_before_ids": runs["sample_id"].to_numpy()[before].tolist()
            if "sample_id" in runs.columns else []}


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
           f"- failed runs: {c['failed']}; trouble began before the command: "
           f"**{c['failed_before_command']}**"
           + (f" (sample {shown})" if ids else "")
           + f"; after the command: {c['failed_after_command']}; no onset: "
           f"{c['failed_no_onset']}",
           f"- runs with an onset: {c['with_onset']} of {n} (healthy: "
           f"{c['healthy_with_onset']})", ""]
    md += [_md(["status", *table.columns],
               [(s, *[int(v) for v in r]) for s, r in table.iterrows()]), ""]
    return md


# --- plots ----------------------------------------------------------------------------------------

def _finish(fig, path) -> Any:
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


def plot_overshoot_histogram(runs: pd.DataFrame, path=None, *, metric: str = OVERSHOOT,
                             limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT,
                             tolerance: tuple[float, float] = (0.99, 0.90)):
    """Histogram of the healthy runs, zoomed on them, with the Wilks bound over the healthy runs
    and with the failed runs at +∞ (both labelled, the numbers of summary.md), the paper's
    limits as lines when in range or as a note when far off-scale; the failed runs are counted
    in the legend and never set an axis. Returns the figure (saved and closed when ``path``)."""
    bad = failed_mask(runs, metric)
    ok = runs[metric].to_numpy(dtype=float)[~bad]
    tb, tb_all, text, text_all = _bound_labels(runs, metric, tolerance)
    fig, ax = plt.subplots(figsize=(8, 4.8))
    if ok.size:
        ax.hist(ok, bins=min(60, max(10, int(np.sqrt(ok.size)) * 2)), color="C0", alpha=0.8,
                edgecolor="white", label=f"healthy runs (n = {ok.size})")
    marks = []
    if tb.enough:
        ax.axvline(tb.value, color="C3", lw=1.6, label=text)
        marks.append(tb.value)
    else:
        ax.plot([], [], color="C3", label=text)
    if bad.any():
        if tb_all.enough and np.isfinite(tb_all.value):
            ax.axvline(tb_all.value, color="C3", ls="--", lw=1.3, label=text_all)
            marks.append(tb_all.value)
        else:
            ax.plot([], [], color="C3", ls="--", label=text_all + (" (+∞: too many failures)"
                                                                   if tb_all.enough else ""))
        by = stats.summarize(runs[metric].to_numpy(dtype=float),
                             runs["status"].to_numpy())["failed_by_status"]
        ax.plot([], [], ls="none", marker="x", color="C3",
                label=f"{int(bad.sum())} failed runs, not drawn ({_failed_text(by)})")
    _zoom(ax, ok, marks, limits, metric, show_limits=True)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("runs")
    ax.set_title(f"{metric}: {len(runs)} runs, {int(bad.sum())} failed", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return _finish(fig, path)


def plot_ecdf(runs: pd.DataFrame, path=None, *, metric: str = OVERSHOOT,
              confidence: float = CONFIDENCE,
              limits: Sequence[float] = PAPER_OVERSHOOT_LIMITS_PCT,
              tolerance: tuple[float, float] = (0.99, 0.90)):
    """Empirical CDF over *all* runs, failed runs at +∞ (the curve ends at 1 − failed/n, a
    labelled line), with the simultaneous DKW band at ``confidence``; zoomed on the healthy
    runs and the cov/conf bounds, the paper's limits as lines or an off-scale note."""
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
    marks = []
    for bound, label, style in ((tb, text, "-"), (tb_all, text_all, "--")):
        if style == "--" and not bad.any():
            continue
        if bound.enough and np.isfinite(bound.value):
            ax.axvline(bound.value, color="C3", ls=style, lw=1.2, label=label)
            marks.append(bound.value)
        else:
            ax.plot([], [], color="C3", ls=style, label=label + (" (+∞: too many failures)"
                                                                 if bound.enough else ""))
    if bad.any():
        ax.axhline(1 - bad.sum() / len(x), color="C3", ls=":", lw=1.2,
                   label=f"1 − failed/n = {1 - bad.sum() / len(x):.4f} "
                         f"({int(bad.sum())} failed runs at +∞)")
    _zoom(ax, x[~bad], marks, limits, metric, show_limits=metric == OVERSHOOT)
    ax.set_ylim(-0.02, 1.02)
    ax.set_xlabel(metric_label(metric))
    ax.set_ylabel("fraction of runs ≤ x")
    ax.set_title(f"{metric}: empirical CDF", fontsize=10)
    ax.legend(loc="lower right", fontsize=8)
    ax.grid(alpha=0.3)
    return _finish(fig, path)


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
    return _finish(fig, path)


def plot_sensitivity_scatter(runs: pd.DataFrame, inputs: Sequence[str], path=None, *,
                             metric: str = OVERSHOOT, k: int = 3,
                             ranking: pd.DataFrame | None = None):
    """``metric`` against the ``k`` most influential inputs (by |PRCC|); failed runs with a
    finite value are marked ×. None when there are no inputs."""
    if not inputs:
        return None
    ranking = sensitivity_ranking(runs, inputs, metric) if ranking is None else ranking
    top = ranking.dropna(subset=["prcc"]).head(k)
    if top.empty:
        top = ranking.head(k)
    bad = failed_mask(runs, metric)
    y = runs[metric].to_numpy(dtype=float)
    fig, axes = plt.subplots(1, len(top), figsize=(4.2 * len(top), 4), squeeze=False)
    for ax, (_, row) in zip(axes[0], top.iterrows(), strict=True):
        x = runs[row["input"]].to_numpy(dtype=float)
        ax.scatter(x[~bad], y[~bad], s=8, alpha=0.6, color="C0", label="healthy")
        fin = bad & np.isfinite(y)
        if fin.any():
            ax.scatter(x[fin], y[fin], s=20, marker="x", color="C3", label="failed")
        ax.set_xlabel(row["input"])
        ax.set_title(f"ρ = {format_number(row['spearman'])}, PRCC = "
                     f"{format_number(row['prcc'])}", fontsize=9)
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(metric_label(metric))
    if bad.any():
        axes[0][0].legend(fontsize=8)
    return _finish(fig, path)


# --- derivative-based sensitivity (stored by marv dgsm) -------------------------------------------

DGSM_FILE = "dgsm.csv"


def dgsm_table(indices: pd.DataFrame, ranking: pd.DataFrame | None) -> pd.DataFrame:
    """DGSM indices (``marv dgsm``: ``studies.dgsm.dgsm_indices``, read from the store) beside the
    Monte-Carlo ranking of the same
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
          "`jax.grad` through the RK4 scan at scrambled Sobol' points of the dispersion box, "
          "every bounded input **uniform** on its [lo, hi] (a normal entry over mean ± kσ, a "
          "relative group by its shared factor). ν = E[(∂f/∂x)²] in (metric / input unit)²; "
          "'S_T bound' = (hi − lo)² ν / (π² Var f) is an upper bound on the input's total "
          "Sobol' index (1.22 S_T for a linear effect, far above S_T for a strongly non-linear "
          "one; a bound ≥ 1 says nothing); μ* = E|∂f/∂x| (hi − lo) in metric units. DGSM "
          f"rank 1 = largest bound. Spearman ρ and the PRCC rank are those of `{m}` over the "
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
    md += [_md(["DGSM rank", "input", "lo", "hi", "ν", "S_T bound", "μ*", "Spearman ρ",
                "rank by \\|ρ\\|", "PRCC rank"],
               [("n/a" if pd.isna(r.rank) else int(r.rank), r.input, r.lo, r.hi, r.nu,
                 r.bound_st, r.mu_star, r.spearman,
                 "n/a" if pd.isna(r.rank_spearman) else int(r.rank_spearman),
                 "n/a" if pd.isna(r.rank_prcc) else int(r.rank_prcc))
                for r in table.itertuples()]), ""]
    return md


# --- grid campaigns: P(failure) per cell (the "Map" section) --------------------------------------

MAP_FILE = "map.csv"
MAP_FAILURE_PNG = "map_failure.png"
MAP_METRIC_PNG = "map_metric.png"
MAP_STATS = ("mean", "p50", "p90", "p99", "max")
_MAP_QUANTILES = (0.5, 0.9, 0.99)  # stats.summarize keys p50, p90, p99
_MAP_TABLE_CELLS = 400  # summary.md shows the cells as a table up to this many


@dataclass(frozen=True)
class GridAxis:
    """One axis of a grid campaign (a ``dist: grid`` dispersion, from the manifest)."""

    column: str  # the results column of its value: the path, or group.<name> for a group
    paths: tuple[str, ...]
    values: tuple[float, ...]

    @property
    def label(self) -> str:
        if self.column in self.paths:
            return self.column
        return f"{self.column} ({', '.join(self.paths)})"

    def names(self) -> set[str]:
        """What ``--map`` may call it: its column, any of its paths, a group's name."""
        out = {self.column, *self.paths}
        if self.column.startswith("group."):
            out.add(self.column.removeprefix("group."))
        return out


def manifest_sampler(manifest: dict) -> str | None:
    campaign = manifest.get("campaign") if isinstance(manifest.get("campaign"), dict) else {}
    return manifest.get("sampler", campaign.get("sampler"))


def grid_axes(manifest: dict) -> list[GridAxis]:
    """The axes of a grid campaign, in list order, read from its manifest (the resolved
    campaign's ``dispersions``); empty when the manifest's sampler is not ``grid``."""
    if manifest_sampler(manifest) != "grid":
        return []
    dispersions = (manifest.get("campaign") or {}).get("dispersions")
    out = []
    for i, d in enumerate(dispersions if isinstance(dispersions, list) else []):
        if not isinstance(d, dict) or d.get("dist") != "grid":
            continue
        if d.get("path") is not None:
            column, paths = str(d["path"]), (str(d["path"]),)
        else:  # a group: one column group.<name> (sampling.dimensions names an unnamed one g<i>)
            paths = tuple(str(p) for p in d.get("paths") or ())
            column = f"group.{d.get('group') or f'g{i}'}"
        out.append(GridAxis(column, paths, tuple(float(v) for v in d.get("values") or ())))
    return out


def select_map_axes(axes: Sequence[GridAxis], spec: str | Sequence[str] | None,
                    sampler: str | None = "grid") -> list[GridAxis]:
    """The axes of the map: ``spec`` = 'X,Y' (or one name; YAML paths, or a group's name),
    default the first two axes. Raises ResultsError naming an unknown axis."""
    from marv_jax.store.results import ResultsError

    if spec is None:
        return list(axes[:2])
    names = [s.strip() for s in (spec.split(",") if isinstance(spec, str) else spec)]
    if not axes:
        raise ResultsError(f"--map: these results are not a grid campaign (sampler "
                           f"{sampler or '?'}): there is no grid axis to map")
    if not 1 <= len(names) <= 2 or not all(names):
        raise ResultsError(f"--map: {','.join(names)!r}: give one or two grid axes, X,Y")
    known = ", ".join(a.label for a in axes)
    chosen = []
    for name in names:
        hit = [a for a in axes if name in a.names()]
        if not hit:
            raise ResultsError(f"--map: '{name}' is not a grid axis of this campaign (its "
                               f"axes: {known})")
        if hit[0] in chosen:
            raise ResultsError(f"--map: '{name}' is given twice")
        chosen.append(hit[0])
    return chosen


def map_table(runs: pd.DataFrame, axes: Sequence[GridAxis], metric: str | None = None,
              stat: str = "mean", confidence: float = CONFIDENCE) -> pd.DataFrame:
    """One row per cell of ``axes`` (row-major over their values in list order, the last axis
    fastest), aggregated over the other grid axes and every repeat: the axis values, ``n``
    runs, ``failures`` (``results.failed_mask``: status other than 'ok'), ``p_hat`` and
    ``cp_upper``, the one-sided Clopper–Pearson upper bound at ``confidence`` (NaN for a cell
    without runs). With ``metric``: ``<metric>_<stat>`` over the cell's healthy runs
    (``stats.summarize``: status 'ok' and a finite value) and ``n_excluded``, the others."""
    from marv_jax.store.results import failed_mask

    bad = failed_mask(runs)
    keys = [runs[a.column].to_numpy(dtype=float) for a in axes]
    values = runs[metric].to_numpy(dtype=float) if metric else None
    status = runs["status"].astype(str).to_numpy()
    rows = []
    for combo in itertools.product(*[a.values for a in axes]):
        sel = np.ones(len(runs), dtype=bool)
        for key, v in zip(keys, combo, strict=True):
            sel &= key == v
        n, k = int(sel.sum()), int(bad[sel].sum())
        row: dict[str, Any] = {a.column: v for a, v in zip(axes, combo, strict=True)}
        row.update(n=n, failures=k, p_hat=k / n if n else math.nan,
                   cp_upper=stats.clopper_pearson(k, n, confidence)[1] if n else math.nan)
        if metric:
            s = stats.summarize(values[sel], status[sel], quantiles=_MAP_QUANTILES, bounds=())
            row[f"{metric}_{stat}"] = s[stat]
            row["n_excluded"] = s["failed"]
        rows.append(row)
    return pd.DataFrame(rows)


def _pct_text(p: float) -> str:
    """A probability in percent, 2 significant digits ('15 %', '0.84 %', '100 %')."""
    if not np.isfinite(p):
        return "n/a"
    v = 100.0 * p
    return f"{v:.0f} %" if v >= 9.95 else f"{v:.2g} %"


def _cell_text(k: int, n: int, upper: float) -> str:
    return f"{k}/{n}\n≤ {_pct_text(upper)}" if n else "no runs"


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
              dark_high: bool = True):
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
    fig.colorbar(im, ax=ax, label=cbar)
    ax.set_title(title, fontsize=9)
    return _finish(fig, path)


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
    y = ``axes[1]``), each cell annotated 'failures/runs' and '≤ upper' (the one-sided
    Clopper–Pearson bound); over one axis, p̂ against the axis values with bars up to the
    bound. Returns the figure (saved and closed when ``path``)."""
    conf = f"{confidence * 100:g} %"
    if len(axes) == 2:
        x, y = axes
        texts = _texts(table, x, y, lambda r: _cell_text(r["failures"], r["n"], r["cp_upper"]))
        peak = float(np.nanmax(table["p_hat"])) if table["n"].gt(0).any() else 0.0
        return _heat_map(table, x, y, "p_hat", texts, cmap="Reds", vmin=0.0,
                         vmax=peak if peak > 0 else 1.0, cbar="P(failure) estimate p̂",
                         title=f"P(failure) per cell: failures/runs and ≤ the one-sided\n"
                               f"{conf} Clopper–Pearson upper bound", path=path)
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
    ax.set_xlabel(x.label)
    ax.set_ylabel("P(failure)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _finish(fig, path)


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
    return _finish(fig, path)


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
          f"one-sided {pct} Clopper–Pearson upper bound. The cells are `{MAP_FILE}`.", ""]
    outside = len(runs) - int(table["n"].sum())
    if outside:
        md += [f"- **{outside} runs hold axis values outside the manifest's grid** and are in "
               "no cell", ""]
    if metric_column:
        md += [f"- `{metric_column}`: over each cell's healthy runs (status 'ok', a finite "
               f"value); {int(table['n_excluded'].sum())} failed runs excluded in all", ""]
    if len(table) <= _MAP_TABLE_CELLS:
        def cell(r):
            return (f"{r['failures']}/{r['n']} ≤ {_pct_text(r['cp_upper'])}" if r["n"]
                    else "no runs")
        if len(axes) == 2:
            x, y = axes
            by = {(r[x.column], r[y.column]): r for r in table.to_dict("records")}
            md += [_md([f"{y.label} \\ {x.label}", *[format_number(v) for v in x.values]],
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
            md += [_md(cols, rows), ""]
    md += [f"![{alt}]({name})" + "\n" for alt, name in figures]
    return md


# --- summary.md -----------------------------------------------------------------------------------

def _md(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(v):
        return format_number(v) if isinstance(v, (float, np.floating, int, np.integer)) \
            and not isinstance(v, bool) else str(v)
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def _interval(lo: float, hi: float) -> str:
    return f"[{lo:.4g}, {hi:.4g}]"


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
        md += [_md(["Sobol' rank", "input", "S1", "± S1", "S_T", "± S_T", "Spearman ρ",
                    "rank by \\|ρ\\|", "PRCC rank"], rows), ""]
    return md


def write_report(results_dir: str | Path, out: str | Path | None = None, *,
                 tolerance: Sequence[tuple[float, float]] = DEFAULT_TOLERANCE,
                 confidence: float = CONFIDENCE, sobol: str | Path | None = None,
                 map_axes: str | Sequence[str] | None = None, map_metric: str | None = None,
                 map_stat: str = "mean") -> Path:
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
    (``map_metric.png``)."""
    from marv_jax import __version__
    from marv_jax.store import results as results_mod
    from marv_jax.store.io import write_text

    res = results_mod.load(results_dir)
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
    tol_metrics, tol_skipped = tolerance_metrics(runs, metrics)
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
           f"- dispersed inputs: {len(inputs)}", f"- marv_jax {__version__}", ""]
    if res.problems:
        md += ["> **WARNING: this results directory fails verification; the numbers below may "
               "not describe the whole campaign.**", ">"]
        md += [f"> - {p}" for p in res.problems] + [""]

    md += ["## Run status", "",
           f"Probability of each status: exact two-sided {pct} Clopper–Pearson interval and the "
           f"one-sided {pct} upper bound.", ""]
    md += [_md(["status", "runs", "fraction", f"{pct} CP interval", f"one-sided {pct} upper"],
               [(s, int(r.runs), r.fraction, _interval(r.cp_low, r.cp_high), r.upper)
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
    md += [_md(["metric", "count", "failed", "failed by status", "mean", "std", *qcols, "max"],
               [(m, int(r["count"]), int(r["failed"]), r["failed_by_status"], r["mean"],
                 r["std"], *[r[c] for c in qcols], r["max"]) for m, r in ptab.iterrows()]), ""]

    md += ["## Upper tolerance bounds (Wilks, one-sided, distribution-free)", "",
           "A cov/conf bound is the r-th largest healthy value (order r, 1 = the maximum): with "
           "probability ≥ conf it lies above the cov quantile of the metric. 'with failures' is "
           "the same bound with failed runs at +inf (what `marv check` gates on). "
           f"P(exceed) is the exact {pct} Clopper–Pearson interval of P(metric > bound or run "
           "failed) over all runs, failed runs counted as exceedances, with its one-sided upper "
           "bound.", ""]
    rows = []
    for _, r in ttab.iterrows():
        exc = (f"{int(r.k)}/{int(r.n_exc)} {_interval(r.cp_low, r.cp_high)}"
               if np.isfinite(r.k) else "n/a")
        rows.append((r.metric, r.bound, r.text, format_number(r.value_with_failures)
                     if r.enough else "n/a", f"{r.achieved_confidence:.4f}" if r.enough else
                     f"{r.achieved_confidence:.4f} (of the max)", exc, r.upper))
    md += [_md(["metric", "bound", "value (order of n)", "with failures", "achieved confidence",
                f"P(exceed): k/n, {pct} CP", f"one-sided {pct} upper"], rows), ""]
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
        md += [_md(["limit [%]", "exceed or failed", "of runs", "failed", "p̂", f"{pct} CP "
                    "interval", f"one-sided {pct} upper"],
                   [(r.limit, int(r.k), int(r.n), int(r.n_failed), r.p_hat,
                     _interval(r.cp_low, r.cp_high), r.upper) for r in etab.itertuples()]), ""]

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
                   _md(["rank", "input", "Spearman ρ", "PRCC"],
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
               _md(list(wr.columns), wr.itertuples(index=False)), ""]

    md += ["## Plots", ""]
    if OVERSHOOT in metrics:
        plot_overshoot_histogram(runs, out / "overshoot_hist.png")
        plot_ecdf(runs, out / "overshoot_ecdf.png", confidence=confidence)
        md += ["![overshoot histogram](overshoot_hist.png)", "",
               "![overshoot ECDF](overshoot_ecdf.png)", ""]
        if inputs and plot_sensitivity_scatter(runs, inputs, out / "overshoot_vs_inputs.png",
                                               ranking=ranking) is not None:
            md += ["![overshoot against the most influential inputs](overshoot_vs_inputs.png)",
                   ""]
    if res.histories is not None and len(res.histories):
        plot_roll_envelope(res.histories, runs, out / "roll_envelope.png")
        md += ["![roll envelope](roll_envelope.png)", ""]
    else:
        md += [f"no `{results_mod.HISTORIES}`: the time-history envelope is skipped", ""]
    path = out / "summary.md"
    write_text(path, "\n".join(md))
    return path
