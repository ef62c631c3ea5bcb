"""marv_jax: a JAX-vectorised Monte-Carlo robustness engine for a moving-mass roll-controlled
re-entry vehicle with a trajectory-linearization (TLC) roll autopilot.

Float64 is the default precision (``jax_enable_x64`` is switched on at import); float32 is an
option of the runner.
"""

import jax

jax.config.update("jax_enable_x64", True)

from marv_jax.simulate import Params, run  # noqa: E402

# Campaigns (issue 4), imported on first use so that `import marv_jax` stays light.
_LAZY = {
    "Campaign": "marv_jax.config", "load_campaign": "marv_jax.config",
    "run_campaign": "marv_jax.campaign", "compute_rows": "marv_jax.campaign",
    "rerun_sample": "marv_jax.campaign", "merge": "marv_jax.campaign",
    "verify": "marv_jax.campaign", "config_hash": "marv_jax.campaign",
    "Sampler": "marv_jax.sampling",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'marv_jax' has no attribute {name!r}")


__all__ = ["Params", "run", *_LAZY]
__version__ = "0.1.0"
