"""marv_jax: a JAX-vectorised Monte-Carlo robustness engine for a moving-mass roll-controlled
re-entry vehicle with a trajectory-linearization (TLC) roll autopilot.

Float64 is the default precision (``jax_enable_x64`` is switched on at import); float32 is an
option of the runner.
"""

import jax

jax.config.update("jax_enable_x64", True)

from marv_jax.simulate import Params, run  # noqa: E402

__all__ = ["Params", "run"]
__version__ = "0.1.0"
