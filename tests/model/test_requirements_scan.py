"""User requirements in the scan (docs/model.md §10b): each reduction of each window kind,
computed online in the running-metrics carry, against the same reduction computed in numpy from
the history of the same run saved at every step.

Tolerances: the history holds the signals at exactly the samples the scan folds (every step
boundary t_k = k·dt, k = 0 … n, the last one at t_end), and the window masks are the same
comparisons, so the extrema (a selection) and the time above a threshold (a count × dt) must
agree bitwise. The mean and the integral are the same sequence of float64 additions in the
same order (numpy's cumulative sum, which is sequential, not np.sum's pairwise sum); they are
held to 1e-13 relative, room only for XLA's freedom within one step's arithmetic (a fused
multiply-add), far below any physical difference (measured: bitwise equal too).
"""

from __future__ import annotations

import math

import jax
import numpy as np
import pytest

import marv_jax  # noqa: F401  (enables float64)
from marv_jax.model import columns, metrics, simulate, types
from marv_jax.numerics.integrate import history_times
from marv_jax.scenario import config

SUM_RTOL = 1e-13  # the sums: the same additions in the same order (see the module docstring)
DURATION_S, DT_S = 0.5, 0.001
TRIGGER_Q_PA = 1.02e6  # met between the first and the last sample (asserted below)

REQUIREMENTS = [
    {"name": "beta_max_abs_after_deg", "signal": "beta", "reduce": "max_abs",
     "window": "after_command"},
    {"name": "track_max_deg", "signal": "tracking_error", "reduce": "max"},
    {"name": "alpha_min_span_deg", "signal": "alpha", "reduce": "min",
     "window": {"from_s": 0.1, "to_s": 0.3}},
    {"name": "alpha_mean_before_deg", "signal": "alpha", "reduce": "mean",
     "window": "before_command"},
    {"name": "roll_rate_mean_dps", "signal": "roll_rate", "reduce": "mean"},
    {"name": "mass_integral_after_m_s", "signal": "mass_position", "reduce": "integral",
     "window": "after_command"},
    {"name": "roll_above_s", "signal": "roll", "reduce": "time_above", "threshold": 1.5},
    {"name": "q_max_pa", "signal": "dynamic_pressure", "reduce": "max"},
    {"name": "mass_rate_max_abs_span_mps", "signal": "mass_rate", "reduce": "max_abs",
     "window": {"from_s": 0.05, "to_s": 0.5}},
    {"name": "force_mean_n", "signal": "actuator_force", "reduce": "mean",
     "window": {"from_s": 0.2, "to_s": 0.25}},
    {"name": "mach_integral_s", "signal": "mach", "reduce": "integral"},
    {"name": "alpha_above_before_s", "signal": "alpha", "reduce": "time_above",
     "window": "before_command", "threshold": 4.95},  # α in 4.93 … 5.06°
]


def _scenario(requirements):
    return config.Scenario.model_validate({
        "initial": {"alt_m": 25000.0},
        "command": {"profile": "step", "final_deg": 3.0, "shaped": True, "shaping_omega": 15.0,
                    "trigger": "dynamic_pressure", "trigger_q_pa": TRIGGER_Q_PA},
        "sim": {"duration_s": DURATION_S, "dt_s": DT_S}, "requirements": requirements})


@pytest.fixture(scope="module")
def flown():
    """One run with every requirement, its history saved at every step."""
    sc = _scenario(REQUIREMENTS)
    p = config.to_params(sc)
    values, status, (_, sig) = jax.jit(lambda p: simulate.run(p, save_every=1))(p)
    t = history_times(sc.sim.n_steps, DT_S, 1)
    sig = {k: np.asarray(v) for k, v in sig.items()}
    return sc, p, jax.device_get(values), int(status), t, sig


def _signal_np(name: str, sig: dict) -> np.ndarray:
    key, _, _ = types.SIGNAL_UNITS[types.RequirementSignal(name)]
    return sig["roll_rad"] - sig["roll_ref_rad"] if key is None else sig[key]


def _reference(entry: dict, t: np.ndarray, sig: dict, t_cmd_s: float) -> float:
    """The requirement in numpy from the history (docs/model.md §10b): the window's samples
    (t < t_c, t ≥ t_c, from_s ≤ t < to_s), the extrema over all of them, the sums over those
    that start a step (all but the last, at t_end), rectangles × dt."""
    y = _signal_np(entry["signal"], sig)
    _, _, factor = types.SIGNAL_UNITS[types.RequirementSignal(entry["signal"])]
    window = entry.get("window", "whole")
    if isinstance(window, dict):
        win = (t >= window["from_s"]) & (t < window["to_s"])
    else:
        win = {"whole": np.ones_like(t, bool), "before_command": t < t_cmd_s,
               "after_command": t >= t_cmd_s}[window]
    steps = win & (np.arange(len(t)) < len(t) - 1)
    reduce = types.RequirementReduce(entry["reduce"])
    R = types.RequirementReduce
    if reduce == R.MAX_ABS:
        return np.max(np.abs(y[win])) * factor
    if reduce == R.MAX:
        return np.max(y[win]) * factor
    if reduce == R.MIN:
        return np.min(y[win]) * factor
    total = np.cumsum(y[steps])[-1] if steps.any() else 0.0
    if reduce == R.MEAN:
        return total / steps.sum() * factor
    if reduce == R.INTEGRAL:
        return total * DT_S * factor
    threshold = entry["threshold"] / factor
    return float(np.sum(y[steps] > threshold)) * DT_S


@pytest.mark.slow
def test_the_command_fires_inside_the_run(flown):
    """The trigger fires mid-run, so that before_command and after_command both hold samples
    and the sample where it fires (t_c interpolated in (t − dt, t]) is after the command."""
    _, _, values, status, t, sig = flown
    assert not columns.Status.from_code(status).fatal  # alive to the end: every sample folded
    t_cmd = float(values["command_time_s"])
    assert 0.05 < t_cmd < DURATION_S - 0.05
    assert sig["q_pa"][0] < TRIGGER_Q_PA < sig["q_pa"][-1]


@pytest.mark.slow
@pytest.mark.parametrize("entry", REQUIREMENTS, ids=[r["name"] for r in REQUIREMENTS])
def test_each_reduction_equals_numpy_on_the_saved_history(flown, entry):
    _, _, values, _, t, sig = flown
    got = float(values["requirements"][entry["name"]])
    want = float(_reference(entry, t, sig, float(values["command_time_s"])))
    assert math.isfinite(got), entry["name"]
    if types.RequirementReduce(entry["reduce"]) in (types.RequirementReduce.MEAN,
                                                    types.RequirementReduce.INTEGRAL):
        np.testing.assert_allclose(got, want, rtol=SUM_RTOL, atol=0.0, err_msg=entry["name"])
    else:
        assert got == want, (entry["name"], got, want)


@pytest.mark.slow
def test_the_sweep_program_gives_the_history_programs_values(flown):
    """Without a history (the sweep's program) the requirements are the same, bitwise."""
    _, p, values, _, _, _ = flown
    sweep, _, _ = jax.jit(lambda p: simulate.run(p))(p)
    sweep = jax.device_get(sweep)
    for r in REQUIREMENTS:
        assert float(sweep["requirements"][r["name"]]) == float(
            values["requirements"][r["name"]]), r["name"]


def test_no_requirements_add_no_leaf():
    """Without ``requirements:`` the parameters and the running carry have the leaves they had
    before requirements existed (so the compiled program is the one before)."""
    sc = _scenario([])
    p = config.to_params(sc)
    assert p.requirements == ()
    with_reqs = config.to_params(_scenario(REQUIREMENTS[:1]))
    assert (len(jax.tree_util.tree_leaves(with_reqs))
            == len(jax.tree_util.tree_leaves(p)) + 3)  # from_s, to_s, threshold_si
    plain = metrics.init_running(np.float64)
    assert plain.user == ()
    assert (len(jax.tree_util.tree_leaves(metrics.init_running(np.float64,
                                                               with_reqs.requirements)))
            == len(jax.tree_util.tree_leaves(plain)) + 2)


def test_an_empty_window_is_nan_for_an_extremum_and_zero_for_a_sum():
    """A window that holds no sample (nothing folded): extrema and mean NaN, integral and time
    above 0 (docs/model.md §10b)."""
    import jax.numpy as jnp

    reqs = config.to_params(_scenario([
        {"name": "a_deg", "signal": "beta", "reduce": "max_abs"},
        {"name": "b_deg", "signal": "beta", "reduce": "mean"},
        {"name": "c_deg_s", "signal": "beta", "reduce": "integral"},
        {"name": "d_s", "signal": "beta", "reduce": "time_above", "threshold": 1.0}])).requirements
    acc = metrics.init_requirements(reqs, jnp.float64)
    out = {k: float(v) for k, v in metrics.finalize_requirements(reqs, acc, DT_S).items()}
    assert math.isnan(out["a_deg"]) and math.isnan(out["b_deg"])
    assert out["c_deg_s"] == 0.0 and out["d_s"] == 0.0


@pytest.mark.slow
def test_one_flight_rows_carry_the_requirements(flown):
    """``marv simulate``'s row (``api.fly``): the requirements flat beside the metrics, equal
    to the scan's values (the same program: save_every 1)."""
    from marv_jax import api

    sc, _, values, _, _, _ = flown
    row, _ = api.fly(sc, save_every=1)
    assert "requirements" not in row
    for r in REQUIREMENTS:
        assert row[r["name"]] == float(values["requirements"][r["name"]]), r["name"]
