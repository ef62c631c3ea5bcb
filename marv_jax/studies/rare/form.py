"""FORM's design point: the most probable point u* of a smooth surrogate's limit state by the
HL-RF iteration (Hasofer–Lind, Rackwitz–Fiessler), the centre of importance sampling.

Reference: R. Rackwitz, B. Fiessler, "Structural reliability under combined random load
sequences", Comput. Struct. 9 (1978) 489–494.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable

import numpy as np


@dataclasses.dataclass
class FormResult:
    u: np.ndarray  # design point (d,)
    beta: float
    converged: bool
    iterations: int
    value: float  # surrogate at u*
    grad_norm: float
    reason: str  # why the design point is not usable ('' when it is)
    trace: list

    @property
    def usable(self) -> bool:
        return self.converged and not self.reason


def form_search(value_and_grad: Callable[[np.ndarray], tuple[float, np.ndarray]], dim: int,
                threshold: float, *, u0: np.ndarray | None = None, iterations: int = 30,
                tol: float = 1e-3, max_step: float = 1.0) -> FormResult:
    """The most probable point of {s(u) ≥ threshold}: HL-RF iteration on G(u) = threshold −
    s(u), u_{k+1} = [(∇G·u_k − G(u_k))/|∇G|²] ∇G, each step limited to ``max_step`` in norm.

    ``value_and_grad(u (d,)) → (s, ∂s/∂u (d,))``. Converged when |Δu| < tol·max(1, |u|) and
    |G| < tol·max(1, |threshold|). The design point is refused (``reason`` set) when a gradient is
    not finite or vanishes (the surrogate is flat or saturated: no direction to follow), or when
    the iteration does not converge — importance sampling around it would then be a guess."""
    u = np.zeros(dim) if u0 is None else np.asarray(u0, dtype=np.float64).copy()
    trace = []
    reason = ""
    converged = False
    s, g = math.nan, np.full(dim, math.nan)
    k = 0
    for k in range(1, iterations + 1):
        s, g = value_and_grad(u)
        s, g = float(s), np.asarray(g, dtype=np.float64)
        gn = float(np.linalg.norm(g))
        trace.append({"iteration": k, "value": s, "grad_norm": gn,
                      "beta": float(np.linalg.norm(u))})
        if not (np.isfinite(s) and np.all(np.isfinite(g))):
            reason = f"the surrogate or its gradient is not finite at iteration {k}"
            break
        if gn < 1e-12 * max(1.0, abs(s)):
            reason = (f"the surrogate's gradient vanishes at iteration {k} (|∇s| = {gn:.3g}): "
                      "it is flat or saturated there")
            break
        G, dG = threshold - s, -g
        new = (dG @ u - G) / (dG @ dG) * dG
        step = new - u
        sn = float(np.linalg.norm(step))
        if sn > max_step:
            step *= max_step / sn
        u = u + step
        if sn < tol * max(1.0, float(np.linalg.norm(u))) and abs(G) < tol * max(1.0,
                                                                               abs(threshold)):
            converged = True
            break
    if not converged and not reason:
        reason = (f"the HL-RF iteration did not converge in {iterations} iterations "
                  f"(last surrogate {s:.6g} against {threshold:.6g})")
    return FormResult(u, float(np.linalg.norm(u)), converged, k, s,
                      float(np.linalg.norm(g)), reason, trace)
