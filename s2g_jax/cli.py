"""The ``s2g`` command.

    s2g generate --out data/sim --train 99000 --test 11000 --unseen 2000
    s2g train --data data/sim --steps 20000 --batch-size 256 --out-dir outputs/train
    s2g eval --out-dir outputs/train --split test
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


def _train_parser(sub) -> None:
    from s2g_jax.train import TrainConfig

    p = sub.add_parser("train", help="train the Seam-to-Graph network (resumes from --out-dir)")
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
    p.add_argument("--num-points", type=int, default=2048)
    p.add_argument("--num-segments", type=int, default=64)


def _cmd_train(a) -> int:
    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, train

    cfg = TrainConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(TrainConfig)})
    sk = tshirt_skeleton(a.size)
    os.makedirs(cfg.out_dir, exist_ok=True)
    with open(os.path.join(cfg.out_dir, "config.json"), "w") as f:
        json.dump(
            {
                **dataclasses.asdict(cfg),
                "size": a.size,
                "data": a.data,
                "num_points": a.num_points,
                "num_segments": a.num_segments,
            },
            f,
            indent=1,
        )
    src = _batch_source(a.data, "train", sk, cfg.batch_size, a.num_points, a.num_segments)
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

    return observation_batch_fn(Dataset(data), split, batch_size, num_points=num_points,
                                num_segments=num_segments)  # fmt: skip


def _generate_parser(sub) -> None:
    from s2g_jax.sim.dataset import SPLIT_GARMENTS, GenerateConfig

    p = sub.add_parser(
        "generate",
        help="simulate dressed garments into a sharded data set (resumes in --out)",
        description="Writes <out>/manifest.json and <split>-<index>.npz shards (checksummed). "
        "Rerun the same command to resume after a kill or to repair corrupt shards.",
    )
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
    try:
        cfg = GenerateConfig(counts=counts, **fields)
        manifest = generate(cfg, a.out)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    n = sum(s["count"] for s in manifest["shards"])
    print(json.dumps({"out": a.out, "shards": len(manifest["shards"]), "samples": n}))
    return 0


def _cmd_eval(a) -> int:
    import jax
    import orbax.checkpoint as ocp

    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, evaluate, init_state, make_model

    path = os.path.join(a.out_dir, "config.json")
    if not os.path.exists(path):
        print(
            f"error: {path} not found; train first with `s2g train --out-dir {a.out_dir}`",
            file=sys.stderr,
        )
        return 2
    with open(path) as f:
        saved = json.load(f)
    cfg = TrainConfig(**{k: v for k, v in saved.items() if k in TrainConfig.__dataclass_fields__})
    sk = tshirt_skeleton(saved["size"])
    src = _batch_source(
        saved.get("data", ""), a.split, sk, a.batch_size, saved["num_points"], saved["num_segments"]
    )
    model = make_model(cfg, sk)
    state = init_state(cfg, model, src(jax.random.PRNGKey(0)))
    mgr = ocp.CheckpointManager(os.path.abspath(os.path.join(a.out_dir, "checkpoints")))
    step = mgr.latest_step()
    if step is None:
        print(f"error: no checkpoint in {a.out_dir}/checkpoints", file=sys.stderr)
        return 2
    state = mgr.restore(step, args=ocp.args.StandardRestore(state))
    batches = [src(jax.random.PRNGKey(10_000 + i)) for i in range(a.batches)]
    print(json.dumps({"step": step, **evaluate(model, state.params, batches)}))
    return 0


def _cmd_demo(a) -> int:
    from s2g_jax import demo

    demo.main(["--out", a.out])
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        prog="s2g", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    sub = p.add_subparsers(dest="cmd", required=True)
    _generate_parser(sub)
    _train_parser(sub)
    e = sub.add_parser("eval", help="L_vtx, L_edge and MV2E of the newest checkpoint")
    e.add_argument("--out-dir", default="outputs/train", help="the training run's folder")
    e.add_argument("--batches", type=int, default=8)
    e.add_argument("--split", default="test", help="data set split (with a --data run)")
    e.add_argument("--batch-size", type=int, default=64)
    d = sub.add_parser("demo", help="the demo (for now the geometry demo)")
    d.add_argument("--out", default="outputs/demo")
    a = p.parse_args(argv)
    cmds = {"generate": _cmd_generate, "train": _cmd_train, "eval": _cmd_eval, "demo": _cmd_demo}
    return cmds[a.cmd](a) or 0


if __name__ == "__main__":
    sys.exit(main())
