"""Which starts end in the tail: final RMSE by the sign of the start's sideways offset
and turn (docs/paper_results.md, "Which starts end in the tail").

A sideways move of the hem turns the print as well (it swings about a point far
toward the collar). When a start is shifted and turned the same way (y and angle of
one sign), taking out the shift turns the print further; with opposite signs it takes
part of the turn out too. This script splits the trials of finished runs by that sign
(the starts come from ``--seed``, as every runner draws them, `trial_starts`) and
prints, per run and class, the median / p95 of the final feature RMSE, the share under
2 and 4 mm, the Mann-Whitney p between the classes and Spearman's rho between the
start's y x angle and the final RMSE.

It also splits the trials by how far into the start range their start lies
(`start_sizes`: within 0.75 or 0.5 of the range on every axis), and gives each
start's coupled floor (`print_metrics.coupled_floor_xy`): the least
RMSE of the print marks if x were free and every mm the print travels along y turned
it by ``--turn-deg-per-mm`` (0.17 measured, docs/paper_results.md), and how the final
RMSE follows it (Spearman's rho, the median of final minus floor).

Runs are ``FILE[:RUN]``: a record of ``experiments/models/`` with ``runs`` (every run
without ``:RUN``), a ``print_floor.py`` result, or an ``alignment.py`` result (its rows).

    python experiments/start_classes.py --records models/print_floor_2cm_100_passes_h200.json
    python experiments/start_classes.py --records /tmp/pf/print_floor.json --seed 0
"""

from __future__ import annotations

import dataclasses
import inspect
import json

import jax
import numpy as np
from _timing import parse_config, write_json  # experiments/_timing.py

from s2g_jax.sim import tshirt_mesh
from s2g_jax.sim.closed_loop import random_start_offset, trial_starts
from s2g_jax.sim.print_metrics import coupled_floor_xy
from s2g_jax.stats import mann_whitney_u, spearman_rho


@dataclasses.dataclass
class Config:
    records: tuple[str, ...] = ("models/print_floor_2cm_100_passes_h200.json",)
    seed: int = 0
    garment: str = "M-short"  # whose print marks the coupled floor uses
    turn_deg_per_mm: float = 0.17  # the print's turn per mm it travels sideways
    out: str = ""  # JSON of the table; empty: print only


def final_rmse(spec: str) -> tuple[dict[str, np.ndarray], int | None]:
    """{run name: final RMSE per trial (mm)} of one ``FILE[:RUN]``, and the seed its
    ``config`` says the trials were drawn with (None where it does not say: the older
    records name theirs in ``what``)."""
    path, _, only = spec.partition(":")

    def rows(name, v):  # one run's entry -> {name: per-trial list}
        if "per_trial" in v:  # print_floor records
            return {name: v["per_trial"]["rmse_mm"]}
        if isinstance(v["rmse_mm"], dict):  # alignment.py: its rows
            return {f"{name}/{r}" if name else r: x for r, x in v["rmse_mm"].items()}
        return {name: v["rmse_mm"]}  # compare_runs.py rows

    try:
        with open(path) as f:
            doc = json.load(f)
        if "runs" in doc:  # a record: named runs, or compare_runs.py's list of rows
            runs = doc["runs"]
            runs = {r["row"]: r for r in runs} if isinstance(runs, list) else runs
            got = {k: x for name, v in runs.items() for k, x in rows(name, v).items()}
        elif "report" in doc:  # print_floor.py: one run, trial i -> rmse_mm
            n = sum(k.startswith("trial ") for k in doc["report"])
            got = {path: [doc["report"][f"trial {i}"]["rmse_mm"] for i in range(n)]}
        else:  # alignment.py
            got = rows("", doc)
        got = {k: np.asarray(v, np.float64).reshape(-1) for k, v in got.items()}
        config = doc.get("config")
        seed = config.get("seed") if isinstance(config, dict) else None
        seed = None if seed is None else int(seed)
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"{spec}: no per-trial RMSE in it ({type(e).__name__}: {e})") from None
    if only:
        if only not in got:
            raise SystemExit(f"{spec}: no run {only!r}; it has {sorted(got)}")
        got = {only: got[only]}
    return got, seed


def coupled_floors(offsets: np.ndarray, garment: str, turn_deg_per_mm: float) -> np.ndarray:
    """(N,) mm: `coupled_floor_xy` of each start (offsets (N, 3), m and rad) for the
    print marks of ``garment``'s flat pattern."""
    size, _, sleeves = garment.partition("-")
    mesh = tshirt_mesh(size, sleeves == "long")
    marks = 1000 * np.asarray(mesh.feature_points(mesh.flat))[:, :2]
    k = np.deg2rad(turn_deg_per_mm)
    mm = np.asarray(offsets, np.float64) * np.array([1000.0, 1000.0, 1.0])
    floor = jax.vmap(coupled_floor_xy, (0, None, None))(mm, marks, k)
    return np.asarray(floor, np.float64)


#: the fractions of the start range `start_size_table` splits the trials at
SIZE_LIMITS = (1.0, 0.75, 0.5)


def start_sizes(offsets: np.ndarray) -> np.ndarray:
    """(N,) how far into `random_start_offset`'s range each start (N, 3) lies: the
    largest of x / max_shift_x, |y| / max_shift_y and |angle| / max_angle (1 at the
    range's edge on some axis)."""
    ranges = [inspect.signature(random_start_offset).parameters[k].default
              for k in ("max_shift_x", "max_shift_y", "max_angle")]  # fmt: skip
    return np.max(np.abs(np.asarray(offsets, np.float64)) / np.asarray(ranges), axis=1)


def start_size_table(rmse: np.ndarray, sizes: np.ndarray) -> dict:
    """Median / p95 of ``rmse`` (N,) mm over the starts whose `start_sizes` are at most
    each of `SIZE_LIMITS`: does a smaller start end nearer the goal?"""
    out = {}
    for lim in SIZE_LIMITS:
        x = rmse[sizes <= lim]
        out[f"{lim:g}"] = {
            "trials": int(x.size),
            "median_mm": float(np.median(x)) if x.size else float("nan"),
            "p95_mm": float(np.percentile(x, 95)) if x.size else float("nan"),
        }
    return out


def class_table(rmse: np.ndarray, offsets: np.ndarray, floor: np.ndarray) -> dict:
    """The classes of one run: ``rmse`` (N,) mm against the starts' ``offsets`` (N, 3)
    and their coupled floors (N,) mm."""
    y, angle = offsets[:, 1], offsets[:, 2]
    same = np.sign(y) == np.sign(angle)
    row = {}
    for name, m in (("same sign", same), ("opposite signs", ~same)):
        x = rmse[m]
        row[name] = {
            "trials": int(m.sum()),
            "median_mm": float(np.median(x)) if x.size else float("nan"),
            "p95_mm": float(np.percentile(x, 95)) if x.size else float("nan"),
            "under_2mm": float(np.mean(x < 2.0)) if x.size else float("nan"),
            "under_4mm": float(np.mean(x < 4.0)) if x.size else float("nan"),
        }
    both = same.any() and (~same).any()
    row["mann_whitney_p"] = mann_whitney_u(rmse[same], rmse[~same])[1] if both else float("nan")
    row["spearman_rho"], row["spearman_p"] = spearman_rho(y * angle, rmse)
    row["floor_rho"], row["floor_p"] = spearman_rho(floor, rmse)
    row["final_minus_floor_median_mm"] = float(np.median(rmse - floor))
    row["by_start_size"] = start_size_table(rmse, start_sizes(offsets))
    return row


def main(cfg: Config) -> dict:
    runs = {}
    for spec in cfg.records:
        got, seed = final_rmse(spec)
        runs.update(got)
        if seed is not None and seed != cfg.seed:
            raise SystemExit(f"{spec}: its trials are of seed {seed}; pass --seed {seed}")
    largest = max(len(v) for v in runs.values())
    offsets = np.asarray(trial_starts(cfg.seed, largest)[0], np.float64)
    floor = coupled_floors(offsets, cfg.garment, cfg.turn_deg_per_mm)
    table = {name: class_table(x, offsets[: len(x)], floor[: len(x)]) for name, x in runs.items()}
    print(f"final RMSE by the start's y and turn (seed {cfg.seed}): median / p95 mm, "
          "share < 2 / < 4 mm")  # fmt: skip
    head = "| run | one sign (n) | opposite signs (n) | Mann-Whitney p | rho(y x angle, RMSE) |"
    print(head + "\n|---|---|---|---|---|")
    for name, row in table.items():
        cells = [
            f"{c['median_mm']:.2f} / {c['p95_mm']:.2f}, {c['under_2mm']:.2f} / "
            f"{c['under_4mm']:.2f} ({c['trials']})"
            for c in (row["same sign"], row["opposite signs"])
        ]
        print(f"| {name} | {cells[0]} | {cells[1]} | {row['mann_whitney_p']:.2g} | "
              f"{row['spearman_rho']:.2f} (p {row['spearman_p']:.1g}) |")  # fmt: skip
    print(f"\ncoupled floor of the {largest} starts ({cfg.garment}, {cfg.turn_deg_per_mm} deg "
          f"per mm): median {np.median(floor):.2f}, p95 {np.percentile(floor, 95):.2f}, "
          f"max {floor.max():.2f} mm; under 2 / 4 mm: {np.mean(floor < 2):.2f} / "
          f"{np.mean(floor < 4):.2f}")  # fmt: skip
    print("| run | rho(floor, RMSE) | median of final - floor (mm) |\n|---|---|---|")
    for name, row in table.items():
        print(f"| {name} | {row['floor_rho']:.2f} (p {row['floor_p']:.1g}) | "
              f"{row['final_minus_floor_median_mm']:.2f} |")  # fmt: skip
    print("\nfinal RMSE of the starts within a share of the start range on every axis "
          "(`start_sizes`): median / p95 mm (n)")  # fmt: skip
    print("| run | " + " | ".join(f"within {lim:g}" for lim in SIZE_LIMITS) + " |")
    print("|---|" + "---|" * len(SIZE_LIMITS))
    for name, row in table.items():
        cells = [f"{c['median_mm']:.2f} / {c['p95_mm']:.2f} ({c['trials']})"
                 for c in row["by_start_size"].values()]  # fmt: skip
        print(f"| {name} | " + " | ".join(cells) + " |")
    if cfg.out:
        floors = {"per_start_mm": floor.tolist()}
        write_json(cfg.out, {"config": dataclasses.asdict(cfg), "table": table,
                             "coupled_floor": floors})  # fmt: skip
    return table


if __name__ == "__main__":
    main(parse_config(Config, __doc__))
