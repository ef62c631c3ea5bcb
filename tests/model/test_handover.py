"""The hand-over state (docs/model.md §3e): the attitude error about the trim and the body
rates on every axis as one consistent state (``initial.handover: coning``)."""

from __future__ import annotations

from pathlib import Path

import jax.numpy as jnp
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from marv_jax.model import aero, simulate
from marv_jax.model.kinematics import dcm_ground_to_body
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
CONING = ["initial.handover=coning", "initial.alpha_offset_deg=0.4", "initial.beta_offset_deg=-0.3",
          "initial.alpha_rate_dps=1.5", "initial.beta_rate_dps=-0.8", "initial.wx_dps=2.0",
          "initial.roll_deg=25"]

_ROUNDOFF = 1e-12  # float64 trigonometry of the same angles (rad)
_FD_TOL = 2e-7  # rad/s: central differences over ±1 µs of a rotation (O(h²) ≈ 1e-12 · ω³)
_GRID_TOL = 2.0**-32  # rad/s: ω_y, ω_z rounded to the closure grid (simulate.on_closure_grid),
# and α̇, β̇ through the air-data rates' unit-size Jacobian


def _state(*sets):
    p = config.to_params(config.load_scenario(NOMINAL, list(sets)))
    return p, simulate.initial_state(p)


def _air_angles(v_b):
    return np.array([-np.arctan2(v_b[1], v_b[0]), np.arcsin(v_b[2] / np.linalg.norm(v_b))])


def test_coning_attitude_has_the_stated_alpha_and_beta():
    p, x0 = _state(*CONING)
    v_b = np.asarray(dcm_ground_to_body(x0.euler_rad) @ x0.vel_g_mps)
    alpha_trim = 0.006807 / 0.078
    np.testing.assert_allclose(_air_angles(v_b), [alpha_trim + np.deg2rad(0.4),
                                                   np.deg2rad(-0.3)], rtol=0, atol=_ROUNDOFF)
    assert float(x0.euler_rad[2]) == pytest.approx(np.deg2rad(25.0), abs=_ROUNDOFF)


def test_coning_body_rates_give_the_stated_alpha_and_beta_rates():
    """The derived (ω_y, ω_z) give α̇ = 1.5 °/s and β̇ = −0.8 °/s with ω_x = 2 °/s: checked by
    rotating the body with scipy's Rotation (an exact rotation, not our kinematics) for ±1 µs
    with the air velocity held, and differencing our air-data angles."""
    p, x0 = _state(*CONING)
    omega = np.asarray(x0.omega_radps)
    assert omega[0] == pytest.approx(np.deg2rad(2.0), abs=_ROUNDOFF)
    C = np.asarray(dcm_ground_to_body(x0.euler_rad))
    v_b = C @ np.asarray(x0.vel_g_mps)
    h = 1e-6

    def angles(t):  # the body turned by ω t: its axes see v_b rotated by −ω t
        return _air_angles(Rotation.from_rotvec(-omega * t).apply(v_b))
    rates = (angles(h) - angles(-h)) / (2 * h)
    np.testing.assert_allclose(rates, np.deg2rad([1.5, -0.8]), rtol=0, atol=_FD_TOL)
    # and the model's own air-data rates agree
    a_dot, b_dot = aero.air_data_rates(jnp.asarray(v_b), -jnp.cross(jnp.asarray(omega),
                                                                     jnp.asarray(v_b)))
    np.testing.assert_allclose([float(a_dot), float(b_dot)], np.deg2rad([1.5, -0.8]),
                               rtol=0, atol=_GRID_TOL)


def test_a_roll_rate_alone_moves_beta_at_trim():
    """At α_trim ≈ 5° a roll rate turns α into β (β̇ = ω_x sin α + ω_y cos α): a consistent
    state with β̇ = 0 needs ω_y = −ω_x tan α, which ``body_rates`` (ω_y = 0) does not have."""
    p, x0 = _state("initial.handover=coning", "initial.wx_dps=3.0")
    alpha = 0.006807 / 0.078
    assert float(x0.omega_radps[1]) == pytest.approx(-np.deg2rad(3.0) * np.tan(alpha),
                                                     abs=_GRID_TOL)
    assert abs(float(x0.omega_radps[2])) <= _GRID_TOL


def test_coning_at_rest_is_the_trim():
    _, a = _state("initial.handover=coning")
    _, b = _state()
    np.testing.assert_allclose(np.asarray(a.euler_rad), np.asarray(b.euler_rad), rtol=0,
                               atol=_ROUNDOFF)
    np.testing.assert_allclose(np.asarray(a.omega_radps), 0.0, rtol=0, atol=_ROUNDOFF)


@pytest.mark.parametrize("sets,key", [
    (["initial.handover=coning", "initial.wy_dps=1"], "initial.wy_dps"),
    (["initial.beta_offset_deg=0.5"], "initial.beta_offset_deg"),
    (["initial.alpha_rate_dps=0.5"], "initial.alpha_rate_dps"),
])
def test_keys_of_the_other_handover_are_refused(sets, key):
    with pytest.raises(config.ConfigError, match=key.replace(".", r"\.")):
        config.load_scenario(NOMINAL, sets)
