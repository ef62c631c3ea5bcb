"""The white-noise sensor model's channel parameters (docs/model.md §7a)."""

from __future__ import annotations

import dataclasses

import numpy as np

import marv_jax  # noqa: F401  (float64)
from marv_jax.model import sensors, types


@dataclasses.dataclass(frozen=True)
class _Reordered:
    """An angle sensor whose class declares its fields in another order than AngleSensor."""

    lag_s: float
    noise_rad: float
    bias_rad: float


def test_per_channel_finds_each_parameter_by_name_not_by_position():
    """bias, noise and lag of every channel, read by the field's name: a sensor class that
    declares them in another order gives the same (10,) arrays (exact: the same numbers)."""
    s = types.Sensors(pitch=types.AngleSensor(bias_rad=1e-3, noise_rad=2e-3, lag_s=0.01),
                      velocity=types.VelocitySensor(bias_mps=0.5, noise_mps=0.1, lag_s=0.02),
                      altitude=types.AltitudeSensor(bias_m=3.0, noise_m=4.0, lag_s=0.03))
    moved = dataclasses.replace(s, pitch=_Reordered(lag_s=0.01, noise_rad=2e-3, bias_rad=1e-3))
    for name, pitch, vel, alt in (("bias", 1e-3, 0.5, 3.0), ("noise", 2e-3, 0.1, 4.0),
                                  ("lag", 0.01, 0.02, 0.03)):
        want = np.array([pitch, 0, 0, 0, 0, 0, vel, vel, vel, alt])
        np.testing.assert_array_equal(np.asarray(sensors._per_channel(s, name)), want)
        np.testing.assert_array_equal(np.asarray(sensors._per_channel(moved, name)), want)
