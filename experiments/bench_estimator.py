"""Estimator speed: the network alone, and the deployed estimator (the shipped Full
artifact: network + Eq. 13 refinement, loaded from its file), in frames/s at batch 1
and a large batch; plus training throughput (samples/s) of one step.

The network row uses untrained weights of the design's sizes (width 128, 4 heads,
2 Transformer and 3 GAT layers; speed does not depend on the weights) on synthetic
inputs. The deployed row runs the shipped artifact on rendered observations of
simulated states (2048 points, 64 segments), because the refinement's cost depends
on how many points lie near the predicted skeleton. The stream rows feed the
default-loaded artifact one frame per call, with one, two or four calls in flight
(`LoadedEstimator.submit`): the rate of a camera stream at batch 1, where the host's
side of a call overlaps the device's work on the one before. One table from one run.

    python experiments/bench_estimator.py --batch 256 --repeats 5
    python experiments/bench_estimator.py --batch 8 \
        --artifacts models/tshirt_short_full_seg128.s2g   # and a 128-segment model
"""

from __future__ import annotations

import argparse
import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
from _timing import device_time, median_time, stream_time  # experiments/_timing.py

from s2g_jax.assets import ESTIMATOR, asset_path
from s2g_jax.estimator import load_estimator
from s2g_jax.sim.batches import simulated_observations
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import (
    INPUTS,
    TrainConfig,
    init_state,
    make_model,
    make_train_step,
    synthetic_batch_fn,
)


@dataclasses.dataclass
class Config:
    batch: int = 256
    train_batch: int = 64
    num_points: int = 2048
    num_segments: int = 128  # the shipped short-sleeve model's budget
    repeats: int = 5
    artifacts: str = ""  # more artifacts to time as deployed rows (comma-separated paths)
    # the shipped artifact's network + refinement compiled in process (vmap and, on a
    # GPU, the one-kernel refinement): auto (on a GPU), on, off
    in_process: str = "auto"
    # the shipped artifact loaded with refinement="fused" (its exported network, then
    # the one-kernel refinement): auto (on a GPU), on (interpreted off a GPU: a check,
    # not a timing), off
    fused: str = "auto"
    train: str = "on"  # the training-step row (off: skip its compile)
    # where a deployed call's time goes: the artifact's programs called with their
    # inputs already on the device (no host-side checks, packing or transfers): on, off
    breakdown: str = "off"
    # the shipped artifact re-exported with a bfloat16 network (`s2g export
    # --network-dtype bfloat16`), timed as a deployed row: on, off
    bf16_export: str = "on"
    # the artifact as the default loads it, fed a stream of batch-1 frames (distinct
    # observations) with up to this many in flight (`LoadedEstimator.submit`); one
    # row per depth, comma-separated ("" skips them; 1 waits for each frame)
    stream: str = "1,2,4"
    stream_frames: int = 64


def _loaded(path: str, refinement: str = "auto", interpret: bool = False):
    """`load_estimator`, once per (path, refinement, interpret): every row that times
    or compares the same loading reuses its compiled programs."""
    return _load_once(path, refinement, bool(interpret))


@functools.cache
def _load_once(path: str, refinement: str, interpret: bool):
    return load_estimator(path, refinement=refinement, interpret=interpret)


def main(cfg: Config) -> list[dict]:
    sk = tshirt_skeleton("M")
    tcfg = TrainConfig(batch_size=cfg.train_batch)
    model = make_model(tcfg, sk)
    src = synthetic_batch_fn(sk, cfg.batch, cfg.num_points, cfg.num_segments)
    big = src(jax.random.PRNGKey(0))
    state = init_state(tcfg, model, big)
    params = state.params
    rows = []
    for what, m in (("network", model), ("network, bf16", model.clone(dtype=jnp.bfloat16))):
        net = jax.jit(jax.vmap(lambda *a, m=m: m.apply(params, *a)))
        for n in (1, cfg.batch):
            args = [big[k][:n] for k in INPUTS]
            t = median_time(net, *args, repeats=cfg.repeats)
            rows.append({"what": what, "batch": n, "ms": 1e3 * t, "frames_s": n / t})
    paths = [asset_path(ESTIMATOR), *filter(None, cfg.artifacts.split(","))]
    obs_by_budget = {}
    for j, path in enumerate(paths):
        est = _loaded(path, "exported")
        budget = int(est.header["num_segments"])  # each artifact at its own capacity
        if budget not in obs_by_budget:
            obs_by_budget[budget] = simulated_observations(cfg.batch, num_segments=budget)
        obs = obs_by_budget[budget]
        what = "deployed estimator" if j == 0 else f"deployed #{j} ({budget} seg)"
        rows += _timed_rows(what, est, obs, cfg)
    if cfg.stream:
        rows += stream_rows(cfg, paths[0], obs_by_budget)
    if cfg.bf16_export == "on":
        rows += bf16_export_rows(cfg, paths[0], obs_by_budget)
    dev = jax.devices()[0]
    if cfg.fused == "on" or (cfg.fused == "auto" and dev.platform == "gpu"):
        try:  # a kernel that fails to compile must not cost the rows above
            rows += fused_rows(cfg, paths[0], obs_by_budget, interpret=dev.platform != "gpu")
        except Exception as e:
            rows.append({"what": "deployed, fused", "note": f"failed: {str(e)[:300]}"})
    if cfg.breakdown == "on":
        rows += breakdown_rows(cfg, paths[0], obs_by_budget, dev.platform == "gpu")
    if cfg.in_process == "on" or (cfg.in_process == "auto" and dev.platform == "gpu"):
        rows += in_process_rows(cfg, paths[0], obs_by_budget, dev.platform == "gpu")
    if cfg.train == "on":
        rows.append(train_row(cfg, tcfg, model, state, sk))
    print(f"device: {dev.platform} {getattr(dev, 'device_kind', '')}, jax {jax.__version__}")
    print(f"{'what':30s} {'batch':>6s} {'ms/call':>10s} {'frames/s':>12s}")
    for r in rows:
        if "note" in r:
            print(f"{r['what']:30s} {r['note']}")
            continue
        print(f"{r['what']:30s} {r['batch']:6d} {r['ms']:10.2f} {r['frames_s']:12.1f}")
    return rows


def train_row(cfg: Config, tcfg: TrainConfig, model, state, sk) -> dict:
    """Samples/s of one training step at ``cfg.train_batch``."""
    step = make_train_step(tcfg, model)
    tb = synthetic_batch_fn(sk, cfg.train_batch, cfg.num_points, cfg.num_segments)(
        jax.random.PRNGKey(1)
    )

    def one_step(s, b):
        return step(s, b)[1]["loss"]

    t = median_time(one_step, state, tb, repeats=cfg.repeats)
    return {"what": "train step", "batch": cfg.train_batch, "ms": 1e3 * t,
            "frames_s": cfg.train_batch / t}  # fmt: skip


def fused_rows(cfg: Config, path: str, obs_by_budget: dict, interpret: bool) -> list[dict]:
    """The artifact loaded with ``refinement="fused"``: timings at batch 1 and
    ``cfg.batch``, and its agreement with the exported program."""
    est = _loaded(path, "fused", interpret)
    obs = obs_by_budget[int(est.header["num_segments"])]
    # the default resolves to one of the programs timed here: named, not timed again
    auto = _loaded(path, "auto", interpret)
    return [
        *_timed_rows("deployed, fused", est, obs, cfg),
        _agreement(path, est, obs),
        {"what": "deployed, auto", "note": f"the {auto.program} program, timed above"},
    ]


def breakdown_rows(cfg: Config, path: str, obs_by_budget: dict, gpu: bool) -> list[dict]:
    """The artifact's programs jitted and called on inputs already on the device: the
    whole exported program, its network program alone and (GPU) the network followed
    by the fused refinement. Set against the deployed rows, the difference is what
    the call's host work and transfers cost. On a GPU, the ", busy" rows are batch 1 on
    the device alone (the busy time of a call's kernels and copies in a profiler
    trace), for each program and for the deployed call."""
    from s2g_jax.loaded_estimator import _fused_program

    est = _loaded(path, "exported")
    with np.load(path) as z:
        network = jax.export.deserialize(bytearray(z["exported_network"].tobytes()))
    programs = {"on device: exported": est._exported.call, "on device: network": network.call}
    if gpu:
        programs["on device: net+fused"] = _fused_program(est.header, network, False)
    obs = obs_by_budget[int(est.header["num_segments"])]
    w = est._weights
    dtypes = list(zip(INPUTS, (np.float32, bool, np.float32, np.int32, bool), strict=True))
    rows = []
    for what, f in programs.items():
        fj = jax.jit(lambda *a, f=f: f(w, *a))  # the weights as constants, as deployed
        for n in (1, cfg.batch):
            args = jax.device_put([np.asarray(obs[k][:n]).astype(dt) for k, dt in dtypes])
            t = median_time(fj, *args, repeats=cfg.repeats)
            rows.append({"what": what, "batch": n, "ms": 1e3 * t, "frames_s": n / t})
            if gpu and n == 1:
                rows += _device_row(f"{what}, busy", fj, *args, repeats=cfg.repeats)
    if gpu:  # the deployed call as the default loads it (transfers included)
        auto = _loaded(path)
        args = [np.asarray(obs[k][:1]).astype(dt) for k, dt in dtypes]
        rows += _device_row(f"deployed ({auto.program}), busy", auto, *args, repeats=cfg.repeats)
    return rows


def _device_row(what: str, fn, *args, repeats: int) -> list[dict]:
    """Batch 1 on the device alone (`_timing.device_time`), as a row."""
    t, _ = device_time(fn, *args, repeats=max(repeats, 20))
    return [] if t is None else [{"what": what, "batch": 1, "ms": 1e3 * t, "frames_s": 1 / t}]


def _timed_rows(what: str, est, obs: dict, cfg: Config) -> list[dict]:
    """Rows timing a loaded artifact on ``obs`` at batch 1 and ``cfg.batch``."""
    rows = []
    for n in (1, cfg.batch):
        args = [np.asarray(obs[k][:n]) for k in INPUTS]
        # batch 1 costs ~2 ms a call, so take at least 50: 5 were too few on an H100
        # (448 Hz, against 576 Hz over 256 frames in the same run)
        t = median_time(est, *args, repeats=max(cfg.repeats, 50) if n == 1 else cfg.repeats)
        rows.append({"what": what, "batch": n, "ms": 1e3 * t, "frames_s": n / t})
    return rows


def stream_rows(cfg: Config, path: str, obs_by_budget: dict) -> list[dict]:
    """The artifact as ``load_estimator(path)`` gives it, on a stream of batch-1 frames
    with up to each of ``cfg.stream``'s depths in flight (`_timing.stream_time`)."""
    est = _loaded(path)
    obs = obs_by_budget[int(est.header["num_segments"])]
    n = min(cfg.stream_frames, cfg.batch)
    frames = [[np.asarray(obs[k][i : i + 1]) for k in INPUTS] for i in range(n)]
    rows = []
    for depth in (int(d) for d in cfg.stream.split(",")):
        t = stream_time(est.submit, lambda p: p.result(), frames, depth, rounds=cfg.repeats)
        what = f"deployed ({est.program}), stream {depth}"
        rows.append({"what": what, "batch": 1, "ms": 1e3 * t, "frames_s": 1 / t})
    return rows


def bf16_export_rows(cfg: Config, path: str, obs_by_budget: dict) -> list[dict]:
    """The artifact at ``path`` re-exported with a bfloat16 network into a temporary
    file and loaded from it: timings at batch 1 and ``cfg.batch``, and its agreement
    with the float32 artifact."""
    import os
    import tempfile

    from s2g_jax.cli import main as s2g

    with tempfile.TemporaryDirectory() as d:
        tmp = os.path.join(d, "bf16.s2g")
        if s2g(["export", "--artifact", path, "--out", tmp, "--network-dtype", "bfloat16"]):
            raise RuntimeError(f"could not re-export {path}")
        est = load_estimator(tmp, refinement="exported")
    obs = obs_by_budget[int(est.header["num_segments"])]
    what = "deployed, bf16 net"
    return [*_timed_rows(what, est, obs, cfg), _agreement(path, est, obs, "bf16 net vs f32", what)]


def _agreement(path: str, other, obs: dict, label="fused vs exported", what="deployed, fused"):
    """How far another loading of the artifact (``other``) is from its exported
    program on the benchmark's observations: refined and raw skeletons, mm (median
    and max over vertices) and the share of vertices more than 0.01 mm apart."""
    args = [np.asarray(obs[k]) for k in INPUTS]
    a, b = other(*args), _loaded(path, "exported")(*args)
    parts = []
    for key in ("x", "x_raw"):
        d = 1e3 * np.linalg.norm(np.asarray(a[key], float) - np.asarray(b[key], float), axis=-1)
        parts.append(f"{key} median {np.median(d):.4f} max {d.max():.4f} mm, "
                     f"{100 * np.mean(d > 0.01):.1f}% > 0.01 mm")  # fmt: skip
    g = np.asarray(obs["x_gt"], float)
    e = [np.median(1e3 * np.linalg.norm(np.asarray(o["x"], float) - g, axis=-1)) for o in (a, b)]
    parts.append(f"error to truth median {e[0]:.2f} vs {e[1]:.2f} mm")
    return {"what": what, "note": f"{label}: " + "; ".join(parts)}


def in_process_rows(cfg: Config, path: str, obs_by_budget: dict, fused: bool) -> list[dict]:
    """The artifact's network and refinement compiled in process (its weights and
    refinement settings), with ``vmap(refine_skeleton)`` and, when ``fused``, with the
    one-kernel refinement (`s2g_jax.geometry.refine_fused`), also after a network that
    computes in bfloat16 (the same weights)."""
    from s2g_jax.cli import _run_from_artifact
    from s2g_jax.estimator import make_batched_estimate_fn
    from s2g_jax.geometry import RefineParams

    _, model, params, _, _ = _run_from_artifact(path)
    header = _loaded(path).header
    rp = RefineParams(**header["refine"])
    obs = obs_by_budget[int(header["num_segments"])]
    rows = []
    variants = [("in process, vmap", False, jnp.float32)]
    if fused:
        variants.append(("in process, fused", True, jnp.float32))
    variants.append((f"in process, bf16+{'fused' if fused else 'vmap'}", fused, jnp.bfloat16))
    for name, use_fused, dtype in variants:
        m = model.clone(dtype=dtype)
        f = make_batched_estimate_fn(m.apply, m.edges, rp, int(header["num_iters"]),
                                     fused=use_fused)  # fmt: skip
        fj = jax.jit(lambda *a, f=f: f(params, *a)[0])
        for n in (1, cfg.batch):
            args = [jnp.asarray(obs[k][:n]) for k in INPUTS]
            t = median_time(fj, *args, repeats=cfg.repeats)
            rows.append({"what": name, "batch": n, "ms": 1e3 * t, "frames_s": n / t})
    args = [jnp.asarray(obs[k]) for k in INPUTS]
    x32, x16 = (jax.jit(jax.vmap(lambda *a, m=model.clone(dtype=d): m.apply(params, *a)))(*args)
                for d in (jnp.float32, jnp.bfloat16))  # fmt: skip
    d = 1e3 * np.linalg.norm(np.asarray(x16 - x32), axis=-1)
    note = f"bf16 vs f32 network: median {np.median(d):.3f} mm, max {d.max():.3f} mm"
    return [*rows, {"what": "in process, bf16", "note": note}]


def parse(argv=None) -> Config:
    fmt = argparse.RawDescriptionHelpFormatter
    p = argparse.ArgumentParser(description=__doc__, formatter_class=fmt)
    for f in dataclasses.fields(Config):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Config(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    main(parse())
