"""Batched gain tuning: random search over the servo's gains and tolerances on
simulated closed-loop trials, the Pareto front of final error against regional
loops, and the chosen gains written for the controller (`s2g tune`).

Every candidate runs the same trial starts (common random numbers), so candidates
differ only by their gains. Candidates x trials are flattened into batches of one
jit/vmap call each; gains are traced, so the whole search compiles once. The search
state is saved atomically after every batch and a rerun resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax.servo.controller import ServoParams
from s2g_jax.servo.gains import save_gains
from s2g_jax.sim.closed_loop import AlignmentSetup, TrialConfig, alignment_trials, trial_starts


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """What to search and on which trials (ranges are (low, high); the epsilons are
    sampled log-uniformly, the rest uniformly; k_max is drawn in [k_min, high])."""

    garment: str = "M-short"
    method: str = "hierarchical"
    regions: str = "paper"
    candidates: int = 256
    trials_per_candidate: int = 4
    batch_size: int = 256
    seed: int = 0
    spacing: float = 0.04
    num_ticks: int = 40
    steps_per_tick: int = 180
    num_substeps: int = 8
    dress_steps: int = 120
    k_min: tuple[float, float] = (0.2, 1.5)
    k_max: tuple[float, float] = (0.5, 3.0)
    epsilon_trans: tuple[float, float] = (0.002, 0.03)
    epsilon_rot: tuple[float, float] = (0.005, 0.05)
    tolerance_trans: tuple[float, float] = (0.001, 0.004)
    tolerance_rot: tuple[float, float] = (0.003, 0.02)
    max_inner_ticks: int = 8
    stall_ratio: float = float("inf")

    def __post_init__(self) -> None:
        if self.candidates < 1 or self.trials_per_candidate < 1 or self.batch_size < 1:
            raise ValueError("candidates, trials_per_candidate and batch_size must be positive")
        for name in (
            "k_min",
            "k_max",
            "epsilon_trans",
            "epsilon_rot",
            "tolerance_trans",
            "tolerance_rot",
        ):
            lo, hi = getattr(self, name)
            if not 0 < lo <= hi:
                raise ValueError(f"{name} range must satisfy 0 < low <= high, got {(lo, hi)}")
        if self.k_min[1] > self.k_max[1]:
            raise ValueError("the k_min range must not reach above the k_max range")


def sample_candidates(key: jax.Array, cfg: TuneConfig) -> ServoParams:
    """``cfg.candidates`` random gain sets, as one ServoParams with a leading axis."""
    n = cfg.candidates
    u = jax.random.uniform(key, (6, n))

    def lin(r, x):
        return r[0] + (r[1] - r[0]) * x

    def log(r, x):
        return jnp.exp(lin((np.log(r[0]), np.log(r[1])), x))

    k_min = lin(cfg.k_min, u[0])
    k_max = jnp.maximum(cfg.k_max[0], k_min + (cfg.k_max[1] - k_min) * u[1])
    e_t, e_r = log(cfg.epsilon_trans, u[2]), log(cfg.epsilon_rot, u[3])
    t_t, t_r = lin(cfg.tolerance_trans, u[4]), lin(cfg.tolerance_rot, u[5])
    return ServoParams(
        k_min=k_min,
        k_max=k_max,
        epsilon=jnp.stack([e_t, e_t, e_r], -1),
        tolerance=jnp.stack([t_t, t_t, t_r], -1),
        max_regional_loops=jnp.full((n,), 10, jnp.int32),
        max_inner_ticks=jnp.full((n,), cfg.max_inner_ticks, jnp.int32),
        stall_ratio=jnp.full((n,), cfg.stall_ratio, jnp.float32),
    )


def pareto_front(error: np.ndarray, cost: np.ndarray) -> np.ndarray:
    """(N,) bool, the points no other point beats in both error and cost (both
    minimised; a point is beaten by one at most as large in both and smaller in one).
    Non-finite points are never on the front."""
    e = np.asarray(error, np.float64)
    c = np.asarray(cost, np.float64)
    ok = np.isfinite(e) & np.isfinite(c)
    front = np.zeros(e.shape, bool)
    for i in np.nonzero(ok)[0]:
        beats = ok & (e <= e[i]) & (c <= c[i]) & ((e < e[i]) | (c < c[i]))
        front[i] = not np.any(beats)
    return front


def _save_npz(path: str, **arrays) -> None:
    fd, tmp = tempfile.mkstemp(dir=os.path.dirname(os.path.abspath(path)), suffix=".tmp.npz")
    os.close(fd)
    np.savez(tmp, **arrays)
    os.replace(tmp, path)


def tune(
    cfg: TuneConfig,
    out: str,
    progress: bool = True,
    stop_after: int | None = None,
    config: TrialConfig | None = None,
) -> dict:
    """Run (or resume) the search in folder ``out``; returns the summary it writes.

    Writes ``out/search.npz`` (state after each batch), ``out/summary.json`` (the
    Pareto front and the chosen gains) and ``out/gains.json`` (`load_gains` reads
    it). A folder holding a search of another configuration is refused.
    ``stop_after`` stops after that many batches (to test resuming).
    """
    from tqdm.auto import tqdm

    os.makedirs(out, exist_ok=True)
    cfg_json = json.dumps(dataclasses.asdict(cfg), sort_keys=True)
    state_path = os.path.join(out, "search.npz")
    n_c, n_t = cfg.candidates, cfg.trials_per_candidate
    total = n_c * n_t
    rmse = np.full(total, np.nan)
    loops = np.full(total, np.nan)
    aligned = np.zeros(total, bool)
    done = 0
    if os.path.exists(state_path):
        try:
            with np.load(state_path) as z:
                saved_cfg = str(z["config"])
                if saved_cfg != cfg_json:
                    raise ValueError(
                        f"{out} holds a search with another configuration; use a new folder"
                    )
                done = int(z["done"])
                rmse, loops, aligned = z["rmse"].copy(), z["loops"].copy(), z["aligned"].copy()
        except (OSError, KeyError, EOFError) as e:  # a corrupt state: start over
            print(f"warning: {state_path} unreadable ({e}); starting the search again")
            done = 0
    cands = sample_candidates(jax.random.PRNGKey(cfg.seed + 1), cfg)
    offsets, keys = trial_starts(cfg.seed, n_t)
    setup = AlignmentSetup(
        garment=cfg.garment,
        method=cfg.method,
        regions=cfg.regions,
        spacing=cfg.spacing,
        num_ticks=cfg.num_ticks,
        steps_per_tick=cfg.steps_per_tick,
        num_substeps=cfg.num_substeps,
        free_steps=cfg.dress_steps,
        held_steps=cfg.dress_steps,
    )
    run = alignment_trials(setup) if done < total else None
    config = TrialConfig() if config is None else config
    bar = tqdm(total=total, initial=done, desc="tune", disable=not progress)
    batches = 0
    while done < total and (stop_after is None or batches < stop_after):
        idx = np.minimum(np.arange(done, done + cfg.batch_size), total - 1)
        c, t = idx // n_t, idx % n_t
        params = jax.tree.map(lambda a, c=c: a[c], cands)
        res = run(offsets[t], keys[t], params, config)
        hi = min(total, done + cfg.batch_size)
        m = hi - done
        rmse[done:hi], loops[done:hi] = res["rmse"][:m], res["loops"][:m]
        aligned[done:hi] = res["aligned"][:m]
        done = hi
        batches += 1
        _save_npz(state_path, config=cfg_json, done=done, rmse=rmse, loops=loops, aligned=aligned)
        bar.update(m)
    bar.close()
    if done < total:
        return {"done": done, "total": total}
    per_rmse = rmse.reshape(n_c, n_t)
    # A trial whose RMSE is not finite counts as the worst possible outcome.
    per_rmse = np.where(np.isfinite(per_rmse), per_rmse, np.inf)
    med = np.median(per_rmse, axis=1)
    mean_loops = np.mean(loops.reshape(n_c, n_t), axis=1)
    share = np.mean(aligned.reshape(n_c, n_t), axis=1)
    front = pareto_front(med, mean_loops)
    order = np.nonzero(front)[0]
    best = int(order[np.lexsort((mean_loops[order], med[order]))[0]])
    chosen = jax.tree.map(lambda a: a[best], cands)
    rows = [
        {
            "candidate": int(i),
            "median_rmse_mm": float(med[i] * 1000),
            "mean_loops": float(mean_loops[i]),
            "aligned_share": float(share[i]),
            "k_min": float(cands.k_min[i]),
            "k_max": float(cands.k_max[i]),
            "epsilon": np.asarray(cands.epsilon[i]).tolist(),
            "tolerance": np.asarray(cands.tolerance[i]).tolist(),
        }
        for i in order[np.argsort(mean_loops[order])]
    ]
    summary = {
        "config": json.loads(cfg_json),
        "trials": total,
        "front": rows,
        "chosen": int(best),
        "all_median_rmse_mm": (med * 1000).tolist(),
        "all_mean_loops": mean_loops.tolist(),
    }
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    save_gains(
        os.path.join(out, "gains.json"),
        chosen,
        chosen_by="lowest median feature RMSE on the Pareto front of RMSE vs regional loops",
        median_rmse_mm=float(med[best] * 1000),
        mean_loops=float(mean_loops[best]),
        garment=cfg.garment,
        trials_per_candidate=n_t,
    )
    return summary
