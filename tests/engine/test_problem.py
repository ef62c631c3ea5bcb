"""``engine.problem.Problem``: the one object a study needs (sampler, YAML → SI, kernel, rows).

The fast tests check the maps (values, uniforms, values_at, leaves) without a kernel; the slow
ones compile the tiny campaign's kernel (tests/support.py) and compare Problem's rows with the
campaign runner's, bitwise.
"""

from __future__ import annotations

import copy
import math

import jax
import jax.numpy as jnp
import numpy as np
import pandas as pd
import pytest
import support
from support import TINY, assert_rows_equal, read_rows, tiny

from marv_jax.engine import campaign, sampling
from marv_jax.engine.problem import Problem
from marv_jax.model.columns import Status
from marv_jax.numerics.integrate import history_times
from marv_jax.scenario import config

_EXACT = 0.0  # bitwise: the same arithmetic on the same inputs (largest |a − b| allowed)

CY = [1.5, 1.94, 2.3]  # the grid's aero.cy_alpha axis
WIND = [0.0, 1.0]  # its wind.scale axis


def _grid(samples: int = 12) -> dict:
    """The tiny campaign with two of its entries made grid axes (the same dispersed paths in
    the same order: the same plant structure, so the tiny kernel serves it)."""
    d = tiny(samples=samples, sampler="grid")
    d["dispersions"] = copy.deepcopy(d["dispersions"])
    d["dispersions"][0] = {"path": "aero.cy_alpha", "dist": "grid", "values": CY}
    d["dispersions"][3] = {"path": "wind.scale", "dist": "grid", "values": WIND}
    return d


@pytest.fixture(scope="module")
def problem():
    return Problem(config.campaign_from_dict(tiny()))


# --- the maps (no kernel) ------------------------------------------------------------------------

def test_the_sampler_parts_are_the_campaigns(problem):
    s = sampling.Sampler(config.campaign_from_dict(tiny()))
    assert problem.paths == s.paths and problem.columns == s.columns
    assert [d.paths for d in problem.dims] == [d.paths for d in s.dims]
    assert problem.n_dims == s.n_dims == len(TINY["dispersions"])
    ids = np.array([3, 0, 23, 7])
    np.testing.assert_array_equal(problem.uniforms(ids), s.uniforms(ids))
    for col, x in s.values(ids).items():
        np.testing.assert_array_equal(problem.values(ids)[col], x, err_msg=col)


@pytest.mark.parametrize("make", [tiny, _grid], ids=["mc", "grid"])
def test_values_at_the_uniforms_of_ids_are_the_values_of_ids(make):
    # The round trip ids → u → values is the sampler's own: values_at(uniforms(ids)) equals
    # values(ids) bitwise, for an mc campaign and a grid one (whose axes' u are bin midpoints).
    p = Problem(config.campaign_from_dict(make()))
    ids = np.arange(p.samples)
    got, want = p.values_at(p.uniforms(ids)), p.values(ids)
    assert list(got) == list(want) == p.columns
    for col in want:
        np.testing.assert_array_equal(got[col], want[col], err_msg=col)
    with pytest.raises(ValueError, match="must be"):
        p.values_at(np.zeros((2, p.n_dims + 1)))


def test_a_grid_problem_visits_its_cells_in_row_major_order():
    p = Problem(config.campaign_from_dict(_grid(12)))
    v = p.values(np.arange(12))
    cells = list(zip(v["aero.cy_alpha"], v["wind.scale"], strict=True))
    want = [(a, b) for a in CY for b in WIND]
    assert cells[:6] == want and cells[6:] == want


def test_leaves_are_the_values_in_si_and_params_set_them(problem):
    # YAML → SI: each leaf is its path's value divided by param_attr_path's factor (degrees →
    # radians for wind.azimuth_deg), the jnp variant bitwise the numpy one, and params() puts
    # each leaf at its attribute.
    ids = np.arange(5)
    values = problem.values(ids)
    leaves = problem.leaves(values, ids)
    assert len(leaves) == len(problem.paths) + int(problem.random)
    for path, leaf in zip(problem.paths, leaves, strict=False):
        attrs, factor = config.param_attr_path(path)
        np.testing.assert_array_equal(leaf, values[path] / factor, err_msg=path)
    az = leaves[problem.paths.index("wind.azimuth_deg")]
    np.testing.assert_allclose(az, np.deg2rad(values["wind.azimuth_deg"]), rtol=1e-15)
    x = np.stack([values[path] for path in problem.paths], axis=-1)
    traced = jax.jit(problem.leaves_jnp)(jnp.asarray(x))
    for path, a, b in zip(problem.paths, traced, leaves, strict=False):
        assert float(np.max(np.abs(np.asarray(a) - b))) <= _EXACT, path
    p = problem.params([leaf[2] for leaf in leaves[:len(problem.paths)]])
    for path in problem.paths:
        attrs, factor = config.param_attr_path(path)
        got = p
        for a in attrs:
            got = getattr(got, a)
        assert float(got) == values[path][2] / factor, path


def test_a_random_air_takes_the_ids_keys_or_the_keys_given():
    # With turbulence the air is random: the last leaf is each point's key, fold_in(key(seed),
    # id) of its id by default, or the keys given (a noise seed's air); no ids, no keys: refused.
    p = Problem(config.campaign_from_dict(tiny(turbulence={"intensity": "light"})))
    assert p.random
    ids = np.array([4, 0, 9])
    values = p.values(ids)
    got = p.leaves(values, ids)
    assert len(got) == len(p.paths) + 1
    np.testing.assert_array_equal(got[-1], np.stack([config.sample_key_data(p.campaign.seed, i)
                                                     for i in ids]))
    keys = np.arange(6, dtype=np.uint32).reshape(3, 2)
    np.testing.assert_array_equal(p.leaves(values, keys=keys)[-1], keys)
    with pytest.raises(ValueError, match="sample ids"):
        p.leaves(values)


def test_points_need_every_path(problem):
    values = problem.values(np.arange(3))
    with pytest.raises(ValueError, match="no values for"):
        problem.rows(values={k: v for k, v in values.items() if k != "aero.cy_alpha"})
    with pytest.raises(ValueError, match="same number"):
        problem.rows(values={**values, "aero.cy_alpha": values["aero.cy_alpha"][:2]})
    with pytest.raises(ValueError, match="ids for"):
        problem.rows(np.arange(2), values=values)


# --- rows through the kernel ---------------------------------------------------------------------

@pytest.fixture(scope="module")
def runner_rows(tmp_path_factory):
    """The campaign runner's rows of the tiny campaign (chunk size 8: three part files)."""
    out = tmp_path_factory.mktemp("problem") / "tiny"
    res = campaign.run_campaign(config.campaign_from_dict(tiny()), out, quiet=True,
                                histories=False)
    assert res.complete
    return read_rows(out)


@pytest.mark.slow
def test_rows_are_the_runners_rows_bitwise(problem, runner_rows):
    # ids → rows, values → rows (sample_id = index = id here) and a chunk size of its own all
    # give the runner's part files' rows, bit for bit; the status column holds Status names.
    assert_rows_equal(problem.rows(), runner_rows)
    assert_rows_equal(problem.rows(np.arange(24), chunk_size=16), runner_rows)
    ids = np.arange(24)
    assert_rows_equal(problem.rows(values=problem.values(ids)), runner_rows)
    some = np.array([17, 2, 9])
    assert_rows_equal(problem.rows(some),
                      runner_rows.set_index("sample_id").loc[some].reset_index())
    assert set(runner_rows["status"].astype(str)) <= set(Status)
    assert (problem.rows(some)["status"].astype(str).map(Status) == Status.OK).all()


@pytest.mark.slow
def test_points_with_ids_take_those_ids_air(problem, runner_rows):
    # A point given with an id runs with that sample's key (its air) and carries its id:
    # sample 5's values with id 5 are sample 5's row.
    ids = np.array([5, 5, 11])
    got = problem.rows(ids, values=problem.values(ids))
    want = runner_rows.set_index("sample_id").loc[ids].reset_index()
    assert_rows_equal(got, want)


@pytest.mark.slow
def test_histories_rerun_the_rows(problem, runner_rows):
    for sid, row, traj in problem.histories([0, 3], 50):
        want = runner_rows.iloc[sid]
        for col in runner_rows.columns:
            a, b = row[col], want[col]
            if isinstance(b, float):
                assert a == b or (math.isnan(a) and math.isnan(b)), (sid, col)
            else:
                assert str(a) == str(b), (sid, col)
        assert isinstance(traj, pd.DataFrame)
        assert len(traj) == len(history_times(500, 0.001, 50))


@pytest.mark.slow
def test_a_grid_problem_runs_its_cells(tmp_path):
    # A grid campaign's rows through Problem: every cell in row-major order, each repeat the
    # grid again, and the rows of the runner bitwise.
    c = config.campaign_from_dict(_grid(12))
    p = Problem(c)
    rows = p.rows()
    assert rows["sample_id"].tolist() == list(range(12))
    assert rows["aero.cy_alpha"].tolist() == [a for a in CY for _ in WIND] * 2
    assert rows["wind.scale"].tolist() == WIND * 6
    assert (rows["status"].astype(str) == Status.OK).all()
    out = tmp_path / "grid"
    assert campaign.run_campaign(c, out, quiet=True, histories=False).complete
    assert_rows_equal(rows, read_rows(out))


# The digests of the quickstart's first 8 rows (its full flights) and sample 3's history (every
# 50th step), computed on 2026-12-24 at 6b412f7 — before the Problem seam, the config and rare
# packages and the moved modules — with the same code as below: they are pinned so that a
# refactor that moves a row or a history by one bit fails here. Re-pinned once, on purpose, when
# the coning hand-over's body rates moved onto the closure grid (simulate.handover_body_rates:
# the programs of one and two devices differed in their last bits), which moved every row;
# and a second time when the maxima came from each step's dense output and the gust's altitude
# onset was interpolated (docs/model.md §3c, §10; issue 30 item 2: with the gust off only the
# nine maxima and wind-at-command columns moved, CHANGELOG 2026-12-24), and with them the
# config hash when the quickstart's step became 2 ms (benchmarks/step_choice.py); and a third
# time when the times at a limit were interpolated between the steps (docs/model.md §10,
# CHANGELOG 2026-12-25 15:00: of these 8 rows only `rate_limit_time_s` moved, 0.006 → 0.0048 s
# and so on; every other column and the history bitwise the old digests' tree, 375f609).
_QUICKSTART_ROWS = "0e78a6afe8417cde8362a6a6025f4d32f051f086f84529a0a318c842f19a4294"
_QUICKSTART_HISTORY = "ad837902779b2333c3089921eedce73d667fa5bb8709c68d6d642494d0b47957"
_QUICKSTART_HASH = "c9616ca6ad6dbd10fa75a7d556b6ca42210075d25bcba5226b841f4714882d7f"


@pytest.mark.slow
def test_the_quickstart_rows_and_history_are_those_before_the_refactor():
    from marv_jax.engine import kernel, problem
    from marv_jax.store import layout

    c = config.load_campaign("campaigns/quickstart.yaml", ["samples=8", "chunk_size=8"])
    assert layout.config_hash(c) == _QUICKSTART_HASH
    rows = kernel.compute_rows(c, np.arange(8), devices=1)
    ordered = rows.sort_values("sample_id").reset_index(drop=True)
    assert support.rows_digest(ordered) == _QUICKSTART_ROWS
    _, traj = problem.rerun_sample(c, 3, 50)
    assert support.rows_digest(traj.reset_index(drop=True)) == _QUICKSTART_HISTORY
