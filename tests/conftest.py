"""Shared test configuration: float64 everywhere (the package switches jax_enable_x64 on), and
each test module's compiled programs freed after it.

Every compiled XLA:CPU program keeps its code in memory maps of its own (≈ 500–2 000 each) and
Linux allows 65 530 a process (``vm.max_map_count``): the whole suite in one process, keeping
every program it compiled, ran out of them at ≈ 96 % and died of a segmentation fault while
loading its next program from the persistent cache (``engine.cache.Recent``).
"""

import gc

import pytest

import marv_jax  # noqa: F401  (enables x64 before any test builds arrays)


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs():
    """After each test module: drop the engine's kernels and JAX's caches of compiled programs
    (a later module that needs one loads it from the persistent cache)."""
    yield
    import jax

    from marv_jax.engine import kernel

    kernel.clear_kernels()
    jax.clear_caches()
    gc.collect()
