"""Shape checks that run at trace time and raise a ValueError that says what to fix."""

from __future__ import annotations

from collections.abc import Sequence

import jax.numpy as jnp


def check_shape(name: str, x, shape: Sequence[int | str | None]) -> dict[str, int]:
    """Check ``x.shape`` against a pattern; return the sizes bound to named axes.

    ``shape`` entries: an int (exact size), a string (a named size, the same name must
    bind the same size everywhere in one call), or None (any size).

    Example:
        >>> check_shape("points", jnp.zeros((5, 3)), ("N", 3))
        {'N': 5}
    """
    actual = jnp.shape(x)
    if len(actual) != len(shape):
        raise ValueError(
            f"{name}: expected {len(shape)} axes with shape {_fmt(shape)}, got shape {actual}"
        )
    bound: dict[str, int] = {}
    for axis, (want, got) in enumerate(zip(shape, actual, strict=True)):
        if want is None:
            continue
        if isinstance(want, str):
            if want in bound and bound[want] != got:
                raise ValueError(
                    f"{name}: axis {axis} should be {want}={bound[want]}, got {got} "
                    f"(shape {actual}, expected {_fmt(shape)})"
                )
            bound[want] = got
        elif want != got:
            raise ValueError(f"{name}: expected shape {_fmt(shape)}, got {actual}")
    return bound


def _fmt(shape: Sequence[int | str | None]) -> str:
    return "(" + ", ".join("?" if s is None else str(s) for s in shape) + ")"
