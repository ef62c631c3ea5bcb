"""A baseline commit checked out beside this tree, for the benchmarks that time two trees side by
side (``time_to_answer``, ``default_path_cost``)."""

from __future__ import annotations

import contextlib
import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


@contextlib.contextmanager
def checked_out(commit: str, where: Path):
    """``commit`` checked out (detached) at ``where`` by ``git worktree add``; removed after."""
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", str(where), commit],
                   check=True, capture_output=True)
    try:
        yield where
    finally:
        subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(where)],
                       capture_output=True)
