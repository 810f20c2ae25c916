"""Atomic writes: all or nothing, nothing left behind."""

import os
import stat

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
