"""A run's folder as the store names it: the campaign's identity (its config hash), its chunks
and their part files (``DIR/runs/part-NNNNN.parquet``), the preflight that refuses a folder
holding another campaign, and the campaign a manifest describes (docs/model.md §10a; the layout
of the folder is in ``results``).

JAX-free: the engine writes through these names, the analysis and the studies read with them.
"""

from __future__ import annotations

import hashlib
import json
import math
from pathlib import Path

import numpy as np

from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError, SamplerKind
from marv_jax.store import io

MANIFEST_FORMAT = "marv_jax.campaign/1"  # a file format name: it stays as first written
HASH_KEY = "config_hash"  # Parquet schema metadata key (and manifest key)
NOT_HASHED = ("name", "description", "outputs", "bounds")
# sample i depends on (seed, i) only: the sample count is not hashed (the campaign grows)
GROWING_SAMPLERS = (SamplerKind.MC, SamplerKind.GRID)


# --- the campaign's identity and its chunks -------------------------------------------------------

def resolve(c):
    """The campaign as it runs: ``chunk_size`` capped at ``samples``."""
    if c.chunk_size > c.samples:
        c = c.model_copy(update={"chunk_size": c.samples})
    return c


def resolved_campaign(c) -> dict:
    """Every field of the resolved campaign as plain data (``config.resolved_dict``)."""
    return config.resolved_dict(resolve(c))


def hashed_fields(c) -> dict:
    """The part of the resolved campaign that the config hash covers.

    For the ``mc`` and ``grid`` samplers the sample count is left out: sample i depends on
    (seed, i) only (grid: its cell is i mod n_cells, the other draws are mc's), so a campaign
    grown from 64 to 200 samples into the same folder is the same campaign and runs only the
    new chunks (a chunk whose ids changed — the old last, partial one — is re-run). ``lhs`` and
    ``sobol`` designs depend on the count, which stays in their hash. An aerodynamic table
    (``aero.table``) is hashed by its content's sha256, not its path.
    """
    d = resolved_campaign(c)
    for key in NOT_HASHED:
        d.pop(key, None)
    d["sim"].pop("save_every", None)
    # early exit gives bitwise the rows of the full-length run (docs/model.md §10a): the hash of
    # the rows as before it existed, on or off (a folder written with it off grows with it on)
    d["sim"].pop("early_exit", None)
    for key in ("force_max_n", "power_max_w"):  # +∞, no limit (the default, docs/model.md
        if d["actuator"].get(key) == math.inf:  # §6b): the hash of the rows before it existed
            d["actuator"].pop(key)
    table = d.get("aero", {}).get("table")
    if isinstance(table, dict):  # a table is its content (sha256), wherever the file lies
        table.pop("file", None)
    if d.get("sampler") in GROWING_SAMPLERS:
        d.pop("samples", None)
    return d


def config_hash(c) -> str:
    """sha256 of the canonical JSON (sorted keys, no spaces) of ``hashed_fields``."""
    text = json.dumps(hashed_fields(c), sort_keys=True, separators=(",", ":"))
    return hashlib.sha256(text.encode()).hexdigest()


def rechunked(c, chunk_size: int):
    """``c`` cut into chunks of ``chunk_size`` samples. An mc or grid campaign's sample count
    is raised to ``chunk_size`` when smaller (it is not hashed), so that the cap of
    :func:`resolve` does not bind: the campaign whose config hash a folder cut into
    ``chunk_size`` chunks carries."""
    update = {"chunk_size": int(chunk_size)}
    if c.sampler in GROWING_SAMPLERS and int(chunk_size) > c.samples:
        update["samples"] = int(chunk_size)
    return c.model_copy(update=update)


def same_rows(c, h: str | None, chunk_size) -> bool:
    """Whether a part file or manifest with config hash ``h``, written with ``chunk_size``
    (its metadata), holds rows of this campaign — whatever its sample count (mc, grid) and
    chunk size: a sample's row depends on (the hashed fields, its id) only, bitwise, never on
    how the samples were cut into chunks (docs/model.md §10a). ``chunk_size`` is in the config
    hash only so that a resume cuts the same part files; rows cut otherwise are re-cut."""
    if h is None:
        return False
    if h == config_hash(c):
        return True
    try:
        size = int(chunk_size)
    except (TypeError, ValueError):
        return False
    return size >= 1 and config_hash(rechunked(c, size)) == h


def _flat(data, prefix: str = "") -> dict[str, object]:
    if isinstance(data, dict):
        out: dict[str, object] = {}
        for key, value in data.items():
            out.update(_flat(value, f"{prefix}{key}."))
        return out
    if isinstance(data, list):
        out = {}
        for i, value in enumerate(data):
            out.update(_flat(value, f"{prefix}{i}."))
        return out or {prefix[:-1]: []}
    return {prefix[:-1]: data}


def differing_fields(c, manifest: dict, limit: int = 6) -> list[str]:
    """The hashed fields (dotted paths, ``dispersions.0.pct``) in which a folder's manifest
    campaign and ``c`` differ, as "path: THEIRS there, OURS here" — chunk size and (mc, grid)
    sample count left out (:func:`same_rows`). Empty when the manifest has no readable
    campaign; at most ``limit`` entries and a count of the rest."""
    theirs = manifest.get("campaign")
    if not isinstance(theirs, dict):
        return []
    # an aerodynamic table is compared by the content it had then, which the file on disk
    # may no longer have (validating the recorded sha256 would refuse it)
    table = theirs.get("aero", {}).get("table") if isinstance(theirs.get("aero"), dict) else None
    recorded = table.get("sha256") if isinstance(table, dict) else None
    if recorded is not None:
        theirs = {**theirs, "aero": {**theirs["aero"], "table": {**table, "sha256": None}}}
    try:
        other = config.campaign_from_dict(theirs, "manifest.json")
        a = hashed_fields(rechunked(other, 1))
        if recorded is not None:
            a["aero"]["table"]["sha256"] = recorded
    except (ConfigError, ValueError, TypeError, AttributeError, KeyError):
        a = {k: v for k, v in theirs.items() if k not in NOT_HASHED}
    b = hashed_fields(rechunked(c, 1))
    for d in (a, b):
        d.pop("chunk_size", None)
    fa, fb = _flat(a), _flat(b)
    diffs = [f"{k}: {fa.get(k, '(absent)')!r} there, {fb.get(k, '(absent)')!r} here"
             for k in sorted(set(fa) | set(fb)) if fa.get(k, _MISSING) != fb.get(k, _MISSING)]
    if len(diffs) > limit:
        diffs = diffs[:limit] + [f"… and {len(diffs) - limit} more"]
    return diffs


_MISSING = object()


def n_chunks(c) -> int:
    c = resolve(c)
    return math.ceil(c.samples / c.chunk_size)


def chunk_ids(c, index: int) -> np.ndarray:
    """Sample ids of chunk ``index``."""
    c = resolve(c)
    return np.arange(index * c.chunk_size, min((index + 1) * c.chunk_size, c.samples),
                     dtype=np.int64)


def parse_shard(text: str) -> tuple[int, int]:
    """``"K/N"`` → (K, N) with 0 ≤ K < N."""
    try:
        k, n = (int(x) for x in text.split("/"))
    except ValueError:
        raise ConfigError(f"--shard: '{text}' is not K/N (e.g. 0/2)") from None
    if n < 1 or not 0 <= k < n:
        raise ConfigError(f"--shard: '{text}' needs 0 ≤ K < N")
    return k, n


# --- the part files -------------------------------------------------------------------------------

def part_hash(path: Path) -> str | None:
    try:
        return io.parquet_metadata(path).get(HASH_KEY)
    except Exception:  # noqa: BLE001 — a corrupt file is re-run, not a crash
        return None


def read_part_metadata(path: Path) -> dict:
    """A part file's schema metadata ({} when unreadable: a corrupt file is re-run)."""
    try:
        return dict(io.parquet_metadata(path))
    except Exception:  # noqa: BLE001
        return {}


def preflight(c, out_dir: str | Path, force: bool = False) -> dict:
    """Everything that can refuse a run, before anything is created. Returns what the output
    folder holds: {'manifest': dict|None, 'parts': {index: path}}."""
    out = Path(out_dir)
    problem = io.writable_dir_problem(out)
    if problem:
        raise ConfigError(f"{out}: output directory not writable: {problem}")
    h = config_hash(c)
    manifest = None
    mpath = out / "manifest.json"
    if mpath.exists():
        try:
            manifest = io.read_json(mpath)
        except (OSError, ValueError):
            manifest = {}
        theirs = manifest.get(HASH_KEY)
        if not force and theirs != h and not same_rows(c, theirs, manifest.get("chunk_size")):
            why = ""
            if (manifest.get("samples") != c.samples and c.sampler not in GROWING_SAMPLERS
                    and manifest.get("sampler") == c.sampler):
                why = (f" — a {c.sampler} design depends on the number of samples "
                       f"({manifest.get('samples')} there, {c.samples} here), so every sample "
                       "would change; only an mc or grid campaign grows in place")
            elif fields := differing_fields(c, manifest):
                why = " — it differs in " + "; ".join(fields)
            raise ConfigError(
                f"{out}: holds another campaign ('{manifest.get('name', '?')}', config "
                f"{str(theirs)[:12]}; this one is {h[:12]}){why}: use --force to delete its "
                "results and run this one, or choose another --out")
    parts = io.list_parts(out / "runs")
    if not force:
        for path in parts.values():
            meta = read_part_metadata(path)
            theirs = meta.get(HASH_KEY)
            if (theirs is not None and theirs != h
                    and not same_rows(c, theirs, meta.get("chunk_size"))):
                raise ConfigError(
                    f"{out}: {path.name} belongs to another campaign (config {theirs[:12]}; this "
                    f"one is {h[:12]}): use --force to delete its results and run this one, or "
                    "another --out")
    return {"manifest": manifest, "parts": parts}


def part_matches(path: Path, h: str, ids: np.ndarray) -> bool:
    if part_hash(path) != h:
        return False
    try:
        got = io.read_parquet_columns(path, ["sample_id"])["sample_id"].to_numpy()
    except Exception:  # noqa: BLE001
        return False
    return got.shape == ids.shape and bool(np.all(got == ids))


def chunks_on_disk(c, out: Path) -> list[int]:
    """Chunks whose part file on disk carries this campaign's hash (metadata only)."""
    h = config_hash(c)
    return [k for k, p in io.list_parts(out / "runs").items()
            if k < n_chunks(c) and part_hash(p) == h]


def campaign_from_manifest(manifest: dict, source: str | Path = "manifest.json"):
    """The campaign a results directory ran (``manifest.json``'s ``campaign``, validated), its
    config hash checked against the manifest's; ConfigError (exit 2) otherwise."""
    data = manifest.get("campaign")
    if not isinstance(data, dict):
        raise ConfigError(f"{source}: no 'campaign' mapping (not written by `marv run`)")
    c = config.campaign_from_dict(data, f"{source}: key 'campaign'")
    want = manifest.get(HASH_KEY)
    if want is not None and config_hash(c) != want:
        raise ConfigError(f"{source}: its 'campaign' does not match its '{HASH_KEY}' "
                          f"{str(want)[:12]} (edited, or written by another version)")
    return c


# --- outputs derived from the rows: the report and single-sample re-runs --------------------------

REPORT_DIR = "report"  # DIR/report: `marv report`'s default output
REPORT_META = "report.json"  # which rows a report was made from
STALE_NOTE = "STALE.md"  # written beside an output that no longer describes the rows
STALE_MARK = "<!-- marv: stale -->"  # the first line of summary.md's stale banner


def ids_digest(ids) -> str:
    """sha256 (hex) of the sorted sample ids as int64 bytes: which rows an output describes."""
    arr = np.sort(np.asarray(ids, dtype=np.int64))
    return hashlib.sha256(arr.tobytes()).hexdigest()


def rows_identity(out_dir: str | Path) -> dict:
    """{'rows': count, 'ids_sha256': :func:`ids_digest`} of the part files in ``DIR/runs``
    (their ``sample_id`` columns only)."""
    ids = []
    for path in io.list_parts(Path(out_dir) / "runs").values():
        try:
            ids.append(io.read_parquet_columns(path, ["sample_id"])["sample_id"].to_numpy())
        except Exception:  # noqa: BLE001 — an unreadable part describes no row
            continue
    arr = np.concatenate(ids) if ids else np.zeros(0, np.int64)
    return {"rows": int(arr.size), "ids_sha256": ids_digest(arr)}


def stale_outputs(c, out_dir: str | Path) -> list[tuple[Path, str]]:
    """The outputs in a campaign folder that no longer describe its rows, with why:
    ``report/`` when the rows it records (``report.json``: config hash, chunk size, the ids'
    digest) are not the folder's now (another campaign after ``--force``, a grown folder), and
    every sub-folder with a ``metrics.json`` of ``marv simulate --sample`` whose config hash is
    not this campaign's rows (:func:`same_rows`)."""
    out = Path(out_dir)
    found: list[tuple[Path, str]] = []
    summary = out / REPORT_DIR / "summary.md"
    if summary.exists():
        try:
            meta = io.read_json(out / REPORT_DIR / REPORT_META)
        except (OSError, ValueError):
            meta = {}
        now = rows_identity(out)
        same = (same_rows(c, meta.get(HASH_KEY), meta.get("chunk_size"))
                and meta.get("ids_sha256") == now["ids_sha256"])
        if not same:
            made = (f"{meta['rows']} rows of config {str(meta.get(HASH_KEY))[:12]}"
                    if "rows" in meta else "rows it did not record (an older report)")
            found.append((out / REPORT_DIR, f"this report was made from {made}; the folder "
                          f"now holds {now['rows']} rows of config {config_hash(c)[:12]}: "
                          f"run `marv report {out}` again"))
    for sub in sorted(p for p in out.iterdir() if p.is_dir()) if out.is_dir() else []:
        if sub.name in ("runs", REPORT_DIR) or not (sub / "metrics.json").is_file():
            continue
        try:
            meta = io.read_json(sub / "metrics.json")
        except (OSError, ValueError):
            continue
        theirs = meta.get(HASH_KEY) if isinstance(meta, dict) else None
        if theirs is not None and not same_rows(c, theirs, meta.get("chunk_size")):
            found.append((sub, f"a re-run of sample {meta.get('sample_id', '?')} of another "
                          f"campaign (config {str(theirs)[:12]}; the folder now holds config "
                          f"{config_hash(c)[:12]}): re-run it with `marv simulate CAMPAIGN "
                          f"--sample ID --out {sub}`"))
    return found


def mark_stale(c, out_dir: str | Path) -> list[Path]:
    """Mark every :func:`stale_outputs` of the folder: a ``STALE.md`` beside it saying why, and
    for the report a banner on top of ``summary.md`` and ``"stale"`` in ``report.json``.
    Returns the outputs marked. A later ``marv report`` (or ``marv simulate --sample``)
    replaces them and the mark."""
    marked = []
    for path, reason in stale_outputs(c, out_dir):
        io.write_text(path / STALE_NOTE, f"# Stale\n\n{reason}.\n")
        if path.name == REPORT_DIR and (path / "summary.md").exists():
            text = (path / "summary.md").read_text()
            if text.startswith(STALE_MARK):  # an earlier banner: replaced
                text = text.split("\n\n", 1)[1] if "\n\n" in text else ""
            io.write_text(path / "summary.md",
                          f"{STALE_MARK}\n> **STALE: {reason}.**\n\n{text}")
            try:
                meta = io.read_json(path / REPORT_META)
            except (OSError, ValueError):
                meta = {}
            io.write_json(path / REPORT_META, {**meta, "stale": reason})
        marked.append(path)
    return marked
