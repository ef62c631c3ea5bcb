"""Aerodynamic table files (docs/model.md §4a): read and checked (CSV or Parquet), their content
hash, the YAML key ``aero.table`` that names one, and the writer of the format.

The format is long: one row per grid point, the columns ``mach``, ``alpha_deg``, ``beta_deg``
and one per coefficient of ``types.TABLE_COEFFICIENTS`` (``TABLE_OPTIONAL`` may be left out:
0). The rows run over the grid in order — Mach slowest, then α, β fastest — each axis strictly
increasing with at least 2 points, every value finite. A file that breaks a rule is a
ValueError naming the file and, where it applies, the row (1-based, the header not counted;
a CSV's line is the row + 1) and the column; the schema turns it into a ConfigError at the key.

JAX-free (numpy and pandas); the arrays in SI (α, β in rad) go to ``params``.
"""

from __future__ import annotations

import functools
import hashlib
import math
import os
from pathlib import Path

import numpy as np
import pydantic
from pydantic import BaseModel, ConfigDict, Field

from marv_jax.model.types import TABLE_COEFFICIENTS, TABLE_OPTIONAL

AXES = ("mach", "alpha_deg", "beta_deg")
MIN_POINTS = 2
SUFFIXES = (".csv", ".parquet", ".pq")


def file_sha256(path: str | Path) -> str:
    """sha256 (hex) of a file's bytes."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _frame(path: Path):
    import pandas as pd

    suffix = path.suffix.lower()
    if suffix not in SUFFIXES:
        raise ValueError(f"{path}: not a table file (want one of {', '.join(SUFFIXES)})")
    if not path.is_file():
        raise ValueError(f"{path}: no such table file")
    try:
        if suffix == ".csv":
            return pd.read_csv(path, skipinitialspace=True)
        return pd.read_parquet(path)
    except Exception as err:  # noqa: BLE001 — any reader's failure is the file's
        raise ValueError(f"{path}: cannot be read as a table ({type(err).__name__}: "
                         f"{str(err).splitlines()[0] if str(err) else ''})") from None


def _where(path: Path, row: int, column: str) -> str:
    line = f", line {row + 1}" if path.suffix.lower() == ".csv" else ""
    return f"{path}: row {row}{line}, column '{column}'"


def _numeric(path: Path, frame, column: str) -> np.ndarray:
    import pandas as pd

    values = pd.to_numeric(frame[column], errors="coerce").to_numpy(dtype=float)
    bad = np.flatnonzero(~np.isfinite(values))
    if bad.size:
        raw = frame[column].iloc[bad[0]]
        raise ValueError(f"{_where(path, int(bad[0]) + 1, column)}: {raw!r} is not a finite "
                         "number")
    return values


def _check_grid(path: Path, cols: dict[str, np.ndarray]) -> tuple[np.ndarray, ...]:
    """The three axes of a long table whose rows run over the grid in order (Mach slowest, β
    fastest): each row's (mach, alpha_deg, beta_deg) strictly after the previous row's in that
    order (so no point twice and every axis increasing), ≥ 2 distinct values on each axis, and
    as many rows as the axes' product (so every point present)."""
    grid = np.stack([cols[name] for name in AXES], axis=1)  # (n_rows, 3)
    step = np.diff(grid, axis=0)
    moved = step != 0
    first = moved.argmax(axis=1)  # the first column that changes from one row to the next
    back = np.flatnonzero(~moved.any(axis=1) | (step[np.arange(step.shape[0]), first] < 0))
    if back.size:  # ... must increase
        r = int(back[0])
        k = int(first[r]) if moved[r].any() else len(AXES) - 1
        raise ValueError(
            f"{_where(path, r + 2, AXES[k])}: ({', '.join(f'{v:g}' for v in grid[r + 1])})"
            f" after ({', '.join(f'{v:g}' for v in grid[r])}) in row {r + 1}: the rows must "
            f"run over the grid in order ({', '.join(AXES)} from slowest to fastest), "
            "each axis strictly increasing and each point once")
    axes = tuple(np.unique(cols[name]) for name in AXES)
    for axis, name in zip(axes, AXES, strict=True):
        if axis.size < MIN_POINTS:
            raise ValueError(f"{path}: column '{name}' has {axis.size} grid point(s); the grid "
                             f"needs at least {MIN_POINTS} on each axis")
    sizes = [a.size for a in axes]
    if int(np.prod(sizes)) != grid.shape[0]:
        listed = "; ".join(f"{name}: {', '.join(f'{v:g}' for v in a)}"
                           for name, a in zip(AXES, axes, strict=True))
        raise ValueError(f"{path}: {grid.shape[0]} rows are not a full grid of its axes' "
                         f"{sizes[0]} × {sizes[1]} × {sizes[2]} values ({listed}): a point is "
                         "missing")
    return axes


@functools.lru_cache(maxsize=16)
def _read(path_text: str, mtime_ns: int, size: int):
    path = Path(path_text)
    frame = _frame(path)
    frame.columns = [str(c).strip() for c in frame.columns]
    missing = [c for c in (*AXES, *TABLE_COEFFICIENTS)
               if c not in frame.columns and c not in TABLE_OPTIONAL]
    if missing:
        raise ValueError(f"{path}: missing column(s) {', '.join(repr(c) for c in missing)} "
                         f"(a table has {', '.join(AXES)} and {', '.join(TABLE_COEFFICIENTS)}; "
                         f"{', '.join(TABLE_OPTIONAL)} may be left out)")
    known = set(AXES) | set(TABLE_COEFFICIENTS)
    unknown = [c for c in frame.columns if c not in known]
    if unknown:
        raise ValueError(f"{path}: unknown column(s) {', '.join(repr(c) for c in unknown)}")
    if len(frame) == 0:
        raise ValueError(f"{path}: no rows")
    cols = {c: _numeric(path, frame, c) for c in frame.columns}
    axes = _check_grid(path, cols)
    shape = tuple(a.size for a in axes)
    values = np.stack([cols[c].reshape(shape) if c in cols else np.zeros(shape)
                       for c in TABLE_COEFFICIENTS])
    for a in (*axes, values):
        a.setflags(write=False)
    return axes, values


def read_table(path: str | Path) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray], np.ndarray]:
    """A table file → ((mach (n_M,), alpha_deg (n_α,), beta_deg (n_β,)), values (n_c, n_M, n_α,
    n_β)), checked (module docstring); ValueError naming the file, row and column otherwise.
    Read once per file version (path, modification time and size)."""
    p = Path(path).resolve()
    try:
        st = os.stat(p)
    except OSError:
        raise ValueError(f"{path}: no such table file") from None
    return _read(str(p), st.st_mtime_ns, st.st_size)


def write_table(path: str | Path, mach, alpha_deg, beta_deg,
                columns: dict[str, np.ndarray]) -> Path:
    """Write a table in the format of :func:`read_table` (CSV or Parquet by the suffix):
    ``columns`` maps each name of ``TABLE_COEFFICIENTS`` to its (n_M, n_α, n_β) values."""
    import pandas as pd

    path = Path(path)
    grid = np.meshgrid(np.asarray(mach, float), np.asarray(alpha_deg, float),
                       np.asarray(beta_deg, float), indexing="ij")
    data = {name: g.ravel() for name, g in zip(AXES, grid, strict=True)}
    data |= {name: np.asarray(columns[name], float).reshape(grid[0].shape).ravel()
             for name in TABLE_COEFFICIENTS}
    frame = pd.DataFrame(data)
    if path.suffix.lower() == ".csv":
        frame.to_csv(path, index=False, float_format="%.17g")
    else:
        frame.to_parquet(path, index=False)
    return path


class TableFile(BaseModel):
    """``aero.table``: the table file of ``aero.model: table`` (docs/model.md §4a) — a path
    (relative to the YAML file that names it), or the mapping {file, sha256} a resolved
    campaign writes. On validation the file is read and checked, and ``sha256`` set to its
    content's hash; a given ``sha256`` that the file no longer has is refused (the table changed
    since the run that recorded it)."""

    model_config = ConfigDict(extra="forbid")
    file: str = Field(description=(
        "the table of `aero.model: table` (CSV or Parquet, docs/model.md §4a), relative to the "
        "YAML file; `aero.table: PATH` is short for `{file: PATH}`"))
    sha256: str | None = Field(None, description=(
        "its content's sha256: set on load, and refused when the file no longer has it"))

    @pydantic.model_validator(mode="before")
    @classmethod
    def _from_path(cls, data):
        return {"file": data} if isinstance(data, str) else data

    @pydantic.model_validator(mode="after")
    def _read(self):
        read_table(self.file)
        digest = file_sha256(self.file)
        if self.sha256 is not None and self.sha256 != digest:
            raise ValueError(f"{self.file}: its content (sha256 {digest[:12]}) is not the one "
                             f"recorded (sha256 {self.sha256[:12]}): the table changed on disk")
        self.sha256 = digest
        return self


def resolve_table_path(data: dict, base: Path) -> dict:
    """``data`` (a raw scenario or campaign mapping) with a relative ``aero.table`` path made
    absolute against ``base`` (the directory of the YAML file that names it)."""
    aero = data.get("aero") if isinstance(data, dict) else None
    if not isinstance(aero, dict) or "table" not in aero:
        return data
    table = aero["table"]
    key = None
    if isinstance(table, str):
        key, text = None, table
    elif isinstance(table, dict) and isinstance(table.get("file"), str):
        key, text = "file", table["file"]
    else:
        return data
    if os.path.isabs(os.path.expanduser(text)):
        return data
    absolute = str((base / text).resolve())
    aero = dict(aero)
    aero["table"] = absolute if key is None else {**table, "file": absolute}
    return {**data, "aero": aero}


def deg_to_rad(axis: np.ndarray) -> np.ndarray:
    """An angle axis in YAML's degrees → SI radians."""
    return np.asarray(axis, float) * (math.pi / 180.0)
