"""Pinhole RGB-D cameras: projection, depth back-projection (Eq. 2), multi-view point
fusion (Eq. 3) and back-projection of 2D seam segments (Eq. 4).

Pixel convention: pixel (u, v) has its centre at integer coordinates (u = column,
v = row), the same as OpenCV's ``projectPoints``. Depth is the z coordinate in the
camera frame (metres), as RGB-D sensors report it.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape


@struct.dataclass
class Camera:
    """A calibrated pinhole camera.

    Attributes:
        K: (3, 3) float, intrinsics [[fx, s, cx], [0, fy, cy], [0, 0, 1]] (pixels).
        R: (3, 3) float, rotation camera -> world (columns are the camera axes in world).
        t: (3,) float, camera centre in world coordinates (m).
        near: () float, smallest valid depth (m).
        far: () float, largest valid depth (m).
    """

    K: jax.Array
    R: jax.Array
    t: jax.Array
    near: jax.Array | float = 0.1
    far: jax.Array | float = 6.0


def make_camera(K, R, t, near: float = 0.1, far: float = 6.0) -> Camera:
    """Build a `Camera` from concrete values, checking them.

    Raises ValueError for: wrong shapes, non-finite values, non-positive focal lengths,
    a K whose last row is not [0, 0, 1], an R that is not a rotation (orthonormal with
    det +1, to 1e-4), or near/far not 0 < near < far.

    Example:
        >>> cam = make_camera(np.diag([390.0, 390.0, 1.0]), np.eye(3), np.zeros(3))
    """
    K = np.asarray(K, np.float64)
    R = np.asarray(R, np.float64)
    t = np.asarray(t, np.float64)
    if K.shape != (3, 3) or R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(
            f"camera: K, R, t must be (3,3), (3,3), (3,); got {K.shape}, {R.shape}, {t.shape}"
        )
    for n, a in (("K", K), ("R", R), ("t", t)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"camera: {n} has non-finite entries (NaN or inf): {a.tolist()}")
    if not (K[0, 0] > 0 and K[1, 1] > 0):
        raise ValueError(f"camera: focal lengths must be positive, got fx={K[0, 0]}, fy={K[1, 1]}")
    if not np.allclose(K[2], [0, 0, 1]) or K[1, 0] != 0:
        raise ValueError(f"camera: K must be upper triangular, last row [0, 0, 1]: {K.tolist()}")
    if not np.allclose(R.T @ R, np.eye(3), atol=1e-4) or np.linalg.det(R) < 0:
        raise ValueError("camera: R must be a rotation matrix (orthonormal, det +1)")
    if not (0 < near < far and np.isfinite(far)):
        raise ValueError(f"camera: need 0 < near < far, got near={near}, far={far}")
    return Camera(
        K=jnp.asarray(K, jnp.float32),
        R=jnp.asarray(R, jnp.float32),
        t=jnp.asarray(t, jnp.float32),
        near=jnp.float32(near),
        far=jnp.float32(far),
    )


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """(3, 3) rotation camera -> world for a camera at ``eye`` looking at ``target``.

    Camera axes follow OpenCV: x right, y down, z forward (the viewing direction).
    """
    eye, target, up = (np.asarray(a, np.float64) for a in (eye, target, up))
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, up)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x /= np.linalg.norm(x)
    y = np.cross(z, x)
    return np.stack([x, y, z], axis=1)


def _k_inverse(K: jax.Array) -> jax.Array:
    fx, s, cx = K[0, 0], K[0, 1], K[0, 2]
    fy, cy = K[1, 1], K[1, 2]
    return jnp.array(
        [
            [1 / fx, -s / (fx * fy), (s * cy - cx * fy) / (fx * fy)],
            [0.0, 1 / fy, -cy / fy],
            [0.0, 0.0, 1.0],
        ],
        dtype=K.dtype,
    )


def project(cam: Camera, points: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Project world points into the image.

    Args:
        cam: the camera.
        points: (N, 3) float, world coordinates (m).

    Returns:
        uv: (N, 2) float, pixel coordinates (u = column, v = row); 0 where invalid.
        depth: (N,) float, camera-frame z (m); points at or behind the camera get
            depth <= 0 and uv 0, never inf.

    Example:
        >>> uv, z = project(cam, jnp.array([[0.0, 0.0, 1.0]]))
    """
    check_shape("points", points, (None, 3))
    pc = (points - cam.t) @ cam.R  # world -> camera: R^T (p - t), row form
    z = pc[:, 2]
    ok = z > 1e-9
    zs = jnp.where(ok, z, 1.0)
    h = pc @ cam.K.T
    uv = jnp.where(ok[:, None], h[:, :2] / zs[:, None], 0.0)
    return uv, z


def backproject_depth(
    cam: Camera, depth: jax.Array, mask: jax.Array | None = None
) -> tuple[jax.Array, jax.Array]:
    """Back-project every pixel of a depth map to world coordinates (Eq. 2).

    A pixel gives a point only if it is in ``mask`` and its depth is finite and within
    [cam.near, cam.far]; others (0, negative, NaN, out of range) are flagged invalid
    and their point set to 0, never to the camera centre.

    Args:
        cam: the camera.
        depth: (H, W) float, camera-frame z per pixel (m).
        mask: (H, W) bool, garment pixels; None for all pixels.

    Returns:
        points: (H * W, 3) float, row-major pixel order.
        valid: (H * W,) bool.

    Example:
        >>> pts, ok = backproject_depth(cam, depth, garment_mask)
    """
    hw = check_shape("depth", depth, ("H", "W"))
    if mask is not None:
        check_shape("mask", mask, (hw["H"], hw["W"]))
    h, w = hw["H"], hw["W"]
    rows, cols = jnp.arange(h, dtype=depth.dtype), jnp.arange(w, dtype=depth.dtype)
    v, u = jnp.meshgrid(rows, cols, indexing="ij")
    uv = jnp.stack([u.ravel(), v.ravel()], axis=-1)
    d = depth.ravel()
    valid = _depth_ok(cam, d)
    if mask is not None:
        valid = valid & mask.ravel().astype(bool)
    pts = pixels_to_world(cam, uv, jnp.where(valid, d, 0.0))
    return jnp.where(valid[:, None], pts, 0.0), valid


def _depth_ok(cam: Camera, d: jax.Array) -> jax.Array:
    return jnp.isfinite(d) & (d >= cam.near) & (d <= cam.far)


def pixels_to_world(cam: Camera, uv: jax.Array, depth: jax.Array) -> jax.Array:
    """(N, 3) world points of pixels uv: (N, 2) at camera-frame depths depth: (N,)."""
    check_shape("uv", uv, ("N", 2))
    check_shape("depth", depth, ("N",))
    rays = jnp.concatenate([uv, jnp.ones_like(uv[:, :1])], axis=-1) @ _k_inverse(cam.K).T
    return (rays * depth[:, None]) @ cam.R.T + cam.t


def sample_depth(cam: Camera, depth: jax.Array, uv: jax.Array) -> tuple[jax.Array, jax.Array]:
    """Read a depth map at pixel positions (nearest pixel).

    Args:
        depth: (H, W) float depth map.
        uv: (N, 2) float pixel coordinates.

    Returns:
        d: (N,) float depth (0 where invalid); valid: (N,) bool, inside the image and a
        usable depth.
    """
    hw = check_shape("depth", depth, ("H", "W"))
    check_shape("uv", uv, (None, 2))
    h, w = hw["H"], hw["W"]
    finite = jnp.all(jnp.isfinite(uv), axis=-1)
    ui = jnp.round(jnp.where(finite, uv[:, 0], -1.0)).astype(jnp.int32)
    vi = jnp.round(jnp.where(finite, uv[:, 1], -1.0)).astype(jnp.int32)
    inside = finite & (ui >= 0) & (ui < w) & (vi >= 0) & (vi < h)
    d = depth[jnp.clip(vi, 0, h - 1), jnp.clip(ui, 0, w - 1)]
    ok = inside & _depth_ok(cam, d)
    return jnp.where(ok, d, 0.0), ok


def backproject_segments(
    cam: Camera,
    depth: jax.Array,
    segments_uv: jax.Array,
    segment_mask: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Back-project 2D seam segments through the depth map to 3D (Eq. 4, one view).

    Each endpoint's depth is read at its nearest pixel; a segment is valid only when
    both endpoints have a usable depth (and it is in ``segment_mask``).

    Args:
        cam: the camera.
        depth: (H, W) float depth map.
        segments_uv: (J, 2, 2) float, the two endpoints (u, v) of each segment.
        segment_mask: (J,) bool, real segments; None for all.

    Returns:
        segments: (J, 2, 3) float world endpoints, 0 where invalid.
        valid: (J,) bool.
    """
    j = check_shape("segments_uv", segments_uv, ("J", 2, 2))["J"]
    ends = segments_uv.reshape(2 * j, 2)
    d, ok = sample_depth(cam, depth, ends)
    pts = pixels_to_world(cam, jnp.where(ok[:, None], ends, 0.0), d).reshape(j, 2, 3)
    valid = jnp.all(ok.reshape(j, 2), axis=-1)
    if segment_mask is not None:
        check_shape("segment_mask", segment_mask, (j,))
        valid = valid & segment_mask.astype(bool)
    return jnp.where(valid[:, None, None], pts, 0.0), valid


def compact(values: jax.Array, valid: jax.Array, capacity: int, key: jax.Array | None = None):
    """Gather up to ``capacity`` valid rows of ``values`` into a padded array.

    With ``key`` the rows kept are a uniform random subset of the valid ones (without
    replacement); without it, the first valid rows in order are kept.

    Args:
        values: (N, ...) array.
        valid: (N,) bool.
        capacity: static int, output size.
        key: PRNG key or None.

    Returns:
        out: (capacity, ...) array, 0 in padded rows; out_mask: (capacity,) bool.
    """
    n = check_shape("valid", valid, ("N",))["N"]
    if values.shape[0] != n:
        raise ValueError(f"values has {values.shape[0]} rows, valid has {n}")
    if key is None:
        prio = jnp.where(valid, -jnp.arange(n, dtype=jnp.float32), -jnp.inf)
    else:
        prio = jnp.where(valid, jax.random.uniform(key, (n,)), -jnp.inf)
    k = min(capacity, n)
    top, idx = jax.lax.top_k(prio, k)
    keep = jnp.isfinite(top)
    out = jnp.where(keep.reshape((k,) + (1,) * (values.ndim - 1)), values[idx], 0)
    if k < capacity:
        pad = [(0, capacity - k)] + [(0, 0)] * (values.ndim - 1)
        out = jnp.pad(out, pad)
        keep = jnp.pad(keep, (0, capacity - k))
    return out, keep


def fuse_point_clouds(
    cams: Camera,
    depths: jax.Array,
    masks: jax.Array,
    num_points: int,
    key: jax.Array | None = None,
) -> tuple[jax.Array, jax.Array]:
    """Fuse the masked pixels of K views into one padded world point set (Eq. 2-3).

    Args:
        cams: a `Camera` whose fields carry a leading view axis K (see `stack_cameras`).
        depths: (K, H, W) float depth maps (m).
        masks: (K, H, W) bool garment masks.
        num_points: static int, capacity of the fused set.
        key: PRNG key for a uniform subsample when there are more valid pixels than
            ``num_points``; None keeps the first ones in view/pixel order.

    Returns:
        points: (num_points, 3) float; mask: (num_points,) bool (all False when no
        view sees the garment).
    """
    shp = check_shape("depths", depths, ("K", "H", "W"))
    check_shape("masks", masks, (shp["K"], shp["H"], shp["W"]))
    check_shape("cams.K", cams.K, (shp["K"], 3, 3))
    pts, ok = jax.vmap(backproject_depth)(cams, depths, masks)
    return compact(pts.reshape(-1, 3), ok.reshape(-1), num_points, key)


def fuse_segments(
    cams: Camera,
    depths: jax.Array,
    segments_uv: jax.Array,
    categories: jax.Array,
    segment_masks: jax.Array,
    num_segments: int,
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """Back-project the 2D seam segments of K views and merge them (Eq. 4).

    Args:
        cams: `Camera` with a leading view axis K.
        depths: (K, H, W) float depth maps.
        segments_uv: (K, J, 2, 2) float 2D endpoints per view.
        categories: (K, J) int seam category per segment.
        segment_masks: (K, J) bool real segments.
        num_segments: static int, capacity of the merged set.

    Returns:
        segments: (num_segments, 2, 3) float; categories: (num_segments,) int;
        mask: (num_segments,) bool. Segments whose endpoints have no depth are dropped.
    """
    shp = check_shape("segments_uv", segments_uv, ("K", "J", 2, 2))
    check_shape("categories", categories, (shp["K"], shp["J"]))
    check_shape("segment_masks", segment_masks, (shp["K"], shp["J"]))
    check_shape("depths", depths, (shp["K"], None, None))
    seg, ok = jax.vmap(backproject_segments)(cams, depths, segments_uv, segment_masks)
    flat_ok = ok.reshape(-1)
    idx, mask = compact(jnp.arange(flat_ok.shape[0]), flat_ok, num_segments)
    seg_out = jnp.where(mask[:, None, None], seg.reshape(-1, 2, 3)[idx], 0.0)
    cat_out = jnp.where(mask, categories.reshape(-1)[idx], 0)
    return seg_out, cat_out.astype(jnp.int32), mask


def stack_cameras(cams: list[Camera]) -> Camera:
    """Stack K cameras into one `Camera` with a leading view axis (for vmap)."""
    if not cams:
        raise ValueError("stack_cameras: need at least one camera")
    return jax.tree_util.tree_map(lambda *xs: jnp.stack([jnp.asarray(x) for x in xs]), *cams)
