"""Atomic writes: all or nothing, nothing left behind; .npz reads that name a bad file."""

import os
import stat

import numpy as np
import pytest

from s2g_jax._io import write_atomic


def test_replaces_whole_and_leaves_no_temporary_file(tmp_path):
    path = tmp_path / "f.bin"
    write_atomic(path, b"old")
    write_atomic(path, b"new contents")
    assert path.read_bytes() == b"new contents"
    assert os.listdir(tmp_path) == ["f.bin"]
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~umask  # as open() would make it


def test_a_failed_write_keeps_the_old_file(tmp_path):
    path = tmp_path / "f.bin"
    write_atomic(path, b"old")
    with pytest.raises(TypeError):
        write_atomic(path, "not bytes")  # fails inside the write
    assert path.read_bytes() == b"old" and os.listdir(tmp_path) == ["f.bin"]


def test_read_npz_reads_arrays_and_names_a_bad_file(tmp_path):
    from s2g_jax._io import NpzError, read_npz

    good = tmp_path / "good.npz"
    np.savez(good, a=np.arange(3), b=np.ones((2, 2), np.float32))
    got = read_npz(good)
    assert sorted(got) == ["a", "b"] and got["b"].dtype == np.float32
    np.testing.assert_array_equal(got["a"], np.arange(3))
    data = good.read_bytes()
    pickled = tmp_path / "pickled.npz"
    np.savez(pickled, a=np.array([{"x": 1}], dtype=object))
    cases = {
        "text.npz": (b"garbage\n", "not a zip archive"),
        "empty.npz": (b"", "not a zip archive"),
        "cut.npz": (data[: len(data) // 2], "damaged or cut short"),
        "pickled.npz": (pickled.read_bytes(), "damaged or cut short"),
    }
    for name, (content, says) in cases.items():
        (tmp_path / name).write_bytes(content)
        with pytest.raises(NpzError, match=says) as e:
            read_npz(tmp_path / name)
        assert str(e.value).startswith(str(tmp_path / name)) and isinstance(e.value, ValueError)
        # the same bytes handed over in memory (as a checked shard is): same error,
        # named by the path given, which need not exist
        with pytest.raises(NpzError, match=says) as e:
            read_npz(tmp_path / "in-memory" / name, content)
        assert str(e.value).startswith(str(tmp_path / "in-memory" / name))
    from_bytes = read_npz(tmp_path / "not-read.npz", data)
    assert sorted(from_bytes) == ["a", "b"]
    np.testing.assert_array_equal(from_bytes["b"], got["b"])
    np.save(tmp_path / "array.npy", np.zeros(3))
    with pytest.raises(NpzError, match="not a zip archive"):
        read_npz(tmp_path / "array.npy")
    with pytest.raises(FileNotFoundError):
        read_npz(tmp_path / "none.npz")
