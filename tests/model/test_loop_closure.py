"""The loop closure at t = 0 (docs/model.md §7c): the bumpless hand-over, the capture phase and
the ``zero_rate`` start kept as today's."""

from __future__ import annotations

from pathlib import Path

import ambiance
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from marv_jax.model import simulate, tlc
from marv_jax.model.kinematics import dcm_ground_to_body, euler_rates
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
MAIN = ROOT / "campaigns" / "paper_continuous.yaml"  # the main job, continuous law
SHORT = ["initial.alt_m=36000", "sim.duration_s=2.5"]
# a steady roll with pitch and yaw rates: the Euler roll rate is not ω_x
SPIN = ["initial.wx_dps=2.0", "initial.wy_dps=0.7", "initial.wz_dps=-0.4"]

_ROUNDOFF = 1e-12  # float64: the same formulas evaluated twice (rad, rad/s)
_CLOSURE_GRID = 2.0**-33 + 1e-15  # half the closure grid of 2⁻³² (simulate.on_closure_grid)
_AUTHORITY_RTOL = 2e-3  # ambiance's US 1976 density against ours (tabulated vs analytic layers)


def _params(path, *sets, dtype=jnp.float64):
    loader = config.load_campaign if path == MAIN else config.load_scenario
    return config.to_params(loader(path, list(sets)), dtype)


def _start(p):
    """(x0, d0, first reading, the law's reference at t = 0) of a run."""
    p = simulate.with_draws(p)
    x0, d0 = simulate.start(p)
    x0, d0 = simulate.pre_step(p, x0, d0, jnp.asarray(0.0))
    m = simulate.first_reading(p, x0)
    if p.env.sampled:
        ref = tlc.Reference(*d0.fc.ref)
    else:
        u = simulate.held_roll_rad(p, d0)
        ref = simulate.current_reference(p, x0, d0, 0.0, u)[0]
    return p, x0, d0, m, ref


_VARIANTS = {
    "continuous": [],
    "raw_command": ["command.shaped=false"],
    "prefilter_reference": ["controller.reference=prefilter"],
    "no_capture": ["controller.capture=none"],
    "sampled": ["controller.rate_hz=250", "controller.delay_s=0.004"],
    "sensors": ["sensors.roll.bias_deg=0.05", "sensors.roll.noise_deg=0.01",
                "sensors.rate_x.noise_dps=0.05", "sensors.rate_y.bias_dps=0.02"],
    "sampled_sensors": ["controller.rate_hz=500", "sensors.roll.noise_deg=0.01",
                        "sensors.rate_x.noise_dps=0.05"],
    "pd": ["controller.kind=pd"],
    "dob": ["controller.kind=tlc_dob"],
}


@pytest.mark.parametrize("sets", list(_VARIANTS.values()), ids=list(_VARIANTS))
def test_bumpless_reference_starts_on_the_first_reading(sets):
    """In a steady roll (ω_x = 2 °/s with pitch and yaw rates) the reference starts at the
    reading's roll and *Euler* roll rate γ̇_m = ω_x − tan ϑ (ω_y cos γ − ω_z sin γ), so the
    feedback part of the mass command, k₁e₁ + k₂e₂, is zero at t = 0 (no step), for the
    continuous and the sampled law, with and without sensors, for every autopilot."""
    p, x0, d0, m, ref = _start(_params(NOMINAL, *SHORT, *SPIN, *sets))
    roll_m = float(m.euler_rad[2])
    rate_m = float(euler_rates(m.euler_rad, m.omega_radps)[2])
    assert abs(rate_m - float(m.omega_radps[0])) > 1e-4  # γ̇ is not ω_x here
    np.testing.assert_allclose(float(ref.gamma), roll_m, rtol=0, atol=_CLOSURE_GRID)
    np.testing.assert_allclose(float(ref.gamma_dot), rate_m, rtol=0, atol=_CLOSURE_GRID)
    e1, e2 = roll_m - float(ref.gamma), rate_m - float(ref.gamma_dot)
    assert abs(e1) < _CLOSURE_GRID and abs(e2) < _CLOSURE_GRID
    if p.controller.kind == simulate.ControllerKind.TLC_DOB:
        np.testing.assert_allclose(float(x0.ctrl[4]), rate_m, rtol=0, atol=_CLOSURE_GRID)
        assert float(x0.ctrl[5]) == 0.0


def test_zero_rate_steps_the_command_by_k2_times_the_roll_rate():
    """``zero_rate`` starts γ̄̇ at 0: e₂(0) = γ̇_m, a step of k₂γ̇_m in the command (what the
    bumpless closure removes)."""
    p, x0, d0, m, ref = _start(_params(NOMINAL, *SHORT, *SPIN, "controller.loop_closure=zero_rate"))
    rate_m = float(euler_rates(m.euler_rad, m.omega_radps)[2])
    assert float(ref.gamma_dot) == 0.0
    assert d0.capture_omega_radps is None  # no capture phase without the bumpless closure
    assert rate_m != 0.0


# Rows of f2e564b (the engine before the loop closure existed), pinned bit for bit: with
# ``zero_rate`` they must not move. Flights with entry body rates, so the closure matters.
# Re-pinned once, on purpose (2026-12-24), when the maxima came to be taken over each step's
# dense output (docs/model.md §10): the peak mass offset and rate, and the held-reference
# tracking error of the sampled case, moved up by what lies between two samples; the settling
# times (and the continuous laws' tracking errors) are still f2e564b's bit for bit, so the
# flights themselves did not move.
_F2E564B = {
    "continuous": (["initial.wx_dps=0.3", "initial.wy_dps=0.2", "initial.wz_dps=-0.1"],
                   {"peak_mass_rate_mps": "0x1.ec524f7a48ac0p+0",
                    "max_tracking_error_deg": "0x1.bea448633b89bp-3",
                    "settling_time_s": "0x1.cc95648f2ec8ep+0",
                    "peak_mass_offset_m": "0x1.cead300b964fep-5"}),
    "sampled_sensors": (["initial.wx_dps=0.3", "initial.wy_dps=0.2", "controller.rate_hz=250",
                         "controller.delay_s=0.002", "sensors.roll.noise_deg=0.001",
                         "sensors.rate_x.noise_dps=0.01", "sensors.roll.bias_deg=0.01"],
                        {"peak_mass_rate_mps": "0x1.f4ed95964316ep+0",
                         "max_tracking_error_deg": "0x1.253727e019a44p-2",
                         "settling_time_s": "0x1.cdb298878bb66p+0",
                         "peak_mass_offset_m": "0x1.e45067dd7995bp-5"}),
    "dob": (["initial.wx_dps=0.3", "controller.kind=tlc_dob"],
            {"peak_mass_rate_mps": "0x1.ea60154838b1ap+0",
             "max_tracking_error_deg": "0x1.b931e875df4abp-3",
             "settling_time_s": "0x1.cc4c351fbf772p+0",
             "peak_mass_offset_m": "0x1.c9706f21e3e98p-5"}),
}


@jax.jit
def _metrics(p):
    return simulate.run(p)[:2]


@pytest.mark.slow
@pytest.mark.parametrize("case", list(_F2E564B))
def test_zero_rate_is_bitwise_the_engine_before_the_closure(case):
    sets, pinned = _F2E564B[case]
    values, status = _metrics(_params(NOMINAL, *SHORT, *sets, "controller.loop_closure=zero_rate"))
    assert int(status) == 0
    for key, hexval in pinned.items():
        assert float(values[key]) == float.fromhex(hexval), key


def _independent_authority_radps2(alt_m: float, speed_mps: float, alpha: float) -> float:
    """γ̈_max = ε r_max q S C_N / J_xx (docs/model.md §8), from ambiance's density and the
    default vehicle's numbers written out here: ε = m/(M+m) = 0.1, r_max = 0.5 m, S = π 0.6²,
    J_xx = 150 kg m² (mass centred), the body normal force C_N = C_L cos α + C_D sin α with
    C_L = 1.94 α, C_D = 0.08 + 0.91 α² (the Newtonian cone of docs/model.md §9)."""
    rho = float(ambiance.Atmosphere(alt_m).density[0])
    q = 0.5 * rho * speed_mps**2
    c_n = 1.94 * alpha * np.cos(alpha) + (0.08 + 0.91 * alpha**2) * np.sin(alpha)
    return 0.1 * 0.5 * q * np.pi * 0.6**2 * c_n / 150.0


def test_capture_bandwidth_from_an_independent_authority():
    """ω_cap = κ γ̈_max/(2|γ̇_m|) against γ̈_max computed here from ambiance's atmosphere and
    the vehicle's numbers (not through tlc.nominal_roll_model); capped at ``capture_omega_max``
    for a vehicle at rest."""
    p = simulate.with_draws(_params(MAIN, "initial.wx_dps=3.0"))
    x0 = simulate.initial_state(p)
    m = simulate.first_reading(p, x0)
    w_cap = float(simulate.capture_omega_radps(p, x0, m))
    speed = float(np.linalg.norm(np.asarray(x0.vel_g_mps)))
    # the trim is against the air: α = α_trim exactly only in calm air (the main job's wind is
    # layered, drawn per sample; sample 0's key here), so the α at t = 0 is used instead
    v_b = np.asarray(dcm_ground_to_body(m.euler_rad) @ m.vel_g_mps)
    alpha = float(np.arctan2(-v_b[1], v_b[0]))
    accel = _independent_authority_radps2(50_000.0, speed, alpha)
    rate = abs(float(euler_rates(m.euler_rad, m.omega_radps)[2]))
    expected = min(5.0, 0.08 * accel / (2.0 * rate))
    np.testing.assert_allclose(w_cap, expected, rtol=_AUTHORITY_RTOL)
    assert 0.5 < w_cap < 5.0  # the capture is slower than the 5 rad/s shaping here
    at_rest = simulate.with_draws(_params(MAIN))
    x0 = simulate.initial_state(at_rest)
    assert float(simulate.capture_omega_radps(at_rest, x0,
                                              simulate.first_reading(at_rest, x0))) == 5.0


def test_capture_feedforward_is_kappa_r_max_at_t0():
    """The capture filter starts at γ̄̈ = −2ω_cap γ̇_m: its feed-forward r̄(0) asks κ r_max
    (the sizing rule of docs/model.md §7c), whatever the entry roll rate."""
    for rate in (1.0, 3.0, 10.0):
        p, x0, d0, m, ref = _start(_params(MAIN, f"initial.wx_dps={rate}"))
        w_cap = float(d0.capture_omega_radps)
        rate_m = float(euler_rates(m.euler_rad, m.omega_radps)[2])
        np.testing.assert_allclose(float(ref.gamma_ddot), -2.0 * w_cap * rate_m, rtol=1e-8)
        assert w_cap < 5.0


@pytest.mark.parametrize("closure,captured", [("zero_rate", False), ("bumpless", True)])
def test_a_3_dps_entry_roll_rate_at_50km(closure, captured):
    """The main job's nominal vehicle at 50 km with ω_x = 3 °/s: the zero-rate start puts the
    mass into its rate limit and loses the roll; the bumpless closure with its capture phase
    arrests it with the mass under 0.1 m (docs/findings.md)."""
    p = _params(MAIN, "initial.wx_dps=3.0", f"controller.loop_closure={closure}",
                "sim.duration_s=2.0", "command.trigger=time", "command.time_s=10.0")
    values, status = _metrics(p)
    if captured:
        assert float(values["peak_mass_offset_m"]) < 0.1
        assert np.isnan(float(values["onset_s"]))
    else:
        assert float(values["peak_mass_offset_m"]) > 0.45
        assert float(values["onset_s"]) < 0.2


def test_onset_phase_labels_the_capture_window():
    """An onset before ``capture_end_s`` is a failure to capture; after it and before the
    command, ``before_command``; after the command, ``after_command`` (docs/model.md §10a)."""
    from marv_jax.model import metrics

    nan = float("nan")
    labels = metrics.labels({"onset_s": np.array([0.1, 2.0, 5.0, nan, 0.5]),
                             "command_time_s": np.array([3.0, 3.0, 3.0, nan, nan]),
                             "onset_cause_code": np.array([1.0, 2.0, 1.0, 0.0, 2.0]),
                             "capture_end_s": np.array([1.0, 1.0, 1.0, 1.0, 1.0])})
    assert list(labels["onset_phase"]) == ["capture", "before_command", "after_command", "none",
                                           "capture"]
