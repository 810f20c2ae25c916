"""Closed-loop alignment in simulation: the hierarchical servo against its baselines.

For each garment, N trials start from random dressed states (the same starts for
every method) and servo toward the taught state (the medoid of 16 dressings within
2 mm of offset 0, `closed_loop.dress_taught`). Reported per garment and method: the
feature points' final RMSE in the xy-plane (median, p95, max), the
start RMSE, the rigid floor, the skeleton bound (the print error exact alignment of
the true skeleton would leave; "est bound" the same for the servo's estimate),
regional loops, the share of trials that stopped aligned, failures (non-finite
result), and trials per minute. Then each row against its garment/method's reference
row (`comparisons`: Welch and paired t-tests on the same starts, and how well a
trial's estimate error predicts its final error). Writes ``alignment.json`` (per-trial
records too) and boxplots.

The estimate is ground truth plus noise ("truth"), or an exported estimator run in
the loop on rendered observations (rows ``garment/method/label``, with the median
vertex error of its estimates); W/o S is the seams-free network:

    python experiments/alignment.py --trials 100 --batch-size 100 --out outputs/alignment
    python experiments/alignment.py --methods global --estimators truth,full.s2g,wo_s.s2g \
        --labels truth,Full,WoS --regions board --garments M-short
    python experiments/alignment.py --quick     # a small CPU run of the whole path
"""

from __future__ import annotations

import dataclasses
import json
import os

import numpy as np
from _timing import parse_config  # experiments/_timing.py

from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.servo import ServoParams
from s2g_jax.servo.gains import load_gains
from s2g_jax.servo.print_model import load_print_model
from s2g_jax.sim.closed_loop import (
    METHODS,
    AlignmentSetup,
    TrialConfig,
    run_alignment,
)
from s2g_jax.sim.control_regions import servo_skeleton
from s2g_jax.sim.scene import Workspace
from s2g_jax.stats import paired_t_test, spearman_rho, welch_t_test


@dataclasses.dataclass
class Config:
    garments: str = "S-short,M-short,L-short,M-long"
    methods: str = ",".join(METHODS)
    regions: str = "paper"  # paper, board, or print (the 4 printed marks)
    # with --regions print: the marks predicted from the skeleton estimate (truth +
    # noise, or an estimator's) by this model (experiments/print_model.py) instead
    # of the true marks plus noise
    print_model: str = ""
    trials: int = 100
    batch_size: int = 100
    seed: int = 0
    spacing: float = 0.04
    ticks: int = 40
    steps_per_tick: int = 180
    substeps: int = 8  # XPBD substeps per cell step, in dressing and servo
    estimate_noise: float = 0.001
    friction: float = 0.4  # cloth on board and table (ClothParams.friction)
    # the share of that friction on the board's ends, sides and edges (1: the same)
    side_friction: float = 1.0
    # or "fused" (the whole cloth step as one kernel; GPUs only)
    distance_pass: str = "xla"
    # Gauss-Seidel passes over the cloth's distance constraints per substep
    # (ClothModel.distance_passes; more: stiffer cloth, closer to MuJoCo flex)
    distance_passes: int = 1
    # compliance of the mesh's cell diagonals alone (ClothParams.shear_compliance,
    # m/N; larger: cloth that shears more easily); negative: as every other edge
    shear_compliance: float = -1.0
    # largest turn of the grasp pair from +y (Workspace.max_pair_turn), degrees; inf: none
    max_pair_turn_deg: float = float("inf")
    gains: str = ""
    # ServoParams.swing_compensation for every row, in [0, 1]; negative: the gains
    # file's (1, Eq. 17 in full, without one)
    swing: float = -1.0
    # Comma list of estimators in the loop: "truth" (ground truth + estimate_noise)
    # and/or exported artifacts (.s2g), named by --labels (default: file stems).
    estimators: str = "truth"
    labels: str = ""
    # the row each garment/method's other rows are tested against (a label; "" the
    # first of --estimators)
    reference: str = ""
    out: str = "outputs/alignment"
    quick: bool = False


def _label(key: str) -> str:
    """A row key's estimator label: ``garment/method`` is the truth row,
    ``garment/method/label`` an estimator's (a label may hold "/" itself)."""
    parts = key.split("/", 2)
    return parts[2] if len(parts) > 2 else "truth"


def comparisons(rmse: dict, est_err: dict, reference: str) -> list[dict]:
    """Each row against its garment/method's reference row (``reference`` label, or
    the first row): Welch's and the paired t-test on the final RMSE (the rows share
    their trial starts), the median per-trial difference; and for estimator rows
    Spearman's rho between a trial's estimate error and its final RMSE. Trials whose
    final RMSE is not finite in either row are left out of that pair."""
    out = []
    groups: dict[str, list[str]] = {}
    for key in rmse:
        groups.setdefault("/".join(key.split("/", 2)[:2]), []).append(key)
    for keys in groups.values():
        ref = next((k for k in keys if _label(k) == reference), keys[0])
        for key in keys:
            a, b = np.asarray(rmse[key]), np.asarray(rmse[ref])
            row = {"row": key, "reference": ref}
            ok = np.isfinite(a) & np.isfinite(b)
            if key != ref and ok.sum() >= 2:
                row["welch_p"] = welch_t_test(a[ok], b[ok]).p
                row["paired_p"] = paired_t_test(a[ok], b[ok]).p
                row["median_diff_mm"] = float(np.median(a[ok] - b[ok]))
            e = np.asarray(est_err.get(key, []))
            fin = np.isfinite(a) & np.isfinite(e) if e.size == a.size else np.zeros(0, bool)
            if fin.sum() >= 3:
                row["spearman_est_final"], row["spearman_p"] = spearman_rho(e[fin], a[fin])
            out.append(row)
    return out


def _fmt(v, spec: str) -> str:
    """``v`` formatted by ``spec`` ("8.2g"), or "-" in the same width when missing."""
    if v is None or not np.isfinite(v):
        return "-".rjust(int(spec.split(".")[0]))
    return format(v, spec)


def summarize(res: dict, region_names: tuple[str, ...]) -> dict:
    r = res["rmse"] * 1000
    ok = np.isfinite(r)
    rf = r[ok] if ok.any() else np.array([np.nan])
    steady = res["seconds"][1:] if len(res["seconds"]) > 1 else res["seconds"]
    per_batch = len(res["rmse"]) / len(res["seconds"])
    return {
        "trials": len(r),
        "start_median_mm": float(np.median(res["initial_rmse"] * 1000)),
        "median_mm": float(np.median(rf)),
        # what no rigid move could remove: start and final, median over trials
        "start_rigid_floor_mm": float(np.median(res["initial_rigid_floor"] * 1000)),
        "rigid_floor_mm": float(np.median(res["rigid_floor"] * 1000)),
        # what no affine map of the print area could remove, and its stretch along the
        # board's x and y against the taught print (`print_strain_xy`, medians)
        "affine_floor_mm": float(np.median(res["affine_floor"] * 1000)),
        "print_stretch_xy": np.median(res["print_stretch"], axis=0).round(4).tolist(),
        # what would be left if the servo's skeleton were aligned exactly (median)
        "skeleton_bound_mm": float(np.median(res["skeleton_bound"] * 1000)),
        "p95_mm": float(np.percentile(rf, 95)),
        "max_mm": float(np.max(rf)),
        "mean_loops": float(np.mean(res["loops"])),
        "aligned_share": float(np.mean(res["aligned"])),
        "failures": int(np.sum(~ok)),
        "trials_per_min": float(60 * per_batch / np.median(steady)),
        "estimate_error_mm": float(np.median(res["estimate_error_mm"]))
        if "estimate_error_mm" in res
        else None,
        # the bound with the servo's view: the last estimate aligned onto the goal's
        "estimate_bound_mm": float(np.nanmedian(res["estimate_bound"] * 1000))
        if "estimate_bound" in res
        else None,
        "first_batch_s": float(res["seconds"][0]),
        "median_mm_per_tick": np.median(res["rmse_per_tick"] * 1000, axis=0).round(2).tolist(),
        # per region: median over trials of its translation error (mm) at each tick,
        # and the share of trials whose tick corrected that region
        "region_trans_mm_per_tick": {
            n: np.median(1000 * np.linalg.norm(res["errors_per_tick"][:, :, r, :2], axis=-1), 0)
            .round(2)
            .tolist()
            for r, n in enumerate(region_names)
        },
        "region_share_per_tick": {
            n: np.mean(res["region_per_tick"] == r, 0).round(3).tolist()
            for r, n in enumerate(region_names)
        },
    }


def _estimators(cfg: Config) -> list[tuple[str, object]]:
    """(label, loaded estimator or None for ground truth + noise) per --estimators."""
    from s2g_jax.estimator import load_estimator

    names = [n for n in cfg.estimators.split(",") if n]
    labels = cfg.labels.split(",") if cfg.labels else [os.path.basename(n) for n in names]
    if len(labels) != len(names):
        raise SystemExit(f"--labels needs {len(names)} names, got {len(labels)}")
    out = []
    for name, label in zip(names, labels, strict=True):
        if name == "truth":
            out.append(("truth", None))
        else:
            out.append((label.removesuffix(".s2g"), load_estimator(name)))
    return out


def main(cfg: Config) -> dict:
    garments = cfg.garments.split(",")
    methods = cfg.methods.split(",")
    if cfg.quick:
        cfg = dataclasses.replace(cfg, trials=4, batch_size=4)
        garments = ["M-short"]
    params = load_gains(cfg.gains) if cfg.gains else ServoParams()
    if cfg.swing >= 0:
        if cfg.swing > 1:
            raise SystemExit(
                f"--swing must be in [0, 1] (or negative: the gains'), got {cfg.swing}"
            )
        params = params.replace(swing_compensation=cfg.swing)
    estimators = _estimators(cfg)
    if cfg.print_model and cfg.regions != "print":
        raise SystemExit("--print-model needs --regions print")
    setups = {}
    for g in garments:
        for m in methods:
            setup = AlignmentSetup(
                garment=g,
                method=m,
                regions=cfg.regions,
                spacing=cfg.spacing,
                num_ticks=cfg.ticks,
                steps_per_tick=cfg.steps_per_tick,
                num_substeps=cfg.substeps,
                friction=cfg.friction,
                side_friction=cfg.side_friction,
                distance_pass=cfg.distance_pass,
                distance_passes=cfg.distance_passes,
                shear_compliance=None if cfg.shear_compliance < 0 else cfg.shear_compliance,
            )
            setups[g, m] = setup.quick() if cfg.quick else setup
    # per garment, the print model checked against its setups before anything runs
    # (a bad file, or one fitted on another garment, mesh or horizon, stops it here)
    print_models = dict.fromkeys(garments)
    if cfg.print_model:
        for (g, _), setup in setups.items():
            try:
                print_models[g] = load_print_model(
                    cfg.print_model, garment=g, spacing=setup.spacing,
                    ticks=setup.num_ticks, steps_per_tick=setup.steps_per_tick,
                )  # fmt: skip
            except (OSError, ValueError) as e:
                raise SystemExit(str(e)) from None
    os.makedirs(cfg.out, exist_ok=True)
    table, rmse, bound, est_err, est_bound = {}, {}, {}, {}, {}
    for (g, m), setup in setups.items():
        print_model = print_models[g]
        for label, est in estimators:
            if est is not None and m == "open_loop":
                continue  # the open-loop baseline is run with the truth only
            res = run_alignment(
                setup,
                cfg.trials,
                cfg.batch_size,
                cfg.seed,
                params,
                TrialConfig(
                    estimate_noise=cfg.estimate_noise,
                    print_model=print_model,
                    workspace=Workspace(max_pair_turn=np.radians(cfg.max_pair_turn_deg)),
                ),
                estimator=est,
            )
            key = f"{g}/{m}" if label == "truth" else f"{g}/{m}/{label}"
            table[key] = summarize(res, servo_skeleton(setup).region_names)
            rmse[key] = (res["rmse"] * 1000).tolist()
            bound[key] = (res["skeleton_bound"] * 1000).tolist()
            if "estimate_error_mm" in res:  # estimator rows
                est_err[key] = np.asarray(res["estimate_error_mm"]).tolist()
            if "estimate_bound" in res:
                est_bound[key] = (res["estimate_bound"] * 1000).tolist()
    print(
        f"\nregions: {cfg.regions}; {cfg.trials} trials per row; RMSE of the 4 feature points (mm);"
        " floor: the final RMSE left after the best rigid in-plane fit (median);"
        " bound: the final RMSE left if the true skeleton were moved exactly onto the"
        " taught one (median); est bound: the same for the servo's last estimate and"
        " its goal"
    )
    head = f"{'garment/method':26s} {'start':>6s} {'median':>7s} {'p95':>6s} {'max':>6s} "
    head += f"{'floor':>6s} {'bound':>6s} {'loops':>6s} {'aligned':>8s} {'fail':>5s} "
    head += f"{'trials/min':>11s} "
    print(head + f"{'est err':>8s} {'est bound':>9s}")
    for k, s in table.items():
        print(
            f"{k:26s} {s['start_median_mm']:6.1f} {s['median_mm']:7.2f} {s['p95_mm']:6.2f} "
            f"{s['max_mm']:6.1f} {s['rigid_floor_mm']:6.1f} {s['skeleton_bound_mm']:6.1f} "
            f"{s['mean_loops']:6.2f} "
            f"{100 * s['aligned_share']:7.0f}% "
            f"{s['failures']:5d} {s['trials_per_min']:11.1f} "
            + _fmt(s["estimate_error_mm"], "8.1f")
            + " "
            + _fmt(s["estimate_bound_mm"], "9.1f")
        )
    tests = comparisons(rmse, est_err, cfg.reference)
    print(
        "\nagainst the reference row of each garment/method (the same trial starts): "
        "Welch and paired t-test p, median per-trial difference of the final RMSE; "
        "rho: Spearman between a trial's estimate error and its final RMSE"
    )
    print(f"{'row':30s} {'reference':26s} {'Welch p':>8s} {'paired p':>9s} "
          f"{'diff mm':>8s} {'rho':>6s} {'rho p':>7s}")  # fmt: skip
    for t in tests:
        print(
            f"{t['row']:30s} {t['reference']:26s} {_fmt(t.get('welch_p'), '8.2g')} "
            f"{_fmt(t.get('paired_p'), '9.2g')} {_fmt(t.get('median_diff_mm'), '8.2f')} "
            f"{_fmt(t.get('spearman_est_final'), '6.2f')} {_fmt(t.get('spearman_p'), '7.2g')}"
        )
    # per trial (the same order in every row): final feature RMSE, skeleton bound and,
    # for estimator rows, the median estimate error over the trial's ticks and the
    # bound with the last estimate
    doc = {"config": dataclasses.asdict(cfg), "table": table, "rmse_mm": rmse,
           "skeleton_bound_mm": bound, "estimate_error_mm": est_err,
           "estimate_bound_mm": est_bound,
           "comparisons": tests}  # fmt: skip
    with open(os.path.join(cfg.out, "alignment.json"), "w") as f:
        json.dump(doc, f, indent=1)
    boxplot(rmse, garments, os.path.join(cfg.out, "alignment.png"))
    per_tick_plot(table, os.path.join(cfg.out, "alignment_per_tick.png"))
    region_plot(table, os.path.join(cfg.out, "alignment_regions.png"))
    return doc


def boxplot(rmse: dict, garments, path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(garments), figsize=(3.2 * len(garments), 3.4), sharey=True, squeeze=False
    )
    for ax, g in zip(axes[0], garments, strict=True):
        rows = [k for k in rmse if k.split("/")[0] == g]
        ax.boxplot([rmse[k] for k in rows], showfliers=True)
        ax.set_xticks(range(1, len(rows) + 1), [k[len(g) + 1 :] for k in rows], rotation=30)
        ax.set_title(g)
        ax.axhline(2.0, color="grey", lw=0.8, ls="--")
    axes[0][0].set_ylabel("final feature RMSE (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def per_tick_plot(table: dict, path: str) -> None:
    """Median feature RMSE after each tick, one line per garment/method."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.4))
    for k, s in table.items():
        ax.plot(range(1, len(s["median_mm_per_tick"]) + 1), s["median_mm_per_tick"], label=k)
    ax.axhline(2.0, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("servo tick")
    ax.set_ylabel("median feature RMSE (mm)")
    ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def region_plot(table: dict, path: str) -> None:
    """Per row: each region's median translation error over the ticks (lines) and
    the share of trials correcting it (shaded bars at the bottom)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(
        1, len(table), figsize=(3.6 * len(table), 3.2), sharey=True, squeeze=False
    )
    for ax, (k, s) in zip(axes[0], table.items(), strict=True):
        top = max(max(v) for v in s["region_trans_mm_per_tick"].values())
        for n, v in s["region_trans_mm_per_tick"].items():
            (line,) = ax.plot(range(1, len(v) + 1), v, label=n)
            share = np.asarray(s["region_share_per_tick"][n])
            ax.bar(range(1, len(v) + 1), 0.15 * top * share, color=line.get_color(), alpha=0.3)
        ax.set_title(k, fontsize=9)
        ax.set_xlabel("servo tick")
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("median region translation error (mm)")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


if __name__ == "__main__":
    enable_compilation_cache()  # a rerun of the same rows skips compiling
    main(parse_config(Config, __doc__))
