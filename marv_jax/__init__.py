"""marv_jax: a JAX-vectorised Monte-Carlo robustness engine for a moving-mass roll-controlled
re-entry vehicle with a trajectory-linearization (TLC) roll autopilot.

Float64 is the default precision (64-bit JAX types are switched on when the package is
imported: ``JAX_ENABLE_X64`` before JAX starts, ``jax_enable_x64`` if it has); float32 is an
option of the runner. Importing the package does not import JAX: the command line validates a
file and prints its help without it.
"""

import os as _os
import sys as _sys

if "jax" in _sys.modules:
    _sys.modules["jax"].config.update("jax_enable_x64", True)
else:
    _os.environ["JAX_ENABLE_X64"] = "1"

# The public names, imported on first use so that `import marv_jax` stays light: the Python API
# (marv_jax.api: run a campaign, open a results folder), the campaign file's schema, the run
# statuses, and the parameter pytree of one vehicle (marv_jax.model.simulate.run flies one).
_LAZY = {
    "run": "marv_jax.api", "open_results": "marv_jax.api", "Results": "marv_jax.api",
    "load": "marv_jax.api", "rows": "marv_jax.api", "simulate": "marv_jax.api",
    "Status": "marv_jax.model.columns",
    "Campaign": "marv_jax.scenario.config", "load_campaign": "marv_jax.scenario.config",
    "ConfigError": "marv_jax.scenario.config", "Params": "marv_jax.model.types",
}


def __getattr__(name):
    if name in _LAZY:
        import importlib

        return getattr(importlib.import_module(_LAZY[name]), name)
    raise AttributeError(f"module 'marv_jax' has no attribute {name!r}")


__all__ = list(_LAZY)
__version__ = "0.1.0"
