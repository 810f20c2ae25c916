"""Fit the print-from-skeleton model (`s2g_jax.servo.print_model`) on simulated
closed-loop final states, and say how well it predicts the print (beyond the paper).

N trials of the global servo on the board regions (ground truth + noise, or with
``--estimator`` an exported estimator in the loop) run from random starts (seed
``--seed``, kept apart from `alignment.py`'s default seed 0 that evaluates the
model); their final skeletons (true, or the last estimates) and true print marks are
the data. A
K-fold cross-validation prints the held-out error of the predicted marks (RMS over
the 4 marks, median over states) for a few ridge penalties, against two baselines:
the marks carried by the anchors' rigid motion (what exact skeleton alignment gives:
the "bound" of `alignment.py`) and that plus the mean offset. The model with the
lowest cross-validated median, fitted on all N states, is written to ``--out``;
`alignment.py --regions print --print-model FILE` servos on its marks.

    python experiments/print_model.py --trials 90 --seed 1 \
        --gains ../s2g_jax/assets/servo_gains.json --out models/print_model_M-short.npz
    python experiments/print_model.py --trials 90 --seed 1 --estimator \
        ../s2g_jax/assets/tshirt_short_full.s2g --out models/print_model_M-short_full.npz
    python experiments/print_model.py --quick     # a small CPU run of the whole path
"""

from __future__ import annotations

import dataclasses
import json
import os

import jax
import jax.numpy as jnp
import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.estimator import load_estimator
from s2g_jax.geometry.platen import Platen
from s2g_jax.servo import ServoParams
from s2g_jax.servo.gains import load_gains
from s2g_jax.servo.print_model import fit_print_model, predict_marks, save_print_model
from s2g_jax.sim.closed_loop import AlignmentSetup, run_alignment, setup_cell, taught_state
from s2g_jax.sim.control_regions import bound_vertices
from s2g_jax.sim.scene import observe


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    trials: int = 90
    batch_size: int = 30
    seed: int = 1
    spacing: float = 0.04
    ticks: int = 40
    steps_per_tick: int = 180
    gains: str = ""
    # an exported estimator (.s2g) in the loop: the model is then fitted on its last
    # estimates (what the servo will feed it) instead of the true skeletons
    estimator: str = ""
    folds: int = 10
    ridges: str = "1e-5,1e-4,1e-3,1e-2"
    out: str = "outputs/print_model/print_model.npz"
    quick: bool = False


def mark_rmse(pred: np.ndarray, marks: np.ndarray) -> np.ndarray:
    """(N,) RMS xy distance (m) of predicted marks (N, K, 2) to the marks (N, K, >=2)."""
    d = pred[..., :2] - marks[..., :2]
    return np.sqrt(np.mean(np.sum(d * d, -1), -1))


def cross_validate(data: dict, ids: np.ndarray, ridge: float, folds: int, platen: Platen):
    """(N,) held-out mark error (m) of the model with ``ridge``: state i is predicted
    by the model fitted on the folds without it (folds by index modulo ``folds``)."""
    sk, mk = data["skeleton"], data["marks"]
    n = len(sk)
    err = np.zeros(n)
    predict = jax.jit(jax.vmap(predict_marks, in_axes=(None, 0, None)))
    for f in range(folds):
        test = np.arange(n) % folds == f
        if not test.any():
            continue
        m = fit_print_model(
            sk[~test], mk[~test], data["ref_skeleton"], data["ref_marks"], ids, platen, ridge
        )
        err[test] = mark_rmse(np.asarray(predict(m, jnp.asarray(sk[test]), platen)), mk[test])
    return err


def main(cfg: Config) -> dict:
    if cfg.quick:
        cfg = dataclasses.replace(cfg, trials=6, batch_size=6, folds=3)
    setup = AlignmentSetup(
        garment=cfg.garment, method="global", regions="board", spacing=cfg.spacing,
        num_ticks=cfg.ticks, steps_per_tick=cfg.steps_per_tick,
    )  # fmt: skip
    setup = setup.quick() if cfg.quick else setup
    params = load_gains(cfg.gains) if cfg.gains else ServoParams()
    est = load_estimator(cfg.estimator) if cfg.estimator else None
    res = run_alignment(setup, cfg.trials, cfg.batch_size, cfg.seed, params, estimator=est)
    _, scene, _, _ = setup_cell(setup)
    taught = jax.jit(observe)(scene, taught_state(setup))
    seen = res["final_estimate"] if est is not None else res["final_skeleton"]
    ok = np.isfinite(res["rmse"]) & np.isfinite(seen).all((1, 2))
    data = {
        "skeleton": seen[ok],
        "marks": res["final_features"][ok],
        "ref_skeleton": np.asarray(taught["skeleton"]),
        "ref_marks": np.asarray(taught["features"]),
    }
    ids = np.asarray(bound_vertices(setup)[0])
    platen = Platen()
    key = "estimate_bound" if est is not None else "skeleton_bound"
    rows = {"bound: the anchors' rigid motion": res[key][ok]}
    # an enormous ridge leaves only the mean offset
    rows["rigid motion + mean offset"] = cross_validate(data, ids, 1e9, cfg.folds, platen)
    for r in (float(v) for v in cfg.ridges.split(",")):
        rows[f"linear model, ridge {r:g}"] = cross_validate(data, ids, r, cfg.folds, platen)
    print(
        f"\n{cfg.garment}, {int(ok.sum())} final states of the global servo (board regions,"
        f" seed {cfg.seed}, {'estimates of ' + cfg.estimator if est else 'true skeletons'});"
        f" held-out error of the predicted print marks ({cfg.folds}-fold)"
    )
    print(f"{'prediction':34s} {'median mm':>10s} {'p95 mm':>8s} {'max mm':>8s}")
    for name, e in rows.items():
        e = 1e3 * np.asarray(e)
        print(f"{name:34s} {np.median(e):10.2f} {np.percentile(e, 95):8.2f} {e.max():8.2f}")
    ridges = [float(v) for v in cfg.ridges.split(",")]
    best = min(ridges, key=lambda r: np.median(rows[f"linear model, ridge {r:g}"]))
    model = fit_print_model(
        data["skeleton"], data["marks"], data["ref_skeleton"], data["ref_marks"], ids, platen,
        best,
    )  # fmt: skip
    os.makedirs(os.path.dirname(cfg.out) or ".", exist_ok=True)
    save_print_model(cfg.out, model, ridge=best, garment=cfg.garment, seed=cfg.seed,
                     trials=int(ok.sum()), spacing=setup.spacing, ticks=setup.num_ticks,
                     steps_per_tick=setup.steps_per_tick,
                     estimator=os.path.basename(cfg.estimator))  # fmt: skip
    doc = {"config": dataclasses.asdict(cfg), "ridge": best,
           "heldout_mm": {k: (1e3 * np.asarray(v)).tolist() for k, v in rows.items()},
           "final_rmse_mm": (1e3 * res["rmse"]).tolist()}  # fmt: skip
    with open(os.path.splitext(cfg.out)[0] + ".json", "w") as f:
        json.dump(doc, f, indent=1)
    print(f"ridge {best:g} (lowest held-out median); model written to {cfg.out}")
    return doc


if __name__ == "__main__":
    enable_compilation_cache()
    main(parse_config(Config, __doc__))
