"""Files: writing one so that a killed job never leaves it half written, and reading
an .npz archive with an error that names the file and what is wrong with it."""

from __future__ import annotations

import io
import os
import pathlib
import secrets
import zipfile

import numpy as np


def write_atomic(path: str | os.PathLike, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder, flushed
    to disk and then renamed over ``path``: readers see the old file or the new one,
    never part of one. The temporary file (the usual permissions, a name of its own
    per writer) is removed if the write fails.

    Example:
        >>> write_atomic("/tmp/s2g-example.json", b"{}")
    """
    path = pathlib.Path(path)
    tmp = path.with_name(f".{path.name}.{os.getpid()}-{secrets.token_hex(4)}.tmp")
    try:
        with open(tmp, "xb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


class NpzError(ValueError):
    """A file that is not a readable .npz archive of arrays; ``reason`` says why."""

    def __init__(self, path: str | os.PathLike, reason: str):
        super().__init__(f"{path}: {reason}")
        self.reason = reason


def read_npz(path: str | os.PathLike, data: bytes | None = None) -> dict[str, np.ndarray]:
    """Every array of the .npz archive at ``path``, read into memory; with ``data``,
    the archive is those bytes (already read, e.g. to check them) and ``path`` only
    names it in errors.

    Raises `NpzError` (a ValueError) when the file is not a zip archive (numpy would
    try to read it as a pickle, and say so) or is damaged or cut short, and
    FileNotFoundError when it is missing.

    Example:
        >>> read_npz("outputs/observation.npz")["points"].shape
        (1, 2048, 3)
    """
    if data is None:
        with open(path, "rb") as f:
            magic = f.read(4)
    else:
        magic = data[:4]
    if magic != b"PK\x03\x04":
        raise NpzError(path, f"not a zip archive (.npz) of arrays; it starts with {magic!r}")
    try:
        with np.load(path if data is None else io.BytesIO(data), allow_pickle=False) as z:
            return {k: z[k] for k in z.files}
    except (OSError, EOFError, ValueError, zipfile.BadZipFile) as e:
        raise NpzError(path, f"damaged or cut short ({type(e).__name__}: {e})") from e
