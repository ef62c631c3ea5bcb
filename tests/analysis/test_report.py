"""Tests of the campaign report (``marv report``) on synthetic results directories.

The synthetic results come from ``support.make_results`` (the runner's format, written with
pandas).
"""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from support import INPUTS, make_results, write_part

from marv_jax import cli
from marv_jax.analysis import markdown, plots, report, run_plots, stats, tables
from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.store import results

_EXACT = 1e-12  # CSV round trip of float64 and the same numpy computation: rounding only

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
    # every metric, except the failure and onset times (NaN for healthy runs by design)
    reported = [c for c in METRIC_COLUMNS
                if c not in ("status_time_s", "onset_s", "capture_end_s", "handover_q_pa",
                             "handover_roll_rate_dps")]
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
        assert cells[4:11] == [markdown.format_number(s[k]) for k in
                               ("mean", "std", "p50", "p90", "p99", "p99.73", "max")]


def test_tolerance_bounds_orders_and_exceedance(big):
    runs = results.load_runs(big)
    bad = results.failed_mask(runs, "overshoot_pct")
    ok = runs["overshoot_pct"].to_numpy()[~bad]
    tb = stats.upper_tolerance_bound(ok, 0.95, 0.95)
    r, _ = stats.tolerance_order(ok.size, 0.95, 0.95)
    assert tb.order == r > 1
    text = _summary(big)
    assert f"{markdown.format_number(tb.value)} (order {r} of {ok.size})" in text
    # 99/90 needs 230 runs first-order and 388 second-order: with 294 it is the maximum
    assert f"| overshoot_pct | 99/90 | {markdown.format_number(ok.max())} (order 1 of 294) |" \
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
    rank = tables.sensitivity_ranking(runs, list(INPUTS), "overshoot_pct")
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


def test_report_flags_a_directory_that_fails_verification(tmp_path, capsys):
    """Issue 28 item 7: a half-written folder is refused (exit 2) with the missing ids on the
    terminal, and nothing written; ``--partial`` reports it, warning on the terminal and in
    summary.md."""
    path = make_results(tmp_path / "r", 60, histories=False)
    (path / "runs" / "part-00000.parquet").unlink()  # ids 0..59 were in one part
    write_part(path, 1, results.load_runs(make_results(tmp_path / "s", 30, histories=False)))
    assert cli.main(["report", str(path)]) == 2
    err = capsys.readouterr().err
    assert "missing 'sample_id' 30-59 (30 of 60)" in err and "--partial" in err, err
    assert not (path / "report" / "summary.md").exists()
    assert cli.main(["report", str(path), "--partial"]) == 0
    assert "warning" in (err := capsys.readouterr().err) and "30-59" in err, err
    text = _summary(path)
    assert "fails verification" in text and "missing 'sample_id' 30-59" in text
    meta = json.loads((path / "report" / "report.json").read_text())
    assert meta["rows"] == 30 and meta["complete"] is False


def test_report_records_its_rows_and_what_ran(tmp_path):
    """Issue 28 items 3 and 8: report.json and summary.md say which rows the report was made
    from (count, digest of the ids) and what ran (file, overrides, controller); a folder
    written before these were recorded says so."""
    from marv_jax.store import io, layout

    path = make_results(tmp_path / "r", 40, histories=False)
    m = io.read_json(path / "manifest.json")
    io.write_json(path / "manifest.json", {
        **m, "campaign_file": "campaigns/x.yaml", "overrides": ["seed=3", "samples=40"],
        "controller": {"kind": "pd", "loop_closure": "zero_rate", "zeta": 0.7}})
    assert cli.main(["report", str(path)]) == 0
    text = _summary(path)
    meta = json.loads((path / "report" / "report.json").read_text())
    assert meta["rows"] == 40 and meta["ids_sha256"] == layout.ids_digest(range(40))
    assert f"made from: 40 rows, sample ids sha256 `{meta['ids_sha256'][:16]}" in text
    assert "## What ran" in text and "`campaigns/x.yaml`" in text
    assert "`seed=3`, `samples=40`" in text
    assert "kind `pd`, loop_closure `zero_rate`" in text and "| zeta" in text
    io.write_json(path / "manifest.json", m)  # an older folder: nothing recorded
    assert cli.main(["report", str(path)]) == 0
    assert "overrides: not recorded" in _summary(path)


def test_report_rejects_a_missing_directory(tmp_path, capsys):
    assert cli.main(["report", str(tmp_path / "nope")]) == 2
    assert "nope" in capsys.readouterr().err
    assert cli.main(["report", str(tmp_path), "--tolerance", "99"]) == 2


def test_plots_return_figures_and_handle_edge_cases(tmp_path):
    import matplotlib.pyplot as plt

    path = make_results(tmp_path / "r", 30, failures={"nonfinite": 30}, histories=False)
    runs = results.load_runs(path)
    for fig in (plots.plot_overshoot_histogram(runs), plots.plot_ecdf(runs)):
        assert fig is not None
        plt.close(fig)
    assert plots.plot_roll_envelope(None) is None
    assert plots.plot_sensitivity_scatter(runs, []) is None
    assert tables.sensitivity_ranking(runs, []).empty
    worst = tables.worst_runs(runs, "overshoot_pct", 3)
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


# --- single-run plot ------------------------------------------------------------------------------

def _trajectory(n: int = 201, *, wind: bool = True) -> pd.DataFrame:
    """A trajectory frame (io.trajectory_frame's columns) of a run that loses control: r_c runs
    away to hundreds of metres from t = 1 s while r sits at the actuator limit."""
    t = np.linspace(0.0, 2.0, n)
    df = pd.DataFrame({c: np.zeros(n) for c in (
        "x_m", "y_m", "z_m", "vx_mps", "vy_mps", "vz_mps", "pitch_deg", "yaw_deg",
        "wx_radps", "wy_radps", "wz_radps", "mass_y_m", "mass_vy_mps", "mass_vz_mps",
        "speed_mps", "mach", "beta_deg")})
    df.insert(0, "t_s", t)
    df["roll_cmd_deg"] = np.where(t >= 0.5, 40.0, 0.0)
    df["roll_ref_deg"] = 40.0 * np.clip((t - 0.5) / 0.5, 0.0, 1.0)
    df["roll_deg"] = df["roll_ref_deg"] + np.where(t > 1.0, 150.0 * (t - 1.0) ** 2, 0.0)
    df["mass_cmd_z_m"] = np.where(t > 1.0, 400.0 * (t - 1.0), 0.2 * np.sin(6 * t))
    df["mass_z_m"] = np.clip(df["mass_cmd_z_m"], -0.5, 0.5)
    df["alpha_deg"], df["q_pa"], df["alt_m"] = 5.0, 25e3, 50e3
    if wind:
        for k, c in enumerate(("wind_x_mps", "wind_y_mps", "wind_z_mps")):
            df[c] = (k + 1) * 10.0 + np.sin(t)
        for c in ("turb_u_mps", "turb_v_mps", "turb_w_mps"):
            df[c] = 0.5 * np.cos(3 * t)
    return df


def _axis(fig, ylabel: str):
    return next(a for a in fig.axes if a.get_ylabel().startswith(ylabel))


def test_plot_trajectory_clips_the_mass_to_the_stroke(tmp_path):
    import matplotlib.pyplot as plt

    df = _trajectory()
    png = tmp_path / "trajectory.png"
    run_plots.plot_trajectory(df, png, title="diverged")
    assert png.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    fig = run_plots.plot_trajectory(df)
    try:
        mass = _axis(fig, "mass position")
        lo, hi = mass.get_ylim()
        assert -3 * 0.55 <= lo < -0.55 and 0.55 < hi <= 3 * 0.55  # r_c reaches 400 m
        for line in mass.get_lines():
            assert np.nanmax(np.abs(line.get_ydata())) <= 0.55 + 1e-12, line.get_label()
        labels = [t.get_text() for t in mass.get_legend().get_texts()]
        clipped = next(x for x in labels if x.startswith("r_c clipped to the stroke"))
        assert "400 m" in clipped  # the largest |r_c| is named
        # the shaded stretch starts half a sample before r_c first leaves the stroke
        spans = [c for c in mass.collections if c.get_label().startswith("r_c clipped")]
        x0 = spans[0].get_paths()[0].vertices[:, 0].min()
        t = df["t_s"].to_numpy()
        first = t[np.nonzero(np.abs(df["mass_cmd_z_m"].to_numpy()) > 0.55)[0][0]]
        assert x0 == pytest.approx(first - 0.5 * (t[1] - t[0]))
        err = _axis(fig, "tracking error γ − γ̄ [deg]")
        assert "(max_tracking_error_deg)" in err.get_ylabel()
        np.testing.assert_allclose(err.get_lines()[0].get_ydata(),
                                   df["roll_deg"] - df["roll_ref_deg"])
        wind, turb = _axis(fig, "total wind"), _axis(fig, "turbulence")
        assert [ln.get_label() for ln in wind.get_lines()] == ["w_x", "w_y", "w_z"]
        assert [ln.get_label() for ln in turb.get_lines()] == ["u", "v", "w"]
    finally:
        plt.close(fig)


def test_plot_trajectory_stroke_keyword_and_old_frames(tmp_path):
    import matplotlib.pyplot as plt

    # a frame without the wind columns (older trajectories): three rows, no wind panel
    df = _trajectory(wind=False)
    fig = run_plots.plot_trajectory(df, stroke_m=1.0)
    try:
        assert len(fig.axes) == 6
        assert not any(a.get_ylabel().startswith("total wind") for a in fig.axes)
        assert _axis(fig, "mass position").get_ylim()[1] <= 3.0
    finally:
        plt.close(fig)
    # a column carries the stroke; a run within the stroke is not clipped or shaded
    calm = df.assign(mass_cmd_z_m=0.2 * np.sin(df["t_s"]), mass_z_m=0.2 * np.sin(df["t_s"]),
                     r_stop_m=0.3)
    fig = run_plots.plot_trajectory(calm)
    try:
        mass = _axis(fig, "mass position")
        assert not [c for c in mass.collections if c.get_label().startswith("r_c clipped")]
        assert mass.get_ylim()[1] < 0.3  # autoscaled on the signals
    finally:
        plt.close(fig)
    run_plots.plot_trajectory(calm, tmp_path / "calm.png")
    assert (tmp_path / "calm.png").stat().st_size > 0


# --- failures by phase and mode -------------------------------------------------------------------

# (status, onset_phase, onset_cause, runs)
MODES = [("ok", "none", "none", 50), ("ok", "after_command", "tracking", 3),
         ("diverged", "before_command", "rate_limit", 2),
         ("diverged", "after_command", "tracking", 1),
         ("not_settled", "after_command", "rate_limit", 4), ("not_settled", "none", "none", 1),
         ("below_ground", "before_command", "tracking", 1)]


def _mode_runs() -> pd.DataFrame:
    rows = [(s, p, c) for s, p, c, k in MODES for _ in range(k)]
    runs = pd.DataFrame(rows, columns=["status", "onset_phase", "onset_cause"])
    runs.insert(0, "sample_id", np.arange(len(runs), dtype=np.int64))
    runs["onset_s"] = np.where(runs["onset_phase"] == "none", np.nan, 1.0)
    return runs


def test_failure_modes_table_counts():
    runs = _mode_runs()
    table = tables.failure_modes_table(runs)
    # failed statuses first (most runs first), then ok, then the totals
    assert list(table.index) == ["not_settled", "diverged", "below_ground", "ok",
                                 "any failure", "all runs"]
    assert list(table.columns) == ["before_command: tracking", "before_command: rate_limit",
                                   "after_command: tracking", "after_command: rate_limit",
                                   "none", "runs"]
    for status, phase, cause, k in MODES:
        col = "none" if phase == "none" else f"{phase}: {cause}"
        assert table.loc[status, col] == k, (status, col)
    assert table.loc["any failure"].to_dict() == {
        "before_command: tracking": 1, "before_command: rate_limit": 2,
        "after_command: tracking": 1, "after_command: rate_limit": 4, "none": 1, "runs": 9}
    assert table.loc["all runs", "after_command: tracking"] == 4
    assert table.loc["all runs", "runs"] == len(runs) == 62
    assert table.loc["ok", "runs"] == 53 and table.loc["diverged", "none"] == 0
    c = tables.failure_mode_counts(runs)
    assert c["failed"] == 9 and c["failed_before_command"] == 3
    assert c["failed_after_command"] == 5 and c["failed_no_onset"] == 1
    assert c["with_onset"] == 11 and c["healthy_with_onset"] == 3
    assert c["failed_before_ids"] == [53, 54, 61]
    md = "\n".join(report._failure_modes_markdown(runs, table))
    assert "## Failures by phase and mode" in md
    assert "trouble began before the command: **3** (sample 53, 54, 61)" in md
    assert "lost roll control before the roll command" in md
    assert "measures no response to the command" in md
    assert "| any failure | 1 | 2 | 1 | 4 | 1 | 9 |" in md
    assert "- runs with an onset: 11 of 62 (healthy: 3)" in md


def test_failure_modes_table_without_cause_or_onset_columns():
    runs = _mode_runs().drop(columns="onset_cause")
    table = tables.failure_modes_table(runs)
    assert list(table.columns) == ["before_command", "after_command", "none", "runs"]
    assert table.loc["any failure", "before_command"] == 3
    assert table.loc["all runs", "after_command"] == 8
    old = _mode_runs().drop(columns=["onset_phase", "onset_cause", "onset_s"])
    assert tables.failure_modes_table(old) is None
    assert tables.failure_mode_counts(old) is None
    md = "\n".join(report._failure_modes_markdown(old, None))
    assert "failure modes not available" in md


def test_old_results_keep_their_report_without_onset_columns(big):
    text = _summary(big)
    section = text.split("## Failures by phase and mode", 1)[1].split("\n## ", 1)[0]
    assert "failure modes not available" in section
    assert not (big / "report" / "failure_modes.csv").exists()
    assert "## Metrics" in text and "## Worst runs by overshoot" in text


def test_report_with_onset_columns(tmp_path):
    path = make_results(tmp_path / "r", 60, histories=False,
                        failures={"diverged": 3, "not_settled": 2})
    runs = results.load_runs(path)
    phase = np.array(["none"] * 60, dtype=object)
    cause = np.array(["none"] * 60, dtype=object)
    phase[[55, 56, 57]], cause[[55, 56, 57]] = "before_command", "rate_limit"
    phase[[58, 10]], cause[[58, 10]] = "after_command", "tracking"
    runs["onset_phase"] = pd.array(phase.astype(str), dtype="string")
    runs["onset_cause"] = pd.array(cause.astype(str), dtype="string")
    runs["onset_s"] = np.where(phase == "none", np.nan, 1.5)
    for f in results.part_files(path):
        f.unlink()
    write_part(path, 0, runs)
    assert cli.main(["report", str(path)]) == 0
    text = _summary(path)
    assert "trouble began before the command: **3** (sample 55, 56, 57)" in text
    assert "| diverged | 1 | 1 | 1 | 3 |" in text and "| not_settled | 2 | 0 | 0 | 2 |" in text
    assert "| any failure | 3 | 1 | 1 | 5 |" in text
    assert "| all runs | 3 | 2 | 55 | 60 |" in text
    csv = pd.read_csv(path / "report" / "failure_modes.csv", index_col="status")
    assert csv.loc["diverged", "after_command: tracking"] == 1
    assert csv.loc["ok", "after_command: tracking"] == 1
    # neither the onset time nor the labels are statistics or sensitivity inputs
    metrics = pd.read_csv(path / "report" / "metrics.csv", index_col="metric")
    for col in ("onset_s", "onset_phase", "onset_cause", "status_time_s"):
        assert col not in metrics.index
    rho = pd.read_csv(path / "report" / "spearman.csv", index_col=0)
    assert not {"onset_s", "onset_phase", "onset_cause"} & (set(rho.index) | set(rho.columns))
    assert not {"onset_phase", "onset_cause"} & set(results.input_columns(runs))
    assert tables.numeric_metrics(runs, [*METRIC_COLUMNS, "onset_phase"]) == [
        c for c in METRIC_COLUMNS if c not in ("status_time_s", "onset_s", "capture_end_s",
                                               "handover_q_pa", "handover_roll_rate_dps")]
    worst = text.split("## Worst runs by overshoot", 1)[1]
    assert "| sample_id | status | onset_phase | onset_cause | onset_s | overshoot_pct |" in worst


# --- readable figures -----------------------------------------------------------------

def _legend(ax) -> list[str]:
    leg = ax.get_legend()
    return [t.get_text() for t in leg.get_texts()] if leg is not None else []


def _small_runs(n: int = 3000, n_failed: int = 6, failed_value: float = 50.0) -> pd.DataFrame:
    """Healthy overshoots ≈ 0.02 % (far below the paper's 1.75 / 2.25 %) and a few diverged
    runs whose overshoot is *finite and huge* — they must not set the axis."""
    rng = np.random.default_rng(5)
    x = np.abs(rng.normal(0.02, 0.01, n))
    status = np.array(["ok"] * n, dtype=object)
    status[-n_failed:] = "diverged"
    x[-n_failed:] = failed_value
    return pd.DataFrame({"sample_id": np.arange(n), "status": status.astype(str),
                         "overshoot_pct": x})


def test_histogram_and_ecdf_zoom_on_the_healthy_runs_and_label_both_bounds():
    import matplotlib.pyplot as plt

    runs = _small_runs()
    tab = tables.tolerance_table(runs, ["overshoot_pct"], [(0.99, 0.90)]).iloc[0]
    for plot in (plots.plot_overshoot_histogram, plots.plot_ecdf):
        fig = plot(runs)
        ax = fig.axes[0]
        assert ax.get_xlim()[1] < 1.0, plot.__name__  # not the failed runs' 50 %, nor 2.25 %
        labels = _legend(ax)
        healthy = next(s for s in labels if s.startswith("99/90 bound, healthy runs"))
        with_failed = next(s for s in labels if s.startswith("99/90 bound, failed runs at +∞"))
        # the figure quotes the numbers of summary.md's tolerance table
        assert markdown.format_number(tab["value"]) in healthy
        assert markdown.format_number(tab["value_with_failures"]) in with_failed
        notes = [t.get_text() for t in ax.texts]
        assert any("paper limits 1.75 % and 2.25 %: off-scale" in s for s in notes), notes
        assert not any(s.startswith("paper:") for s in labels)  # off-scale: no line
        assert ax.get_xlabel() == "peak overshoot of the roll [% of the roll step]"
        plt.close(fig)
    fig = plots.plot_overshoot_histogram(runs)
    assert any("6 failed runs, not drawn (diverged: 6)" in s for s in _legend(fig.axes[0]))
    plt.close(fig)
    few = _small_runs(n=400)  # 6 failures above order 2 of 400: the bound with them is +∞
    for plot in (plots.plot_overshoot_histogram, plots.plot_ecdf):
        fig = plot(few)
        assert any(s.startswith("99/90 bound, failed runs at +∞: +inf") and "too many" in s
                   for s in _legend(fig.axes[0])), plot.__name__
        plt.close(fig)
    near = _small_runs(failed_value=50.0).assign(overshoot_pct=lambda d: np.where(
        d["status"] == "ok", d["overshoot_pct"] * 100.0, 50.0))  # healthy up to ≈ 5 %
    fig = plots.plot_overshoot_histogram(near)
    assert {"paper: 1.75 %", "paper: 2.25 %"} <= set(_legend(fig.axes[0]))  # in range: lines
    plt.close(fig)


def test_roll_envelope_says_how_many_runs_and_keeps_failed_runs_off_the_scale(tmp_path):
    import matplotlib.pyplot as plt

    path = make_results(tmp_path / "few", 40, failures={"diverged": 2})
    res = results.load(path)
    fig = plots.plot_roll_envelope(res.histories, res.runs)
    n_first = res.histories.loc[res.histories["selection"] == "first", "sample_id"].nunique()
    top = _legend(fig.axes[0])
    assert n_first < plots.ENVELOPE_MIN_RUNS
    assert any(s.startswith(f"{n_first} saved runs, each drawn") for s in top), top
    assert not any("percentile" in s and "needs" not in s for s in top)
    failed = set(res.runs.loc[res.runs["status"] != "ok", "sample_id"])
    worst = set(res.histories.loc[res.histories["selection"] == "worst", "sample_id"])
    if failed & worst:  # the failed worst runs have their own panel and set no axis above
        assert len(fig.axes) == 3 and "own scale" in fig.axes[2].get_title()
        assert not any(f"#{sid} " in s for sid in failed for s in top)
    plt.close(fig)
    many = make_results(tmp_path / "many", 60, histories=False)
    runs = results.load(many).runs
    from support import write_histories

    write_histories(many, runs, first=plots.ENVELOPE_MIN_RUNS, worst=2)
    fig = plots.plot_roll_envelope(results.load(many).histories, runs)
    assert any(s.startswith(f"5–95 percentile of {plots.ENVELOPE_MIN_RUNS} saved runs")
               for s in _legend(fig.axes[0]))
    plt.close(fig)


def test_tolerance_table_only_where_a_bound_means_something():
    runs = pd.DataFrame({"sample_id": np.arange(50), "status": ["ok"] * 50,
                         "overshoot_pct": np.linspace(0.0, 1.0, 50),
                         "saturation_time_s": np.zeros(50),  # constant: nothing to bound
                         "min_alt_m": np.linspace(3e4, 3.1e4, 50)})  # bounded below
    shown, skipped = tables.tolerance_metrics(runs, ["overshoot_pct", "saturation_time_s",
                                                     "min_alt_m"])
    assert shown == ["overshoot_pct"]
    assert "same value in every healthy run (0)" in skipped["saturation_time_s"]
    assert "not an upper-bounded requirement" in skipped["min_alt_m"]
