"""Two Denso VS087 arms: MJCF of the cell, forward kinematics, differential IK and
fifth-order (minimum-jerk) Cartesian interpolation.

Kinematics follow ``shared/reference/vs087.md``: six revolute joints whose origins are
pure translations from their parents (axes z, y, y, z, y, z), links as capsules. The
tool point sits ``tool_length`` along the flange z axis, between the gripper fingers.
The grippers hold the hem past the board's -x end, tool axis pointing along +x.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

#: (origin xyz in the parent frame, axis index 0=x 1=y 2=z, lower, upper, max speed).
VS087_JOINTS: tuple[tuple[tuple[float, float, float], int, float, float, float], ...] = (
    ((0.0, 0.0, 0.1975), 2, -2.96706, 2.96706, 3.1416),
    ((0.030, 0.0, 0.1975), 1, -1.745329, 2.356194, 2.8798),
    ((0.0, 0.0, 0.445), 1, -2.373648, 2.670354, 3.4558),
    ((-0.020, 0.0, 0.287), 2, -4.712389, 4.712389, 4.3197),
    ((0.0, 0.0, 0.143), 1, -2.094395, 2.094395, 4.3197),
    ((0.0, 0.0, 0.080), 2, -6.283185, 6.283185, 6.9115),
)


@dataclasses.dataclass(frozen=True)
class CellLayout:
    """Where things are in the cell (m); static, it defines the MJCF.

    Attributes:
        base_left, base_right: arm base positions (left arm at +y).
        table_z: table top height (the platen's top is z = 0).
        tool_length: flange to tool point along the flange z axis.
        kp: position actuator stiffness (N m / rad); kv: damping (N m s / rad).
        timestep: MuJoCo timestep (s).
    """

    base_left: tuple[float, float, float] = (-1.0, 0.30, -0.75)
    base_right: tuple[float, float, float] = (-1.0, -0.30, -0.75)
    table_z: float = -0.75
    tool_length: float = 0.15
    kp: float = 3000.0
    kv: float = 120.0
    timestep: float = 1 / 240

    @property
    def bases(self) -> np.ndarray:
        return np.array([self.base_left, self.base_right])


#: Tool orientation held while servoing: tool z along world +x, tool x along world -z.
TOOL_ROTATION = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])

JOINT_LOWER = np.array([j[2] for j in VS087_JOINTS])
JOINT_UPPER = np.array([j[3] for j in VS087_JOINTS])
JOINT_MAX_SPEED = np.array([j[4] for j in VS087_JOINTS])


def _arm_mjcf(name: str, base: np.ndarray, layout: CellLayout) -> str:
    radii = (0.05, 0.05, 0.05, 0.04, 0.04, 0.04)
    out = [f'<body name="{name}_base" pos="{base[0]} {base[1]} {base[2]}">']
    out.append('<geom type="cylinder" size="0.08 0.05" pos="0 0 0.05" rgba=".3 .3 .35 1"/>')
    depth = 1
    for k, (origin, axis, lo, hi, _) in enumerate(VS087_JOINTS):
        ax = " ".join("1" if i == axis else "0" for i in range(3))
        o = " ".join(f"{v:g}" for v in origin)
        out.append(f'<body name="{name}_link{k + 1}" pos="{o}" gravcomp="1">')
        out.append(
            f'<joint name="{name}_j{k + 1}" type="hinge" axis="{ax}" range="{lo} {hi}" '
            'armature="0.05" damping="2"/>'
        )
        if k + 1 < len(VS087_JOINTS):
            nxt = VS087_JOINTS[k + 1][0]
            out.append(
                f'<geom type="capsule" fromto="0 0 0 {nxt[0]} {nxt[1]} {nxt[2]}" '
                f'size="{radii[k]}" rgba=".9 .9 .92 1"/>'
            )
        depth += 1
    tl = layout.tool_length
    out.append('<geom type="cylinder" size="0.035 0.02" pos="0 0 0.02" rgba=".2 .2 .2 1"/>')
    for y in (0.015, -0.015):  # the two fingers
        out.append(
            f'<geom type="box" size="0.008 0.03 0.03" pos="0 {y} {tl - 0.03}" rgba=".5 .5 .5 1"/>'
        )
    out.append(f'<site name="{name}_tool" pos="0 0 {tl}" size="0.005"/>')
    out.append("</body>" * (depth - 1))
    out.append("</body>")
    return "\n".join(out)


def cell_mjcf(layout: CellLayout = CellLayout(), platen=(0.58, 0.28, 0.02)) -> str:
    """MJCF of the cell: table, platen on a post, two VS087 arms with grippers,
    camera-mount sites, and joint position actuators. Arms do not collide (the cloth
    is simulated outside MuJoCo); geoms are for looks and rendering."""
    L, W, T = platen
    arms = [_arm_mjcf("left", layout.bases[0], layout), _arm_mjcf("right", layout.bases[1], layout)]
    acts = "\n".join(
        f'<position name="{a}_a{k + 1}" joint="{a}_j{k + 1}" kp="{layout.kp}" kv="{layout.kv}" '
        f'ctrlrange="{VS087_JOINTS[k][2]} {VS087_JOINTS[k][3]}"/>'
        for a in ("left", "right")
        for k in range(6)
    )
    tz = layout.table_z
    return f"""<mujoco model="s2g_cell">
  <compiler angle="radian"/>
  <option timestep="{layout.timestep}" integrator="implicitfast"/>
  <default><geom contype="0" conaffinity="0" density="1000"/></default>
  <worldbody>
    <light pos="0 0 2" dir="0 0 -1"/>
    <geom name="table" type="box" size="1.0 0.8 0.02" pos="-0.3 0 {tz - 0.02}" rgba=".6 .5 .4 1"/>
    <geom name="platen" type="box" size="{L / 2} {W / 2} {T / 2}" pos="0 0 {-T / 2}"
          rgba=".75 .75 .8 1"/>
    <geom name="post" type="cylinder" size="0.03 {(-T - tz) / 2}"
          pos="{L / 2 - 0.06} 0 {(tz - T) / 2}" rgba=".4 .4 .45 1"/>
    {arms[0]}
    {arms[1]}
  </worldbody>
  <actuator>
{acts}
  </actuator>
</mujoco>"""


# ---------------------------------------------------------------------- kinematics


def _axis_rotation(axis: int, q: jax.Array) -> jax.Array:
    c, s = jnp.cos(q), jnp.sin(q)
    o, z = jnp.ones_like(q), jnp.zeros_like(q)
    if axis == 2:
        rows = [[c, -s, z], [s, c, z], [z, z, o]]
    elif axis == 1:
        rows = [[c, z, s], [z, o, z], [-s, z, c]]
    else:
        rows = [[o, z, z], [z, c, -s], [z, s, c]]
    return jnp.stack([jnp.stack(r) for r in rows])


def tool_pose(q: jax.Array, base: jax.Array, tool_length: float) -> tuple[jax.Array, jax.Array]:
    """Forward kinematics of one arm: joint angles (6,) -> tool point (3,), rotation (3, 3).

    Example:
        >>> p, R = tool_pose(jnp.zeros(6), jnp.zeros(3), 0.15)  # arm straight up
    """
    R = jnp.eye(3, dtype=q.dtype)
    p = jnp.asarray(base, q.dtype)
    for k, (origin, axis, *_) in enumerate(VS087_JOINTS):
        p = p + R @ jnp.asarray(origin, q.dtype)
        R = R @ _axis_rotation(axis, q[k])
    return p + R[:, 2] * tool_length, R


def _pose_error(q, base, tool_length, target_p, target_R):
    p, R = tool_pose(q, base, tool_length)
    e_rot = 0.5 * (
        jnp.cross(R[:, 0], target_R[:, 0])
        + jnp.cross(R[:, 1], target_R[:, 1])
        + jnp.cross(R[:, 2], target_R[:, 2])
    )
    return jnp.concatenate([target_p - p, 0.3 * e_rot])


def solve_ik(
    q0: jax.Array,
    base: jax.Array,
    target_p: jax.Array,
    target_R: jax.Array,
    tool_length: float,
    num_iters: int = 20,
    damping: jax.Array | float = 1e-3,
) -> tuple[jax.Array, jax.Array]:
    """Damped least-squares IK for one arm, warm-started at q0 (6,), within joint limits.

    Returns (q (6,), position error (m)). The orientation is weighted 0.3 m/rad
    against the position.
    """
    lo, hi = jnp.asarray(JOINT_LOWER, q0.dtype), jnp.asarray(JOINT_UPPER, q0.dtype)

    def it(q, _):
        e = _pose_error(q, base, tool_length, target_p, target_R)
        J = -jax.jacfwd(_pose_error)(q, base, tool_length, target_p, target_R)
        dq = J.T @ jnp.linalg.solve(J @ J.T + damping * jnp.eye(6, dtype=q.dtype), e)
        step = jnp.minimum(1.0, 0.5 / jnp.maximum(jnp.max(jnp.abs(dq)), 1e-9))
        return jnp.clip(q + step * dq, lo, hi), None

    q, _ = jax.lax.scan(it, q0, None, length=num_iters)
    p, _ = tool_pose(q, base, tool_length)
    return q, jnp.linalg.norm(p - target_p)


def min_jerk(t: jax.Array, duration: jax.Array) -> jax.Array:
    """Fifth-order interpolation weight s(t) in [0, 1]: zero velocity and acceleration
    at both ends (10 tau^3 - 15 tau^4 + 6 tau^5, tau = t / duration clipped)."""
    tau = jnp.clip(t / jnp.maximum(duration, 1e-9), 0.0, 1.0)
    return tau**3 * (10 - 15 * tau + 6 * tau**2)
