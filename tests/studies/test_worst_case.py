"""Gradient worst-case search: the box in the sampler's coordinates (its
points the sampler's draws, its slope and chain rule against central differences), gradients
through the scan, and beating Monte Carlo."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from marv_jax.engine.problem import Problem
from marv_jax.scenario import config
from marv_jax.studies import worst_case

ROOT = Path(__file__).resolve().parents[2]
_GRAD_RTOL = 1e-4  # jax.grad vs central differences (h = 1e-4 in u, float64)
# A short form of the paper campaign: the same dispersion box and controller, the command at
# t = 0.2 s from h = 35.5 km (q ≈ 200 kPa, as the paper campaign's trigger), 2.3 s long.
_SHORT = ["command.trigger=time", "command.time_s=0.2", "initial.alt_m=35500",
          "sim.duration_s=2.3", "chunk_size=500"]


@pytest.fixture(scope="module")
def short_campaign():
    # world (ii) of docs/findings.md: the paper's dispersion box in the envelope wind. The search
    # holds a random air (layered profiles, turbulence) at one draw, which the Monte-Carlo
    # samples it is compared with do not share, so the comparison is made where the air is a
    # function of the box alone.
    return config.load_campaign(ROOT / "campaigns/paper_dispersion_air_start.yaml",
                                _SHORT + ["samples=2000"])


@pytest.fixture(scope="module")
def search(short_campaign):
    # forward mode, as `marv worst-case` runs it (reverse mode: tests/studies/test_dgsm.py)
    return worst_case.Search(short_campaign, "overshoot_pct", mode="forward")


def test_box_covers_the_dispersions(search):
    box = search.box
    assert box.n_coords == len(search.problem.dims)  # every entry here is bounded
    i = box.paths.index("aero.cy_alpha")
    assert (box.lo[i], box.hi[i]) == pytest.approx((1.94 * 0.7, 1.94 * 1.3))
    j = box.paths.index("wind.azimuth_deg")
    assert (box.lo[j], box.hi[j]) == (0.0, 360.0)


# --- the box in the sampler's coordinates (no compile) -------------------------------------------

# a mixed-sign relative group (c_y^α > 0, m_z0 > 0, m_z^α < 0), an untruncated normal, normals
# truncated at ±3σ and to an interval, a relative entry of normal shape, a uniform, a held choice
_MIXED = ("dispersions=[{group: aero_all, paths: [aero.cy_alpha, aero.mz0, aero.mz_alpha], "
          "dist: relative, pct: 30}, "
          "{path: initial.alt_m, dist: normal, mean: 50000, std: 300}, "
          "{path: initial.speed_mps, dist: normal, mean: 7000, std: 20, truncate: 3}, "
          "{path: initial.flight_path_deg, dist: normal, mean: -10, std: 0.1, "
          "truncate: [-10.2, -9.9]}, "
          "{path: atmosphere.density_factor, dist: relative, pct: 10, shape: normal}, "
          "{path: wind.scale, dist: uniform, low: 0, high: 1}, "
          "{path: actuator.omega_a, dist: choice, values: [250, 300, 350]}]")
_ROUND = 1e-15  # one float64 rounding of the factor's product (x / nominal)
_REF_RTOL = 1e-12  # scipy.stats.norm.ppf against the sampler's ndtri: the same Φ⁻¹ to rounding
# box.jacobian against central differences of box.values (h = 1e-5 in u, u ∈ [0.02, 0.98]):
# the truncation error h² x‴ / (6 x′) stays below 1e-7 there, the rounding error
# ε |x| / (h |x′|) below 2e-6 (initial.alt_m: |x| / |x′| ≈ 50 000 / 750 at the median);
# observed 4e-8 (alt_m), 1e-11 (the group)
_SLOPE_H, _SLOPE_RTOL = 1e-5, 1e-5


@pytest.fixture(scope="module")
def mixed_box():
    c = config.load_campaign(ROOT / "campaigns/paper_dispersion_grouped.yaml", [_MIXED])
    return c, worst_case.build_box(Problem(c))


def _rows(box, n, seed=0, lo=0.0, hi=1.0):
    u = np.random.default_rng(seed).uniform(lo, hi, (n, box.n_coords))
    return np.clip(u, box.u_lo, box.u_hi)


def test_box_points_are_the_samplers_draws(mixed_box):
    """One coordinate per dimension of the sampler's design (the group is one), u itself: the
    box's values at u are the sampler's own ``values_at(u)`` (bitwise), a relative group moves
    its paths by one shared factor (also the negative m_z^α: no path runs min → max on its
    own), a normal entry follows Φ⁻¹(u), and an untruncated one stays within mean ± 4σ."""
    from scipy import stats

    from marv_jax.engine import sampling

    c, box = mixed_box
    sampler = sampling.Sampler(c)
    assert box.names == ("group.aero_all", "initial.alt_m", "initial.speed_mps",
                         "initial.flight_path_deg", "atmosphere.density_factor", "wind.scale")
    assert box.coord[box.paths.index("actuator.omega_a")] == -1  # the choice is held
    u = np.concatenate([_rows(box, 64), [box.u_lo, box.u_hi]])
    held = np.full((len(u), len(box.paths)), 300.0)
    x = box.values(u, held)
    full = np.full((len(u), sampler.n_dims), 0.5)
    full[:, :box.n_coords] = u  # the searched dimensions are the first six here
    drawn = sampler.values_at(full)
    for j, path in enumerate(box.paths):
        if box.coord[j] >= 0:
            np.testing.assert_array_equal(x[:, j], drawn[path], err_msg=path)
    np.testing.assert_array_equal(x[:, box.paths.index("actuator.omega_a")], 300.0)
    group = [box.paths.index(p) for p in ("aero.cy_alpha", "aero.mz0", "aero.mz_alpha")]
    nominal = np.array(box.dims[0].nominal)
    assert nominal[2] < 0 < nominal[0]
    ratio = x[:, group] / nominal
    np.testing.assert_allclose(ratio, ratio[:, :1].repeat(3, axis=1), rtol=_ROUND, atol=0)
    np.testing.assert_allclose(ratio[:, 0], drawn["group.aero_all"], rtol=_ROUND, atol=0)
    # the all-high corner: every path at 1.3 × nominal, m_z^α at its most negative
    np.testing.assert_allclose(x[-1, group], 1.3 * nominal, rtol=_ROUND)
    j = box.paths.index("aero.mz_alpha")
    assert x[-1, j] == pytest.approx(box.lo[j], rel=_ROUND)
    # normals: Φ⁻¹ of u (an independent reference), the untruncated one within ± 4σ
    k = box.paths.index("initial.alt_m")
    np.testing.assert_allclose(x[:, k], 50000 + 300 * stats.norm.ppf(u[:, 1]), rtol=_REF_RTOL)
    assert (box.u_lo[1], box.u_hi[1]) == pytest.approx((stats.norm.cdf(-4), stats.norm.cdf(4)),
                                                       rel=_REF_RTOL)
    assert (box.lo[k], box.hi[k]) == pytest.approx((50000 - 4 * 300, 50000 + 4 * 300),
                                                   rel=_REF_RTOL)
    s = box.paths.index("initial.speed_mps")
    assert (box.lo[s], box.hi[s]) == pytest.approx((7000 - 3 * 20, 7000 + 3 * 20), rel=_REF_RTOL)
    f = box.paths.index("initial.flight_path_deg")
    assert (box.lo[f], box.hi[f]) == pytest.approx((-10.2, -9.9), rel=_REF_RTOL)
    # Monte-Carlo samples are points of the box at their own uniforms (none beyond 4σ here)
    ids = np.arange(8)
    assert np.all(np.abs(sampler.values(ids)["initial.alt_m"] - 50000) < 4 * 300)
    drawn = sampler.values(ids)
    x = box.values(box.sample_coords(ids), np.zeros((8, len(box.paths))))
    for j, path in enumerate(box.paths):
        if box.coord[j] >= 0:
            np.testing.assert_array_equal(x[:, j], drawn[path], err_msg=path)


def test_box_jacobian_matches_central_differences(mixed_box):
    """∂x/∂u (the entry's ``inverse_cdf_slope``, analytic) against central differences of the
    sampler's own map, for every kind of entry in the box."""
    _, box = mixed_box
    u = _rows(box, 16, seed=1, lo=0.02, hi=0.98)
    held = np.zeros((len(u), len(box.paths)))
    jac = box.jacobian(u)
    assert jac.shape == (len(u), box.n_coords, len(box.paths))
    fd = np.zeros_like(jac)
    for k in range(box.n_coords):
        e = np.zeros(box.n_coords)
        e[k] = _SLOPE_H
        fd[:, k] = (box.values(u + e, held) - box.values(u - e, held)) / (2 * _SLOPE_H)
    np.testing.assert_allclose(jac, fd, rtol=_SLOPE_RTOL, atol=0)


def _stand_in(xp, x, mid, half):
    """An analytic stand-in for the surrogate: O(1) arguments on every path's range."""
    y = (x - mid) / half
    return xp.sum(xp.sin(y)) + 0.3 * xp.sum(y * y)


_CHAIN_H, _CHAIN_RTOL = 1e-5, 1e-6  # h in u; f‴ h² / 6 and ε |f| / h both below 1e-8
_MODES_RTOL = 1e-12  # forward and reverse mode: the same products, reordered
_CENTRAL_RTOL = 1e-6  # central mode, h = 1e-4 in u: f‴ h² / 6 ≲ 1e-8 here, ε |f| / h ≈ 1e-12


def test_chain_rule_matches_central_differences(mixed_box):
    """``worst_case.chain_rule`` (∂f/∂u = J ∂f/∂x inside the compiled function, both modes)
    against central differences in u of f(box.values(u)), f an analytic stand-in for the
    surrogate (one small compile per mode)."""
    _, box = mixed_box
    on = np.asarray(box.coord) >= 0
    mid = np.where(on, 0.5 * (np.nan_to_num(box.lo) + np.nan_to_num(box.hi)), 300.0)
    half = np.where(on, 0.5 * (np.nan_to_num(box.hi) - np.nan_to_num(box.lo)), 1.0)

    def f(x, remat=True):
        return _stand_in(jnp, x, mid, half)

    u = _rows(box, 4, seed=2, lo=0.02, hi=0.98)
    held = np.full((len(u), len(box.paths)), 300.0)
    x, jac = box.values(u, held), box.jacobian(u)
    grads = {}
    for mode in worst_case.MODES:
        fn = jax.jit(jax.vmap(worst_case.chain_rule(f, mode)))
        value, grads[mode] = jax.device_get(fn(jnp.asarray(x), jnp.asarray(jac)))
        np.testing.assert_allclose(value, [_stand_in(np, row, mid, half) for row in x],
                                   rtol=_MODES_RTOL)
    np.testing.assert_allclose(grads["forward"], grads["reverse"], rtol=_MODES_RTOL, atol=0)
    np.testing.assert_allclose(grads["central"], grads["reverse"], rtol=_CENTRAL_RTOL, atol=0)
    fd = np.zeros((len(u), box.n_coords))
    for k in range(box.n_coords):
        e = np.zeros(box.n_coords)
        e[k] = _CHAIN_H
        plus, minus = box.values(u + e, held), box.values(u - e, held)
        fd[:, k] = [(_stand_in(np, a, mid, half) - _stand_in(np, b, mid, half)) / (2 * _CHAIN_H)
                    for a, b in zip(plus, minus, strict=True)]
    np.testing.assert_allclose(grads["reverse"], fd, rtol=_CHAIN_RTOL, atol=0)


# --- the search on the real kernel ---------------------------------------------------------------

_STARTS = 2  # MC starts; with the two corners the compiled batch is 4 lanes



@pytest.mark.slow
def test_gradient_matches_central_differences(search):
    """∂f/∂u of the real surrogate (its chain rule through the inverse CDFs): rows u ± h e_k
    for two parameters, one batch of 4, the shape the search compiles."""
    n = search.box.n_coords
    rng = np.random.default_rng(0)
    z = rng.uniform(0.2, 0.8, n)
    h = 1e-4
    names = ("aero.cy_alpha", "atmosphere.density_factor")
    rows = []
    for name in names:
        e = np.zeros(n)
        e[search.box.names.index(name)] = h
        rows += [z + e, z - e]
    held = np.tile(np.nan_to_num(search.box.lo), (len(rows), 1))
    f, g = jax.device_get(search.value_and_grad(jnp.asarray(np.array(rows)), jnp.asarray(held)))
    assert np.isfinite(f).all()
    for k, name in enumerate(names):
        d = search.box.names.index(name)
        fd = (f[2 * k] - f[2 * k + 1]) / (2 * h)
        grad = 0.5 * (g[2 * k, d] + g[2 * k + 1, d])  # = ∂f/∂z at z up to O(h²)
        assert grad == pytest.approx(fd, rel=_GRAD_RTOL), name


@pytest.mark.slow
def test_central_differences_match_forward_mode_on_the_surrogate(short_campaign, search):
    """``Search(mode="central")`` (2k + 1 forward passes a point, one batched call) gives the
    forward mode's ∂f/∂u of the real surrogate, every coordinate, at two points."""
    central = worst_case.Search(short_campaign, "overshoot_pct", mode="central")
    rng = np.random.default_rng(3)
    z = rng.uniform(0.2, 0.8, (2, search.box.n_coords))
    held = np.tile(np.nan_to_num(search.box.lo), (len(z), 1))
    f_fwd, g_fwd = search.value_and_grad(z, held)
    f_cd, g_cd = central.value_and_grad(z, held)
    np.testing.assert_allclose(f_cd, f_fwd, rtol=_MODES_RTOL)
    scale = np.abs(g_fwd).max(axis=1, keepdims=True)  # a coordinate without effect: ≈ 0 ± noise
    np.testing.assert_allclose(g_cd / scale, g_fwd / scale, rtol=0, atol=_GRAD_RTOL)


@pytest.mark.slow
def test_worst_case_beats_monte_carlo(short_campaign, search, tmp_path):
    """From the worst of the first 32 samples, the ascent reaches at least the maximum of all
    2 000 Monte-Carlo samples of the same box."""
    mc = Problem(short_campaign).rows(np.arange(2000))
    mc_max = float(np.where(mc["status"] == "ok", mc["overshoot_pct"], np.inf).max())
    res = worst_case.search_worst_case(short_campaign, "overshoot_pct", mc_rows=mc.head(32),
                                       starts=_STARTS, iterations=3, search=search)
    assert res["inside_box"]
    box = worst_case.build_box(Problem(short_campaign))
    for j, path in enumerate(box.paths):
        assert box.lo[j] - 1e-12 <= res["parameters"][path] <= box.hi[j] + 1e-12, path
    # the answer is a point the sampler draws: its values are the sampler's at its u
    u = np.array([res["u"][name] for name in box.names])
    assert list(res["u_box"]) == list(box.names)
    x = box.values(u[None], np.zeros((1, len(box.paths))))[0]
    for j, path in enumerate(box.paths):
        assert res["parameters"][path] == x[j], path
    assert res["exact_metric"] >= mc_max
    # the written scenario reproduces the exact metric through `marv simulate`'s loader
    doc = worst_case.scenario_with_case(short_campaign, res)
    path = tmp_path / "worst_case.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    (name, sc, nominal), = config.load_cases(path)
    from marv_jax.engine.problem import fly_scenario

    row, _ = fly_scenario(sc, nominal)
    if res["exact"]["status"] == "ok":
        assert row["overshoot_pct"] == pytest.approx(res["exact_metric"], rel=1e-9)
    else:
        assert row["status"] == res["exact"]["status"]


class _Quadratic:
    """A stand-in for Search: f(z) = −Σ (z − 0.3)², per row, no JAX."""

    temperature = 1e-4
    calls = 0

    def value_and_grad(self, z, held):
        self.calls += 1
        z = np.asarray(z)
        return -np.sum((z - 0.3) ** 2, axis=1), -2.0 * (z - 0.3)


def test_ascent_stops_when_no_start_makes_progress():
    """Projected Adam from three rows climbs to the interior maximum and stops after PATIENCE
    iterations without progress (here: Adam's momentum circling the top), well before the
    iteration cap; patience 0 runs them all."""
    z0 = np.array([[0.0, 1.0], [0.9, 0.1], [0.5, 0.5]])
    fake = _Quadratic()
    best_z, best_f, trace = worst_case._adam(fake, z0, np.zeros((3, 0)), 200, 0.08)
    assert len(trace) == fake.calls < 200
    # Adam's steps are ≈ lr = 0.08 per coordinate: the best point is within two steps of the top
    np.testing.assert_allclose(best_z, 0.3, atol=2 * 0.08)
    assert np.all(best_f > -0.02) and np.all(best_f > trace[0] + 0.05)
    full = worst_case._adam(_Quadratic(), z0, np.zeros((3, 0)), 40, 0.08, patience=0)[2]
    assert len(full) == 40


def test_ascent_asks_stop_before_the_first_iteration_and_every_few():
    asked = []

    def stop(best_z):
        asked.append(len(asked))
        return len(asked) == 3  # settled at the third question

    fake = _Quadratic()
    best_z, best_f, trace = worst_case._adam(fake, np.full((2, 2), 0.9), np.zeros((2, 0)), 50,
                                             0.08, patience=0, stop=stop, check_every=4)
    assert len(trace) == fake.calls == 8  # asked before iterations 1, 5 and 9
    none = worst_case._adam(_Quadratic(), np.full((2, 2), 0.9), np.zeros((2, 0)), 50, 0.08,
                            stop=lambda bz: True)
    assert len(none[2]) == 0 and np.isnan(none[1]).all()
    np.testing.assert_array_equal(none[0], 0.9)  # the starts themselves
