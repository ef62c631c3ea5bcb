"""Derivative-based global sensitivity measures (``marv dgsm DIR --points N``).

:func:`run_dgsm` samples N points of the campaign's dispersion box in the sampler's own
coordinates (``worst_case.build_box``: one coordinate u_i per searched entry of the design —
one path, or a whole group sharing one draw — the sampler's uniform for it, mapped to the
values by the campaign's own inverse CDFs, ``Problem.values_at``), takes ∂f/∂u of the smooth
surrogate f of the metric (``worst_case.Search``: ``jax.grad`` through the RK4 scan, or central
differences of its forward pass — :data:`DERIVATIVE` —, vmapped over points, times the inverse
CDF's slope dx/du) and reduces them (:func:`dgsm_indices`,
Sobol' & Kucherenko 2009; Kucherenko et al. 2009) to ν_i = E[(∂f/∂u_i)²], the Poincaré bound
ν_i / (π² Var f) on the total Sobol' index S_T,i, and μ*_i = E|∂f/∂u_i|. Every u_i is
**uniform** on [0, 1], so every input is distributed as the campaign draws it (a normal entry
by its normal, a relative group by its shared factor) and the indices describe the surrogate
under the campaign's own distribution; S_T is invariant under the monotone map u → x, so the
bound is one on the same S_T that Monte Carlo and Saltelli estimate. An untruncated normal's
u is uniform on [Φ(−4), Φ(4)] (``worst_case.U_TAIL``; its mean ± 4σ), length L = 1 − 6.3e-5,
and its bound carries the factor L² (μ* the factor L): the Poincaré constant of that interval.
In u a normal input's ν is large: dx/du = σ/φ(z) grows in the tails (f = x, x ~ N(μ, σ²)
truncated at ±k: ν = σ² (Φ(k) − Φ(−k)) · 2π erfi(k/√2), bound 3.0 at k = 2, 18 at k = 3, 410
at k = 4, against S_T = 1), so for a normal entry the bound is loose and its rank (by the
bound) is a rank in u. ``choice``/``fixed``/``grid`` entries are held at the campaign's own
draws (their variance enters Var f, never a gradient). Points whose value or gradient is not
finite are dropped and counted.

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

from marv_jax.engine import cache
from marv_jax.engine.problem import Problem
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io, layout
from marv_jax.store import results as results_mod

# --- derivative-based global sensitivity measures (DGSM) -----------------------------------------

DGSM_COLUMNS = ("input", "lo", "hi", "nu", "bound_st", "mu_star", "rank", "constant")
# Points per gradient call: one compile per batch shape, memory ∝ chunk × steps in reverse mode
# (the remat'ed scan keeps one carry per step: `marv report --dgsm 64` of the quickstart peaked
# at 2.2 GB). On CPU the reverse pass is bound by XLA's per-op dispatch, not by the batch: 64
# points in one call cost 1.5× one call of 8 (benchmarks/RESULTS.md, 2026-12-16), so `--dgsm 64`
# is one call.
DGSM_CHUNK = 64
# How the gradients are taken (worst_case.Derivative): reverse mode by default. Central
# differences (``marv dgsm --derivative central``: 2k + 1 forward passes a point, k = 40 box
# coordinates on the main job, 5 184 lanes a call), side by side on the main job's plant, 64
# points (benchmarks/RESULTS.md, 2026-12-24): compile and call 2.1× less CPU and 1.6–3.4× less
# wall, a second call alone 1.2–1.4× more; but an input without effect gets round-off instead
# of 0 (ν ≈ 1e-23: the lanes of one batch differ in their last bits), so the ranking of the
# inputs that do nothing is noise. Reverse mode's zero is exact.
DERIVATIVE = "reverse"


def dgsm_indices(grad, values, lo, hi, names: Sequence[str],
                 span=None, gauss_sigma=None, slope=None) -> tuple[pd.DataFrame, int]:
    """Derivative-based global sensitivity measures of one output (Sobol' & Kucherenko 2009;
    Kucherenko et al. 2009) from gradients at N points.

    ``grad`` (N, D): ∂f/∂c_i at points where each coordinate c_i is uniform on an interval of
    length ``span``_i (D,; default 1: c_i is the sampler's uniform u_i of :func:`run_dgsm`);
    ``values`` (N,): f at the same points; ``lo``, ``hi`` (D,): the inputs' ranges in their
    own units, for reading only (stored as columns). Rows with a non-finite value or gradient
    are dropped. Returns (DataFrame with one row per input: input, lo, hi, nu, bound_st,
    mu_star, rank; the number of dropped rows):

    - ``nu`` = ν_i = E[(∂f/∂c_i)²], in (f units / c_i units)² (f units² for c = u);
    - ``bound_st`` = span_i² ν_i / (π² Var f): for c_i uniform on its interval the Poincaré
      inequality gives S_T,i ≤ bound_st (Sobol' & Kucherenko 2009; 12/π² ≈ 1.22 times S_T,i
      for f linear in c_i); Var f with ddof = 1; NaN when Var f = 0 or N < 2;
    - ``mu_star`` = span_i E|∂f/∂c_i|, in f units (Morris' μ*, the limit of elementary effects,
      Kucherenko et al. 2009);
    - ``rank``: 1 = the largest span_i² ν_i (the order of ``bound_st``; units-free).

    With c_i = x_i itself (uniform on [lo_i, hi_i]) pass span = hi − lo: the textbook form
    S_T,i ≤ (hi − lo)² E[(∂f/∂x_i)²] / (π² Var f).

    A coordinate whose input is (truncated) normal, x_i = F⁻¹(u_i) with standard deviation σ_i
    (``gauss_sigma``, (D,), NaN for the others) and ``slope`` = dx_i/du_i at the points
    ((N, D)), uses the Gaussian Poincaré constant instead (Lamboni et al. 2013; a Gaussian
    restricted to an interval is more concentrated, so σ² still bounds its constant):
    ``bound_st`` = σ_i² E[(∂f/∂x_i)²] / Var f with ∂f/∂x_i = (∂f/∂u_i)/(dx_i/du_i) — exact,
    S_T,i, for f linear in x_i — where the uniform constant on u would be loose (18 × S_T at
    ±3σ). ``constant`` says which was used ('uniform' or 'gaussian'); ``rank`` is by the
    bound's numerator (its order)."""
    names = list(names)
    g = np.asarray(grad, dtype=np.float64)
    f = np.asarray(values, dtype=np.float64).ravel()
    lo = np.asarray(lo, dtype=np.float64).ravel()
    hi = np.asarray(hi, dtype=np.float64).ravel()
    span = (np.ones(len(names)) if span is None
            else np.broadcast_to(np.asarray(span, dtype=np.float64), (len(names),)))
    if g.shape != (f.size, len(names)) or lo.shape != (len(names),) or hi.shape != lo.shape:
        raise ValueError(f"dgsm_indices: grad {g.shape}, values {f.shape}, lo {lo.shape}, "
                         f"hi {hi.shape} for {len(names)} inputs")
    if not np.all(np.isfinite(span) & (span > 0)):
        raise ValueError("dgsm_indices: every coordinate's span needs to be finite and > 0")
    sigma = (np.full(len(names), np.nan) if gauss_sigma is None
             else np.asarray(gauss_sigma, dtype=np.float64).ravel())
    gauss = np.isfinite(sigma) & (sigma > 0)
    if gauss.any() and (slope is None or np.shape(slope) != g.shape):
        raise ValueError("dgsm_indices: a Gaussian constant needs dx/du (slope) at every point")
    keep = np.isfinite(f) & np.all(np.isfinite(g), axis=1)
    if gauss.any():
        keep &= np.all(np.asarray(slope)[:, gauss] != 0, axis=1)
    g, f = g[keep], f[keep]
    nan = np.full(len(names), np.nan)
    nu, mu_star, var = nan, nan, np.nan
    numerator = nan
    if len(f):
        nu = np.mean(g * g, axis=0)  # E[(∂f/∂c_i)²]
        mu_star = np.mean(np.abs(g), axis=0) * span
        numerator = span**2 * nu / math.pi**2
        if gauss.any():
            gx = g[:, gauss] / np.asarray(slope, dtype=np.float64)[keep][:, gauss]  # ∂f/∂x
            numerator = numerator.copy()
            numerator[gauss] = sigma[gauss] ** 2 * np.mean(gx * gx, axis=0)
    if len(f) >= 2:
        var = float(np.var(f, ddof=1))
    bound = numerator / var if var > 0 else nan
    rank = pd.Series(numerator).rank(method="min", ascending=False).astype("Int64")
    df = pd.DataFrame({"input": names, "lo": lo, "hi": hi, "nu": nu,
                       "bound_st": bound, "mu_star": mu_star, "rank": rank.to_numpy(),
                       "constant": np.where(gauss, "gaussian", "uniform")})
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


def dgsm_points(box, n_points: int, seed: int) -> np.ndarray:
    """(n_points, n_coords) points u of the box (``worst_case.Box``): the scrambled Sobol'
    design of :func:`dgsm_design` stretched onto each coordinate's u interval
    (u_lo + s (u_hi − u_lo); s = u for every coordinate but an untruncated normal's)."""
    s = dgsm_design(box.n_coords, n_points, seed)
    return box.u_lo + s * (box.u_hi - box.u_lo)


# (config hash, metric, derivative) → worst_case.Search: one compile per campaign, the 4
# most recent kept (engine.cache.Recent: each holds its compiled programs)
_SEARCHES = cache.Recent(4)


def dgsm_search(c, metric: str = "overshoot_pct", derivative: str = DERIVATIVE):
    """The (cached) ``worst_case.Search`` of a campaign: its ``value_and_grad(u, held)`` of the
    surrogate (jitted, vmapped; ``derivative`` a ``worst_case.Derivative``) compiles once per
    batch shape."""
    from marv_jax.studies import worst_case

    key = (layout.config_hash(c), metric, str(derivative))
    if _SEARCHES.get(key) is None:
        _SEARCHES.put(key, worst_case.Search(c, metric, mode=derivative))
    return _SEARCHES.get(key)


def dgsm_inputs(search) -> tuple[list[str], np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """Per box coordinate: its input name (path, or ``group.<name>``); lo and hi, the range it
    covers in the units of that input's results column (a relative group: its shared factor,
    1 ± pct/100), for reading; the length of its u interval (1, or 1 − 2 Φ(−4) for an
    untruncated normal); and notes."""
    from marv_jax.studies import worst_case

    box = search.box
    names = list(box.names)
    lo, hi = np.empty(box.n_coords), np.empty(box.n_coords)
    notes = []
    for k, d in enumerate(box.dims):
        ends = np.array([box.u_lo[k], box.u_hi[k]])
        if d.group_column:
            x = d.entry.group_factor(ends)
        else:
            x = d.entry.inverse_cdf(ends, d.nominal[0])
        lo[k], hi[k] = float(np.min(x)), float(np.max(x))
        if (box.u_lo[k], box.u_hi[k]) != (0.0, 1.0):
            notes.append(f"{names[k]}: an untruncated normal; its u is uniform on "
                         f"[{box.u_lo[k]:.3g}, {box.u_hi[k]:.6g}] (mean ± "
                         f"{worst_case.TAIL_SIGMA:g}σ), its bound carries that interval's "
                         "length², and its ν grows without bound as the interval widens")
    normal = [names[k] for k, d in enumerate(box.dims) if _gaussian(d.entry)]
    if normal:
        notes.append(f"normal entries ({', '.join(normal)}): their S_T bound uses the Gaussian "
                     "Poincaré constant σ² on ∂f/∂x (exact for a linear effect); on u the "
                     "uniform constant would be loose (18 × S_T for f = x at ±3σ). Their ν "
                     "(in u) needs more points than a uniform entry's (f = x at ±3σ: 80 % mean "
                     "error at 64 points, 4 % at 1024)")
    return names, lo, hi, box.u_hi - box.u_lo, notes


def _gaussian(entry) -> bool:
    return entry.dist == "normal" or (entry.dist == "relative" and entry.shape == "normal")


def gaussian_coordinates(box, u: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For the Gaussian Poincaré constant of :func:`dgsm_indices`: σ (D,) of each coordinate's
    variable — a ``normal`` entry's value (σ = std), a ``relative`` entry of normal shape by its
    factor 1 + s·pct/100 (σ = pct/300: s is N(0, 1/3²) cut at ±1) — NaN for the others; and
    its slope d(variable)/du (N, D) at the points ``u`` (N, D) (the entry's ``inverse_cdf_slope``;
    a linear change of variable leaves σ² E[(∂f/∂x)²] unchanged)."""
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    sigma = np.full(box.n_coords, np.nan)
    slope = np.ones_like(u)
    for k, d in enumerate(box.dims):
        e = d.entry
        if not _gaussian(e):
            continue
        if e.dist == "normal":
            sigma[k] = e.std
            slope[:, k] = e.inverse_cdf_slope(u[:, k], d.nominal[0])
        else:
            sigma[k] = e.pct / 300.0
            slope[:, k] = e.inverse_cdf_slope(u[:, k], 1.0)
    return sigma, slope


def _held_values(search, n: int) -> np.ndarray:
    """(n, paths) values of the box's held (choice / fixed) paths: the campaign's own draws of
    samples 0 … n − 1 (zeros where every path is searched; searched columns are ignored)."""
    box = search.box
    held = np.zeros((n, len(box.paths)))
    if all(k >= 0 for k in box.coord):
        return held
    c = search.campaign.model_copy(update={"samples": max(n, search.campaign.samples)})
    values = Problem(c).values(np.arange(n))
    for j, path in enumerate(box.paths):
        held[:, j] = values[path]
    return held


def surrogate_value_and_grad(search, u: np.ndarray, held: np.ndarray,
                             chunk: int = DGSM_CHUNK) -> tuple[np.ndarray, np.ndarray]:
    """Surrogate values (n,) and ∂f/∂u (n, D) at the rows of ``u`` (n, D) through
    ``search.value_and_grad`` in batches of min(chunk, n) rows (the last one padded with its
    final row; one compile per batch shape)."""
    u = np.atleast_2d(np.asarray(u, dtype=np.float64))
    held = np.atleast_2d(np.asarray(held, dtype=np.float64))
    n = len(u)
    batch = max(1, min(int(chunk), n))
    fs, gs = [], []
    for start in range(0, n, batch):
        ub, hb = u[start:start + batch], held[start:start + batch]
        m = len(ub)
        if m < batch:
            ub = np.concatenate([ub, np.repeat(ub[-1:], batch - m, axis=0)])
            hb = np.concatenate([hb, np.repeat(hb[-1:], batch - m, axis=0)])
        f, g = search.value_and_grad(ub, hb)
        fs.append(np.asarray(f, dtype=np.float64)[:m])
        gs.append(np.asarray(g, dtype=np.float64)[:m])
    return np.concatenate(fs), np.concatenate(gs)


@dataclasses.dataclass
class DgsmResult:
    campaign: object
    metric: str
    temperature: float  # τ of the surrogate (metric units of its running maximum)
    names: list  # one per box coordinate
    lo: np.ndarray  # (D,) the range covered, in the input's units (for reading)
    hi: np.ndarray
    design: np.ndarray  # u, (N, D): the sampler's coordinates
    values: np.ndarray  # surrogate values, (N,)
    grad_u: np.ndarray  # ∂f/∂u, (N, D)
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
             chunk: int = DGSM_CHUNK, derivative: str = DERIVATIVE) -> DgsmResult:
    """DGSM of the smooth surrogate of ``metric`` over the campaign's dispersion box in the
    sampler's coordinates u, at ``n_points`` scrambled Sobol' points (:func:`dgsm_points`,
    seeded by the campaign's ``seed``), the gradients by ``derivative``; see the module doc and
    :func:`dgsm_indices`."""
    n = check_dgsm_points(n_points)
    search = dgsm_search(c, metric, derivative)
    names, lo, hi, span, notes = dgsm_inputs(search)
    seed = int(search.campaign.seed if seed is None else seed)
    u = dgsm_points(search.box, n, seed)
    held = _held_values(search, n)
    t0 = time.perf_counter()
    search.program(max(1, min(int(chunk), n)))  # trace or load, compile or load
    compile_s = time.perf_counter() - t0
    f, g = surrogate_value_and_grad(search, u, held, chunk)
    grad_s = time.perf_counter() - t0 - compile_s
    sigma, slope = gaussian_coordinates(search.box, u)
    df, dropped = dgsm_indices(g, f, lo, hi, names, span, sigma, slope)
    held_paths = [p for p, k in zip(search.box.paths, search.box.coord, strict=True) if k < 0]
    return DgsmResult(search.campaign, metric, search.temperature, names, lo, hi, u, f, g, df,
                      dropped, held_paths, held, notes,
                      {"points": n, "compile_s": round(compile_s, 3),
                       "grad_s": round(grad_s, 3), "chunk": min(chunk, n),
                       "derivative": str(search.mode), "cache": search.compile_state})


def write_dgsm(result: DgsmResult, results_dir: str | Path) -> Path:
    """Store a DGSM study in its campaign's results directory: ``DIR/dgsm/indices.csv``
    (:func:`dgsm_indices`' table) and ``DIR/dgsm/dgsm.json`` (metric, points, dropped, seed,
    τ, held paths, notes, timings, the surrogate's mean and standard deviation over the used
    points, and the campaign's config hash, so a report never shows the indices of another
    campaign). Returns the folder."""
    out = Path(results_dir) / results_mod.DGSM_DIR
    out.mkdir(parents=True, exist_ok=True)
    ok = np.isfinite(result.values) & np.all(np.isfinite(result.grad_u), axis=1)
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
              seed: int | None = None, derivative: str = DERIVATIVE
              ) -> tuple[DgsmResult, Path]:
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
    result = run_dgsm(c, n_points, metric, seed=seed, derivative=derivative)
    return result, write_dgsm(result, path)
