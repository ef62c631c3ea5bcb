"""The smooth surrogate for FORM: ``worst_case``'s differentiable peak mass offset (soft-max
through the scan, soft clips) as a function of a campaign's standard-normal coordinates, its
gradient by ``jax.grad``. The design point it gives is a property of the surrogate with the
turbulence held at one noise seed.
"""

from __future__ import annotations

import dataclasses
import math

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

    u maps to the path values as the exact runs map it (:meth:`CampaignProblem.values`: Φ, then
    the sampler's inverse CDFs), on the host; the gradient is ∂s/∂u = Σ_paths ∂s/∂x · dx/du with
    dx/du = the entry's ``inverse_cdf_slope``(Φ(u)) · φ(u) (0 where Φ(u) is clipped), contracted
    with ∂s/∂x inside the compiled function (``worst_case.chain_rule``); the air's ε enter the
    profiles as they are (dε/du = 1). ``choice`` coordinates are held at the values of
    ``u_hold`` (their gradient is 0)."""

    def __init__(self, problem: CampaignProblem, noise_seed: int, u_hold: np.ndarray,
                 temperature: float = 1e-4):
        import jax
        import jax.numpy as jnp

        from marv_jax.model.types import Draws
        from marv_jax.studies import worst_case

        self.problem = problem
        plant = problem.plant
        if plant.nominal.env.sampled:
            raise ConfigError(f"{problem.campaign.name}: key 'controller.rate_hz': the gradient "
                              "search runs the continuous law only")
        self.u_hold = np.asarray(u_hold, dtype=np.float64)
        self.held = np.array([d.entry.dist == "choice" for d in problem.coords], dtype=bool)
        self.column = {path: j for j, path in enumerate(plant.paths)}
        smooth = worst_case.smooth_params(plant.nominal)
        key = noise_keys([noise_seed])[0] if plant.random else None
        n_x, remat = len(plant.paths), problem.campaign.sim.n_steps > 5000

        def surrogate(xz):
            """The surrogate at the path values (YAML units) and the air's ε, ``xz`` (paths +
            air,)."""
            leaves = plant.leaves_jnp(xz[:n_x])
            if key is not None:
                leaves.append(jnp.asarray(key))
            p = plant.params(leaves, smooth)
            if problem.air:  # the profiles from the air's coordinates (differentiable)
                z, nw, nd = xz[n_x:], problem.n_wind, problem.n_density
                draws = Draws(jnp.stack([z[:nw], z[nw:2 * nw]], -1), z[2 * nw:2 * nw + nd],
                              normals=True)
                p = dataclasses.replace(p, draws=draws)
            return worst_case.surrogate_run(p, FORM_SURROGATE, temperature, remat)

        self._vg = jax.jit(worst_case.chain_rule(surrogate))

    def point(self, u) -> tuple[np.ndarray, np.ndarray]:
        """The surrogate's input at u (d,): the path values and the air's ε (paths + air,), and
        its Jacobian ∂(x, ε)/∂u (d, paths + air)."""

        prob = self.problem
        n_c, n_x = len(prob.coords), len(self.column)
        u = np.array(u, dtype=np.float64)
        u[:n_c] = np.where(self.held, self.u_hold[:n_c], u[:n_c])
        vals = prob.values(u[None])
        phi = prob.uniforms(u[None])[0]
        density = np.exp(-0.5 * u[:n_c] ** 2) / math.sqrt(2.0 * math.pi)  # dΦ/du
        clipped = (special.ndtr(u[:n_c]) != phi[[d.index for d in prob.coords]])
        density = np.where(self.held | clipped, 0.0, density)
        jac = np.zeros((len(u), n_x + len(u) - n_c))
        for j, d in enumerate(prob.coords):
            for path, nominal in zip(d.paths, d.nominal, strict=True):
                jac[j, self.column[path]] = density[j] * float(
                    d.entry.inverse_cdf_slope(phi[d.index], nominal))
        jac[n_c:, n_x:] = np.eye(len(u) - n_c)
        x = np.array([float(vals[path][0]) for path in self.column])
        return np.concatenate([x, u[n_c:]]), jac

    def value_and_grad(self, u):
        import jax

        xz, jac = self.point(u)
        v, g = jax.device_get(self._vg(xz, jac))
        return float(v), np.asarray(g)
