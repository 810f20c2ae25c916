"""Seam-to-Graph network: masks honoured, empty inputs finite, ablations, loss vs NumPy."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax.geometry.synthetic import sample_skeleton_observation
from s2g_jax.nets import SeamToGraph, normalisation, skeleton_loss
from s2g_jax.skeleton import tshirt_skeleton

SK = tshirt_skeleton("M")


def make(use_points=True, use_seams=True):
    return SeamToGraph(
        SK.template,
        SK.edges,
        width=32,
        heads=2,
        transformer_layers=1,
        gat_layers=2,
        use_points=use_points,
        use_seams=use_seams,
    )


def obs(key, n_p=64, n_s=12):
    o = sample_skeleton_observation(key, SK.template, SK.edges, SK.edge_category, n_p, n_s)
    return o["points"], o["point_mask"], o["segments"], o["segment_category"], o["segment_mask"]


def apply_jit(net):
    """``net.apply``, compiled once per network (eager applies cost tiny compiles)."""
    if id(net) not in _APPLY:
        _APPLY[id(net)] = (net, jax.jit(net.apply))  # keep net alive: ids stay unique
    return _APPLY[id(net)][1]


_APPLY: dict = {}


@pytest.fixture(scope="module")
def net_params():
    net = make()
    params = jax.jit(net.init)(jax.random.PRNGKey(0), *obs(jax.random.PRNGKey(1)))
    return net, params


def test_output_shape_and_metres(net_params):
    net, params = net_params
    x = apply_jit(net)(params, *obs(jax.random.PRNGKey(2)))
    assert x.shape == SK.template.shape and bool(jnp.all(jnp.isfinite(x)))
    # an untrained net stays near the template (residual head), in metres
    assert float(jnp.max(jnp.abs(x - SK.template))) < 2.0


def test_padding_does_not_change_the_output(net_params, rng):
    net, params = net_params
    p, pm, s, sc, sm = obs(jax.random.PRNGKey(3))
    x = apply_jit(net)(params, p, pm, s, sc, sm)
    # append padded garbage points and segments (masked off), shuffled in
    pad_p = jnp.asarray(rng.normal(0, 5, (40, 3)), jnp.float32).at[0].set(jnp.nan)
    pad_s = jnp.asarray(rng.normal(0, 5, (9, 2, 3)), jnp.float32)
    perm_p = rng.permutation(len(p) + 40)
    perm_s = rng.permutation(len(s) + 9)
    p2 = jnp.concatenate([p, pad_p])[perm_p]
    pm2 = jnp.concatenate([pm, jnp.zeros(40, bool)])[perm_p]
    s2 = jnp.concatenate([s, pad_s])[perm_s]
    sc2 = jnp.concatenate([sc, jnp.full(9, 2)])[perm_s]
    sm2 = jnp.concatenate([sm, jnp.zeros(9, bool)])[perm_s]
    x2 = apply_jit(net)(params, p2, pm2, s2, sc2, sm2)
    np.testing.assert_allclose(x2, x, atol=2e-5)


@pytest.mark.parametrize("empty", ["points", "seams", "both"])
def test_empty_inputs_give_a_finite_skeleton(net_params, empty):
    net, params = net_params
    p, pm, s, sc, sm = obs(jax.random.PRNGKey(4))
    if empty in ("points", "both"):
        pm = jnp.zeros_like(pm)
    if empty in ("seams", "both"):
        sm = jnp.zeros_like(sm)
    x = apply_jit(net)(params, p, pm, s, sc, sm)
    assert bool(jnp.all(jnp.isfinite(x)))


@pytest.mark.parametrize(("use_points", "use_seams"), [(False, True), (True, False)])
def test_ablations_ignore_the_removed_branch(use_points, use_seams):
    net = make(use_points, use_seams)
    o = obs(jax.random.PRNGKey(5))
    params = jax.jit(net.init)(jax.random.PRNGKey(0), *o)
    x = apply_jit(net)(params, *o)
    p, pm, s, sc, sm = o
    if not use_points:
        p = p + 1.0  # the removed branch's input must not matter
    else:
        s = s + 1.0
    np.testing.assert_allclose(apply_jit(net)(params, p, pm, s, sc, sm), x, atol=1e-6)


def test_jit_and_vmap_match(net_params):
    net, params = net_params
    keys = jax.random.split(jax.random.PRNGKey(6), 3)
    batch = jax.vmap(obs)(keys)
    f = lambda *a: net.apply(params, *a)  # noqa: E731
    plain = jnp.stack([f(*[b[i] for b in batch]) for i in range(3)])
    np.testing.assert_allclose(jax.jit(jax.vmap(f))(*batch), plain, atol=2e-5)


def test_normalisation_is_masked():
    p = jnp.array([[1.0, 0, 0], [-1.0, 0, 0], [100.0, 100, 100]])
    c, s = normalisation(
        p, jnp.array([True, True, False]), jnp.zeros((1, 2, 3)), jnp.array([False])
    )
    np.testing.assert_allclose(c, 0.0, atol=1e-7)
    assert float(s) == pytest.approx(1.0)
    c, s = normalisation(p, jnp.zeros(3, bool), jnp.zeros((1, 2, 3)), jnp.array([False]))
    assert float(s) == 1.0 and bool(jnp.all(c == 0))


def test_loss_matches_numpy(rng):
    x = rng.normal(0, 0.1, SK.template.shape)
    g = rng.normal(0, 0.1, SK.template.shape)
    e = np.asarray(SK.edges)
    loss, parts = skeleton_loss(jnp.asarray(x), jnp.asarray(g), SK.edges)
    vtx = np.mean(np.sum((x - g) ** 2, -1))
    edge = np.mean(
        np.abs(
            np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
            - np.linalg.norm(g[e[:, 0]] - g[e[:, 1]], axis=1)
        )
    )
    assert float(parts["vtx"]) == pytest.approx(vtx, rel=1e-5)
    assert float(parts["edge"]) == pytest.approx(edge, rel=1e-5)
    assert float(loss) == pytest.approx(vtx + 0.1 * edge, rel=1e-5)


def test_wrong_shapes_raise(net_params):
    net, params = net_params
    p, pm, s, sc, sm = obs(jax.random.PRNGKey(7))
    with pytest.raises(ValueError, match="segment_category"):
        net.apply(params, p, pm, s, sc[:-1], sm)


def test_bfloat16_compute_uses_the_same_weights(net_params):
    net, params = net_params
    net16 = net.clone(dtype=jnp.bfloat16)
    o = obs(jax.random.PRNGKey(7))
    x32, x16 = apply_jit(net)(params, *o), apply_jit(net16)(params, *o)
    assert x16.dtype == jnp.float32 and x16.shape == x32.shape
    # bfloat16 rounding (8 bits) does move the output (the layers do compute in it),
    # by well under 1 % of what the net adds to the template (seen: 0.4 %)
    dev = np.linalg.norm(np.asarray(x16 - x32), axis=-1)
    net_part = np.linalg.norm(np.asarray(x32 - SK.template), axis=-1)
    assert 0 < np.median(dev) < 0.01 * np.median(net_part)
    p, pm, s, sc, sm = o
    empty = apply_jit(net16)(params, p, jnp.zeros_like(pm), s, sc, jnp.zeros_like(sm))
    assert bool(jnp.all(jnp.isfinite(empty)))
