"""The Seam-to-Graph network (Flax), its normalisation and its loss (Eq. 12)."""

from s2g_jax.nets.seam_to_graph import SeamToGraph, masked_max, normalisation, skeleton_loss

__all__ = ["SeamToGraph", "masked_max", "normalisation", "skeleton_loss"]
