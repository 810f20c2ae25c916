"""sim.response: the rigid pair move against float64 NumPy, and the print's measured
motion against a rollout and a float64 SVD Kabsch done here."""

import jax
import jax.numpy as jnp
import numpy as np
import pytest
from references import kabsch_svd_reference

from s2g_jax.sim.response import pair_move, print_response


def test_pair_move_is_a_rigid_move_about_the_midpoint(rng):
    for _ in range(10):
        tools = rng.uniform(-0.5, 0.5, (2, 3))
        m = np.array([*rng.uniform(-0.03, 0.03, 2), rng.uniform(-0.2, 0.2)])
        got = np.asarray(pair_move(jnp.asarray(tools), jnp.asarray(m)), np.float64)
        c, s = np.cos(m[2]), np.sin(m[2])
        mid = tools[:, :2].mean(0)
        want = (tools[:, :2] - mid) @ np.array([[c, -s], [s, c]]).T + mid + m[:2] - tools[:, :2]
        np.testing.assert_allclose(got[:, :2], want, atol=1e-6)
        assert np.all(got[:, 2] == 0)
    with pytest.raises(ValueError, match="move"):
        pair_move(jnp.zeros((2, 3)), jnp.zeros(2))


def test_print_response_is_the_marks_rigid_motion_about_the_grasps(tiny_setup):
    from s2g_jax.sim.closed_loop import setup_cell, taught_state
    from s2g_jax.sim.scene import command_move, observe, scene_step

    setup = tiny_setup()
    _, scene, params, _ = setup_cell(setup)
    taught = taught_state(setup)
    move = jnp.array([0.0, 0.01, 0.02])
    steps = 12
    got, ok = jax.jit(
        lambda m: print_response(scene, params, taught, m, steps, setup.num_substeps)
    )(move)
    got = np.asarray(got, np.float64)
    assert bool(ok)
    # the same rollout written out here, and the fit in float64
    before = jax.tree.map(np.asarray, observe(scene, taught))
    st, _ = command_move(taught, scene, pair_move(jnp.asarray(before["tools"]), move), 0.5)

    @jax.jit
    def roll(s):
        return jax.lax.fori_loop(0, steps, lambda _, q: scene_step(scene, params, q, 2), s)

    after = jax.tree.map(np.asarray, observe(scene, roll(st)))
    R, t = kabsch_svd_reference(before["features"][:, :2], after["features"][:, :2])
    mid = before["tools"][:, :2].astype(np.float64).mean(0)
    want = np.r_[R @ mid + t - mid, np.arctan2(R[1, 0], R[0, 0])]
    np.testing.assert_allclose(got, want, atol=2e-5)
    assert np.abs(got).max() > 1e-5  # the print moved at all


def test_after_moves_runs_the_moves_one_after_another(tiny_setup):
    from s2g_jax.sim.closed_loop import setup_cell, taught_state
    from s2g_jax.sim.response import after_moves
    from s2g_jax.sim.scene import command_move, observe, scene_step

    setup = tiny_setup()
    _, scene, params, _ = setup_cell(setup)
    taught = taught_state(setup)
    moves = jnp.array([[-0.01, 0.0, 0.0], [0.003, 0.002, 0.01], [0.0, 0.0, 0.0]])
    steps = 8
    got = jax.jit(lambda m: after_moves(scene, params, taught, m, steps, setup.num_substeps))(moves)

    @jax.jit
    def roll(s, move):  # each move from where the tools are when it starts
        disp = pair_move(observe(scene, s)["tools"], move)
        s, _ = command_move(s, scene, disp, 0.5)
        return jax.lax.fori_loop(0, steps, lambda _, q: scene_step(scene, params, q, 2), s)

    want = taught
    for m in moves:
        want = roll(want, m)
    # float32 cloth, one program against three: rounding grows a few um in 24 steps
    np.testing.assert_allclose(np.asarray(got.cloth.x), np.asarray(want.cloth.x), atol=5e-5)
    np.testing.assert_allclose(
        np.asarray(got.time), float(taught.time) + 3 * steps * scene.layout.timestep, rtol=1e-5
    )
    assert np.abs(np.asarray(got.cloth.x) - np.asarray(taught.cloth.x)).max() > 2e-3
    with pytest.raises(ValueError, match="moves"):
        after_moves(scene, params, taught, jnp.zeros(3), steps, setup.num_substeps)


def test_plant_jacobian_columns_are_central_differences_of_the_answers(tiny_setup):
    from s2g_jax.sim.closed_loop import setup_cell, taught_state
    from s2g_jax.sim.response import plant_jacobian

    setup = tiny_setup()
    _, scene, params, _ = setup_cell(setup)
    taught = taught_state(setup)
    step, n, dur = np.array([0.01, 0.008, 0.05]), 16, 0.05  # the move done in 12 steps
    plant, ok = jax.jit(lambda: plant_jacobian(scene, params, taught, step, n, 2, dur))()
    assert bool(ok) and plant.shape == (3, 3) and bool(jnp.all(jnp.isfinite(plant)))
    answer = jax.jit(lambda m: print_response(scene, params, taught, m, n, 2, dur)[0])
    for j in range(3):  # column j: the answers to +-step along axis j, one at a time
        e = np.zeros(3)
        e[j] = step[j]
        plus, minus = (
            np.asarray(answer(jnp.asarray(s * e, jnp.float32)), np.float64) for s in (1, -1)
        )
        want = (plus - minus) / (2 * step[j])
        np.testing.assert_allclose(np.asarray(plant)[:, j], want, rtol=1e-4, atol=1e-4)
    assert np.abs(np.asarray(plant)).max() > 1e-3  # the print answered at all
