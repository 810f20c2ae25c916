"""Data sets of simulated garment states: sharded, checksummed, resumable, and a reader.

`generate(cfg)` writes ``<out>/manifest.json`` and shards ``<split>-<index>.npz``. A
shard holds one garment (size, sleeves, grasp offset) and ``shard_size`` dressed
states: mesh positions, the ground-truth skeleton, the printed feature points, the
tool points and the random offset and pull that made them. Shard i is drawn from
``fold_in(PRNGKey(seed), i)`` only, so a rerun (or a resumed run) writes the same
bytes. Every shard is written to a temporary file and renamed into place, and the
manifest (with each shard's SHA-256) is rewritten the same way after every shard,
so killing the job loses at most the shard in flight.

Splits: train / val / test draw from the same garments; ``unseen`` holds garments
kept out of the other splits (a larger size and long sleeves in another size) for
the generalisation check.
"""

from __future__ import annotations

import dataclasses
import hashlib
import io
import json
import os
from collections.abc import Callable, Iterator

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax._io import NpzError, read_npz, write_atomic
from s2g_jax.sim.cloth import ClothParams, build_cloth, check_distance_passes, cloth_step
from s2g_jax.sim.dress import dress, grasp_vertices, random_offset
from s2g_jax.sim.tshirt_mesh import TShirtMesh, tshirt_mesh

FORMAT_VERSION = 1

#: Garments (size, long sleeves) per split.
SPLIT_GARMENTS: dict[str, tuple[tuple[str, bool], ...]] = {
    "train": (("S", False), ("M", False), ("L", False), ("M", True)),
    "val": (("S", False), ("M", False), ("L", False), ("M", True)),
    "test": (("S", False), ("M", False), ("L", False), ("M", True)),
    "unseen": (("XL", False), ("L", True)),
}
GRASP_OFFSETS = (0.0, 0.02, 0.04)
OBSERVATION_KEYS = ("points", "point_mask", "segments", "segment_category", "segment_mask")


class CorruptShardError(RuntimeError):
    """A shard is missing, truncated, or does not match its checksum."""


@dataclasses.dataclass(frozen=True)
class GenerateConfig:
    """What `generate` writes (all static; part of the manifest).

    Attributes:
        counts: samples per split, e.g. {"train": 99000, "test": 11000}.
        shard_size: samples per shard.
        seed: base seed.
        spacing: cloth mesh spacing (m).
        free_steps, held_steps: draping steps before and after the grasp (1/240 s).
        move_steps: steps of the random arm move after dressing (0 for none).
        max_move: largest random tool move in x and y (m).
        num_substeps: XPBD substeps per step.
        distance_passes: the cloth's Gauss-Seidel passes per substep
            (`ClothModel.distance_passes`; data sets written before the field have 1).
        max_shift, max_angle: random placement offset (m, rad).
        min_pull, max_pull: how far the grippers pull past the hem (m; < 0 is slack).
        store_observations: also store one observation per state (fast path, default
            randomization, 2048 points, ``stored_segments`` segments), for
            `stored_batch_fn`.
        stored_segments: the seam-segment budget of the stored observations. 128 keeps
            about 96 % of the segments the four views give (64, the design's value, kept
            55 %); data sets written before the field have 64.
        sleeves: "both" (every garment of a split's `SPLIT_GARMENTS`), or "short" or
            "long" to simulate only those garments (a long-sleeve model's data set
            then takes a quarter of the time).
    """

    counts: dict[str, int] = dataclasses.field(default_factory=lambda: {"train": 1000, "test": 200})
    shard_size: int = 250
    seed: int = 0
    spacing: float = 0.03
    free_steps: int = 120
    held_steps: int = 120
    move_steps: int = 60
    max_move: float = 0.03
    num_substeps: int = 8
    distance_passes: int = 1
    max_shift: float = 0.05
    max_angle: float = 0.175
    min_pull: float = -0.01
    max_pull: float = 0.03
    store_observations: bool = False
    sleeves: str = "both"
    stored_segments: int = 128

    def __post_init__(self) -> None:
        for split, n in self.counts.items():
            if split not in SPLIT_GARMENTS:
                raise ValueError(f"unknown split {split!r}; choose from {sorted(SPLIT_GARMENTS)}")
            if n < 0:
                raise ValueError(f"split {split!r}: count must be >= 0, got {n}")
        if self.shard_size < 1:
            raise ValueError(f"shard_size must be >= 1, got {self.shard_size}")
        if not self.min_pull <= self.max_pull:
            raise ValueError("need min_pull <= max_pull")
        if self.stored_segments < 1:
            raise ValueError(f"stored_segments must be >= 1, got {self.stored_segments}")
        check_distance_passes(self.distance_passes)
        if self.sleeves not in ("both", "short", "long"):
            raise ValueError(f"sleeves must be both, short or long, got {self.sleeves!r}")

    def to_json(self) -> dict:
        return dataclasses.asdict(self)

    def garments(self, split: str) -> tuple[tuple[str, bool], ...]:
        """(size, long_sleeve) of the garments this config simulates for ``split``."""
        keep = {"both": (False, True), "short": (False,), "long": (True,)}[self.sleeves]
        return tuple(g for g in SPLIT_GARMENTS[split] if g[1] in keep)


@dataclasses.dataclass(frozen=True)
class ShardPlan:
    """One shard to write: global index, split, garment and grasp offset, count."""

    index: int
    split: str
    size: str
    long_sleeve: bool
    grasp_offset: float
    count: int

    @property
    def file(self) -> str:
        return f"{self.split}-{self.index:05d}.npz"

    @property
    def garment(self) -> str:
        return f"{self.size}-{'long' if self.long_sleeve else 'short'}"


def plan_shards(cfg: GenerateConfig) -> list[ShardPlan]:
    """The shards of a data set, in writing order (garments and grasp offsets take
    turns within each split)."""
    plans, index = [], 0
    for split in SPLIT_GARMENTS:
        n = cfg.counts.get(split, 0)
        garments = cfg.garments(split)
        for k, start in enumerate(range(0, n, cfg.shard_size)):
            size, long_sleeve = garments[k % len(garments)]
            offset = GRASP_OFFSETS[(k // len(garments)) % len(GRASP_OFFSETS)]
            count = min(cfg.shard_size, n - start)
            plans.append(ShardPlan(index, split, size, long_sleeve, offset, count))
            index += 1
    return plans


def garments_by_split(cfg: GenerateConfig) -> dict[str, set[str]]:
    """The garments (``"M-long"``, ...) each split of a data set will hold. Shards take
    turns through a split's garments, so a split of fewer shards than garments lacks
    some; check this before generating.

    Example:
        >>> sorted(garments_by_split(GenerateConfig(counts={"test": 1000}, shard_size=500))["test"])
        ['M-short', 'S-short']
    """
    out: dict[str, set[str]] = {}
    for p in plan_shards(cfg):
        out.setdefault(p.split, set()).add(p.garment)
    return out


def _simulate(cfg: GenerateConfig, mesh: TShirtMesh, grasp_offset: float):
    """A ``keys (n,) -> dict of states`` function for one garment and grasp offset."""
    sim = _simulator(cfg, mesh)
    ids = jnp.asarray(grasp_vertices(mesh, grasp_offset))
    return lambda keys: sim(keys, ids)


def _simulator(cfg: GenerateConfig, mesh: TShirtMesh):
    """A jitted, vmapped ``(keys (n,), grasp ids (2, K)) -> dict of states`` for one
    garment. The grasp vertex ids are traced, so one compile serves every grasp
    offset (on a GPU each compile takes tens of seconds)."""
    params = ClothParams()
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    model = model.replace(distance_passes=cfg.distance_passes)
    from s2g_jax.sim.cameras import make_rig
    from s2g_jax.sim.observation import Randomization, fast_observation
    from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids

    geo, rig, base = garment_geometry(mesh), make_rig(scale=0.5), cell_solids()
    skel = jnp.asarray(mesh.skeleton_ids)
    ff = jnp.asarray(mesh.faces[mesh.feature_faces])
    fb = jnp.asarray(mesh.feature_bary, jnp.float32)

    def one(key, ids):
        ko, kp, km = jax.random.split(key, 3)
        offset = random_offset(ko, cfg.max_shift, cfg.max_angle)
        pull = jax.random.uniform(kp, minval=cfg.min_pull, maxval=cfg.max_pull)
        state, grasp, tool = dress(
            model, params, mesh, ids, offset, pull, cfg.free_steps, cfg.held_steps,
            num_substeps=cfg.num_substeps,
        )  # fmt: skip
        if cfg.move_steps:
            move = jax.random.uniform(km, (2, 3), minval=-cfg.max_move, maxval=cfg.max_move)
            tool = tool + move * jnp.array([1.0, 1.0, 0.0])
            pins = grasp.pins(tool)
            state = jax.lax.fori_loop(
                0,
                cfg.move_steps,
                lambda _, s: cloth_step(model, params, s, pins, 1 / 240, cfg.num_substeps),
                state,
            )
        x = state.x
        out = {
            "x": x,
            "skeleton": x[skel],
            "features": jnp.einsum("fk,fkd->fd", fb, x[ff]),
            "tools": tool,
            "offset": offset,
            "pull": pull,
        }
        if cfg.store_observations:
            obs = fast_observation(
                jax.random.fold_in(key, 1), rig, x, geo, gripper_solids(base, tool),
                Randomization(), 2048, cfg.stored_segments, 3,
            )  # fmt: skip
            out.update({k: obs[k] for k in OBSERVATION_KEYS})
        return out

    return jax.jit(jax.vmap(one, in_axes=(0, None)))


#: `_garment_simulator`'s (mesh, simulator) per (simulation settings, size, sleeves)
_SIMULATORS: dict[tuple, tuple[TShirtMesh, Callable]] = {}
#: GenerateConfig fields that do not change what one sample is
_NOT_SIMULATION = ("counts", "shard_size", "seed", "sleeves")


def _garment_simulator(cfg: GenerateConfig, size: str, long_sleeve: bool):
    """(mesh, `_simulator`) of one garment, kept for the process, so that a resumed
    or repeated `generate` with the same simulation settings traces its program once
    (about 3 s each time on 2 CPU cores)."""
    settings = tuple(
        getattr(cfg, f.name) for f in dataclasses.fields(cfg) if f.name not in _NOT_SIMULATION
    )
    key = (settings, size, long_sleeve)
    if key not in _SIMULATORS:
        if len(_SIMULATORS) >= 8:
            _SIMULATORS.clear()
        mesh = tshirt_mesh(size, long_sleeve, spacing=cfg.spacing)
        _SIMULATORS[key] = (mesh, _simulator(cfg, mesh))
    return _SIMULATORS[key]


def _sha256(path: str) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _write_manifest(root: str, manifest: dict) -> None:
    write_atomic(os.path.join(root, "manifest.json"), json.dumps(manifest, indent=1).encode())


def generate(
    cfg: GenerateConfig,
    out: str,
    progress: bool = True,
    stop_after: int | None = None,
) -> dict:
    """Write (or finish writing) a data set to directory ``out``; returns the manifest.

    Shards already listed in ``out/manifest.json`` with a matching checksum are kept;
    a listed shard that is missing or corrupt is written again. A manifest made with
    a different config is refused (ValueError), so two data sets never mix.
    ``stop_after`` writes at most that many new shards (for tests of resuming).
    """
    os.makedirs(out, exist_ok=True)
    path = os.path.join(out, "manifest.json")
    manifest = {"version": FORMAT_VERSION, "config": cfg.to_json(), "shards": []}
    if os.path.exists(path):
        old = _read_manifest(out)
        if _comparable(old["config"]) != _comparable(cfg.to_json()):
            raise ValueError(
                f"{path} was written with a different config; use another directory. "
                f"Existing: {old['config']}"
            )
        manifest["shards"] = [
            s for s in old["shards"]
            if os.path.exists(os.path.join(out, s["file"]))
            and _sha256(os.path.join(out, s["file"])) == s["sha256"]
        ]  # fmt: skip
    done = {s["index"] for s in manifest["shards"]}
    todo = [p for p in plan_shards(cfg) if p.index not in done]
    if stop_after is not None:
        todo = todo[:stop_after]
    bar = None
    if progress and todo:
        from tqdm.auto import tqdm

        bar = tqdm(total=sum(p.count for p in todo), unit="sample", desc="generate")
    for plan in todo:
        mesh, sim = _garment_simulator(cfg, plan.size, plan.long_sleeve)
        ids = jnp.asarray(grasp_vertices(mesh, plan.grasp_offset))
        keys = jax.random.split(
            jax.random.fold_in(jax.random.PRNGKey(cfg.seed), plan.index), plan.count
        )
        arrays = {k: np.asarray(v) for k, v in sim(keys, ids).items()}
        meta = dataclasses.asdict(plan) | {"spacing": cfg.spacing, "seed": cfg.seed}
        buf = io.BytesIO()
        np.savez(buf, meta=np.frombuffer(json.dumps(meta).encode(), np.uint8), **arrays)
        file = os.path.join(out, plan.file)
        write_atomic(file, buf.getvalue())
        entry = dataclasses.asdict(plan) | {
            "file": plan.file,
            "garment": plan.garment,
            "sha256": _sha256(file),
            "bytes": os.path.getsize(file),
        }
        manifest["shards"] = sorted([*manifest["shards"], entry], key=lambda s: s["index"])
        _write_manifest(out, manifest)
        if bar is not None:
            bar.update(plan.count)
    if bar is not None:
        bar.close()
    return manifest


# Fields added after the first data sets were written, with the value those sets have.
_FIELDS_OF_OLDER_MANIFESTS = {"sleeves": "both", "stored_segments": 64, "distance_passes": 1}


def _comparable(config: dict) -> dict:
    """A manifest config without the fields that do not change what was written: the
    segment budget of a set that stores no observations."""
    if config.get("store_observations"):
        return config
    return {k: v for k, v in config.items() if k != "stored_segments"}


def _read_manifest(root: str) -> dict:
    path = os.path.join(root, "manifest.json")
    try:
        with open(path) as f:
            manifest = json.load(f)
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no data set here (run `s2g generate` first)") from None
    except json.JSONDecodeError as e:
        raise CorruptShardError(f"{path}: manifest is not valid JSON ({e})") from None
    if manifest.get("version") != FORMAT_VERSION or "shards" not in manifest:
        raise CorruptShardError(
            f"{path}: unknown manifest format (version {manifest.get('version')})"
        )
    manifest["config"] = _FIELDS_OF_OLDER_MANIFESTS | manifest.get("config", {})
    return manifest


class Dataset:
    """Read access to a generated data set (checks every shard's checksum on load).

    Example:
        >>> ds = Dataset("data/sim")
        >>> states = ds.load_split("train")   # dict of stacked arrays + garment ids
    """

    def __init__(self, root: str) -> None:
        self.root = root
        self.manifest = _read_manifest(root)
        self.config = self.manifest["config"]

    def shards(self, split: str) -> list[dict]:
        out = [s for s in self.manifest["shards"] if s["split"] == split]
        if not out:
            have = sorted({s["split"] for s in self.manifest["shards"]})
            raise ValueError(f"{self.root}: no shards for split {split!r} (have {have})")
        return out

    def load_shard(self, shard: dict) -> dict[str, np.ndarray]:
        """Arrays of one shard; CorruptShardError (naming the file) if it is missing,
        truncated or does not match the manifest's checksum."""
        path = os.path.join(self.root, shard["file"])
        try:
            with open(path, "rb") as f:  # read once: checked, then parsed from memory
                data = f.read()
        except FileNotFoundError:
            raise CorruptShardError(f"{path}: shard listed in the manifest is missing") from None
        digest = hashlib.sha256(data).hexdigest()
        if digest != shard["sha256"]:
            raise CorruptShardError(
                f"{path}: checksum mismatch (file {digest[:12]}..., manifest "
                f"{shard['sha256'][:12]}...); the shard is corrupt or truncated: delete it and "
                "rerun `s2g generate` with the same arguments to write it again"
            )
        try:
            return {k: v for k, v in read_npz(path, data).items() if k != "meta"}
        except NpzError as e:  # a valid checksum of a bad file: report, don't guess
            raise CorruptShardError(f"{path}: cannot be read ({e.reason})") from e

    def verify(self) -> list[str]:
        """Problems found in the whole data set (empty when all shards are sound)."""
        problems = []
        for s in self.manifest["shards"]:
            try:
                self.load_shard(s)
            except CorruptShardError as e:
                problems.append(str(e))
        return problems

    def load_split(self, split: str) -> dict[str, list[np.ndarray] | list[tuple]]:
        """All states of a split grouped by garment: {garment: dict of stacked arrays}."""
        groups: dict[str, list[dict]] = {}
        for s in self.shards(split):
            groups.setdefault(s["garment"], []).append(self.load_shard(s))
        return {
            g: {k: np.concatenate([p[k] for p in parts]) for k in parts[0]}
            for g, parts in groups.items()
        }

    def iter_samples(self, split: str) -> Iterator[tuple[dict, dict[str, np.ndarray]]]:
        """(shard entry, arrays) for each shard of a split, in order."""
        for s in self.shards(split):
            yield s, self.load_shard(s)
