"""Shared pieces of the experiment scripts: median wall time of a jitted call after
warm-up, device time from a trace, the time per frame of a stream of calls, the
command line from a config dataclass, and writing a JSON result."""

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


def stream_time(submit, finish, frames: list, depth: int, rounds: int = 3) -> float:
    """Seconds per frame of a stream: ``submit(*frame)`` for each of ``frames`` back to
    back, with at most ``depth`` submitted and not yet finished (``finish(handle)``
    waits for the oldest one when the queue is full, and for the rest at the end).
    Median over ``rounds`` after a warm-up round. ``depth`` 1 waits for each frame
    before sending the next: `median_time` per frame. A deeper queue lets the host's
    side of the next call overlap the device's work on the last.

    Example:
        >>> stream_time(jax.jit(f), jax.block_until_ready, [(x,) for x in xs], depth=4)
    """
    from s2g_jax.loaded_estimator import pipelined

    if depth < 1 or not frames:
        raise ValueError(f"need depth >= 1 and at least one frame, got {depth}, {len(frames)}")

    def one_round() -> float:
        t = time.perf_counter()
        for _ in pipelined(frames, lambda f: submit(*f), finish, depth):
            pass
        return (time.perf_counter() - t) / len(frames)

    one_round()
    return float(np.median([one_round() for _ in range(rounds)]))


def write_json(path: str, doc) -> None:
    """Write ``doc`` as indented JSON to ``path`` atomically, making its folder."""
    import json
    import os

    from s2g_jax._io import write_atomic

    os.makedirs(os.path.dirname(path) or ".", exist_ok=True)
    write_atomic(path, json.dumps(doc, indent=1).encode())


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


#: device events of one call further apart than this (us) start the next call
CALL_GAP_US = 50.0


def device_events(trace: dict | list) -> list[tuple[float, float]]:
    """(start, duration) in us, sorted, of the complete events on the device tracks (a
    process named ``/device:...``) of a Perfetto/Chrome trace; [] when there are none
    (a CPU-only trace has only ``/host:CPU``)."""
    ev = trace["traceEvents"] if isinstance(trace, dict) else trace
    dev_pids = {
        e["pid"]
        for e in ev
        if e.get("ph") == "M"
        and e.get("name") == "process_name"
        and "/device:" in str(e.get("args", {}).get("name", ""))
    }
    out = [(float(e["ts"]), float(e["dur"])) for e in ev
           if e.get("ph") == "X" and e.get("pid") in dev_pids and "dur" in e]  # fmt: skip
    return sorted(out)


def per_call(events: list[tuple[float, float]], gap_us: float = CALL_GAP_US):
    """Device events grouped into calls (a gap over ``gap_us`` starts the next one):
    (busy, span) in us per call, busy the sum of durations, span first start to last
    end."""
    groups, cur, end = [], [], -np.inf
    for ts, dur in events:
        if cur and ts - end > gap_us:
            groups.append(cur)
            cur = []
        cur.append((ts, dur))
        end = max(end, ts + dur)
    if cur:
        groups.append(cur)
    return [(sum(d for _, d in g), max(t + d for t, d in g) - g[0][0]) for g in groups]


def device_time(fn, *args, repeats: int) -> tuple[float | None, int]:
    """Device-busy seconds per call of ``fn(*args)``: the durations of every device
    event (kernels, copies) in a `jax.profiler` trace of ``repeats`` blocked calls 2 ms
    apart, summed and divided by ``repeats``; and how many calls `per_call` tells
    apart in the trace (``repeats`` when the calls' events separate cleanly). (None,
    0) where the trace has no device track (the CPU) or the profiler fails (the reason
    is printed). `median_time`, the wall time of a call, adds the host's dispatch and
    wait to this."""
    import glob
    import gzip
    import json
    import tempfile

    jax.block_until_ready(fn(*args))
    with tempfile.TemporaryDirectory() as folder:
        try:
            with jax.profiler.trace(folder, create_perfetto_trace=True):
                for _ in range(repeats):
                    jax.block_until_ready(fn(*args))
                    time.sleep(0.002)
            paths = glob.glob(f"{folder}/**/perfetto_trace.json.gz", recursive=True)
            with gzip.open(paths[0]) as f:
                events = device_events(json.load(f))
        except Exception as e:  # no profiler here: the wall times still stand
            print(f"device time: no trace ({type(e).__name__}: {str(e)[:200]})")
            return None, 0
    if not events:
        return None, 0
    return 1e-6 * sum(d for _, d in events) / repeats, len(per_call(events))
