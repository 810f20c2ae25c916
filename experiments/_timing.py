"""Shared timing for the benchmarks: median wall time of a jitted call after warm-up."""

from __future__ import annotations

import time

import jax
import numpy as np


def median_time(fn, *args, repeats: int) -> float:
    """Seconds per call of ``fn(*args)`` (median of ``repeats``, after one warm-up call
    that also compiles), waiting for the device to finish each call."""
    jax.block_until_ready(fn(*args))
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        ts.append(time.perf_counter() - t)
    return float(np.median(ts))
