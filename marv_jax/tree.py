"""Frozen pytree dataclasses: every array leaf can be dispersed, static fields are configuration.

Modelled on the MJX / Brax pattern: a parameter or state object is an immutable dataclass whose
data fields are JAX leaves (``vmap``-able over a batch axis) and whose static fields (enums,
switches, sizes) are part of the tree structure, so changing one retraces and changing a leaf
does not.
"""

from __future__ import annotations

import dataclasses
from typing import Any

import jax


def static_field(default: Any = dataclasses.MISSING, **kwargs: Any) -> Any:
    """A dataclass field that is part of the pytree structure (hashable, never traced)."""
    return dataclasses.field(default=default, metadata={"static": True}, **kwargs)


def pytree_dataclass(cls: type) -> type:
    """Make ``cls`` a frozen dataclass registered as a JAX pytree.

    Fields declared with :func:`static_field` are metadata; all others are data leaves.
    """
    cls = dataclasses.dataclass(frozen=True)(cls)
    return jax.tree_util.register_dataclass(cls)


def replace(obj: Any, **changes: Any) -> Any:
    """``dataclasses.replace`` under a short name (frozen dataclasses are never mutated)."""
    return dataclasses.replace(obj, **changes)
