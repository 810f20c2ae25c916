"""Writing a file so that a killed job never leaves it half written."""

from __future__ import annotations

import os
import pathlib
import secrets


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
