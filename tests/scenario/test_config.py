"""The ``config`` package's public face: what a campaign hashes to, and every name the project
reaches through ``config.X`` or ``from marv_jax.scenario.config import X``."""

from __future__ import annotations

from pathlib import Path

import pytest

from marv_jax.scenario import config
from marv_jax.store import layout

ROOT = Path(__file__).resolve().parents[2]

# The config hashes of the shipped campaigns as main computed them before config.py became a
# package (commit 6cb7bc5: ``layout.config_hash(config.load_campaign(path))``). A campaign's
# identity is its results folder's: a refactor of the schema must leave it bitwise equal.
PINNED_HASHES = {
    "campaigns/quickstart.yaml":
        "13c5101d05f3659ea400e1c2530e4c97da30f76326ef6c2647c5971cab78a907",
    "campaigns/paper_dispersion.yaml":
        "db421119b5d2ce0bcdbb6d1657078f9f06656ad43484bc7e3849266fee9f943c",
}


@pytest.mark.parametrize("path", sorted(PINNED_HASHES))
def test_config_hash_is_unchanged(path):
    assert layout.config_hash(config.load_campaign(ROOT / path)) == PINNED_HASHES[path]
