"""Subset simulation with the run's noise in blocks (``noise_blocks``, docs/model.md §3d): the
estimate is still of the joint probability, each block's seed moves on its own, and the campaign
adapter's points (a seed per block) reproduce from their ``failures.yaml`` (``noise_seeds``).

Tolerances: as tests/studies/test_rare.py's — a seeded estimate within 3 of its own stated
standard deviations on the log scale; the mean of p̂/P over seeds within 3 standard errors of 1.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy import special, stats

from marv_jax.studies import rare

_SEEDS = 40  # estimator seeds of the unbiasedness check (≈ 0.2 s each)
_REL_CASE = 1e-9  # a case re-run unbatched against its batched level value (test_rare's)


def _omega(noise, shares):
    """ω = Σ_b h_b Φ⁻¹((s_b + ½)/2³¹) of block seeds (N, B): N(0, 1) for |h| = 1."""
    return special.ndtri((np.asarray(noise, np.float64) + 0.5) / rare.NOISE_SEEDS) @ shares


@pytest.mark.parametrize("shares", [np.full(8, 1 / math.sqrt(8)), np.eye(8)[0]],
                         ids=["equal", "block0"])
def test_noise_blocks_estimate_the_joint_probability(shares):
    """y = u₁ + ω, ω the blocks' noise (equal shares, or all on block 0): P(y > b) =
    Φ(−b/√2) (b = 3√2, 1.3e-3) — one run within 3σ, and the mean of p̂/P over ``_SEEDS``
    seeds within 3 standard errors of 1 (no bias from the block-wise moves)."""
    b = 3.0 * math.sqrt(2)
    p = stats.norm.sf(3.0)

    def f(u, nz):
        assert nz.shape == (len(u), 8)
        return u[:, 0] + _omega(nz, shares)

    r = []
    for seed in range(_SEEDS):
        res = rare.subset_simulation(f, 2, seed=seed, n_per_level=500, threshold=b,
                                     noise=True, noise_refresh=0.2, noise_blocks=8)
        assert res.reached
        assert res.last.noise.shape == (res.last.n, 8)
        if seed == 0:
            assert _within(res.p, res.cov, p), (res.p, res.cov)
        r.append(res.p / p)
    r = np.array(r)
    assert abs(r.mean() - 1) < 3 * r.std(ddof=1) / math.sqrt(len(r)), (r.mean(), r.std())


def _within(p_hat: float, cov: float, p: float, k: float = 3.0) -> bool:
    return abs(math.log(p_hat / p)) <= k * math.sqrt(math.log1p(cov * cov))


def test_each_block_is_redrawn_on_its_own():
    """A level's chains change a block's seed in about the refresh fraction of their steps
    (all accepted: a limit state that ignores the noise), never all blocks at once."""
    res = rare.subset_simulation(lambda u, nz: u[:, 0], 2, seed=1, n_per_level=400,
                                 threshold=2.0, noise=True, noise_refresh=0.25, noise_blocks=16,
                                 max_levels=2)
    lev = res.last
    nc = int(lev.chain.max()) + 1
    nz = lev.noise.reshape(nc, -1, 16)
    changed = nz[:, 1:] != nz[:, :-1]  # per chain step and block
    moved = lev.accepted.reshape(nc, -1)[:, 1:]
    frac = changed[moved].mean()
    assert abs(frac - 0.25) < 0.03, frac  # 0.25 ± 3 se of ≈ 3 000 × 16 Bernoulli draws
    assert not changed[moved].all(axis=1).any()


def test_one_block_is_bitwise_the_held_noise():
    """``noise_blocks=1`` is the run without the option, bit for bit (its random numbers too)."""
    f = lambda u, nz: u[:, 0] + special.ndtri((nz + 0.5) / rare.NOISE_SEEDS)  # noqa: E731
    a = rare.subset_simulation(f, 2, seed=2, n_per_level=300, threshold=4.0)
    b = rare.subset_simulation(f, 2, seed=2, n_per_level=300, threshold=4.0, noise_blocks=1)
    assert a.p == b.p and np.array_equal(a.last.noise, b.last.noise)


@pytest.mark.parametrize("bad", [0, -1, 2.5, True, rare.MAX_NOISE_BLOCKS + 1])
def test_a_bad_block_count_is_refused(bad):
    with pytest.raises(rare.ConfigError, match="noise-blocks"):
        rare.subset_simulation(lambda u, nz: u[:, 0], 2, noise_blocks=bad)


# the campaign adapter: test_rare.py's 0.5 s open-loop flight of the continuous main job
SHORT = ["sim.duration_s=0.5", "samples=8", "chunk_size=8", "controller.kind=open_loop"]


@pytest.fixture(scope="module")
def blocked():
    from marv_jax.scenario import config

    c = config.load_campaign("campaigns/paper_continuous.yaml", SHORT)
    return c, rare.CampaignProblem(c, "max_alpha_deg", batch=8, devices=1, noise_blocks=4)


@pytest.mark.slow
def test_campaign_points_with_noise_blocks_reproduce_from_their_cases(blocked, tmp_path):
    """A point whose four blocks hold one seed s is the point of noise seed s bit for bit (one
    key per block, the same numbers); points with four seeds give rows whose ``noise_seed``
    lists them, and their ``failures.yaml`` cases (``noise_seeds``) re-run unbatched to the
    level value they had (relative ``_REL_CASE``); another seed in the last block only moves
    the α peak (the turbulence there is that block's)."""
    from marv_jax.store import io

    c, prob = blocked
    one = rare.CampaignProblem(c, "max_alpha_deg", batch=8, devices=1)
    u = np.random.default_rng(4).standard_normal((8, prob.dim))
    same = np.repeat(np.arange(8)[:, None] + 100, 4, axis=1)
    y_b, rows_b = prob(u, same)
    y_1, _ = one(u, same[:, 0])
    np.testing.assert_array_equal(y_b, y_1)
    seeds = np.random.default_rng(5).integers(0, rare.NOISE_SEEDS, (8, 4))
    y, rows = prob(u, seeds)
    assert [list(s) for s in rows["noise_seed"]] == seeds.tolist()
    x = float(np.median(y))
    picks = rare.most_probable(rows, u, y > x, 3)
    doc = rare.cases_file(c, prob, rows, picks, u)
    assert [case["set"]["noise_seeds"] for case in doc["cases"]] == seeds[picks].tolist()
    starts = rare.noise_block_starts(c.sim.n_steps, 4)  # power 3: (0, 4, 32, 106) of 250
    assert prob.noise_block_starts == starts and starts[1] < c.sim.n_steps // 4
    assert all(np.allclose(case["set"]["noise_block_starts_s"], np.array(starts) * c.sim.dt_s)
               for case in doc["cases"])
    io.write_yaml(tmp_path / "failures.yaml", doc)
    check = rare.verify_cases(tmp_path / "failures.yaml", prob.metric, x, list(y[picks]))
    assert [cc["reproduced"] for cc in check] == [True] * 3
    for cc in check:
        assert cc["level_value"] == pytest.approx(cc["expected_level_value"], rel=_REL_CASE)
    last = seeds.copy()
    last[:, 3] += 1
    assert not np.array_equal(prob(u, last)[0], y)


def test_rare_cli_refuses_noise_blocks_without_chains(tmp_path, capsys):
    """``marv rare --noise-blocks B``: B not in [1, MAX_NOISE_BLOCKS], or with a method that has
    no chains, exits 2 with the flag named, before anything is compiled or written."""
    from marv_jax import cli

    base = ["rare", "campaigns/paper_continuous.yaml", "--metric", "overshoot_pct",
            "--threshold", "0.5", "--out", str(tmp_path / "r")]
    for b in ("0", "-3", str(rare.MAX_NOISE_BLOCKS + 1)):
        assert cli.main(base + ["--noise-blocks", b]) == 2
        assert "--noise-blocks" in capsys.readouterr().err
    assert cli.main(base + ["--noise-blocks", "8", "--method", "mc"]) == 2
    assert "--noise-blocks" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()


@pytest.mark.slow
def test_marv_rare_with_noise_blocks_writes_cases_that_reproduce(tmp_path):
    """``run_rare`` end to end with 4 noise blocks (test_rare's tiny campaign, 40 a level): the
    summary says the blocks, the samples' rows list each point's four seeds, and the written
    failures.yaml re-runs its cases (``noise_seeds``, ``noise_block_starts_s``) to their
    events (the driver's own check)."""
    import pandas as pd

    from marv_jax.scenario import config

    c = config.load_campaign("campaigns/paper_continuous.yaml", SHORT)
    s = rare.run_rare(c, "max_alpha_deg", 7.0, tmp_path, n_per_level=40, max_levels=3,
                      seed=1, devices=1, quiet=True, noise_blocks=4)
    assert s["noise_blocks"] == 4 and "4 noise blocks" in s["noise"]
    assert s["noise_refresh"] == rare.DEPTH_NOISE_REFRESH  # a block's default, not 0.5
    rows = pd.read_parquet(tmp_path / "samples.parquet")
    assert all(len(v) == 4 for v in rows["noise_seed"])
    assert s["cases_check"] and all(cc["reproduced"] for cc in s["cases_check"])
