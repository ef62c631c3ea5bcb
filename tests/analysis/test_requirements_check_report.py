"""The campaign's requirement columns (user metrics, docs/model.md §10b) in the store and the
analysis, on a synthetic results folder (no engine): the store lists them as metrics from the
manifest, ``marv check`` gates them by name (a misspelt one is exit 2 with a hint), ``marv
report`` shows them with their definitions, and the tolerance bounds treat a ``min`` as
bounded below."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
import yaml
from support import make_results, write_part

from marv_jax import cli
from marv_jax.analysis import check
from marv_jax.store import results

BETA = {"name": "max_beta_after_cmd_deg", "signal": "beta", "reduce": "max_abs",
        "window": "after_command", "threshold": None}
ALPHA = {"name": "min_alpha_span_deg", "signal": "alpha", "reduce": "min",
         "window": {"from_s": 0.1, "to_s": 0.3}, "threshold": None}
ABOVE = {"name": "beta_above_s", "signal": "beta", "reduce": "time_above",
         "window": "whole", "threshold": 0.2}


@pytest.fixture(scope="module")
def folder(tmp_path_factory) -> Path:
    """200 healthy runs with three requirement columns: β's largest magnitude in about
    [0.1, 0.3]°, α's smallest ≈ 4.9°, a time above in [0, 0.1] s."""
    path = make_results(tmp_path_factory.mktemp("req"), 200, histories=False)
    rng = np.random.default_rng(3)
    for k, part in enumerate(results.part_files(path)):
        df = pd.read_parquet(part)
        n = len(df)
        df[BETA["name"]] = rng.uniform(0.1, 0.3, n)
        df[ALPHA["name"]] = 4.9 + 0.01 * rng.standard_normal(n)
        df[ABOVE["name"]] = rng.uniform(0.0, 0.1, n)
        write_part(path, k, df)
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["campaign"]["requirements"] = [BETA, ALPHA, ABOVE]
    (path / "manifest.json").write_text(json.dumps(manifest))
    return path


def _bounds(tmp_path: Path, *bounds: dict) -> Path:
    path = tmp_path / "bounds.yaml"
    path.write_text(yaml.safe_dump({"bounds": list(bounds)}, sort_keys=False))
    return path


def test_the_store_lists_the_requirement_columns_as_metrics(folder):
    res = results.load(folder)
    names = [BETA["name"], ALPHA["name"], ABOVE["name"]]
    assert results.requirement_columns(res.manifest) == names
    assert res.metrics[-3:] == names
    assert not set(names) & set(res.inputs)


def test_check_gates_a_requirement(folder, tmp_path, capsys):
    ok = {"metric": BETA["name"], "statistic": "max", "limit": 0.5}
    assert cli.main(["check", str(folder), "--bounds", str(_bounds(tmp_path, ok))]) == 0
    tight = {"metric": BETA["name"], "statistic": "failure_probability", "threshold": 0.2,
             "confidence": 0.95, "limit": 0.01}
    assert cli.main(["check", str(folder), "--bounds", str(_bounds(tmp_path, tight))]) == 1
    out = capsys.readouterr().out
    assert BETA["name"] in out and "FAIL" in out


def test_a_misspelt_requirement_in_a_bound_is_exit_2_with_a_hint(folder, tmp_path, capsys):
    bad = {"metric": "max_beta_after_cmd_dg", "statistic": "max", "limit": 0.5}
    assert cli.main(["check", str(folder), "--bounds", str(_bounds(tmp_path, bad))]) == 2
    err = capsys.readouterr().err
    assert "bounds.0.metric" in err and "did you mean 'max_beta_after_cmd_deg'?" in err
    with pytest.raises(results.ResultsError, match="unknown metric"):  # no campaign, no name
        check.parse_bounds({"bounds": [dict(bad, metric=BETA["name"])]}, "b.yaml")


def test_the_report_shows_the_requirements(folder, tmp_path):
    out = tmp_path / "report"
    assert cli.main(["report", str(folder), "--out", str(out)]) == 0
    md = (out / "summary.md").read_text()
    assert "## Requirements (user metrics)" in md
    assert "largest magnitude of beta after the command [deg]" in md
    assert "smallest alpha from 0.1 s to 0.3 s [deg]" in md
    assert "time with beta above 0.2 deg [s]" in md
    metrics = pd.read_csv(out / "metrics.csv", index_col=0)
    assert {BETA["name"], ALPHA["name"], ABOVE["name"]} <= set(metrics.index)
    tol = pd.read_csv(out / "tolerance_bounds.csv")
    assert BETA["name"] in set(tol["metric"]) and ABOVE["name"] in set(tol["metric"])
    assert ALPHA["name"] not in set(tol["metric"])  # a min: bounded below
    assert f"`{ALPHA['name']}`: not an upper-bounded requirement" in md
