"""Training augmentation: mirror partners, rigid transforms checked with scipy, and
the augmented batch source stays a pure function of its key."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial.transform import Rotation
from scipy.stats import binomtest

from s2g_jax.augment import augment_batch, mirror_permutation
from s2g_jax.skeleton import tshirt_skeleton
from s2g_jax.train import TrainConfig, augmented

FLIP = np.array([1.0, -1.0, 1.0])


@pytest.mark.parametrize("long_sleeve", [False, True])
def test_mirror_permutation_maps_the_skeleton_onto_itself(long_sleeve):
    sk = tshirt_skeleton("M", long_sleeve=long_sleeve)
    perm = mirror_permutation(sk.template)
    t = np.asarray(sk.template, np.float64)
    np.testing.assert_allclose(t[perm], t * FLIP, atol=1e-4)
    np.testing.assert_array_equal(perm[perm], np.arange(sk.num_vertices))
    names = sk.vertex_names
    swap = {"L": "R", "R": "L"}
    for i, j in enumerate(perm):  # left and right swap; hem and neck centres stay put
        side = next((c for c in ("L", "R") if f"_{c}" in names[i]), None)
        if side is not None:
            assert names[j] == names[i].replace(f"_{side}", f"_{swap[side]}"), (names[i], names[j])
        else:
            assert names[j].rsplit("_", 1)[0] == names[i].rsplit("_", 1)[0], (names[i], names[j])
    # edges go to edges of the same seam category
    pairs = zip(sk.edges, sk.edge_category, strict=True)
    cat = {tuple(sorted(map(int, e))): int(c) for e, c in pairs}
    for (a, b), c in cat.items():
        assert cat[tuple(sorted((int(perm[a]), int(perm[b]))))] == c


def test_mirror_permutation_refuses_an_asymmetric_template():
    t = np.asarray(tshirt_skeleton("M").template).copy()
    t[0, 1] += 0.01
    with pytest.raises(ValueError, match="not symmetric"):
        mirror_permutation(t)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        mirror_permutation(t[:, :2])


def _batch(rng, b, v, n_p=7, n_s=5):
    return {
        "points": jnp.asarray(rng.normal(size=(b, n_p, 3)), jnp.float32),
        "point_mask": jnp.asarray(rng.random((b, n_p)) < 0.7),
        "segments": jnp.asarray(rng.normal(size=(b, n_s, 2, 3)), jnp.float32),
        "segment_category": jnp.asarray(rng.integers(0, 3, (b, n_s)), jnp.int32),
        "segment_mask": jnp.asarray(rng.random((b, n_s)) < 0.7),
        "x_gt": jnp.asarray(rng.normal(size=(b, v, 3)), jnp.float32),
    }


def _stack(batch, i, perm=None):
    x = np.asarray(batch["x_gt"][i], np.float64)
    if perm is not None:
        x = x[perm]
    p = np.asarray(batch["points"][i], np.float64)
    s = np.asarray(batch["segments"][i], np.float64).reshape(-1, 3)
    return np.concatenate([p, s, x])


@given(seed=st.integers(0, 2**16), max_rot=st.floats(0.0, 0.5), prob=st.floats(0.0, 1.0))
def test_augment_is_a_mirror_then_a_z_rotation(seed, max_rot, prob):
    rng = np.random.default_rng(seed)
    sk = tshirt_skeleton("M")
    perm = mirror_permutation(sk.template)
    batch = _batch(rng, 6, sk.num_vertices)
    out = augment_batch(jax.random.PRNGKey(seed), batch, jnp.asarray(perm), prob, max_rot)
    for k in ("point_mask", "segment_category", "segment_mask"):
        np.testing.assert_array_equal(out[k], batch[k])
    for i in range(6):
        new = _stack(out, i)
        fits = []
        for flipped in (False, True):
            old = _stack(batch, i, perm if flipped else None)
            if flipped:  # the mirror acts on coordinates as well as labels
                old = old * FLIP
            rot, rssd = Rotation.align_vectors(new, old)
            fits.append((rssd, rot, flipped))
        rssd, rot, flipped = min(fits, key=lambda f: f[0])
        assert rssd < 1e-4 * np.sqrt(len(new)), fits
        rv = rot.as_rotvec()
        assert abs(rv[0]) < 1e-4 and abs(rv[1]) < 1e-4  # about the z-axis
        assert abs(rv[2]) <= max_rot + 1e-5


def test_augment_mirrors_at_the_asked_rate():
    rng = np.random.default_rng(0)
    sk = tshirt_skeleton("M")
    perm = jnp.asarray(mirror_permutation(sk.template))
    batch = _batch(rng, 400, sk.num_vertices)
    out = augment_batch(jax.random.PRNGKey(3), batch, perm, 0.3, 0.0)
    same = np.all(np.isclose(out["points"], batch["points"]), axis=(1, 2))
    mirrored = np.all(np.isclose(out["points"], batch["points"] * FLIP), axis=(1, 2))
    assert np.all(same ^ mirrored)
    assert binomtest(int(mirrored.sum()), 400, 0.3).pvalue > 1e-3
    # nothing happens at probability 0 and rotation 0
    none = augment_batch(jax.random.PRNGKey(3), batch, perm, 0.0, 0.0)
    for k in batch:
        np.testing.assert_array_equal(none[k], batch[k])


def test_augmented_source_is_pure_and_off_by_default():
    sk = tshirt_skeleton("M")
    rng = np.random.default_rng(1)
    fixed = _batch(rng, 4, sk.num_vertices)
    src = lambda key: fixed  # noqa: E731
    assert augmented(TrainConfig(), sk, src) is src
    fn = augmented(TrainConfig(mirror_prob=0.5, max_rotation=0.1), sk, src)
    a, b = fn(jax.random.PRNGKey(5)), fn(jax.random.PRNGKey(5))
    c = fn(jax.random.PRNGKey(6))
    for k in fixed:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.allclose(a["points"], c["points"])


def test_augment_checks_the_permutation_shape():
    sk = tshirt_skeleton("M")
    batch = _batch(np.random.default_rng(0), 2, sk.num_vertices)
    with pytest.raises(ValueError, match="perm"):
        augment_batch(jax.random.PRNGKey(0), batch, jnp.arange(3), 0.5, 0.0)
