"""``rare.md`` from a ``rare.json`` summary, and the summary made JSON-able."""

from __future__ import annotations

import math

import numpy as np

from marv_jax.studies.rare.limit_state import FAIL_ONLY_THRESHOLD
from marv_jax.studies.rare.subset import COVERAGE_TEXT


def jsonable(x):
    """``x`` with numpy scalars as Python ones and non-finite floats as text ("inf", "nan"),
    keys as strings: what ``rare.json`` holds."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, float)):
        v = float(x)
        return v if math.isfinite(v) else str(v)
    if isinstance(x, (np.integer,)):
        return int(x)
    if isinstance(x, np.bool_):
        return bool(x)
    return x


def markdown(s: dict) -> str:
    """``rare.md`` from a ``rare.json`` summary."""
    lines = [f"# Rare event: {s.get('campaign', '')}", "",
             f"Event: {s.get('event')}; level metric `{s.get('level_metric')}`; method "
             f"**{s['method']}**; noise: {s.get('noise')}.", ""]
    if s.get("declined"):
        lines += [f"**Declined**: {s['reason']}.", ""]
    else:
        lo, hi = s["interval_95"]
        lines += ["| p̂ | CoV | 95 % interval | model runs |", "|---|---|---|---|",
                  f"| {s['p']:.4g} | {s['cov']:.3g} | [{lo:.3g}, {hi:.3g}] | {s['runs']} |", ""]
        if s.get("cov_au_beck") is not None:
            al, ah = s["interval_95_au_beck"]
            lines += ["Au & Beck's CoV (levels taken as independent): "
                      f"{float(s['cov_au_beck']):.3g}, interval [{float(al):.3g}, "
                      f"{float(ah):.3g}] (it under-covers); their "
                      f"bound for fully correlated levels Σ δ_i = {float(s['cov_upper']):.3g} "
                      "(a bound on the CoV, not a 95 % interval).", ""]
    if s.get("levels"):
        lines += ["| level | threshold b_i | p_i | chains | roots | acceptance | γ_i | δ_i "
                  "| runs |",
                  "|---|---|---|---|---|---|---|---|---|"]
        for lv in s["levels"]:
            b = ("failure" if float(lv["threshold"]) >= FAIL_ONLY_THRESHOLD
                 else f"{float(lv['threshold']):.6g}")
            lines.append(f"| {lv['level']} | {b} | {lv['p_conditional']:.4g} "
                         f"| {lv['chains']} | {lv.get('roots', '–')} "
                         f"| {float(lv['acceptance_rate']):.3f} "
                         f"| {float(lv['gamma']):.2f} | {float(lv['cov']):.3f} | {lv['runs']} |")
        how = ("the jackknife over the level-0 ancestors (roots) of the levels' samples"
               if s.get("cov_method", "jackknife") == "jackknife" else
               "the cluster sandwich estimate over the level-0 ancestors (the jackknife is "
               "undefined here: an under-estimate)")
        lines += ["", f"CoV: {how} (`genealogy_variance`): it counts the chains' dependence "
                  "within a level and the covariance between levels; the interval is "
                  "p̂·exp(±1.96 σ), σ² its variance of ln p̂. Measured coverage of the stated "
                  f"95 % interval on exact problems: {COVERAGE_TEXT}. \"roots\": the level-0 "
                  "samples with a descendant in the level; δ_i: Au & Beck's per-level CoV.",
                  ""]
    if s.get("ess") is not None:
        lines += [f"Importance sampling: {s['failures']} failed points, Kish ESS of their "
                  f"weights {s['ess']:.1f} (of all weights {s['ess_all']:.1f}).", ""]
    if s.get("note"):
        lines += [f"Note: {s['note']}.", ""]
    if s.get("cases_file"):
        lines += [f"Most probable failure points: `{s['cases_file']}` (run it with "
                  "`marv simulate FILE --out DIR`)."]
        for cc in s.get("cases_check", []):
            lines.append(f"- {cc['case']}: re-run status {cc['status']}, level value "
                         f"{float(cc['level_value']):.6g} (in the estimate: "
                         f"{float(cc['expected_level_value']):.6g}): event "
                         f"{'reproduced' if cc['reproduced'] else 'NOT reproduced'}")
    return "\n".join(lines) + "\n"
