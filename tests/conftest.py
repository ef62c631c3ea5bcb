"""Shared test configuration: float64 everywhere (the package switches jax_enable_x64 on), and
the compiled programs freed between test modules when the process holds too many of them.

Every compiled XLA:CPU program keeps its code in memory maps of its own (≈ 500–2 000 each) and
Linux allows 65 530 a process (``vm.max_map_count``): the whole suite in one process, keeping
every program it compiled, ran out of them at ≈ 96 % and died of a segmentation fault while
loading its next program from the persistent cache (``engine.cache.Recent``). Freeing them after
*every* module made later modules reload what earlier ones had (the fast tier went from 1.5 to
4 minutes), so they are freed only once the process's maps pass ``MAPS_HIGH``: one module adds
at most ≈ 16 000 (measured, the largest), which leaves that much below the limit.
"""

import gc
from pathlib import Path

import pytest

import marv_jax  # noqa: F401  (enables x64 before any test builds arrays)

MAPS_HIGH = 30_000  # memory maps: vm.max_map_count 65 530 less two of the largest modules' use
_MAPS = Path("/proc/self/maps")


def memory_maps() -> int | None:
    """The process's memory maps now (Linux), or None where it cannot be read."""
    try:
        with _MAPS.open("rb") as f:
            return sum(1 for _ in f)
    except OSError:
        return None


def free_compiled_programs() -> None:
    """Drop the engine's kernels and JAX's caches of compiled programs (a later module that
    needs one loads it from the persistent cache)."""
    import jax

    from marv_jax.engine import kernel

    kernel.clear_kernels()
    jax.clear_caches()
    gc.collect()


@pytest.fixture(autouse=True, scope="module")
def _free_compiled_programs_when_many():
    """After each test module: free the compiled programs if the maps passed ``MAPS_HIGH`` (or
    cannot be counted)."""
    yield
    n = memory_maps()
    if n is None or n > MAPS_HIGH:
        free_compiled_programs()
