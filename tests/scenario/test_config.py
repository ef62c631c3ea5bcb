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
    # at the 1 ms step the hashes were pinned at: since 2026-12-24 (night) the campaigns ship the
    # step marv converge chose (2 ms), the only change to their content
    c = config.load_campaign(ROOT / path, ["sim.dt_s=0.001"])
    assert layout.config_hash(c) == PINNED_HASHES[path]
    assert config.load_campaign(ROOT / path).sim.dt_s == 0.002


def _uses_of_config() -> dict[str, set[str]]:
    """Every name the project (the package, its tests, tools and benchmarks) takes from the
    config package: ``config.X`` where ``config`` is bound to it, and ``from … config import X``
    → the files that do."""
    import ast

    uses: dict[str, set[str]] = {}
    package = ROOT / "marv_jax" / "scenario" / "config"
    for folder in ("marv_jax", "tests", "tools", "benchmarks"):
        for path in sorted((ROOT / folder).rglob("*.py")):
            if path.is_relative_to(package):
                continue  # the package itself
            tree = ast.parse(path.read_text(encoding="utf-8"))
            aliases = set()
            for node in ast.walk(tree):
                if isinstance(node, ast.ImportFrom) and node.module == "marv_jax.scenario":
                    aliases |= {a.asname or a.name for a in node.names if a.name == "config"}
                elif isinstance(node, ast.ImportFrom) and node.module == "marv_jax.scenario.config":
                    for a in node.names:
                        uses.setdefault(a.name, set()).add(str(path.relative_to(ROOT)))
                elif isinstance(node, ast.Import):
                    aliases |= {a.asname for a in node.names
                                if a.name == "marv_jax.scenario.config" and a.asname}
            for node in ast.walk(tree):
                if (isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name)
                        and node.value.id in aliases and not node.attr.startswith("__")):
                    uses.setdefault(node.attr, set()).add(str(path.relative_to(ROOT)))
    return uses


def test_every_name_the_project_takes_from_config_is_public():
    """Each ``config.X`` of the project is a name of the package's public face (``__all__``),
    none a private one."""
    uses = _uses_of_config()
    assert {"ConfigError", "load_campaign", "to_params", "Scenario"} <= set(uses)  # it looks
    missing = {name: sorted(files) for name, files in uses.items() if name not in config.__all__}
    assert not missing, f"names taken from config that are not in config.__all__: {missing}"


def test_the_public_names_resolve():
    for name in config.__all__:
        assert getattr(config, name) is not None, name
    assert len(set(config.__all__)) == len(config.__all__)


def test_the_architecture_names_every_module_of_the_package():
    """docs/architecture.md's scenario row says what each module of the package holds."""
    row = next(line for line in (ROOT / "docs" / "architecture.md").read_text().splitlines()
               if line.startswith("| 2 | `scenario/`"))
    modules = sorted(p.stem for p in (ROOT / "marv_jax" / "scenario" / "config").glob("*.py")
                     if p.stem != "__init__")
    assert [m for m in modules if f"`{m}`" not in row] == []
