"""Deformation-aware hierarchical visual servo: regional SE(2) errors of the unfolded
skeleton (Eq. 14-16), control-point compensation (Eq. 17), adaptive gain (Eq. 18),
bimanual mapping (Eq. 20) and Algorithm 1's outer/inner loops as a state machine;
and (beyond the paper) a linear model of where the print sits, given the skeleton,
and a plant (how the print answers a grasp move), measured or learned online from the
servo's own moves, that commands are fitted to."""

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
    invert_plant,
    region_centroids,
    regional_errors,
    servo_update,
    within_tolerance,
)
from s2g_jax.servo.plant_update import broyden_update, measured_pair_move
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
    "broyden_update",
    "compensate",
    "fit_print_model",
    "init_servo",
    "invert_plant",
    "load_print_model",
    "measured_pair_move",
    "predict_marks",
    "print_model_meta",
    "print_model_mismatch",
    "region_centroids",
    "regional_errors",
    "save_print_model",
    "servo_update",
    "within_tolerance",
]
