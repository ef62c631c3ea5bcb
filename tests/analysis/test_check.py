"""Tests of the envelope gate (``marv check``) and of results-directory verification."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml
from support import make_grid_store, make_results, write_part

from marv_jax import cli
from marv_jax.analysis import check, stats, tables
from marv_jax.store import results

_EXACT = 1e-12  # the same order statistic / beta quantile computed twice: rounding only
_CP_0_59 = 0.0495  # one-sided 95 % Clopper–Pearson upper bound for 0 of 59, quoted to 4 places

MAX = {"metric": "overshoot_pct", "statistic": "max", "limit": 3.0}
Q99 = {"metric": "overshoot_pct", "statistic": "quantile", "q": 0.99, "confidence": 0.90,
       "limit": 2.25}
PF = {"metric": "overshoot_pct", "statistic": "failure_probability", "threshold": 2.25,
      "confidence": 0.95, "limit": 0.02}
STATUS = {"metric": "status", "statistic": "failure_probability", "confidence": 0.95,
          "limit": 0.02}


def _bounds(tmp_path: Path, *bounds: dict, name: str = "bounds.yaml") -> Path:
    path = tmp_path / name
    path.write_text(yaml.safe_dump({"bounds": list(bounds)}, sort_keys=False))
    return path


@pytest.fixture(scope="module")
def clean(tmp_path_factory) -> Path:
    """300 healthy runs; overshoot in about [1.15, 2.06] %."""
    return make_results(tmp_path_factory.mktemp("clean"), 300, histories=False)


def test_all_bounds_hold_exit_0(clean, tmp_path, capsys):
    assert cli.main(["check", str(clean), "--bounds", str(_bounds(tmp_path, MAX, Q99, PF,
                                                                  STATUS))]) == 0
    out = capsys.readouterr().out
    assert "PASS: 4 of 4 bounds hold" in out
    header = next(ln for ln in out.splitlines() if ln.startswith("bound "))
    for col in ("metric", "statistic", "value", "limit", "result", "runs", "detail"):
        assert col in header
    rows = [ln for ln in out.splitlines() if ln.startswith(("max ", "quantile", "P("))]
    assert len(rows) == 4 and all(" PASS " in r and " 300 " in r for r in rows)
    assert "order 1 of 300" in out  # 99/90 with 300 runs: the sample maximum (needs 230)


def test_a_violated_bound_exits_1(clean, tmp_path, capsys):
    tight = dict(Q99, limit=1.9, name="overshoot 99/90 tight")
    assert cli.main(["check", str(clean), "--bounds", str(_bounds(tmp_path, MAX, tight))]) == 1
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.startswith("overshoot 99/90 tight"))
    assert " FAIL " in row
    assert "FAIL: 1 of 2 bounds hold" in out


def test_not_enough_runs_fails_the_bound(tmp_path, capsys):
    path = make_results(tmp_path / "r", 100, histories=False)
    assert cli.main(["check", str(path), "--bounds", str(_bounds(tmp_path, MAX, Q99))]) == 1
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.startswith("quantile"))
    assert " FAIL " in row and "not enough runs: needs 230 (have 100)" in row


def test_failed_runs_count_against_the_bounds(tmp_path):
    path = make_results(tmp_path / "r", 300, failures={"not_settled": 1}, histories=False)
    runs = results.load_runs(path)
    assert np.isfinite(runs["overshoot_pct"]).all()  # a not_settled run still has an overshoot
    q95 = dict(Q99, q=0.95, confidence=0.95)
    out = {b["statistic"] + str(b.get("q", "")): check.evaluate(
        check.BoundsFile.model_validate({"bounds": [b]}).bounds[0], runs)
        for b in (MAX, q95, PF, STATUS)}
    assert out["max"].value == np.inf and not out["max"].passed
    # 95/95 with 300 runs uses order 9: one failed run at +inf moves it down one place
    x = runs["overshoot_pct"].to_numpy().copy()
    x[runs["status"] != "ok"] = np.inf
    r, _ = stats.tolerance_order(300, 0.95, 0.95)
    assert out["quantile0.95"].value == np.sort(x)[300 - r] and out["quantile0.95"].passed
    # the failed run is an exceedance of 2.25 %: k = 1 of 300
    assert out["failure_probability"].value == pytest.approx(
        stats.clopper_pearson(1, 300, 0.95)[1], rel=_EXACT)
    assert out["failure_probability"].passed  # 0.0157 <= 0.02
    stricter = check.parse_bounds({"bounds": [dict(STATUS, limit=0.01)]}, "test")[0]
    assert not check.evaluate(stricter, runs).passed


def test_known_values(tmp_path):
    """59 runs: the 95/95 bound is the maximum; 0 of 59 exceedances -> CP upper 4.95 %.
    388 runs: the 99/90 bound is the second largest."""
    path = make_results(tmp_path / "a", 59, histories=False, overshoot=np.arange(59) / 100)
    runs = results.load_runs(path)
    b = check.parse_bounds({"bounds": [dict(Q99, q=0.95, confidence=0.95, limit=0.58),
                                       dict(PF, threshold=1.0, limit=0.05),
                                       dict(PF, threshold=1.0, limit=0.049)]}, "test")
    res = [check.evaluate(x, runs) for x in b]
    assert res[0].value == 0.58 and res[0].passed and "order 1 of 59" in res[0].detail
    assert res[1].value == pytest.approx(_CP_0_59, abs=1e-4) and res[1].passed
    assert not res[2].passed
    path = make_results(tmp_path / "b", 388, histories=False, overshoot=np.arange(388) / 100)
    res = check.evaluate(check.parse_bounds({"bounds": [Q99]}, "test")[0],
                         results.load_runs(path))
    assert res.value == 3.86 and "order 2 of 388" in res.detail and not res.passed


def test_bounds_from_the_campaign_and_the_file_wins(tmp_path, capsys):
    path = make_results(tmp_path / "r", 300, histories=False, bounds=[MAX, Q99])
    assert cli.main(["check", str(path)]) == 0
    assert "campaign.bounds" in capsys.readouterr().out
    failing = _bounds(tmp_path, dict(MAX, limit=1.0))
    assert cli.main(["check", str(path), "--bounds", str(failing)]) == 1
    assert str(failing) in capsys.readouterr().out
    bad = make_results(tmp_path / "bad", 60, histories=False, bounds=[dict(Q99, q=2.0)])
    assert cli.main(["check", str(bad)]) == 2
    err = capsys.readouterr().err
    assert "manifest.json" in err and "campaign.bounds.0.q" in err


@pytest.mark.parametrize(("bound", "key", "text"), [
    (dict(MAX, metric="overshoot_percent"), "bounds.0.metric", "unknown metric"),
    (dict(Q99, q=1.5), "bounds.0.q", "less than 1"),
    (dict(Q99, q=0.0), "bounds.0.q", "greater than 0"),
    (dict(Q99, confidence=1.0), "bounds.0.confidence", "less than 1"),
    (dict(MAX, statistic="mean"), "bounds.0.statistic", "unknown statistic 'mean'"),
    ({"metric": "overshoot_pct", "limit": 1.0}, "bounds.0.statistic", "missing 'statistic'"),
    (dict(MAX, q=0.9), "bounds.0.q", "Extra inputs"),
    ({k: v for k, v in Q99.items() if k != "confidence"}, "bounds.0.confidence", "required"),
    ({k: v for k, v in PF.items() if k != "threshold"}, "bounds.0", "needs a 'threshold'"),
    (dict(STATUS, threshold=1.0), "bounds.0", "takes no 'threshold'"),
    (dict(PF, limit=1.5), "bounds.0.limit", "less than or equal to 1"),
    (dict(MAX, metric="status"), "bounds.0.metric", "unknown metric 'status'"),
    (dict(MAX, metric="status_time_s"), "bounds.0.metric", "not a metric to bound"),
    (dict(PF, metric="onset_s"), "bounds.0.metric", "not a metric to bound"),
])
def test_bad_bounds_exit_2_naming_file_and_key(clean, tmp_path, capsys, bound, key, text):
    path = _bounds(tmp_path, bound)
    assert cli.main(["check", str(clean), "--bounds", str(path)]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and f"key '{key}' (line " in err and text in err


@pytest.mark.parametrize("content", ["bounds: []\n", "- {metric: overshoot_pct}\n",
                                     "bounds: [{statistic: max, metric: overshoot_pct, "
                                     "limit: 1}]\nextra: 1\n", "bounds: [\n"])
def test_malformed_bounds_files_exit_2(clean, tmp_path, capsys, content):
    path = tmp_path / "b.yaml"
    path.write_text(content)
    assert cli.main(["check", str(clean), "--bounds", str(path)]) == 2
    assert str(path) in capsys.readouterr().err


def test_missing_inputs_exit_2(clean, tmp_path, capsys):
    assert cli.main(["check", str(clean), "--bounds", str(tmp_path / "none.yaml")]) == 2
    assert "none.yaml" in capsys.readouterr().err
    assert cli.main(["check", str(tmp_path / "no_dir"), "--bounds",
                     str(_bounds(tmp_path, MAX))]) == 2
    assert "no_dir" in capsys.readouterr().err
    assert cli.main(["check", str(clean)]) == 2  # no --bounds and none in the campaign
    assert "campaign.bounds" in capsys.readouterr().err


def _corrupt(tmp_path: Path, how: str) -> Path:
    path = make_results(tmp_path / how, 200, histories=False, part_size=50)
    part = path / "runs" / "part-00001.parquet"
    if how == "missing":
        part.unlink()
    elif how == "duplicate":
        shutil.copy(part, path / "runs" / "part-00009.parquet")
    elif how == "mixed_hash":
        write_part(path, 1, results.load_runs(path).iloc[50:100], config_hash="0ther0000hash")
    elif how == "outside":
        runs = results.load_runs(path).iloc[150:200].copy()
        runs["sample_id"] += 50
        write_part(path, 3, runs)
    elif how == "no_manifest":
        (path / "manifest.json").unlink()
    return path


@pytest.mark.parametrize(("how", "text"), [
    ("missing", "missing 'sample_id' 50-99 (50 of 200)"),
    ("duplicate", "duplicate 'sample_id' 50-99"),
    ("mixed_hash", "mixed 'config_hash'"),
    ("outside", "outside 0..199"),
    ("no_manifest", "manifest.json: missing"),
])
def test_results_that_fail_verification_exit_2(tmp_path, capsys, how, text):
    path = _corrupt(tmp_path, how)
    problems = results.verify_results(path)
    assert any(text in p for p in problems), problems
    assert cli.main(["check", str(path), "--bounds", str(_bounds(tmp_path, MAX))]) == 2
    err = capsys.readouterr().err
    assert "fails verification" in err or "manifest.json" in err
    assert text in err


def test_verify_clean_and_hash_against_manifest(clean, tmp_path):
    assert results.verify_results(clean) == []
    path = make_results(tmp_path / "r", 20, histories=False)
    manifest = results.load_manifest(path)
    manifest["config_hash"] = "something-else"
    (path / "manifest.json").write_text(json.dumps(manifest))
    problems = results.verify_results(path)
    assert len(problems) == 1 and "key 'config_hash'" in problems[0]


def test_marv_script_exit_codes(clean, tmp_path):
    exe = shutil.which("marv")
    cmd = [exe] if exe else [sys.executable, "-m", "marv_jax.cli"]
    bounds = _bounds(tmp_path, MAX, dict(Q99, limit=1.0))
    proc = subprocess.run([*cmd, "check", str(clean), "--bounds", str(bounds)],
                          capture_output=True, text=True, timeout=120)
    assert proc.returncode == 1, proc.stderr
    assert "FAIL: 1 of 2 bounds hold" in proc.stdout


# --- per_cell: a bound in every cell of a grid campaign ---------------------

GRID_AXES = {"initial.wx_dps": [0.5, 1.5, 3.0], "initial.wy_dps": [0.0, 1.5, 3.0]}
# 6 of cell 4's 20 runs fail (180 runs pooled): the one-sided 95 % Clopper–Pearson bound is
# 6.5 % pooled, 0.139 for a cell's 0/20 and 0.52 for 6/20: a 20 % limit holds pooled and in 8
# cells, and cell 4 (wx 1.5, wy 1.5) breaks it.
GRID_STATUS = dict(STATUS, limit=0.20)


def test_a_per_cell_bound_fails_on_the_cell_that_breaks_it(tmp_path, capsys):
    # Fails if `per_cell: true` is refused, if it is evaluated over the pooled runs (which meet
    # the limit), or if the table does not show the worst cell, its value and how many fail.
    path = make_grid_store(tmp_path / "g", GRID_AXES, 20, fail={4: 6})
    pooled = _bounds(tmp_path, GRID_STATUS, name="pooled.yaml")
    assert cli.main(["check", str(path), "--bounds", str(pooled)]) == 0
    capsys.readouterr()
    per_cell = _bounds(tmp_path, dict(GRID_STATUS, per_cell=True), name="per_cell.yaml")
    assert cli.main(["check", str(path), "--bounds", str(per_cell)]) == 1
    out = capsys.readouterr().out
    row = next(ln for ln in out.splitlines() if ln.startswith("P(failed) @0.95 per cell"))
    assert " FAIL " in row and " 20 " in row  # the worst cell's runs
    assert "worst of 9 cells: wx_dps 1.5, wy_dps 1.5: 6 of 20 runs failed" in row
    assert row.endswith("; 1 of 9 cells fail")
    runs = results.load_runs(path)
    cells = tables.grid_cells(runs, tables.grid_axes(results.load_manifest(path)))
    bound = check.parse_bounds({"bounds": [dict(GRID_STATUS, per_cell=True)]}, "test")[0]
    res = check.evaluate(bound, runs, cells=cells)
    assert res.value == stats.clopper_pearson(6, 20, 0.95)[1] and not res.passed
    # every cell holds (2/20: 0.28 ≤ 0.30): the worst passing cell is shown; from the
    # campaign's own bounds too
    both = make_grid_store(tmp_path / "ok", GRID_AXES, 20, fail={4: 1, 7: 2}, bounds=[
        dict(GRID_STATUS, limit=0.30, per_cell=True, name="per cell")])
    assert cli.main(["check", str(both)]) == 0
    row = next(ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("per cell"))
    assert " PASS " in row and "wx_dps 3, wy_dps 1.5: 2 of 20 runs failed" in row
    assert row.endswith("; 0 of 9 cells fail")


def test_per_cell_max_and_quantile_and_where_it_cannot_be_evaluated(tmp_path, capsys):
    # Fails if a per-cell max or quantile is not the worst cell's, if a cell with too few runs
    # for a quantile passes, or if per_cell on a campaign that is no grid is not bad input.
    path = make_grid_store(tmp_path / "g", GRID_AXES, 30, overshoot={2: 5.0})
    runs = results.load_runs(path)
    cells = tables.grid_cells(runs, tables.grid_axes(results.load_manifest(path)))
    mx, q = check.parse_bounds({"bounds": [dict(MAX, limit=3.0, per_cell=True),
                                           dict(Q99, q=0.9, confidence=0.9, limit=10.0,
                                                per_cell=True)]}, "test")
    res = check.evaluate(mx, runs, cells=cells)
    assert res.value == runs.loc[cells.index == 2, "overshoot_pct"].max() and not res.passed
    assert "worst of 9 cells: wx_dps 0.5, wy_dps 3: largest of 30 runs" in res.detail
    res = check.evaluate(q, runs, cells=cells)  # 90/90 needs 22 runs a cell: it has 30
    assert res.passed and "wx_dps 0.5, wy_dps 3" in res.detail
    (q99,) = check.parse_bounds({"bounds": [dict(Q99, per_cell=True, limit=10.0)]}, "test")
    few = check.evaluate(q99, runs, cells=cells)  # 99/90 needs 230 runs: no cell has them
    assert not few.passed and "not enough runs: needs 230 (have 30)" in few.detail
    assert few.detail.endswith("; 9 of 9 cells fail")
    mc = make_results(tmp_path / "mc", 60, histories=False)
    assert cli.main(["check", str(mc), "--bounds",
                     str(_bounds(tmp_path, dict(MAX, per_cell=True)))]) == 2
    assert "per_cell: true, but" in capsys.readouterr().err
    with pytest.raises(results.ResultsError, match="not a grid campaign"):
        check.evaluate(mx, results.load_runs(mc))
