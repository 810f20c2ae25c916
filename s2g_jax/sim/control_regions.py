"""The servo's control regions for each alignment method and region set.

``paper``: the skeleton's own regions (neckline + shoulders, sides, hem); ``board``:
`BOARD_REGIONS`, the vertices on the board's top and the taut hem; ``print``: one
region of the 4 printed marks, which `closed_loop.servo_trial` appends after the
skeleton's vertices. The global and open-loop methods merge a set into one rigid
region; coarse to fine puts that merged region first.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.skeleton import BOARD_REGIONS, Skeleton, tshirt_skeleton, with_regions

if TYPE_CHECKING:
    from s2g_jax.sim.closed_loop import AlignmentSetup


def global_skeleton(skeleton: Skeleton) -> Skeleton:
    """The skeleton with its control regions merged into one rigid region (the
    single global PBVS baseline)."""
    ids = np.unique(np.concatenate([skeleton.region(n) for n in skeleton.region_names]))
    return skeleton.replace(
        region_vertices=jnp.asarray(ids[None], jnp.int32),
        region_mask=jnp.ones((1, ids.size), bool),
        region_names=("global",),
    )


def with_global_region(skeleton: Skeleton) -> Skeleton:
    """The skeleton with one more control region, ``global`` (every region's
    vertices), in front of its own."""
    g = global_skeleton(skeleton)
    m = max(g.region_vertices.shape[1], skeleton.region_vertices.shape[1])

    def pad(a):
        return jnp.pad(a, ((0, 0), (0, m - a.shape[1])))

    return skeleton.replace(
        region_vertices=jnp.concatenate([pad(g.region_vertices), pad(skeleton.region_vertices)]),
        region_mask=jnp.concatenate([pad(g.region_mask), pad(skeleton.region_mask)]),
        region_names=("global", *skeleton.region_names),
    )


def print_skeleton(skeleton: Skeleton) -> Skeleton:
    """The skeleton with one control region, ``print``: the 4 printed marks, which
    `closed_loop.servo_trial` (``print_marks=True``) appends as vertices Vs..Vs+3; every
    method servos this one region."""
    v = skeleton.num_vertices
    return skeleton.replace(
        region_vertices=jnp.arange(v, v + 4, dtype=jnp.int32)[None],
        region_mask=jnp.ones((1, 4), bool),
        region_names=("print",),
    )


def bound_vertices(setup: AlignmentSetup) -> tuple[jax.Array, jax.Array]:
    """Skeleton vertex ids (M,) and mask (M,) over which `skeleton_bound_xy` fits:
    every vertex of the servo's regions (the board regions' for ``print``)."""
    regions = "board" if setup.regions == "print" else setup.regions
    every = global_skeleton(servo_skeleton(dataclasses.replace(setup, regions=regions)))
    # taken on the host: indexing the jax arrays would compile a program each
    return (jnp.asarray(np.asarray(every.region_vertices)[0]),
            jnp.asarray(np.asarray(every.region_mask)[0]))  # fmt: skip


def servo_skeleton(setup: AlignmentSetup) -> Skeleton:
    """The skeleton whose control regions the servo of ``setup`` corrects (one merged
    region for the global and open-loop methods)."""
    size, _, sleeves = setup.garment.partition("-")
    skeleton = tshirt_skeleton(size, sleeves == "long")
    if setup.regions == "print":
        return print_skeleton(skeleton)
    if setup.regions == "board":
        skeleton = with_regions(skeleton, BOARD_REGIONS)
    if setup.method == "hierarchical":
        return skeleton
    if setup.method == "coarse_to_fine":
        return with_global_region(skeleton)
    return global_skeleton(skeleton)
