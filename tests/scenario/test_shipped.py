"""Every YAML the project ships under campaigns/ loads: a campaign validates (dispersions,
grid, flight-computer timing), a scenario validates, a bounds file parses."""

from __future__ import annotations

from pathlib import Path

import pytest

from marv_jax.analysis import check
from marv_jax.scenario import config

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = sorted(p for p in (ROOT / "campaigns").rglob("*.yaml") if "bounds" not in p.parts)


@pytest.mark.parametrize("path", SHIPPED, ids=[str(p.relative_to(ROOT)) for p in SHIPPED])
def test_shipped_yaml_validates(path):
    if config.is_campaign_file(path):
        c = config.load_campaign(path)
        assert c.samples > 0
    elif config.has_cases(path):
        assert config.load_cases(path)
    else:
        config.load_scenario(path)


@pytest.mark.parametrize("path", sorted((ROOT / "campaigns" / "bounds").glob("*.yaml")))
def test_shipped_bounds_parse(path):
    assert check.load_bounds(path)
