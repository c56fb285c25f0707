"""Checkpoints that cannot run code and whose corruption is detected: tensors in a file named by its hash, a manifest.

A checkpoint ``NAME`` in a directory is two files:

- ``NAME.<sha256[:16]>.pt``: the state, written by ``torch.save`` and read with ``torch.load(weights_only=True)``,
  so it holds tensors and plain containers only (dicts, lists, tuples, strings, numbers, None); NumPy arrays are
  stored as tensors. Nothing in it is unpickled as code.
- ``NAME.json``: the manifest, naming the file, its SHA-256 and the writer's ``status`` (counters, whether the run
  finished: readable without loading the state), sealed by a SHA-256 of its own canonical text.

A save writes the state file, then replaces the manifest atomically (the commit point), then removes the state
files of earlier saves: a process killed at any moment leaves the previous checkpoint or the new one, never a
mix. A load refuses, naming the file and what to do, a manifest that is not exactly what a save writes, a state
file whose hash differs, and a state that holds anything but tensors and plain containers.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import pathlib
import signal
import sys
import threading
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch

from shiftbench.io import atomic_write

__all__ = [
    "CheckpointError",
    "Interrupted",
    "StopRequest",
    "checkpoint_status",
    "load_checkpoint",
    "save_checkpoint",
]

FORMAT = 1
_SEAL = "manifest_sha256"


class CheckpointError(ValueError):
    """A checkpoint that is missing, damaged or not one this code writes; the message names the file."""


def _tensors(obj: Any) -> Any:
    """``obj`` with every NumPy array (and NumPy scalar) replaced by a tensor (and a Python number)."""
    if isinstance(obj, np.ndarray):
        return torch.from_numpy(np.ascontiguousarray(obj))
    if isinstance(obj, np.generic):
        return obj.item()
    if isinstance(obj, Mapping):
        return {k: _tensors(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple)):
        return type(obj)(_tensors(v) for v in obj)
    return obj


def _canonical(manifest: Mapping[str, Any]) -> str:
    return json.dumps(manifest, indent=1, sort_keys=True) + "\n"


def _sha256(data: bytes) -> str:
    return hashlib.sha256(data).hexdigest()


def _manifest_path(path: str | os.PathLike) -> pathlib.Path:
    path = pathlib.Path(path)
    return path if path.suffix == ".json" else path.with_name(path.name + ".json")


def save_checkpoint(path: str | os.PathLike, state: Mapping[str, Any], **status: Any) -> pathlib.Path:
    """Save ``state`` as the checkpoint ``path`` (``DIR/NAME`` or ``DIR/NAME.json``); returns the manifest's path.

    Args:
        path: where the checkpoint lives; the manifest is ``NAME.json`` beside its state file.
        state: tensors and plain containers (NumPy arrays become tensors).
        **status: JSON values readable by :func:`checkpoint_status` without loading the state.
    """
    manifest_path = _manifest_path(path)
    name = manifest_path.stem
    buffer = io.BytesIO()
    torch.save(_tensors(dict(state)), buffer)
    data = buffer.getvalue()
    digest = _sha256(data)
    file = f"{name}.{digest[:16]}.pt"
    atomic_write(manifest_path.parent / file, lambda f: f.write(data))
    body = {"format": FORMAT, "file": file, "sha256": digest, "bytes": len(data), "status": status}
    manifest = {**body, _SEAL: _sha256(_canonical(body).encode())}
    atomic_write(manifest_path, lambda f: f.write(_canonical(manifest).encode()))
    for old in manifest_path.parent.glob(f"{name}.*.pt"):
        if old.name != file:
            old.unlink(missing_ok=True)
    return manifest_path


def _manifest(path: str | os.PathLike) -> dict[str, Any]:
    manifest_path = _manifest_path(path)
    damaged = f"checkpoint manifest {manifest_path} is damaged"
    try:
        text = manifest_path.read_bytes().decode()
        manifest = json.loads(text)
    except FileNotFoundError:
        raise CheckpointError(f"checkpoint {manifest_path} does not exist") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError, RecursionError) as e:
        raise CheckpointError(f"{damaged} ({type(e).__name__}); delete the directory to start afresh") from None
    if not isinstance(manifest, dict) or text != _canonical(manifest):
        raise CheckpointError(f"{damaged} (not as written); delete the directory to start afresh")
    seal = manifest.pop(_SEAL, None)
    if seal != _sha256(_canonical(manifest).encode()):
        raise CheckpointError(f"{damaged} (its {_SEAL} does not match); delete the directory to start afresh")
    if manifest.get("format") != FORMAT:
        raise CheckpointError(f"{manifest_path} has format {manifest.get('format')!r}; this code reads {FORMAT}")
    return manifest


def checkpoint_status(path: str | os.PathLike) -> dict[str, Any] | None:
    """The ``status`` saved with the checkpoint ``path``, or None when there is none (the state is not read).

    Raises:
        CheckpointError: the manifest exists but is damaged.
    """
    if not _manifest_path(path).exists():
        return None
    return _manifest(path)["status"]


def load_checkpoint(path: str | os.PathLike) -> dict[str, Any]:
    """The state saved as the checkpoint ``path``, after checking its hash; nothing in it is unpickled as code.

    Raises:
        CheckpointError: no checkpoint, a damaged manifest, a state file that is missing or whose SHA-256 differs
            from the manifest's, or a state that holds anything but tensors and plain containers.
    """
    manifest_path = _manifest_path(path)
    manifest = _manifest(manifest_path)
    file = manifest_path.parent / str(manifest["file"])
    if pathlib.Path(str(manifest["file"])).name != manifest["file"]:
        raise CheckpointError(f"{manifest_path} names {manifest['file']!r}, not a file beside it")
    try:
        data = file.read_bytes()
    except OSError as e:
        raise CheckpointError(
            f"checkpoint {file} cannot be read ({e.strerror}); delete the directory to start afresh"
        ) from None
    if _sha256(data) != manifest["sha256"]:
        raise CheckpointError(
            f"checkpoint {file} is corrupt (its SHA-256 differs from {manifest_path.name}'s); "
            "delete the directory to start afresh"
        )
    try:
        state = torch.load(io.BytesIO(data), weights_only=True)
    except Exception as e:  # weights_only refuses any object but tensors and plain containers
        raise CheckpointError(
            f"checkpoint {file} holds more than tensors and plain containers ({type(e).__name__}); "
            "it was not written by this code and is not loaded"
        ) from None
    if not isinstance(state, dict):
        raise CheckpointError(f"checkpoint {file} holds a {type(state).__name__}, not a state dict")
    return state


class Interrupted(RuntimeError):
    """Training stopped at a checkpoint on request (Ctrl-C); the message says how to resume."""


class StopRequest:
    """Ctrl-C (SIGINT) as a request to stop at the next checkpoint instead of an exception wherever the code is.

    Inside ``with StopRequest() as stop:`` the first SIGINT only sets ``stop.requested``; a training loop checks it
    after each iteration, saves a checkpoint there (so a resumed run continues exactly) and raises
    :class:`Interrupted`. A second SIGINT interrupts at once (``KeyboardInterrupt``). In a Ray worker the
    scheduler's request to stop arrives as this SIGINT (:mod:`baselines.scheduler`). Outside the main thread
    the handler cannot be installed and ``requested`` stays false.
    """

    def __init__(self) -> None:
        self.requested = False
        self._previous = None

    def _handle(self, signum, frame) -> None:
        if self.requested:
            raise KeyboardInterrupt
        self.requested = True
        print("stopping at the next checkpoint (Ctrl-C again to stop at once)", file=sys.stderr, flush=True)

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def __exit__(self, *exc) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)
