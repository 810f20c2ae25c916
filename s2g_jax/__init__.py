"""s2g_jax: Seam-to-Graph garment skeleton estimation and deformation-aware visual
servoing for bimanual garment alignment on a screen-printing platen, in JAX.

The top-level names are imported on first use, so that ``import s2g_jax.estimator``
(the deployable estimator's loader) needs only jax and numpy.
"""

from s2g_jax._lazy import lazy_getattr

__version__ = "0.1.0"

_LAZY = {
    "SIZES": "s2g_jax.garment",
    "TShirtSize": "s2g_jax.garment",
    "edge_lengths": "s2g_jax.geometry.distance",
    "SEAM_CATEGORIES": "s2g_jax.skeleton",
    "Skeleton": "s2g_jax.skeleton",
    "build_skeleton": "s2g_jax.skeleton",
    "tshirt_skeleton": "s2g_jax.skeleton",
}
__all__ = sorted(_LAZY)


__getattr__ = lazy_getattr(__name__, _LAZY)
