"""Gradient worst-case search over a campaign's dispersion box (``marv worst-case``).

Monte Carlo samples the box; this climbs it, in the sampler's own coordinates. Each dimension
of the campaign's design (``engine.sampling.Sampler.dims``: one dispersion entry, a single path
or a whole group sharing one draw) whose values move with its draw becomes one coordinate
u ∈ [0, 1] of the box: the sampler's own uniform for that dimension, mapped to every path of
the dimension by the sampler's own inverse CDF (``Sampler.values_at``, the one home of the
dispersion ranges). So every point of the box is a point the sampler can draw: a relative group
moves all its paths by its one shared factor (also where the nominal values have both signs),
a normal entry follows its quantiles (mean + σ Φ⁻¹(u), truncated ones within their
truncation). An untruncated normal's u stays inside [Φ(−4), Φ(4)] (``U_TAIL`` ≈ 3.17e-5: its
values are unbounded at u → 0, 1), so the box holds its mean ± 4σ, 1 − 6.3e-5 of its draws.
``choice``, ``grid`` and ``fixed`` entries are held at the value of the start point (the
campaign's own draws). The gradient is ∂f/∂u = Σ_paths ∂f/∂x · dx/du, dx/du the inverse CDF's
analytic slope (the entry's ``inverse_cdf_slope``) computed on the host beside the values,
contracted with ∂f/∂x inside the compiled function (:func:`chain_rule`).

The metric is replaced by a smooth surrogate that ``jax.grad`` can differentiate through the
RK4 scan: the maximum over t ≥ t_c becomes the softmax-weighted mean Σ w_i x_i,
w = softmax(x/τ), accumulated online (never above the maximum, within about τ of it when the
peak is resolved), and the servo's position and rate clips become C^∞ soft clips
(``Actuator.smooth``). Projected gradient ascent (Adam steps in u, projection onto the box) runs
from several starts at once (``vmap`` over starts): the worst healthy Monte-Carlo samples (at
their own uniforms) and two corners (every u low, every u high); it stops when no start has
made progress for a few iterations. Every end point (and every failed sample among the worst,
as it is) is then re-run with the exact, non-smooth model through the campaign's own compiled
kernel; the worst exact value is the answer (its path values and its u), and the surrogate's
error against the exact metric is reported.

Cost (benchmarks/RESULTS.md, 2026-12-16). On CPU a gradient through the 18 000-step scan is
bound by XLA's per-op dispatch, not by arithmetic: reverse mode (``Search(mode="reverse")``,
DGSM's) re-runs every step inside the backward scan and stacks the RK4 stages' ≈ 1000
residuals per step, ≈ 40× a forward pass at a batch of 8; forward mode (one JVP per box
coordinate, vmapped: the tangents are lanes of the same ops) stores nothing and costs 0.6× of
it at the search's batch of 6, so the search runs forward mode. Reverse mode wins for many
points at once (DGSM's 64: its cost hardly grows with the batch). Central differences (one
batched forward pass of 2k + 1 points a point) compile 2.5× faster than reverse mode and, for
one call of 64 points, cost 2.1× less CPU in all; a compiled call alone costs 1.2–1.4× more
(benchmarks/RESULTS.md, 2026-12-24). Most of a first reverse-mode study is its trace and compile
(on the main job's plant at 2 ms, ≈ 50 s of ≈ 70 s): the program goes through the persistent
cache (:meth:`Search.program`, ``engine.cache.exported_program``), the campaign's nominal an
argument of it, so a later study of a campaign of the same structure loads it in ≈ 5 s
(benchmarks/RESULTS.md, 2026-12-25).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd

from marv_jax.engine import cache, kernel, sampling
from marv_jax.engine.problem import Problem
from marv_jax.model import simulate, types
from marv_jax.model.columns import AIR_COLUMNS, LABEL_COLUMNS, METRIC_COLUMNS
from marv_jax.model.command import final_value_rad
from marv_jax.numerics.integrate import integrate
from marv_jax.scenario import config
from marv_jax.store.layout import resolve
from marv_jax.store.results import failed_mask

SURROGATES = ("overshoot_pct", "overshoot_deg", "max_tracking_error_deg", "peak_mass_offset_m")
_NEG = -1e30  # log-sum-exp mask value (finite: no NaN gradients through where)
class Derivative(enum.StrEnum):
    """How :class:`Search` differentiates the surrogate: ``reverse`` (one ``jax.grad`` a point,
    the steps remat'ed; DGSM), ``forward`` (one JVP per box coordinate; the ascent) or
    ``central`` (central differences along each coordinate: 2 n_coords + 1 values a point, one
    batched call of the surrogate's forward pass)."""

    REVERSE = "reverse"
    FORWARD = "forward"
    CENTRAL = "central"


MODES = tuple(Derivative)  # every derivative mode (the tests run each)


TAIL_SIGMA = 4.0  # an untruncated normal's coordinate u stays in [Φ(−4), Φ(4)]: mean ± 4σ
U_TAIL = 0.5 * math.erfc(TAIL_SIGMA / math.sqrt(2.0))  # Φ(−4) ≈ 3.17e-5


def u_range(entry) -> tuple[float, float]:
    """The searched interval of a dimension's uniform u: [0, 1], or [Φ(−4), Φ(4)] for an
    untruncated normal (whose values are unbounded at u → 0, 1: the box then holds
    mean ± 4σ, 1 − 6.3e-5 of its draws; a 10 000-sample campaign draws beyond it 0.6 times on
    average)."""
    if entry.dist == "normal" and entry.truncate is None and entry.std > 0:
        return U_TAIL, 1.0 - U_TAIL
    return 0.0, 1.0


@dataclasses.dataclass(frozen=True)
class Box:
    """The searchable box in the sampler's own coordinates: one u ∈ [u_lo, u_hi] per searched
    dimension of the campaign's design (``Sampler.dims``: one path, or a whole group sharing
    one draw), mapped to every path of the dimension by the sampler itself
    (``Sampler.values_at``), so every point of the box is a point the sampler can draw."""

    sampler: sampling.Sampler
    dims: tuple[sampling.Dimension, ...]  # the searched dimensions, one coordinate each
    u_lo: np.ndarray  # (n_coords,) the coordinate's interval (u_range)
    u_hi: np.ndarray
    paths: tuple[str, ...]  # every dispersed path (Sampler.paths)
    coord: tuple[int, ...]  # path → coordinate index, −1 for held (choice / fixed / grid) paths
    lo: np.ndarray  # per path: the range in YAML units the box covers (NaN where held)
    hi: np.ndarray
    names: tuple[str, ...]  # one name per coordinate (the path, or 'group.NAME')

    @property
    def n_coords(self) -> int:
        return len(self.dims)

    def _full_u(self, u: np.ndarray) -> np.ndarray:
        """(n, n_coords) → (n, n_dims) uniforms of every dimension (½ for held ones: unused)."""
        full = np.full((len(u), self.sampler.n_dims), 0.5)
        full[:, [d.index for d in self.dims]] = u
        return full

    def values(self, u: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Path values (YAML units) at the coordinates ``u`` (…, n_coords): the sampler's
        ``values_at`` (the one map from uniforms to values); ``held`` (…, paths) supplies the
        held paths."""
        u = np.asarray(u, dtype=np.float64)
        lead = u.shape[:-1]
        flat = u.reshape(-1, self.n_coords)
        out = np.array(np.broadcast_to(held, lead + (len(self.paths),)), dtype=np.float64)
        out = out.reshape(-1, len(self.paths))
        cols = self.sampler.values_at(self._full_u(flat))
        for j, (path, k) in enumerate(zip(self.paths, self.coord, strict=True)):
            if k >= 0:
                out[:, j] = cols[path]
        return out.reshape(lead + (len(self.paths),))

    def jacobian(self, u: np.ndarray) -> np.ndarray:
        """∂x_j/∂u_k (…, n_coords, paths) at ``u`` (…, n_coords): the slope of each path's
        inverse CDF (the entry's ``inverse_cdf_slope``) in its own dimension's column, 0
        elsewhere."""
        u = np.asarray(u, dtype=np.float64)
        out = np.zeros(u.shape + (len(self.paths),))
        for k, d in enumerate(self.dims):
            for path, nominal in zip(d.paths, d.nominal, strict=True):
                out[..., k, self.paths.index(path)] = d.entry.inverse_cdf_slope(u[..., k], nominal)
        return out

    def sample_coords(self, ids) -> np.ndarray:
        """(len(ids), n_coords) coordinates of the campaign's own samples ``ids``: their
        uniforms (``Sampler.uniforms``), inside the box (an untruncated normal's clipped)."""
        u = self.sampler.uniforms(np.asarray(ids, dtype=np.int64))
        return np.clip(u[:, [d.index for d in self.dims]], self.u_lo, self.u_hi)


def build_box(problem: Problem) -> Box:
    """The box of a campaign's design (its ``engine.problem.Problem``): a dimension is searched
    when its values move with u (uniform, normal, relative entries of nonzero width), held
    otherwise (choice, grid, fixed, and degenerate entries)."""
    sampler = problem.sampler
    dims, u_lo, u_hi, names = [], [], [], []
    for d in sampler.dims:
        a, b = u_range(d.entry)
        ends = [d.entry.inverse_cdf(np.array([a, b]), nom) for nom in d.nominal]
        if d.entry.dist in ("uniform", "normal", "relative") and all(e[1] != e[0]
                                                                       for e in ends):
            dims.append(d)
            u_lo.append(a)
            u_hi.append(b)
            names.append(d.group_column or d.paths[0])
    searched = {p: k for k, d in enumerate(dims) for p in d.paths}
    paths = tuple(sampler.paths)
    coord = tuple(searched.get(p, -1) for p in paths)
    u_lo, u_hi = np.array(u_lo, dtype=np.float64), np.array(u_hi, dtype=np.float64)
    box = Box(sampler, tuple(dims), u_lo, u_hi, paths, coord, np.full(len(paths), np.nan),
              np.full(len(paths), np.nan), tuple(names))
    if dims:  # the covered range: inverse CDFs are monotone in u, so the two ends
        ends = box.values(np.stack([u_lo, u_hi]), np.zeros((2, len(paths))))
        on = np.asarray(coord) >= 0
        box.lo[on], box.hi[on] = ends.min(axis=0)[on], ends.max(axis=0)[on]
    return box


# --- the smooth surrogate -------------------------------------------------------------------------

def surrogate_run(p: types.Params, metric: str, temperature, remat: bool = True):
    """Smooth surrogate of ``metric`` for one vehicle (differentiable in every leaf of ``p``)."""
    p = simulate.with_draws(p)
    x0, d0 = simulate.start(p)  # the loop closure (continuous law only)
    roll_final = final_value_rad(p.command)
    delta = roll_final - p.initial.roll_rad
    sgn = jnp.where(delta >= 0, 1.0, -1.0)

    def field(p, x, t, carry):
        return simulate.vector_field(p, x, t, carry[0])

    def sample(sig, t, d):
        after = (t >= d.t_cmd_s) & d.alive
        if metric in ("overshoot_pct", "overshoot_deg"):
            value = sgn * (sig["roll_rad"] - roll_final)
        elif metric == "max_tracking_error_deg":
            value = jnp.sqrt((sig["roll_rad"] - sig["roll_ref_rad"]) ** 2 + 1e-12)
        else:
            value = jnp.sqrt(sig["mass_z_m"] ** 2 + 1e-12)
            after = d.alive
        return jnp.where(after, value / temperature, _NEG)

    def fold(acc, s):
        """Online softmax-weighted mean: (log Σ e^{s_i}, Σ w_i x_i) with x_i = τ s_i."""
        lse, mean = acc
        new = jnp.logaddexp(lse, s)
        mean = mean * jnp.exp(lse - new) + jnp.where(s > 0.5 * _NEG, temperature * s, 0.0) \
            * jnp.exp(s - new)
        return new, mean

    def post(p, x, x_next, sig, c, t):
        d, acc = c
        acc = fold(acc, sample(sig, t, d))
        x_next, d = simulate.post_step(p, x, x_next, sig, d, t)
        return x_next, (d, acc)

    zero = jnp.zeros((), x0.pos_g_m.dtype)
    c0 = (d0, (zero + _NEG, zero))
    def pre(p, x, c, t):  # the loop closure at t = 0 (simulate.pre_step)
        x, d = simulate.pre_step(p, x, c[0], t)
        return x, (d, c[1])

    _, (d_f, acc), out_f, _ = integrate(field, post, p, x0, c0, dt=p.dt_s, n_steps=p.n_steps,
                                        remat=remat, pre=pre)
    t_end = jnp.asarray(p.n_steps * p.dt_s, x0.pos_g_m.dtype)
    _, soft_max = fold(acc, sample(out_f, t_end, d_f))
    if metric == "overshoot_pct":
        return 100.0 * soft_max / jnp.abs(delta)
    if metric in ("overshoot_deg", "max_tracking_error_deg"):
        return soft_max * 180.0 / jnp.pi
    return soft_max


def smooth_params(p: types.Params) -> types.Params:
    return dataclasses.replace(p, actuator=dataclasses.replace(p.actuator, smooth=True))


# The central differences' step in the box coordinate u ∈ [0, 1] (x ± h ∂x/∂u: the sampler's
# curve to first order, so the quotient is J ∂f/∂x up to O(h²)): the truncation error
# ≈ h² |f‴| / 6 and the surrogate's round-off ≈ 1e-13 |f| / h (float64 through 18 000 RK4
# steps) balance near h ≈ 1e-4, both then ≈ 1e-9 relative.
CENTRAL_STEP_U = 1e-4


def chain_rule(f, mode: Derivative = Derivative.REVERSE):
    """(x, J) ↦ (f(x), J ∂f/∂x) for one point: ``x`` (paths,) the path values, ``J``
    (n_coords, paths) = ∂x/∂u, so the second output is ∂f/∂u by the chain rule. Reverse mode:
    one ``jax.grad`` then the product; forward mode: one JVP per coordinate along its row of J
    (the tangent of the sampler's own curve through x), vmapped over the rows (the primal is
    computed once: it does not depend on the tangent); central: f at x and at x ± h J_k
    (:data:`CENTRAL_STEP_U`), vmapped over the 2k + 1 moves. ``f(x, remat)`` takes the remat
    flag."""
    if Derivative(mode) == Derivative.REVERSE:
        def reverse(x, jac):
            value, gx = jax.value_and_grad(f)(x)
            return value, jac @ gx

        return reverse

    if Derivative(mode) == Derivative.FORWARD:
        def forward(x, jac):
            return jax.vmap(lambda v: jax.jvp(lambda xx: f(xx, False), (x,), (v,)),
                            out_axes=(None, 0))(jac)

        return forward

    def central(x, jac):
        h = CENTRAL_STEP_U
        moves = jnp.concatenate([jnp.zeros_like(x)[None], h * jac, -h * jac])  # (2k + 1, paths)
        values = jax.vmap(lambda d: f(x + d, False))(moves)
        k = jac.shape[0]
        return values[0], (values[1:k + 1] - values[k + 1:]) / (2.0 * h)

    return central


class Search:
    """Compiled pieces of a worst-case search for one campaign."""

    def __init__(self, c, metric: str = "overshoot_pct", temperature: float | None = None,
                 remat: bool | None = None, mode: Derivative = Derivative.REVERSE):
        if metric not in SURROGATES:
            raise config.ConfigError(f"--metric: '{metric}' has no smooth surrogate "
                                     f"(choose from {', '.join(SURROGATES)})")
        if mode not in MODES:
            raise ValueError(f"mode: {mode!r} is not one of {', '.join(MODES)}")
        mode = Derivative(mode)
        self.campaign = resolve(c)
        self.metric = metric
        self.mode = mode
        self.problem = Problem(self.campaign)
        if self.problem.nominal.env.sampled:
            raise config.ConfigError(
                f"{self.campaign.name}: key 'controller.rate_hz': the gradient search runs the "
                "continuous law only (a sampled flight computer's hold and frames are not in "
                "its smooth surrogate); use rate_hz: 0, or the grid sampler to map the rate")
        self.box = build_box(self.problem)
        if self.box.n_coords == 0:
            raise config.ConfigError(f"{self.campaign.name}: no bounded dispersion to search")
        # τ: 0.01 % of the roll command for roll metrics, 0.1 mm for the mass offset
        default_tau = (1e-4 if metric == "peak_mass_offset_m"
                       else 1e-4 * abs(float(final_value_rad(self.problem.nominal.command))
                                        - float(self.problem.nominal.initial.roll_rad)))
        self.temperature = float(temperature or default_tau)
        # reverse mode: recompute steps in the backward pass only for long runs (memory ∝ steps
        # otherwise); forward mode stores nothing per step
        self.remat = self.campaign.sim.n_steps > 5000 if remat is None else bool(remat)
        # the nominal is an argument of the program, not a constant in it: the program is
        # then a function of the campaign's structure only (and so can be stored)
        self.smooth_nominal = smooth_params(self.problem.nominal)
        self._programs: dict[int, Any] = {}  # batch → (compiled, output treedef)
        self.compile_state = "none"  # the last compile: 'hit', 'miss', 'off' or 'fallback: …'

    def batched(self, x, jac, nominal):
        """(f (n,), ∂f/∂u (n, n_coords)) at path values ``x`` (n, paths), YAML units, and
        ∂x/∂u ``jac`` (n, n_coords, paths), for the smooth ``nominal`` Params (traced)."""
        problem, metric, tau, remat = self.problem, self.metric, self.temperature, self.remat

        def surrogate(xx, remat=remat):
            """The surrogate at path values ``xx`` (paths,), YAML units."""
            p = problem.params(problem.leaves_jnp(xx), nominal)
            return surrogate_run(p, metric, tau, remat)

        return jax.vmap(chain_rule(surrogate, self.mode), in_axes=(0, 0))(x, jac)

    def export_key(self, n: int) -> str:
        """The key of the program of ``n`` points (``cache.export_key``): the metric, the
        derivative, τ, remat, the batch, the smooth nominal's structure (tree with its static
        fields, leaf shapes and dtypes), the searched paths, the JAX flags that change a trace,
        and the code the trace reaches as it is in memory (a patched law is another key)."""
        leaves, treedef = jax.tree_util.tree_flatten(self.smooth_nominal)
        description = ("search", self.metric, str(self.mode), repr(self.temperature),
                       self.remat, int(n), len(self.problem.paths), self.box.n_coords,
                       repr(treedef), tuple((np.shape(v), str(np.asarray(v).dtype))
                                            for v in leaves),
                       tuple(self.problem.paths), *cache.trace_flags())
        code = cache.code_hash(Search, surrogate_run, chain_rule,
                               *kernel.plugin_code_roots(self.problem))
        return cache.export_key(description, code)

    def program(self, n: int):
        """The compiled program of ``n`` points, ``f(x, jac, *nominal_leaves)`` → (f, ∂f/∂u):
        compiled once per batch in this object; through the persistent cache
        (``engine.cache``): its exported program loaded (no trace) when a run stored it, and
        its executable a hit in JAX's cache; traced and compiled without the cache."""
        if n in self._programs:
            return self._programs[n]
        nominal = self.smooth_nominal
        leaves, ptree = jax.tree_util.tree_flatten(nominal)
        n_paths, n_coords = len(self.problem.paths), self.box.n_coords
        abstract = (jax.ShapeDtypeStruct((n, n_paths), jnp.float64),
                    jax.ShapeDtypeStruct((n, n_coords, n_paths), jnp.float64),
                    *(jax.ShapeDtypeStruct(np.shape(v), np.asarray(v).dtype) for v in leaves))

        def flat(x, jac, *leaves):
            return self.batched(x, jac, jax.tree_util.tree_unflatten(ptree, leaves))

        compiled, out_tree, state = cache.stored_program(lambda: self.export_key(n), flat,
                                                         abstract)
        self.compile_state = state
        self._programs[n] = (compiled, out_tree)
        return self._programs[n]

    def value_and_grad(self, u, held) -> tuple[np.ndarray, np.ndarray]:
        """Surrogate values (n,) and ∂f/∂u (n, n_coords) at the box coordinates ``u``
        (n, n_coords), ``held`` (n, paths) supplying the held paths: the path values and
        ∂x/∂u come from the sampler's maps on the host (:meth:`Box.values`,
        :meth:`Box.jacobian`), the chain rule runs inside the compiled function
        (:func:`chain_rule`); one compile per batch shape (:meth:`program`)."""
        u = np.asarray(u, dtype=np.float64)
        x = self.box.values(u, np.asarray(held, dtype=np.float64))
        compiled, out_tree = self.program(len(u))
        out = compiled(jnp.asarray(x), jnp.asarray(self.box.jacobian(u)),
                       *jax.tree_util.tree_leaves(self.smooth_nominal))
        f, g = jax.tree_util.tree_unflatten(out_tree, jax.device_get(list(out)))
        return np.asarray(f), np.asarray(g)

    def exact(self, values: np.ndarray) -> list[dict]:
        """Exact (non-smooth) metrics of path-value rows ``values`` (n, paths): the campaign's
        rows (``Problem.rows``: its own compiled sweep kernel, the batch of its chunk size,
        shared with the Monte-Carlo start rows), every row with sample 0's random air (the air
        the surrogate holds). One dict a row: status, metrics, air summaries, labels."""
        values = np.atleast_2d(np.asarray(values, dtype=np.float64))
        cols = {path: values[:, j] for j, path in enumerate(self.problem.paths)}
        rows = self.problem.rows(np.zeros(len(values), dtype=np.int64), values=cols)
        keep = ["status", *METRIC_COLUMNS, *config.requirement_columns(self.problem.campaign),
                *AIR_COLUMNS, *LABEL_COLUMNS]
        return [{k: (str(v) if k == "status" or k in LABEL_COLUMNS else float(v))
                 for k, v in row.items()} for row in rows[keep].to_dict("records")]


PATIENCE = 3  # iterations without progress before the ascent stops
RTOL = 1e-3  # progress: some start's best surrogate rose by more than this, relatively
CHECK_EVERY = 5  # iterations between exact re-runs of the best points (a failure ends it)


def _adam(search: Search, z0: np.ndarray, held: np.ndarray, iterations: int, lr: float,
          patience: int = PATIENCE, rtol: float = RTOL, stop=None, check_every: int = CHECK_EVERY,
          lo=0.0, hi=1.0):
    """Projected Adam ascent from each row of ``z0`` (projection: onto [lo, hi] per
    coordinate, the box's u interval); returns (best z, best surrogate values
    (NaN where no iteration ran), the surrogate values of every iteration run). Stops early
    when for ``patience`` iterations in a row no start's best value rose by more than
    ``rtol`` × max(|best|, τ) (τ: the surrogate's temperature, the scale below which its values
    are not resolved), or when ``stop(best_z)`` — asked before the first iteration and every
    ``check_every`` iterations — says the answer is settled."""
    z = np.array(z0, dtype=np.float64)
    m = np.zeros_like(z)
    v = np.zeros_like(z)
    best_z, best_f = z.copy(), np.full(z.shape[0], -np.inf)
    trace = []
    stale = 0
    for k in range(1, iterations + 1):
        if stop is not None and (k - 1) % check_every == 0 and stop(best_z):
            break
        f, g = search.value_and_grad(jnp.asarray(z), jnp.asarray(held))
        f, g = np.asarray(f), np.nan_to_num(np.asarray(g))
        scale = rtol * np.maximum(np.abs(np.where(np.isfinite(best_f), best_f, 0.0)),
                                  search.temperature)
        progress = bool(np.any(f > best_f + scale))
        better = f > best_f
        best_f = np.where(better, f, best_f)
        best_z[better] = z[better]
        trace.append(f.copy())
        stale = 0 if progress else stale + 1
        if patience and stale >= patience:
            break
        m = 0.9 * m + 0.1 * g
        v = 0.999 * v + 0.001 * g * g
        step = lr * (m / (1 - 0.9**k)) / (np.sqrt(v / (1 - 0.999**k)) + 1e-12)
        z = np.clip(z + step, lo, hi)
    return best_z, np.where(np.isfinite(best_f), best_f, np.nan), np.array(trace)


def _rows_coords(box: Box, rows) -> np.ndarray:
    """Box coordinates of Monte-Carlo rows: the sampler's uniforms of their ``sample_id``s,
    after checking that the rows hold this campaign's draws (a results table of another
    campaign would start the ascent from points it never computed)."""
    if not len(rows):
        return np.zeros((0, box.n_coords))
    ids = rows["sample_id"].to_numpy(dtype=np.int64)
    if ids.min() < 0 or ids.max() >= box.sampler.samples:
        raise config.ConfigError(f"--results: sample ids outside [0, {box.sampler.samples}): "
                                 "not this campaign's rows")
    u = box.sample_coords(ids)
    values = rows[list(box.paths)].to_numpy(dtype=np.float64)
    on = np.asarray(box.coord) >= 0
    drawn = box.values(box.sampler.uniforms(ids)[:, [d.index for d in box.dims]], values)
    if not np.allclose(drawn[:, on], values[:, on], rtol=1e-12, atol=0.0):
        raise config.ConfigError("--results: the rows' inputs are not this campaign's draws "
                                 "of their sample ids (a results directory of another "
                                 "campaign?)")
    return u


def search_worst_case(c, metric: str = "overshoot_pct", *, mc_samples: int = 64,
                      starts: int = 4, iterations: int = 25, lr: float = 0.08,
                      mc_rows=None, search: Search | None = None, patience: int = PATIENCE,
                      rtol: float = RTOL, stop_at_failure: bool = True) -> dict[str, Any]:
    """Multi-start projected gradient ascent over the box in the sampler's coordinates u; see
    the module doc.

    Starts: the uniforms of the ``starts`` worst healthy samples of the first ``mc_samples``
    Monte-Carlo samples (or of the rows ``mc_rows`` of an existing results table of the same
    campaign), plus the all-low and all-high corners (every u at its low / high end); the
    failed samples among the ``starts`` worst are candidates as they are (re-run exactly,
    surrogate NaN). The ascent stops after ``iterations``, or earlier when ``patience``
    iterations in a row made no progress (:func:`_adam`), or (``stop_at_failure``) when an
    exact re-run of the current best points — before the first iteration and every
    ``CHECK_EVERY`` iterations — fails: a failure is the worst answer there is.
    """
    search = search or Search(c, metric, mode=Derivative.FORWARD)
    box = search.box
    if mc_rows is None:
        mc_rows = search.problem.rows(np.arange(min(mc_samples, search.campaign.samples)))
    ok = ~failed_mask(mc_rows, metric)
    ranked = mc_rows.assign(_v=np.where(ok, mc_rows[metric], np.inf))
    ranked = ranked.sort_values("_v", ascending=False, kind="mergesort")
    # A failed sample's surrogate is flat (its post-command maximum is masked once it is not
    # alive): its gradient is 0 and an ascent from it never moves. The failed samples among the
    # `starts` worst are re-run exactly where they are; the ascents start from the worst
    # healthy samples.
    top = ranked.head(starts)
    failed_rows = top[failed_mask(top, metric)]
    failed = failed_rows[list(box.paths)].to_numpy(dtype=np.float64)
    u_failed = _rows_coords(box, failed_rows)
    healthy = ranked[~failed_mask(ranked, metric)].head(starts)
    held = healthy[list(box.paths)].to_numpy(dtype=np.float64)
    if not len(held):  # every sample failed: the corners around the first one's held values
        held = ranked[list(box.paths)].to_numpy(dtype=np.float64)[:1]
        u_starts = np.zeros((0, box.n_coords))
    else:
        u_starts = _rows_coords(box, healthy)
    corners = np.stack([box.u_lo, box.u_hi])
    u0 = np.concatenate([u_starts, corners])
    held0 = np.concatenate([held[:len(u_starts)], np.repeat(held[:1], 2, axis=0)])
    checked = {}

    def settled(best_u):
        """Exact re-runs of the current best points and the failed samples: a failed run is
        worse than any finite metric, so once one fails no further ascent changes the answer."""
        values = np.concatenate([box.values(best_u, held0), failed])
        checked["values"], checked["exact"] = values, search.exact(values)
        return bool(failed_mask(pd.DataFrame(checked["exact"])).any())

    best_u, best_f, trace = _adam(search, u0, held0, iterations, lr, patience, rtol,
                                  stop=settled if stop_at_failure else None,
                                  lo=box.u_lo, hi=box.u_hi)
    values = np.concatenate([box.values(best_u, held0), failed])
    points = np.concatenate([best_u, u_failed])
    best_f = np.concatenate([best_f, np.full(len(failed), np.nan)])
    if "values" in checked and np.array_equal(checked["values"], values):
        exact = checked["exact"]  # the points of the last check: nothing moved since
    else:
        exact = search.exact(values)
    # a run that fails is worse than any finite metric (as in marv check and marv report)
    exact_failed = failed_mask(pd.DataFrame(exact), metric)
    exact_values = np.where(exact_failed, np.inf, [r[metric] for r in exact])
    mc_values = np.where(ok, mc_rows[metric], np.inf)
    i = int(np.argmax(exact_values))
    on = np.asarray(box.coord) >= 0
    # inside: u in its interval and the values the sampler's own at that u (a drawable point)
    inside = bool(np.all((points[i] >= box.u_lo) & (points[i] <= box.u_hi))
                  and np.allclose(box.values(points[i], values[i])[on], values[i][on],
                                  rtol=1e-12, atol=0.0))
    return {
        "metric": metric,
        "temperature": search.temperature,
        "parameters": {p: float(values[i][j]) for j, p in enumerate(box.paths)},
        "u": {name: float(points[i][k]) for k, name in enumerate(box.names)},
        "box": {p: [float(box.lo[j]), float(box.hi[j])] if box.coord[j] >= 0 else "held"
                for j, p in enumerate(box.paths)},
        "u_box": {name: [float(box.u_lo[k]), float(box.u_hi[k])]
                  for k, name in enumerate(box.names)},
        "exact": exact[i],
        "exact_metric": float(exact_values[i]),
        "surrogate_metric": float(best_f[i]),
        "surrogate_error": float(best_f[i] - exact_values[i]),
        "inside_box": inside,
        "found_failure": bool(exact_failed[i]),
        "mc_worst": float(np.max(mc_values)) if len(mc_values) else math.nan,
        "mc_failures": int(np.sum(failed_mask(mc_rows))),
        "mc_samples": int(len(mc_rows)),
        "starts": [{"start": k, "exact": float(exact_values[k]),
                    "surrogate": float(best_f[k])} for k in range(len(exact_values))],
        "iterations": int(len(trace)),
        "stopped_at_failure": bool(stop_at_failure and len(trace) < iterations
                                   and bool(exact_failed.any())),
        "trace": trace.tolist(),
    }


def scenario_with_case(c, result: dict) -> dict:
    """A scenario file (``cases:`` form) that ``marv simulate`` accepts: the campaign's scenario
    as the base (the controller's nominal model) and one case setting the worst parameters."""
    base = {k: v for k, v in config.resolved_dict(resolve(c)).items()
            if k in config.Scenario.model_fields}
    base["name"] = f"{c.name}_worst_case"
    base["cases"] = [{"name": "worst_case",
                      "description": f"worst {result['metric']} found by marv worst-case",
                      "set": result["parameters"]}]
    return base
