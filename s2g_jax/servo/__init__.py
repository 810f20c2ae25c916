"""Deformation-aware hierarchical visual servo: regional SE(2) errors of the unfolded
skeleton (Eq. 14-16), control-point compensation (Eq. 17), adaptive gain (Eq. 18),
bimanual mapping (Eq. 20) and Algorithm 1's outer/inner loops as a state machine."""

from s2g_jax.servo.controller import (
    ALIGNED,
    DEGENERATE_REGION,
    INVALID_ESTIMATE,
    MAX_LOOPS,
    MOVING,
    REASONS,
    ServoInfo,
    ServoParams,
    ServoState,
    adaptive_gain,
    arm_displacements,
    compensate,
    init_servo,
    regional_errors,
    servo_update,
    within_tolerance,
)

__all__ = [
    "ALIGNED",
    "DEGENERATE_REGION",
    "INVALID_ESTIMATE",
    "MAX_LOOPS",
    "MOVING",
    "REASONS",
    "ServoInfo",
    "ServoParams",
    "ServoState",
    "adaptive_gain",
    "arm_displacements",
    "compensate",
    "init_servo",
    "regional_errors",
    "servo_update",
    "within_tolerance",
]
