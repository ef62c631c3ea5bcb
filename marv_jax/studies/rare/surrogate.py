"""The smooth surrogate for FORM: ``worst_case``'s differentiable peak mass offset (soft-max
through the scan, soft clips) as a function of a campaign's standard-normal coordinates, its
gradient by ``jax.grad``. The design point it gives is a property of the surrogate with the
turbulence held at one noise seed.
"""

from __future__ import annotations

import dataclasses

import numpy as np
from scipy import special

from marv_jax.scenario.config import ConfigError
from marv_jax.studies.rare.campaign import CampaignProblem, noise_keys

FORM_SURROGATE = "peak_mass_offset_m"


class CampaignSurrogate:
    """s(u): the smooth surrogate of ``worst_case`` (soft-max through the scan, soft clips) of
    the peak mass offset |r| (m) over the whole flight, as a function of the coordinates u (the
    air's among them, where the problem has them), the rest of the air (the turbulence) held at
    the noise seed ``noise_seed``; ``value_and_grad(u (d,))`` by ``jax.grad``.
    ``choice`` coordinates are held at the values of ``u_hold`` (their gradient is 0)."""

    def __init__(self, problem: CampaignProblem, noise_seed: int, u_hold: np.ndarray,
                 temperature: float = 1e-4):
        import jax
        import jax.numpy as jnp
        import jax.scipy.special as jsp

        from marv_jax.model.types import Draws
        from marv_jax.studies import worst_case

        self.problem = problem
        plant = problem.plant
        if plant.nominal.env.sampled:
            raise ConfigError(f"{problem.campaign.name}: key 'controller.rate_hz': the gradient "
                              "search runs the continuous law only")
        held_vals = problem.values(np.asarray(u_hold)[None])
        smooth = worst_case.smooth_params(plant.nominal)
        key = noise_keys([noise_seed])[0] if plant.random else None
        eps = 2.0**-53
        col = {d.index: j for j, d in enumerate(problem.coords)}

        def mapped(entry, uj, nominal, held):
            dist = entry.dist
            phi = jnp.clip(jsp.ndtr(uj), eps, 1 - eps)
            if dist == "uniform":
                return entry.low + phi * (entry.high - entry.low)
            if dist == "normal":
                if entry.std == 0.0:
                    return jnp.asarray(entry.mean)
                if entry.truncate is None:
                    return entry.mean + entry.std * uj
                if isinstance(entry.truncate, tuple):
                    lo, hi = ((t - entry.mean) / entry.std for t in entry.truncate)
                else:
                    lo, hi = -entry.truncate, entry.truncate
                pa, pb = float(special.ndtr(lo)), float(special.ndtr(hi))
                return entry.mean + entry.std * jnp.clip(jsp.ndtri(pa + phi * (pb - pa)), lo, hi)
            if dist == "relative":
                if entry.shape == "uniform":
                    s = 2.0 * phi - 1.0
                else:
                    pa, pb = float(special.ndtr(-3.0)), float(special.ndtr(3.0))
                    s = jnp.clip(jsp.ndtri(pa + phi * (pb - pa)), -3.0, 3.0) / 3.0
                return nominal * (1.0 + s * (entry.pct / 100.0))
            return jnp.asarray(held)  # choice: held

        def surrogate(u):
            leaves = []
            for d in problem.dims:
                for path, nominal in zip(d.paths, d.nominal, strict=True):
                    held = float(held_vals[path][0])
                    v = (mapped(d.entry, u[col[d.index]], nominal, held)
                         if d.index in col else jnp.asarray(held))
                    leaves.append((path, v))
            by_path = dict(leaves)
            out = [by_path[p] / f for p, (_, f) in zip(plant.paths, plant.attrs, strict=True)]
            if key is not None:
                out.append(jnp.asarray(key))
            p = plant.params(out, smooth)
            if problem.air:  # the profiles from the air's coordinates (differentiable)
                a, nw, nd = len(problem.coords), problem.n_wind, problem.n_density
                z = Draws(jnp.stack([u[a:a + nw], u[a + nw:a + 2 * nw]], -1),
                          u[a + 2 * nw:a + 2 * nw + nd], normals=True)
                p = dataclasses.replace(p, draws=z)
            return worst_case.surrogate_run(p, FORM_SURROGATE, temperature,
                                             problem.campaign.sim.n_steps > 5000)

        self._vg = jax.jit(jax.value_and_grad(surrogate))

    def value_and_grad(self, u):
        import jax

        v, g = jax.device_get(self._vg(np.asarray(u, dtype=np.float64)))
        return float(v), np.asarray(g)
