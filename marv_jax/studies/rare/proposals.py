"""The Markov chains of a subset-simulation level: the proposal (modified Metropolis, MMA, of Au &
Beck 2001, or the seeds-scaled adaptive conditional sampling, aCS, of Papaioannou et al. 2015)
and one level's chains, every step of all chains one batched call of the limit state.

References: S.-K. Au, J. L. Beck, "Estimation of small failure probabilities in high
dimensions by subset simulation", Probab. Eng. Mech. 16 (2001) 263–277; I. Papaioannou,
W. Betz, K. Zwirglmaier, D. Straub, "MCMC algorithms for subset simulation", Probab. Eng. Mech.
41 (2015) 89–103.
"""

from __future__ import annotations

import enum
import math

import numpy as np
import pandas as pd

from marv_jax.studies.rare.levels import Level, seed_order
from marv_jax.studies.rare.limit_state import NOISE_SEEDS, LimitState, to_y


class Proposal(enum.StrEnum):
    """The chains' proposal of :func:`subset_simulation`: ``mma``, the modified (component-wise)
    Metropolis algorithm of Au & Beck (2001), or ``acs``, adaptive conditional sampling scaled
    per coordinate by the seeds' spread (Papaioannou et al. 2015)."""

    MMA = "mma"
    ACS = "acs"


PROPOSALS = tuple(Proposal)
START_SPREAD = {Proposal.MMA: 1.0, Proposal.ACS: 0.6}  # σ (mma) or λ (acs) at level 1


def markov_level(limit_state: LimitState, prev: Level, b: float, index: int, p0: float,
                 n: int, sigma: float, rng: np.random.Generator, noise: bool,
                 refresh: float = 1.0, proposal: Proposal = Proposal.MMA,
                 step_target: float | None = None, noise_alone: bool = False,
                 adapt_held: bool = False) -> Level:
    """Level ``index``: Markov chains from the samples of ``prev`` above b, ⌈n / n_seeds⌉
    states each (the seed counted), all chains one batched call per step.

    ``proposal`` "mma": modified Metropolis (Au & Beck 2001 §4): per component k,
    ξ_k ~ N(u_k, σ²), kept with probability min(1, φ(ξ_k)/φ(u_k)). "acs": conditional sampling
    scaled by the seeds (Papaioannou et al. 2015 §4, their aCS with λ = ``sigma`` held for the
    level): σ_k = min(1, λ s_k), s_k the standard deviation of the seeds in coordinate k, and
    ξ_k = √(1 − σ_k²) u_k + σ_k ε_k, reversible for N(0, 1) per component — coordinates the
    event confines (s_k ≪ 1) move little, the others (s_k ≈ 1) far. Either way the candidate
    (with a fresh noise seed when ``noise``, per chain and step with probability ``refresh``)
    is accepted if y > b. Holding ω for a step is the kernel on u given ω, refreshing it the
    joint kernel; both are reversible for p(u) p(ω) 1_F, so is their random mixture.

    ``step_target`` a*: σ (λ) is adapted within the level, after each step k of all chains,
    σ ← σ·exp((a_k − a*)/√k) with a_k that step's acceptance rate (Papaioannou et al. 2015's
    rule, applied per batched step rather than per group of chains: each step's kernel is
    reversible for the target given σ, and σ depends on the chains' past only); with
    ``adapt_held`` a_k counts the held-noise proposals only. ``noise_alone``: a proposal that
    redraws the noise keeps u (a move on ω alone, reversible: an independence proposal from
    ω's prior); the others move u with ω held.

    Noise in blocks (``prev.noise`` (N, B), a seed per block of the run's steps: docs/model.md
    §3d): each block is redrawn with probability ``refresh`` on its own, independently, with
    the move of u — a component-wise independence proposal on the blocks (as modified
    Metropolis moves a coordinate), reversible for their prior, so the level's law is kept;
    a proposal counts as held (``adapt_held``, ``noise_alone``) where it redraws no block."""
    order = seed_order(prev.y, b)
    nc = len(order)
    length = max(1, math.ceil(n / nc))
    u, y, nz = prev.u[order].copy(), prev.y[order].copy(), prev.noise[order].copy()
    if proposal == Proposal.ACS:
        spread = prev.u[order].std(axis=0, ddof=1) if nc > 1 else np.ones(u.shape[1])
        step_k = np.minimum(1.0, sigma * spread)
        keep_k = np.sqrt(1.0 - step_k * step_k)
    frames = [prev.rows]  # evaluated row frames; a state points at (frame, row)
    ptr = np.stack([np.zeros(nc, int), order], axis=1)
    us, ys, nzs, ptrs = [u.copy()], [y.copy()], [nz.copy()], [ptr.copy()]
    steps, accs = [np.zeros(nc, int)], [np.zeros(nc, bool)]
    runs = 0
    d = u.shape[1]
    for k in range(1, length):
        if proposal == Proposal.ACS:
            cand = keep_k * u + step_k * rng.standard_normal((nc, d))
        else:
            xi = u + sigma * rng.standard_normal((nc, d))
            ratio = np.exp(-0.5 * (xi * xi - u * u))
            keep = rng.random((nc, d)) < np.minimum(1.0, ratio)
            cand = np.where(keep, xi, u)
        fresh = rng.integers(0, NOISE_SEEDS, nz.shape)  # (nc,) or (nc, B): a seed per block
        redraw = np.full(nz.shape, noise)
        if noise and refresh < 1.0:
            redraw = rng.random(nz.shape) < refresh
            fresh = np.where(redraw, fresh, nz)
        cand_noise = fresh if noise else nz
        if redraw.ndim == 2:  # noise blocks: a proposal redraws the noise if any block
            redraw = redraw.any(axis=1)
        if noise_alone:  # a fresh noise seed with the coordinates held (a move on ω alone)
            cand = np.where(redraw[:, None], u, cand)
        y_c, rows_c = to_y(limit_state(cand, cand_noise))
        frames.append(rows_c)
        runs += nc
        acc = y_c > b
        u = np.where(acc[:, None], cand, u)
        y = np.where(acc, y_c, y)
        nz = np.where(acc.reshape(acc.shape + (1,) * (nz.ndim - 1)), cand_noise, nz)
        ptr = np.where(acc[:, None], np.stack([np.full(nc, k), np.arange(nc)], axis=1), ptr)
        us.append(u.copy())
        ys.append(y.copy())
        nzs.append(nz.copy())
        ptrs.append(ptr.copy())
        steps.append(np.full(nc, k))
        accs.append(acc.copy())
        held = ~redraw
        if step_target is not None and (not adapt_held or held.any()):
            a_k = acc[held].mean() if adapt_held else acc.mean()
            sigma = float(np.clip(sigma * math.exp((a_k - step_target) / math.sqrt(k)),
                                  0.05, 3.0))
            if proposal == Proposal.ACS:
                step_k = np.minimum(1.0, sigma * spread)
                keep_k = np.sqrt(1.0 - step_k * step_k)
    # sample (chain j, step l) at position j·L + l (chain-major: the correlation factor reads it)
    stack = lambda xs: np.stack(xs, axis=1).reshape((nc * length,) + xs[0].shape[1:])  # noqa: E731
    all_rows = None
    if all(f is not None for f in frames):
        flat = stack(ptrs)
        all_rows = pd.concat([frames[f].iloc[[r]] for f, r in flat], ignore_index=True)
    return Level(index, b, stack(us), stack(ys), stack(nzs),
                 np.repeat(np.arange(nc), length), stack(steps), stack(accs), runs, sigma,
                 all_rows)
