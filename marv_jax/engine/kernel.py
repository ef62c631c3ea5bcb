"""The one vmap and its kernels: a campaign's plant, the compiled, batched, sharded
``simulate.run``, and rows from it (docs/model.md §10a).

* ``Plant``: the nominal ``Params`` of a campaign, each dispersed path's attribute and factor
  (``config.param_attr_path``), ``params(leaves)`` setting the dispersed leaves, and an
  ``in_axes`` pytree (0 dispersed, None elsewhere) for ``jax.vmap(simulate.run)`` — the only
  vmap of the model (``batched_run``). The dispersed leaves belong to the plant only:
  ``Params.model``, the controller's nominal model, keeps the nominal values. The values
  (YAML units) become leaves (SI) in ``engine.problem.Problem``, a ``Plant`` with the sampler
  and the chain to rows: the one conversion.
* ``get_kernel``: that vmap compiled once per plant structure, batch and devices (ahead of time:
  ``jit(...).lower(...).compile()``), sharded over a 1-D mesh of the local devices
  (``NamedSharding``, axis "batch").
* ``rows_frame``: the rows of a batch; ``compute_rows``, ``compute_rows_from_values``,
  ``rerun_samples``: shorthands for ``Problem(c).rows`` / ``.histories``.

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

import contextlib
import dataclasses
import functools
import time
from collections.abc import Sequence
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
from jax.sharding import NamedSharding
from jax.sharding import PartitionSpec as P

from marv_jax.engine import cache
from marv_jax.engine.sampling import Sampler
from marv_jax.model import metrics as metrics_mod
from marv_jax.model import simulate, types
from marv_jax.model.columns import AIR_COLUMNS, METRIC_COLUMNS, REQUIREMENTS_KEY, Status
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError, Precision
from marv_jax.store.layout import (
    resolve,
)

LANES = 8  # per-device batch granularity (see the module docstring)

# Number of times each kernel kind was traced (the tests check that a campaign traces once),
# and loaded as an exported program instead (``cache.load_export``: no trace).
TRACE_COUNT = {"sweep": 0, "history": 0}
LOAD_COUNT = {"sweep": 0, "history": 0}
KERNELS_MAX = 8  # compiled kernels a process keeps (the least recently used dropped first)


_KERNELS = cache.Recent(KERNELS_MAX)  # cache.Recent says why a bound



# --- the plant of a batch and the kernels --------------------------------------------------------

def _dtype(c):
    return jnp.float32 if c.precision == Precision.FLOAT32 else jnp.float64


class Plant:
    """Nominal ``Params`` of a campaign, its dispersed leaves' attributes and factors (``attrs``:
    (attribute path, factor SI → YAML) per dispersed path) and the vmap's ``in_axes``; the
    leaves themselves (YAML → SI) come from ``engine.problem.Problem.leaves``.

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

    def params(self, leaves, nominal=None) -> types.Params:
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


BATCH_AXIS = "lanes"  # the vmapped axis's name: the early-exit test reduces over it


def batched_run(p: types.Params, in_axes, save_every: int, dtype, early_exit: bool = False):
    """``simulate.run`` over a batch of plants (the one vmap of the model). ``early_exit``
    (static; ignored with a history): the batch stops stepping once every run in it has a
    terminal status (``sim.early_exit``; the test reduced over the batch, :data:`BATCH_AXIS`,
    so the rows are bitwise the full-length program's: docs/model.md §10a)."""
    early_exit = early_exit and save_every == 0
    run = functools.partial(simulate.run, save_every=save_every, dtype=dtype,
                            early_exit=early_exit, batch_axis=BATCH_AXIS if early_exit else None)
    return jax.vmap(run, in_axes=(in_axes,), axis_name=BATCH_AXIS if early_exit else None)(p)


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

    def put(self, plant: Plant, leaves) -> types.Params:
        arrays = [jax.device_put(leaf, self.batch_sharding) for leaf in leaves]
        return plant.params(arrays, self.nominal_on_device)


def get_kernel(plant: Plant, batch: int, devices, save_every: int = 0) -> Kernel:
    """The compiled kernel for this plant structure, batch and devices (cached per process)."""
    devices = tuple(devices)
    # the code the trace reaches, as it is in memory now (a law patched from outside the
    # package is another kernel: cache.code_hash)
    key = (plant.structure_key(), batch, tuple(d.id for d in devices), save_every,
           traced_code_hash(plant))
    kern = _KERNELS.get(key)
    if kern is not None:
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

    def one_batch(p):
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
                compiled, export = _exported_kernel(plant, one_batch, kind, save_every, batch,
                                                    devices, shardings, abstract)
            except Exception as exc:  # noqa: BLE001 — a program that cannot be exported is traced
                why = f"{type(exc).__name__}: {' '.join(str(exc).split())[:200]}"
        if why is not None:
            compiled = jax.jit(one_batch, in_shardings=(shardings,)).lower(abstract).compile()
            export = "off" if cache.current_dir() is None else f"fallback: {why}"
    compile_s = time.perf_counter() - t0
    kern = Kernel(compiled, batch, devices, batch_sh, repl, None, compile_s, save_every,
                  cache.describe(counts), export)
    _KERNELS.put(key, kern)
    return dataclasses.replace(kern, nominal_on_device=_replicate(plant, repl))


def clear_kernels() -> None:
    """Drop this process's compiled kernels (``jax.clear_caches()`` drops JAX's own): their
    executables are freed once nothing else holds them."""
    _KERNELS.clear()


def traced_code_hash(plant: Plant | None = None) -> str:
    """``cache.code_hash`` of :func:`batched_run`: the Python code a kernel's trace can reach
    (``simulate.run`` and everything it names), as it is in memory now — and with a ``plant``
    whose autopilot is a plug-in (docs/autopilot.md), the plug-in's class and its ``Gains``
    class with all they name: the law reaches the trace as a static field of the parameters
    (``Controller.plugin``), an object the names from ``batched_run`` do not lead to, so an
    edited plug-in is another kernel, never a stale one."""
    return cache.code_hash(batched_run, *plugin_code_roots(plant))


def plugin_code_roots(plant: Plant | None) -> tuple:
    """The roots of a plug-in autopilot's code for :func:`traced_code_hash`
    (:func:`autopilot_code_roots`); () for a built-in law."""
    if plant is None or plant.nominal.controller.kind != types.ControllerKind.PLUGIN:
        return ()
    return autopilot_code_roots(plant.nominal.controller.plugin)


def autopilot_code_roots(obj) -> tuple:
    """A plug-in autopilot's code roots: its class (or the object itself when it is a class)
    and its ``Gains`` — what the kernel's key hashes and the manifest's ``autopilot`` records."""
    return (obj if isinstance(obj, type) else type(obj), obj.Gains)


def export_key(plant: Plant, batch: int, devices, save_every: int = 0) -> str:
    """The key of a kernel's exported program (``cache.export_key``): the package source and
    JAX versions, the code the trace reaches as it is in memory (:func:`traced_code_hash`: a
    patched law is another key), and everything static the trace depends on — kind and
    ``save_every``, batch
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
                   tuple((np.shape(x), str(np.asarray(x).dtype)) for x in leaves),
                   *cache.trace_flags(x64))
    return cache.export_key(description, traced_code_hash(plant))


def kernel_cached(plant: Plant, batch: int, devices, save_every: int = 0) -> bool:
    """Whether :func:`get_kernel` will load this kernel rather than compile it: in this
    process's kernels, or its exported program stored (its executable then mostly a hit in
    JAX's cache). A hint for the messages, never for correctness."""
    devices = tuple(devices)
    key = (plant.structure_key(), batch, tuple(d.id for d in devices), save_every,
           traced_code_hash(plant))
    return key in _KERNELS or export_ready(plant, batch, devices, save_every)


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


def _exported_kernel(plant: Plant, fn, kind: str, save_every: int, batch: int, devices,
                     shardings, abstract) -> tuple[_FlatCall, str]:
    """The kernel through ``jax.export`` (``cache.exported_program``): loaded from the cache
    folder when a run of the same source, JAX and static structure stored it (no trace), else
    traced, exported and stored; either way the exported program is compiled, so a cold and a
    warm run run the same executable. Returns (callable, 'hit' | 'miss').

    The exported function takes the plant's leaves flat (the ``Params`` classes need no
    serialisation) and returns its outputs flat; the output treedef is stored beside it.
    Per-device batch, shardings and devices enter the key, so the sharded program of
    ``--devices N`` is exported like the one of a single device."""
    ptree = jax.tree_util.tree_structure(plant.nominal)
    flat_sh = tuple(jax.tree_util.tree_leaves(shardings))
    flat_abs = tuple(jax.tree_util.tree_leaves(abstract))
    if not len(flat_sh) == len(flat_abs) == ptree.num_leaves:
        raise ValueError("the plant's leaves and shardings do not line up")

    def flat_kernel(*leaves):
        return fn(jax.tree_util.tree_unflatten(ptree, leaves))

    compiled, out_tree, state = cache.exported_program(
        export_key(plant, batch, devices, save_every), flat_kernel, flat_abs, flat_sh)
    if state == "hit":
        LOAD_COUNT[kind] += 1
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

def pad_ids(ids: np.ndarray, batch: int) -> np.ndarray:
    return np.concatenate([ids, np.full(batch - len(ids), ids[-1], dtype=np.int64)])


def rows_frame(sampler: Sampler, ids: np.ndarray, values: dict, metrics: dict,
               status, requirements: Sequence[str] = ()) -> pd.DataFrame:
    """The result table of some samples: id, status, inputs (YAML units), metrics, then the
    columns ``requirements`` (the campaign's requirement names, ``config.requirement_columns``;
    docs/model.md §10b), the air summaries and the labels."""
    n = len(ids)
    status = np.asarray(status)[:n]
    cols: dict[str, Any] = {"sample_id": np.asarray(ids, dtype=np.int64),
                            "status": pd.array([Status.from_code(s).value for s in status],
                                               dtype="string")}
    for col in sampler.columns:
        cols[col] = np.asarray(values[col][:n], dtype=np.float64)
    for m in METRIC_COLUMNS:
        cols[m] = np.asarray(metrics[m], dtype=np.float64)[:n]
    for m in requirements:
        cols[m] = np.asarray(metrics[REQUIREMENTS_KEY][m], dtype=np.float64)[:n]
    for m in AIR_COLUMNS:
        cols[m] = np.asarray(metrics[m], dtype=np.float64)[:n]
    for name, labels in metrics_mod.labels(
            {k: np.asarray(metrics[k])[:n] for k in ("onset_s", "command_time_s",
                                                   "onset_cause_code", "capture_end_s")}
    ).items():
        cols[name] = pd.array(labels, dtype="string")
    return pd.DataFrame(cols)


def compute_rows(c, ids, *, devices=None, chunk_size: int | None = None) -> pd.DataFrame:
    """Rows of the sample ids ``ids`` in memory: ``engine.problem.Problem(c).rows(ids)``."""
    from marv_jax.engine.problem import Problem

    return Problem(c).rows(ids, devices=devices, chunk_size=chunk_size)


def compute_rows_from_values(c, values: dict, *, devices=None,
                             chunk_size: int | None = None) -> pd.DataFrame:
    """Rows of arbitrary points (``sample_id`` = index):
    ``engine.problem.Problem(c).rows(values=values)``."""
    from marv_jax.engine.problem import Problem

    return Problem(c).rows(values=values, devices=devices, chunk_size=chunk_size)


# --- single-sample re-runs and the history kernel ------------------------------------------------

def rerun_samples(c, ids, save_every: int):
    """Single-sample re-runs with histories: ``engine.problem.Problem(c).histories(ids,
    save_every)``. Yields (sample_id, row dict, trajectory DataFrame)."""
    from marv_jax.engine.problem import Problem

    return Problem(c).histories(ids, save_every)


__all__ = ["LANES", "Plant", "Kernel", "batched_run", "get_kernel", "kernel_batch",
           "select_devices", "sample_keys", "pad_ids", "rows_frame", "compute_rows",
           "compute_rows_from_values", "rerun_samples",
           "export_key", "export_ready", "kernel_cached", "traced_code_hash", "plugin_code_roots",
           "autopilot_code_roots",
           "TRACE_COUNT",
           "LOAD_COUNT"]
