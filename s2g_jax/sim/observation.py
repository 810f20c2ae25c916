"""Observations (P, S) of a simulated garment, two ways, with domain randomization.

* **Image path** (what a real cell does): render depth, garment mask and seam-line
  images; extract 2D seam segments with OpenCV (`extract_seam_segments`); build P and
  S by Eq. 2-4 (`observation_from_images`, also the real cell's front end).
* **Fast path** (training batches on the fly, all in JAX): render the views at a
  lower resolution, back-project the masked depth as above, and take as seam segments
  the pieces of the seam polylines (about 2.5 cm each, like the Hough segments) that
  a view sees, cut to their visible part and back-projected through the same depth.

Both paths share the randomization (`Randomization`): viewpoint clipping, random
occluders, depth noise and holes, calibration error, seam segment dropping, endpoint
jitter and category flipping. Observation dicts carry ``points`` (Np, 3),
``point_mask``, ``point_view`` (Np,) and ``segments`` (Ns, 2, 3),
``segment_category``, ``segment_mask``, ``segment_view`` (Ns,).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape
from s2g_jax.geometry.camera import (
    Camera,
    backproject_depth,
    compact,
    pixels_to_world,
    project,
    sample_depth,
)
from s2g_jax.geometry.seam_lines import HoughConfig, extract_seam_segments
from s2g_jax.program_store import stored_jit
from s2g_jax.sim.cameras import CameraRig, SensorModel, noisy_depth, perturb_cameras
from s2g_jax.sim.render import GarmentGeometry, Solids, Views, render_views


@struct.dataclass
class Randomization:
    """Domain-randomization knobs; every field is traced (a sweep does not recompile).

    Attributes:
        clip_prob: () chance that a view is cropped to a random sub-rectangle.
        clip_min_fraction: () a cropped view keeps at least this share of its width
            and of its height.
        occluder_prob: () chance that each random occluder (a capsule floating over
            the board, standing in for hands, tools, cables) is present.
        occluder_min_radius, occluder_max_radius: () their radius range (m).
        segment_drop: () chance that a seam segment is dropped.
        endpoint_jitter: () std of the Gaussian noise on segment endpoints (m).
        label_flip: () chance that a segment's category is replaced by another one.
        sensor: depth noise, holes and calibration error (`SensorModel`).
    """

    clip_prob: jax.Array | float = 0.3
    clip_min_fraction: jax.Array | float = 0.6
    occluder_prob: jax.Array | float = 0.3
    occluder_min_radius: jax.Array | float = 0.02
    occluder_max_radius: jax.Array | float = 0.06
    segment_drop: jax.Array | float = 0.1
    endpoint_jitter: jax.Array | float = 0.002
    label_flip: jax.Array | float = 0.05
    sensor: SensorModel = struct.field(
        default_factory=lambda: SensorModel(
            hole_rate=0.01, pose_rot_std=0.002, pose_trans_std=0.002
        )
    )


def no_randomization() -> Randomization:
    """Every knob off: exact depth, no crops, occluders, drops, jitter or flips."""
    return Randomization(
        0.0, 1.0, 0.0, 0.02, 0.06, 0.0, 0.0, 0.0, SensorModel(0.0, 0.0, 0.0, 0.0, 0.0)
    )


@struct.dataclass
class SceneDraw:
    """The random draws of one observation, shared by both paths.

    Attributes:
        solids: occluders including the random capsules.
        windows: (K, 4) int32 view crops (u0, v0, u1, v1).
        believed: the calibration used to back-project (cameras with a leading K axis).
    """

    solids: Solids
    windows: jax.Array
    believed: Camera


def draw_scene(
    key: jax.Array, rig: CameraRig, solids: Solids, rand: Randomization, num_occluders: int = 2
) -> SceneDraw:
    """Random occluders, view crops and calibration error for one observation."""
    ko, kc, kp = jax.random.split(key, 3)
    k1, k2, k3, k4, k5 = jax.random.split(ko, 5)
    n = num_occluders
    centre = jax.random.uniform(
        k1, (n, 3), minval=jnp.array([-0.35, -0.30, 0.05]), maxval=jnp.array([0.35, 0.30, 0.40])
    )
    axis = jax.random.normal(k2, (n, 3))
    axis = axis / jnp.maximum(jnp.linalg.norm(axis, axis=-1, keepdims=True), 1e-9)
    half = 0.10 * jax.random.uniform(k3, (n, 1))
    radius = jax.random.uniform(
        k4, (n,), minval=rand.occluder_min_radius, maxval=rand.occluder_max_radius
    )
    present = jax.random.uniform(k5, (n,)) < rand.occluder_prob
    solids = solids.with_capsules(centre - half * axis, centre + half * axis, radius, present)

    kk = rig.num_views
    kq, kf, ko2 = jax.random.split(kc, 3)
    crop = jax.random.uniform(kq, (kk,)) < rand.clip_prob
    size = rig.sensor_size.astype(jnp.float32)
    frac = jax.random.uniform(kf, (kk, 2), minval=rand.clip_min_fraction, maxval=1.0)
    keep = jnp.where(crop[:, None], frac, 1.0) * size
    start = jax.random.uniform(ko2, (kk, 2)) * (size - keep)
    windows = jnp.concatenate([start, start + keep], axis=1).round().astype(jnp.int32)
    believed = perturb_cameras(kp, rig.cams, rand.sensor)
    return SceneDraw(solids=solids, windows=windows, believed=believed)


def render_scene(
    rig: CameraRig,
    x: jax.Array,
    geometry: GarmentGeometry,
    draw: SceneDraw,
    tile: int = 32,
) -> Views:
    """`render_views` of mesh positions x (V, 3) with the draw's occluders and crops."""
    return render_views(rig, x, geometry, draw.solids, tile, windows=draw.windows)


def segment_depth(
    depth: jax.Array,
    mask: jax.Array,
    max_spread: jax.Array | float = 0.01,
    min_support: int = 3,
) -> jax.Array:
    """Depth maps (K, H, W) for reading seam endpoints.

    A garment pixel keeps its own depth. Any other pixel (a seam on the garment's
    outline often rounds to one just off it) takes the median garment depth of its
    3 x 3 neighbourhood, provided at least ``min_support`` of those pixels are garment
    and their interquartile range is within ``max_spread`` (m): a neighbourhood split
    between two surfaces gives no reading (0).
    """
    g = mask & (depth > 0)
    vals = jnp.where(g, depth, jnp.inf)
    pad = jnp.pad(vals, ((0, 0), (1, 1), (1, 1)), constant_values=jnp.inf)
    h, w = depth.shape[1:]
    shifted = [pad[:, i : i + h, j : j + w] for i in range(3) for j in range(3)]
    # (K, 9, H, W), non-garment (inf) last. A sorting network of elementwise min/max:
    # the same values as jnp.sort over that axis, which on a CPU took 120 of the 195 ms
    # of one four-view observation (2 cores, the servo loop's half-resolution rig).
    srt = jnp.stack(_network_sort(shifted), 1)
    n = jnp.sum(jnp.isfinite(srt), axis=1)

    def at(idx):
        return jnp.take_along_axis(srt, jnp.maximum(idx, 0)[:, None], axis=1)[:, 0]

    med, q1, q3 = at((n - 1) // 2), at((n - 1) // 4), at(3 * (n - 1) // 4)
    ok = (n >= min_support) & (q3 - q1 <= max_spread)
    return jnp.where(g, depth, jnp.where(ok, med, 0.0))


def _odd_even_merge_pairs(n: int) -> list[tuple[int, int]]:
    """Batcher's odd-even merge sorting network for ``n`` inputs: compare-exchange
    pairs (i, j), i < j, applied in order. Built for the next power of two; pairs that
    reach past ``n`` are dropped, which is exact when the missing inputs count as +inf.
    """
    t = 1 << max(n - 1, 0).bit_length()
    pairs, p = [], 1
    while p < t:
        k = p
        while k >= 1:
            for j in range(k % p, t - k, 2 * k):
                for i in range(min(k, t - j - k)):
                    if (i + j) // (2 * p) == (i + j + k) // (2 * p) and i + j + k < n:
                        pairs.append((i + j, i + j + k))
            k //= 2
        p *= 2
    return pairs


def _network_sort(xs: list[jax.Array]) -> list[jax.Array]:
    """Elementwise ascending sort of equally shaped arrays (no NaN): out[0] is the
    smallest of ``xs`` at each element."""
    xs = list(xs)
    for i, j in _odd_even_merge_pairs(len(xs)):
        xs[i], xs[j] = jnp.minimum(xs[i], xs[j]), jnp.maximum(xs[i], xs[j])
    return xs


#: Where along a segment (from each end inward) an endpoint may be read from.
ENDPOINT_STEPS = (0.0, 0.15, 0.3)


def backproject_segments_robust(
    cam: Camera, seg_depth: jax.Array, segments_uv: jax.Array, segment_mask: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Eq. 4 for one view, reading each endpoint's depth from `segment_depth`; an
    endpoint without a reading is moved inward along its segment (`ENDPOINT_STEPS`)
    until one has. segments_uv: (J, 2, 2) -> world segments (J, 2, 3), valid (J,)."""
    j = segments_uv.shape[0]
    a, b = segments_uv[:, 0], segments_uv[:, 1]
    steps = jnp.asarray(ENDPOINT_STEPS, jnp.float32)[None, :, None]
    cand = jnp.stack(
        [a[:, None] + steps * (b - a)[:, None], b[:, None] + steps * (a - b)[:, None]], 1
    )
    n = len(ENDPOINT_STEPS)
    d, ok = sample_depth(cam, seg_depth, cand.reshape(-1, 2))
    d, ok = d.reshape(j, 2, n), ok.reshape(j, 2, n)
    pick = jnp.argmax(ok, axis=-1)  # first candidate with a reading
    uv = jnp.take_along_axis(cand, pick[..., None, None], axis=2)[:, :, 0]
    dd = jnp.take_along_axis(d, pick[..., None], axis=2)[..., 0]
    valid = segment_mask & jnp.all(jnp.any(ok, -1), -1)
    pts = pixels_to_world(cam, uv.reshape(-1, 2), dd.reshape(-1)).reshape(j, 2, 3)
    return jnp.where(valid[:, None, None], pts, 0.0), valid


def _fuse_points(cams: Camera, depth, mask, num_points: int, key):
    pts, ok = jax.vmap(backproject_depth)(cams, depth, mask)
    k = depth.shape[0]
    view = jnp.broadcast_to(jnp.arange(k)[:, None], ok.shape).astype(jnp.float32)
    vals = jnp.concatenate([pts, view[..., None]], -1).reshape(-1, 4)
    out, m = compact(vals, ok.reshape(-1), num_points, key)
    return out[:, :3], m, out[:, 3].astype(jnp.int32)


def _fuse_segments(cams: Camera, seg_depth, segments_uv, categories, seg_mask, num_segments, key):
    seg, ok = jax.vmap(backproject_segments_robust)(cams, seg_depth, segments_uv, seg_mask)
    k, j = ok.shape
    view = jnp.broadcast_to(jnp.arange(k)[:, None], (k, j))
    idx, m = compact(jnp.arange(k * j), ok.reshape(-1), num_segments, key)
    seg = jnp.where(m[:, None, None], seg.reshape(-1, 2, 3)[idx], 0.0)
    cat = jnp.where(m, categories.reshape(-1)[idx], 0).astype(jnp.int32)
    return seg, cat, m, jnp.where(m, view.reshape(-1)[idx], 0).astype(jnp.int32)


def randomize_segments(
    key: jax.Array, obs: dict, rand: Randomization, num_categories: int
) -> dict[str, jax.Array]:
    """Drop, jitter and relabel the seam segments of an observation (returns a copy)."""
    kd, kj, kf, kc = jax.random.split(key, 4)
    n = obs["segment_mask"].shape[0]
    keep = obs["segment_mask"] & (jax.random.uniform(kd, (n,)) >= rand.segment_drop)
    seg = obs["segments"] + rand.endpoint_jitter * jax.random.normal(kj, (n, 2, 3))
    flip = jax.random.uniform(kf, (n,)) < rand.label_flip
    other = (obs["segment_category"] + jax.random.randint(kc, (n,), 1, max(num_categories, 2))) % (
        num_categories
    )
    cat = jnp.where(flip & (num_categories > 1), other, obs["segment_category"])
    out = dict(obs)
    out["segments"] = jnp.where(keep[:, None, None], seg, 0.0)
    out["segment_category"] = jnp.where(keep, cat, 0).astype(jnp.int32)
    out["segment_mask"] = keep
    return out


def observation_from_images(
    key: jax.Array,
    cams: Camera,
    depth: jax.Array,
    mask: jax.Array,
    segments_uv: jax.Array,
    segment_category: jax.Array,
    segment_mask: jax.Array,
    num_points: int,
    num_segments: int,
) -> dict[str, jax.Array]:
    """P and S from calibrated RGB-D views (Eq. 2-4): the real cell's front end.

    Args:
        key: PRNG key for the subsets kept when there are more points or segments
            than the capacities.
        cams: calibration, a `Camera` with a leading view axis K.
        depth: (K, H, W) depth (m), 0 or NaN for holes. mask: (K, H, W) bool garment.
        segments_uv: (K, J, 2, 2) 2D seam segment endpoints (pixels);
        segment_category: (K, J) int; segment_mask: (K, J) bool.
        num_points, num_segments: static capacities.

    Returns:
        The observation dict (see the module docstring).
    """
    shp = check_shape("depth", depth, ("K", "H", "W"))
    check_shape("mask", mask, (shp["K"], shp["H"], shp["W"]))
    check_shape("segments_uv", segments_uv, (shp["K"], "J", 2, 2))
    check_shape("cams.K", cams.K, (shp["K"], 3, 3))
    depth = jnp.where(jnp.isfinite(depth), depth, 0.0)
    kp, ks = jax.random.split(key)
    pts, pm, pv = _fuse_points(cams, depth, mask, num_points, kp)
    sd = segment_depth(depth, mask)
    seg, cat, sm, sv = _fuse_segments(
        cams, sd, segments_uv, segment_category, segment_mask, num_segments, ks
    )
    return {
        "points": pts,
        "point_mask": pm,
        "point_view": pv,
        "segments": seg,
        "segment_category": cat,
        "segment_mask": sm,
        "segment_view": sv,
    }


def sensor_images(key: jax.Array, views: Views, sensor: SensorModel) -> tuple[jax.Array, jax.Array]:
    """What the sensors report of rendered views: noisy depth with holes, and the
    garment mask without the holes."""
    depth = noisy_depth(key, views.depth, sensor)
    return depth, views.mask & (depth > 0)


def _sensed_views(key, rig, x, geometry, solids, rand, num_occluders, tile):
    """Random draw, rendered views, and what the sensors report of them."""
    kd, kn = jax.random.split(key)
    draw = draw_scene(kd, rig, solids, rand, num_occluders)
    views = render_scene(rig, x, geometry, draw, tile)
    depth, mask = sensor_images(kn, views, rand.sensor)
    return draw, views, depth, mask


def visible_pieces(
    rig: CameraRig,
    x: jax.Array,
    geometry: GarmentGeometry,
    views: Views,
    min_visible: jax.Array | float = 0.5,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """The seam pieces each view sees, as 2D segments (the fast path's seam detector).

    A piece counts when at least ``min_visible`` of its samples are visible; its
    segment runs from its first to its last visible sample.

    Returns:
        segments_uv: (K, G, 2, 2) pixels; category: (K, G) int; mask: (K, G) bool.
    """
    g = geometry.piece_first.shape[0]
    q = geometry.seam_a.shape[0]
    idx = jnp.arange(q)
    piece = jnp.where(geometry.seam_piece >= 0, geometry.seam_piece, g)
    count = jax.ops.segment_sum(jnp.ones(q), piece, g + 1)[:g]
    sp = geometry.seam_points(x)

    def one(cam, vis):
        seen = jax.ops.segment_sum(vis.astype(jnp.float32), piece, g + 1)[:g]
        first = jax.ops.segment_min(jnp.where(vis, idx, q), piece, g + 1)[:g]
        last = jax.ops.segment_max(jnp.where(vis, idx, -1), piece, g + 1)[:g]
        ok = geometry.piece_valid & (seen >= min_visible * jnp.maximum(count, 1)) & (last > first)
        ends = jnp.stack([sp[jnp.clip(first, 0, q - 1)], sp[jnp.clip(last, 0, q - 1)]], 1)
        uv, z = project(cam, ends.reshape(-1, 3))
        return uv.reshape(g, 2, 2), ok & jnp.all(z.reshape(g, 2) > cam.near, -1)

    uv, ok = jax.vmap(one)(rig.cams, views.seam_visible)
    cat = jnp.broadcast_to(geometry.piece_category, ok.shape)
    return jnp.where(ok[..., None, None], uv, 0.0), cat, ok


def fast_observation(
    key: jax.Array,
    rig: CameraRig,
    x: jax.Array,
    geometry: GarmentGeometry,
    solids: Solids,
    rand: Randomization,
    num_points: int,
    num_segments: int,
    num_categories: int,
    num_occluders: int = 2,
    tile: int = 16,
) -> dict[str, jax.Array]:
    """One randomized observation of mesh positions x (V, 3), all in JAX.

    ``rig`` is usually a reduced-resolution rig (``make_rig(scale=0.5)``). jit and
    vmap over worlds at the call site.

    Example:
        >>> obs = fast_observation(key, make_rig(scale=0.5), x, geo, cell_solids(q=q),
        ...                        Randomization(), 2048, 64, 3)
    """
    kv, ko, kr = jax.random.split(key, 3)
    draw, views, depth, mask = _sensed_views(
        kv, rig, x, geometry, solids, rand, num_occluders, tile
    )
    seg_uv, cat, seg_ok = visible_pieces(rig, x, geometry, views)
    obs = observation_from_images(
        ko, draw.believed, depth, mask, seg_uv, cat, seg_ok, num_points, num_segments
    )
    return randomize_segments(kr, obs, rand, num_categories)


_render_images = stored_jit(
    jax.jit(_sensed_views, static_argnames=("num_occluders", "tile")), "observation.render"
)


#: `observation_from_images` as one compiled program (op by op, each of its small ops
#: would compile on its own): `image_observation`'s and `s2g estimate`'s front end.
observation_from_images_jit = jax.jit(
    observation_from_images, static_argnames=("num_points", "num_segments")
)
_randomize = jax.jit(randomize_segments, static_argnames=("num_categories",))


def image_observation(
    key: jax.Array,
    rig: CameraRig,
    x: jax.Array,
    geometry: GarmentGeometry,
    solids: Solids,
    rand: Randomization,
    num_points: int,
    num_segments: int,
    num_categories: int,
    num_occluders: int = 2,
    tile: int = 32,
    hough: HoughConfig = HoughConfig(),
    segments_per_view: int = 48,
) -> tuple[dict[str, jax.Array], Views]:
    """One randomized observation by the image path: JAX rendering, OpenCV seam
    extraction on the host, Eq. 2-4 in JAX. Not jit-able as a whole (OpenCV).

    Returns the observation dict and the rendered views (for pictures and checks).
    """
    k1, k2, k3 = jax.random.split(key, 3)
    draw, views, depth, mask = _render_images(
        k1, rig, x, geometry, solids, rand, num_occluders=num_occluders, tile=tile
    )
    seams = np.asarray(views.seams)
    found = [extract_seam_segments(s, num_categories, segments_per_view, hough) for s in seams]
    uv, cat, ok = (np.stack([f[i] for f in found]) for i in range(3))  # host arrays, to jit
    obs = observation_from_images_jit(
        k2,
        draw.believed,
        depth,
        mask,
        uv,
        cat,
        ok,
        num_points=num_points,
        num_segments=num_segments,
    )
    return _randomize(k3, obs, rand, num_categories=num_categories), views


def seam_accuracy(
    obs: dict, seam_points: np.ndarray, seam_category: np.ndarray, seen: np.ndarray
) -> dict[str, float]:
    """How well an observation's seam segments match the true seams (NumPy, float64).

    Args:
        obs: observation dict. seam_points: (Q, 3) true seam samples; seam_category:
            (Q,); seen: (Q,) bool, samples visible in at least one view.

    Returns:
        endpoint_median_mm, endpoint_p95_mm: distance of segment endpoints to the
        nearest true seam sample of the same category; within_5mm: share of points
        along the segments (9 per segment) within 5 mm of their seam; recall: share
        of the seen seam samples within 5 mm of a segment of their category.
    """
    m = np.asarray(obs["segment_mask"])
    seg = np.asarray(obs["segments"], np.float64)[m]
    cat = np.asarray(obs["segment_category"])[m]
    sp, sc = np.asarray(seam_points, np.float64), np.asarray(seam_category)
    if not len(seg):
        return {
            "endpoint_median_mm": np.nan,
            "endpoint_p95_mm": np.nan,
            "within_5mm": 0.0,
            "recall": 0.0,
        }
    t = np.linspace(0, 1, 9)[None, :, None]
    along = seg[:, None, 0] * (1 - t) + seg[:, None, 1] * t  # (J, 9, 3)
    d_along = np.full(along.shape[:2], np.inf)
    covered = np.zeros(len(sp), bool)
    for c in np.unique(cat):
        mine, pts = cat == c, sp[sc == c]
        if not len(pts):
            continue
        d = np.linalg.norm(along[mine][:, :, None] - pts[None, None], axis=-1)  # (j, 9, q)
        d_along[mine] = d.min(-1)
        a, b = seg[mine, 0], seg[mine, 1]  # true samples near any segment of category c
        ab = b - a
        tt = np.clip(
            np.einsum("qjd,jd->qj", pts[:, None] - a[None], ab)
            / np.maximum((ab**2).sum(-1), 1e-12),
            0,
            1,
        )
        dist = np.linalg.norm(pts[:, None] - (a[None] + tt[..., None] * ab[None]), axis=-1)
        covered[np.nonzero(sc == c)[0]] = dist.min(1) <= 0.005
    ends = d_along[:, [0, -1]].ravel() * 1000
    seen = np.asarray(seen, bool)
    return {
        "endpoint_median_mm": float(np.median(ends)),
        "endpoint_p95_mm": float(np.percentile(ends, 95)),
        "within_5mm": float(np.mean(d_along <= 0.005)),
        "recall": float(covered[seen].mean()) if seen.any() else 0.0,
    }
