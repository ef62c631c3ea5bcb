"""The limit state an estimator sees: ``limit_state(u, noise) → y`` with u (N, d) float64
standard-normal coordinates and noise (N,) int64 per-run seeds in [0, 2³¹), returning the level
values y (N,) or (y, rows) with a DataFrame of one row per point (carried with the samples).
A failed run counts as y = +∞; a NaN level value is a failed run.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pandas as pd

FAIL_ONLY_THRESHOLD = float(np.finfo(np.float64).max)  # y > this ⇔ y = +∞ ⇔ a failed run
NOISE_SEEDS = 2**31  # noise seeds are drawn in [0, 2³¹)
LimitState = Callable[[np.ndarray, np.ndarray], Any]  # (u (N, d), noise (N,)) → y (N,) [, rows]


def to_y(out) -> tuple[np.ndarray, pd.DataFrame | None]:
    """A limit state's output (y, or (y, rows)) → (y (N,) float64 with NaN as +∞, rows or None)."""
    if isinstance(out, tuple):
        y, rows = out
    else:
        y, rows = out, None
    y = np.asarray(y, dtype=np.float64).ravel()
    y = np.where(np.isnan(y), np.inf, y)  # a NaN metric is a failed run: +∞
    return y, rows
