"""The overshoot notebook executes end to end (nbclient) against a small campaign.

With the campaign runner (``marv run``) present, the campaign is real: campaigns/quickstart.yaml,
16 samples, 2 s. Without it the notebook runs against a synthetic results directory, and
``test_notebook_ran_on_a_real_campaign`` is skipped with a message saying so.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import nbformat
import pytest
from support import execute_notebook, make_results

from marv_jax import cli

ROOT = Path(__file__).resolve().parents[2]
NOTEBOOK = ROOT / "notebooks" / "overshoot_histograms.ipynb"
CAMPAIGN = ROOT / "campaigns" / "quickstart.yaml"
_KERNEL_TIMEOUT_S = 300


def _has_runner() -> bool:
    sub = next(a for a in cli.build_parser()._actions if a.dest == "command")
    return "run" in sub.choices


@pytest.fixture(scope="module")
def executed(tmp_path_factory):
    """(kind, results dir, executed notebook, seconds): kind 'real' or 'synthetic'."""
    tmp = tmp_path_factory.mktemp("nb")
    if _has_runner():
        out = tmp / "quickstart"
        proc = subprocess.run([sys.executable, "-m", "marv_jax.cli", "run", str(CAMPAIGN),
                               "--out", str(out), "--samples", "16", "--set",
                               "sim.duration_s=2"], capture_output=True, text=True,
                              cwd=ROOT, timeout=240)
        assert proc.returncode == 0, proc.stdout + proc.stderr
        kind = "real"
    else:
        out = make_results(tmp / "synthetic", 64, failures={"not_settled": 3})
        kind = "synthetic"
    nb = nbformat.read(NOTEBOOK, as_version=4)
    seconds = execute_notebook(nb, {"MARV_RESULTS_DIR": str(out), "JAX_PLATFORMS": "cpu"},
                               tmp, _KERNEL_TIMEOUT_S)
    return kind, out, nb, seconds


def test_notebook_is_stored_clean_with_a_parameters_cell():
    nb = nbformat.read(NOTEBOOK, as_version=4)
    nbformat.validate(nb)
    code = [c for c in nb.cells if c.cell_type == "code"]
    assert "parameters" in code[0].metadata.get("tags", [])
    assert 'os.environ.get("MARV_RESULTS_DIR", "results/paper_dispersion")' in code[0].source
    for c in code:
        assert c.outputs == [] and c.execution_count is None
    # no statistics or physics of its own: only the package's functions
    body = "\n".join(c.source for c in code)
    for forbidden in ("np.", "numpy", "scipy", "quantile(", ".mean(", "import stats"):
        assert forbidden not in body, forbidden


@pytest.mark.slow
def test_notebook_executes(executed):
    kind, out, nb, _ = executed
    outputs = [o for c in nb.cells if c.cell_type == "code" for o in c.outputs]
    assert not [o for o in outputs if o.output_type == "error"]
    images = [o for o in outputs if "image/png" in o.get("data", {})]
    assert len(images) >= 3  # histogram, ECDF, scatter (and the envelope when saved)
    text = "\n".join(o.get("text", "") + o.get("data", {}).get("text/plain", "")
                     for o in outputs)
    assert str(out) in text
    assert "VERIFICATION PROBLEM" not in text
    assert "p99.73" in text and "abs_prcc" in text and "any failure" in text
    if kind == "synthetic":
        assert "not_settled" in text


@pytest.mark.slow
def test_notebook_ran_on_a_real_campaign(executed):
    kind, out, _, seconds = executed
    if kind != "real":
        pytest.skip("`marv run` is not available yet (no 'run' subcommand in "
                    "marv_jax.cli.build_parser()): the notebook was executed against a "
                    "synthetic results directory instead")
    assert (out / "manifest.json").is_file()
    assert seconds < _KERNEL_TIMEOUT_S


def test_a_missing_default_folder_names_marv_results_dir_and_the_command(tmp_path, monkeypatch):
    """Issue 28 item 12: the notebook's first cells, run where its default folder does not
    exist, say which variable to set and which command makes the folder."""
    nb = nbformat.read(NOTEBOOK, as_version=4)
    code = [c.source for c in nb.cells if c.cell_type == "code"][:2]
    monkeypatch.delenv("MARV_RESULTS_DIR", raising=False)
    monkeypatch.chdir(tmp_path)
    with pytest.raises(FileNotFoundError) as err:
        exec(compile("\n".join(code), "notebook", "exec"), {})  # noqa: S102 — our notebook
    text = str(err.value)
    assert "MARV_RESULTS_DIR" in text and "marv run campaigns/" in text, text
