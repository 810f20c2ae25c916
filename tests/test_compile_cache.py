"""The entry points' persistent compilation cache: where it goes, and how to turn it off."""

import os
import subprocess
import sys

import pytest

SCRIPT = (
    "from s2g_jax.compile_cache import enable_compilation_cache as e; print(e()); "
    "from s2g_jax.program_store import program_store_folder as f; print(f())"
)


def _run(env_extra: dict) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "S2G_"))}
    env.update(JAX_PLATFORMS="cpu", **env_extra)
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.strip().splitlines()[-2:]  # the cache folder, the store folder


@pytest.mark.parametrize("case", ["own", "user", "off", "no store"])
def test_cache_folder_and_switch(tmp_path, case):
    own = str(tmp_path / "own")
    store = os.path.join(own, "s2g_programs")
    if case == "own":
        assert _run({"S2G_CACHE_DIR": own}) == [own, store]
        assert os.path.isdir(own) and os.path.isdir(store)
    elif case == "user":  # a folder the user set for JAX is kept
        user = str(tmp_path / "user")
        got = _run({"S2G_CACHE_DIR": own, "JAX_COMPILATION_CACHE_DIR": user})
        assert got == [user, os.path.join(user, "s2g_programs")]
    elif case == "off":
        assert _run({"S2G_CACHE_DIR": own, "S2G_NO_COMPILE_CACHE": "1"}) == ["None", "None"]
        assert not os.path.exists(own)
    else:  # the compile cache without the program store
        assert _run({"S2G_CACHE_DIR": own, "S2G_NO_PROGRAM_STORE": "1"}) == [own, "None"]
