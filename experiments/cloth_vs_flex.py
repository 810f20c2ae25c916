"""XPBD cloth against MuJoCo C flex on the same square cloth, draped and dragged.

A square of cloth lies over the platen (overhanging its long edges), two corners
held. It settles, then the two held corners are dragged along -x with a
minimum-jerk profile and held again. The same scene runs in MuJoCo C (flexcomp grid,
elasticity, discrete integrator, ``connect`` equalities to mocap bodies) and in
`s2g_jax.sim.cloth`; the table compares vertex positions after settling and after
the drag, plus stretch and board penetration for both.

    python experiments/cloth_vs_flex.py --n 21 --settle 1.5 --drag 1.0
    python experiments/cloth_vs_flex.py --distance 0 --distance-y 0.04  # a sideways drag

Both runs also report the rigid in-plane motion (shift and turn, 2D Kabsch) of two
patches from the settled state to the dragged one: the middle of the square and its
far end (the edge opposite the held corners). A sideways drag of the held edge that
leaves the far end stuck by friction turns the middle about it; this checks the
shirt's swing on the board (docs/paper_results.md) against MuJoCo's contact model.
"""

from __future__ import annotations

import argparse
import dataclasses

import jax
import jax.numpy as jnp
import mujoco
import numpy as np
from _timing import write_json  # experiments/_timing.py

from s2g_jax.sim import ClothParams, ClothState, Pins, board_distance, build_cloth, cloth_step
from s2g_jax.sim.arms import min_jerk
from s2g_jax.sim.print_metrics import rigid_offset_xy


@dataclasses.dataclass
class Config:
    n: int = 21  # vertices per side
    side: float = 0.5  # m
    settle: float = 1.5  # s
    drag: float = 1.0  # s
    hold: float = 0.5  # s
    long_run: float = 60.0  # s, XPBD only: held still this long after the drag
    distance: float = 0.10  # m, drag along -x
    distance_y: float = 0.0  # m, drag along +y (sideways) at the same time
    friction: float = 0.4
    young: float = 3e6  # Pa (MuJoCo elasticity)
    thickness: float = 0.0007  # m (MuJoCo elasticity)
    mj_timestep: float = 1 / 480
    substeps: int = 8  # XPBD substeps per 1/240 s
    distance_passes: int = 1  # XPBD Gauss-Seidel passes per substep
    bend_compliance: float = 1.0  # XPBD (m/N)
    out: str = ""


def flex_xml(cfg: Config) -> str:
    sp = cfg.side / (cfg.n - 1)
    h = cfg.side / 2
    return f"""<mujoco>
<option timestep="{cfg.mj_timestep}" integrator="discrete" solver="CG" iterations="100"/>
<worldbody>
 <geom name="platen" type="box" size="0.29 0.14 0.01" pos="0 0 -0.01" friction="{cfg.friction}"/>
 <body name="hold_left" mocap="true" pos="{-h} {h} 0.02"/>
 <body name="hold_right" mocap="true" pos="{-h} {-h} 0.02"/>
 <flexcomp name="cloth" type="grid" count="{cfg.n} {cfg.n} 1" spacing="{sp} {sp} {sp}"
           pos="0 0 0.02" radius="0.003" dim="2" mass="{0.17 * cfg.side**2}">
   <contact condim="3" friction="{cfg.friction}" selfcollide="none"/>
   <elasticity young="{cfg.young}" poisson="0.2" thickness="{cfg.thickness}"
               damping="0.0001" elastic2d="both"/>
 </flexcomp>
</worldbody>
<equality>
 <connect body1="cloth_{cfg.n - 1}" body2="hold_left" anchor="0 0 0"/>
 <connect body1="cloth_0" body2="hold_right" anchor="0 0 0"/>
</equality>
</mujoco>"""


def grid_faces(n: int) -> np.ndarray:
    """Triangles of MuJoCo's grid vertex order (index = i * n + j, x index i)."""
    f = []
    for i in range(n - 1):
        for j in range(n - 1):
            a, b, c, d = i * n + j, (i + 1) * n + j, (i + 1) * n + j + 1, i * n + j + 1
            f += [(a, b, c), (a, c, d)] if (i + j) % 2 == 0 else [(a, b, d), (b, c, d)]
    return np.asarray(f)


def held_targets(cfg: Config, t: float, start: np.ndarray) -> np.ndarray:
    s = float(min_jerk(jnp.asarray(t - cfg.settle), cfg.drag)) if t > cfg.settle else 0.0
    return start + s * np.array([-cfg.distance, cfg.distance_y, 0.0])


def run_mujoco(cfg: Config, snapshots: list[float]):
    """Flex run: vertex positions at the snapshot times, and the held vertices'
    trajectory sampled every 1/240 s (MuJoCo's connect equalities are soft, so
    the XPBD pins follow where flex's held vertices actually went)."""
    m = mujoco.MjModel.from_xml_string(flex_xml(cfg))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    start = d.mocap_pos.copy()
    held = np.array([cfg.n - 1, 0])
    per = round((1 / 240) / cfg.mj_timestep)
    out, traj = {}, []
    total = max(snapshots)
    for k in range(round(total / cfg.mj_timestep)):
        t = (k + 1) * cfg.mj_timestep
        d.mocap_pos[:] = held_targets(cfg, t, start)
        mujoco.mj_step(m, d)
        if (k + 1) % per == 0:
            traj.append(d.flexvert_xpos[held].copy())
        for s in snapshots:
            if abs(t - s) < cfg.mj_timestep / 2:
                out[s] = d.flexvert_xpos.copy()
    return out, np.asarray(traj)


def run_xpbd(cfg: Config, x0: np.ndarray, held_traj: np.ndarray, snapshots: list[float]):
    """XPBD run with the two held vertices following held_traj (K, 2, 3) at 1/240 s."""
    n = cfg.n
    model = build_cloth(x0, grid_faces(n), density=0.17).replace(
        distance_passes=cfg.distance_passes
    )
    params = ClothParams(friction=cfg.friction, bend_compliance=cfg.bend_compliance)
    held = jnp.array([n - 1, 0])
    dt = 1 / 240
    step = jax.jit(
        lambda s, tgt: cloth_step(
            model, params, s, Pins(held, tgt, jnp.ones(2, bool)), dt, cfg.substeps
        )
    )
    state = ClothState(jnp.asarray(x0, jnp.float32), jnp.zeros(x0.shape, jnp.float32))
    out, k = {}, 0
    for s in sorted(snapshots):
        while (k + 1) * dt <= s + 1e-9:
            state = step(state, jnp.asarray(held_traj[k], jnp.float32))
            k += 1
        out[s] = np.asarray(state.x)
    return out, model, params


def stretch(x: np.ndarray, faces: np.ndarray, rest: np.ndarray) -> float:
    e = np.unique(
        np.sort(np.concatenate([faces[:, [0, 1]], faces[:, [1, 2]], faces[:, [2, 0]]]), 1), axis=0
    )
    d = np.linalg.norm(x[e[:, 0]] - x[e[:, 1]], axis=1)
    r = np.linalg.norm(rest[e[:, 0]] - rest[e[:, 1]], axis=1)
    return float(np.max(d / r - 1))


def patch_masks(x0: np.ndarray, side: float) -> dict[str, np.ndarray]:
    """Vertex masks of the square's middle and of its far end (x near +side / 2, the
    edge opposite the held corners), each a sixth of the side from its centre line."""
    r = side / 6
    mid_y = np.abs(x0[:, 1]) < r
    return {"middle": mid_y & (np.abs(x0[:, 0]) < r), "far end": mid_y & (x0[:, 0] > side / 2 - r)}


def patch_motion(before: np.ndarray, after: np.ndarray) -> tuple[float, float, float]:
    """(dx mm, dy mm, turn deg): the rigid in-plane motion of a patch (N, 3)."""
    dx, dy, th = np.asarray(rigid_offset_xy(jnp.asarray(before), jnp.asarray(after)))
    return 1e3 * float(dx), 1e3 * float(dy), float(np.degrees(th))


def main(cfg: Config) -> list[dict]:
    t_settle, t_end = cfg.settle, cfg.settle + cfg.drag + cfg.hold
    m = mujoco.MjModel.from_xml_string(flex_xml(cfg))
    d = mujoco.MjData(m)
    mujoco.mj_forward(m, d)
    x0 = d.flexvert_xpos.copy()
    ref, held_traj = run_mujoco(cfg, [t_settle, t_end])
    ours, _, params = run_xpbd(cfg, x0, held_traj, [t_settle, t_end])
    faces = grid_faces(cfg.n)
    rows = []
    for name, t in (("settled", t_settle), ("dragged", t_end)):
        a, b = ours[t], ref[t]
        dist = np.linalg.norm(a - b, axis=1)
        sdf = np.asarray(board_distance(params, jnp.asarray(a))[0])
        rows.append(
            {
                "phase": name,
                "time_s": t,
                "mean_mm": 1e3 * float(dist.mean()),
                "max_mm": 1e3 * float(dist.max()),
                "stretch_xpbd": stretch(a, faces, x0),
                "stretch_flex": stretch(b, faces, x0),
                "xpbd_min_board_distance_mm": 1e3 * float(sdf.min()),
                "finite": bool(np.isfinite(a).all()),
            }
        )
    print(f"square cloth {cfg.n}x{cfg.n}, {cfg.side} m, friction {cfg.friction}: XPBD vs flex")
    head = ("phase", "t (s)", "mean (mm)", "max (mm)", "stretch xpbd", "stretch flex", "sdf (mm)")
    print(f"{head[0]:8s} " + " ".join(f"{h:>12s}" for h in head[1:]))
    for r in rows:
        vals = (r["time_s"], r["mean_mm"], r["max_mm"], 100 * r["stretch_xpbd"])
        vals += (100 * r["stretch_flex"], r["xpbd_min_board_distance_mm"])
        print(f"{r['phase']:8s} " + " ".join(f"{v:12.2f}" for v in vals))
    masks = patch_masks(x0, cfg.side)
    print("rigid in-plane motion, settled -> dragged: dx mm, dy mm, turn deg")
    motion = {}
    for sim, runs in (("xpbd", ours), ("flex", ref)):
        for name, m_ in masks.items():
            mv = patch_motion(runs[t_settle][m_], runs[t_end][m_])
            motion[f"{sim} {name}"] = mv
            print(f"  {sim:5s} {name:8s} {mv[0]:8.2f} {mv[1]:8.2f} {mv[2]:8.3f}")
    rows.append({"phase": "patch_motion", **{k: list(v) for k, v in motion.items()}})
    # Long run (XPBD only): hold the final pose for long_run seconds; energy must settle.
    tail = np.repeat(held_traj[-1:], round(cfg.long_run * 240), axis=0)
    t_long = t_end + cfg.long_run
    long_x, _, _ = run_xpbd(cfg, x0, np.concatenate([held_traj, tail]), [t_long])
    lx = long_x[t_long]
    sdf = np.asarray(board_distance(params, jnp.asarray(lx))[0])
    drift = 1e3 * float(np.linalg.norm(lx - ours[t_end], axis=1).max())
    print(
        f"XPBD after {cfg.long_run:.0f} s more: finite {bool(np.isfinite(lx).all())}, stretch "
        f"{100 * stretch(lx, faces, x0):.2f}%, min board distance {1e3 * sdf.min():.2f} mm, "
        f"largest drift since the drag {drift:.1f} mm"
    )
    rows.append(
        {
            "phase": "long",
            "time_s": t_long,
            "stretch_xpbd": stretch(lx, faces, x0),
            "xpbd_min_board_distance_mm": 1e3 * float(sdf.min()),
            "drift_mm": drift,
            "finite": bool(np.isfinite(lx).all()),
        }
    )
    if cfg.out:
        write_json(cfg.out, {"config": dataclasses.asdict(cfg), "rows": rows})
    return rows


def parse(argv=None) -> Config:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    for f in dataclasses.fields(Config):
        p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    return Config(**vars(p.parse_args(argv)))


if __name__ == "__main__":
    main(parse())
