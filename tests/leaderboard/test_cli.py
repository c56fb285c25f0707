"""The ``shiftbench`` command and the README's set-up commands."""

import pathlib
import re
import shutil
import subprocess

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
