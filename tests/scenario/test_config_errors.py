"""Bad input a new user writes: each is answered before JAX starts, with exit 2 and a
message that names the file (or the ``--set`` item), the key and what to write instead."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from marv_jax import cli
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
QUICKSTART = ROOT / "campaigns" / "quickstart.yaml"


@pytest.fixture(autouse=True)
def _keep_xla_flags(monkeypatch):
    """``cli.main`` sets the host device count in XLA_FLAGS in-process: restored after."""
    monkeypatch.setenv("XLA_FLAGS", os.environ.get("XLA_FLAGS", ""))


def _error(fn, *args) -> str:
    with pytest.raises(config.ConfigError) as info:
        fn(*args)
    return str(info.value)


# --- encodings (item 6) ---------------------------------------------------------------------

def test_a_cp1252_file_is_refused_with_its_byte_offset(tmp_path, capsys):
    path = tmp_path / "scenario.yaml"
    text = "name: caf\u00e9\ndescription: 40\u00b0 roll\n"
    path.write_bytes(text.encode("cp1252"))
    assert cli.main(["simulate", str(path), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and "byte offset 9" in err and "line 1" in err and "UTF-8" in err
    assert "Traceback" not in err and not (tmp_path / "out").exists()


def test_utf8_with_and_without_a_byte_order_mark_reads_alike(tmp_path):
    text = "name: caf\u00e9\nsim: {duration_s: 2.0}\n"
    plain, bom = tmp_path / "plain.yaml", tmp_path / "bom.yaml"
    plain.write_bytes(text.encode("utf-8"))
    bom.write_bytes(text.encode("utf-8-sig"))
    assert config.load_scenario(plain) == config.load_scenario(bom)
    assert config.load_scenario(bom).name == "caf\u00e9"


def test_the_offset_counts_the_byte_order_mark(tmp_path):
    path = tmp_path / "bom.yaml"
    path.write_bytes(b"\xef\xbb\xbfname: x\nd: \xe9\n")  # é in Latin-1 at byte 3 + 11
    msg = _error(config.read_yaml, path)
    assert "byte offset 14" in msg and "line 2" in msg


def test_a_utf16_file_is_refused(tmp_path):
    path = tmp_path / "wide.yaml"
    path.write_bytes("name: x\n".encode("utf-16"))
    assert "UTF-16" in _error(config.read_yaml, path)


# --- --tolerance in percent or in fractions (item 4) ----------------------------------------

@pytest.mark.parametrize(("text", "want"), [("99/90", (0.99, 0.90)), ("0.99/0.90", (0.99, 0.90)),
                                            ("95/95", (0.95, 0.95)), ("0.5/0.95", (0.5, 0.95))])
def test_tolerance_in_percent_or_fractions(text, want):
    cov, conf = cli._parse_tolerance(text)
    assert cov == pytest.approx(want[0], rel=1e-15) and conf == pytest.approx(want[1], rel=1e-15)


@pytest.mark.parametrize("text", ["0.99/90", "99/0.9", "1/90", "99/100", "150/90", "0/0.5",
                                  "99", "a/b"])
def test_tolerance_mixed_or_out_of_range_exits_2(tmp_path, capsys, text):
    assert cli.main(["report", str(tmp_path), "--tolerance", text]) == 2
    err = capsys.readouterr().err
    assert "--tolerance" in err and text in err and "percent" in err and "fractions" in err


# --- messages (item 10) ---------------------------------------------------------------------

@pytest.mark.parametrize(("sets", "words"), [
    (["initial.rol_deg=3"], ["'initial' has no key 'rol_deg'", "did you mean 'roll_deg'"]),
    (["initial.roll_rad=0.1"], ["did you mean 'roll_deg'", "degrees"]),
    (["initial.wx_radps=0.1"], ["did you mean 'wx_dps'"]),
    (["sensors.roll.bias_rad=0.1"], ["'sensors.roll' has no key", "'bias_deg'"]),
    (["seeed=3"], ["the top level has no key 'seeed'", "did you mean 'seed'"]),
    (["controller.kind=tlc_tvb"], ["kind: tlc with bandwidth: dynamic_pressure"]),
], ids=["typo", "rad-key", "radps-key", "nested-rad", "top-level", "tlc_tvb"])
def test_scenario_messages_say_what_was_meant(sets, words):
    msg = _error(config.load_scenario, NOMINAL, sets)
    assert msg.startswith(f"--set {sets[0]}")
    for w in words:
        assert w in msg


@pytest.mark.parametrize(("sets", "words"), [
    (["sampels=8"], ["did you mean 'samples'"]),
    (["outputs.histories.frist=2"], ["'outputs.histories' has no key 'frist'",
                                     "did you mean 'first'"]),
    (["dispersions.0.pctt=20"], ["'dispersions.0' has no key 'pctt'", "did you mean 'pct'"]),
    (["dispersions.13.path=wind.azimuth_rad"], ["did you mean 'wind.azimuth_deg'"]),
    (["dispersions.0.pct=-5"], ["key 'dispersions.0.pct' (command line)"]),
    (["dispersions.99.pct=5"], ["'dispersions' has 29 entries", "no entry 99"]),
    (["dispersions.pct=5"], ["'dispersions' is a list", "dispersions.0.pct"]),
], ids=["typo", "nested-typo", "dispersion-typo", "path-rad", "list-index", "index-past-end",
        "no-index"])
def test_campaign_messages_blame_the_set_item(sets, words):
    msg = _error(config.load_campaign, QUICKSTART, sets)
    assert msg.startswith(f"--set {sets[0]}") and str(QUICKSTART) not in msg
    for w in words:
        assert w in msg


def test_a_list_index_set_applies_to_that_entry_only():
    c = config.load_campaign(QUICKSTART, ["dispersions.0.pct=50"])
    base = config.load_campaign(QUICKSTART)
    assert c.dispersions[0].pct == 50.0 and base.dispersions[0].pct == 30.0
    assert c.dispersions[1:] == base.dispersions[1:]


def test_a_list_index_set_into_a_scenario_is_blamed_on_the_set_item():
    msg = _error(config.load_scenario, NOMINAL, ["dispersions.0.pct=50"])
    assert msg.startswith("--set dispersions.0.pct=50") and str(NOMINAL) not in msg


# --- a dispersion's values validated as a fixed value is (item 5) ----------------------------

_TIME_GUST = ["gust.onset=time", "gust.onset_time_s=5"]


def test_a_fixed_gust_onset_after_the_flight_is_refused():
    msg = _error(config.load_campaign, QUICKSTART, _TIME_GUST[:1] + ["gust.onset_time_s=18"])
    assert "key 'gust.onset_time_s'" in msg and "never met" in msg


@pytest.mark.parametrize(("entry", "words"), [
    ("15={path: gust.onset_time_s, dist: uniform, low: 0, high: 30}",
     ["key 'dispersions.15.high'", "largest value (gust.onset_time_s = 30)", "never met"]),
    ("15={path: gust.onset_time_s, dist: choice, values: [1, 20]}",
     ["key 'dispersions.15.values'", "gust.onset_time_s = 20"]),
    ("15={path: gust.onset_time_s, dist: normal, mean: 10, std: 4, truncate: 3}",
     ["key 'dispersions.15.truncate'", "gust.onset_time_s = 22"]),
    ("16={path: gust.length_m, dist: uniform, low: 150, high: 70000}",
     ["largest value (gust.length_m = 70000)", "longer than the flight"]),
], ids=["uniform", "choice", "normal", "gust-length"])
def test_a_dispersion_is_refused_where_its_value_would_be_as_fixed(entry, words):
    sets = _TIME_GUST + [f"dispersions.{entry}"]
    msg = _error(config.load_campaign, QUICKSTART, sets)
    for w in words:
        assert w in msg


def test_a_dispersion_inside_the_flight_is_accepted():
    sets = _TIME_GUST + ["dispersions.15={path: gust.onset_time_s, dist: uniform, low: 0, "
                         "high: 17}"]
    assert config.load_campaign(QUICKSTART, sets).dispersions[15].high == 17.0


def test_a_group_is_checked_at_its_joint_ends():
    """A group draws one factor: its paths reach their ends together, and are named so."""
    sets = ["sim.duration_s=1.0", "gust.length_m=3000",  # flown ≈ 7000 m, the pulse 6000 m
            "dispersions.16={group: air, paths: [gust.length_m, actuator.omega_a], "
            "dist: relative, pct: 50}"]
    msg = _error(config.load_campaign, QUICKSTART, sets)
    assert "largest value (gust.length_m = 4500, actuator.omega_a = 450)" in msg
    assert "key 'dispersions.16.pct'" in msg and "smallest" not in msg


def test_a_base_value_outside_the_dispersion_that_replaces_it_is_warned_about():
    c = config.load_campaign(QUICKSTART, ["gust.amplitude_mps=50"])
    lines = config.campaign_warning_lines(c, str(QUICKSTART), ["gust.amplitude_mps=50"])
    assert len(lines) == 1 and lines[0].startswith("--set gust.amplitude_mps=50")
    assert "outside the range [0, 30] of dispersions.15" in lines[0]
    inside = config.load_campaign(QUICKSTART, ["gust.amplitude_mps=20"])
    assert config.campaign_warnings(inside) == []


# --- a range implausible for its unit (item 4) ----------------------------------------------

@pytest.mark.parametrize(("entry", "words"), [
    ("22={path: initial.flight_path_deg, dist: normal, mean: -0.1745, std: 0.002, truncate: 3}",
     ["'initial.flight_path_deg'", "excludes the base value -10 deg", "radians"]),
    ("13={path: wind.azimuth_deg, dist: uniform, low: 0, high: 6.2832}",
     ["key 'dispersions.13.high'", "'wind.azimuth_deg'", "2 π", "write 360"]),
    ("26={path: initial.alpha_rate_dps, dist: uniform, low: -3.1416, high: 3.1416}",
     ["rad/s"]),
    ("20={path: initial.alt_m, dist: uniform, low: 49, high: 51}",
     ["excludes the base value 50000 m", "km"]),
], ids=["deg-in-rad", "azimuth-2pi", "dps-pi", "m-in-km"])
def test_a_range_in_another_unit_is_warned_about(entry, words):
    sets = [f"dispersions.{entry}"]
    lines = config.campaign_warning_lines(config.load_campaign(QUICKSTART, sets),
                                          str(QUICKSTART), sets)
    assert lines and lines[0].startswith(f"--set dispersions.{entry}")
    for w in words:
        assert w in lines[0]


def test_no_shipped_campaign_is_warned_about():
    for path in sorted((ROOT / "campaigns").glob("*.yaml")):
        if config.is_campaign_file(path):
            assert config.campaign_warnings(config.load_campaign(path)) == [], path


def test_marv_run_warns_of_the_unit_and_of_runs_that_all_fail_alike(tmp_path, capsys,
                                                                     monkeypatch):
    """``marv run`` prints the campaign's warnings before it starts, and after it a warning when
    every run ended with the same failure (the sweep is replaced by a synthetic folder)."""
    import types

    import support

    from marv_jax.engine import campaign

    def fake_run(c, out, **kw):
        support.make_results(Path(out), n=8, failures={"trigger_not_reached": 8},
                             histories=False)
        return types.SimpleNamespace(status="complete", chunks_done=[0], chunks_total=1,
                                     chunks_run=1, samples_run=8, interrupted=False,
                                     timings={"compile_s": 0.0})

    monkeypatch.setattr(campaign, "run_campaign", fake_run)
    path = support.write_yaml(tmp_path / "c.yaml", support.tiny(dispersions=[
        {"path": "initial.flight_path_deg", "dist": "uniform", "low": -0.2, "high": -0.15}]))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 0
    err = capsys.readouterr().err
    assert f"marv: warning: {path}: key 'dispersions.0.low'" in err and "radians" in err
    assert "all 8 runs" in err and "'trigger_not_reached'" in err


def test_common_failure_needs_every_run_alike(tmp_path):
    import support

    from marv_jax.store import results

    same = results.load_runs(support.make_results(tmp_path / "a", n=8, histories=False,
                                                  failures={"diverged": 8}))
    mixed = results.load_runs(support.make_results(tmp_path / "b", n=8, histories=False,
                                                   failures={"diverged": 7}))
    assert results.common_failure(same) == "diverged"
    assert results.common_failure(mixed) is None and results.common_failure(same[:1]) is None


def test_a_bounds_file_typo_says_what_was_meant(tmp_path):
    from marv_jax.analysis import check
    from marv_jax.store.results import ResultsError

    path = tmp_path / "bounds.yaml"
    path.write_text("bounds:\n  - {metric: overshoot_pct, statistic: quantile, q: 0.99,\n"
                    "     confidnce: 0.9, limit: 2.25}\n")
    with pytest.raises(ResultsError) as info:
        check.load_bounds(path)
    assert "key 'bounds.0.confidnce' (line 3)" in str(info.value)
    assert "did you mean 'confidence'?" in str(info.value)
