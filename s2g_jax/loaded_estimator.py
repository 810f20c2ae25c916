"""A loaded estimator artifact: `load_estimator` reads and checks the file that
`estimator.export_estimator` wrote, and `LoadedEstimator` runs it on batches of
numpy observations, blocking (``est(...)``) or in flight (``est.submit(...)``,
`PendingEstimate`). Needs only jax and numpy: no Flax model, no training code.

Small batches cross to and from the device as one packed float32 buffer each way
(`_pack_inputs`, unpacked inside the compiled call); observations with fewer points or
segments than the artifact takes are padded with masked slots (`_pad_slots`).
"""

from __future__ import annotations

import collections
import contextlib
import json
import os
from collections.abc import Callable, Iterable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax._io import NpzError, read_npz
from s2g_jax.estimator import (
    ARTIFACT_VERSION,
    INPUT_NAMES,
    OUTPUT_NAMES,
    REFINEMENTS,
    ArtifactError,
    _digest,
    _fused_finish,
)
from s2g_jax.program_store import stored_jit


def _pack_inputs(args: list[np.ndarray]) -> np.ndarray:
    """The five inputs (batch first) as one (B, F) float32 array, for one transfer.
    Masks become 0/1 and categories small integers, both exact in float32."""
    b = args[0].shape[0]
    return np.concatenate([np.asarray(a, np.float32).reshape(b, -1) for a in args], axis=1)


def _unpack_inputs(buf: jax.Array, n_pts: int, n_seg: int) -> tuple[jax.Array, ...]:
    """Inverse of `_pack_inputs` (traced): points, point_mask, segments,
    segment_category, segment_mask."""
    b = buf.shape[0]
    ends = np.cumsum([3 * n_pts, n_pts, 6 * n_seg, n_seg, n_seg])
    pts, pmask, segs, cat, smask = jnp.split(buf, ends[:-1], axis=1)
    return (
        pts.reshape(b, n_pts, 3),
        pmask != 0,
        segs.reshape(b, n_seg, 2, 3),
        cat.astype(jnp.int32),
        smask != 0,
    )


def _pad_slots(arrays: tuple, capacity: int, what: str) -> tuple:
    """Pad arrays (batch, n, ...) that share a slot axis n < ``capacity`` with zeros
    (the last one is the mask: False) up to ``capacity``; refuse n > capacity. Arrays
    whose shapes do not fit that pattern are returned as they are (the shape check
    that follows names the problem)."""
    arrays = tuple(np.asarray(a) for a in arrays)
    if any(a.ndim < 2 for a in arrays) or len({a.shape[:2] for a in arrays}) != 1:
        return arrays
    n = arrays[0].shape[1]
    if n > capacity:
        raise ArtifactError(
            f"{what}: {n} slots, but this artifact takes at most {capacity}; keep the "
            f"valid ones (mask True) first and pass {capacity}"
        )
    if n == capacity:
        return arrays

    def pad(a):
        return np.concatenate([a, np.zeros((a.shape[0], capacity - n, *a.shape[2:]), a.dtype)], 1)

    return tuple(pad(a) for a in arrays)


def _fused_program(header: dict, network, interpret: bool) -> Callable:
    """``f(weights, *inputs) -> outputs`` (`OUTPUT_NAMES`, batch first): the artifact's
    exported network, then `_fused_finish` with the artifact's settings."""
    from s2g_jax.geometry import RefineParams

    edges = jnp.asarray(header["edges"], jnp.int32)
    rp = RefineParams(**header["refine"])
    num_iters, min_points = int(header["num_iters"]), int(header["min_points"])

    def f(w, *inputs):
        return _fused_finish(edges, rp, num_iters, min_points, interpret, *network.call(w, *inputs))

    return f


def pipelined(items: Iterable, submit: Callable, finish: Callable, depth: int) -> Iterator:
    """``finish(submit(item))`` for each item, in order, with at most ``depth``
    submitted and not yet finished: when the queue is full, the next item is taken,
    then the oldest finished, then the item submitted; the rest finish at the end.
    With ``submit`` = `LoadedEstimator.submit` and ``finish`` = `PendingEstimate.result`,
    the host reads and sends the next frames while the device works on the earlier
    ones; ``depth`` 1 waits for each before sending the next.

    Example:
        >>> outs = list(pipelined(frames, lambda f: est.submit(*f), lambda p: p.result(), 4))
    """
    if depth < 1:
        raise ValueError(f"need depth >= 1, got {depth}")
    queue = collections.deque()
    for item in items:
        if len(queue) == depth:
            yield finish(queue.popleft())
        queue.append(submit(item))
    while queue:
        yield finish(queue.popleft())


class PendingEstimate:
    """A batch submitted to a `LoadedEstimator` (`LoadedEstimator.submit`), whose
    outputs may still be computing on the device. ``result()`` waits for them and
    returns the same dict of numpy outputs as calling the estimator; it can be called
    again (the outputs are kept) and in any order across pending batches."""

    def __init__(
        self, estimator: LoadedEstimator, batch: int, device_out, result: dict | None = None
    ) -> None:
        self._estimator = estimator
        #: how many observations the batch holds
        self.batch = batch
        self._out = device_out
        self._result = result  # known at once for an empty batch

    def result(self) -> dict:
        """Wait for the device and return the outputs (numpy, leading batch axis)."""
        if self._result is None:
            with self._estimator._runtime_errors():
                self._result = self._estimator._outputs(self.batch, self._out)
            self._out = None  # the device buffers are no longer needed
        return self._result


class LoadedEstimator:
    """A loaded artifact. Call it on a batch (numpy or jax arrays) of observations.

    Batches of at most ``pack_max_batch`` (default 16) cross to and from the device as
    one packed float32 buffer each way; larger ones as one transfer per array. The
    weights are compiled into its programs as constants (one program per batch size).
    ``refinement`` says which program refines (`load_estimator`); ``program`` what
    it resolved to ("fused" or "exported", the same for every batch size)."""

    def __init__(
        self,
        header: dict,
        exported,
        weights: list[np.ndarray],
        digest: str,
        network=None,
        refinement: str = "exported",
        interpret: bool = False,
    ) -> None:
        self.header = header
        self.sha256 = digest
        self.refinement = refinement
        self._exported = exported
        self._weights = jax.device_put(list(weights))  # a copy each, no eager programs
        fuse = network is not None and refinement in ("fused", "auto")
        #: what refines every batch: "fused" (the kernel) or "exported"
        self.program = "fused" if fuse else "exported"
        run = _fused_program(header, network, interpret) if fuse else exported.call
        # per-sample output shapes and dtypes (the exported batch axis comes first)
        self._out_specs = [(tuple(a.shape[1:]), a.dtype) for a in exported.out_avals]
        sizes = [int(np.prod(shape)) for shape, _ in self._out_specs]
        self._out_splits = np.cumsum(sizes)[:-1]

        n_pts, n_seg = header["num_points"], header["num_segments"]

        # The weights are constants of the compiled programs, not 98 arguments of each
        # call: on an H100 that took a blocked batch-1 call from 2.07 to 1.71 ms, and a
        # stream from 1.47 to 0.95 ms a frame (dev/probe_call.py, part "paths").
        w = self._weights

        def packed(buf):  # one buffer in, one out (`_pack_inputs`)
            outs = run(w, *_unpack_inputs(buf, n_pts, n_seg))
            return jnp.concatenate([o.reshape(o.shape[0], -1).astype(jnp.float32) for o in outs], 1)

        def call(*inputs):
            return run(w, *inputs)

        # compiled once per batch size; kept in the program store when one is set
        # (the artifact's digest and the refinement settings name what they compute)
        context = f"{digest}:{self.program}:interpret={interpret}"
        self._packed_call = stored_jit(packed, "estimator.packed", context)
        self._call = stored_jit(call, "estimator.call", context)
        self._run = run  # f(weights, *inputs) -> outputs (dev/probe_call.py takes it apart)
        #: batches up to this size travel as one packed buffer each way. On an H100 that
        #: took batch 1 from 2.29 to 1.90 ms, but batch 256 from 12.9 to 14.8 ms (the
        #: host-side copy into one buffer costs more than it saves there).
        self.pack_max_batch = 16

    def __call__(self, points, point_mask, segments, segment_category, segment_mask) -> dict:
        """Inputs with a leading batch axis -> dict of outputs (numpy).

        Fewer points or segments than the artifact's capacity are padded with masked
        slots (which do not change the result); more are refused. The same as
        ``submit(...).result()``."""
        return self.submit(points, point_mask, segments, segment_category, segment_mask).result()

    def submit(
        self, points, point_mask, segments, segment_category, segment_mask
    ) -> PendingEstimate:
        """Start estimating a batch and return at once, without waiting for the device.

        Checks, pads and sends the inputs as ``__call__`` does (bad shapes raise here)
        and dispatches the program; the outputs stay on the device until
        `PendingEstimate.result`. A camera stream can so submit frame i + 1 while
        frame i is still computing: the host's side of a call and the device's work
        overlap instead of adding up. Batches up to ``pack_max_batch`` are copied here,
        so their arrays can be reused at once; larger ones may be read in place (no
        copy, on a CPU), so leave those unchanged until ``result()``.

        Example:
            >>> pending = [est.submit(*frame) for frame in frames[:4]]
            >>> outs = [p.result() for p in pending]
        """
        batch, args = self._checked_inputs(
            points, point_mask, segments, segment_category, segment_mask
        )
        if batch == 0:  # nothing to estimate: empty outputs, no device call
            empty = [np.zeros((0, *shape), dtype) for shape, dtype in self._out_specs]
            return PendingEstimate(self, 0, None, dict(zip(OUTPUT_NAMES, empty, strict=True)))
        # numpy goes straight into the compiled call, which copies it to the device
        # itself (a `jax.device_put` first cost 0.09 ms more a call on 2 CPU cores), and
        # the copy back is queued behind the program at once, so `result()` waits for
        # the device once instead of for the program and then for a copy
        with self._runtime_errors():
            if batch > self.pack_max_batch:  # one transfer per array (large batches)
                out = tuple(self._call(*args))
            else:  # one transfer each way: each array's own cost ~0.04 ms on an H100
                out = self._packed_call(_pack_inputs(args))
            for o in out if isinstance(out, tuple) else (out,):
                o.copy_to_host_async()
        return PendingEstimate(self, batch, out)

    def stream(self, frames: Iterable, depth: int = 4) -> Iterator[dict]:
        """The outputs of each of ``frames`` (tuples of the five inputs, as for a call),
        in order, with up to ``depth`` batches in flight (`submit`, `pipelined`).
        ``frames`` is read one frame ahead (the next is taken while the oldest in flight
        finishes), not all at once, so it may be a generator that grabs frames from a
        camera or reads them from files.

        Example:
            >>> for out in est.stream(camera_frames(), depth=4):
            ...     use(out["x"])
        """
        return pipelined(frames, lambda f: self.submit(*f), PendingEstimate.result, depth)

    def _checked_inputs(self, points, point_mask, segments, segment_category, segment_mask):
        """(batch, the five inputs as numpy of the artifact's dtypes and slot counts)."""
        h = self.header
        points, point_mask = _pad_slots((points, point_mask), h["num_points"], "points")
        segments, segment_category, segment_mask = _pad_slots(
            (segments, segment_category, segment_mask), h["num_segments"], "segments"
        )
        want = {
            "points": (h["num_points"], 3),
            "point_mask": (h["num_points"],),
            "segments": (h["num_segments"], 2, 3),
            "segment_category": (h["num_segments"],),
            "segment_mask": (h["num_segments"],),
        }
        args = [points, point_mask, segments, segment_category, segment_mask]
        dtypes = (np.float32, bool, np.float32, np.int32, bool)
        batch = None
        out_args = []
        for name, a, dt in zip(INPUT_NAMES, args, dtypes, strict=True):
            a = np.asarray(a, dt)  # no copy when it already has that dtype
            if a.ndim != len(want[name]) + 1 or a.shape[1:] != want[name]:
                raise ArtifactError(
                    f"{name}: expected shape (batch, {', '.join(map(str, want[name]))}), got "
                    f"{a.shape}; this artifact was exported for {h['num_points']} points and "
                    f"{h['num_segments']} segments"
                )
            if batch is not None and a.shape[0] != batch:
                raise ArtifactError(f"{name}: batch {a.shape[0]} differs from {batch}")
            batch = a.shape[0]
            out_args.append(a)
        return batch, out_args

    @contextlib.contextmanager
    def _runtime_errors(self):
        """Turn a failure of the compiled program (at dispatch, or when its outputs are
        read) into an `ArtifactError` that says what to do about it."""
        try:
            yield
        except jax.errors.JaxRuntimeError as e:
            if self.program == "fused":
                raise ArtifactError(
                    f"the fused refinement kernel failed on this device "
                    f"({str(e).splitlines()[0]}); load the artifact with "
                    "refinement='exported' (s2g estimate --refinement exported)"
                ) from e
            made = self.header.get("jax_version", "?")
            raise ArtifactError(
                f"this artifact's compiled function (exported with jax {made}) failed to "
                f"compile or run on jax {jax.__version__} ({str(e).splitlines()[0]}); re-export "
                "its weights with this jax: `s2g export --artifact OLD.s2g --out NEW.s2g`"
            ) from e

    def _outputs(self, batch: int, device_out) -> dict:
        """Numpy outputs from what a submitted program returned (waits for it)."""
        # np.asarray reads the copy `submit` queued (`jax.device_get` would walk the
        # outputs as a pytree: 0.08 ms more a call on 2 CPU cores)
        if isinstance(device_out, tuple):  # the large-batch path: one array per output
            return dict(zip(OUTPUT_NAMES, (np.asarray(o) for o in device_out), strict=True))
        parts = np.split(np.asarray(device_out), self._out_splits, axis=1)
        outs = [
            p.reshape(batch, *shape).astype(dtype)
            for p, (shape, dtype) in zip(parts, self._out_specs, strict=True)
        ]
        return dict(zip(OUTPUT_NAMES, outs, strict=True))

    @property
    def weights(self) -> list[np.ndarray]:
        """The network weights as stored (the leaves of its parameter pytree, in
        `jax.tree_util` order); `s2g export --artifact` re-exports them."""
        return [np.asarray(w) for w in self._weights]


def load_estimator(path: str, refinement: str = "auto", interpret: bool = False) -> LoadedEstimator:
    """Load an artifact written by `export_estimator`, checking its integrity.

    ``refinement``: ``"exported"`` runs the artifact's own program (any platform);
    ``"fused"`` runs its exported network, then `geometry.refine_fused`'s one-kernel
    refinement with the artifact's settings: GPUs only, or anywhere with
    ``interpret=True`` (Pallas's interpreter; slow, for tests). The two agree up to
    the order of floating-point sums. ``"auto"`` (default): ``"fused"`` where it can
    run (a GPU, or ``interpret``, and an artifact with its network program), else
    ``"exported"``. Until 2026-12-21 auto kept the exported program for batches up
    to 16, where the kernel at 4 warps was slower; with the small-batch settings of
    `refine_fused` since then it is faster at batch 1 too (0.81 against 1.10 ms per
    call on an H100, docs/benchmarks.md). The kernel compiles more slowly: a batch-1
    program took 13-18 s on an H100 or H200 against 6-7 s for the exported one
    (`dev/probe_compile.py`; 65-71 s before 2026-12-25, when the kernel kept slot
    data in registers), so a short run that calls the estimator a few times in a
    fresh process is faster with ``"exported"``.

    Example:
        >>> est = load_estimator("s2g_jax/assets/tshirt_short_full.s2g")
        >>> est(points, point_mask, segments, segment_category, segment_mask)["x"]

    Raises:
        FileNotFoundError: no file at ``path``.
        ArtifactError: not an estimator artifact, unknown version, or a checksum
            mismatch (corrupt or truncated file); ``"fused"`` on an artifact made
            before it carried its network as a program of its own.
        ValueError: an unknown ``refinement``, or ``"fused"`` off a GPU without
            ``interpret``.
    """
    if refinement not in REFINEMENTS:
        raise ValueError(f"refinement must be one of {REFINEMENTS}, got {refinement!r}")
    if refinement == "fused" and not interpret and jax.default_backend() != "gpu":
        raise ValueError(
            "refinement='fused' runs a Triton kernel and needs a GPU; this jax's default "
            f"backend is {jax.default_backend()!r}; use refinement='exported' "
            "(`--refinement exported`), or interpret=True to run it here, slowly"
        )
    if not os.path.exists(path):
        raise FileNotFoundError(
            f"{path}: no estimator artifact (make one with `s2g export`; the shipped models "
            "are `s2g_jax.assets.estimator_asset()`, `--artifact shipped` / `shipped-long` "
            "for `s2g estimate`)"
        )
    try:
        z = read_npz(path)
    except NpzError as e:
        raise ArtifactError(
            f"{path}: not an s2g_jax estimator artifact, {e.reason}; make one with `s2g export`"
        ) from e
    if not {"header", "exported", "sha256"} <= set(z):
        raise ArtifactError(f"{path}: not an s2g_jax estimator artifact")
    hbytes, blob, digest = z["header"].tobytes(), z["exported"].tobytes(), z["sha256"].tobytes()
    net_blob = z["exported_network"].tobytes() if "exported_network" in z else b""
    weights = [z[k] for k in sorted(f for f in z if f.startswith("w"))]
    try:
        digest = digest.decode()
    except UnicodeDecodeError:
        digest = ""  # a damaged checksum entry: the comparison below refuses the file
    if _digest(hbytes, blob, weights, net_blob) != digest:
        raise ArtifactError(f"{path}: checksum mismatch, the artifact is corrupt; export it again")
    header = json.loads(hbytes)
    if header.get("format") != "s2g_jax estimator" or header.get("version") != ARTIFACT_VERSION:
        raise ArtifactError(
            f"{path}: artifact version {header.get('version')} is not supported "
            f"(this s2g_jax reads version {ARTIFACT_VERSION})"
        )
    if bool(header.get("network_program")) != bool(net_blob):
        raise ArtifactError(f"{path}: its header and its programs disagree; export it again")
    if refinement == "fused" and not net_blob:
        raise ArtifactError(
            f"{path} has no network program of its own (made before they were added); "
            "re-export it for refinement='fused': `s2g export --artifact OLD.s2g --out NEW.s2g`"
        )
    can_fuse = bool(net_blob) and (interpret or jax.default_backend() == "gpu")
    wants_network = refinement == "fused" or (refinement == "auto" and can_fuse)
    try:
        exported = jax.export.deserialize(bytearray(blob))
        network = jax.export.deserialize(bytearray(net_blob)) if wants_network else None
    except Exception as e:
        raise ArtifactError(f"{path}: the compiled function cannot be loaded ({e})") from e
    return LoadedEstimator(header, exported, weights, digest, network, refinement, interpret)
