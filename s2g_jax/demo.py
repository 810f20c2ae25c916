"""Demo, in three parts.

1. Geometry: the T-shirt skeleton on the platen, a synthetic observation of it, a
   perturbed raw estimate refined with Eq. 13, and the per-region SE(2) errors of
   the unfolded skeleton.
2. Simulated cell: a shirt dressed on the platen with a random offset (XPBD cloth),
   the four RGB-D views rendered, seams extracted with OpenCV, and P and S built by
   Eq. 2-4, with their accuracy against the true seams; then the shipped estimator
   (an exported Seam-to-Graph network + refinement) reconstructs the skeleton.
3. Closed loop: the servo, with the shipped tuned gains and the shipped estimator in
   the loop, aligns a simulated shirt (a 2 cm mesh) from a random start toward the
   taught state (whose estimate is the goal), with pictures and an animation. With
   ``--print-model`` it servos on the print marks predicted from each estimate by a
   fitted print model instead of on the skeleton (beyond the paper), on the mesh the
   model was fitted on (the shipped one: the demo's own 2 cm setup).

Writes ``report.json`` and pictures to ``--out``.

    python -m s2g_jax.demo --out outputs/demo
    python -m s2g_jax.demo --out outputs/demo_print --print-model
"""

from __future__ import annotations

import argparse
import json
import pathlib
import time

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax import tshirt_skeleton
from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.geometry import (
    Platen,
    mean_vertex_to_edge_distance,
    refine_skeleton,
    unfold_to_platen,
)
from s2g_jax.geometry.synthetic import refinement_problem
from s2g_jax.program_store import stored_jit
from s2g_jax.servo import regional_errors

#: cloth mesh spacing of the closed loop's shirt (m), and its steps per tick. At 2 cm
#: the servo ends 5-11 mm off on seeds 0-3 (2 CPU cores); a 5 cm mesh, the default
#: before 2026-12-25, catches on the board's end and ends 2-3 cm off (README, "Demo").
DEMO_SPACING = 0.02
DEMO_STEPS_PER_TICK = 150
DEMO_TICKS = 12  # the default of --ticks


def main(argv: list[str] | None = None, prog: str | None = None) -> dict:
    ap = argparse.ArgumentParser(
        prog=prog, description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    ap.add_argument("--out", type=pathlib.Path, default=pathlib.Path("outputs/demo"))
    ap.add_argument("--size", default="M", choices=["S", "M", "L", "XL"])
    ap.add_argument("--long-sleeve", action="store_true")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--no-plot", action="store_true")
    ap.add_argument("--no-sim", action="store_true", help="skip the simulated parts")
    ap.add_argument("--estimator", default="", help="estimator artifact (default: shipped)")
    ap.add_argument("--gains", default="", help="servo gains file (default: shipped)")
    ap.add_argument(
        "--method",
        default="global",
        choices=["global", "hierarchical", "coarse_to_fine"],
        help="servo (default global: it aligned better in simulation, see README)",
    )
    ap.add_argument("--ticks", type=int, default=DEMO_TICKS, help="servo ticks at most")
    ap.add_argument(
        "--spacing",
        type=float,
        default=None,
        help=f"cloth mesh edge length of the closed loop's shirt (m; default {DEMO_SPACING}, "
        "or with --print-model the spacing the model was fitted at); a coarser mesh runs "
        'faster but aligns worse (README, "Demo"); spacings without a shipped taught state '
        "dress their own goal first",
    )
    ap.add_argument(
        "--print-model",
        nargs="?",
        const="shipped",
        default="",
        metavar="FILE",
        help="servo on the 4 print marks predicted from the estimate by this print model "
        "(experiments/print_model.py; beyond the paper) instead of on the skeleton's board "
        "regions; without FILE the shipped one, fitted on this demo's M short setup",
    )
    ap.add_argument(
        "--sim-device",
        default="auto",
        choices=["auto", "split", "cpu", "default"],
        help="where the simulated shirt runs: split puts the cloth on the default device "
        "and the arms' many small steps, the rendering and the seam detector on the host "
        "CPU; cpu puts the whole cell on the host CPU, default all of it on the default "
        "device; auto (default) is split when the default device is an accelerator (the "
        "fastest there, see docs/benchmarks.md) and the CPU otherwise; the estimator runs "
        "on the default device",
    )
    ap.add_argument(
        "--refinement",
        default="exported",
        choices=["exported", "fused", "auto"],
        help="how the estimator refines (`load_estimator`): exported (default), the "
        "artifact's own program; fused, the one-kernel refinement (GPU only), faster per "
        "call but its first compile took 13-18 s on an H100 or H200 against 6-7 s, more than the "
        "demo's few dozen calls save; auto, fused on a GPU",
    )
    ap.add_argument(
        "--distance-pass",
        default="auto",
        choices=["auto", "xla", "fused"],
        help="how the servoed cloth is stepped: auto (default) is fused (the whole "
        "cloth step as one Pallas kernel, GPUs only) when the simulated cell runs on a "
        "GPU and xla otherwise; one world of cloth stepped 5.1x faster fused on an H100",
    )
    ap.add_argument(
        "--no-compile-cache",
        action="store_true",
        help="do not keep compiled programs on disk (see s2g_jax/compile_cache.py)",
    )
    args = ap.parse_args(argv)
    if args.spacing is not None and not 0.015 <= args.spacing <= 0.1:
        ap.error(f"--spacing must be between 0.015 and 0.1 m, got {args.spacing}")
    cell = (_sim_device(args.sim_device) or jax.devices()[0]).platform
    if args.distance_pass == "auto":
        args.distance_pass = "fused" if cell == "gpu" else "xla"
    if args.distance_pass.startswith("fused") and not args.no_sim:
        if cell != "gpu":
            ap.error(
                f"--distance-pass {args.distance_pass} runs a GPU kernel, but the simulated "
                f"cell would run on {cell}; on a GPU machine use --sim-device split or default"
            )
    if not args.no_compile_cache:
        enable_compilation_cache()
    est = gains = None
    args.print_model_loaded = None
    if not args.no_sim:  # the files are read before anything runs: a bad one stops it here
        from s2g_jax.assets import DEMO_PRINT_MODEL, SERVO_GAINS, asset_path, estimator_asset
        from s2g_jax.estimator import ArtifactError, load_estimator
        from s2g_jax.servo.gains import load_gains

        args.gains = args.gains or asset_path(SERVO_GAINS)
        try:
            # one estimator for both parts, on the default device (a GPU where there is one)
            est = load_estimator(
                args.estimator or estimator_asset(args.long_sleeve), refinement=args.refinement
            )
            gains = load_gains(args.gains)
            if args.print_model:
                if args.print_model == "shipped":
                    args.print_model = asset_path(DEMO_PRINT_MODEL)
                args.print_model_loaded = _demo_print_model(args)
        except (OSError, ValueError, ArtifactError) as e:
            ap.error(str(e))
    if args.spacing is None:
        args.spacing = DEMO_SPACING
    args.out.mkdir(parents=True, exist_ok=True)

    platen = Platen()
    sk = tshirt_skeleton(args.size, long_sleeve=args.long_sleeve, platen=platen)

    sample = jax.jit(lambda key: refinement_problem(
        key, sk.template, sk.edges, sk.edge_category, rigid=0.006, local=0.002))  # fmt: skip
    x_raw, obs = sample(jax.random.PRNGKey(args.seed))
    refine = jax.jit(
        lambda x, o: refine_skeleton(
            x, sk.edges, o["points"], o["point_mask"], o["segments"], o["segment_mask"]
        )
    )
    t0 = time.perf_counter()
    res = jax.block_until_ready(refine(x_raw, obs))
    t_first = time.perf_counter() - t0
    t0 = time.perf_counter()
    res = jax.block_until_ready(refine(x_raw, obs))
    t_run = time.perf_counter() - t0

    @jax.jit  # one program for both skeletons (eager, each small op compiles alone)
    def measures(x):
        ends = obs["segments"].reshape(-1, 3)
        errors = regional_errors(x, sk.template, sk.region_vertices, sk.region_mask, platen)
        return (mean_vertex_to_edge_distance(ends, x, sk.edges),
                mean_vertex_to_edge_distance(x, sk.template, sk.edges), *errors)  # fmt: skip

    seam_raw, mv2e_raw, e_raw, _ = measures(x_raw)
    seam_ref, mv2e_ref, e_ref, valid = measures(res.x)
    report = {
        "garment": f"{args.size} {'long' if args.long_sleeve else 'short'} sleeve",
        "vertices": sk.num_vertices,
        "edges": sk.num_edges,
        "device": jax.devices()[0].platform,
        "refine_ms_first_call_incl_compile": round(1e3 * t_first, 1),
        "refine_ms": round(1e3 * t_run, 2),
        "energy": [float(res.energy_initial), float(res.energy_final)],
        "seam_endpoint_to_skeleton_mm": [1e3 * float(seam_raw), 1e3 * float(seam_ref)],
        "mv2e_to_truth_mm": [1e3 * float(mv2e_raw), 1e3 * float(mv2e_ref)],
        "region_se2_error_raw_mm_mrad": {
            r: [round(1e3 * float(v), 2) for v in e]
            for r, e in zip(sk.region_names, np.asarray(e_raw), strict=True)
        },
        "region_se2_error_refined_mm_mrad": {
            r: [round(1e3 * float(v), 2) for v in e]
            for r, e in zip(sk.region_names, np.asarray(e_ref), strict=True)
        },
        "regions_valid": [bool(v) for v in np.asarray(valid)],
    }
    if not args.no_sim:
        args.sim_dev, args.arms_dev = _sim_device(args.sim_device), _arms_device(args.sim_device)
        report["sim_device"] = (args.sim_dev or jax.devices()[0]).platform
        report["arms_device"] = (args.arms_dev or args.sim_dev or jax.devices()[0]).platform
        report["sense_device"] = (args.arms_dev or jax.devices()[0]).platform
        report["estimator_program"] = est.program
        report["simulated_cell"] = simulated_cell(args, sk, est)
        report["closed_loop"] = closed_loop(args, est, gains)
    (args.out / "report.json").write_text(json.dumps(report, indent=2))
    print(json.dumps(report, indent=2))
    if not args.no_plot:
        plot(sk, obs, x_raw, res.x, platen, args.out / "skeleton.png")
        print(f"picture: {args.out / 'skeleton.png'}")
        if not args.no_sim:
            from s2g_jax.plots import plot_pipeline

            plot_pipeline(args.out, args.out / "pipeline.png")
            print(f"the run in one picture: {args.out / 'pipeline.png'}")
    return report


def _demo_print_model(args):
    """The print model of ``args.print_model``, checked against the demo's closed loop
    (garment, mesh spacing and horizon); ValueError if it was fitted on another setup.
    Without ``--spacing`` the loop takes the spacing the model was fitted at."""
    from s2g_jax.servo.print_model import load_print_model, print_model_meta

    garment = f"{args.size}-{'long' if args.long_sleeve else 'short'}"
    if args.spacing is None:
        args.spacing = float(print_model_meta(args.print_model).get("spacing", DEMO_SPACING))
    try:
        return load_print_model(args.print_model, garment=garment, spacing=args.spacing,
                                ticks=args.ticks, steps_per_tick=DEMO_STEPS_PER_TICK)  # fmt: skip
    except ValueError as e:
        if "does not fit" not in str(e):
            raise
        raise ValueError(
            f"{e} (fit one with experiments/print_model.py --garment {garment} --spacing "
            f"{args.spacing} --ticks {args.ticks} --steps-per-tick {DEMO_STEPS_PER_TICK} "
            "--estimator ...)"
        ) from None


def _sim_device(choice: str) -> jax.Device | None:
    """The device for the simulated cell (None: the default device)."""
    return jax.devices("cpu")[0] if choice == "cpu" else None


def _arms_device(choice: str) -> jax.Device | None:
    """The device for the arms' half of each servo tick, the host CPU with the cell
    split (``split``, or ``auto`` on an accelerator); None: the cell's."""
    split = choice == "split" or (choice == "auto" and jax.default_backend() != "cpu")
    return jax.devices("cpu")[0] if split else None


def simulated_cell(args, sk, est) -> dict:
    """Dress a shirt, render the cell's views, extract seams, build P and S, and
    estimate the skeleton with ``est`` (a `LoadedEstimator`)."""
    from s2g_jax.plots import plot_observation_3d, plot_views_with_seams
    from s2g_jax.sim import ClothParams, build_cloth, dress, grasp_vertices, random_offset
    from s2g_jax.sim.cameras import make_rig
    from s2g_jax.sim.estimator_loop import on_device
    from s2g_jax.sim.observation import Randomization, image_observation, seam_accuracy
    from s2g_jax.sim.render import cell_solids, garment_geometry, gripper_solids
    from s2g_jax.sim.tshirt_mesh import tshirt_mesh

    t0 = time.perf_counter()
    mesh = tshirt_mesh(args.size, args.long_sleeve)
    model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
    model = model.replace(distance_pass=args.distance_pass)
    key = jax.random.PRNGKey(args.seed + 1)
    offset = random_offset(key)
    with on_device(args.sim_dev):
        state, _, tool = stored_jit(
            lambda o: dress(model, ClothParams(), mesh, grasp_vertices(mesh, 0.02), o),
            "demo.dress", f"{args.size};{args.long_sleeve};{args.distance_pass}",
        )(offset)  # fmt: skip
        state, tool = jax.block_until_ready((state, tool))
        t_dress = time.perf_counter() - t0
    # With the cell split, the full-size views are rendered on the host: on two H100
    # machines that compiled in 3.3 s against 9.1-9.7 s for the GPU, and ran as fast
    # (0.9-1.1 s against 1.0-1.2 s warm; docs/benchmarks.md). The dressing stays on
    # the GPU (0.3 s against 1.2-1.4 s warm).
    view_dev = args.arms_dev or args.sim_dev  # the host when split, else the cell's device
    with on_device(view_dev):
        x, tool = (state.x, tool) if view_dev is None else jax.device_put((state.x, tool), view_dev)
        geo, rig = garment_geometry(mesh), make_rig()
        t0 = time.perf_counter()
        obs, views = image_observation(  # at the artifact's point and segment capacity
            jax.random.fold_in(key, 1), rig, x, geo, gripper_solids(cell_solids(), tool),
            Randomization(), int(est.header["num_points"]), int(est.header["num_segments"]), 3,
        )  # fmt: skip
        obs, views = jax.block_until_ready((obs, views))  # else the estimator's time has it
        t_obs = time.perf_counter() - t0
    seen = np.asarray(views.seam_visible).any(0)
    acc = seam_accuracy(obs, np.asarray(geo.seam_points(x)), np.asarray(geo.seam_category), seen)
    x_true = np.asarray(state.x)[mesh.skeleton_ids]
    pm, sm = np.asarray(obs["point_mask"]), np.asarray(obs["segment_mask"])
    estimated, x_est = estimate_skeleton(est, obs, x_true, np.asarray(sk.template))
    if not args.no_plot:
        plot_views_with_seams(views, rig.names, args.out / "views_with_seams.png")
        plot_observation_3d(obs, x_true, np.asarray(sk.edges), args.out / "observation_3d.png",
                            estimate=x_est)  # fmt: skip
    return {
        "estimator": estimated,
        "mesh_vertices": mesh.num_vertices,
        "offset_m_m_rad": [round(float(v), 4) for v in offset],
        "dress_s_incl_compile": round(t_dress, 1),
        "observe_s_incl_compile": round(t_obs, 1),
        "points_per_view": np.bincount(np.asarray(obs["point_view"])[pm], minlength=4).tolist(),
        "segments_per_category": np.bincount(
            np.asarray(obs["segment_category"])[sm], minlength=3
        ).tolist(),
        "seam_accuracy": {k: round(v, 3) for k, v in acc.items()},
    }


def estimate_skeleton(est, obs, x_true, template) -> tuple[dict, np.ndarray]:
    """Run a loaded estimator artifact on one observation: its report (errors against
    the truth) and the estimated skeleton (V, 3)."""
    t0 = time.perf_counter()
    names = ("points", "point_mask", "segments", "segment_category", "segment_mask")
    out = est(*[np.asarray(obs[k])[None] for k in names])
    err = np.linalg.norm(out["x"][0] - x_true, axis=-1) * 1000
    err_t = np.linalg.norm(template - x_true, axis=-1) * 1000
    return {
        "artifact_sha256": est.sha256[:16],
        "valid": bool(out["valid"][0]),
        "vertex_error_median_mm": round(float(np.median(err)), 1),
        "vertex_error_p95_mm": round(float(np.percentile(err, 95)), 1),
        "template_error_median_mm": round(float(np.median(err_t)), 1),
        "seconds_incl_compile": round(time.perf_counter() - t0, 1),
    }, out["x"][0]


def closed_loop(args, est, gains) -> dict:
    """Servo a simulated shirt (an ``args.spacing`` mesh) from a random start with
    ``est`` (the shipped estimator unless ``--estimator``) in the loop and ``gains``
    (read from ``args.gains``, the shipped tuned gains by default); pictures of the run."""
    from s2g_jax.sim.closed_loop import AlignmentSetup, random_start_offset
    from s2g_jax.sim.estimator_loop import estimated_servo_loop

    t0 = time.perf_counter()
    sleeves = "long" if args.long_sleeve else "short"
    model = args.print_model_loaded
    setup = AlignmentSetup(
        garment=f"{args.size}-{sleeves}", method=args.method, spacing=args.spacing,
        regions="board" if model is None else "print",
        num_ticks=args.ticks, steps_per_tick=DEMO_STEPS_PER_TICK, distance_pass=args.distance_pass,
    )  # fmt: skip
    offset = np.asarray(random_start_offset(jax.random.PRNGKey(args.seed + 2)))
    rec = estimated_servo_loop(est, setup, offset, gains, args.seed, sim_device=args.sim_dev,
                               print_model=model, arms_device=args.arms_dev,
                               sense_device=args.arms_dev)  # fmt: skip
    if not args.no_plot:
        plot_closed_loop(rec, args.out, "marks of the print model" if model else "board regions")
    est_err = np.linalg.norm(rec.estimates - rec.truth, axis=-1) * 1000
    # float64 before rounding, so that the JSON holds 24.5, not 24.500000953674316
    per_tick = np.round(np.asarray(rec.rmse, np.float64) * 1000, 1).tolist()
    extra = {}
    if rec.predicted_marks is not None:  # how far the servo's last view of the print was off
        off = np.linalg.norm(rec.predicted_marks[-1] - rec.features[-1][:, :2], axis=-1)
        extra["predicted_marks_error_mm"] = round(float(np.sqrt(np.mean(off**2)) * 1000), 1)
    return {
        "gains": args.gains,
        "setup": f"{args.method} PBVS on "
        + ("the board regions" if model is None else "the print marks of the print model")
        + f", {args.spacing * 100:g} cm mesh, estimator in the loop",
        "print_model": args.print_model or None,
        "mesh_spacing_m": args.spacing,
        "distance_pass": args.distance_pass,
        "start_offset_m_m_rad": np.round(np.asarray(offset, np.float64), 4).tolist(),
        "start_rmse_mm": per_tick[0],
        "final_rmse_mm": per_tick[-1],
        # what would be left if the true skeleton were moved exactly onto the taught one
        "skeleton_bound_mm": round(rec.skeleton_bound * 1000, 1),
        "estimate_bound_mm": round(rec.estimate_bound * 1000, 1),
        "rmse_per_tick_mm": per_tick,
        "regional_loops": rec.loops,
        "ticks": len(rec.reasons),
        "stop": rec.reasons[-1] if rec.reasons else "none",
        "estimate_error_median_mm": round(float(np.median(est_err)), 1),
        "seconds_incl_compile": round(time.perf_counter() - t0, 1),
        # rendering + seam extraction ("sense"), the estimator, and servo + simulation
        # ("tick"), summed over the ticks; "taught" and "start" dress the shirts
        "seconds_by_phase": rec.seconds,
    } | extra


def plot_closed_loop(rec, out: pathlib.Path, servoed: str = "board regions") -> None:
    """RMSE per tick, unfolded regions before/after, and an animation (GIF);
    ``servoed`` names what the servo aligned (the error plot's title)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from s2g_jax.plots import write_alignment_gif

    fig, ax = plt.subplots(figsize=(5, 3.2))
    ax.plot(rec.rmse * 1000, "o-", label="print points")
    # where exact alignment of the final skeleton would leave the print, for the true
    # skeleton and for the servo's own estimate: the servo sees only the skeleton, so
    # it ends near these lines (not a strict floor: docs/paper_results.md)
    ax.axhline(rec.skeleton_bound * 1000, ls="--", c="gray", label="skeleton bound")
    ax.axhline(rec.estimate_bound * 1000, ls=":", c="gray", label="estimate bound")
    ax.set_ylim(bottom=0)
    ax.legend()
    ax.set_title(f"servo on the {servoed}", fontsize=10)
    ax.set_xlabel("servo tick")
    ax.set_ylabel("feature RMSE in xy (mm)")
    fig.tight_layout()
    fig.savefig(out / "closed_loop.png", dpi=110)
    plt.close(fig)

    fig, axes = plt.subplots(1, 2, figsize=(10, 4), sharex=True, sharey=True)
    for ax, u, title in zip(axes, rec.unfolded[:2], ("start", "end"), strict=True):
        ax.add_patch(plt.Rectangle((-0.29, -0.14), 0.58, 0.28, fill=False, ec="k"))
        for r, idx in enumerate(rec.region_vertices):
            c = plt.cm.tab10(r)
            ax.plot(*rec.unfolded[2][idx].T, "o", mfc="none", c=c, label=f"region {r} goal")
            ax.plot(*u[idx].T, "x", c=c, label=f"region {r} now")
        ax.set_title(f"unfolded control regions, {title}")
        ax.set_aspect("equal")
    axes[0].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(out / "regions_before_after.png", dpi=110)
    plt.close(fig)

    write_alignment_gif(rec.x, rec.faces, rec.features, rec.desired_features, rec.rmse,
                        out / "alignment.gif", fps=2)  # fmt: skip


def plot(sk, obs, x_raw, x_ref, platen, path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from s2g_jax.plots import add_skeleton_3d

    edges = np.asarray(sk.edges)
    fig = plt.figure(figsize=(13, 5.5))
    ax = fig.add_subplot(1, 2, 1, projection="3d")
    pts = np.asarray(obs["points"])[::4]
    ax.scatter(*pts.T, s=1, c="0.7", label="observed points")
    for name, x, c in (
        ("template / truth", sk.template, "g"),
        ("raw", x_raw, "r"),
        ("refined", x_ref, "b"),
    ):
        add_skeleton_3d(ax, x, edges, c=c, lw=1, label=name)
    hx, hy = float(platen.length) / 2, float(platen.width) / 2
    ax.plot([-hx, hx, hx, -hx, -hx], [-hy, -hy, hy, hy, -hy], [0] * 5, "k-", lw=1.5)
    ax.set_title("skeleton on the platen (m)")
    ax.legend(loc="upper left", fontsize=8)
    ax.set_box_aspect((1.2, 1, 0.5))
    ax2 = fig.add_subplot(1, 2, 2)
    ax2.add_patch(plt.Rectangle((-hx, -hy), 2 * hx, 2 * hy, fill=False, ec="k"))
    colors = plt.cm.tab10(np.arange(len(sk.region_names)))
    for x, style in ((sk.template, "o"), (x_ref, "x")):
        u = np.asarray(unfold_to_platen(jnp.asarray(x), platen))
        for r, name in enumerate(sk.region_names):
            idx = sk.region(name)
            ax2.plot(
                u[idx, 0],
                u[idx, 1],
                style,
                c=colors[r],
                ms=5,
                label=f"{name} ({'goal' if style == 'o' else 'refined'})",
            )
    ax2.set_aspect("equal")
    ax2.set_title("control regions unfolded onto the platen plane")
    ax2.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


if __name__ == "__main__":
    main()
