"""Training-time augmentation of observation batches: left-right mirroring and small
rotations about the vertical axis.

The cell is symmetric about the world's xz-plane (the platen, the two arms and the
camera rig mirror onto themselves under y -> -y), so a mirrored observation is as
plausible as a simulated one, once the skeleton's left and right vertices swap
labels. A rotation about z moves the platen with the garment; keep it small (the
dressed offsets are up to about 10 degrees). The network is already invariant to
translation and scale (it centres and scales its input), so those are not drawn.

    perm = mirror_permutation(skeleton.template)
    aug = augment_batch(key, batch, perm, mirror_prob=0.5, max_rotation=0.05)
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax._checks import check_shape


def mirror_permutation(template: np.ndarray, tol: float = 1e-4) -> np.ndarray:
    """Index of each vertex's mirror partner under y -> -y.

    Args:
        template: (V, 3) float, template vertices (m), symmetric about y = 0.
        tol: the largest distance (m) between a mirrored vertex and its partner.

    Returns:
        (V,) int32 ``perm`` with ``template[perm] ~ template * [1, -1, 1]``; an
        involution (``perm[perm] == arange(V)``). Centre-line vertices map to
        themselves.

    Raises:
        ValueError: if the template is not mirror symmetric within ``tol``.

    Example:
        >>> perm = mirror_permutation(tshirt_skeleton("M").template)
    """
    t = np.asarray(template, np.float64)
    if t.ndim != 2 or t.shape[1] != 3:
        raise ValueError(f"template must be (V, 3), got {t.shape}")
    mirrored = t * np.array([1.0, -1.0, 1.0])
    d = np.linalg.norm(mirrored[:, None] - t[None], axis=-1)
    perm = np.argmin(d, axis=1)
    worst = float(d[np.arange(len(t)), perm].max(initial=0.0))
    if worst > tol or not np.array_equal(perm[perm], np.arange(len(t))):
        raise ValueError(
            f"template is not symmetric under y -> -y (worst partner {worst * 1000:.2f} mm)"
        )
    return perm.astype(np.int32)


def augment_batch(
    key: jax.Array,
    batch: dict,
    perm: jax.Array,
    mirror_prob: float | jax.Array = 0.5,
    max_rotation: float | jax.Array = 0.0,
) -> dict:
    """Mirror (with probability ``mirror_prob``) and rotate (uniform in
    +-``max_rotation`` rad about the world z-axis) each sample of a batch.

    Args:
        key: PRNG key.
        batch: points (B, Np, 3), segments (B, Ns, 2, 3), x_gt (B, V, 3) in metres,
            plus masks and categories (passed through unchanged).
        perm: (V,) int, from `mirror_permutation`.
        mirror_prob, max_rotation: traced.

    Returns:
        A batch of the same keys and shapes. Points, segment endpoints and the
        skeleton move together, so every correspondence is kept.

    Example:
        >>> aug = augment_batch(jax.random.PRNGKey(0), batch, perm, 0.5, 0.05)
    """
    b, v = batch["x_gt"].shape[:2]
    check_shape("perm", perm, (v,))
    k_m, k_r = jax.random.split(key)
    flip = jax.random.uniform(k_m, (b,)) < mirror_prob
    theta = jax.random.uniform(k_r, (b,), minval=-1.0, maxval=1.0) * max_rotation
    c, s = jnp.cos(theta), jnp.sin(theta)
    sy = jnp.where(flip, -1.0, 1.0)
    one, zero = jnp.ones_like(c), jnp.zeros_like(c)
    # rotation after the mirror: A = Rz(theta) @ diag(1, sy, 1), (B, 3, 3)
    a = jnp.stack([
        jnp.stack([c, -s * sy, zero], -1),
        jnp.stack([s, c * sy, zero], -1),
        jnp.stack([zero, zero, one], -1),
    ], 1)  # fmt: skip
    a = a.astype(batch["points"].dtype)
    x_gt = jnp.where(flip[:, None, None], batch["x_gt"][:, perm], batch["x_gt"])
    out = dict(batch)
    out["points"] = jnp.einsum("bij,bnj->bni", a, batch["points"])
    out["segments"] = jnp.einsum("bij,bnkj->bnki", a, batch["segments"])
    out["x_gt"] = jnp.einsum("bij,bvj->bvi", a, x_gt)
    return out
