"""Step convergence (docs/model.md §10): interpolated crossing times and ``marv converge``.

Cost, measured on the 2-core machine shared with other jobs (load average 7–9, so perhaps a
third of it idle): the nominal study 24 s (three single-run compiles), the quickstart gate 55 s
(two campaign-kernel compiles, 16 samples of 18 s at 1 and 0.5 ms); the rest is milliseconds.
"""

from __future__ import annotations

import dataclasses
import json
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest

from marv_jax import cli
from marv_jax.model import columns, metrics, simulate
from marv_jax.scenario import config
from marv_jax.studies import converge

ROOT = Path(__file__).resolve().parents[2]
_EXACT = 1e-15  # float64 round-off of one interpolation (|t| ≤ 1 s)
# The nominal crossing times at dt = 2 and 4 ms against 1 ms: measured 4 µs and 13 µs (rise),
# 1 µs and 8 µs (settling), 6e-8 s and 2e-7 s (command time); a time quantised to the step
# moved by whole steps (1–3 ms) here. 50 µs is dt/20 at the coarsest step.
_SMOOTH_S = 5e-5
_TRIGGER_S = 1e-6  # the interpolated q-trigger crossing: measured 2e-7 s at 4 ms


def test_crossing_time_interpolates_clips_and_falls_back():
    c = lambda *a: float(metrics.crossing_time_s(*map(np.float64, a)))  # noqa: E731
    assert c(1.0, 0.0, 2.0, 4.0, 1.0) == pytest.approx(1.25, abs=_EXACT)
    assert c(1.0, 4.0, 2.0, 0.0, 1.0) == pytest.approx(1.75, abs=_EXACT)  # falling through
    assert c(1.0, 2.0, 2.0, 4.0, 1.0) == 1.0  # already past the level: clipped to t0
    assert c(1.0, 0.0, 2.0, 0.5, 1.0) == 2.0  # not reached: clipped to t1
    assert c(-np.inf, 0.0, 2.0, 4.0, 1.0) == 2.0  # no earlier sample
    assert c(1.0, 3.0, 2.0, 3.0, 1.0) == 2.0  # flat: no line


def test_time_above_zero_is_the_lines_time_above_zero():
    """metrics.time_above_s on the four sign cases, the first sample and a non-finite excess."""
    t = lambda *a: float(metrics.time_above_s(*map(np.float64, a)))  # noqa: E731
    assert t(1.0, 1.0, 3.0, 2.0) == 2.0  # above throughout
    assert t(1.0, -1.0, 3.0, 0.0) == 0.0  # never above (0 is not above)
    assert t(1.0, -1.0, 3.0, 3.0) == pytest.approx(1.5, abs=_EXACT)  # up through 0 at t = 1.5
    assert t(1.0, 3.0, 3.0, -1.0) == pytest.approx(1.5, abs=_EXACT)  # down through 0 at 2.5
    assert t(-np.inf, 1.0, 3.0, 2.0) == 0.0  # no earlier sample: no interval yet
    assert t(1.0, np.nan, 3.0, 2.0) == 0.0 and t(1.0, 1.0, 3.0, np.inf) == 0.0  # not finite


# The interpolated time's error against the step count's on the sampled sine below: measured
# 0.003–0.04× at 100–400 samples a period (the count's error is O(h), this one O(h²)).
_BETTER_THAN_COUNT = 0.2


@pytest.mark.parametrize("level", [0.3, 0.7])
def test_time_above_a_sampled_sine_is_within_the_interpolation_bound(level):
    """The time above 0 of e(t) = sin t − s over one period, sampled with step h: each of the
    two crossings of the interpolated line is off by h²·max|e''|/(8|e'|) at most, to first
    order in h (the linear interpolant's error over its cell, divided by the slope), with
    |e''| ≤ 1 and |e'| = √(1 − s²) at the root: |error| ≤ h²/(4√(1 − s²)), O(h²), where the
    step count it replaced is off by O(h)."""
    exact = np.pi - 2.0 * np.arcsin(level)
    for n in (100, 200, 400):
        t = np.linspace(0.0, 2.0 * np.pi, n + 1)
        h = t[1] - t[0]
        e = np.sin(t) - level
        total = float(np.sum(metrics.time_above_s(t[:-1], e[:-1], t[1:], e[1:])))
        bound = h * h / (4.0 * np.sqrt(1.0 - level * level))
        assert abs(total - exact) <= bound, (n, total - exact, bound)
        count = float(np.sum(e[:-1] > 0)) * h  # the step count it replaced
        assert abs(total - exact) < _BETTER_THAN_COUNT * abs(count - exact), (n, total - exact,
                                                                            count - exact)


# paper_nominal's peak mass rate is 0.563 m/s; with ṙ_max at 0.520–0.521 m/s the 40° roll spends
# ≈ 62 ms at the limit (measured at 2 ms: 61.6–63.8 ms over 0.52–0.53 m/s, 2.2 ms less per
# 0.002 m/s). A step count at 2 ms would give most of these six 0.2 mm/s apart the same value.
_RATE_MAXES = np.linspace(0.520, 0.521, 6)


@pytest.mark.slow
def test_time_at_the_rate_limit_moves_smoothly_with_the_limit():
    """The time at the rate limit of one run, as ṙ_max rises in steps of 0.2 mm/s at dt = 2 ms:
    it falls strictly with every step (no two tie, as whole steps would) and is not on the step
    grid; the runs stay ok."""
    sc = config.load_scenario(ROOT / "campaigns/paper_nominal.yaml",
                              ["sim.dt_s=0.002", "sim.duration_s=15"])
    p = config.to_params(sc)

    def one(rate_max):
        q = dataclasses.replace(p, actuator=dataclasses.replace(p.actuator,
                                                                 rate_max_mps=rate_max))
        m, status, _ = simulate.run(q)
        return m["rate_limit_time_s"], status

    times, status = map(np.asarray, jax.jit(jax.vmap(one))(jnp.asarray(_RATE_MAXES)))
    assert (status == columns.STATUS["ok"]).all()
    assert (np.diff(times) < 0).all(), times
    assert 0.04 < times.min() and times.max() < 0.08, times
    off_grid = np.abs(times / 0.002 - np.round(times / 0.002))
    assert (off_grid > 1e-6).all(), times


@pytest.fixture(scope="module")
def nominal_by_dt():
    """paper_nominal (the command at q = 200 kPa, t ≈ 12.38 s, settled by ≈ 14.2 s) cut to
    15 s, at dt = 1, 2 and 4 ms."""
    out = {}
    for dt in (0.001, 0.002, 0.004):
        sc = config.load_scenario(ROOT / "campaigns/paper_nominal.yaml",
                                  [f"sim.dt_s={dt}", "sim.duration_s=15"])
        m, status, _ = jax.jit(lambda p: simulate.run(p))(config.to_params(sc))
        assert int(status) == columns.STATUS["ok"]
        out[dt] = {k: float(v) for k, v in m.items()}
    return out


@pytest.mark.slow
@pytest.mark.parametrize("key", ["rise_time_s", "settling_time_s", "command_time_s"])
def test_nominal_crossing_times_converge_smoothly_with_the_step(nominal_by_dt, key):
    """The crossing times move by microseconds between 1, 2 and 4 ms, less at 2 than at 4 ms:
    like the integration error, not like dt/2."""
    ref = nominal_by_dt[0.001][key]
    d2 = abs(nominal_by_dt[0.002][key] - ref)
    d4 = abs(nominal_by_dt[0.004][key] - ref)
    tol = _TRIGGER_S if key == "command_time_s" else _SMOOTH_S
    assert d2 < tol and d4 < tol, (key, d2, d4)
    assert d2 < d4, (key, d2, d4)
    # and they are not on the step grid any more
    assert abs(ref / 0.001 - round(ref / 0.001)) > 1e-6, (key, ref)


def test_bad_step_and_bad_tolerance_exit_2(tmp_path, capsys):
    # 3 ms does not divide the 4 ms turbulence tick: refused before anything runs
    assert cli.main(["converge", "campaigns/quickstart.yaml", "--samples", "8", "--dt",
                     "0.001,0.003", "--out", str(tmp_path / "a")]) == 2
    err = capsys.readouterr().err
    assert "--dt 0.003" in err and "tick_s" in err
    # the 500 Hz flight computer's 2 ms period: 4 ms is not a whole number of steps of it
    assert cli.main(["converge", "campaigns/paper_flight_software.yaml", "--samples", "8",
                     "--dt", "0.001,0.004", "--out", str(tmp_path / "b")]) == 2
    assert "--dt 0.004" in capsys.readouterr().err
    for args in (["--dt", "0.001"], ["--dt", "0.001,x"], ["--tol", "nonsense=1"],
                 ["--tol", "rise_time_s=-1"]):
        assert cli.main(["converge", "campaigns/quickstart.yaml", "--samples", "8",
                         "--out", str(tmp_path / "c"), *args]) == 2, args
    assert not (tmp_path / "c").exists()


def _rows(values: dict, status=("ok", "ok", "diverged")) -> pd.DataFrame:
    n = len(status)
    cols = {"sample_id": np.arange(n), "status": pd.array(list(status), dtype="string")}
    for m in converge.COMPARED:
        cols[m] = np.full(n, 1.0)
    for m, v in values.items():
        cols[m] = np.asarray(v, dtype=float)
    return pd.DataFrame(cols)


def test_compare_rows_counts_differences_over_healthy_runs_and_status_changes():
    ref = _rows({"rise_time_s": [1.0, 1.0, 9.0]})
    same = converge.compare_rows(ref, _rows({"rise_time_s": [1.0, 1.0005, 0.0]}),
                                 converge.tolerances())
    # the diverged sample is not compared; 0.5 ms is inside the 1 ms default
    assert same["metrics"]["rise_time_s"]["max_abs_diff"] == pytest.approx(5e-4, abs=_EXACT)
    assert same["metrics"]["rise_time_s"]["sample_id"] == 1 and same["broken"] == []
    worse = converge.compare_rows(ref, _rows({"rise_time_s": [1.0, 1.002, 9.0]},
                                             ("ok", "ok", "ok")), converge.tolerances())
    assert set(worse["broken"]) == {"rise_time_s", "status_mismatches", "failure_difference"}
    assert worse["status_mismatch_ids"] == [2]
    lenient = converge.tolerances(flags=["rise_time_s=none", "status_mismatches=1",
                                         "failure_difference=1"])
    assert converge.compare_rows(ref, _rows({"rise_time_s": [1.0, 1.002, 9.0]},
                                            ("ok", "ok", "ok")), lenient)["broken"] == []


def test_the_largest_passing_step_stops_at_the_first_broken_one():
    def study(broken):
        dts = [0.0005, 0.001, 0.002, 0.004]
        return {"dts": dts, "comparisons": {repr(d): {"broken": b}
                                            for d, b in zip(dts[1:], broken, strict=True)}}
    assert converge.largest_passing_dt(study([[], [], []])) == 0.004
    assert converge.largest_passing_dt(study([[], ["max_wind_mps"], []])) == 0.001
    assert converge.largest_passing_dt(study([["onset_s"], [], []])) == 0.0005


def test_accepted_steps_are_those_the_campaign_divides_into():
    """The main job's 500 Hz computer and its 2 ms INS tick refuse a 4 ms step (exit 2 there);
    the continuous world takes it."""
    assert converge.accepted_dts(ROOT / "campaigns/paper_dispersion.yaml",
                                 (0.0005, 0.001, 0.002, 0.004)) == [0.0005, 0.001, 0.002]
    assert converge.accepted_dts(ROOT / "campaigns/paper_continuous.yaml",
                                 (0.002, 0.004)) == [0.002, 0.004]


_STEP_CHOICE = ROOT / "benchmarks" / "step_choice.json"


def test_each_campaign_carries_the_step_converge_chose():
    """Every campaign benchmarks/step_choice.py studied carries the step it chose (the largest
    holding every tolerance against 0.5 ms), so a step is never set by hand past its evidence;
    a campaign it could not study (a scenario file, no dispersions) keeps 1 ms."""
    chosen = json.loads(_STEP_CHOICE.read_text())
    for path in sorted((ROOT / "campaigns").glob("*.yaml")):
        entry = chosen.get(str(path.relative_to(ROOT)))
        want = entry["choice_dt"] if entry else 0.001
        try:
            dt = config.load_campaign(path).sim.dt_s
        except config.ConfigError:  # a scenario file
            dt = config.load_scenario(path).sim.dt_s
        assert dt == want, path.name


@pytest.mark.slow
def test_the_shipped_step_agrees_with_half_a_millisecond_on_the_realistic_world(tmp_path,
                                                                                capsys):
    """The CI gate of the step: 16 quickstart samples (the main job's physics: layered wind and
    density, a gust, severe Dryden turbulence on its 4 ms tick, dispersed entry) at the step
    the campaign ships and at 0.5 ms agree within converge.DEFAULT_TOLERANCE, statuses
    included."""
    dt = config.load_campaign(ROOT / "campaigns/quickstart.yaml").sim.dt_s
    assert dt > 0.0005
    out = tmp_path / "conv"
    rc = cli.main(["converge", "campaigns/quickstart.yaml", "--samples", "16",
                   "--dt", f"0.0005,{dt!r}", "--out", str(out), "--quiet"])
    res = json.loads((out / "converge.json").read_text())
    cmp = res["comparisons"][repr(dt)]
    assert rc == 0 and res["ok"], (cmp["broken"], capsys.readouterr().out)
    assert cmp["status_mismatches"] == 0 and cmp["healthy_in_both"] >= 12
    assert cmp["metrics"]["rise_time_s"]["compared"] == cmp["healthy_in_both"]
    assert "| `rise_time_s` | 0.001 |" in (out / "converge.md").read_text()
    assert res["largest_passing_dt"] == dt
