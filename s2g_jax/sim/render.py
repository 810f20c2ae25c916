"""Multi-view depth, garment-mask and seam-line rendering of the cell, in JAX.

The garment (a triangle mesh) is rasterized with a z-buffer: each triangle covers a
fixed square tile of pixels from the corner of its bounding box, its pixels are
tested with barycentric coordinates and written with a scatter-min of the
perspective-correct depth. A triangle larger than the tile is cut off at the tile and
counted in ``overflow`` (zero for the cell's cameras at the default tile sizes; the
tests check it). The fixtures and arms are analytic solids (oriented boxes and
capsules) ray-cast per pixel. Seams are dense samples along the mesh's seam
polylines, drawn where their depth is within ``seam_tolerance`` of the z-buffer.

``render_views(rig, x, geometry, solids) -> Views`` is one world; vmap over worlds.
Depth is camera-frame z in metres, 0 where nothing is hit (as sensors report holes).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape
from s2g_jax._xyz import dot3, max3, min3
from s2g_jax.geometry.camera import Camera, _k_inverse, project
from s2g_jax.sim.arms import VS087_JOINTS, CellLayout, _axis_rotation
from s2g_jax.sim.cameras import CameraRig
from s2g_jax.sim.tshirt_mesh import TShirtMesh


@struct.dataclass
class GarmentGeometry:
    """What the renderer needs of a garment mesh, padded to fixed sizes so that
    garments of different sizes share one compiled renderer.

    Attributes:
        faces: (F, 3) int32 vertex ids (padding rows are 0, 0, 0).
        face_valid: (F,) bool.
        seam_a, seam_b: (Q,) int32 mesh vertices each seam sample lies between.
        seam_t: (Q,) float, position between them (0 at a, 1 at b).
        seam_category: (Q,) int32 seam category of the sample.
        seam_piece: (Q,) int32 piece id (pieces of about ``piece_length`` along a seam,
            used by the fast seam path; -1 for padding).
        seam_valid: (Q,) bool.
        piece_first, piece_last: (G,) int32 first and last sample of each piece.
        piece_category: (G,) int32; piece_valid: (G,) bool.
    """

    faces: jax.Array
    face_valid: jax.Array
    seam_a: jax.Array
    seam_b: jax.Array
    seam_t: jax.Array
    seam_category: jax.Array
    seam_piece: jax.Array
    seam_valid: jax.Array
    piece_first: jax.Array
    piece_last: jax.Array
    piece_category: jax.Array
    piece_valid: jax.Array

    def seam_points(self, x: jax.Array) -> jax.Array:
        """(Q, 3) world positions of the seam samples for mesh positions x (V, 3)."""
        t = self.seam_t[:, None]
        return (1 - t) * x[self.seam_a] + t * x[self.seam_b]


def garment_geometry(
    mesh: TShirtMesh,
    sample_spacing: float = 0.002,
    piece_length: float = 0.025,
    num_faces: int | None = None,
    num_samples: int | None = None,
    num_pieces: int | None = None,
) -> GarmentGeometry:
    """Renderer geometry of a mesh: its faces and seam samples every ``sample_spacing``
    metres (in the flat pattern) along each seam, cut into pieces of about
    ``piece_length``. Pass ``num_*`` to pad to a common size (ValueError if too small).

    Example:
        >>> geo = garment_geometry(tshirt_mesh("M"))
    """
    if not (0 < sample_spacing < piece_length):
        raise ValueError("garment_geometry: need 0 < sample_spacing < piece_length")
    a_l, b_l, t_l, c_l, p_l, pf, pl, pc = [], [], [], [], [], [], [], []
    for seam in mesh.seams:
        path = np.asarray(seam.path)
        seg_len = np.linalg.norm(np.diff(mesh.flat[path], axis=0), axis=1)
        start = len(a_l)
        for k, ln in enumerate(seg_len):
            n = max(1, int(np.ceil(ln / sample_spacing)))
            last = k == len(seg_len) - 1
            ts = np.arange(n + (1 if last else 0)) / n
            a_l += [path[k]] * len(ts)
            b_l += [path[k + 1]] * len(ts)
            t_l += list(ts)
        count = len(a_l) - start
        arc = np.concatenate([[0.0], np.cumsum(seg_len)])
        pieces = max(1, round(arc[-1] / piece_length))
        bounds = np.linspace(start, start + count - 1, pieces + 1).round().astype(int)
        for g in range(pieces):
            pid = len(pf)
            pf.append(bounds[g])
            pl.append(bounds[g + 1])
            pc.append(seam.category)
            lo, hi = bounds[g], bounds[g + 1] + (1 if g == pieces - 1 else 0)
            p_l += [pid] * (hi - lo)
        c_l += [seam.category] * count
    q, g, f = len(a_l), len(pf), len(mesh.faces)
    num_faces = num_faces or f
    num_samples = num_samples or q
    num_pieces = num_pieces or g
    if num_faces < f or num_samples < q or num_pieces < g:
        raise ValueError(
            f"garment_geometry: padding too small: faces {num_faces} < {f}, samples "
            f"{num_samples} < {q} or pieces {num_pieces} < {g}"
        )

    def pad(a, n, dtype, fill=0):
        a = np.asarray(a, dtype)
        out = np.full((n, *a.shape[1:]), fill, dtype)
        out[: len(a)] = a
        return jax.device_put(out)

    return GarmentGeometry(
        faces=pad(mesh.faces, num_faces, np.int32),
        face_valid=pad(np.ones(f, bool), num_faces, bool),
        seam_a=pad(a_l, num_samples, np.int32),
        seam_b=pad(b_l, num_samples, np.int32),
        seam_t=pad(t_l, num_samples, np.float32),
        seam_category=pad(c_l, num_samples, np.int32),
        seam_piece=pad(p_l, num_samples, np.int32, -1),
        seam_valid=pad(np.ones(q, bool), num_samples, bool),
        piece_first=pad(pf, num_pieces, np.int32),
        piece_last=pad(pl, num_pieces, np.int32),
        piece_category=pad(pc, num_pieces, np.int32),
        piece_valid=pad(np.ones(g, bool), num_pieces, bool),
    )


@struct.dataclass
class Solids:
    """Analytic occluders: oriented boxes and capsules (a sphere is a capsule with
    a == b). Invalid rows are ignored.

    Attributes:
        box_center: (B, 3); box_half: (B, 3) half extents; box_rot: (B, 3, 3) box ->
            world rotation; box_valid: (B,) bool.
        cap_a, cap_b: (C, 3) axis end points; cap_radius: (C,); cap_valid: (C,) bool.
    """

    box_center: jax.Array
    box_half: jax.Array
    box_rot: jax.Array
    box_valid: jax.Array
    cap_a: jax.Array
    cap_b: jax.Array
    cap_radius: jax.Array
    cap_valid: jax.Array

    def with_capsules(self, a: jax.Array, b: jax.Array, radius: jax.Array, valid: jax.Array):
        """These solids plus more capsules a, b: (n, 3), radius, valid: (n,)."""
        return self.replace(
            cap_a=jnp.concatenate([self.cap_a, a]),
            cap_b=jnp.concatenate([self.cap_b, b]),
            cap_radius=jnp.concatenate([self.cap_radius, jnp.asarray(radius, jnp.float32)]),
            cap_valid=jnp.concatenate([self.cap_valid, jnp.asarray(valid, bool)]),
        )


_LINK_RADII = (0.05, 0.05, 0.05, 0.04, 0.04)


def arm_capsules(q: jax.Array, base: jax.Array, tool_length: float):
    """Capsules of one VS087 arm at joints q (6,): links between joint origins and the
    gripper from the flange to the tool point. Returns a, b: (6, 3), radius: (6,)."""
    R = jnp.eye(3, dtype=jnp.float32)
    p = jnp.asarray(base, jnp.float32)
    pts = []
    for k, (origin, axis, *_) in enumerate(VS087_JOINTS):
        p = p + R @ jnp.asarray(origin, jnp.float32)
        R = R @ _axis_rotation(axis, q[k])
        pts.append(p)
    tool = p + R[:, 2] * tool_length
    a = jnp.stack([*pts[:5], p])
    b = jnp.stack([*pts[1:], tool])
    radius = jnp.asarray([*_LINK_RADII, 0.03], jnp.float32)
    return a, b, radius


def cell_solids(
    layout: CellLayout = CellLayout(),
    platen=(0.58, 0.28, 0.02),
    q: jax.Array | None = None,
    platen_inset: float = 0.012,
) -> Solids:
    """The cell's fixed solids (table, platen, post) plus both arms at joints q (12,)
    (left arm first); q None leaves the arms out.

    The rendered platen is ``platen_inset`` smaller in x and y than the real one: the
    cloth mesh's straight triangle edges cut across the board's rounded edges (a 3 cm
    chord sags ~1 cm into a 90 degree wrap), and the full-size box would show through
    them as a stripe of bare board along every edge.
    """
    L, W, T = platen
    tz = layout.table_z
    f32 = np.float32
    post_x = L / 2 - 0.06
    # built in numpy and moved over at once: no small program per array
    solids = Solids(**jax.device_put({
        "box_center": np.array([[0.0, 0.0, -T / 2], [-0.3, 0.0, tz - 0.02]], f32),
        "box_half": np.array(
            [[L / 2 - platen_inset, W / 2 - platen_inset, T / 2], [1.0, 0.8, 0.02]], f32
        ),
        "box_rot": np.broadcast_to(np.eye(3, dtype=f32), (2, 3, 3)).copy(),
        "box_valid": np.ones(2, bool),
        "cap_a": np.array([[post_x, 0.0, tz]], f32),
        "cap_b": np.array([[post_x, 0.0, -T]], f32),
        "cap_radius": np.array([0.03], f32),
        "cap_valid": np.ones(1, bool),
    }))  # fmt: skip
    if q is None:
        return solids
    q = jnp.asarray(q, jnp.float32).reshape(2, 6)
    bases = jnp.asarray(layout.bases, jnp.float32)
    a, b, r = jax.vmap(lambda qq, bb: arm_capsules(qq, bb, layout.tool_length))(q, bases)
    return solids.with_capsules(
        a.reshape(-1, 3), b.reshape(-1, 3), r.reshape(-1), jnp.ones(12, bool)
    )


def gripper_solids(solids: Solids, tools: jax.Array, length: float = 0.15) -> Solids:
    """``solids`` plus a gripper capsule (radius 3 cm) behind each tool point (2, 3),
    along -x (the tools point along +x)."""
    back = tools - jnp.array([length, 0.0, 0.0])
    return solids.with_capsules(back, tools, jnp.full((2,), 0.03), jnp.ones(2, bool))


# ---------------------------------------------------------------------- ray casting


def pixel_rays(cam: Camera, width: int, height: int) -> jax.Array:
    """(H * W, 3) world ray directions whose camera-frame z is 1 (so the ray
    parameter is the depth), row-major pixel order."""
    v, u = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    uv1 = jnp.stack([u.ravel(), v.ravel(), jnp.ones(u.size)], -1).astype(jnp.float32)
    return (uv1 @ _k_inverse(cam.K).T) @ cam.R.T


def _ray_boxes(o, d, solids: Solids):
    def one(c, h, R, ok):
        lo = (o - c) @ R
        ld = d @ R
        ld = jnp.where(jnp.abs(ld) < 1e-12, 1e-12, ld)
        t1, t2 = (-h - lo) / ld, (h - lo) / ld
        tmin = max3(jnp.minimum(t1, t2))
        tmax = min3(jnp.maximum(t1, t2))
        hit = ok & (tmax >= tmin) & (tmin > 0)
        return jnp.where(hit, tmin, jnp.inf)

    t = jax.vmap(one)(solids.box_center, solids.box_half, solids.box_rot, solids.box_valid)
    return jnp.min(t, 0) if t.shape[0] else jnp.full(d.shape[:1], jnp.inf)


def _ray_capsules(o, d, solids: Solids):
    dn = jnp.sqrt(dot3(d, d))
    u = d / dn[:, None]

    def one(a, b, r, ok):
        ba, oa = b - a, o - a
        baba = jnp.dot(ba, ba)
        bard, baoa = u @ ba, jnp.dot(ba, oa)
        rdoa, oaoa = u @ oa, jnp.dot(oa, oa)
        qa = baba - bard**2
        qb = baba * rdoa - baoa * bard
        qc = baba * oaoa - baoa**2 - r**2 * baba
        h = qb**2 - qa * qc
        s = (-qb - jnp.sqrt(jnp.maximum(h, 0.0))) / jnp.where(qa > 1e-12, qa, 1.0)
        y = baoa + s * bard
        body = (qa > 1e-12) & (h >= 0) & (y > 0) & (y < baba) & (s > 0)
        # end caps (spheres at a or b)
        oc = jnp.where((y <= 0)[:, None] | (baba < 1e-12), oa, o - b)
        cb = dot3(u, oc)
        cc = dot3(oc, oc) - r**2
        hc = cb**2 - cc
        sc = -cb - jnp.sqrt(jnp.maximum(hc, 0.0))
        cap = (hc >= 0) & (sc > 0)
        s_hit = jnp.where(body, s, jnp.where(cap, sc, jnp.inf))
        return jnp.where(ok, s_hit, jnp.inf)

    s = jax.vmap(one)(solids.cap_a, solids.cap_b, solids.cap_radius, solids.cap_valid)
    s = jnp.min(s, 0) if s.shape[0] else jnp.full(d.shape[:1], jnp.inf)
    return s / dn  # distance along the unit ray -> camera depth


def solids_depth(cam: Camera, width: int, height: int, solids: Solids) -> jax.Array:
    """(H, W) depth of the nearest solid per pixel (inf where none)."""
    d = pixel_rays(cam, width, height)
    t = jnp.minimum(_ray_boxes(cam.t, d, solids), _ray_capsules(cam.t, d, solids))
    return t.reshape(height, width)


# ---------------------------------------------------------------------- rasterization


def rasterize_depth(
    cam: Camera,
    width: int,
    height: int,
    x: jax.Array,
    faces: jax.Array,
    face_valid: jax.Array,
    tile: int = 32,
) -> tuple[jax.Array, jax.Array]:
    """Z-buffer of a triangle mesh in one view.

    Args:
        cam: the camera. width, height: static image size (pixels).
        x: (V, 3) vertex positions (m). faces: (F, 3) int; face_valid: (F,) bool.
        tile: static side of the pixel tile each triangle may cover.

    Returns:
        depth: (H, W) float, nearest surface depth (inf where no triangle);
        overflow: () int32, triangles whose pixel footprint exceeded the tile.
    """
    check_shape("x", x, ("V", 3))
    nf = check_shape("faces", faces, ("F", 3))["F"]
    check_shape("face_valid", face_valid, (nf,))
    uv, z = project(cam, x)  # faces with a vertex behind the camera are dropped below
    fz, fuv = z[faces], uv[faces]  # (F, 3), (F, 3, 2)
    ok = face_valid & jnp.all(fz > cam.near, axis=-1)
    lo = jnp.ceil(jnp.min(fuv, axis=1))
    hi = jnp.floor(jnp.max(fuv, axis=1))
    span = hi - lo + 1
    lo = jnp.clip(lo, -tile, jnp.array([width, height], jnp.float32))
    overflow = jnp.sum(ok & jnp.any(span > tile, axis=-1))

    off = jnp.arange(tile, dtype=jnp.float32)
    pu = lo[:, 0, None, None] + off[None, None, :]  # (F, 1, T)
    pv = lo[:, 1, None, None] + off[None, :, None]  # (F, T, 1)
    p0, p1, p2 = fuv[:, 0], fuv[:, 1], fuv[:, 2]

    def edge(a, b):  # edge function of (a, b) at the tile pixels, (F, T, T)
        return (b[:, 0, None, None] - a[:, 0, None, None]) * (pv - a[:, 1, None, None]) - (
            b[:, 1, None, None] - a[:, 1, None, None]
        ) * (pu - a[:, 0, None, None])

    area = (p1[:, 0] - p0[:, 0]) * (p2[:, 1] - p0[:, 1]) - (p1[:, 1] - p0[:, 1]) * (
        p2[:, 0] - p0[:, 0]
    )
    ok = ok & (jnp.abs(area) > 1e-9)
    inv_area = 1.0 / jnp.where(ok, area, 1.0)[:, None, None]
    b0 = edge(p1, p2) * inv_area
    b1 = edge(p2, p0) * inv_area
    b2 = 1.0 - b0 - b1
    inside = (b0 >= -1e-5) & (b1 >= -1e-5) & (b2 >= -1e-5) & ok[:, None, None]
    inside = inside & (pu >= 0) & (pu < width) & (pv >= 0) & (pv < height)
    inv_z = b0 / fz[:, 0, None, None] + b1 / fz[:, 1, None, None] + b2 / fz[:, 2, None, None]
    depth = 1.0 / jnp.maximum(inv_z, 1e-9)
    idx = (pv * width + pu).astype(jnp.int32)
    idx = jnp.where(inside, idx, width * height).ravel()
    buf = jnp.full((width * height + 1,), jnp.inf, jnp.float32)
    buf = buf.at[idx].min(jnp.where(inside, depth, jnp.inf).ravel())
    return buf[:-1].reshape(height, width), overflow.astype(jnp.int32)


@struct.dataclass
class Views:
    """Rendered views of one world (K views, padded image size H x W).

    Attributes:
        depth: (K, H, W) float depth (m); 0 where nothing is hit.
        mask: (K, H, W) bool, garment pixels.
        seams: (K, H, W) int32, seam category + 1 per pixel, 0 where no seam.
        seam_visible: (K, Q) bool, which seam samples each view sees.
        overflow: (K,) int32, triangles clipped by the raster tile (should be 0).
    """

    depth: jax.Array
    mask: jax.Array
    seams: jax.Array
    seam_visible: jax.Array
    overflow: jax.Array


def render_view(
    cam: Camera,
    window: jax.Array,
    width: int,
    height: int,
    x: jax.Array,
    geometry: GarmentGeometry,
    solids: Solids,
    tile: int = 32,
    seam_tolerance: jax.Array | float = 0.005,
):
    """One view: (depth, mask, seams, seam_visible, overflow), see `Views`.

    ``window`` (4,) is the pixel rectangle (u0, v0, u1, v1), end exclusive, the view
    reports (the camera's sensor, or a crop of it); everything outside is empty."""
    cloth, overflow = rasterize_depth(
        cam, width, height, x, geometry.faces, geometry.face_valid, tile
    )
    solid = solids_depth(cam, width, height, solids)
    v, u = jnp.meshgrid(jnp.arange(height), jnp.arange(width), indexing="ij")
    on_sensor = (u >= window[0]) & (v >= window[1]) & (u < window[2]) & (v < window[3])
    nearest = jnp.minimum(cloth, solid)
    hit = on_sensor & jnp.isfinite(nearest) & (nearest <= cam.far)
    depth = jnp.where(hit, nearest, 0.0)
    mask = hit & (cloth <= solid)

    sp = geometry.seam_points(x)
    suv, sz = project(cam, sp)
    ui = jnp.round(suv[:, 0]).astype(jnp.int32)
    vi = jnp.round(suv[:, 1]).astype(jnp.int32)
    inb = (ui >= window[0]) & (ui < window[2]) & (vi >= window[1]) & (vi < window[3])
    inb = inb & (sz > cam.near)
    flat = jnp.clip(vi, 0, height - 1) * width + jnp.clip(ui, 0, width - 1)
    d_here = nearest.ravel()[flat]
    visible = geometry.seam_valid & inb & (jnp.abs(sz - d_here) <= jnp.asarray(seam_tolerance))
    idx = jnp.where(visible, flat, width * height)
    img = jnp.zeros((width * height + 1,), jnp.int32)
    img = img.at[idx].max(jnp.where(visible, geometry.seam_category + 1, 0))
    return depth, mask, img[:-1].reshape(height, width), visible, overflow


def render_views(
    rig: CameraRig,
    x: jax.Array,
    geometry: GarmentGeometry,
    solids: Solids,
    tile: int = 32,
    seam_tolerance: jax.Array | float = 0.005,
    windows: jax.Array | None = None,
) -> Views:
    """Render all views of one world: mesh positions x (V, 3) among ``solids``.

    ``windows`` (K, 4) crops each view to (u0, v0, u1, v1); None uses each camera's
    whole sensor. Views are rendered one after the other (`lax.map`) to bound
    memory; vmap this function over worlds.

    Example:
        >>> views = render_views(make_rig(), state.x, garment_geometry(mesh), cell_solids())
    """
    check_shape("x", x, (None, 3))

    if windows is None:
        windows = rig.full_windows()
    check_shape("windows", windows, (rig.num_views, 4))

    def one(args):
        cam, win = args
        return render_view(
            cam, win, rig.width, rig.height, x, geometry, solids, tile, seam_tolerance
        )

    out = jax.lax.map(one, (rig.cams, windows))
    return Views(*out)
