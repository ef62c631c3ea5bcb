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

    rows = marv_jax.rows("campaigns/quickstart.yaml", ids=range(8))   # in memory, no folder
    row, history = marv_jax.simulate("campaigns/quickstart.yaml", sample=3)  # one flight
    row, history = marv_jax.simulate("campaigns/paper_nominal.yaml")         # a scenario

The rows are those of the command line, bitwise (the same function runs them). JAX starts only
in :func:`run`, :func:`rows` and :func:`simulate`: reading, reporting and checking a folder
never imports it.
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


def load(campaign, *, samples: int | None = None, chunk_size: int | None = None,
         sets: Sequence[str] = ()):
    """A validated ``Campaign``: the file ``campaign`` with its ``--set PATH=VALUE`` overrides
    ``sets`` and the ``--samples``/``--chunk-size`` flags; a ``Campaign`` is returned as it is
    (its overrides then refused: give them to the file). Bad input raises ``ConfigError``."""
    from marv_jax.scenario import config

    sets = config.run_overrides(sets, samples, chunk_size)
    if isinstance(campaign, config.Campaign):
        if sets:
            raise config.ConfigError("overrides apply to a campaign file, not to a Campaign "
                                     "object: use campaign.model_copy(update=…)")
        return campaign
    return config.load_campaign(campaign, sets)


def rows(campaign, ids=None, *, samples: int | None = None, sets: Sequence[str] = (),
         devices: int | None = None) -> pd.DataFrame:
    """The rows of the samples ``ids`` (default: all) of a campaign (file or ``Campaign``), in
    memory, no folder written: bitwise the rows ``marv run`` writes for those ids
    (``engine.problem.Problem.rows``)."""
    import numpy as np

    from marv_jax.engine.problem import Problem

    c = load(campaign, samples=samples, sets=sets)
    ids = np.arange(c.samples) if ids is None else np.asarray(list(ids), dtype=np.int64)
    return Problem(c).rows(ids, devices=devices)


def fly(scenario, save_every: int | None = None) -> tuple[dict, pd.DataFrame]:
    """One flight of a validated ``Scenario``: its row (the metrics, SI and ``_deg`` as in the
    rows, and ``status``) and its history (a DataFrame every ``save_every`` steps, default the
    scenario's ``sim.save_every``; degrees in the angle columns)."""
    from marv_jax.engine import problem

    return problem.fly_scenario(scenario, save_every=save_every)


def simulate(path, *, sample: int | None = None, sets: Sequence[str] = (),
             save_every: int | None = None) -> tuple[dict, pd.DataFrame]:
    """One flight with its history, as ``marv simulate`` flies it: a scenario file, or the
    sample ``sample`` of a campaign file (its row then equals the campaign's row bitwise:
    ``engine.problem.rerun_sample``). Returns (row, history DataFrame)."""
    from marv_jax.scenario import config

    if sample is not None or config.is_campaign_file(path):
        if sample is None:
            raise config.ConfigError(f"{path}: a campaign file: say which sample to fly "
                                     "(simulate(path, sample=ID))")
        from marv_jax.engine import problem

        return problem.rerun_sample(load(path, sets=sets), sample, save_every)
    return fly(config.load_scenario(path, list(sets)), save_every)


def run(campaign, out: str | Path | None = None, *, samples: int | None = None,
        chunk_size: int | None = None, sets: Sequence[str] = (), force: bool = False,
        quiet: bool = True, devices: int | None = None) -> Results:
    """Run (or resume) a campaign (file or ``Campaign``) as ``marv run`` does: ``sets`` are
    its ``--set PATH=VALUE`` overrides, ``samples``/``chunk_size`` its flags; ``out`` defaults
    to ``results/<name>``. Bad input raises ``ConfigError`` before anything is written; an
    interrupted run returns the finished chunks (``problems`` names the missing ids). The
    manifest records the file and its overrides as ``marv run``'s does (a ``Campaign``
    object: not recorded)."""
    from marv_jax.engine import campaign as engine
    from marv_jax.scenario import config

    c = load(campaign, samples=samples, chunk_size=chunk_size, sets=sets)
    from_file = not isinstance(campaign, config.Campaign)
    folder = Path(out) if out is not None else Path("results") / c.name
    engine.run_campaign(c, folder, force=force, quiet=quiet, devices=devices,
                        overrides=(config.run_overrides(sets, samples, chunk_size)
                                   if from_file else None),
                        source=campaign if from_file else None)
    return open_results(folder)


__all__ = ["Results", "Status", "fly", "load", "open_results", "rows", "run", "simulate"]
