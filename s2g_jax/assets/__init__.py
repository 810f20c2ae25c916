"""Files shipped with the package: a trained estimator and tuned servo gains.

- ``tshirt_short_full.s2g``: the Full Seam-to-Graph estimator (46-vertex short-sleeve
  skeleton), exported by ``s2g export``; trained on simulated data as recorded in
  ``tshirt_short_full.train.json`` and evaluated in ``tshirt_short_full.table1.json``.
- ``servo_gains.json``: gains chosen by ``s2g tune`` (see the file for how).
"""

from __future__ import annotations

import os

ESTIMATOR = "tshirt_short_full.s2g"
SERVO_GAINS = "servo_gains.json"


def asset_path(name: str) -> str:
    """Absolute path of the shipped file ``name``; FileNotFoundError if absent."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no shipped asset {name!r} at {path}")
    return path
