"""``engine.kernel`` without a compile: the plant's batched leaves, the keys of a random air,
the batch granularity and the device choice (the compiled kernels: test_problem.py,
test_campaign.py, test_export.py)."""

from __future__ import annotations

import jax
import numpy as np
import pytest
from support import tiny

from marv_jax.engine import cache, kernel
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError


def test_the_plant_batches_exactly_its_dispersed_leaves():
    # in_axes is 0 at each dispersed path's attribute and None everywhere else; params() puts
    # a leaf there and leaves the controller's nominal model alone.
    plant = kernel.Plant(config.campaign_from_dict(tiny()))
    is_none = lambda x: x is None  # noqa: E731
    axes = jax.tree_util.tree_leaves(plant.in_axes, is_leaf=is_none)
    assert sum(a == 0 for a in axes) == len(plant.paths) + int(plant.random)
    for attrs, _ in plant.attrs:
        node = plant.in_axes
        for a in attrs:
            node = getattr(node, a)
        assert node == 0, attrs
    p = plant.params([np.float64(7.0)] * len(plant.paths))
    assert float(p.aero.cy_alpha) == 7.0
    assert float(p.model.aero.cy_alpha) == float(plant.nominal.model.aero.cy_alpha)


def test_sample_keys_are_the_per_sample_fold_in():
    ids = np.array([0, 1, 17, 4095])
    got = kernel.sample_keys(11, ids)
    assert got.shape == (4, 2) and got.dtype == np.uint32
    for row, i in zip(got, ids, strict=True):
        np.testing.assert_array_equal(row, config.sample_key_data(11, int(i)))


def test_batches_are_whole_lanes_and_pads_repeat_the_last_id():
    assert kernel.kernel_batch(1, 1) == kernel.LANES
    assert kernel.kernel_batch(8, 1) == 8 and kernel.kernel_batch(9, 1) == 16
    assert kernel.kernel_batch(10, 2) == 16 and kernel.kernel_batch(17, 2) == 32
    np.testing.assert_array_equal(kernel.pad_ids(np.array([4, 9, 2]), 8),
                                  [4, 9, 2, 2, 2, 2, 2, 2])


def test_more_devices_than_there_are_is_refused_with_the_flag_to_set():
    n = len(jax.local_devices())
    assert len(kernel.select_devices(None)) == n and len(kernel.select_devices(1)) == 1
    with pytest.raises(ConfigError, match="xla_force_host_platform_device_count"):
        kernel.select_devices(n + 1)
    with pytest.raises(ConfigError, match="must be ≥ 1"):
        kernel.select_devices(0)


def test_a_recent_mapping_keeps_its_most_recently_used_entries():
    """cache.Recent (the process's kernels): a put beyond maxsize drops the least recently
    used entry; a get counts as a use."""
    r = cache.Recent(2)
    r.put("a", 1)
    r.put("b", 2)
    assert r.get("a") == 1  # a is now the most recent
    r.put("c", 3)
    assert list(r) == ["a", "c"] and r.get("b") is None
    r.put("a", 4)
    assert r.get("a") == 4 and len(r) == 2
    assert kernel.KERNELS_MAX >= 2 and isinstance(kernel._KERNELS, cache.Recent)
