"""Files: YAML, JSON and Parquet writing (atomic), and host-side conversion of histories.

Only this module, ``config`` and ``cli`` touch the file system.
"""

from __future__ import annotations

import json
import os
import tempfile
from pathlib import Path
from typing import Any

import numpy as np
import pandas as pd
import pyarrow as pa
import pyarrow.parquet as pq
import yaml

_DEG = 180.0 / np.pi
# The process umask, read once at import (os.umask can only be read by setting it, which is not
# safe once the writer thread runs): atomic writes give their files 0o666 & ~umask, as open()
# would, instead of mkstemp's 0o600.
_UMASK = os.umask(0)
os.umask(_UMASK)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` via a temporary file in the same folder and a rename."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_UMASK)
        with os.fdopen(fd, "wb") as fh:
            fh.write(data)
            fh.flush()
            os.fsync(fh.fileno())
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise


def write_text(path: str | Path, text: str) -> None:
    atomic_write_bytes(path, text.encode())


def write_yaml(path: str | Path, data: dict) -> None:
    write_text(path, yaml.safe_dump(data, sort_keys=False))


def _jsonable(obj: Any) -> Any:
    if isinstance(obj, dict):
        return {str(k): _jsonable(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_jsonable(v) for v in obj]
    if isinstance(obj, np.generic | np.ndarray):
        return _jsonable(obj.tolist())
    if isinstance(obj, float) and not np.isfinite(obj):
        return None
    return obj


def write_json(path: str | Path, data: Any) -> None:
    write_text(path, json.dumps(_jsonable(data), indent=2, sort_keys=False) + "\n")


def read_json(path: str | Path) -> Any:
    return json.loads(Path(path).read_text())


def write_parquet(path: str | Path, df: pd.DataFrame, metadata: dict[str, str] | None = None):
    """Write ``df`` atomically; ``metadata`` goes into the schema's key-value metadata."""
    table = pa.Table.from_pandas(df, preserve_index=False)
    if metadata:
        meta = dict(table.schema.metadata or {})
        meta.update({k.encode(): v.encode() for k, v in metadata.items()})
        table = table.replace_schema_metadata(meta)
    sink = pa.BufferOutputStream()
    pq.write_table(table, sink)
    atomic_write_bytes(path, sink.getvalue().to_pybytes())


def parquet_metadata(path: str | Path) -> dict[str, str]:
    meta = pq.read_schema(path).metadata or {}
    return {k.decode(): v.decode() for k, v in meta.items() if not k.startswith(b"pandas")}


def trajectory_frame(history: tuple, t_s: np.ndarray) -> pd.DataFrame:
    """History ``(State, signals)`` (stacked over samples) → the trajectory table (degrees out)."""
    x, sig = history
    pos, vel = np.asarray(x.pos_g_m), np.asarray(x.vel_g_mps)
    eul, om = np.asarray(x.euler_rad), np.asarray(x.omega_radps)
    mp, mv = np.asarray(x.mass_pos_m), np.asarray(x.mass_vel_mps)
    return pd.DataFrame({
        "t_s": t_s,
        "x_m": pos[:, 0], "y_m": pos[:, 1], "z_m": pos[:, 2],
        "vx_mps": vel[:, 0], "vy_mps": vel[:, 1], "vz_mps": vel[:, 2],
        "pitch_deg": eul[:, 0] * _DEG, "yaw_deg": eul[:, 1] * _DEG, "roll_deg": eul[:, 2] * _DEG,
        "wx_radps": om[:, 0], "wy_radps": om[:, 1], "wz_radps": om[:, 2],
        "mass_y_m": mp[:, 0], "mass_z_m": np.asarray(sig["mass_z_m"]),
        "mass_vy_mps": mv[:, 0], "mass_vz_mps": np.asarray(sig["mass_vz_mps"]),
        "alt_m": np.asarray(sig["alt_m"]), "speed_mps": np.asarray(sig["speed_mps"]),
        "mach": np.asarray(sig["mach"]), "alpha_deg": np.asarray(sig["alpha_rad"]) * _DEG,
        "beta_deg": np.asarray(sig["beta_rad"]) * _DEG, "q_pa": np.asarray(sig["q_pa"]),
        "roll_cmd_deg": np.asarray(sig["roll_cmd_rad"]) * _DEG,
        "roll_ref_deg": np.asarray(sig["roll_ref_rad"]) * _DEG,
        "mass_cmd_z_m": np.asarray(sig["mass_cmd_z_m"]),
        # the Euler roll rate and the reference's rate (docs/model.md §7c: the loop closure)
        "roll_rate_dps": np.asarray(sig["roll_rate_radps"]) * _DEG,
        **({"ref_rate_dps": np.asarray(sig["ref_rate_radps"]) * _DEG} if "ref_rate_radps" in sig
           else {}),
        **{name: np.asarray(sig[name]) for name in ("wind_x_mps", "wind_y_mps", "wind_z_mps",
                                                     "turb_u_mps", "turb_v_mps", "turb_w_mps")},
    })


# --- campaign output folders -----------------------------------------------------------

def writable_dir_problem(path: str | Path) -> str | None:
    """Why ``path`` cannot serve as an output folder (None if it can). Nothing is created: the
    folder or its nearest existing ancestor must be a directory this process may write to."""
    probe = Path(path).absolute()
    while not probe.exists() and probe.parent != probe:
        probe = probe.parent
    if not probe.is_dir():
        return f"'{probe}' is not a directory"
    if not os.access(probe, os.W_OK | os.X_OK):
        return f"'{probe}' is not writable"
    return None


def part_path(runs_dir: str | Path, index: int) -> Path:
    """``runs/part-NNNNN.parquet`` of chunk ``index``."""
    return Path(runs_dir) / f"part-{index:05d}.parquet"


def list_parts(runs_dir: str | Path) -> dict[int, Path]:
    """Chunk index → part file, for the ``part-NNNNN.parquet`` files in ``runs_dir``."""
    out: dict[int, Path] = {}
    folder = Path(runs_dir)
    if not folder.is_dir():
        return out
    for p in folder.iterdir():
        name = p.name
        if name.startswith("part-") and name.endswith(".parquet") and name[5:-8].isdigit():
            out[int(name[5:-8])] = p
    return dict(sorted(out.items()))


def remove_temp_files(folder: str | Path) -> int:
    """Delete the ``.NAME.*.tmp`` leftovers of interrupted atomic writes; returns how many."""
    folder = Path(folder)
    n = 0
    if folder.is_dir():
        for p in folder.iterdir():
            if p.name.startswith(".") and p.name.endswith(".tmp") and p.is_file():
                p.unlink(missing_ok=True)
                n += 1
    return n


def remove_paths(*paths: str | Path) -> None:
    """Delete files and folders (recursively) that exist."""
    import shutil

    for p in map(Path, paths):
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def copy_file(src: str | Path, dst: str | Path) -> None:
    """Copy ``src`` to ``dst`` atomically."""
    atomic_write_bytes(dst, Path(src).read_bytes())


def read_parquet_columns(path: str | Path, columns: list[str] | None = None) -> pd.DataFrame:
    """Some columns of a Parquet file (or folder of files) as a DataFrame."""
    return pq.read_table(path, columns=columns).to_pandas()
