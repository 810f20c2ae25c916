"""Deformation-aware hierarchical visual servo: regional SE(2) errors of the unfolded
skeleton (Eq. 14-16), control-point compensation (Eq. 17), adaptive gain (Eq. 18),
bimanual mapping (Eq. 20) and Algorithm 1's outer/inner loops as a state machine;
and (beyond the paper) a linear model of where the print sits, given the skeleton."""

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
from s2g_jax.servo.print_model import (
    PrintModel,
    fit_print_model,
    load_print_model,
    predict_marks,
    print_model_meta,
    print_model_mismatch,
    save_print_model,
)

__all__ = [
    "ALIGNED",
    "DEGENERATE_REGION",
    "INVALID_ESTIMATE",
    "MAX_LOOPS",
    "MOVING",
    "REASONS",
    "PrintModel",
    "ServoInfo",
    "ServoParams",
    "ServoState",
    "adaptive_gain",
    "arm_displacements",
    "compensate",
    "fit_print_model",
    "init_servo",
    "load_print_model",
    "predict_marks",
    "print_model_meta",
    "print_model_mismatch",
    "regional_errors",
    "save_print_model",
    "servo_update",
    "within_tolerance",
]
