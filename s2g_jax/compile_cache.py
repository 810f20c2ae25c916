"""A persistent cache of compiled programs for the command-line entry points.

The demo and `s2g` spend much of a first run compiling (the servo tick, dressing,
rendering, the exported estimator). With the cache on, a second run on the same
machine loads those programs from disk instead: on 2 CPU cores the demo went from
50 s to 29 s. Every program is stored, the small ones too: a warm demo compiles
about 85 programs that take under 0.5 s each, and storing them as well took it from
22.1 / 19.5 s to 20.6 / 17.3 s (2 CPU cores, 2026-12-21, alternating runs). Library
calls never touch the cache; only `enable_compilation_cache`, which the entry points
call, does. It also turns on the store of traced programs (`program_store`, in the
cache's ``s2g_programs`` folder), which saves a warm run the tracing as well.
"""

from __future__ import annotations

import os

import jax

from s2g_jax.program_store import enable_program_store

_MIN_COMPILE_SECONDS = 0.0  # every program is stored


def enable_compilation_cache(path: str | None = None) -> str | None:
    """Turn on JAX's persistent compilation cache; return its folder (None when off).

    The folder is ``path``, else ``$S2G_CACHE_DIR``, else
    ``~/.cache/s2g_jax/jax-<jax version>``. A folder already set by the user (the
    ``JAX_COMPILATION_CACHE_DIR`` variable) is kept. ``S2G_NO_COMPILE_CACHE=1``
    turns the cache off (and the program store with it); ``S2G_NO_PROGRAM_STORE=1``
    only the store.

    Example:
        >>> enable_compilation_cache("/tmp/s2g-cache")  # doctest: +SKIP
        '/tmp/s2g-cache'
    """
    if os.environ.get("S2G_NO_COMPILE_CACHE", "") not in ("", "0"):
        return None
    current = jax.config.jax_compilation_cache_dir
    if current and path is None:
        _enable_store(current)
        return current
    if path is None:
        path = os.environ.get("S2G_CACHE_DIR") or os.path.join(
            os.path.expanduser("~"), ".cache", "s2g_jax", f"jax-{jax.__version__}"
        )
    try:
        os.makedirs(path, exist_ok=True)
    except OSError:  # a read-only home: run without the cache rather than fail
        return None
    jax.config.update("jax_compilation_cache_dir", path)
    jax.config.update("jax_persistent_cache_min_compile_time_secs", _MIN_COMPILE_SECONDS)
    _enable_store(path)
    return path


def _enable_store(cache: str) -> None:
    """The program store in the cache's ``s2g_programs`` folder, unless
    ``S2G_NO_PROGRAM_STORE=1``."""
    if os.environ.get("S2G_NO_PROGRAM_STORE", "") in ("", "0"):
        enable_program_store(os.path.join(cache, "s2g_programs"))
