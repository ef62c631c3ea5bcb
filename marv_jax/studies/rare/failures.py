"""The most probable failure points as a runnable scenario (``failures.yaml``, the ``cases:``
form), and their re-run: each listed point reproduces its event from the file alone.
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd

from marv_jax.store.results import failed_mask
from marv_jax.studies.rare.campaign import CampaignProblem


def most_probable(rows: pd.DataFrame, u: np.ndarray, failed: np.ndarray, k: int):
    """Indices of the k failed points of highest standard-normal density (smallest |u|),
    distinct (noise seed, u)."""
    idx = np.flatnonzero(failed)
    if not len(idx):
        return []
    r2 = np.sum(u[idx] ** 2, axis=1)
    order = idx[np.argsort(r2, kind="stable")]
    seen, out = set(), []
    for i in order:
        key = (repr(rows["noise_seed"].iloc[i]), tuple(np.round(u[i], 12)))
        if key in seen:
            continue
        seen.add(key)
        out.append(int(i))
        if len(out) == k:
            break
    return out


def cases_file(c, problem: CampaignProblem, rows: pd.DataFrame, picks: list[int],
               u: np.ndarray) -> dict:
    """A scenario file (``cases:`` form) of the campaign's scenario with one case per pick:
    every dispersed path's value, ``seed`` = the point's noise seed (its turbulence and sensor
    noise; all its air without the air's coordinates; with noise blocks ``noise_seeds``, one
    per block, with ``noise_block_starts_s``, and ``seed`` its first) and, with them,
    ``air_normals``: the point's ε of the layered profiles (``config.AirNormalsConfig``, exact:
    floats round-trip through the YAML)."""
    from marv_jax.scenario import config

    base = {k: v for k, v in config.resolved_dict(c).items()
            if k in config.Scenario.model_fields}
    base["name"] = f"{c.name}_rare_failures"
    cases = []
    for rank, i in enumerate(picks):
        sets: dict[str, Any] = {p: float(rows[p].iloc[i]) for p in problem.plant.paths}
        if problem.plant.random:
            seeds = rows["noise_seed"].iloc[i]
            if np.ndim(seeds):  # noise blocks: a seed per block (docs/model.md §3d)
                sets["seed"] = int(seeds[0])
                sets["noise_seeds"] = [int(s) for s in seeds]
                sets["noise_block_starts_s"] = [k * c.sim.dt_s
                                                for k in problem.noise_block_starts]
            else:
                sets["seed"] = int(seeds)
        if problem.air:
            w, dn = problem.air_normals(u[i][None])
            sets["air_normals"] = {"wind_speed": w[0, :, 0].tolist(),
                                   "wind_direction": w[0, :, 1].tolist(),
                                   "density": dn[0].tolist()}
        cases.append({"name": f"failure_{rank}",
                      "description": f"|u| = {float(np.linalg.norm(u[i])):.4f}, status "
                                     f"{rows['status'].iloc[i]}, {problem.metric} = "
                                     f"{float(rows[problem.metric].iloc[i]):.6g}",
                      "set": sets})
    base["cases"] = cases
    return base


def verify_cases(path: Path, metric: str, threshold: float, expected: list[float]) -> list[dict]:
    """Run a written cases file (``cases.run_cases``: one unbatched run per case) → per case its
    status, its level value (metric, +∞ when failed) against the expected, and whether the
    event (level value > ``threshold``) is reproduced."""
    from marv_jax.studies import cases as cases_mod

    df, _ = cases_mod.run_cases(path)
    failed = failed_mask(df, metric)
    out = []
    for (_, r), e, bad in zip(df.iterrows(), expected, failed, strict=True):
        lv = math.inf if bad else float(r[metric])
        out.append({"case": str(r["case"]), "status": str(r["status"]), "level_value": lv,
                    "expected_level_value": float(e), "reproduced": bool(lv > threshold)})
    return out
