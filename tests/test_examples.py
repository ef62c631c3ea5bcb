"""The example plug-in package (examples/marv_lqr, issue 29 item 5) and the notebook that flies
it (notebooks/own_autopilot.ipynb, item 4). The package's own tests (its LQR against
python-control) are in examples/marv_lqr/tests, on the suite's testpaths."""

from __future__ import annotations

import importlib
import importlib.util
import sys
import tomllib
from pathlib import Path

import nbformat
import pytest
import support
import yaml

ROOT = Path(__file__).resolve().parents[1]
EXAMPLE = ROOT / "examples" / "marv_lqr"
NOTEBOOK = ROOT / "notebooks" / "own_autopilot.ipynb"
_KERNEL_TIMEOUT_S = 600  # one cell compiles three campaign programs on a cold 2-core machine


@pytest.fixture(scope="module")
def importable():
    """The plug-in's module, from its source folder when it is not installed."""
    if importlib.util.find_spec("marv_lqr") is None and str(EXAMPLE / "src") not in sys.path:
        sys.path.insert(0, str(EXAMPLE / "src"))
    return importlib.import_module("marv_lqr.lqr")


def test_the_entry_point_names_the_law(importable):
    """pyproject's entry point in the group marv_jax.autopilots names ScheduledLQR, which
    follows the protocol (marv_jax.model.autopilot.Autopilot)."""
    from marv_jax.model.autopilot import Autopilot

    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())
    target = meta["project"]["entry-points"]["marv_jax.autopilots"]["lqr_roll"]
    module, name = target.split(":")
    law = getattr(importlib.import_module(module), name)()
    assert isinstance(law, Autopilot) and law.n_states == 0


def test_the_campaign_and_its_bounds_load_and_the_workflow_gates_them(importable):
    """The example's campaign validates (its plug-in imported, its gains known), its bounds file
    parses, and the hosted-CI workflow runs marv run and marv check on those two files."""
    from marv_jax.analysis import check
    from marv_jax.scenario import config

    c = config.load_campaign(EXAMPLE / "campaigns" / "lqr_quickstart.yaml")
    assert c.controller.kind.value == "plugin" and c.samples == 64
    assert check.load_bounds(EXAMPLE / "campaigns" / "bounds.yaml")
    flow = yaml.safe_load((EXAMPLE / ".github" / "workflows" / "roll-gate.yml").read_text())
    steps = " ".join(s.get("run", "") for s in flow["jobs"]["gate"]["steps"])
    assert "marv run campaigns/lqr_quickstart.yaml" in steps
    assert "marv check results/lqr_quickstart --bounds campaigns/bounds.yaml" in steps


@pytest.mark.slow
def test_the_own_autopilot_notebook_executes(tmp_path):
    """notebooks/own_autopilot.ipynb end to end (nbclient): 4 samples of 2 s of the plug-in's
    campaign and of the built-in TLC's on the same samples, the design checked against
    python-control, the bounds gated, one flight of each."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    env = {"MARV_NB_SAMPLES": "4", "MARV_NB_DURATION_S": "2", "MARV_NB_OUT": str(tmp_path / "o"),
           "JAX_PLATFORMS": "cpu"}
    seconds = support.execute_notebook(nb, env, ROOT, _KERNEL_TIMEOUT_S)
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.get("outputs", [])]
    assert not [o for o in outputs if o.get("output_type") == "error"]
    text = " ".join(str(o.get("text", "")) + str(o.get("data", {}).get("text/plain", ""))
                    for o in outputs)
    assert "marv_lqr.lqr:ScheduledLQR" in text and "failed runs: LQR" in text
    assert (tmp_path / "o" / "manifest.json").is_file()
    assert seconds < _KERNEL_TIMEOUT_S
