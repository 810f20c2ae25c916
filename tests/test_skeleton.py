import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax import SIZES, build_skeleton, tshirt_skeleton
from s2g_jax.geometry import Platen, unfold_to_platen
from s2g_jax.skeleton import tshirt_flat_layout


@pytest.mark.parametrize("size", list(SIZES))
@pytest.mark.parametrize("long_sleeve", [False, True])
def test_tshirt_skeletons_are_valid_and_sized(size, long_sleeve):
    sk = tshirt_skeleton(size, long_sleeve=long_sleeve)
    nv, ne = (50, 56) if long_sleeve else (46, 52)
    assert sk.template.shape == (nv, 3) and sk.edges.shape == (ne, 2)
    assert sk.region_names == ("collar", "left_side", "right_side", "hem")
    x = np.asarray(sk.template)
    sz = SIZES[size]
    # front on the top surface, within the board; back underneath; nothing above it
    assert x[:, 2].max() <= 1e-6
    on_top = x[:, 2] > -1e-6
    assert np.all(np.abs(x[on_top, 0]) <= 0.29 + 1e-6) and np.all(
        np.abs(x[on_top, 1]) <= 0.14 + 1e-6
    )
    # unfolding the front layer gives back the flat pattern (to the 5 mm layer gap)
    names, flat, back, *_ = tshirt_flat_layout(size, long_sleeve)
    unf = np.asarray(unfold_to_platen(sk.template, Platen()))
    corner = (np.abs(flat[:, 0]) > 0.29) & (np.abs(flat[:, 1]) > 0.14)  # past two edges
    front = ~back & ~corner
    assert front.sum() > 20
    assert np.abs(unf[front] - flat[front]).max() < 2e-3
    w = flat[:, 1].max() - flat[:, 1].min()
    assert w > sz.half_chest  # sleeves reach past the body
    hps = flat[names.index("hps_L")]
    hem = flat[names.index("hem_front_1")]
    assert abs((hps[0] - hem[0]) - sz.body_length) < 1e-9
    side = flat[names.index("hem_corner_L"), 1] - flat[names.index("hem_corner_R"), 1]
    assert abs(side - sz.half_chest) < 1e-9
    for r in sk.region_names:
        assert len(sk.region(r)) >= 2


def test_categories_follow_stitch_types():
    sk = tshirt_skeleton("M")
    cat = dict(
        zip(
            map(tuple, np.asarray(sk.edges).tolist()),
            np.asarray(sk.edge_category).tolist(),
            strict=True,
        )
    )
    n = sk.vertex_index
    assert cat[(n("hps_L"), n("neck_front_L"))] == sk.category_names.index("rib")
    assert cat[(n("hps_L"), n("shoulder_mid_L"))] == sk.category_names.index("overlock")
    assert cat[(n("hem_corner_L"), n("hem_front_0"))] == sk.category_names.index("coverstitch")


def base():
    return dict(
        template=np.eye(4, 3),
        edges=[(0, 1), (1, 2), (2, 3)],
        edge_category=[0, 1, 2],
        regions={"a": [0, 1]},
        vertex_names=["v0", "v1", "v2", "v3"],
    )


@pytest.mark.parametrize(
    "change, message",
    [
        (dict(edges=[(0, 1), (2, 3), (1, 0)], edge_category=[0, 0, 0]), "duplicate edges"),
        (dict(edges=[(0, 1), (1, 1), (2, 3)]), "self edges"),
        (dict(edges=[(0, 1), (2, 3), (0, 2)], regions={"a": [0, 1]}), None),
        (dict(edges=[(0, 1), (2, 3)], edge_category=[0, 0]), "not connected"),
        (dict(edges=[(0, 1), (1, 2), (2, 9)]), "out of range"),
        (dict(edge_category=[0, 1, 3]), "categories"),
        (dict(regions={"a": [0]}), "at least 2"),
        (dict(regions={}), "region"),
        (dict(regions={"a": [0, 0]}), "twice"),
        (dict(vertex_names=["v0", "v0", "v2", "v3"]), "duplicate vertex names"),
        (dict(template=np.full((4, 3), np.nan)), "non-finite"),
        (dict(template=np.zeros((4, 2))), "template"),
    ],
)
def test_validation(change, message):
    kw = base() | change
    if message is None:
        assert build_skeleton(**kw).num_edges == 3
    else:
        with pytest.raises(ValueError, match=message):
            build_skeleton(**kw)


def test_unfold_hanging_strip_and_projection():
    pts = jnp.array(
        [
            [0.1, 0.05, 0.01],
            [0.0, 0.14, -0.1],
            [0.0, -0.14, -0.05],
            [-0.29, 0.0, -0.2],
            [0.29, 0.0, -0.03],
        ]
    )
    out = np.asarray(unfold_to_platen(pts, Platen()))
    np.testing.assert_allclose(
        out, [[0.1, 0.05], [0.0, 0.24], [0.0, -0.19], [-0.49, 0.0], [0.32, 0.0]], atol=1e-6
    )
