"""The deployable estimator: observation -> network -> Eq. 13 refinement -> skeleton,
with a validity flag and diagnostics; in process, or exported to one file (loaded
and run by `s2g_jax.loaded_estimator`, whose names this module also gives).

`estimate(model, params, obs)` runs one observation in process. `export_estimator`
writes an artifact: the compiled function serialized with `jax.export` (StableHLO,
batch size symbolic) plus the weights and a JSON header, with a SHA-256 over all of
it. `load_estimator` needs only jax and numpy (no Flax model, no training code); a
corrupt, truncated or mismatched artifact is refused with `ArtifactError`.

An artifact also carries the network alone as a second exported program (inputs ->
raw skeleton and cleaned inputs). On a GPU, ``load_estimator(path,
refinement="fused")`` runs that program followed by the one-kernel refinement
(`geometry.refine_fused`, traced from this package, not from the file: a Triton
kernel has no stable serialized form), then the same diagnostics. The default,
``refinement="auto"``, does that on a GPU and runs the exported program elsewhere
(timings: docs/benchmarks.md, "Estimator"). `LoadedEstimator.submit` sends a batch
without waiting for it, so that a stream of frames keeps a few in flight.

Observations are padded: points (Np, 3) + point_mask (Np,), segments (Ns, 2, 3) +
segment_category (Ns,) int32 + segment_mask (Ns,); a batch adds a leading axis.
"""

from __future__ import annotations

import dataclasses
import functools
import hashlib
import io
import json
from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax._io import write_atomic
from s2g_jax._lazy import lazy_getattr

ARTIFACT_VERSION = 1
INPUT_NAMES = ("points", "point_mask", "segments", "segment_category", "segment_mask")
OUTPUT_NAMES = ("x", "x_raw", "valid", "seam_distance", "num_points", "num_segments")
#: how a loaded artifact refines: its own exported program, (GPU) the fused kernel, or
#: auto: the fused kernel where it can run, else the exported program
REFINEMENTS = ("exported", "fused", "auto")
#: compute dtypes an artifact's network may be exported with (its weights stay float32)
NETWORK_DTYPES = {"float32": jnp.float32, "bfloat16": jnp.bfloat16}


class ArtifactError(RuntimeError):
    """An estimator artifact that cannot be trusted: corrupt, truncated, wrong version
    or called with inputs it was not made for."""


def _raw_one(apply, params, p, pm, s, sc, sm):
    """Cleaned inputs (non-finite entries masked and zeroed) and the raw skeleton."""
    pm = pm & jnp.all(jnp.isfinite(p), -1)
    sm = sm & jnp.all(jnp.isfinite(s), (-1, -2))
    p = jnp.where(pm[:, None], p, 0.0)
    s = jnp.where(sm[:, None, None], s, 0.0)
    return apply(params, p, pm, s, sc, sm), p, pm, s, sm


def _finish_one(edges, min_points, x_raw, x_refined, p, pm, s, sm):
    """The outputs (`OUTPUT_NAMES`) from the raw and refined skeletons."""
    from s2g_jax.geometry import mean_seam_distance

    n_p, n_s = jnp.sum(pm), jnp.sum(sm)
    finite = jnp.all(jnp.isfinite(x_refined))
    valid = finite & (n_p >= min_points)
    x = jnp.where(finite, x_refined, 0.0)
    seam = mean_seam_distance(s, sm, x, edges)
    return (x, jnp.where(jnp.isfinite(x_raw), x_raw, 0.0), valid, seam, n_p, n_s)


def _estimate_one(apply, params, edges, refine_params, num_iters, min_points, p, pm, s, sc, sm):
    from s2g_jax.geometry import refine_skeleton

    x_raw, p, pm, s, sm = _raw_one(apply, params, p, pm, s, sc, sm)
    res = refine_skeleton(x_raw, edges, p, pm, s, sm, refine_params, num_iters=num_iters)
    return _finish_one(edges, min_points, x_raw, res.x, p, pm, s, sm)


def make_batched_estimate_fn(
    apply: Callable,
    edges: jax.Array,
    refine_params=None,
    num_iters: int = 50,
    min_points: int = 32,
    fused: bool = False,
    interpret: bool = False,
) -> Callable:
    """The batched form of `make_estimate_fn`: ``f(params, points (B, Np, 3), ...)``
    -> the same outputs with a leading batch axis. ``fused``: refine with the one-kernel
    form (`geometry.refine_fused`; GPUs only, or anywhere with ``interpret``) instead
    of ``vmap(refine_skeleton)``.

    Example:
        >>> f = jax.jit(make_batched_estimate_fn(model.apply, model.edges, fused=True))
        >>> x = f(params, *[batch[k] for k in INPUT_NAMES])[0]   # (B, V, 3)
    """
    from s2g_jax.geometry import RefineParams, refine_skeleton

    rp = RefineParams() if refine_params is None else refine_params
    e = jnp.asarray(edges)

    def f(params, p, pm, s, sc, sm):
        x_raw, p, pm, s, sm = jax.vmap(lambda *a: _raw_one(apply, params, *a))(p, pm, s, sc, sm)
        if fused:
            return _fused_finish(e, rp, num_iters, min_points, interpret, x_raw, p, pm, s, sm)

        def refine(x, p, pm, s, sm):
            return refine_skeleton(x, e, p, pm, s, sm, rp, num_iters=num_iters).x

        x = jax.vmap(refine)(x_raw, p, pm, s, sm)
        return jax.vmap(lambda *a: _finish_one(e, min_points, *a))(x_raw, x, p, pm, s, sm)

    return f


def make_estimate_fn(
    apply: Callable,
    edges: jax.Array,
    refine_params=None,
    num_iters: int = 50,
    min_points: int = 32,
) -> Callable:
    """``f(params, points, point_mask, segments, segment_category, segment_mask)`` for
    one observation -> (x, x_raw, valid, seam_distance, num_points, num_segments).

    x (V, 3) is the refined skeleton (m); valid is False when it is not finite or
    fewer than ``min_points`` points were usable; seam_distance () is the mean
    distance of the seam endpoints to the refined skeleton (m), a health check.
    """
    from s2g_jax.geometry import RefineParams

    rp = RefineParams() if refine_params is None else refine_params
    e = jnp.asarray(edges)

    def f(params, p, pm, s, sc, sm):
        return _estimate_one(apply, params, e, rp, num_iters, min_points, p, pm, s, sc, sm)

    return f


def estimate(model, params, obs: dict, num_iters: int = 50, min_points: int = 32) -> dict:
    """Run the estimator in process on one observation dict (see module docstring).

    Example:
        >>> out = estimate(model, params, obs)
        >>> out["x"].shape, bool(out["valid"])
    """
    f = make_estimate_fn(model.apply, model.edges, num_iters=num_iters, min_points=min_points)
    return dict(zip(OUTPUT_NAMES, f(params, *[obs[k] for k in INPUT_NAMES]), strict=True))


def vertex_errors(model, params, batches, num_iters: int = 50) -> dict[str, float]:
    """Vertex error (mm, median and 95th percentile over all vertices of all samples)
    of the raw network output and of the refined skeleton, on batches that carry the
    inputs and the truth ``x_gt`` (B, V, 3).

    Example:
        >>> vertex_errors(model, params, test_batches)["refined_median_mm"]
    """
    f = make_estimate_fn(model.apply, model.edges, num_iters=num_iters)

    @jax.jit
    def one(batch):
        out = jax.vmap(lambda *a: f(params, *a))(*[batch[k] for k in INPUT_NAMES])
        g = batch["x_gt"]
        return jnp.linalg.norm(out[1] - g, axis=-1), jnp.linalg.norm(out[0] - g, axis=-1)

    errs = [one(b) for b in batches]
    res = {}
    for i, stage in enumerate(("raw", "refined")):
        e = np.concatenate([np.asarray(o[i]).ravel() for o in errs]) * 1000
        res[f"{stage}_median_mm"] = float(np.median(e))
        res[f"{stage}_p95_mm"] = float(np.percentile(e, 95))
    return res


def _digest(header: bytes, blob: bytes, weights: list[np.ndarray], network: bytes = b"") -> str:
    h = hashlib.sha256(header)
    h.update(blob)
    h.update(network)  # empty in artifacts made before the network program was added
    for w in weights:
        h.update(str((w.dtype.str, w.shape)).encode())
        h.update(np.ascontiguousarray(w).tobytes())
    return h.hexdigest()


def export_estimator(
    path: str,
    model,
    params,
    num_points: int,
    num_segments: int,
    num_iters: int = 50,
    min_points: int = 32,
    metadata: dict | None = None,
    refine_params=None,
    network_dtype: str = "float32",
) -> dict:
    """Write the estimator (batch size symbolic) to ``path``; returns its header.

    ``refine_params`` (a `RefineParams`; None: its defaults) are compiled into the
    artifact as constants and recorded in the header under ``"refine"``.
    ``network_dtype`` (a key of `NETWORK_DTYPES`) is the compute dtype of the
    network's dense and attention layers; its weights are stored in float32 either
    way, and the refinement always runs in float32.

    Example:
        >>> export_estimator("s2g_estimator.s2g", model, params, 2048, 64)
    """
    from s2g_jax.geometry import RefineParams

    rp = RefineParams() if refine_params is None else refine_params
    if network_dtype not in NETWORK_DTYPES:
        raise ValueError(
            f"network_dtype must be one of {list(NETWORK_DTYPES)}, got {network_dtype!r}"
        )
    model = model.clone(dtype=NETWORK_DTYPES[network_dtype])
    leaves, treedef = jax.tree_util.tree_flatten(params)
    one = make_estimate_fn(model.apply, model.edges, rp, num_iters=num_iters,
                           min_points=min_points)  # fmt: skip

    def batched(flat, p, pm, s, sc, sm):
        prm = jax.tree_util.tree_unflatten(treedef, flat)
        return jax.vmap(lambda *a: one(prm, *a))(p, pm, s, sc, sm)

    def network(flat, p, pm, s, sc, sm):  # -> x_raw and the cleaned p, pm, s, sm
        prm = jax.tree_util.tree_unflatten(treedef, flat)
        return jax.vmap(lambda *a: _raw_one(model.apply, prm, *a))(p, pm, s, sc, sm)

    (b,) = jax.export.symbolic_shape("b")
    specs = [
        jax.ShapeDtypeStruct((b, num_points, 3), jnp.float32),
        jax.ShapeDtypeStruct((b, num_points), jnp.bool_),
        jax.ShapeDtypeStruct((b, num_segments, 2, 3), jnp.float32),
        jax.ShapeDtypeStruct((b, num_segments), jnp.int32),
        jax.ShapeDtypeStruct((b, num_segments), jnp.bool_),
    ]
    wspecs = [jax.ShapeDtypeStruct(np.shape(w), np.asarray(w).dtype) for w in leaves]

    def serialized(f) -> bytes:
        return bytes(
            jax.export.export(jax.jit(f), platforms=("cpu", "cuda"))(wspecs, *specs).serialize()
        )

    blob, net_blob = serialized(batched), serialized(network)
    weights = [np.asarray(w) for w in leaves]
    header = {
        "format": "s2g_jax estimator",
        "version": ARTIFACT_VERSION,
        "num_points": num_points,
        "num_segments": num_segments,
        "num_vertices": int(model.template.shape[0]),
        "edges": np.asarray(model.edges).tolist(),
        "num_iters": num_iters,
        "refine": {f.name: float(getattr(rp, f.name)) for f in dataclasses.fields(rp)},
        "min_points": min_points,
        "jax_version": jax.__version__,
        "inputs": list(INPUT_NAMES),
        "outputs": list(OUTPUT_NAMES),
        "network_program": True,
        "network_dtype": network_dtype,
        **(metadata or {}),
    }
    hbytes = json.dumps(header, sort_keys=True).encode()
    digest = _digest(hbytes, blob, weights, net_blob)
    buf = io.BytesIO()
    np.savez(
        buf,
        header=np.frombuffer(hbytes, np.uint8),
        exported=np.frombuffer(blob, np.uint8),
        exported_network=np.frombuffer(net_blob, np.uint8),
        sha256=np.frombuffer(digest.encode(), np.uint8),
        **{f"w{i:04d}": w for i, w in enumerate(weights)},
    )
    write_atomic(path, buf.getvalue())
    return header | {"sha256": digest}


def _fused_finish(edges, rp, num_iters, min_points, interpret, x_raw, p, pm, s, sm):
    """The outputs (`OUTPUT_NAMES`, batch first) from a batch of raw skeletons and
    cleaned inputs, refined by the one-kernel form (`geometry.refine_fused`)."""
    from s2g_jax.geometry.refine_fused import refine_skeletons_fused

    res = refine_skeletons_fused(x_raw, edges, p, pm, s, sm, rp, num_iters=num_iters,
                                 interpret=interpret)  # fmt: skip
    finish = functools.partial(_finish_one, edges, min_points)
    return jax.vmap(finish)(x_raw, res.x, p, pm, s, sm)


# the loaded-artifact runtime, imported on first use (it imports this module)
_LOADED = ("LoadedEstimator", "PendingEstimate", "load_estimator", "pipelined")
__getattr__ = lazy_getattr(__name__, dict.fromkeys(_LOADED, "s2g_jax.loaded_estimator"))
