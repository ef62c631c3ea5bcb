"""The ``grid`` sampler (a full factorial with Monte-Carlo repeats) and the P(failure) map of
``marv report`` for grid campaigns.

The sampler tests need no flight; one tiny grid campaign (0.5 s of flight, 4 cells) is flown
end to end through ``marv run``, grown in place and reported. The map tests use synthetic
results directories in the runner's format (as tests/analysis/test_report.py does).
"""

from __future__ import annotations

import copy
import math
import re
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import yaml
from scipy import stats as sps
from support import TINY, assert_rows_equal, read_rows, write_part, write_yaml

from marv_jax import cli
from marv_jax.analysis import markdown, plots, tables
from marv_jax.engine import sampling
from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.scenario import config
from marv_jax.store import io, layout

# Three axes (one a group of two paths sharing each value) between mc dimensions, so that the
# dimension indices of the mc draws are not simply 0, 1, 2.
AXES = [
    {"path": "controller.omega_n", "dist": "grid", "values": [30.0, 50.0, 80.0]},
    {"group": "air", "paths": ["wind.scale", "turbulence.scale"], "dist": "grid",
     "values": [0.0, 1.0]},
    {"path": "actuator.rate_max_mps", "dist": "grid", "values": [1.0, 2.0]},
]
SHAPE = (3, 2, 2)
N_CELLS = 12


@pytest.fixture(autouse=True)
def _one_device(monkeypatch):
    """cli.main exposes the CPU cores as JAX devices through XLA_FLAGS (only effective before JAX
    starts): keep that out of the other tests' environment."""
    monkeypatch.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")


def grid_campaign(samples: int = 3 * N_CELLS, **changes) -> dict:
    d = copy.deepcopy(TINY)
    d.update(name="grid", sampler="grid", samples=samples, dispersions=[
        {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
        AXES[0],
        {"path": "wind.azimuth_deg", "dist": "uniform", "low": 0.0, "high": 360.0},
        AXES[1],
        {"group": "moments", "paths": ["aero.mz0", "aero.mz_alpha"], "dist": "relative",
         "pct": 20},
        AXES[2],
        {"path": "atmosphere.density_factor", "dist": "relative", "pct": 10, "shape": "normal"},
    ])
    d.update(changes)
    return copy.deepcopy(d)


# --- the sampler ---------------------------------------------------------------------------------

def test_grid_visits_every_cell_repeats_times_in_row_major_order():
    # Fails if a cell is skipped or visited twice in a repeat, if the cell → value mapping is not
    # row-major in list order (last axis fastest), or if a group's paths do not share the value.
    repeats = 3
    c = config.campaign_from_dict(grid_campaign(repeats * N_CELLS))
    s = sampling.Sampler(c)
    assert s.kind == "grid" and s.grid_shape == SHAPE and s.n_cells == N_CELLS
    ids = np.arange(repeats * N_CELLS)
    v = pd.DataFrame(s.values(ids))
    assert (v["wind.scale"] == v["turbulence.scale"]).all()
    assert (v["group.air"] == v["wind.scale"]).all()
    cols = ["controller.omega_n", "wind.scale", "actuator.rate_max_mps"]
    counts = v.groupby(cols).size()
    assert len(counts) == N_CELLS and (counts == repeats).all()
    for i in ids:
        cell = i % N_CELLS
        k = (cell // 4, (cell // 2) % 2, cell % 2)  # written out, not np.unravel_index
        want = [AXES[a]["values"][k[a]] for a in range(3)]
        assert v.loc[i, cols].tolist() == want, i
    # the first n_cells samples are the whole grid once
    assert len(v.iloc[:N_CELLS].groupby(cols).size()) == N_CELLS
    # the grid's uniforms are the bin midpoints the inverse CDF maps back to the values
    u = s.uniforms(ids)
    np.testing.assert_array_equal(u[:, 1], (np.array([k // 4 for k in ids % 12]) + 0.5) / 3)


def test_grid_other_dimensions_are_bitwise_the_mc_draws():
    # Fails if the grid sampler draws its non-grid dimensions in any other way than mc does (a
    # different key, a renumbered dimension d, or draws that depend on the cell or the count).
    seed = 11
    c = config.campaign_from_dict(grid_campaign(5 * N_CELLS))
    s = sampling.Sampler(c)
    ids = np.array([0, 1, 7, 12, 13, 59, 33, 2])
    u = s.uniforms(ids)
    mc_dims = [d.index for d in s.dims if d.entry.dist != "grid"]
    assert mc_dims == [0, 2, 4, 6]
    np.testing.assert_array_equal(u[:, mc_dims], sampling.mc_uniforms(seed, ids, 7)[:, mc_dims])
    key = jax.random.key(seed)  # one (i, d) at a time, eagerly
    for row, i in enumerate(ids[:3]):
        for d in mc_dims:
            want = float(jax.random.uniform(jax.random.fold_in(jax.random.fold_in(key, int(i)),
                                                               d), dtype=jnp.float64))
            assert u[row, d] == want
    # the same campaign with mc (the axes as choice entries at the same indices): equal columns
    mc = grid_campaign(5 * N_CELLS, sampler="mc")
    for d in mc["dispersions"]:
        if d["dist"] == "grid":
            d["dist"] = "choice"
    mc_values = sampling.Sampler(config.campaign_from_dict(mc)).values(ids)
    grid_values = s.values(ids)
    for col in ("aero.cy_alpha", "wind.azimuth_deg", "aero.mz0", "aero.mz_alpha",
                "group.moments", "atmosphere.density_factor"):
        np.testing.assert_array_equal(grid_values[col], mc_values[col], err_msg=col)
    # sample i does not depend on the count
    small = sampling.Sampler(config.campaign_from_dict(grid_campaign(N_CELLS)))
    for col, x in small.values(np.arange(N_CELLS)).items():
        np.testing.assert_array_equal(x, s.values(np.arange(N_CELLS))[col], err_msg=col)


def test_grid_config_hash_leaves_the_sample_count_out():
    # Fails if growing a grid campaign by whole repeats changes its hash (it could not resume),
    # or if the grid's values stopped being hashed.
    h = layout.config_hash(config.campaign_from_dict(grid_campaign(2 * N_CELLS)))
    assert layout.config_hash(config.campaign_from_dict(grid_campaign(7 * N_CELLS))) == h
    other = grid_campaign(2 * N_CELLS)
    other["dispersions"][1] = dict(AXES[0], values=[30.0, 50.0, 81.0])
    assert layout.config_hash(config.campaign_from_dict(other)) != h
    d = config.campaign_from_dict(grid_campaign()).dispersions[1]
    assert d.value_range(50.0) == (30.0, 80.0)


def _axes_only(*entries) -> list:
    return [dict(e) for e in entries]


BAD = {
    # name: (changes to the campaign, key named, message, the word on the key's line)
    "grid dist without the grid sampler": (
        {"sampler": "mc"}, "dispersions.1.dist", "needs sampler: grid", "dist"),
    "grid sampler without an axis": (
        {"dispersions": [{"path": "aero.cy_alpha", "dist": "relative", "pct": 30}]},
        "sampler", "sampler: grid needs at least one grid axis", "sampler"),
    "samples not a multiple of the cells": (
        {"samples": 30}, "samples",
        "30 is not a whole multiple of the grid's 12 cells (3 × 2 × 2): the nearest valid "
        "counts are 24 and 36", "samples"),
    "fewer samples than cells": (
        {"samples": 5}, "samples", "the nearest valid count is 12", "samples"),
    "empty values": (
        {"dispersions": _axes_only(dict(AXES[0], values=[]))}, "dispersions.0.values",
        "at least 1 item", "values"),
    "repeated values": (
        {"dispersions": _axes_only(dict(AXES[0], values=[30.0, 30.0]))},
        "dispersions.0.values", "must be distinct", "values"),
    "a value outside the parameter's domain": (
        {"dispersions": _axes_only(dict(AXES[2], values=[0.0, 2.0]))},
        "dispersions.0.values", "crosses zero for 'actuator.rate_max_mps'", "values"),
}


@pytest.mark.parametrize("case", list(BAD))
def test_bad_grid_input_exits_2_naming_key_and_line(case, tmp_path, capsys):
    # Fails if a bad grid campaign runs, or if its error does not name the file, the key and a
    # line of the YAML that holds that key.
    changes, key, msg, word = BAD[case]
    d = grid_campaign(changes.pop("samples", 24), **changes)
    path = write_yaml(tmp_path / "bad.yaml", d)
    out = tmp_path / "out"
    assert cli.main(["run", str(path), "--out", str(out), "--quiet"]) == 2
    err = capsys.readouterr().err
    assert str(path) in err and f"key '{key}'" in err and msg in err, err
    line = int(re.search(r"\(line (\d+)\)", err).group(1))
    assert word in path.read_text().splitlines()[line - 1], (line, err)
    assert not out.exists()


# --- one tiny grid campaign, end to end ----------------------------------------------------------

def _flown(samples: int) -> dict:
    d = copy.deepcopy(TINY)
    d.update(name="tiny_grid", sampler="grid", samples=samples, chunk_size=8,
             outputs={"histories": {"first": 0, "worst": 0}}, dispersions=[
                 {"path": "controller.omega_n", "dist": "grid", "values": [40.0, 60.0]},
                 {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
                 {"path": "actuator.rate_max_mps", "dist": "grid", "values": [0.05, 2.0]},
                 {"path": "wind.azimuth_deg", "dist": "uniform", "low": 0.0, "high": 360.0}])
    return d


@pytest.fixture(scope="module")
def flown(tmp_path_factory):
    """8 samples (2 repeats of 4 cells) grown to 12, and a fresh 12-sample run."""
    root = tmp_path_factory.mktemp("grid")
    mp = pytest.MonkeyPatch()
    mp.setenv("XLA_FLAGS", "--xla_force_host_platform_device_count=1")  # cli.main leaves it
    try:
        y8 = write_yaml(root / "g8.yaml", _flown(8))
        grown, fresh = root / "grown", root / "fresh"
        runs = [cli.main(["run", str(y8), "--out", str(grown), "--quiet"])]
        first = read_rows(grown)
        runs.append(cli.main(["run", str(y8), "--samples", "12", "--out", str(grown),
                              "--quiet"]))
        manifest = io.read_json(grown / "manifest.json")
        runs.append(cli.main(["run", str(y8), "--samples", "12", "--out", str(fresh),
                              "--quiet"]))
    finally:
        mp.undo()
    return {"root": root, "codes": runs, "first": first, "grown": grown, "fresh": fresh,
            "manifest": manifest}


@pytest.mark.slow
def test_grid_campaign_runs_through_marv_run(flown):
    # Fails if `marv run` cannot fly a grid campaign, or if the rows do not carry each sample's
    # grid values as its parameter columns, cell i mod 4 in row-major order.
    assert flown["codes"] == [0, 0, 0]
    rows = flown["first"]
    assert rows["sample_id"].tolist() == list(range(8))
    cell = rows["sample_id"].to_numpy() % 4
    np.testing.assert_array_equal(rows["controller.omega_n"], np.array([40.0, 60.0])[cell // 2])
    np.testing.assert_array_equal(rows["actuator.rate_max_mps"], np.array([0.05, 2.0])[cell % 2])
    assert flown["manifest"]["sampler"] == "grid" and flown["manifest"]["complete"]
    assert rows[list(METRIC_COLUMNS)[0]].notna().any()


def test_grid_campaign_grows_in_place_bitwise(flown):
    # Fails if growing 8 → 12 samples re-ran the old chunk, refused the folder, or gave rows that
    # differ by one bit from a fresh 12-sample run.
    m = flown["manifest"]
    assert m["samples"] == 12 and m["timings"]["samples_run"] == 4  # only the new chunk
    assert_rows_equal(read_rows(flown["grown"]), read_rows(flown["fresh"]))
    assert_rows_equal(read_rows(flown["grown"]).iloc[:8], flown["first"])


@pytest.mark.slow
def test_report_of_a_flown_grid_campaign(flown):
    # Fails if `marv report` of a real grid campaign draws no map, or if map.csv disagrees with
    # the rows (the map reads the store only).
    assert cli.main(["report", str(flown["fresh"]), "--map-metric", "overshoot_pct"]) == 0
    rep = flown["fresh"] / "report"
    table = pd.read_csv(rep / tables.MAP_FILE)
    rows = read_rows(flown["fresh"])
    want = rows.assign(failed=rows["status"].astype(str) != "ok").groupby(
        ["controller.omega_n", "actuator.rate_max_mps"])["failed"].agg(["size", "sum"])
    got = table.set_index(["controller.omega_n", "actuator.rate_max_mps"])
    np.testing.assert_array_equal(got["n"], want["size"])
    np.testing.assert_array_equal(got["failures"], want["sum"])
    assert (rep / tables.MAP_FAILURE_PNG).stat().st_size > 0
    assert "## Map" in (rep / "summary.md").read_text()


# --- the map of marv report (synthetic results) --------------------------------------------------

SYN_AXES = [
    {"path": "controller.omega_n", "dist": "grid", "values": [30.0, 50.0, 80.0]},
    {"path": "actuator.rate_max_mps", "dist": "grid", "values": [0.5, 2.0]},
    {"group": "air", "paths": ["wind.scale", "turbulence.scale"], "dist": "grid",
     "values": [0.0, 1.0]},
]


def make_grid_results(path: Path, axes=SYN_AXES, repeats: int = 20, seed: int = 3) -> Path:
    """A synthetic grid campaign's results: sample i in cell i mod n_cells (row-major), a
    failure probability per cell (one cell always fails, one never does), overshoot with a few
    non-finite values among the ok runs, the grid columns as the runner writes them."""
    rng = np.random.default_rng(seed)
    shape = tuple(len(a["values"]) for a in axes)
    n_cells = math.prod(shape)
    n = repeats * n_cells
    ids = np.arange(n)
    k = np.stack(np.unravel_index(ids % n_cells, shape), axis=-1)
    cols: dict[str, np.ndarray] = {}
    for a, ax in enumerate(axes):
        v = np.asarray(ax["values"])[k[:, a]]
        for p in ax.get("paths") or [ax["path"]]:
            cols[p] = v
        if "group" in ax:
            cols[f"group.{ax['group']}"] = v
    cols["aero.cy_alpha"] = 1.94 * rng.uniform(0.7, 1.3, n)
    p_fail = 0.05 + 0.3 * k[:, 0] / max(shape[0] - 1, 1)
    if len(axes) > 1:
        p_fail = p_fail + 0.2 * (k[:, 1] == 0)
    p_fail = np.where(k.sum(axis=1) == 0, 0.0, p_fail)  # cell 0: never
    p_fail = np.where(ids % n_cells == n_cells - 1, 1.0, p_fail)  # the last cell: always
    failed = rng.uniform(size=n) < p_fail
    status = np.where(failed, rng.choice(["diverged", "below_ground"], n), "ok")
    met = {c: np.abs(rng.normal(1.0, 0.1, n)) for c in METRIC_COLUMNS}
    met["overshoot_pct"] = 1.0 + 0.01 * k[:, 0] + 0.3 * rng.standard_normal(n)
    met["overshoot_pct"][failed & (rng.uniform(size=n) < 0.5)] = np.nan
    met["overshoot_pct"][~failed & (rng.uniform(size=n) < 0.03)] = np.inf
    runs = pd.concat([pd.DataFrame({"sample_id": ids.astype(np.int64), "status": status}),
                      pd.DataFrame(cols), pd.DataFrame(met)], axis=1)
    for part, lo in enumerate(range(0, n, 64)):
        write_part(path, part, runs.iloc[lo:lo + 64])
    dispersed = [a.get("path") or f"group.{a['group']}" for a in axes] + ["aero.cy_alpha"]
    dispersions = [*axes, {"path": "aero.cy_alpha", "dist": "relative", "pct": 30}]
    io.write_json(path / "manifest.json", {
        "campaign": {"name": "synthetic_grid", "sampler": "grid", "samples": n,
                     "dispersions": dispersions},
        "config_hash": "c0ffee00deadbeef", "sampler": "grid", "samples": n,
        "dispersed": dispersed})
    return path


@pytest.fixture(scope="module")
def grid_results(tmp_path_factory):
    return make_grid_results(tmp_path_factory.mktemp("grid_results") / "res")


def _expected(runs: pd.DataFrame, by: list[str], quantile: float) -> pd.DataFrame:
    """The cells by an independent pandas groupby (not the report's code path)."""
    r = runs.assign(failed=runs["status"] != "ok")
    g = r.groupby(by)
    want = pd.DataFrame({"n": g.size(), "failures": g["failed"].sum()})
    healthy = r[~r["failed"] & np.isfinite(r["overshoot_pct"])]
    want["metric"] = healthy.groupby(by)["overshoot_pct"].quantile(quantile)
    want["healthy"] = healthy.groupby(by).size()
    want["n_excluded"] = want["n"] - want["healthy"].fillna(0)
    return want


@pytest.mark.slow
def test_map_csv_equals_an_independent_groupby(grid_results, tmp_path):
    # Fails if a cell's runs, failures, p̂ or metric statistic differ from a plain pandas groupby
    # over the axis columns (pooling over the third axis and the repeats), or if a failed or
    # non-finite run enters the metric.
    out = tmp_path / "rep"
    assert cli.main(["report", str(grid_results), "--out", str(out), "--map-metric",
                     "overshoot_pct", "--map-stat", "p90"]) == 0
    got = pd.read_csv(out / "map.csv")
    assert list(got.columns) == ["controller.omega_n", "actuator.rate_max_mps", "n", "failures",
                                 "p_hat", "cp_upper", "overshoot_pct_p90", "n_excluded"]
    assert list(zip(got["controller.omega_n"], got["actuator.rate_max_mps"], strict=True)) == [
        (x, y) for x in (30.0, 50.0, 80.0) for y in (0.5, 2.0)]  # row-major, the last fastest
    runs = pd.read_parquet(grid_results / "runs")
    want = _expected(runs, ["controller.omega_n", "actuator.rate_max_mps"], 0.9)
    got = got.set_index(["controller.omega_n", "actuator.rate_max_mps"])
    np.testing.assert_array_equal(got["n"], want["n"])
    np.testing.assert_array_equal(got["failures"], want["failures"])
    np.testing.assert_allclose(got["p_hat"], want["failures"] / want["n"], rtol=0, atol=1e-15)
    np.testing.assert_allclose(got["overshoot_pct_p90"], want["metric"], rtol=1e-12)
    np.testing.assert_array_equal(got["n_excluded"], want["n_excluded"])
    assert got["n"].sum() == len(runs) and (got["n"] == 40).all()
    md = (out / "summary.md").read_text()
    assert "## Map" in md and "![P(failure) per cell](map_failure.png)" in md
    assert "(map_metric.png)" in md
    assert (out / "map_failure.png").stat().st_size > 0 and (out / "map_metric.png").exists()


@pytest.mark.slow
def test_map_over_chosen_axes_and_its_cp_bound_is_the_beta_quantile(grid_results, tmp_path):
    # Fails if --map does not choose (and order) the axes by path or group name, or if the bound
    # is not exactly the one-sided 95 % Clopper–Pearson upper bound beta.ppf(0.95, k+1, n−k)
    # (1 when k = n), or if the annotation differs from the table.
    out = tmp_path / "rep"
    assert cli.main(["report", str(grid_results), "--out", str(out), "--map",
                     "air,controller.omega_n"]) == 0
    got = pd.read_csv(out / "map.csv")
    assert list(got.columns) == ["group.air", "controller.omega_n", "n", "failures", "p_hat",
                                 "cp_upper"]
    runs = pd.read_parquet(grid_results / "runs")
    want = _expected(runs, ["group.air", "controller.omega_n"], 0.5)
    got = got.set_index(["group.air", "controller.omega_n"])
    np.testing.assert_array_equal(got["failures"], want["failures"])
    k, n = got["failures"].to_numpy(), got["n"].to_numpy()
    assert (k == 0).any() and (k > 0).any()
    beta = np.array([1.0 if ki == ni else sps.beta.ppf(0.95, ki + 1, ni - ki)
                     for ki, ni in zip(k, n, strict=True)])
    np.testing.assert_array_equal(got["cp_upper"].to_numpy(), beta)
    # k = n and k = 0: a two-axis grid whose last cell always fails and first never does
    full = make_grid_results(tmp_path / "full", axes=SYN_AXES[:2], repeats=6)
    assert cli.main(["report", str(full), "--out", str(tmp_path / "full_rep")]) == 0
    cells = pd.read_csv(tmp_path / "full_rep" / "map.csv")
    assert (cells.iloc[-1]["failures"], cells.iloc[-1]["n"]) == (6, 6)
    assert cells.iloc[-1]["cp_upper"] == 1.0 and cells.iloc[0]["failures"] == 0
    exact = [1.0 if r.failures == r.n else sps.beta.ppf(0.95, r.failures + 1, r.n - r.failures)
             for r in cells.itertuples()]
    np.testing.assert_array_equal(cells["cp_upper"].to_numpy(), exact)
    md = (tmp_path / "full_rep" / "summary.md").read_text()
    for r in cells.itertuples():  # the annotation of each cell in summary.md's table
        assert f"| {r.failures}/{r.n} ≤ {markdown.pct_text(r.cp_upper)} " in md or \
            f" {r.failures}/{r.n} ≤ {markdown.pct_text(r.cp_upper)} |" in md


def test_map_with_an_unknown_axis_exits_2_naming_it(grid_results, tmp_path, capsys):
    # Fails if a bad --map / --map-metric is accepted, is not named in the message, or if the
    # report was written anyway; or if a non-grid campaign accepts --map.
    out = tmp_path / "rep"
    assert cli.main(["report", str(grid_results), "--out", str(out), "--map",
                     "controller.omega_n,aero.nope"]) == 2
    err = capsys.readouterr().err
    assert "--map: 'aero.nope' is not a grid axis" in err and "controller.omega_n" in err, err
    assert not out.exists()
    assert cli.main(["report", str(grid_results), "--out", str(out), "--map",
                     "aero.cy_alpha"]) == 2  # dispersed, but not a grid axis
    assert "'aero.cy_alpha' is not a grid axis" in capsys.readouterr().err
    assert cli.main(["report", str(grid_results), "--out", str(out), "--map-metric",
                     "overshot_pct"]) == 2
    assert "--map-metric: 'overshot_pct'" in capsys.readouterr().err
    from support import make_results

    mc = make_results(tmp_path / "mc", n=60)
    assert cli.main(["report", str(mc), "--map", "aero.cy_alpha"]) == 2
    assert "not a grid campaign" in capsys.readouterr().err
    assert not (out).exists() and not (mc / "report").exists()


@pytest.mark.slow
def test_one_axis_grid_draws_a_line_of_p_failure(tmp_path):
    # Fails if a one-axis grid gets no map (or a broken one): its cells, the line plot, the
    # section with its table.
    res = make_grid_results(tmp_path / "res", axes=SYN_AXES[:1], repeats=30)
    assert cli.main(["report", str(res), "--map-metric", "overshoot_pct", "--map-stat",
                     "max"]) == 0
    cells = pd.read_csv(res / "report" / "map.csv")
    assert cells["controller.omega_n"].tolist() == [30.0, 50.0, 80.0]
    assert (cells["n"] == 30).all()
    runs = pd.read_parquet(res / "runs")
    want = _expected(runs, ["controller.omega_n"], 1.0)
    np.testing.assert_array_equal(cells["overshoot_pct_max"], want["metric"])
    md = (res / "report" / "summary.md").read_text()
    assert "## Map" in md and "| controller.omega_n | failures/runs |" in md
    assert (res / "report" / "map_failure.png").stat().st_size > 0
    fig = plots.plot_failure_map(tables.map_table(runs, tables.grid_axes(
        io.read_json(res / "manifest.json"))), tables.grid_axes(io.read_json(
            res / "manifest.json")))
    assert len(fig.axes) == 1


def test_shipped_grid_example_validates():
    # Fails if the example campaign stops validating or stops being the small grid it says.
    c = config.load_campaign(Path(__file__).resolve().parents[2] / "campaigns" / "checks"
                             / "grid_example.yaml")
    s = sampling.Sampler(c)
    assert c.sampler == "grid" and s.grid_shape == (3, 3)
    assert [d.paths for d in s.axes] == [("controller.omega_n",), ("actuator.rate_max_mps",)]
    assert c.samples == 4 * s.n_cells and c.sim.duration_s <= 5.0
    assert yaml.safe_load((Path(__file__).resolve().parents[2] / "campaigns" / "checks"
                           / "grid_example.yaml").read_text())["name"] == c.name
