"""Dressed T-shirts: settle random dressed states per garment and report their quality.

For each garment (size, sleeve) and random in-plane offset, wraps the shirt on the
board, lets it drape, grasps the hem and settles again, then prints edge stretch
percentiles, the share of edges stretched over 5 %, the closest approach to the
board, kinetic energy and the feature points' height; one picture per garment.

    python experiments/dressed_states.py --garments M S XL-long --trials 2 --out outputs/dressed
"""

from __future__ import annotations

import argparse
import dataclasses
import os

import jax
import jax.numpy as jnp
import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from s2g_jax.sim import (
    ClothParams,
    board_distance,
    build_cloth,
    dress,
    edge_stretch,
    grasp_vertices,
    kinetic_energy,
    random_offset,
    tshirt_mesh,
)


@dataclasses.dataclass
class Config:
    garments: tuple[str, ...] = ("M", "S", "XL-long")
    trials: int = 2
    seed: int = 0
    pull: float = 0.02
    free_steps: int = 120
    held_steps: int = 120
    out: str = "outputs/dressed"


def picture(mesh, x: np.ndarray, path: str, title: str) -> None:
    fig = plt.figure(figsize=(9, 5))
    ax = fig.add_subplot(projection="3d")
    ax.plot_trisurf(x[:, 0], x[:, 1], x[:, 2], triangles=mesh.faces, color="tab:blue", alpha=0.6)
    for s in mesh.seams:
        p = x[s.path]
        ax.plot(p[:, 0], p[:, 1], p[:, 2], color="k", lw=0.8)
    f = mesh.feature_points(x)
    ax.scatter(f[:, 0], f[:, 1], f[:, 2], color="red", s=20)
    ax.set_box_aspect((1.2, 1.0, 0.6))
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_zlabel("z (m)")
    ax.set_title(title)
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)


def main(cfg: Config) -> list[dict]:
    os.makedirs(cfg.out, exist_ok=True)
    params = ClothParams()
    rows = []
    key = jax.random.PRNGKey(cfg.seed)
    for g in cfg.garments:
        size, _, sleeve = g.partition("-")
        mesh = tshirt_mesh(size, long_sleeve=sleeve == "long")
        model = build_cloth(mesh.flat, mesh.faces, layer_pairs=mesh.layer_pairs)
        grasp_ids = grasp_vertices(mesh)
        run = jax.jit(
            lambda off, model=model, mesh=mesh, grasp_ids=grasp_ids: dress(
                model, params, mesh, grasp_ids, off, cfg.pull, cfg.free_steps, cfg.held_steps
            )
        )
        for t in range(cfg.trials):
            key, sub = jax.random.split(key)
            off = random_offset(sub) if t else jnp.zeros(3)
            state, _, _ = run(off)
            x = np.asarray(state.x)
            r = np.asarray(edge_stretch(model, state.x)).ravel()
            r = r[np.isfinite(r)]
            sdf = np.asarray(board_distance(params, state.x)[0])
            feat = mesh.feature_points(x)
            rows.append(
                {
                    "garment": g,
                    "offset": np.asarray(off).round(3).tolist(),
                    "vertices": mesh.num_vertices,
                    "stretch_p50": float(np.percentile(r, 50)),
                    "stretch_p99": float(np.percentile(r, 99)),
                    "stretch_max": float(r.max()),
                    "over_5pct": float(np.mean(r > 0.05)),
                    "min_board_mm": 1e3 * float(sdf.min()),
                    "kinetic_J": float(kinetic_energy(model, state.v)),
                    "feature_z_mm": 1e3 * float(np.abs(feat[:, 2]).max()),
                    "finite": bool(np.isfinite(x).all()),
                }
            )
            if t == 0:
                picture(mesh, x, os.path.join(cfg.out, f"dressed_{g}.png"), f"dressed {g}")
    head = "garment   V     p50     p99     max   >5%   sdf(mm)  KE (J)   feat z(mm)"
    print(head)
    for r in rows:
        print(
            f"{r['garment']:8s} {r['vertices']:5d} {100 * r['stretch_p50']:6.2f}% "
            f"{100 * r['stretch_p99']:6.2f}% {100 * r['stretch_max']:6.1f}% "
            f"{100 * r['over_5pct']:5.2f}% {r['min_board_mm']:7.2f} {r['kinetic_J']:8.1e} "
            f"{r['feature_z_mm']:8.2f}"
        )
    return rows


def parse(argv=None) -> Config:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--garments", nargs="+", default=list(Config.garments))
    for f in dataclasses.fields(Config):
        if f.name != "garments":
            p.add_argument(f"--{f.name.replace('_', '-')}", type=type(f.default), default=f.default)
    a = vars(p.parse_args(argv))
    a["garments"] = tuple(a["garments"])
    return Config(**a)


if __name__ == "__main__":
    main(parse())
