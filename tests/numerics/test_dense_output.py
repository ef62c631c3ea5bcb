"""Extrema over a step's dense output (docs/model.md §10): the cubic Hermite interpolant of
RK4's first and last stage derivatives, the parabola through three samples, and what they do to
a run's maxima (issue 30, item 2).

Checked against things we did not write: scipy's ``CubicHermiteSpline`` and its derivative's
roots, the harmonic oscillator's closed-form amplitude, RK4's own continuous extension of
order 3 (Hairer, Nørsett & Wanner, *Solving ODEs I*, §II.6), and a dense grid of θ.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import CubicHermiteSpline

from marv_jax.model import metrics
from marv_jax.numerics import integrate

_ROUND = 1e-12  # float64 round-off of a cubic's few operations on O(1) values
_GRID = 1e-9  # a 10⁶-point grid of θ resolves a cubic's extremum to (1e-6)²·|y''|/2


def _cubic(y0, y1, f0, f1, h, theta):
    """The Hermite basis written out (independently of integrate.hermite_extrema's monomials)."""
    h00 = 2 * theta**3 - 3 * theta**2 + 1
    h10 = theta**3 - 2 * theta**2 + theta
    h01 = -2 * theta**3 + 3 * theta**2
    h11 = theta**3 - theta**2
    return h00 * y0 + h10 * h * f0 + h01 * y1 + h11 * h * f1


def test_hermite_extrema_are_the_interpolants_own():
    """Against scipy's spline (its derivative's roots) and a 10⁶-point grid, on random cubics
    of every shape: interior maxima, minima, both, none, a straight line (c₃ = c₂ = 0), a
    parabola (c₃ = 0)."""
    rng = np.random.default_rng(7)
    theta = np.linspace(0.0, 1.0, 1_000_001)
    cases = [tuple(rng.normal(size=4)) + (10 ** rng.uniform(-3, 0),) for _ in range(300)]
    cases += [(0.0, 1.0, 1.0, 1.0, 1.0), (0.0, 0.0, 1.0, -1.0, 1.0), (1.0, 1.0, 0.0, 0.0, 1e-3)]
    for y0, y1, f0, f1, h in cases:
        f0, f1 = f0 / h, f1 / h
        lo, hi = (float(v) for v in integrate.hermite_extrema(y0, y1, f0, f1, h))
        spline = CubicHermiteSpline([0.0, h], [y0, y1], [f0, f1])
        roots = spline.derivative().roots(extrapolate=False)
        candidates = np.concatenate([[y0, y1], spline(roots[np.isfinite(roots)])])
        assert hi == pytest.approx(candidates.max(), abs=_ROUND)
        assert lo == pytest.approx(candidates.min(), abs=_ROUND)
        y = _cubic(y0, y1, f0, f1, h, theta)
        # the grid's extrema lie inside the interpolant's, by at most _GRID
        assert y.max() - _ROUND <= hi <= y.max() + _GRID
        assert y.min() - _GRID <= lo <= y.min() + _ROUND


def test_rk4_continuous_extension_is_the_hermite_of_k1_and_k4():
    """RK4's continuous extension x + h Σ b_i(θ) k_i (b₁ = θ − 3θ²/2 + 2θ³/3, b₂ = b₃ = θ² −
    2θ³/3, b₄ = −θ²/2 + 2θ³/3) is the cubic through x, x_next with slopes k₁ and k₄, which is
    what integrate(dense=...) hands to ``post``."""
    def f(p, x, t, c):
        return jnp.array([x[1], -jnp.sin(x[0]) + 0.3 * jnp.cos(t)]), {}

    h = 0.2
    x = jnp.array([0.4, -0.7])
    x_next, _, (k1, k4) = integrate.rk4_step(f, None, x, 0.1, h, dense=lambda k: k)
    ks = [f(None, x, 0.1, None)[0]]
    for c in (0.5, 0.5, 1.0):
        ks.append(f(None, x + c * h * ks[-1], 0.1 + c * h, None)[0])
    np.testing.assert_allclose(k1, ks[0], rtol=0, atol=_ROUND)
    np.testing.assert_allclose(k4, ks[3], rtol=0, atol=_ROUND)
    for theta in np.linspace(0, 1, 11):
        b1 = theta - 1.5 * theta**2 + 2 * theta**3 / 3
        b2 = theta**2 - 2 * theta**3 / 3
        b4 = -0.5 * theta**2 + 2 * theta**3 / 3
        ext = x + h * (b1 * ks[0] + b2 * (ks[1] + ks[2]) + b4 * ks[3])
        herm = _cubic(x, x_next, k1, k4, h, theta)
        np.testing.assert_allclose(herm, ext, rtol=0, atol=_ROUND)


def _oscillator_peak(dt: float, dense: bool) -> float:
    """max x over 0 ≤ t ≤ 1.3 s of x'' = −ω²x, x(0) = 0, x'(0) = ω (amplitude 1, peak at
    t = π/(2ω) = 0.157 s, between the steps for these dt), by RK4 steps: the dense output's
    maximum or the largest sample."""
    omega = 10.0

    def f(p, x, t, c):
        return jnp.array([x[1], -omega**2 * x[0]]), {}

    def post(p, x, x_next, out, c, t, dense=None):
        peak = jnp.maximum(c, x_next[0])
        if dense is not None:
            _, hi = integrate.hermite_extrema(x[0], x_next[0], dense[0][0], dense[1][0], dt)
            peak = jnp.maximum(peak, hi)
        return x_next, peak

    run = jax.jit(lambda: integrate.integrate(
        f, post, None, jnp.array([0.0, omega]), jnp.asarray(0.0), dt=dt,
        n_steps=int(round(1.3 / dt)), dense=(lambda k: k) if dense else None)[1])
    return float(run())


# Steps that put the peak (t = π/(2ω) = π/20 s) half-way between two steps, the sampled
# maximum's worst place: 12.5 and 24.5 steps to it.
_DT_COARSE, _DT_FINE = np.pi / 20 / 12.5, np.pi / 20 / 24.5


@pytest.mark.parametrize("dt", [_DT_COARSE, _DT_FINE])
def test_a_peak_between_steps_is_found_to_the_integrations_order(dt):
    """The oscillator's amplitude (1, closed form): the largest sample misses it by
    ω²(dt/2)²/2 (2.0·10⁻³ and 5.1·10⁻⁴ at these steps, O(dt²)); the dense output by RK4's own
    error, O(dt⁴), ≥ 100× smaller here."""
    sampled = 1.0 - _oscillator_peak(dt, dense=False)
    dense = abs(1.0 - _oscillator_peak(dt, dense=True))
    assert sampled == pytest.approx(0.5 * (10.0 * dt / 2) ** 2, rel=0.05)
    assert dense < sampled / 100


def test_the_dense_peak_error_falls_as_the_fourth_power_of_the_step():
    """Shrinking dt by 24.5/12.5 divides the dense peak's error by ≈ (24.5/12.5)⁴ = 14.8
    (RK4's order; 10–22 allows the next order's share)."""
    e1 = abs(1.0 - _oscillator_peak(_DT_COARSE, dense=True))
    e2 = abs(1.0 - _oscillator_peak(_DT_FINE, dense=True))
    assert 10.0 < e1 / e2 < 22.0


def test_parabola_peak_is_exact_on_a_parabola_and_below_a_corner():
    # y = 3 − (t − 0.3)² sampled at t = −1, 0, 1: the vertex 3 at t = 0.3
    y = lambda t: 3.0 - (t - 0.3) ** 2  # noqa: E731
    assert float(metrics.parabola_peak(y(-1.0), y(0.0), y(1.0))) == pytest.approx(3.0, abs=_ROUND)
    # no discrete maximum in the middle: the middle sample itself
    assert float(metrics.parabola_peak(1.0, 2.0, 3.0)) == 2.0
    assert float(metrics.parabola_peak(np.nan, 2.0, 1.0)) == 2.0
    # a tent A − s|t − t_k| with its corner anywhere within half a step of the middle sample:
    # the vertex lies above the middle sample and never above the corner's A
    for tk in np.linspace(-0.5, 0.5, 21):
        tent = lambda t, tk=tk: 1.0 - 2.0 * abs(t - tk)  # noqa: E731
        v = float(metrics.parabola_peak(tent(-1.0), tent(0.0), tent(1.0)))
        assert tent(0.0) <= v <= 1.0 + _ROUND
