"""How far the print follows a rigid move of the two hem grasps (docs/paper_results.md,
"How the print follows the grasps").

From the taught state of a cell, the tool pair makes one rigid move about its midpoint
(a pull or push along x, a shift along y, a turn), the cloth settles, and the print's
rigid motion is measured as the same kind of move (`sim.response.print_response`).
The table gives each move, the print's answer and the transmission per axis (print
over command); a rigid garment has 1 on the diagonal and 0 elsewhere, which is what
Eq. 17's compensation assumes.

    python experiments/print_response.py --spacing 0.02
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
from s2g_jax.sim.response import print_response


@dataclasses.dataclass
class Config:
    garment: str = "M-short"
    spacing: float = 0.04
    # moves (dx mm, dy mm, dtheta deg), ";"-separated
    moves: str = "-10,0,0;-20,0,0;10,0,0;0,10,0;0,20,0;0,-20,0;0,0,1.15;0,0,2.3;0,0,-2.3"
    steps: int = 360  # cell steps (1/240 s) from the start of the move to the measurement
    substeps: int = 8
    out: str = "outputs/print_response/print_response.json"
    quick: bool = False


def parse_moves(text: str) -> np.ndarray:
    """(N, 3) moves in m, m, rad from "dx,dy,dth;..." in mm, mm, degrees."""
    rows = [[float(v) for v in m.split(",")] for m in text.split(";") if m.strip()]
    if not rows or any(len(r) != 3 for r in rows):
        raise SystemExit(f"--moves needs 'dx,dy,dth;...' triples (mm, mm, deg), got {text!r}")
    a = np.asarray(rows, np.float64)
    return np.c_[a[:, :2] * 1e-3, np.radians(a[:, 2])].astype(np.float32)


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
        cfg = dataclasses.replace(cfg, moves="0,10,0;0,0,2.3", steps=60)
    moves = parse_moves(cfg.moves)
    setup = AlignmentSetup(garment=cfg.garment, spacing=cfg.spacing, num_substeps=cfg.substeps)
    setup = setup.quick() if cfg.quick else setup
    _, scene, params, _ = setup_cell(setup)
    taught = taught_state(setup)
    run = jax.jit(
        jax.vmap(lambda m: print_response(scene, params, taught, m, cfg.steps, setup.num_substeps))
    )
    answers, valid = (np.asarray(a) for a in run(jnp.asarray(moves)))
    answers = np.where(valid[:, None], answers.astype(np.float64), np.nan)
    if not valid.all():
        print(f"{int((~valid).sum())} moves left the marks degenerate (no fit): NaN below")
    ratio = transmission(moves, answers)
    head = f"{setup.garment}, {setup.spacing * 100:g} cm mesh, {cfg.steps} steps"
    print(f"\n{head}: the print's rigid motion about the grasps' midpoint after one rigid move")
    print("   tools: dx mm  dy mm  dth deg |  print: dx mm  dy mm  dth deg | transmission")
    for m, a, r in zip(moves, answers, ratio, strict=True):
        print(f"        {1e3 * m[0]:6.1f} {1e3 * m[1]:6.1f} {np.degrees(m[2]):7.2f}  |"
              f"        {1e3 * a[0]:6.2f} {1e3 * a[1]:6.2f} {np.degrees(a[2]):7.3f}  |"
              f" {'-' if r is None else f'{r:.2f}'}")  # fmt: skip
    doc = {"config": dataclasses.asdict(cfg), "moves": moves.tolist(),
           "print_motion": [None if np.isnan(a).any() else a.tolist() for a in answers],
           "transmission": ratio}  # fmt: skip
    write_json(cfg.out, doc)
    return doc


if __name__ == "__main__":
    enable_compilation_cache()
    main(parse_config(Config, __doc__))
