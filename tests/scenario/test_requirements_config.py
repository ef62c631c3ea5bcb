"""A scenario's or campaign's ``requirements:`` (docs/model.md §10b): the schema, its checks
(each a ConfigError naming the key, with a did-you-mean hint where one is close), YAML → SI
of a threshold, the resolved dict and the config hash without requirements, and exit 2 at the
command line. No run: nothing here compiles."""

from __future__ import annotations

import copy
import math

import numpy as np
import pytest
from support import tiny, write_yaml

from marv_jax import cli
from marv_jax.model import types
from marv_jax.scenario import config
from marv_jax.store import layout

GOOD = {"name": "max_beta_after_cmd_deg", "signal": "beta", "reduce": "max_abs",
        "window": "after_command"}


def _campaign(*requirements, source="c.yaml"):
    d = tiny(requirements=list(requirements))
    return config.campaign_from_dict(copy.deepcopy(d), source)


def _error(*requirements) -> str:
    with pytest.raises(config.ConfigError) as err:
        _campaign(*requirements)
    return str(err.value)


def test_a_good_list_validates_and_converts_once():
    c = _campaign(GOOD, {"name": "beta_above_s", "signal": "beta", "reduce": "time_above",
                         "threshold": 2.0, "window": {"from_s": 0.1, "to_s": 0.4}})
    assert config.requirement_columns(c) == ["max_beta_after_cmd_deg", "beta_above_s"]
    reqs = config.to_params(c).requirements
    assert [r.reduce for r in reqs] == [types.RequirementReduce.MAX_ABS,
                                         types.RequirementReduce.TIME_ABOVE]
    assert [r.window for r in reqs] == [types.RequirementWindow.AFTER_COMMAND,
                                         types.RequirementWindow.SPAN]
    assert float(reqs[1].threshold_si) == pytest.approx(math.radians(2.0), rel=1e-15)  # deg → rad
    assert (float(reqs[1].from_s), float(reqs[1].to_s)) == (0.1, 0.4)


def test_without_requirements_the_resolved_dict_and_the_hash_are_those_before():
    plain = config.campaign_from_dict(tiny(), "c.yaml")
    empty = _campaign()
    assert "requirements" not in config.resolved_dict(plain)
    assert layout.config_hash(empty) == layout.config_hash(plain)
    assert layout.config_hash(_campaign(GOOD)) != layout.config_hash(plain)


def test_the_manifest_campaign_round_trips():
    c = _campaign(GOOD, {"name": "alpha_span_min_deg", "signal": "alpha", "reduce": "min",
                         "window": {"from_s": 0.0, "to_s": 0.2}})
    again = config.campaign_from_dict(layout.resolved_campaign(c), "manifest.json")
    assert layout.config_hash(again) == layout.config_hash(c)


@pytest.mark.parametrize("entry, key, words", [
    ({**GOOD, "signal": "betta"}, "requirements.0.signal", "did you mean 'beta'?"),
    ({**GOOD, "reduce": "max_ab"}, "requirements.0.reduce", "did you mean 'max_abs'?"),
    ({**GOOD, "window": "after_comand"}, "requirements.0.window",
     "did you mean 'after_command'?"),
    ({**GOOD, "reduce": "time_above", "name": "beta_s"}, "requirements.0",
     "time_above needs a 'threshold'"),
    ({**GOOD, "threshold": 1.0}, "requirements.0", "for reduce: time_above only"),
    ({**GOOD, "window": {"from_s": 0.3, "to_s": 0.3}}, "requirements.0.window",
     "must be before to_s"),
    ({**GOOD, "window": {"from_s": 0.3, "to": 0.4}}, "requirements.0.window", "to_s"),
    ({**GOOD, "name": "max_beta"}, "requirements.0", "end the name with '_deg'"),
    ({**GOOD, "reduce": "integral"}, "requirements.0", "end the name with '_deg_s'"),
    ({**GOOD, "name": "Max-Beta_deg"}, "requirements.0.name", "pattern"),
    ({**GOOD, "colour": "red"}, "requirements.0", "has no key 'colour'"),
])
def test_a_bad_entry_is_an_error_at_its_key(entry, key, words):
    msg = _error(entry)
    assert f"key '{key}" in msg and words in msg, msg


def test_a_duplicate_or_a_built_in_name_is_an_error_at_its_name():
    msg = _error(GOOD, {**GOOD, "signal": "alpha"})
    assert "key 'requirements.1.name'" in msg and "also the name of requirements[0]" in msg
    msg = _error({**GOOD, "name": "max_beta_deg"})
    assert "key 'requirements.0.name'" in msg and "a row column already" in msg


def test_a_span_after_the_flight_is_an_error():
    msg = _error({**GOOD, "window": {"from_s": 0.5, "to_s": 2.0}})  # tiny flies 0.5 s
    assert "key 'requirements.0.window.from_s'" in msg and "holds no sample" in msg


def test_every_signal_has_a_unit_and_a_scan_signal():
    assert set(types.SIGNAL_UNITS) == set(types.RequirementSignal)
    for signal, (key, unit, factor) in types.SIGNAL_UNITS.items():
        assert key is None or key.endswith(("_rad", "_radps", "_m", "_mps", "_n", "_w", "_pa",
                                            "mach"))
        angle = key is None or key.endswith(("_rad", "_radps"))
        assert (factor == pytest.approx(180 / np.pi)) == angle, signal
        assert unit in ("deg", "dps", "m", "mps", "n", "w", "pa", ""), signal


def test_a_bad_requirement_is_exit_2_at_the_command_line(tmp_path, capsys):
    path = write_yaml(tmp_path / "bad.yaml", tiny(requirements=[{**GOOD, "signal": "betta"}]))
    assert cli.main(["run", str(path), "--out", str(tmp_path / "out"), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert "requirements.0.signal" in err and "did you mean 'beta'?" in err
    assert not (tmp_path / "out").exists()
