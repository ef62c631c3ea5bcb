"""Derivative-based global sensitivity measures (``marv dgsm``): the index
formula against the Ishigami function's closed-form DGSM and a linear function, normal inputs in
the sampler's coordinates u against their closed forms, the dropping of non-finite
points, and one tiny engine run (4 dispersions, 4 points of a 1.2 s flight, one
compile, about 30 s of the module's time, shared by the CLI report and the finite-difference
check)."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support import make_results

from marv_jax import cli
from marv_jax.engine.problem import Problem
from marv_jax.scenario import config
from marv_jax.store import layout
from marv_jax.studies import dgsm

REPO = Path(__file__).resolve().parents[2]
QUICKSTART = REPO / "campaigns" / "quickstart.yaml"

# --- the formula ---------------------------------------------------------------------------------

A, B = 7.0, 0.1  # Ishigami f = sin x1 + A sin² x2 + B x3⁴ sin x1 on [−π, π]³
ISHIGAMI_N = 4096  # scrambled Sobol' points
# relative; over seeds 1…10 at N = 4096 the largest errors were 1.1e-3 (ν), 1.6e-4 (μ*) and
# the S_T bound carries the sample variance's error as well
ISHIGAMI_RTOL = 5e-3
_EXACT = 1e-12  # same arithmetic on the same rows (constant gradients): rounding only


def ishigami_dgsm(a: float = A, b: float = B):
    """Closed-form ν_i = E[(∂f/∂x_i)²], μ*_i = E|∂f/∂x_i|·2π and Var f of the Ishigami
    function, x uniform on [−π, π]³ (E cos² = E sin² = 1/2, E|cos| = 2/π, E x⁴ = π⁴/5,
    E x⁶ = π⁶/7, E x⁸ = π⁸/9, E|x|³ = π³/4)."""
    pi = math.pi
    nu = np.array([0.5 * (1 + 2 * b * pi**4 / 5 + b**2 * pi**8 / 9), a**2 / 2,
                   8 * b**2 * pi**6 / 7])
    mu_star = np.array([4 * (1 + b * pi**4 / 5), 4 * a, 4 * b * pi**3])
    var = 0.5 * (1 + b * pi**4 / 5) ** 2 + a**2 / 8 + b**2 * pi**8 * (1 / 18 - 1 / 50)
    return nu, mu_star, var


def ishigami_points(n: int, seed: int):
    """Values (n,) and ∂f/∂x (n, 3) at n Sobol' points, x = −π + 2π z."""
    x = -math.pi + 2 * math.pi * dgsm.dgsm_design(3, n, seed)
    f = np.sin(x[:, 0]) + A * np.sin(x[:, 1]) ** 2 + B * x[:, 2] ** 4 * np.sin(x[:, 0])
    grad_x = np.stack([np.cos(x[:, 0]) * (1 + B * x[:, 2] ** 4), A * np.sin(2 * x[:, 1]),
                       4 * B * x[:, 2] ** 3 * np.sin(x[:, 0])], axis=1)
    return f, grad_x


def test_dgsm_of_ishigami():
    f, g = ishigami_points(ISHIGAMI_N, seed=7)
    # the coordinate is x itself, uniform on an interval of length 2π
    df, dropped = dgsm.dgsm_indices(g, f, [-math.pi] * 3, [math.pi] * 3,
                                    ["x1", "x2", "x3"], span=2 * math.pi)
    assert dropped == 0
    assert list(df.columns) == list(dgsm.DGSM_COLUMNS)
    nu, mu_star, var = ishigami_dgsm()
    np.testing.assert_allclose(nu, [7.72, 24.5, 10.99], rtol=1e-3)  # the usual 3 digits
    np.testing.assert_allclose(df["nu"], nu, rtol=ISHIGAMI_RTOL)
    np.testing.assert_allclose(df["mu_star"], mu_star, rtol=ISHIGAMI_RTOL)
    bound = (2 * math.pi) ** 2 * nu / (math.pi**2 * var)
    np.testing.assert_allclose(df["bound_st"], bound, rtol=ISHIGAMI_RTOL)
    # the bound holds: S_T = 0.5576, 0.4424, 0.2437 (test_sensitivity.ishigami_indices)
    assert (df["bound_st"].to_numpy() >= [0.5576, 0.4424, 0.2437]).all()
    # the DGSM order (x2, x3, x1) is not the S_T order (x1, x2, x3): a bound, not an estimate
    assert df.sort_values("rank")["input"].tolist() == ["x2", "x3", "x1"]


def test_dgsm_of_a_linear_function():
    """f = Σ c_i x_i, x_i uniform on [lo_i, hi_i]: ν_i = c_i², μ*_i = |c_i| (hi_i − lo_i),
    bound_i = (12/π²) S_T,i (S_T,i = c_i² (hi − lo)² / 12 / Var f); the same indices from
    the gradients in z = (x − lo)/(hi − lo) (span 1), except ν, which is in z's units."""
    c = np.array([2.0, -0.4, 0.0, 30.0])
    lo, hi = np.array([0.0, -1.0, 5.0, 0.9]), np.array([1.0, 3.0, 6.0, 1.1])
    z = dgsm.dgsm_design(4, 1024, seed=3)
    f = (lo + z * (hi - lo)) @ c
    g = np.tile(c, (len(z), 1))
    df, dropped = dgsm.dgsm_indices(g, f, lo, hi, list("abcd"), span=hi - lo)
    assert dropped == 0
    in_z, _ = dgsm.dgsm_indices(g * (hi - lo), f, lo, hi, list("abcd"))
    np.testing.assert_allclose(in_z["nu"], (c * (hi - lo)) ** 2, rtol=_EXACT, atol=0)
    pd.testing.assert_frame_equal(in_z.drop(columns="nu"), df.drop(columns="nu"),
                                  rtol=_EXACT)
    np.testing.assert_allclose(df["nu"], c**2, rtol=_EXACT, atol=0)
    np.testing.assert_allclose(df["mu_star"], np.abs(c) * (hi - lo), rtol=_EXACT, atol=0)
    var = float(np.var(f, ddof=1))
    st = c**2 * (hi - lo) ** 2 / 12 / var
    np.testing.assert_allclose(df["bound_st"], 12 / math.pi**2 * st, rtol=_EXACT, atol=0)
    assert df["rank"].tolist() == [2, 3, 4, 1]


def test_dgsm_drops_non_finite_points():
    f, g = ishigami_points(64, seed=1)
    ref, _ = dgsm.dgsm_indices(g, f, [-math.pi] * 3, [math.pi] * 3, ["a", "b", "c"])
    f_bad, g_bad = f.copy(), g.copy()
    f_bad[3] = np.nan
    g_bad[10, 1] = np.inf
    g_bad[20, 2] = np.nan
    df, dropped = dgsm.dgsm_indices(g_bad, f_bad, [-math.pi] * 3, [math.pi] * 3,
                                           ["a", "b", "c"])
    assert dropped == 3
    assert np.isfinite(df[["nu", "bound_st", "mu_star"]].to_numpy()).all()
    keep = np.setdiff1d(np.arange(64), [3, 10, 20])
    want, _ = dgsm.dgsm_indices(g[keep], f[keep], [-math.pi] * 3, [math.pi] * 3,
                                       ["a", "b", "c"])
    pd.testing.assert_frame_equal(df, want)
    assert not df.equals(ref)
    every, n = dgsm.dgsm_indices(np.full((4, 3), np.nan), np.ones(4), [0] * 3, [1] * 3,
                                        ["a", "b", "c"])
    assert n == 4 and every[["nu", "bound_st", "mu_star"]].isna().all().all()


def test_dgsm_design_is_a_prefix():
    """Point i depends on (seed, dimension, i) only: a longer design extends a shorter one."""
    np.testing.assert_array_equal(dgsm.dgsm_design(5, 8, 11)[:4],
                                  dgsm.dgsm_design(5, 4, 11))
    with pytest.raises(config.ConfigError):
        dgsm.check_dgsm_points(1)


def test_dgsm_inputs_groups_and_held_entries():
    """Input ranges in the results' column units (a relative group by its factor: one
    coordinate, also where its nominal values have both signs), the u intervals' lengths, and
    held choice entries (no compile: a Search compiles on its first call)."""
    from marv_jax.studies import worst_case

    c = config.load_campaign(REPO / "campaigns" / "paper_dispersion_grouped.yaml",
                             ["dispersions=[{group: aero_all, paths: [aero.cy_alpha, aero.mz0, "
                              "aero.mz_alpha], dist: relative, pct: 30}, {path: wind.scale, "
                              "dist: uniform, low: 0, high: 1}, {path: actuator.omega_a, "
                              "dist: choice, values: [250, 300, 350]}]"])
    search = worst_case.Search(c)
    names, lo, hi, span, notes = dgsm.dgsm_inputs(search)
    assert names == ["group.aero_all", "wind.scale"]
    np.testing.assert_allclose(lo, [0.7, 0.0], rtol=_EXACT)
    np.testing.assert_allclose(hi, [1.3, 1.0], rtol=_EXACT)
    np.testing.assert_array_equal(span, [1.0, 1.0])
    assert notes == []
    held = dgsm._held_values(search, 16)
    j = search.box.paths.index("actuator.omega_a")
    assert set(held[:, j]) <= {250.0, 300.0, 350.0} and len(set(held[:, j])) > 1


# --- normal inputs in the sampler's coordinates u (no compile) -----------------------------------

_NORMALS = ("dispersions=[{path: initial.alt_m, dist: normal, mean: 50000, std: 300}, "
            "{path: initial.speed_mps, dist: normal, mean: 7000, std: 20, truncate: 2}, "
            "{path: wind.scale, dist: uniform, low: 0, high: 1}]")
_NORMAL_N = 65536  # Sobol' points (numpy only: milliseconds)
# relative, over seeds 1…8 at N = 65 536: the ±2σ normal's ν, μ* and bound within 3e-8, 5e-9,
# 2e-5 (the bound carries Var f's sampling error); the untruncated normal's ν within 5 % (its
# ∂x/∂u = σ/φ(z) peaks at the ±4σ ends of its u interval: 0.0021 of the mass carries most of ν)
_TRUNC_RTOL, _TAIL_RTOL = 1e-4, 0.1


def normal_dgsm(sigma: float, k: float):
    """f = x, x ~ N(μ, σ²) truncated at ±k σ, in u: ∂f/∂u = σ m / φ(z) (m = Φ(k) − Φ(−k), u
    uniform on [0, 1]), so ν = σ² m ∫ e^{z²/2} √(2π) dz over ±k = σ² m 2π erfi(k/√2),
    μ* = E|∂f/∂u| = 2kσ (the range), Var f = σ² (1 − 2kφ(k)/m)."""
    from scipy import special

    m = special.ndtr(k) - special.ndtr(-k)
    nu = sigma**2 * m * 2 * math.pi * special.erfi(k / math.sqrt(2))
    var = sigma**2 * (1 - 2 * k * math.exp(-k * k / 2) / math.sqrt(2 * math.pi) / m)
    return nu, 2 * k * sigma, var


def test_dgsm_of_normal_inputs_in_u():
    """f = a·x1 + b·x2 + c·x3 with x1 an untruncated normal (u on [Φ(−4), Φ(4)]), x2 a normal
    truncated at ±2σ, x3 uniform, through the box's own map and slope (``dgsm_points``,
    ``Box.values``, ``Box.jacobian``): ν, μ* and the bound against their closed forms, and the
    bound above the exact S_T,i = coef_i² Var x_i / Σ (in u the bound of a normal input is
    loose: ≈ 410 S_T at ±4σ, 3.0 S_T at ±2σ, against 12/π² for the uniform)."""
    from marv_jax.studies import worst_case

    c = config.load_campaign(QUICKSTART, [_NORMALS])
    box = worst_case.build_box(Problem(c))
    names, lo, hi, span, notes = dgsm.dgsm_inputs(worst_case.Search(c))
    assert names == ["initial.alt_m", "initial.speed_mps", "wind.scale"]
    np.testing.assert_allclose(lo, [50000 - 4 * 300, 7000 - 2 * 20, 0.0], rtol=1e-12)
    np.testing.assert_allclose(span, [1 - 2 * worst_case.U_TAIL, 1.0, 1.0], rtol=_EXACT)
    assert any(n.startswith("initial.alt_m: an untruncated normal") for n in notes)
    coef = np.array([1e-3, 0.05, 2.0])  # comparable variances: 0.09, 0.77, 0.33
    u = dgsm.dgsm_points(box, _NORMAL_N, seed=5)
    assert (u >= box.u_lo).all() and (u <= box.u_hi).all()
    x = box.values(u, np.zeros((len(u), len(box.paths))))
    g = np.einsum("nkj,j->nk", box.jacobian(u), coef)  # ∂f/∂u_k = Σ_j coef_j ∂x_j/∂u_k
    df, dropped = dgsm.dgsm_indices(g, x @ coef, lo, hi, names, span)
    assert dropped == 0
    # the untruncated one: u uniform on [ε, 1 − ε] is the ±4σ truncated normal's u stretched
    nu4, mu4, var4 = normal_dgsm(300.0, 4.0)
    nu2, mu2, var2 = normal_dgsm(20.0, 2.0)
    L = span[0]
    var = np.array([var4, var2, 1 / 12]) * coef**2
    assert df["nu"][0] == pytest.approx(coef[0] ** 2 * nu4 / L**2, rel=_TAIL_RTOL)
    assert df["mu_star"][0] == pytest.approx(coef[0] * mu4, rel=_TAIL_RTOL)
    assert df["nu"][1] == pytest.approx(coef[1] ** 2 * nu2, rel=_TRUNC_RTOL)
    assert df["mu_star"][1] == pytest.approx(coef[1] * mu2, rel=_TRUNC_RTOL)
    assert df["nu"][2] == pytest.approx(coef[2] ** 2, rel=_EXACT)
    bound = np.array([coef[0] ** 2 * nu4, coef[1] ** 2 * nu2, coef[2] ** 2]) / (
        math.pi**2 * var.sum())
    np.testing.assert_allclose(df["bound_st"][1:], bound[1:], rtol=_TRUNC_RTOL)
    assert df["bound_st"][0] == pytest.approx(bound[0], rel=_TAIL_RTOL)
    s_t = var / var.sum()
    assert (df["bound_st"].to_numpy() >= s_t).all()
    np.testing.assert_allclose(df["bound_st"] / s_t,
                               [nu4 / (math.pi**2 * var4), nu2 / (math.pi**2 * var2),
                                12 / math.pi**2], rtol=_TAIL_RTOL)


def test_gaussian_poincare_constant_for_normal_inputs():
    """The same linear f through ``run_dgsm``'s path (``gaussian_coordinates``): a normal
    input's bound uses σ² E[(∂f/∂x)²] / Var f, which for f linear in x is σ_i² a_i² / Var f
    exactly — S_T,i × σ²/Var x_i (1.29 at ±2σ, 1.00 at ±4σ: the truncation) instead of the
    u-constant's 3.0 and 410 — while the uniform input keeps (hi − lo)²/π² (12/π² S_T)."""
    from marv_jax.studies import worst_case

    c = config.load_campaign(QUICKSTART, [_NORMALS])
    box = worst_case.build_box(Problem(c))
    names, lo, hi, span, _ = dgsm.dgsm_inputs(worst_case.Search(c))
    coef = np.array([1e-3, 0.05, 2.0])
    u = dgsm.dgsm_points(box, _NORMAL_N, seed=5)
    x = box.values(u, np.zeros((len(u), len(box.paths))))
    g = np.einsum("nkj,j->nk", box.jacobian(u), coef)
    sigma, slope = dgsm.gaussian_coordinates(box, u)
    np.testing.assert_array_equal(sigma[:2], [300.0, 20.0])
    assert np.isnan(sigma[2])
    f = x @ coef
    df, dropped = dgsm.dgsm_indices(g, f, lo, hi, names, span, sigma, slope)
    assert dropped == 0 and list(df["constant"]) == ["gaussian", "gaussian", "uniform"]
    var_f = np.var(f, ddof=1)
    np.testing.assert_allclose(df["bound_st"][:2], (sigma[:2] * coef[:2]) ** 2 / var_f,
                               rtol=_EXACT)  # ∂f/∂x = a exactly: only rounding
    _, _, var4 = normal_dgsm(300.0, 4.0)
    _, _, var2 = normal_dgsm(20.0, 2.0)
    s_t = np.array([var4, var2, 1 / 12]) * coef**2
    s_t /= s_t.sum()
    ratio = df["bound_st"].to_numpy() / s_t
    np.testing.assert_allclose(ratio, [300.0**2 / var4, 20.0**2 / var2, 12 / math.pi**2],
                               rtol=_TRUNC_RTOL * 10)  # Var f of the design vs the closed form
    assert (ratio >= 1.0).all() and ratio[1] == pytest.approx(1.29, abs=0.01)


# --- the engine: one short campaign, one compile -------------------------------------------------

_GRAD_RTOL = 1e-4  # jax.grad vs central differences, h = 1e-4 in box units, float64
_H = 1e-4
_POINTS = 4  # the DGSM batch; the finite-difference batch has the same shape (no recompile)
# the dispersions of test_report.make_results' synthetic rows, on a 1.2 s flight from 35.5 km
# (q ≈ 200 kPa, as the paper campaign's trigger) with the command at t = 0.1 s: the roll is
# still short of the command at the end, so the surrogate is its closest approach (negative);
# smooth all the same, and what matters here is the gradient, not the physics
DISPERSIONS = ("dispersions=[{path: aero.cy_alpha, dist: relative, pct: 30}, "
               "{path: atmosphere.density_factor, dist: relative, pct: 10}, "
               "{path: wind.azimuth_deg, dist: uniform, low: 0, high: 360}, "
               "{path: aero.mz_alpha, dist: relative, pct: 30}]")
SHORT = ["command.trigger=time", "command.time_s=0.1", "initial.alt_m=35500",
         "sim.duration_s=1.2", "samples=40", "wind.scale=0"]  # the wind profile off
INPUTS = ["aero.cy_alpha", "atmosphere.density_factor", "wind.azimuth_deg", "aero.mz_alpha"]


@pytest.fixture(scope="module")
def reported(tmp_path_factory):
    """A tiny results directory (test_report's 40 synthetic rows) whose manifest holds a real
    short campaign with the same dispersions: ``marv dgsm DIR --points 4`` stores the study in
    DIR/dgsm/, then ``marv report DIR`` (which never runs the engine) shows it."""
    c = config.load_campaign(QUICKSTART, [DISPERSIONS, *SHORT])
    path = make_results(tmp_path_factory.mktemp("dgsm"), 40, histories=False,
                        config_hash=layout.config_hash(c))
    manifest = json.loads((path / "manifest.json").read_text())
    manifest["campaign"] = layout.resolved_campaign(c)
    (path / "manifest.json").write_text(json.dumps(manifest))
    rc = cli.main(["dgsm", str(path), "--points", str(_POINTS)])
    assert rc == 0
    assert not (path / "report").exists()  # the study writes into the store only
    rc = cli.main(["report", str(path)])
    return rc, path, c


@pytest.mark.slow
def test_report_dgsm_cli(reported):
    rc, path, _ = reported
    assert rc == 0
    table = pd.read_csv(path / "report" / "dgsm.csv")
    assert sorted(table["input"]) == sorted(INPUTS)  # every box input
    assert np.isfinite(table[["lo", "hi", "nu", "bound_st", "mu_star", "spearman",
                              "prcc"]].to_numpy()).all()
    assert set(table["rank"]) <= {1, 2, 3, 4}
    assert (table["n_points"] == _POINTS).all() and (table["n_dropped"] == 0).all()
    assert (table["metric"] == "overshoot_pct").all()
    # the wind is off (scale 0) in this campaign: its azimuth has exactly no effect
    az = table.set_index("input").loc["wind.azimuth_deg"]
    assert az["nu"] == 0.0 and az["mu_star"] == 0.0 and az["rank"] == 4
    text = (path / "report" / "summary.md").read_text()
    section = text.split("## Derivative-based sensitivity", 1)[1].split("\n## ", 1)[0]
    assert "points: 4" in section and "dropped (non-finite surrogate or gradient): 0" in section
    assert "| DGSM rank | input |" in section and "rank by \\|ρ\\|" in section
    for name in INPUTS:
        assert f"| {name} |" in section
    # the stored study: its indices and its metadata, keyed to the campaign's config hash
    meta = json.loads((path / "dgsm" / "dgsm.json").read_text())
    assert meta["config_hash"] == layout.config_hash(reported[2])
    assert meta["n_points"] == _POINTS and meta["metric"] == "overshoot_pct"
    stored = pd.read_csv(path / "dgsm" / "indices.csv").set_index("input")
    np.testing.assert_allclose(table.set_index("input").loc[stored.index, "nu"], stored["nu"],
                               rtol=1e-12)  # the report shows the stored numbers (CSV round trip)


@pytest.mark.slow
def test_report_refuses_a_dgsm_study_of_another_campaign(reported, tmp_path, capsys):
    """A DGSM study left in a folder whose campaign changed is never shown as this one's."""
    import shutil

    _, path, _ = reported
    other = tmp_path / "other"
    shutil.copytree(path, other)
    meta_path = other / "dgsm" / "dgsm.json"
    meta = json.loads(meta_path.read_text())
    meta["config_hash"] = "0" * 64
    meta_path.write_text(json.dumps(meta))
    assert cli.main(["report", str(other), "--out", str(tmp_path / "rep")]) == 2
    assert "another campaign" in capsys.readouterr().err
    assert not (tmp_path / "rep").exists()


@pytest.mark.slow
def test_dgsm_gradient_matches_central_differences(reported):
    """The gradients the indices use (``surrogate_value_and_grad`` through the report's
    compiled search) equal central differences of the same surrogate, at the report's first
    point, for its two most influential inputs: one batch of 4 rows z0 ± h e_k."""
    _, path, c = reported
    manifest = json.loads((path / "manifest.json").read_text())
    search = dgsm.dgsm_search(layout.campaign_from_manifest(manifest))
    assert search is dgsm.dgsm_search(c)  # cached: no second compile
    assert all(k >= 0 for k in search.box.coord)  # nothing held: the held values are unused
    names = list(search.box.names)
    table = pd.read_csv(path / "report" / "dgsm.csv").sort_values("rank")
    top = [names.index(name) for name in table["input"][:2]]
    z0 = dgsm.dgsm_design(len(names), _POINTS, c.seed)[0]
    rows = []
    for k in top:
        e = np.zeros(len(names))
        e[k] = _H
        rows += [z0 + e, z0 - e]
    f, g = dgsm.surrogate_value_and_grad(search, np.array(rows),
                                                np.zeros((len(rows), len(search.box.paths))))
    assert np.isfinite(f).all() and np.isfinite(g).all()
    for j, k in enumerate(top):
        fd = (f[2 * j] - f[2 * j + 1]) / (2 * _H)
        grad = 0.5 * (g[2 * j, k] + g[2 * j + 1, k])  # = ∂f/∂z_k at z0 up to O(h²)
        assert grad == pytest.approx(fd, rel=_GRAD_RTOL), names[k]


def test_report_dgsm_bad_input_is_exit_2(tmp_path, capsys):
    """``marv report --dgsm N`` is the shorthand of ``marv dgsm DIR --points N`` then the
    report: bad input stops it before anything is written."""
    path = make_results(tmp_path / "r", 20, histories=False)  # its manifest: no real campaign
    assert cli.main(["dgsm", str(path), "--points", "4"]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert cli.main(["report", str(path), "--dgsm", "4"]) == 2
    assert "manifest.json" in capsys.readouterr().err
    assert cli.main(["report", str(path), "--dgsm", "4", "--dgsm-metric", "rise_time_s"]) == 2
    assert "no smooth surrogate" in capsys.readouterr().err
    assert cli.main(["report", str(path), "--dgsm", "1"]) == 2
    assert not (path / "report").exists() and not (path / "dgsm").exists()


_CENTRAL_NU_RTOL = 1e-3  # ν from central differences (h = 1e-4 in u) against reverse mode
_CENTRAL_NU_FLOOR = 1e-18  # an input without effect: round-off of the lanes, not 0 (≈ 1e-23)


@pytest.mark.slow
def test_dgsm_by_central_differences_gives_reverse_modes_indices(reported, tmp_path):
    """``marv dgsm --derivative central`` on the same points: the indices of reverse mode, an
    input without effect ≈ 0 (round-off, not exactly 0), and the method recorded."""
    import shutil

    _, path, _ = reported
    other = tmp_path / "central"
    shutil.copytree(path, other)
    assert cli.main(["dgsm", str(other), "--points", str(_POINTS), "--derivative", "central"]) == 0
    rev = pd.read_csv(path / "dgsm" / "indices.csv").set_index("input")
    cen = pd.read_csv(other / "dgsm" / "indices.csv").set_index("input").loc[rev.index]
    np.testing.assert_allclose(cen["nu"], rev["nu"], rtol=_CENTRAL_NU_RTOL,
                               atol=_CENTRAL_NU_FLOOR)
    assert json.loads((other / "dgsm" / "dgsm.json").read_text())["timings"]["derivative"] \
        == "central"
    assert json.loads((path / "dgsm" / "dgsm.json").read_text())["timings"]["derivative"] \
        == "reverse"
