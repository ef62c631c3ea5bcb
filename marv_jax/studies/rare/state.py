"""A subset simulation's saved levels (resumable runs): ``level-NN.npz`` (the samples), ``.json``
(the level's runs, spread and time, under a fingerprint of the settings) and ``.parquet`` (its
rows) in a state folder; a level saved under other settings is not loaded.
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd

from marv_jax.studies.rare.levels import Level

STATE_FORMAT = "marv_jax.rare/1"  # a file format name: it stays as first written


def settings_hash(settings: dict) -> str:
    """The fingerprint a level is saved under: 16 hex digits of the settings' sorted JSON."""
    return hashlib.sha256(json.dumps(settings, sort_keys=True).encode()).hexdigest()[:16]


def save_level(state_dir: Path, lev: Level, fingerprint: str) -> None:
    from marv_jax.store import io

    state_dir.mkdir(parents=True, exist_ok=True)
    tmp = state_dir / f".level-{lev.index:02d}.npz.tmp"
    with open(tmp, "wb") as fh:
        np.savez(fh, u=lev.u, y=lev.y, noise=lev.noise, chain=lev.chain, step=lev.step,
                 accepted=lev.accepted, conditioned_on=np.float64(lev.conditioned_on))
    tmp.replace(state_dir / f"level-{lev.index:02d}.npz")
    if lev.rows is not None:
        io.write_parquet(state_dir / f"level-{lev.index:02d}.parquet", lev.rows)
    io.write_json(state_dir / f"level-{lev.index:02d}.json",
                  {"format": STATE_FORMAT, "fingerprint": fingerprint, "index": lev.index,
                   "conditioned_on": str(lev.conditioned_on), "runs": lev.runs,
                   "proposal_std": lev.proposal_std, "seconds": lev.seconds})


def load_level(state_dir: Path, index: int, fingerprint: str) -> Level | None:
    meta_p = state_dir / f"level-{index:02d}.json"
    data_p = state_dir / f"level-{index:02d}.npz"
    if not (meta_p.exists() and data_p.exists()):
        return None
    try:
        meta = json.loads(meta_p.read_text())
        if meta.get("fingerprint") != fingerprint:
            return None
        with np.load(data_p) as z:
            arrays = {k: z[k] for k in ("u", "y", "noise", "chain", "step", "accepted")}
            b = float(z["conditioned_on"])
        rows_p = state_dir / f"level-{index:02d}.parquet"
        rows = pd.read_parquet(rows_p) if rows_p.exists() else None
    except (OSError, ValueError, KeyError):
        return None
    return Level(index, b, rows=rows, runs=int(meta["runs"]),
                 proposal_std=float(meta["proposal_std"]), seconds=float(meta["seconds"]),
                 **arrays)
