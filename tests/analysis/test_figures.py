"""Tests of the report's figures that mislead when read at a glance (issue 28, items 11 and 13):
the P(failure) map's colour scale, the histogram and ECDF of a grid campaign, the inputs
scatter's scale. Synthetic results folders only (``support.make_grid_store``,
``support.make_results``): the figures read the store and never run the engine."""

from __future__ import annotations

import matplotlib.pyplot as plt
import pytest
from support import make_grid_store

from marv_jax.analysis import markdown, plots, stats, tables
from marv_jax.store import results

AXES_9 = {"initial.wx_dps": [0.5, 1.5, 3.0], "initial.wy_dps": [0.0, 1.5, 3.0]}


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
