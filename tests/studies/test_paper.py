"""Per-run metrics (docs/model.md §10) and the paper's cases (docs/model.md §8)."""

from __future__ import annotations

import re
from pathlib import Path

import control
import jax
import numpy as np
import pytest

from marv_jax import cli
from marv_jax.engine.problem import fly_scenario
from marv_jax.model import columns, metrics, simulate
from marv_jax.model.command import final_value_rad
from marv_jax.numerics.integrate import history_times
from marv_jax.scenario import config
from marv_jax.studies import cases

ROOT = Path(__file__).resolve().parents[2]
_ONLINE_TOL = 1e-12  # online vs history metrics: the same samples, the same float64 arithmetic
# The overshoot over the steps' dense output (docs/model.md §10) against scipy's Hermite spline
# through the saved samples: the online slope at a step's end is RK4's k₄, the spline's the
# roll rate at the next sample; they differ by the local error (≈ dt⁴|γ⁽⁵⁾|), so the peaks by
# ≈ dt·that: 1e-9 points is six orders above the measured 4e-16.
_DENSE_TOL_PCT = 1e-9
# The dense output's peak above the largest sample: ⅛ dt²|γ̈| at most, |γ̈| ≲ 50 °/s² at the
# nominal peak: 6e-6° = 1.6e-5 points of the 40° command (measured: 1.3e-8).
_INTERSAMPLE_PCT = 2e-5
_README_RTOL = 5e-4  # the README prints 4 significant digits
_DT = 1e-3


@pytest.fixture(scope="module")
def nominal():
    """paper_nominal.yaml, one run with every step saved."""
    sc = config.load_scenario(ROOT / "campaigns/paper_nominal.yaml")
    p = config.to_params(sc)
    m, status, hist = jax.jit(lambda p: simulate.run(p, save_every=1))(p)
    m = {k: float(v) for k, v in m.items()}
    x, sig = jax.device_get(hist)
    t = history_times(p.n_steps, p.dt_s, 1)
    return sc, p, m, int(status), t, sig


@pytest.mark.slow
def test_online_metrics_equal_history_metrics(nominal):
    sc, p, m, status, t, sig = nominal
    assert status == columns.STATUS["ok"]
    h = metrics.from_history(t, sig["roll_rad"], sig["roll_ref_rad"], t_cmd_s=m["command_time_s"],
                             roll0_rad=0.0, roll_final_rad=float(final_value_rad(p.command)),
                             t_end_s=p.n_steps * p.dt_s, roll_rate_radps=sig["roll_rate_radps"])
    for key, value in h.items():
        tol = _DENSE_TOL_PCT if key == "overshoot_pct" else _ONLINE_TOL
        if key == "overshoot_deg":
            tol = _DENSE_TOL_PCT * 0.4  # 1 point of the 40° command is 0.4°
        assert m[key] == pytest.approx(value, abs=tol), key
    sampled = metrics.from_history(t, sig["roll_rad"], sig["roll_ref_rad"],
                                   t_cmd_s=m["command_time_s"], roll0_rad=0.0,
                                   roll_final_rad=float(final_value_rad(p.command)),
                                   t_end_s=p.n_steps * p.dt_s)
    assert 0 < m["overshoot_pct"] - sampled["overshoot_pct"] < _INTERSAMPLE_PCT


def test_metrics_agree_with_python_control_step_info(nominal):
    sc, p, m, status, t, sig = nominal
    after = t >= m["command_time_s"]
    y = np.rad2deg(sig["roll_rad"][after])
    info = control.step_info(y, T=t[after] - m["command_time_s"], yfinal=40.0,
                             SettlingTimeThreshold=0.02, RiseTimeLimits=(0.1, 0.9))
    # python-control measures overshoot against yfinal exactly as docs/model.md §10 does (γ0 = 0),
    # over the samples; ours is over the steps' dense output, so above it by the peak between
    # two samples
    assert 0 <= m["overshoot_pct"] - info["Overshoot"] < _INTERSAMPLE_PCT
    # rise and settling: python-control takes the sample after the crossing or the last
    # out-of-band sample; ours takes the sample itself: one step apart at most
    assert m["rise_time_s"] == pytest.approx(info["RiseTime"], abs=1.01 * _DT)
    assert m["settling_time_s"] == pytest.approx(info["SettlingTime"], abs=1.01 * _DT)


FINDINGS = ROOT / "docs" / "findings.md"  # the paper's cases table lives there


def _readme_row(file: str, case: str, controller: str) -> dict:
    text = FINDINGS.read_text()
    header = next(line for line in text.splitlines() if line.startswith("| file | case |"))
    cols = [c.strip() for c in header.strip("|").split("|")]
    for line in text.splitlines():
        cells = [c.strip() for c in line.strip("|").split("|")]
        if cells[:3] == [file, case, controller]:
            return dict(zip(cols, cells, strict=True))
    raise AssertionError(f"docs/findings.md has no row for {file}/{case}/{controller}")


def _close(value: float, text: str) -> bool:
    if text == "nan":
        return np.isnan(value)
    return value == pytest.approx(float(text), rel=_README_RTOL, abs=1e-12)


def test_nominal_case_matches_readme(nominal):
    """A change that moves the nominal overshoot, settling or final error fails here."""
    sc, p, m, status, t, sig = nominal
    row = _readme_row("paper_nominal", "paper_nominal", "tlc")
    assert row["status"] == "ok"
    for key in ("overshoot_deg", "overshoot_pct", "rise_time_s", "settling_time_s",
                "steady_state_error_deg", "peak_mass_offset_m", "saturation_time_s"):
        assert _close(m[key], row[key]), (key, m[key], row[key])
    assert abs(m["final_error_deg"]) < 0.01  # settled within 0.01° of the 40° command


@pytest.mark.slow
def test_literal_case_saturates():
    """The paper's raw 40° step at 50 km: the mass is at its limit most of the run (model.md §8)."""
    (name, sc, nominal), *_ = config.load_cases(ROOT / "campaigns/paper_literal.yaml")
    row, df = fly_scenario(sc, nominal)
    assert name == "literal"
    assert row["saturation_time_s"] > 0.8 * sc.sim.duration_s
    assert row["rate_limit_time_s"] > 1.0
    assert row["peak_mass_offset_m"] >= sc.actuator.r_max_m
    assert row["status"] != "ok"
    readme = _readme_row("paper_literal", "literal", "tlc")
    assert _close(row["saturation_time_s"], readme["saturation_time_s"])


def test_design_model_raw_step_overshoot():
    """On its own design model (eq. 19, ideal actuator) the raw step with the pseudo-
    differentiators overshoots ≈ 21 %, not the paper's 1.75 %: γ̄̇(0⁺) = ω_diff Δγ drives it."""
    sc = config.load_scenario(ROOT / "campaigns/paper_ideal.yaml")
    row = cases.design_model_run(sc)
    readme = re.search(r"design model, raw step: overshoot ([0-9.]+) %",
                       FINDINGS.read_text())
    assert readme is not None
    assert row["overshoot_pct"] == pytest.approx(float(readme.group(1)), rel=5e-3)
    consistent = cases.design_model_run(config.load_scenario(
        ROOT / "campaigns/paper_ideal.yaml",
        ["command.shaped=true", "command.shaping_omega=50", "controller.reference=prefilter"]))
    assert consistent["overshoot_pct"] < 1e-6  # a consistent reference is tracked exactly


@pytest.mark.parametrize("override, key", [
    ("controller.omega_n=0", "controller.omega_n"),
    ("controller.omega_n=-5", "controller.omega_n"),
    ("controller.zeta=0", "controller.zeta"),
    ("command.profile=parabola", "command.profile"),
    ("controller.kind=lqr", "controller.kind"),
])
def test_bad_controller_settings_exit_2(override, key, capsys):
    code = cli.main(["simulate", str(ROOT / "campaigns/paper_nominal.yaml"), "--out",
                     "/nonexistent/never", "--set", override])
    err = capsys.readouterr().err
    assert code == 2
    assert f"--set {override}: key '{key}' (command line)" in err  # not the file's line
