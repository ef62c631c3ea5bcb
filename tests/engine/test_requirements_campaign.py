"""A campaign with ``requirements:`` (docs/model.md §10b) end to end: ``marv run`` writes each
as a row column (after the built-in metrics, named in the manifest), its history re-runs give
the same values (no warning), ``marv check`` gates one through the campaign's own ``bounds:``,
``marv report`` shows them, and ``marv rare --metric`` accepts one (and names the close one of
a misspelt metric)."""

from __future__ import annotations

import json
import warnings

import numpy as np
import pandas as pd
import pytest
from support import tiny, write_yaml

from marv_jax import cli
from marv_jax.model.columns import AIR_COLUMNS, METRIC_COLUMNS
from marv_jax.scenario import config

REQUIREMENTS = [
    {"name": "max_beta_after_cmd_deg", "signal": "beta", "reduce": "max_abs",
     "window": "after_command"},
    {"name": "mass_rate_above_s", "signal": "mass_rate", "reduce": "time_above",
     "threshold": 0.05},
    {"name": "min_alpha_span_deg", "signal": "alpha", "reduce": "min",
     "window": {"from_s": 0.1, "to_s": 0.3}},
]
BOUNDS = [{"name": "beta after the command", "metric": "max_beta_after_cmd_deg",
           "statistic": "max", "limit": 5.0}]


@pytest.fixture(scope="module")
def ran(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("req")
    data = tiny(samples=8, chunk_size=8, requirements=REQUIREMENTS, bounds=BOUNDS)
    data["outputs"]["histories"].update(first=1, worst=1)
    path = write_yaml(tmp / "c.yaml", data)
    out = tmp / "out"
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a history re-run that differs warns
        assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 0
    return path, out


@pytest.mark.slow
def test_the_rows_carry_the_requirement_columns(ran):
    _, out = ran
    rows = pd.read_parquet(out / "runs")
    names = [r["name"] for r in REQUIREMENTS]
    cols = list(rows.columns)
    i = cols.index(METRIC_COLUMNS[-1])
    assert cols[i + 1:i + 1 + len(names) + len(AIR_COLUMNS)] == [*names, *AIR_COLUMNS]
    assert np.isfinite(rows[names].to_numpy()).all()
    assert (rows["max_beta_after_cmd_deg"] > 0).all()
    manifest = json.loads((out / "manifest.json").read_text())
    assert manifest["metric_columns"] == [*METRIC_COLUMNS, *names]
    assert [r["name"] for r in manifest["campaign"]["requirements"]] == names
    assert (out / "histories.parquet").exists()


@pytest.mark.slow
def test_check_gates_and_report_shows_a_requirement(ran, capsys):
    _, out = ran
    assert cli.main(["check", str(out)]) == 0  # the campaign's own bounds
    text = capsys.readouterr().out
    assert "max_beta_after_cmd_deg" in text and "PASS: 1 of 1" in text
    assert cli.main(["report", str(out)]) == 0
    md = (out / "report" / "summary.md").read_text()
    assert "## Requirements (user metrics)" in md and "`mass_rate_above_s`" in md


@pytest.mark.slow
def test_rare_takes_a_requirement_as_its_metric(ran):
    from marv_jax.studies.rare.campaign import CampaignProblem

    path, _ = ran
    c = config.load_campaign(path)
    with pytest.raises(config.ConfigError, match="did you mean 'max_beta_after_cmd_deg'"):
        CampaignProblem(c, "max_beta_after_cmd_dg")
    prob = CampaignProblem(c, "max_beta_after_cmd_deg", batch=8, devices=1)
    y, rows = prob(np.random.default_rng(0).uniform(size=(8, prob.dim)), np.arange(8))
    assert np.isfinite(y).any()
    assert np.array_equal(y[np.isfinite(y)],
                          rows["max_beta_after_cmd_deg"].to_numpy()[np.isfinite(y)])


def test_the_histories_metric_is_a_metric_or_a_requirement():
    """``outputs.histories.metric`` names a metric column or one of the requirements; anything
    else is refused at its key with a hint."""
    data = tiny(samples=8, chunk_size=8, requirements=REQUIREMENTS)
    data["outputs"]["histories"]["metric"] = "min_alpha_span_deg"
    c = config.campaign_from_dict(data)
    assert config.histories_lower_is_worse(c)  # a min requirement: its worst are the smallest
    data["outputs"]["histories"]["metric"] = "max_beta_after_cmd_dg"
    with pytest.raises(config.ConfigError, match="outputs.histories.metric.*did you mean "
                                                 "'max_beta_after_cmd_deg'"):
        config.campaign_from_dict(data)


def test_the_worst_histories_by_a_min_requirement_are_the_smallest():
    """select_histories ranks a ``min`` requirement's worst samples smallest first (a failed
    run still worst)."""
    from marv_jax.engine.campaign import select_histories

    rows = pd.DataFrame({"sample_id": [0, 1, 2, 3], "status": ["ok", "ok", "ok", "diverged"],
                         "m": [3.0, 1.0, 2.0, 5.0]})
    assert select_histories(rows, 0, 3, "m") == [(3, "worst"), (0, "worst"), (2, "worst")]
    assert select_histories(rows, 0, 3, "m", lower_is_worse=True) == [
        (3, "worst"), (1, "worst"), (2, "worst")]


@pytest.mark.slow
def test_histories_are_chosen_by_a_requirement(ran, tmp_path):
    """A campaign whose histories' metric is a requirement re-runs its worst sample by it."""
    import yaml

    path, _ = ran
    data = yaml.safe_load(path.read_text())
    data["outputs"]["histories"].update(first=0, worst=1, metric="max_beta_after_cmd_deg")
    other = write_yaml(tmp_path / "h.yaml", data)
    folder = tmp_path / "h"
    assert cli.main(["run", str(other), "--out", str(folder), "--quiet"]) == 0
    rows = pd.read_parquet(folder / "runs")
    hist = pd.read_parquet(folder / "histories.parquet")
    worst = int(rows.loc[rows["max_beta_after_cmd_deg"].idxmax(), "sample_id"])
    assert set(hist["sample_id"]) == {worst} and set(hist["selection"]) == {"worst"}
