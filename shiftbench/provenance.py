"""Where a result came from: the code (its git commit), the packages, and the machine.

A training repeats bit for bit on one machine, but on another CPU the BLAS may take other kernels, round an update
differently, and a recurrent learner grows that last bit into another policy; so a run's training sessions and
the records scored from it keep the machine beside the code, and two results that differ can be told apart by
what made them.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import pathlib
import platform
import subprocess
from importlib import metadata

import shiftbench
from shiftbench.io import atomic_write

__all__ = ["PACKAGES", "PROVENANCE", "code_commit", "machine", "packages", "start_session"]

#: The packages whose versions a run and a record keep.
PACKAGES = (
    "shiftbench",
    "numpy",
    "torch",
    "gymnasium",
    "gymnasium-robotics",
    "mujoco",
    "stable-baselines3",
    "sb3-contrib",
)
#: The file a training session writes into its log directory (:func:`start_session`).
PROVENANCE = "provenance.json"


def packages() -> dict[str, str]:
    """``{package: version}`` of :data:`PACKAGES` (``"not installed"`` for one that is not)."""
    out = {}
    for name in PACKAGES:
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = "not installed"
    return out


def code_commit() -> tuple[str | None, bool | None]:
    """``(commit, dirty)`` of the git checkout this code runs from: the ``HEAD`` commit and whether tracked files
    differ from it; ``(None, None)`` for an installed copy that is not a git checkout (or without git)."""
    root = pathlib.Path(__file__).resolve().parents[1]
    if not (root / ".git").exists():
        return None, None
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "HEAD"], capture_output=True, text=True, check=True)
        status = subprocess.run(
            ["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no"],
            capture_output=True,
            text=True,
            check=True,
        )
    except (OSError, subprocess.CalledProcessError):
        return None, None
    return head.stdout.strip(), bool(status.stdout.strip())


def _cpu_model() -> str:
    try:
        for line in pathlib.Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def machine() -> dict[str, str]:
    """What of the machine decides the numbers, all strings: ``cpu`` (its model name), ``cpu_capability`` (the
    instruction set PyTorch's kernels dispatch to, ``"AVX512"``), ``blas`` (PyTorch's BLAS), ``mkl_cbwr`` (MKL's
    conditional numerical reproducibility setting, ``"unset"`` by default), ``processors`` and ``platform``."""
    import torch

    return {
        "cpu": _cpu_model(),
        "cpu_capability": str(torch.backends.cpu.get_cpu_capability()),
        "blas": "mkl" if torch.backends.mkl.is_available() else "other",
        "mkl_cbwr": os.environ.get("MKL_CBWR", "unset"),
        "processors": str(os.cpu_count()),
        "platform": platform.platform(),
    }


def start_session(logs: str | os.PathLike) -> pathlib.Path:
    """The log directory of a new training session, ``logs/<n>`` (``n`` counts the sessions: a resume starts one),
    created with its :data:`PROVENANCE` file: the code's version and commit, the packages, the machine and the
    start time (UTC), so that a run resumed elsewhere says which machine trained which part."""
    logs = pathlib.Path(logs)
    session = logs / str(len(list(logs.iterdir())) if logs.exists() else 0)
    commit, dirty = code_commit()
    provenance = {
        "code_version": shiftbench.__version__,
        "code_commit": commit,
        "code_dirty": dirty,
        "packages": packages(),
        "machine": machine(),
        "started": dt.datetime.now(dt.timezone.utc).isoformat(),
    }
    atomic_write(session / PROVENANCE, lambda f: f.write(json.dumps(provenance, indent=2).encode()), overwrite=False)
    return session
