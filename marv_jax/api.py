"""The Python API: what the ``marv`` command line does, as functions that return objects.

``run(campaign)`` runs (or resumes) a campaign into its results folder and returns its
:class:`Results`; ``open_results(path)`` reads a folder that ``marv run`` wrote. A
:class:`Results` is the store's reading of the folder (``store.results.ResultsFolder``: the
rows as a DataFrame, the manifest, the histories) with the analysis attached, like diffrax's
``Solution``::

    import marv_jax

    res = marv_jax.run("campaigns/quickstart.yaml", samples=16, out="results/q16")
    res.failed.sum(), res.status.value_counts()   # Status members, not strings
    res.report()                                  # results/q16/report/summary.md and its PNGs
    res.check("campaigns/bounds/ci.yaml").passed

The rows are those of the command line, bitwise (the same function runs them). JAX starts only
in :func:`run`: reading, reporting and checking a folder never imports it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import pandas as pd

from marv_jax.model.columns import Status
from marv_jax.store import results as _store


@dataclass
class Results(_store.ResultsFolder):
    """A campaign's results folder: ``runs`` (one row per sample, SI inside except the
    ``_deg`` columns), ``manifest``, ``histories`` (or None), ``inputs``, ``metrics``, and
    ``problems`` (what :func:`store.results.verify_results` found; empty when complete)."""

    @property
    def status(self) -> pd.Series:
        """Each run's :class:`Status` (indexed like ``runs``)."""
        return self.runs[_store.STATUS_COLUMN].astype(str).map(Status)

    @property
    def failed(self) -> pd.Series:
        """Each run's failure flag (``store.results.failed_mask``: status not ok)."""
        return pd.Series(_store.failed_mask(self.runs), index=self.runs.index, name="failed")

    def report(self, out: str | Path | None = None, **options) -> Path:
        """Write ``summary.md`` and its figures (``analysis.report.write_report``; ``options``
        are its keywords: tolerance, sobol, map_axes, …); returns the path of summary.md."""
        from marv_jax.analysis import report

        return report.write_report(self.path, out, **options)

    def check(self, bounds: str | Path | None = None):
        """Evaluate the envelope bounds (a bounds file, or the campaign's own ``bounds``):
        ``analysis.check.CheckReport`` (``.passed``, ``.outcomes``)."""
        from marv_jax.analysis import check

        return check.run_check(self.path, bounds)


def open_results(path: str | Path, *, strict: bool = False) -> Results:
    """Read a results folder (``store.results.load``); ``strict`` raises ``ResultsError`` when
    it fails verification (missing ids, foreign parts)."""
    folder = _store.load(path, strict=strict)
    return Results(**{f: getattr(folder, f) for f in folder.__dataclass_fields__})


def run(campaign: str | Path, out: str | Path | None = None, *, samples: int | None = None,
        chunk_size: int | None = None, sets: Sequence[str] = (), force: bool = False,
        quiet: bool = True, devices: int | None = None) -> Results:
    """Run (or resume) the campaign file ``campaign`` as ``marv run`` does: ``sets`` are its
    ``--set PATH=VALUE`` overrides, ``samples``/``chunk_size`` its flags; ``out`` defaults to
    ``results/<name>``. Bad input raises ``ConfigError`` before anything is written; an
    interrupted run returns the finished chunks (``problems`` names the missing ids)."""
    from marv_jax.engine import campaign as engine
    from marv_jax.scenario import config

    overrides = list(sets)
    if samples is not None:
        overrides.append(f"samples={samples}")
    if chunk_size is not None:
        overrides.append(f"chunk_size={chunk_size}")
    c = config.load_campaign(campaign, overrides)
    folder = Path(out) if out is not None else Path("results") / c.name
    engine.run_campaign(c, folder, force=force, quiet=quiet, devices=devices)
    return open_results(folder)


__all__ = ["Results", "Status", "open_results", "run"]
