"""The store of traced programs: reuse only when nothing changed, and always the
same results as `jax.jit`."""

import os
import subprocess
import sys
import time

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from s2g_jax import _struct as struct
from s2g_jax import program_store as ps


@struct.dataclass
class Box:
    x: jax.Array
    size: int = struct.field(pytree_node=False, default=2)


class Opaque:  # no fields and a default repr (with a memory address)
    __slots__ = ()

    def __hash__(self):
        return 0

    def __eq__(self, other):
        return isinstance(other, Opaque)


class Wrapped:  # static data holding an array, with a default repr (as MJX's contacts)
    __slots__ = ("array",)

    def __init__(self, array):
        self.array = array

    def __hash__(self):
        return hash(self.array.tobytes())

    def __eq__(self, other):
        return isinstance(other, Wrapped) and np.array_equal(self.array, other.array)


@pytest.fixture(autouse=True)
def _keep_store_setting():
    """Each test sets the store itself; an entry point run earlier in this process
    (the CLI tests) may have turned it on, and it is put back afterwards."""
    before = ps.program_store_folder()
    ps.enable_program_store(None)
    yield
    ps.enable_program_store(before)


@pytest.fixture
def store(tmp_path):
    return ps.enable_program_store(tmp_path / "store")


def _counting(fn):
    """fn and a list that grows by one each time fn is traced."""
    traces = []

    def f(*a, **k):
        traces.append(1)
        return fn(*a, **k)

    return f, traces


def _box_fn(b, y):
    return {"x": b.x * b.size + y, "n": jnp.sum(b.x)}


def test_matches_jit_and_reads_back_without_tracing(store):
    fn, traces = _counting(_box_fn)
    args = (Box(jnp.arange(3.0), 3), jnp.float32(0.5))
    got = ps.stored_jit(fn, "box")(*args)
    assert sorted(got) == ["n", "x"]
    np.testing.assert_array_equal(got["x"], np.arange(3.0) * 3 + 0.5)  # by hand
    np.testing.assert_array_equal(got["n"], 3.0)
    assert len(traces) == 1 and len(list(store.iterdir())) == 1
    again = ps.stored_jit(fn, "box")  # a new object, as in a new process
    out = again(Box(jnp.arange(3.0) + 1.0, 3), jnp.float32(0.5))
    assert len(traces) == 1  # read from the file, not traced
    np.testing.assert_array_equal(out["x"], (np.arange(3.0) + 1.0) * 3 + 0.5)


def test_key_depends_on_everything_traced(store):
    fn, traces = _counting(_box_fn)
    base = (Box(jnp.ones(3), 2), jnp.float32(1.0))
    ps.stored_jit(fn, "box")(*base)
    variants = [
        (ps.stored_jit(fn, "box", "other context"), base),
        (ps.stored_jit(fn, "box2"), base),
        (ps.stored_jit(fn, "box"), (Box(jnp.ones(4), 2), jnp.float32(1.0))),  # shape
        (ps.stored_jit(fn, "box"), (Box(jnp.ones(3), 5), jnp.float32(1.0))),  # static field
        (ps.stored_jit(fn, "box"), (Box(jnp.ones(3, jnp.int32), 2), jnp.float32(1.0))),
    ]
    for i, (prog, args) in enumerate(variants):
        prog(*args)
        assert len(traces) == i + 2, f"variant {i} reused a stored program"
    assert len(list(store.iterdir())) == len(variants) + 1


def test_one_program_object_tells_calls_apart_by_shape_dtype_and_weak_type(store):
    fn, traces = _counting(_box_fn)
    prog = ps.stored_jit(fn, "box")
    calls = [
        (Box(jnp.ones(3), 2), jnp.float32(1.0)),
        (Box(jnp.ones(3), 2), jnp.float32(2.0)),  # same signature: no new trace
        (Box(jnp.ones(3, jnp.int32), 2), jnp.float32(1.0)),  # dtype
        (Box(jnp.ones(4), 2), jnp.float32(1.0)),  # shape
        (Box(jnp.ones(3), 2), 1.0),  # a weakly typed Python scalar
    ]
    for i, args in enumerate(calls):
        got, want = prog(*args), jax.jit(_box_fn)(*args)
        for k in ("x", "n"):
            assert got[k].dtype == want[k].dtype and got[k].shape == want[k].shape
            np.testing.assert_array_equal(got[k], want[k])
        assert len(traces) == max(i, 1), f"call {i}"


def test_static_keywords_and_numpy_static_data(store):
    def f(x, *, scale):
        return x * scale

    prog = ps.stored_jit(jax.jit(f, static_argnames="scale"), "scaled")
    np.testing.assert_array_equal(prog(jnp.ones(2), scale=2), [2.0, 2.0])
    np.testing.assert_array_equal(prog(jnp.ones(2), scale=3), [3.0, 3.0])
    assert len(list(store.iterdir())) == 2
    # static numpy data are described by content: equal arrays, equal descriptions
    a, b = np.arange(4.0), np.arange(4.0)
    assert ps._describe((a, "s")) == ps._describe((b, "s"))
    assert ps._describe(a) != ps._describe(a + 1)


def test_fingerprint_change_gives_new_entries(store, monkeypatch):
    fn, traces = _counting(lambda x: x + 1)
    ps.stored_jit(fn, "inc")(jnp.ones(2))
    monkeypatch.setattr(ps, "_fingerprint", "f" * 64)  # as after editing the package
    ps.stored_jit(fn, "inc")(jnp.ones(2))
    assert len(traces) == 2
    assert sorted(p.name[:16] for p in store.iterdir())[-1] == "f" * 16


def test_corrupt_entry_is_exported_again(store):
    fn, traces = _counting(lambda x: jnp.sin(x))
    ps.stored_jit(fn, "sin")(jnp.ones(2))
    (path,) = store.iterdir()
    path.write_bytes(b"not a program")
    out = ps.stored_jit(fn, "sin")(jnp.ones(2))
    np.testing.assert_allclose(out, np.sin(np.ones(2)), rtol=1e-6)
    assert len(traces) == 2
    ps.stored_jit(fn, "sin")(jnp.ones(2))  # the rewritten entry is readable
    assert len(traces) == 2


def test_unstorable_programs_run_as_jit(store):
    def host(x):
        spec = jax.ShapeDtypeStruct((2,), x.dtype)
        return jax.pure_callback(lambda v: np.asarray(v) * 2, spec, x)

    with pytest.warns(UserWarning, match="cannot be stored"):
        out = ps.stored_jit(host, "callback")(jnp.ones(2))
    np.testing.assert_array_equal(out, [2.0, 2.0])
    with pytest.warns(UserWarning, match="content-based"):
        out = ps.stored_jit(lambda t: t[0] + 1, "opaque")((jnp.ones(2), Box(jnp.ones(1), Opaque())))
    np.testing.assert_array_equal(out, [2.0, 2.0])
    assert list(store.iterdir()) == []


def test_triton_kernels_can_be_stored():
    """A program with one of the project's Triton kernels exports (for a GPU, lowered
    here without one) and survives serialization, which plain `jax.export` refuses."""
    from jax.experimental import pallas as pl

    from s2g_jax import _pallas

    def kernel(x_ref, o_ref):
        o_ref[...] = x_ref[...] * 2.0

    def f(x):
        out = jax.ShapeDtypeStruct(x.shape, x.dtype)
        return pl.pallas_call(kernel, out_shape=out, **_pallas.call_kwargs(False))(x)

    spec = [jax.ShapeDtypeStruct((128,), jnp.float32)]
    with pytest.raises(ValueError, match="compatibility guarantees"):
        jax.export.export(jax.jit(f), platforms=["cuda"])(*spec)
    exported = ps.export_program(jax.jit(f), spec, ["cuda"])
    back = jax.export.deserialize(exported.serialize())
    assert back.platforms == ("cuda",) and "triton" in back.mlir_module()


def test_off_means_plain_jit(tmp_path):
    assert ps.program_store_folder() is None
    fn, traces = _counting(lambda x: x * 3)
    prog = ps.stored_jit(fn, "off")
    np.testing.assert_array_equal(prog(jnp.ones(2)), [3.0, 3.0])
    prog(jnp.ones(2))
    assert len(traces) == 1  # jit's own cache


def test_prune_removes_old_entries_of_other_versions(tmp_path):
    folder = tmp_path / "store"
    folder.mkdir()
    current = ps.package_fingerprint()[:16]
    old = time.time() - 8 * 24 * 3600
    names = {"stale": f"{'0' * 16}-a-1{ps._SUFFIX}", "recent": f"{'1' * 16}-a-1{ps._SUFFIX}",
             "mine": f"{current}-a-1{ps._SUFFIX}"}  # fmt: skip
    for kind, name in names.items():
        (folder / name).write_bytes(b"x")
        if kind != "recent":
            os.utime(folder / name, (old, old))
    ps.enable_program_store(folder)
    assert sorted(p.name for p in folder.iterdir()) == sorted([names["recent"], names["mine"]])


SCRIPT = """
import sys, jax, jax.numpy as jnp
from s2g_jax import program_store as ps
ps.enable_program_store(sys.argv[1])
traced = []
def f(b, y):
    traced.append(1)
    return b.replace(x=b.x * y)
import numpy as np
from tests.test_program_store import Box, Wrapped
b = Box(jnp.arange(3.0), Wrapped(np.arange(2)))  # static data whose repr holds an address
out = ps.stored_jit(f, "cross")(b, jnp.float32(2.0))
print(len(traced), out.size.array.tolist(), out.x.tolist())
"""


def test_reused_by_a_new_process(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("S2G_")}
    env.update(JAX_PLATFORMS="cpu")
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    cmd = [sys.executable, "-c", SCRIPT, str(tmp_path)]
    runs = [
        subprocess.run(
            cmd, env=env, cwd=root, capture_output=True, text=True, check=True
        ).stdout.split()
        for _ in range(2)
    ]
    assert runs[0][0] == "1" and runs[1][0] == "0"  # traced once, then read back
    assert runs[0][1:] == runs[1][1:] == ["[0,", "1]", "[0.0,", "2.0,", "4.0]"]
