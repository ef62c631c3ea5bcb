"""Gradient worst-case search over a campaign's dispersion box (``marv worst-case``).

Monte Carlo samples the box; this climbs it. Each dispersion entry with a bounded range becomes
one coordinate z_d ∈ [0, 1] of the box (a group shares one coordinate), mapped linearly to its
values: uniform [low, high]; relative nominal·(1 ± pct/100); normal mean ± kσ (k = its
truncation, else 3) or its truncation interval. ``choice`` and ``fixed`` entries are held at the
value of the start point.

The metric is replaced by a smooth surrogate that ``jax.grad`` can differentiate through the
RK4 scan: the maximum over t ≥ t_c becomes the softmax-weighted mean Σ w_i x_i,
w = softmax(x/τ), accumulated online (never above the maximum, within about τ of it when the
peak is resolved), and the servo's position and rate clips become C^∞ soft clips
(``Actuator.smooth``). Projected gradient ascent (Adam steps, projection onto the box) runs
from several starts at once (``vmap`` over starts): the worst healthy Monte-Carlo samples and
two corners; it stops when no start has made progress for a few iterations. Every end point
(and every failed sample among the worst, as it is) is then re-run with the exact, non-smooth
model through the campaign's own compiled kernel; the worst exact value is the answer, and the
surrogate's error against the exact metric is reported.

Cost (benchmarks/RESULTS.md, 2026-12-16). On CPU a gradient through the 18 000-step scan is
bound by XLA's per-op dispatch, not by arithmetic: reverse mode (``Search(mode="reverse")``,
DGSM's) re-runs every step inside the backward scan and stacks the RK4 stages' ≈ 1000
residuals per step, ≈ 40× a forward pass at a batch of 8; forward mode (one JVP per box
coordinate, vmapped: the tangents are lanes of the same ops) stores nothing and costs 0.6× of
it at the search's batch of 6, so the search runs forward mode. Reverse mode wins for many
points at once (DGSM's 64: its cost hardly grows with the batch).
"""

from __future__ import annotations

import dataclasses
import math
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from marv_jax.engine.campaign import Plant, compute_rows
from marv_jax.model import simulate
from marv_jax.model.command import final_value_rad
from marv_jax.numerics import metrics
from marv_jax.numerics.integrate import integrate
from marv_jax.scenario import config
from marv_jax.store.layout import resolve

SURROGATES = ("overshoot_pct", "overshoot_deg", "max_tracking_error_deg", "peak_mass_offset_m")
_NEG = -1e30  # log-sum-exp mask value (finite: no NaN gradients through where)
MODES = ("reverse", "forward")  # how Search differentiates the surrogate


@dataclasses.dataclass(frozen=True)
class Box:
    """The searchable box: per path its [lo, hi] and the coordinate it follows."""

    paths: tuple[str, ...]
    coord: tuple[int, ...]  # path → coordinate index, −1 for held (choice / fixed) paths
    lo: np.ndarray
    hi: np.ndarray
    n_coords: int
    names: tuple[str, ...]  # one name per coordinate (the path, or 'group.NAME')

    def values(self, z: np.ndarray, held: np.ndarray) -> np.ndarray:
        """Path values (YAML units) at box coordinates ``z`` (…, n_coords); ``held`` (…, paths)
        supplies the held paths."""
        z = np.asarray(z)
        out = np.array(held, dtype=np.float64, copy=True)
        for j, d in enumerate(self.coord):
            if d >= 0:
                out[..., j] = self.lo[j] + z[..., d] * (self.hi[j] - self.lo[j])
        return out

    def coords(self, values: np.ndarray) -> np.ndarray:
        """Box coordinates of path values (the inverse map; the first path of a group)."""
        values = np.asarray(values, dtype=np.float64)
        z = np.zeros(values.shape[:-1] + (self.n_coords,))
        for j, d in enumerate(self.coord):
            if d >= 0:
                span = self.hi[j] - self.lo[j]
                z[..., d] = (values[..., j] - self.lo[j]) / span if span else 0.5
        return np.clip(z, 0.0, 1.0)


def _range(entry, nominal: float) -> tuple[float, float] | None:
    dist = entry.dist
    if dist == "uniform":
        return entry.low, entry.high
    if dist == "relative":
        a, b = nominal * (1 - entry.pct / 100), nominal * (1 + entry.pct / 100)
        return min(a, b), max(a, b)
    if dist == "normal":
        if isinstance(entry.truncate, tuple):
            return entry.truncate
        k = 3.0 if entry.truncate is None else float(entry.truncate)
        return entry.mean - k * entry.std, entry.mean + k * entry.std
    return None  # choice, fixed: held


def build_box(plant: Plant) -> Box:
    paths, coord, lo, hi, names = [], [], [], [], []
    n = 0
    for d in plant.sampler.dims:
        ranges = [_range(d.entry, nom) for nom in d.nominal]
        searchable = all(r is not None and r[1] > r[0] for r in ranges)
        for path, r in zip(d.paths, ranges, strict=True):
            paths.append(path)
            coord.append(n if searchable else -1)
            lo.append(r[0] if r else np.nan)
            hi.append(r[1] if r else np.nan)
        if searchable:
            names.append(d.group_column or d.paths[0])
            n += 1
    return Box(tuple(paths), tuple(coord), np.array(lo), np.array(hi), n, tuple(names))


# --- the smooth surrogate -------------------------------------------------------------------------

def _surrogate_run(p: simulate.Params, metric: str, temperature, remat: bool = True):
    """Smooth surrogate of ``metric`` for one vehicle (differentiable in every leaf of ``p``)."""
    p = simulate.with_draws(p)
    x0 = simulate.initial_state(p)
    d0 = simulate.initial_discrete(p)
    roll_final = final_value_rad(p.command)
    delta = roll_final - p.initial.roll_rad
    sgn = jnp.where(delta >= 0, 1.0, -1.0)

    def field(p, x, t, c):
        return simulate.vector_field(p, x, t, c[0])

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
    _, (d_f, acc), out_f, _ = integrate(field, post, p, x0, c0, dt=p.dt_s, n_steps=p.n_steps,
                                        remat=remat)
    t_end = jnp.asarray(p.n_steps * p.dt_s, x0.pos_g_m.dtype)
    _, soft_max = fold(acc, sample(out_f, t_end, d_f))
    if metric == "overshoot_pct":
        return 100.0 * soft_max / jnp.abs(delta)
    if metric in ("overshoot_deg", "max_tracking_error_deg"):
        return soft_max * 180.0 / jnp.pi
    return soft_max


def smooth_params(p: simulate.Params) -> simulate.Params:
    return dataclasses.replace(p, actuator=dataclasses.replace(p.actuator, smooth=True))


class Search:
    """Compiled pieces of a worst-case search for one campaign."""

    def __init__(self, c, metric: str = "overshoot_pct", temperature: float | None = None,
                 remat: bool | None = None, mode: str = "reverse"):
        if metric not in SURROGATES:
            raise config.ConfigError(f"--metric: '{metric}' has no smooth surrogate "
                                     f"(choose from {', '.join(SURROGATES)})")
        if mode not in MODES:
            raise ValueError(f"mode: {mode!r} is not one of {MODES}")
        self.campaign = resolve(c)
        self.metric = metric
        self.mode = mode
        self.plant = Plant(self.campaign)
        if self.plant.nominal.env.sampled:
            raise config.ConfigError(
                f"{self.campaign.name}: key 'controller.rate_hz': the gradient search runs the "
                "continuous law only (a sampled flight computer's hold and frames are not in "
                "its smooth surrogate); use rate_hz: 0, or the grid sampler to map the rate")
        self.box = build_box(self.plant)
        if self.box.n_coords == 0:
            raise config.ConfigError(f"{self.campaign.name}: no bounded dispersion to search")
        # τ: 0.01 % of the roll command for roll metrics, 0.1 mm for the mass offset
        default_tau = (1e-4 if metric == "peak_mass_offset_m"
                       else 1e-4 * abs(float(final_value_rad(self.plant.nominal.command))
                                        - float(self.plant.nominal.initial.roll_rad)))
        self.temperature = float(temperature or default_tau)
        smooth_nominal = smooth_params(self.plant.nominal)
        # reverse mode: recompute steps in the backward pass only for long runs (memory ∝ steps
        # otherwise); forward mode stores nothing per step
        remat = self.campaign.sim.n_steps > 5000 if remat is None else remat
        lo = jnp.asarray(np.nan_to_num(self.box.lo))
        hi = jnp.asarray(np.nan_to_num(self.box.hi))
        coord = np.asarray(self.box.coord)
        factors = np.array([f for _, f in self.plant.attrs])
        searched = jnp.asarray(coord >= 0)
        index = jnp.asarray(np.maximum(coord, 0))

        def surrogate(z, held, remat=remat):
            values = jnp.where(searched, lo + z[index] * (hi - lo), held)
            leaves = [values[j] / factors[j] for j in range(len(factors))]
            p = self.plant.params(leaves, smooth_nominal)
            return _surrogate_run(p, metric, self.temperature, remat)

        def forward(z, held):
            """(f, ∂f/∂z) by forward mode: one JVP per box coordinate, vmapped over the basis
            (the primal is computed once: it does not depend on the tangent)."""
            basis = jnp.eye(z.shape[-1], dtype=z.dtype)
            return jax.vmap(lambda v: jax.jvp(lambda zz: surrogate(zz, held, False), (z,),
                                              (v,)), out_axes=(None, 0))(basis)

        one = jax.value_and_grad(surrogate) if mode == "reverse" else forward
        self.value_and_grad = jax.jit(jax.vmap(one, in_axes=(0, 0)))

    def exact(self, values: np.ndarray) -> list[dict]:
        """Exact (non-smooth) metrics of path-value rows ``values`` (n, paths): the campaign's
        own compiled sweep kernel (``campaign.get_kernel``, the batch of its chunk size, shared
        with the Monte-Carlo start rows), every row with sample 0's random air (the air the
        surrogate holds)."""
        from marv_jax.engine import campaign

        values = np.atleast_2d(np.asarray(values, dtype=np.float64))
        plant = self.plant
        devs = campaign.select_devices(None)
        kern = campaign.get_kernel(plant, campaign.kernel_batch(self.campaign.chunk_size,
                                                                len(devs)), devs)
        rows = []
        for start in range(0, len(values), kern.batch):
            part = values[start:start + kern.batch]
            padded = np.concatenate([part, np.repeat(part[-1:], kern.batch - len(part), 0)])
            cols = {path: padded[:, j] for j, path in enumerate(plant.paths)}
            leaves = plant.leaves(cols, np.zeros(kern.batch, dtype=np.int64))
            m, status = jax.device_get(kern.compiled(kern.put(plant, leaves)))
            for i in range(len(part)):
                row = {k: float(np.asarray(x)[i]) for k, x in m.items()}
                row["status"] = metrics.STATUS_NAMES[int(status[i])]
                rows.append(row)
        return rows


PATIENCE = 3  # iterations without progress before the ascent stops
RTOL = 1e-3  # progress: some start's best surrogate rose by more than this, relatively
CHECK_EVERY = 5  # iterations between exact re-runs of the best points (a failure ends it)


def _adam(search: Search, z0: np.ndarray, held: np.ndarray, iterations: int, lr: float,
          patience: int = PATIENCE, rtol: float = RTOL, stop=None, check_every: int = CHECK_EVERY):
    """Projected Adam ascent from each row of ``z0``; returns (best z, best surrogate values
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
        z = np.clip(z + step, 0.0, 1.0)
    return best_z, np.where(np.isfinite(best_f), best_f, np.nan), np.array(trace)


def search_worst_case(c, metric: str = "overshoot_pct", *, mc_samples: int = 64,
                      starts: int = 4, iterations: int = 25, lr: float = 0.08,
                      mc_rows=None, search: Search | None = None, patience: int = PATIENCE,
                      rtol: float = RTOL, stop_at_failure: bool = True) -> dict[str, Any]:
    """Multi-start projected gradient ascent over the dispersion box; see the module doc.

    Starts: the ``starts`` worst healthy samples of the first ``mc_samples`` Monte-Carlo
    samples (or of the rows ``mc_rows`` of an existing results table), plus the all-low and
    all-high corners; the failed samples among the ``starts`` worst are candidates as they are
    (re-run exactly, surrogate NaN). The ascent stops after ``iterations``, or earlier when
    ``patience`` iterations in a row made no progress (:func:`_adam`), or (``stop_at_failure``)
    when an exact re-run of the current best points — before the first iteration and every
    ``CHECK_EVERY`` iterations — fails: a failure is the worst answer there is.
    """
    search = search or Search(c, metric, mode="forward")
    box = search.box
    if mc_rows is None:
        mc_rows = compute_rows(search.campaign, np.arange(min(mc_samples,
                                                               search.campaign.samples)))
    ok = (mc_rows["status"] == "ok").to_numpy()
    ranked = mc_rows.assign(_v=np.where(ok, mc_rows[metric], np.inf))
    ranked = ranked.sort_values("_v", ascending=False, kind="mergesort")
    # A failed sample's surrogate is flat (its post-command maximum is masked once it is not
    # alive): its gradient is 0 and an ascent from it never moves. The failed samples among the
    # `starts` worst are re-run exactly where they are; the ascents start from the worst
    # healthy samples.
    top = ranked.head(starts)
    failed = top[top["status"] != "ok"][list(box.paths)].to_numpy(dtype=np.float64)
    healthy = ranked[ranked["status"] == "ok"].head(starts)
    held = healthy[list(box.paths)].to_numpy(dtype=np.float64)
    if not len(held):  # every sample failed: the corners around the first one's held values
        held = ranked[list(box.paths)].to_numpy(dtype=np.float64)[:1]
        z_starts = np.zeros((0, box.n_coords))
    else:
        z_starts = box.coords(held)
    corners = np.stack([np.zeros(box.n_coords), np.ones(box.n_coords)])
    z0 = np.concatenate([z_starts, corners])
    held0 = np.concatenate([held[:len(z_starts)], np.repeat(held[:1], 2, axis=0)])
    checked = {}

    def settled(best_z):
        """Exact re-runs of the current best points and the failed samples: a failed run is
        worse than any finite metric, so once one fails no further ascent changes the answer."""
        values = np.concatenate([box.values(best_z, held0), failed])
        checked["values"], checked["exact"] = values, search.exact(values)
        return any(r["status"] != "ok" for r in checked["exact"])

    best_z, best_f, trace = _adam(search, z0, held0, iterations, lr, patience, rtol,
                                  stop=settled if stop_at_failure else None)
    values = np.concatenate([box.values(best_z, held0), failed])
    best_f = np.concatenate([best_f, np.full(len(failed), np.nan)])
    if "values" in checked and np.array_equal(checked["values"], values):
        exact = checked["exact"]  # the points of the last check: nothing moved since
    else:
        exact = search.exact(values)
    # a run that fails is worse than any finite metric (as in marv check and marv report)
    exact_values = np.array([r[metric] if r["status"] == "ok" else np.inf for r in exact])
    mc_values = np.where(mc_rows["status"] == "ok", mc_rows[metric], np.inf)
    i = int(np.argmax(exact_values))
    inside = bool(np.all((values[i][np.asarray(box.coord) >= 0]
                          >= box.lo[np.asarray(box.coord) >= 0] - 1e-12)
                         & (values[i][np.asarray(box.coord) >= 0]
                            <= box.hi[np.asarray(box.coord) >= 0] + 1e-12)))
    return {
        "metric": metric,
        "temperature": search.temperature,
        "parameters": {p: float(values[i][j]) for j, p in enumerate(box.paths)},
        "box": {p: [float(box.lo[j]), float(box.hi[j])] if box.coord[j] >= 0 else "held"
                for j, p in enumerate(box.paths)},
        "exact": exact[i],
        "exact_metric": float(exact_values[i]),
        "surrogate_metric": float(best_f[i]),
        "surrogate_error": float(best_f[i] - exact_values[i]),
        "inside_box": inside,
        "found_failure": bool(exact[i]["status"] != "ok"),
        "mc_worst": float(np.max(mc_values)) if len(mc_values) else math.nan,
        "mc_failures": int(np.sum(mc_rows["status"] != "ok")),
        "mc_samples": int(len(mc_rows)),
        "starts": [{"start": k, "exact": float(exact_values[k]),
                    "surrogate": float(best_f[k])} for k in range(len(exact_values))],
        "iterations": int(len(trace)),
        "stopped_at_failure": bool(stop_at_failure and len(trace) < iterations
                                   and any(r["status"] != "ok" for r in exact)),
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
