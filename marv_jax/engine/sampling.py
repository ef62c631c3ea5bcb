"""Sample designs of a dispersion campaign: sample i's inputs as a function of (seed, i) only.

Every entry of a campaign's ``dispersions`` list (one parameter, or a group of parameters that
share one draw) is one *dimension* d = 0, 1, … in list order. Sample i gets one uniform number
u[i, d] ∈ [0, 1) per dimension and each distribution maps it through its inverse CDF:

* ``mc``: u[i, d] = uniform(fold_in(fold_in(key(seed), i), d)) with JAX's threefry PRNG. The
  per-dimension key is ``fold_in(k_i, d)`` rather than ``split(k_i, n)[d]`` because the keys of
  ``split`` depend on how many are split: with ``fold_in`` adding a dispersion at the end of the
  list leaves the draws of the others unchanged. Sample i depends on (seed, i) only, so the first
  10 samples of a 10-sample campaign equal the first 10 of a 10 000-sample one.
* ``lhs`` / ``sobol``: a scrambled Latin hypercube / Sobol' design of the whole campaign
  (``scipy.stats.qmc``, seeded with ``numpy.random.default_rng(seed)``, dimension = number of
  entries), row i. The design depends on (seed, samples, dimension), never on chunking. Sobol'
  prefers a power-of-two number of samples (scipy warns otherwise; the warning is silenced).
* ``grid``: a full factorial with Monte-Carlo repeats. The ``dist: grid`` entries are the axes,
  with n_a values each (a = 0, 1, … in list order); n_cells = ∏ n_a and ``samples`` is a whole
  multiple of n_cells. Sample i is in cell c = i mod n_cells, and c → one index per axis in
  row-major order of the axes in list order, the last axis fastest (``numpy.unravel_index(c,
  (n_0, n_1, …))``): with axes [a0, a1, a2], k_2 = c mod n_2, k_1 = (c // n_2) mod n_1,
  k_0 = c // (n_1 n_2). Axis a takes values[k_a]; for it u[i, d] is the midpoint
  (k_a + ½)/n_a of its bin, which the inverse CDF below maps back to values[k_a]. Every other
  dimension is drawn exactly as ``mc`` draws it (the same u[i, d] for the same seed, i and d),
  so the first n_cells samples visit every cell once, the next n_cells repeat the grid with new
  draws of the other dispersions, and sample i depends on (seed, i) only: a grid campaign grows
  in place by whole repeats, like an mc one.

Inverse CDFs (values in YAML units; each dispersion class's ``inverse_cdf``,
``scenario.config.dispersions``): uniform low + u (high − low); normal mean + std Φ⁻¹(u),
truncated ones by Φ⁻¹(Φ(a) + u (Φ(b) − Φ(a))) with u kept inside [2⁻⁵³, 1 − 2⁻⁵³]; relative
nominal · (1 + s · pct/100) with s = 2u − 1 (shape uniform) or s = z/3, z a standard normal
truncated to ±3 (shape normal: 1σ = pct/3, so the range is ±pct for both shapes); choice
and grid values[⌊u · n⌋]; fixed its value. All mapping is elementwise float64 numpy, so a
sample's values do not depend on which other samples are computed with it. ``values_at(u)`` is
the one map from uniforms to values (the gradient studies search and differentiate in u
through it); the entry's ``inverse_cdf_slope`` is its analytic derivative dx/du.
"""

from __future__ import annotations

import functools
import math
import warnings
from dataclasses import dataclass

import jax
import jax.numpy as jnp
import numpy as np

from marv_jax.scenario import config
from marv_jax.scenario.config import SamplerKind


@dataclass(frozen=True)
class Dimension:
    """One entry of ``dispersions``: the paths it sets, its distribution and nominal values."""

    index: int
    entry: object  # a config.*Dispersion
    paths: tuple[str, ...]
    nominal: tuple[float, ...]
    group: str | None  # name of a group (several paths, one draw), else None

    @property
    def group_column(self) -> str | None:
        return f"group.{self.group}" if self.group is not None else None


def dimensions(campaign) -> list[Dimension]:
    """The dimensions of a campaign's design, in list order."""
    out = []
    for i, d in enumerate(campaign.dispersions):
        paths = tuple(d.targets)
        group = d.group if d.group is not None else (f"g{i}" if d.paths is not None else None)
        out.append(Dimension(i, d, paths, tuple(config.nominal_value(campaign, p) for p in paths),
                             group))
    return out


MIN_BUCKET = 1024  # the smallest batch of ids that mc_uniforms computes (a power of two)


@functools.partial(jax.jit, static_argnums=(0, 2))
def _mc_uniforms_jit(seed: int, ids, n_dims: int):
    key = jax.random.key(seed)

    def one(i):
        k = jax.random.fold_in(key, i)
        return jnp.stack([jax.random.uniform(jax.random.fold_in(k, d), dtype=jnp.float64)
                          for d in range(n_dims)])

    # Integer threefry is exact however it is batched: vmap gives lax.map's bits (tested) at
    # ≈ 20× the speed (0.6 ms against 13 ms for 1024 ids, 2 cores; lax.map ran one small loop
    # iteration per sample, 14 % of the benchmark's sweep). fold_in takes one key and one
    # scalar, and JAX's own advice for a batch is vmap.
    return jax.vmap(one)(ids)


def mc_uniforms(seed: int, ids: np.ndarray, n_dims: int) -> np.ndarray:
    """u[i, d] of the ``mc`` sampler for the sample ids ``ids`` → (len(ids), n_dims) float64."""
    ids = np.asarray(ids, dtype=np.uint32)
    n = len(ids)
    if n == 0:
        return np.zeros((0, n_dims), dtype=np.float64)
    # Power-of-two buckets of at least MIN_BUCKET ids: one program for a run's chunks and its
    # histories' re-runs (a second compile cost 0.2 s of a warm start; 1024 ids take 0.6 ms).
    size = 1 << max(MIN_BUCKET.bit_length() - 1, (n - 1).bit_length())
    padded = np.concatenate([ids, np.zeros(size - n, dtype=np.uint32)])
    u = _mc_uniforms_jit(int(seed), jnp.asarray(padded), int(n_dims))
    return np.asarray(u, dtype=np.float64)[:n]


@functools.lru_cache(maxsize=8)
def qmc_design(sampler: str, seed: int, samples: int, n_dims: int) -> np.ndarray:
    """The scrambled LHS or Sobol' design of a whole campaign → (samples, n_dims) in [0, 1)."""
    rng = np.random.default_rng(seed)
    if sampler == SamplerKind.LHS:
        from scipy.stats import qmc  # imported here: scipy.stats costs 0.5 s at start-up

        engine = qmc.LatinHypercube(d=n_dims, scramble=True, rng=rng)
    elif sampler == SamplerKind.SOBOL:
        from scipy.stats import qmc

        engine = qmc.Sobol(d=n_dims, scramble=True, rng=rng)
    else:
        raise ValueError(f"not a design sampler: {sampler!r}")
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # Sobol' balance for non-powers of two
        design = engine.random(samples)
    design = np.asarray(design, dtype=np.float64)
    design.setflags(write=False)
    return design


def grid_axes(dims: list[Dimension]) -> list[Dimension]:
    """The axes of a grid design: the ``dist: grid`` dimensions, in list order."""
    return [d for d in dims if d.entry.dist == "grid"]


def grid_indices(ids, shape: tuple[int, ...]) -> np.ndarray:
    """(len(ids), len(shape)) value index of each axis for the sample ids ``ids`` of a grid of
    ``shape``: cell i mod ∏ shape, unravelled row-major (the last axis fastest)."""
    ids = np.asarray(ids, dtype=np.int64)
    n_cells = math.prod(shape)
    return np.stack(np.unravel_index(ids % n_cells, shape), axis=-1).reshape(len(ids),
                                                                            len(shape))


class Sampler:
    """The inputs of a campaign's samples: ``uniforms(ids)`` and ``values(ids)``."""

    def __init__(self, campaign):
        self.kind = campaign.sampler
        self.seed = int(campaign.seed)
        self.samples = int(campaign.samples)
        self.dims = dimensions(campaign)
        self.n_dims = len(self.dims)
        self.axes = grid_axes(self.dims) if self.kind == SamplerKind.GRID else []
        self.grid_shape = tuple(len(d.entry.values) for d in self.axes)

    @property
    def n_cells(self) -> int:
        """Cells of a grid design (1 for the other samplers)."""
        return math.prod(self.grid_shape)

    @property
    def paths(self) -> list[str]:
        """Every dispersed YAML path, in order."""
        return [p for d in self.dims for p in d.paths]

    @property
    def columns(self) -> list[str]:
        """Input columns of the result table: every dispersed path, then the group columns."""
        return self.paths + [d.group_column for d in self.dims if d.group_column]

    def uniforms(self, ids) -> np.ndarray:
        ids = np.asarray(ids, dtype=np.int64)
        if ids.size and (ids.min() < 0 or ids.max() >= self.samples):
            raise IndexError(f"sample ids must be in [0, {self.samples})")
        if self.kind == SamplerKind.MC:
            return mc_uniforms(self.seed, ids, self.n_dims)
        if self.kind == SamplerKind.GRID:
            u = mc_uniforms(self.seed, ids, self.n_dims).copy()
            k = grid_indices(ids, self.grid_shape)
            for a, d in enumerate(self.axes):
                u[:, d.index] = (k[:, a] + 0.5) / self.grid_shape[a]
            return u
        return qmc_design(self.kind, self.seed, self.samples, self.n_dims)[ids]

    def values(self, ids) -> dict[str, np.ndarray]:
        """Column → values (YAML units) for the sample ids ``ids`` (the table's input columns)."""
        return self.values_at(self.uniforms(ids))

    def values_at(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Column → values (YAML units) at the uniforms ``u`` (n, n_dims) of :attr:`dims`: the
        inverse CDFs and group factors (a design's or a rare-event chain's own points)."""
        out: dict[str, np.ndarray] = {}
        groups: dict[str, np.ndarray] = {}
        for d in self.dims:
            for path, nominal in zip(d.paths, d.nominal, strict=True):
                out[path] = d.entry.inverse_cdf(u[:, d.index], nominal)
            if d.group_column:
                groups[d.group_column] = d.entry.group_factor(u[:, d.index])
        out.update(groups)
        return out


__all__ = ["Sampler", "Dimension", "dimensions", "mc_uniforms", "qmc_design", "grid_axes",
           "grid_indices"]
