"""The re-answer's tables (marv_jax.analysis.worlds) on synthetic results directories with known
counts:
analysis of stored rows only, checked against scipy.stats and order statistics by hand."""

from __future__ import annotations

import numpy as np
import pandas as pd
import pytest
from scipy import stats as sps
from support import make_results, write_part

from marv_jax.analysis import worlds
from marv_jax.store import io

_EXACT = 1e-12  # the same formula on the same numbers


def _with_onsets(path, n, failed_before, failed_after, wx):
    """A results directory whose last runs failed (diverged) with the given onset phases."""
    make_results(path, n, failures={"diverged": failed_before + failed_after}, histories=False,
                 part_size=n)
    runs = pd.read_parquet(path / "runs")
    phase = np.array(["none"] * n, dtype=object)
    phase[n - failed_before - failed_after: n - failed_after] = "before_command"
    phase[n - failed_after:] = "after_command"
    runs["onset_phase"] = pd.array(phase.astype(str), dtype="string")
    runs["onset_cause"] = pd.array(np.where(phase == "none", "none", "rate_limit").astype(str),
                                   dtype="string")
    runs["initial.wx_dps"] = wx
    runs["rate_limit_time_s"] = 0.0
    for p in (path / "runs").iterdir():
        p.unlink()
    write_part(path, 0, runs, io.read_json(path / "manifest.json")["config_hash"])
    return runs


def test_world_table_counts_phases_and_bounds(tmp_path):
    n = 400
    wx = np.linspace(-1.0, 1.0, n)
    runs = _with_onsets(tmp_path / "w" / "tlc", n, 5, 2, wx)
    _with_onsets(tmp_path / "w" / "pd", n, 0, 0, wx)
    table = worlds.worlds_table(tmp_path, ["w"])
    tlc = table.set_index("controller").loc["tlc"]
    assert (tlc.runs, tlc.failed) == (n, 7)
    assert (tlc.failed_before_command, tlc.failed_after_command) == (5, 2)
    assert tlc.modes == "diverged/rate_limit 7"
    # one-sided 95 % Clopper–Pearson: the 0.95 quantile of Beta(k + 1, n − k)
    assert tlc.p_failure_upper95 == pytest.approx(sps.beta.ppf(0.95, 8, n - 7), abs=_EXACT)
    # 99/90 Wilks bound with the failed runs at +∞: n = 400 needs order r with
    # P(Bin(400, 0.01) ≥ r) ≥ 0.9, r = 2; 7 failed runs at +∞ put the 2nd largest at +∞
    assert np.isinf(tlc.overshoot_9990_failed_inf_pct)
    healthy = np.sort(runs.loc[runs.status == "ok", "overshoot_pct"].to_numpy())
    r = next(r for r in range(10, 0, -1)
             if sps.binom.sf(r - 1, healthy.size, 0.01) >= 0.90)
    assert tlc.overshoot_9990_healthy_pct == healthy[-r]
    pd_row = table.set_index("controller").loc["pd"]
    assert pd_row.failed == 0 and pd_row.modes == "–"
    assert pd_row.overshoot_9990_failed_inf_pct == pd_row.overshoot_9990_healthy_pct
    md = worlds.markdown(table)
    assert "| w | tlc | 7 / 400 |" in md and "5 / 2" in md


def test_failure_by_bins_uses_the_absolute_input_and_two_sided_intervals(tmp_path):
    n = 400
    wx = np.linspace(-1.0, 1.0, n)
    runs = _with_onsets(tmp_path / "w" / "tlc", n, 7, 0, wx)  # the 7 largest wx failed
    t = worlds.failure_by_bins(runs, "initial.wx_dps", [0.0, 0.5, 0.99, 1.0])
    inner = np.abs(wx) <= 0.5
    assert t.runs.tolist() == [int(inner.sum()), int(((np.abs(wx) > 0.5)
                                                      & (np.abs(wx) <= 0.99)).sum()),
                               int((np.abs(wx) > 0.99).sum())]
    assert t.runs.sum() == n
    k, m = int(t.failed[1]), int(t.runs[1])
    assert k == 7 - int(t.failed[2])
    lo, hi = sps.beta.ppf(0.025, k, m - k + 1), sps.beta.ppf(0.975, k + 1, m - k)
    assert (t.p_low[1], t.p_high[1]) == pytest.approx((lo, hi), abs=_EXACT)
    assert t.failed[0] == 0 and t.p_low[0] == 0.0
