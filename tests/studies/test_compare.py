"""Controller comparison (``marv compare``): four autopilots on the same samples.

One short run of campaigns/quickstart.yaml (8 samples, the command at t = 0.1 s, 2.2 s of flight
at 35.5 km) per controller, shared by the tests of this module: the four kernels are compiled
once (in parallel threads), everything else reads the folders they wrote.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from marv_jax import cli
from marv_jax.engine.sampling import Sampler
from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io, results
from marv_jax.studies import compare

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / "campaigns" / "quickstart.yaml"
SHORT = ["command.trigger=time", "command.time_s=0.1", "initial.alt_m=35500",
         "sim.duration_s=2.2"]
CONTROLLERS = ["tlc", "tlc_dob", "tlc_tvb", "pd"]
N = 8


def _argv(out: Path, controllers: str = ",".join(CONTROLLERS)) -> list[str]:
    argv = ["compare", str(QUICKSTART), "--controllers", controllers, "--samples", str(N),
            "--out", str(out), "--quiet"]
    for s in SHORT:
        argv += ["--set", s]
    return argv


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("compare")
    rc = cli.main(_argv(out))
    return rc, out


def _rows(folder: Path) -> pd.DataFrame:
    return pd.read_parquet(folder / "runs").sort_values("sample_id").reset_index(drop=True)


@pytest.mark.slow
def test_compare_writes_its_outputs(compared):
    rc, out = compared
    assert rc == 0
    for name in ("compare.md", "compare.csv", "status.csv", "overshoot_hist.png"):
        assert (out / name).stat().st_size > 0, name
    table = pd.read_csv(out / "compare.csv")
    assert len(table) == len(compare.METRICS) * len(CONTROLLERS)
    assert set(table["controller"]) == set(CONTROLLERS)
    assert set(table["metric"]) == set(compare.METRICS)
    assert (table["runs"] == N).all()
    assert (table["n_ok"] + table["failed"] == N).all()
    assert (table["ub_99/90_order"] == 0).all()  # 8 runs: no 99/90 Wilks bound (needs 230)
    md = (out / "compare.md").read_text()
    for word in [*CONTROLLERS, *compare.METRICS, "99/90 bound", "overshoot_hist.png"]:
        assert word in md, word
    assert "n/a (n_ok < 230)" in md


@pytest.mark.slow
def test_same_sample_ids_and_inputs_for_every_controller(compared):
    _, out = compared
    c = config.load_campaign(QUICKSTART, [f"samples={N}", *SHORT])
    sampler = Sampler(c)
    expected = sampler.values(np.arange(N))
    rows = {v: _rows(out / v) for v in CONTROLLERS}
    for v, r in rows.items():
        assert r["sample_id"].tolist() == list(range(N)), v
        for col in sampler.columns:  # bitwise the sampler's values, so equal across controllers
            np.testing.assert_array_equal(r[col].to_numpy(), expected[col], err_msg=f"{v} {col}")
    # ... while the controllers really differ: their kinds and bandwidths, and their outputs
    kinds = {v: io.read_json(out / v / "manifest.json")["campaign"]["controller"]
             for v in CONTROLLERS}
    assert [(kinds[v]["kind"], kinds[v]["bandwidth"]) for v in CONTROLLERS] == [
        ("tlc", "constant"), ("tlc_dob", "constant"), ("tlc", "dynamic_pressure"),
        ("pd", "constant")]
    for v in CONTROLLERS[1:]:
        assert not np.array_equal(rows[v]["peak_mass_offset_m"],
                                  rows["tlc"]["peak_mass_offset_m"]), v
    assert set(METRIC_COLUMNS) <= set(rows["tlc"].columns)


@pytest.mark.slow
def test_each_controller_is_a_results_directory(compared):
    _, out = compared
    for v in CONTROLLERS:
        ok, lines = results.verify(out / v)
        assert ok, lines


@pytest.mark.slow
def test_rerun_resumes_without_running(compared, capsys):
    _, out = compared
    res = compare.run_compare(QUICKSTART, CONTROLLERS, out=out, samples=N, overrides=SHORT,
                              quiet=True)
    assert all(t["samples_run"] == 0 for t in res.timings.values())
    assert list(res.rows) == CONTROLLERS


def test_unknown_controller_is_exit_2(tmp_path, capsys):
    out = tmp_path / "bad"
    assert cli.main(_argv(out, "tlc,lqr")) == 2
    err = capsys.readouterr().err
    assert "unknown controller" in err and "'lqr'" in err and "tlc_tvb" in err
    assert not out.exists()  # refused before anything ran


@pytest.mark.parametrize("text", ["", "tlc,tlc", " , "])
def test_bad_controller_lists(text):
    with pytest.raises(ConfigError):
        compare.parse_controllers(text)


def test_variant_overrides_win_over_set():
    camps = compare.variant_campaigns(QUICKSTART, ["tlc_tvb", "pd"],
                                      ["controller.kind=tlc_dob", f"samples={N}"])
    assert camps["tlc_tvb"].controller.kind == "tlc"
    assert camps["tlc_tvb"].controller.bandwidth == "dynamic_pressure"
    assert camps["pd"].controller.kind == "pd"
    assert camps["pd"].name == "quickstart-pd"


_LAWS = REPO / "tests" / "model"  # plugin_laws.py: the plug-in laws of the tests
PLUGIN = "plugin:plugin_laws:RollPD"


@pytest.fixture()
def laws_on_path(monkeypatch):
    monkeypatch.syspath_prepend(str(_LAWS))


def test_a_plugin_variant_is_its_kind_and_entry(laws_on_path):
    """``plugin:ENTRY`` names your own law beside the built-ins; its folder name has no ':'."""
    assert compare.parse_controllers(f"tlc,{PLUGIN}") == ["tlc", PLUGIN]
    assert compare.variant_dir(PLUGIN) == "plugin-plugin_laws-RollPD"
    camps = compare.variant_campaigns(QUICKSTART, ["tlc", PLUGIN], [f"samples={N}"])
    k = camps[PLUGIN].controller
    assert k.kind == "plugin" and k.entry == "plugin_laws:RollPD"
    assert camps[PLUGIN].name == "quickstart-plugin-plugin_laws-RollPD"
    with pytest.raises(ConfigError, match="plugin:ENTRY"):
        compare.parse_controllers("tlc,plugin:")


@pytest.mark.slow
def test_compare_flies_a_plugin_beside_a_built_in_on_the_same_samples(laws_on_path, tmp_path):
    """``marv compare --controllers tlc,plugin:plugin_laws:RollPD``: both folders written, the
    same sample ids and bitwise the same inputs (checked by run_compare), the plug-in's own
    rows differ from the TLC's (another law flew)."""
    res = compare.run_compare(QUICKSTART, ["tlc", PLUGIN], out=tmp_path / "c", samples=N,
                              overrides=SHORT, quiet=True, devices=1)
    assert list(res.rows) == ["tlc", PLUGIN]
    assert (tmp_path / "c" / "plugin-plugin_laws-RollPD" / "manifest.json").is_file()
    a, b = res.rows["tlc"], res.rows[PLUGIN]
    assert not np.array_equal(a["peak_mass_offset_m"], b["peak_mass_offset_m"])
    assert "plugin:plugin_laws:RollPD" in (tmp_path / "c" / "compare.md").read_text()
