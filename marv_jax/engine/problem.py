"""The dispersed problem of a campaign: the one object a study needs.

``Problem(campaign)`` resolves the campaign once and holds together what every sweep, study and
re-run used to assemble for itself:

* the **sampler** (``engine.sampling.Sampler``): the design's dimensions, the dispersed paths,
  the input columns, ``uniforms(ids)``, ``values(ids)`` and ``values_at(u)`` (uniforms → values
  in YAML units, the one map);
* the **plant** (it *is* an ``engine.kernel.Plant``: the nominal ``Params``, each dispersed
  path's attribute and factor from ``scenario.config.param_attr_path``, the ``in_axes`` of the
  one vmap) and **YAML → SI**, applied here only: ``leaves(values, ids)`` (numpy, for a kernel)
  and ``leaves_jnp(x)`` (traced, differentiable: the gradient studies), then ``params(leaves)``;
* the **kernel** of a batch and devices (``kernel(batch, devices, save_every)``, compiled once
  per process and plant structure: ``engine.kernel.get_kernel``);
* the **chain** ids → pad → sample → leaves → run → rows: ``submit`` (one padded batch,
  dispatched asynchronously) and ``frame`` (fetch it → rows), ``rows(ids, values)`` (any number
  of samples or points, in chunks) and ``histories(ids, save_every)`` (single-sample re-runs with
  their trajectories, bitwise the rows);
* **one flight** of a scenario (``fly_scenario``: its row and history), the unbatched run that
  ``marv simulate``, ``marv_jax.simulate`` and the named cases share.

A row's ``status`` is the name of its ``model.columns.Status`` (a ``str`` enum, so
``rows.status == Status.OK`` reads as it says); the failed-run predicate is
``store.results.failed_mask``. A sample's row depends on (campaign, sample id) only — not on the
chunk size, the chunk order, the device count or the other samples of its batch
(``engine.kernel``'s module doc: batches are whole multiples of ``LANES``, padded by repeating
the last sample).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterator
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from marv_jax.engine.kernel import (
    LANES,
    Kernel,
    Plant,
    get_kernel,
    kernel_batch,
    pad_ids,
    rows_frame,
    sample_keys,
    select_devices,
)
from marv_jax.model import metrics as metrics_mod
from marv_jax.model import simulate
from marv_jax.model.columns import Status
from marv_jax.numerics.integrate import history_times
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io


@dataclasses.dataclass(frozen=True)
class Batch:
    """One padded batch in flight: what :meth:`Problem.frame` needs to make its rows."""

    ids: np.ndarray  # (n,) int64 the rows' sample ids (unpadded, n ≤ the kernel's batch)
    values: dict  # column → (batch,) float64 inputs of the padded batch, YAML units
    out: Any  # the kernel's outputs on the device: (metrics, status[, history])


class Problem(Plant):
    """A campaign's dispersed problem; see the module doc. ``campaign``: a validated
    ``config.Campaign`` (resolved here, once: ``store.layout.resolve``)."""

    def __init__(self, campaign):
        super().__init__(campaign)  # resolves it; builds the sampler and the plant
        self.factors = np.array([f for _, f in self.attrs], dtype=np.float64)

    # --- the sampler ------------------------------------------------------------------------

    @property
    def dims(self) -> list:
        """The design's dimensions (``sampling.Dimension``), in ``dispersions`` order."""
        return self.sampler.dims

    @property
    def n_dims(self) -> int:
        return self.sampler.n_dims

    @property
    def columns(self) -> list[str]:
        """Input columns of the rows: every dispersed path, then the group columns."""
        return self.sampler.columns

    @property
    def samples(self) -> int:
        return self.sampler.samples

    def uniforms(self, ids) -> np.ndarray:
        """u (len(ids), n_dims) in [0, 1) of the sample ids ``ids`` (the design's own)."""
        return self.sampler.uniforms(ids)

    def values(self, ids) -> dict[str, np.ndarray]:
        """Input column → (len(ids),) values in YAML units of the sample ids ``ids``."""
        return self.sampler.values(ids)

    def values_at(self, u) -> dict[str, np.ndarray]:
        """Input column → (n,) values in YAML units at the uniforms ``u`` (n, n_dims): the
        inverse CDFs and the group factors (a study's own points)."""
        u = np.asarray(u, dtype=np.float64)
        if u.ndim != 2 or u.shape[1] != self.n_dims:
            raise ValueError(f"values_at: u must be (n, {self.n_dims}), got {u.shape}")
        return self.sampler.values_at(u)

    # --- YAML → SI: the dispersed leaves ------------------------------------------------------

    def leaves(self, values: dict[str, np.ndarray], ids=None, *, keys=None
               ) -> list[np.ndarray]:
        """The dispersed leaves of points ``values`` (path → (n,) YAML units): SI arrays of the
        plant's dtype, path values divided by their factor (``config.param_attr_path``; the
        only place the engine converts), then, when the air is random, the points' keys
        (uint32 (n, 2)): ``keys`` when given (another air than the samples': e.g. a noise
        seed's), else fold_in(key(seed), id) of the ids ``ids`` (for points that are not the
        campaign's samples, their index)."""
        out = [(np.asarray(values[p], dtype=np.float64) / factor).astype(self.np_dtype)
               for p, factor in zip(self.paths, self.factors, strict=True)]
        if self.random:
            if keys is not None:
                out.append(np.asarray(keys, dtype=np.uint32))
            elif ids is None:
                raise ValueError("a campaign with a random environment needs the sample ids")
            else:
                out.append(sample_keys(self.campaign.seed, ids))
        return out

    def leaves_jnp(self, x) -> list[jax.Array]:
        """The dispersed leaves of the path values ``x`` (…, n_paths) in YAML units, traced
        (differentiable; inside ``jit``/``grad``): SI, x[..., j] / factor_j; no key (a
        gradient study holds a random air at sample 0's: :meth:`params`)."""
        x = jnp.asarray(x)
        return [x[..., j] / self.factors[j] for j in range(len(self.factors))]

    # --- the kernel and the chain -------------------------------------------------------------

    def kernel(self, batch: int, devices, save_every: int = 0) -> Kernel:
        """The compiled kernel of ``batch`` runs (a multiple of ``LANES`` × devices) over the
        JAX devices ``devices`` (a list, or a count: ``kernel.select_devices``); with
        ``save_every`` > 0 it also returns a history every that many steps."""
        if devices is None or isinstance(devices, int):
            devices = select_devices(devices)
        return get_kernel(self, batch, devices, save_every=save_every)

    def sweep_kernel(self, chunk_size: int | None = None, devices=None) -> Kernel:
        """The kernel of chunks of ``chunk_size`` samples (default the campaign's) on
        ``devices`` (default all local ones): batch ``kernel_batch(chunk_size, devices)``."""
        devs = devices if isinstance(devices, list | tuple) else select_devices(devices)
        cs = chunk_size or self.campaign.chunk_size
        return self.kernel(kernel_batch(cs, len(devs)), devs)

    def history_kernel(self, save_every: int | None = None) -> Kernel:
        """The kernel of single-sample re-runs: batch ``LANES`` on the first device, a history
        every ``save_every`` steps (default the campaign's histories')."""
        save_every = save_every or self.campaign.outputs.histories.save_every
        return self.kernel(LANES, select_devices(None)[:1], save_every=save_every)

    def _points(self, values: dict) -> dict[str, np.ndarray]:
        """``values`` as float64 arrays of one length n ≥ 1: every dispersed path is needed; a
        group column not given is NaN (it is read, never run)."""
        missing = [p for p in self.paths if p not in values]
        if missing:
            raise ValueError(f"Problem.rows: no values for {missing}")
        arrays = {k: np.asarray(values[k], dtype=np.float64).ravel()
                  for k in self.columns if k in values}
        n = len(next(iter(arrays.values()))) if arrays else 0
        if n == 0 or any(len(a) != n for a in arrays.values()):
            raise ValueError("Problem.rows: every column needs the same number (≥ 1) of points")
        for k in self.columns:
            arrays.setdefault(k, np.full(n, np.nan))
        return arrays

    def submit(self, kern: Kernel, ids, values: dict | None = None, *, keys=None,
               extra=()) -> Batch:
        """Dispatch one batch (asynchronously): the ids ``ids`` (≤ ``kern.batch``; the keys
        of a random air, the rows' ``sample_id``) padded by repeating the last one, their inputs
        — the campaign's own (``values`` None) or ``values`` (column → (len(ids),)) — the leaves
        and the run. ``keys`` ((len(ids), 2) uint32): the random air's keys in place of the
        ids' (``Problem.leaves``); ``extra``: further batched leaves, each (len(ids), …), after
        the dispersed leaves and the key (a subclass's ``params`` reads them: the rare events'
        layered-air normals). :meth:`frame` fetches it."""
        ids = np.asarray(ids, dtype=np.int64)
        padded = pad_ids(ids, kern.batch)
        take = np.concatenate([np.arange(len(ids)), np.full(kern.batch - len(ids), len(ids) - 1)])
        if values is None:
            vals = self.values(padded)
        else:
            vals = {k: np.asarray(v)[take] for k, v in values.items()}
        leaves = self.leaves(vals, padded, keys=None if keys is None else np.asarray(keys)[take])
        leaves.extend(np.asarray(e)[take].astype(self.np_dtype) for e in extra)
        out = kern.compiled(kern.put(self, leaves))
        return Batch(ids, vals, out)

    def frame(self, batch: Batch) -> pd.DataFrame:
        """The rows of a submitted batch (waits for it): sample_id, status, the input columns
        (YAML units), the metrics and their labels (``kernel.rows_frame``)."""
        metrics, status = jax.device_get(batch.out[:2])
        return rows_frame(self.sampler, batch.ids, batch.values, metrics, status,
                          config.requirement_columns(self.campaign))

    def rows(self, ids=None, values: dict | None = None, *, devices=None,
             chunk_size: int | None = None) -> pd.DataFrame:
        """Rows computed in memory (no files), in chunks of ``chunk_size`` (default the
        campaign's; not capped at ``samples``) through the campaign's compiled kernel.

        * ``ids`` only: the campaign's samples ``ids`` (the library form of a sweep);
        * ``values`` only: arbitrary points (a Saltelli design, a search's points): column →
          (n,) in YAML units, every dispersed path needed; ``sample_id`` and the key of a
          random air are the point's index 0 … n − 1;
        * both: the points ``values`` with the ids ``ids`` (n,) (their keys, their
          ``sample_id``: e.g. all 0 for sample 0's air).

        ``devices``: a count of local JAX devices (default all). Returns one row per sample or
        point, in order."""
        if ids is None and values is None:
            ids = np.arange(self.samples)
        arrays = None if values is None else self._points(values)
        if ids is None:
            ids = np.arange(len(next(iter(arrays.values()))))
        ids = np.asarray(ids, dtype=np.int64).ravel()
        if arrays is not None and len(ids) != len(next(iter(arrays.values()))):
            raise ValueError(f"Problem.rows: {len(ids)} ids for "
                             f"{len(next(iter(arrays.values())))} points")
        if not len(ids):
            raise ValueError("Problem.rows: no samples")
        cs = chunk_size or self.campaign.chunk_size
        kern = self.sweep_kernel(cs, devices)
        frames = []
        for start in range(0, len(ids), cs):
            part = slice(start, start + cs)
            vals = None if arrays is None else {k: a[part] for k, a in arrays.items()}
            frames.append(self.frame(self.submit(kern, ids[part], vals)))
        return pd.concat(frames, ignore_index=True)

    def histories(self, ids, save_every: int | None = None
                  ) -> Iterator[tuple[int, dict, pd.DataFrame]]:
        """Re-run the samples ``ids`` one lane each through the history kernel (batch
        ``LANES``, one device): yields (sample_id, row dict, trajectory DataFrame); a row's
        metrics equal the sample's sweep row bitwise."""
        kern = self.history_kernel(save_every)
        t = history_times(self.campaign.sim.n_steps, float(self.campaign.sim.dt_s),
                          kern.save_every)
        ids = np.asarray(ids, dtype=np.int64)
        for start in range(0, len(ids), LANES):
            batch = self.submit(kern, ids[start:start + LANES])
            frame = self.frame(batch)
            history = jax.device_get(batch.out[2])
            for lane, sid in enumerate(batch.ids):
                lane_hist = jax.tree_util.tree_map(lambda a, j=lane: np.asarray(a)[j], history)
                yield int(sid), frame.iloc[lane].to_dict(), io.trajectory_frame(lane_hist, t)


_fly = jax.jit(simulate.run, static_argnames=("save_every", "dtype"))


def fly_scenario(sc, nominal=None, save_every: int | None = None) -> tuple[dict, pd.DataFrame]:
    """One flight of a validated scenario ``sc`` (its controller's own model ``nominal``, default
    the scenario's): its row (dict of Python floats, ``status`` its ``Status`` name) and its
    history (DataFrame every ``save_every`` steps, default ``sim.save_every``; degrees in the
    angle columns). One program per scenario structure and ``save_every`` in a process: a
    scenario differing only in its values does not recompile. ``marv simulate`` on a scenario,
    ``marv_jax.simulate`` and every named case (``studies.cases``) fly here."""
    k = sc.sim.save_every if save_every is None else save_every
    p = config.to_params(sc, nominal=nominal)
    metrics, status, history = _fly(p, save_every=k)
    row = metrics_mod.flat_row(jax.device_get(metrics))  # the requirements flat beside them
    row["status"] = Status.from_code(int(status)).value
    df = io.trajectory_frame(jax.device_get(history), history_times(p.n_steps, p.dt_s, k))
    return row, df


def rerun_sample(c, sample_id: int, save_every: int | None = None):
    """One sample's row (dict of Python scalars, ``status`` its name) and full history
    (DataFrame), a history every ``save_every`` steps (default ``sim.save_every``); its metrics
    equal the sample's campaign row bitwise."""
    problem = Problem(c)
    c = problem.campaign
    if not 0 <= sample_id < c.samples:
        raise ConfigError(f"--sample: {sample_id} is not a sample id of '{c.name}' "
                          f"(0 … {c.samples - 1})")
    _, row, traj = next(problem.histories([sample_id], save_every or c.sim.save_every))
    row = {k: str(v) if k == "status" else (v.item() if hasattr(v, "item") else v)
           for k, v in row.items()}
    return row, traj


__all__ = ["Problem", "Batch", "fly_scenario", "rerun_sample"]
