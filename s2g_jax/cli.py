"""The ``s2g`` command.

    s2g generate --out data/sim --train 99000 --test 11000 --unseen 2000
    s2g train --data data/sim --steps 20000 --batch-size 256 --out-dir outputs/train
    s2g eval --out-dir outputs/train --split test
    s2g export --run-dir outputs/train --out outputs/estimator.s2g
    s2g estimate --artifact outputs/estimator.s2g frames.npz
    s2g tune --out outputs/tune --candidates 256 --trials-per-candidate 4
    s2g demo --out outputs/demo

Without ``--data``, training and evaluation use synthetic template-based batches
(no simulation; a quick check of the network and the training loop).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def _flag(s: str) -> bool:
    """A true/false command-line value."""
    if s.lower() in ("1", "true", "yes"):
        return True
    if s.lower() in ("0", "false", "no"):
        return False
    raise argparse.ArgumentTypeError(f"expected true or false, got {s!r}")


def _train_parser(sub, full: bool) -> None:
    p = sub.add_parser("train", help="train the Seam-to-Graph network (resumes from --out-dir)")
    if not full:
        return
    from s2g_jax.train import TrainConfig

    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            p.add_argument(
                flag,
                type=_flag,
                default=f.default,
                help=f"true/false (default {f.default})",
            )
        else:
            p.add_argument(
                flag, type=type(f.default), default=f.default, help=f"(default {f.default})"
            )
    p.add_argument(
        "--data", default="", help="data set from `s2g generate` (default: synthetic batches)"
    )
    p.add_argument("--size", default="M", choices=["S", "M", "L", "XL"], help="garment size")
    p.add_argument(
        "--long-sleeve", action="store_true", help="the long-sleeve skeleton (and garments)"
    )
    p.add_argument("--num-points", type=int, default=2048)
    p.add_argument(
        "--num-segments", type=int, default=128, help="seam-segment budget (default 128)"
    )


def _cmd_train(a) -> int:
    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, train, write_run_config

    cfg = TrainConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(TrainConfig)})
    sk = tshirt_skeleton(a.size, long_sleeve=a.long_sleeve)
    # the data set is opened first: a bad one leaves no run folder behind
    src = _batch_source(a.data, "train", sk, cfg.batch_size, a.num_points, a.num_segments)
    write_run_config(cfg, a.size, a.num_points, a.num_segments, a.data, a.long_sleeve)
    _, rows = train(cfg, sk, src)
    if rows:
        print(json.dumps(rows[-1]))
    return 0


def _batch_source(data: str, split: str, sk, batch_size: int, num_points: int, num_segments: int):
    """Batches from a generated data set, or synthetic ones when ``data`` is empty."""
    if not data:
        from s2g_jax.train import synthetic_batch_fn

        return synthetic_batch_fn(sk, batch_size, num_points, num_segments)
    from s2g_jax.sim.batches import observation_batch_fn
    from s2g_jax.sim.dataset import Dataset

    return observation_batch_fn(
        Dataset(data), split, batch_size, num_points=num_points, num_segments=num_segments,
        num_vertices=sk.num_vertices,
    )  # fmt: skip


def _generate_parser(sub, full: bool) -> None:
    p = sub.add_parser(
        "generate",
        help="simulate dressed garments into a sharded data set (resumes in --out)",
        description="Writes <out>/manifest.json and <split>-<index>.npz shards (checksummed). "
        "Rerun the same command to resume after a kill or to repair corrupt shards.",
    )
    if not full:
        return
    from s2g_jax.sim.dataset import SPLIT_GARMENTS, GenerateConfig

    p.add_argument("--out", required=True, help="output directory")
    for split in SPLIT_GARMENTS:
        p.add_argument(f"--{split}", type=int, default=0, help=f"samples in split {split!r}")
    for f in dataclasses.fields(GenerateConfig):
        if f.name == "counts":
            continue
        kind = _flag if isinstance(f.default, bool) else type(f.default)
        p.add_argument(
            "--" + f.name.replace("_", "-"), type=kind, default=f.default,
            help=f"(default {f.default})",
        )  # fmt: skip


def _cmd_generate(a) -> int:
    from s2g_jax.sim.dataset import SPLIT_GARMENTS, GenerateConfig, generate

    counts = {s: getattr(a, s) for s in SPLIT_GARMENTS if getattr(a, s) > 0}
    if not counts:
        print("error: nothing to generate; give e.g. --train 1000 --test 200", file=sys.stderr)
        return 2
    fields = {
        f.name: getattr(a, f.name) for f in dataclasses.fields(GenerateConfig) if f.name != "counts"
    }
    manifest = generate(GenerateConfig(counts=counts, **fields), a.out)
    n = sum(s["count"] for s in manifest["shards"])
    print(json.dumps({"out": a.out, "shards": len(manifest["shards"]), "samples": n}))
    return 0


def _run_skeleton(saved: dict):
    """The skeleton a saved run config was trained with (size and sleeves)."""
    from s2g_jax.skeleton import tshirt_skeleton

    return tshirt_skeleton(saved["size"], long_sleeve=saved.get("long_sleeve", False))


def _fresh_model(saved: dict):
    """(model, a train state of zeros) for a saved run config: the tree and shapes
    that a checkpoint or an artifact's weights are restored into. Only shapes are
    traced; nothing is compiled or initialised."""
    import jax
    import numpy as np

    from s2g_jax.train import TrainConfig, init_state, make_model, synthetic_batch_fn

    cfg = TrainConfig(**{k: v for k, v in saved.items() if k in TrainConfig.__dataclass_fields__})
    sk = _run_skeleton(saved)
    model = make_model(cfg, sk)
    shapes = synthetic_batch_fn(sk, 1, saved["num_points"], saved["num_segments"])
    like = jax.eval_shape(lambda k: init_state(cfg, model, shapes(k)), jax.random.PRNGKey(0))
    return model, jax.tree.map(lambda s: np.zeros(s.shape, s.dtype), like)


def _load_run(out_dir: str):
    """(saved config dict, model, params, step) of a training run, or an error message."""
    from s2g_jax.train import restore_newest

    path = os.path.join(out_dir, "config.json")
    if not os.path.exists(path):
        return f"{path} not found; train first with `s2g train --out-dir {out_dir}`"
    with open(path) as f:
        saved = json.load(f)
    model, state = _fresh_model(saved)
    state, step = restore_newest(os.path.abspath(os.path.join(out_dir, "checkpoints")), state)
    if step is None:
        return f"no checkpoint in {out_dir}/checkpoints; train first"
    return saved, model, state.params, step


def _cmd_eval(a) -> int:
    import jax

    from s2g_jax.train import evaluate

    run = _load_run(a.out_dir)
    if isinstance(run, str):
        print(f"error: {run}", file=sys.stderr)
        return 2
    saved, model, params, step = run
    sk = _run_skeleton(saved)
    src = _batch_source(
        saved.get("data", ""), a.split, sk, a.batch_size, saved["num_points"], saved["num_segments"]
    )
    batches = [src(jax.random.PRNGKey(10_000 + i)) for i in range(a.batches)]
    print(json.dumps({"step": step, **evaluate(model, params, batches)}))
    return 0


def _default_delta() -> float:
    from s2g_jax.geometry import RefineParams

    return float(RefineParams().delta)


def _export_parser(sub, full: bool) -> None:
    x = sub.add_parser("export", help="export a trained run as one deployable estimator file")
    if not full:
        return  # its --delta default comes from s2g_jax.geometry, which loads Flax
    from s2g_jax.estimator import NETWORK_DTYPES

    x.add_argument("--run-dir", default="outputs/train", help="the training run's folder")
    x.add_argument(
        "--artifact", default="",
        help="instead of a run: re-export this artifact's weights with the installed jax "
        "(an artifact exported by a newer jax may not load on an older one)",
    )  # fmt: skip
    x.add_argument("--out", default="outputs/estimator.s2g", help="artifact to write")
    x.add_argument(
        "--num-iters", type=int, default=None,
        help="refinement iterations (default: the --artifact's, else 50)",
    )  # fmt: skip
    x.add_argument(
        "--delta", type=float, default=None,
        help="refinement: radius (m) round the raw skeleton's edges whose points enter "
        f"the surface term (default: the --artifact's, else {_default_delta()})",
    )  # fmt: skip
    x.add_argument(
        "--network-dtype", choices=list(NETWORK_DTYPES), default=None,
        help="compute dtype of the network's layers (weights stay float32; the refinement "
        "is float32): bfloat16 is faster on GPUs, see README (default: the --artifact's, "
        "else float32)",
    )  # fmt: skip


def _cmd_export(a) -> int:
    from s2g_jax.estimator import export_estimator
    from s2g_jax.geometry import RefineParams

    extra = {}
    # refinement settings: the flags, else the re-exported artifact's own, else defaults
    refine, num_iters, min_points, dtype = {}, 50, 32, "float32"
    if a.artifact:  # re-export the weights of an artifact with this jax
        run = _run_from_artifact(a.artifact)
        if not isinstance(run, str):
            old = run[-1]
            # the first artifact of the chain (usually the one the training run made)
            extra = {"reexported_from": old.get("reexported_from", old["sha256"])}
            refine, num_iters, min_points = old["refine"], old["num_iters"], old["min_points"]
            dtype = old.get("network_dtype", dtype)
            run = run[:-1]
    else:
        run = _load_run(a.run_dir)
    if isinstance(run, str):
        print(f"error: {run}", file=sys.stderr)
        return 2
    saved, model, params, step = run
    if a.delta is not None:
        refine = {**refine, "delta": a.delta}
    header = export_estimator(
        a.out, model, params, saved["num_points"], saved["num_segments"],
        num_iters=num_iters if a.num_iters is None else a.num_iters, min_points=min_points,
        metadata={"run": saved, "step": step, **extra}, refine_params=RefineParams(**refine),
        network_dtype=a.network_dtype or dtype,
    )  # fmt: skip
    print(json.dumps({"out": a.out, "sha256": header["sha256"], "step": step}))
    return 0


def _run_from_artifact(path: str):
    """(saved config, model, params, step, the artifact's header with its sha256)
    from an artifact's header and weights, or an error message when it does not
    record its training config."""
    import jax
    import jax.numpy as jnp
    import numpy as np

    from s2g_jax.estimator import load_estimator

    est = load_estimator(path)
    saved = est.header.get("run")
    if not isinstance(saved, dict):
        return f"{path} does not record its training config; export it from its --run-dir"
    model, state = _fresh_model(saved)
    leaves, treedef = jax.tree_util.tree_flatten(state.params)
    weights = est.weights
    if [np.shape(w) for w in leaves] != [w.shape for w in weights]:
        return f"{path}: its weights do not fit the network its header describes"
    params = jax.tree_util.tree_unflatten(treedef, [jnp.asarray(w) for w in weights])
    return saved, model, params, est.header.get("step"), {**est.header, "sha256": est.sha256}


def _observations_from_file(path: str, header: dict):
    """Observation arrays (batched) from an .npz: either P/S arrays (``points`` ...) or
    calibrated frames (``depth``, ``mask``, ``segments_uv``, ``segment_category``,
    ``segment_mask``, ``K``, ``R``, ``t``) that go through Eq. 2-4 first."""
    import numpy as np

    from s2g_jax._io import read_npz
    from s2g_jax.estimator import INPUT_NAMES

    d = read_npz(path)
    if "depth" in d:
        import jax

        from s2g_jax.geometry import make_camera, stack_cameras
        from s2g_jax.sim.observation import observation_from_images_jit

        need = ("depth", "mask", "segments_uv", "segment_category", "segment_mask", "K", "R", "t")
        missing = [k for k in need if k not in d]
        if missing:
            raise ValueError(f"{path}: frames file lacks {missing}")
        cams = stack_cameras([make_camera(*c) for c in zip(d["K"], d["R"], d["t"], strict=True)])
        obs = observation_from_images_jit(
            jax.random.PRNGKey(0), cams, d["depth"], d["mask"].astype(bool), d["segments_uv"],
            d["segment_category"], d["segment_mask"].astype(bool),
            num_points=header["num_points"], num_segments=header["num_segments"],
        )  # fmt: skip
        return [np.asarray(obs[k])[None] for k in INPUT_NAMES]
    missing = [k for k in INPUT_NAMES if k not in d]
    if missing:
        raise ValueError(f"{path}: needs {list(INPUT_NAMES)} or calibrated frames; lacks {missing}")
    arrays = [d[k] for k in INPUT_NAMES]
    if arrays[0].ndim == 2:  # one observation
        arrays = [x[None] for x in arrays]
    return arrays


#: `s2g estimate --artifact` names for the estimators shipped in `s2g_jax.assets`
SHIPPED_ESTIMATORS = {"shipped": False, "shipped-long": True}
#: input files `s2g estimate` keeps on the device at once (`LoadedEstimator.stream`)
ESTIMATE_IN_FLIGHT = 4


def _cmd_estimate(a) -> int:
    from s2g_jax.assets import estimator_asset
    from s2g_jax.estimator import load_estimator

    path = a.artifact
    if path in SHIPPED_ESTIMATORS:
        path = estimator_asset(long_sleeve=SHIPPED_ESTIMATORS[path])
    est = load_estimator(path, refinement=a.refinement)
    # the next files are read and sent while the earlier ones compute
    frames = (_observations_from_file(path, est.header) for path in a.inputs)
    results = [
        {"input": path, **{k: v.tolist() for k, v in out.items()}}
        for path, out in zip(a.inputs, est.stream(frames, ESTIMATE_IN_FLIGHT), strict=True)
    ]
    text = json.dumps(results if len(results) > 1 else results[0])
    if a.out:
        with open(a.out, "w") as f:
            f.write(text)
    else:
        print(text)
    return 0


def _tune_parser(sub, full: bool) -> None:
    p = sub.add_parser(
        "tune",
        help="tune the servo gains on batched simulated trials (resumes in --out)",
        description="Random search over k_min, k_max, epsilon, tolerances, the stall ratio "
        "and the swing compensation (each a LOW HIGH range; equal ends fix it); prints the "
        "Pareto front of final feature RMSE vs regional loops and writes <out>/gains.json.",
    )
    if not full:
        return
    from s2g_jax.sim.tuning import TuneConfig

    p.add_argument("--out", default="outputs/tune", help="output folder")
    for f in dataclasses.fields(TuneConfig):
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, tuple):
            p.add_argument(flag, type=float, nargs=2, default=f.default, metavar=("LOW", "HIGH"))
        else:
            p.add_argument(flag, type=type(f.default), default=f.default,
                           help=f"(default {f.default})")  # fmt: skip


def _cmd_tune(a) -> int:
    from s2g_jax.sim.tuning import TuneConfig, tune

    kw = {}
    for f in dataclasses.fields(TuneConfig):
        v = getattr(a, f.name)
        kw[f.name] = tuple(v) if isinstance(f.default, tuple) else v
    summary = tune(TuneConfig(**kw), a.out)
    print(f"Pareto front ({summary['trials']} trials): median final feature RMSE vs loops")
    print(
        f"{'cand':>5s} {'rmse mm':>8s} {'loops':>6s} {'aligned':>8s} {'k_min':>6s} "
        f"{'k_max':>6s} {'stall':>6s} {'swing':>6s}"
    )
    for r in summary["front"]:
        print(
            f"{r['candidate']:5d} {r['median_rmse_mm']:8.2f} {r['mean_loops']:6.2f} "
            f"{100 * r['aligned_share']:7.0f}% {r['k_min']:6.2f} {r['k_max']:6.2f} "
            f"{r['stall_ratio']:6.2f} {r['swing_compensation']:6.2f}"
        )
    n_v = summary["config"]["validation_trials"]
    print(f"\nvalidation on {n_v} other starts (-1: the default gains)")
    print(
        f"{'cand':>5s} {'search mm':>9s} {'valid mm':>9s} {'loops':>6s} {'aligned':>8s} "
        f"{'stall':>6s} {'swing':>6s}"
    )
    for r in summary["validation"]:
        mark = "  <- chosen" if r["candidate"] == summary["chosen"] else ""
        s_mm = r["search_median_rmse_mm"]
        print(
            f"{r['candidate']:5d} {'-' if s_mm is None else f'{s_mm:.2f}':>9s} "
            f"{r['median_rmse_mm']:9.2f} {r['mean_loops']:6.2f} "
            f"{100 * r['aligned_share']:7.0f}% {r['stall_ratio']:6.2f} "
            f"{r['swing_compensation']:6.2f}{mark}"
        )
    best = next(r for r in summary["validation"] if r["candidate"] == summary["chosen"])
    print(json.dumps({"gains": os.path.join(a.out, "gains.json"), "chosen": best,
                      "front_size": len(summary["front"])}))  # fmt: skip
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="s2g", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    argv = sys.argv[1:] if argv is None else list(argv)
    # Only the chosen command's options are built: generate, train and tune read theirs
    # from config classes whose modules load the simulator (MuJoCo) or Flax, which
    # `s2g estimate` on a cell and `s2g --help` do without.
    chosen = next((x for x in argv if not x.startswith("-")), None)
    _generate_parser(sub, chosen == "generate")
    _train_parser(sub, chosen == "train")
    _tune_parser(sub, chosen == "tune")
    e = sub.add_parser("eval", help="L_vtx, L_edge and MV2E of the newest checkpoint")
    e.add_argument("--out-dir", default="outputs/train", help="the training run's folder")
    e.add_argument("--batches", type=int, default=8)
    e.add_argument("--split", default="test", help="data set split (with a --data run)")
    e.add_argument("--batch-size", type=int, default=64)
    _export_parser(sub, chosen == "export")
    m = sub.add_parser(
        "estimate",
        help="run an exported estimator on observation or calibrated-frame files (.npz)",
        description="Each input .npz holds either points, point_mask, segments, "
        "segment_category, segment_mask (one or a batch), or one calibrated RGB-D "
        "recording: depth (K,H,W), mask, segments_uv (K,J,2,2), segment_category, "
        "segment_mask, K (K,3,3), R, t.",
    )
    m.add_argument(
        "--artifact", default="outputs/estimator.s2g",
        help="the exported estimator (.s2g; default: what `s2g export` writes), or "
        "'shipped' / 'shipped-long' for the trained short- / long-sleeve model that "
        "comes with the package",
    )  # fmt: skip
    m.add_argument(
        "--refinement", choices=("auto", "exported", "fused"), default="auto",
        help="exported: the artifact's own program (any machine); fused: its network, "
        "then the one-kernel refinement (GPU only; faster than exported at batch 1 and "
        "256 on an H100, but its first compile took 13-18 s on an H100 or H200 against "
        "6-7 s, kept in the compile cache after that); auto (default): fused on a GPU, "
        "else exported",
    )  # fmt: skip
    m.add_argument("--out", default="", help="write the JSON result here (default: stdout)")
    m.add_argument("inputs", nargs="+", help="observation or frame files")
    # `s2g demo ...` is handed to the demo's own parser before this one runs.
    sub.add_parser("demo", help="the end-to-end demo (`s2g demo --help` lists its options)")
    if argv[:1] == ["demo"]:
        from s2g_jax import demo

        demo.main(argv[1:], prog="s2g demo")
        return 0
    a = p.parse_args(argv)
    from s2g_jax.compile_cache import enable_compilation_cache

    enable_compilation_cache()
    cmds = {
        "generate": _cmd_generate,
        "train": _cmd_train,
        "eval": _cmd_eval,
        "export": _cmd_export,
        "estimate": _cmd_estimate,
        "tune": _cmd_tune,
    }
    try:
        return cmds[a.cmd](a) or 0
    except Exception as e:
        if not _is_input_error(e) or os.environ.get("S2G_TRACEBACK"):
            raise
        print(f"error: {e}\n(S2G_TRACEBACK=1 shows where it came from)", file=sys.stderr)
        return 2


def _is_input_error(e: Exception) -> bool:
    """Errors that say what is wrong with the user's files or arguments: a missing or
    unreadable file, a bad value, or one of the package's own (a corrupt shard or
    artifact, a bad gains or taught file). Anything else keeps its traceback."""
    return isinstance(e, (OSError, ValueError)) or type(e).__module__.startswith("s2g_jax")


if __name__ == "__main__":
    sys.exit(main())
