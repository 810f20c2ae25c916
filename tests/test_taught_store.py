"""Taught states in files: round trip, refusals, atomic writes, and `taught_state` reading them."""

import dataclasses
import os

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax.sim.closed_loop import (
    TAUGHT_DRESSINGS,
    TAUGHT_RADIUS,
    AlignmentSetup,
    setup_cell,
    taught_offset,
    taught_state,
)
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.scene import state_shapes
from s2g_jax.sim.taught_store import (
    DEFAULT_DIR,
    TaughtFileError,
    load_taught,
    save_taught,
    taught_dir,
    taught_key,
    taught_path,
)

SETUP = AlignmentSetup(method="global", regions="board").quick()


def _like(setup):
    mesh, _, _, start = setup_cell(setup)
    return jax.eval_shape(start, jnp.zeros(3), grasp_vertices(mesh, 0.0))


def _fake_state(like, seed=0):
    rng = np.random.default_rng(seed)
    return jax.tree.map(lambda s: jnp.asarray(rng.normal(size=s.shape)).astype(s.dtype), like)


def test_round_trip_and_refusals(tmp_path):
    like = _like(SETUP)
    key = taught_key(SETUP, TAUGHT_DRESSINGS, TAUGHT_RADIUS)
    state = _fake_state(like)
    path = save_taught(taught_path(tmp_path, key), key, state, [0.001, -0.002, 0.0])
    assert path.name.startswith("M-short-") and os.listdir(tmp_path) == [path.name]  # no .tmp
    got, offset = load_taught(path, key, like)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(state), strict=True):
        np.testing.assert_array_equal(np.asarray(a), np.asarray(b))
    np.testing.assert_allclose(offset, [0.001, -0.002, 0.0])
    # another setup's key: another file name, and this file is refused for it
    other = taught_key(dataclasses.replace(SETUP, pull=0.0), TAUGHT_DRESSINGS, TAUGHT_RADIUS)
    assert taught_path(tmp_path, other) != path
    with pytest.raises(TaughtFileError, match="taught for"):
        load_taught(path, other, like)
    # a field added later names its value only when it is not the default, so the
    # files written before it keep their keys (and names)
    assert "side_friction" not in key
    low = taught_key(dataclasses.replace(SETUP, side_friction=0.5), TAUGHT_DRESSINGS, TAUGHT_RADIUS)
    assert low == key | {"side_friction": 0.5} and taught_path(tmp_path, low) != path
    assert "shear_compliance" not in key
    soft = taught_key(
        dataclasses.replace(SETUP, shear_compliance=0.01), TAUGHT_DRESSINGS, TAUGHT_RADIUS
    )
    assert soft == key | {"shear_compliance": 0.01} and taught_path(tmp_path, soft) != path
    # a cell state of another shape (another mesh)
    with pytest.raises(TaughtFileError, match="do not fit"):
        load_taught(path, key, _like(dataclasses.replace(SETUP, spacing=0.09)))
    # truncated, and one byte flipped inside the arrays
    raw = path.read_bytes()
    bad = tmp_path / "bad.npz"
    bad.write_bytes(raw[: len(raw) // 2])
    with pytest.raises(TaughtFileError, match="not a readable"):
        load_taught(bad, key, like)
    with np.load(path) as z:
        arrays = {k: z[k] for k in z.files}
    arrays["leaf_000"] = arrays["leaf_000"] + 1
    np.savez(bad, **arrays)
    with pytest.raises(TaughtFileError, match="checksum"):
        load_taught(bad, key, like)


def test_taught_state_reads_the_setups_file(tmp_path, monkeypatch):
    like = _like(SETUP)
    key = taught_key(SETUP, TAUGHT_DRESSINGS, TAUGHT_RADIUS)
    state = _fake_state(like, seed=1)
    save_taught(taught_path(tmp_path, key), key, state, [0.0005, 0.0, 0.0])
    monkeypatch.setenv("S2G_TAUGHT_DIR", str(tmp_path))
    assert taught_dir() == tmp_path
    got = taught_state(SETUP)
    np.testing.assert_array_equal(np.asarray(got.cloth.x), np.asarray(state.cloth.x))
    np.testing.assert_allclose(taught_offset(SETUP), [0.0005, 0.0, 0.0])
    # Read once per process and place: None and the default device are one place.
    assert taught_state(SETUP, jax.devices()[0]) is got
    # Set empty, the files are off (the goal is then dressed, as test_closed_loop's
    # trials of setups without a file do).
    monkeypatch.setenv("S2G_TAUGHT_DIR", "")
    assert taught_dir() is None
    monkeypatch.delenv("S2G_TAUGHT_DIR")
    assert taught_dir() == DEFAULT_DIR


def test_state_shapes_are_the_dressed_states_without_dressing():
    # `taught_state` checks a file against `state_shapes`; that must be what `start`
    # gives (structure, shapes, dtypes, weak types), or good files would be refused.
    setup = dataclasses.replace(SETUP, garment="L-long")
    mesh, scene, _, _ = setup_cell(setup)
    got, want = state_shapes(scene, grasp_vertices(mesh, 0.0)), _like(setup)
    assert jax.tree.structure(got) == jax.tree.structure(want)
    assert jax.tree.leaves(got) == jax.tree.leaves(want)


def test_the_shipped_goals_fit_their_setups():
    # Every shipped file loads for its setup with this version's cell state.
    # The set is experiments/teach.py's: S, M, L short and M long at 2, 4 and 5 cm,
    # and the 4-pass cloth (`--distance-passes 4`) at 2 cm.
    setups = [
        AlignmentSetup(garment=g, spacing=sp)
        for g in ("S-short", "M-short", "L-short", "M-long")
        for sp in (0.02, 0.04, 0.05)
    ] + [
        AlignmentSetup(garment=g, spacing=0.02, distance_passes=4)
        for g in ("S-short", "M-short", "L-short", "M-long")
    ]
    keys = [taught_key(s, TAUGHT_DRESSINGS, TAUGHT_RADIUS) for s in setups]
    assert sorted(DEFAULT_DIR.glob("*.npz")) == sorted(taught_path(DEFAULT_DIR, k) for k in keys)
    for setup, key in zip(setups, keys, strict=True):
        mesh, scene, _, _ = setup_cell(setup)
        like = state_shapes(scene, grasp_vertices(mesh, 0.0))
        state, offset = load_taught(taught_path(DEFAULT_DIR, key), key, like)
        assert np.all(np.isfinite(np.asarray(state.cloth.x)))
        assert np.linalg.norm(offset[:2]) <= TAUGHT_RADIUS + 1e-9
