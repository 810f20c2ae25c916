"""Test configuration: CPU only, hypothesis small and derandomized."""

import os
import tempfile

# Most of the suite's time is XLA compiling small programs that then run for
# milliseconds. LLVM's optimisation passes are the slow part of a CPU compile, and the
# HLO (what the tests check) is the same without them: the suite runs in about two
# thirds of the time. The subprocesses the tests start inherit the flag. (Tried on
# jaxlib 0.10.2 with an empty cache, 2 cores: --xla_llvm_disable_expensive_passes on
# top, 664 against 650-666 s; --xla_cpu_use_fusion_emitters=false, 604 s, but it
# changes rounding between programs that tests expect to agree bit for bit.)
# S2G_TEST_FULL_OPT=1 runs the suite with XLA's default code generation instead.
if os.environ.get("S2G_TEST_FULL_OPT") != "1":
    os.environ["XLA_FLAGS"] = " ".join(
        [os.environ.get("XLA_FLAGS", ""), "--xla_backend_optimization_level=0"]
    ).strip()

import jax  # after XLA_FLAGS, which jax reads when its backend starts
import numpy as np
import pytest
from hypothesis import settings

jax.config.update("jax_platforms", "cpu")
# Tests compile the same functions several times (resumed runs, subprocesses): keep
# compiled programs on disk for the session.
CACHE_DIR = os.path.join(tempfile.gettempdir(), "s2g_jax_test_cache")
jax.config.update("jax_compilation_cache_dir", CACHE_DIR)
# Every program, however small: the workers and later runs then read the suite's
# ~5,000 eager-op and tiny programs back instead of compiling each again (2 cores,
# jaxlib 0.10.2: cold 590 against 650-666 s, warm 293 against 395 s; ~70 MB on disk).
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)

settings.register_profile("ci", max_examples=20, deadline=None, derandomize=True)
settings.load_profile("ci")


# The files in order of their time on 2 cores (cold compile cache, 2026-12-18), heaviest
# first; the rest follow in collection order. `make test` passes
# --no-loadscope-reorder, so `--dist loadfile` hands the files out in this order and no
# long file starts last while the other worker idles (xdist's own order is by the
# number of tests in a file).
HEAVY_FIRST = (
    "test_assets.py", "test_train.py", "test_closed_loop.py", "test_estimator.py",
    "test_scene.py", "test_refine.py", "test_cloth.py", "test_render.py", "test_nets.py",
    "test_observation.py", "test_dataset.py", "test_cli.py", "test_refine_fused.py",
)  # fmt: skip


def pytest_collection_modifyitems(config, items):
    rank = {name: i for i, name in enumerate(HEAVY_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(rank)))  # stable


@pytest.fixture
def rng():
    return np.random.default_rng(0)


@pytest.fixture
def taught_features():
    """``f(setup) -> ((4, 3), (3,))``: the print points of `closed_loop.dress_taught`'s
    taught state for an `AlignmentSetup` and the offset it was dressed at, computed
    here, apart from the trial runners."""

    def features(setup):
        from s2g_jax.sim import ClothParams, make_scene, observe, tshirt_mesh
        from s2g_jax.sim.closed_loop import dress_taught, dressed_start

        size, _, sleeves = setup.garment.partition("-")
        mesh = tshirt_mesh(size, sleeves == "long", spacing=setup.spacing)
        scene = make_scene(mesh, ik_iters=2)
        start = dressed_start(setup, mesh, scene, ClothParams(friction=setup.friction))
        state, offset = dress_taught(start, mesh, scene)
        return np.asarray(jax.jit(observe)(scene, state)["features"]), np.asarray(offset)

    return features


@pytest.fixture
def tiny_setup():
    """``f(**changes) -> AlignmentSetup``: the suite's one tiny closed-loop setup (8 cm
    mesh, 8 + 8 dressing steps, 2 ticks of 8 steps). Tests that dress with it share
    the taught state's 16-dressing program, one compile for the suite (the workers
    share the compile cache)."""
    from s2g_jax.sim.closed_loop import AlignmentSetup

    def make(**changes):
        tiny = dict(spacing=0.08, num_ticks=2, steps_per_tick=8, num_substeps=2,
                    free_steps=8, held_steps=8)  # fmt: skip
        return AlignmentSetup(**{**tiny, **changes})

    return make
