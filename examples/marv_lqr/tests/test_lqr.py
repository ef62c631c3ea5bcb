"""The example plug-in's own tests (run from this folder: ``python -m pytest tests``; marv_jax's
suite runs them too, tests/test_examples.py)."""

from __future__ import annotations

import control
import jax.numpy as jnp
import numpy as np
import pytest
from marv_lqr.lqr import LQRGains, lqr_gains

_RICCATI_TOL = 1e-9  # relative: python-control's ARE solver (SLICOT/scipy) against a closed form


@pytest.mark.parametrize("g_f", [-60.0, -3.1, 0.5, 3.1, 20.0, 53.0, 120.0])
@pytest.mark.parametrize("w", [(2225.0, 0.5, 1.0), (100.0, 0.0, 1.0), (1.0, 2.0, 0.01)])
def test_the_closed_form_is_python_controls_lqr(g_f, w):
    """K of ë = g_f δr from the closed form equals control.lqr's for the same weights."""
    w_e, w_rate, w_r = w
    A = np.array([[0.0, 1.0], [0.0, 0.0]])
    B = np.array([[0.0], [g_f]])
    K, _, _ = control.lqr(A, B, np.diag([w_e, w_rate]), np.array([[w_r]]))
    k_e, k_rate = (float(k) for k in lqr_gains(jnp.asarray(g_f), w_e, w_rate, w_r))
    np.testing.assert_allclose([k_e, k_rate], K.ravel(), rtol=_RICCATI_TOL)


def test_the_default_weights_give_the_papers_bandwidth_at_the_command():
    """ω = (g_f² w_e/w_r)^¼: 50 rad/s at g_f = 53 rad/s²/m (200 kPa), ≈ 12 rad/s at 3.1 (50 km);
    the closed loop's poles (python-control) have that magnitude."""
    g = LQRGains()
    for g_f, omega in [(53.0, 50.0), (3.1, 12.1)]:
        k_e, k_rate = (float(k) for k in lqr_gains(jnp.asarray(g_f), g.w_error, g.w_rate,
                                                   g.w_mass))
        loop = control.ss([[0.0, 1.0], [-g_f * k_e, -g_f * k_rate]], [[0.0], [1.0]],
                          [[1.0, 0.0]], [[0.0]])
        poles = control.poles(loop)
        assert np.all(poles.real < 0)
        np.testing.assert_allclose(np.abs(poles), omega, rtol=0.01)  # the 1 % of "≈ 50, 12.1"
