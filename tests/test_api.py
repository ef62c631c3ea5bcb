"""The Python API (marv_jax.api): a campaign run from Python gives the command line's rows
bitwise, and its Results reads, reports and gates the folder without starting JAX."""

from __future__ import annotations

import math
import subprocess
import sys

import pytest
import yaml
from support import REPO, assert_rows_equal, marv, read_rows, tiny, write_yaml

import marv_jax
from marv_jax.model.columns import STATUS_NAMES, Status


def test_status_is_an_enum_equal_to_the_rows_strings():
    """Status members compare equal to the rows' strings and map to the scan's codes in
    declaration order (the codes the Parquet rows were written with)."""
    assert [s.value for s in Status] == list(STATUS_NAMES)
    assert Status.OK == "ok" and Status.from_code(7) is Status.DIVERGED
    assert [s.code for s in Status] == list(range(len(STATUS_NAMES)))
    assert {s.value for s in Status if s.fatal} == {"nonfinite", "singular_attitude",
                                                      "below_ground", "diverged"}


@pytest.mark.slow
def test_run_from_python_equals_the_command_line_and_reports(tmp_path):
    """marv_jax.run on the tiny campaign gives marv run's rows bitwise; Results has the rows,
    Status per run, the failure flags, a report and the gate (a bound that must fail fails)."""
    cfg = write_yaml(tmp_path / "c.yaml", tiny(samples=8))
    res = marv_jax.run(cfg, tmp_path / "api", sets=["sim.duration_s=0.4"])
    cli = marv("run", str(cfg), "--out", str(tmp_path / "cli"), "--set", "sim.duration_s=0.4",
               "--quiet")
    assert cli.returncode == 0, cli.stderr
    assert_rows_equal(read_rows(tmp_path / "api"), read_rows(tmp_path / "cli"))
    assert isinstance(res, marv_jax.Results) and not res.problems
    cli_manifest = marv_jax.open_results(tmp_path / "cli").manifest
    for key in ("campaign_file", "overrides", "controller"):  # what ran: as marv run records it
        assert res.manifest[key] == cli_manifest[key], key
    assert len(res.runs) == 8 and set(res.status) <= set(Status)
    assert int(res.failed.sum()) == int((res.runs["status"].astype(str) != "ok").sum())
    assert res.report().name == "summary.md"
    tight = write_yaml(tmp_path / "b.yaml", {"bounds": [
        {"metric": "peak_mass_offset_m", "statistic": "max", "limit": 0.0}]})
    loose = write_yaml(tmp_path / "l.yaml", {"bounds": [
        {"metric": "peak_mass_offset_m", "statistic": "max", "limit": 1.0}]})
    assert not res.check(tight).passed and res.check(loose).passed
    # in memory: the same rows, no folder (the kernel compiled above serves them)
    assert_rows_equal(marv_jax.rows(cfg, sets=["sim.duration_s=0.4"]).sort_values("sample_id"),
                      read_rows(tmp_path / "api"))
    # one sample flown with its history: its row is the campaign's, bitwise
    row, history = marv_jax.simulate(cfg, sample=3, sets=["sim.duration_s=0.4"])
    want = read_rows(tmp_path / "api").iloc[3]
    for col in res.metrics:
        assert row[col] == want[col] or (math.isnan(row[col]) and math.isnan(want[col])), col
    assert row["status"] == want["status"] and len(history) > 0


@pytest.mark.slow
def test_simulate_a_scenario_and_the_overrides_of_a_campaign_object(tmp_path):
    """A scenario file flies one flight (a row with a Status name, a history on the scenario's
    save grid); a Campaign object takes no overrides (they belong to the file)."""
    from marv_jax.scenario import config

    scenario = write_yaml(tmp_path / "s.yaml", {"sim": {"duration_s": 0.2, "dt_s": 0.001,
                                                         "save_every": 20}})
    row, history = marv_jax.simulate(scenario)
    assert row["status"] in set(Status) and len(history) == 11  # t = 0, 0.02, …, 0.2
    c = marv_jax.load(write_yaml(tmp_path / "c.yaml", tiny(samples=8)))
    assert marv_jax.load(c) is c
    with pytest.raises(config.ConfigError, match="overrides apply to a campaign file"):
        marv_jax.load(c, samples=4)


def test_reading_reporting_and_checking_do_not_start_jax(tmp_path):
    """open_results, .report() and .check() on a folder answer without importing JAX (the
    store and the analysis are JAX-free)."""
    from support import make_results

    folder = tmp_path / "r"
    make_results(folder, n=40)
    bounds = tmp_path / "b.yaml"
    bounds.write_text(yaml.safe_dump({"bounds": [{"metric": "overshoot_pct", "limit": 1e9,
                                                  "statistic": "max"}]}))
    code = ("import sys, marv_jax\n"
            f"r = marv_jax.open_results({str(folder)!r})\n"
            "r.report(); ok = r.check(sys.argv[1]).passed\n"
            "print(ok, 'jax' in sys.modules)\n")
    out = subprocess.run([sys.executable, "-c", code, str(bounds)], cwd=REPO,
                         capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["True", "False"]
