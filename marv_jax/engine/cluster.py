"""Campaigns on a Dask cluster: ``marv run --scheduler ADDRESS | --dask-workers N``.

The lead process (the *client*) does what ``campaign.run_campaign`` does around its sweep —
``preflight`` (everything that can refuse a run, before anything is created), the manifest
(``build_manifest``), the scan of the finished parts (``_scan_done``), the histories — and
hands every chunk to the cluster as one task, :func:`run_chunk`. A task

* rebuilds the campaign from its resolved dict (``layout.resolved_campaign``) and checks that
  its config hash is the client's (a worker with another marv_jax version refuses to run);
* builds the campaign's ``engine.problem.Problem`` and its compiled kernel once per worker
  process (cached here, keyed by a digest of the resolved campaign and the device count; JAX's
  persistent compilation cache makes a restarted worker load the kernel instead of compiling
  it);
* computes the chunk's rows with ``campaign.chunk_frame`` — the code path of the local sweep:
  the same padding to a multiple of ``LANES``, the same kernel — so a sample's row is bitwise
  the same whatever ran it (``tests/engine/test_cluster.py`` compares with a local run);
* writes ``runs/part-K.parquet`` atomically (``campaign.write_part``: the metadata of the local
  sweep's parts). The output folder must be on a file system every worker sees.

Nothing lost, nothing duplicated. A worker that dies mid-chunk leaves at most a temporary file
(removed by the next run); the scheduler re-runs its task on another worker (up to the
scheduler's ``distributed.scheduler.allowed-failures``, default 3), and a task that raises is
re-run ``retries`` times. A part file is named by its chunk index, so a chunk computed twice
(a worker that died after its rename, a retry) replaces its file with the same bytes' rows:
duplicates are impossible by construction; a task whose part already exists and is valid does
not recompute it. ``marv verify`` checks the result as for a local run.

Workers. ``--dask-workers N`` starts a ``LocalCluster`` of N processes of one thread each, each
with one JAX device (``XLA_FLAGS=--xla_force_host_platform_device_count=1``) and one-threaded
BLAS/OpenMP, so N workers use about N cores. On an existing cluster each worker uses all the
JAX devices its process sees (``dask worker ADDRESS --nthreads 1 --nworkers N`` with that
``XLA_FLAGS`` is the equivalent); rows do not depend on it. ``docs/cluster.md`` has the
SLURM/PBS (dask-jobqueue) recipes.

``dask.distributed`` is an optional dependency (``pip install -e ".[cluster]"``); this module
imports it only inside the functions that need it.
"""

from __future__ import annotations

import contextlib
import os
import re
import sys
import threading
import time
import uuid
from pathlib import Path
from typing import Any

from marv_jax.engine import cache
from marv_jax.scenario.config import ConfigError
from marv_jax.store import layout

DEFAULT_RETRIES = 3  # re-runs of a task that raised (a dead worker is the scheduler's business)
CONNECT_TIMEOUT_S = 10.0  # --scheduler: how long to wait for the scheduler to answer
INSTALL_HINT = 'pip install -e ".[cluster]"'
_DEVICE_FLAG = r"--xla_force_host_platform_device_count=\S+"


class ClusterError(RuntimeError):
    """A chunk failed on the cluster after its retries (the finished parts are kept)."""


def available() -> bool:
    """Whether ``dask.distributed`` can be imported."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        return False
    return True


def _require_distributed() -> None:
    if not available():
        raise ConfigError("--scheduler / --dask-workers need dask.distributed, which is not "
                          f"installed: {INSTALL_HINT}")


def worker_env(devices: int = 1, base: dict | None = None) -> dict[str, str]:
    """Environment of a local worker process: ``devices`` JAX CPU devices, one-threaded BLAS
    and OpenMP; the other XLA flags of ``base`` (default ``os.environ``) are kept."""
    base = os.environ if base is None else base
    flags = re.sub(_DEVICE_FLAG, "", base.get("XLA_FLAGS", "")).strip()
    flags = f"{flags} --xla_force_host_platform_device_count={int(devices)}".strip()
    return {"XLA_FLAGS": flags, "OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1",
            "MKL_NUM_THREADS": "1"}


# --- the worker side -----------------------------------------------------------------------------

# per worker process: campaigns by hash, kernels by (hash, devices), the most recently used
# kept (a long-lived worker serving one campaign after another: cache.Recent says why)
_STATE = cache.Recent(16)
_LOCK = threading.Lock()


def campaign_spec(c) -> dict:
    """What a task needs to rebuild the campaign: its resolved dict, its config hash, and the
    key of the worker's cache: a digest of the whole resolved campaign (not the config hash,
    which leaves out ``samples`` for mc and grid campaigns: a campaign grown from 40 to 64
    samples has the hash of the 40-sample one, and other chunks)."""
    import hashlib
    import json

    from marv_jax.store import layout

    c = layout.resolve(c)
    resolved = layout.resolved_campaign(c)
    digest = hashlib.sha256(json.dumps(resolved, sort_keys=True).encode()).hexdigest()
    return {"campaign": resolved, "config_hash": layout.config_hash(c), "key": digest}


def _campaign_of(spec: dict):
    from marv_jax.scenario import config

    key = ("campaign", spec["key"])
    if _STATE.get(key) is None:
        c = layout.resolve(config.campaign_from_dict(spec["campaign"], "<cluster task>"))
        _STATE.put(key, (c, layout.config_hash(c)))
    c, h = _STATE.get(key)
    if h != spec["config_hash"]:
        raise RuntimeError(
            f"this worker's marv_jax rebuilds campaign '{c.name}' with config hash {h[:12]}, "
            f"not the client's {spec['config_hash'][:12]}: install the same marv_jax version "
            "on the client and the workers")
    return c


def _kernel_of(spec: dict, devices: int | None):
    """(campaign, problem, kernel, devices, setup seconds: 0 when cached) for this process."""
    from marv_jax.engine import kernel, problem
    key = ("kernel", spec["key"], devices)
    with _LOCK:
        if _STATE.get(key) is not None:
            return (*_STATE.get(key), 0.0)
        t0 = time.perf_counter()
        c = _campaign_of(spec)
        devs = kernel.select_devices(devices)
        prob = problem.Problem(c)
        kern = prob.sweep_kernel(c.chunk_size, devs)
        _STATE.put(key, (c, prob, kern, devs))
        return (c, prob, kern, devs, time.perf_counter() - t0)


def _worker_address() -> str | None:
    try:
        from distributed import get_worker

        return get_worker().address
    except (ImportError, ValueError):
        return None


def run_chunk(spec: dict, out_dir: str, k: int, devices: int | None = None) -> dict:
    """One task: compute chunk ``k`` of the campaign ``spec`` and write its part atomically;
    skip it when a valid part is already there. Returns what happened (for the manifest)."""
    from marv_jax.engine import campaign
    from marv_jax.store import io

    t0 = time.perf_counter()
    c = _campaign_of(spec)
    runs = Path(out_dir) / "runs"
    path = io.part_path(runs, k)
    n = len(layout.chunk_ids(c, k))
    info = {"chunk": int(k), "samples": n, "worker": _worker_address(), "pid": os.getpid()}
    if path.exists() and campaign.valid_part(path, c, k):
        return {**info, "skipped": True, "setup_s": 0.0, "compute_s": 0.0}
    c, prob, kern, devs, setup_s = _kernel_of(spec, devices)
    t1 = time.perf_counter()
    frame = campaign.chunk_frame(c, prob, kern, k)
    campaign.write_part(runs, k, frame, c, spec["config_hash"])
    return {**info, "skipped": False, "setup_s": round(setup_s, 3),
            "compute_s": round(time.perf_counter() - t1, 4),
            "task_s": round(time.perf_counter() - t0, 4), "devices": len(devs),
            "batch": kern.batch, "cache": getattr(kern, "cache", None) if setup_s else "process",
            "platform": campaign._platform(devs)}


def write_histories_task(spec: dict, out_dir: str) -> bool:
    """The histories step (``campaign.write_histories``) as a task, on a worker."""
    from marv_jax.engine import campaign
    return campaign.write_histories(_campaign_of(spec), out_dir)


# --- the client side -----------------------------------------------------------------------------

def _dashboard_address() -> str:
    """The LocalCluster's HTTP server: the usual dashboard port on this host when bokeh is
    installed (``distributed`` serves its dashboard with bokeh only; a taken port falls back
    to a free one), any free port otherwise."""
    return "127.0.0.1:8787" if _has_bokeh() else "127.0.0.1:0"


def _has_bokeh() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


@contextlib.contextmanager
def connect(scheduler: str | None = None, workers: int | None = None, *,
            timeout_s: float = CONNECT_TIMEOUT_S, quiet: bool = True, devices: int | None = None):
    """A ``distributed.Client``: to the scheduler at ``scheduler`` (an address, or a scheduler
    JSON file of ``dask scheduler --scheduler-file``), or to a new ``LocalCluster`` of
    ``workers`` one-threaded processes of ``devices`` (default 1) JAX CPU devices each. An
    unreachable scheduler raises ConfigError naming it after ``timeout_s`` seconds."""
    _require_distributed()
    import logging

    from distributed import Client, LocalCluster

    if (scheduler is None) == (workers is None):
        raise ConfigError("give one of --scheduler ADDRESS and --dask-workers N")
    if scheduler is not None:
        as_file = scheduler.endswith(".json") and Path(scheduler).is_file()
        try:
            client = Client(scheduler_file=scheduler, timeout=timeout_s) if as_file else \
                Client(scheduler, timeout=timeout_s)
        except (OSError, TimeoutError, ValueError, TypeError) as exc:
            raise ConfigError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                              f"{timeout_s:g} s ({type(exc).__name__}: {exc})") from None
        try:
            yield client
        finally:
            client.close()
        return
    if workers < 1:
        raise ConfigError(f"--dask-workers {workers}: must be ≥ 1")
    with LocalCluster(n_workers=workers, threads_per_worker=1, processes=True,
                      dashboard_address=_dashboard_address(), env=worker_env(devices or 1),
                      silence_logs=logging.WARNING if not quiet else logging.ERROR) as lc, \
            Client(lc, timeout=max(timeout_s, 60.0)) as client:
        yield client


def _where(client) -> str:
    info = client.scheduler_info()
    n = len(info.get("workers", {}))
    threads = sum(w.get("nthreads", 0) for w in info.get("workers", {}).values())
    dash = client.dashboard_link
    if not _has_bokeh():
        dash += " (served only where bokeh is installed)"
    return (f"scheduler {client.scheduler.address}, {n} worker(s) with {threads} thread(s) "
            f"now, dashboard {dash}")


def run_campaign_dask(c, out_dir: str | Path, *, scheduler: str | None = None,
                      workers: int | None = None, client=None,
                      shard: tuple[int, int] | None = None, force: bool = False,
                      quiet: bool = False, histories: bool = True,
                      retries: int = DEFAULT_RETRIES, devices: int | None = None,
                      timeout_s: float = CONNECT_TIMEOUT_S, overrides=None, source=None):
    """``campaign.run_campaign`` with the chunks computed on a Dask cluster: at ``scheduler``,
    on a new LocalCluster of ``workers`` processes, or through an existing ``client`` (e.g. of
    a ``dask_jobqueue.SLURMCluster``). The same folder layout, manifest, resume and rows.

    Raises ConfigError (nothing created) for what ``preflight`` refuses and for an unreachable
    scheduler; ClusterError (finished parts and the manifest kept) when a chunk failed after
    its retries. Returns ``campaign.RunResult``. ``overrides`` and ``source`` go into the
    manifest as in ``campaign.run_campaign`` (``campaign.provenance``), and the outputs made
    from other rows are marked stale at the end (``layout.mark_stale``).
    """

    if retries < 0:
        raise ConfigError(f"--retries {retries}: must be ≥ 0")
    c = layout.resolve(c)
    out = Path(out_dir)
    state = layout.preflight(c, out, force)  # before connecting: a refusal costs nothing
    from marv_jax.engine import campaign

    what_ran = campaign.provenance(c, overrides, source)
    if client is not None:
        return _run_on(client, c, out, state, shard, force, quiet, histories, retries,
                       devices, f"client {client.scheduler.address}", what_ran)
    _require_distributed()
    with connect(scheduler, workers, timeout_s=timeout_s, quiet=quiet, devices=devices) as cl:
        where = f"scheduler {scheduler}" if scheduler else f"LocalCluster of {workers}"
        return _run_on(cl, c, out, state, shard, force, quiet, histories, retries, devices,
                       where, what_ran)


def _run_on(client, c, out: Path, state: dict, shard, force: bool, quiet: bool,
            histories: bool, retries: int, devices: int | None, where: str,
            what_ran: dict | None = None):
    from distributed import as_completed

    from marv_jax.engine import campaign
    from marv_jax.store import io

    what_ran = what_ran or {}
    h = layout.config_hash(c)
    total = layout.n_chunks(c)
    # -- nothing was created before this point --
    done, todo = campaign.prepare_folder(c, out, state, shard, force)
    executor = {"kind": "dask", "where": where, "scheduler": client.scheduler.address,
                "dashboard": client.dashboard_link, "retries": retries,
                "workers_at_start": len(client.scheduler_info().get("workers", {}))}
    io.write_json(out / "manifest.json",
                  campaign.build_manifest(c, chunks_done=done, shard=shard, status="running",
                                          extra={"executor": executor, **what_ran}))
    spec = campaign_spec(c)
    timings: dict[str, Any] = {"compile_s": 0.0, "run_s": 0.0, "samples_run": 0,
                               "samples_per_s": None, "histories_s": 0.0}
    results: list[dict] = []
    failures: list[str] = []
    interrupted = False
    if todo:
        campaign._say(quiet, f"{c.name}: {len(todo)} chunk(s) on the Dask cluster: "
                      f"{_where(client)}")
        bar = campaign._progress(sum(len(layout.chunk_ids(c, k)) for k in todo), quiet,
                                 c.name)
        token = uuid.uuid4().hex[:8]
        t0 = time.perf_counter()
        futures = {}
        try:
            for k in todo:
                fut = client.submit(run_chunk, spec, str(out.resolve()), k, devices,
                                    key=f"marv-{c.name}-chunk-{k:05d}-{token}",
                                    retries=retries, priority=total - k, pure=False)
                futures[fut] = k
            for fut in as_completed(list(futures), raise_errors=False):
                if fut.status == "finished":
                    res = fut.result()
                    results.append(res)
                    bar.update(res["samples"])
                else:
                    failures.append(f"chunk {futures[fut]}: {type(fut.exception()).__name__}: "
                                    f"{fut.exception()}")
        except KeyboardInterrupt:
            interrupted = True
            client.cancel(list(futures))
        finally:
            bar.close()
            run_s = time.perf_counter() - t0
            ran = [r for r in results if not r["skipped"]]
            n_run = sum(r["samples"] for r in ran)
            timings.update(run_s=round(run_s, 3), samples_run=n_run,
                           samples_per_s=round(n_run / run_s, 3) if run_s > 0 else None,
                           compile_s=max([r["setup_s"] for r in ran], default=0.0),
                           compute_s=round(sum(r["compute_s"] for r in ran), 3))
    done_now = sorted(set(layout.chunks_on_disk(c, out)))
    complete = len(done_now) == total
    status = "interrupted" if interrupted else "complete" if complete else "partial"
    executor["tasks"] = sorted(results, key=lambda r: r["chunk"])
    extra = {"executor": executor, **_device_fields(c, results), **what_ran}
    io.write_json(out / "manifest.json",
                  campaign.build_manifest(c, chunks_done=done_now, shard=shard, timings=timings,
                                          status=status, extra=extra))
    with contextlib.suppress(OSError, ValueError):  # a mark never fails a run
        layout.mark_stale(c, out)
    ran = [r for r in results if not r["skipped"]]
    result = campaign.RunResult(out, h, total, done_now, len(ran), timings["samples_run"],
                                complete, interrupted, timings)
    if failures:
        raise ClusterError(f"{len(failures)} chunk(s) failed on the cluster after {retries} "
                           f"retries (finished parts kept; run again to resume): "
                           + "; ".join(failures))
    wanted = getattr(campaign, "histories_wanted", lambda c, out: True)
    if complete and not interrupted and histories and wanted(c, out):
        campaign._say(quiet, f"{c.name}: re-running the saved histories on a worker…")
        t0 = time.perf_counter()
        result.histories_written = client.submit(
            write_histories_task, spec, str(out.resolve()), retries=retries, pure=False,
            key=f"marv-{c.name}-histories-{uuid.uuid4().hex[:8]}").result()
        timings["histories_s"] = round(time.perf_counter() - t0, 3)
        io.write_json(out / "manifest.json",
                      campaign.build_manifest(c, chunks_done=done_now, shard=shard,
                                              timings=timings, status="complete", extra=extra))
    return result


def _device_fields(c, results: list[dict]) -> dict:
    """The manifest's ``platform``/``devices``/``kernel`` from what the workers reported."""
    from marv_jax.engine import kernel
    ran = [r for r in results if not r["skipped"]]
    if not ran:
        return {}
    workers = sorted({r["worker"] or str(r["pid"]) for r in ran})
    return {"platform": ran[0]["platform"],
            "devices": {"count": ran[0]["devices"], "per": "worker", "workers": workers},
            "kernel": {"lanes": kernel.LANES, "batch": ran[0]["batch"]}}


def print_summary(c, out: Path, result) -> None:
    """The CLI's closing line (as ``marv run``'s)."""
    t = result.timings
    rate = f", {t['samples_per_s']:.1f} samples/s" if t.get("samples_per_s") else ""
    print(f"{c.name}: {result.status}: {len(result.chunks_done)}/{result.chunks_total} chunks "
          f"in {out} (ran {result.chunks_run} chunk(s), {result.samples_run} samples{rate} on "
          f"the Dask cluster; worker setup {t['compile_s']:.1f} s)", file=sys.stdout)


__all__ = ["run_campaign_dask", "run_chunk", "write_histories_task", "connect", "worker_env",
           "campaign_spec", "available", "ClusterError", "DEFAULT_RETRIES", "CONNECT_TIMEOUT_S"]
