"""Closed-loop alignment in simulation: observe -> estimate -> servo -> arms -> cloth.

One servo tick observes the skeleton (for now: ground truth plus Gaussian noise, the
stand-in for the trained estimator), computes the regional errors against the
desired skeleton, runs one tick of Algorithm 1, starts the commanded bimanual move
and simulates the cell for ``steps_per_tick`` steps. `servo_trial` scans a fixed
number of ticks (a finished servo commands nothing), so trials vmap and jit.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct

from s2g_jax.servo.controller import (
    MOVING,
    ServoParams,
    ServoState,
    init_servo,
    regional_errors,
    servo_update,
)
from s2g_jax.sim.cloth import ClothParams
from s2g_jax.sim.scene import Scene, SceneState, Workspace, command_move, observe, scene_step
from s2g_jax.skeleton import Skeleton


@struct.dataclass
class TrialConfig:
    """Traced settings of a closed-loop trial.

    Attributes:
        estimate_noise: () std of the per-vertex estimate noise (m).
        move_duration: () length of each commanded move (s).
        workspace: where the tools may go and the largest step per command.
    """

    estimate_noise: jax.Array | float = 0.001
    move_duration: jax.Array | float = 0.5
    workspace: Workspace = struct.field(default_factory=Workspace)


def feature_rmse_xy(features: jax.Array, desired: jax.Array) -> jax.Array:
    """() RMS distance in the xy-plane of the feature points (4, 3) to their desired
    positions (m)."""
    d = features[:, :2] - desired[:, :2]
    return jnp.sqrt(jnp.mean(jnp.sum(d * d, -1)))


def servo_trial(
    scene: Scene,
    skeleton: Skeleton,
    cloth_params: ClothParams,
    servo_params: ServoParams,
    config: TrialConfig,
    state: SceneState,
    desired_skeleton: jax.Array,
    key: jax.Array,
    num_ticks: int,
    steps_per_tick: int,
    num_substeps: int = 8,
) -> tuple[SceneState, ServoState, dict[str, jax.Array]]:
    """Run one closed-loop trial for ``num_ticks`` servo ticks (static).

    Args:
        scene, skeleton: the cell and the skeleton definition (regions).
        cloth_params, servo_params, config: traced parameters.
        state: the dressed starting state.
        desired_skeleton: (Vs, 3) the skeleton of the taught, aligned state.
        key: PRNG key for the estimate noise.

    Returns:
        final scene state, final servo state, and per-tick records: ``reason``,
        ``region`` (commanded, -1 none), ``errors`` (R, 3), ``features`` (4, 3)
        after the tick.
    """
    platen = cloth_params.platen

    def tick(carry, k):
        st, servo = carry
        obs = observe(scene, st)
        noise = config.estimate_noise * jax.random.normal(k, obs["skeleton"].shape)
        estimate = obs["skeleton"] + noise
        errors, ok = regional_errors(
            estimate, desired_skeleton, skeleton.region_vertices, skeleton.region_mask, platen
        )
        tools = obs["tools"]
        servo, disp, info = servo_update(servo_params, servo, errors, ok, True, tools[:, :2])
        disp3 = jnp.concatenate([disp, jnp.zeros((2, 1), disp.dtype)], axis=1)
        st, _ = command_move(
            st, scene, disp3, config.move_duration, config.workspace, valid=info.reason == MOVING
        )
        st = jax.lax.fori_loop(
            0, steps_per_tick, lambda _, s: scene_step(scene, cloth_params, s, num_substeps), st
        )
        rec = {
            "reason": info.reason,
            "region": info.region,
            "errors": info.errors,
            "features": observe(scene, st)["features"],
        }
        return (st, servo), rec

    keys = jax.random.split(key, num_ticks)
    (state, servo), recs = jax.lax.scan(tick, (state, init_servo()), keys)
    return state, servo, recs
