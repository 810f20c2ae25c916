"""Batched gain tuning: random search over the servo's gains and tolerances on
simulated closed-loop trials, the Pareto front of final error against regional
loops, and the chosen gains written for the controller (`s2g tune`).

Every candidate runs the same trial starts (common random numbers), so candidates
differ only by their gains. The best of many candidates scored on a few trials is
flattered by luck (its own trials), so the ``finalists`` with the lowest search
median, and the default gains as a baseline, are run again on fresh validation
starts; the one with the lowest validation median is chosen and that median is what
gets reported. Candidates x trials are flattened into batches of one
jit/vmap call each; gains are traced, so the whole search compiles once. The search
state is saved atomically after every batch and a rerun resumes where it stopped.
"""

from __future__ import annotations

import dataclasses
import functools
import io
import json
import os

import jax
import jax.numpy as jnp
import numpy as np

from s2g_jax._io import NpzError, read_npz, write_atomic
from s2g_jax.servo.controller import ServoParams
from s2g_jax.servo.gains import save_gains
from s2g_jax.sim.closed_loop import AlignmentSetup, TrialConfig, alignment_trials, trial_starts


@dataclasses.dataclass(frozen=True)
class TuneConfig:
    """What to search and on which trials (ranges are (low, high); the epsilons are
    sampled log-uniformly, the rest uniformly; k_max is drawn in [k_min, high]).
    ``stall_ratio`` (`ServoParams.stall_ratio`) is a range too; (inf, inf) keeps the
    paper's loop, which never gives a stalled region up. ``swing_compensation``
    (`ServoParams.swing_compensation`) is a range in [0, 1]; the default (1, 1) keeps
    Eq. 17 in full."""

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
    stall_ratio: tuple[float, float] = (0.8, 1.0)
    swing_compensation: tuple[float, float] = (1.0, 1.0)
    finalists: int = 8
    validation_trials: int = 8
    # the cloth's distance pass (`AlignmentSetup.distance_pass`): it changes rounding
    # only, so it is not part of the search's identity (a search may resume with the
    # other one, e.g. on a GPU with "fused")
    distance_pass: str = "xla"

    def __post_init__(self) -> None:
        from s2g_jax.sim.cloth import check_distance_pass

        check_distance_pass(self.distance_pass)
        if self.candidates < 1 or self.trials_per_candidate < 1 or self.batch_size < 1:
            raise ValueError("candidates, trials_per_candidate and batch_size must be positive")
        if self.finalists < 1 or self.validation_trials < 1:
            raise ValueError("finalists and validation_trials must be positive")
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
        lo, hi = self.stall_ratio
        if not (0 < lo <= hi and (np.isfinite(hi) or lo == hi)):
            raise ValueError(
                f"stall_ratio range must satisfy 0 < low <= high, finite or (inf, inf); "
                f"got {(lo, hi)}"
            )
        if self.k_min[1] > self.k_max[1]:
            raise ValueError("the k_min range must not reach above the k_max range")
        lo, hi = self.swing_compensation
        if not 0 <= lo <= hi <= 1:
            raise ValueError(
                f"swing_compensation range must satisfy 0 <= low <= high <= 1, got {(lo, hi)}"
            )


def sample_candidates(key: jax.Array, cfg: TuneConfig) -> ServoParams:
    """``cfg.candidates`` random gain sets, as one ServoParams with a leading axis."""
    n = cfg.candidates
    u = jax.random.uniform(key, (7, n))

    def lin(r, x):
        return r[0] + (r[1] - r[0]) * x

    def log(r, x):
        return jnp.exp(lin((np.log(r[0]), np.log(r[1])), x))

    k_min = lin(cfg.k_min, u[0])
    k_max = jnp.maximum(cfg.k_max[0], k_min + (cfg.k_max[1] - k_min) * u[1])
    e_t, e_r = log(cfg.epsilon_trans, u[2]), log(cfg.epsilon_rot, u[3])
    t_t, t_r = lin(cfg.tolerance_trans, u[4]), lin(cfg.tolerance_rot, u[5])
    lo, hi = cfg.stall_ratio
    stall = jnp.full((n,), lo, jnp.float32) if lo == hi else lin(cfg.stall_ratio, u[6])
    # its own draw, so the other gains of a seed stay what they were before it existed
    lo, hi = cfg.swing_compensation
    u_s = jax.random.uniform(jax.random.fold_in(key, 1), (n,))
    swing = jnp.full((n,), lo, jnp.float32) if lo == hi else lin(cfg.swing_compensation, u_s)
    return ServoParams(
        k_min=k_min,
        k_max=k_max,
        epsilon=jnp.stack([e_t, e_t, e_r], -1),
        tolerance=jnp.stack([t_t, t_t, t_r], -1),
        max_regional_loops=jnp.full((n,), 10, jnp.int32),
        max_inner_ticks=jnp.full((n,), cfg.max_inner_ticks, jnp.int32),
        stall_ratio=stall,
        swing_compensation=swing,
        plant=jnp.broadcast_to(jnp.eye(3), (n, 3, 3)),
        plant_damping=jnp.zeros((n,), jnp.float32),
        plant_radius=jnp.full((n,), 0.1, jnp.float32),
        plant_rate=jnp.zeros((n,), jnp.float32),
        plant_min_move=jnp.full((n,), 0.002, jnp.float32),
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


def _read_state(path: str) -> dict | None:
    """The saved search state, or None (with a warning) when the file is damaged: not
    a zip archive, a bad member, or a missing entry; the search then starts over."""
    need = {"config"} | {f"{n}_{k}" for n in ("search", "val") for k in ("done", *_KEYS)}
    try:
        state = read_npz(path)
        if need - set(state):
            raise KeyError(f"no {sorted(need - set(state))}")
        return state
    except (NpzError, KeyError) as e:
        print(f"warning: {path} unreadable ({type(e).__name__}: {e}); starting the search again")
        return None


def _save_npz(path: str, **arrays) -> None:
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    write_atomic(path, buf.getvalue())


VALIDATION_SEED_OFFSET = 1_000_003
"""Validation trials are `trial_starts(seed + VALIDATION_SEED_OFFSET, n)`: other
starts than the search's ``trial_starts(seed, n)``."""

_KEYS = ("rmse", "loops", "aligned")


def _empty(n: int) -> dict[str, np.ndarray]:
    return {"rmse": np.full(n, np.nan), "loops": np.full(n, np.nan), "aligned": np.zeros(n, bool)}


def _run_stage(run, params, starts, arrays, per, done, name, cfg, config, save, bar, max_batches):
    """Fill ``arrays`` (flattened rows x ``per`` trials) from index ``done[name]`` in
    batches of ``cfg.batch_size``, advancing ``done[name]`` and calling ``save()``
    after each batch; returns the number of batches run."""
    offsets, keys = starts
    total, batches = arrays["rmse"].size, 0
    while done[name] < total and (max_batches is None or batches < max_batches):
        lo = done[name]
        idx = np.minimum(np.arange(lo, lo + cfg.batch_size), total - 1)
        row, trial = idx // per, idx % per
        res = run(offsets[trial], keys[trial], jax.tree.map(lambda a, r=row: a[r], params), config)
        hi = min(total, lo + cfg.batch_size)
        for k in _KEYS:
            arrays[k][lo:hi] = res[k][: hi - lo]
        bar.update(hi - lo)
        done[name], batches = hi, batches + 1
        save()
    return batches


def _per_row(arrays: dict, per: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median RMSE (a non-finite trial counts as the worst), mean loops, aligned share."""
    rmse = arrays["rmse"].reshape(-1, per)
    rmse = np.where(np.isfinite(rmse), rmse, np.inf)
    return (
        np.median(rmse, axis=1),
        np.mean(arrays["loops"].reshape(-1, per), axis=1),
        np.mean(arrays["aligned"].reshape(-1, per), axis=1),
    )


def _with_defaults(cands: ServoParams, rows: np.ndarray) -> ServoParams:
    """The candidates ``rows`` followed by the default `ServoParams` (leading axis)."""
    return jax.tree.map(
        lambda a, d: jnp.concatenate([a[rows], jnp.asarray(d, a.dtype)[None]]),
        cands,
        ServoParams(),
    )


def _row(params: ServoParams, i: int, **extra) -> dict:
    return {
        **extra,
        "k_min": float(params.k_min[i]),
        "k_max": float(params.k_max[i]),
        "epsilon": np.asarray(params.epsilon[i]).tolist(),
        "tolerance": np.asarray(params.tolerance[i]).tolist(),
        "stall_ratio": float(params.stall_ratio[i]),
        "swing_compensation": float(params.swing_compensation[i]),
    }


def tune(
    cfg: TuneConfig,
    out: str,
    progress: bool = True,
    stop_after: int | None = None,
    config: TrialConfig | None = None,
) -> dict:
    """Run (or resume) the search and its validation in folder ``out``; returns the
    summary it writes.

    Writes ``out/search.npz`` (state after each batch), ``out/summary.json`` (the
    Pareto front, the validated finalists and the choice) and ``out/gains.json``
    (`load_gains` reads it). A folder holding a search of another configuration is
    refused. ``stop_after`` stops after that many batches (to test resuming).
    """
    from tqdm.auto import tqdm

    os.makedirs(out, exist_ok=True)
    identity = {k: v for k, v in dataclasses.asdict(cfg).items() if k != "distance_pass"}
    cfg_json = json.dumps(identity, sort_keys=True)
    state_path = os.path.join(out, "search.npz")
    n_c, n_t, n_v = cfg.candidates, cfg.trials_per_candidate, cfg.validation_trials
    n_f = min(cfg.finalists, n_c)
    search, val = _empty(n_c * n_t), _empty((n_f + 1) * n_v)
    done = {"search": 0, "val": 0}
    saved = _read_state(state_path) if os.path.exists(state_path) else None
    if saved is not None:
        if str(saved["config"]) != cfg_json:
            raise ValueError(f"{out} holds a search with another configuration; use a new folder")
        for name, arrays in (("search", search), ("val", val)):
            done[name] = int(saved[f"{name}_done"])
            for k in _KEYS:
                arrays[k] = saved[f"{name}_{k}"].copy()

    def save():
        arrays = {f"{n}_{k}": a[k] for n, a in (("search", search), ("val", val)) for k in _KEYS}
        _save_npz(state_path, config=cfg_json, search_done=done["search"],
                  val_done=done["val"], **arrays)  # fmt: skip

    cands = sample_candidates(jax.random.PRNGKey(cfg.seed + 1), cfg)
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
        distance_pass=cfg.distance_pass,
    )
    config = TrialConfig() if config is None else config
    total = n_c * n_t + (n_f + 1) * n_v
    run = alignment_trials(setup) if sum(done.values()) < total else None
    bar = tqdm(total=total, initial=sum(done.values()), desc="tune", disable=not progress)
    stage = functools.partial(
        _run_stage, run, done=done, cfg=cfg, config=config, save=save, bar=bar
    )
    used = stage(cands, trial_starts(cfg.seed, n_t), search, n_t, name="search",
                 max_batches=stop_after)  # fmt: skip
    med, mean_loops, share = _per_row(search, n_t)
    # finalists: the lowest search medians (stable order), then the defaults
    fin = np.argsort(med, kind="stable")[:n_f]
    finalists = _with_defaults(cands, fin)
    left = None if stop_after is None else stop_after - used
    if done["search"] == n_c * n_t and (left is None or left > 0):
        starts = trial_starts(cfg.seed + VALIDATION_SEED_OFFSET, n_v)
        stage(finalists, starts, val, n_v, name="val", max_batches=left)
    bar.close()
    if sum(done.values()) < total:
        return {"done": sum(done.values()), "total": total}
    v_med, v_loops, v_share = _per_row(val, n_v)
    best = int(np.lexsort((v_loops, v_med))[0])  # lowest validation median, then loops
    labels = [int(i) for i in fin] + [-1]  # -1: the default gains
    front = pareto_front(med, mean_loops)
    order = np.nonzero(front)[0]
    summary = {
        "config": json.loads(cfg_json),
        "distance_pass": cfg.distance_pass,
        "trials": n_c * n_t,
        "validation_trials_total": (n_f + 1) * n_v,
        "front": [
            _row(
                cands,
                int(i),
                candidate=int(i),
                median_rmse_mm=float(med[i] * 1000),
                mean_loops=float(mean_loops[i]),
                aligned_share=float(share[i]),
            )
            for i in order[np.argsort(mean_loops[order])]
        ],
        "validation": [
            _row(
                finalists,
                j,
                candidate=labels[j],
                search_median_rmse_mm=float(med[labels[j]] * 1000) if labels[j] >= 0 else None,
                median_rmse_mm=float(v_med[j] * 1000),
                mean_loops=float(v_loops[j]),
                aligned_share=float(v_share[j]),
            )
            for j in range(n_f + 1)
        ],
        "chosen": labels[best],
        "all_median_rmse_mm": (med * 1000).tolist(),
        "all_mean_loops": mean_loops.tolist(),
    }
    with open(os.path.join(out, "summary.json"), "w") as f:
        json.dump(summary, f, indent=1)
    save_gains(
        os.path.join(out, "gains.json"),
        jax.tree.map(lambda a: a[best], finalists),
        chosen_by="lowest median feature RMSE on validation trials, among the search's "
        f"{n_f} lowest medians and the default gains",
        median_rmse_mm=float(v_med[best] * 1000),
        mean_loops=float(v_loops[best]),
        garment=cfg.garment,
        method=cfg.method,
        regions=cfg.regions,
        validation_trials=n_v,
        trials_per_candidate=n_t,
        candidate=labels[best],
    )
    return summary
