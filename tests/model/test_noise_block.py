"""The noises drawn a block at a time (model/noise_block.py; docs/model.md §3d, §7a, §7d): each
step's row is the tick's own counter-based draw, bit for bit, across block boundaries, for a
static tick of one or more steps and for a traced one that differs between lanes (a dispersed
flight-computer rate), and the block is drawn under a ``cond`` that a batch does not turn into
a per-step ``select``."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax.model import noise_block, sensors, wind

_KEY = np.asarray(jax.random.key_data(jax.random.key(7)))  # one sample's key data


def _own(draw_tick, key_data, ticks):
    return np.stack([np.asarray(draw_tick(key_data, int(k), jnp.float64)) for k in ticks])


@pytest.mark.parametrize("draw_tick", [wind.turbulence_noise, sensors.noise, sensors.ins_noise])
@pytest.mark.parametrize("spt", [1, 2, 3])
def test_static_tick_reads_each_ticks_own_draw(draw_tick, spt):
    """A static tick of ``spt`` steps over 2.5 blocks: row of step i = draw_tick(⌊i/spt⌋)."""
    n_steps = int(2.5 * noise_block.BLOCK * spt)

    @jax.jit
    def rows(block):
        def step(block, i):
            noise, block = noise_block.held(draw_tick, _KEY, block, i, spt)
            return block, noise
        return jax.lax.scan(step, block, jnp.arange(1, n_steps + 1))[1]

    block0 = noise_block.initial(draw_tick, _KEY, jnp.float64)
    assert np.array_equal(np.asarray(block0[0]), _own(draw_tick, _KEY, [0])[0])
    got = np.asarray(rows(block0))
    assert np.array_equal(got, _own(draw_tick, _KEY, np.arange(1, n_steps + 1) // spt))


def test_traced_tick_per_lane_reads_each_ticks_own_draw_and_keeps_the_cond():
    """Lanes with their own (traced) steps per frame, 1, 2 and 5, from step 0 on (the flight
    computer's first frame at t = 0): each lane reads its own frame's draw; the redraw stays a
    ``cond`` under ``vmap`` (its predicate is the step's, not the lane's)."""
    n_steps = int(2.5 * noise_block.BLOCK)
    keys = np.stack([_KEY, np.asarray(jax.random.key_data(jax.random.key(8))), _KEY])
    spts = jnp.array([1, 2, 5], jnp.int32)

    def lane(key_data, spt):
        def step(block, i):
            noise, block = noise_block.held(sensors.noise, key_data, block, i, spt)
            return block, noise
        block0 = noise_block.initial(sensors.noise, key_data, jnp.float64)
        return jax.lax.scan(step, block0, jnp.arange(0, n_steps))[1]

    batched = jax.vmap(lane)
    got = np.asarray(jax.jit(batched)(keys, spts))
    for j, spt in enumerate([1, 2, 5]):
        want = _own(sensors.noise, keys[j], np.arange(0, n_steps) // spt)
        assert np.array_equal(got[j], want), f"lane {j} (spt {spt})"
    jaxpr = str(jax.make_jaxpr(batched)(keys, spts))
    assert "cond[" in jaxpr, "the block's redraw became a per-step select under vmap"
