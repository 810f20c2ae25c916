"""XPBD cloth: constraint set, contact, friction against Coulomb's law, pins, jit/vmap."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax.sim.cloth import (
    ClothParams,
    ClothState,
    Pins,
    board_distance,
    build_cloth,
    cloth_step,
    contact_friction,
    kinetic_energy,
    stretch_ratio,
)


def grid(n: int, size: float):
    u = np.linspace(-size / 2, size / 2, n)
    xy = np.stack(np.meshgrid(u, u, indexing="xy"), -1).reshape(-1, 2)
    f = []
    for j in range(n - 1):
        for i in range(n - 1):
            a, b, c, d = j * n + i, j * n + i + 1, (j + 1) * n + i + 1, (j + 1) * n + i
            f += [(a, b, c), (a, c, d)]
    return xy, np.asarray(f)


def run(model, params, state, pins, steps, **kw):
    step = jax.jit(lambda s: cloth_step(model, params, s, pins, **kw))
    for _ in range(steps):
        state = step(state)
    return state


def test_constraints_cover_edges_and_bends_once_without_conflicts():
    xy, f = grid(5, 0.2)
    model = build_cloth(xy, f)
    idx = np.asarray(model.con_idx)
    valid = np.asarray(model.con_valid)
    for k in range(idx.shape[0]):
        used = idx[k][valid[k]].ravel()
        assert len(used) == len(set(used.tolist())), "a vertex appears twice in one colour"
    pairs = {tuple(sorted(p)) for p in idx[valid].tolist()}
    edges = {
        tuple(sorted(e)) for t in f.tolist() for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
    }
    # brute force: opposite vertices of every pair of faces sharing an edge
    bends = set()
    for i in range(len(f)):
        for j in range(i + 1, len(f)):
            shared = set(f[i]) & set(f[j])
            if len(shared) == 2:
                bends.add(tuple(sorted((set(f[i]) - shared) | (set(f[j]) - shared))))
    assert pairs == edges | bends
    assert valid.sum() == len(edges | bends)
    rest = np.asarray(model.con_rest)[valid]
    i, j = idx[valid][:, 0], idx[valid][:, 1]
    np.testing.assert_allclose(rest, np.linalg.norm(xy[i] - xy[j], axis=1), rtol=1e-6)
    mass = 1 / np.asarray(model.inv_mass)
    assert mass.sum() == pytest.approx(0.17 * 0.2 * 0.2, rel=1e-5)


def test_board_distance_against_brute_force(rng):
    params = ClothParams(edge_radius=0.005)
    p = rng.uniform([-0.35, -0.2, -0.06], [0.35, 0.2, 0.04], (300, 3))
    sdf, n = board_distance(params, jnp.asarray(p, jnp.float32))
    # brute force: distance to a dense sampling of the inner (shrunk) box, minus the radius
    lo, hi = np.array([-0.29, -0.14, -0.02]) + 0.005, np.array([0.29, 0.14, 0.0]) - 0.005
    g = [np.linspace(lo[i], hi[i], k) for i, k in enumerate((291, 141, 11))]
    q = np.stack(np.meshgrid(*g, indexing="ij"), -1).reshape(-1, 3)
    outside = np.any((p < lo) | (p > hi), axis=1)
    for k in np.nonzero(outside)[0][:60]:
        d = np.sqrt(np.min(np.sum((q - p[k]) ** 2, 1))) - 0.005
        assert abs(float(sdf[k]) - d) < 2e-3
        # the normal points from the nearest surface point to p
        near = q[np.argmin(np.sum((q - p[k]) ** 2, 1))]
        if d > 0.01:  # far enough for the sampled direction to be sharp
            v = (p[k] - near) / np.linalg.norm(p[k] - near)
            assert np.dot(np.asarray(n[k]), v) > 0.98
    np.testing.assert_allclose(np.linalg.norm(np.asarray(n), axis=1), 1.0, atol=1e-5)


def test_hanging_cloth_stays_finite_inextensible_and_comes_to_rest():
    xy, f = grid(7, 0.3)
    model = build_cloth(xy, f)
    x = np.stack([xy[:, 0], np.zeros(len(xy)), xy[:, 1] + 0.9], 1)  # hanging in the xz plane
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((len(x), 3)))
    top = np.argsort(-x[:, 2])[:2]
    pins = Pins(jnp.asarray(top), jnp.asarray(x[top], jnp.float32), jnp.ones(2, bool))
    params = ClothParams()
    energies = []
    for _ in range(6):
        state = run(model, params, state, pins, 80)
        energies.append(float(kinetic_energy(model, state.v)))
        assert np.all(np.isfinite(np.asarray(state.x)))
    assert float(stretch_ratio(model, state.x)) < 0.05
    assert energies[-1] < 1e-6 and max(energies) < 0.05
    np.testing.assert_allclose(np.asarray(state.x[top]), x[top], atol=1e-6)


def test_draped_cloth_never_inside_board_or_table():
    xy, f = grid(9, 0.5)
    model = build_cloth(xy, f)
    x = np.concatenate([xy, np.full((len(xy), 1), 0.05)], 1)
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((len(x), 3)))
    pins = Pins(jnp.zeros(1, jnp.int32), jnp.zeros((1, 3)), jnp.zeros(1, bool))
    params = ClothParams(table_z=-0.1)
    for _ in range(4):
        state = run(model, params, state, pins, 60)
        sdf, _ = board_distance(params, state.x)
        assert float(jnp.min(sdf)) > 0.003 - 1e-4
        assert float(jnp.min(state.x[:, 2])) >= -0.1 + 0.003 - 1e-5
    # it drapes: the middle rests on the board, the overhang hangs down its sides
    mid = np.argmin(np.linalg.norm(xy, axis=1))
    assert float(state.x[mid, 2]) == pytest.approx(0.003, abs=1e-3)
    assert float(jnp.min(state.x[:, 2])) < -0.05


@pytest.mark.parametrize("mu", [0.3, 0.6])
def test_sliding_stops_at_coulomb_distance(mu):
    # A small sheet sliding on the board at v0 stops after v0^2 / (2 mu g).
    xy, f = grid(4, 0.06)
    model = build_cloth(xy, f)
    x = np.concatenate([xy, np.full((len(xy), 1), 0.003)], 1)
    v0 = 0.4
    v = np.tile([v0, 0.0, 0.0], (len(x), 1))
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.asarray(v, jnp.float32))
    pins = Pins(jnp.zeros(1, jnp.int32), jnp.zeros((1, 3)), jnp.zeros(1, bool))
    params = ClothParams(friction=mu, damping=0.0)
    state = run(model, params, state, pins, 120, num_substeps=8)
    travelled = float(jnp.mean(state.x[:, 0] - x[:, 0]))
    expected = v0**2 / (2 * mu * 9.81)
    assert travelled == pytest.approx(expected, rel=0.25)
    assert float(jnp.max(jnp.abs(state.v))) < 1e-3


def test_side_friction_scales_friction_off_the_top():
    """The coefficient is ``friction`` on the top (normal +z), ``friction * scale``
    on vertical faces and the underside, linear in the normal's z in between."""
    p = ClothParams(friction=0.4, side_friction_scale=0.25)
    got = contact_friction(p, jnp.array([1.0, 0.5, 0.0, -1.0]))
    np.testing.assert_allclose(got, 0.4 * np.array([1.0, 0.5 + 0.5 * 0.25, 0.25, 0.25]), rtol=1e-6)
    np.testing.assert_allclose(contact_friction(ClothParams(), jnp.array([0.0, 0.7])), 0.4)


def test_jit_and_vmap_match_plain_call(rng):
    xy, f = grid(4, 0.1)
    model = build_cloth(xy, f)
    params = ClothParams()
    x = np.concatenate([xy, np.full((len(xy), 1), 0.02)], 1)
    xs = jnp.asarray(x[None] + rng.normal(0, 0.002, (3, *x.shape)), jnp.float32)
    pins = Pins(jnp.array([0]), jnp.asarray(x[:1] + 0.01, jnp.float32), jnp.array([True]))

    def step(xi):
        return cloth_step(model, params, ClothState(xi, jnp.zeros_like(xi)), pins).x

    plain = jnp.stack([step(xi) for xi in xs])
    np.testing.assert_allclose(jax.jit(step)(xs[0]), plain[0], atol=1e-6)
    np.testing.assert_allclose(jax.vmap(step)(xs), plain, atol=1e-6)

    # Batched over worlds the distance pass runs vertex-major (its own vmap rule): the
    # same result with per-world parameters, a shared state and nested vmaps.
    def step_c(xi, c):
        p = params.replace(stretch_compliance=c, bend_compliance=10 * c)
        return cloth_step(model, p, ClothState(xi, jnp.zeros_like(xi)), pins).x

    cs = jnp.array([1e-7, 1e-4, 1e-2])
    one = jax.jit(step_c)  # per-world calls: the one-world (unrolled) form
    want = np.stack([[one(xi, c) for xi in xs] for c in cs])  # (C, B, V, 3)
    nested = jax.jit(jax.vmap(jax.vmap(step_c, (0, None)), (None, 0)))(xs, cs)
    np.testing.assert_allclose(nested, want, atol=1e-6)
    np.testing.assert_allclose(jax.vmap(step_c, (None, 0))(xs[1], cs), want[:, 1], atol=1e-6)
    assert np.abs(want[0] - want[2]).max() > 1e-4  # the compliance does matter here


def test_bad_input():
    xy, f = grid(3, 0.1)
    with pytest.raises(ValueError, match="zero area"):
        build_cloth(xy, np.array([[0, 1, 2], [0, 0, 1]]))
    with pytest.raises(ValueError, match="faces"):
        build_cloth(xy, np.array([[0, 1, 99]]))
    model = build_cloth(xy, f)
    pins = Pins(jnp.array([0]), jnp.zeros((1, 3)), jnp.array([True]))
    with pytest.raises(ValueError, match=r"state\.x"):
        cloth_step(model, ClothParams(), ClothState(jnp.zeros((4, 3)), jnp.zeros((4, 3))), pins)


def test_fused_step_matches_the_xla_step_and_lowers_to_triton(rng):
    """The whole step as one kernel (interpreted) against `cloth_step` in XLA, on a
    shirt placed so that every part of a substep acts: vertices inside the board and
    below the table, layers to separate, speeds over the clamp, friction, pins."""
    import re

    from s2g_jax.sim import tshirt_mesh

    mesh = tshirt_mesh("M", spacing=0.08)
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    fused = model.replace(distance_pass="fused-interpret")
    nv = mesh.num_vertices
    x0 = np.concatenate([mesh.flat[:, :2], rng.uniform(-0.03, 0.01, (nv, 1))], 1)
    xs = jnp.asarray(x0[None] + rng.normal(0, 0.003, (3, nv, 3)), jnp.float32)
    vs = jnp.asarray(rng.normal(0, 0.3, (3, nv, 3)), jnp.float32)
    ids = jnp.array([0, 5, 9])
    targets = jnp.asarray(x0[[0, 5, 9]][None] + rng.normal(0, 0.01, (3, 3, 3)), jnp.float32)
    h = 1 / 240 / 3

    def step(m, **kw):
        def f(x, v, target, c, mu):
            base = {"table_z": -0.025, "max_speed": 0.6, "side_friction_scale": 0.3} | kw
            p = ClothParams(stretch_compliance=c, bend_compliance=10 * c, friction=mu, **base)
            pins = Pins(ids, target, jnp.array([True, False, True]))
            s = cloth_step(m, p, ClothState(x, v), pins, num_substeps=3)
            return s.x, s.v * h  # v (x - x_prev) / h: compared as a displacement

        return f

    c, mu = jnp.array([1e-7, 1e-4, 1e-2]), jnp.array([0.4, 0.1, 1.0])
    want = jax.jit(jax.vmap(step(model)))(xs, vs, targets, c, mu)
    # each part of the substep changes this result (so the comparison covers it)
    for kw in (
        {"layer_push_speed": 0.0},
        {"max_speed": 100.0},
        {"table_z": -1.0},
        {"side_friction_scale": 1.0},
    ):
        other = jax.jit(jax.vmap(step(model, **kw)))(xs, vs, targets, c, mu)
        assert float(jnp.abs(other[0] - want[0]).max()) > 1e-4, kw
    assert float(jnp.abs(want[0][:, 5] - targets[:, 1]).max()) > 1e-3  # pin 5 is free
    got = jax.jit(jax.vmap(step(fused)))(xs, vs, targets, c, mu)  # per-world pins, params
    for g, w in zip(got, want, strict=True):
        np.testing.assert_allclose(g, w, atol=1e-6)
    one = jax.jit(step(fused))(xs[0], vs[0], targets[0], c[0], mu[0])  # one world
    for g, w in zip(one, want, strict=True):
        np.testing.assert_allclose(g, w[0], atol=1e-6)
    np.testing.assert_allclose(got[0][:, [0, 9]], targets[:, [0, 2]], atol=1e-6)  # pinned
    # a vmap over compliances of a vmap over worlds: world k at compliance k
    nested = jax.vmap(jax.vmap(step(fused), (0, 0, 0, None, None)), (None, None, None, 0, None))
    got2 = jax.jit(nested)(xs[:2], vs[:2], targets[:2], c[1:], mu[0])
    per_world = jax.jit(jax.vmap(step(model), (0, 0, 0, 0, None)))
    for g, w in zip(got2, per_world(xs[:2], vs[:2], targets[:2], c[1:], mu[0]), strict=True):
        np.testing.assert_allclose(g[[0, 1], [0, 1]], w, atol=1e-6)

    # Without a GPU this still runs Pallas's Triton lowering of the kernel.
    gpu = jax.vmap(step(model.replace(distance_pass="fused")), (0, 0, 0, None, None))
    text = jax.jit(gpu).trace(xs, vs, targets, c[0], mu[0]).lower(lowering_platforms=("cuda",))
    assert any("triton" in c for c in re.findall(r"custom_call @([^(\s]+)", text.as_text()))
    with pytest.raises(ValueError, match="vertex ids in range, no vertex twice"):
        build_cloth(mesh.flat, mesh.faces, layer_pairs=np.array([[1, 2], [3, 1]]))
    from s2g_jax.sim import fused_cloth_step

    batch_pins = Pins(jnp.broadcast_to(ids, (3, 3)), targets, jnp.ones((3, 3), bool))
    with pytest.raises(ValueError, match="v: expected"):
        fused_cloth_step(model, ClothParams(), xs, vs[:, 1:], batch_pins, h, interpret=True)
    with pytest.raises(ValueError, match="the model has"):
        fused_cloth_step(model, ClothParams(), xs[:, 1:], vs[:, 1:], batch_pins, h, interpret=True)
    for name in ("magic", "fused-step"):  # unknown names are refused, not run as XLA
        with pytest.raises(ValueError, match="distance_pass must be one of"):
            step(model.replace(distance_pass=name))(xs[0], vs[0], targets[0], c[0], mu[0])


def test_edge_stretch_vs_numpy_on_a_stretched_grid(rng):
    from s2g_jax.sim.cloth import edge_stretch
    from s2g_jax.sim.tshirt_mesh import mesh_edges

    xy, f = grid(5, 0.2)
    model = build_cloth(xy, f)
    x = np.concatenate([xy * [1.1, 1.0], np.zeros((len(xy), 1))], 1)  # 10 % along x
    x += rng.normal(0, 1e-3, x.shape)
    r = np.asarray(edge_stretch(model, jnp.asarray(x, jnp.float32)))
    stretch = np.asarray(model.con_valid & ~model.con_bend)
    assert np.all(r[~stretch] == -np.inf)
    idx = np.asarray(model.con_idx)[stretch]
    d = np.linalg.norm(x[idx[:, 0]] - x[idx[:, 1]], axis=1)
    rest = np.linalg.norm(xy[idx[:, 0]] - xy[idx[:, 1]], axis=1)
    np.testing.assert_allclose(r[stretch], (d - rest) / rest, atol=1e-5)
    # the stretch constraints are the mesh's edges, each once (brute force from the faces)
    edges = {
        tuple(sorted(e)) for t in f.tolist() for e in ((t[0], t[1]), (t[1], t[2]), (t[2], t[0]))
    }
    pairs = sorted(tuple(sorted(p)) for p in idx.tolist())
    assert pairs == sorted(edges) == [tuple(e) for e in mesh_edges(f).tolist()]
    assert float(stretch_ratio(model, jnp.asarray(x, jnp.float32))) == pytest.approx(r.max())


def test_more_distance_passes_stretch_less_and_the_kernel_runs_them_alike(rng):
    """A hanging cloth stretches less with more Gauss-Seidel passes (the solver, not
    the material, leaves one pass elastic); two passes in the kernel (interpreted)
    match two in XLA; a count that is not a positive int is refused."""
    xy, f = grid(9, 0.4)
    x = np.stack([xy[:, 0], np.zeros(len(xy)), xy[:, 1] + 0.9], 1)
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((len(x), 3)))
    top = np.argsort(-x[:, 2])[:2]
    pins = Pins(jnp.asarray(top), jnp.asarray(x[top], jnp.float32), jnp.ones(2, bool))
    stretch = []
    for passes in (1, 2, 4):
        model = build_cloth(xy, f).replace(distance_passes=passes)
        end = run(model, ClothParams(), state, pins, 120)
        assert np.all(np.isfinite(np.asarray(end.x)))
        stretch.append(float(stretch_ratio(model, end.x)))
    assert stretch[0] > 1.3 * stretch[1] > 1.3 * 1.3 * stretch[2] > 0, stretch

    model = build_cloth(xy, f).replace(distance_passes=2)
    x0 = jnp.asarray(x + rng.normal(0, 0.004, x.shape), jnp.float32)
    step = jax.jit(lambda m, s: cloth_step(m, ClothParams(), s, pins, num_substeps=2))
    want = step(model, ClothState(x0, jnp.zeros_like(x0)))
    got = step(model.replace(distance_pass="fused-interpret"), ClothState(x0, jnp.zeros_like(x0)))
    np.testing.assert_allclose(got.x, want.x, atol=1e-6)
    one = step(model.replace(distance_passes=1), ClothState(x0, jnp.zeros_like(x0)))
    assert float(jnp.abs(one.x - want.x).max()) > 1e-5  # the second pass did something
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError, match="distance_passes must be an int >= 1"):
            cloth_step(model.replace(distance_passes=bad), ClothParams(), state, pins)
