"""Servo gains on disk: a small JSON file that `s2g tune` writes and the controller,
the experiments and the demo read.

Format: ``{"version": 1, "servo": {"k_min": .., "k_max": .., "epsilon": [3],
"tolerance": [3], "max_regional_loops": .., "max_inner_ticks": .., "stall_ratio": ..,
"swing_compensation": .., "plant": [[3] x 3], "plant_damping": .., "plant_radius": ..,
"plant_rate": .., "plant_min_move": ..},
...}`` (later keys optional: files without them get the defaults); other
top-level keys (how the gains were chosen) are kept but not interpreted.
"""

from __future__ import annotations

import json
import math
import os

import jax.numpy as jnp
import numpy as np

from s2g_jax._io import write_atomic
from s2g_jax.servo.controller import ServoParams

GAINS_VERSION = 1
_SCALARS = (
    "k_min", "k_max", "stall_ratio", "swing_compensation", "plant_damping", "plant_radius",
    "plant_rate", "plant_min_move",
)  # fmt: skip
_VECTORS = ("epsilon", "tolerance")
_MATRICES = ("plant",)
_COUNTS = ("max_regional_loops", "max_inner_ticks")


class GainsFileError(ValueError):
    """A gains file that cannot be read as servo gains."""


def servo_params_to_dict(params: ServoParams) -> dict:
    """Plain-Python values of one (unbatched) `ServoParams`."""
    out = {k: float(np.asarray(getattr(params, k))) for k in _SCALARS}
    out.update({k: np.asarray(getattr(params, k), float).tolist() for k in _VECTORS})
    out.update({k: int(np.asarray(getattr(params, k))) for k in _COUNTS})
    out.update({k: np.asarray(getattr(params, k), float).tolist() for k in _MATRICES})
    return out


def servo_params_from_dict(d: dict) -> ServoParams:
    """`ServoParams` from `servo_params_to_dict`'s form; missing keys take the
    defaults. Raises GainsFileError for wrong types, shapes or values."""
    if not isinstance(d, dict):
        raise GainsFileError("servo gains must be a JSON object")
    unknown = set(d) - set(_SCALARS + _VECTORS + _COUNTS + _MATRICES)
    if unknown:
        raise GainsFileError(f"unknown servo gain keys {sorted(unknown)}")
    kw = {}
    try:
        for k in _SCALARS:
            if k in d:
                kw[k] = float(d[k])
        for k in _VECTORS:
            if k in d:
                v = np.asarray(d[k], np.float64)
                if v.shape != (3,):
                    raise GainsFileError(f"{k} must have 3 values, got shape {v.shape}")
                kw[k] = v
        for k in _MATRICES:
            if k in d:
                v = np.asarray(d[k], np.float64)
                if v.shape != (3, 3):
                    raise GainsFileError(f"{k} must be 3 x 3, got shape {v.shape}")
                kw[k] = v
        for k in _COUNTS:
            if k in d:
                if isinstance(d[k], bool) or int(d[k]) != d[k]:
                    raise GainsFileError(f"{k} must be an integer, got {d[k]!r}")
                kw[k] = int(d[k])
    except (TypeError, ValueError) as e:
        if isinstance(e, GainsFileError):
            raise
        raise GainsFileError(f"bad servo gain value: {e}") from e
    finite = [kw[k] for k in _SCALARS if k in kw and k != "stall_ratio"]
    finite += [x for k in _VECTORS if k in kw for x in kw[k]]
    finite += [x for k in _MATRICES if k in kw for x in kw[k].ravel()]
    if not all(math.isfinite(v) for v in finite):
        raise GainsFileError("servo gains must be finite")
    if "stall_ratio" in kw and not kw["stall_ratio"] > 0:  # inf (never stall) is allowed
        raise GainsFileError("stall_ratio must be positive")
    if not 0.0 <= kw.get("swing_compensation", 1.0) <= 1.0:
        raise GainsFileError("swing_compensation must be in [0, 1]")
    if not kw.get("plant_damping", 0.0) >= 0:
        raise GainsFileError("plant_damping must be >= 0")
    if not kw.get("plant_radius", 0.1) > 0:
        raise GainsFileError("plant_radius must be positive")
    if not 0.0 <= kw.get("plant_rate", 0.0) <= 1.0:
        raise GainsFileError("plant_rate must be in [0, 1]")
    if kw.get("plant_rate", 0.0) > 0 and kw.get("plant_damping", 0.0) == 0:
        raise GainsFileError("a learned plant (plant_rate > 0) needs plant_damping > 0")
    if not kw.get("plant_min_move", 0.0) >= 0:
        raise GainsFileError("plant_min_move must be >= 0")
    if "plant" in kw and kw.get("plant_damping", 0.0) == 0 and np.linalg.cond(kw["plant"]) > 1e6:
        raise GainsFileError("plant is singular: give it plant_damping > 0")
    p = ServoParams()
    k_min, k_max = kw.get("k_min", p.k_min), kw.get("k_max", p.k_max)
    if not 0.0 < k_min <= k_max:
        raise GainsFileError(f"need 0 < k_min <= k_max, got {k_min}, {k_max}")
    for k in _VECTORS:
        if k in kw and np.any(kw[k] <= 0):
            raise GainsFileError(f"{k} must be positive")
    for k in _COUNTS:
        if k in kw and kw[k] < 1:
            raise GainsFileError(f"{k} must be at least 1")
    return ServoParams(
        k_min=k_min,
        k_max=k_max,
        epsilon=jnp.asarray(kw.get("epsilon", p.epsilon), jnp.float32),
        tolerance=jnp.asarray(kw.get("tolerance", p.tolerance), jnp.float32),
        max_regional_loops=kw.get("max_regional_loops", p.max_regional_loops),
        max_inner_ticks=kw.get("max_inner_ticks", p.max_inner_ticks),
        stall_ratio=kw.get("stall_ratio", p.stall_ratio),
        swing_compensation=kw.get("swing_compensation", p.swing_compensation),
        plant=jnp.asarray(kw.get("plant", p.plant), jnp.float32),
        plant_damping=kw.get("plant_damping", p.plant_damping),
        plant_radius=kw.get("plant_radius", p.plant_radius),
        plant_rate=kw.get("plant_rate", p.plant_rate),
        plant_min_move=kw.get("plant_min_move", p.plant_min_move),
    )


def save_gains(path: str, params: ServoParams, **extra) -> None:
    """Write ``params`` (and JSON-able ``extra`` keys) to ``path`` atomically."""
    doc = {"version": GAINS_VERSION, "servo": servo_params_to_dict(params), **extra}
    folder = os.path.dirname(os.path.abspath(path))
    os.makedirs(folder, exist_ok=True)
    write_atomic(path, json.dumps(doc, indent=1).encode())


def load_gains(path: str) -> ServoParams:
    """`ServoParams` from a gains file. Raises GainsFileError (naming the file) when
    it is missing, not JSON, of another version or holds bad gains."""
    try:
        with open(path) as f:
            doc = json.load(f)
    except FileNotFoundError as e:
        raise GainsFileError(f"{path}: no such gains file") from e
    except (json.JSONDecodeError, UnicodeDecodeError) as e:
        raise GainsFileError(f"{path}: not a JSON gains file ({e})") from e
    if not isinstance(doc, dict) or doc.get("version") != GAINS_VERSION or "servo" not in doc:
        raise GainsFileError(f"{path}: not a version-{GAINS_VERSION} gains file")
    try:
        return servo_params_from_dict(doc["servo"])
    except GainsFileError as e:
        raise GainsFileError(f"{path}: {e}") from e
