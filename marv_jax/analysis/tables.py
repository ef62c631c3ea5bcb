"""The report's tables, as DataFrames (every number from :mod:`marv_jax.analysis.stats`):
status probabilities, percentiles, Wilks tolerance bounds, exceedances of the paper's limits,
sensitivity rankings, the worst runs, failure modes (status × onset) and the P(failure) map of a
grid campaign. Failed runs (``store.results.failed_mask``) never enter a percentile or a bound;
they are counted beside them and as exceedances."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd

from marv_jax.analysis import stats
from marv_jax.analysis.markdown import bound_label, failed_text, format_number
from marv_jax.model.columns import UPPER_BOUNDED, Status
from marv_jax.store.results import failed_mask

PAPER_OVERSHOOT_LIMITS_PCT = (1.75, 2.25)  # the paper's nominal/wind and dispersed peaks (§5)
DEFAULT_TOLERANCE = ((0.95, 0.95), (0.99, 0.90))  # (coverage, confidence) of the Wilks bounds
QUANTILES = (0.5, 0.9, 0.99, 0.9973)
CONFIDENCE = 0.95  # of the Clopper–Pearson intervals and the DKW band
OVERSHOOT = "overshoot_pct"


# --- tables ---------------------------------------------------------------------------------------

# Per-run columns that are not statistics: the time of the failure and of the onset of trouble
# (NaN for healthy runs by design) and the onset labels (strings). results.metric_columns leaves
# the times out; the report checks again, so that none of them is ever summarised.
NOT_METRICS = ("status_time_s", "onset_s", "onset_phase", "onset_cause", "onset_cause_code",
               "capture_end_s", "handover_q_pa", "handover_roll_rate_dps")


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
               "failed_by_status": failed_text(s["failed_by_status"]), "n_ok": s["n_ok"]}
        for key in ("mean", "std", *[f"p{q * 100:g}" for q in QUANTILES], "max"):
            row[key] = s[key]
        for cov, conf in tolerance:
            tb = s[f"ub_{bound_label(cov, conf)}"]
            row[f"ub_{bound_label(cov, conf)}"] = tb.value
            row[f"order_{bound_label(cov, conf)}"] = tb.order
        rows.append(row)
    return pd.DataFrame(rows).set_index("metric")


def status_table(runs: pd.DataFrame, confidence: float = CONFIDENCE) -> pd.DataFrame:
    """Runs per status with the two-sided Clopper–Pearson interval of each status's probability
    and the one-sided upper bound; the last row, ``any failure``, pools every status but 'ok'."""
    n = len(runs)
    counts = runs["status"].astype(str).value_counts()
    ok = Status.OK.value
    order = ([ok] if ok in counts else []) + [s for s in counts.index if s != ok]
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


def tolerance_metrics(runs: pd.DataFrame, metrics: Sequence[str],
                      upper: Sequence[str] = ()) -> tuple[list[str], dict[str, str]]:
    """The metrics whose upper tolerance bound means something, and why each other is left out:
    not bounded above as a requirement (``columns.UPPER_BOUNDED``: ``min_alt_m`` is bounded
    below, ``command_time_s`` is a condition of the run), or the same value in every healthy run
    (a bound of a constant says nothing: e.g. no run reached the mass-offset limit). ``upper``:
    more upper-bounded metrics (the campaign's requirements but a ``min``)."""
    shown, skipped = [], {}
    for m in metrics:
        ok = runs[m].to_numpy(dtype=float)[~failed_mask(runs, m)]
        if m not in UPPER_BOUNDED and m not in upper:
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
            tb = s[f"ub_{bound_label(cov, conf)}"]
            tb_all = stats.upper_tolerance_bound(x_all, cov, conf)
            row = {"metric": m, "bound": bound_label(cov, conf), "value": tb.value,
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


def healthy_outputs(runs: pd.DataFrame, metrics: Sequence[str]) -> pd.DataFrame:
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
    Y = healthy_outputs(runs, metrics)
    return stats.spearman(X, Y), stats.prcc(X, Y)


def sensitivity_ranking(runs: pd.DataFrame, inputs: Sequence[str], metric: str = OVERSHOOT
                        ) -> pd.DataFrame:
    """Inputs ranked by |PRCC| on ``metric`` over the healthy runs
    (:func:`stats.sensitivity_ranking`); an empty table when there are no inputs."""
    if not inputs:
        return pd.DataFrame(columns=["input", "spearman", "prcc", "abs_prcc"])
    X = runs[list(inputs)].astype(float)
    return stats.sensitivity_ranking(X, healthy_outputs(runs, [metric]), metric)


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
CAPTURE = "capture"
# columns.ONSET_PHASES, this order
_PHASE_ORDER = ("capture", "before_command", "after_command", "none")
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
    ok = Status.OK.value
    order = [s for s in counts.index if s != ok] + ([ok] if ok in counts else [])
    table = table.reindex(order, fill_value=0)
    failed = table.loc[[s for s in order if s != ok]].sum()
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
    return {"failed": int(bad.sum()), "failed_capture": int((bad & (phase == CAPTURE)).sum()),
            "failed_before_command": int(before.sum()),
            "failed_after_command": int((bad & (phase == "after_command")).sum()),
            "failed_no_onset": int((bad & ~onset).sum()), "with_onset": int(onset.sum()),
            "healthy_with_onset": int((~bad & onset).sum()),
            "failed_before_ids": runs["sample_id"].to_numpy()[before].tolist()
            if "sample_id" in runs.columns else []}


# --- grid campaigns: P(failure) per cell (the "Map" section) --------------------------------------

MAP_FILE = "map.csv"
MAP_FAILURE_PNG = "map_failure.png"
MAP_METRIC_PNG = "map_metric.png"
MAP_STATS = ("mean", "p50", "p90", "p99", "max")
_MAP_QUANTILES = (0.5, 0.9, 0.99)  # stats.summarize keys p50, p90, p99
MAP_TABLE_CELLS = 400  # summary.md shows the cells as a table up to this many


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


PER_CELL_MAX = 12  # grid cells up to which the histogram and the ECDF are drawn cell by cell


@dataclass(frozen=True)
class GridCells:
    """The cells of a grid campaign's full factorial (every axis), row-major over the axes'
    values in list order, the last axis fastest (the order of :func:`map_table`)."""

    index: np.ndarray  # (n_runs,) each run's cell, -1 for a run whose values are in no cell
    labels: tuple[str, ...]  # one per cell: 'name value, name value, …'

    def __len__(self) -> int:
        return len(self.labels)

    @property
    def outside(self) -> int:
        """Runs whose axis values are in no cell of the manifest's grid."""
        return int((self.index < 0).sum())

    def counts(self) -> np.ndarray:
        """Runs per cell."""
        return np.bincount(self.index[self.index >= 0], minlength=len(self.labels))


def _short_names(axes: Sequence[GridAxis]) -> list[str]:
    """An axis's name in a cell label: the last part of its path (``wx_dps``), a group's name;
    the full column where two axes would share a short name."""
    short = [a.column.removeprefix("group.") if a.column.startswith("group.")
             else a.column.rsplit(".", 1)[-1] for a in axes]
    if len(set(short)) < len(short):
        return [a.column for a in axes]
    return short


def grid_cells(runs: pd.DataFrame, axes: Sequence[GridAxis]) -> GridCells:
    """Each run's cell of the grid ``axes`` (:func:`grid_axes`: all of them for the full
    factorial) by its axis columns, and the cells' labels."""
    shape = tuple(len(a.values) for a in axes)
    index = np.zeros(len(runs), dtype=np.int64)
    inside = np.ones(len(runs), dtype=bool)
    for a, size in zip(axes, shape, strict=True):
        pos = {v: i for i, v in enumerate(a.values)}
        at = np.array([pos.get(v, -1) for v in runs[a.column].to_numpy(dtype=float)],
                      dtype=np.int64)
        inside &= at >= 0
        index = index * size + np.maximum(at, 0)
    index[~inside] = -1
    names = _short_names(axes)
    labels = tuple(", ".join(f"{name} {format_number(v)}" for name, v in
                             zip(names, combo, strict=True))
                   for combo in itertools.product(*[a.values for a in axes]))
    return GridCells(index, labels)


FAILURE_BINS = 8  # bins of an input for P(failure) against it (fewer distinct values: one each)


def binned_failures(runs: pd.DataFrame, column: str, metric: str | None = None,
                    confidence: float = CONFIDENCE, bins: int = FAILURE_BINS) -> pd.DataFrame:
    """P(failure) against one input: the runs in ``bins`` bins of equal count of
    ``runs[column]`` (one bin per value when it takes at most ``bins`` distinct values), a
    failure by ``results.failed_mask(runs, metric)`` (status not 'ok', or a non-finite
    ``metric``). One row per bin: ``x_lo``, ``x_hi`` (the bin's smallest and largest input),
    ``x_mid`` (their mean), ``n``, ``failures``, ``p_hat`` and the two-sided Clopper–Pearson
    interval ``cp_low``, ``cp_high`` at ``confidence``."""
    x = runs[column].to_numpy(dtype=float)
    bad = failed_mask(runs, metric)
    finite = np.isfinite(x)
    x, bad = x[finite], bad[finite]
    distinct = np.unique(x)
    if distinct.size <= bins:
        which = np.searchsorted(distinct, x)
        groups = range(distinct.size)
    else:
        order = np.argsort(x, kind="mergesort")
        which = np.empty(x.size, dtype=np.int64)
        which[order] = np.arange(x.size) * bins // x.size  # equal counts (± 1)
        groups = range(bins)
    rows = []
    for g in groups:
        sel = which == g
        n, k = int(sel.sum()), int(bad[sel].sum())
        if n == 0:
            continue
        lo, hi = stats.clopper_pearson(k, n, confidence, two_sided=True)
        x_lo, x_hi = float(x[sel].min()), float(x[sel].max())
        rows.append({"x_lo": x_lo, "x_hi": x_hi, "x_mid": 0.5 * (x_lo + x_hi), "n": n,
                     "failures": k, "p_hat": k / n, "cp_low": lo, "cp_high": hi})
    return pd.DataFrame(rows, columns=["x_lo", "x_hi", "x_mid", "n", "failures", "p_hat",
                                       "cp_low", "cp_high"])
