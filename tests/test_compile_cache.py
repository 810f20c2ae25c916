"""The entry points' persistent compilation cache: where it goes, and how to turn it off."""

import os
import subprocess
import sys

import pytest

SCRIPT = "from s2g_jax.compile_cache import enable_compilation_cache as e; print(e())"


def _run(env_extra: dict) -> str:
    env = {k: v for k, v in os.environ.items() if not k.startswith(("JAX_", "S2G_"))}
    env.update(JAX_PLATFORMS="cpu", **env_extra)
    out = subprocess.run(
        [sys.executable, "-c", SCRIPT], env=env, capture_output=True, text=True, check=True
    )
    return out.stdout.strip().splitlines()[-1]


@pytest.mark.parametrize("case", ["own", "user", "off"])
def test_cache_folder_and_switch(tmp_path, case):
    own = str(tmp_path / "own")
    if case == "own":
        assert _run({"S2G_CACHE_DIR": own}) == own
        assert os.path.isdir(own)
    elif case == "user":  # a folder the user set for JAX is kept
        user = str(tmp_path / "user")
        assert _run({"S2G_CACHE_DIR": own, "JAX_COMPILATION_CACHE_DIR": user}) == user
    else:
        assert _run({"S2G_CACHE_DIR": own, "S2G_NO_COMPILE_CACHE": "1"}) == "None"
        assert not os.path.exists(own)
