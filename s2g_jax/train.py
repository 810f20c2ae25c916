"""Training of the Seam-to-Graph network: AdamW with cosine decay, orbax checkpoints
that resume exactly, data parallel over all local devices, metrics to a file.

Batches come from a pure function ``batch_fn(key) -> dict`` (P, S, masks, X_gt) with
the key derived from the seed and the step, so a resumed run sees exactly the batches
the interrupted one would have. `synthetic_batch_fn` builds such a source from the
skeleton template (garment moved and deformed, observation sampled around it), the
stand-in until the simulator's rendered data sets exist.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import time
import warnings
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np
import optax
import orbax.checkpoint as ocp
from tqdm import tqdm

from s2g_jax import _struct as struct
from s2g_jax._io import write_atomic
from s2g_jax.augment import augment_batch, mirror_permutation
from s2g_jax.geometry.distance import mean_vertex_to_edge_distance
from s2g_jax.geometry.synthetic import perturb_skeleton, sample_skeleton_observation
from s2g_jax.nets.seam_to_graph import SeamToGraph, normalisation, skeleton_loss
from s2g_jax.skeleton import Skeleton

INPUTS = ("points", "point_mask", "segments", "segment_category", "segment_mask")


@dataclasses.dataclass(frozen=True)
class TrainConfig:
    """What a training run does (static).

    Attributes:
        steps: optimiser steps. batch_size: samples per step (split over devices).
        learning_rate, weight_decay: AdamW; the rate decays to 0 by a cosine.
        lambda_vtx, lambda_edge: Eq. 12 weights.
        width, heads, transformer_layers, gat_layers: network size.
        use_points, use_seams: ablation switches.
        mirror_prob, max_rotation: training-time augmentation (`s2g_jax.augment`):
        the share of samples mirrored left-right, and the largest rotation about
        the vertical axis (rad); 0 and 0 train on the batches as they come.
        checkpoint_every: steps between checkpoints; log_every: steps between
        metric lines. seed: run seed. out_dir: checkpoints and metrics.jsonl.
    """

    steps: int = 2000
    batch_size: int = 64
    learning_rate: float = 1e-3
    weight_decay: float = 1e-4
    lambda_vtx: float = 1.0
    lambda_edge: float = 0.1
    width: int = 128
    heads: int = 4
    transformer_layers: int = 2
    gat_layers: int = 3
    use_points: bool = True
    use_seams: bool = True
    mirror_prob: float = 0.0
    max_rotation: float = 0.0
    checkpoint_every: int = 200
    log_every: int = 20
    seed: int = 0
    out_dir: str = "outputs/train"


@struct.dataclass
class TrainState:
    """params, opt_state and step () int32 of a run."""

    params: dict
    opt_state: optax.OptState
    step: jax.Array


def make_model(cfg: TrainConfig, skeleton: Skeleton) -> SeamToGraph:
    return SeamToGraph(
        skeleton.template,
        skeleton.edges,
        num_categories=skeleton.num_categories,
        width=cfg.width,
        heads=cfg.heads,
        transformer_layers=cfg.transformer_layers,
        gat_layers=cfg.gat_layers,
        use_points=cfg.use_points,
        use_seams=cfg.use_seams,
    )


def make_optimizer(cfg: TrainConfig) -> optax.GradientTransformation:
    schedule = optax.cosine_decay_schedule(cfg.learning_rate, max(cfg.steps, 1))
    return optax.adamw(schedule, weight_decay=cfg.weight_decay)


def synthetic_batch_fn(
    skeleton: Skeleton,
    batch_size: int,
    num_points: int = 2048,
    num_segments: int = 64,
    rigid: float = 0.04,
    local: float = 0.01,
    noise: float = 0.002,
) -> Callable[[jax.Array], dict]:
    """A batch source from the template: X_gt = template moved (up to ``rigid`` m/rad)
    and deformed (``local`` m), observed as surface points and seam segments with
    ``noise``; a random share of points and segments is padding."""

    def one(key):
        k1, k2, k3, k4 = jax.random.split(key, 4)
        x_gt = perturb_skeleton(k1, skeleton.template, rigid, local)
        o = sample_skeleton_observation(
            k2,
            x_gt,
            skeleton.edges,
            skeleton.edge_category,
            num_points,
            num_segments,
            noise=noise,
        )
        keep_p = jax.random.uniform(k3) * 0.5 + 0.5
        keep_s = jax.random.uniform(k4) * 0.5 + 0.5
        o["point_mask"] = jnp.arange(num_points) < keep_p * num_points
        o["segment_mask"] = jnp.arange(num_segments) < keep_s * num_segments
        o["x_gt"] = x_gt
        return o

    return jax.jit(lambda key: jax.vmap(one)(jax.random.split(key, batch_size)))


def _loss(model, cfg, params, batch):
    x = jax.vmap(lambda *a: model.apply(params, *a))(*[batch[k] for k in INPUTS])
    losses, parts = jax.vmap(
        lambda xi, gi: skeleton_loss(xi, gi, model.edges, cfg.lambda_vtx, cfg.lambda_edge)
    )(x, batch["x_gt"])
    return jnp.mean(losses), jax.tree.map(jnp.mean, parts)


def init_state(cfg: TrainConfig, model: SeamToGraph, sample: dict) -> TrainState:
    opt = make_optimizer(cfg)

    @jax.jit  # compiled: initialising op by op costs seconds of tiny compiles
    def init(key, *batches):  # the first sample of each input (sliced in the program)
        params = model.init(key, *[b[0] for b in batches])
        return TrainState(params=params, opt_state=opt.init(params), step=jnp.zeros((), jnp.int32))

    return init(jax.random.PRNGKey(cfg.seed), *[sample[k] for k in INPUTS])


def make_train_step(cfg: TrainConfig, model: SeamToGraph):
    """jit-compiled ``(state, batch) -> (state, metrics)``; with a batch sharded over
    devices the gradient mean is an all-reduce."""
    opt = make_optimizer(cfg)

    @jax.jit
    def step(state: TrainState, batch: dict):
        (loss, parts), grads = jax.value_and_grad(
            lambda p: _loss(model, cfg, p, batch), has_aux=True
        )(state.params)
        updates, opt_state = opt.update(grads, state.opt_state, state.params)
        params = optax.apply_updates(state.params, updates)
        return TrainState(params, opt_state, state.step + 1), {"loss": loss, **parts}

    return step


def data_sharding() -> jax.sharding.NamedSharding:
    """Batch axis split over every local device, the rest replicated."""
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("data",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec("data"))


def replicated() -> jax.sharding.NamedSharding:
    mesh = jax.sharding.Mesh(np.array(jax.devices()), ("data",))
    return jax.sharding.NamedSharding(mesh, jax.sharding.PartitionSpec())


def augmented(
    cfg: TrainConfig, skeleton: Skeleton, batch_fn: Callable[[jax.Array], dict]
) -> Callable[[jax.Array], dict]:
    """``batch_fn`` with the config's augmentation applied (itself when there is
    none): still a pure ``key -> batch`` function, so resumed runs see the same data."""
    if cfg.mirror_prob <= 0 and cfg.max_rotation <= 0:
        return batch_fn
    perm = jnp.asarray(mirror_permutation(np.asarray(skeleton.template)))
    aug = jax.jit(augment_batch)

    def fn(key):
        k_batch, k_aug = jax.random.split(key)
        return aug(k_aug, batch_fn(k_batch), perm, cfg.mirror_prob, cfg.max_rotation)

    return fn


def train(
    cfg: TrainConfig,
    skeleton: Skeleton,
    batch_fn: Callable[[jax.Array], dict],
    stop_after: int | None = None,
    progress: bool = True,
) -> tuple[TrainState, list[dict]]:
    """Train (or resume from ``cfg.out_dir``) up to ``cfg.steps`` steps.

    ``stop_after`` ends the run early at that step (as if killed after its last
    checkpoint); a later call with the same config resumes from the newest
    checkpoint and continues exactly. Returns the final state and the metric rows
    written by this call.
    """
    n_dev = jax.device_count()
    if cfg.batch_size % n_dev:
        raise ValueError(f"batch_size {cfg.batch_size} must divide over {n_dev} devices")
    os.makedirs(cfg.out_dir, exist_ok=True)
    model = make_model(cfg, skeleton)
    batch_fn = augmented(cfg, skeleton, batch_fn)
    base = jax.random.PRNGKey(cfg.seed + 1)
    sample = batch_fn(jax.random.fold_in(base, 0))
    state = init_state(cfg, model, sample)
    ckpt_dir = os.path.abspath(os.path.join(cfg.out_dir, "checkpoints"))
    state, _ = restore_newest(ckpt_dir, state, move_aside=True)
    manager = ocp.CheckpointManager(
        ckpt_dir, options=ocp.CheckpointManagerOptions(max_to_keep=2, create=True)
    )
    start = int(state.step)
    metrics_path = os.path.join(cfg.out_dir, "metrics.jsonl")
    _truncate_metrics(metrics_path, start)
    state = jax.device_put(state, replicated())
    shard = data_sharding()
    step_fn = make_train_step(cfg, model)
    end = cfg.steps if stop_after is None else min(cfg.steps, stop_after)
    rows: list[dict] = []
    bar = tqdm(total=cfg.steps, initial=start, disable=not progress, desc="train", unit="step")
    t0, n0 = time.perf_counter(), start
    for k in range(start, end):
        batch = jax.device_put(batch_fn(jax.random.fold_in(base, k)), shard)
        state, m = step_fn(state, batch)
        done = k + 1
        if done % cfg.log_every == 0 or done == end:
            m = {key: float(v) for key, v in m.items()}
            dt = time.perf_counter() - t0
            row = {"step": done, **m, "samples_per_s": (done - n0) * cfg.batch_size / max(dt, 1e-9)}
            rows.append(row)
            with open(metrics_path, "a") as f:
                f.write(json.dumps(row) + "\n")
            bar.set_postfix(loss=f"{m['loss']:.3e}", sps=f"{row['samples_per_s']:.0f}")
            t0, n0 = time.perf_counter(), done
        if done % cfg.checkpoint_every == 0 or done == cfg.steps:
            manager.save(done, args=ocp.args.StandardSave(jax.device_get(state)))
        bar.update(1)
    bar.close()
    manager.wait_until_finished()
    manager.close()
    return state, rows


class CorruptCheckpointError(RuntimeError):
    """No checkpoint of a run can be read back."""


def restore_newest(ckpt_dir: str, like, move_aside: bool = False):
    """``(state, step)``: the newest checkpoint in ``ckpt_dir`` that reads back into
    the structure of ``like``, or ``(like, None)`` when there is none.

    A checkpoint that cannot be read (truncated, overwritten, bad metadata) is
    skipped with a warning, and an older one is tried; with ``move_aside`` it is
    moved to ``<ckpt_dir>_corrupt/<step>``, so that a resumed run can write that
    step again (and the bad files stay for a look). Orbax writes each checkpoint
    to a temporary folder and renames it when complete, so a kill during a save
    leaves no half-written step behind; this is for damage after that.

    Raises:
        CorruptCheckpointError: checkpoints exist but none reads back.
    """
    if not os.path.isdir(ckpt_dir):
        return like, None
    mgr = ocp.CheckpointManager(ckpt_dir)
    steps = sorted(mgr.all_steps(), reverse=True)
    mgr.close()
    errors = []
    for step in steps:
        mgr = ocp.CheckpointManager(ckpt_dir)
        try:
            return mgr.restore(step, args=ocp.args.StandardRestore(like)), step
        except Exception as e:  # orbax and tensorstore raise many kinds here
            errors.append(f"step {step}: {type(e).__name__}: {str(e)[:200]}")
            where = ""
            if move_aside:
                dest = os.path.join(ckpt_dir + "_corrupt", str(step))
                shutil.rmtree(dest, ignore_errors=True)
                os.makedirs(os.path.dirname(dest), exist_ok=True)
                shutil.move(os.path.join(ckpt_dir, str(step)), dest)
                where = f"; moved to {dest}"
            warnings.warn(
                f"{ckpt_dir}: checkpoint {step} cannot be read back, trying an older one "
                f"({errors[-1]}){where}",
                stacklevel=2,
            )
        finally:
            mgr.close()
    if steps:
        raise CorruptCheckpointError(
            f"{ckpt_dir}: none of the checkpoints {steps} reads back ({'; '.join(errors)}); "
            "delete the folder to start over, or train into a new --out-dir"
        )
    return like, None


def _truncate_metrics(path: str, step: int) -> None:
    """Drop metric rows past ``step`` (written after the checkpoint we resume from)."""
    if not os.path.exists(path):
        return
    with open(path) as f:
        rows = [r for r in (json.loads(line) for line in f if line.strip()) if r["step"] <= step]
    write_atomic(path, "".join(json.dumps(r) + "\n" for r in rows).encode())


def table1_losses(
    x: jax.Array,
    x_gt: jax.Array,
    edges: jax.Array,
    points: jax.Array,
    point_mask: jax.Array,
    segments: jax.Array,
    segment_mask: jax.Array,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Table I's (L_vtx, L_edge, MV2E) of one prediction x (V, 3) against x_gt (V, 3),
    in the observation's normalised units: coordinates divided by the scale that
    `normalisation` gives the observation (points (Np, 3), segments (Ns, 2, 3) and
    their masks). Each a () float."""
    _, scale = normalisation(points, point_mask, segments, segment_mask)
    _, parts = skeleton_loss(x / scale, x_gt / scale, edges)
    mv2e = mean_vertex_to_edge_distance(x / scale, x_gt / scale, edges)
    return parts["vtx"], parts["edge"], mv2e


def evaluate(model: SeamToGraph, params: dict, batches) -> dict[str, float]:
    """L_vtx, L_edge and MV2E over batches (`table1_losses`), and the vertex error in
    millimetres (median and 95th percentile over all vertices)."""

    @jax.jit
    def one(batch):
        def sample(*a):
            p, pm, s, sc, sm, g = a
            x = model.apply(params, p, pm, s, sc, sm)
            vtx, edge, mv2e = table1_losses(x, g, model.edges, p, pm, s, sm)
            return vtx, edge, mv2e, jnp.linalg.norm(x - g, axis=-1)

        return jax.vmap(sample)(*[batch[k] for k in (*INPUTS, "x_gt")])

    out = [one(b) for b in batches]
    vtx, edge, mv2e, err = (np.concatenate([np.asarray(o[i]) for o in out]) for i in range(4))
    return {
        "L_vtx": float(vtx.mean()),
        "L_edge": float(edge.mean()),
        "MV2E": float(mv2e.mean()),
        "vertex_median_mm": float(np.median(err) * 1000),
        "vertex_p95_mm": float(np.percentile(err, 95) * 1000),
    }


def write_run_config(
    cfg: TrainConfig,
    size: str,
    num_points: int,
    num_segments: int,
    data: str = "",
    long_sleeve: bool = False,
) -> str:
    """Write ``<out_dir>/config.json`` (the training config plus the skeleton's size
    and sleeves and the observation sizes), which `s2g eval` and `s2g export` read
    back; returns its path."""
    import dataclasses
    import json
    import os

    os.makedirs(cfg.out_dir, exist_ok=True)
    path = os.path.join(cfg.out_dir, "config.json")
    doc = {
        **dataclasses.asdict(cfg),
        "size": size,
        "long_sleeve": long_sleeve,
        "data": data,
        "num_points": num_points,
        "num_segments": num_segments,
    }
    with open(path, "w") as f:
        json.dump(doc, f, indent=1)
    return path
