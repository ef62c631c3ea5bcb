"""Bad input a new user writes (issue 28): each is answered before JAX starts, with exit 2 and a
message that names the file (or the ``--set`` item), the key and what to write instead."""

from __future__ import annotations

from pathlib import Path

import pytest

from marv_jax import cli
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
NOMINAL = ROOT / "campaigns" / "paper_nominal.yaml"
QUICKSTART = ROOT / "campaigns" / "quickstart.yaml"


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
