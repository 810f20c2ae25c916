"""Taught states kept in files, so that every program, device and session servos
toward the same goal.

The goal of a closed-loop trial is the taught state (`closed_loop.dress_taught`): a
dressing of the shirt near offset 0. The drape has no single resting pose, and which
one a dressing finds depends on rounding, so a CPU run, a GPU run and a run with
another batch size can each teach a different goal, millimetres to centimetres apart
(docs/paper_results.md, "Servoing on the print itself"). A real cell teaches its
pose once and keeps it; `closed_loop.taught_state` does the same when a file for the
setup exists here (``s2g_jax/assets/taught/``, or the folder named by the
``S2G_TAUGHT_DIR`` environment variable; ``S2G_TAUGHT_DIR=`` with no folder turns
the files off). `experiments/teach.py` writes them.

A file holds the flattened `SceneState` leaves, the offset the state was dressed at,
the setup fields that decide the dressing (its key) and a SHA-256 over the leaves.
It is written atomically. One that does not match its setup, or is corrupt, is
refused with `TaughtFileError`.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import zipfile
from pathlib import Path
from typing import Any

import jax
import numpy as np

from s2g_jax._io import write_atomic

FORMAT = 1
#: `AlignmentSetup` fields that decide how the taught shirt is dressed.
KEY_FIELDS = ("garment", "spacing", "num_substeps", "free_steps", "held_steps", "pull", "friction")
#: later dressing fields and their defaults (part of the key only when not the default)
OPTIONAL_KEY_FIELDS = {"side_friction": 1.0, "distance_passes": 1, "shear_compliance": None}
DEFAULT_DIR = Path(__file__).resolve().parent.parent / "assets" / "taught"


class TaughtFileError(ValueError):
    """A taught-state file that is corrupt or does not belong to its setup."""


def taught_dir() -> Path | None:
    """The folder of taught-state files: ``$S2G_TAUGHT_DIR`` if set (None if set
    empty: no files), else the package's ``assets/taught``."""
    env = os.environ.get("S2G_TAUGHT_DIR")
    if env is None:
        return DEFAULT_DIR
    return Path(env) if env else None


def taught_key(setup: Any, num_dressings: int, radius: float) -> dict:
    """The JSON-able description of a taught dressing: ``setup``'s dressing fields
    (`KEY_FIELDS`) and `dress_taught`'s ``num_dressings`` and ``radius``."""
    key = {f: getattr(setup, f) for f in KEY_FIELDS}
    # fields added later enter the key only when set, so that older files keep theirs
    for f, default in OPTIONAL_KEY_FIELDS.items():
        if getattr(setup, f, default) != default:
            key[f] = getattr(setup, f)
    return {"format": FORMAT, **key, "num_dressings": num_dressings, "radius": radius}


def taught_path(directory: Path, key: dict) -> Path:
    """``directory/<garment>-<12 hex digits of the key's hash>.npz``."""
    digest = hashlib.sha256(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return Path(directory) / f"{key['garment']}-{digest}.npz"


def _leaf_digest(leaves: list[np.ndarray]) -> str:
    h = hashlib.sha256()
    for a in leaves:
        h.update(f"{a.dtype.str}{a.shape}".encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def save_taught(path: Path, key: dict, state: Any, offset: Any) -> Path:
    """Write ``state`` (a pytree) dressed at ``offset`` (3,) for ``key`` to ``path``
    atomically (a temporary file, then a rename): a killed write leaves no file."""
    leaves = [np.asarray(a) for a in jax.tree.leaves(state)]
    arrays = {f"leaf_{i:03d}": a for i, a in enumerate(leaves)}
    header = {"key": key, "num_leaves": len(leaves), "sha256": _leaf_digest(leaves)}
    buf = io.BytesIO()
    np.savez_compressed(buf, header=json.dumps(header), offset=np.asarray(offset), **arrays)
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    write_atomic(path, buf.getvalue())
    return path


def load_taught(path: Path, key: dict, like: Any) -> tuple[Any, np.ndarray]:
    """``(state, offset (3,))`` from ``path``, shaped like ``like`` (a pytree of arrays
    or `jax.ShapeDtypeStruct`). Raises `TaughtFileError` when the file is unreadable,
    its checksum fails, it was taught for another key, or its leaves do not match."""
    try:
        with np.load(path, allow_pickle=False) as z:
            header = json.loads(str(z["header"]))
            leaves = [z[f"leaf_{i:03d}"] for i in range(header["num_leaves"])]
            offset = np.asarray(z["offset"], np.float64)
    except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile) as e:
        raise TaughtFileError(f"{path}: not a readable taught-state file ({e}); delete it "
                              "or rewrite it with experiments/teach.py") from e  # fmt: skip
    if header.get("key") != key:
        raise TaughtFileError(f"{path}: taught for {header.get('key')}, not {key}")
    if _leaf_digest(leaves) != header.get("sha256"):
        raise TaughtFileError(f"{path}: checksum mismatch (the file is corrupt)")
    want, treedef = jax.tree.flatten(like)
    got = [(a.shape, a.dtype) for a in leaves]
    if got != [(tuple(w.shape), np.dtype(w.dtype)) for w in want] or offset.shape != (3,):
        raise TaughtFileError(f"{path}: its arrays do not fit this version's cell state; "
                              "rewrite it: python experiments/teach.py --force")  # fmt: skip
    return jax.tree.unflatten(treedef, jax.device_put(leaves)), offset  # no eager programs
