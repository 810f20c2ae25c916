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


def parse_config(config_cls, doc: str | None):
    """A ``config_cls`` dataclass filled from the command line: one ``--flag`` per
    field, typed by its default (booleans are switches: ``--x`` / ``--no-x``)."""
    import argparse
    import dataclasses

    p = argparse.ArgumentParser(
        description=doc, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(config_cls):
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            p.add_argument(flag, action=argparse.BooleanOptionalAction, default=f.default)
        elif isinstance(f.default, tuple):  # one or more values of the first one's type
            kind = type(f.default[0]) if f.default else str
            p.add_argument(flag, type=kind, nargs="+", default=f.default)
        else:
            p.add_argument(flag, type=type(f.default), default=f.default)
    args = {k: tuple(v) if isinstance(v, list) else v for k, v in vars(p.parse_args()).items()}
    return config_cls(**args)
