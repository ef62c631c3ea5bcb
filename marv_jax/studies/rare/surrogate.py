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
        from marv_jax.studies import worst_case

        self.problem = problem
        plant = problem.plant
        if plant.nominal.env.sampled:
            raise ConfigError(f"{problem.campaign.name}: key 'controller.rate_hz': the gradient "
                              "search runs the continuous law only")
        self.u_hold = np.asarray(u_hold, dtype=np.float64)
        self.held = np.array([d.entry.dist == "choice" for d in problem.coords], dtype=bool)
        self.column = {path: j for j, path in enumerate(plant.paths)}
        self.temperature = float(temperature)
        self.remat = problem.campaign.sim.n_steps > 5000
        # the nominal and the noise key are arguments of the program, not constants in it:
        # the program is a function of the campaign's structure only (and so can be stored)
        self.smooth_nominal = worst_case.smooth_params(plant.nominal)
        self.key = noise_keys([noise_seed])[0] if plant.random else None
        self._program = None  # (compiled, output treedef), on the first call
        self.compile_state = "none"  # 'hit', 'miss', 'off' or 'fallback: …' (cache.stored_program)

    def gradient(self, xz, jac, key, nominal):
        """(s, ∂s/∂u (d,)) at the surrogate's input ``xz`` (paths + air,: the path values in
        YAML units and the air's ε) and ∂(x, ε)/∂u ``jac`` (d, paths + air), for the noise key
        data ``key`` (None without random air) and the smooth ``nominal`` Params (traced)."""
        import jax.numpy as jnp

        from marv_jax.model.types import Draws
        from marv_jax.studies import worst_case

        problem, plant = self.problem, self.problem.plant
        n_x, tau, remat = len(plant.paths), self.temperature, self.remat

        def surrogate(xz):
            leaves = plant.leaves_jnp(xz[:n_x])
            if key is not None:
                leaves.append(key)
            p = plant.params(leaves, nominal)
            if problem.air:  # the profiles from the air's coordinates (differentiable)
                z, nw, nd = xz[n_x:], problem.n_wind, problem.n_density
                draws = Draws(jnp.stack([z[:nw], z[nw:2 * nw]], -1), z[2 * nw:2 * nw + nd],
                              normals=True)
                p = dataclasses.replace(p, draws=draws)
            return worst_case.surrogate_run(p, FORM_SURROGATE, tau, remat)

        return worst_case.chain_rule(surrogate)(xz, jac)

    def export_key(self) -> str:
        """The key of the program (``cache.export_key``): the surrogate, τ, remat, the input's
        and the coordinates' sizes, the air's split, the smooth nominal's structure (tree with
        its static fields, leaf shapes and dtypes), the paths, the key's shape, JAX's flags,
        and the code the trace reaches as it is in memory."""
        import jax

        from marv_jax.engine import cache, kernel
        from marv_jax.studies import worst_case

        prob = self.problem
        leaves, treedef = jax.tree_util.tree_flatten(self.smooth_nominal)
        description = ("form_surrogate", FORM_SURROGATE, repr(self.temperature), self.remat,
                       prob.dim, len(self.column), bool(prob.air), int(prob.n_wind),
                       int(prob.n_density), repr(treedef),
                       tuple((np.shape(v), str(np.asarray(v).dtype)) for v in leaves),
                       tuple(self.column), None if self.key is None else np.shape(self.key),
                       *cache.trace_flags())
        code = cache.code_hash(CampaignSurrogate, worst_case.surrogate_run,
                               worst_case.chain_rule, *kernel.plugin_code_roots(prob.plant))
        return cache.export_key(description, code)

    def program(self):
        """The compiled ``f(xz, jac, [key,] *nominal_leaves)`` → (s, ∂s/∂u): once per object,
        through the persistent cache (``cache.stored_program``: loaded without a trace when an
        earlier run of a campaign of the same structure stored it)."""
        if self._program is not None:
            return self._program
        import jax

        from marv_jax.engine import cache

        leaves, ptree = jax.tree_util.tree_flatten(self.smooth_nominal)
        n_in = len(self.column) + self.problem.dim - len(self.problem.coords)
        spec = [jax.ShapeDtypeStruct((n_in,), np.float64),
                jax.ShapeDtypeStruct((self.problem.dim, n_in), np.float64)]
        if self.key is not None:
            spec.append(jax.ShapeDtypeStruct(np.shape(self.key), np.asarray(self.key).dtype))
        abstract = (*spec, *(jax.ShapeDtypeStruct(np.shape(v), np.asarray(v).dtype)
                             for v in leaves))
        n_key = 0 if self.key is None else 1  # the key, where there is one, then the nominal

        def flat(xz, jac, *rest):
            key = rest[0] if n_key else None
            return self.gradient(xz, jac, key, jax.tree_util.tree_unflatten(ptree, rest[n_key:]))

        compiled, out_tree, self.compile_state = cache.stored_program(self.export_key, flat,
                                                                      abstract)
        self._program = compiled, out_tree
        return self._program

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
        compiled, out_tree = self.program()
        args = [xz, jac] + ([] if self.key is None else [np.asarray(self.key)])
        out = compiled(*args, *jax.tree_util.tree_leaves(self.smooth_nominal))
        v, g = jax.tree_util.tree_unflatten(out_tree, jax.device_get(list(out)))
        return float(v), np.asarray(g)
