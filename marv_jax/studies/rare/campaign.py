"""The campaign adapter: a campaign as a limit state in standard-normal space.

Every dispersed input θ_d is a function of one coordinate u_d ~ N(0, 1) through
θ_d = F_d⁻¹(Φ(u_d)) (the entry's ``inverse_cdf`` applied to the uniform Φ(u_d), so a point has
exactly the campaign's distribution). ``choice`` inputs: u ↦ values[⌊Φ(u)·n⌋], the campaign's
own mapping (exact distribution; the level function is piecewise constant along that
coordinate, which the MCMC handles and the gradient cannot see: FORM holds it). ``fixed``
entries are not coordinates. ``grid`` campaigns are refused (a grid is a design, not a
distribution).

The air. The campaign's layered wind and density profiles are Gauss–Markov sequences of
standard normals ε drawn from each run's PRNG key (80 a profile on the 1 km grid); in
:class:`CampaignProblem` these ε are **coordinates** like the dispersions' (ε = u: exactly the
key's law, and bit for bit its profiles where u equals its draws), so the chains explore the
profiles locally. Randomness that is not a coordinate (``noise``): the turbulence's initial
state and white noise and the sensor noise, thousands of numbers a run. They are held as an
**independent per-point input**: a model run with noise seed s gets the key
``fold_in(key(s), 0)`` — the turbulence of a scenario with ``seed: s``, so a ``cases:`` file
(``seed`` and ``air_normals``) reproduces each listed failure.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time

import numpy as np
import pandas as pd
from scipy import special

from marv_jax.model import types
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import layout
from marv_jax.store.results import failed_mask


def _air_plant(c, n_wind: int, n_density: int):
    """The campaign's ``engine.problem.Problem`` whose runs take their layered profiles'
    standard normals as batched leaves (``Draws`` with ``normals`` set: (n_wind, 2) and
    (n_density,) per run, after the dispersed leaves and the key) instead of drawing them from
    the key."""
    import jax

    from marv_jax.engine.problem import Problem
    from marv_jax.model.types import Draws

    class AirPlant(Problem):
        def __init__(self, c):
            super().__init__(c)
            z = Draws(np.zeros((n_wind, 2), self.np_dtype), np.zeros((n_density,), self.np_dtype),
                      normals=True)
            self.nominal = dataclasses.replace(self.nominal, draws=z)
            axes = jax.tree_util.tree_map(lambda _: None, self.nominal)
            for attrs, _ in self.attrs:
                axes = config.with_leaf(axes, attrs, 0)
            axes = config.with_leaf(axes, ("key",), 0)
            self.in_axes = dataclasses.replace(axes, draws=Draws(0, 0, normals=True))

        def params(self, leaves, nominal=None):
            *rest, wind_eps, density_eps = leaves
            p = super().params(rest, nominal)
            return dataclasses.replace(p, draws=Draws(wind_eps, density_eps, normals=True))

    return AirPlant(c)


# The noise blocks' layout: block b of B begins at step ⌈n (b/B)^k⌉, k = NOISE_BLOCK_POWER — short
# blocks where the flight starts (where the capture's failures hang on the noise: the main job's
# deep states on its first ≈ 150 ms, benchmarks/RESULTS.md, 2026-12-25 09:00), long ones after
NOISE_BLOCK_POWER = 3.0


def noise_block_starts(n_steps: int, blocks: int, power: float = NOISE_BLOCK_POWER
                       ) -> tuple[int, ...]:
    """The first step of each of ``blocks`` noise blocks of a run of ``n_steps``:
    ⌈n (b/B)^power⌉, at least one step each (power 1: equal blocks), (B,) ints from 0."""
    starts = [0]
    for b in range(1, blocks):
        starts.append(max(starts[-1] + 1, math.ceil(n_steps * (b / blocks) ** power - 1e-9)))
    if starts[-1] >= n_steps:
        raise ConfigError(f"--noise-blocks: {blocks} blocks do not fit {n_steps} steps")
    return tuple(starts)


class CampaignProblem:
    """A campaign as a limit state in standard-normal space.

    Coordinates: one per dispersion entry that is not ``fixed`` (a group is one coordinate), in
    list order (``names``). A point u (N, d) → uniforms Φ(u) (clipped to [2⁻⁵³, 1 − 2⁻⁵³]) →
    the entry's ``inverse_cdf`` → the input columns → the leaves (``Problem.leaves``: YAML → SI,
    the noise seeds' keys) → the campaign's own compiled kernel (``Problem.kernel``, one
    program for every call, batches padded to it) → its rows (``kernel.rows_frame``).

    **The air's coordinates** (``air``, where the wind or the density is layered): then the
    standard normals ε of the layered profiles (the innovations of their Gauss–Markov sequences,
    docs/model.md §3b; ``n_knots`` each for the wind speed, the wind direction and the density,
    80 on the default 1 km grid) are coordinates too, after the dispersions
    (``air.wind_speed[k]``, ``air.wind_direction[k]``, ``air.density[k]``): ε = u exactly,
    the campaign's own law (its key draws ε ~ N(0, 1) i.i.d.: ``wind.draw_normals``), so a
    point still has exactly the campaign's distribution, and the chains explore the profiles
    locally. The rest of the air (the turbulence's initial state and white noise, the sensor
    noise: thousands of numbers) stays the per-run noise seed s (N,): each run's key is
    ``fold_in(key(s), 0)`` (a scenario with ``seed: s``). Without ``air`` the profiles too come
    from s (the behaviour before the coordinates existed). With ``noise_blocks`` B > 1 the noise
    of a point is B seeds (N, B), one per block of the run's steps (:func:`noise_block_starts`
    with ``noise_block_power``), its key (B, 2) (a scenario with ``noise_seeds`` and
    ``noise_block_starts_s``, docs/model.md §3d). ``__call__`` → (level values y (N,),
    rows): y = the metric, +∞ for a failed run (status not ``ok`` or a non-finite metric).
    """

    def __init__(self, c, metric: str, *, batch: int = 104, devices: int | None = None,
                 air: bool = True, noise_blocks: int = 1,
                 noise_block_power: float = NOISE_BLOCK_POWER):
        from marv_jax.engine import kernel
        from marv_jax.engine.problem import Problem
        from marv_jax.model import wind
        from marv_jax.model.columns import METRIC_COLUMNS

        known = [*METRIC_COLUMNS, *config.requirement_columns(c)]  # its requirements' too
        if metric not in known:
            raise ConfigError(f"--metric: '{metric}' is not a metric (one of "
                              f"{', '.join(known)}){config.did_you_mean(metric, known)}")
        c = layout.resolve(c)
        if c.sampler == "grid":
            raise ConfigError(f"{c.name}: key 'sampler': a grid campaign is a design, not a "
                              "distribution; rare events need mc (lhs/sobol: their marginals)")
        self.campaign = c
        self.metric = metric
        self.plant = Problem(c)
        self.dims = self.plant.dims
        self.coords = [d for d in self.dims if d.entry.dist != "fixed"]
        if not self.coords:
            raise ConfigError(f"{c.name}: no dispersed input: nothing to sample")
        self.names = [d.group_column or d.paths[0] for d in self.coords]
        nominal = self.plant.nominal
        n = wind.n_knots(nominal.wind)
        layered = self.plant.random and nominal.wind.model == types.WindModel.LAYERED
        self.n_wind = n if layered else 0
        self.n_density = (n if self.plant.random
                          and nominal.atmosphere.model == types.DensityModel.LAYERED else 0)
        self.air = bool(air and (self.n_wind or self.n_density))
        if not self.air:
            self.n_wind = self.n_density = 0
        self.air_names = ([f"air.wind_speed[{k}]" for k in range(self.n_wind)]
                          + [f"air.wind_direction[{k}]" for k in range(self.n_wind)]
                          + [f"air.density[{k}]" for k in range(self.n_density)])
        self.devs = kernel.select_devices(devices)
        self.batch = kernel.kernel_batch(batch, len(self.devs))
        self.run_plant = (_air_plant(c, self.n_wind, self.n_density) if self.air
                          else self.plant)
        self.noise_blocks = int(noise_blocks) if self.plant.random else 1
        self.noise_block_starts: tuple[int, ...] = ()
        if self.noise_blocks > 1:  # a key per noise block (B, 2): another program
            self.noise_block_starts = noise_block_starts(nominal.n_steps, self.noise_blocks,
                                                         noise_block_power)
            self.run_plant = copy.copy(self.run_plant)
            self.run_plant.nominal = dataclasses.replace(
                self.run_plant.nominal, key=np.zeros((self.noise_blocks, 2), np.uint32),
                noise_block_starts=self.noise_block_starts)
            self.run_plant.in_axes = dataclasses.replace(  # (its static fields: the nominal's)
                self.run_plant.in_axes, noise_block_starts=self.noise_block_starts)
        self.kern = self.run_plant.kernel(self.batch, self.devs)
        self.runs = 0
        self.seconds = 0.0

    @property
    def dim(self) -> int:
        """Coordinates: the dispersions' and (``air``) the air's."""
        return len(self.coords) + len(self.air_names)

    @property
    def all_names(self) -> list[str]:
        return self.names + self.air_names

    def air_normals(self, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The layered profiles' ε of the points u (N, d): wind (N, n_wind, 2) (speed,
        direction) and density (N, n_density); both (N, 0, …) without ``air``."""
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        a, nw = len(self.coords), self.n_wind
        ws, wd = u[:, a:a + nw], u[:, a + nw:a + 2 * nw]
        return np.stack([ws, wd], axis=-1), u[:, a + 2 * nw:a + 2 * nw + self.n_density]

    def uniforms(self, u: np.ndarray) -> np.ndarray:
        """(N, n_dims) uniforms of the sampler's dimensions (fixed ones 0.5, unused)."""
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        out = np.full((len(u), len(self.dims)), 0.5)
        for j, d in enumerate(self.coords):
            out[:, d.index] = np.clip(special.ndtr(u[:, j]), 2.0**-53, 1 - 2.0**-53)
        return out

    def values(self, u: np.ndarray) -> dict[str, np.ndarray]:
        """Input columns (``Sampler.columns``, YAML units) of the points u (N, d)."""
        return self.plant.values_at(self.uniforms(u))

    def rows(self, u: np.ndarray, noise: np.ndarray) -> pd.DataFrame:
        """The campaign rows of the points (``sample_id`` = index in the call) with
        ``noise_seed`` (with noise blocks, noise (N, B): the list of a row's B seeds) and the
        coordinates ``u.<name>``."""
        u = np.atleast_2d(np.asarray(u, dtype=np.float64))
        noise = np.asarray(noise, dtype=np.int64)
        frames = []
        t0 = time.perf_counter()
        for a in range(0, len(u), self.batch):
            part = np.arange(a, min(a + self.batch, len(u)))
            keys = (noise_keys(noise[part].ravel()).reshape(noise[part].shape + (2,))
                    if self.plant.random else None)
            extra = self.air_normals(u[part]) if self.air else ()
            frames.append(self.run_plant.frame(self.run_plant.submit(
                self.kern, part, self.values(u[part]), keys=keys, extra=extra)))
        self.seconds += time.perf_counter() - t0
        self.runs += len(u)
        df = pd.concat(frames, ignore_index=True)
        df.insert(2, "noise_seed", noise if noise.ndim == 1 else [list(map(int, s))
                                                                  for s in noise])
        for j, name in enumerate(self.names):  # (the air's ε: the levels' u arrays, not here)
            df[f"u.{name}"] = u[:, j]
        return df

    def level_values(self, rows: pd.DataFrame) -> np.ndarray:
        """The metric of each row, +∞ for a failed run (``store.results.failed_mask``)."""
        y = rows[self.metric].to_numpy(dtype=np.float64)
        return np.where(failed_mask(rows, self.metric), np.inf, y)

    def __call__(self, u, noise):
        rows = self.rows(u, noise)
        return self.level_values(rows), rows


_NOISE_KEYS: dict = {}


def noise_keys(seeds) -> np.ndarray:
    """Key data (n, 2) uint32 of fold_in(key(s), 0) per seed s: the air of a scenario with
    ``seed: s`` (the bits of ``config.sample_key_data(s, 0)``: the tests check them)."""
    import jax
    import jax.numpy as jnp

    seeds = np.asarray(seeds, dtype=np.int64)
    if not len(seeds):
        return np.zeros((0, 2), np.uint32)
    if "f" not in _NOISE_KEYS:
        _NOISE_KEYS["f"] = jax.jit(jax.vmap(lambda s: jax.random.key_data(
            jax.random.fold_in(jax.random.key(s), np.uint32(0)))))
    size = 1 << max(3, (len(seeds) - 1).bit_length())
    padded = np.concatenate([seeds, np.zeros(size - len(seeds), np.int64)])
    return np.asarray(_NOISE_KEYS["f"](jnp.asarray(padded)), dtype=np.uint32)[:len(seeds)]
