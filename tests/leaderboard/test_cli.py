"""The ``shiftbench`` command and the README's set-up commands."""

import pathlib
import re
import shutil
import signal
import subprocess
import sys
import time

import pytest

import shiftbench
from leaderboard.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_list_prints_every_suite_of_the_registry(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for s in shiftbench.suites():
        (row,) = [line for line in lines if line.startswith(s.env_id + " ")]
        f = s.family
        cells = row.split()
        assert cells[1:6] == [str(f.obs_dim), str(f.meta_obs_dim), str(f.action_dim), str(f.horizon), str(f.k)]
        assert str(s.train.magnitude) in row
        assert ", ".join(str(t.magnitude) for t in s.tests) in row


def test_list_markdown_has_one_row_per_suite(capsys):
    main(["list", "--markdown"])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ShiftBench/")]
    assert len(rows) == len(shiftbench.suites())


def test_unknown_command_exits_with_usage(capsys):
    with pytest.raises(SystemExit) as e:
        main(["lst"])
    assert e.value.code == 2
    assert "invalid choice: 'lst'" in capsys.readouterr().err


@pytest.mark.skipif(shutil.which("shiftbench") is None, reason="console script not installed")
def test_console_script_runs():
    out = subprocess.run(["shiftbench", "list"], capture_output=True, text=True, check=True).stdout
    assert "ShiftBench/PointNav-OOS-v0" in out


def test_ci_runs_exactly_the_readme_test_command():
    readme = (ROOT / "README.md").read_text()
    commands = re.search(r"```bash\n(.*?)```", readme, re.S).group(1).strip().splitlines()
    assert commands[0].endswith("shiftbench reproduce PointNav-OOS")  # the main job
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == commands[1]


STOPPED_POOL = """
import multiprocessing as mp, time
from concurrent.futures import ProcessPoolExecutor
from leaderboard.cli import stop_workers_on_sigterm
if __name__ == "__main__":
    stop_workers_on_sigterm()
    with ProcessPoolExecutor(1, mp_context=mp.get_context("spawn")) as pool:
        pool.submit(time.sleep, 120)  # a member job that would go on writing after its command was killed
        while not mp.active_children():
            time.sleep(0.05)
        time.sleep(1.0)
        print(*[child.pid for child in mp.active_children()], flush=True)
        time.sleep(120)
"""


def _alive(pid: int) -> bool:
    status = pathlib.Path(f"/proc/{pid}/status")
    try:
        return "\tZ" not in next(line for line in status.read_text().splitlines() if line.startswith("State:"))
    except FileNotFoundError:
        return False


def test_sigterm_stops_the_worker_processes_too(tmp_path):
    script = tmp_path / "pool.py"
    script.write_text(STOPPED_POOL)
    proc = subprocess.Popen([sys.executable, str(script)], stdout=subprocess.PIPE, text=True)
    workers = [int(pid) for pid in proc.stdout.readline().split()]
    assert workers and all(_alive(pid) for pid in workers)
    proc.send_signal(signal.SIGTERM)
    assert proc.wait(timeout=60) == 128 + signal.SIGTERM
    deadline = time.time() + 10
    while any(_alive(pid) for pid in workers) and time.time() < deadline:
        time.sleep(0.05)
    assert not any(_alive(pid) for pid in workers)
