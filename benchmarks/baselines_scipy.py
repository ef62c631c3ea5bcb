"""Baseline 5: a per-sample ``scipy.integrate.solve_ivp`` loop (DOP853, rtol = atol = 1e-10) on
the engine's vector field, jitted and flattened (``ravel_pytree``), one sample at a time.

As for diffrax, the engine's discrete carry is held at its initial value, so the command is
time-triggered (``baselines_diffrax.TIME_TRIGGER``) and only the continuous state is compared.
The adaptive solver steps across the non-smooth points (ramp start and end, servo clips) by
rejecting steps; its cost per sample is extrapolated to "equivalent sample-steps/s" = the
engine's 3000 steps of 1 ms per sample divided by the wall time per sample.
"""

from __future__ import annotations

import time

import jax
import jax.numpy as jnp
import numpy as np
from jax.flatten_util import ravel_pytree
from scipy.integrate import solve_ivp

from marv_jax.model import simulate

RTOL = ATOL = 1e-10


def make_field(pl):
    """(jitted f(t, y, leaves) → ẏ, jitted x0(leaves)) for the plant's dispersed leaves."""
    _, unravel = ravel_pytree(simulate.initial_state(pl.nominal))

    def params(leaves):
        return pl.params([jnp.asarray(v) for v in leaves])

    @jax.jit
    def field(t, y, leaves):
        p = params(leaves)
        dx, _ = simulate.vector_field(p, unravel(y), t, simulate.initial_discrete(p))
        return ravel_pytree(dx)[0]

    @jax.jit
    def x0(leaves):
        return ravel_pytree(simulate.initial_state(params(leaves)))[0]

    return field, x0


def run(pl, leaves_per_sample, t_end: float):
    """Solve each sample → (final states (n, 20), wall seconds per sample, compile_s, nfev)."""
    field, x0 = make_field(pl)
    t0 = time.perf_counter()
    lv = [np.asarray(v) for v in leaves_per_sample[0]]
    field(0.0, x0(lv), lv).block_until_ready()
    compile_s = time.perf_counter() - t0
    finals, nfev = [], []
    t0 = time.perf_counter()
    for leaves in leaves_per_sample:
        lv = [np.asarray(v) for v in leaves]
        y0 = np.asarray(x0(lv))
        sol = solve_ivp(lambda t, y, lv=lv: np.asarray(field(t, y, lv)), (0.0, t_end), y0,
                        method="DOP853", rtol=RTOL, atol=ATOL)
        if not sol.success:
            raise RuntimeError(sol.message)
        finals.append(sol.y[:, -1])
        nfev.append(sol.nfev)
    per_sample = (time.perf_counter() - t0) / len(leaves_per_sample)
    return np.array(finals), per_sample, compile_s, int(np.mean(nfev))
