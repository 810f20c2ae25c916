"""The project's pytree dataclass: array fields are leaves, static fields are structure."""

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax import _struct as struct


@struct.dataclass
class _Pose:
    xy: jax.Array
    gain: jax.Array = struct.field(default_factory=lambda: jnp.ones(()))
    name: str = struct.field(pytree_node=False, default="left")


def test_leaves_static_fields_replace_and_frozen():
    p = _Pose(jnp.arange(2.0))
    leaves, treedef = jax.tree_util.tree_flatten(p)
    assert len(leaves) == 2  # xy and gain; the name is in the structure
    assert jax.tree_util.tree_unflatten(treedef, leaves).name == "left"
    assert jax.tree_util.tree_structure(p.replace(name="right")) != treedef
    q = p.replace(xy=jnp.ones(2))
    np.testing.assert_array_equal(q.xy, 1.0)
    np.testing.assert_array_equal(p.xy, [0.0, 1.0])  # the original is untouched
    with pytest.raises(dataclasses.FrozenInstanceError):
        p.xy = jnp.zeros(2)


def test_jit_and_vmap_see_leaves_and_keep_static_fields():
    def f(p: _Pose) -> _Pose:
        return p.replace(xy=p.xy * p.gain + (1.0 if p.name == "left" else -1.0))

    p = _Pose(jnp.arange(2.0), jnp.asarray(3.0))
    np.testing.assert_allclose(jax.jit(f)(p).xy, f(p).xy)
    batch = _Pose(jnp.arange(6.0).reshape(3, 2), jnp.arange(3.0), "right")
    out = jax.vmap(f)(batch)
    assert out.name == "right"
    np.testing.assert_allclose(out.xy, batch.xy * batch.gain[:, None] - 1.0)
