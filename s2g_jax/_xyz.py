"""Reductions over a last axis of size 3 (xyz), written out element by element.

On the CPU (jax 0.10) a ``jnp.sum``/``jnp.max`` over such an axis becomes a reduction
that XLA does not fuse with the elementwise work and gathers around it, so every
intermediate is written out and read back. Written out, the cloth's distance pass
ran 3.3x faster at 64 worlds (2 CPU cores, 2026-12-16,
`experiments/bench_cloth_pass.py`). Same values up to rounding (the order of the
additions, fused multiply-adds).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp


def dot3(a: jax.Array, b: jax.Array) -> jax.Array:
    """(..., 3), (..., 3) -> (...) dot product over the last axis.

    Example:
        >>> float(dot3(jnp.array([1.0, 2.0, 3.0]), jnp.array([4.0, 5.0, 6.0])))
        32.0
    """
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def max3(a: jax.Array) -> jax.Array:
    """(..., 3) -> (...) largest entry over the last axis.

    Example:
        >>> float(max3(jnp.array([1.0, 5.0, 3.0])))
        5.0
    """
    return jnp.maximum(jnp.maximum(a[..., 0], a[..., 1]), a[..., 2])


def min3(a: jax.Array) -> jax.Array:
    """(..., 3) -> (...) smallest entry over the last axis.

    Example:
        >>> float(min3(jnp.array([4.0, 5.0, 3.0])))
        3.0
    """
    return jnp.minimum(jnp.minimum(a[..., 0], a[..., 1]), a[..., 2])
