"""Training batches: synthesised on the fly from stored garment states, or drawn from
observations stored with them (``s2g generate --store-observations true``).

`observation_batch_fn(dataset, split, batch_size, ...)` returns a pure ``key -> batch``
function (the form `s2g_jax.train.train` takes): it draws states of the split,
renders them with the fast observation path under fresh domain randomization, and
returns P, S, masks and the ground-truth skeleton ``x_gt``. All states of the split
sit on the device, padded to one vertex count, with each garment's renderer geometry
padded to common sizes, so one compiled function serves every garment.

The arms are not in the stored states; the grippers are rendered as capsules at the
tool points (from 15 cm behind each tool point to it), and the rest of the arms is
left to the random occluders.
"""

from __future__ import annotations

from collections.abc import Callable

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.sim.cameras import make_rig
from s2g_jax.sim.dataset import OBSERVATION_KEYS, Dataset, GenerateConfig, generate
from s2g_jax.sim.observation import Randomization, fast_observation
from s2g_jax.sim.render import GarmentGeometry, cell_solids, garment_geometry, gripper_solids
from s2g_jax.sim.tshirt_mesh import tshirt_mesh


def _parse_garment(name: str) -> tuple[str, bool]:
    size, sleeves = name.split("-")
    return size, sleeves == "long"


def _matching(groups: dict, split: str, num_vertices: int | None) -> dict:
    """The garment groups whose skeleton has ``num_vertices`` vertices (all for None)."""
    if num_vertices is None:
        return groups
    kept = {g: a for g, a in groups.items() if a["skeleton"].shape[1] == num_vertices}
    if not kept:
        raise ValueError(f"split {split!r} has no garment with a {num_vertices}-vertex skeleton")
    return kept


def stack_split(
    ds: Dataset, split: str, num_vertices: int | None = None
) -> tuple[dict[str, np.ndarray], GarmentGeometry, list[str]]:
    """All states of a split, padded: arrays with a leading sample axis plus
    ``garment`` (N,) int; the renderer geometry of each garment stacked on a leading
    axis; and the garment names. With ``num_vertices``, only garments whose skeleton
    has that many vertices are kept (long sleeves add sleeve vertices, so a network
    with a short-sleeve template cannot take them); ValueError if none is left."""
    groups = ds.load_split(split)
    groups = _matching(groups, split, num_vertices)
    names = sorted(groups)
    spacing = ds.config["spacing"]
    meshes = [tshirt_mesh(*_parse_garment(g), spacing=spacing) for g in names]
    plain = [garment_geometry(m) for m in meshes]
    nf = max(g.faces.shape[0] for g in plain)
    nq = max(g.seam_a.shape[0] for g in plain)
    ng = max(g.piece_first.shape[0] for g in plain)
    geos = [garment_geometry(m, num_faces=nf, num_samples=nq, num_pieces=ng) for m in meshes]
    geometry = jax.tree_util.tree_map(lambda *a: jnp.stack(a), *geos)
    v_max = max(m.num_vertices for m in meshes)
    out: dict[str, list] = {"x": [], "skeleton": [], "tools": [], "garment": []}
    for gi, g in enumerate(names):
        a = groups[g]
        n, v = a["x"].shape[:2]
        out["x"].append(np.pad(a["x"], ((0, 0), (0, v_max - v), (0, 0))))
        out["skeleton"].append(a["skeleton"])
        out["tools"].append(a["tools"])
        out["garment"].append(np.full(n, gi, np.int32))
    return {k: np.concatenate(v) for k, v in out.items()}, geometry, names


def observation_batch_fn(
    ds: Dataset,
    split: str,
    batch_size: int,
    rand: Randomization = Randomization(),
    num_points: int = 2048,
    num_segments: int = 64,
    num_categories: int = 3,
    scale: float = 0.5,
    tile: int = 16,
    num_vertices: int | None = None,
) -> Callable[[jax.Array], dict]:
    """A pure, jitted ``key -> batch`` source of freshly observed stored states.

    Batch keys: points (B, Np, 3), point_mask, segments (B, Ns, 2, 3),
    segment_category, segment_mask, x_gt (B, Vs, 3). ``num_vertices`` keeps only the
    garments whose skeleton has that size (see `stack_split`).

    Example:
        >>> batch_fn = observation_batch_fn(Dataset("data/sim"), "train", 64)
        >>> batch = batch_fn(jax.random.PRNGKey(0))
    """
    arrays, geometry, _ = stack_split(ds, split, num_vertices)
    data = {k: jnp.asarray(v) for k, v in arrays.items()}
    n = int(arrays["x"].shape[0])
    rig = make_rig(scale=scale)
    base = cell_solids()

    def one(key, x, tools, geo):
        return fast_observation(
            key, rig, x, geo, gripper_solids(base, tools), rand, num_points, num_segments,
            num_categories, tile=tile,
        )  # fmt: skip

    @jax.jit
    def batch_fn(key):
        ki, ko = jax.random.split(key)
        idx = jax.random.randint(ki, (batch_size,), 0, n)
        geo = jax.tree_util.tree_map(lambda a: a[data["garment"][idx]], geometry)
        keys = jax.random.split(ko, batch_size)
        obs = jax.vmap(one)(keys, data["x"][idx], data["tools"][idx], geo)
        out = {
            k: obs[k]
            for k in ("points", "point_mask", "segments", "segment_category", "segment_mask")
        }
        out["x_gt"] = data["skeleton"][idx]
        return out

    return batch_fn


def stored_batch_fn(
    ds: Dataset, split: str, batch_size: int, num_vertices: int | None = None
) -> Callable[[jax.Array], dict]:
    """A jitted ``key -> batch`` source drawing observations stored in the data set
    (same keys as `observation_batch_fn`, same ``num_vertices`` filter). ValueError if
    the set has none stored."""
    if not ds.config.get("store_observations"):
        raise ValueError(
            f"{ds.root}: no stored observations (generated without --store-observations true); "
            "use observation_batch_fn to synthesise them"
        )
    groups = ds.load_split(split)
    groups = _matching(groups, split, num_vertices)
    data = {
        k: jax.device_put(np.concatenate([g[k] for g in groups.values()]))
        for k in (*OBSERVATION_KEYS, "skeleton")
    }
    n = int(data["skeleton"].shape[0])

    @jax.jit
    def batch_fn(key):
        idx = jax.random.randint(key, (batch_size,), 0, n)
        out = {k: data[k][idx] for k in OBSERVATION_KEYS}
        out["x_gt"] = data["skeleton"][idx]
        return out

    return batch_fn


def simulated_observations(
    n: int, seed: int = 0, progress: bool = False, num_segments: int = 64
) -> dict:
    """``n`` freshly simulated states, each observed once by the fast path (2048
    points, ``num_segments`` segments), as one batch with the keys of `stored_batch_fn` (in state
    order). They are one shard of the train split, so one garment: its first, the S
    short-sleeve shirt. Written to a temporary directory and read back (the
    `s2g generate` path); for benchmarks that need realistic inputs.

    Example:
        >>> obs = simulated_observations(4)
        >>> obs["points"].shape
        (4, 2048, 3)
    """
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        cfg = GenerateConfig(counts={"train": n}, shard_size=n, seed=seed,
                             store_observations=True, stored_segments=num_segments)  # fmt: skip
        generate(cfg, d, progress=progress)
        groups = Dataset(d).load_split("train")
    out = {k: jax.device_put(np.concatenate([g[k] for g in groups.values()]))
           for k in (*OBSERVATION_KEYS, "skeleton")}  # fmt: skip
    out["x_gt"] = out.pop("skeleton")
    return out
