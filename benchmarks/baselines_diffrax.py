"""Baseline 4: diffrax ``diffeqsolve`` with a constant 1 ms step and the classical RK4 tableau,
vmapped over samples, on the engine's own vector field ``simulate.vector_field``.

diffrax 0.7 has no classical RK4 (it has Euler, Heun, Midpoint, Ralston, Bosh3, Tsit5, Dopri5,
Dopri8, …), so ``RK4`` below defines it from its Butcher tableau as an ``AbstractERK`` — the
same method as ``marv_jax.numerics.integrate``. The discrete carry of the engine (latched command
time,
status, running metrics) has no place in an ODE solve: it is held at its initial value, so the
comparison uses a *time*-triggered command (``command.trigger = time``, ``time_s`` = 0.50025 s,
between RK4 stage times) and compares the continuous state only; ``post_step``'s latch, failure
checks and metrics are not computed (diffrax does less work per step than the engine).
"""

from __future__ import annotations

import functools
import time
from typing import ClassVar

import diffrax
import jax
import numpy as np

from marv_jax.model import simulate

TIME_TRIGGER = ("command.trigger=time", "command.time_s=0.50025")


class RK4(diffrax.AbstractERK):
    """Classical 4th-order Runge–Kutta (c = 0, ½, ½, 1; b = ⅙, ⅓, ⅓, ⅙); the error weights
    (b − midpoint's) are never used with a constant step."""

    tableau: ClassVar[diffrax.ButcherTableau] = diffrax.ButcherTableau(
        c=np.array([0.5, 0.5, 1.0]),
        b_sol=np.array([1 / 6, 1 / 3, 1 / 3, 1 / 6]),
        b_error=np.array([1 / 6, 1 / 3 - 1.0, 1 / 3, 1 / 6]),
        a_lower=(np.array([0.5]), np.array([0.0, 0.5]), np.array([0.0, 0.0, 1.0])),
    )
    interpolation_cls: ClassVar = diffrax.ThirdOrderHermitePolynomialInterpolation.from_k

    def order(self, terms):
        del terms
        return 4


def solve_one(p, dtype):
    """Final continuous state of one sample (State pytree)."""
    x0 = simulate.initial_state(p, dtype)
    d0 = simulate.initial_discrete(p, dtype)
    term = diffrax.ODETerm(lambda t, y, args: simulate.vector_field(p, y, t, d0)[0])
    n, dt = p.n_steps, p.dt_s
    sol = diffrax.diffeqsolve(term, RK4(), t0=0.0, t1=n * dt, dt0=dt, y0=x0,
                              saveat=diffrax.SaveAt(t1=True),
                              stepsize_controller=diffrax.ConstantStepSize(), max_steps=n + 8)
    return jax.tree_util.tree_map(lambda a: a[-1], sol.ys)


def kernel(pl, batch: int):
    """AOT-compiled jit(vmap(solve_one)) → (compiled, compile_s)."""
    fn = jax.jit(jax.vmap(functools.partial(solve_one, dtype=pl.dtype), in_axes=(pl.in_axes,)))
    abstract = jax.tree_util.tree_map(
        lambda ax, leaf: jax.ShapeDtypeStruct((batch,) if ax == 0 else np.shape(leaf),
                                              np.asarray(leaf).dtype),
        pl.in_axes, pl.nominal, is_leaf=lambda x: x is None)
    t0 = time.perf_counter()
    compiled = fn.lower(abstract).compile()
    return compiled, time.perf_counter() - t0


def flat(states) -> np.ndarray:
    """Batched State → (n, 20) in State ravel order."""
    leaves = jax.tree_util.tree_leaves(jax.device_get(states))
    n = leaves[0].shape[0]
    return np.concatenate([np.asarray(a).reshape(n, -1) for a in leaves], axis=1)
