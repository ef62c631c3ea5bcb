"""The one scenario every implementation runs (issue 6), as a campaign of marv_jax.engine.campaign.

``campaigns/paper_nominal.yaml`` closed loop — TLC, servo with limits, 40°/s ramp to 40° through
the ω_c = 5 rad/s prefilter, triggered when q rises through 200 kPa — with two overrides so that
a run is short but holds the whole manoeuvre:

* ``initial.alt_m = 36000``: the run starts trimmed at 36 km (the nominal trajectory passes
  36 km at t ≈ 11.6 s), so the 200 kPa trigger fires at t ≈ 0.03–1.3 s (it depends on the
  sampled density factor) instead of t ≈ 12.4 s;
* ``sim.duration_s = 3.0`` (3000 RK4 steps of 1 ms): trigger, the 1 s ramp and the settling
  (≈ 1.8 s after the trigger) fit in it. Timings at large N use the first ``steps`` steps of
  this same run (``sim.duration_s = steps · dt``; the per-step cost of the vectorised codes does
  not depend on the phase of the flight, see RESULTS.md).

Dispersed per sample with the campaign's own ``mc`` sampler (seed 6; sample i depends on
(seed, i) only, so the first n samples are the same for every n and every implementation):
``aero.cy_alpha`` ±30 % (the paper's aero dispersion), ``atmosphere.density_factor`` ±10 %,
``wind.scale`` U(0, 1) (calm to the Table 1 envelope), ``wind.azimuth_deg`` U(0, 360). The
controller keeps the nominal model (docs/model.md §7).
"""

from __future__ import annotations

from pathlib import Path

import jax
import numpy as np

import marv_jax  # noqa: F401  (float64 on)
from marv_jax.engine import kernel
from marv_jax.engine.problem import Problem
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[1]
SCENARIO_YAML = ROOT / "campaigns" / "paper_nominal.yaml"
# trim_to ground: the baselines implement the start trimmed to the inertial velocity (they
# predate docs/model.md §3a); the throughput they measure does not depend on it.
OVERRIDES = ("initial.alt_m=36000", "sim.duration_s=3.0", "initial.trim_to=ground")
FULL_STEPS = 3000
DT = 1e-3
SEED = 6
MAX_SAMPLES = 1_000_000
DISPERSIONS = [
    {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
    {"path": "atmosphere.density_factor", "dist": "relative", "pct": 10},
    {"path": "wind.scale", "dist": "uniform", "low": 0.0, "high": 1.0},
    {"path": "wind.azimuth_deg", "dist": "uniform", "low": 0.0, "high": 360.0},
]


def campaign_config(*, precision: str = "float64", steps: int = FULL_STEPS,
                    chunk_size: int = 256, samples: int = MAX_SAMPLES, extra=()):
    """The benchmark campaign: paper_nominal + OVERRIDES + ``extra``, ``steps`` RK4 steps."""
    data, _ = config.read_yaml(SCENARIO_YAML)
    sets = list(OVERRIDES) + [f"sim.duration_s={steps * DT!r}"] + list(extra)
    data = config.apply_overrides(data, sets)
    data.update(name="benchmark_throughput", description="issue 6 benchmark", seed=SEED,
                samples=samples, sampler="mc", chunk_size=chunk_size, precision=precision,
                dispersions=DISPERSIONS)
    c = config.campaign_from_dict(data, "benchmarks/scenario.py")
    assert c.sim.n_steps == steps, (c.sim.n_steps, steps)
    return c


def plant(**kw) -> Problem:
    return Problem(campaign_config(**kw))


def host_params(pl: Problem, n: int, start: int = 0):
    """Params of samples start … start+n−1 with NumPy leaves (for the baselines and checks)."""
    ids = np.arange(start, start + n, dtype=np.int64)
    return pl.params(pl.leaves(pl.sampler.values(ids)))


def values(pl: Problem, n: int, start: int = 0):
    return pl.sampler.values(np.arange(start, start + n, dtype=np.int64))


def engine_final(pl: Problem, n: int):
    """The engine on the first ``n`` samples, as ``marv run`` computes them (the campaign's
    batched ``simulate.run``, with a one-block history to read the final state) →
    (final state (n, 20) in State ravel order, final t_cmd (n,), metrics, status)."""
    from jax.flatten_util import ravel_pytree

    pb = host_params(pl, n)
    steps = pl.nominal.n_steps
    fn = jax.jit(lambda p: kernel.batched_run(p, pl.in_axes, steps, pl.dtype))
    metrics, status, (states, _signals) = jax.device_get(fn(pb))
    last = jax.tree_util.tree_map(lambda a: a[:, -1], states)
    flat = np.stack([np.asarray(ravel_pytree(jax.tree_util.tree_map(lambda a, i=i: a[i], last))[0])
                     for i in range(n)])
    return flat, metrics, status


def sweep_kernel(pl: Problem, batch: int, devices=None):
    """The compiled campaign kernel (``marv run``'s) for this plant and batch, on every local
    device by default (as ``marv run``)."""
    devs = list(devices) if devices is not None else kernel.select_devices()
    return kernel.get_kernel(pl, kernel.kernel_batch(batch, len(devs)), devs)


def sweep(pl: Problem, kern, n: int, chunk: int):
    """``marv run``'s sweep of ``n`` samples in chunks (chunk k+1 dispatched before chunk k is
    fetched), no files → (metrics dict of arrays (n,), status (n,))."""
    starts = list(range(0, n, chunk))

    def dispatch(start):
        ids = np.arange(start, min(start + chunk, n), dtype=np.int64)
        padded = np.concatenate([ids, np.full(kern.batch - len(ids), ids[-1], dtype=np.int64)])
        leaves = pl.leaves(pl.sampler.values(padded))
        return len(ids), kern.compiled(kern.put(pl, leaves))

    outs = []
    in_flight = dispatch(starts[0])
    for s in starts[1:] + [None]:
        nxt = dispatch(s) if s is not None else None
        k, out = in_flight
        metrics, status = jax.device_get(out)
        outs.append((k, metrics, status))
        in_flight = nxt
    metrics = {m: np.concatenate([np.asarray(o[1][m])[:o[0]] for o in outs]) for m in outs[0][1]}
    status = np.concatenate([np.asarray(o[2])[:o[0]] for o in outs])
    return metrics, status
