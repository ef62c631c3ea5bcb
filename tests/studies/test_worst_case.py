"""Gradient worst-case search (issue 7): gradients through the scan, and beating Monte Carlo."""

from __future__ import annotations

from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
import yaml

from marv_jax.engine import campaign
from marv_jax.scenario import config
from marv_jax.studies import worst_case

ROOT = Path(__file__).resolve().parents[2]
_GRAD_RTOL = 1e-4  # jax.grad vs central differences (h = 1e-4 in box units, float64)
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
    assert box.n_coords == len(search.plant.sampler.dims)  # every entry here is bounded
    i = box.paths.index("aero.cy_alpha")
    assert (box.lo[i], box.hi[i]) == pytest.approx((1.94 * 0.7, 1.94 * 1.3))
    j = box.paths.index("wind.azimuth_deg")
    assert (box.lo[j], box.hi[j]) == (0.0, 360.0)


_STARTS = 2  # MC starts; with the two corners the compiled batch is 4 lanes


def test_gradient_matches_central_differences(search):
    """Rows z ± h e_k for two parameters: one batch of 4, the shape the search compiles."""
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


def test_worst_case_beats_monte_carlo(short_campaign, search, tmp_path):
    """From the worst of the first 32 samples, the ascent reaches at least the maximum of all
    2 000 Monte-Carlo samples of the same box."""
    mc = campaign.compute_rows(short_campaign, np.arange(2000))
    mc_max = float(np.where(mc["status"] == "ok", mc["overshoot_pct"], np.inf).max())
    res = worst_case.search_worst_case(short_campaign, "overshoot_pct", mc_rows=mc.head(32),
                                       starts=_STARTS, iterations=3, search=search)
    assert res["inside_box"]
    box = worst_case.build_box(worst_case.Plant(short_campaign))
    for j, path in enumerate(box.paths):
        assert box.lo[j] - 1e-12 <= res["parameters"][path] <= box.hi[j] + 1e-12, path
    assert res["exact_metric"] >= mc_max
    # the written scenario reproduces the exact metric through `marv simulate`'s loader
    doc = worst_case.scenario_with_case(short_campaign, res)
    path = tmp_path / "worst_case.yaml"
    path.write_text(yaml.safe_dump(doc, sort_keys=False))
    (name, sc, nominal), = config.load_cases(path)
    from marv_jax.studies import cases

    row, _ = cases.run_scenario(sc, nominal)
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
