"""Tests of the report's figures that mislead when read at a glance:
the P(failure) map's colour scale, the histogram and ECDF of a grid campaign, the inputs
scatter's scale. Synthetic results folders only (``support.make_grid_store``,
``support.make_results``): the figures read the store and never run the engine."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pytest
from support import INPUTS, make_grid_store, make_results

from marv_jax.analysis import markdown, plots, report, stats, tables
from marv_jax.store import results

_PAD = 0.1  # of the healthy runs' range: more than the 6 % margin the scatter adds either side

AXES_9 = {"initial.wx_dps": [0.5, 1.5, 3.0], "initial.wy_dps": [0.0, 1.5, 3.0]}
AXES_72 = {**AXES_9, "initial.wz_dps": [0.0, 3.0], "aero.mz0": [0.0047649, 0.0088491],
           "actuator.rate_max_mps": [1.0, 2.0]}


@pytest.fixture(autouse=True)
def _close_figures():
    yield
    plt.close("all")


def _store(tmp_path, axes, repeats, **kw):
    path = make_grid_store(tmp_path, axes, repeats, **kw)
    res = results.load(path)
    return res, tables.grid_axes(res.manifest)


# --- item 11: the P(failure) map ------------------------------------------------------------------

def test_failure_map_has_a_fixed_0_to_100_pct_scale_and_cp_bounds_in_its_cells(tmp_path):
    # Fails if the colour scale stretches to the largest observed rate (one failure in 20 the
    # darkest red), or if a cell does not hold its failures/runs and its two Clopper–Pearson
    # bounds (stats.clopper_pearson, two-sided at the map's confidence).
    res, axes = _store(tmp_path / "r", AXES_9, 20, fail={4: 1})
    table = tables.map_table(res.runs, axes)
    fig = plots.plot_failure_map(table, axes, confidence=0.95)
    ax = fig.axes[0]
    (im,) = ax.images
    assert im.get_clim() == (0.0, 1.0)
    assert im.norm(0.05) == pytest.approx(0.05, abs=1e-12)  # 1/20 is a pale 5 %
    texts = {(round(t.get_position()[0]), round(t.get_position()[1])): t for t in ax.texts}
    assert len(texts) == 9
    for r in table.to_dict("records"):
        ix = AXES_9["initial.wx_dps"].index(r["initial.wx_dps"])
        iy = AXES_9["initial.wy_dps"].index(r["initial.wy_dps"])
        t = texts[(ix, iy)]
        lo, hi = stats.clopper_pearson(r["failures"], r["n"], 0.95, two_sided=True)
        assert t.get_text() == (f"{r['failures']}/{r['n']}\n"
                                f"{markdown.pct_text(lo).removesuffix(' %')}–"
                                f"{markdown.pct_text(hi)}")
        assert t.get_color() == "black"  # no cell is above 60 % of the scale
    assert texts[(1, 1)].get_text().startswith("1/20\n0.13–")  # CP 0.13–25 % for 1 of 20
    bar = fig.axes[1]
    fig.canvas.draw()
    ticks = [t.get_text() for t in bar.get_yticklabels() if t.get_text()]
    assert ticks[0] == "0%" and ticks[-1] == "100%", ticks


# --- item 11: histogram and ECDF of a grid campaign -----------------------------------------------

def test_grid_histogram_and_ecdf_are_drawn_per_cell_up_to_12_cells(tmp_path):
    # Fails if a grid campaign's histogram or ECDF pools its cells when there are few enough to
    # draw one by one, if a cell's panel or curve holds another cell's runs, or if a curve does
    # not end at 1 − failed/n of its own cell.
    res, axes = _store(tmp_path / "r", AXES_9, 8, fail={8: 3, 5: 1})
    cells = tables.grid_cells(res.runs, axes)
    assert len(cells) == 9 and cells.outside == 0 and (cells.counts() == 8).all()
    fig = plots.plot_overshoot_histogram(res.runs, cells=cells)
    panels = [ax for ax in fig.axes if ax.get_visible()]
    assert len(panels) == 9
    for i, ax in enumerate(panels):
        assert ax.get_title().startswith(cells.labels[i] + "\n")
        k = int(results.failed_mask(res.runs, "overshoot_pct")[cells.index == i].sum())
        assert f"8 runs, {k} failed" in ax.get_title()
        assert sum(p.get_height() for p in ax.patches) == 8 - k  # its own healthy runs
    assert panels[0].get_title().startswith("wx_dps 0.5, wy_dps 0\n")
    assert len({ax.get_xlim() for ax in panels}) == 1  # one shared x range
    assert panels[0].get_xlim()[1] < 10.0  # the failed runs' 500 % sets no axis
    fig = plots.plot_ecdf(res.runs, cells=cells)
    ax = fig.axes[0]
    curves = [ln for ln in ax.get_lines() if ln.get_label().split(":")[0] in cells.labels]
    assert len(curves) == 9
    for i, ln in enumerate(curves):
        k = int(results.failed_mask(res.runs, "overshoot_pct")[cells.index == i].sum())
        assert ln.get_label() == f"{cells.labels[i]}: {k}/8 failed"
        assert ln.get_ydata()[-1] == pytest.approx(1 - k / 8, abs=1e-12)


def test_grid_of_more_than_12_cells_pools_and_says_so_in_the_figure_and_summary(tmp_path):
    # Fails if a 72-cell grid's histogram or ECDF pools its cells without saying so in the
    # figure's title and in summary.md (with a pointer to the map), or if a 9-cell grid's
    # summary.md does not say its figures are per cell.
    res, axes = _store(tmp_path / "r72", AXES_72, 2, fail={7: 1})
    cells = tables.grid_cells(res.runs, axes)
    assert len(cells) == 72 and (cells.counts() == 2).all()
    for plot in (plots.plot_overshoot_histogram, plots.plot_ecdf):
        fig = plot(res.runs, cells=cells)
        assert len(fig.axes) == 1, plot.__name__
        assert "pooled over all 72 grid cells" in fig.axes[0].get_title()
        assert "see the map" in fig.axes[0].get_title()
    md = report.write_report(res.path).read_text()
    plots_section = md.split("## Plots", 1)[1]
    assert "**The histogram and the ECDF below pool all 72 cells of the grid**" in plots_section
    assert "Map section (`map_failure.png`" in plots_section
    small = make_grid_store(tmp_path / "r9", AXES_9, 4)
    md = report.write_report(small).read_text()
    assert "A grid campaign of 9 cells: the histogram has one panel per cell" in md
    mc = plots.plot_overshoot_histogram(results.load_runs(make_results(
        tmp_path / "mc", 60, histories=False)))
    assert "pooled" not in mc.axes[0].get_title()  # not a grid: no note


# --- item 13: the inputs scatter ------------------------------------------------------------------

def test_scatter_scales_the_healthy_runs_and_shows_p_failure_against_each_input(tmp_path):
    # Fails if the failed runs (a finite 500 %) set the scatter's y axis, or if the failures are
    # not shown as P(failure) against each input: binned, each bin's k/n and its two-sided
    # Clopper–Pearson interval (stats.clopper_pearson).
    over = np.r_[np.linspace(1.0, 2.0, 288), np.full(12, 500.0)]
    path = make_results(tmp_path / "r", 300, failures={"diverged": 12}, histories=False,
                        overshoot=over)
    runs = results.load_runs(path)
    bad = results.failed_mask(runs, "overshoot_pct")
    assert bad.sum() == 12 and np.isfinite(runs["overshoot_pct"]).all()
    fig = plots.plot_sensitivity_scatter(runs, list(INPUTS), k=3)
    healthy = runs.loc[~bad, "overshoot_pct"]
    span = healthy.max() - healthy.min()
    top = fig.axes[:3]
    for ax in top:
        lo, hi = ax.get_ylim()
        assert healthy.min() - _PAD * span <= lo <= healthy.min()
        assert healthy.max() <= hi <= healthy.max() + _PAD * span
    assert len(fig.axes) == 6  # a second row of three: P(failure)
    for ax in fig.axes[3:]:
        name = ax.get_xlabel()
        b = tables.binned_failures(runs, name, "overshoot_pct", 0.95)
        assert b["n"].sum() == 300 and b["failures"].sum() == 12
        assert len(b) == tables.FAILURE_BINS
        for r in b.itertuples():
            assert (r.cp_low, r.cp_high) == stats.clopper_pearson(r.failures, r.n, 0.95,
                                                                   two_sided=True)
        assert {t.get_text() for t in ax.texts} == {f"{r.failures}/{r.n}"
                                                    for r in b.itertuples()}
        assert ax.get_ylim()[0] == 0.0 and ax.get_ylim()[1] <= 1.0
    # no failed run: one row, and a grid axis is binned one bin per value
    clean = results.load_runs(make_results(tmp_path / "c", 100, histories=False))
    assert len(plots.plot_sensitivity_scatter(clean, list(INPUTS), k=2).axes) == 2
    res, _ = _store(tmp_path / "g", AXES_9, 5, fail={2: 5})
    b = tables.binned_failures(res.runs, "initial.wx_dps", "overshoot_pct")
    assert b["x_mid"].tolist() == AXES_9["initial.wx_dps"] and (b["n"] == 15).all()
    assert b["failures"].tolist() == [5, 0, 0]  # cell 2 is wx 0.5, wy 3
    assert b["cp_high"].iloc[0] == stats.clopper_pearson(5, 15, 0.95, two_sided=True)[1]
