"""Shared test configuration: float64 everywhere (the package switches jax_enable_x64 on)."""

import marv_jax  # noqa: F401  (enables x64 before any test builds arrays)
