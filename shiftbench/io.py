"""Atomic file writes: a reader sees the old file or the whole new one, never a part; nothing half-written stays."""

from __future__ import annotations

import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import BinaryIO

__all__ = ["atomic_write"]


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write(path: str | os.PathLike, write: Callable[[BinaryIO], object], overwrite: bool = True) -> pathlib.Path:
    """Write ``path`` through ``write(binary_file)`` atomically.

    The bytes go to a temporary file beside ``path`` (given the permissions ``open`` would give: 0o666 less the
    umask), are flushed to disk, and the file is then renamed over ``path`` (``overwrite``) or hard-linked into
    place, which fails if ``path`` exists. On any error the temporary file is removed.

    Raises:
        FileExistsError: ``overwrite`` is false and ``path`` exists (nothing is written).
    """
    path = pathlib.Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        os.fchmod(fd, 0o666 & ~_umask())
        with os.fdopen(fd, "wb") as f:
            write(f)
            f.flush()
            os.fsync(f.fileno())
        if overwrite:
            os.replace(tmp, path)
        else:
            os.link(tmp, path)  # atomic, and fails if path exists
    finally:
        pathlib.Path(tmp).unlink(missing_ok=True)
    return path
