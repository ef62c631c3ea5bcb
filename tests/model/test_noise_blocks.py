"""A run's noise in blocks (``noise_seeds``, docs/model.md §3d): block b of the run's steps draws
its turbulence, sensor and INS noise as a run with seed s_b draws it, what is drawn at t = 0 is
block 0's, and one key is today's run bit for bit.

Independent references: the run with one seed (``seed: s``) for every block that is s's, and the
counter-based draws of ``sensors.ins_noise`` for an INS block that straddles two noise blocks.
"""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

import marv_jax  # noqa: F401  (enables float64)
from marv_jax.engine import problem
from marv_jax.model import sensors, simulate
from marv_jax.scenario import config
from marv_jax.scenario.config.load import validate

ROOT = Path(__file__).resolve().parents[2]
MAIN = ROOT / "campaigns" / "paper_dispersion.yaml"
_DURATION_S = 2.0  # 1 000 steps of 2 ms: two blocks of 500
_BITWISE = 0.0  # the same key data and counters give the same numbers: exact
_START_S = 0.4  # a second block that begins at 0.4 s (200 steps), not at the half


def _scenario(**extra):
    """The main job's scenario (severe turbulence, tactical INS on the 500 Hz computer), 2 s."""
    c = config.load_campaign(MAIN, [f"sim.duration_s={_DURATION_S}",
                                    "sensors.ins.grade=tactical"])
    base = {k: v for k, v in config.resolved_dict(c).items() if k in config.Scenario.model_fields}
    return validate(config.Scenario, {**base, **extra}, "<test>")


@pytest.fixture(scope="module")
def flights():
    a, b = 11, 12
    out = {}
    for name, extra in {"a": {"seed": a}, "aa": {"seed": a, "noise_seeds": [a, a]},
                        "ab": {"seed": a, "noise_seeds": [a, b]},
                        "ab_starts": {"seed": a, "noise_seeds": [a, b],
                                      "noise_block_starts_s": [0.0, _START_S]}}.items():
        out[name] = problem.fly_scenario(_scenario(**extra), save_every=1)
    return out


def test_one_seed_in_every_block_is_that_seeds_run(flights):
    row_a, hist_a = flights["a"]
    row_aa, hist_aa = flights["aa"]
    assert pd.Series(row_a).equals(pd.Series(row_aa))  # NaN metrics compare equal here
    np.testing.assert_array_equal(hist_a.to_numpy(), hist_aa.to_numpy())


@pytest.mark.parametrize("which, boundary", [("ab", _DURATION_S / 2), ("ab_starts", _START_S)])
def test_block_zero_is_the_first_seeds_run_until_the_second_block(flights, which, boundary):
    """Equal blocks (the second from the half), or the second from ``noise_block_starts_s``."""
    _, hist_a = flights["a"]
    _, hist_ab = flights[which]
    t = hist_a["t_s"].to_numpy()
    # the turbulence's noise of the tick that begins at the boundary is block 1's; the state at
    # a step depends on the noise of the steps before it only
    before = t <= boundary + 1e-9
    cols = [c for c in hist_a.columns if hist_a[c].dtype.kind == "f"]
    np.testing.assert_allclose(hist_ab.loc[before, cols].to_numpy(),
                               hist_a.loc[before, cols].to_numpy(), rtol=_BITWISE, atol=0)
    soon = (t > boundary + 0.01) & (t < boundary + 0.05)  # within 50 ms of the boundary
    assert not np.allclose(hist_ab.loc[soon, "turb_v_mps"], hist_a.loc[soon, "turb_v_mps"])


def test_an_ins_block_straddling_two_noise_blocks_draws_each_tick_from_its_own_seed():
    p = config.to_params(_scenario(seed=11, noise_seeds=[11, 12, 13]))
    ka, kb = config.sample_key_data(11, 0), config.sample_key_data(12, 0)
    steps_per_tick = int(round(p.sensors.tick_s / p.dt_s))
    first_b1 = -(-p.n_steps // 3)  # the first step of block 1: ⌈n/3⌉
    tick0 = first_b1 // steps_per_tick - 5  # five ticks of block 0, then block 1's
    block = np.asarray(simulate.ins_noise_block(p, jnp.uint32(tick0), jnp.float64))
    for j in range(sensors.INS_NOISE_BLOCK):
        k = tick0 + j
        key = ka if k * steps_per_tick * 3 // p.n_steps == 0 else kb
        np.testing.assert_array_equal(block[j], sensors.ins_noise(key, jnp.uint32(k), jnp.float64))
    assert not np.array_equal(block[4], sensors.ins_noise(kb, jnp.uint32(tick0 + 4), jnp.float64))
    assert not np.array_equal(block[5], sensors.ins_noise(ka, jnp.uint32(tick0 + 5), jnp.float64))


def test_noise_seeds_are_validated_and_refused_in_a_campaign():
    with pytest.raises(config.ConfigError, match="noise_seeds"):
        _scenario(noise_seeds=[-1])
    with pytest.raises(config.ConfigError, match="noise_seeds"):
        _scenario(noise_seeds=[])
    with pytest.raises(config.ConfigError, match="noise_seeds"):
        config.load_campaign(MAIN, ["noise_seeds=[1, 2]"])
    for starts, why in (([0.0], "1 starts for 2"), ([0.0, 0.0], "increase"),
                        ([0.1, 0.4], "begin at 0"), ([0.0, 0.401], "whole number"),
                        ([0.0, 2.0], "inside the run")):
        with pytest.raises(config.ConfigError, match=why):
            _scenario(noise_seeds=[1, 2], noise_block_starts_s=starts)
    with pytest.raises(config.ConfigError, match="needs noise_seeds"):
        _scenario(noise_block_starts_s=[0.0])
