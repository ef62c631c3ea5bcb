"""The levels of subset simulation: one level's samples (:class:`Level`), its threshold b_i and the
order of its seeds (the samples above b_i that start the next level's chains).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pandas as pd


@dataclasses.dataclass
class Level:
    """One level: its N samples (conditional on y > ``conditioned_on``) and what they gave."""

    index: int
    conditioned_on: float  # b_{i−1} (−∞ for the Monte-Carlo level 0)
    u: np.ndarray  # (N, d)
    y: np.ndarray  # (N,)
    noise: np.ndarray  # (N,) int64
    chain: np.ndarray  # (N,) chain index (−1 at level 0)
    step: np.ndarray  # (N,) step in its chain (0: the seed)
    accepted: np.ndarray  # (N,) bool: the state was a newly accepted proposal
    runs: int  # model runs this level cost
    proposal_std: float
    rows: pd.DataFrame | None = None
    seconds: float = 0.0

    @property
    def n(self) -> int:
        return len(self.y)

    @property
    def acceptance_rate(self) -> float:
        moves = self.step > 0
        return float(np.mean(self.accepted[moves])) if moves.any() else math.nan


def level_threshold(y: np.ndarray, p0: float) -> tuple[float, int]:
    """b_i = midpoint of the N·p0-th and (N·p0 + 1)-th largest values (Au & Beck), and how many
    samples lie above it. +∞ when N·p0 or more are +∞ (failed runs: the next threshold is the
    target's). On a tie at the N·p0-th value, b moves down to the next distinct value so that
    at least N·p0 samples seed the next level."""
    n = len(y)
    nc = min(max(1, int(round(p0 * n))), n - 1)
    s = np.sort(y)[::-1]
    a, b = s[nc - 1], s[nc]
    if np.isposinf(a):
        return math.inf, int(np.sum(np.isposinf(y)))
    if a == b:
        lower = s[s < a]
        b = lower[0] if len(lower) else a
    level = float(0.5 * (a + b)) if a != b else float(a)
    return level, int(np.sum(y > level))


def seed_order(y: np.ndarray, b: float) -> np.ndarray:
    """The indices of the samples y (N,) above b, largest first (ties in index order): the seeds
    of the next level, chain j starting from sample ``order[j]``."""
    seeds = np.flatnonzero(y > b)
    return seeds[np.argsort(-y[seeds], kind="stable")]
