"""Commands run as a user runs them: in a subprocess, with RL2's smoke budget made long enough to interrupt."""

import os
import pathlib
import sys
import types

import pytest

#: Imported by every Python process started with its directory on PYTHONPATH, the Ray workers too (they inherit
#: the command's environment): smoke RL2 runs of SMOKE_ITERATIONS iterations with no evaluation pauses, each
#: iteration at least SMOKE_ITERATION_SECONDS long (a kill then lands mid-run however fast the machine).
LONG_SMOKE = """
import dataclasses, functools, os, time
if os.environ.get("SMOKE_ITERATIONS"):
    from baselines.rl2 import config
    from baselines.rl2.recurrent_sac import RecurrentSAC
    for key in [k for k in config._TABLE if k[1] == "smoke"]:
        config._TABLE[key] = dataclasses.replace(
            config._TABLE[key], iterations=int(os.environ["SMOKE_ITERATIONS"]), eval_every=0
        )
    seconds = float(os.environ.get("SMOKE_ITERATION_SECONDS", "0"))
    if seconds > 0:
        train_iteration = RecurrentSAC.train_iteration

        @functools.wraps(train_iteration)
        def slow_iteration(self):
            start = time.monotonic()
            logs = train_iteration(self)
            time.sleep(max(0.0, seconds - (time.monotonic() - start)))
            return logs

        RecurrentSAC.train_iteration = slow_iteration
"""


@pytest.fixture
def long_smoke(tmp_path):
    """``env(iterations, seconds=0.0)``: the environment of a command whose smoke RL2 runs train ``iterations``
    iterations of at least ``seconds`` each."""
    site = tmp_path / "site-long-smoke"
    site.mkdir()
    (site / "sitecustomize.py").write_text(LONG_SMOKE)

    def env(iterations: int, seconds: float = 0.0) -> dict[str, str]:
        path = os.pathsep.join(p for p in (str(site), os.environ.get("PYTHONPATH", "")) if p)
        return {
            **os.environ,
            "PYTHONPATH": path,
            "SMOKE_ITERATIONS": str(iterations),
            "SMOKE_ITERATION_SECONDS": str(seconds),
        }

    return env


def _command(*args: str) -> list[str]:
    """The ``shiftbench`` command line, run by this interpreter."""
    return [sys.executable, "-m", "shiftbench_app.cli", *args]


def _descendants(pid: int) -> set[int]:
    """The processes ``pid`` started, and theirs (a Ray cluster's raylet and workers among them)."""
    children: dict[int, list[int]] = {}
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            parent = int(stat.read_text().rsplit(")", 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue
        children.setdefault(parent, []).append(int(stat.parent.name))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), []):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def _alive(pid: int) -> bool:
    """Whether ``pid`` runs (a zombie waiting for its parent does not)."""
    try:
        state = pathlib.Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return False
    return state != "Z"


def _task_process(label: str, driver: int) -> int | None:
    """The Ray worker process of ``driver``'s cluster running the task named ``label`` (Ray titles it
    ``ray::<name>``; another cluster on the machine may run a task of the same name)."""
    for pid in sorted(_descendants(driver)):
        try:
            title = pathlib.Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
        except OSError:
            continue
        if title.strip() == f"ray::{label}":
            return pid
    return None


@pytest.fixture
def processes():
    """``command(*args)``, ``descendants(pid)``, ``alive(pid)``, ``task_process(label, driver)`` (see their
    docstrings)."""
    return types.SimpleNamespace(command=_command, descendants=_descendants, alive=_alive, task_process=_task_process)
