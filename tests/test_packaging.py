"""What `pip install .` (no extras) promises: the environments work without the training and leaderboard stacks."""

import subprocess
import sys
from pathlib import Path

import pytest

tomllib = pytest.importorskip("tomllib")  # the standard library's from Python 3.11

ROOT = Path(__file__).resolve().parents[1]

WITHOUT_EXTRAS = """
import importlib.abc, sys
BLOCKED = {"torch", "stable_baselines3", "sb3_contrib", "pandas", "rliable", "matplotlib", "tensorboard", "arch"}
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] in BLOCKED:
            raise ImportError(f"{name} is not installed (blocked)")
sys.meta_path.insert(0, Blocked())
import gymnasium as gym
import shiftbench
for s in shiftbench.suites():
    if s.has_env:
        env = gym.make(s.env_id)
        env.reset(seed=0)
        env.step(env.action_space.sample())
        env.close()
print("ok", len([s for s in shiftbench.suites() if s.has_env]))
"""


def test_every_env_id_works_without_the_extras():
    out = subprocess.run([sys.executable, "-c", WITHOUT_EXTRAS], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0, out.stderr
    import shiftbench

    assert out.stdout.split()[-2:] == ["ok", str(sum(s.has_env for s in shiftbench.suites()))]


def test_the_base_requirements_are_the_environments_and_the_extras_the_rest():
    project = tomllib.loads((ROOT / "pyproject.toml").read_text())["project"]
    base = {r.split(">")[0].split("<")[0].split("=")[0] for r in project["dependencies"]}
    assert base == {"numpy", "gymnasium", "gymnasium-robotics", "mujoco"}
    extras = project["optional-dependencies"]
    assert {"train", "leaderboard", "all", "test"} <= set(extras)
    assert any(r.startswith("torch") for r in extras["train"]) and extras["all"] == ["shiftbench[train,leaderboard]"]


WITHOUT_TRAIN = """
import importlib.abc, sys
class Blocked(importlib.abc.MetaPathFinder):
    def find_spec(self, name, path=None, target=None):
        if name.split(".")[0] == "torch":
            raise ModuleNotFoundError(f"No module named {name!r}", name=name)
sys.meta_path.insert(0, Blocked())
from shiftbench_app.cli import main
sys.exit(main(["train", "rl2", "PointNav-OOS", "--budget", "smoke", "--out", sys.argv[1]]))
"""


def test_the_command_names_the_extra_to_install_when_torch_is_missing(tmp_path):
    out = subprocess.run([sys.executable, "-c", WITHOUT_TRAIN, str(tmp_path / "run")], capture_output=True, text=True)
    assert out.returncode == 2 and "Traceback" not in out.stderr
    assert "install the train extra: pip install 'shiftbench[train]'" in out.stderr
