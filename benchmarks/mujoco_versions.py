"""Which mujoco versions every MuJoCo family constructs and steps with, and where Fetch's gripper starts (the
origin of ObjectLoc's and BlockPush's tasks): what sets pyproject's mujoco bounds.

For each version: ``pip install --no-deps --target DIR mujoco==VERSION`` (a temporary folder, nothing else
changes), then a fresh interpreter with that folder first on its path makes one env of each MuJoCo family,
resets it and takes a few random steps, and prints one line per version.

    python benchmarks/mujoco_versions.py [3.3.7 3.6.0 3.7.0 3.11.0 3.12.0]
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

CHECK = """
import warnings
warnings.filterwarnings("ignore")
import gymnasium as gym
import mujoco
import shiftbench
results = []
for family in ("WheeledNav", "AntNav", "ObjectLoc", "BlockPush"):
    try:
        env = gym.make(f"ShiftBench/{family}-OOS-v0")
        env.reset(seed=0)
        for _ in range(5):
            env.step(env.action_space.sample())
        env.close()
        fetch = getattr(env.unwrapped, "fetch", None)
        start = "" if fetch is None else f" (gripper start x {fetch.initial_gripper_xpos[0]:.3f} m)"
        results.append(f"{family} ok{start}")
    except Exception as e:  # what fails with this version is the measurement
        results.append(f"{family} FAILS ({type(e).__name__})")
print(f"mujoco {mujoco.__version__}: " + ", ".join(results))
"""


def check(version: str) -> str:
    """One line: the version and what each MuJoCo family did with it (``ok`` or ``FAILS (Error)``)."""
    with tempfile.TemporaryDirectory() as target:
        install = [sys.executable, "-m", "pip", "install", "-q", "--no-deps", "--target", target, f"mujoco=={version}"]
        subprocess.run(install, check=True, capture_output=True)
        env = {**os.environ, "PYTHONPATH": os.pathsep.join([target, os.environ.get("PYTHONPATH", "")])}
        out = subprocess.run([sys.executable, "-c", CHECK], env=env, capture_output=True, text=True, check=True)
        return out.stdout.strip().splitlines()[-1]


def main() -> None:
    for version in sys.argv[1:] or ["3.3.7", "3.6.0", "3.7.0", "3.11.0", "3.12.0"]:
        print(check(version), flush=True)


if __name__ == "__main__":
    main()
