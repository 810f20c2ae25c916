"""Garment skeleton: fixed topology (vertices on seams, edges along seams), seam
categories, control regions and template coordinates.

One `Skeleton` serves the network (template + edges), the refinement (edges), the
controller (regions) and the simulator (vertex names tie skeleton vertices to mesh
landmarks).
"""

from __future__ import annotations

import itertools
from collections.abc import Mapping, Sequence

import jax
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax import garment
from s2g_jax.geometry.platen import Platen, wrap_onto_platen

#: Seam categories by stitch type, as a seam detector labels them.
SEAM_CATEGORIES: tuple[str, ...] = ("overlock", "coverstitch", "rib")
OVERLOCK, COVERSTITCH, RIB = 0, 1, 2


@struct.dataclass
class Skeleton:
    """A fixed-topology garment skeleton.

    Build one with `build_skeleton` (which validates it) or `tshirt_skeleton`.

    Attributes:
        template: (V, 3) float32, template vertex coordinates (m), the garment dressed
            on the platen in the aligned pose.
        edges: (E, 2) int32, vertex index pairs, each undirected edge once.
        edge_category: (E,) int32, seam category of each edge (index into
            ``category_names``).
        region_vertices: (R, M) int32, vertex indices of each control region, padded
            with 0 up to the largest region size M.
        region_mask: (R, M) bool, True where ``region_vertices`` is a real entry.
        vertex_names: static, V names.
        region_names: static, R names.
        category_names: static, the seam category names.
    """

    template: jax.Array
    edges: jax.Array
    edge_category: jax.Array
    region_vertices: jax.Array
    region_mask: jax.Array
    vertex_names: tuple[str, ...] = struct.field(pytree_node=False)
    region_names: tuple[str, ...] = struct.field(pytree_node=False)
    category_names: tuple[str, ...] = struct.field(pytree_node=False, default=SEAM_CATEGORIES)

    @property
    def num_vertices(self) -> int:
        return len(self.vertex_names)

    @property
    def num_edges(self) -> int:
        return int(self.edges.shape[0])

    @property
    def num_categories(self) -> int:
        return len(self.category_names)

    def vertex_index(self, name: str) -> int:
        """Index of the vertex called ``name``."""
        return self.vertex_names.index(name)

    def region(self, name: str) -> np.ndarray:
        """(n,) int, the vertex indices of the region called ``name``."""
        r = self.region_names.index(name)
        return np.asarray(self.region_vertices)[r][np.asarray(self.region_mask)[r]]


# one compiled program for the template, not some 25 eager operations
_wrap_onto_platen = jax.jit(wrap_onto_platen)


def build_skeleton(
    template: np.ndarray,
    edges: Sequence[tuple[int, int]] | np.ndarray,
    edge_category: Sequence[int] | np.ndarray,
    regions: Mapping[str, Sequence[int]],
    vertex_names: Sequence[str],
    category_names: Sequence[str] = SEAM_CATEGORIES,
) -> Skeleton:
    """Validate a skeleton definition and return it as a `Skeleton`.

    Raises ValueError unless: template is finite (V, 3); names are V unique strings;
    edges are (E, 2) in range with no self edge and no duplicate (either direction);
    the graph is connected; categories lie in range; every region has at least 2
    distinct in-range vertices.

    Example:
        >>> sk = build_skeleton(np.eye(3), [(0, 1), (1, 2)], [0, 0], {"all": [0, 1, 2]},
        ...                     ["a", "b", "c"])
        >>> sk.num_edges
        2
    """
    tmpl = np.asarray(template, dtype=np.float64)
    if tmpl.ndim != 2 or tmpl.shape[1] != 3 or tmpl.shape[0] < 2:
        raise ValueError(f"template must have shape (V>=2, 3), got {tmpl.shape}")
    if not np.all(np.isfinite(tmpl)):
        raise ValueError("template has non-finite coordinates")
    nv = tmpl.shape[0]
    names = tuple(str(n) for n in vertex_names)
    if len(names) != nv:
        raise ValueError(f"{len(names)} vertex names for {nv} vertices")
    if len(set(names)) != nv:
        dup = sorted({n for n in names if names.count(n) > 1})
        raise ValueError(f"duplicate vertex names: {dup}")
    e = np.asarray(edges, dtype=np.int64)
    if e.ndim != 2 or e.shape[1] != 2 or e.shape[0] < 1:
        raise ValueError(f"edges must have shape (E>=1, 2), got {e.shape}")
    if e.min() < 0 or e.max() >= nv:
        raise ValueError(f"edge vertex index out of range [0, {nv})")
    self_edges = np.nonzero(e[:, 0] == e[:, 1])[0]
    if self_edges.size:
        raise ValueError(f"self edges at rows {self_edges.tolist()}")
    key = np.sort(e, axis=1)
    _, first, counts = np.unique(key, axis=0, return_index=True, return_counts=True)
    if np.any(counts > 1):
        dups = key[first[counts > 1]].tolist()
        raise ValueError(f"duplicate edges: {dups}")
    unreached = _unreached(nv, e)
    if unreached:
        raise ValueError(
            f"skeleton graph is not connected: unreachable from {names[0]!r}: "
            f"{[names[i] for i in unreached]}"
        )
    cat = np.asarray(edge_category, dtype=np.int64)
    if cat.shape != (e.shape[0],):
        raise ValueError(f"edge_category must have shape ({e.shape[0]},), got {cat.shape}")
    ncat = len(category_names)
    if cat.min() < 0 or cat.max() >= ncat:
        raise ValueError(f"edge categories must lie in [0, {ncat}), got {sorted(set(cat))}")
    if not regions:
        raise ValueError("at least one control region is needed")
    reg_names, reg_lists = [], []
    for rname, verts in regions.items():
        v = np.asarray(verts, dtype=np.int64)
        if v.ndim != 1 or v.size < 2:
            raise ValueError(f"region {rname!r} needs at least 2 vertices, got {v.tolist()}")
        if v.min() < 0 or v.max() >= nv:
            raise ValueError(f"region {rname!r} has a vertex index outside [0, {nv})")
        if len(set(v.tolist())) != v.size:
            raise ValueError(f"region {rname!r} lists a vertex twice")
        reg_names.append(str(rname))
        reg_lists.append(v)
    m = max(v.size for v in reg_lists)
    reg_idx = np.zeros((len(reg_lists), m), np.int32)
    reg_mask = np.zeros((len(reg_lists), m), bool)
    for r, v in enumerate(reg_lists):
        reg_idx[r, : v.size] = v
        reg_mask[r, : v.size] = True
    return Skeleton(
        # device_put, not jnp.asarray: the latter compiles a program per shape
        template=jax.device_put(tmpl.astype(np.float32)),
        edges=jax.device_put(e.astype(np.int32)),
        edge_category=jax.device_put(cat.astype(np.int32)),
        region_vertices=jax.device_put(reg_idx),
        region_mask=jax.device_put(reg_mask),
        vertex_names=names,
        region_names=tuple(reg_names),
        category_names=tuple(category_names),
    )


def _unreached(nv: int, edges: np.ndarray) -> list[int]:
    adj: list[list[int]] = [[] for _ in range(nv)]
    for a, b in edges.tolist():
        adj[a].append(b)
        adj[b].append(a)
    seen = np.zeros(nv, bool)
    stack = [0]
    seen[0] = True
    while stack:
        for n in adj[stack.pop()]:
            if not seen[n]:
                seen[n] = True
                stack.append(n)
    return np.nonzero(~seen)[0].tolist()


# --------------------------------------------------------------------------- T-shirt


class _Builder:
    """Collects named vertices (flat xy + layer) and categorised edges."""

    def __init__(self) -> None:
        self.names: list[str] = []
        self.flat: list[np.ndarray] = []
        self.back: list[bool] = []
        self.edges: list[tuple[int, int]] = []
        self.cats: list[int] = []

    def vertex(self, name: str, xy, back: bool = False) -> int:
        self.names.append(name)
        self.flat.append(np.asarray(xy, np.float64))
        self.back.append(back)
        return len(self.names) - 1

    def chain(self, ids: Sequence[int], cat: int) -> None:
        for a, b in itertools.pairwise(ids):
            self.edges.append((a, b))
            self.cats.append(cat)


def tshirt_flat_layout(
    size: garment.TShirtSize | str = "M",
    long_sleeve: bool = False,
    platen_length: float = 0.58,
) -> tuple[list[str], np.ndarray, np.ndarray, list[tuple[int, int]], list[int], dict]:
    """The T-shirt skeleton in the flat layout: names, flat xy (V, 2), on_back (V,),
    edges, edge categories and regions. See `tshirt_skeleton`."""
    sz = garment.SIZES[size] if isinstance(size, str) else size
    xh = garment.hps_x(platen_length, sz)
    b = _Builder()
    side_tag = {1: "L", -1: "R"}

    # Neckline loop (rib): HPS_L -> front -> HPS_R -> back -> HPS_L.
    hps = {s: b.vertex(f"hps_{side_tag[s]}", (xh, s * sz.neck_width / 2)) for s in (1, -1)}

    def neck_pt(t: float, front: bool) -> np.ndarray:
        return garment.neckline(sz, t, front, xh)

    f_l = b.vertex("neck_front_L", neck_pt(0.75, True))
    f_c = b.vertex("neck_front_C", neck_pt(0.5, True))
    f_r = b.vertex("neck_front_R", neck_pt(0.25, True))
    k_r = b.vertex("neck_back_R", neck_pt(0.25, False), back=True)
    k_c = b.vertex("neck_back_C", neck_pt(0.5, False), back=True)
    k_l = b.vertex("neck_back_L", neck_pt(0.75, False), back=True)
    b.chain([hps[1], f_l, f_c, f_r, hps[-1], k_r, k_c, k_l, hps[1]], RIB)

    sp, ua, corner, arm_front, sleeve = {}, {}, {}, {}, {}
    for s in (1, -1):
        t = side_tag[s]
        p_sp = garment.shoulder_point(sz, s, xh)
        p_ua = garment.underarm_point(sz, s, xh)
        p_hps = np.array([xh, s * sz.neck_width / 2])
        # Shoulder seam (overlock): HPS -> mid -> shoulder point.
        sp[s] = b.vertex(f"shoulder_{t}", p_sp)
        mid = b.vertex(f"shoulder_mid_{t}", (p_hps + p_sp) / 2)
        b.chain([hps[s], mid, sp[s]], OVERLOCK)
        # Armhole loop (overlock): shoulder -> front curve -> underarm -> back curve.
        ua[s] = b.vertex(f"underarm_{t}", p_ua)
        curve = [garment.armhole(sz, s, f, xh) for f in (1 / 3, 2 / 3)]
        af = [b.vertex(f"armhole_front_{t}{i}", c) for i, c in enumerate(curve)]
        ab = [b.vertex(f"armhole_back_{t}{i}", c, back=True) for i, c in enumerate(curve)]
        arm_front[s] = af
        b.chain([sp[s], *af, ua[s], *ab[::-1], sp[s]], OVERLOCK)
        # Side seam (overlock): underarm -> 3 mids -> hem corner.
        p_corner = garment.hem_corner(sz, s, xh)
        sides = [
            b.vertex(f"side_{t}{i}", p_ua + f * (p_corner - p_ua))
            for i, f in enumerate((0.25, 0.5, 0.75))
        ]
        corner[s] = b.vertex(f"hem_corner_{t}", p_corner)
        b.chain([ua[s], *sides, corner[s]], OVERLOCK)
        # Sleeve underarm seam (overlock) and sleeve hem loop (coverstitch).
        top, bottom = garment.sleeve_corners(sz, s, long_sleeve, xh)
        n_mid = 3 if long_sleeve else 1
        umid = [
            b.vertex(f"sleeve_seam_{t}{i}", p_ua + (i + 1) / (n_mid + 1) * (bottom - p_ua))
            for i in range(n_mid)
        ]
        c_b = b.vertex(f"sleeve_hem_under_{t}", bottom)
        b.chain([ua[s], *umid, c_b], OVERLOCK)
        h_f = b.vertex(f"sleeve_hem_front_{t}", (top + bottom) / 2)
        c_t = b.vertex(f"sleeve_hem_top_{t}", top)
        h_b = b.vertex(f"sleeve_hem_back_{t}", (top + bottom) / 2, back=True)
        b.chain([c_b, h_f, c_t, h_b, c_b], COVERSTITCH)
        sleeve[s] = [*umid, c_b, h_f, c_t]

    # Hem loop (coverstitch): corner_L -> front -> corner_R -> back -> corner_L.
    x_hem = xh - sz.body_length
    ys = (0.25, 0.0, -0.25)
    hf = [b.vertex(f"hem_front_{i}", (x_hem, f * sz.half_chest)) for i, f in enumerate(ys)]
    hb = [
        b.vertex(f"hem_back_{i}", (x_hem, f * sz.half_chest), back=True) for i, f in enumerate(ys)
    ]
    b.chain([corner[1], *hf, corner[-1], *hb[::-1], corner[1]], COVERSTITCH)

    name = {n: i for i, n in enumerate(b.names)}
    regions = {
        "collar": [
            name[n]
            for n in (
                "hps_L",
                "neck_front_L",
                "neck_front_C",
                "neck_front_R",
                "hps_R",
                "shoulder_mid_L",
                "shoulder_mid_R",
                "shoulder_L",
                "shoulder_R",
            )
        ],
        "left_side": [*arm_front[1], ua[1], *[name[f"side_L{i}"] for i in range(3)], corner[1]],
        "right_side": [*arm_front[-1], ua[-1], *[name[f"side_R{i}"] for i in range(3)], corner[-1]],
        # The hem corners are left out: they lie past both the hem end and a long
        # edge of the board, so which edge unfolds them flips from state to state.
        "hem": hf,
    }
    return b.names, np.stack(b.flat), np.asarray(b.back), b.edges, b.cats, regions


def tshirt_skeleton(
    size: garment.TShirtSize | str = "M",
    long_sleeve: bool = False,
    platen: Platen | None = None,
) -> Skeleton:
    """Skeleton of a crew-neck T-shirt dressed on the platen in the aligned pose.

    Vertices lie on the neckline (rib), shoulder seams, armhole loops, side seams,
    sleeve underarm seams (overlock) and the hem and sleeve hems (coverstitch): 46
    vertices and 52 edges for short sleeves, 50 and 56 for long sleeves (three more
    points along each longer underarm seam). The flat layout (neck toward +x) is
    wrapped onto the board with `wrap_onto_platen`: front on top, back underneath,
    what extends past an edge hangs down from it.

    Control regions (for the servo): ``collar`` (front neckline, HPS, shoulders),
    ``left_side`` and ``right_side`` (front armhole, side seam, hem corner),
    ``hem`` (the three front hem points between the corners).

    Example:
        >>> sk = tshirt_skeleton("M")
        >>> sk.template.shape, sk.edges.shape
        ((46, 3), (52, 2))
    """
    platen = Platen() if platen is None else platen
    names, flat, back, edges, cats, regions = tshirt_flat_layout(
        size, long_sleeve, float(platen.length)
    )
    template = _wrap_onto_platen(flat, back, platen)
    return build_skeleton(np.asarray(template), edges, cats, regions, names)


#: Control regions whose vertices lie on the board's top or on the taut hem past its
#: end, by vertex name (see `with_regions`). In the simulated cell the side seams
#: hang about 12 cm over the long edges of the 28 cm board and their drape does not
#: follow the shirt's in-plane pose, so the paper-style side regions mislead the servo.
BOARD_REGIONS: dict[str, tuple[str, ...]] = {
    "collar": ("hps_L", "neck_front_L", "neck_front_C", "neck_front_R", "hps_R"),
    "hem": ("hem_front_0", "hem_front_1", "hem_front_2"),
}


def with_regions(skeleton: Skeleton, regions: Mapping[str, Sequence[str]]) -> Skeleton:
    """The skeleton with its control regions replaced by ``regions`` (name -> vertex
    names). Raises ValueError for an unknown vertex name or a region of fewer than 2
    distinct vertices.

    Example:
        >>> sk = with_regions(tshirt_skeleton("M"), BOARD_REGIONS)
        >>> sk.region_names
        ('collar', 'hem')
    """
    ids = {}
    for name, verts in regions.items():
        unknown = [v for v in verts if v not in skeleton.vertex_names]
        if unknown:
            raise ValueError(f"region {name!r}: unknown vertices {unknown}")
        idx = sorted({skeleton.vertex_index(v) for v in verts})
        if len(idx) < 2:
            raise ValueError(f"region {name!r} needs at least 2 distinct vertices")
        ids[name] = idx
    m = max(len(v) for v in ids.values())
    rv = np.zeros((len(ids), m), np.int32)
    rm = np.zeros((len(ids), m), bool)
    for r, idx in enumerate(ids.values()):
        rv[r, : len(idx)] = idx
        rm[r, : len(idx)] = True
    return skeleton.replace(
        region_vertices=jax.device_put(rv), region_mask=jax.device_put(rm), region_names=tuple(ids)
    )
