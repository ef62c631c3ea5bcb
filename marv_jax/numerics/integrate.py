"""Fixed-step classical RK4 over ``lax.scan``, generic over pytrees (written once).

A vector field has the signature ``f(p, x, t, c) -> (dx, out)``: parameters first, then the
continuous state ``x`` (any pytree), the time, and a discrete carry ``c`` that is held constant
during a step (latched command time, status, running metrics). ``out`` is whatever the field
computes on the way (signals): RK4 returns the ``out`` of its first stage, i.e. the signals at
the start of the step, for free.

After each step a ``post(p, x, x_next, out, c, t) -> (x_next, c)`` function applies discrete
updates (latches, failure status, running reductions). The scan returns reduced outputs only,
unless a decimated history is asked for.

Compile time: the four RK4 stages are one ``lax.scan`` over the Butcher coefficients, so the
vector field is traced once per step body (``stage_unroll=4`` unrolls them for speed), and the
history path traces the step once too (blocks padded to whole multiples of ``save_every``).

Layout: inside the scans the state is a flat tuple of scalars (:func:`components`), reassembled
into the caller's pytree for each call of ``f`` and ``post``; the reassembly is only indexing
and stacking, which XLA folds away, so ``f`` is written on the natural (3,)-vector state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np
from jax import lax

from marv_jax.numerics import trig

_RK4_NODES = (0.0, 0.5, 0.5, 1.0)  # c_i = a_{i,i−1} of the classical tableau
_RK4_WEIGHTS = (1.0 / 6.0, 1.0 / 3.0, 1.0 / 3.0, 1.0 / 6.0)
EXIT_BLOCK = 250  # most steps between the early-exit tests of ``integrate(done=...)``
EXIT_BLOCK_MIN = 50  # fewest: below, the test's cost is not worth it and the full scan runs


def exit_block(n_steps: int) -> int:
    """Steps between the early-exit tests for a run of ``n_steps``: the largest divisor of
    ``n_steps`` that is at most :data:`EXIT_BLOCK` (so no block is padded), or 0 — no early
    exit, the full scan — when that divisor is below :data:`EXIT_BLOCK_MIN` (a prime step
    count, say) and ``n_steps`` itself is more than :data:`EXIT_BLOCK`."""
    if n_steps <= EXIT_BLOCK:
        return n_steps
    k = max(d for d in range(1, EXIT_BLOCK + 1) if n_steps % d == 0)
    return k if k >= EXIT_BLOCK_MIN else 0


def _axpy(x, k, h):
    return jax.tree_util.tree_map(lambda xi, ki: xi + h * ki, x, k)


def rk4_step(f: Callable, p: Any, x: Any, t, dt, c: Any = None, stage_unroll: int = 1,
             dense: Callable | None = None):
    """One classical Runge–Kutta 4 step of ``f`` from (x, t) to t + dt.

    Stage i evaluates k_i = f(x + c_i dt k_{i−1}, t + c_i dt); x_next = x + dt Σ b_i k_i.
    Returns (x_next, out) with ``out`` the signals of the first stage (at t, x); with ``dense``
    (a function of a derivative shaped like ``x``, selecting the parts wanted) (x_next, out,
    (dense(k_1), dense(k_4))): the first and last stages' derivatives, which with x and x_next
    make the step's dense output (:func:`hermite_extrema`). Only the selection leaves the
    stages' loop: k_4 is its final carry, k_1's selection its only stacked output.
    """
    dtype = jnp.result_type(dt)
    nodes = jnp.asarray(_RK4_NODES, dtype)
    weights = jnp.asarray(_RK4_WEIGHTS, dtype)

    def stage(carry, coef):
        k_prev, acc = carry
        node, weight = coef
        k, out = f(p, _axpy(x, k_prev, node * dt), t + node * dt, c)
        return (k, _axpy(acc, k, weight * dt)), out

    # k_prev of stage 1 is multiplied by c_1 = 0: x serves (not zeros) because it is batched like
    # the state under vmap, so JAX batches the stage body once instead of twice (its carry
    # fixpoint), which cut the campaign kernel's tracing time.
    if dense is None:
        (_, x_next), outs = lax.scan(stage, (x, x), (nodes, weights), unroll=stage_unroll)
        return x_next, jax.tree_util.tree_map(lambda o: o[0], outs)

    def stage_k(carry, coef):
        carry, out = stage(carry, coef)
        return carry, (out, dense(carry[0]))

    (k_last, x_next), (outs, ks) = lax.scan(stage_k, (x, x), (nodes, weights),
                                            unroll=stage_unroll)
    first = jax.tree_util.tree_map(lambda k: k[0], ks)
    return x_next, jax.tree_util.tree_map(lambda o: o[0], outs), (first, dense(k_last))


def hermite_extrema(y0, y1, f0, f1, h):
    """The least and the largest value over the step of the cubic Hermite interpolant through
    (0, y0) and (h, y1) with slopes f0 and f1 (scalars, y's unit; h in s): RK4's dense output
    of a state component when f0 = k_1 and f1 = k_4 (its continuous extension of order 3,
    b_1(θ) = θ − 3θ²/2 + 2θ³/3, b_2 = b_3 = θ² − 2θ³/3, b_4 = −θ²/2 + 2θ³/3, is exactly this
    interpolant; Hairer, Nørsett & Wanner, *Solving ODEs I*, §II.6).

    y(θ) = y0 + c₁θ + c₂θ² + c₃θ³ on θ ∈ [0, 1], c₁ = h f0, c₂ = 3Δ − h(2f0 + f1),
    c₃ = h(f0 + f1) − 2Δ, Δ = y1 − y0. Its extrema are at the ends or at the roots of
    y'(θ) = 3c₃θ² + 2c₂θ + c₁, taken in the cancellation-free form (q = −(c₂ + sgn(c₂)√D),
    θ = q/(3c₃) and c₁/q, D = c₂² − 3c₁c₃; c₃ = 0 gives −c₁/(2c₂) through the second). Each root
    is clipped to [0, 1] (a root outside, or none when D < 0, is replaced by a point inside),
    so the result is the interpolant's value at four points of the step: never beyond its true
    extrema, and equal to them. No branch: the products are materialised
    (``trig.materialize``) so that the sweep and the history programs round alike.
    """
    m = trig.materialize
    y0, y1, f0, f1 = (m(jnp.asarray(v)) for v in (y0, y1, f0, f1))
    dy = y1 - y0
    c1 = m(h * f0)
    c2 = 3.0 * dy - m(h * (2.0 * f0 + f1))
    c3 = m(h * (f0 + f1)) - 2.0 * dy
    disc = m(c2 * c2) - m(3.0 * c1 * c3)
    q = -(c2 + jnp.where(c2 >= 0, 1.0, -1.0) * jnp.sqrt(jnp.maximum(disc, 0.0)))
    th1 = jnp.where(c3 != 0, q / jnp.where(c3 != 0, 3.0 * c3, 1.0), 0.0)
    th2 = jnp.where(q != 0, c1 / jnp.where(q != 0, q, 1.0), 0.0)

    def at(theta):
        theta = jnp.clip(jnp.where(jnp.isfinite(theta), theta, 0.0), 0.0, 1.0)
        return y0 + m(theta * (c1 + m(theta * (c2 + m(theta * c3)))))

    v1, v2 = at(th1), at(th2)
    lo = jnp.minimum(jnp.minimum(y0, y1), jnp.minimum(v1, v2))
    hi = jnp.maximum(jnp.maximum(y0, y1), jnp.maximum(v1, v2))
    return lo, hi


def _batched_like(p: Any, tree: Any) -> Any:
    """``tree`` with the same values, made to depend on every leaf of ``p``.

    XLA folds ``where(c, a, a)`` to ``a``, so nothing is computed; but under ``vmap`` a scan
    whose initial carry is partly unbatched (constants such as zeros, ``alive = True``) is
    batched twice by JAX (its carry fixpoint). Tied to ``p``, the carry is batched from the
    start whichever parameter leaves are dispersed: this cut the campaign kernel's tracing.
    """
    same = functools.reduce(jnp.logical_and,
                            [jnp.all(leaf == leaf) for leaf in jax.tree_util.tree_leaves(p)],
                            jnp.asarray(True))
    return jax.tree_util.tree_map(lambda a: jnp.where(same, a, a), tree)


def history_times(n_steps: int, dt: float, save_every: int) -> np.ndarray:
    """Times of the samples that :func:`integrate` saves with ``save_every`` > 0, s."""
    n_blocks = math.ceil(n_steps / save_every)
    return np.concatenate([np.arange(n_blocks) * save_every * dt, [n_steps * dt]])


def components(x: Any) -> tuple:
    """The state ``x`` (any pytree) as a flat tuple of scalars, one per array element.

    The scans carry the state in this form: under ``vmap`` each component is then its own
    contiguous (B,) row, where a (3,) leaf would be a (B, 3) array whose every read and write in
    the vector field is strided (1.22–1.24× on the campaign kernel, benchmarks/RESULTS.md).
    Zero-size leaves are kept whole.
    """
    out = []
    for leaf in jax.tree_util.tree_leaves(x):
        flat = jnp.reshape(leaf, (-1,))
        out.extend([leaf] if flat.shape[0] == 0 else [flat[i] for i in range(flat.shape[0])])
    return tuple(out)


def assembler(x: Any) -> Callable[[tuple], Any]:
    """The inverse of :func:`components` for states shaped like ``x``; components may carry
    common leading axes (a history's time axis), which the leaves then carry too."""
    leaves, treedef = jax.tree_util.tree_flatten(x)
    shapes = [jnp.shape(leaf) for leaf in leaves]

    def assemble(comps: tuple) -> Any:
        out, i = [], 0
        for shape in shapes:
            n = math.prod(shape)
            if n == 0:
                out.append(comps[i])
                i += 1
                continue
            lead = jnp.shape(comps[i])
            out.append(jnp.reshape(jnp.stack(comps[i:i + n], axis=-1), lead + shape))
            i += n
        return jax.tree_util.tree_unflatten(treedef, out)
    return assemble


def integrate(f: Callable, post: Callable | None, p: Any, x0: Any, c0: Any, *, dt: float,
              n_steps: int, save_every: int = 0, unroll: int = 1, stage_unroll: int = 1,
              remat: bool = False, pre: Callable | None = None, done: Callable | None = None,
              done_axis: str | None = None, dense: Callable | None = None):
    """Integrate ``n_steps`` fixed RK4 steps of size ``dt`` from t = 0.

    ``n_steps``, ``dt``, ``save_every``, ``unroll`` and ``stage_unroll`` are static. Time is
    ``i·dt`` from the step index (no accumulated rounding). With ``save_every = k > 0`` the
    history holds ``(x, out)`` at the times of :func:`history_times`; otherwise it is None.

    ``remat`` (static) recomputes each step in the backward pass (``jax.checkpoint``) so that
    reverse-mode gradients through a long scan store one carry per step, not every intermediate.

    ``pre(p, x, c, t) -> (x, c)``, when given, runs at the start of every step, inside the scan
    (e.g. a discrete update at t = 0 that must be compiled as part of the loop body: code before
    the scan is fused with its surroundings, differently in the sweep and history programs).

    ``dense(k) -> selection``, when given: ``post`` is called with the keyword
    ``dense=(dense(k_1), dense(k_4))``, the selection from the step's first and last stage
    derivatives (``k`` shaped like the state; :func:`rk4_step`), for extrema taken over the
    step's dense output (:func:`hermite_extrema`) rather than at its ends.

    ``done(c) -> bool``, when given (and no history is asked for), ends the run early: the steps
    become a ``lax.while_loop`` over blocks of :func:`exit_block` steps that stops once ``done``
    holds. Under ``vmap`` name the mapped axis ``done_axis`` (``jax.vmap(..., axis_name=)``): the
    loop then stops once ``done`` holds for every lane, its test and block counter the same for
    all lanes, so each lane steps exactly as in the full scan until then and its results are
    bitwise the full scan's (docs/model.md §10a). Without ``done_axis`` under ``vmap`` the test
    is per lane (a batched while loop), which changes the step's compiled code and is not
    bitwise. Only valid when nothing reported changes after ``done`` (a terminal status freezes
    the state and the metrics, docs/model.md §10a); ``out_final`` is then evaluated on the state
    at the stop. A step count with no divisor in [EXIT_BLOCK_MIN, EXIT_BLOCK] runs the full
    scan.

    Returns (xs_final, c_final, out_final, history), ``out_final`` the signals at the end.
    """
    dtype = jnp.result_type(*jax.tree_util.tree_leaves(x0))
    dt_arr = jnp.asarray(dt, dtype)
    assemble = assembler(x0)

    def f_comp(p, xs, t, c):
        # Each derivative passes through trig.materialize (an exact divide), so that XLA
        # computes it once rather than copying its producers into every consumer fusion.
        dx, out = f(p, assemble(xs), t, c)
        return tuple(trig.materialize(v) for v in components(dx)), out

    def step(xs, c, i):
        t = i.astype(dtype) * dt_arr
        if pre is not None:
            x_pre, c = pre(p, assemble(xs), c, t)
            xs = components(x_pre)
        if dense is not None and post is not None:
            xs_next, out, ks = rk4_step(f_comp, p, xs, t, dt_arr, c, stage_unroll,
                                        dense=lambda k: dense(assemble(k)))
            x_next, c = post(p, assemble(xs), assemble(xs_next), out, c, t, dense=ks)
            xs_next = components(x_next)
        elif post is not None:
            xs_next, out = rk4_step(f_comp, p, xs, t, dt_arr, c, stage_unroll)
            x_next, c = post(p, assemble(xs), assemble(xs_next), out, c, t)
            xs_next = components(x_next)
        else:
            xs_next, out = rk4_step(f_comp, p, xs, t, dt_arr, c, stage_unroll)
        return xs_next, c, out

    xs0, c0 = _batched_like(p, (components(x0), c0))

    if remat:
        step = jax.checkpoint(step)
    history = None
    if save_every > 0:
        k = save_every
        template = jax.eval_shape(lambda: (xs0, f_comp(p, xs0, dt_arr * 0, c0)[1]))
        saved0 = _batched_like(p, jax.tree_util.tree_map(lambda s: jnp.zeros(s.shape, s.dtype),
                                                         template))

        def inner(carry, i):
            x, c, saved, j = carry
            idx = j * k + i
            x_next, c_next, out = step(x, c, idx)
            live = idx < n_steps  # the last block is padded to a whole multiple of k
            x_next, c_next = jax.tree_util.tree_map(
                lambda new, old: jnp.where(live, new, old), (x_next, c_next), (x, c))
            saved = jax.tree_util.tree_map(lambda new, old: jnp.where(i == 0, new, old),
                                           (x, out), saved)
            return (x_next, c_next, saved, j), None

        def block(carry, j):
            x, c = carry
            (x, c, saved, _), _ = lax.scan(inner, (x, c, saved0, j), jnp.arange(k),
                                           unroll=unroll)
            return (x, c), saved

        (xs_final, c_final), history = lax.scan(block, (xs0, c0),
                                                jnp.arange(math.ceil(n_steps / k)))
    elif done is not None and exit_block(n_steps) > 0:
        # Blocks of k steps (k divides n_steps: no padded block, so the step body is the full
        # scan's, unselected) in a while loop whose test is the same for every lane: with
        # ``done_axis`` the lanes' ``done`` are reduced over the vmapped axis (``lax.psum``),
        # so the block counter, and with it every step's time i·dt, stays one scalar for the
        # batch as in the full scan. A per-lane counter (a batched while loop's) made t a
        # per-lane vector, which XLA computes with differently: the knife-edge divergence test
        # t − t_beyond ≥ 0.25 s flipped by one step (docs/model.md §10a). Every lane steps
        # every block (a finished one is frozen by ``post``), as in the full scan.
        k = exit_block(n_steps)
        n_blocks = n_steps // k

        def all_done(c):
            d = jnp.asarray(done(c))
            if done_axis is None:
                return d
            return lax.psum(jnp.where(d, 0, 1).astype(jnp.int32), done_axis) == 0

        def inner(carry, i):
            x, c, _ = step(*carry, i)
            return (x, c), None

        def going(carry):
            j, _, c = carry
            return (j < n_blocks) & ~all_done(c)

        def advance(carry):
            j, x, c = carry
            (x, c), _ = lax.scan(inner, (x, c), j * k + jnp.arange(k), unroll=unroll)
            return j + 1, x, c

        _, xs_final, c_final = lax.while_loop(going, advance, (jnp.asarray(0), xs0, c0))
    else:
        def quiet(carry, i):
            x, c, _ = step(*carry, i)
            return (x, c), None

        (xs_final, c_final), _ = lax.scan(quiet, (xs0, c0), jnp.arange(n_steps), unroll=unroll)
    t_final = jnp.asarray(n_steps, dtype) * dt_arr
    _, out_final = f_comp(p, xs_final, t_final, c_final)
    if history is not None:
        states, outs = jax.tree_util.tree_map(
            lambda h, last: jnp.concatenate([h, last[None]], axis=0), history,
            (xs_final, out_final))
        history = (assemble(states), outs)
    return assemble(xs_final), c_final, out_final, history
