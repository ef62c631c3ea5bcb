"""Sobol' indices (``marv sobol``): the analysis path against the Ishigami function's
analytic indices, the design mapped through the campaign's inverse CDFs, and one tiny engine run
(3 dispersions, 4 base samples = 20 runs of 2.2 s, one compile)."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from SALib.test_functions import Ishigami

from marv_jax import cli
from marv_jax.engine.sampling import Sampler
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.studies import sensitivity

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / "campaigns" / "quickstart.yaml"
SHORT = ["command.trigger=time", "command.time_s=0.1", "initial.alt_m=35500",
         "sim.duration_s=2.2"]
DISPERSIONS = ("dispersions=[{group: moments, paths: [aero.mz0, aero.mz_alpha], dist: relative, "
               "pct: 30}, {path: atmosphere.density_factor, dist: relative, pct: 10}, "
               "{path: wind.azimuth_deg, dist: uniform, low: 0, high: 360}]")
ENGINE_METRICS = ["peak_mass_offset_m", "settling_time_s", "overshoot_pct"]
BASE = 4


def ishigami_indices(a: float = 7.0, b: float = 0.1):
    """Analytic first- and total-order indices of f = sin x1 + a sin² x2 + b x3⁴ sin x1 on
    [−π, π]³."""
    v1 = 0.5 * (1 + b * math.pi**4 / 5) ** 2
    v2 = a**2 / 8
    v13 = b**2 * math.pi**8 * (1 / 18 - 1 / 50)
    v = v1 + v2 + v13
    return np.array([v1, v2, 0.0]) / v, np.array([v1 + v13, v2, v13]) / v


ISHIGAMI_N = 4096  # base samples: 4096 × 5 = 20480 evaluations
ISHIGAMI_TOL = 0.02  # absolute; over seeds 1…10 the largest error at this N was 0.007


def test_ishigami_analytic_values():
    s1, st = ishigami_indices()
    np.testing.assert_allclose(s1, [0.3139, 0.4424, 0.0], atol=1e-4)
    np.testing.assert_allclose(st, [0.5576, 0.4424, 0.2437], atol=1e-4)


def test_sobol_indices_of_ishigami():
    names = ["x1", "x2", "x3"]
    u = sensitivity.saltelli_design(3, ISHIGAMI_N, seed=7)
    assert u.shape == (ISHIGAMI_N * 5, 3) and u.min() >= 0.0 and u.max() < 1.0
    y = Ishigami.evaluate(-math.pi + 2 * math.pi * u, A=7.0, B=0.1)
    df = sensitivity.sobol_indices(y, names, seed=7)
    assert list(df.columns) == list(sensitivity.INDEX_COLUMNS)
    assert df["input"].tolist() == names
    s1, st = ishigami_indices()
    np.testing.assert_allclose(df["S1"], s1, atol=ISHIGAMI_TOL)
    np.testing.assert_allclose(df["ST"], st, atol=ISHIGAMI_TOL)
    # the bootstrap half-widths are small at this N and cover the error
    assert (df["S1_conf"] < 0.05).all() and (df["ST_conf"] < 0.05).all()
    assert (np.abs(df["S1"] - s1) <= df["S1_conf"] + 1e-3).all()


def test_design_layout_and_base_rows():
    d, n = 3, 8
    u = sensitivity.saltelli_design(d, n, seed=3)
    rows = sensitivity.base_rows(d, n)
    assert len(rows) == 2 * n
    for k in range(n):  # A, AB_1 … AB_D, B: AB_j is A with column j from B
        a, b = u[k * (d + 2)], u[k * (d + 2) + d + 1]
        for j in range(d):
            ab = u[k * (d + 2) + 1 + j]
            expect = a.copy()
            expect[j] = b[j]
            np.testing.assert_array_equal(ab, expect)
    with pytest.raises(ConfigError):
        sensitivity.check_base_samples(12)


def test_design_values_are_the_samplers_inverse_cdfs():
    c = config.load_campaign(QUICKSTART, [DISPERSIONS])
    sampler = Sampler(c)
    ids = np.arange(16)
    got = sensitivity.design_values(c, sampler.uniforms(ids))
    want = sampler.values(ids)
    assert list(got) == list(want) == sampler.columns
    for col in want:
        np.testing.assert_array_equal(got[col], want[col], err_msg=col)
    assert sensitivity.input_names(c) == ["group.moments", "atmosphere.density_factor",
                                          "wind.azimuth_deg"]


def test_fill_failed_and_constant_output():
    y, n, fill = sensitivity.fill_failed([1.0, np.nan, 3.0, 2.0], [False, False, False, True])
    assert n == 2 and fill == 3.0
    np.testing.assert_array_equal(y, [1.0, 3.0, 3.0, 3.0])
    df = sensitivity.sobol_indices(np.ones(4 * 5), ["a", "b", "c"])
    assert df[["S1", "ST"]].isna().all().all()


@pytest.fixture(scope="module")
def engine(tmp_path_factory):
    out = tmp_path_factory.mktemp("sobol")
    argv = ["sobol", str(QUICKSTART), "--base-samples", str(BASE), "--out", str(out),
            "--set", DISPERSIONS]
    for m in ENGINE_METRICS:
        argv += ["--metric", m]
    for s in SHORT:
        argv += ["--set", s]
    return cli.main(argv), out


@pytest.mark.slow
def test_engine_sobol_cli(engine):
    rc, out = engine
    assert rc == 0
    table = pd.read_csv(out / "sobol.csv")
    assert len(table) == 3 * len(ENGINE_METRICS)
    for m in ENGINE_METRICS[:2]:
        sub = table[table.metric == m]
        assert sub["input"].tolist() == ["group.moments", "atmosphere.density_factor",
                                         "wind.azimuth_deg"]
        assert np.isfinite(sub[["S1", "S1_conf", "ST", "ST_conf", "spearman"]].to_numpy()).all()
    md = (out / "sobol.md").read_text()
    assert "Sobol' against Spearman" in md and "the rankings **" in md
    assert "20 runs" in md


def test_engine_sobol_api(engine):
    c = config.load_campaign(QUICKSTART, [DISPERSIONS, *SHORT])
    # the kernel is cached by the CLI run; the plain MC run of 8 samples goes through it too
    res = sensitivity.run_sobol(c, BASE, ENGINE_METRICS, mc_samples=8)
    assert res.n_runs == BASE * (3 + 2) and res.design.shape == (20, 3)
    assert res.rows["sample_id"].tolist() == list(range(20))
    values = sensitivity.design_values(c, res.design)
    for col in Sampler(c).columns:
        np.testing.assert_array_equal(res.rows[col].to_numpy(), values[col], err_msg=col)
    for m in ENGINE_METRICS:
        df = res.indices[m]
        assert df.shape == (3, 7)
        assert list(df.columns) == [*sensitivity.INDEX_COLUMNS, "spearman", "spearman_mc"]
        assert res.failed[m]["n_failed"] >= 0
    assert np.isfinite(res.indices["peak_mass_offset_m"][
        ["S1", "S1_conf", "ST", "ST_conf", "spearman", "spearman_mc"]].to_numpy()).all()
    # the MC rows are the campaign's own samples
    mc = Sampler(c.model_copy(update={"samples": 8})).values(np.arange(8))
    np.testing.assert_array_equal(res.mc_rows["aero.mz0"].to_numpy(), mc["aero.mz0"])
    cmp = sensitivity.compare_rankings(res.indices["peak_mass_offset_m"], 8, "spearman_mc")
    assert cmp["noisy"]  # 4 base samples resolve nothing, and sobol.md says so


@pytest.mark.parametrize("extra", [["--base-samples", "12"],
                                   ["--base-samples", "4", "--metric", "no_such_metric"]])
def test_sobol_bad_input_is_exit_2(tmp_path, capsys, extra):
    argv = ["sobol", str(QUICKSTART), "--out", str(tmp_path / "s"), *extra]
    assert cli.main(argv) == 2
    assert "marv: error:" in capsys.readouterr().err
    assert not (tmp_path / "s").exists()
