"""Write into a print model file the setup its JSON sidecar records (mesh spacing,
ticks, steps per tick, estimator), for models fitted before `experiments/print_model.py`
stored them in the file itself; the arrays are rewritten unchanged.

    python dev/backfill_print_model_meta.py experiments/models/print_model_M-short.npz
"""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from s2g_jax.servo.print_model import load_print_model, print_model_meta, save_print_model
from s2g_jax.sim.closed_loop import AlignmentSetup


def backfill(path: str) -> dict:
    with open(os.path.splitext(path)[0] + ".json") as f:
        cfg = json.load(f)["config"]
    setup = AlignmentSetup()  # what print_model.py's defaults were when a key is absent
    meta = print_model_meta(path) | {
        "spacing": cfg.get("spacing", setup.spacing),
        "ticks": cfg.get("ticks", setup.num_ticks),
        "steps_per_tick": cfg.get("steps_per_tick", setup.steps_per_tick),
        "estimator": os.path.basename(cfg.get("estimator", "")),
    }
    model = load_print_model(path)
    save_print_model(path, model, **meta)
    back = load_print_model(path)
    for name in model.__dataclass_fields__:
        np.testing.assert_array_equal(getattr(back, name), getattr(model, name))
    return print_model_meta(path)


if __name__ == "__main__":
    for p in sys.argv[1:]:
        print(p, backfill(p))
