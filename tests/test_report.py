"""Tests of the campaign report (``marv report``) on synthetic results directories.

``make_results`` writes the runner's format (runs/part-NNNNN.parquet, histories.parquet,
manifest.json) with pandas; test_check.py and test_notebook.py use it too.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from marv_jax import cli, io, report, results, stats
from marv_jax.metrics import METRIC_COLUMNS

INPUTS = ("aero.cy_alpha", "atmosphere.density_factor", "wind.azimuth_deg", "aero.mz_alpha")
HASH = "c0ffee00deadbeef"
_EXACT = 1e-12  # CSV round trip of float64 and the same numpy computation: rounding only
_T = np.round(np.arange(0.0, 2.0 + 1e-9, 0.02), 10)  # history time grid [s]


def _metrics(inp: pd.DataFrame, rng: np.random.Generator) -> pd.DataFrame:
    """Smooth synthetic metrics: overshoot driven mostly by cy_alpha, then density."""
    n = len(inp)
    cy = (inp["aero.cy_alpha"] / 1.94 - 1.0) / 0.3  # in [-1, 1]
    rho = (inp["atmosphere.density_factor"] - 1.0) / 0.1
    overshoot_pct = 1.6 + 0.35 * cy + 0.12 * rho + 0.03 * rng.standard_normal(n)
    m = {c: np.abs(rng.normal(1.0, 0.1, n)) for c in METRIC_COLUMNS}
    m["overshoot_pct"] = overshoot_pct
    m["overshoot_deg"] = overshoot_pct * 0.4
    m["settling_time_s"] = 0.5 - 0.1 * cy + 0.02 * rng.standard_normal(n)
    m["rise_time_s"] = 0.2 + 0.05 * rho + 0.01 * rng.standard_normal(n)
    m["min_alt_m"] = 45_000.0 + 100.0 * rng.standard_normal(n)
    return pd.DataFrame(m)


def make_results(path: Path, n: int = 300, *, seed: int = 0,
                 failures: dict[str, int] | None = None, histories: bool = True,
                 bounds: list | None = None, part_size: int = 100,
                 overshoot: np.ndarray | None = None, config_hash: str = HASH) -> Path:
    """A synthetic results directory in the runner's format.

    ``failures``: status → number of runs given that status (the last ids); 'nonfinite' and
    'below_ground' runs get NaN metrics, others keep finite ones. ``overshoot`` replaces the
    overshoot_pct column (and overshoot_deg accordingly)."""
    path = Path(path)
    rng = np.random.default_rng(seed)
    inp = pd.DataFrame({
        "aero.cy_alpha": 1.94 * rng.uniform(0.7, 1.3, n),
        "atmosphere.density_factor": rng.uniform(0.9, 1.1, n),
        "wind.azimuth_deg": rng.uniform(0.0, 360.0, n),
        "aero.mz_alpha": -0.078 * rng.uniform(0.7, 1.3, n),
    })
    met = _metrics(inp, rng)
    if overshoot is not None:
        met["overshoot_pct"] = np.asarray(overshoot, dtype=float)
        met["overshoot_deg"] = met["overshoot_pct"] * 0.4
    status = np.array(["ok"] * n, dtype=object)
    start = n
    for name, count in (failures or {}).items():
        ids = np.arange(start - count, start)
        start -= count
        status[ids] = name
        if name in ("nonfinite", "below_ground"):
            met.loc[ids, :] = np.nan
        if name == "not_settled":
            met.loc[ids, "settling_time_s"] = np.nan
    runs = pd.concat([pd.DataFrame({"sample_id": np.arange(n, dtype=np.int64),
                                    "status": status.astype(str)}), inp, met], axis=1)
    for k, lo in enumerate(range(0, n, part_size)):
        write_part(path, k, runs.iloc[lo:lo + part_size], config_hash)
    if histories:
        write_histories(path, runs)
    campaign = {"name": "synthetic", "samples": n, "dispersions": {c: {} for c in INPUTS}}
    if bounds is not None:
        campaign["bounds"] = bounds
    io.write_json(path / "manifest.json", {"campaign": campaign, "config_hash": config_hash,
                                           "dispersed": list(INPUTS), "samples": n})
    return path


def write_part(path: Path, k: int, df: pd.DataFrame, config_hash: str = HASH) -> None:
    io.write_parquet(Path(path) / "runs" / f"part-{k:05d}.parquet",
                     df.reset_index(drop=True), metadata={"config_hash": config_hash})


def write_histories(path: Path, runs: pd.DataFrame, first: int = 8, worst: int = 3) -> None:
    """Second-order roll responses to a 40° command at t = 0.2 s, overshoot as in ``runs``."""
    key = runs["overshoot_pct"].fillna(np.inf).to_numpy()
    pick = [(int(i), "first") for i in runs["sample_id"].iloc[:first]]
    pick += [(int(runs["sample_id"].iloc[j]), "worst") for j in np.argsort(-key)[:worst]]
    frames = []
    for sid, sel in pick:
        os_pct = runs.loc[runs["sample_id"] == sid, "overshoot_pct"].iloc[0]
        zeta = 0.8 if not np.isfinite(os_pct) else float(np.clip(0.9 - os_pct / 20, 0.3, 0.99))
        wn, tau = 12.0, np.maximum(_T - 0.2, 0.0)
        wd = wn * math.sqrt(1 - zeta**2)
        resp = 1 - np.exp(-zeta * wn * tau) * (np.cos(wd * tau)
                                               + zeta / math.sqrt(1 - zeta**2) * np.sin(wd * tau))
        df = pd.DataFrame({c: np.zeros_like(_T) for c in (
            "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "pitch_deg", "yaw_deg",
            "wx_radps", "wy_radps", "wz_radps", "mass_y_m", "mass_vy_mps", "mass_vz_mps",
            "speed_mps", "mach", "beta_deg", "mass_cmd_z_m")})
        df.insert(0, "t_s", _T)
        df["roll_deg"] = 40.0 * resp
        df["roll_cmd_deg"] = np.where(_T >= 0.2, 40.0, 0.0)
        df["roll_ref_deg"] = 40.0 * (1 - np.exp(-wn * tau) * (1 + wn * tau))
        df["mass_z_m"] = 0.3 * np.exp(-tau)
        df["alpha_deg"] = 5.0
        df["q_pa"] = 25e3
        df["alt_m"] = 50e3
        df.insert(0, "selection", sel)
        df.insert(0, "sample_id", np.int64(sid))
        frames.append(df)
    io.write_parquet(Path(path) / "histories.parquet", pd.concat(frames, ignore_index=True))


# --- fixtures ------------------------------------------------------------------------------------

FAILURES = {"not_settled": 4, "nonfinite": 2}


@pytest.fixture(scope="module")
def big(tmp_path_factory) -> Path:
    """300 runs (6 failed), with histories, reported once for the whole module."""
    path = make_results(tmp_path_factory.mktemp("big"), 300, failures=FAILURES)
    assert cli.main(["report", str(path)]) == 0
    return path


def _summary(path: Path) -> str:
    return (path / "report" / "summary.md").read_text()


# --- tests ---------------------------------------------------------------------------------------

def test_report_writes_summary_and_pngs(big):
    out = big / "report"
    for name in ("summary.md", "overshoot_hist.png", "overshoot_ecdf.png", "roll_envelope.png",
                 "overshoot_vs_inputs.png", "metrics.csv", "tolerance_bounds.csv",
                 "spearman.csv", "prcc.csv", "status.csv", "exceedance.csv"):
        assert (out / name).is_file(), name
        assert (out / name).stat().st_size > 0, name
    for png in out.glob("*.png"):
        assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    text = _summary(big)
    for link in ("overshoot_hist.png", "overshoot_ecdf.png", "roll_envelope.png",
                 "overshoot_vs_inputs.png"):
        assert f"]({link})" in text


def test_failed_runs_appear_in_summary(big):
    text = _summary(big)
    assert "healthy: 294; failed: 6" in text
    assert "| not_settled | 4 |" in text and "| nonfinite | 2 |" in text
    assert "| any failure | 6 |" in text
    # beside the percentiles of every metric (a failed status fails every metric of the run)
    for metric in ("overshoot_pct", "settling_time_s"):
        row = next(ln for ln in text.splitlines() if ln.startswith(f"| {metric} | 300 |"))
        assert "| 6 | not_settled: 4, nonfinite: 2 |" in row


def test_report_numbers_equal_stats_summarize(big):
    runs = results.load_runs(big)
    table = pd.read_csv(big / "report" / "metrics.csv", index_col="metric")
    # every metric, except the failure time (NaN for healthy runs by design)
    reported = [c for c in METRIC_COLUMNS if c != "status_time_s"]
    assert list(table.index) == reported
    text = _summary(big)
    for metric in reported:
        s = stats.summarize(runs[metric], runs["status"])
        row = table.loc[metric]
        assert row["count"] == s["count"] and row["failed"] == s["failed"]
        assert row["n_ok"] == s["n_ok"]
        for key in ("mean", "std", "p50", "p90", "p99", "p99.73", "max"):
            assert row[key] == pytest.approx(s[key], rel=_EXACT, abs=0.0), (metric, key)
        for label in ("95/95", "99/90"):
            tb = s[f"ub_{label}"]
            assert row[f"order_{label}"] == tb.order
            assert row[f"ub_{label}"] == pytest.approx(tb.value, rel=_EXACT, nan_ok=True)
        md_row = next(ln for ln in text.splitlines() if ln.startswith(f"| {metric} | "))
        cells = [c.strip() for c in md_row.strip("|").split("|")]
        assert cells[4:11] == [report.format_number(s[k]) for k in
                               ("mean", "std", "p50", "p90", "p99", "p99.73", "max")]


def test_tolerance_bounds_orders_and_exceedance(big):
    runs = results.load_runs(big)
    bad = results.failed_mask(runs, "overshoot_pct")
    ok = runs["overshoot_pct"].to_numpy()[~bad]
    tb = stats.upper_tolerance_bound(ok, 0.95, 0.95)
    r, _ = stats.tolerance_order(ok.size, 0.95, 0.95)
    assert tb.order == r > 1
    text = _summary(big)
    assert f"{report.format_number(tb.value)} (order {r} of {ok.size})" in text
    # 99/90 needs 230 runs first-order and 388 second-order: with 294 it is the maximum
    assert f"| overshoot_pct | 99/90 | {report.format_number(ok.max())} (order 1 of 294) |" \
        in text
    tt = pd.read_csv(big / "report" / "tolerance_bounds.csv")
    row = tt[(tt.metric == "overshoot_pct") & (tt.bound == "95/95")].iloc[0]
    k = int(np.count_nonzero(ok > tb.value)) + int(bad.sum())
    assert row["k"] == k and row["n_exc"] == len(runs)
    assert row["upper"] == pytest.approx(stats.clopper_pearson(k, len(runs))[1], rel=_EXACT)
    # with failures as +inf: 6 failed runs at the top, so the order-r value moves down by 6
    x = runs["overshoot_pct"].to_numpy().copy()
    x[bad] = np.inf
    assert row["value_with_failures"] == pytest.approx(np.sort(x)[len(x) - r], rel=_EXACT)
    ex = pd.read_csv(big / "report" / "exceedance.csv")
    at = ex[ex.value == 2.25].iloc[0]
    assert at["k"] == int(np.count_nonzero(ok > 2.25)) + 6 and at["n_failed"] == 6


def test_sensitivity_matches_stats_and_ranks_the_driver_first(big):
    runs = results.load_runs(big)
    rho = pd.read_csv(big / "report" / "spearman.csv", index_col=0)
    y = runs[list(METRIC_COLUMNS)].astype(float).copy()
    y.loc[runs["status"] != "ok"] = np.nan
    expected = stats.spearman(runs[list(INPUTS)], y)
    np.testing.assert_allclose(rho.loc[list(INPUTS), "overshoot_pct"],
                               expected["overshoot_pct"], rtol=_EXACT)
    rank = report.sensitivity_ranking(runs, list(INPUTS), "overshoot_pct")
    assert list(rank["input"][:2]) == ["aero.cy_alpha", "atmosphere.density_factor"]
    text = _summary(big)
    section = text.split("### overshoot_pct", 1)[1]
    assert section.split("\n| 1 | ", 1)[1].startswith("aero.cy_alpha |")


def test_small_campaign_without_histories(tmp_path):
    path = make_results(tmp_path / "small", 40, histories=False, failures={"below_ground": 1})
    out = tmp_path / "elsewhere"
    assert cli.main(["report", str(path), "--out", str(out), "--tolerance", "90/90",
                     "--tolerance", "95/95", "--tolerance", "99/90"]) == 0
    text = (out / "summary.md").read_text()
    row = next(ln for ln in text.splitlines() if ln.startswith("| overshoot_pct | 90/90 | "))
    assert "of 39)" in row  # 90/90 needs 22 runs: computed on the 39 healthy runs
    assert "time-history envelope is skipped" in text
    assert not (out / "roll_envelope.png").exists()
    assert (out / "overshoot_hist.png").exists()
    assert "not enough runs: needs 59 (have 39)" in text
    assert "not enough runs: needs 230 (have 39)" in text


def test_report_flags_a_directory_that_fails_verification(tmp_path):
    path = make_results(tmp_path / "r", 60, histories=False)
    (path / "runs" / "part-00000.parquet").unlink()  # ids 0..59 were in one part
    write_part(path, 1, results.load_runs(make_results(tmp_path / "s", 30, histories=False)))
    assert cli.main(["report", str(path)]) == 0
    text = _summary(path)
    assert "fails verification" in text and "missing 'sample_id' 30-59" in text


def test_report_rejects_a_missing_directory(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli.main(["report", str(tmp_path), "--tolerance", "99"]) == 2


def test_plots_return_figures_and_handle_edge_cases(tmp_path):
    import matplotlib.pyplot as plt

    path = make_results(tmp_path / "r", 30, failures={"nonfinite": 30}, histories=False)
    runs = results.load_runs(path)
    for fig in (report.plot_overshoot_histogram(runs), report.plot_ecdf(runs)):
        assert fig is not None
        plt.close(fig)
    assert report.plot_roll_envelope(None) is None
    assert report.plot_sensitivity_scatter(runs, []) is None
    assert report.sensitivity_ranking(runs, []).empty
    worst = report.worst_runs(runs, "overshoot_pct", 3)
    assert list(worst["status"]) == ["nonfinite"] * 3


def _sobol_csv(folder: Path, inputs, st) -> Path:
    folder.mkdir(parents=True, exist_ok=True)
    pd.DataFrame({"metric": "overshoot_pct", "input": list(inputs), "S1": np.asarray(st) * 0.8,
                  "S1_conf": 0.01, "ST": st, "ST_conf": 0.02, "spearman": 0.0,
                  "n_failed": 0}).to_csv(folder / "sobol.csv", index=False)
    return folder


def test_report_puts_sobol_indices_beside_the_monte_carlo_ranking(big, tmp_path):
    # S_T deliberately in another order than the Monte-Carlo ranking (cy_alpha drives overshoot)
    sob = _sobol_csv(tmp_path / "sobol", INPUTS, [0.05, 0.1, 0.2, 0.6])
    out = tmp_path / "rep"
    assert cli.main(["report", str(big), "--out", str(out), "--sobol", str(sob)]) == 0
    section = (out / "summary.md").read_text().split("## Sobol' indices", 1)[1]
    table = section.split("### overshoot_pct", 1)[1].split("\n## ", 1)[0]
    rows = [r.split(" | ") for r in table.splitlines() if r.startswith("| ") and r[2].isdigit()]
    assert [r[1] for r in rows] == ["aero.mz_alpha", "wind.azimuth_deg",
                                    "atmosphere.density_factor", "aero.cy_alpha"]
    rho = pd.read_csv(big / "report" / "spearman.csv", index_col=0)["overshoot_pct"]
    cy = next(r for r in rows if r[1] == "aero.cy_alpha")
    assert math.isclose(float(cy[6]), rho["aero.cy_alpha"], rel_tol=1e-3)  # 4 digits printed
    assert cy[-1].strip(" |") == "1"  # the PRCC rank of the driver


def test_report_rejects_a_sobol_folder_of_other_inputs(big, tmp_path, capsys):
    sob = _sobol_csv(tmp_path / "sobol", INPUTS[:3], [0.1, 0.2, 0.3])
    out = tmp_path / "rep"
    assert cli.main(["report", str(big), "--out", str(out), "--sobol", str(sob)]) == 2
    assert "this campaign disperses" in capsys.readouterr().err
    assert not out.exists()
