"""VS087 arms: kinematics and MJX steps against MuJoCo C, IK accuracy, safe commands."""

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
import pytest
from mujoco import mjx

from s2g_jax.sim.arms import (
    JOINT_LOWER,
    JOINT_UPPER,
    TOOL_ROTATION,
    CellLayout,
    cell_mjcf,
    min_jerk,
    solve_ik,
    tool_pose,
)

LAYOUT = CellLayout()


@pytest.fixture(scope="module")
def mj_model():
    return mujoco.MjModel.from_xml_string(cell_mjcf(LAYOUT))


def test_forward_kinematics_matches_mujoco(mj_model, rng):
    d = mujoco.MjData(mj_model)
    fk = jax.jit(tool_pose, static_argnums=2)
    for _ in range(20):
        q = rng.uniform(JOINT_LOWER, JOINT_UPPER, (2, 6))
        d.qpos[:] = q.ravel()
        mujoco.mj_forward(mj_model, d)
        for a, site in enumerate(("left_tool", "right_tool")):
            sid = mujoco.mj_name2id(mj_model, mujoco.mjtObj.mjOBJ_SITE, site)
            p, R = fk(
                jnp.asarray(q[a], jnp.float32), jnp.asarray(LAYOUT.bases[a]), LAYOUT.tool_length
            )
            np.testing.assert_allclose(p, d.site_xpos[sid], atol=2e-6)
            np.testing.assert_allclose(np.asarray(R).ravel(), d.site_xmat[sid], atol=2e-6)


def test_mjx_step_matches_mujoco_c(mj_model, rng):
    d = mujoco.MjData(mj_model)
    q0 = rng.uniform(-0.5, 0.5, 12)
    d.qpos[:] = q0
    d.ctrl[:] = q0 + rng.uniform(-0.2, 0.2, 12)
    mx = mjx.put_model(mj_model)
    dx = mjx.put_data(mj_model, d)
    step = jax.jit(mjx.step)
    for _ in range(48):  # 0.2 s of moving to the commanded joints
        mujoco.mj_step(mj_model, d)
        dx = step(mx, dx)
    np.testing.assert_allclose(dx.qpos, d.qpos, atol=1e-4)
    np.testing.assert_allclose(dx.qvel, d.qvel, atol=1e-3 * max(1.0, np.abs(d.qvel).max()))
    np.testing.assert_allclose(dx.xpos, d.xpos, atol=1e-4)
    np.testing.assert_allclose(dx.site_xpos, d.site_xpos, atol=1e-4)


def test_ik_reaches_workspace_targets_within_a_millimetre(rng):
    solve = jax.jit(
        jax.vmap(
            lambda t: solve_ik(
                jnp.array([0.0, -0.5, 2.4, 0.0, -0.4, 0.0]),
                jnp.asarray(LAYOUT.bases[0], jnp.float32),
                t,
                jnp.asarray(TOOL_ROTATION, jnp.float32),
                LAYOUT.tool_length,
                60,
            )
        )
    )
    targets = rng.uniform([-0.5, -0.15, -0.25], [-0.22, 0.42, 0.08], (64, 3)).astype(np.float32)
    q, err = solve(jnp.asarray(targets))
    assert float(jnp.max(err)) < 1e-3
    assert np.all((np.asarray(q) >= JOINT_LOWER - 1e-6) & (np.asarray(q) <= JOINT_UPPER + 1e-6))
    p, R = jax.vmap(lambda qi: tool_pose(qi, jnp.asarray(LAYOUT.bases[0]), LAYOUT.tool_length))(q)
    np.testing.assert_allclose(p, targets, atol=1e-3)
    np.testing.assert_allclose(R, np.broadcast_to(TOOL_ROTATION, R.shape), atol=5e-3)


def test_ik_out_of_reach_is_finite_and_reports_its_error():
    q, err = solve_ik(
        jnp.zeros(6), jnp.zeros(3), jnp.array([3.0, 0.0, 0.0]), jnp.eye(3), LAYOUT.tool_length
    )
    assert np.all(np.isfinite(np.asarray(q))) and float(err) > 1.0
    assert np.all((np.asarray(q) >= JOINT_LOWER) & (np.asarray(q) <= JOINT_UPPER))


def test_min_jerk_profile():
    t = jnp.linspace(0, 2, 201)
    s = min_jerk(t, 1.0)
    assert float(s[0]) == 0.0 and float(s[100]) == pytest.approx(1.0) and float(s[-1]) == 1.0
    ds = jax.vmap(jax.grad(lambda t: min_jerk(t, 1.0)))(jnp.array([1e-4, 0.5, 1 - 1e-4]))
    assert float(ds[0]) < 1e-5 and float(ds[2]) < 1e-5 and float(ds[1]) == pytest.approx(1.875)
