"""Atomic writes: whole files or nothing, the permissions open() gives, no clobbering when asked not to."""

import os
import stat

import pytest

from shiftbench.io import atomic_write


def test_writes_whole_files_with_the_usual_permissions(tmp_path):
    path = atomic_write(tmp_path / "a" / "f.json", lambda f: f.write(b"{}"))
    assert path.read_bytes() == b"{}"
    mask = os.umask(0)
    os.umask(mask)
    assert stat.S_IMODE(path.stat().st_mode) == 0o666 & ~mask  # readable by a web server, like open() makes
    atomic_write(path, lambda f: f.write(b"[1]"))
    assert path.read_bytes() == b"[1]"


def test_refuses_to_clobber_and_leaves_nothing_behind(tmp_path):
    path = atomic_write(tmp_path / "f", lambda f: f.write(b"old"))
    with pytest.raises(FileExistsError):
        atomic_write(path, lambda f: f.write(b"new"), overwrite=False)

    def fail(f):
        f.write(b"half")
        raise RuntimeError("disk on fire")

    with pytest.raises(RuntimeError):
        atomic_write(path, fail)
    assert path.read_bytes() == b"old" and [p.name for p in tmp_path.iterdir()] == ["f"]
