"""Files shipped with the package: a trained estimator and tuned servo gains.

- ``tshirt_short_full.s2g``: the Full Seam-to-Graph estimator (46-vertex short-sleeve
  skeleton), exported by ``s2g export``; trained on simulated data as recorded in
  ``tshirt_short_full.train.json`` and evaluated in ``tshirt_short_full.table1.json``.
- ``tshirt_long_full.s2g``: the same for the 50-vertex long-sleeve skeleton, trained on
  long-sleeve shirts only (``tshirt_long_full.train.json``, ``tshirt_long_full.table1.json``).
- ``servo_gains.json``: gains chosen by ``s2g tune`` (see the file for how).
- ``print_model_demo_M-short.npz``: a print model (`s2g_jax.servo.print_model`) for the
  demo's closed loop (M short, 2 cm mesh, 12 ticks of 150 steps, the shipped estimator
  in the loop), written by ``experiments/print_model.py`` with the command and held-out
  errors in ``print_model_demo_M-short.json``; ``s2g demo --print-model`` servos on its
  marks. The 5 cm model shipped before 2026-12-25 is in ``experiments/models/``.
"""

from __future__ import annotations

import os

ESTIMATOR = "tshirt_short_full.s2g"
LONG_SLEEVE_ESTIMATOR = "tshirt_long_full.s2g"
SERVO_GAINS = "servo_gains.json"
DEMO_PRINT_MODEL = "print_model_demo_M-short.npz"


def asset_path(name: str) -> str:
    """Absolute path of the shipped file ``name``; FileNotFoundError if absent."""
    path = os.path.join(os.path.dirname(os.path.abspath(__file__)), name)
    if not os.path.exists(path):
        raise FileNotFoundError(f"no shipped asset {name!r} at {path}")
    return path


def estimator_asset(long_sleeve: bool = False) -> str:
    """Path of the shipped estimator for the short- or long-sleeve skeleton."""
    return asset_path(LONG_SLEEVE_ESTIMATOR if long_sleeve else ESTIMATOR)
