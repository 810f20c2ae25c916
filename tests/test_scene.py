"""The coupled cell on a coarse shirt: dressing, IK-posed arms, tracked moves, safe commands."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from s2g_jax.sim import scene as sc
from s2g_jax.sim.cloth import ClothParams, board_distance
from s2g_jax.sim.dress import dress, grasp_vertices, random_offset
from s2g_jax.sim.tshirt_mesh import tshirt_mesh


@pytest.fixture(scope="module")
def world():
    mesh = tshirt_mesh("M", spacing=0.07)
    scene = sc.make_scene(mesh, ik_iters=2)
    params = ClothParams()
    g = grasp_vertices(mesh)

    @jax.jit
    def start(key):
        off = random_offset(key)
        cloth, grasp, tool = dress(
            scene.cloth, params, mesh, g, off, free_steps=60, held_steps=60, num_substeps=4
        )
        return sc.init_state(scene, cloth, grasp, tool)

    return mesh, scene, params, start


def test_dressed_state_is_on_the_board_and_held(world):
    _, scene, params, start = world
    state, ik_err = start(jax.random.PRNGKey(0))
    assert float(jnp.max(ik_err)) < 1e-3
    x = state.cloth.x
    assert np.all(np.isfinite(np.asarray(x)))
    sdf, _ = board_distance(params, x)
    assert float(jnp.min(sdf)) > 0.0
    obs = sc.observe(scene, state)
    # The printed feature points lie on the board's top (above it by the cloth margin,
    # more where the drape leaves a wrinkle), not hanging over an edge.
    z = np.asarray(obs["features"][:, 2])
    assert np.all((z > 0.002) & (z < 0.03))
    # Held vertices sit at the tool points plus their grasp offsets.
    pins = state.grasp.pins(state.tool_points(scene))
    np.testing.assert_allclose(x[pins.index], pins.target, atol=2e-3)


@pytest.fixture(scope="module")
def move_once(world):
    """``run(state, displacement (2, 3)) -> (final, records)``: a move over 0.5 s
    commanded at the start, 4 records of 40 steps (4 substeps); one compile for the
    tests that use it."""
    _, scene, params, _ = world

    def policy_for(d):
        def policy(s, k):
            return jax.lax.cond(
                k == 0, lambda s: sc.command_move(s, scene, d, 0.5)[0], lambda s: s, s
            )

        return policy

    return jax.jit(lambda s, d: sc.rollout(scene, params, s, policy_for(d), 4, 40, num_substeps=4))


def test_move_is_tracked_and_bad_commands_do_not_move(world, move_once):
    mesh, scene, _, start = world
    state, _ = start(jax.random.PRNGKey(1))
    tool0 = np.asarray(state.tool_points(scene))
    disp = jnp.array([[-0.02, 0.01, 0.0], [-0.02, 0.01, 0.0]])
    final, rec = move_once(state, disp)
    np.testing.assert_allclose(final.tool_points(scene), tool0 + np.asarray(disp), atol=1e-3)
    # init_state runs MJX kinematics only: its tool points are MuJoCo C's at that pose,
    # and the run from it is the run from the fully forwarded data.
    m = mujoco.MjModel.from_xml_string(sc.cell_mjcf(scene.layout))
    d = mujoco.MjData(m)
    d.qpos[:] = np.asarray(state.data.qpos, np.float64)
    mujoco.mj_forward(m, d)
    np.testing.assert_allclose(tool0, d.site_xpos[list(scene.tool_sites)], rtol=0, atol=1e-5)
    # (the model is closed over, so the forwarded data is placed like the state's and
    # the compiled rollout is reused)
    forward = jax.jit(lambda d: mjx.forward(scene.mjx_model, d))
    full, _ = move_once(state.replace(data=forward(state.data)), disp)
    np.testing.assert_allclose(full.data.qpos, final.data.qpos, rtol=0, atol=1e-6)
    np.testing.assert_allclose(full.cloth.x, final.cloth.x, rtol=0, atol=1e-6)
    assert np.all(np.isfinite(np.asarray(rec["x"])))
    assert rec["x"].shape == (4, mesh.num_vertices, 3)
    # The shirt followed the pull: the hem-end feature points moved toward -x.
    assert float(jnp.mean(rec["features"][-1, :, 0] - rec["features"][0, :, 0])) < 0.0

    # NaN command: no motion, reported.
    s2, rep = sc.command_move(state, scene, jnp.full((2, 3), jnp.nan), 0.5)
    assert bool(jnp.all(rep.clipped))
    np.testing.assert_allclose(s2.move_to, s2.move_from)
    # Too large and outside the workspace: clipped per step and to the box, reported.
    s3, rep = sc.command_move(state, scene, jnp.array([[-0.5, 0, 0], [0, 0, 0.02]]), 0.5)
    step = np.linalg.norm(np.asarray(s3.move_to - s3.move_from), axis=1)
    assert step[0] <= 0.05 + 1e-6 and bool(rep.per_step_clipped[0])
    assert not bool(rep.per_step_clipped[1])
    ws = sc.Workspace()
    assert np.all(np.asarray(s3.move_to) >= np.asarray(ws.lower) - 1e-6)
    assert not bool(rep.turn_clipped)
    # Turning the pair by 0.2 rad about its midpoint against a 0.05 rad bound: the goals
    # are turned back to the bound, the midpoint kept, and it is reported.
    here = np.asarray(state.move_to)
    mid, h0 = here[:, :2].mean(0), float(sc.pair_turn(state.move_to))
    c, s = np.cos(0.2), np.sin(0.2)
    turned = (here[:, :2] - mid) @ np.array([[c, -s], [s, c]]).T + mid
    disp = jnp.asarray(np.c_[turned - here[:, :2], np.zeros(2)])
    s4, rep = sc.command_move(state, scene, disp, 0.5, sc.Workspace(max_pair_turn=0.05))
    assert bool(rep.turn_clipped) and bool(jnp.all(rep.clipped))
    assert not bool(jnp.any(rep.per_step_clipped))
    np.testing.assert_allclose(float(sc.pair_turn(s4.move_to)), 0.05, atol=1e-4)
    np.testing.assert_allclose(np.asarray(s4.move_to[:, :2]).mean(0), mid, atol=1e-6)
    s5, rep = sc.command_move(state, scene, disp, 0.5)  # no bound by default
    np.testing.assert_allclose(float(sc.pair_turn(s5.move_to)), h0 + 0.2, atol=1e-4)
    assert not bool(rep.turn_clipped)


def test_arms_first_then_cloth_is_the_coupled_step(world, move_once):
    """The arms never read the cloth: their rollout, then the cloth following the
    recorded tool points, gives the coupled steps' state (`move_once`'s 160 steps),
    for each of two worlds under vmap (as the estimator loop runs them)."""
    _, scene, params, start = world
    state, _ = start(jax.random.PRNGKey(2))
    disp = jnp.array([[-0.02, 0.01, 0.0], [-0.01, 0.02, 0.0]])
    ref, _ = move_once(state, disp)

    def split(s):
        s, _ = sc.command_move(s, scene, disp, 0.5)
        arms, tools = sc.arm_rollout(scene, s.replace(cloth=None), 160)
        cloth = sc.cloth_rollout(scene, params, s.cloth, s.grasp, tools, 4)
        return arms.replace(cloth=cloth), tools

    two = jax.tree.map(lambda a: jnp.stack([a, a]), state)
    both, tools = jax.jit(jax.vmap(split))(two)
    assert tools.shape == (2, 160, 2, 3)
    for w in range(2):
        got = jax.tree.map(lambda a, w=w: a[w], both)
        np.testing.assert_allclose(got.cloth.x, ref.cloth.x, rtol=0, atol=1e-6)
        np.testing.assert_allclose(got.cloth.v, ref.cloth.v, rtol=0, atol=1e-4)
        np.testing.assert_allclose(got.data.qpos, ref.data.qpos, rtol=0, atol=1e-6)
        np.testing.assert_allclose(tools[w, -1], ref.tool_points(scene), rtol=0, atol=1e-6)
        np.testing.assert_allclose(got.time, ref.time, rtol=0, atol=1e-6)
    # the tools are the arms' own: the cloth moved along with them
    assert float(jnp.max(jnp.abs(ref.cloth.x - state.cloth.x))) > 1e-3


def test_closed_loop_trial_from_the_taught_state_is_aligned_at_once(world, move_once):
    from s2g_jax.servo import ALIGNED, ServoParams
    from s2g_jax.sim.closed_loop import TrialConfig, servo_trial
    from s2g_jax.sim.print_metrics import feature_rmse_xy
    from s2g_jax.skeleton import tshirt_skeleton

    _, scene, params, start = world
    state, _ = start(jax.random.PRNGKey(3))
    desired = sc.observe(scene, state)
    cfg = TrialConfig(estimate_noise=0.0)
    sk = tshirt_skeleton("M")
    run = jax.jit(
        lambda s: servo_trial(
            scene,
            sk,
            params,
            ServoParams(),
            cfg,
            s,
            desired["skeleton"],
            jax.random.PRNGKey(0),
            4,
            40,
            num_substeps=4,
        )
    )
    final, servo, rec = run(state)
    assert bool(servo.done) and int(servo.stop_reason) == ALIGNED
    assert np.all(np.asarray(rec["reason"]) == ALIGNED) and np.all(np.asarray(rec["region"]) == -1)
    # No motion was commanded: the tools stayed where they were.
    np.testing.assert_allclose(final.tool_points(scene), state.tool_points(scene), atol=1e-5)
    # The coarse, briefly settled test shirt still creeps (a few millimetres), and it
    # creeps exactly as it does when the cell is stepped with no servo at all (the
    # same 4 x 40 steps, a zero move).
    passive, _ = move_once(state, jnp.zeros((2, 3)))
    np.testing.assert_allclose(
        rec["features"][-1], sc.observe(scene, passive)["features"], rtol=0, atol=2e-4
    )
    assert float(feature_rmse_xy(rec["features"][-1], desired["features"])) < 1e-2


def test_the_print_region_servos_on_the_printed_marks(world):
    from s2g_jax.servo import MOVING, ServoParams
    from s2g_jax.sim.closed_loop import TrialConfig, servo_trial
    from s2g_jax.sim.control_regions import print_skeleton
    from s2g_jax.skeleton import tshirt_skeleton

    _, scene, params, start = world
    state, _ = start(jax.random.PRNGKey(3))
    now = sc.observe(scene, state)
    # The skeleton is where it should be; only the marks are asked to move 1 cm in x.
    goal = jnp.concatenate([now["skeleton"], now["features"] + jnp.array([0.01, 0.0, 0.0])])
    sk = print_skeleton(tshirt_skeleton("M"))
    cfg = TrialConfig(estimate_noise=0.0)

    def trial(s):
        args = (scene, sk, params, ServoParams(), cfg, s, goal, jax.random.PRNGKey(0), 1, 2)
        return servo_trial(*args, num_substeps=4, print_marks=True)

    _, _, rec = jax.jit(trial)(state)
    err = np.asarray(rec["errors"][0, 0])  # (t_x, t_y, theta) of the one region
    np.testing.assert_allclose(np.abs(err), [0.01, 0.0, 0.0], atol=2e-4)
    assert int(rec["reason"][0]) == MOVING and int(rec["region"][0]) == 0
