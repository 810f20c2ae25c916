"""The stitched T-shirt mesh: closed seams, manifold, skeleton and feature points placed."""

import dataclasses

import numpy as np
import pytest

from s2g_jax import garment
from s2g_jax.sim.tshirt_mesh import tshirt_mesh
from s2g_jax.skeleton import tshirt_flat_layout, tshirt_skeleton

CASES = [("S", False), ("M", False), ("XL", False), ("M", True), ("L", True)]


def _edge_face_counts(faces):
    e = np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), axis=1)
    return np.unique(e, axis=0, return_counts=True)


@pytest.mark.parametrize(("size", "long_sleeve"), CASES)
def test_mesh_is_closed_along_seams_and_manifold(size, long_sleeve):
    m = tshirt_mesh(size, long_sleeve)
    assert 1000 <= m.num_vertices <= 2700
    edges, counts = _edge_face_counts(m.faces)
    assert counts.max() == 2, "an edge is shared by more than two triangles"
    boundary = {tuple(e) for e in edges[counts == 1]}
    # The open edges are exactly the neckline, the hem and the two sleeve hems.
    open_names = {"neckline", "hem", "sleeve_hem_L", "sleeve_hem_R"}
    on_open = set()
    for s in m.seams:
        if s.name in open_names:
            on_open |= {tuple(sorted(p)) for p in zip(s.path[:-1], s.path[1:], strict=True)}
    assert boundary == on_open
    # Every vertex is used, and the mesh is one connected piece.
    assert np.array_equal(np.unique(m.faces), np.arange(m.num_vertices))
    adj = [[] for _ in range(m.num_vertices)]
    for a, b in edges:
        adj[a].append(b)
        adj[b].append(a)
    seen, stack = {0}, [0]
    while stack:
        for n in adj[stack.pop()]:
            if n not in seen:
                seen.add(n)
                stack.append(n)
    assert len(seen) == m.num_vertices


@pytest.mark.parametrize(("size", "long_sleeve"), CASES)
def test_seams_are_mesh_edges_and_closed_loops(size, long_sleeve):
    m = tshirt_mesh(size, long_sleeve)
    edge_set = {tuple(e) for e in m.edges}
    for s in m.seams:
        for a, b in zip(s.path[:-1], s.path[1:], strict=True):
            assert (min(a, b), max(a, b)) in edge_set, s.name
        if s.name in {"neckline", "hem", "sleeve_hem_L", "sleeve_hem_R"} or "armhole" in s.name:
            assert s.path[0] == s.path[-1], f"{s.name} is not a closed loop"


@pytest.mark.parametrize(("size", "long_sleeve"), CASES)
def test_skeleton_vertices_sit_on_their_seams(size, long_sleeve):
    m = tshirt_mesh(size, long_sleeve)
    names, flat, back, edges, cats, _ = tshirt_flat_layout(size, long_sleeve)
    assert np.allclose(m.flat[m.skeleton_ids], flat, atol=1e-12)
    # Each skeleton edge's two ends lie on a common mesh seam of the same category.
    seam_sets = [(s.category, set(s.path.tolist())) for s in m.seams]
    for (a, b), c in zip(edges, cats, strict=True):
        ia, ib = m.skeleton_ids[a], m.skeleton_ids[b]
        assert any(cat == c and ia in p and ib in p for cat, p in seam_sets), (names[a], names[b])
    # Back-layer skeleton vertices are on the back layer (or a seam joining both).
    assert np.all(m.layer[m.skeleton_ids[back]] != 0)
    assert np.all(m.layer[m.skeleton_ids[~back]] != 1)
    assert len(m.skeleton_ids) == tshirt_skeleton(size, long_sleeve).num_vertices


def test_feature_points_on_front_panel():
    m = tshirt_mesh("M")
    assert np.all(m.panel[m.faces[m.feature_faces]] == 0)
    assert np.all(m.layer[m.faces[m.feature_faces]] != 1)
    assert np.all(m.feature_bary >= -1e-9)
    assert np.allclose(m.feature_bary.sum(1), 1.0)
    p = m.feature_points(m.flat)
    side = np.linalg.norm(p[0] - p[1])
    assert side == pytest.approx(0.16)


def test_pattern_dimensions_are_inputs():
    big = dataclasses.replace(garment.SIZES["M"], body_length=0.80, name="tall")
    m = tshirt_mesh(big)
    hem = next(s for s in m.seams if s.name == "hem")
    x_hps = garment.hps_x(0.58, big)
    assert np.allclose(m.flat[hem.path, 0], x_hps - 0.80)


def test_layer_pairs_match_pattern_points():
    m = tshirt_mesh("M")
    a, b = m.layer_pairs[:, 0], m.layer_pairs[:, 1]
    assert np.all(m.layer[a] == 0) and np.all(m.layer[b] == 1)
    assert np.linalg.norm(m.flat[a] - m.flat[b], axis=1).max() < 0.01
    assert len(m.layer_pairs) > 0.3 * m.num_vertices


def test_bad_input():
    with pytest.raises(ValueError, match="spacing"):
        tshirt_mesh("M", spacing=0.0)
    with pytest.raises(KeyError):
        tshirt_mesh("XXXL")
