"""docs/yaml.md lists every key: its reference tables are generated from the
schema by tools/yaml_reference.py, and this test fails when the file is not current."""

from __future__ import annotations

import re
from pathlib import Path

import yaml
from support import load_tool

from marv_jax.analysis import check
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
DOC = ROOT / "docs" / "yaml.md"


def _tool():
    return load_tool("yaml_reference")


def test_docs_yaml_is_current():
    text = DOC.read_text(encoding="utf-8")
    assert _tool().render(text) == text, "docs/yaml.md is stale: python tools/yaml_reference.py"
    assert _tool().main(["--check"]) == 0


def _documented() -> set[str]:
    return set(re.findall(r"^\| `([^`]+)` \|", DOC.read_text(encoding="utf-8"), re.M))


def test_every_key_is_in_the_reference():
    keys = _documented()
    missing = [p for p in config.scalar_paths() if p not in keys]
    assert not missing, missing
    for key in ("mass_command.y.offset_m", "controller.tvb_q_ref_pa", "controller.omega_n_min",
                "controller.dob_omega", "actuator.smooth", "controller.bandwidth", "samples",
                "dispersions[].pct", "outputs.histories.metric", "cases[].set",
                "bounds[].q", "bounds[].threshold"):
        assert key in keys, key
    for name, model in (("bounds[].", check.QuantileBound),
                        ("bounds[].", check.FailureProbabilityBound)):
        assert all(f"{name}{k}" in keys for k in model.model_fields)


def test_the_example_uses_only_real_keys():
    """The hand-written example block names keys the schema has (its values are examples)."""
    block = re.search(r"```yaml\n(.*?)```", DOC.read_text(encoding="utf-8"), re.S).group(1)
    data = yaml.safe_load(block)
    data.pop("cases")

    def walk(node, loc):
        known = config.known_keys(config.Scenario, loc)
        for key, value in node.items():
            assert known is not None and key in known, ".".join(map(str, (*loc, key)))
            if isinstance(value, dict):
                walk(value, (*loc, key))

    walk(data, ())
