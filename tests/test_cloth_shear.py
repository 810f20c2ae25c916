"""The cloth's shear edges: which edges they are, their own compliance against a float64
NumPy pass, jit/vmap, what softer shear does to a sheet, and where it is refused."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_cloth import grid

from s2g_jax.sim.closed_loop import AlignmentSetup
from s2g_jax.sim.cloth import ClothParams, ClothState, Pins, build_cloth, cloth_step


def _flat_edges(model, xy):
    idx, valid = np.asarray(model.con_idx), np.asarray(model.con_valid)
    stretch = valid & ~np.asarray(model.con_bend)
    d = xy[idx[..., 0]] - xy[idx[..., 1]]
    return stretch, d


@pytest.mark.parametrize("n", [3, 6])
def test_shear_edges_are_the_grid_diagonals(n):
    xy, f = grid(n, 0.2)
    model = build_cloth(xy, f)
    stretch, d = _flat_edges(model, xy)
    diagonal = stretch & (np.abs(d[..., 0]) > 1e-9) & (np.abs(d[..., 1]) > 1e-9)
    shear = np.asarray(model.con_shear)
    np.testing.assert_array_equal(shear, diagonal)
    assert shear.sum() == (n - 1) ** 2  # one diagonal per cell
    assert not np.any(shear & ~stretch)  # never a bending pair or padding


def test_no_shear_edges_in_equilateral_triangles():
    xy = np.array([[0, 0], [1, 0], [0.5, np.sqrt(3) / 2], [1.5, np.sqrt(3) / 2]])
    model = build_cloth(xy, np.array([[0, 1, 2], [1, 3, 2]]))
    assert not np.any(np.asarray(model.con_shear))


def _numpy_pass(model, params, x, h):
    """One Gauss-Seidel pass over the colours in float64, each constraint with the
    compliance of its class (stretch, shear, bend)."""
    x = np.asarray(x, np.float64).copy()
    w = np.asarray(model.inv_mass, np.float64)
    idx, rest = np.asarray(model.con_idx), np.asarray(model.con_rest, np.float64)
    bend, shear = np.asarray(model.con_bend), np.asarray(model.con_shear)
    valid = np.asarray(model.con_valid)
    comp = {
        "stretch": params.stretch_compliance,
        "shear": params.shear_compliance,
        "bend": params.bend_compliance,
    }
    for c in range(idx.shape[0]):
        dx = np.zeros_like(x)
        for k in np.flatnonzero(valid[c]):
            i, j = idx[c, k]
            kind = "bend" if bend[c, k] else "shear" if shear[c, k] else "stretch"
            d = x[i] - x[j]
            dist = np.linalg.norm(d)
            dl = -(dist - rest[c, k]) / (w[i] + w[j] + comp[kind] / h**2)
            dx[i] += w[i] * dl * d / dist
            dx[j] -= w[j] * dl * d / dist
        x += dx
    return x


@settings(max_examples=8, deadline=None)
@given(
    log_c=st.floats(-7.0, 0.0),
    seed=st.integers(0, 2**16),
)
def test_one_pass_with_shear_compliance_against_numpy(log_c, seed):
    rng = np.random.default_rng(seed)
    xy, f = grid(4, 0.08)
    model = build_cloth(xy, f)
    x = np.concatenate([xy, np.full((len(xy), 1), 0.5)], 1)  # far above board and table
    x = x + rng.normal(0, 0.004, x.shape)
    params = ClothParams(shear_compliance=10.0**log_c, damping=0.0, gravity=jnp.zeros(3))
    dt = 1 / 240
    pins = Pins(jnp.zeros((0,), jnp.int32), jnp.zeros((0, 3)), jnp.zeros((0,), bool))
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((len(x), 3), jnp.float32))
    got = cloth_step(model, params, state, pins, dt, num_substeps=1).x
    want = _numpy_pass(model, params, x, dt)
    np.testing.assert_allclose(np.asarray(got), want, atol=2e-6)


def test_shear_compliance_equal_to_stretch_is_the_default_exactly(rng):
    xy, f = grid(5, 0.2)
    model = build_cloth(xy, f)
    x = np.concatenate([xy, np.full((len(xy), 1), 0.05)], 1) + rng.normal(0, 0.003, (25, 3))
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((25, 3), jnp.float32))
    pins = Pins(jnp.array([0, 4]), jnp.asarray(x[[0, 4]], jnp.float32), jnp.ones(2, bool))
    base = ClothParams()
    same = base.replace(shear_compliance=base.stretch_compliance)
    soft = base.replace(shear_compliance=1e-2)
    a, b, c = (cloth_step(model, p, state, pins).x for p in (base, same, soft))
    np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    assert np.abs(np.asarray(a) - np.asarray(c)).max() > 1e-5


def test_jit_and_vmap_with_shear_compliance_match_plain_calls(rng):
    xy, f = grid(4, 0.1)
    model = build_cloth(xy, f)
    x = np.concatenate([xy, np.full((len(xy), 1), 0.02)], 1)
    xs = jnp.asarray(x[None] + rng.normal(0, 0.002, (3, *x.shape)), jnp.float32)
    pins = Pins(jnp.array([0]), jnp.asarray(x[:1] + 0.01, jnp.float32), jnp.array([True]))

    def step(xi, c):
        p = ClothParams(shear_compliance=c)
        return cloth_step(model, p, ClothState(xi, jnp.zeros_like(xi)), pins).x

    cs = jnp.array([1e-7, 1e-3, 1e-1])
    want = np.stack([[step(xi, c) for xi in xs] for c in cs])  # (C, B, V, 3), plain
    np.testing.assert_allclose(jax.jit(step)(xs[0], cs[1]), want[1, 0], atol=1e-6)
    shared = jax.jit(jax.vmap(step, (0, None)))(xs, cs[2])  # vertex-major rule
    np.testing.assert_allclose(shared, want[2], atol=1e-6)
    nested = jax.jit(jax.vmap(jax.vmap(step, (0, None)), (None, 0)))(xs, cs)
    np.testing.assert_allclose(nested, want, atol=1e-6)
    assert np.abs(want[0] - want[2]).max() > 1e-4


def _cantilever_drop(shear_compliance):
    """A sheet in the vertical xz plane clamped along its left column, after 2 s under
    gravity: how far its free column's mean height fell (m), and its largest edge
    elongation off the shear edges."""
    n, size = 6, 0.15
    xy, f = grid(n, size)
    model = build_cloth(xy, f)
    x = np.stack([xy[:, 0], np.zeros(len(xy)), xy[:, 1] + 0.5], 1)
    left = np.flatnonzero(xy[:, 0] < -size / 2 + 1e-9)
    right = np.flatnonzero(xy[:, 0] > size / 2 - 1e-9)
    pins = Pins(jnp.asarray(left), jnp.asarray(x[left], jnp.float32), jnp.ones(n, bool))
    params = ClothParams(shear_compliance=shear_compliance, damping=4.0)
    state = ClothState(jnp.asarray(x, jnp.float32), jnp.zeros((len(x), 3), jnp.float32))
    step = jax.jit(lambda s, _: (cloth_step(model, params, s, pins), None))
    state, _ = jax.lax.scan(step, state, None, length=480)
    xe = np.asarray(state.x)
    idx = np.asarray(model.con_idx)
    keep = np.asarray(model.con_valid & ~model.con_bend & ~model.con_shear)
    i, j = idx[keep][:, 0], idx[keep][:, 1]
    elong = np.linalg.norm(xe[i] - xe[j], axis=1) / np.asarray(model.con_rest)[keep] - 1
    return x[right, 2].mean() - xe[right, 2].mean(), elong.max(), np.isfinite(xe).all()


def test_softer_shear_lets_a_clamped_sheet_sag_more_while_its_sides_keep_their_length():
    drops, elong = [], []
    for c in (None, 1e-2, 1.0):
        drop, e, finite = _cantilever_drop(c)
        assert finite
        drops.append(drop)
        elong.append(e)
    assert drops[0] < 1e-3  # the default mesh holds its shape in-plane
    assert drops[0] < drops[1] < drops[2] and drops[2] > 10 * drops[0]  # its cells shear
    assert max(elong) < 0.01  # the cell sides barely stretch either way


def test_shear_compliance_is_refused_where_it_cannot_apply():
    xy, f = grid(3, 0.1)
    model = build_cloth(xy, f).replace(distance_pass="fused-interpret")
    state = ClothState(jnp.zeros((9, 3)), jnp.zeros((9, 3)))
    pins = Pins(jnp.array([0]), jnp.zeros((1, 3)), jnp.array([True]))
    with pytest.raises(ValueError, match="shear_compliance"):
        cloth_step(model, ClothParams(shear_compliance=1e-3), state, pins)
    with pytest.raises(ValueError, match="shear_compliance must be >= 0"):
        AlignmentSetup(shear_compliance=-1e-3)
    with pytest.raises(ValueError, match="needs distance_pass='xla'"):
        AlignmentSetup(shear_compliance=1e-3, distance_pass="fused")
