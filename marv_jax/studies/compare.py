"""Controller comparison (``marv compare``): one campaign, several roll autopilots, same samples.

A *variant* is a set of ``--set`` overrides applied after the user's own (so the variant wins):

* ``tlc``      controller.kind=tlc
* ``tlc_dob``  controller.kind=tlc_dob (TLC plus the disturbance observer)
* ``tlc_tvb``  controller.kind=tlc, controller.bandwidth=dynamic_pressure (time-varying bandwidth)
* ``pd``       controller.kind=pd (fixed gains designed at ``controller.pd_design_q_pa``)
* ``plugin:ENTRY``  controller.kind=plugin, controller.entry=ENTRY (your own law,
  docs/autopilot.md; its gains the law's defaults unless ``--set controller.gains.NAME=…``),
  into ``OUT/plugin-ENTRY/`` (the entry's ``:`` written ``-``)

The variants share every field the sampler reads (seed, samples, sampler, dispersions), so sample
i has the same dispersed inputs under every controller (``sampling``: a sample depends on (seed,
i) only); :func:`run_compare` checks it on the rows. Each variant is an ordinary campaign run
(``campaign.run_campaign``) into ``OUT/<variant>/`` (``marv report OUT/<variant>`` and ``marv
check`` work on it; re-running resumes), named ``<campaign>-<variant>``. ``tlc`` and ``tlc_dob``
keep the campaign's ``controller.bandwidth``; the resolved kind and bandwidth of each variant are
written in ``compare.md``.

``OUT/compare.md`` and ``OUT/compare.csv``: per metric and variant, the healthy-run count, the
failed runs by status, p50, p99, max and the one-sided 99/90 Wilks upper tolerance bound
(``stats.upper_tolerance_bound``: needs ≥ 230 healthy runs, 'n/a' below), with failed runs
(status other than 'ok', or a non-finite metric) kept apart as in ``marv report``;
``OUT/overshoot_hist.png`` overlays the healthy overshoot histograms, the failed runs counted in
the legend.
"""

from __future__ import annotations

import concurrent.futures as cf
import dataclasses
import os
import re
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd

from marv_jax.analysis import stats
from marv_jax.model.columns import Status
from marv_jax.scenario import config
from marv_jax.scenario.config import ConfigError
from marv_jax.store import io, layout
from marv_jax.store.results import failed_mask

VARIANTS: dict[str, tuple[str, ...]] = {
    "tlc": ("controller.kind=tlc",),
    "tlc_dob": ("controller.kind=tlc_dob",),
    "tlc_tvb": ("controller.kind=tlc", "controller.bandwidth=dynamic_pressure"),
    "pd": ("controller.kind=pd",),
}
DEFAULT_CONTROLLERS = tuple(VARIANTS)
METRICS = ("overshoot_pct", "settling_time_s", "peak_mass_offset_m", "saturation_time_s",
           "rate_limit_time_s")
TOLERANCE = (0.99, 0.90)
QUANTILES = (0.5, 0.99)
OVERSHOOT = "overshoot_pct"


PLUGIN_PREFIX = "plugin:"


def variant_overrides(name: str) -> tuple[str, ...]:
    """The ``--set`` overrides of a variant: a built-in's (:data:`VARIANTS`), or for
    ``plugin:ENTRY`` the plug-in's kind and entry."""
    if name.startswith(PLUGIN_PREFIX):
        return ("controller.kind=plugin", f"controller.entry={name[len(PLUGIN_PREFIX):]}")
    return VARIANTS[name]


def variant_dir(name: str) -> str:
    """The variant's results folder under OUT: its name, ``:`` and other characters a folder
    name should not hold written ``-`` (``plugin:pkg.mod:Name`` → ``plugin-pkg.mod-Name``)."""
    return re.sub(r"[^\w.\-]", "-", name)


def parse_controllers(text: str | Sequence[str]) -> list[str]:
    """``"tlc,pd"`` → ["tlc", "pd"] (and ``plugin:ENTRY`` names); ConfigError on an unknown,
    repeated or empty name."""
    names = [n.strip() for n in (text.split(",") if isinstance(text, str) else text)]
    names = [n for n in names if n]
    if not names:
        raise ConfigError("--controllers: no controller named (e.g. tlc,tlc_dob,tlc_tvb,pd)")
    unknown = [n for n in names if n not in VARIANTS
               and not (n.startswith(PLUGIN_PREFIX) and len(n) > len(PLUGIN_PREFIX))]
    if unknown:
        raise ConfigError(f"--controllers: unknown controller(s) {', '.join(map(repr, unknown))}"
                          f" (known: {', '.join(VARIANTS)}, and plugin:ENTRY for your own law)")
    dup = sorted({n for n in names if names.count(n) > 1})
    if dup:
        raise ConfigError(f"--controllers: {', '.join(dup)} named twice")
    return names


def variant_campaigns(path: str | Path, controllers: Sequence[str],
                      overrides: Sequence[str] = ()) -> dict:
    """Variant name → its validated campaign (the user's overrides, then the variant's)."""
    out = {}
    for v in parse_controllers(controllers):
        c = config.load_campaign(path, [*overrides, *variant_overrides(v)])
        out[v] = c.model_copy(update={"name": f"{c.name}-{variant_dir(v)}"})
    return out


@dataclasses.dataclass
class CompareResult:
    out_dir: Path
    campaign_name: str
    campaigns: dict  # variant → Campaign
    rows: dict  # variant → DataFrame sorted by sample_id
    timings: dict  # variant → campaign timings
    input_columns: list


def _read_rows(folder: Path) -> pd.DataFrame:
    rows = pd.read_parquet(folder / "runs")
    return rows.sort_values("sample_id").reset_index(drop=True)


def check_same_inputs(rows: dict, columns: Sequence[str]) -> None:
    """Every variant holds the same sample ids and bitwise the same input columns."""
    names = list(rows)
    ref = rows[names[0]]
    for v in names[1:]:
        r = rows[v]
        if not np.array_equal(r["sample_id"].to_numpy(), ref["sample_id"].to_numpy()):
            raise RuntimeError(f"compare: {v} and {names[0]} hold different sample ids")
        for col in columns:
            if not np.array_equal(r[col].to_numpy(), ref[col].to_numpy(), equal_nan=True):
                raise RuntimeError(f"compare: input column {col} differs between {v} and "
                                   f"{names[0]}")


def _complete(c, folder: Path) -> bool:
    """Whether ``folder`` already holds this campaign complete (a re-run has nothing to do)."""
    from marv_jax.store import layout

    try:
        m = io.read_json(folder / "manifest.json")
    except (OSError, ValueError):
        return False
    return m.get(layout.HASH_KEY) == layout.config_hash(c) and m.get("status") == "complete"


def precompile(camps: dict, devices: int | None = None) -> dict:
    """Compile the sweep kernel of every variant (each kind/bandwidth is a static switch, so a
    kernel of its own), in parallel threads: XLA compiles outside the GIL, so on n free cores up
    to n compiles overlap (the CPU time is the same; on busy cores nothing is gained). The
    kernels land in the runner's cache, where ``run_campaign`` finds them. Returns variant →
    compile seconds (overlapping wall times)."""
    from marv_jax.engine.kernel import select_devices
    from marv_jax.engine.problem import Problem
    if not camps:
        return {}
    devs = select_devices(devices)

    def one(c):
        return Problem(c).sweep_kernel(None, devs).compile_s

    workers = max(1, min(len(camps), os.cpu_count() or 1))
    with cf.ThreadPoolExecutor(max_workers=workers, thread_name_prefix="marv-compile") as ex:
        return dict(zip(camps, ex.map(one, camps.values()), strict=True))


def run_compare(path: str | Path, controllers: Sequence[str] | str = DEFAULT_CONTROLLERS, *,
                out: str | Path | None = None, overrides: Sequence[str] = (),
                samples: int | None = None, force: bool = False, quiet: bool = False,
                devices: int | None = None, histories: bool = False) -> CompareResult:
    """Run the campaign once per controller variant into ``out/<variant>/`` and write
    ``compare.md``, ``compare.csv`` and ``overshoot_hist.png`` into ``out``."""
    from marv_jax.engine import campaign
    names = parse_controllers(controllers)  # before anything runs
    overrides = list(overrides) + ([f"samples={samples}"] if samples is not None else [])
    camps = variant_campaigns(path, names, overrides)
    base = config.load_campaign(path, overrides)
    out = Path(out) if out is not None else Path("results") / f"{base.name}-compare"
    if problem := io.writable_dir_problem(out):
        raise ConfigError(f"{out}: output directory not writable: {problem}")
    for v, c in camps.items():  # refuse before running anything (run_campaign checks again)
        layout.preflight(c, out / variant_dir(v), force)
    compile_s = precompile({v: c for v, c in camps.items()
                            if force or not _complete(c, out / variant_dir(v))}, devices)
    rows, timings = {}, {}
    for v, c in camps.items():
        if not quiet:
            print(f"compare: {v} ({', '.join(variant_overrides(v))}) → {out / variant_dir(v)}",
                  flush=True)
        t0 = time.perf_counter()
        res = campaign.run_campaign(c, out / variant_dir(v), force=force, quiet=quiet,
                                    devices=devices, histories=histories)
        if res.interrupted:
            raise KeyboardInterrupt
        if not res.complete:
            raise RuntimeError(f"compare: {v}: campaign not complete ({res.status})")
        timings[v] = {**res.timings, "wall_s": round(time.perf_counter() - t0, 3)}
        if v in compile_s:
            timings[v]["compile_s"] = round(compile_s[v], 3)
        rows[v] = _read_rows(out / variant_dir(v))
    from marv_jax.engine.problem import Problem

    columns = Problem(base).columns
    check_same_inputs(rows, columns)
    result = CompareResult(out, base.name, camps, rows, timings, columns)
    write_compare(result, path)
    return result


# --- tables and the plot -------------------------------------------------------------------------

def _label(cov: float, conf: float) -> str:
    return f"{cov * 100:g}/{conf * 100:g}"


def comparison_table(rows: dict, metrics: Sequence[str] = METRICS,
                     tolerance: tuple[float, float] = TOLERANCE) -> pd.DataFrame:
    """One row per (metric, variant): runs, healthy runs, failed runs (and by status), p50, p99,
    max over the healthy runs, and the Wilks bound (value NaN, order 0 when too few runs)."""
    lab = _label(*tolerance)
    out = []
    for m in metrics:
        for v, r in rows.items():
            s = stats.summarize(r[m].to_numpy(dtype=float), r["status"].astype(str).to_numpy(),
                                quantiles=QUANTILES, bounds=(tuple(tolerance),))
            tb = s[f"ub_{lab}"]
            by = ", ".join(f"{k}: {n}" for k, n in sorted(s["failed_by_status"].items(),
                                                         key=lambda kv: (-kv[1], kv[0])))
            out.append({"metric": m, "controller": v, "runs": s["count"], "n_ok": s["n_ok"],
                        "failed": s["failed"], "failed_by_status": by or "none",
                        "p50": s["p50"], "p99": s["p99"], "max": s["max"],
                        f"ub_{lab}": tb.value, f"ub_{lab}_order": tb.order,
                        f"ub_{lab}_needed": tb.needed})
    return pd.DataFrame(out)


def status_table(rows: dict) -> pd.DataFrame:
    """Runs per status (rows) and variant (columns)."""
    counts = {v: r["status"].astype(str).value_counts() for v, r in rows.items()}
    statuses = sorted({s for c in counts.values() for s in c.index},
                      key=lambda s: (s != Status.OK, s))
    return pd.DataFrame({v: [int(c.get(s, 0)) for s in statuses] for v, c in counts.items()},
                        index=pd.Index(statuses, name="status"))


def plot_overlay(rows: dict, path, metric: str = OVERSHOOT):
    """Overlaid step histograms of the healthy runs of ``metric``, one per variant, on common
    bins; each legend entry counts the variant's healthy and failed runs."""
    from marv_jax.analysis import plots  # sets the headless backend

    plt = plots.plt
    healthy = {v: r[metric].to_numpy(dtype=float)[~failed_mask(r, metric)] for v, r in rows.items()}
    pooled = np.concatenate([x for x in healthy.values() if x.size] or [np.zeros(1)])
    n_max = max((x.size for x in healthy.values()), default=1)
    edges = np.histogram_bin_edges(pooled, bins=min(60, max(10, int(np.sqrt(n_max)) * 2)))
    fig, ax = plt.subplots(figsize=(8, 4.8))
    for i, (v, x) in enumerate(healthy.items()):
        nf = int(failed_mask(rows[v], metric).sum())
        label = f"{v}: {x.size} healthy, {nf} failed"
        if x.size:
            ax.hist(x, bins=edges, histtype="step", lw=1.8, color=f"C{i}", label=label)
        else:
            ax.plot([], [], color=f"C{i}", label=label)
    ax.set_xlabel(f"{metric} (healthy runs)")
    ax.set_ylabel("runs")
    n = {len(r) for r in rows.values()}
    ax.set_title(f"{metric} by controller: {'/'.join(map(str, sorted(n)))} runs each; failed runs "
                 "counted in the legend, not plotted", fontsize=10)
    ax.legend(loc="upper right", fontsize=8)
    ax.grid(alpha=0.3)
    return plots.finish_figure(fig, path)


def _cell(v) -> str:
    from marv_jax.analysis.markdown import format_number

    return format_number(v)


def write_compare(result: CompareResult, source: str | Path = "") -> Path:
    """``compare.md``, ``compare.csv`` (and ``status.csv``) and ``overshoot_hist.png``."""
    from marv_jax.analysis.markdown import md_table

    out = result.out_dir
    out.mkdir(parents=True, exist_ok=True)
    lab = _label(*TOLERANCE)
    table = comparison_table(result.rows)
    table.to_csv(out / "compare.csv", index=False)
    stab = status_table(result.rows)
    stab.to_csv(out / "status.csv")
    plot_overlay(result.rows, out / "overshoot_hist.png")
    variants = list(result.rows)
    n = len(next(iter(result.rows.values())))
    needed = stats.wilks_sample_size(*TOLERANCE)
    c0 = next(iter(result.campaigns.values()))
    md = [f"# Controller comparison: {result.campaign_name}", "",
          f"- campaign: `{source}`; {n} samples (seed {c0.seed}, sampler {c0.sampler}), the same "
          "sample ids and bitwise the same dispersed inputs for every controller (checked on "
          f"the {len(result.input_columns)} input columns)",
          "- each controller is an ordinary results directory `<out>/<controller>/` "
          "(`marv report`, `marv check` work on it)", ""]
    md += [md_table(["controller", "overrides", "kind", "bandwidth", "config hash",
                "samples run now", "compile [s]", "run [s]"],
               [(v, ", ".join(variant_overrides(v)), c.controller.kind, c.controller.bandwidth,
                 f"`{layout.config_hash(c)[:12]}`", result.timings[v].get("samples_run", 0),
                 result.timings[v].get("compile_s", 0.0), result.timings[v].get("run_s", 0.0))
                for v, c in result.campaigns.items()]),
           "", "'samples run now' is 0 where the folder already held the complete campaign (a "
           "re-run resumes). The compiles run in parallel threads, so their times overlap.", ""]
    md += ["## Run status", "", md_table(["status", *variants],
                                    [(s, *map(int, r)) for s, r in stab.iterrows()]), ""]
    md += ["## Metrics", "",
           "p50, p99 and max are over the **healthy runs** of each metric (status 'ok' and a "
           "finite value); failed runs are counted apart, by status. The 99/90 bound is the "
           f"one-sided Wilks upper tolerance bound of the healthy runs (needs ≥ {needed} "
           "healthy runs: 'n/a' below; the order r of the order statistic used is given).", ""]
    for m in METRICS:
        sub = table[table.metric == m].set_index("controller")
        ub = [(_cell(sub.loc[v, f"ub_{lab}"]) + f" (r = {int(sub.loc[v, f'ub_{lab}_order'])})")
              if sub.loc[v, f"ub_{lab}_order"] > 0 else f"n/a (n_ok < {needed})"
              for v in variants]
        md += [f"### {m}", "",
               md_table(["", *variants],
                   [("n ok", *[int(sub.loc[v, "n_ok"]) for v in variants]),
                    ("failed", *[int(sub.loc[v, "failed"]) for v in variants]),
                    ("failed by status", *[sub.loc[v, "failed_by_status"] for v in variants]),
                    ("p50", *[sub.loc[v, "p50"] for v in variants]),
                    ("p99", *[sub.loc[v, "p99"] for v in variants]),
                    ("max", *[sub.loc[v, "max"] for v in variants]),
                    (f"{lab} bound", *ub)]), ""]
    md += ["## Overshoot histograms", "", "![overshoot by controller](overshoot_hist.png)", ""]
    path = out / "compare.md"
    io.write_text(path, "\n".join(md))
    return path


__all__ = ["VARIANTS", "DEFAULT_CONTROLLERS", "METRICS", "PLUGIN_PREFIX", "variant_overrides",
           "variant_dir", "parse_controllers",
           "variant_campaigns", "run_compare", "comparison_table", "status_table",
           "plot_overlay", "write_compare", "check_same_inputs", "CompareResult"]
