"""Dispersion campaigns: one compiled, batched, sharded kernel swept over chunks of samples.

A campaign (``config.Campaign``) is a scenario plus a sample design (``sampling``). The runner

* resolves the campaign and hashes it (``config_hash``): sha256 of the canonical JSON of every
  field that determines the rows of ``runs/`` and how they are cut into part files (the physics,
  seed, samples — lhs/sobol only, see ``hashed_fields`` —, sampler, dispersions, precision,
  chunk_size). Not hashed: ``name``, ``description``, ``outputs`` (histories are re-made from
  the rows), ``bounds`` (read by ``marv check``) and ``sim.save_every`` (only `marv simulate`
  histories). ``chunk_size`` *is* hashed, so a resume cuts the samples into the same part files;
* builds ``Params`` whose dispersed leaves (the plant only: ``Params.model``, the controller's
  nominal model, keeps the nominal values) are arrays of shape (batch,), with an ``in_axes``
  pytree (0 dispersed, None elsewhere) for ``jax.vmap(simulate.run)`` — the only vmap of the model;
* compiles that kernel once per campaign (ahead of time: ``jit(...).lower(...).compile()``) for
  a fixed batch, sharded over a 1-D mesh of the local devices (``NamedSharding``, axis "batch");
* sweeps the chunks: chunk k+1 is dispatched (asynchronously) before chunk k is fetched, and the
  Parquet file of chunk k is written by a writer thread while k+1 computes.

Bitwise reproducibility. XLA:CPU vectorises the batch loop 4 (float64) or 8 (float32) lanes wide
and computes the lanes of a partial vector with scalar code whose last bits differ (measured:
batches of 2 or 7 differ from 4, 8, 16, 64 in ~1e-17 of the state, then in the metrics); an
unbatched ``simulate.run`` differs too. So the kernel's batch per device is always a multiple of
``LANES`` = 8 (the chunk is padded by repeating its last sample; padded rows are dropped), and
every single-sample re-run (``histories.parquet``, ``marv simulate --sample``) goes through the
same vmapped ``simulate.run`` with a batch of ``LANES`` on one device. A sample's row then does
not depend on the chunk size, the chunk order, the device count or a resume; the tests check it.

On CPU, several cores become several JAX devices only with
``XLA_FLAGS=--xla_force_host_platform_device_count=N`` set before JAX starts (``marv run
--devices N`` does it). The persistent compilation cache (``marv_jax.engine.cache``, on by
default) makes a second run of the same campaign shape load its kernels instead of compiling
them, and its exported programs (``jax.export``, :func:`export_key`) let that run skip the trace
too: with the cache on, a kernel is always compiled from its exported program
(``jit(exported.call)``), the same executable whether the program was traced now or loaded; it
is bitwise the traced one's.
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
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from marv_jax.engine import cache
from marv_jax.engine.sampling import Sampler
from marv_jax.model import simulate
from marv_jax.numerics import metrics as metrics_mod
from marv_jax.numerics.integrate import history_times
from marv_jax.numerics.metrics import AIR_COLUMNS, METRIC_COLUMNS, STATUS_NAMES
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError, Precision
from marv_jax.store import io
from marv_jax.store.layout import (
    HASH_KEY,
    MANIFEST_FORMAT,
    chunk_ids,
    chunks_on_disk,
    config_hash,
    hashed_fields,
    n_chunks,
    parse_shard,
    part_hash,
    part_matches,
    preflight,
    resolve,
    resolved_campaign,
)
from marv_jax.store.results import failed_mask
from marv_jax.store.results import verify as verify  # the store's check, JAX-free

LANES = 8  # per-device batch granularity (see the module docstring)

# Number of times each kernel kind was traced (the tests check that a campaign traces once),
# and loaded as an exported program instead (``cache.load_export``: no trace).
TRACE_COUNT = {"sweep": 0, "history": 0}
LOAD_COUNT = {"sweep": 0, "history": 0}
_KERNELS: dict[Any, Any] = {}



# --- the plant of a batch and the kernels --------------------------------------------------------

def _dtype(c):
    return jnp.float32 if c.precision == Precision.FLOAT32 else jnp.float64


class Plant:
    """Nominal ``Params`` of a campaign and how sampled values (YAML units) become leaves.

    A campaign whose air is random (layered profiles, turbulence: ``simulate.random_environment``)
    also batches ``Params.key``, each sample's key ``fold_in(key(seed), sample_id)``
    (``config.sample_key_data``): its last leaf.
    """

    def __init__(self, c):
        c = resolve(c)
        self.campaign = c
        self.dtype = _dtype(c)
        self.np_dtype = np.dtype(self.dtype)
        self.sampler = Sampler(c)
        self.paths = self.sampler.paths
        self.nominal = config.to_params(c, self.dtype, dispersed=self.paths)
        self.attrs = [config.param_attr_path(p) for p in self.paths]
        self.random = simulate.random_environment(self.nominal)
        self.early_exit = bool(c.sim.early_exit)
        axes = jax.tree_util.tree_map(lambda _: None, self.nominal)
        for attrs, _ in self.attrs:
            axes = config.with_leaf(axes, attrs, 0)
        if self.random:
            axes = config.with_leaf(axes, ("key",), 0)
        self.in_axes = axes

    def leaves(self, values: dict[str, np.ndarray], ids=None) -> list[np.ndarray]:
        """SI arrays of the dispersed leaves (the unit conversion of ``config.to_params``), and
        the samples' keys (uint32 (n, 2)) when the air is random: ``ids`` are then the sample
        ids (for points that are not the campaign's samples, their index)."""
        out = [(np.asarray(values[p], dtype=np.float64) / factor).astype(self.np_dtype)
               for p, (_, factor) in zip(self.paths, self.attrs, strict=True)]
        if self.random:
            if ids is None:
                raise ValueError("a campaign with a random environment needs the sample ids")
            out.append(sample_keys(self.campaign.seed, ids))
        return out

    def params(self, leaves, nominal=None) -> simulate.Params:
        """``nominal`` (default: the host nominal) with the dispersed leaves set to ``leaves``.

        Without the key leaf (the gradient studies: ``worst_case``, DGSM) a random air is held
        at the nominal's, which is sample 0's realisation (``config.to_params``)."""
        p = self.nominal if nominal is None else nominal
        attrs = [a for a, _ in self.attrs]
        if self.random and len(leaves) == len(attrs) + 1:
            attrs.append(("key",))
        for path, leaf in zip(attrs, leaves, strict=True):
            p = config.with_leaf(p, path, leaf)
        return p

    def structure_key(self):
        leaves, treedef = jax.tree_util.tree_flatten(self.nominal)
        return (treedef, tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves),
                tuple(a for a, _ in self.attrs), str(self.np_dtype), self.early_exit)


@functools.partial(jax.jit, static_argnums=0)
def _sample_keys_jit(seed: int, ids):
    root = jax.random.key(seed)
    return jax.vmap(lambda i: jax.random.key_data(jax.random.fold_in(root, i)))(ids)


def sample_keys(seed: int, ids) -> np.ndarray:
    """Raw key data fold_in(key(seed), i) of the sample ids ``ids`` → (n, 2) uint32 (the same
    bits as :func:`config.sample_key_data` for each id: integer threefry batches exactly)."""
    ids = np.asarray(ids, dtype=np.uint32)
    return np.asarray(_sample_keys_jit(int(seed), jnp.asarray(ids)), dtype=np.uint32)


def batched_run(p: simulate.Params, in_axes, save_every: int, dtype, early_exit: bool = False):
    """``simulate.run`` over a batch of plants (the one vmap of the model). ``early_exit``
    (static; ignored with a history): the batch stops stepping once every run in it has a
    terminal status (``sim.early_exit``)."""
    run = functools.partial(simulate.run, save_every=save_every, dtype=dtype,
                            early_exit=early_exit and save_every == 0)
    return jax.vmap(run, in_axes=(in_axes,))(p)


@dataclasses.dataclass
class Kernel:
    """A compiled batched kernel: ``compiled(params)`` → (metrics, status[, history])."""

    compiled: Any
    batch: int
    devices: tuple
    batch_sharding: NamedSharding
    replicated: NamedSharding
    nominal_on_device: Any
    compile_s: float
    save_every: int
    cache: str = "off"  # the persistent cache: 'hit' (loaded), 'miss' (compiled), 'off', 'mixed'
    export: str = "off"  # the exported program: 'hit' (loaded, not traced), 'miss' (traced and
    #                     stored), 'off' (the cache is off), 'fallback: why' (traced, not exported)

    def put(self, plant: Plant, leaves) -> simulate.Params:
        arrays = [jax.device_put(leaf, self.batch_sharding) for leaf in leaves]
        return plant.params(arrays, self.nominal_on_device)


def get_kernel(plant: Plant, batch: int, devices, save_every: int = 0) -> Kernel:
    """The compiled kernel for this plant structure, batch and devices (cached per process)."""
    devices = tuple(devices)
    key = (plant.structure_key(), batch, tuple(d.id for d in devices), save_every)
    if key in _KERNELS:
        kern = _KERNELS[key]
        return dataclasses.replace(kern, compile_s=0.0, cache="process", export="process",
                                   nominal_on_device=_replicate(plant, kern.replicated))
    cache.ensure_configured()
    if batch % (LANES * len(devices)):
        raise ValueError(f"batch {batch} is not a multiple of {LANES} × {len(devices)} devices")
    mesh = jax.make_mesh((len(devices),), ("batch",), axis_types=(jax.sharding.AxisType.Auto,),
                         devices=devices)
    batch_sh = NamedSharding(mesh, P("batch"))
    repl = NamedSharding(mesh, P())
    in_axes, dtype = plant.in_axes, plant.dtype
    kind = "history" if save_every else "sweep"

    def kernel(p):
        TRACE_COUNT[kind] += 1
        metrics, status, history = batched_run(p, in_axes, save_every, dtype, plant.early_exit)
        return (metrics, status, history) if save_every else (metrics, status)

    is_none = lambda x: x is None  # noqa: E731
    shardings = jax.tree_util.tree_map(lambda ax, _: batch_sh if ax == 0 else repl,
                                       in_axes, plant.nominal, is_leaf=is_none)
    abstract = jax.tree_util.tree_map(
        lambda ax, leaf: jax.ShapeDtypeStruct(((batch,) if ax == 0 else ()) + np.shape(leaf),
                                              np.asarray(leaf).dtype,
                                              sharding=batch_sh if ax == 0 else repl),
        in_axes, plant.nominal, is_leaf=is_none)
    # A float32 campaign is traced with 64-bit types off, so that no float64 constant of the
    # model (e.g. a jnp.array literal, an atmosphere table) promotes the state back to float64.
    x64 = jax.enable_x64(False) if plant.np_dtype == np.float32 else contextlib.nullcontext()
    t0 = time.perf_counter()
    with x64, cache.counter() as counts:
        why = cache.export_available()
        if why is None:
            try:
                compiled, export = _exported_kernel(plant, kernel, kind, save_every, batch,
                                                    devices, shardings, abstract)
            except Exception as exc:  # noqa: BLE001 — a program that cannot be exported is traced
                why = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        if why is not None:
            compiled = jax.jit(kernel, in_shardings=(shardings,)).lower(abstract).compile()
            export = "off" if cache.current_dir() is None else f"fallback: {why}"
    compile_s = time.perf_counter() - t0
    kern = Kernel(compiled, batch, devices, batch_sh, repl, None, compile_s, save_every,
                  cache.describe(counts), export)
    _KERNELS[key] = kern
    return dataclasses.replace(kern, nominal_on_device=_replicate(plant, repl))


def export_key(plant: Plant, batch: int, devices, save_every: int = 0) -> str:
    """The key of a kernel's exported program (``cache.export_key``): the package source and
    JAX versions, and everything static the trace depends on — kind and ``save_every``, batch
    (samples), the device count, platform and kind, the plant's structure (tree, static fields,
    dispersed leaves, dtype, early exit), which leaves are batched, every leaf's shape and
    dtype, and the JAX flags that change a trace (64-bit types as in ``get_kernel``: off for a
    float32 plant)."""
    is_none = lambda x: x is None  # noqa: E731
    axes = tuple(jax.tree_util.tree_leaves(plant.in_axes, is_leaf=is_none))
    leaves = jax.tree_util.tree_leaves(plant.nominal)
    if len(axes) != len(leaves):
        raise ValueError("the plant's leaves and axes do not line up")
    x64 = bool(jax.config.jax_enable_x64) and plant.np_dtype != np.float32
    description = ("history" if save_every else "sweep", int(save_every), int(batch),
                   len(devices), devices[0].platform, devices[0].device_kind,
                   repr(plant.structure_key()), axes,
                   tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves), x64,
                   bool(jax.config.jax_threefry_partitionable),
                   str(jax.config.jax_default_matmul_precision),
                   str(jax.config.jax_numpy_dtype_promotion))
    return cache.export_key(description)


def export_ready(plant: Plant, batch: int, devices, save_every: int = 0) -> bool:
    """Whether :func:`get_kernel` would load this kernel's exported program (no trace)."""
    return cache.export_available() is None and cache.has_export(
        export_key(plant, batch, tuple(devices), save_every))


class _FlatCall:
    """A compiled program of flat leaves called like the traced kernel: ``self(params)`` →
    the kernel's output tree (``out_tree``), ``params`` flattened in the plant's leaf order."""

    def __init__(self, compiled, out_tree):
        self.compiled, self.out_tree = compiled, out_tree

    def __call__(self, p):
        flat = self.compiled(*jax.tree_util.tree_leaves(p))
        return jax.tree_util.tree_unflatten(self.out_tree, flat)


def _exported_kernel(plant: Plant, kernel, kind: str, save_every: int, batch: int, devices,
                     shardings, abstract) -> tuple[_FlatCall, str]:
    """The kernel through ``jax.export`` (``marv_jax.engine.cache``'s exported programs): loaded
    from the cache folder when a run of the same source, JAX and static structure stored it (no
    trace), else traced, exported and stored. Either way the program compiled is the exported
    one — ``jit(exported.call)``, a hit in JAX's persistent cache from the second run on — so a
    cold and a warm run run the same executable. Returns (callable, 'hit' | 'miss').

    The exported function takes the plant's leaves flat (the ``Params`` classes need no
    serialisation) and returns its outputs flat; the output treedef is stored beside it.
    Per-device batch, shardings and devices enter the key, so the sharded program of
    ``--devices N`` is exported like the one of a single device."""
    ptree = jax.tree_util.tree_structure(plant.nominal)
    flat_sh = tuple(jax.tree_util.tree_leaves(shardings))
    flat_abs = tuple(jax.tree_util.tree_leaves(abstract))
    if not len(flat_sh) == len(flat_abs) == ptree.num_leaves:
        raise ValueError("the plant's leaves and shardings do not line up")
    key = export_key(plant, batch, devices, save_every)
    stored = cache.load_export(key)
    if stored is not None:
        exported, out_tree = stored
        LOAD_COUNT[kind] += 1
        state = "hit"
    else:
        box = []

        def flat_kernel(*leaves):
            out = kernel(jax.tree_util.tree_unflatten(ptree, leaves))
            flat, tree = jax.tree_util.tree_flatten(out)
            box.append(tree)
            return flat

        exported = jax.export.export(jax.jit(flat_kernel, in_shardings=flat_sh))(*flat_abs)
        out_tree = box[-1]
        cache.save_export(key, exported, out_tree)
        state = "miss"
    compiled = jax.jit(exported.call, in_shardings=flat_sh).lower(*flat_abs).compile()
    return _FlatCall(compiled, out_tree), state


def _replicate(plant: Plant, repl: NamedSharding):
    return jax.tree_util.tree_map(lambda leaf: jax.device_put(leaf, repl), plant.nominal)


def select_devices(devices: int | None = None) -> list:
    """The first ``devices`` local JAX devices (all of them by default)."""
    local = jax.local_devices()
    if devices is None:
        return list(local)
    if devices < 1:
        raise ConfigError(f"--devices: {devices} must be ≥ 1")
    if devices > len(local):
        raise ConfigError(
            f"--devices {devices}: only {len(local)} JAX device(s) available "
            f"({local[0].platform}); on CPU set XLA_FLAGS=--xla_force_host_platform_device_count="
            f"{devices} before JAX starts (`marv run --devices N` does it when JAX has not "
            "started yet)")
    return list(local[:devices])


def kernel_batch(chunk_size: int, n_devices: int) -> int:
    """Chunk size rounded up to a multiple of LANES × devices."""
    step = LANES * n_devices
    return -(-chunk_size // step) * step


# --- rows -----------------------------------------------------------------------------------------

def _pad(ids: np.ndarray, batch: int) -> np.ndarray:
    return np.concatenate([ids, np.full(batch - len(ids), ids[-1], dtype=np.int64)])


def rows_frame(sampler: Sampler, ids: np.ndarray, values: dict, metrics: dict,
               status) -> pd.DataFrame:
    """The result table of some samples: id, status, inputs (YAML units), metrics."""
    n = len(ids)
    status = np.asarray(status)[:n]
    cols: dict[str, Any] = {"sample_id": np.asarray(ids, dtype=np.int64),
                            "status": pd.array([STATUS_NAMES[int(s)] for s in status],
                                               dtype="string")}
    for col in sampler.columns:
        cols[col] = np.asarray(values[col][:n], dtype=np.float64)
    for m in METRIC_COLUMNS + AIR_COLUMNS:
        cols[m] = np.asarray(metrics[m], dtype=np.float64)[:n]
    for name, labels in metrics_mod.labels(
            {k: np.asarray(metrics[k])[:n] for k in ("onset_s", "command_time_s",
                                                   "onset_cause_code")}).items():
        cols[name] = pd.array(labels, dtype="string")
    return pd.DataFrame(cols)


def compute_rows(c, ids, *, devices=None, chunk_size: int | None = None) -> pd.DataFrame:
    """Rows of the sample ids ``ids`` computed in memory (no files), in chunks of
    ``chunk_size`` (default: the campaign's): the library form of a campaign sweep."""
    c = resolve(c)
    plant = Plant(c)
    devs = select_devices(None if devices is None else devices)
    cs = chunk_size or c.chunk_size
    kern = get_kernel(plant, kernel_batch(cs, len(devs)), devs)
    ids = np.asarray(ids, dtype=np.int64)
    frames = []
    for start in range(0, len(ids), cs):
        part = ids[start:start + cs]
        padded = _pad(part, kern.batch)
        values = plant.sampler.values(padded)
        metrics, status = jax.device_get(
            kern.compiled(kern.put(plant, plant.leaves(values, padded))))
        frames.append(rows_frame(plant.sampler, part, values, metrics, status))
    return pd.concat(frames, ignore_index=True)


def compute_rows_from_values(c, values: dict, *, devices=None,
                             chunk_size: int | None = None) -> pd.DataFrame:
    """Rows of arbitrary input points (not the campaign's sampler: e.g. a Saltelli design)
    computed in memory through the same kernel. ``values`` maps every input column of the
    campaign (``Sampler.columns``: each dispersed path, then the group columns; YAML units) to
    an array with one entry per point; a row's ``sample_id`` is its point's index. Chunks of
    ``chunk_size`` points (default the campaign's ``chunk_size``, not capped at ``samples``)."""
    cs = chunk_size or c.chunk_size
    c = resolve(c)
    plant = Plant(c)
    cols = plant.sampler.columns
    missing = [k for k in cols if k not in values]
    if missing:
        raise ValueError(f"compute_rows_from_values: no values for {missing}")
    arrays = {k: np.asarray(values[k], dtype=np.float64).ravel() for k in cols}
    n = len(arrays[cols[0]])
    if n == 0 or any(len(a) != n for a in arrays.values()):
        raise ValueError("compute_rows_from_values: every column needs the same number (≥ 1) "
                         "of points")
    devs = select_devices(devices)
    kern = get_kernel(plant, kernel_batch(cs, len(devs)), devs)
    frames = []
    for start in range(0, n, cs):
        part = np.arange(start, min(start + cs, n), dtype=np.int64)
        padded = _pad(part, kern.batch)
        vals = {k: a[padded] for k, a in arrays.items()}
        metrics, status = jax.device_get(
            kern.compiled(kern.put(plant, plant.leaves(vals, padded))))
        frames.append(rows_frame(plant.sampler, part, vals, metrics, status))
    return pd.concat(frames, ignore_index=True)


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
        "metric_columns": list(METRIC_COLUMNS),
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


def _independent_inputs(c) -> list[str]:
    """One input column per draw: the path of a single dispersion, the group column of a group
    (whose path columns are all functions of that one draw)."""
    return [d.group_column or d.paths[0] for d in Sampler(c).dims]


def air_inputs(c) -> list[str]:
    """The summaries of the air a run met (``metrics.AIR_COLUMNS``) when the campaign has any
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
        tail = f"done in {dt:.0f} s" if final else f"ETA {eta:.0f} s"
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
                 histories: bool = True) -> RunResult:
    """Run (or resume) a campaign into ``out_dir``; see the module docstring.

    Raises ConfigError (nothing created) if the folder is not writable or holds another
    campaign (unless ``force``, which deletes its runs/, manifest and histories first).
    Ctrl-C stops after the chunks in flight: the result has ``interrupted`` set.
    """
    c = resolve(c)
    out = Path(out_dir)
    h = config_hash(c)
    state = preflight(c, out, force)
    devs = select_devices(devices)
    cache_dir = cache.ensure_configured()  # before the plant's first small programs compile
    plant = Plant(c)
    total = n_chunks(c)
    runs = out / "runs"
    # -- nothing was created before this point --
    done, todo = prepare_folder(c, out, state, shard, force)
    io.write_json(out / "manifest.json",
                  build_manifest(c, chunks_done=done, devices=devs, shard=shard,
                                 status="running"))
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
                _say(quiet, f"{c.name}: compiling the kernel (batch {batch} on {len(devs)} "
                     "device(s))…")
                kern = get_kernel(plant, batch, devs)
                timings["compile_s"] = round(kern.compile_s, 3)
                timings["cache"] = {"sweep": kern.cache, "export": {"sweep": kern.export}}
                if warm:
                    hist_kernel = hist_pool.submit(_timed_history_kernel, c, plant)
                cache.remember(shape)
                samples_todo = sum(len(chunk_ids(c, k)) for k in todo)
                bar = _progress(samples_todo, quiet, c.name)
                t0 = time.perf_counter()
                try:
                    _sweep(c, plant, kern, todo, runs, h, stop, bar, written)
                finally:
                    bar.close()
                    run_s = time.perf_counter() - t0
                    n_run = sum(len(chunk_ids(c, k)) for k in written)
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
                                         timings=timings, status=status))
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
            _say(quiet, f"{c.name}: re-running the saved histories…")
            result.histories_written = write_histories(c, out)
            timings["histories_s"] = round(time.perf_counter() - t0, 3)
            io.write_json(out / "manifest.json",
                          build_manifest(c, chunks_done=done_now, devices=devs, shard=shard,
                                         timings=timings, status="complete"))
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
    mine = [k for k in range(total) if shard is None or k % shard[1] == shard[0]]
    return done, [k for k in mine if k not in done]


def _timed_history_kernel(c, plant: Plant) -> tuple[Kernel, float]:
    """(history kernel, its compile time in s on its own thread)."""
    kern = history_kernel(c, plant)
    return kern, kern.compile_s


def _sweep(c, plant: Plant, kern: Kernel, todo: list[int], runs: Path, h: str, stop, bar,
           written: list[int]) -> None:
    """Dispatch chunk k+1 before fetching chunk k; a writer thread writes the Parquet files."""

    def dispatch(k):
        ids = chunk_ids(c, k)
        padded = _pad(ids, kern.batch)
        values = plant.sampler.values(padded)
        return k, ids, values, kern.compiled(kern.put(plant, plant.leaves(values, padded)))

    def write(k, frame):
        write_part(runs, k, frame, c, h)
        return k

    with cf.ThreadPoolExecutor(max_workers=1, thread_name_prefix="marv-writer") as writer:
        pending_write: cf.Future | None = None
        in_flight = dispatch(todo[0])
        queue = list(todo[1:])
        try:
            while in_flight is not None:
                nxt = dispatch(queue.pop(0)) if queue and not stop.requested else None
                k, ids, values, out = in_flight
                metrics, status = jax.device_get(out)
                frame = rows_frame(plant.sampler, ids, values, metrics, status)
                if pending_write is not None:
                    written.append(pending_write.result())
                pending_write = writer.submit(write, k, frame)
                bar.update(len(ids))
                in_flight = nxt
        finally:
            if pending_write is not None:
                written.append(pending_write.result())


def chunk_frame(c, plant: Plant, kern: Kernel, k: int) -> pd.DataFrame:
    """The rows of chunk ``k`` through ``kern``: what ``_sweep`` does for one chunk (pad to the
    kernel's batch, sample, run, fetch, ``rows_frame``), in one blocking call. Used by the
    cluster tasks (``marv_jax.engine.cluster``)."""
    ids = chunk_ids(c, k)
    padded = _pad(ids, kern.batch)
    values = plant.sampler.values(padded)
    metrics, status = jax.device_get(
        kern.compiled(kern.put(plant, plant.leaves(values, padded))))
    return rows_frame(plant.sampler, ids, values, metrics, status)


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

def rerun_samples(c, ids, save_every: int):
    """Re-run samples one lane each through the batched kernel with history (batch LANES, one
    device). Yields (sample_id, row dict, trajectory DataFrame)."""
    c = resolve(c)
    plant = Plant(c)
    dev = select_devices(None)[:1]
    kern = get_kernel(plant, LANES, dev, save_every=save_every)
    t = history_times(c.sim.n_steps, float(c.sim.dt_s), save_every)
    ids = np.asarray(ids, dtype=np.int64)
    for start in range(0, len(ids), LANES):
        part = ids[start:start + LANES]
        padded = _pad(part, LANES)
        values = plant.sampler.values(padded)
        metrics, status, history = jax.device_get(
            kern.compiled(kern.put(plant, plant.leaves(values, padded))))
        frame = rows_frame(plant.sampler, part, values, metrics, status)
        for lane, sid in enumerate(part):
            lane_hist = jax.tree_util.tree_map(lambda a, j=lane: np.asarray(a)[j], history)
            yield int(sid), frame.iloc[lane].to_dict(), io.trajectory_frame(lane_hist, t)


def rerun_sample(c, sample_id: int, save_every: int | None = None):
    """One sample's row (dict) and full history (DataFrame); its metrics equal the sample's
    campaign row bitwise."""
    c = resolve(c)
    if not 0 <= sample_id < c.samples:
        raise ConfigError(f"--sample: {sample_id} is not a sample id of '{c.name}' "
                          f"(0 … {c.samples - 1})")
    save_every = save_every or c.sim.save_every
    _, row, traj = next(rerun_samples(c, [sample_id], save_every))
    return row, traj


def _same(a, b) -> bool:
    a, b = float(a), float(b)
    return a == b or (math.isnan(a) and math.isnan(b))


def select_histories(rows: pd.DataFrame, first: int, worst: int, metric: str):
    """[(sample_id, 'first'|'worst')]: ids 0…first−1 and the ``worst`` largest ``metric``.
    A failed run (status not 'ok', or a non-finite metric) ranks worst, as in ``marv check``
    and ``marv report``; ties go to the smaller sample id."""
    ids = rows["sample_id"].to_numpy()
    out = [(int(i), "first") for i in np.sort(ids)[:first]]
    value = rows[metric].to_numpy(dtype=np.float64)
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


def history_kernel(c, plant: Plant | None = None) -> Kernel:
    """The compiled history kernel of :func:`rerun_samples` (batch ``LANES`` on the first
    device, ``save_every`` of the campaign's histories): compiled once per process, and loaded
    from the persistent cache when a run of the same shape compiled it before. ``plant``: the
    campaign's, when the caller has built it."""
    c = resolve(c)
    return get_kernel(plant or Plant(c), LANES, select_devices(None)[:1],
                      save_every=c.outputs.histories.save_every)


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
    picks = select_histories(rows, hcfg.first, hcfg.worst, hcfg.metric)
    unique = sorted({sid for sid, _ in picks})
    by_id = {}
    full = pd.read_parquet(out / "runs").set_index("sample_id")
    for sid, row, traj in rerun_samples(c, unique, hcfg.save_every):
        by_id[sid] = traj
        bad = [m for m in METRIC_COLUMNS if not _same(row[m], full.loc[sid, m])]
        if c.sim.early_exit and str(full.loc[sid, "status"]) != "ok":
            bad = []  # a failed run of an early-exit sweep: its last digits may differ (§10a)
        if bad:
            warnings.warn(f"history re-run of sample {sid} differs from its row in {bad}",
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


# --- merge and verify -----------------------------------------------------------------------------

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


__all__ = ["run_campaign", "compute_rows", "compute_rows_from_values", "rerun_sample",
           "rerun_samples", "write_histories", "select_histories", "merge", "verify",
           "config_hash", "hashed_fields",
           "resolved_campaign", "resolve", "n_chunks", "chunk_ids", "parse_shard", "Plant",
           "get_kernel", "batched_run", "kernel_batch", "select_devices", "RunResult", "LANES",
           "TRACE_COUNT", "LOAD_COUNT"]
