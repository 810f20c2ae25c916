"""A store of traced programs on disk, so that a warm run skips Python tracing.

JAX's persistent compilation cache (`compile_cache`) saves the compile step only: a
warm run still traces every program in Python and lowers it to StableHLO before it
can look the compiled binary up, and for the cell's big programs (dressing, the
servo tick, rendering) that is most of a warm demo. `stored_jit` wraps a function so
that, while a store folder is set (`enable_program_store`, which the entry points
turn on with the compile cache), the first call for each argument signature exports
the program with `jax.export` and writes it to the folder; later processes read it
back and call it, so only a small wrapper is lowered and the compile step comes from
the compile cache.

A stored program is only reused when everything it was traced from is unchanged. Its
key hashes the program's name and context (the settings its closure captured, which
the caller names), the argument tree with shapes and dtypes, the target platform,
the versions of jax, jaxlib, numpy, mujoco and mujoco-mjx, and the bytes of every
file of this package (code and assets). Editing any of them gives a new key. Files
are written atomically; an unreadable one is re-exported. Entries of other package
versions are removed once they are a week old.

Programs with the project's Triton kernels are stored too (`_UNCHECKED_CALLS`). A
function that `jax.export` cannot take (a host callback, another custom call), or
whose arguments hold static data with no content-based description, runs as plain
`jax.jit`, with one warning. With no folder set, `stored_jit(f)` is `jax.jit(f)`.

Limits: static data in an argument tree are described by content (numpy arrays by
hash, objects by their fields), or by ``repr`` where that holds no memory address,
so a class whose ``repr`` hides part of its state could share a key it should not.
A stored program does not see functions patched at run time. Entries are pickles:
the folder must be as trusted as JAX's own cache (which holds compiled code).
"""

from __future__ import annotations

import hashlib
import os
import pathlib
import pickle
import time
import warnings
from collections.abc import Callable
from importlib import metadata

import jax
import numpy as np
from jax import export

from s2g_jax._io import write_atomic

_FORMAT = 1
_SUFFIX = ".jaxprog"
_PRUNE_AGE_S = 7 * 24 * 3600
_folder: pathlib.Path | None = None
_fingerprint: str | None = None


def package_fingerprint() -> str:
    """sha256 (hex) of this package's files (code and assets) and of the versions of
    the libraries that programs are traced with; computed once per process."""
    global _fingerprint
    if _fingerprint is None:
        h = hashlib.sha256()
        for dist in ("jax", "jaxlib", "numpy", "mujoco", "mujoco-mjx"):
            try:
                h.update(f"{dist}={metadata.version(dist)};".encode())
            except metadata.PackageNotFoundError:
                h.update(f"{dist}=none;".encode())
        h.update(f"x64={jax.config.jax_enable_x64};".encode())
        root = pathlib.Path(__file__).resolve().parent
        for path in sorted(root.rglob("*")):
            if path.is_file() and "__pycache__" not in path.parts:
                h.update(str(path.relative_to(root)).encode() + b"\0")
                h.update(hashlib.sha256(path.read_bytes()).digest())
        _fingerprint = h.hexdigest()
    return _fingerprint


def enable_program_store(path: str | os.PathLike | None) -> pathlib.Path | None:
    """Set the folder that `stored_jit` programs are kept in (None: store nothing);
    create it and remove stale entries. Returns the folder, or None when it cannot
    be created (read-only file system: programs then run as plain jit)."""
    global _folder
    if path is None:
        _folder = None
        return None
    folder = pathlib.Path(path)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError:
        _folder = None
        return None
    _folder = folder
    _prune(folder, package_fingerprint()[:16])
    return folder


def program_store_folder() -> pathlib.Path | None:
    """The folder set by `enable_program_store` (None: off)."""
    return _folder


def _prune(folder: pathlib.Path, current: str) -> None:
    """Remove entries of other package fingerprints not written for a week."""
    now = time.time()
    for path in folder.glob(f"*{_SUFFIX}"):
        try:
            if not path.name.startswith(current) and now - path.stat().st_mtime > _PRUNE_AGE_S:
                path.unlink()
        except OSError:
            pass


class _UnstableKey(ValueError):
    """An argument's tree holds a value with no content-based description."""


def _describe(obj) -> str:
    """A description of a tree's static data that is equal across processes exactly
    when the data are: numpy arrays by content hash, objects by their fields (a
    default ``repr`` holds a memory address, which differs between processes)."""
    if isinstance(obj, np.ndarray | np.generic):
        digest = hashlib.sha256(np.ascontiguousarray(obj).tobytes()).hexdigest()[:16]
        return f"nd{obj.shape}{obj.dtype}:{digest}"
    if isinstance(obj, str | bytes | int | float | complex | bool | type(None) | np.dtype):
        return repr(obj)
    if isinstance(obj, tuple | list):
        return f"{type(obj).__name__}({','.join(_describe(o) for o in obj)})"
    if isinstance(obj, dict):
        items = sorted((_describe(k), _describe(v)) for k, v in obj.items())
        return "dict(" + ",".join(f"{k}:{v}" for k, v in items) + ")"
    if isinstance(obj, frozenset | set):
        return "set(" + ",".join(sorted(_describe(o) for o in obj)) + ")"
    name = f"{type(obj).__module__}.{type(obj).__qualname__}"
    if isinstance(obj, type):
        return f"type:{obj.__module__}.{obj.__qualname__}"
    text = repr(obj)
    if " at 0x" not in text:
        return f"{name}:{text}"
    slots = [a for c in type(obj).__mro__ for a in getattr(c, "__slots__", ())]
    fields = {a: getattr(obj, a) for a in slots if hasattr(obj, a)}
    fields |= getattr(obj, "__dict__", {})
    if not fields:
        raise _UnstableKey(f"{name} has no content-based description")
    return f"{name}{_describe(fields)}"


def _describe_tree(tree) -> str:
    """`_describe` of a `jax.tree_util.PyTreeDef`: node types, static data, children."""
    node = tree.node_data()
    if node is None:
        return "*"
    typ, aux = node
    kids = ",".join(_describe_tree(c) for c in tree.children())
    return f"{typ.__module__}.{typ.__qualname__}[{_describe(aux)}]({kids})"


def _spec(leaf) -> jax.ShapeDtypeStruct:
    aval = jax.typeof(leaf)
    return jax.ShapeDtypeStruct(aval.shape, aval.dtype, weak_type=aval.weak_type)


def _signature(leaf) -> tuple:
    """What a call's argument contributes to the lookup of its program: shape, dtype
    and weak type, read straight off a `jax.Array` (building a `ShapeDtypeStruct` per
    argument took 1.5 ms a call for the estimator's 99 arguments on 2 CPU cores)."""
    weak = getattr(leaf, "weak_type", None)  # concrete arrays have it, tracers not
    if weak is not None and isinstance(leaf, jax.Array):
        return (leaf.shape, leaf.dtype, weak)
    s = _spec(leaf)
    return (s.shape, s.dtype, s.weak_type)


def _platform(leaves) -> str:
    """Where a jit of these arguments runs: the device of the first argument committed
    to one (`jax.device_put` with a device), else the `jax.default_device` in force
    (uncommitted arrays follow it), else the default backend."""
    for leaf in leaves:
        if isinstance(leaf, jax.Array) and getattr(leaf, "committed", True):
            return next(iter(leaf.devices())).platform
    default = jax.config.jax_default_device
    if default is not None:
        return default if isinstance(default, str) else default.platform
    return jax.default_backend()


def _export_platforms(platform: str) -> list[str] | None:
    """`jax.export`'s name for a device platform (it says "cuda" or "rocm" where
    devices say "gpu"); None (its default) for the default backend."""
    if platform == jax.default_backend():
        return None
    return ["cuda" if platform == "gpu" else platform]


#: Pallas's Triton kernels are custom calls that `jax.export` keeps out of artifacts
#: meant to load under other jax versions. A stored program is only read back by the
#: jax that wrote it (the versions are in its key), so the check is not needed here.
_UNCHECKED_CALLS = ("__gpu$xla.gpu.triton",)


def export_program(jitted: Callable, specs, platforms: list[str] | None):
    """`jax.export.export` of ``jitted`` at ``specs``, with the Triton kernels
    allowed (`_UNCHECKED_CALLS`)."""
    checks = [export.DisabledSafetyCheck.custom_call(t) for t in _UNCHECKED_CALLS]
    return export.export(jitted, platforms=platforms, disabled_checks=checks)(*specs)


class StoredProgram:
    """A function run as a stored, exported program (module docstring); call it like
    the function. ``name`` and ``context`` go into the key: ``context`` must describe
    every setting the function's closure captured (two closures with equal name and
    context must compute the same thing)."""

    def __init__(self, fn: Callable, name: str, context: str = "") -> None:
        self._fn = fn
        self._jit = fn if hasattr(fn, "lower") else jax.jit(fn)
        self.name, self.context = name, context
        self._programs: dict = {}  # (tree, specs, platform) -> (callable, out_tree)
        self.unstorable: str | None = None  # why export failed, once it did

    def __call__(self, *args, **static):
        """Run on ``args`` (traced); keyword arguments are static settings (hashable,
        part of the key) that the wrapped jit must take as static."""
        folder = _folder
        if folder is None or self.unstorable is not None:
            return self._jit(*args, **static)
        leaves, tree = jax.tree.flatten(args)
        platform = _platform(leaves)
        sig = (tree, tuple(_signature(leaf) for leaf in leaves), platform,
               tuple(sorted(static.items())))  # fmt: skip
        program = self._programs.get(sig)
        if program is None:
            specs = tuple(_spec(leaf) for leaf in leaves)
            program = self._load_or_export(folder, tree, specs, platform, static)
            if program is None:
                return self._jit(*args, **static)
            self._programs[sig] = program
        call, out_tree = program
        return jax.tree.unflatten(out_tree, call(*leaves))

    def _refuse(self, e: Exception) -> None:
        """Run as plain jit from now on, saying why once."""
        self.unstorable = f"{type(e).__name__}: {(str(e).splitlines() or [''])[0][:200]}"
        warnings.warn(
            f"program {self.name!r} cannot be stored ({self.unstorable}); it is traced "
            "again in every process",
            stacklevel=4,
        )

    def key(self, tree, specs, platform: str, static: dict | None = None) -> str:
        """The entry's file name (without folder) for one argument signature."""
        fp = package_fingerprint()
        h = hashlib.sha256()
        statics = _describe(sorted((static or {}).items()))
        for part in (fp, self.name, self.context, _describe_tree(tree), platform, statics):
            h.update(part.encode() + b"\0")
        for s in specs:
            h.update(f"{s.shape}{s.dtype}{s.weak_type};".encode())
        safe = "".join(c if c.isalnum() or c in "-_." else "_" for c in self.name)
        return f"{fp[:16]}-{safe}-{h.hexdigest()[:24]}{_SUFFIX}"

    def _load_or_export(self, folder, tree, specs, platform, static):
        try:
            path = folder / self.key(tree, specs, platform, static)
        except _UnstableKey as e:
            self._refuse(e)
            return None
        if path.exists():
            try:
                entry = pickle.loads(path.read_bytes())
                if entry["format"] != _FORMAT:
                    raise ValueError(f"format {entry['format']}")
                exported = export.deserialize(bytearray(entry["exported"]))
                return jax.jit(exported.call), entry["out_tree"]
            except Exception:
                pass
        out_trees = []

        def flat(*flat_leaves):
            out = self._fn(*jax.tree.unflatten(tree, flat_leaves), **static)
            out_leaves, out_tree = jax.tree.flatten(out)
            out_trees.append(out_tree)
            return out_leaves

        try:
            exported = export_program(jax.jit(flat), specs, _export_platforms(platform))
        except Exception as e:
            self._refuse(e)
            return None
        entry = {"format": _FORMAT, "exported": bytes(exported.serialize()),
                 "out_tree": out_trees[0], "name": self.name, "platform": platform}  # fmt: skip
        try:
            write_atomic(path, pickle.dumps(entry))
        except OSError:
            pass  # a full or read-only disk: the program still runs
        return jax.jit(exported.call), out_trees[0]


def stored_jit(fn: Callable, name: str, context: str = "") -> StoredProgram:
    """``fn`` (a function or a `jax.jit` of one) as a `StoredProgram`.

    Example:
        >>> tick = stored_jit(lambda x: x * 2.0, "double")
        >>> tick(jnp.ones(3))  # traced, or read from the store
        Array([2., 2., 2.], dtype=float32)
    """
    return StoredProgram(fn, name, context)


__all__ = [
    "StoredProgram",
    "enable_program_store",
    "package_fingerprint",
    "program_store_folder",
    "stored_jit",
]
