"""Fixed-step classical RK4 over ``lax.scan``, generic over pytrees (written once).

A vector field has the signature ``f(p, x, t, c) -> (dx, out)``: parameters first, then the
continuous state ``x`` (any pytree), the time, and a discrete carry ``c`` that is held constant
during a step (latched command time, status, running metrics). ``out`` is whatever the field
computes on the way (signals): RK4 returns the ``out`` of its first stage, i.e. the signals at
the start of the step, for free.

After each step a ``post(p, x, x_next, out, c, t) -> (x_next, c)`` function applies discrete
updates (latches, failure status, running reductions). The scan returns reduced outputs only,
unless a decimated history is asked for.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
from jax import lax


def _axpy(x, k, h):
    return jax.tree_util.tree_map(lambda xi, ki: xi + h * ki, x, k)


def rk4_step(f: Callable, p: Any, x: Any, t, dt, c: Any = None):
    """One classical Runge–Kutta 4 step of ``f`` from (x, t) to t + dt.

    Returns (x_next, out) with ``out`` the signals of the first stage (at t, x).
    """
    k1, out = f(p, x, t, c)
    k2, _ = f(p, _axpy(x, k1, 0.5 * dt), t + 0.5 * dt, c)
    k3, _ = f(p, _axpy(x, k2, 0.5 * dt), t + 0.5 * dt, c)
    k4, _ = f(p, _axpy(x, k3, dt), t + dt, c)
    x_next = jax.tree_util.tree_map(
        lambda xi, a, b, d, e: xi + (dt / 6.0) * (a + 2.0 * b + 2.0 * d + e), x, k1, k2, k3, k4)
    return x_next, out


def integrate(f: Callable, post: Callable | None, p: Any, x0: Any, c0: Any, *, dt: float,
              n_steps: int, save_every: int = 0, unroll: int = 1):
    """Integrate ``n_steps`` fixed RK4 steps of size ``dt`` from t = 0.

    ``n_steps``, ``dt``, ``save_every`` and ``unroll`` are static. Time is ``i·dt`` from the step
    index (no accumulated rounding). With ``save_every = k > 0`` the history holds ``(x, out)``
    at t = 0, k dt, 2k dt, … plus the final state; otherwise it is None.

    Returns (x_final, c_final, out_final, history), ``out_final`` the signals at the end.
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(x0))
    dt_arr = jnp.asarray(dt, dtype)

    def step(carry, i):
        x, c = carry
        t = i.astype(dtype) * dt_arr
        x_next, out = rk4_step(f, p, x, t, dt_arr, c)
        if post is not None:
            x_next, c = post(p, x, x_next, out, c, t)
        return (x_next, c), (x, out)

    def quiet(carry, i):
        return step(carry, i)[0], None

    carry = (x0, c0)
    history = None
    if save_every > 0:
        n_blocks = n_steps // save_every

        def block(carry, j):
            carry, saved = step(carry, j * save_every)
            if save_every > 1:
                idx = j * save_every + jnp.arange(1, save_every)
                carry, _ = lax.scan(quiet, carry, idx, unroll=unroll)
            return carry, saved

        carry, history = lax.scan(block, carry, jnp.arange(n_blocks))
        tail = jnp.arange(n_blocks * save_every, n_steps)
    else:
        tail = jnp.arange(n_steps)
    if tail.shape[0] > 0:
        carry, _ = lax.scan(quiet, carry, tail, unroll=unroll)
    x_final, c_final = carry
    t_final = jnp.asarray(n_steps, dtype) * dt_arr
    _, out_final = f(p, x_final, t_final, c_final)
    if history is not None:
        history = jax.tree_util.tree_map(
            lambda h, last: jnp.concatenate([h, last[None]], axis=0), history, (x_final, out_final))
    return x_final, c_final, out_final, history
