"""Frozen dataclasses that are JAX pytrees, with no Flax import.

The skeleton, geometry, servo and simulator types are such dataclasses: array
fields are pytree leaves (traced under ``jit``, batched under ``vmap``) and
fields made with ``field(pytree_node=False)`` are static (part of the tree
structure, so changing one recompiles; they must be hashable). The interface is
the one of ``flax.struct``, which the code used before; this small copy keeps the
deployed path (``s2g estimate`` on camera frames) free of Flax.

Example::

    @dataclass
    class Pose:
        xy: jax.Array  # (2,) metres
        name: str = field(pytree_node=False, default="gripper")

    jax.jit(lambda p: p.replace(xy=p.xy + 1.0))(Pose(jnp.zeros(2)))
"""

from __future__ import annotations

import dataclasses
from typing import Any, TypeVar

import jax

T = TypeVar("T")


def field(*, pytree_node: bool = True, **kwargs: Any) -> Any:
    """A dataclass field; ``pytree_node=False`` makes it static metadata."""
    metadata = dict(kwargs.pop("metadata", None) or {})
    metadata["pytree_node"] = pytree_node
    return dataclasses.field(metadata=metadata, **kwargs)


def _replace(self: T, **changes: Any) -> T:
    """A copy with the named fields changed (the dataclass is frozen)."""
    return dataclasses.replace(self, **changes)


def dataclass(cls: type[T]) -> type[T]:
    """Make ``cls`` a frozen dataclass registered as a pytree, with ``.replace``."""
    cls = dataclasses.dataclass(frozen=True)(cls)
    data, meta = [], []
    for f in dataclasses.fields(cls):
        (data if f.metadata.get("pytree_node", True) else meta).append(f.name)
    jax.tree_util.register_dataclass(cls, data_fields=data, meta_fields=meta)
    cls.replace = _replace
    return cls
