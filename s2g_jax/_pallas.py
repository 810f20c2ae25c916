"""What the project's Pallas kernels share: padded sizes, the barrier, and how a
``pallas_call`` is compiled (Triton on a GPU, or Pallas's interpreter anywhere)."""

from __future__ import annotations

from collections.abc import Callable


def next_pow2(n: int) -> int:
    """The smallest power of 2 >= n, at least 2 (Triton blocks are powers of 2)."""
    return 1 << max(int(n) - 1, 1).bit_length()


def barrier(interpret: bool) -> Callable[[], None]:
    """A barrier across one program's threads; the interpreter runs one program at a
    time, in order, so it has nothing to wait for."""
    if interpret:
        return lambda: None
    from jax.experimental.pallas import triton as plt

    return plt.debug_barrier


def call_kwargs(interpret: bool, num_warps: int = 4) -> dict:
    """``pallas_call`` keywords: the interpreter, or Triton with ``num_warps`` warps."""
    if interpret:
        return {"interpret": True}
    from jax.experimental.pallas import triton as plt

    return {"compiler_params": plt.CompilerParams(num_warps=num_warps, num_stages=1)}
