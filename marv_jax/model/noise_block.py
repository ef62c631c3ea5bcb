"""Counter-based white noise drawn a block of ticks at a time (docs/model.md §3d, §7a, §7d).

Every white noise of a run (the turbulence's, the sensors', the INS's) is counter based: tick k
of its grid draws ``draw(key_data, k, dtype)`` (a ``fold_in`` of k into the effect's stream, then
the normals). XLA:CPU lowers each such draw to two rolled threefry loops (a ``while`` of five
iterations, ≈ 16 thunks each), which cost about as much as a sensor model's arithmetic in a
step. So the scan draws the ticks of ``BLOCK`` consecutive steps in one batched draw (the same
counters, so bit for bit the draws one at a time), at the step where the block begins — a
``lax.cond`` on the step index, the same in every lane, so a batch skips the draw in between
(under ``vmap`` a draw in ``jnp.where``, or a ``cond`` on a batched predicate, would run every
step) — and holds the block in the carry; each step reads its tick's row.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

BLOCK = 64  # steps (or ticks) of noise drawn together


def draw(draw_tick, key_data, first_tick, n: int, dtype):
    """(n, …) noise of ticks first_tick … first_tick + n − 1 in one batched draw: row j is
    ``draw_tick(key_data, first_tick + j, dtype)``, bit for bit (counter based). ``n``
    static."""
    ticks = jnp.asarray(first_tick, jnp.uint32) + jnp.arange(n, dtype=jnp.uint32)
    return jax.vmap(lambda k: draw_tick(key_data, k, dtype))(ticks)


def initial(draw_tick, key_data, dtype):
    """The first block, (BLOCK, …): ticks 0 … BLOCK − 1 (what :func:`held` reads until its first
    redraw)."""
    return draw(draw_tick, key_data, 0, BLOCK, dtype)


def held(draw_tick, key_data, block, step, steps_per_tick):
    """(the noise of the tick holding step boundary ``step``, the block it is read from):
    ``draw_tick`` of tick k = ⌊step / steps_per_tick⌋, read from ``block`` (n, …), which is
    redrawn at the steps where a new block begins (and held in between).

    ``steps_per_tick`` static (a Python int: the tick a whole number of steps): the block holds
    ticks n⌊k/n⌋ … n⌊k/n⌋ + n − 1, redrawn every n·steps_per_tick steps. Traced (an int32 that
    may differ between lanes: a dispersed flight-computer rate): the block holds the ticks of
    the n steps from s₀ = n⌊step/n⌋, i.e. ticks ⌊s₀/steps_per_tick⌋ onwards, redrawn every n
    steps — the predicate then depends on the step only, never on the lane. ``step`` int32,
    the same in every lane."""
    n = block.shape[0]
    step = jnp.asarray(step, jnp.int32)
    if isinstance(steps_per_tick, int):
        spt = max(1, steps_per_tick)
        tick = step // spt
        redraw = step % (spt * n) == 0
        first = tick - tick % n
    else:
        spt = jnp.maximum(jnp.asarray(steps_per_tick, jnp.int32), 1)
        tick = step // spt
        redraw = step % n == 0
        first = (step - step % n) // spt
    block = jax.lax.cond(redraw, lambda: draw(draw_tick, key_data, first, n, block.dtype),
                         lambda: block)
    return jax.lax.dynamic_index_in_dim(block, tick - first, keepdims=False), block


__all__ = ["BLOCK", "draw", "initial", "held"]
