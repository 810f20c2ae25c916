"""XPBD cloth on a generic triangle mesh, in pure JAX.

Constraints are distances: every mesh edge (stretch; the triangle diagonals of the
structured pattern grids also resist shear) and, for every pair of triangles sharing
an edge, the two opposite vertices (bending). They are graph-coloured once so that
each colour is solved in parallel without conflicts (Gauss-Seidel across colours,
one pass per substep, the "small steps" form of XPBD). Collisions with the platen box
and the table are resolved by projection with a position-based Coulomb friction, and
the two garment layers are kept apart where the board does not separate them (see
`ClothModel.layer_pairs`). Pinned vertices follow kinematic targets (the grippers).

One world: ``cloth_step(model, params, state, pins, dt) -> state``; vmap over worlds.
"""

from __future__ import annotations

import functools

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax._checks import check_shape
from s2g_jax._xyz import dot3
from s2g_jax.geometry.platen import Platen
from s2g_jax.sim.cloth_contact import (  # noqa: F401 (board_distance, contact_friction: API)
    _box,
    _collide,
    board_distance,
    contact_friction,
)


@struct.dataclass
class ClothModel:
    """Static cloth topology and rest state (build with `build_cloth`).

    Attributes:
        inv_mass: (V,) float32, inverse vertex masses (1/kg).
        con_idx: (C, M, 2) int32, constraint vertex pairs per colour (padded).
        con_rest: (C, M) float32, rest distances (m).
        con_bend: (C, M) bool, True for bending constraints, False for stretch.
        con_valid: (C, M) bool, False on padding.
        con_slot: (C, V) int32, the constraint of each colour that moves each vertex
            (M where none does): updates are gathers, not scatters.
        con_sign: (C, V) float32, +1 if the vertex is that constraint's first end,
            -1 if its second, 0 if none.
        con_shear: (C, M) bool, True for the stretch edges that are the long
            diagonal of every triangle they border (the cell diagonals of a grid
            mesh): in-plane shear loads these, and `ClothParams.shear_compliance`
            can soften them alone.
        layer_pairs: (P, 2) int32, (outer, inner) vertex pairs of the two layers;
            outside the board the outer one is kept ``layer_gap`` farther from it.
        faces: (F, 3) int32, triangles (for rendering and area).
        distance_pass: static, how a step is computed: ``"xla"`` (any backend),
            ``"fused"`` (the whole step, every substep, as one Pallas kernel per
            world, `cloth_fused`; GPUs only), or ``"fused-interpret"`` (that kernel
            in Pallas's interpreter, any backend; slow, for tests). Set with
            ``model.replace(distance_pass="fused")``.
        distance_passes: static, Gauss-Seidel passes over the distance constraints
            per substep (>= 1). One pass leaves the near-inextensible edges
            noticeably elastic: against MuJoCo C flex on a dragged square the
            cloth stretched 1.9 % with one pass, 0.8 % with two and 0.5 % with four
            (flex 0.2 %; `experiments/cloth_vs_flex.py --distance-passes`).
    """

    inv_mass: jax.Array
    con_idx: jax.Array
    con_rest: jax.Array
    con_bend: jax.Array
    con_valid: jax.Array
    con_slot: jax.Array
    con_sign: jax.Array
    con_shear: jax.Array
    layer_pairs: jax.Array
    faces: jax.Array
    distance_pass: str = struct.field(pytree_node=False, default="xla")
    distance_passes: int = struct.field(pytree_node=False, default=1)

    @property
    def num_vertices(self) -> int:
        return int(self.inv_mass.shape[0])


@struct.dataclass
class ClothParams:
    """Traced cloth and contact parameters (defaults: cotton jersey on an aluminium board).

    Attributes:
        stretch_compliance: () XPBD compliance of edges (m/N); 0 is inextensible.
        shear_compliance: None, or () compliance of the shear edges alone
            (`ClothModel.con_shear`, m/N). None (the default) treats them as every
            other edge. A triangle mesh whose edges all have one compliance resists
            in-plane shear about as much as stretch; woven and knitted cloth shears far
            more easily than it stretches, so a larger value here is the softer shear
            of real cloth. Not supported by the fused step (``distance_pass="xla"``
            only).
        bend_compliance: () compliance of bending pairs (m/N); large is limp.
        damping: () linear velocity damping rate (1/s).
        gravity: (3,) m/s^2.
        friction: () Coulomb coefficient against board and table.
        side_friction_scale: () multiplies ``friction`` where the contact normal is
            not +z: the board's ends, sides, underside and rounded edges (blended by
            the normal's z component). 1 is one coefficient everywhere. A coarse mesh
            wraps the board's end with edges whose chord cuts the corner, so a vertex
            on the end face is pulled straight into it and friction holds it however
            hard the cloth is pulled (docs/paper_results.md, "Where the floor comes
            from"); 0 lets it slide.
        thickness: () collision margin kept between cloth and solids (m).
        edge_radius: () rounding of the board's edges (m).
        layer_gap: () minimum separation of the two layers off the board (m).
        layer_push_speed: () fastest the two layers are pushed apart (m/s); faster
            separates sooner but pumps energy into the cloth.
        platen: board dimensions (top at z = 0).
        table_z: () height of the table top (m).
        max_speed: () vertex speeds are clamped to this (m/s), a safety net.
    """

    stretch_compliance: jax.Array | float = 1e-7
    shear_compliance: jax.Array | float | None = None
    bend_compliance: jax.Array | float = 1.0
    damping: jax.Array | float = 1.0
    gravity: jax.Array = struct.field(default_factory=lambda: jnp.array([0.0, 0.0, -9.81]))
    friction: jax.Array | float = 0.4
    side_friction_scale: jax.Array | float = 1.0
    thickness: jax.Array | float = 0.003
    edge_radius: jax.Array | float = 0.005
    layer_gap: jax.Array | float = 0.003
    layer_push_speed: jax.Array | float = 0.2
    platen: Platen = struct.field(default_factory=Platen)
    table_z: jax.Array | float = -0.75
    max_speed: jax.Array | float = 5.0


@struct.dataclass
class ClothState:
    """Positions x (V, 3) and velocities v (V, 3) of the cloth vertices (m, m/s)."""

    x: jax.Array
    v: jax.Array


@struct.dataclass
class Pins:
    """Kinematically driven vertices.

    Attributes:
        index: (K,) int32, pinned vertex ids.
        target: (K, 3) float, where each pinned vertex must be at the end of the step.
        active: (K,) bool, False releases a pin (the vertex moves freely).
    """

    index: jax.Array
    target: jax.Array
    active: jax.Array


def build_cloth(
    rest: np.ndarray,
    faces: np.ndarray,
    density: float = 0.17,
    layer_pairs: np.ndarray | None = None,
) -> ClothModel:
    """Build the constraint set of a triangle mesh from its rest shape.

    Args:
        rest: (V, 2) or (V, 3) rest positions (m); a flat pattern may be 2D.
        faces: (F, 3) int triangles.
        density: areal density (kg/m^2); vertex mass is a third of its faces' area.
        layer_pairs: (P, 2) int (outer, inner) pairs or None.

    Raises ValueError on a vertex in no face, a zero-area face or bad indices.

    Example:
        >>> xy = np.array([[0, 0], [1, 0], [1, 1], [0, 1.0]])
        >>> build_cloth(xy, np.array([[0, 1, 2], [0, 2, 3]])).con_idx.shape[-1]
        2
    """
    rest = np.asarray(rest, np.float64)
    if rest.ndim != 2 or rest.shape[1] not in (2, 3):
        raise ValueError(f"rest must have shape (V, 2|3), got {rest.shape}")
    if rest.shape[1] == 2:
        rest = np.concatenate([rest, np.zeros((len(rest), 1))], 1)
    faces = np.asarray(faces, np.int64)
    nv = len(rest)
    if faces.ndim != 2 or faces.shape[1] != 3 or faces.min() < 0 or faces.max() >= nv:
        raise ValueError("faces must be (F, 3) vertex ids in range")
    p = rest[faces]
    area = 0.5 * np.linalg.norm(np.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), axis=1)
    if np.any(area < 1e-12):
        raise ValueError(f"{int(np.sum(area < 1e-12))} faces have zero area")
    mass = np.zeros(nv)
    np.add.at(mass, faces.ravel(), np.repeat(area / 3 * density, 3))
    if np.any(mass == 0):
        raise ValueError("some vertices belong to no face")

    # Stretch: unique edges. Bending: opposite vertices of triangle pairs.
    half = np.concatenate([faces[:, [0, 1, 2]], faces[:, [1, 2, 0]], faces[:, [2, 0, 1]]])
    key = np.sort(half[:, :2], axis=1)
    order = np.lexsort((key[:, 1], key[:, 0]))
    key, opp = key[order], half[order, 2]
    stretch = np.unique(key, axis=0)
    same = np.all(key[1:] == key[:-1], axis=1)
    i = np.nonzero(same)[0]
    bend_edge, c, d = key[i], opp[i], opp[i + 1]
    keep = c != d
    bend_edge, c, d = bend_edge[keep], c[keep], d[keep]
    bend = np.stack([c, d], 1)
    bend_rest = _unfolded_distance(rest, bend_edge, c, d)
    stretch_rest = np.linalg.norm(rest[stretch[:, 0]] - rest[stretch[:, 1]], axis=1)

    shear = _shear_edges(rest, key, opp, stretch)

    pairs = np.concatenate([stretch, bend])
    rest_len = np.concatenate([stretch_rest, bend_rest])
    is_bend = np.concatenate([np.zeros(len(stretch), bool), np.ones(len(bend), bool)])
    is_shear = np.concatenate([shear, np.zeros(len(bend), bool)])
    colour = _greedy_colouring(pairs, nv)
    n_col = int(colour.max()) + 1
    m = int(np.bincount(colour).max())
    idx = np.zeros((n_col, m, 2), np.int32)
    rl = np.zeros((n_col, m), np.float32)
    bd = np.zeros((n_col, m), bool)
    sh = np.zeros((n_col, m), bool)
    valid = np.zeros((n_col, m), bool)
    slot = np.full((n_col, nv), m, np.int32)
    sign = np.zeros((n_col, nv), np.float32)
    for k in range(n_col):
        sel = np.nonzero(colour == k)[0]
        idx[k, : len(sel)] = pairs[sel]
        rl[k, : len(sel)] = rest_len[sel]
        bd[k, : len(sel)] = is_bend[sel]
        sh[k, : len(sel)] = is_shear[sel]
        valid[k, : len(sel)] = True
        slot[k, pairs[sel, 0]] = np.arange(len(sel))
        slot[k, pairs[sel, 1]] = np.arange(len(sel))
        sign[k, pairs[sel, 0]] = 1.0
        sign[k, pairs[sel, 1]] = -1.0
    lp = np.zeros((0, 2), np.int32) if layer_pairs is None else np.asarray(layer_pairs, np.int32)
    # each vertex in at most one pair: the separation's updates must not collide
    if lp.size and (lp.min() < 0 or lp.max() >= nv or len(np.unique(lp)) != lp.size):
        raise ValueError("layer_pairs must be (P, 2) vertex ids in range, no vertex twice")
    return ClothModel(
        # device_put, not jnp.asarray: the latter compiles a program per shape
        inv_mass=jax.device_put(np.asarray(1.0 / mass, np.float32)),
        con_idx=jax.device_put(idx),
        con_rest=jax.device_put(rl),
        con_bend=jax.device_put(bd),
        con_valid=jax.device_put(valid),
        con_slot=jax.device_put(slot),
        con_sign=jax.device_put(sign),
        con_shear=jax.device_put(sh),
        layer_pairs=jax.device_put(lp.reshape(-1, 2)),
        faces=jax.device_put(np.asarray(faces, np.int32)),
    )


def _shear_edges(rest, half_key, half_opp, stretch, ratio: float = 1.2) -> np.ndarray:
    """(E,) bool for the unique edges ``stretch`` (E, 2): True where the edge is, in
    every triangle it borders, longer than ``ratio`` x each of the triangle's other two
    edges (a grid cell's diagonal: sqrt(2) x its sides). ``half_key`` (H, 2) sorted
    edge ends and ``half_opp`` (H,) the opposite vertex of each half-edge."""

    def length(a, b):
        return np.linalg.norm(rest[a] - rest[b], axis=1)

    own = length(half_key[:, 0], half_key[:, 1])
    others = np.maximum(length(half_key[:, 0], half_opp), length(half_key[:, 1], half_opp))
    long = own > ratio * others
    _, which = np.unique(half_key, axis=0, return_inverse=True)
    every = np.ones(len(stretch), bool)
    np.logical_and.at(every, which.reshape(-1), long)
    return every


def _unfolded_distance(rest: np.ndarray, edge: np.ndarray, c: np.ndarray, d: np.ndarray):
    """Distance of c and d with their two triangles unfolded flat about the shared edge.

    Seams fold the pattern onto itself (front over back), so the rest distance of a
    bending pair is taken with the hinge open (dihedral 180 degrees), not as stitched.
    """
    a, b = rest[edge[:, 0]], rest[edge[:, 1]]
    e = b - a
    e = e / np.linalg.norm(e, axis=1, keepdims=True)

    def split(p):
        s = np.sum((p - a) * e, axis=1)
        h = np.linalg.norm(p - a - s[:, None] * e, axis=1)
        return s, h

    sc, hc = split(rest[c])
    sd, hd = split(rest[d])
    return np.sqrt((sc - sd) ** 2 + (hc + hd) ** 2)


def _greedy_colouring(pairs: np.ndarray, nv: int) -> np.ndarray:
    """Colour constraints so that no two of one colour share a vertex, with colours
    of nearly equal size (each colour is padded to the largest, so balance is speed).

    Greedy in a fixed pseudo-random order; each constraint takes the least-filled
    colour that neither of its vertices uses yet, opening a new colour only when
    all are taken.
    """
    order = np.random.default_rng(0).permutation(len(pairs))
    used: list[set[int]] = [set() for _ in range(nv)]
    sizes: list[int] = []
    colour = np.empty(len(pairs), np.int64)
    for n in order.tolist():
        i, j = int(pairs[n, 0]), int(pairs[n, 1])
        taken = used[i] | used[j]
        free = [k for k in range(len(sizes)) if k not in taken]
        if free:
            k = min(free, key=sizes.__getitem__)
        else:
            k = len(sizes)
            sizes.append(0)
        colour[n] = k
        sizes[k] += 1
        used[i].add(k)
        used[j].add(k)
    return colour


_TOPOLOGY = ("con_idx", "con_rest", "con_bend", "con_valid", "con_slot", "con_sign")


def _distance_pass(topo, x, w, alpha, alpha_b):
    """One Gauss-Seidel pass over the colours for ``x`` (V, *B, 3), ``w`` (V, *B) and
    compliances ``alpha``, ``alpha_b`` (*B) over h^2; ``B`` is empty for one world and
    the world axis for many (vertex-major: each gathered vertex is one contiguous row
    of all worlds). ``topo``: the `_TOPOLOGY` arrays of a `ClothModel`, and
    optionally a seventh, (C, M) compliance over h^2 added to each constraint's.

    For one world the colours are a Python loop, unrolled into the compiled program:
    on 2 CPU cores one world of the 5 cm shirt stepped 1.7x faster than with a
    ``lax.scan`` over the colours (whose dynamic slices and loop keep XLA from fusing
    one colour into the next). For many worlds (vertex-major) the scan was as fast or
    faster (5.5-6.5e6 against 5.2-5.5e6 vertex-substeps/s at 64 worlds) and compiles
    sooner, so it stays."""
    tail = (slice(None),) + (None,) * (x.ndim - 2)  # (M,) -> (M, *1) against (M, *B)

    def colour(x, c):
        idx, rest, bend, valid, slot, sign, *extra = c
        i, j = idx[:, 0], idx[:, 1]
        d = x[i] - x[j]
        dist = jnp.sqrt(dot3(d, d) + 1e-18)
        n = d / dist[..., None]
        a = jnp.where(bend[tail], alpha_b, alpha)
        if extra:  # per-constraint compliance added to the class's (the shear edges')
            a = a + extra[0][tail]
        dl = -(dist - rest[tail]) / (w[i] + w[j] + a + 1e-12)
        dl = jnp.where(valid[tail], dl, 0.0)
        corr = jnp.concatenate([dl[..., None] * n, jnp.zeros((1, *x.shape[1:]), x.dtype)])
        return x + (w * sign[tail])[..., None] * corr[slot], None

    if x.ndim == 2:  # one world: unrolled
        for k in range(topo[0].shape[0]):
            x, _ = colour(x, tuple(a[k] for a in topo))
        return x
    return jax.lax.scan(colour, x, topo)[0]


@jax.custom_batching.custom_vmap
def _distance_pass_one(topo, x, w, alpha, alpha_b):
    """`_distance_pass` of one world, x (V, 3); under vmap over worlds it runs the
    vertex-major form (`_distance_pass_worlds`)."""
    return _distance_pass(topo, x, w, alpha, alpha_b)


def _worlds_rule(run):
    """A `custom_vmap` rule for a distance pass over worlds: ``run(topo, x (B, V, 3),
    w (B, V), alpha (B,), alpha_b (B,))`` with the unbatched arguments broadcast to
    the B worlds; a batch of topologies falls back to vmap of the plain pass."""

    def rule(axis_size, in_batched, topo, x, w, alpha, alpha_b):
        if any(jax.tree.leaves(in_batched[0])):  # a batch of topologies: the plain form
            axes = jax.tree.map(lambda b: 0 if b else None, tuple(in_batched))
            return jax.vmap(_distance_pass, in_axes=axes)(topo, x, w, alpha, alpha_b), True
        x, w, alpha, alpha_b = (
            a if b else jnp.broadcast_to(a, (axis_size, *jnp.shape(a)))
            for a, b in zip((x, w, alpha, alpha_b), in_batched[1:], strict=True)
        )
        return run(topo, x, w, alpha, alpha_b), True

    return rule


def _distance_pass_worlds(topo, x, w, alpha, alpha_b):
    # vmap gives (B, V, 3) with the world axis first, so a shared-index gather of a
    # vertex reads one 12-byte row per world, B of them V rows apart. Vertex-major,
    # it reads one contiguous (B, 3) block: 64-256 worlds of the 3 cm shirt stepped
    # 1.06-1.40x (mostly 1.37x) faster on 2 CPU cores (same process, alternating).
    out = _distance_pass(topo, jnp.swapaxes(x, 0, 1), w.T, alpha, alpha_b)
    return jnp.swapaxes(out, 0, 1)


_distance_pass_one.def_vmap(_worlds_rule(_distance_pass_worlds))


@functools.lru_cache(maxsize=8)
def _fused_step_one(interpret: bool, num_substeps: int):
    """One world's `cloth_step` as the kernel of `cloth_fused` (B = 1); a vmap over
    worlds that share the model runs all of them in one kernel."""
    from s2g_jax.sim.cloth_fused import fused_cloth_step

    run = functools.partial(fused_cloth_step, num_substeps=num_substeps, interpret=interpret)

    def lead(tree):
        return jax.tree.map(lambda a: jnp.asarray(a)[None], tree)

    @jax.custom_batching.custom_vmap
    def one(model, params, x, v, pins, dt):
        xs, vs = run(model, lead(params), x[None], v[None], lead(pins), jnp.asarray(dt)[None])
        return xs[0], vs[0]

    @one.def_vmap
    def rule(axis_size, in_batched, model, params, x, v, pins, dt):
        if any(jax.tree.leaves(in_batched[0])):
            raise ValueError("distance_pass='fused' needs one ClothModel for all worlds")

        def worlds(tree, batched):  # params and dt may stay shared; the rest gets B
            return jax.tree.map(
                lambda a, bt: a if bt else jnp.broadcast_to(a, (axis_size, *jnp.shape(a))),
                tree, batched,
            )  # fmt: skip

        x, v, pins = (worlds(t, bt) for t, bt in zip((x, v, pins), in_batched[2:5], strict=True))
        return run(model, params, x, v, pins, dt), (True, True)

    return one


#: ``ClothModel.distance_pass`` values; the "fused" ones run the whole step as a kernel
DISTANCE_PASSES = ("xla", "fused", "fused-interpret")


def check_distance_pass(name: str) -> None:
    """Raise a ValueError unless ``name`` is one of `DISTANCE_PASSES`."""
    if name not in DISTANCE_PASSES:
        raise ValueError(f"distance_pass must be one of {DISTANCE_PASSES}, got {name!r}")


def check_distance_passes(passes: int) -> None:
    """Raise a ValueError unless ``passes`` is a positive int."""
    if not isinstance(passes, int) or isinstance(passes, bool) or passes < 1:
        raise ValueError(f"distance_passes must be an int >= 1, got {passes!r}")


def _solve_distances(model: ClothModel, params: ClothParams, x, w, h):
    """``model.distance_passes`` Gauss-Seidel passes over the colours (XPBD, lambda
    reset every substep); more than one pass runs as a loop, so the program does not
    grow with the count."""
    alpha = jnp.asarray(params.stretch_compliance, x.dtype) / h**2
    alpha_b = jnp.asarray(params.bend_compliance, x.dtype) / h**2
    topo = tuple(getattr(model, name) for name in _TOPOLOGY)
    if params.shear_compliance is not None:  # the shear edges' own compliance
        alpha_s = jnp.asarray(params.shear_compliance, x.dtype) / h**2
        topo = (*topo, jnp.where(model.con_shear, alpha_s - alpha, 0.0).astype(x.dtype))
    if model.distance_passes == 1:
        return _distance_pass_one(topo, x, w, alpha, alpha_b)
    one = lambda _, y: _distance_pass_one(topo, y, w, alpha, alpha_b)  # noqa: E731
    return jax.lax.fori_loop(0, model.distance_passes, one, x)


def _separate_layers(model: ClothModel, params: ClothParams, x, w, h):
    """Keep the outer layer at least layer_gap outside the inner one, off the board."""
    if model.layer_pairs.shape[0] == 0:
        return x
    o, i = model.layer_pairs[:, 0], model.layer_pairs[:, 1]
    mid = 0.5 * (x[o] + x[i])
    lo, hi = _box(params.platen)
    away = mid - jnp.clip(mid, lo, hi)
    dist = jnp.sqrt(dot3(away, away))
    n = away / jnp.maximum(dist, 1e-9)[:, None]
    c = dot3(x[o] - x[i], n) - jnp.asarray(params.layer_gap)
    active = (dist > jnp.asarray(params.thickness)) & (c < 0)
    wsum = w[o] + w[i]
    # A gentle push, at most layer_push_speed * h per substep. The normal is only a
    # proxy (from the pair's midpoint), so the pushes of neighbouring pairs disagree
    # and the distance constraints pull back: each substep's correction becomes
    # velocity. At the old cap (one thickness, 3 mm per substep, up to ~6 m/s) this
    # kept the dressed shirt moving for good (median 7 cm/s, max 1.8 m/s after 3 s
    # held); capped at 0.2 m/s it comes to rest like a shirt with no separation.
    push = jnp.minimum(-c, jnp.asarray(params.layer_push_speed) * h)
    corr = jnp.where(active & (wsum > 0), push / jnp.maximum(wsum, 1e-12), 0.0)
    x = x.at[o].add((w[o] * corr)[:, None] * n)
    return x.at[i].add(-(w[i] * corr)[:, None] * n)


def cloth_step(
    model: ClothModel,
    params: ClothParams,
    state: ClothState,
    pins: Pins,
    dt: jax.Array | float = 1 / 240,
    num_substeps: int = 8,
) -> ClothState:
    """Advance the cloth by dt seconds in ``num_substeps`` XPBD substeps (static).

    Eight substeps per 1/240 s keep stretch near 2 % on a draped and dragged
    square (experiments/cloth_vs_flex.py); four run twice as fast at about 7 %.

    Pinned vertices move on a straight line from where they are to their targets
    over the step and are not moved by constraints or collisions.

    Args:
        model, params: from `build_cloth` / `ClothParams`.
        state: x, v (V, 3).
        pins: kinematic targets at the end of the step.
        dt: () step length (s).

    Returns:
        The new state.

    Example:
        >>> state = cloth_step(model, ClothParams(), state, pins)  # doctest: +SKIP
    """
    nv = model.num_vertices
    check_shape("state.x", state.x, (nv, 3))
    k = check_shape("pins.index", pins.index, ("K",))["K"]
    check_shape("pins.target", pins.target, (k, 3))
    check_distance_pass(model.distance_pass)
    check_distance_passes(model.distance_passes)
    if model.distance_pass != "xla":  # the whole step as one kernel (`cloth_fused`)
        if params.shear_compliance is not None:
            raise ValueError(
                "ClothParams.shear_compliance needs ClothModel.distance_pass='xla'; "
                f"the {model.distance_pass!r} step has one compliance for all edges"
            )
        run = _fused_step_one(model.distance_pass == "fused-interpret", num_substeps)
        x, v = run(model, params, state.x, state.v, pins, dt)
        return ClothState(x=x, v=v)
    h = jnp.asarray(dt) / num_substeps
    pinned = jnp.zeros((nv,), bool).at[pins.index].max(pins.active)
    w = jnp.where(pinned, 0.0, model.inv_mass)
    start = state.x[pins.index]
    g = jnp.asarray(params.gravity)
    decay = jnp.exp(-jnp.asarray(params.damping) * h)

    def substep(carry, s):
        x, v = carry
        v = jnp.where(pinned[:, None], 0.0, (v + h * g) * decay)
        speed = jnp.sqrt(dot3(v, v))[..., None]
        v = v * jnp.minimum(1.0, jnp.asarray(params.max_speed) / jnp.maximum(speed, 1e-12))
        x_prev = x
        x = x + h * v
        frac = (s + 1.0) / num_substeps
        pin_pos = start + frac * (pins.target - start)
        x = x.at[pins.index].set(jnp.where(pins.active[:, None], pin_pos, x[pins.index]))
        x = _solve_distances(model, params, x, w, h)
        x = _separate_layers(model, params, x, w, h)
        x = _collide(params, x, x_prev, w)
        v = (x - x_prev) / h
        return (x, v), None

    (x, v), _ = jax.lax.scan(substep, (state.x, state.v), jnp.arange(num_substeps))
    return ClothState(x=x, v=v)


def edge_stretch(model: ClothModel, x: jax.Array) -> jax.Array:
    """Relative elongation (|d| - rest) / rest of every stretch constraint, (C, M),
    -inf on padding and bending constraints."""
    i, j = model.con_idx[..., 0], model.con_idx[..., 1]
    d = jnp.linalg.norm(x[i] - x[j], axis=-1)
    r = (d - model.con_rest) / jnp.maximum(model.con_rest, 1e-9)
    return jnp.where(model.con_valid & ~model.con_bend, r, -jnp.inf)


def stretch_ratio(model: ClothModel, x: jax.Array) -> jax.Array:
    """() largest relative elongation of any stretch constraint."""
    return jnp.max(edge_stretch(model, x))


def kinetic_energy(model: ClothModel, v: jax.Array) -> jax.Array:
    """() kinetic energy of the free vertices (J)."""
    m = 1.0 / model.inv_mass
    return 0.5 * jnp.sum(m * jnp.sum(v * v, -1))
