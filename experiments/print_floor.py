"""Where the print's floor comes from: how the print area and the cloth's edges end up
deformed after the servo, and where the cloth is held (docs/paper_results.md, "Where
the floor comes from").

N trials of the global servo on the true print marks (+ noise; `alignment.py
--regions print` without a print model) run from the starts of ``--seed``. For each
trial, and for the taught state, it prints the feature RMSE, the rigid and affine
floors and the stretch along x / y (`print_metrics.print_strain_xy`), the elongation
of the mesh edges inside the print area (p95, max) and over the whole shirt (max), the
share of the edges elongated more than 20 % that touch one of the board's vertical
faces (its ends and sides), and the rigid part of its error
(`print_metrics.rigid_offset_xy`): the marks' centroid shift and turn. With
``--hold-steps`` the final state is stepped on with the grippers still and the
largest edge elongation and vertex speed after it are printed too (a static,
stretched state is held by friction). Last, the history: the median rigid floor and
stretch along x after each tick, and Spearman's rho between the final rigid floor and
a trial's number of moves (does every correction add stretch?), the path its grasps
travelled along the board (x, summed over the ticks) and how far its print travelled
(the marks' mean, start to end): a drag stretches the print in proportion to its
length (`print_response.py`'s sequences).

    python experiments/print_floor.py --trials 3
    python experiments/print_floor.py --trials 3 --spacing 0.02 --side-friction 0.25
    python experiments/print_floor.py --quick      # a small CPU run of the whole path
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from _timing import parse_config, write_json  # experiments/_timing.py

from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.servo import ServoParams
from s2g_jax.servo.controller import MOVING
from s2g_jax.servo.gains import load_gains
from s2g_jax.sim.closed_loop import (
    AlignmentSetup,
    TrialConfig,
    servo_goal,
    servo_trial,
    setup_cell,
    taught_state,
    trial_starts,
)
from s2g_jax.sim.cloth import board_distance, edge_stretch
from s2g_jax.sim.control_regions import servo_skeleton
from s2g_jax.sim.dress import grasp_vertices
from s2g_jax.sim.print_metrics import (
    feature_rmse_xy,
    print_strain_xy,
    rigid_floor_xy,
    rigid_offset_xy,
)
from s2g_jax.sim.scene import Workspace, observe, scene_step
from s2g_jax.stats import spearman_rho


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    trials: int = 3
    seed: int = 0
    spacing: float = 0.04
    substeps: int = 8
    side_friction: float = 1.0
    # Gauss-Seidel passes over the cloth's distance constraints per substep
    # (ClothModel.distance_passes; more: stiffer cloth, closer to MuJoCo flex)
    distance_passes: int = 1
    # compliance of the mesh's cell diagonals alone (ClothParams.shear_compliance,
    # m/N; larger: cloth that shears more easily); negative: as every other edge
    shear_compliance: float = -1.0
    # largest turn of the grasp pair from +y (Workspace.max_pair_turn), degrees; inf: none
    max_pair_turn_deg: float = float("inf")
    ticks: int = 40
    steps_per_tick: int = 180
    gains: str = ""
    hold_steps: int = 0  # cell steps (1/240 s) held still after the servo; 0: none
    out: str = "outputs/print_floor/print_floor.json"
    quick: bool = False


def print_area(mesh) -> np.ndarray:
    """(V,) bool, the front-layer vertices inside the printed marks' rectangle in the
    flat pattern."""
    flat = np.c_[mesh.flat, np.zeros(len(mesh.flat))]
    marks = np.einsum("fk,fkd->fd", mesh.feature_bary, flat[mesh.faces[mesh.feature_faces]])
    lo, hi = marks[:, :2].min(0), marks[:, :2].max(0)
    return np.all((mesh.flat >= lo) & (mesh.flat <= hi), axis=1) & (mesh.layer == 0)


def edge_report(cloth, params, x, inside: np.ndarray) -> dict:
    """Elongation statistics of the stretch edges at positions ``x`` (V, 3)."""
    e = np.asarray(edge_stretch(cloth, x))
    ij = np.asarray(cloth.con_idx)
    ok = np.isfinite(e)
    both = ok & inside[ij[..., 0]] & inside[ij[..., 1]]
    sdf, n = (np.asarray(a) for a in board_distance(params, x))
    on_side = (sdf < 2 * float(params.thickness)) & (np.abs(n[:, 2]) < 0.5)
    long = ok & (e > 0.2)
    touching = on_side[ij[..., 0]] | on_side[ij[..., 1]]
    return {
        "print_edges_p95": float(np.percentile(e[both], 95)),
        "print_edges_max": float(e[both].max()),
        "mesh_edges_max": float(e[ok].max()),
        "edges_over_20pc": int(long.sum()),
        "share_on_a_side_face": float(touching[long].mean()) if long.any() else 0.0,
    }


def history_report(history: dict, every: int = 4) -> dict:
    """Medians over trials of the per-tick rigid floor (mm) and stretch along x, at
    every ``every``-th tick and the last; per trial the moves, the grasps' path along x
    and the print's travel (mm), and Spearman's rho (and p) between each of the three
    and the final floor over the trials with a finite one (None with fewer than 3 or
    no spread).

    history: ``floor`` (N, T) m, ``stretch_x`` (N, T), ``moves`` (N,), ``hem_path_x``
    (N,) m, ``print_travel`` (N,) m."""
    floor, sx = np.asarray(history["floor"]), np.asarray(history["stretch_x"])
    n_t = floor.shape[1]
    ticks = sorted(set(range(every - 1, n_t, every)) | {n_t - 1})
    ok = np.isfinite(floor[:, -1])  # a failed trial (non-finite state) has no floor
    out = {
        "ticks": [t + 1 for t in ticks],
        "floor_mm": [float(1e3 * np.nanmedian(floor[:, t])) for t in ticks],
        "stretch_x": [float(np.nanmedian(sx[:, t])) for t in ticks],
        "moves": np.asarray(history["moves"]).astype(int).tolist(),
    }
    for k, scale in (("moves", 1.0), ("hem_path_x", 1e3), ("print_travel", 1e3)):
        v = np.asarray(history[k], np.float64)
        if k != "moves":
            out[f"{k}_mm"] = np.round(scale * v, 2).tolist()
        m, f = v[ok], floor[ok, -1]
        rho = p = None
        if len(m) >= 3 and np.ptp(m) > 0 and np.ptp(f) > 0:
            rho, p = spearman_rho(m, f)
        out[f"rho_{k}_floor"], out[f"rho_{k}_p"] = rho, p
    return out


def main(cfg: Config) -> dict:
    if cfg.quick:
        cfg = dataclasses.replace(cfg, trials=2, hold_steps=10)
    setup = AlignmentSetup(
        garment=cfg.garment, method="global", regions="print", spacing=cfg.spacing,
        num_ticks=cfg.ticks, steps_per_tick=cfg.steps_per_tick,
        num_substeps=cfg.substeps, side_friction=cfg.side_friction,
        distance_passes=cfg.distance_passes,
        shear_compliance=None if cfg.shear_compliance < 0 else cfg.shear_compliance,
    )  # fmt: skip
    setup = setup.quick() if cfg.quick else setup
    servo_params = load_gains(cfg.gains) if cfg.gains else ServoParams()
    mesh, scene, params, start = setup_cell(setup)
    skeleton = servo_skeleton(setup)
    grasp_ids = grasp_vertices(mesh, setup.grasp_offset)
    taught = taught_state(setup)
    seen = jax.jit(observe)(scene, taught)
    config = TrialConfig(workspace=Workspace(max_pair_turn=np.radians(cfg.max_pair_turn_deg)))
    goal = servo_goal(seen["skeleton"], seen["features"], config.estimate_noise, True)
    desired = seen["features"]
    radius = float(jnp.sqrt(jnp.mean(jnp.sum((desired[:, :2] - desired[:, :2].mean(0)) ** 2, -1))))

    @jax.jit
    def trials(offsets, keys):
        def one(offset, key):
            first = start(offset, grasp_ids)
            final, _, recs = servo_trial(
                scene, skeleton, params, servo_params, config, first,
                goal, key, setup.num_ticks, setup.steps_per_tick, setup.num_substeps,
                print_marks=True,
            )  # fmt: skip
            seen0 = observe(scene, first)
            tools_x = jnp.concatenate([seen0["tools"][None, :, 0], recs["tools"][:, :, 0]])
            path = jnp.mean(jnp.sum(jnp.abs(jnp.diff(tools_x, axis=0)), axis=0))
            # the marks' centroid shift from the start to the end
            travel = jnp.linalg.norm(rigid_offset_xy(seen0["features"], recs["features"][-1])[:2])
            floor = jax.vmap(lambda f: rigid_floor_xy(f, desired))(recs["features"])
            stretch = jax.vmap(lambda f: print_strain_xy(f, desired)[1])(recs["features"])
            moves = jnp.sum(recs["reason"] == MOVING)
            return final, {"floor": floor, "stretch_x": stretch[:, 0], "moves": moves,
                           "hem_path_x": path, "print_travel": travel}  # fmt: skip

        return jax.vmap(one)(offsets, keys)

    @jax.jit
    def hold(state):
        step = lambda _, s: scene_step(scene, params, s, setup.num_substeps)  # noqa: E731
        return jax.lax.fori_loop(0, cfg.hold_steps, step, state)

    offsets, keys = trial_starts(cfg.seed, cfg.trials)
    finals, history = trials(offsets, keys)
    inside = print_area(mesh)
    rows = {"taught": taught}
    for i in range(cfg.trials):
        rows[f"trial {i}"] = jax.tree.map(lambda a, i=i: a[i], finals)
    report = {}
    for name, state in rows.items():
        feats = observe(scene, state)["features"]
        floor, stretch = print_strain_xy(feats, desired)
        off = np.asarray(rigid_offset_xy(feats, desired), np.float64)
        r = {
            "shift_mm": float(1e3 * np.hypot(*off[:2])),
            "turn_deg": float(np.degrees(off[2])),
            "turn_share_mm": float(1e3 * abs(off[2]) * radius),
            "rmse_mm": 1e3 * float(feature_rmse_xy(feats, desired)),
            "rigid_floor_mm": 1e3 * float(rigid_floor_xy(feats, desired)),
            "affine_floor_mm": 1e3 * float(floor),
            "stretch_xy": np.asarray(stretch).round(4).tolist(),
            **edge_report(scene.cloth, params, state.cloth.x, inside),
        }
        if cfg.hold_steps and name != "taught":
            held = hold(state)
            r["held_mesh_edges_max"] = edge_report(scene.cloth, params, held.cloth.x, inside)[
                "mesh_edges_max"
            ]
            r["held_max_speed"] = float(jnp.abs(held.cloth.v).max())
        report[name] = r
    print(
        f"\n{setup.garment}, {setup.spacing * 100:g} cm mesh, {setup.num_substeps} substeps, "
        f"side friction {setup.side_friction:g}, {setup.distance_passes} distance pass(es);"
        f" global servo on the true marks + noise; pair turn bound {cfg.max_pair_turn_deg:g} deg"
    )
    print("state      RMSE  floor affine  stretch x/y   print edges p95/max  mesh max"
          "  >20%  on side   shift mm  turn deg (mm)")  # fmt: skip
    for name, r in report.items():
        sx, sy = r["stretch_xy"]
        print(
            f"{name:9s} {r['rmse_mm']:5.1f} {r['rigid_floor_mm']:6.1f} {r['affine_floor_mm']:6.2f}"
            f"  {sx:5.3f}/{sy:5.3f}   {100 * r['print_edges_p95']:6.1f} / "
            f"{100 * r['print_edges_max']:5.1f} %   {100 * r['mesh_edges_max']:6.1f} % "
            f"{r['edges_over_20pc']:5d}  {100 * r['share_on_a_side_face']:5.0f} %"
            f"   {r['shift_mm']:6.2f}  {r['turn_deg']:+6.2f} ({r['turn_share_mm']:.2f})"
        )
        if "held_max_speed" in r:
            print(
                f"{'':9s} held {cfg.hold_steps} steps: mesh max "
                f"{100 * r['held_mesh_edges_max']:.1f} %, largest speed "
                f"{1e3 * r['held_max_speed']:.2f} mm/s"
            )
    trial_rows = [r for k, r in report.items() if k != "taught"]
    med = {k: float(np.median([r[k] for r in trial_rows]))
           for k in ("rmse_mm", "rigid_floor_mm", "shift_mm", "turn_share_mm")}  # fmt: skip
    print(f"medians over the trials: RMSE {med['rmse_mm']:.2f} mm, rigid floor "
          f"{med['rigid_floor_mm']:.2f}, centroid shift {med['shift_mm']:.2f}, turn x RMS "
          f"radius ({1e3 * radius:.0f} mm) {med['turn_share_mm']:.2f}")  # fmt: skip
    hist = history_report(jax.tree.map(np.asarray, history))
    print("\nafter tick      " + " ".join(f"{t:5d}" for t in hist["ticks"]))
    print("rigid floor mm  " + " ".join(f"{v:5.2f}" for v in hist["floor_mm"]))
    print("stretch x       " + " ".join(f"{v:5.3f}" for v in hist["stretch_x"]))
    print(f"moves per trial {hist['moves']}")
    print(f"grasps' path along x per trial (mm) {hist['hem_path_x_mm']}")
    print(f"print travel per trial (mm) {hist['print_travel_mm']}")
    for k, what in (("moves", "moves"), ("hem_path_x", "grasps' path x"),
                    ("print_travel", "print travel")):  # fmt: skip
        rho = hist[f"rho_{k}_floor"]
        if rho is not None:
            print(f"Spearman rho({what}, final rigid floor) = {rho:.2f} "
                  f"(p = {hist[f'rho_{k}_p']:.2g})")  # fmt: skip
    doc = {"config": dataclasses.asdict(cfg), "report": report, "history": hist}
    write_json(cfg.out, doc)
    return doc


if __name__ == "__main__":
    enable_compilation_cache()
    main(parse_config(Config, __doc__))
