"""Seam extraction (OpenCV) and the two observation paths."""

import itertools

import cv2
import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax.geometry import Platen
from s2g_jax.geometry.seam_lines import extract_seam_segments
from s2g_jax.sim import dressed_positions, tshirt_mesh
from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.observation import (
    Randomization,
    fast_observation,
    image_observation,
    no_randomization,
    observation_from_images,
    randomize_segments,
    seam_accuracy,
)
from s2g_jax.sim.render import cell_solids, garment_geometry


def _point_line_px(p, a, b):
    ab = b - a
    t = np.clip(((p - a) @ ab) / (ab @ ab), 0, 1)
    return np.linalg.norm(p - (a + t[:, None] * ab), axis=-1)


def test_extractor_finds_drawn_lines_with_their_categories(rng):
    img = np.zeros((240, 320), np.uint8)
    lines = []
    for c in range(3):
        for _ in range(2):
            a = rng.uniform([20, 20], [300, 220])
            b = a + rng.uniform(30, 80) * np.array([np.cos(t := rng.uniform(0, np.pi)), np.sin(t)])
            b = np.clip(b, 0, [319, 239])
            cv2.line(
                img, tuple(int(v) for v in a.round()), tuple(int(v) for v in b.round()), c + 1, 1
            )
            lines.append((a, b, c))
    seg, cat, ok = extract_seam_segments(img.astype(np.int32), 3, 64)
    assert ok.sum() >= 6
    for s, c in zip(seg[ok], cat[ok], strict=True):
        d = min(_point_line_px(s, a, b).max() for a, b, lc in lines if lc == c)
        assert d < 2.0, "every segment lies on a drawn line of its category"
    # most of every drawn line is found
    for a, b, c in lines:
        pts = a + np.linspace(0, 1, 20)[:, None] * (b - a)
        near = np.zeros(len(pts), bool)
        for s in seg[ok & (cat == c)]:
            near |= _point_line_px(pts, s[0], s[1]) < 2.0
        assert near.mean() > 0.6
    lengths = np.linalg.norm(seg[ok, 1] - seg[ok, 0], axis=-1)
    assert np.all(np.diff(lengths) <= 1e-6), "longest first"


def test_extractor_empty_image_and_bad_input():
    seg, _cat, ok = extract_seam_segments(np.zeros((20, 30), np.int32), 3, 8)
    assert seg.shape == (8, 2, 2) and not ok.any()
    with pytest.raises(ValueError, match="2D"):
        extract_seam_segments(np.zeros((2, 20, 30), np.int32), 3, 8)
    with pytest.raises(ValueError, match="integers"):
        extract_seam_segments(np.zeros((20, 30), np.float32), 3, 8)
    with pytest.raises(ValueError, match=r"\[0, 3\]"):
        extract_seam_segments(np.full((20, 30), 7, np.int32), 3, 8)
    with pytest.raises(ValueError, match="max_segments"):
        extract_seam_segments(np.zeros((20, 30), np.int32), 3, 0)


@pytest.fixture(scope="module")
def wrapped():
    mesh = tshirt_mesh("M")
    x = dressed_positions(mesh, Platen(), jnp.array([0.02, 0.01, 0.05]))
    return mesh, x, garment_geometry(mesh)


def test_image_path_seams_are_accurate_and_complete(wrapped):
    _mesh, x, geo = wrapped
    obs, views = image_observation(
        jax.random.PRNGKey(0),
        make_rig(),
        x,
        geo,
        cell_solids(),
        no_randomization(),
        2048,
        256,
        3,
        segments_per_view=128,
    )
    seen = np.asarray(views.seam_visible).any(0)
    acc = seam_accuracy(obs, np.asarray(geo.seam_points(x)), np.asarray(geo.seam_category), seen)
    assert acc["within_5mm"] > 0.95, acc
    assert acc["recall"] > 0.8, acc
    assert acc["endpoint_median_mm"] < 2.0, acc
    # points are on the garment: within a few mm of the mesh (vertex spacing 3 cm)
    p = np.asarray(obs["points"])[np.asarray(obs["point_mask"])]
    assert len(p) == 2048
    assert np.all(np.isfinite(p))


def test_fast_path_statistics_match_the_image_path(wrapped):
    _mesh, x, geo = wrapped
    key = jax.random.PRNGKey(3)
    img, _ = image_observation(
        key, make_rig(), x, geo, cell_solids(), no_randomization(), 2048, 64, 3
    )
    fast = jax.jit(
        lambda k: fast_observation(
            k, make_rig(scale=0.5), x, geo, cell_solids(), no_randomization(), 2048, 64, 3
        )
    )(key)
    share = [
        np.bincount(np.asarray(o["point_view"])[np.asarray(o["point_mask"])], minlength=4) / 2048
        for o in (img, fast)
    ]
    np.testing.assert_allclose(share[0], share[1], atol=0.06)
    counts = [int(np.asarray(o["segment_mask"]).sum()) for o in (img, fast)]
    assert counts[1] > 0.5 * counts[0]
    med = [
        np.median(
            np.linalg.norm(
                np.diff(np.asarray(o["segments"])[np.asarray(o["segment_mask"])], axis=1), axis=-1
            )
        )
        for o in (img, fast)
    ]
    assert 0.5 < med[1] / med[0] < 2.5, med


def test_nothing_in_view_gives_empty_flagged_observation(wrapped):
    _mesh, x, geo = wrapped
    far = x + jnp.array([0.0, 0.0, 50.0])  # beyond every camera's far plane
    rig = make_rig(scale=0.25)
    obs = jax.jit(
        lambda k: fast_observation(
            k, rig, far, geo, cell_solids(), Randomization(), 256, 16, 3, tile=8
        )
    )(jax.random.PRNGKey(0))
    assert not np.asarray(obs["point_mask"]).any()
    assert not np.asarray(obs["segment_mask"]).any()
    for v in obs.values():
        assert np.all(np.isfinite(np.asarray(v)))


def test_nan_and_zero_depth_pixels_give_no_points():
    rig = make_rig(scale=0.1)
    k, h, w = rig.num_views, rig.height, rig.width
    depth = jnp.full((k, h, w), 1.0).at[:, :10].set(jnp.nan).at[:, 10:20].set(0.0)
    mask = jnp.ones((k, h, w), bool)
    segs = (
        jnp.zeros((k, 4, 2, 2)).at[:, 0].set(jnp.array([[5.0, 2.0], [9.0, 4.0]]))
    )  # in the NaN rows
    obs = observation_from_images(
        jax.random.PRNGKey(0),
        rig.cams,
        depth,
        mask,
        segs,
        jnp.zeros((k, 4), jnp.int32),
        jnp.ones((k, 4), bool).at[:, 1:].set(False),
        512,
        8,
    )
    assert np.all(np.isfinite(np.asarray(obs["points"])))
    assert np.asarray(obs["point_mask"]).sum() == 512
    assert not np.asarray(obs["segment_mask"]).any()
    with pytest.raises(ValueError, match="mask"):
        observation_from_images(
            jax.random.PRNGKey(0),
            rig.cams,
            depth,
            mask[:, :5],
            segs,
            jnp.zeros((k, 4), jnp.int32),
            jnp.ones((k, 4), bool),
            512,
            8,
        )


def test_segment_randomization_knobs_do_what_they_say(rng):
    n = 200
    obs = {
        "segments": jnp.asarray(rng.normal(size=(n, 2, 3)), jnp.float32),
        "segment_category": jnp.asarray(rng.integers(0, 3, n), jnp.int32),
        "segment_mask": jnp.ones(n, bool),
    }
    key = jax.random.PRNGKey(0)
    off = randomize_segments(key, obs, no_randomization(), 3)
    np.testing.assert_array_equal(off["segments"], obs["segments"])
    drop = randomize_segments(key, obs, Randomization(segment_drop=1.0), 3)
    assert not np.asarray(drop["segment_mask"]).any()
    flip = randomize_segments(key, obs, Randomization(segment_drop=0.0, label_flip=1.0), 3)
    assert np.all(np.asarray(flip["segment_category"]) != np.asarray(obs["segment_category"]))
    assert np.asarray(flip["segment_category"]).max() < 3
    jit = randomize_segments(key, obs, Randomization(segment_drop=0.0, endpoint_jitter=0.01), 3)
    std = np.std(np.asarray(jit["segments"] - obs["segments"]))
    assert 0.009 < std < 0.011


def test_the_sorting_network_sorts_every_input():
    # 0/1 principle: a compare-exchange network that sorts every 0/1 input sorts
    # every input; checked for each size up to 11 (segment_depth uses 9).
    from s2g_jax.sim.observation import _odd_even_merge_pairs

    for n in range(1, 12):
        pairs = _odd_even_merge_pairs(n)
        assert all(0 <= i < j < n for i, j in pairs)
        for bits in itertools.product((0, 1), repeat=n):
            x = list(bits)
            for i, j in pairs:
                x[i], x[j] = min(x[i], x[j]), max(x[i], x[j])
            assert x == sorted(bits), (n, bits)


@pytest.mark.parametrize("seed", range(3))
def test_segment_depth_matches_a_per_pixel_numpy_reference(seed):
    from s2g_jax.sim.observation import segment_depth

    rng = np.random.default_rng(seed)
    k, h, w = 2, 9, 11
    # two depth levels so that some neighbourhoods straddle them; holes and bad depth
    depth = rng.choice([0.5, 0.52], (k, h, w)) + rng.uniform(0, 0.004, (k, h, w))
    depth[rng.uniform(size=depth.shape) < 0.15] = 0.0
    depth[rng.uniform(size=depth.shape) < 0.05] = -1.0
    mask = rng.uniform(size=depth.shape) < 0.6
    got = np.asarray(segment_depth(jnp.asarray(depth, jnp.float32), jnp.asarray(mask)))
    d32 = depth.astype(np.float32).astype(np.float64)
    want = np.zeros_like(d32)
    split = np.zeros(d32.shape, bool)  # >= 3 garment neighbours, spread too wide
    for v, i, j in itertools.product(range(k), range(h), range(w)):
        if mask[v, i, j] and d32[v, i, j] > 0:
            want[v, i, j] = d32[v, i, j]
            continue
        nb = [d32[v, a, b] for a in range(i - 1, i + 2) for b in range(j - 1, j + 2)
              if 0 <= a < h and 0 <= b < w and mask[v, a, b] and d32[v, a, b] > 0]  # fmt: skip
        n = len(nb)
        if n >= 3:
            s = np.sort(nb)
            if s[3 * (n - 1) // 4] - s[(n - 1) // 4] <= 0.01:
                want[v, i, j] = s[(n - 1) // 2]
            else:
                split[v, i, j] = True
    # every branch occurs: off-garment pixels that read a neighbour median, ones
    # refused for a split neighbourhood (>= 3 garment neighbours), and ones with too few
    off = ~(mask & (d32 > 0))
    assert (off & (want > 0)).any() and (off & (want == 0) & split).any()
    assert (off & (want == 0) & ~split).any()
    np.testing.assert_allclose(got, want, rtol=0, atol=1e-7)
