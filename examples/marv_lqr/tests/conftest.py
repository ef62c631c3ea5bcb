"""The plug-in from its source folder when it is not installed (marv_jax's suite runs these)."""

import sys
from pathlib import Path

try:
    import marv_lqr  # noqa: F401
except ImportError:
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "src"))

import marv_jax  # noqa: E402, F401  (float64, as the engine runs)
