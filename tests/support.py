"""Helpers shared by the tests of several packages (importable because pytest puts this folder
on ``sys.path`` for its ``conftest.py``).

- ``make_results`` / ``make_grid_store`` / ``write_part`` / ``write_histories``: synthetic
  results directories in the runner's format (runs/part-NNNNN.parquet, histories.parquet,
  manifest.json), written with pandas, for the analysis tests (``make_grid_store``: a grid
  campaign, one cell per combination of the axes' values);
- ``TINY`` / ``tiny`` / ``write_yaml`` / ``read_rows`` / ``assert_rows_equal`` / ``marv``: one
  tiny campaign (0.3 s of flight) and its comparisons, for the engine and study tests.
"""

from __future__ import annotations

import copy
import hashlib
import importlib.util
import math
import os
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pandas as pd
import yaml

from marv_jax.model.columns import METRIC_COLUMNS
from marv_jax.store import io

REPO = Path(__file__).resolve().parents[1]

INPUTS = ("aero.cy_alpha", "atmosphere.density_factor", "wind.azimuth_deg", "aero.mz_alpha")
HASH = "c0ffee00deadbeef"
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


def make_grid_store(path: Path, axes: dict[str, Sequence[float]], repeats: int, *,
                    fail: dict[int, int] | None = None, overshoot: dict[int, float] | None = None,
                    seed: int = 0, bounds: list | None = None, histories: bool = False) -> Path:
    """A synthetic grid campaign's results in the runner's format: one ``dist: grid`` axis per
    entry of ``axes`` (path → values) and ``aero.cy_alpha`` drawn, sample i in cell
    i mod n_cells (row-major, the last axis fastest), ``repeats`` runs a cell.

    ``fail``: cell → how many of its runs (its first repeats) are 'diverged' (finite metrics,
    overshoot 500 %); ``overshoot``: cell → a shift added to that cell's overshoot_pct."""
    path = Path(path)
    rng = np.random.default_rng(seed)
    shape = tuple(len(v) for v in axes.values())
    n_cells = math.prod(shape)
    n = repeats * n_cells
    ids = np.arange(n)
    cell = ids % n_cells
    at = np.unravel_index(cell, shape)
    cols = {p: np.asarray(v, dtype=float)[at[a]] for a, (p, v) in enumerate(axes.items())}
    inp = pd.DataFrame({"aero.cy_alpha": 1.94 * rng.uniform(0.7, 1.3, n),
                        "atmosphere.density_factor": rng.uniform(0.9, 1.1, n)})
    met = _metrics(inp, rng)
    for c, shift in (overshoot or {}).items():
        met.loc[cell == c, "overshoot_pct"] += shift
    status = np.array(["ok"] * n, dtype=object)
    for c, count in (fail or {}).items():
        hit = ids[cell == c][:count]
        status[hit] = "diverged"
        met.loc[hit, "overshoot_pct"] = 500.0
    runs = pd.concat([pd.DataFrame({"sample_id": ids.astype(np.int64),
                                    "status": status.astype(str)}),
                      pd.DataFrame(cols), inp, met], axis=1)
    for k, lo in enumerate(range(0, n, 100)):
        write_part(path, k, runs.iloc[lo:lo + 100])
    if histories:
        write_histories(path, runs)
    dispersions = [{"path": p, "dist": "grid", "values": list(map(float, v))}
                   for p, v in axes.items()]
    dispersions += [{"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
                    {"path": "atmosphere.density_factor", "dist": "relative", "pct": 10}]
    campaign = {"name": "synthetic_grid", "sampler": "grid", "samples": n,
                "dispersions": dispersions}
    if bounds is not None:
        campaign["bounds"] = bounds
    io.write_json(path / "manifest.json", {
        "campaign": campaign, "config_hash": HASH, "sampler": "grid", "samples": n,
        "dispersed": [*axes, "aero.cy_alpha", "atmosphere.density_factor"]})
    return path


TINY = {
    "name": "tiny",
    "seed": 11,
    "samples": 24,
    "chunk_size": 8,
    "initial": {"alt_m": 25000.0},
    "command": {"profile": "step", "final_deg": 3.0, "shaped": True, "shaping_omega": 15.0},
    "sim": {"duration_s": 0.5, "dt_s": 0.001, "save_every": 50},
    "dispersions": [
        {"path": "aero.cy_alpha", "dist": "relative", "pct": 30},
        {"group": "moments", "paths": ["aero.mz0", "aero.mz_alpha"], "dist": "relative",
         "pct": 20},
        {"path": "atmosphere.density_factor", "dist": "relative", "pct": 10, "shape": "normal"},
        {"path": "wind.scale", "dist": "uniform", "low": 0.0, "high": 1.0},
        {"path": "wind.azimuth_deg", "dist": "uniform", "low": 0.0, "high": 360.0},
        {"path": "vehicle.inertia_x_kgm2", "dist": "choice", "values": [150.0]},
    ],
    "outputs": {"histories": {"first": 2, "worst": 2, "metric": "overshoot_pct",
                              "save_every": 50}},
}


def tiny(**changes) -> dict:
    d = copy.deepcopy(TINY)
    d.update(changes)
    return d


def write_yaml(path: Path, data: dict) -> Path:
    path.write_text(yaml.safe_dump(data, sort_keys=False))
    return path


def read_rows(folder: Path) -> pd.DataFrame:
    df = pd.read_parquet(folder / "runs")
    return df.sort_values("sample_id").reset_index(drop=True)


def assert_rows_equal(a: pd.DataFrame, b: pd.DataFrame) -> None:
    """Bitwise equality of two row tables (NaN equal to NaN), whatever the string dtypes."""
    a, b = a.reset_index(drop=True), b.reset_index(drop=True)
    assert list(a.columns) == list(b.columns)
    assert a["status"].astype(str).tolist() == b["status"].astype(str).tolist()
    for col in a.columns:
        if col == "status":
            continue
        x, y = a[col].to_numpy(), b[col].to_numpy()
        assert x.dtype == y.dtype, col
        same = (x == y) | (np.isnan(x) & np.isnan(y)) if x.dtype.kind == "f" else x == y
        assert same.all(), f"{col} differs in rows {np.nonzero(~same)[0].tolist()}"


def marv(*args: str, env: dict | None = None, **kw) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "marv_jax.cli", *args], cwd=REPO,
                          capture_output=True, text=True, env=env, timeout=300, **kw)


def rk4_states(f, y0, dt: float, n: int):
    """Classical RK4 of ẏ = f(y) from ``y0``, ``n`` steps of ``dt`` (``lax.scan``, jittable):
    the (n + 1, …) states at the step boundaries, ``y0`` first. Written here, not taken from
    ``numerics.integrate``, so that the actuator tests check the servo against an integrator the
    engine does not share."""
    import jax
    import jax.numpy as jnp

    def step(y, _):
        k1 = f(y)
        k2 = f(y + 0.5 * dt * k1)
        k3 = f(y + 0.5 * dt * k2)
        k4 = f(y + dt * k3)
        y = y + dt / 6.0 * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        return y, y

    _, ys = jax.lax.scan(step, y0, None, length=n)
    return jnp.concatenate([y0[None], ys])


def load_tool(name: str):
    """The module ``tools/<name>.py`` (the repository's tools are scripts, not a package)."""
    root = Path(__file__).resolve().parents[1]
    spec = importlib.util.spec_from_file_location(name, root / "tools" / f"{name}.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def rows_digest(df: pd.DataFrame) -> str:
    """sha256 of a frame's columns (sorted by name): numbers as float64/int64 bytes, the rest as
    text (the pinned-rows tests' digest)."""
    h = hashlib.sha256()
    for col in sorted(df.columns):
        h.update(col.encode())
        v = df[col].to_numpy()
        if v.dtype.kind in "fiub":
            v = v.astype(np.float64 if v.dtype.kind == "f" else np.int64)
            h.update(np.ascontiguousarray(v).tobytes())
        else:
            h.update("\x00".join(map(str, v)).encode())
    return h.hexdigest()


def execute_notebook(nb, env: dict[str, str], cwd: Path, timeout_s: float) -> float:
    """Execute the notebook ``nb`` (nbformat, in place) with nbclient in the folder ``cwd``,
    the environment variables ``env`` set for its kernel (restored after) and its own inline
    backend (MPLBACKEND unset); returns the seconds it took."""
    import time

    from nbclient import NotebookClient

    saved = {k: os.environ.get(k) for k in (*env, "MPLBACKEND")}
    os.environ.update(env)
    os.environ.pop("MPLBACKEND", None)  # the kernel's own inline backend
    t0 = time.perf_counter()
    try:
        NotebookClient(nb, timeout=timeout_s, kernel_name="python3",
                       resources={"metadata": {"path": str(cwd)}}).execute()
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
    return time.perf_counter() - t0
