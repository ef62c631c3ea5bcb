"""Dispersion campaigns: the kernel (``engine.kernel``) swept over chunks of samples into a
results folder (``store``).

A campaign (``config.Campaign``) is a scenario plus a sample design (``sampling``). The runner

* resolves the campaign and hashes it (``store.layout.config_hash``): sha256 of the canonical
  JSON of every field that determines the rows of ``runs/`` and how they are cut into part files
  (the physics, seed, samples — lhs/sobol only, see ``hashed_fields`` —, sampler, dispersions,
  precision, chunk_size). Not hashed: ``name``, ``description``, ``outputs`` (histories are
  re-made from the rows), ``bounds`` (read by ``marv check``) and ``sim.save_every`` (only `marv
  simulate` histories). ``chunk_size`` *is* hashed, so a resume cuts the samples into the same
  part files; a folder cut otherwise — another chunk size, or an mc/grid campaign grown or
  shrunk — holds the same rows (``layout.same_rows``) and is re-cut by sample id
  (:func:`recut_parts`): only the missing ids run;
* builds its ``engine.problem.Problem`` (sampler, plant, YAML → SI) and compiles its kernel
  once per campaign (``engine.kernel``);
* sweeps the chunks: chunk k+1 is dispatched (asynchronously) before chunk k is fetched, and the
  Parquet file of chunk k is written by a writer thread while k+1 computes;
* re-runs the saved histories' samples, writes the manifest, and merges shard folders.
"""


from __future__ import annotations

import concurrent.futures as cf
import contextlib
import dataclasses
import functools
import json
import math
import platform
import signal
import sys
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import jax
import numpy as np
import pandas as pd

from marv_jax.engine import cache
from marv_jax.engine.kernel import (
    LANES,
    Kernel,
    autopilot_code_roots,
    export_ready,
    kernel_batch,
    kernel_cached,
    select_devices,
)
from marv_jax.engine.problem import Problem
from marv_jax.engine.sampling import Sampler
from marv_jax.model import simulate
from marv_jax.model.columns import AIR_COLUMNS, LABEL_COLUMNS, METRIC_COLUMNS
from marv_jax.model.types import ControllerKind
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io
from marv_jax.store.layout import (
    HASH_KEY,
    MANIFEST_FORMAT,
    chunk_ids,
    chunks_on_disk,
    config_hash,
    hashed_fields,
    mark_stale,
    n_chunks,
    part_hash,
    part_matches,
    preflight,
    read_part_metadata,
    resolve,
    resolved_campaign,
    same_rows,
)
from marv_jax.store.results import failed_mask

# --- output folder: preflight, manifest, parts ---------------------------------------------------

@dataclasses.dataclass
class RunResult:
    out_dir: Path
    config_hash: str
    chunks_total: int
    chunks_done: list[int]
    chunks_run: int
    samples_run: int
    complete: bool
    interrupted: bool
    timings: dict
    histories_written: bool = False

    @property
    def status(self) -> str:
        return "interrupted" if self.interrupted else ("complete" if self.complete else "partial")


def _versions() -> dict:
    import jaxlib

    import marv_jax

    out = {"marv_jax": marv_jax.__version__, "jax": jax.__version__,
           "jaxlib": jaxlib.__version__, "numpy": np.__version__, "pandas": pd.__version__}
    try:
        import scipy

        out["scipy"] = scipy.__version__
    except ImportError:  # pragma: no cover
        pass
    return out


def _platform(devices) -> dict:
    return {"python": platform.python_version(), "system": platform.platform(),
            "machine": platform.machine(), "cpu_count": _cpu_count(),
            "jax_backend": devices[0].platform if devices else None,
            "device_kind": devices[0].device_kind if devices else None,
            "jax_threefry_partitionable": bool(jax.config.jax_threefry_partitionable)}


def _cpu_count():
    import os

    return os.cpu_count()


def build_manifest(c, *, chunks_done, devices=None, shard=None, timings=None, status="",
                   extra=None) -> dict:
    c = resolve(c)
    n = n_chunks(c)
    done = sorted(int(k) for k in chunks_done)
    m = {
        "format": MANIFEST_FORMAT,
        "name": c.name,
        HASH_KEY: config_hash(c),
        "seed": c.seed,
        "samples": c.samples,
        "sampler": c.sampler,
        "chunk_size": c.chunk_size,
        "precision": c.precision,
        "n_chunks": n,
        "chunks_done": done,
        "n_chunks_done": len(done),
        "complete": len(done) == n,
        "status": status,
        "shard": None if shard is None else f"{shard[0]}/{shard[1]}",
        "input_columns": Sampler(c).columns,
        "dispersed": _independent_inputs(c) + air_inputs(c),
        "metric_columns": [*METRIC_COLUMNS, *config.requirement_columns(c)],
        "campaign": resolved_campaign(c),
        "hashed_fields": sorted(hashed_fields(c)),
        "package": _versions(),
        "platform": _platform(devices or []),
        "devices": {"count": len(devices or []), "ids": [d.id for d in devices or []]},
        "kernel": {"lanes": LANES,
                   "batch": kernel_batch(c.chunk_size, len(devices)) if devices else None},
        "timings": timings or {},
        "updated_utc": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
    }
    if extra:
        m.update(extra)
    return m


def provenance(c, overrides=None, source=None) -> dict:
    """What ran, for the manifest and the report: the campaign file, every
    override of the command line in order (``--set PATH=VALUE``; ``--samples N`` and
    ``--chunk-size K`` as ``samples=N``, ``chunk_size=K``; None: not given, e.g. a run from
    Python), and the controller as resolved (kind, loop closure, bandwidth, gains …, YAML
    units)."""
    return {"campaign_file": None if source is None else str(source),
            "overrides": None if overrides is None else [str(o) for o in overrides],
            "controller": resolved_campaign(c).get("controller"),
            "autopilot": autopilot_identity(c)}


def autopilot_identity(c) -> dict:
    """Which law flew (the manifest's ``autopilot``, docs/autopilot.md): a built-in's kind; a
    plug-in's entry, its object (``module:qualname``), the distribution that installs its
    module and that distribution's version (None when it is not installed, e.g. a module on
    the path), and ``code_sha256``: ``cache.code_hash`` of its class and its ``Gains`` (the
    code the kernel's key holds, ``kernel.autopilot_code_roots``)."""
    import importlib.metadata

    k = c.controller
    if k.kind != ControllerKind.PLUGIN:
        return {"kind": k.kind.value, "built_in": True}
    roots = autopilot_code_roots(config.load_autopilot(k.entry))
    cls = roots[0]
    top = cls.__module__.split(".")[0]
    dists = importlib.metadata.packages_distributions().get(top) or []
    dist = dists[0] if dists else None
    version = None
    if dist is not None:
        try:
            version = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            version = None
    return {"kind": k.kind.value, "built_in": False, "entry": k.entry,
            "object": f"{cls.__module__}:{cls.__qualname__}", "distribution": dist,
            "version": version, "code_sha256": cache.code_hash(*roots)}


def _independent_inputs(c) -> list[str]:
    """One input column per draw: the path of a single dispersion, the group column of a group
    (whose path columns are all functions of that one draw)."""
    return [d.group_column or d.paths[0] for d in Sampler(c).dims]


def air_inputs(c) -> list[str]:
    """The summaries of the air a run met (``columns.AIR_COLUMNS``) when the campaign has any
    wind, gust or turbulence: inputs of the sensitivity ranking beside the dispersed ones."""
    p = config.to_params(c)
    windy = p.env.wind and (c.wind.scale != 0.0 or "wind.scale" in Sampler(c).paths
                            or simulate.gust_on(p) or simulate.turbulence_on(p))
    return list(AIR_COLUMNS) if windy else []


class _StopFlag:
    """SIGINT → stop after the chunks in flight (a second Ctrl-C interrupts at once)."""

    def __init__(self, quiet: bool):
        self.requested = False
        self.quiet = quiet
        self._old = None

    def __enter__(self):
        if threading.current_thread() is threading.main_thread():
            self._old = signal.signal(signal.SIGINT, self._handler)
        return self

    def _handler(self, signum, frame):
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("\nmarv: interrupt: finishing the chunk in flight (Ctrl-C again to stop now)",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        if self._old is not None:
            signal.signal(signal.SIGINT, self._old)
        return False


PROGRESS_EVERY_S = 10.0  # a progress line this often when stderr is not a terminal
LONG_RUN_S = 3600.0  # a campaign projected to run longer than this gets a warning


def human_duration(seconds: float) -> str:
    """A duration in s as a person reads it: '42 s', '12 min', '3.4 h', '33 days' ('unknown'
    for an infinite or undefined one)."""
    if not math.isfinite(seconds) or seconds < 0:
        return "unknown"
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 90 * 60:
        return f"{seconds / 60:.0f} min"
    if seconds < 48 * 3600:
        return f"{seconds / 3600:.1f} h"
    if seconds < 2 * 365.25 * 86400:
        return f"{seconds / 86400:.0f} days"
    return f"{seconds / (365.25 * 86400):.0f} years"


class _LineProgress:
    """Progress for a stderr that is no terminal (CI, nohup, a pipe): one line at most every
    PROGRESS_EVERY_S seconds with the samples done, samples/s and the ETA, and a last line."""

    def __init__(self, total: int, desc: str):
        self.total, self.desc, self.done = total, desc, 0
        self.t0 = self.last = time.perf_counter()

    def _line(self, final: bool = False) -> None:
        dt = time.perf_counter() - self.t0
        rate = self.done / dt if dt > 0 else 0.0
        eta = (self.total - self.done) / rate if rate > 0 else float("inf")
        tail = f"done in {human_duration(dt)}" if final else f"ETA {human_duration(eta)}"
        print(f"{self.desc}: {self.done}/{self.total} samples, {rate:.1f} samples/s, {tail}",
              file=sys.stderr, flush=True)

    def update(self, n: int) -> None:
        self.done += n
        now = time.perf_counter()
        if now - self.last >= PROGRESS_EVERY_S:
            self.last = now
            self._line()

    def close(self) -> None:
        if self.done:
            self._line(final=True)


def _progress(total: int, quiet: bool, desc: str):
    """A tqdm bar on a terminal, timed lines elsewhere, nothing with ``quiet``."""
    from tqdm.auto import tqdm

    if not quiet and not sys.stderr.isatty():
        return _LineProgress(total, desc)
    return tqdm(total=total, unit="sample", desc=desc, disable=quiet, dynamic_ncols=True,
                smoothing=0.1, file=sys.stderr)


def _say(quiet: bool, text: str) -> None:
    """One line on stderr about a phase that has no bar (compile, histories)."""
    if not quiet:
        print(text, file=sys.stderr, flush=True)


# --- the sweep ------------------------------------------------------------------------------------

def run_campaign(c, out_dir: str | Path, *, shard: tuple[int, int] | None = None,
                 force: bool = False, quiet: bool = False, devices: int | None = None,
                 histories: bool = True, overrides: list[str] | tuple[str, ...] | None = None,
                 source: str | Path | None = None) -> RunResult:
    """Run (or resume) a campaign into ``out_dir``; see the module docstring.

    Raises ConfigError (nothing created) if the folder is not writable or holds another
    campaign (unless ``force``, which deletes its runs/, manifest and histories first).
    Ctrl-C stops after the chunks in flight: the result has ``interrupted`` set.
    ``overrides`` (the ``--set PATH=VALUE`` of the command, ``samples=``/``chunk_size=`` of
    ``--samples``/``--chunk-size`` included) and ``source`` (the campaign file) go into the
    manifest (:func:`provenance`), which ``marv report`` shows. At the end the outputs made
    from other rows (the report, ``marv simulate --sample`` folders inside) are marked stale
    (``layout.mark_stale``).
    """
    c = resolve(c)
    what_ran = provenance(c, overrides, source)
    out = Path(out_dir)
    h = config_hash(c)
    state = preflight(c, out, force)
    devs = select_devices(devices)
    cache_dir = cache.ensure_configured()  # before the plant's first small programs compile
    plant = Problem(c)
    total = n_chunks(c)
    runs = out / "runs"
    # -- nothing was created before this point --
    done, todo = prepare_folder(c, out, state, shard, force)
    io.write_json(out / "manifest.json",
                  build_manifest(c, chunks_done=done, devices=devs, shard=shard,
                                 status="running", extra=what_ran))
    batch = kernel_batch(c.chunk_size, len(devs))
    timings: dict[str, Any] = {"compile_s": 0.0, "run_s": 0.0, "samples_run": 0,
                               "samples_per_s": None, "histories_s": 0.0,
                               "cache_dir": str(cache_dir or "off")}
    interrupted = False
    written: list[int] = []
    # The history kernel compiles on a second thread: no second compile after the sweep. A
    # compile is C++ on one core, so a cold run compiles both kernels at once; a cache hit is
    # mostly Python tracing (one thread at a time), so a run whose shape was compiled before
    # (``cache.seen``, a hint) traces the history kernel while the sweep runs instead — unless
    # its exported program is stored (no trace: both kernels load at once, before the sweep).
    will_complete = len(done) + len(todo) == total
    want_hist = bool(histories and todo and will_complete and histories_wanted(c, out))
    shape = (repr(plant.structure_key()), batch, tuple(d.id for d in devs))
    warm = (want_hist and cache.seen(shape)
            and not export_ready(plant, LANES, select_devices(None)[:1],
                                 c.outputs.histories.save_every))
    hist_pool = cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="marv-history")
    hist_kernel = (hist_pool.submit(_timed_history_kernel, c, plant) if want_hist and not warm
                   else None)
    with _StopFlag(quiet) as stop:
        try:
            if todo:
                loading = ("loading the compiled kernel from the cache"
                           if kernel_cached(plant, batch, devs) else "compiling the kernel")
                _say(quiet, f"{c.name}: {loading} (batch {batch} on {len(devs)} device(s))…")
                kern = plant.kernel(batch, devs)
                timings["compile_s"] = round(kern.compile_s, 3)
                timings["cache"] = {"sweep": kern.cache, "export": {"sweep": kern.export}}
                if warm:
                    hist_kernel = hist_pool.submit(_timed_history_kernel, c, plant)
                cache.remember(shape)
                carried = state.get("carried") or {}
                samples_todo = sum(len(missing_ids(c, k, carried.get(k))) for k in todo)
                bar = _progress(samples_todo, quiet, c.name)
                t0 = time.perf_counter()
                try:
                    _sweep(c, plant, kern, todo, runs, h, stop, bar, written, carried,
                           warn=None if quiet else
                           functools.partial(_warn_long_run, c.name, samples_todo))
                finally:
                    bar.close()
                    run_s = time.perf_counter() - t0
                    n_run = sum(len(missing_ids(c, k, carried.get(k))) for k in written)
                    timings.update(run_s=round(run_s, 3), samples_run=n_run,
                                   samples_per_s=round(n_run / run_s, 3) if run_s > 0 else None)
            interrupted = stop.requested
        except KeyboardInterrupt:
            interrupted = True
        finally:
            done_now = sorted(set(chunks_on_disk(c, out)))
            status = ("interrupted" if interrupted else
                      "complete" if len(done_now) == total else "partial")
            io.write_json(out / "manifest.json",
                          build_manifest(c, chunks_done=done_now, devices=devs, shard=shard,
                                         timings=timings, status=status, extra=what_ran))
            with contextlib.suppress(OSError, ValueError):  # a mark never fails a run
                mark_stale(c, out)
    complete = len(done_now) == total
    result = RunResult(out, h, total, done_now, len(written),
                       timings["samples_run"], complete, interrupted, timings)
    try:
        if complete and not interrupted and histories:
            t0 = time.perf_counter()
            if hist_kernel is not None:
                if not hist_kernel.done():
                    _say(quiet, f"{c.name}: waiting for the history kernel's compile…")
                kern_h, compile_h = hist_kernel.result()
                timings["history_compile_s"] = round(compile_h, 3)
                cache_t = timings.setdefault("cache", {})
                cache_t["history"] = kern_h.cache
                cache_t.setdefault("export", {})["history"] = kern_h.export
            if histories_wanted(c, out):
                n_hist = c.outputs.histories.first + c.outputs.histories.worst
                _say(quiet, f"{c.name}: re-running the saved histories (up to {n_hist} "
                     "samples)…")
            result.histories_written = write_histories(c, out)
            timings["histories_s"] = round(time.perf_counter() - t0, 3)
            io.write_json(out / "manifest.json",
                          build_manifest(c, chunks_done=done_now, devices=devs, shard=shard,
                                         timings=timings, status="complete", extra=what_ran))
    finally:
        hist_pool.shutdown(wait=True)
    return result


def prepare_folder(c, out: Path, state: dict, shard: tuple[int, int] | None,
                   force: bool) -> tuple[set[int], list[int]]:
    """After :func:`preflight` (``state``): clear the folder under ``force``, make ``runs/``,
    drop temporary files of an interrupted write. Returns (chunks done and valid, chunks of
    this shard still to run). The first thing a run writes; local and Dask runs share it."""
    h, total, runs = config_hash(c), n_chunks(c), out / "runs"
    if force:
        io.remove_paths(runs, out / "manifest.json", out / "histories.parquet")
        state["parts"] = {}
    runs.mkdir(parents=True, exist_ok=True)
    io.remove_temp_files(runs)
    io.remove_temp_files(out)
    done = {k for k, p in state["parts"].items()
            if k < total and part_matches(p, h, chunk_ids(c, k))}
    state["carried"] = recut_parts(c, runs, state["parts"], done)
    mine = [k for k in range(total) if shard is None or k % shard[1] == shard[0]]
    return done, [k for k in mine if k not in done]


def _row_columns(c) -> list[str]:
    """The columns of a row (``kernel.rows_frame``), in order."""
    return ["sample_id", "status", *Sampler(c).columns, *METRIC_COLUMNS,
            *config.requirement_columns(c), *AIR_COLUMNS, *LABEL_COLUMNS]


def recut_parts(c, runs: Path, parts: dict[int, Path], done: set[int]) -> dict[int, pd.DataFrame]:
    """Growing or re-cutting a folder by sample id: the part files of this campaign
    that are not chunks of its current cutting — written with another chunk size, or the old
    last, partial chunk of a campaign that grew (:func:`layout.same_rows`) — are read, and
    their rows, bitwise as they are (a row does not depend on the chunking), re-cut: a chunk
    they cover whole is written now and added to ``done``; the rows of a chunk they cover in
    part are returned ({chunk: rows}), so that the sweep runs only its missing ids. The old
    files not overwritten are then deleted (a folder holds one cutting: ``marv verify``).
    Rows of ids beyond ``samples`` (a campaign that shrank) are dropped with their files."""
    old, known = {}, {}
    for k, path in parts.items():
        if k in done:
            continue
        meta = read_part_metadata(path)
        tag = (meta.get(HASH_KEY), meta.get("chunk_size"))
        if tag not in known:  # one hash per cutting, not per file
            known[tag] = same_rows(c, *tag)
        if known[tag]:
            old[k] = path
    if not old:
        return {}
    columns = _row_columns(c)
    frames = []
    for path in old.values():
        try:
            frame = pd.read_parquet(path)
        except Exception:  # noqa: BLE001 — an unreadable part is re-run
            continue
        if list(frame.columns) == columns:  # another version's columns: re-run its samples
            frames.append(frame)
    h = config_hash(c)
    carried: dict[int, pd.DataFrame] = {}
    rewritten: set[int] = set()
    if frames:
        rows = pd.concat(frames, ignore_index=True).drop_duplicates("sample_id")
        rows = rows[rows["sample_id"] < c.samples].sort_values("sample_id", kind="mergesort")
        chunk_of = rows["sample_id"].to_numpy() // c.chunk_size
        for k in sorted(set(chunk_of.tolist()) - done):
            have = rows[chunk_of == k].reset_index(drop=True)
            if len(have) == len(chunk_ids(c, k)):
                write_part(runs, k, have, c, h)
                done.add(k)
                rewritten.add(k)
            else:
                carried[k] = have
    for k, path in old.items():
        if k not in rewritten:
            with contextlib.suppress(OSError):
                path.unlink()
    return carried


def _timed_history_kernel(c, plant: Problem) -> tuple[Kernel, float]:
    """(history kernel, its compile time in s on its own thread)."""
    kern = plant.history_kernel(c.outputs.histories.save_every)
    return kern, kern.compile_s


def missing_ids(c, k: int, have: pd.DataFrame | None = None) -> np.ndarray:
    """The sample ids of chunk ``k`` still to run: all of them, less those of ``have`` (rows
    kept from another cutting, :func:`recut_parts`)."""
    ids = chunk_ids(c, k)
    if have is None or not len(have):
        return ids
    return np.setdiff1d(ids, have["sample_id"].to_numpy(np.int64)).astype(np.int64)


def _warn_long_run(name: str, total: int, done: int, elapsed_s: float) -> None:
    """After the first chunk: a campaign projected past :data:`LONG_RUN_S` at the rate just
    measured says how long, in human units, and how to stop it (``--samples 100000000``)."""
    if done <= 0 or elapsed_s <= 0:
        return
    eta_s = (total - done) * elapsed_s / done
    if eta_s > LONG_RUN_S:
        print(f"marv: warning: {name}: {total} samples at the {done / elapsed_s:.1f} samples/s "
              f"of the first chunk take ≈ {human_duration(eta_s)} more; Ctrl-C stops after "
              "the chunk in flight and keeps the finished chunks (or run fewer --samples)",
              file=sys.stderr, flush=True)


def _sweep(c, plant: Problem, kern: Kernel, todo: list[int], runs: Path, h: str, stop, bar,
           written: list[int], carried: dict[int, pd.DataFrame] | None = None,
           warn=None) -> None:
    """Dispatch chunk k+1 before fetching chunk k; a writer thread writes the Parquet files.
    A chunk in ``carried`` runs only its missing ids and is written with the kept rows.
    ``warn(done, elapsed_s)`` is called once, after the first chunk (:func:`_warn_long_run`)."""
    carried = carried or {}
    t0 = time.perf_counter()

    def dispatch(k):
        return k, plant.submit(kern, missing_ids(c, k, carried.get(k)))

    def write(k, frame):
        have = carried.get(k)
        if have is not None:  # the chunk's rows kept from another cutting, and the new ones
            frame = pd.concat([have.astype(frame.dtypes.to_dict()), frame], ignore_index=True)
            frame = frame.sort_values("sample_id", kind="mergesort").reset_index(drop=True)
        write_part(runs, k, frame, c, h)
        return k

    with cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="marv-writer") as writer:
        pending_write: cf.Future | None = None
        in_flight = dispatch(todo[0])
        queue = list(todo[1:])
        try:
            while in_flight is not None:
                nxt = dispatch(queue.pop(0)) if queue and not stop.requested else None
                k, batch = in_flight
                frame = plant.frame(batch)
                if pending_write is not None:
                    written.append(pending_write.result())
                pending_write = writer.submit(write, k, frame)
                bar.update(len(batch.ids))
                if warn is not None:
                    warn(len(batch.ids), time.perf_counter() - t0)
                    warn = None
                in_flight = nxt
        finally:
            if pending_write is not None:
                written.append(pending_write.result())


def chunk_frame(c, plant: Problem, kern: Kernel, k: int) -> pd.DataFrame:
    """The rows of chunk ``k`` through ``kern``: what ``_sweep`` does for one chunk
    (``Problem.submit`` then ``Problem.frame``), in one blocking call. Used by the cluster
    tasks (``marv_jax.engine.cluster``)."""
    return plant.frame(plant.submit(kern, chunk_ids(c, k)))


def part_metadata(c, k: int, h: str | None = None) -> dict[str, str]:
    """The Parquet schema metadata of chunk ``k``'s part file (as ``_sweep``'s ``write``)."""
    c = resolve(c)
    return {HASH_KEY: h or config_hash(c), "chunk_index": str(k),
            "chunk_size": str(c.chunk_size), "samples": str(c.samples)}


def write_part(runs: str | Path, k: int, frame: pd.DataFrame, c, h: str | None = None) -> Path:
    """Write chunk ``k``'s rows atomically to ``runs/part-K.parquet``; returns the path."""
    path = io.part_path(runs, k)
    io.write_parquet(path, frame, metadata=part_metadata(c, k, h))
    return path


def valid_part(path: str | Path, c, k: int) -> bool:
    """Whether ``path`` is chunk ``k`` of this campaign (its hash, exactly its sample ids)."""
    return part_matches(Path(path), config_hash(c), chunk_ids(c, k))


# --- histories and single-sample re-runs ---------------------------------------------------------

def _same(a, b) -> bool:
    a, b = float(a), float(b)
    return a == b or (math.isnan(a) and math.isnan(b))


def _difference(metric: str, row_value, rerun_value) -> str:
    """'metric: row R, re-run Q (Δ D, relative E)' for the history re-run warning."""
    a, b = float(row_value), float(rerun_value)
    if not (math.isfinite(a) and math.isfinite(b)):
        return f"{metric}: row {a!r}, re-run {b!r}"
    rel = abs(b - a) / abs(a) if a != 0 else math.inf
    return f"{metric}: row {a!r}, re-run {b!r} (Δ {b - a:.3g}, relative {rel:.3g})"


def select_histories(rows: pd.DataFrame, first: int, worst: int, metric: str,
                     lower_is_worse: bool = False):
    """[(sample_id, 'first'|'worst')]: ids 0…first−1 and the ``worst`` largest ``metric``
    (smallest with ``lower_is_worse``: a ``min`` requirement). A failed run (status not 'ok',
    or a non-finite metric) ranks worst, as in ``marv check`` and ``marv report``; ties go to
    the smaller sample id."""
    ids = rows["sample_id"].to_numpy()
    out = [(int(i), "first") for i in np.sort(ids)[:first]]
    value = rows[metric].to_numpy(dtype=np.float64)
    value = -value if lower_is_worse else value
    failed = failed_mask(rows, metric)
    key = np.where(failed, np.inf, value)
    order = np.lexsort((ids, -key))
    out += [(int(ids[j]), "worst") for j in order[:worst]]
    return out


def _histories_spec(c) -> str:
    hcfg = c.outputs.histories
    return json.dumps({**hcfg.model_dump(mode="json"), "samples": c.samples}, sort_keys=True)


def histories_wanted(c, out_dir: str | Path) -> bool:
    """Whether :func:`write_histories` has work to do: histories are asked for and
    ``histories.parquet`` is missing or belongs to other rows or another selection."""
    c = resolve(c)
    hcfg = c.outputs.histories
    if hcfg.first + hcfg.worst == 0:
        return False
    path = Path(out_dir) / "histories.parquet"
    if path.exists():
        try:
            meta = io.parquet_metadata(path)
            if meta.get(HASH_KEY) == config_hash(c) and meta.get("histories") == _histories_spec(c):
                return False
        except Exception:  # noqa: BLE001
            pass
    return True


def write_histories(c, out_dir: str | Path) -> bool:
    """``histories.parquet``: the first k and worst k samples re-run with their history (long
    format: sample_id, selection, then the columns of ``io.trajectory_frame``). Skipped when an
    up-to-date file exists. Returns whether it wrote the file."""
    c = resolve(c)
    out = Path(out_dir)
    hcfg = c.outputs.histories
    path = out / "histories.parquet"
    h = config_hash(c)
    if not histories_wanted(c, out):
        return False
    rows = pd.read_parquet(out / "runs", columns=["sample_id", "status", hcfg.metric])
    picks = select_histories(rows, hcfg.first, hcfg.worst, hcfg.metric,
                             config.histories_lower_is_worse(c))
    unique = sorted({sid for sid, _ in picks})
    by_id = {}
    full = pd.read_parquet(out / "runs").set_index("sample_id")
    for sid, row, traj in Problem(c).histories(unique, hcfg.save_every):
        by_id[sid] = traj
        bad = [m for m in [*METRIC_COLUMNS, *config.requirement_columns(c)]
               if not _same(row[m], full.loc[sid, m])]
        if bad:
            warnings.warn(f"history re-run of sample {sid} differs from its row in "
                          f"{len(bad)} metric(s): " + "; ".join(
                              _difference(m, full.loc[sid, m], row[m]) for m in bad),
                          RuntimeWarning, stacklevel=2)
    frames = []
    for sid, selection in picks:
        traj = by_id[sid]
        frames.append(pd.concat([pd.DataFrame({"sample_id": np.full(len(traj), sid, np.int64),
                                               "selection": selection}), traj], axis=1))
    df = pd.concat(frames, ignore_index=True)
    df["selection"] = df["selection"].astype("string")
    io.write_parquet(path, df, metadata={HASH_KEY: h, "histories": _histories_spec(c)})
    return True


# --- merge ---------------------------------------------------------------------------------------

def merge(sources: list[str | Path], out_dir: str | Path, force: bool = False) -> dict:
    """Combine shard outputs of one campaign: copy their part files into ``out_dir`` and write
    one manifest. Raises ConfigError (nothing created) on inconsistent inputs."""
    out = Path(out_dir)
    manifests = []
    for src in map(Path, sources):
        mpath = src / "manifest.json"
        if not mpath.exists():
            raise ConfigError(f"{src}: no manifest.json (not a campaign output folder)")
        try:
            manifests.append(io.read_json(mpath))
        except (OSError, ValueError) as exc:
            raise ConfigError(f"{mpath}: unreadable manifest ({exc})") from None
    hashes = {m.get(HASH_KEY) for m in manifests}
    if len(hashes) != 1:
        listing = ", ".join(f"{s} ({str(m.get(HASH_KEY))[:12]})"
                            for s, m in zip(sources, manifests, strict=True))
        raise ConfigError(f"merge: the folders hold different campaigns: {listing}")
    h = hashes.pop()
    c = config.campaign_from_dict(manifests[0]["campaign"], f"{sources[0]}/manifest.json")
    if config_hash(c) != h:
        raise ConfigError(f"{sources[0]}/manifest.json: its campaign does not match its hash "
                          "(written by another version?)")
    problem = io.writable_dir_problem(out)
    if problem:
        raise ConfigError(f"{out}: output directory not writable: {problem}")
    if (out / "manifest.json").exists() and out.resolve() not in [Path(s).resolve()
                                                                  for s in sources]:
        preflight(c, out, force)
    copied = skipped = 0
    runs = out / "runs"
    runs.mkdir(parents=True, exist_ok=True)
    have = {k for k, p in io.list_parts(runs).items() if part_hash(p) == h}
    for src in map(Path, sources):
        for k, p in io.list_parts(src / "runs").items():
            if k in have or part_hash(p) != h:
                skipped += 1
                continue
            dst = io.part_path(runs, k)
            if dst.resolve() != p.resolve():
                io.copy_file(p, dst)
            have.add(k)
            copied += 1
    done = sorted(set(chunks_on_disk(c, out)))
    timings = [{"source": str(s), "shard": m.get("shard"), **(m.get("timings") or {})}
               for s, m in zip(sources, manifests, strict=True)]
    status = "complete" if len(done) == n_chunks(c) else "partial"
    manifest = build_manifest(c, chunks_done=done, status=status,
                              extra={"merged_from": [str(s) for s in sources],
                                     "timings": {"sources": timings}})
    base = manifests[0]
    for key in ("package", "platform", "devices", "kernel"):
        manifest[key] = base.get(key)
    io.write_json(out / "manifest.json", manifest)
    return {"copied": copied, "skipped": skipped, "chunks_done": len(done),
            "n_chunks": n_chunks(c), "complete": status == "complete"}


__all__ = ["run_campaign", "RunResult", "build_manifest", "prepare_folder", "chunk_frame",
           "part_metadata", "write_part", "valid_part", "select_histories", "histories_wanted",
           "write_histories", "merge"]
