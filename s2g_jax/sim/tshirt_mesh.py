"""Procedural T-shirt: a sewing pattern stitched into one triangle mesh.

The pattern has six pieces, each laid out in the flat frame of `s2g_jax.garment`
(neck toward +x, left = +y): the front and back body panels, and the front and back
halves of each sleeve. Every piece is a structured grid (a Coons patch between its
boundary curves), and the body panels are two patches each: the lower body (hem to
the underarm line) and the yoke (underarm line to the shoulders and neckline).

Stitching is done by sharing vertices: a boundary curve that two pieces are sewn
along (side seams, shoulder seams, armholes, sleeve underarm seams, the sleeve top
fold) is sampled once and used by both. Open edges (neckline, hem, sleeve hems) are
per piece. The seam curves are sampled from the same functions that place the
skeleton's landmarks, so every skeleton vertex is a mesh vertex.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from s2g_jax import garment
from s2g_jax.skeleton import COVERSTITCH, OVERLOCK, RIB, tshirt_flat_layout

#: Panel ids per vertex (a vertex shared by a seam takes the first piece's id).
PANELS: tuple[str, ...] = (
    "front",
    "back",
    "sleeve_front_L",
    "sleeve_back_L",
    "sleeve_front_R",
    "sleeve_back_R",
)


@dataclasses.dataclass(frozen=True)
class Seam:
    """A seam (or hem) line on the mesh: a path of mesh vertex ids and its category."""

    name: str
    category: int
    path: np.ndarray  # (n,) int


@dataclasses.dataclass(frozen=True)
class TShirtMesh:
    """A T-shirt triangle mesh in its flat pattern layout (NumPy, static topology).

    Attributes:
        flat: (V, 2) float64, flat-layout xy of every vertex (m); the rest shape.
        layer: (V,) int8, 0 front layer only, 1 back layer only, 2 on a seam or fold
            joining the two layers.
        panel: (V,) int8, index into `PANELS`.
        faces: (F, 3) int32, triangles; counter-clockwise seen from outside the
            garment (front layer: from +z in the flat layout, back layer: from -z).
        seams: seam polylines with their categories.
        skeleton_ids: (Vs,) int32, the mesh vertex of each skeleton vertex, in the
            order of `tshirt_skeleton(size, long_sleeve).vertex_names`.
        layer_pairs: (P, 2) int32, (front vertex, back vertex) at the same pattern
            point (within a quarter of the mesh spacing), for the cloth's
            layer-separation constraint.
        feature_faces: (4,) int32, faces holding the printed feature points.
        feature_bary: (4, 3) float64, barycentric coordinates in those faces.
        size: the pattern measurements.
        long_sleeve: whether the sleeves are long.
    """

    flat: np.ndarray
    layer: np.ndarray
    panel: np.ndarray
    faces: np.ndarray
    seams: tuple[Seam, ...]
    skeleton_ids: np.ndarray
    layer_pairs: np.ndarray
    feature_faces: np.ndarray
    feature_bary: np.ndarray
    size: garment.TShirtSize
    long_sleeve: bool

    @property
    def num_vertices(self) -> int:
        return int(self.flat.shape[0])

    @property
    def edges(self) -> np.ndarray:
        """(Ne, 2) int32, unique undirected mesh edges (smaller id first)."""
        return mesh_edges(self.faces)

    def feature_points(self, x: np.ndarray) -> np.ndarray:
        """Feature points for vertex positions x: (V, d) -> (4, d)."""
        return np.einsum(
            "fk,fkd->fd", self.feature_bary, np.asarray(x)[self.faces[self.feature_faces]]
        )


def mesh_edges(faces: np.ndarray) -> np.ndarray:
    """(Ne, 2) int32 unique undirected edges of a triangle list (F, 3)."""
    e = np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]])
    return np.unique(np.sort(e, axis=1), axis=0).astype(np.int32)


class _Pattern:
    """Allocates vertices for named points, shared curves and patch interiors."""

    def __init__(self) -> None:
        self.xy: list[np.ndarray] = []
        self.layer: list[int] = []
        self.panel: list[int] = []
        self.faces: list[np.ndarray] = []

    def points(self, xy: np.ndarray, layer: int, panel: int) -> np.ndarray:
        xy = np.atleast_2d(xy)
        start = len(self.xy)
        self.xy.extend(xy)
        self.layer.extend([layer] * len(xy))
        self.panel.extend([panel] * len(xy))
        return np.arange(start, start + len(xy))

    def curve(self, a: int, b: int, xy: np.ndarray, layer: int, panel: int) -> np.ndarray:
        """Ids of a curve from named vertex a to b; xy: (n+1, 2), interior allocated."""
        return np.concatenate([[a], self.points(xy[1:-1], layer, panel), [b]])

    def patch(
        self,
        bottom: np.ndarray,
        top: np.ndarray,
        left: np.ndarray,
        right: np.ndarray,
        layer: int,
        panel: int,
        outward_up: bool,
    ) -> np.ndarray:
        """Coons patch between boundary id arrays; returns the (nv+1, nu+1) id grid.

        bottom/top run along u (same length), left/right along v (same length);
        bottom[0] = left[0], bottom[-1] = right[0], top[0] = left[-1], top[-1] = right[-1].
        """
        xy = np.asarray(self.xy)
        nu, nv = len(bottom) - 1, len(left) - 1
        if len(top) != nu + 1 or len(right) != nv + 1:
            raise ValueError("Coons patch boundaries do not match in length")
        u = _arc_param(xy[bottom], xy[top])[None, :, None]  # (1, nu+1, 1)
        v = _arc_param(xy[left], xy[right])[:, None, None]  # (nv+1, 1, 1)
        b, t = xy[bottom][None], xy[top][None]
        lft, rgt = xy[left][:, None], xy[right][:, None]
        c00, c10, c01, c11 = xy[bottom[0]], xy[bottom[-1]], xy[top[0]], xy[top[-1]]
        pos = (
            (1 - v) * b
            + v * t
            + (1 - u) * lft
            + u * rgt
            - ((1 - u) * (1 - v) * c00 + u * (1 - v) * c10 + (1 - u) * v * c01 + u * v * c11)
        )
        grid = np.zeros((nv + 1, nu + 1), np.int64)
        grid[0], grid[-1], grid[:, 0], grid[:, -1] = bottom, top, left, right
        inner = self.points(pos[1:-1, 1:-1].reshape(-1, 2), layer, panel)
        grid[1:-1, 1:-1] = inner.reshape(nv - 1, nu - 1)
        self.faces.append(_grid_faces(grid, xy_all=np.asarray(self.xy), outward_up=outward_up))
        return grid


def _arc_param(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Mean normalised arc-length parameter of two matching polylines (n+1, 2)."""

    def s(p: np.ndarray) -> np.ndarray:
        d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
        return d / max(d[-1], 1e-12)

    return 0.5 * (s(a) + s(b))


def _grid_faces(grid: np.ndarray, xy_all: np.ndarray, outward_up: bool) -> np.ndarray:
    """Two triangles per grid cell, diagonals alternating, oriented by ``outward_up``."""
    f = []
    nv, nu = grid.shape[0] - 1, grid.shape[1] - 1
    for j in range(nv):
        for i in range(nu):
            a, b, c, d = grid[j, i], grid[j, i + 1], grid[j + 1, i + 1], grid[j + 1, i]
            if (i + j) % 2 == 0:
                f += [(a, b, c), (a, c, d)]
            else:
                f += [(a, b, d), (b, c, d)]
    f = np.asarray(f, np.int64)
    p = xy_all[f]
    cross = (p[:, 1, 0] - p[:, 0, 0]) * (p[:, 2, 1] - p[:, 0, 1]) - (p[:, 1, 1] - p[:, 0, 1]) * (
        p[:, 2, 0] - p[:, 0, 0]
    )
    flip = (cross < 0) if outward_up else (cross > 0)
    f[flip] = f[flip][:, [0, 2, 1]]
    return f


def _count(length: float, spacing: float, multiple: int) -> int:
    """Segments for a curve: about length / spacing, a multiple of ``multiple``, >= multiple."""
    return max(multiple, multiple * math.ceil(length / spacing / multiple - 1e-9))


def _length(xy: np.ndarray) -> float:
    return float(np.sum(np.linalg.norm(np.diff(xy, axis=0), axis=1)))


def tshirt_mesh(
    size: garment.TShirtSize | str = "M",
    long_sleeve: bool = False,
    spacing: float = 0.03,
    platen_length: float = 0.58,
    print_size: float = 0.16,
    print_center_below_hps: float = 0.25,
) -> TShirtMesh:
    """Build the T-shirt mesh from its pattern measurements.

    Args:
        size: a `TShirtSize` or one of "S", "M", "L", "XL".
        long_sleeve: long instead of short sleeves.
        spacing: target edge length (m); about 1500 vertices at the default for size M.
        platen_length: board length; places the pattern like the skeleton (HPS just
            inside the board's +x end).
        print_size: side of the square printed area on the front (m); its corners
            are the 4 feature points.
        print_center_below_hps: distance from the HPS line to the print centre (m).

    Example:
        >>> m = tshirt_mesh("M")
        >>> 1000 < m.num_vertices < 2500
        True
    """
    sz = garment.SIZES[size] if isinstance(size, str) else size
    if not (0.005 <= spacing <= 0.1):
        raise ValueError(f"spacing must lie in [0.005, 0.1] m, got {spacing}")
    xh = garment.hps_x(platen_length, sz)
    pat = _Pattern()
    FRONT, BACK, BOTH = 0, 1, 2
    sides = {1: "L", -1: "R"}
    n_mid = 3 if long_sleeve else 1

    # Segment counts (front and back pieces use the same counts so the grids pair up).
    neck_len = _length(garment.neckline(sz, np.linspace(0, 1, 65), True, xh))
    sh_len = float(np.linalg.norm(garment.shoulder_point(sz, 1, xh) - [xh, sz.neck_width / 2]))
    arm_len = _length(garment.armhole(sz, 1, np.linspace(0, 1, 65), xh))
    side_len = float(
        np.linalg.norm(garment.hem_corner(sz, 1, xh) - garment.underarm_point(sz, 1, xh))
    )
    top, _ = garment.sleeve_corners(sz, 1, long_sleeve, xh)
    fold_len = float(np.linalg.norm(top - garment.shoulder_point(sz, 1, xh)))
    n_neck = _count(neck_len, spacing, 4)
    n_sh = _count(sh_len, spacing, 2)
    n_w = 2 * n_sh + n_neck  # body width, hem to underarm line
    n_arm = _count(arm_len, spacing, 6)  # landmarks at 1/3, 2/3; sleeve hem midpoint
    n_side = _count(side_len, spacing, 4)
    n_sl = _count(fold_len, spacing, n_mid + 1)

    def lin(n: int) -> np.ndarray:
        return np.linspace(0.0, 1.0, n + 1)

    # Named corner points, shared by every piece that meets there.
    hps, sp, ua, corner, s_top, s_under = {}, {}, {}, {}, {}, {}
    for s in (1, -1):
        hps[s] = pat.points([xh, s * sz.neck_width / 2], BOTH, 0)[0]
        sp[s] = pat.points(garment.shoulder_point(sz, s, xh), BOTH, 0)[0]
        ua[s] = pat.points(garment.underarm_point(sz, s, xh), BOTH, 0)[0]
        corner[s] = pat.points(garment.hem_corner(sz, s, xh), BOTH, 0)[0]
        t_, b_ = garment.sleeve_corners(sz, s, long_sleeve, xh)
        p_front = 2 if s == 1 else 4
        s_top[s] = pat.points(t_, BOTH, p_front)[0]
        s_under[s] = pat.points(b_, BOTH, p_front)[0]
    xy = lambda i: np.asarray(pat.xy[i])  # noqa: E731

    # Seams joining the layers: sampled once.
    shoulder, side, fold, underarm = {}, {}, {}, {}
    for s in (1, -1):
        shoulder[s] = pat.curve(
            hps[s], sp[s], garment.segment(xy(hps[s]), xy(sp[s]), lin(n_sh)), BOTH, 0
        )
        side[s] = pat.curve(
            ua[s], corner[s], garment.segment(xy(ua[s]), xy(corner[s]), lin(n_side)), BOTH, 0
        )
        p_front = 2 if s == 1 else 4
        fold[s] = pat.curve(
            sp[s], s_top[s], garment.segment(xy(sp[s]), xy(s_top[s]), lin(n_sl)), BOTH, p_front
        )
        underarm[s] = pat.curve(
            ua[s], s_under[s], garment.segment(xy(ua[s]), xy(s_under[s]), lin(n_sl)), BOTH, p_front
        )

    grids: dict[tuple[str, int], list[np.ndarray]] = {}
    seams: list[Seam] = []
    per_layer: dict[int, dict[str, np.ndarray]] = {}
    for lay in (FRONT, BACK):
        body = lay  # panel id 0 front, 1 back
        up = lay == FRONT
        neck = pat.curve(
            hps[-1], hps[1], garment.neckline(sz, lin(n_neck), lay == FRONT, xh), lay, body
        )
        hem = pat.curve(
            corner[-1],
            corner[1],
            garment.segment(xy(corner[-1]), xy(corner[1]), lin(n_w)),
            lay,
            body,
        )
        line = pat.curve(ua[-1], ua[1], garment.segment(xy(ua[-1]), xy(ua[1]), lin(n_w)), lay, body)
        arm = {
            s: pat.curve(sp[s], ua[s], garment.armhole(sz, s, lin(n_arm), xh), lay, body)
            for s in (1, -1)
        }
        lower = pat.patch(hem, line, side[-1][::-1], side[1][::-1], lay, body, up)
        yoke_top = np.concatenate([shoulder[-1][::-1], neck[1:], shoulder[1][1:]])
        yoke = pat.patch(line, yoke_top, arm[-1][::-1], arm[1][::-1], lay, body, up)
        grids[("lower", lay)] = [lower]
        grids[("yoke", lay)] = [yoke]
        shems = {}
        for s in (1, -1):
            p_id = (2 if s == 1 else 4) + lay
            shem = pat.curve(
                s_under[s],
                s_top[s],
                garment.segment(xy(s_under[s]), xy(s_top[s]), lin(n_arm)),
                lay,
                p_id,
            )
            cap = arm[s][::-1]  # underarm -> shoulder point
            # Left sleeve seen from outside runs the other way round than the right.
            sl = pat.patch(cap, shem, underarm[s], fold[s], lay, p_id, up)
            grids[(f"sleeve_{sides[s]}", lay)] = [sl]
            shems[s] = shem
        per_layer[lay] = {"neck": neck, "hem": hem, "arm_L": arm[1], "arm_R": arm[-1]}
        per_layer[lay].update({f"shem_{sides[s]}": shems[s] for s in (1, -1)})

    # Seam polylines, each closed loop as one path.
    f_, b_ = per_layer[FRONT], per_layer[BACK]
    seams.append(Seam("neckline", RIB, np.concatenate([f_["neck"], b_["neck"][::-1][1:]])))
    seams.append(Seam("hem", COVERSTITCH, np.concatenate([f_["hem"], b_["hem"][::-1][1:]])))
    for s in (1, -1):
        t = sides[s]
        seams.append(Seam(f"shoulder_{t}", OVERLOCK, shoulder[s]))
        seams.append(Seam(f"side_{t}", OVERLOCK, side[s]))
        seams.append(Seam(f"sleeve_seam_{t}", OVERLOCK, underarm[s]))
        arm_loop = np.concatenate([f_[f"arm_{t}"], b_[f"arm_{t}"][::-1][1:]])
        seams.append(Seam(f"armhole_{t}", OVERLOCK, arm_loop))
        sh = np.concatenate([f_[f"shem_{t}"], b_[f"shem_{t}"][::-1][1:]])
        seams.append(Seam(f"sleeve_hem_{t}", COVERSTITCH, sh))

    flat = np.asarray(pat.xy)
    layer = np.asarray(pat.layer, np.int8)
    faces = np.concatenate(pat.faces).astype(np.int32)

    # Front/back vertex pairs at the same pattern point (grids share their layout).
    pairs = []
    for (name, lay), (g,) in grids.items():
        if lay == FRONT:
            gb = grids[(name, BACK)][0]
            m = g != gb
            pairs.append(np.stack([g[m], gb[m]], -1))
    pairs = np.unique(np.concatenate(pairs), axis=0)
    # Only where the two layers share a pattern point (not round the differing necklines).
    close = np.linalg.norm(flat[pairs[:, 0]] - flat[pairs[:, 1]], axis=1) < 0.25 * spacing
    pairs = pairs[close].astype(np.int32)

    skel_ids = _skeleton_ids(flat, layer, sz, long_sleeve, platen_length)
    fpts = np.array(
        [
            [xh - print_center_below_hps + dx * print_size / 2, dy * print_size / 2]
            for dx, dy in ((1, 1), (1, -1), (-1, -1), (-1, 1))
        ]
    )
    front_faces = np.nonzero(np.all(layer[faces] != BACK, axis=1))[0]
    front_faces = front_faces[np.all(np.asarray(pat.panel)[faces[front_faces]] == 0, axis=1)]
    ff, fb = _locate(flat, faces, front_faces, fpts)
    return TShirtMesh(
        flat=flat,
        layer=layer,
        panel=np.asarray(pat.panel, np.int8),
        faces=faces,
        seams=tuple(seams),
        skeleton_ids=skel_ids,
        layer_pairs=pairs,
        feature_faces=ff,
        feature_bary=fb,
        size=sz,
        long_sleeve=long_sleeve,
    )


def _skeleton_ids(
    flat: np.ndarray, layer: np.ndarray, sz, long_sleeve: bool, platen_length: float
) -> np.ndarray:
    """Mesh vertex of each skeleton landmark: same flat point, compatible layer."""
    _, sk_flat, sk_back, *_ = tshirt_flat_layout(sz, long_sleeve, platen_length)
    ids = []
    for p, back in zip(sk_flat, sk_back, strict=True):
        ok = layer != (0 if back else 1)
        d = np.linalg.norm(flat - p, axis=1)
        d[~ok] = np.inf
        i = int(np.argmin(d))
        if d[i] > 1e-9:
            raise RuntimeError(f"skeleton landmark {p} is not a mesh vertex (off by {d[i]:.2e} m)")
        ids.append(i)
    return np.asarray(ids, np.int32)


def _locate(
    flat: np.ndarray, faces: np.ndarray, candidates: np.ndarray, pts: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Face (among candidates) containing each 2D point and its barycentric coordinates."""
    tri = flat[faces[candidates]]  # (C, 3, 2)
    out_f, out_b = [], []
    for p in pts:
        a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
        m = np.stack([b - a, c - a], -1)  # (C, 2, 2)
        det = np.linalg.det(m)
        good = np.abs(det) > 1e-14
        lam = np.full((len(tri), 2), -1.0)
        lam[good] = np.linalg.solve(m[good], (p - a[good])[..., None])[..., 0]
        bary = np.concatenate([1 - lam.sum(1, keepdims=True), lam], 1)
        inside = np.nonzero(np.all(bary >= -1e-9, axis=1))[0]
        if inside.size == 0:
            raise ValueError(f"feature point {p} is not on the front panel")
        out_f.append(candidates[inside[0]])
        out_b.append(bary[inside[0]])
    return np.asarray(out_f, np.int32), np.asarray(out_b)
