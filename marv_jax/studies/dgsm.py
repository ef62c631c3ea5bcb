"""Derivative-based global sensitivity measures (``marv dgsm DIR --points N``).

:func:`run_dgsm` samples N points of
the campaign's dispersion box (``worst_case.build_box``: one coordinate z_i ∈ [0, 1] per bounded
entry, x_i = lo_i + z_i (hi_i − lo_i), a group's shared factor for a relative group), takes
∂f/∂z of the smooth surrogate f of the metric (``worst_case.Search``: ``jax.grad`` through the
RK4 scan, vmapped over points) and reduces them (:func:`dgsm_indices`, Sobol' & Kucherenko 2009;
Kucherenko et al. 2009) to ν_i = E[(∂f/∂x_i)²], the upper bound (hi − lo)² ν_i / (π² Var f) on
the total Sobol' index S_T,i of an input uniform on [lo, hi], and μ*_i = E|∂f/∂x_i| (hi − lo).
The expectations are over the box with every coordinate **uniform** (a ``normal`` entry is
spread uniformly over its box, mean ± kσ), so the indices describe the surrogate on the box,
not the campaign's own distribution; ``choice``/``fixed`` entries are held at the campaign's
own draws (their variance enters Var f, never a gradient). Points whose value or gradient is
not finite are dropped and counted.

Where the indices go. :func:`write_dgsm` stores them in the results directory the campaign ran
into (``DIR/dgsm/indices.csv`` and ``DIR/dgsm/dgsm.json``, which carries the campaign's config
hash): a study writes into the store, and ``marv report`` reads them from there beside the
Monte-Carlo ranking (the analysis never runs the engine).

References: I. M. Sobol', S. Kucherenko, "Derivative based global sensitivity measures and
their link with global sensitivity indices", Math. Comput. Simul. 79 (2009) 3009–3017;
S. Kucherenko, M. Rodriguez-Fernandez, C. Pantelides, N. Shah, "Monte Carlo evaluation of
derivative-based global sensitivity measures", Reliab. Eng. Syst. Saf. 94 (2009) 1135–1148.
"""

from __future__ import annotations

import dataclasses
import math
import time
import warnings
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
from scipy.stats import qmc

from marv_jax.engine import sampling
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io, layout
from marv_jax.store import results as results_mod

# --- derivative-based global sensitivity measures (DGSM) -----------------------------------------

DGSM_COLUMNS = ("input", "lo", "hi", "nu", "bound_st", "mu_star", "rank")
# Points per gradient call: one compile per batch shape, memory ∝ chunk × steps (the remat'ed
# scan keeps one carry per step: `marv report --dgsm 64` of the quickstart peaked at 2.2 GB). On
# CPU the reverse pass is bound by XLA's per-op dispatch, not by the batch: 64 points in one call
# cost 1.5× one call of 8 (benchmarks/RESULTS.md, 2026-12-16), so `--dgsm 64` is one call.
DGSM_CHUNK = 64


def dgsm_indices(grad_z, values, lo, hi, names: Sequence[str]) -> tuple[pd.DataFrame, int]:
    """Derivative-based global sensitivity measures of one output (Sobol' & Kucherenko 2009;
    Kucherenko et al. 2009) from gradients at N points of a box.

    ``grad_z`` (N, D): ∂f/∂z_i at points z uniform in [0, 1]^D, where input i is
    x_i = lo_i + z_i (hi_i − lo_i); ``values`` (N,): f at the same points; ``lo``, ``hi`` (D,):
    the inputs' ranges in their own units. Rows with a non-finite value or gradient are dropped.
    Returns (DataFrame with one row per input: input, lo, hi, nu, bound_st, mu_star, rank; the
    number of dropped rows):

    - ``nu`` = ν_i = E[(∂f/∂x_i)²] = E[(∂f/∂z_i)²] / (hi_i − lo_i)², in (f units / x_i units)²;
    - ``bound_st`` = (hi_i − lo_i)² ν_i / (π² Var f): for x_i uniform on [lo_i, hi_i], the
      Poincaré inequality gives S_T,i ≤ bound_st (Sobol' & Kucherenko 2009; 12/π² ≈ 1.22
      times S_T,i for a linear f); Var f with ddof = 1; NaN when Var f = 0 or N < 2;
    - ``mu_star`` = E|∂f/∂x_i| (hi_i − lo_i) = E|∂f/∂z_i|, in f units (Morris' μ*, the limit
      of elementary effects, Kucherenko et al. 2009);
    - ``rank``: 1 = the largest E[(∂f/∂z_i)²] (the order of ``bound_st``; units-free).
    """
    names = list(names)
    g = np.asarray(grad_z, dtype=np.float64)
    f = np.asarray(values, dtype=np.float64).ravel()
    lo = np.asarray(lo, dtype=np.float64).ravel()
    hi = np.asarray(hi, dtype=np.float64).ravel()
    if g.shape != (f.size, len(names)) or lo.shape != (len(names),) or hi.shape != lo.shape:
        raise ValueError(f"dgsm_indices: grad_z {g.shape}, values {f.shape}, lo {lo.shape}, "
                         f"hi {hi.shape} for {len(names)} inputs")
    span = hi - lo
    if not np.all(np.isfinite(span) & (span > 0)):
        raise ValueError("dgsm_indices: every range needs finite hi > lo")
    keep = np.isfinite(f) & np.all(np.isfinite(g), axis=1)
    g, f = g[keep], f[keep]
    nan = np.full(len(names), np.nan)
    nu_z, mu_star, var = nan, nan, np.nan
    if len(f):
        nu_z = np.mean(g * g, axis=0)  # E[(∂f/∂z_i)²]
        mu_star = np.mean(np.abs(g), axis=0)
    if len(f) >= 2:
        var = float(np.var(f, ddof=1))
    bound = nu_z / (math.pi**2 * var) if var > 0 else nan
    rank = pd.Series(nu_z).rank(method="min", ascending=False).astype("Int64")
    df = pd.DataFrame({"input": names, "lo": lo, "hi": hi, "nu": nu_z / span**2,
                       "bound_st": bound, "mu_star": mu_star, "rank": rank.to_numpy()})
    return df, int(np.count_nonzero(~keep))


def check_dgsm_points(n) -> int:
    n = int(n)
    if n < 2:
        raise ConfigError(f"--points: {n}; DGSM needs at least 2 points (Var f), e.g. 64")
    return n


def dgsm_design(n_dims: int, n_points: int, seed: int) -> np.ndarray:
    """Scrambled Sobol' points (n_points, n_dims) in [0, 1) (``scipy.stats.qmc``, seeded with
    ``numpy.random.default_rng(seed)``): a prefix of one sequence, so point i depends on
    (seed, n_dims, i) only. Not a power of two: scipy's balance warning is silenced."""
    engine = qmc.Sobol(d=int(n_dims), scramble=True, rng=np.random.default_rng(int(seed)))
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        return np.asarray(engine.random(int(n_points)), dtype=np.float64)


_SEARCHES: dict = {}  # (config hash, metric) → worst_case.Search: one compile per campaign


def dgsm_search(c, metric: str = "overshoot_pct"):
    """The (cached) ``worst_case.Search`` of a campaign: its jitted, vmapped
    ``value_and_grad(z, held)`` of the surrogate compiles once per batch shape."""
    from marv_jax.studies import worst_case

    key = (layout.config_hash(c), metric)
    if key not in _SEARCHES:
        if len(_SEARCHES) >= 4:
            _SEARCHES.pop(next(iter(_SEARCHES)))
        _SEARCHES[key] = worst_case.Search(c, metric)
    return _SEARCHES[key]


def dgsm_inputs(search) -> tuple[list[str], np.ndarray, np.ndarray, list[str]]:
    """Per box coordinate: its input name (path, or ``group.<name>``), lo and hi in the units of
    that input's results column (a relative group: its shared factor 1 ± pct/100), and notes."""
    box = search.box
    names = list(box.names)
    lo, hi = np.empty(box.n_coords), np.empty(box.n_coords)
    notes = []
    for d in search.plant.sampler.dims:
        j = box.paths.index(d.paths[0])
        k = box.coord[j]
        if k < 0:
            continue
        if d.group_column and d.entry.dist == "relative":
            lo[k], hi[k] = 1.0 - d.entry.pct / 100.0, 1.0 + d.entry.pct / 100.0
            if len({math.copysign(1.0, v) for v in d.nominal if v != 0}) > 1:
                notes.append(f"{d.group_column}: its nominal values have both signs; the box "
                             "coordinate (worst_case.build_box: each path from its min to its "
                             "max) moves them in opposite factor directions, so its indices "
                             "are those of that coordinate, not of the sampler's shared factor")
        else:
            lo[k], hi[k] = box.lo[j], box.hi[j]
    return names, lo, hi, notes


def _held_values(search, n: int) -> np.ndarray:
    """(n, paths) values of the box's held (choice / fixed) paths: the campaign's own draws of
    samples 0 … n − 1 (zeros where every path is searched; searched columns are ignored)."""
    box = search.box
    held = np.zeros((n, len(box.paths)))
    if all(k >= 0 for k in box.coord):
        return held
    c = search.campaign.model_copy(update={"samples": max(n, search.campaign.samples)})
    values = sampling.Sampler(c).values(np.arange(n))
    for j, path in enumerate(box.paths):
        held[:, j] = values[path]
    return held


def surrogate_value_and_grad(search, z: np.ndarray, held: np.ndarray,
                             chunk: int = DGSM_CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Surrogate values (n,) and ∂f/∂z (n, D) at the rows of ``z`` (n, D) through
    ``search.value_and_grad`` in batches of min(chunk, n) rows (the last one padded with its
    final row; one compile per batch shape)."""
    import jax
    import jax.numpy as jnp

    z = np.atleast_2d(np.asarray(z, dtype=np.float64))
    held = np.atleast_2d(np.asarray(held, dtype=np.float64))
    n = len(z)
    batch = max(1, min(int(chunk), n))
    fs, gs = [], []
    for start in range(0, n, batch):
        zb, hb = z[start:start + batch], held[start:start + batch]
        m = len(zb)
        if m < batch:
            zb = np.concatenate([zb, np.repeat(zb[-1:], batch - m, axis=0)])
            hb = np.concatenate([hb, np.repeat(hb[-1:], batch - m, axis=0)])
        f, g = jax.device_get(search.value_and_grad(jnp.asarray(zb), jnp.asarray(hb)))
        fs.append(np.asarray(f, dtype=np.float64)[:m])
        gs.append(np.asarray(g, dtype=np.float64)[:m])
    return np.concatenate(fs), np.concatenate(gs)


@dataclasses.dataclass
class DgsmResult:
    campaign: object
    metric: str
    temperature: float  # τ of the surrogate (metric units of its running maximum)
    names: list  # one per box coordinate
    lo: np.ndarray  # (D,) in the input's units
    hi: np.ndarray
    design: np.ndarray  # z, (N, D)
    values: np.ndarray  # surrogate values, (N,)
    grad_z: np.ndarray  # ∂f/∂z, (N, D)
    indices: pd.DataFrame  # dgsm_indices
    n_dropped: int
    held: list  # paths held at the campaign's draws (choice / fixed entries)
    held_values: np.ndarray  # (N, paths): those draws (searched columns ignored)
    notes: list
    timings: dict

    @property
    def n_points(self) -> int:
        return len(self.values)


def run_dgsm(c, n_points: int, metric: str = "overshoot_pct", *, seed: int | None = None,
             chunk: int = DGSM_CHUNK) -> DgsmResult:
    """DGSM of the smooth surrogate of ``metric`` over the campaign's dispersion box at
    ``n_points`` scrambled Sobol' points (seeded by the campaign's ``seed``); see the module
    doc and :func:`dgsm_indices`."""
    n = check_dgsm_points(n_points)
    search = dgsm_search(c, metric)
    names, lo, hi, notes = dgsm_inputs(search)
    seed = int(search.campaign.seed if seed is None else seed)
    z = dgsm_design(search.box.n_coords, n, seed)
    held = _held_values(search, n)
    t0 = time.perf_counter()
    f, g = surrogate_value_and_grad(search, z, held, chunk)
    grad_s = time.perf_counter() - t0
    df, dropped = dgsm_indices(g, f, lo, hi, names)
    held_paths = [p for p, k in zip(search.box.paths, search.box.coord, strict=True) if k < 0]
    return DgsmResult(search.campaign, metric, search.temperature, names, lo, hi, z, f, g, df,
                      dropped, held_paths, held, notes,
                      {"points": n, "grad_s": round(grad_s, 3), "chunk": min(chunk, n)})


def write_dgsm(result: DgsmResult, results_dir: str | Path) -> Path:
    """Store a DGSM study in its campaign's results directory: ``DIR/dgsm/indices.csv``
    (:func:`dgsm_indices`' table) and ``DIR/dgsm/dgsm.json`` (metric, points, dropped, seed,
    τ, held paths, notes, timings, the surrogate's mean and standard deviation over the used
    points, and the campaign's config hash, so a report never shows the indices of another
    campaign). Returns the folder."""
    out = Path(results_dir) / results_mod.DGSM_DIR
    out.mkdir(parents=True, exist_ok=True)
    ok = np.isfinite(result.values) & np.all(np.isfinite(result.grad_z), axis=1)
    f = result.values[ok]
    io.write_text(out / results_mod.DGSM_INDICES, result.indices.to_csv(index=False))
    io.write_json(out / results_mod.DGSM_META, {
        "metric": result.metric, "n_points": result.n_points, "n_dropped": result.n_dropped,
        "seed": int(result.campaign.seed), "temperature": float(result.temperature),
        "held": list(result.held), "notes": list(result.notes), "timings": result.timings,
        "surrogate_mean": float(np.mean(f)) if len(f) else None,
        "surrogate_std": float(np.std(f, ddof=1)) if len(f) > 1 else None,
        layout.HASH_KEY: layout.config_hash(result.campaign)})
    return out


def run_study(results_dir: str | Path, n_points: int, metric: str = "overshoot_pct", *,
              seed: int | None = None) -> tuple[DgsmResult, Path]:
    """``marv dgsm DIR``: the DGSM of the campaign a results directory ran (its manifest),
    stored in ``DIR/dgsm/``. Bad input (too few points, a metric without a smooth surrogate, a
    folder that is not a campaign's) raises before anything runs (exit 2)."""
    from marv_jax.studies import worst_case

    check_dgsm_points(n_points)
    if metric not in worst_case.SURROGATES:
        raise ConfigError(f"--metric: '{metric}' has no smooth surrogate (one of "
                          f"{', '.join(worst_case.SURROGATES)})")
    path = Path(results_dir)
    manifest = results_mod.load_manifest(path)
    c = layout.campaign_from_manifest(manifest, path / results_mod.MANIFEST)
    result = run_dgsm(c, n_points, metric, seed=seed)
    return result, write_dgsm(result, path)
