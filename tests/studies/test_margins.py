"""Linear stability margins of the roll loop from the 6-DOF model (marv_jax/studies/margins.py).

Validated against python-control on the linear loop of docs/model.md §6 (servo + TLC error
dynamics, a₁ = a₂ = 0):

  (a) broken at the mass command r_c:   L_a(s) = (λ₂ s + λ₁)/s² · S(s),
  (b) broken at the roll measurement γ, the rate path closed. With r_c = k₁ w + k₂ γ̇ (w the
      roll the law reads), r = S r_c, γ̈ = g_f r and k₁ = −λ₁/g_f, k₂ = −λ₂/g_f:
      γ = g_f S (k₁ w + k₂ s γ)/s²  ⇒  γ/w = −λ₁ S/(s² + λ₂ s S), so

                                      L_b(s) = λ₁ S(s) / (s² + λ₂ s S(s)),

  with the servo S(s) = ω_a²/(s² + 2ζ_aω_a s + ω_a²).
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import jax
import numpy as np
import pytest
from jax.flatten_util import ravel_pytree

from marv_jax import cli
from marv_jax.model import simulate
from marv_jax.scenario import config
from marv_jax.studies import margins

control = pytest.importorskip("control")

SCENARIO = "campaigns/paper_nominal.yaml"


@pytest.fixture(scope="module")
def paper():
    """The paper's nominal trajectory, every step kept (shared by the tests)."""
    return margins.fly(config.to_params(config.load_scenario(SCENARIO)))


def _servo(p):
    s = control.tf("s")
    wa, za = float(p.actuator.omega_a), float(p.actuator.zeta_a)
    return s, wa**2 / (s**2 + 2 * za * wa * s + wa**2)


def linear_loops(p, lam1, lam2):
    """(L_a, L_b) of the module docstring as python-control transfer functions."""
    s, S = _servo(p)
    L_a = (lam2 * s + lam1) / s**2 * S
    L_b = control.minreal(lam1 * S / (s**2 + lam2 * s * S), verbose=False)
    return L_a, L_b


def control_margins(L) -> dict:
    gm, pm, w_pc, w_gc = control.margin(L)
    return {"gm_db": 20 * math.log10(gm), "pm_deg": pm, "w_gc_radps": w_gc,
            "w_pc_radps": w_pc, "dm_s": math.radians(pm) / w_gc}


def ours_of_tf(L, delay_s=0.0):
    """margins_of_loop of a python-control SISO system (its C sign flipped: our
    L = −C (sI − A)⁻¹ B − D)."""
    ss = control.ss(L)
    return margins.margins_of_loop(ss.A, ss.B[:, 0], -ss.C[0], D=-float(ss.D[0, 0]),
                                   delay_s=delay_s)


# --- the frequency-domain core, exactly -----------------------------------------------------------

@pytest.mark.parametrize("which", ["command", "measurement"])
def test_linear_loop_margins_match_python_control(which):
    """The crossing search on the §6 loops (a) and (b): GM, PM, ω_gc, ω_pc, SM and DM = PM/ω_gc
    as python-control computes them from the polynomials (to 1e-9)."""
    p = config.to_params(config.load_scenario(SCENARIO))
    L = linear_loops(p, 2500.0, 80.0)[0 if which == "command" else 1]
    ref = control_margins(L)
    ours = ours_of_tf(L)
    for key in ("gm_db", "pm_deg", "w_gc_radps", "w_pc_radps", "dm_s"):
        assert ours[key] == pytest.approx(ref[key], rel=1e-9), key
    assert ours["sm"] == pytest.approx(control.stability_margins(L)[2], rel=1e-7)
    # the §6 numbers: PM ≈ 46° with the crossover at ≈ 1.7 ω_n (docs/model.md §6)
    if which == "command":
        assert ref["pm_deg"] == pytest.approx(46.5, abs=0.1)
        assert ref["w_gc_radps"] == pytest.approx(85.1, abs=0.1)


def test_every_crossing_of_a_lightly_damped_loop():
    """A ζ = 0.001 resonance at 150 rad/s makes three gain and three phase crossovers: all are
    found (as python-control's exact polynomial roots), and the reported GM/PM are the least
    |log GM| / least |PM| ones, DM the least PM_i/ω_i."""
    p = config.to_params(config.load_scenario(SCENARIO))
    s = control.tf("s")
    wr = 150.0
    L = linear_loops(p, 2500.0, 80.0)[0] * ((s**2 + 2 * 0.05 * wr * s + wr**2)
                                            / (s**2 + 2 * 0.001 * wr * s + wr**2))
    GM, PM, _, w180, wc, _ = control.stability_margins(L, returnall=True)
    ours = ours_of_tf(L)
    cr = ours["crossings"]
    assert len(wc) == 3 and len(w180) == 3
    np.testing.assert_allclose(cr["gain_crossover_radps"], wc, rtol=1e-9)
    np.testing.assert_allclose(cr["pm_deg"], PM, rtol=1e-8)
    np.testing.assert_allclose(cr["phase_crossover_radps"], w180, rtol=1e-9)
    np.testing.assert_allclose(cr["gm_db"], 20 * np.log10(GM), rtol=1e-8)
    gm, pm = control.stability_margins(L)[:2]
    assert ours["gm_db"] == pytest.approx(20 * math.log10(gm), rel=1e-9)
    assert ours["pm_deg"] == pytest.approx(pm, rel=1e-9)
    assert ours["dm_s"] == pytest.approx(min(np.deg2rad(np.remainder(PM, 360)) / wc), rel=1e-9)


def test_delay_margin_of_the_linear_loop():
    """DM = PM/ω_gc (python-control's PM and ω_gc), and a delay of DM puts the crossover on −1."""
    p = config.to_params(config.load_scenario(SCENARIO))
    L = linear_loops(p, 2500.0, 80.0)[0]
    ref = control_margins(L)
    ours = ours_of_tf(L)
    assert ours["dm_s"] == pytest.approx(ref["dm_s"], rel=1e-9)
    at_dm = ours_of_tf(L, delay_s=ours["dm_s"])
    assert abs(at_dm["pm_deg"]) < 1e-6
    assert at_dm["sm"] < 1e-6


# --- the 6-DOF model against the linear loop ------------------------------------------------------

# Conditions where the linear loop applies: a₁, a₂ ≪ λ (|a| < 0.05 against λ₁ = 2500, λ₂ = 80),
# the aerodynamic roll damping small (∂ω̇_x/∂ω_x ≈ −0.03 1/s against λ₂ = 80) and the mass
# centred with no roll rate (before the 200 kPa command, and after the manoeuvre has settled).
# During the manoeuvre the 6-DOF margins move by up to ±4 dB / ±4.6° (measured at t = 12.8 and
# 13.6 s): the Coriolis roll torque −2µ r ṙ ω_x of the mass moving while the body rolls adds a
# phase lead or lag ∝ r ω_x to the plant. That is physics, not an error, and is left out here.
CONDITIONS = [{"at_q": 50e3}, {"at_q": 100e3}, {"at_q": 200e3}, {"at_time": 17.0}]

# Tolerances, from the differences measured on this trajectory at the conditions above (and at
# t = 2, 15, 16.9, 17.9 s), model − linear loop:
#   (a) GM +0.32…+0.50 dB, PM +0.44…+0.62°, ω_gc +0.52…+0.59 %, DM +0.38…+0.79 %;
#   (b) GM +0.11…+0.14 dB, PM +0.07…+0.67°, ω_gc −0.07…+0.08 %, DM +0.17…+0.90 %.
# Each tolerance is about 1.5–2× the largest difference. Where the differences come from (a):
# the law's own dependence on the mass position (∂r_c/∂r ≈ −0.008 m/m: r̄ holds f_f, whose
# nominal ω̇_y includes the pitch moment ε r F_x of the mass) gives ≈ 0.37 dB and 0.43°; the
# pitch coupling r → ω_y (ε r F_x) and back into roll makes the plant's gain 0.9 % higher than
# g_f/s² near crossover (the rest); see test_difference_is_the_mass_position_feedback.
TOL = {"command": {"gm_db": 0.8, "pm_deg": 1.0, "w_gc_radps": 0.01, "dm_s": 0.015},
       "measurement": {"gm_db": 0.3, "pm_deg": 1.0, "w_gc_radps": 0.003, "dm_s": 0.015}}


@pytest.mark.parametrize("where", CONDITIONS, ids=lambda w: "_".join(f"{k}{v:g}"
                                                                        for k, v in w.items()))
@pytest.mark.slow
def test_model_margins_match_linear_loop(paper, where):
    i = margins.condition_index(paper, **where)
    c = margins.flight_condition(paper, i)
    assert abs(c["a1"]) < 0.05 and abs(c["a2"]) < 0.05
    assert abs(c["mass_z_m"]) < 0.01 and abs(c["roll_rate_radps"]) < 0.01
    loops = dict(zip(margins.BREAKS, linear_loops(paper.p, c["lambda1"], c["lambda2"]),
                     strict=True))
    for b in margins.BREAKS:
        ours = margins.loop_margins(paper, index=i, break_at=b)
        assert ours["closed_loop_unstable"] == 0
        assert not any(ours["limits"].values())
        ref = control_margins(loops[b])
        tol = TOL[b]
        assert ours["gm_db"] == pytest.approx(ref["gm_db"], abs=tol["gm_db"]), b
        assert ours["pm_deg"] == pytest.approx(ref["pm_deg"], abs=tol["pm_deg"]), b
        assert ours["w_gc_radps"] == pytest.approx(ref["w_gc_radps"], rel=tol["w_gc_radps"]), b
        assert ours["dm_s"] == pytest.approx(ref["dm_s"], rel=tol["dm_s"]), b


def test_difference_is_the_mass_position_feedback(paper):
    """At 200 kPa, with the law's gains on everything but γ and ω_x zeroed (the ideal TLC law
    on the 6-DOF plant), the model's margins at (a) come within 0.15 dB, 0.1° and 0.4 % of the
    linear loop's (measured: 0.084 dB, 0.003°, 0.21 %); the law's ∂r_c/∂r term alone moves
    them by ≈ 0.37 dB and 0.43°."""
    i = margins.condition_index(paper, at_q=200e3)
    c = margins.flight_condition(paper, i)
    loop = margins.linear_loop(paper, index=i, break_at="command")
    keep = [loop.labels.index(n) for n in ("euler_rad[2]", "omega_radps[0]")]
    K = np.zeros_like(loop.C)
    K[keep] = loop.C[keep]
    ideal_law = margins.margins_of_loop(loop.A, loop.B, K)
    ref = control_margins(linear_loops(paper.p, c["lambda1"], c["lambda2"])[0])
    assert ideal_law["gm_db"] == pytest.approx(ref["gm_db"], abs=0.15)
    assert ideal_law["pm_deg"] == pytest.approx(ref["pm_deg"], abs=0.1)
    assert ideal_law["w_gc_radps"] == pytest.approx(ref["w_gc_radps"], rel=0.004)
    full = margins.margins_of_loop(loop.A, loop.B, loop.C)
    K_r = loop.C.copy()
    K_r[loop.labels.index("mass_pos_m[1]")] = 0.0
    without_r = margins.margins_of_loop(loop.A, loop.B, K_r)
    assert 0.25 < full["gm_db"] - without_r["gm_db"] < 0.5
    assert 0.3 < full["pm_deg"] - without_r["pm_deg"] < 0.6


@pytest.mark.parametrize("b", margins.BREAKS)
def test_extra_delay_lowers_phase_margin_by_omega_tau(paper, b):
    """A pure delay τ: the gain crossover stays, PM(τ) = PM − ω_gc τ exactly, DM(τ) = DM − τ."""
    i = margins.condition_index(paper, at_q=200e3)
    base = margins.loop_margins(paper, index=i, break_at=b)
    for tau in (0.001, 0.002, 0.005):
        m = margins.loop_margins(paper, index=i, break_at=b, extra_delay_s=tau)
        assert m["w_gc_radps"] == pytest.approx(base["w_gc_radps"], rel=1e-10)
        assert m["pm_deg"] == pytest.approx(
            base["pm_deg"] - math.degrees(base["w_gc_radps"] * tau), abs=1e-7)
        assert m["dm_s"] == pytest.approx(base["dm_s"] - tau, abs=1e-10)


def test_model_delay_margin_against_pade(paper):
    """The model's DM at (a), 200 kPa, checked on the closed loop itself: with a 10th-order Padé
    delay the loop is stable at 0.97 DM and unstable at 1.03 DM (python-control's feedback, and
    margins' own delayed closed-loop count); and a delay of DM puts the crossover on −1."""
    i = margins.condition_index(paper, at_q=200e3)
    loop = margins.linear_loop(paper, index=i, break_at="command")
    m = margins.margins_of_loop(loop.A, loop.B, loop.C)
    G = control.ss(loop.A, loop.B[:, None], -loop.C[None, :], 0.0)  # L = G (negative feedback)
    for factor, stable in ((0.97, True), (1.03, False)):
        num, den = control.pade(factor * m["dm_s"], 10)
        cl = control.feedback(G * control.tf(num, den), 1)
        poles = control.poles(cl)
        # the frozen trajectory modes sit at |Re| < 1e-2 either way; the loop's own modes decide
        fast = poles[np.abs(poles) > 1.0]
        assert (fast.real.max() < 0) == stable, (factor, fast.real.max())
        ours = margins.margins_of_loop(loop.A, loop.B, loop.C, delay_s=factor * m["dm_s"])
        assert (ours["closed_loop_unstable"] == 0) == stable
    at_dm = margins.margins_of_loop(loop.A, loop.B, loop.C, delay_s=m["dm_s"])
    assert abs(at_dm["pm_deg"]) < 1e-6


# --- the linearisation itself ---------------------------------------------------------------------

@pytest.mark.slow
def test_both_breaks_close_to_the_simulators_closed_loop(paper):
    """Closing either break gives A + B C = the Jacobian of the simulator's own closed-loop
    vector field (continuous law, reference held: the filter states' columns dropped)."""
    i = margins.condition_index(paper, at_time=13.6)  # mid-manoeuvre: r, ṙ, ω_x, e ≠ 0
    p = paper.p
    x, d = margins._at(paper.states, i), margins._at(paper.carry, i)
    t = np.asarray(paper.t_s[i])
    z0, unravel = ravel_pytree(x)
    J = jax.jacfwd(lambda z: ravel_pytree(simulate.vector_field(p, unravel(z), t, d)[0])[0])(z0)
    idx = margins._kept_indices(x)
    J = np.asarray(J)[np.ix_(idx, idx)]
    for b in margins.BREAKS:
        loop = margins.linear_loop(paper, index=i, break_at=b)
        A_cl = loop.A + np.outer(loop.B, loop.C)
        np.testing.assert_allclose(A_cl, J, rtol=1e-9, atol=1e-9 * np.abs(J).max())


@pytest.mark.slow
def test_disturbance_observer_is_in_the_loop(paper):
    """tlc_dob: the observer's two states are kept and its rates assembled into both breaks
    (closing either gives the simulator's closed-loop Jacobian, observer rows included). With
    the exact nominal model the observer is transparent at the mass command (its estimate
    does not see r_c: the margins at (a) are the plain TLC's to 0.05°)."""
    sc = config.load_scenario(SCENARIO, ["controller.kind=tlc_dob", "sim.duration_s=13"])
    tr = margins.fly(config.to_params(sc))
    i = margins.condition_index(tr, at_time=12.8)  # mid-manoeuvre: the observer states ≠ 0
    x, d = margins._at(tr.states, i), margins._at(tr.carry, i)
    z0, unravel = ravel_pytree(x)
    J = jax.jacfwd(lambda z: ravel_pytree(
        simulate.vector_field(tr.p, unravel(z), np.asarray(tr.t_s[i]), d)[0])[0])(z0)
    idx = margins._kept_indices(x)
    J = np.asarray(J)[np.ix_(idx, idx)]
    for b in margins.BREAKS:
        loop = margins.linear_loop(tr, index=i, break_at=b)
        assert loop.A.shape == (18, 18) and loop.labels[-2:] == ["ctrl[4]", "ctrl[5]"]
        np.testing.assert_allclose(loop.A + np.outer(loop.B, loop.C), J, rtol=1e-9,
                                   atol=1e-9 * np.abs(J).max())
    a = margins.loop_margins(tr, at_q=200e3)
    b = margins.loop_margins(paper, at_q=200e3)
    assert a["pm_deg"] == pytest.approx(b["pm_deg"], abs=0.05)
    assert a["gm_db"] == pytest.approx(b["gm_db"], abs=0.05)


def test_frozen_filter_states_are_dropped(paper):
    loop = margins.linear_loop(paper, at_q=200e3)
    assert not any(lab.startswith("ctrl") for lab in loop.labels)
    assert loop.A.shape == (16, 16) and loop.B.shape == (16,) and loop.C.shape == (16,)
    assert loop.limits == {"at_position_limit": False, "at_rate_limit": False}


def test_condition_selection(paper):
    i = margins.condition_index(paper, at_q=200e3)
    q = paper.signals["q_pa"]
    assert q[i] >= 200e3 > q[i - 1]
    assert margins.condition_index(paper, at_time=12.3837) == 12384
    for bad in ({"at_q": 1e9}, {"at_time": 99.0}, {}, {"at_q": 1e5, "at_time": 1.0}):
        with pytest.raises(config.ConfigError):
            margins.condition_index(paper, **bad)


@pytest.mark.slow
def test_sampled_and_sensed_scenarios_linearise():
    """A trajectory flown by a 500 Hz flight computer with a 2 ms roll-gyro lag: the continuous
    law is linearised (the computer's T_c/2 + τ_d is reported, not added); the lag is in the loop
    (the sensor-lag block is kept) and costs phase: ≈ ω_gc·2 ms·(the rate path's share)."""
    sc = config.load_scenario(SCENARIO, ["controller.rate_hz=500", "sensors.rate_x.lag_s=0.002"])
    p = config.to_params(sc)
    assert margins.flight_computer_delay_s(p) == pytest.approx(0.001)
    m = margins.loop_margins(p, at_q=200e3)
    assert m["state_size"] == 16 + 10  # the sensor-lag block
    assert 36.0 < m["pm_deg"] < 40.0  # 47.0° without the lag
    assert m["closed_loop_unstable"] == 0


# --- reports, rows and the command line -----------------------------------------------------------

def test_margins_along(paper):
    rows = margins.margins_along(paper, [4.0, 12.384])
    assert [r["t_s"] for r in rows] == [4.0, 12.384]
    for r in rows:
        for b in margins.BREAKS:
            assert r[f"{b}_pm_deg"] > 40 and r[f"{b}_gm_db"] > 10 and r[f"{b}_dm_s"] > 0.005


@pytest.mark.slow
def test_main_writes_json_and_refuses_bad_input(tmp_path, capsys):
    out = tmp_path / "m.json"
    assert cli.main(["margins", "campaigns/margins.yaml", "--at-q", "200000", "--delay", "0.002",
                     "--out", str(out)]) == 0
    rep = json.loads(out.read_text())
    assert set(rep["breaks"]) == set(margins.BREAKS)
    for key in ("t_s", "alt_m", "speed_mps", "q_pa", "alpha_deg", "g_f"):
        assert key in rep["condition"]
    assert rep["extra_delay_s"] == 0.002 and "frozen-time" in rep["method"]
    assert rep["breaks"]["command"]["pm_deg"] == pytest.approx(37.2, abs=1.0)
    text = capsys.readouterr().out
    assert "| command |" in text and "| measurement |" in text
    for argv in (["campaigns/margins.yaml", "--at-q", "1e9"],
                 ["campaigns/margins.yaml", "--at-time", "99"],
                 ["campaigns/margins.yaml", "--at-time", "1", "--delay", "-0.1"],
                 ["campaigns/no_such_file.yaml", "--at-q", "1e5"],
                 ["campaigns/margins.yaml", "--at-q", "1e5", "--set", "controller.bogus=1"]):
        assert cli.main(["margins", *argv]) == 2, argv
    assert "never reaches" in capsys.readouterr().err
    with pytest.raises(SystemExit) as usage:  # argparse: neither --at-time nor --at-q
        cli.main(["margins", "campaigns/margins.yaml"])
    assert usage.value.code == 2


def test_margins_yaml_is_the_paper_scenario():
    a = config.resolved_dict(config.load_scenario("campaigns/margins.yaml"))
    b = config.resolved_dict(config.load_scenario(SCENARIO))
    a.pop("name"), b.pop("name")
    a.pop("description", None), b.pop("description", None)
    assert a == b


def test_open_loop_has_no_loop(paper):
    p = dataclasses.replace(paper.p, controller=dataclasses.replace(paper.p.controller,
                                                                    kind="open_loop"))
    with pytest.raises(config.ConfigError, match="open_loop"):
        margins.loop_margins(p, at_time=1.0)


def test_marv_margins_command_line(tmp_path, capsys):
    """``marv margins`` is wired to this module: bad input exits 2 naming the key, nothing is
    written; --at-time and --at-q exclude each other (argparse: exit 2)."""
    from marv_jax import cli

    out = tmp_path / "m.json"
    scenario = str(Path(__file__).resolve().parents[2] / "campaigns" / "margins.yaml")
    assert cli.main(["margins", scenario, "--at-q", "2e5", "--set", "controller.zeta=-1",
                     "--out", str(out)]) == 2
    assert "controller.zeta" in capsys.readouterr().err and not out.exists()
    with pytest.raises(SystemExit) as exc:
        cli.main(["margins", scenario, "--at-q", "2e5", "--at-time", "3"])
    assert exc.value.code == 2
