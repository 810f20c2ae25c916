"""Geometry core: cameras and back-projection (Eq. 2-4), point-to-segment distances,
Kabsch 2D/3D and SE(2) errors (Eq. 14-16), platen unfolding, skeleton refinement (Eq. 13).

The names are imported on first use, so that the camera front end of a cell does not
load the refinement's optimizer (optax) with it.
"""

from s2g_jax._lazy import lazy_getattr

_LAZY = {
    "Camera": "s2g_jax.geometry.camera",
    "backproject_depth": "s2g_jax.geometry.camera",
    "backproject_segments": "s2g_jax.geometry.camera",
    "compact": "s2g_jax.geometry.camera",
    "fuse_point_clouds": "s2g_jax.geometry.camera",
    "fuse_segments": "s2g_jax.geometry.camera",
    "look_at": "s2g_jax.geometry.camera",
    "make_camera": "s2g_jax.geometry.camera",
    "pixels_to_world": "s2g_jax.geometry.camera",
    "project": "s2g_jax.geometry.camera",
    "sample_depth": "s2g_jax.geometry.camera",
    "stack_cameras": "s2g_jax.geometry.camera",
    "candidate_edges": "s2g_jax.geometry.distance",
    "candidate_sq_distance": "s2g_jax.geometry.distance",
    "edge_lengths": "s2g_jax.geometry.distance",
    "edge_sq_distances": "s2g_jax.geometry.distance",
    "masked_mean": "s2g_jax.geometry.distance",
    "mean_seam_distance": "s2g_jax.geometry.distance",
    "mean_vertex_to_edge_distance": "s2g_jax.geometry.distance",
    "nearest_edge_sq_distance": "s2g_jax.geometry.distance",
    "point_segment_sq_distance": "s2g_jax.geometry.distance",
    "safe_sqrt": "s2g_jax.geometry.distance",
    "RigidFit": "s2g_jax.geometry.kabsch",
    "kabsch_2d": "s2g_jax.geometry.kabsch",
    "kabsch_3d": "s2g_jax.geometry.kabsch",
    "rot2": "s2g_jax.geometry.kabsch",
    "se2_error": "s2g_jax.geometry.kabsch",
    "Platen": "s2g_jax.geometry.platen",
    "unfold_to_platen": "s2g_jax.geometry.platen",
    "wrap_onto_platen": "s2g_jax.geometry.platen",
    "RefineParams": "s2g_jax.geometry.refine",
    "RefineResult": "s2g_jax.geometry.refine",
    "refine_skeleton": "s2g_jax.geometry.refine",
    "refinement_energy": "s2g_jax.geometry.refine",
    "HoughConfig": "s2g_jax.geometry.seam_lines",
    "extract_seam_segments": "s2g_jax.geometry.seam_lines",
}
__all__ = sorted(_LAZY)

__getattr__ = lazy_getattr(__name__, _LAZY)
