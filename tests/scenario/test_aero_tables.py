"""Aerodynamic table files and their keys (docs/model.md §4a): the format read back as written,
every malformed file a ConfigError naming the file (row and column where it applies, exit 2
from the CLI), paths relative to the YAML, the content in the config hash, the dispersible
factors and offsets, and the keys refused with the other model."""

from __future__ import annotations

import textwrap
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from marv_jax.model.types import TABLE_COEFFICIENTS, TABLE_OPTIONAL
from marv_jax.scenario import config
from marv_jax.store import layout

MACH = np.array([2.0, 10.0, 30.0])
ALPHA = np.array([-10.0, 0.0, 5.0, 20.0])
BETA = np.array([-5.0, 0.0, 5.0])


def _columns(seed=0):
    rng = np.random.default_rng(seed)
    shape = (MACH.size, ALPHA.size, BETA.size)
    return {c: rng.normal(size=shape) for c in TABLE_COEFFICIENTS}


def _write(path, seed=0):
    return config.write_table(path, MACH, ALPHA, BETA, _columns(seed))


@pytest.mark.parametrize("suffix", [".csv", ".parquet"])
def test_a_written_table_reads_back_as_written(tmp_path, suffix):
    path = _write(tmp_path / f"t{suffix}")
    (mach, alpha, beta), values = config.read_table(path)
    np.testing.assert_array_equal(mach, MACH)
    np.testing.assert_array_equal(alpha, ALPHA)
    np.testing.assert_array_equal(beta, BETA)
    cols = _columns()
    for i, c in enumerate(TABLE_COEFFICIENTS):  # CSV with %.17g: the doubles round-trip
        np.testing.assert_array_equal(values[i], cols[c])


def test_the_optional_columns_may_be_left_out(tmp_path):
    path = _write(tmp_path / "t.csv")
    pd.read_csv(path).drop(columns=list(TABLE_OPTIONAL)).to_csv(path, index=False)
    _, values = config.read_table(path)
    for c in TABLE_OPTIONAL:
        assert not values[TABLE_COEFFICIENTS.index(c)].any()


def _scenario_yaml(tmp_path, table="t.csv", extra=""):
    path = tmp_path / "s.yaml"
    path.write_text(textwrap.dedent(f"""\
        name: s
        aero:
          model: table
          table: {table}
        {extra}"""))
    return path


def _broken(tmp_path, edit):
    path = _write(tmp_path / "t.csv")
    frame = pd.read_csv(path)
    frame = edit(frame)
    frame.to_csv(path, index=False)
    return _scenario_yaml(tmp_path)


@pytest.mark.parametrize("edit, says", [
    (lambda f: f.drop(columns=["cy"]), ["missing column(s) 'cy'"]),
    (lambda f: f.assign(cz=f.cz.where(f.index != 7, np.nan)), ["row 8", "line 9", "'cz'",
                                                                "not a finite number"]),
    (lambda f: f.assign(mz=f.mz.astype(object).where(f.index != 3, "abc")),
     ["row 4", "'mz'", "'abc'"]),
    (lambda f: f.assign(mx=f.mx.where(f.index != 0, np.inf)), ["row 1", "'mx'"]),
    # α's second block set back to the first: row 4 repeats the grid's first point's α
    (lambda f: f.assign(alpha_deg=f.alpha_deg.where(~f.index.isin([3, 4, 5]), -10.0)),
     ["row 4, line 5", "after (2, -10, 5) in row 3", "strictly increasing"]),
    (lambda f: pd.concat([f.iloc[:5], f.iloc[4:]]), ["row 6", "each point once"]),
    (lambda f: f.iloc[:-1], ["not a full grid", "a point is missing"]),
    (lambda f: f.assign(beta_deg=f.beta_deg.where(f.index != 16, 1.0)),
     ["not a full grid", "beta_deg: -5, 0, 1, 5"]),
    (lambda f: f.assign(extra=1.0), ["unknown column(s) 'extra'"]),
    (lambda f: f[f.mach == 2.0], ["'mach' has 1 grid point"]),
])
def test_a_malformed_table_is_refused_naming_file_row_and_column(tmp_path, edit, says):
    yaml_path = _broken(tmp_path, edit)
    with pytest.raises(config.ConfigError) as err:
        config.load_scenario(yaml_path)
    text = str(err.value)
    assert "t.csv" in text and "aero.table" in text, text
    for s in says:
        assert s in text, (s, text)


def test_a_missing_or_unreadable_file_is_refused(tmp_path):
    with pytest.raises(config.ConfigError, match="no such table file"):
        config.load_scenario(_scenario_yaml(tmp_path, "nowhere.csv"))
    (tmp_path / "t.txt").write_text("x")
    with pytest.raises(config.ConfigError, match="not a table file"):
        config.load_scenario(_scenario_yaml(tmp_path, "t.txt"))
    (tmp_path / "bad.parquet").write_bytes(b"not parquet")
    with pytest.raises(config.ConfigError, match="cannot be read as a table"):
        config.load_scenario(_scenario_yaml(tmp_path, "bad.parquet"))


def test_the_cli_exits_2_on_a_malformed_table(tmp_path, capsys):
    from marv_jax import cli

    yaml_path = _broken(tmp_path, lambda f: f.drop(columns=["mz"]))
    assert cli.main(["simulate", str(yaml_path), "--out", str(tmp_path / "out")]) == 2
    assert "missing column(s) 'mz'" in capsys.readouterr().err


def test_the_path_is_relative_to_the_yaml_file(tmp_path, monkeypatch):
    (tmp_path / "tables").mkdir()
    _write(tmp_path / "tables" / "t.csv")
    yaml_path = _scenario_yaml(tmp_path, "tables/t.csv")
    monkeypatch.chdir("/")
    sc = config.load_scenario(yaml_path)
    assert Path(sc.aero.table.file) == (tmp_path / "tables" / "t.csv").resolve()
    assert sc.aero.table.sha256 == config.file_sha256(tmp_path / "tables" / "t.csv")


def _campaign(tmp_path, table, extra=()):
    """A 4-sample campaign of the table ``table`` dispersing ``aero.table_factors.cy`` and the
    dispersion entries ``extra`` (flow mappings, one a line)."""
    path = tmp_path / "c.yaml"
    lines = ["name: c", "seed: 1", "samples: 4", "aero:", "  model: table", f"  table: {table}",
             "dispersions:", "  - {path: aero.table_factors.cy, dist: relative, pct: 10}",
             *(f"  - {e}" for e in extra)]
    path.write_text("\n".join(lines) + "\n")
    return config.load_campaign(path)


def test_the_config_hash_is_the_tables_content_not_its_path(tmp_path):
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    _write(tmp_path / "a" / "t.csv")
    _write(tmp_path / "b" / "t.csv")
    h_a = layout.config_hash(_campaign(tmp_path, "a/t.csv"))
    assert layout.config_hash(_campaign(tmp_path, "b/t.csv")) == h_a  # same bytes elsewhere
    _write(tmp_path / "b" / "t.csv", seed=1)  # other numbers, same grid
    assert layout.config_hash(_campaign(tmp_path, "b/t.csv")) != h_a


def test_a_recorded_campaign_refuses_a_table_changed_on_disk(tmp_path):
    _write(tmp_path / "t.csv")
    c = _campaign(tmp_path, "t.csv")
    resolved = layout.resolved_campaign(c)
    assert resolved["aero"]["table"] == {"file": str((tmp_path / "t.csv").resolve()),
                                         "sha256": config.file_sha256(tmp_path / "t.csv")}
    again = config.campaign_from_dict(resolved, "manifest.json")  # a manifest's campaign
    assert layout.config_hash(again) == layout.config_hash(c)
    _write(tmp_path / "t.csv", seed=1)
    with pytest.raises(config.ConfigError, match="the table changed on disk"):
        config.campaign_from_dict(resolved, "manifest.json")
    with pytest.raises(config.ConfigError, match="changed on disk"):  # loaded, then edited
        config.to_params(c)


def test_the_analytic_default_leaves_the_new_keys_out_of_the_resolved_dict():
    aero = config.resolved_dict(config.Scenario())["aero"]
    assert not {"model", "table", "table_factors", "table_offsets"} & set(aero)


def test_factors_and_offsets_are_dispersible_paths_and_group(tmp_path):
    _write(tmp_path / "t.csv")
    assert config.param_attr_path("aero.table_factors.cy") == (
        ("aero", "table_factors", "cy"), 1.0)
    assert config.param_attr_path("aero.table_offsets.mz") == (
        ("aero", "table_offsets", "mz"), 1.0)
    c = _campaign(tmp_path, "t.csv", extra=(
        "{group: lift, paths: [aero.table_factors.cz, aero.table_factors.mz], dist: relative, "
        "pct: 20}", "{path: aero.table_offsets.mz, dist: uniform, low: -0.001, high: 0.001}"))
    assert [d.targets for d in c.dispersions][1:] == [
        ["aero.table_factors.cz", "aero.table_factors.mz"], ["aero.table_offsets.mz"]]
    from marv_jax.engine.sampling import Sampler

    values = Sampler(c).values(np.arange(4))
    # one draw scales both members of the group (their nominals are both 1)
    np.testing.assert_array_equal(values["aero.table_factors.cz"],
                                  values["aero.table_factors.mz"])
    assert np.all(np.abs(values["aero.table_factors.cz"] - 1.0) <= 0.2)
    assert np.all(np.abs(values["aero.table_offsets.mz"]) <= 0.001)


def test_to_params_converts_to_si_and_keeps_the_nominal_table_for_the_controller(tmp_path):
    from marv_jax.engine import kernel

    _write(tmp_path / "t.csv")
    c = _campaign(tmp_path, "t.csv")
    c = c.model_copy(update={"aero": c.aero.model_copy(update={
        "table_factors": c.aero.table_factors.model_copy(update={"cy": 1.1})})})
    p = config.to_params(c)
    np.testing.assert_allclose(p.aero.table.alpha_rad, np.deg2rad(ALPHA), rtol=1e-15)
    np.testing.assert_allclose(p.aero.table.beta_rad, np.deg2rad(BETA), rtol=1e-15)
    np.testing.assert_array_equal(p.aero.table.values, config.read_table(tmp_path / "t.csv")[1])
    assert float(p.model.aero.table_factors.cy) == 1.1  # the base value, never a draw
    assert p.model.aero.model == p.aero.model
    np.testing.assert_array_equal(p.model.aero.table.values, p.aero.table.values)
    dispersed = kernel.Plant(c).params([np.float64(0.5)])  # a sample's leaf
    assert float(dispersed.aero.table_factors.cy) == 0.5
    assert float(dispersed.model.aero.table_factors.cy) == 1.1


@pytest.mark.parametrize("text, says", [
    ("aero: {model: table}\n", "needs aero.table"),
    ("aero: {table: t.csv}\n", "used only with aero.model: table"),
    ("aero: {table_factors: {cy: 1.2}}\n", "used only with aero.model: table"),
    ("aero: {model: table, table: t.csv}\ncontroller: {kind: pd}\n", "'pd' with aero.model"),
])
def test_the_keys_of_the_other_model_are_refused(tmp_path, text, says):
    _write(tmp_path / "t.csv")
    path = tmp_path / "s.yaml"
    path.write_text(text)
    with pytest.raises(config.ConfigError, match=says):
        config.load_scenario(path)


def test_dispersions_of_the_other_model_are_refused(tmp_path):
    _write(tmp_path / "t.csv")
    path = tmp_path / "c.yaml"
    path.write_text("name: c\nseed: 1\nsamples: 2\naero: {model: table, table: t.csv}\n"
                    "dispersions:\n  - {path: aero.cy_alpha, dist: relative, pct: 10}\n")
    with pytest.raises(config.ConfigError, match="constant of the analytic model"):
        config.load_campaign(path)
    path.write_text("name: c\nseed: 1\nsamples: 2\n"
                    "dispersions:\n  - {path: aero.table_factors.cy, dist: relative, pct: 10}\n")
    with pytest.raises(config.ConfigError, match="used only with aero.model: table"):
        config.load_campaign(path)


def test_a_folder_of_another_table_names_the_content_that_differs(tmp_path):
    """The refusal of a results folder whose table has since changed names the sha256 only
    (``store.layout.differing_fields``), though the recorded one no longer validates."""
    _write(tmp_path / "t.csv")
    c = _campaign(tmp_path, "t.csv")
    manifest = {"campaign": layout.resolved_campaign(c)}
    _write(tmp_path / "t.csv", seed=1)
    diffs = layout.differing_fields(_campaign(tmp_path, "t.csv"), manifest)
    assert len(diffs) == 1 and diffs[0].startswith("aero.table.sha256: "), diffs
