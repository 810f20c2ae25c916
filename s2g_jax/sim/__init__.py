"""Simulator: procedural T-shirt mesh, XPBD cloth, the bimanual VS087 cell in MJX,
dressed initial states, batched rollouts, RGB-D rendering, observations with domain
randomization, and data sets.

The names are imported on first use, so that importing one module (say
``s2g_jax.sim.observation``) does not load MuJoCo and the cell with it.
"""

from s2g_jax._lazy import lazy_getattr

# These two share their names with their modules, so they are bound here: a lazy name
# would be shadowed by the module once anything imports it.
from s2g_jax.sim.dress import dress as dress
from s2g_jax.sim.tshirt_mesh import tshirt_mesh as tshirt_mesh

_LAZY = {
    "CellLayout": "s2g_jax.sim.arms",
    "cell_mjcf": "s2g_jax.sim.arms",
    "min_jerk": "s2g_jax.sim.arms",
    "solve_ik": "s2g_jax.sim.arms",
    "tool_pose": "s2g_jax.sim.arms",
    "observation_batch_fn": "s2g_jax.sim.batches",
    "CELL_CAMERAS": "s2g_jax.sim.cameras",
    "CameraRig": "s2g_jax.sim.cameras",
    "CameraSpec": "s2g_jax.sim.cameras",
    "SensorModel": "s2g_jax.sim.cameras",
    "make_rig": "s2g_jax.sim.cameras",
    "ClothModel": "s2g_jax.sim.cloth",
    "ClothParams": "s2g_jax.sim.cloth",
    "ClothState": "s2g_jax.sim.cloth",
    "DISTANCE_PASSES": "s2g_jax.sim.cloth",
    "Pins": "s2g_jax.sim.cloth",
    "board_distance": "s2g_jax.sim.cloth_contact",
    "build_cloth": "s2g_jax.sim.cloth",
    "cloth_step": "s2g_jax.sim.cloth",
    "edge_stretch": "s2g_jax.sim.cloth",
    "kinetic_energy": "s2g_jax.sim.cloth",
    "stretch_ratio": "s2g_jax.sim.cloth",
    "fused_cloth_step": "s2g_jax.sim.cloth_fused",
    "CorruptShardError": "s2g_jax.sim.dataset",
    "Dataset": "s2g_jax.sim.dataset",
    "GenerateConfig": "s2g_jax.sim.dataset",
    "garments_by_split": "s2g_jax.sim.dataset",
    "generate": "s2g_jax.sim.dataset",
    "Grasp": "s2g_jax.sim.dress",
    "dressed_positions": "s2g_jax.sim.dress",
    "grasp_vertices": "s2g_jax.sim.dress",
    "random_offset": "s2g_jax.sim.dress",
    "settle": "s2g_jax.sim.dress",
    "Randomization": "s2g_jax.sim.observation",
    "fast_observation": "s2g_jax.sim.observation",
    "image_observation": "s2g_jax.sim.observation",
    "no_randomization": "s2g_jax.sim.observation",
    "observation_from_images": "s2g_jax.sim.observation",
    "GarmentGeometry": "s2g_jax.sim.render",
    "Solids": "s2g_jax.sim.render",
    "Views": "s2g_jax.sim.render",
    "cell_solids": "s2g_jax.sim.render",
    "garment_geometry": "s2g_jax.sim.render",
    "render_views": "s2g_jax.sim.render",
    "MoveReport": "s2g_jax.sim.scene",
    "Scene": "s2g_jax.sim.scene",
    "SceneState": "s2g_jax.sim.scene",
    "coupled_floor_xy": "s2g_jax.sim.print_metrics",
    "feature_rmse_xy": "s2g_jax.sim.print_metrics",
    "print_strain_xy": "s2g_jax.sim.print_metrics",
    "rigid_floor_xy": "s2g_jax.sim.print_metrics",
    "rigid_offset_xy": "s2g_jax.sim.print_metrics",
    "skeleton_bound_xy": "s2g_jax.sim.print_metrics",
    "pair_move": "s2g_jax.sim.response",
    "plant_from_answers": "s2g_jax.sim.response",
    "plant_jacobian": "s2g_jax.sim.response",
    "plant_moves": "s2g_jax.sim.response",
    "print_response": "s2g_jax.sim.response",
    "Workspace": "s2g_jax.sim.scene",
    "arm_rollout": "s2g_jax.sim.scene",
    "arm_step": "s2g_jax.sim.scene",
    "cloth_rollout": "s2g_jax.sim.scene",
    "bound_pair_turn": "s2g_jax.sim.scene",
    "command_move": "s2g_jax.sim.scene",
    "init_state": "s2g_jax.sim.scene",
    "pair_turn": "s2g_jax.sim.scene",
    "make_scene": "s2g_jax.sim.scene",
    "observe": "s2g_jax.sim.scene",
    "rollout": "s2g_jax.sim.scene",
    "scene_step": "s2g_jax.sim.scene",
    "PANELS": "s2g_jax.sim.tshirt_mesh",
    "Seam": "s2g_jax.sim.tshirt_mesh",
    "TShirtMesh": "s2g_jax.sim.tshirt_mesh",
    "mesh_edges": "s2g_jax.sim.tshirt_mesh",
}
__all__ = sorted([*_LAZY, "dress", "tshirt_mesh"])


__getattr__ = lazy_getattr(__name__, _LAZY)


def __dir__() -> list[str]:
    return __all__
