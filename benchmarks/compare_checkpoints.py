"""Compare two run or family directories checkpoint by checkpoint: did two trainings produce the same thing?

    python benchmarks/compare_checkpoints.py DIR_A DIR_B

Every checkpoint manifest (a ``.json`` with a tensor file beside it: :mod:`baselines.checkpoint`) under ``DIR_A``
is matched by its path relative to the directory with the one under ``DIR_B``, and both are read the way the code
reads them (no unpickling) and compared entry by entry: tensors and arrays exactly (shape, dtype and every bit),
other values by equality, except the fields of :data:`PROVENANCE` (how long a stage took, where the run it started
from lies), which differ between any two runs. The
plain JSON files beside them (``member.json``, ``run.json``, ...) are compared the same way. Prints every
difference and a count per file, and exits 1 if there is one (a file in one directory only counts), 0 otherwise.
Use it for a training done by two code versions (a ``git worktree`` of the older commit with ``PYTHONPATH`` set to
it), e.g. to show that a restructuring left training unchanged.
"""

from __future__ import annotations

import argparse
import json
import pathlib
import sys
from typing import Any

import numpy as np
import torch

from baselines.checkpoint import CheckpointError, load_checkpoint

#: Fields that say how long something took or where its inputs lie, not what it computed.
PROVENANCE = frozenset({"wall_time", "wall_s", "seconds", "created", "dataset_s", "task_model_s", "rl2_run"})


def entries(value: Any, where: str = "") -> dict[str, Any]:
    """``value``'s leaves by path (``/key`` for a mapping, ``[i]`` for a sequence), :data:`PROVENANCE` left out."""
    if isinstance(value, dict):
        out: dict[str, Any] = {}
        for key, item in value.items():
            if key not in PROVENANCE:
                out.update(entries(item, f"{where}/{key}"))
        return out
    if isinstance(value, list | tuple):
        out = {}
        for i, item in enumerate(value):
            out.update(entries(item, f"{where}[{i}]"))
        return out
    return {where: value}


def same(a: Any, b: Any) -> bool:
    """Whether two leaves are equal: tensors and arrays bit for bit (NaN equal to NaN), others by ``==``."""
    if isinstance(a, torch.Tensor) and isinstance(b, torch.Tensor):
        a, b = a.numpy(), b.numpy()
    if isinstance(a, np.ndarray) and isinstance(b, np.ndarray):
        return a.shape == b.shape and a.dtype == b.dtype and a.tobytes() == b.tobytes()
    return type(a) is type(b) and (a == b or (a != a and b != b))


def read(path: pathlib.Path) -> Any:
    """A checkpoint manifest's content with its tensors, or a plain JSON file's."""
    try:
        return load_checkpoint(path)
    except CheckpointError:
        return json.loads(path.read_text())


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("a", type=pathlib.Path)
    parser.add_argument("b", type=pathlib.Path)
    args = parser.parse_args()
    files_a = {p.relative_to(args.a) for p in args.a.rglob("*.json")}
    files_b = {p.relative_to(args.b) for p in args.b.rglob("*.json")}
    found = 0
    for name in sorted(files_a ^ files_b):
        print(f"{name}: only in {'A' if name in files_a else 'B'}")
        found += 1
    for name in sorted(files_a & files_b):
        a, b = entries(read(args.a / name)), entries(read(args.b / name))
        differ = [key for key in sorted(set(a) & set(b)) if not same(a[key], b[key])]
        differ += [f"{key} (only in {'A' if key in a else 'B'})" for key in sorted(set(a) ^ set(b))]
        for key in differ:
            print(f"{name}: {key}")
        print(f"{name}: {len(a)} entries, {len(differ)} differ")
        found += len(differ)
    print(f"{found} differences")
    sys.exit(1 if found else 0)


if __name__ == "__main__":
    main()
