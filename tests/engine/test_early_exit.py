"""Early exit (``sim.early_exit``, docs/model.md §10a) gives bitwise the rows of the full-length
run: every column (statuses, failure times, running maxima, crossing times, the requirements'
columns), on chunks where some lanes fail and where all do, on 1 and 2 devices, through the
history re-runs, and a folder written with it off grows with it on (the config hash ignores it).

The campaign: the benchmark scenario (paper_nominal trimmed at 36 km, 3 s, the 40° manoeuvre)
flown with 8× the designed gains, so that most runs diverge between 2.0 and 3.0 s — the
knife-edge divergence test (t − t_beyond ≥ 0.25 s, both multiples of dt) that a per-lane step
counter once flipped by one step.
"""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support import assert_rows_equal, read_rows, tiny

from marv_jax.engine import campaign, kernel
from marv_jax.scenario import config
from marv_jax.store import layout

REPO = Path(__file__).resolve().parents[2]
_TOLERANCE = 0.0  # bitwise: the promise (the frames are compared with check_exact=True)
FAILING = ("controller.gain_factor=8",)  # 13 of samples 0–15 diverge, 3 end not_settled
REQUIREMENTS = [
    {"name": "max_beta_after_cmd_deg", "signal": "beta", "reduce": "max_abs",
     "window": "after_command"},
    {"name": "mass_rate_above_s", "signal": "mass_rate", "reduce": "time_above",
     "threshold": 0.05},
    {"name": "min_alpha_span_deg", "signal": "alpha", "reduce": "min",
     "window": {"from_s": 0.1, "to_s": 2.9}},
]


def failing_campaign(early_exit: bool, samples: int = 16, chunk_size: int = 16,
                     histories: tuple[int, int] = (0, 0)):
    """The benchmark scenario with 8× gains and three requirements (module docstring);
    ``histories``: the (first, worst) history re-runs of ``marv run``."""
    sys.path.insert(0, str(REPO))
    from benchmarks import scenario

    data, _ = config.read_yaml(scenario.SCENARIO_YAML)
    data = config.apply_overrides(data, [*scenario.OVERRIDES, *FAILING,
                                         f"sim.early_exit={str(early_exit).lower()}"])
    data.update(name="early_exit", description="tests/engine/test_early_exit.py",
                seed=scenario.SEED, samples=samples, sampler="mc", chunk_size=chunk_size,
                precision="float64", dispersions=scenario.DISPERSIONS,
                requirements=REQUIREMENTS,
                outputs={"histories": {"first": histories[0], "worst": histories[1],
                                       "metric": "max_tracking_error_deg",
                                       "save_every": 100}})
    return config.campaign_from_dict(data, str(REPO / "tests" / "engine"))


def _exact(a: pd.DataFrame, b: pd.DataFrame) -> None:
    assert _TOLERANCE == 0.0
    pd.testing.assert_frame_equal(a.reset_index(drop=True), b.reset_index(drop=True),
                                  check_exact=True)


@pytest.fixture(scope="module")
def full():
    """Samples 0–15 of the full-length program (early exit off), one chunk of 16."""
    c = failing_campaign(False)
    return kernel.compute_rows(c, np.arange(16), devices=1, chunk_size=16)


def _failed_ids(rows: pd.DataFrame) -> np.ndarray:
    return rows.loc[rows["status"].astype(str) == "diverged", "sample_id"].to_numpy()


def test_the_config_hash_ignores_early_exit():
    """The rows are the same on or off, so the hash is too: a folder written with it off is the
    same campaign with it on (and the default, on, is the hash of the rows before it existed)."""
    on = config.campaign_from_dict(tiny(sim={**tiny()["sim"], "early_exit": True}))
    off = config.campaign_from_dict(tiny(sim={**tiny()["sim"], "early_exit": False}))
    default = config.campaign_from_dict(tiny())
    assert default.sim.early_exit
    assert layout.config_hash(on) == layout.config_hash(off) == layout.config_hash(default)
    assert "early_exit" not in layout.hashed_fields(on)["sim"]


@pytest.mark.slow
def test_some_lanes_fail_bitwise(full):
    """A chunk of 16 where 13 runs diverge and 3 fly on: the batch runs to the end, every row
    bitwise the full-length program's (the failed ones' status_time_s, maxima, requirements
    included)."""
    statuses = set(full["status"].astype(str))
    assert "diverged" in statuses and statuses - {"diverged"}, statuses
    assert np.isfinite(full["status_time_s"]).all()
    got = kernel.compute_rows(failing_campaign(True), np.arange(16), devices=1, chunk_size=16)
    _exact(got, full)


@pytest.mark.slow
def test_all_lanes_fail_bitwise(full):
    """Chunks of 8 runs that all diverge (the batch stops at the block after the last
    failure): bitwise the full-length rows of the same samples."""
    ids = _failed_ids(full)[:8]
    assert len(ids) == 8
    want = full.set_index("sample_id").loc[ids].reset_index()
    got = kernel.compute_rows(failing_campaign(True), ids, devices=1, chunk_size=8)
    _exact(got, want)


_TWO = """
import sys
sys.path.insert(0, {tests!r}); sys.path.insert(0, {engine!r})
import numpy as np
from marv_jax.engine import kernel
from test_early_exit import failing_campaign
c = failing_campaign(True)
kernel.compute_rows(c, np.arange(16), devices=2, chunk_size=32).to_parquet({some!r})
kernel.compute_rows(c, np.asarray({ids!r}), devices=2, chunk_size=16).to_parquet({all!r})
"""


@pytest.mark.slow
def test_two_devices_bitwise(full, tmp_path):
    """Two XLA host devices (the test then reduces over both): a chunk of 32 (16 lanes each,
    some failed) and a chunk of 16 runs that all diverge (8 each), bitwise one device's
    full-length rows."""
    ids = [int(i) for i in _failed_ids(full)]
    ids = (ids * 2)[:16]
    code = _TWO.format(tests=str(REPO / "tests"), engine=str(REPO / "tests" / "engine"),
                       some=str(tmp_path / "some.parquet"), all=str(tmp_path / "all.parquet"),
                       ids=ids)
    env = dict(os.environ, XLA_FLAGS="--xla_force_host_platform_device_count=2",
               PYTHONPATH=str(REPO))
    r = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True,
                       timeout=900)
    assert r.returncode == 0, r.stderr
    _exact(pd.read_parquet(tmp_path / "some.parquet"), full)
    want = full.set_index("sample_id").loc[ids].reset_index()
    _exact(pd.read_parquet(tmp_path / "all.parquet"), want)


@pytest.mark.slow
def test_history_reruns_of_failed_runs_equal_their_rows(tmp_path):
    """With early exit on, the history re-runs (the full-length history program) of the first
    and worst samples — diverged runs among them — give their rows' values: no warning."""
    c = failing_campaign(True, samples=8, chunk_size=8, histories=(2, 2))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # a history re-run that differs warns
        campaign.run_campaign(c, tmp_path / "out", quiet=True)
    rows = read_rows(tmp_path / "out")
    assert (rows["status"].astype(str) == "diverged").any()
    assert (tmp_path / "out" / "histories.parquet").exists()


@pytest.mark.slow
def test_a_folder_written_with_it_off_grows_with_it_on(tmp_path):
    """8 samples written with early exit off, grown to 16 with it on (the default): one new
    chunk is run, the old one kept, and the 16 rows are bitwise a fresh run's with it off."""
    out = tmp_path / "grown"
    campaign.run_campaign(failing_campaign(False, samples=8, chunk_size=8), out, quiet=True)
    before = read_rows(out)
    rows = campaign.run_campaign(failing_campaign(True, samples=16, chunk_size=8), out,
                                 quiet=True)
    assert rows.complete and rows.chunks_run == 1 and rows.samples_run == 8
    after = read_rows(out)
    assert_rows_equal(after.iloc[:8], before)
    fresh = tmp_path / "fresh"
    campaign.run_campaign(failing_campaign(False, samples=16, chunk_size=8), fresh, quiet=True)
    assert_rows_equal(after, read_rows(fresh))
