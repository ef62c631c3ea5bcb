"""How the report writes numbers and tables (summary.md): 4 significant digits, intervals,
probabilities in percent, Markdown tables. No statistics here."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np


def bound_label(cov: float, conf: float) -> str:
    return f"{cov * 100:g}/{conf * 100:g}"


def format_number(v: Any) -> str:
    """How summary.md writes a number: 4 significant digits, 'n/a' for NaN, '+inf'."""
    if v is None:
        return "n/a"
    if isinstance(v, (int, np.integer)) and not isinstance(v, bool):
        return str(int(v))
    v = float(v)
    if math.isnan(v):
        return "n/a"
    if math.isinf(v):
        return "+inf" if v > 0 else "-inf"
    return f"{v:.4g}"


def failed_text(by_status: dict[str, int]) -> str:
    return ", ".join(f"{k}: {v}" for k, v in sorted(by_status.items(), key=lambda kv: -kv[1])) \
        or "none"


def pct_text(p: float) -> str:
    """A probability in percent, 2 significant digits ('15 %', '0.84 %', '100 %')."""
    if not np.isfinite(p):
        return "n/a"
    v = 100.0 * p
    return f"{v:.0f} %" if v >= 9.95 else f"{v:.2g} %"


# --- summary.md -----------------------------------------------------------------------------------

def md_table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    def cell(v):
        return format_number(v) if isinstance(v, (float, np.floating, int, np.integer)) \
            and not isinstance(v, bool) else str(v)
    out = ["| " + " | ".join(headers) + " |", "|" + "---|" * len(headers)]
    out += ["| " + " | ".join(cell(v) for v in r) + " |" for r in rows]
    return "\n".join(out)


def interval_text(lo: float, hi: float) -> str:
    return f"[{lo:.4g}, {hi:.4g}]"
