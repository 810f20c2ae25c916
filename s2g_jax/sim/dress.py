"""Dressed initial states: the T-shirt wrapped round the platen and held at the hem.

The flat pattern is moved by an in-plane offset, wrapped onto the board with
`wrap_onto_platen` (front on top, back underneath, overhangs hanging), and two
grippers take the hem near its side corners. `settle` then lets it drape under
gravity with the grasps held.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import _struct as struct
from s2g_jax.geometry.kabsch import rot2
from s2g_jax.geometry.platen import Platen, wrap_onto_platen
from s2g_jax.sim.arms import min_jerk
from s2g_jax.sim.cloth import ClothModel, ClothParams, ClothState, Pins, cloth_step
from s2g_jax.sim.tshirt_mesh import TShirtMesh


@struct.dataclass
class Grasp:
    """Which vertices each gripper holds and where they sit relative to its tool point.

    Attributes:
        index: (2, K) int32, held vertices of the left (+y) and right gripper.
        offset: (2, K, 3) float, vertex position minus tool point at the grasp (m).
    """

    index: jax.Array
    offset: jax.Array

    def pins(self, tool: jax.Array, active: jax.Array | bool = True) -> Pins:
        """Pin targets for tool points (2, 3) (m)."""
        k = self.index.shape[1]
        target = tool[:, None, :] + self.offset
        act = jnp.broadcast_to(jnp.asarray(active), (2, k))
        return Pins(self.index.reshape(-1), target.reshape(-1, 3), act.reshape(-1))


def grasp_vertices(
    mesh: TShirtMesh, offset: float = 0.0, inset: float = 0.06, per_layer: int = 2
) -> np.ndarray:
    """(2, 2 * per_layer) hem vertex ids the two grippers hold (left gripper first).

    The symmetric grasp is ``inset`` metres in from each hem corner; ``offset`` shifts
    both grasps along the hem toward +y (the paper's 0, 2 and 4 cm conditions). Each
    gripper pinches the front and the back hem: the ``per_layer`` hem vertices of each
    layer nearest to its grasp point.
    """
    hem = next(s for s in mesh.seams if s.name == "hem").path
    half = mesh.size.half_chest / 2
    out = []
    for side in (1, -1):
        y = side * (half - inset) + offset
        if abs(y) > half:
            raise ValueError(f"grasp offset {offset} m puts a grasp past the hem corner")
        ids = []
        for lay in (0, 1):
            cand = hem[(mesh.layer[hem] == lay) | (mesh.layer[hem] == 2)]
            order = np.argsort(np.abs(mesh.flat[cand, 1] - y), kind="stable")
            ids.extend(cand[order[:per_layer]].tolist())
        out.append(ids)
    return np.asarray(out, np.int32)


def dressed_positions(
    mesh: TShirtMesh,
    platen: Platen,
    offset: jax.Array,
    layer_gap: jax.Array | float = 0.006,
) -> jax.Array:
    """(V, 3) the flat pattern moved by offset (tx, ty, theta) and wrapped on the board.

    The offset is an in-plane rigid motion of the pattern about the board centre.
    Shared seam vertices are placed with the front layer.
    """
    flat = jnp.asarray(mesh.flat, jnp.float32)
    offset = jnp.asarray(offset, jnp.float32)
    moved = flat @ rot2(offset[2]).T + offset[:2]
    on_back = jnp.asarray(mesh.layer == 1)
    x = wrap_onto_platen(moved, on_back, platen, layer_gap)
    # Lift the front off the top and the back off the underside by the cloth margin.
    return x + jnp.where(on_back, -0.004, 0.004)[:, None] * jnp.array([0.0, 0.0, 1.0])


def dress(
    model: ClothModel,
    params: ClothParams,
    mesh: TShirtMesh,
    grasp_ids: np.ndarray | jax.Array,
    offset: jax.Array,
    pull: jax.Array | float = 0.02,
    free_steps: int = 120,
    held_steps: int = 120,
    dt: jax.Array | float = 1 / 240,
    num_substeps: int = 8,
) -> tuple[ClothState, Grasp, jax.Array]:
    """A dressed, settled shirt: cloth state, grasp and tool points (2, 3).

    The wrapped pattern first drapes freely for ``free_steps`` (the wrap is not
    isometric at the board's corners). The grippers then close on the hem vertices
    where they hang and, over the first two thirds of ``held_steps``, carry them out
    to where the hem would lie if the moved pattern were laid flat past the board's
    hem end (-x), at the board's mid-plane, plus ``pull`` metres further out (negative
    gives slack); the shirt settles for the rest. Held taut like this, the front
    panel runs level from the board's end to the grippers, so moving the grippers
    drags the shirt over the board; a hem left hanging below the board only swings.
    Step counts are static; offset (3,) and pull are traced.
    """
    offset = jnp.asarray(offset, jnp.float32)
    x = dressed_positions(mesh, params.platen, offset)
    ids = jnp.asarray(grasp_ids)
    state = ClothState(x=x, v=jnp.zeros_like(x))
    free = Pins(ids.reshape(-1), x[ids].reshape(-1, 3), jnp.zeros(ids.size, bool))
    state = settle(model, params, state, free, free_steps, dt, num_substeps)
    held = state.x[ids]  # (2, K, 3)
    centre = jnp.mean(held, axis=1)
    grasp = Grasp(index=ids, offset=held - centre[:, None])
    flat = jnp.asarray(mesh.flat, jnp.float32)[ids] @ rot2(offset[2]).T + offset[:2]
    laid = jnp.mean(flat, axis=1)  # (2, 2)
    mid = -0.5 * jnp.asarray(params.platen.thickness)
    tool = jnp.concatenate(
        [laid - jnp.asarray(pull) * jnp.array([1.0, 0.0]), jnp.full((2, 1), mid)], axis=1
    )
    carry = max(1, (2 * held_steps) // 3)

    def body(s, k):
        a = min_jerk(jnp.minimum(k + 1, carry).astype(jnp.float32), float(carry))
        pins = grasp.pins(centre + a * (tool - centre))
        return cloth_step(model, params, s, pins, dt, num_substeps), None

    state, _ = jax.lax.scan(body, state, jnp.arange(held_steps))
    return state, grasp, tool


def settle(
    model: ClothModel,
    params: ClothParams,
    state: ClothState,
    pins: Pins,
    num_steps: int,
    dt: jax.Array | float = 1 / 240,
    num_substeps: int = 8,
) -> ClothState:
    """Let the cloth drape for num_steps steps with the pins held (static count)."""

    def body(s, _):
        return cloth_step(model, params, s, pins, dt, num_substeps), None

    state, _ = jax.lax.scan(body, state, None, length=num_steps)
    return state


@jax.jit  # one program (op by op, its nine small operations would compile one each)
def random_offset(key: jax.Array, max_shift: float = 0.05, max_angle: float = 0.175) -> jax.Array:
    """(3,) a random in-plane offset: shift uniform in a disc of max_shift (m), angle
    uniform in [-max_angle, max_angle] (rad)."""
    k1, k2, k3 = jax.random.split(key, 3)
    r = max_shift * jnp.sqrt(jax.random.uniform(k1))
    phi = jax.random.uniform(k2, minval=-jnp.pi, maxval=jnp.pi)
    th = jax.random.uniform(k3, minval=-max_angle, maxval=max_angle)
    return jnp.stack([r * jnp.cos(phi), r * jnp.sin(phi), th])
