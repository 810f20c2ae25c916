"""How far the print follows a rigid move of the two hem grasps (docs/paper_results.md,
"How the print follows the grasps").

From the taught state of a cell, the tool pair makes one rigid move about its midpoint
(a pull or push along x, a shift along y, a turn), the cloth settles, and the print's
rigid motion is measured as the same kind of move (`sim.response.print_response`).
The table gives each move, the print's answer and the transmission per axis (print
over command, net of the drift of the resting state over the same steps); a rigid
garment has 1 on the diagonal and 0 elsewhere, which is what Eq. 17's compensation
assumes.

The second table runs sequences of such moves (`sim.response.after_moves`): several
pulls in a row, a pull and a step back, and says how far the print travelled, how its
shape changed (stretch along x and y, the rigid and affine floors against its start)
and how far the top layer moved at the hem's end of the board and at the collar's.
Sequences are padded with pauses (zero moves) to the longest one.

Last, the plant (`sim.response.plant_jacobian`): central differences of the answers to
+-10 mm along x and y and +-2.3 degrees, the (3, 3) matrix a plant-aware servo
(`ServoParams.plant`, `dev/plant_gains.py`) fits its commands to.

    python experiments/print_response.py --spacing 0.02
    python experiments/print_response.py --spacing 0.02 --move-side-friction 0
    python experiments/print_response.py --spacing 0.02 --distance-passes 4  # stiffer cloth
    python experiments/print_response.py --quick      # a small CPU run of the whole path
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np
from _timing import parse_config, write_json  # experiments/_timing.py

from s2g_jax.compile_cache import enable_compilation_cache
from s2g_jax.sim.closed_loop import AlignmentSetup, setup_cell, taught_state
from s2g_jax.sim.print_metrics import print_strain_xy, rigid_floor_xy, rigid_offset_xy
from s2g_jax.sim.response import after_moves, plant_from_answers, plant_moves, print_response
from s2g_jax.sim.scene import observe


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    spacing: float = 0.04
    # moves (dx mm, dy mm, dtheta deg), ";"-separated
    moves: str = "-10,0,0;-20,0,0;10,0,0;0,10,0;0,20,0;0,-20,0;0,0,1.15;0,0,2.3;0,0,-2.3"
    # sequences of moves, ";" between sequences, "|" between the moves of one
    sequences: str = (
        "-10,0,0;-10,0,0|-10,0,0|-10,0,0;-10,0,0|-10,0,0|-10,0,0|-10,0,0|-10,0,0|-10,0,0;"
        "-10,0,0|3,0,0;-10,0,0|6,0,0;-10,0,0|-20,0,0|6,0,0;0,10,0|0,10,0|0,10,0"
    )
    steps: int = 360  # cell steps (1/240 s) from the start of the move to the measurement
    # the friction scale on the board's ends and sides during the moves (-1: the
    # cell's, as the shirt was dressed; `ClothParams.side_friction_scale`)
    move_side_friction: float = -1.0
    substeps: int = 8
    # Gauss-Seidel passes over the cloth's distance constraints per substep
    # (ClothModel.distance_passes; more: stiffer cloth, closer to MuJoCo flex)
    distance_passes: int = 1
    # compliance of the mesh's cell diagonals alone (ClothParams.shear_compliance,
    # m/N; larger: cloth that shears more easily); negative: as every other edge
    shear_compliance: float = -1.0
    out: str = "outputs/print_response/print_response.json"
    quick: bool = False


def parse_moves(text: str) -> np.ndarray:
    """(N, 3) moves in m, m, rad from "dx,dy,dth;..." in mm, mm, degrees."""
    rows = [[float(v) for v in m.split(",")] for m in text.split(";") if m.strip()]
    if not rows or any(len(r) != 3 for r in rows):
        raise SystemExit(f"--moves needs 'dx,dy,dth;...' triples (mm, mm, deg), got {text!r}")
    a = np.asarray(rows, np.float64)
    return np.c_[a[:, :2] * 1e-3, np.radians(a[:, 2])].astype(np.float32)


def parse_sequences(text: str) -> np.ndarray:
    """(S, N, 3) move sequences from "m|m|...;m|...", each m as in `parse_moves`,
    padded with zero moves (pauses) to the longest."""
    seqs = [parse_moves(s.replace("|", ";")) for s in text.split(";") if s.strip()]
    if not seqs:
        raise SystemExit("--sequences needs at least one 'dx,dy,dth|...' sequence")
    n = max(len(s) for s in seqs)
    return np.stack([np.pad(s, ((0, n - len(s)), (0, 0))) for s in seqs])


def sequence_table(scene, params, start, seqs: np.ndarray, cfg) -> list[dict]:
    """Per sequence: the print's travel and shape change, and the top layer's motion
    at the two ends of the board (see the module docstring)."""
    x0 = start.cloth.x
    top = x0[:, 2] > 0.0  # lying on the board's top at the start
    half = params.platen.length / 2
    ends_masks = (top & (x0[:, 0] < 0.06 - half), top & (x0[:, 0] > half - 0.06))  # hem, collar

    f0 = observe(scene, start)["features"]

    def one(moves):
        st = after_moves(scene, params, start, moves, cfg.steps, cfg.substeps)
        f1 = observe(scene, st)["features"]
        affine, stretch = print_strain_xy(f1, f0)
        dx = st.cloth.x[:, 0] - x0[:, 0]
        ends = jnp.stack(  # 0 where a coarse mesh has no vertex there
            [jnp.sum(jnp.where(m, dx, 0)) / jnp.maximum(jnp.sum(m), 1) for m in ends_masks]
        )
        turn = -rigid_offset_xy(f1, f0)[2]  # the print's own turn from its start
        return jnp.mean(f1 - f0, 0)[:2], stretch, rigid_floor_xy(f1, f0), affine, ends, turn

    out = [np.asarray(a, np.float64) for a in jax.jit(jax.vmap(one))(jnp.asarray(seqs))]
    return [
        {"travel_mm": (1e3 * out[0][i]).tolist(), "stretch": out[1][i].tolist(),
         "rigid_floor_mm": 1e3 * out[2][i], "affine_floor_mm": 1e3 * out[3][i],
         "top_dx_hem_collar_mm": (1e3 * out[4][i]).tolist(),
         "turn_deg": float(np.degrees(out[5][i]))}
        for i in range(len(seqs))
    ]  # fmt: skip


def transmission(moves: np.ndarray, answers: np.ndarray) -> list[float | None]:
    """Per move, the print's motion over the command along the commanded axis (the
    largest component of the move in mm / degrees); None for a zero move or a motion
    that could not be measured (NaN)."""
    out = []
    for m, a in zip(moves, answers, strict=True):
        scaled = np.abs(np.r_[m[:2] * 1e3, np.degrees(m[2])])
        k = int(np.argmax(scaled))
        ok = scaled[k] > 0 and np.isfinite(a[k])
        out.append(float(a[k] / m[k]) if ok else None)
    return out


def main(cfg: Config) -> dict:
    if cfg.quick:
        cfg = dataclasses.replace(
            cfg, moves="0,10,0;0,0,2.3", sequences="-10,0,0|3,0,0;0,10,0", steps=60
        )
    moves, seqs = parse_moves(cfg.moves), parse_sequences(cfg.sequences)
    setup = AlignmentSetup(
        garment=cfg.garment, spacing=cfg.spacing, num_substeps=cfg.substeps,
        distance_passes=cfg.distance_passes,
        shear_compliance=None if cfg.shear_compliance < 0 else cfg.shear_compliance,
    )  # fmt: skip
    setup = setup.quick() if cfg.quick else setup
    _, scene, params, _ = setup_cell(setup)
    taught = taught_state(setup)
    if cfg.move_side_friction >= 0:
        params = params.replace(side_friction_scale=cfg.move_side_friction)
    run = jax.jit(
        jax.vmap(lambda m: print_response(scene, params, taught, m, cfg.steps, setup.num_substeps))
    )
    # one batch: a zero move first (how the resting state drifts in the same steps),
    # the table's moves, and the six moves of the plant's central differences
    step = (0.01, 0.01, 0.04)
    batch = np.r_[np.zeros((1, 3)), moves, np.asarray(plant_moves(step))]
    answers, valid = (np.asarray(a) for a in run(jnp.asarray(batch, jnp.float32)))
    plant = np.asarray(plant_from_answers(jnp.asarray(answers[-6:]), step), np.float64)
    plant_ok, valid, answers = bool(valid[-6:].all()), valid[:-6], answers[:-6]
    answers = np.where(valid[:, None], answers.astype(np.float64), np.nan)
    drift, answers = answers[0], answers[1:]
    if not valid.all():
        print(f"{int((~valid).sum())} moves left the marks degenerate (no fit): NaN below")
    ratio = transmission(moves, answers - drift)
    head = f"{setup.garment}, {setup.spacing * 100:g} cm mesh, {cfg.steps} steps"
    print(f"\n{head}: at rest the print drifts {1e3 * drift[0]:.2f} / {1e3 * drift[1]:.2f} mm,"
          f" {np.degrees(drift[2]):.3f} deg (the transmissions below are net of it)")  # fmt: skip
    print(f"\n{head}: the print's rigid motion about the grasps' midpoint after one rigid move")
    print("   tools: dx mm  dy mm  dth deg |  print: dx mm  dy mm  dth deg | transmission")
    for m, a, r in zip(moves, answers, ratio, strict=True):
        print(f"        {1e3 * m[0]:6.1f} {1e3 * m[1]:6.1f} {np.degrees(m[2]):7.2f}  |"
              f"        {1e3 * a[0]:6.2f} {1e3 * a[1]:6.2f} {np.degrees(a[2]):7.3f}  |"
              f" {'-' if r is None else f'{r:.2f}'}")  # fmt: skip
    rows = sequence_table(scene, params, taught, seqs, cfg)
    print(f"\n{head}: the print after each sequence of moves (dx mm, dy mm, dth deg)")
    print(f"{'sequence':<44} travel x / y mm | turn deg | stretch x / y |"
          " floor rigid / affine mm | top dx hem / collar end mm")  # fmt: skip
    for s, r in zip(cfg.sequences.split(";"), rows, strict=True):
        ends = r["top_dx_hem_collar_mm"]
        print(f"{s:<44} {r['travel_mm'][0]:6.2f} {r['travel_mm'][1]:6.2f} |"
              f" {r['turn_deg']:7.3f} | {r['stretch'][0]:.4f} {r['stretch'][1]:.4f} |"
              f" {r['rigid_floor_mm']:5.2f} {r['affine_floor_mm']:5.2f} |"
              f" {ends[0]:7.2f} {ends[1]:7.2f}")  # fmt: skip
    print(f"\n{head}: the plant (print motion per unit pair move; m/m, m/rad, rad/m, rad/rad)"
          f"{'' if plant_ok else ' (some answers degenerate)'}")  # fmt: skip
    print("        per dx    per dy  per dtheta")
    for name, row in zip(("dx", "dy", "dtheta"), plant, strict=True):
        print(f"{name:>6} " + " ".join(f"{v:9.4f}" for v in row))
    doc = {"config": dataclasses.asdict(cfg), "moves": moves.tolist(), "drift": drift.tolist(),
           "plant": plant.tolist(),
           "print_motion": [None if np.isnan(a).any() else a.tolist() for a in answers],
           "transmission": ratio, "sequences": rows}  # fmt: skip
    write_json(cfg.out, doc)
    return doc


if __name__ == "__main__":
    enable_compilation_cache()
    main(parse_config(Config, __doc__))
