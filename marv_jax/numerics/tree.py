"""Frozen pytree dataclasses: every array leaf can be dispersed, static fields are configuration.

Modelled on the MJX / Brax pattern: a parameter or state object is an immutable dataclass whose
data fields are JAX leaves (``vmap``-able over a batch axis) and whose static fields (enums,
switches, sizes) are part of the tree structure, so changing one retraces and changing a leaf
does not.

This module does not import JAX. A class decorated while JAX is not yet imported is registered
with ``jax.tree_util`` the moment JAX finishes importing (a one-shot import hook), so that the
parameter types (``marv_jax.model.types``) can be defined — and a YAML file validated against them —
without starting JAX.
"""

from __future__ import annotations

import dataclasses
import importlib.abc
import importlib.util
import sys
from typing import Any

_PENDING: list[type] = []


def static_field(default: Any = dataclasses.MISSING, **kwargs: Any) -> Any:
    """A dataclass field that is part of the pytree structure (hashable, never traced)."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def _register(cls: type) -> None:
    import jax

    jax.tree_util.register_dataclass(cls)


def register_pending() -> None:
    """Register every class decorated before JAX was imported (idempotent)."""
    while _PENDING:
        _register(_PENDING.pop(0))


class _AfterJax(importlib.abc.MetaPathFinder):
    """Runs :func:`register_pending` right after ``import jax`` completes (then removes itself)."""

    def find_spec(self, name, path=None, target=None):
        if name != "jax":
            return None
        sys.meta_path.remove(self)
        spec = importlib.util.find_spec("jax")
        if spec is None or spec.loader is None:  # pragma: no cover — JAX missing
            return spec
        exec_module = spec.loader.exec_module

        def exec_then_register(module):
            exec_module(module)
            register_pending()

        spec.loader.exec_module = exec_then_register
        return spec


def pytree_dataclass(cls: type) -> type:
    """Make ``cls`` a frozen dataclass registered as a JAX pytree (now if JAX is imported,
    else when it is).

    Fields declared with :func:`static_field` are metadata; all others are data leaves.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    if "jax" in sys.modules and hasattr(sys.modules["jax"], "tree_util"):
        _register(cls)
    else:
        _PENDING.append(cls)
        if not any(isinstance(f, _AfterJax) for f in sys.meta_path):
            sys.meta_path.insert(0, _AfterJax())
    return cls


def replace(obj: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` under a short name (frozen dataclasses are never mutated)."""
    return dataclasses.replace(obj, **changes)
