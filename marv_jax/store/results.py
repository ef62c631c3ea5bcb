"""Reading a campaign's results directory (what ``marv run`` writes) and verifying it.

Layout of ``DIR``::

    DIR/manifest.json             {"campaign": {...}, "config_hash": str, "dispersed": [...],
                                   "samples": int, ...}
    DIR/runs/part-NNNNN.parquet   one row per sample: sample_id, status, every dispersed input
                                  (its YAML path as column name), every metric of
                                  columns.METRIC_COLUMNS, then the campaign's requirement
                                  columns (:func:`requirement_columns`, docs/model.md §10b);
                                  schema metadata key ``config_hash``
    DIR/histories.parquet         optional, long format: sample_id, selection ('first' or
                                  'worst'), t_s and the columns of io.trajectory_frame

:func:`verify_results` lists what is wrong with a directory (an empty list: nothing);
:func:`load` reads it into a :class:`ResultsFolder`. Errors are :class:`ResultsError` (a
``ConfigError``: the command line maps it to exit code 2) and name the file and the key.
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow.parquet as pq

from marv_jax.model.columns import METRIC_COLUMNS, Status
from marv_jax.scenario.config import ConfigError
from marv_jax.store.layout import HASH_KEY, part_hash

MANIFEST = "manifest.json"
RUNS = "runs"
HISTORIES = "histories.parquet"
PART_GLOB = "part-*.parquet"
ID_COLUMN = "sample_id"
STATUS_COLUMN = "status"
OK = Status.OK.value
DGSM_DIR = "dgsm"  # DIR/dgsm/: a DGSM study of the campaign (``marv dgsm``)
DGSM_INDICES = "indices.csv"  # one row per input (studies.dgsm.DGSM_COLUMNS)
DGSM_META = "dgsm.json"  # metric, points, seed, τ, notes, timings, the campaign's config hash


class ResultsError(ConfigError):
    """A results directory that cannot be used; the message names the file and the key."""


def _dir(path: str | Path) -> Path:
    path = Path(path)
    if not path.is_dir():
        raise ResultsError(f"{path}: not a results directory (no such directory)")
    return path


def resolve_dir(path: str | Path) -> Path:
    """``path`` if it exists as given; a relative path is also looked up from the parents of the
    working directory (a notebook runs in ``notebooks/``, results live in ``results/``)."""
    path = Path(path)
    if path.exists() or path.is_absolute():
        return path
    for parent in Path.cwd().resolve().parents:
        if (parent / path).exists():
            return parent / path
    return path


def part_files(path: str | Path) -> list[Path]:
    """The run part files of a results directory, in name order."""
    return sorted((Path(path) / RUNS).glob(PART_GLOB))


def load_manifest(path: str | Path) -> dict[str, Any]:
    """``DIR/manifest.json`` as a dict."""
    file = _dir(path) / MANIFEST
    try:
        data = json.loads(file.read_text())
    except FileNotFoundError:
        raise ResultsError(f"{file}: missing (not a complete results directory)") from None
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{file}: cannot read: {exc}") from None
    if not isinstance(data, dict):
        raise ResultsError(f"{file}: the top level must be a JSON object")
    return data


def load_runs(path: str | Path) -> pd.DataFrame:
    """All part files concatenated, sorted by ``sample_id`` (index 0..n-1)."""
    files = part_files(_dir(path))
    if not files:
        raise ResultsError(f"{Path(path) / RUNS}: no {PART_GLOB} files")
    frames = []
    for f in files:
        try:
            frames.append(pd.read_parquet(f))
        except Exception as exc:  # noqa: BLE001 - any reader error is a bad file
            raise ResultsError(f"{f}: cannot read Parquet: {exc}") from None
    runs = pd.concat(frames, ignore_index=True)
    for col in (ID_COLUMN, STATUS_COLUMN):
        if col not in runs.columns:
            raise ResultsError(f"{files[0]}: missing column '{col}'")
    runs[STATUS_COLUMN] = runs[STATUS_COLUMN].astype(str)
    return runs.sort_values(ID_COLUMN, kind="mergesort").reset_index(drop=True)


def load_histories(path: str | Path) -> pd.DataFrame | None:
    """``DIR/histories.parquet`` (long format), or None when the campaign saved none."""
    file = _dir(path) / HISTORIES
    if not file.exists():
        return None
    try:
        return pd.read_parquet(file)
    except Exception as exc:  # noqa: BLE001
        raise ResultsError(f"{file}: cannot read Parquet: {exc}") from None


# Columns that describe a run's status rather than measure it: NaN for healthy runs by design,
# so summarising them as metrics would report every healthy run as "non-finite".
NOT_STATISTICS = ("status_time_s", "onset_s")


def requirements(manifest: dict | None) -> list[dict]:
    """The campaign's ``requirements:`` entries as the manifest records them (docs/model.md
    §10b: name, signal, reduce, window, threshold), [] when it has none."""
    campaign = (manifest or {}).get("campaign") or {}
    reqs = campaign.get("requirements") if isinstance(campaign, dict) else None
    return [r for r in reqs or [] if isinstance(r, dict) and isinstance(r.get("name"), str)]


def requirement_columns(manifest: dict | None) -> list[str]:
    """The row columns of the campaign's requirements (user metrics), in their order."""
    return [r["name"] for r in requirements(manifest)]


def metric_columns(runs: pd.DataFrame, manifest: dict | None = None) -> list[str]:
    """The metrics of ``columns.METRIC_COLUMNS`` present in ``runs``, in that order (without
    ``status_time_s``, the time of a run's failure), then the campaign's requirement columns
    that ``manifest`` names (:func:`requirement_columns`)."""
    names = [*METRIC_COLUMNS, *requirement_columns(manifest)]
    return [c for c in names if c in runs.columns and c not in NOT_STATISTICS]


def input_columns(runs: pd.DataFrame, manifest: dict | None = None) -> list[str]:
    """The dispersed inputs: the manifest's ``dispersed`` list when there is one, else every
    numeric column that is neither the id, the status nor a metric. Non-numeric columns and
    columns with missing values are left out (rank statistics need complete numbers)."""
    if manifest and isinstance(manifest.get("dispersed"), list):
        names = [c for c in manifest["dispersed"] if c in runs.columns]
    else:
        skip = {ID_COLUMN, STATUS_COLUMN, *METRIC_COLUMNS, *requirement_columns(manifest)}
        names = [c for c in runs.columns if c not in skip]
    out = []
    for c in names:
        col = runs[c]
        if pd.api.types.is_numeric_dtype(col) and not pd.api.types.is_bool_dtype(col):
            if col.notna().all():
                out.append(c)
    return out


def failed_mask(runs: pd.DataFrame, metric: str | None = None) -> np.ndarray:
    """Runs that failed: status not 'ok', or (with ``metric``) a non-finite metric value."""
    bad = runs[STATUS_COLUMN].astype(str).to_numpy() != OK
    if metric is not None:
        bad = bad | ~np.isfinite(runs[metric].to_numpy(dtype=float))
    return bad


def common_failure(runs: pd.DataFrame) -> str | None:
    """The failure status every one of (at least two) runs ended with, or None: a campaign
    whose runs all fail alike has usually a wrong input (a unit: radians in a ``_deg`` key),
    not a finding."""
    status = runs[STATUS_COLUMN].astype(str)
    if len(status) < 2 or status.nunique() != 1 or status.iloc[0] == OK:
        return None
    return str(status.iloc[0])


def _id_ranges(ids: np.ndarray, limit: int = 10) -> str:
    """[0, 1, 2, 7, 9, 10] → '0-2, 7, 9-10' (at most ``limit`` ranges, then '…')."""
    ids = np.unique(ids)
    parts, start = [], None
    for i, v in enumerate(ids):
        if start is None:
            start = v
        if i + 1 == len(ids) or ids[i + 1] != v + 1:
            parts.append(f"{start}" if start == v else f"{start}-{v}")
            start = None
    text = ", ".join(parts[:limit])
    return text + (f", … ({len(parts) - limit} more ranges)" if len(parts) > limit else "")


def verify_results(path: str | Path) -> list[str]:
    """Problems of a results directory; an empty list when it is complete and consistent.

    Checks: ``manifest.json`` readable with an integer ``samples``; at least one part file,
    each readable with a ``sample_id`` and a ``status`` column; every id ``0..samples-1``
    present exactly once (no duplicates, none missing, none outside); one ``config_hash``
    across all part files (present in each) and equal to the manifest's. Each problem names
    the file and the key.
    """
    path = Path(path)
    if not path.is_dir():
        return [f"{path}: no such directory"]
    problems: list[str] = []
    try:
        manifest = load_manifest(path)
    except ResultsError as exc:
        problems.append(str(exc))
        manifest = {}
    mfile = path / MANIFEST
    samples = manifest.get("samples")
    if manifest and (isinstance(samples, bool) or not isinstance(samples, int) or samples < 0):
        problems.append(f"{mfile}: key 'samples' must be a non-negative integer, got {samples!r}")
        samples = None
    files = part_files(path)
    if not files:
        problems.append(f"{path / RUNS}: no {PART_GLOB} files")
    ids, hashes = [], {}
    for f in files:
        try:
            schema = pq.read_schema(f)
            missing = [c for c in (ID_COLUMN, STATUS_COLUMN) if c not in schema.names]
            if missing:
                problems.append(f"{f}: missing column(s) {', '.join(map(repr, missing))}")
            if ID_COLUMN in schema.names:
                ids.append(pq.read_table(f, columns=[ID_COLUMN]).column(0).to_numpy())
            hashes[f] = part_hash(f)
        except Exception as exc:  # noqa: BLE001
            problems.append(f"{f}: cannot read Parquet: {exc}")
    for f, h in hashes.items():
        if h is None:
            problems.append(f"{f}: schema metadata has no key '{HASH_KEY}'")
    distinct = sorted({h for h in hashes.values() if h is not None})
    if len(distinct) > 1:
        by_hash = {h: [f.name for f, v in hashes.items() if v == h] for h in distinct}
        detail = "; ".join(f"{h}: {', '.join(names[:5])}{' …' if len(names) > 5 else ''}"
                           for h, names in by_hash.items())
        problems.append(f"{path / RUNS}: mixed '{HASH_KEY}' across part files ({detail})")
    m_hash = manifest.get(HASH_KEY)
    if manifest and m_hash is None:
        problems.append(f"{mfile}: missing key '{HASH_KEY}'")
    elif m_hash is not None and distinct and any(h != m_hash for h in distinct):
        problems.append(f"{mfile}: key '{HASH_KEY}' is {m_hash!r} but the part files carry "
                        f"{', '.join(map(repr, distinct))}")
    if ids:
        all_ids = np.concatenate(ids).astype(np.int64)
        uniq, counts = np.unique(all_ids, return_counts=True)
        dup = uniq[counts > 1]
        if dup.size:
            problems.append(f"{path / RUNS}: duplicate '{ID_COLUMN}' {_id_ranges(dup)} "
                            f"({dup.size} id(s))")
        if samples is not None:
            outside = uniq[(uniq < 0) | (uniq >= samples)]
            if outside.size:
                problems.append(f"{path / RUNS}: '{ID_COLUMN}' outside 0..{samples - 1} "
                                f"(manifest 'samples' = {samples}): {_id_ranges(outside)}")
            missing = np.setdiff1d(np.arange(samples, dtype=np.int64), uniq)
            if missing.size:
                problems.append(f"{path / RUNS}: missing '{ID_COLUMN}' {_id_ranges(missing)} "
                                f"({missing.size} of {samples})")
    return problems


@dataclass
class ResultsFolder:
    """A loaded results directory (``marv_jax.api.Results`` adds the report and the gate)."""

    path: Path
    manifest: dict[str, Any]
    runs: pd.DataFrame
    histories: pd.DataFrame | None
    inputs: list[str] = field(default_factory=list)
    metrics: list[str] = field(default_factory=list)
    problems: list[str] = field(default_factory=list)

    @property
    def name(self) -> str:
        campaign = self.manifest.get("campaign") or {}
        return str(campaign.get("name") or self.path.name)

    @property
    def config_hash(self) -> str:
        return str(self.manifest.get(HASH_KEY, "?"))


def load(path: str | Path, *, strict: bool = False) -> ResultsFolder:
    """Read a results directory. ``problems`` holds :func:`verify_results`; with ``strict``
    any problem raises :class:`ResultsError`."""
    path = resolve_dir(path)
    problems = verify_results(path)
    if strict and problems:
        raise ResultsError("results directory fails verification:\n  " + "\n  ".join(problems))
    manifest = load_manifest(path)
    runs = load_runs(path)
    return ResultsFolder(path=path, manifest=manifest, runs=runs, histories=load_histories(path),
                   inputs=input_columns(runs, manifest), metrics=metric_columns(runs, manifest),
                   problems=problems)


__all__ = ["ResultsError", "ResultsFolder", "load", "load_manifest", "load_runs", "load_histories",
           "verify_results", "part_files", "input_columns", "metric_columns", "failed_mask",
           "requirements", "requirement_columns",
           "resolve_dir"]


def load_dgsm(path: str | Path, manifest: dict | None = None) -> tuple[pd.DataFrame, dict] | None:
    """The DGSM study ``marv dgsm`` stored in a results directory: (its indices table, its
    ``dgsm.json``), or None when there is none. ResultsError (exit 2) when it is unreadable or
    was computed for another campaign (its config hash differs from ``manifest``'s)."""
    folder = _dir(path) / DGSM_DIR
    meta_path, table_path = folder / DGSM_META, folder / DGSM_INDICES
    if not meta_path.exists():
        return None
    try:
        meta = json.loads(meta_path.read_text())
        table = pd.read_csv(table_path)
    except (OSError, ValueError) as exc:
        raise ResultsError(f"{folder}: unreadable DGSM study ({exc}); run `marv dgsm` again") \
            from None
    theirs = meta.get(HASH_KEY)
    if manifest is not None and theirs != manifest.get(HASH_KEY):
        raise ResultsError(f"{folder}: a DGSM study of another campaign (config "
                           f"{str(theirs)[:12]}; these results are "
                           f"{str(manifest.get(HASH_KEY))[:12]}): run `marv dgsm` again")
    return table, meta


def verify(out_dir: str | Path) -> tuple[bool, list[str]]:
    """Every sample id 0…samples−1 present exactly once, under one config hash equal to the
    manifest's (:func:`verify_results`). Returns (ok, lines of report). Reads the store only
    (``marv verify`` does not start JAX)."""
    from marv_jax.store import io

    out = Path(out_dir)
    problems = verify_results(out)
    if problems:
        return False, problems
    manifest = io.read_json(out / "manifest.json")
    n_parts = len(io.list_parts(out / RUNS))
    return True, [f"ok: {manifest['samples']} samples in {n_parts} part file(s), config "
                  f"{str(manifest[HASH_KEY])[:12]}"]
