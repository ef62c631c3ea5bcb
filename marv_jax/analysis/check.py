"""The envelope gate: ``marv check RESULTS_DIR [--bounds BOUNDS.yaml]``.

A bounds file (or the campaign's own ``bounds:`` list, recorded in ``manifest.json``; a file
given on the command line wins) is a mapping with one key, ``bounds``, a list of bounds::

    bounds:
      - {metric: overshoot_pct, statistic: max, limit: 3.0}
      - {metric: overshoot_pct, statistic: quantile, q: 0.99, confidence: 0.90, limit: 2.25}
      - {metric: overshoot_pct, statistic: failure_probability, threshold: 2.25,
         confidence: 0.95, limit: 0.01}
      - {metric: status, statistic: failure_probability, confidence: 0.95, limit: 0.01}

Every bound may carry a ``name`` (shown in the table). Unknown keys are errors. A ``metric``
is a column of ``columns.METRIC_COLUMNS`` or one of the campaign's requirements (its user
metrics, named in its manifest: docs/model.md §10b). What each
statistic computes over the ``n`` runs of the campaign, and when it holds:

``max``
    the largest value; holds when ``max <= limit``.
``quantile``
    the distribution-free (Wilks) one-sided upper confidence bound on the ``q`` quantile: the
    ``r``-th largest value, ``r`` the largest order with ``P(Bin(n, 1-q) >= r) >= confidence``
    (:func:`marv_jax.analysis.stats.upper_tolerance_bound`); holds when it is ``<= limit``. With
    fewer
    runs than the first-order sample size the bound *fails* with "not enough runs: needs N".
``failure_probability`` with ``threshold``
    the one-sided Clopper--Pearson upper confidence bound on ``P(metric > threshold or the run
    failed)``; holds when it is ``<= limit``.
``failure_probability`` of ``metric: status`` (no threshold)
    the same bound on ``P(run failed)``.

``per_cell: true`` on any bound (a grid campaign, ``sampler: grid``, only) evaluates it over
each cell of the grid's full factorial (every ``dist: grid`` axis; a cell's runs are its
repeats) by the rules above: it holds when it holds in every cell, and the table shows the
worst cell (a failing one first; its value, runs and detail) and how many cells fail. A cell
without runs, or with too few for a quantile, fails. The pooled runs may meet a bound that one
cell breaks.

Failed runs (status other than ``'ok'``, or a non-finite value of the metric) are never left
out. For ``max`` and ``quantile`` a failed run counts as ``+inf``: it can only make the bound
fail (a failed run among the top ``r`` makes the statistic ``+inf``), never pass. For
``failure_probability`` a failed run counts as an exceedance. So a gate never passes because
the runs that would have broken it did not finish.

Exit codes of the command: 0 all bounds hold, 1 at least one fails, 2 bad input (unknown
metric or statistic, ``q`` outside (0, 1), missing file, a results directory that
:func:`marv_jax.store.results.verify_results` rejects).
"""

from __future__ import annotations

import math
import typing
from dataclasses import dataclass
from pathlib import Path
from typing import Annotated, Any, Literal

import numpy as np
import pandas as pd
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.analysis import stats
from marv_jax.analysis.tables import GridCells, grid_axes, grid_cells, manifest_sampler
from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.scenario.config import config_error, did_you_mean, error_message, read_yaml
from marv_jax.store import results as results_mod
from marv_jax.store.results import ResultsError

STATUS_METRIC = "status"
STATISTICS = ("max", "quantile", "failure_probability")


def _known_metric(name: str, allow_status: bool, info: pydantic.ValidationInfo | None = None
                  ) -> str:
    """``name`` if it is a metric column, one of the campaign's requirement columns (the
    validation context's ``requirements``, from its manifest) or (``allow_status``)
    ``status``; else ValueError with a did-you-mean hint."""
    if name in results_mod.NOT_STATISTICS:
        raise ValueError(f"{name!r} is the time of a run's failure or onset, NaN for every "
                         "healthy run: not a metric to bound (bound 'status' for failures)")
    extra = tuple((info.context or {}).get("requirements", ())) if info is not None else ()
    if name in METRIC_COLUMNS or name in extra or (allow_status and name == STATUS_METRIC):
        return name
    names = METRIC_COLUMNS + extra + ((STATUS_METRIC,) if allow_status else ())
    raise ValueError(f"unknown metric {name!r} (known: {', '.join(names)})"
                     + did_you_mean(name, names))


class _Bound(BaseModel):
    model_config = ConfigDict(extra="forbid")
    name: str | None = Field(None, description="label shown in the table")
    metric: str = Field(description="a column of columns.METRIC_COLUMNS, or the name of one "
                                    "of the campaign's requirements (its user metrics)")
    limit: float = Field(allow_inf_nan=False)
    per_cell: bool = Field(False, description="a grid campaign: hold in every cell (the worst "
                                              "cell reported), not over the pooled runs")

    @pydantic.field_validator("metric")
    @classmethod
    def _metric(cls, v: str, info: pydantic.ValidationInfo) -> str:
        return _known_metric(v, allow_status=False, info=info)


class MaxBound(_Bound):
    """Largest value over all runs (failed runs count as +inf) ≤ limit."""

    statistic: Literal["max"]

    @property
    def label(self) -> str:
        return "max"


class QuantileBound(_Bound):
    """Order-statistic upper confidence bound on the q quantile (failed runs +inf) ≤ limit."""

    statistic: Literal["quantile"]
    q: float = Field(gt=0.0, lt=1.0)
    confidence: float = Field(gt=0.0, lt=1.0)

    @property
    def label(self) -> str:
        return f"quantile q={self.q:g} @{self.confidence:g}"


class FailureProbabilityBound(_Bound):
    """Clopper–Pearson upper bound of P(metric > threshold or failed) — or, for
    ``metric: status``, of P(failed) — ≤ limit."""

    statistic: Literal["failure_probability"]
    limit: float = Field(ge=0.0, le=1.0, allow_inf_nan=False)
    confidence: float = Field(gt=0.0, lt=1.0)
    threshold: float | None = Field(None, allow_inf_nan=False)

    @pydantic.field_validator("metric")
    @classmethod
    def _metric(cls, v: str, info: pydantic.ValidationInfo) -> str:
        return _known_metric(v, allow_status=True, info=info)

    @pydantic.model_validator(mode="after")
    def _threshold(self):
        if self.metric == STATUS_METRIC and self.threshold is not None:
            raise ValueError("a 'status' failure_probability bound takes no 'threshold'")
        if self.metric != STATUS_METRIC and self.threshold is None:
            raise ValueError(f"failure_probability of {self.metric!r} needs a 'threshold' "
                             "(or use metric: status for P(run failed))")
        return self

    @property
    def label(self) -> str:
        event = "failed" if self.threshold is None else f">{self.threshold:g} or failed"
        return f"P({event}) @{self.confidence:g}"


Bound = Annotated[MaxBound | QuantileBound | FailureProbabilityBound,
                  Field(discriminator="statistic")]


class BoundsFile(BaseModel):
    """A bounds file: ``bounds:`` and a non-empty list."""

    model_config = ConfigDict(extra="forbid")
    bounds: list[Bound] = Field(min_length=1)


# --- reading bounds ----------------------------------------------------------------------------



def _clean_loc(err: dict) -> tuple:
    """Drop pydantic's union tag from a location; point tag errors at ``statistic``."""
    loc = list(err["loc"])
    out = [x for i, x in enumerate(loc)
           if not (x in STATISTICS and i > 0 and isinstance(loc[i - 1], int))]
    if err["type"] in ("union_tag_invalid", "union_tag_not_found"):
        out.append("statistic")
    return tuple(out)


def _messages(err: pydantic.ValidationError, source: str, text: str | None,
              prefix: tuple = ()) -> str:
    """The validation errors of a bounds list, through the one formatter
    (``config.config_error``), with the statistic union's messages said in words."""
    problems = []
    for e in err.errors():
        msg = e["msg"]
        if e["type"] == "union_tag_invalid":
            msg = (f"unknown statistic {e['ctx'].get('tag')!r} "
                   f"(known: {', '.join(STATISTICS)})")
        elif e["type"] == "union_tag_not_found":
            msg = f"missing 'statistic' (one of: {', '.join(STATISTICS)})"
        else:  # with the known keys an unknown one is close to
            msg = error_message(BoundsFile, e, _clean_loc(e))
        problems.append((_clean_loc(e), msg))
    return str(config_error(problems, source, text, prefix=prefix))


def parse_bounds(data: Any, source: str, text: str | None = None,
                 prefix: tuple = (), requirements: typing.Sequence[str] = ()) -> list:
    """Validate a ``{'bounds': [...]}`` mapping → list of bound models (ResultsError, exit 2).
    ``requirements``: the campaign's requirement columns, metrics a bound may name too."""
    if not isinstance(data, dict):
        raise ResultsError(f"{source}: the top level must be a mapping with the key 'bounds'")
    try:
        return list(BoundsFile.model_validate(
            data, context={"requirements": tuple(requirements)}).bounds)
    except pydantic.ValidationError as err:
        raise ResultsError(_messages(err, source, text, prefix)) from None


def load_bounds(path: str | Path, requirements: typing.Sequence[str] = ()) -> list:
    """Read and validate a bounds YAML file (``requirements``: as :func:`parse_bounds`)."""
    data, text = read_yaml(path)
    return parse_bounds(data, str(path), text, requirements=requirements)


def campaign_bounds(results_dir: str | Path, manifest: dict | None = None) -> list | None:
    """The campaign's ``bounds:`` as recorded in ``manifest.json`` (None when it has none)."""
    manifest = results_mod.load_manifest(results_dir) if manifest is None else manifest
    campaign = manifest.get("campaign") or {}
    if not isinstance(campaign, dict) or campaign.get("bounds") is None:
        return None
    source = str(Path(results_dir) / results_mod.MANIFEST)
    return parse_bounds({"bounds": campaign["bounds"]}, source, prefix=("campaign",),
                        requirements=results_mod.requirement_columns(manifest))


# --- evaluating --------------------------------------------------------------------------------

@dataclass(frozen=True)
class BoundResult:
    """One evaluated bound."""

    bound: Any
    value: float
    passed: bool
    runs_used: int
    detail: str

    @property
    def label(self) -> str:
        return _label(self.bound)


def _values_failed_as_inf(runs: pd.DataFrame, metric: str) -> tuple[np.ndarray, int]:
    x = runs[metric].to_numpy(dtype=float).copy()
    bad = results_mod.failed_mask(runs, metric)
    x[bad] = np.inf
    return x, int(bad.sum())


def _failed_note(k: int) -> str:
    return f"; {k} failed run(s) count as +inf" if k else ""


def evaluate(bound, runs: pd.DataFrame, source: str = "results",
             cells: GridCells | None = None) -> BoundResult:
    """Evaluate one bound over all runs, or (``per_cell``) over each of the grid ``cells``
    (:func:`tables.grid_cells`) and report the worst (see the module docstring for the
    rules)."""
    if getattr(bound, "per_cell", False):
        if cells is None:
            raise ResultsError(f"{source}: bound {_label(bound)!r} has per_cell: true, but these "
                               "results are not a grid campaign (sampler: grid)")
        return _evaluate_per_cell(bound, runs, source, cells)
    return _evaluate_pooled(bound, runs, source)


def _label(bound) -> str:
    return bound.name or (bound.label + (" per cell" if bound.per_cell else ""))


def _worst_key(outcome: BoundResult) -> tuple:
    """Sort key, the worst cell first: a failing cell before a passing one; among them the
    largest value, a cell without a value (no or too few runs) after the failing values."""
    v = outcome.value
    return (outcome.passed, math.isnan(v), -v if not math.isnan(v) else 0.0)


def _evaluate_per_cell(bound, runs: pd.DataFrame, source: str,
                       cells: GridCells) -> BoundResult:
    if cells.outside:
        raise ResultsError(f"{source}: {cells.outside} runs hold grid-axis values outside the "
                           f"manifest's grid: bound {_label(bound)!r} (per_cell) cannot place "
                           "them in a cell")
    outcomes = []
    for i, label in enumerate(cells.labels):
        sel = cells.index == i
        outcome = (_evaluate_pooled(bound, runs.loc[sel], source) if sel.any() else
                   BoundResult(bound, math.nan, False, 0, "no runs in this cell"))
        outcomes.append((label, outcome))
    label, worst = min(outcomes, key=lambda lo: _worst_key(lo[1]))
    failing = sum(not o.passed for _, o in outcomes)
    return BoundResult(bound, worst.value, failing == 0, worst.runs_used,
                       f"worst of {len(cells)} cells: {label}: {worst.detail}; {failing} of "
                       f"{len(cells)} cells fail")


def _evaluate_pooled(bound, runs: pd.DataFrame, source: str) -> BoundResult:
    n = len(runs)
    if n == 0:
        raise ResultsError(f"{source}: no runs")
    if bound.metric != STATUS_METRIC and bound.metric not in runs.columns:
        raise ResultsError(f"{source}: the runs have no column '{bound.metric}' "
                           f"(bound {bound.label!r})")
    if isinstance(bound, MaxBound):
        x, k = _values_failed_as_inf(runs, bound.metric)
        value = float(x.max())
        return BoundResult(bound, value, value <= bound.limit, n,
                           f"largest of {n} runs{_failed_note(k)}")
    if isinstance(bound, QuantileBound):
        x, k = _values_failed_as_inf(runs, bound.metric)
        tb = stats.upper_tolerance_bound(x, bound.q, bound.confidence)
        if not tb.enough:
            return BoundResult(bound, math.nan, False, n,
                               f"not enough runs: needs {tb.needed} (have {n})")
        return BoundResult(bound, tb.value, tb.value <= bound.limit, n,
                           f"order {tb.order} of {n} (largest = 1), achieved confidence "
                           f"{tb.achieved_confidence:.4f}{_failed_note(k)}")
    if isinstance(bound, FailureProbabilityBound):
        if bound.metric == STATUS_METRIC:
            k = int(results_mod.failed_mask(runs).sum())
            _, upper = stats.clopper_pearson(k, n, bound.confidence)
            return BoundResult(bound, upper, upper <= bound.limit, n,
                               f"{k} of {n} runs failed (p̂ = {k / n:.4g})")
        bad = results_mod.failed_mask(runs, bound.metric)
        ok = runs[bound.metric].to_numpy(dtype=float)[~bad]
        ex = stats.exceedance(ok, bound.threshold, bound.confidence, n_failed=int(bad.sum()))
        return BoundResult(bound, ex["upper"], ex["upper"] <= bound.limit, ex["n"],
                           f"{ex['k']} of {ex['n']} runs above {bound.threshold:g} or failed "
                           f"({ex['n_failed']} failed; p̂ = {ex['p_hat']:.4g})")
    raise TypeError(f"not a bound: {bound!r}")  # pragma: no cover


@dataclass
class CheckReport:
    """All bounds evaluated on one results directory."""

    results_dir: Path
    source: str
    config_hash: str
    n_runs: int
    outcomes: list[BoundResult]

    @property
    def passed(self) -> bool:
        return all(o.passed for o in self.outcomes)


def run_check(results_dir: str | Path, bounds_path: str | Path | None = None) -> CheckReport:
    """Verify the results directory, read the bounds (the file wins over the campaign's) and
    evaluate them. Bad input raises :class:`ResultsError`."""
    results_dir = Path(results_dir)
    if not results_dir.is_dir():
        raise ResultsError(f"{results_dir}: not a results directory (no such directory)")
    problems = results_mod.verify_results(results_dir)
    if problems:
        raise ResultsError(f"{results_dir}: results directory fails verification:\n  "
                           + "\n  ".join(problems))
    manifest = results_mod.load_manifest(results_dir)
    if bounds_path is not None:
        bounds = load_bounds(bounds_path, results_mod.requirement_columns(manifest))
        source = str(bounds_path)
    else:
        bounds = campaign_bounds(results_dir, manifest)
        source = f"{results_dir / results_mod.MANIFEST} (campaign.bounds)"
        if bounds is None:
            raise ResultsError(f"{results_dir / results_mod.MANIFEST}: key 'campaign.bounds' "
                               "is absent and no --bounds file was given: nothing to check")
    runs = results_mod.load_runs(results_dir)
    cells = None
    if any(b.per_cell for b in bounds):
        axes = grid_axes(manifest)
        if not axes:
            raise ResultsError(f"{source}: a bound has per_cell: true, but {results_dir} is not "
                               f"a grid campaign (sampler {manifest_sampler(manifest) or '?'})")
        missing = [a.column for a in axes if a.column not in runs.columns]
        if missing:
            raise ResultsError(f"{results_dir}: the runs have no column for the grid axis "
                               f"{', '.join(missing)}")
        cells = grid_cells(runs, axes)
    outcomes = [evaluate(b, runs, str(results_dir), cells) for b in bounds]
    return CheckReport(results_dir, source, str(manifest.get("config_hash", "?")), len(runs),
                       outcomes)


def _fmt(v: float) -> str:
    if isinstance(v, float) and math.isnan(v):
        return "n/a"
    if isinstance(v, float) and math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:.6g}"


def format_table(report: CheckReport) -> str:
    """The table ``marv check`` prints: one row per bound, then the verdict."""
    header = ("bound", "metric", "statistic", "value", "limit", "result", "runs", "detail")
    rows = [(o.label, o.bound.metric, o.bound.statistic, _fmt(o.value), _fmt(o.bound.limit),
             "PASS" if o.passed else "FAIL", str(o.runs_used), o.detail)
            for o in report.outcomes]
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header) - 1)]

    def line(r):
        return "  ".join(c.ljust(w) for c, w in zip(r[:-1], widths, strict=True)) + "  " + r[-1]

    n_ok = sum(o.passed for o in report.outcomes)
    out = [f"results: {report.results_dir}  (config {report.config_hash}, {report.n_runs} runs)",
           f"bounds:  {report.source}", "", line(header),
           line(["-" * w for w in widths] + ["-" * 6])]
    out += [line(r) for r in rows]
    verdict = "PASS" if report.passed else "FAIL"
    out += ["", f"{verdict}: {n_ok} of {len(report.outcomes)} bounds hold"]
    return "\n".join(out)


def main(results_dir: str | Path, bounds_path: str | Path | None = None) -> int:
    """Run the gate, print the table; 0 when every bound holds, 1 otherwise."""
    report = run_check(results_dir, bounds_path)
    print(format_table(report))
    return 0 if report.passed else 1


__all__ = ["Bound", "BoundsFile", "MaxBound", "QuantileBound", "FailureProbabilityBound",
           "BoundResult", "CheckReport", "parse_bounds", "load_bounds", "campaign_bounds",
           "evaluate", "run_check", "format_table", "main"]
