"""The ``s2g`` command.

    s2g train --steps 2000 --batch-size 64 --out-dir outputs/train
    s2g eval --out-dir outputs/train
    s2g demo --out outputs/demo

Training and evaluation use the synthetic template-based batches until the
simulator's rendered data sets exist (``s2g generate`` comes with them).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys


def _train_parser(sub) -> None:
    from s2g_jax.train import TrainConfig

    p = sub.add_parser("train", help="train the Seam-to-Graph network (resumes from --out-dir)")
    for f in dataclasses.fields(TrainConfig):
        flag = "--" + f.name.replace("_", "-")
        if isinstance(f.default, bool):
            p.add_argument(
                flag,
                type=lambda s: s.lower() in ("1", "true", "yes"),
                default=f.default,
                help=f"true/false (default {f.default})",
            )
        else:
            p.add_argument(
                flag, type=type(f.default), default=f.default, help=f"(default {f.default})"
            )
    p.add_argument("--size", default="M", choices=["S", "M", "L", "XL"], help="garment size")
    p.add_argument("--num-points", type=int, default=2048)
    p.add_argument("--num-segments", type=int, default=64)


def _cmd_train(a) -> int:
    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, synthetic_batch_fn, train

    cfg = TrainConfig(**{f.name: getattr(a, f.name) for f in dataclasses.fields(TrainConfig)})
    sk = tshirt_skeleton(a.size)
    os.makedirs(cfg.out_dir, exist_ok=True)
    with open(os.path.join(cfg.out_dir, "config.json"), "w") as f:
        json.dump(
            {
                **dataclasses.asdict(cfg),
                "size": a.size,
                "num_points": a.num_points,
                "num_segments": a.num_segments,
            },
            f,
            indent=1,
        )
    src = synthetic_batch_fn(sk, cfg.batch_size, a.num_points, a.num_segments)
    _, rows = train(cfg, sk, src)
    if rows:
        print(json.dumps(rows[-1]))
    return 0


def _cmd_eval(a) -> int:
    import jax
    import orbax.checkpoint as ocp

    from s2g_jax.skeleton import tshirt_skeleton
    from s2g_jax.train import TrainConfig, evaluate, init_state, make_model, synthetic_batch_fn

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
    src = synthetic_batch_fn(sk, a.batch_size, saved["num_points"], saved["num_segments"])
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
    _train_parser(sub)
    e = sub.add_parser("eval", help="L_vtx, L_edge and MV2E of the newest checkpoint")
    e.add_argument("--out-dir", default="outputs/train", help="the training run's folder")
    e.add_argument("--batches", type=int, default=8)
    e.add_argument("--batch-size", type=int, default=64)
    d = sub.add_parser("demo", help="the demo (for now the geometry demo)")
    d.add_argument("--out", default="outputs/demo")
    a = p.parse_args(argv)
    return {"train": _cmd_train, "eval": _cmd_eval, "demo": _cmd_demo}[a.cmd](a) or 0


if __name__ == "__main__":
    sys.exit(main())
