"""The table model (docs/model.md §4a): the multilinear interpolation against scipy's
RegularGridInterpolator (a reference we did not write), its clamp outside the grid, its
gradients (jax.grad and the TLC's linearisation go through it), the trim of a table, and a table
sampled from the default analytic model flying the default flights within its interpolation
error."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from scipy.interpolate import RegularGridInterpolator
from support import load_tool

from marv_jax.model import aero, aero_table, tlc
from marv_jax.model.types import (
    TABLE_COEFFICIENTS,
    Aero,
    AeroModel,
    AeroTable,
    NominalModel,
    Vehicle,
)

jax.config.update("jax_enable_x64", True)
ROOT = Path(__file__).resolve().parents[2]
# Round-off of a sum of 8 weighted corner values of size O(1) in float64, and of scipy's
# differently ordered sum: a few ulps of the largest value.
ROUND_OFF = 1e-13


def _grid(rng):
    """Uneven, strictly increasing axes and random values of the 12 coefficients."""
    axes = [np.sort(rng.choice(np.linspace(lo, hi, 40), n, replace=False))
            for lo, hi, n in ((1.0, 30.0, 5), (-0.5, 0.5, 7), (-0.3, 0.3, 4))]
    values = rng.normal(size=(len(TABLE_COEFFICIENTS), *(a.size for a in axes)))
    return axes, values


def test_the_interpolation_is_scipys_multilinear_one_inside_and_clamped_outside():
    rng = np.random.default_rng(0)
    axes, values = _grid(rng)
    lo = np.array([a[0] for a in axes])
    hi = np.array([a[-1] for a in axes])
    span = hi - lo
    points = lo - 0.2 * span + 1.4 * span * rng.random((500, 3))  # ~ half of them outside
    points[:5] = [[a[1] for a in axes], [a[0] for a in axes], [a[-1] for a in axes],
                  [a[2] for a in axes], [a[-2] for a in axes]]  # nodes and edges
    got = jax.vmap(lambda x: aero_table.interpolate(axes, values, tuple(x)))(points)
    clamped = np.clip(points, lo, hi)  # the stated policy: clamp each coordinate to the edge
    for i in range(values.shape[0]):
        ref = RegularGridInterpolator(axes, values[i], method="linear")(clamped)
        np.testing.assert_allclose(np.asarray(got[:, i]), ref, rtol=0, atol=ROUND_OFF)


def test_the_interpolation_is_exact_at_the_nodes_and_for_multilinear_functions():
    rng = np.random.default_rng(1)
    axes, _ = _grid(rng)
    m, a, b = np.meshgrid(*axes, indexing="ij")
    f = 0.3 + 0.1 * m - 2.0 * a + 0.7 * b + 0.05 * m * a * b  # multilinear: reproduced exactly
    x = tuple(0.37 * ax[1] + 0.63 * ax[2] for ax in axes)  # inside the grid
    want = 0.3 + 0.1 * x[0] - 2.0 * x[1] + 0.7 * x[2] + 0.05 * x[0] * x[1] * x[2]
    assert abs(float(aero_table.interpolate(axes, f, x)) - want) < ROUND_OFF
    node = (axes[0][3], axes[1][2], axes[2][1])
    assert float(aero_table.interpolate(axes, f, node)) == f[3, 2, 1]


def test_the_gradient_is_the_cells_slope_and_zero_past_the_edge():
    rng = np.random.default_rng(2)
    axes, values = _grid(rng)
    v = values[0]

    def f(x):
        return aero_table.interpolate(axes, v, (x[0], x[1], x[2]))

    x = np.array([0.5 * (axes[0][1] + axes[0][2]), 0.3 * axes[1][2] + 0.7 * axes[1][3],
                  0.5 * (axes[2][1] + axes[2][2])])
    g = jax.grad(f)(x)
    h = 1e-6  # inside the cell: the interpolant is linear along each axis, so a central
    for k in range(3):  # difference is its slope up to round-off (1e-16/1e-6)
        e = np.zeros(3)
        e[k] = h
        fd = (f(x + e) - f(x - e)) / (2 * h)
        np.testing.assert_allclose(g[k], fd, rtol=1e-7, atol=1e-8)
    outside = x.copy()
    outside[1] = axes[1][-1] + 0.1
    assert float(jax.grad(f)(outside)[1]) == 0.0  # clamped: flat past the edge
    # the values' gradient is the corner weights, which sum to 1
    gv = jax.grad(lambda vv: aero_table.interpolate(axes, vv, tuple(x)))(v)
    assert abs(float(gv.sum()) - 1.0) < ROUND_OFF and int((gv != 0).sum()) == 8


def _sampled(a: Aero | None = None, step_deg: float = 1.0, limit_deg: float = 30.0) -> Aero:
    """``a`` (default: the default model) as a table model sampled from itself on Mach
    {1, 40} × ±limit by step (deg)."""
    a = Aero() if a is None else a
    n = int(round(2 * limit_deg / step_deg)) + 1
    mach = np.array([1.0, 40.0])
    ang = np.deg2rad(np.linspace(-limit_deg, limit_deg, n))
    cols = aero_table.sample_analytic(a, mach, ang, ang)
    table = AeroTable(mach=mach, alpha_rad=ang, beta_rad=ang,
                      values=np.stack([cols[c] for c in TABLE_COEFFICIENTS]))
    return dataclasses.replace(a, model=AeroModel.TABLE, table=table)


def _drag_error_bound(a: Aero, step_deg: float) -> float:
    """The largest error of linear interpolation of c_x = c_x0 + c_x^α α² + c_x^β² β² on a
    grid of step h (rad) in α and β: the chord of k x² over a cell of width h departs from it by
    at most k h²/4 (at its middle), and the two axes' errors add."""
    h = np.deg2rad(step_deg)
    return (a.cx_alpha2 + a.cx_beta2) * h**2 / 4.0


def test_a_table_of_the_analytic_model_gives_its_forces_and_moments():
    a = Aero()
    t = _sampled(a)
    v = Vehicle()
    rng = np.random.default_rng(3)
    q, speed = 2.0e5, 6500.0
    bound = _drag_error_bound(a, 1.0)
    for alpha, beta, mach in zip(rng.uniform(-0.4, 0.4, 50), rng.uniform(-0.4, 0.4, 50),
                                 rng.uniform(5.0, 30.0, 50), strict=True):
        omega = rng.normal(size=3)
        exact = aero.force_coefficients_velocity(a, alpha, beta)
        got = aero.force_coefficients_velocity(t, alpha, beta, mach)
        # c_y, c_z linear in α, β: exact; c_x: within the chord bound (and never below)
        np.testing.assert_allclose(got[1:], exact[1:], rtol=0, atol=ROUND_OFF)
        assert 0.0 <= float(exact[0] - got[0]) <= bound + ROUND_OFF
        M = aero.aero_moment_body(a, v, q, speed, alpha, beta, omega)
        Mt = aero.aero_moment_body(t, v, q, speed, alpha, beta, omega, mach=mach)
        # the moments are linear in α, β and the rates: exact up to round-off × q S L
        np.testing.assert_allclose(Mt, M, rtol=0, atol=ROUND_OFF * q * v.ref_area_m2 * 10)
    # at a cell's middle in α (β on a node) the chord's error is the bound's α part exactly
    mid = 0.5 * np.deg2rad(1.0)
    err = float(aero.force_coefficients_velocity(a, mid, 0.0)[0]
                - aero.force_coefficients_velocity(t, mid, 0.0, 10.0)[0])
    assert abs(err - a.cx_alpha2 * np.deg2rad(1.0) ** 2 / 4.0) < ROUND_OFF


def test_the_factors_and_offsets_scale_and_shift_each_coefficient():
    t = _sampled()
    factors = dataclasses.replace(t.table_factors, cy=1.3, mz=0.8)
    offsets = dataclasses.replace(t.table_offsets, cy=0.01, mz=-0.002)
    t2 = dataclasses.replace(t, table_factors=factors, table_offsets=offsets)
    c, c2 = (aero_table.coefficients(x, 20.0, 0.1, 0.05) for x in (t, t2))
    assert abs(float(c2.cy) - (1.3 * float(c.cy) + 0.01)) < ROUND_OFF
    assert abs(float(c2.mz) - (0.8 * float(c.mz) - 0.002)) < ROUND_OFF
    assert float(c2.cx) == float(c.cx)


def test_the_tables_trim_is_the_analytic_one_and_moves_with_the_offset():
    a = Aero()
    t = _sampled(a)
    exact = -a.mz0 / a.mz_alpha  # m_z linear in α: the table's root is the same
    assert abs(float(aero_table.trim_alpha_rad(t, jnp.asarray(20.0))) - exact) < 1e-14
    shifted = dataclasses.replace(t, table_offsets=dataclasses.replace(t.table_offsets,
                                                                        mz=0.001))
    want = -(a.mz0 + 0.001) / a.mz_alpha
    assert abs(float(aero_table.trim_alpha_rad(shifted, jnp.asarray(20.0))) - want) < 1e-14
    # differentiable in the table's offset: dα/dδ = −1/m_z^α
    g = jax.grad(lambda d: aero_table.trim_alpha_rad(dataclasses.replace(
        t, table_offsets=dataclasses.replace(t.table_offsets, mz=d)), jnp.asarray(20.0)))(0.0)
    assert abs(float(g) + 1.0 / a.mz_alpha) < 1e-9
    never = dataclasses.replace(t, table_offsets=dataclasses.replace(t.table_offsets, mz=1.0))
    assert np.isnan(float(aero_table.trim_alpha_rad(never, jnp.asarray(20.0))))


def test_the_tlc_linearisation_goes_through_the_table():
    """The controller's g_f and coupling from its nominal table, and their Jacobian in the
    body rates (what ``marv margins`` linearises): the analytic model's, where the table is
    exact (every term but c_x; g_f and the coupling do not depend on c_x at β = 0 … up to
    the drag term's chord error, bounded as in the force test)."""
    a = Aero()
    v = Vehicle()
    nominal, table = NominalModel(v, a), NominalModel(v, _sampled(a))
    euler = jnp.array([0.1, 0.02, 0.3])
    vel_b = jnp.array([6800.0, -600.0, 40.0])
    P, P_dot = jnp.array([0.0, 0.01, 0.02]), jnp.zeros(3)

    def g_f(model, omega):
        return tlc.nominal_roll_model(model, euler, omega, vel_b, 0.01, P, P_dot,
                                      sound_mps=300.0)[1]

    omega = jnp.array([0.2, 0.05, -0.03])
    ref, got = g_f(nominal, omega), g_f(table, omega)
    assert abs(float(got - ref)) <= 1e-3 * abs(float(ref))
    J_ref = jax.jacfwd(lambda w: jnp.stack(tlc.nominal_roll_model(
        nominal, euler, w, vel_b, 0.01, P, P_dot, sound_mps=300.0)[0]))(omega)
    J = jax.jacfwd(lambda w: jnp.stack(tlc.nominal_roll_model(
        table, euler, w, vel_b, 0.01, P, P_dot, sound_mps=300.0)[0]))(omega)
    assert np.all(np.isfinite(np.asarray(J)))
    np.testing.assert_allclose(J, J_ref, rtol=1e-3, atol=1e-9)
    with pytest.raises(ValueError, match="Mach"):
        tlc.nominal_roll_model(table, euler, omega, vel_b, 0.01, P, P_dot)


# --- the default flights with a table of the default model ---------------------------------------

def _tool():
    return load_tool("aero_table")


# The tolerance of a metric flown with the table (1° grid) against the analytic model: the only
# coefficient the table does not reproduce to round-off is the drag c_x, off by at most
# _drag_error_bound(Aero(), 1°) = 1.39e-4, i.e. ε = 0.17 % of c_x0. The metrics move smoothly
# with the drag (no saturation, no limit reached in these flights): rtol ε, i.e. a metric's
# sensitivity to a relative drag error taken ≤ 1; near zero (a final error, an overshoot) the
# floor is the metric's resolution: 1e-3°, 1e-3 % or a step dt = 1 ms, for the mass 1e-5 m,
# 1e-4 m/s (atol by unit). Measured (1°): the largest |Δ| is 9 % of its tolerance on
# paper_nominal (max_beta_deg), 22 % on eight quickstart samples (peak_mass_offset_m). Not a
# law: on a 2° grid the peak mass force moves by 1.24 ε (its sensitivity to the drag exceeds
# 1), so the bound is asserted where it was measured, at 1°.
_ATOL = {"_deg": 1e-3, "_pct": 1e-3, "_s": 1e-3, "_m": 1e-5, "_mps": 1e-4, "_pa": 1.0,
         "_n": 1e-2, "_w": 1e-2, "_dps": 1e-3}


def _assert_within_interpolation_error(analytic: dict, table: dict, eps: float):
    for name, ref in analytic.items():
        got = table[name]
        if not np.isfinite(ref):
            assert not np.isfinite(got), name
            continue
        atol = next((v for k, v in _ATOL.items() if name.endswith(k)), 0.0)
        assert abs(got - ref) <= eps * abs(ref) + atol, (name, ref, got)


@pytest.mark.slow
def test_a_table_of_the_default_model_flies_paper_nominal_within_its_interpolation_error(
        tmp_path):
    from marv_jax.model import simulate
    from marv_jax.scenario import config

    path = _tool().write_analytic_table(tmp_path / "default.csv")
    eps = _drag_error_bound(Aero(), 1.0) / Aero().cx0
    out = {}
    for name, sets in (("analytic", []), ("table", ["aero.model=table", f"aero.table={path}"])):
        sc = config.load_scenario(ROOT / "campaigns" / "paper_nominal.yaml", sets)
        values, status, _ = jax.jit(simulate.run)(config.to_params(sc))
        assert int(status) == 0
        out[name] = {k: float(v) for k, v in values.items()}
    _assert_within_interpolation_error(out["analytic"], out["table"], eps)


@pytest.mark.slow
def test_a_table_of_the_default_model_flies_dispersed_quickstart_samples(tmp_path):
    """Four samples of the quickstart (its air, gust, entry state and density dispersed), with
    c_y^α, c_z^β and m_y^ωy dispersed in the analytic campaign and the table's factors of c_y,
    c_z and m_y^ωy in the table's (the same draws: c_y0 = c_z0 = 0, so a factor on the table is
    the analytic dispersion); the other aerodynamic dispersions left out of both."""
    from marv_jax.engine import kernel
    from marv_jax.scenario import config

    path = _tool().write_analytic_table(tmp_path / "default.parquet")
    swap = {"aero.cy_alpha": "aero.table_factors.cy", "aero.cz_beta": "aero.table_factors.cz",
            "aero.my_wy": "aero.table_factors.my_wy"}
    data, _ = config.read_yaml(ROOT / "campaigns" / "quickstart.yaml")

    def campaign(table: bool):
        d = {**data, "samples": 4, "chunk_size": 4, "dispersions": []}
        for e in data["dispersions"]:
            p = e.get("path", "")
            if p.startswith("aero.") and p not in swap:
                continue
            d["dispersions"].append({**e, "path": swap[p]} if table and p in swap else e)
        if table:
            d["aero"] = {"model": "table", "table": str(path)}
        return config.campaign_from_dict(d)

    a, t = (kernel.compute_rows(campaign(x), np.arange(4), devices=1)
            .sort_values("sample_id").reset_index(drop=True) for x in (False, True))
    base = Aero()
    for p, q in swap.items():  # the same draws: the factor is the coefficient's ratio
        nominal = getattr(base, p.split(".")[1])
        np.testing.assert_allclose(t[q], a[p] / nominal, rtol=1e-15)
    assert (a.status == t.status).all()
    eps = _drag_error_bound(base, 1.0) / base.cx0
    metrics = [c for c in a.columns if c in t.columns and a[c].dtype.kind == "f"]
    for i in range(4):
        _assert_within_interpolation_error(a.loc[i, metrics].to_dict(),
                                           t.loc[i, metrics].to_dict(), eps)


@pytest.mark.slow
def test_a_table_edited_between_two_runs_never_runs_a_stale_program(tmp_path):
    """The table is an argument of the compiled program, not a constant in it: the same grid
    with other numbers reuses the kernel (same structure) and gives the other table's rows."""
    from marv_jax.engine import kernel
    from marv_jax.scenario import config
    from marv_jax.store import layout

    tool = _tool()
    path = tmp_path / "t.csv"
    yaml_path = tmp_path / "c.yaml"
    yaml_path.write_text("name: c\nseed: 2\nsamples: 2\nsim: {duration_s: 2.0}\n"
                         "aero: {model: table, table: t.csv}\ndispersions:\n"
                         "  - {path: aero.table_factors.cy, dist: relative, pct: 10}\n")
    rows, hashes = [], []
    for scale in (1.0, 1.2):
        tool.write_analytic_table(path, dataclasses.replace(Aero(), cy_alpha=1.94 * scale),
                                  alpha_deg=(30.0, 5.0), beta_deg=(30.0, 5.0))
        c = config.load_campaign(yaml_path)
        hashes.append(layout.config_hash(c))
        rows.append(kernel.compute_rows(c, np.arange(2), devices=1))
    assert hashes[0] != hashes[1]
    assert not np.allclose(rows[0]["max_alpha_deg"], rows[1]["max_alpha_deg"], rtol=1e-6)


_TWO_DEVICES = """
import os, sys
os.environ["XLA_FLAGS"] = "--xla_force_host_platform_device_count=2"
sys.path.insert(0, {root!r})
import numpy as np
import marv_jax
from marv_jax.engine import kernel
from marv_jax.scenario import config
c = config.load_campaign({path!r}, ["samples=8", "chunk_size=8"])
kernel.compute_rows(c, np.arange(8), devices=2, chunk_size=8).to_parquet({out!r})
"""


@pytest.mark.slow
def test_the_shipped_table_campaign_is_bitwise_on_two_devices_and_in_its_histories(tmp_path):
    """campaigns/quickstart_table.yaml (the shipped table, its factor dispersions): rows on two
    XLA devices bitwise those of one (8 samples), and the history re-runs bitwise their rows.
    Before the interpolation's terms were materialised (trig.materialize), 16 of 16 samples
    differed between one and two devices in the last bits of some metric (an FMA contracted in
    one program and not the other), and a history re-run warned."""
    import os
    import subprocess
    import sys

    import pandas as pd

    from marv_jax.engine import campaign, kernel
    from marv_jax.model.columns import METRIC_COLUMNS
    from marv_jax.scenario import config

    path = ROOT / "campaigns/quickstart_table.yaml"
    c = config.load_campaign(path, ["samples=8", "chunk_size=8"])
    a = kernel.compute_rows(c, np.arange(8), devices=1, chunk_size=8)
    assert (a["status"] == "ok").all()
    out = tmp_path / "rows.parquet"
    code = _TWO_DEVICES.format(root=str(ROOT), path=str(path), out=str(out))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                       env=dict(os.environ, XLA_FLAGS=""))
    assert r.returncode == 0, r.stderr
    pd.testing.assert_frame_equal(pd.read_parquet(out), a, check_exact=True)
    for sid, row, _ in kernel.rerun_samples(c, [0, 3], 100):
        for m in METRIC_COLUMNS:
            assert campaign._same(row[m], a.iloc[sid][m]), (sid, m, row[m], a.iloc[sid][m])
