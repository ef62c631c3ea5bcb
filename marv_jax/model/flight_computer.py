"""The flight computer's clock: frames, the held and delayed output, the discretised reference
(docs/model.md §7a).

A sampled autopilot (``controller.rate_hz`` f_c > 0) runs once per frame, every
n_T = T_c/dt steps (T_c = 1/f_c, a whole number of steps), at step boundaries: it reads the
sensors at the frame instant t_k, evaluates the roll law, and holds its output r_c (zero-order
hold). The output reaches the servo after a transport delay of n_d = τ_d/dt whole steps: the
carry keeps the held output of the last ``delay_steps`` + 1 boundaries (index j = j steps ago),
and the servo reads index n_d. Before t = 0 the computer is taken to have held its first output
(a bumpless start: no step in r_c at t = 0 from the delay line).

The reference filters (prefilter, pseudo-differentiators: ``simulate.reference``) are linear in
their states x and the raw command u, ẋ = A x + B u, (γ̄, γ̄̇, γ̄̈) = C x + D u; A, B, C, D are taken
exactly with ``jax.jacfwd`` of the continuous filters and discretised by the **exact zero-order
hold** for T_c: x_{k+1} = Φ x_k + Γ u_k with [[Φ, Γ], [0, 1]] = expm([[A, B], [0, 0]] T_c). The
discrete filter therefore equals the continuous one at the frame instants whenever the command
is constant over each frame (tested), and a command step between frames is seen at the next frame.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp

from marv_jax.numerics.tree import pytree_dataclass


@pytree_dataclass
class Carry:
    """The flight computer's part of a run's discrete carry.

    outputs_m (L+1,): the held law output r_c at this step boundary (index 0) and j steps ago
        (index j), m; L = ``Environment.delay_steps``.
    applied_m (): the delayed output the servo reads over the current step, m.
    ref (3,): the frame's reference (γ̄, γ̄̇, γ̄̈), rad, rad/s, rad/s² (held, for the signals).
    phi (4, 4), gamma (4,), c_out (3, 4), d_out (3,): the exact-ZOH reference filter.
    """

    outputs_m: jnp.ndarray
    applied_m: jnp.ndarray
    ref: jnp.ndarray
    phi: jnp.ndarray
    gamma: jnp.ndarray
    c_out: jnp.ndarray
    d_out: jnp.ndarray


def steps_per_period(rate_hz, dt_s):
    """n_T = round(1/(f_c dt)), int32 (validated to be a whole number ≥ 1 at the YAML boundary)."""
    return jnp.maximum(jnp.round(1.0 / (rate_hz * dt_s)), 1.0).astype(jnp.int32)


def delay_steps(delay_s, dt_s, longest: int):
    """n_d = round(τ_d/dt) clipped to [0, ``longest``] (the buffer's static length), int32."""
    return jnp.clip(jnp.round(delay_s / dt_s), 0, longest).astype(jnp.int32)


def step_index(t_s, dt_s):
    """The index of the step boundary at time ``t_s`` (= i·dt), int32."""
    return jnp.round(t_s / dt_s).astype(jnp.int32)


def linear_reference(reference: Callable, dtype):
    """(A (4,4), B (4,), C (3,4), D (3,)) of the reference filters by ``jax.jacfwd`` of
    ``reference(x (4,), u ()) -> ((γ̄, γ̄̇, γ̄̈), ẋ (4,))`` at 0 (exact: the filters are linear)."""
    def f(xu):
        ref, rates = reference(xu[:4], xu[4])
        return jnp.concatenate([rates, jnp.stack(ref)])
    J = jax.jacfwd(f)(jnp.zeros(5, dtype))
    return J[:4, :4], J[:4, 4], J[4:, :4], J[4:, 4]


# expm by scaling and squaring with a Taylor series, and the small products below, in
# elementwise operations with a fixed summation order (no dot_general, whose order XLA chooses).
# They were written so while a device-count difference was hunted; its cause was elsewhere (the
# first frame before the scan: simulate.pre_step), and they stay because they are deterministic
# by construction. ‖M‖/2^12 ≤ 0.1 for ‖A T_c‖ ≤ 400 (e.g. a 1 Hz computer with a 400 rad/s
# prefilter), where 12 Taylor terms are exact to round-off.
_SQUARINGS = 12
_TAYLOR_TERMS = 12


def matvec(M, x):
    """M x for a small matrix, as explicit sums in a fixed order (no dot_general)."""
    out = M[:, 0] * x[0]
    for j in range(1, M.shape[1]):
        out = out + M[:, j] * x[j]
    return out


def _matmul(a, b):
    out = a[:, :1] * b[:1, :]
    for k in range(1, a.shape[1]):
        out = out + a[:, k:k + 1] * b[k:k + 1, :]
    return out


def expm(M):
    """e^M of a small matrix by scaling and squaring (2^12) with 12 Taylor terms."""
    n = M.shape[0]
    X = M / 2.0**_SQUARINGS
    eye = jnp.eye(n, dtype=M.dtype)
    term, total = eye, eye
    for k in range(1, _TAYLOR_TERMS + 1):
        term = _matmul(term, X) / k
        total = total + term
    for _ in range(_SQUARINGS):
        total = _matmul(total, total)
    return total


def zoh(A, B, T):
    """Exact zero-order-hold discretisation of ẋ = A x + B u over T: (Φ, Γ)."""
    n = A.shape[0]
    M = jnp.zeros((n + 1, n + 1), A.dtype).at[:n, :n].set(A * T).at[:n, n].set(B * T)
    E = expm(M)
    return E[:n, :n], E[:n, n]


def initial_carry(reference: Callable, rate_hz, longest: int, dtype) -> Carry:
    """The carry before the first frame: the exact-ZOH reference filter for T_c = 1/f_c and an
    empty delay line of ``longest`` + 1 slots (the first frame fills it: :func:`advance`)."""
    A, B, C, D = linear_reference(reference, dtype)
    phi, gamma = zoh(A, B, 1.0 / rate_hz)
    zero = jnp.zeros((), dtype)
    return Carry(outputs_m=jnp.zeros((longest + 1,), dtype), applied_m=zero,
                 ref=jnp.zeros((3,), dtype), phi=phi, gamma=gamma, c_out=C, d_out=D)


def frame_reference(fc: Carry, x_ref, u_rad):
    """(γ̄, γ̄̇, γ̄̈) = C x_k + D u_k at a frame, (3,)."""
    return matvec(fc.c_out, x_ref) + fc.d_out * u_rad


def advance(fc: Carry, is_frame, law_m, ref, x_ref, u_rad, n_d, first=False):
    """One step boundary: a frame holds the new law output and steps the reference filter
    (x_{k+1} = Φ x_k + Γ u_k); the delay line shifts by one step and the servo reads index n_d.
    ``first`` (static): the frame at t = 0, which fills every slot of the delay line with its
    output (bumpless). Returns (carry, reference-filter states)."""
    held = jnp.where(is_frame, law_m, fc.outputs_m[0])
    if first:
        outputs = jnp.full_like(fc.outputs_m, held)
    else:
        outputs = jnp.concatenate([held[None], fc.outputs_m[:-1]])
    x_next = jnp.where(is_frame, matvec(fc.phi, x_ref) + fc.gamma * u_rad, x_ref)
    ref = jnp.where(is_frame, ref, fc.ref)
    return (Carry(outputs, outputs[n_d], ref, fc.phi, fc.gamma, fc.c_out, fc.d_out), x_next)


__all__ = ["Carry", "steps_per_period", "delay_steps", "step_index", "linear_reference", "zoh",
           "initial_carry", "frame_reference", "advance"]
