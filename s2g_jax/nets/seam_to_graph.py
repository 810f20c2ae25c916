"""The Seam-to-Graph network (Flax linen) and its training loss (Eq. 12).

Observation -> skeleton: a PointNet point branch (per-point local features and a
masked max-pooled global feature), a seam branch (per-segment geometry + learned
category embedding -> MLP -> Transformer encoder with a padding mask), nodes
initialised from the template coordinates and the global feature, cross-attention
from nodes to points and then to segments (each residual + LayerNorm), GAT layers
over the template edges, and a residual head X = X_temp + MLP(F_node).

P and S are centred and scaled jointly (masked) before the network and the output
is mapped back to metres. Ablations: ``use_points=False`` (W/o P) and
``use_seams=False`` (W/o S). Padded entries never change the output.
"""

from __future__ import annotations

from typing import Any

import flax.linen as nn
import jax
import jax.numpy as jnp

from s2g_jax._checks import check_shape


def normalisation(
    points: jax.Array, point_mask: jax.Array, segments: jax.Array, segment_mask: jax.Array
) -> tuple[jax.Array, jax.Array]:
    """Joint centre (3,) and scale () of the valid points and segment endpoints.

    The centre is the mean of everything valid; the scale the RMS distance to it.
    With nothing valid: centre 0, scale 1.
    """
    pts = jnp.concatenate([points, segments.reshape(-1, 3)])
    m = jnp.concatenate([point_mask, jnp.repeat(segment_mask, 2)]).astype(pts.dtype)
    n = jnp.sum(m)
    c = jnp.sum(pts * m[:, None], 0) / jnp.maximum(n, 1.0)
    d2 = jnp.sum((pts - c) ** 2, -1)
    s = jnp.sqrt(jnp.sum(d2 * m) / jnp.maximum(n, 1.0))
    ok = (n > 0) & (s > 1e-6)
    return jnp.where(ok, c, 0.0), jnp.where(ok, s, 1.0)


def masked_max(x: jax.Array, mask: jax.Array) -> jax.Array:
    """Max over axis 0 of x (N, F) where mask (N,); zeros if nothing is valid."""
    v = jnp.max(jnp.where(mask[:, None], x, -jnp.inf), axis=0)
    return jnp.where(jnp.any(mask), v, 0.0)


class MLP(nn.Module):
    features: tuple[int, ...]
    final_activation: bool = False
    dtype: Any = jnp.float32  # compute dtype (parameters stay float32)

    @nn.compact
    def __call__(self, x):
        for i, f in enumerate(self.features):
            x = nn.Dense(f, dtype=self.dtype)(x)
            if i < len(self.features) - 1 or self.final_activation:
                x = nn.gelu(x)
        return x


class CrossAttention(nn.Module):
    """Nodes attend to a masked key set; residual + LayerNorm. No valid key: no change."""

    width: int
    heads: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, nodes, keys, key_mask):
        attn = nn.MultiHeadDotProductAttention(
            num_heads=self.heads,
            qkv_features=self.width,
            dtype=self.dtype,
            force_fp32_for_softmax=True,
        )
        mask = jnp.broadcast_to(key_mask[None, None, :], (1, nodes.shape[0], keys.shape[0]))
        out = attn(nodes[None], keys[None], mask=mask)[0]
        out = jnp.where(jnp.any(key_mask), out, 0.0).astype(jnp.float32)
        return nn.LayerNorm()(nodes + out)


class TransformerLayer(nn.Module):
    width: int
    heads: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, x, mask):
        att_mask = (mask[:, None] & mask[None, :])[None]
        h = nn.MultiHeadDotProductAttention(
            num_heads=self.heads,
            qkv_features=self.width,
            dtype=self.dtype,
            force_fp32_for_softmax=True,
        )(x[None], x[None], mask=att_mask[None])[0]
        x = nn.LayerNorm()(x + jnp.where(mask[:, None], h, 0.0).astype(jnp.float32))
        h = MLP((2 * self.width, self.width), dtype=self.dtype)(x)
        return nn.LayerNorm()(x + h.astype(jnp.float32))


class GATLayer(nn.Module):
    """Graph attention over directed edges (both directions plus self loops)."""

    width: int
    heads: int
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, h, senders, receivers):
        n = h.shape[0]
        dh = self.width // self.heads
        wh = nn.Dense(self.heads * dh, use_bias=False, dtype=self.dtype)(h)
        wh = wh.astype(jnp.float32).reshape(n, self.heads, dh)  # softmax in float32
        a_src = self.param("a_src", nn.initializers.lecun_normal(), (self.heads, dh))
        a_dst = self.param("a_dst", nn.initializers.lecun_normal(), (self.heads, dh))
        score = jnp.sum(wh[senders] * a_src, -1) + jnp.sum(wh[receivers] * a_dst, -1)
        score = nn.leaky_relu(score, 0.2)  # (E, H)
        smax = jax.ops.segment_max(score, receivers, num_segments=n)
        ex = jnp.exp(score - smax[receivers])
        denom = jax.ops.segment_sum(ex, receivers, num_segments=n)
        alpha = ex / jnp.maximum(denom[receivers], 1e-12)
        msg = jax.ops.segment_sum(alpha[..., None] * wh[senders], receivers, num_segments=n)
        out = nn.Dense(self.width, dtype=self.dtype)(nn.elu(msg.reshape(n, -1)))
        return nn.LayerNorm()(h + out.astype(jnp.float32))


class SeamToGraph(nn.Module):
    """Observation (P, S) -> skeleton vertices (V, 3) in metres.

    Attributes:
        template: (V, 3) template coordinates (m). edges: (E, 2) int template edges.
        num_categories: seam categories. width, heads, transformer_layers,
        gat_layers: sizes. use_points, use_seams: ablation switches.
        dtype: compute dtype of the dense and attention layers (static). float32 by
        default; bfloat16 halves the activations' memory traffic on GPUs. The
        parameters, the LayerNorms, the GAT softmax, the normalisation and the
        output head stay float32, so one set of weights serves both.
    """

    template: jax.Array
    edges: jax.Array
    num_categories: int = 3
    width: int = 128
    heads: int = 4
    transformer_layers: int = 2
    gat_layers: int = 3
    use_points: bool = True
    use_seams: bool = True
    dtype: Any = jnp.float32

    @nn.compact
    def __call__(self, points, point_mask, segments, segment_category, segment_mask):
        """points (Np, 3), point_mask (Np,), segments (Ns, 2, 3), segment_category
        (Ns,) int, segment_mask (Ns,) -> (V, 3)."""
        check_shape("points", points, ("Np", 3))
        ns = check_shape("segments", segments, ("Ns", 2, 3))["Ns"]
        check_shape("segment_category", segment_category, (ns,))
        pm = point_mask & jnp.all(jnp.isfinite(points), -1) & self.use_points
        sm = segment_mask & jnp.all(jnp.isfinite(segments), (-1, -2)) & self.use_seams
        points = jnp.where(pm[:, None], points, 0.0)
        segments = jnp.where(sm[:, None, None], segments, 0.0)
        c, s = normalisation(points, pm, segments, sm)
        p = (points - c) / s
        sg = (segments - c) / s
        # The template enters in its own centred, scaled frame, and the prediction is
        # mapped back with the observation's centre and scale: moving or scaling the
        # observation moves or scales the skeleton with it (no absolute position has
        # to be learnt from centred inputs).
        t_world = jnp.asarray(self.template)
        t_c = jnp.mean(t_world, 0)
        t_s = jnp.sqrt(jnp.mean(jnp.sum((t_world - t_c) ** 2, -1)))
        tmpl = (t_world - t_c) / t_s
        w, dt = self.width, self.dtype

        glob = []
        if self.use_points:
            local = MLP((64, w, w), final_activation=True, dtype=dt)(p)
            glob.append(masked_max(MLP((w, 2 * w), dtype=dt)(local), pm).astype(jnp.float32))
        if self.use_seams:
            a, b = sg[:, 0], sg[:, 1]
            d = b - a
            length = jnp.linalg.norm(d, axis=-1, keepdims=True)
            u = d / jnp.maximum(length, 1e-6)
            geo = jnp.concatenate([a, b, 0.5 * (a + b), u, length], -1)
            emb = nn.Embed(self.num_categories, 16)(
                jnp.clip(segment_category, 0, self.num_categories - 1)
            )
            seam = MLP((w, w), final_activation=True, dtype=dt)(jnp.concatenate([geo, emb], -1))
            for _ in range(self.transformer_layers):
                seam = TransformerLayer(w, self.heads, dt)(seam, sm)
            glob.append(masked_max(nn.Dense(2 * w, dtype=dt)(seam), sm).astype(jnp.float32))
        g = jnp.concatenate(glob) if glob else jnp.zeros((2 * w,))
        nv = tmpl.shape[0]
        nodes = MLP((w, w), dtype=dt)(
            jnp.concatenate([tmpl, jnp.broadcast_to(g, (nv, g.shape[0]))], -1)
        ).astype(jnp.float32)
        if self.use_points:
            nodes = CrossAttention(w, self.heads, dt)(nodes, local, pm)
        if self.use_seams:
            nodes = CrossAttention(w, self.heads, dt)(nodes, seam, sm)
        e = jnp.asarray(self.edges)
        loops = jnp.arange(nv)
        senders = jnp.concatenate([e[:, 0], e[:, 1], loops])
        receivers = jnp.concatenate([e[:, 1], e[:, 0], loops])
        for _ in range(self.gat_layers):
            nodes = GATLayer(w, self.heads, dt)(nodes, senders, receivers)
        delta = MLP((w, 3))(nodes)
        return (tmpl + delta) * s + c


def skeleton_loss(
    x: jax.Array,
    x_gt: jax.Array,
    edges: jax.Array,
    lambda_vtx: jax.Array | float = 1.0,
    lambda_edge: jax.Array | float = 0.1,
) -> tuple[jax.Array, dict[str, jax.Array]]:
    """Eq. 12: lambda_vtx * mean squared vertex error + lambda_edge * mean absolute
    edge-length error. x, x_gt: (V, 3); edges (E, 2). Returns (loss, parts)."""
    l_vtx = jnp.mean(jnp.sum((x - x_gt) ** 2, -1))
    ln = jnp.linalg.norm(x[edges[:, 0]] - x[edges[:, 1]], axis=-1)
    lg = jnp.linalg.norm(x_gt[edges[:, 0]] - x_gt[edges[:, 1]], axis=-1)
    l_edge = jnp.mean(jnp.abs(ln - lg))
    return lambda_vtx * l_vtx + lambda_edge * l_edge, {"vtx": l_vtx, "edge": l_edge}
