"""s2g_jax: Seam-to-Graph garment skeleton estimation and deformation-aware visual
servoing for bimanual garment alignment on a screen-printing platen, in JAX."""

from s2g_jax.garment import SIZES, TShirtSize
from s2g_jax.geometry.distance import edge_lengths
from s2g_jax.skeleton import SEAM_CATEGORIES, Skeleton, build_skeleton, tshirt_skeleton

__version__ = "0.1.0"
__all__ = [
    "SEAM_CATEGORIES",
    "SIZES",
    "Skeleton",
    "TShirtSize",
    "build_skeleton",
    "edge_lengths",
    "tshirt_skeleton",
]
