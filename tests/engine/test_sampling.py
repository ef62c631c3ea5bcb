"""``engine.sampling``: sample i's inputs as a function of (seed, i) only, the designs, the
groups and the inverse CDFs (the grid design: tests/engine/test_grid.py)."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from support import tiny

from marv_jax.engine import sampling
from marv_jax.scenario import config


def test_mc_sample_depends_only_on_seed_and_id():
    small = sampling.Sampler(config.campaign_from_dict(tiny(samples=10)))
    big = sampling.Sampler(config.campaign_from_dict(tiny(samples=5000)))
    a, b = small.values(np.arange(10)), big.values(np.arange(10))
    assert list(a) == list(b)
    for col in a:
        np.testing.assert_array_equal(a[col], b[col])
    # order and company do not matter
    ids = np.array([9, 3, 4000, 0, 7])
    shuffled = big.values(ids)
    alone = {i: big.values([i]) for i in ids}
    for col in shuffled:
        np.testing.assert_array_equal(shuffled[col], [alone[i][col][0] for i in ids])
    other = sampling.Sampler(config.campaign_from_dict(tiny(seed=12)))
    assert not np.array_equal(other.values(np.arange(10))["aero.cy_alpha"], a["aero.cy_alpha"])


def test_mc_uniforms_are_jax_random_per_sample_key():
    # The batched draw is u[i, d] = uniform(fold_in(fold_in(key(seed), i), d)), evaluated here one
    # (i, d) at a time, eagerly, with no batching at all: equal to the last bit.
    ids = np.array([0, 1, 17, 4095, 123456])
    got = sampling.mc_uniforms(6, ids, 3)
    key = jax.random.key(6)
    want = [[float(jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, int(i)), d),
                                      dtype=jnp.float64)) for d in range(3)] for i in ids]
    np.testing.assert_array_equal(got, np.array(want))


def test_adding_a_dispersion_keeps_the_other_draws():
    base = sampling.Sampler(config.campaign_from_dict(tiny()))
    more = tiny()
    more["dispersions"] = more["dispersions"] + [{"path": "vehicle.mass_kg", "dist": "relative",
                                                  "pct": 5}]
    extended = sampling.Sampler(config.campaign_from_dict(more))
    a, b = base.values(np.arange(50) % 24), extended.values(np.arange(50) % 24)
    for col in a:
        np.testing.assert_array_equal(a[col], b[col])


@pytest.mark.parametrize("kind", ["lhs", "sobol"])
def test_qmc_designs_are_per_campaign_and_chunk_independent(kind):
    c = config.campaign_from_dict(tiny(sampler=kind, samples=64))
    s = sampling.Sampler(c)
    full = s.values(np.arange(64))
    for chunk in (1, 7, 64):
        parts = [s.values(np.arange(i, min(i + chunk, 64))) for i in range(0, 64, chunk)]
        for col in full:
            np.testing.assert_array_equal(np.concatenate([p[col] for p in parts]), full[col])
    u = s.uniforms(np.arange(64))
    assert u.shape == (64, s.n_dims) and (u >= 0).all() and (u < 1).all()
    if kind == "lhs":  # one point per stratum in every dimension
        for d in range(s.n_dims):
            assert sorted((u[:, d] * 64).astype(int)) == list(range(64))
    again = sampling.Sampler(config.campaign_from_dict(tiny(sampler=kind, samples=64)))
    np.testing.assert_array_equal(again.uniforms(np.arange(64)), u)


def test_group_shares_one_draw_and_distributions_map_as_documented():
    c = config.campaign_from_dict(tiny(samples=2000))
    s = sampling.Sampler(c)
    v = s.values(np.arange(2000))
    factor = v["group.moments"]
    np.testing.assert_array_equal(v["aero.mz0"], c.aero.mz0 * factor)
    np.testing.assert_array_equal(v["aero.mz_alpha"], c.aero.mz_alpha * factor)
    assert factor.min() >= 0.8 and factor.max() < 1.2 and factor.std() > 0.1
    # the trim angle −m_z0/m_z^α is the same for every sample of the group
    np.testing.assert_allclose(-v["aero.mz0"] / v["aero.mz_alpha"], -c.aero.mz0 / c.aero.mz_alpha,
                               rtol=1e-15)
    rel = v["aero.cy_alpha"] / c.aero.cy_alpha
    assert rel.min() >= 0.7 and rel.max() < 1.3
    dens = v["atmosphere.density_factor"]  # relative normal: σ = pct/3, truncated at ±pct
    assert dens.min() >= 0.9 and dens.max() <= 1.1 and abs(dens.std() - 0.1 / 3) < 0.004
    az = v["wind.azimuth_deg"]
    assert az.min() >= 0 and az.max() < 360
    assert set(v["vehicle.inertia_x_kgm2"]) == {150.0}
    entry = config.campaign_from_dict(tiny(dispersions=[
        {"path": "vehicle.mass_kg", "dist": "normal", "mean": 900, "std": 10,
         "truncate": [890, 905]}])).dispersions[0]
    x = entry.inverse_cdf(np.linspace(0, 1, 1001)[:-1], 900.0)
    assert x.min() >= 890 and x.max() <= 905 and np.all(np.diff(x) >= 0)
    choice = config.campaign_from_dict(tiny(dispersions=[
        {"path": "wind.scale", "dist": "choice", "values": [0.0, 0.5, 1.0]}])).dispersions[0]
    np.testing.assert_array_equal(choice.inverse_cdf(np.array([0, 0.34, 0.99]), 0.0),
                                  [0.0, 0.5, 1.0])
