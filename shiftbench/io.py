"""Files: atomic writes (a reader sees the old file or the whole new one, never a part), JSON reads that name the
file they refuse, and output directories checked before any work."""

from __future__ import annotations

import json
import os
import pathlib
import tempfile
from collections.abc import Callable
from typing import Any, BinaryIO

__all__ = ["FileFormatError", "atomic_write", "read_json", "writable_dir"]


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


class FileFormatError(ValueError):
    """A file that cannot be read as what it should be; the message names the file (``path``) and why (``reason``)."""

    def __init__(self, path: pathlib.Path, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason


def read_json(path: str | os.PathLike, kind: type = dict) -> Any:
    """The JSON value in ``path`` (UTF-8), which must be a ``kind`` (``dict``: an object).

    Raises:
        FileFormatError: the file cannot be read, is not UTF-8 or JSON, is nested too deeply, or holds another
            kind of value; the message names the file.
    """
    path = pathlib.Path(path)
    try:
        value = json.loads(path.read_bytes().decode("utf-8"))
    except OSError as e:
        raise FileFormatError(path, f"cannot be read ({e.strerror or e})") from None
    except UnicodeDecodeError:
        raise FileFormatError(path, "not a readable JSON file (not UTF-8 text)") from None
    except RecursionError:
        raise FileFormatError(path, "not a readable JSON file (nested too deeply)") from None
    except json.JSONDecodeError as e:
        raise FileFormatError(path, f"not a readable JSON file ({e})") from None
    if not isinstance(value, kind):
        expected = "an object" if kind is dict else f"a {kind.__name__}"
        raise FileFormatError(path, f"must hold {expected}, got a {type(value).__name__}")
    return value


def writable_dir(path: str | os.PathLike, name: str) -> pathlib.Path:
    """``path`` as a directory this process can write files into, created if missing (with its parents).

    Checked before any work, so that a run never ends by failing to save what it did.

    Raises:
        ValueError: naming ``name``: ``path`` is a file, or the directory cannot be created or written into.
    """
    path = pathlib.Path(path)
    if path.exists() and not path.is_dir():
        raise ValueError(f"{name} {path} is a file, not a directory")
    try:
        path.mkdir(parents=True, exist_ok=True)
        with tempfile.TemporaryFile(dir=path):
            pass
    except OSError as e:
        raise ValueError(f"{name} {path} cannot be written into ({e.strerror or e})") from None
    return path
