"""The ``shiftbench`` command and the README's set-up commands."""

import contextlib
import io
import json
import os
import pathlib
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import time

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import shiftbench
from shiftbench_app.cli import main

ROOT = pathlib.Path(__file__).resolve().parents[2]


def test_list_prints_every_suite_of_the_registry(capsys):
    assert main(["list"]) == 0
    lines = capsys.readouterr().out.splitlines()
    for s in shiftbench.suites(all_versions=True):
        (row,) = [line for line in lines if line.startswith(s.env_id + " ")]
        f = s.family
        cells = row.split()
        assert cells[1:6] == [str(f.obs_dim), str(f.meta_obs_dim), str(f.action_dim), str(f.horizon), str(f.k)]
        assert str(s.train.magnitude) in row
        assert ", ".join(str(t.magnitude) for t in s.tests) in row
        assert s.fingerprint in row
        assert row.endswith("superseded by v1" if s.superseded else "current")
    assert shiftbench.suite("WindNav-OOS-v0").superseded


def test_list_markdown_has_one_row_per_suite(capsys):
    main(["list", "--markdown"])
    rows = [line for line in capsys.readouterr().out.splitlines() if line.startswith("| ShiftBench/")]
    assert len(rows) == len(shiftbench.suites(all_versions=True))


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


@pytest.mark.slow
def test_sigterm_stops_reproduce_and_every_process_it_started(tmp_path, long_smoke, processes):
    out = tmp_path / "reproduce"
    argv = processes.command("reproduce", "PointNav-OOS", "--budget", "smoke", "--methods", "rl2", "--out", str(out))
    proc = subprocess.Popen(argv, env=long_smoke(300), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    log = out / "runs" / "rl2-sac-PointNav-OOS-v0-seed0" / "logs" / "0" / "progress.csv"
    deadline = time.time() + 300
    while not log.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    started = processes.descendants(proc.pid)  # the Ray cluster: its services and the workers training
    assert processes.task_process("rl2_training_seed0", proc.pid) is not None  # training, in a Ray worker
    proc.send_signal(signal.SIGTERM)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == 128 + signal.SIGTERM and "Traceback" not in err, err
    deadline = time.time() + 30
    while any(processes.alive(pid) for pid in started) and time.time() < deadline:
        time.sleep(0.1)
    assert not [pid for pid in started if processes.alive(pid)]  # no worker goes on writing into the runs


# ------------------------------------------------------------------------------------------- bad input, fuzzed
FUZZ = settings(max_examples=200, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])


def refused(argv: list[str]) -> tuple[int, str]:
    """Run the command; its exit status (argparse's SystemExit too) and stderr. Any other exception fails."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code = main(argv)
        except SystemExit as e:
            code = e.code
    return code, err.getvalue()


def one_line(err: str) -> bool:
    """One message (argparse adds its usage line before it), no traceback."""
    lines = [line for line in err.splitlines() if line.strip() and not line.startswith(("usage:", "   "))]
    return len(lines) == 1 and "Traceback" not in err


BAD_SEEDS = st.one_of(
    st.integers(max_value=-1).map(str),
    st.integers(min_value=2**31).map(str),
    st.floats(allow_nan=True).map(repr),
    st.text(max_size=6).filter(lambda t: not (t.isascii() and t.isdigit() and int(t) < 2**31)),
    st.sampled_from(["1e25", "", " ", " 3", "3_0", "0x10", "1.0", "nan", "--", "٣"]),
)


@FUZZ
@given(seed=BAD_SEEDS)
def test_a_bad_seed_is_refused_before_anything_is_written(seed):
    with tempfile.TemporaryDirectory() as tmp:
        out = pathlib.Path(tmp) / "run"
        code, err = refused(["train", "rl2", "PointNav-OOS", "--budget", "smoke", f"--seed={seed}", "--out", str(out)])
        assert code == 2 and one_line(err) and "seed must be an integer in [0, 2147483647]" in err
        assert not out.exists()


@pytest.mark.parametrize(
    "flag", [["--rl2", "x"], ["--task-model", "vanilla"], ["--epsilons", "0,0.2"], ["--imagined-prior", "aggregate"]]
)
def test_a_family_option_given_to_another_method_is_refused_before_anything_is_written(tmp_path, flag):
    out = tmp_path / "run"
    code, err = refused(["train", "rl2", "PointNav-OOS", "--budget", "smoke", "--out", str(out), *flag])
    assert code == 2 and one_line(err) and f"{flag[0]} applies to diametr only" in err
    assert not out.exists()


LISTS = st.lists(st.sampled_from(["0", "1", "", " ", "x", "-1", "1.5", "1e25", "train", "test-9", "nan"]), max_size=4)


@FUZZ
@given(items=LISTS)
def test_seed_lists_split_lists_and_epsilons_with_a_bad_item_are_refused(items):
    value = ",".join(items)
    with tempfile.TemporaryDirectory() as tmp:
        out = [pathlib.Path(tmp) / name for name in ("reproduce", "results", "family")]
        seeds_ok = items and all(i.isdigit() for i in items) and len(set(items)) == len(items)
        if not seeds_ok:
            code, err = refused(
                ["reproduce", "PointNav-OOS", "--budget", "smoke", f"--seeds={value}", "--out", str(out[0])]
            )
            assert code == 2 and one_line(err) and not out[0].exists()
        if not items or not set(items) <= {"train"}:
            code, err = refused(["reference", "oracle", "PointNav-OOS", f"--splits={value}", "--results", str(out[1])])
            assert code == 2 and one_line(err) and not out[1].exists()
        if not items or any(i in ("train", "test-9", "x", "", " ", "-1", "nan") for i in items):
            code, err = refused(["train", "diametr", "PointNav-OOS", f"--epsilons={value}", "--out", str(out[2])])
            assert code == 2 and one_line(err) and "generator" not in err and not out[2].exists()


JSON = st.recursive(
    st.none() | st.booleans() | st.integers() | st.floats() | st.text(max_size=8),
    lambda inner: st.lists(inner, max_size=3) | st.dictionaries(st.text(max_size=8), inner, max_size=3),
    max_leaves=8,
)


def _nested(good: dict) -> list[tuple[str, ...]]:
    """The paths of ``good``'s fields, those inside its objects too."""
    paths = []
    for key, value in good.items():
        paths.append((key,))
        if isinstance(value, dict):
            paths += [(key, *inner) for inner in _nested(value)]
    return paths


def _replaced(good: dict, path: tuple[str, ...], value) -> dict:
    out = json.loads(json.dumps(good))
    node = out
    for key in path[:-1]:
        node = node[key]
    node[path[-1]] = value
    return out


def _files(draw_json, good: dict) -> st.SearchStrategy:
    """Contents of a crafted file: random bytes, any JSON, or the good file with one field (at any depth) changed
    to any JSON value, or dropped."""
    paths = _nested(good)
    changed = st.tuples(st.sampled_from(paths), JSON).map(lambda pv: json.dumps(_replaced(good, *pv)))
    dropped = st.sampled_from(sorted(good)).map(lambda k: json.dumps({f: v for f, v in good.items() if f != k}))
    return st.one_of(st.binary(max_size=40), draw_json.map(json.dumps), changed, dropped).map(
        lambda x: x if isinstance(x, bytes) else x.encode()
    )


GOOD_CONFIG = {
    "method": "rl2",
    "backbone": "sac",
    "suite": "PointNav-OOS",
    "seed": 0,
    "budget": "smoke",
    "sac": {"num_envs": 4, "iterations": 3, "layers": [16], "cell": "lstm", "lr": 0.001},
    "code_version": "0.1.0",
    "created": "2026-12-15T00:00:00+00:00",
}


GOOD_FAMILY = {
    "suite": "PointNav-OOS",
    "epsilons": [0.0, 0.4],
    "seed": 0,
    "budget": "smoke",
    "task_model": "structured",
    "rl2_run": "/nowhere",
    "rl2_config": {"hidden": 16, "layers": [16], "cell": "lstm"},
}


#: What a crafted file is, the good file it is made from, and the command that reads it.
CRAFTED = {
    "run config.json": ("run", "config.json", GOOD_CONFIG, ["score", "{dir}", "--splits", "test-0"]),
    "family.json": ("family", "family.json", GOOD_FAMILY, ["adapt", "{dir}", "--split", "test-0"]),
}


@pytest.mark.parametrize("kind", sorted(CRAFTED))
@FUZZ
@given(data=st.data())
def test_a_crafted_run_config_or_family_file_is_refused_in_one_line(kind, data):
    folder, name, good, command = CRAFTED[kind]
    content = data.draw(_files(JSON, good), label=name)
    with tempfile.TemporaryDirectory() as tmp:
        directory, results = pathlib.Path(tmp) / folder, pathlib.Path(tmp) / "results"
        directory.mkdir()
        (directory / name).write_bytes(content)
        argv = [arg.format(dir=directory) for arg in command] + ["--results", str(results)]
        code, err = refused(argv)
        assert code == 2 and one_line(err) and not results.exists()


@FUZZ
@given(content=st.one_of(st.binary(max_size=60), JSON.map(lambda v: json.dumps(v).encode())))
def test_a_crafted_record_file_is_named_by_validate_and_left_out_by_build(content):
    with tempfile.TemporaryDirectory() as tmp:
        store = pathlib.Path(tmp) / "results"
        store.mkdir()
        (store / "crafted.json").write_bytes(content)
        code, err = refused(["leaderboard", "validate", str(store / "crafted.json")])
        assert code == 1 and one_line(err) and err.startswith("crafted.json: ")
        code, err = refused(["leaderboard", "build", str(store), "--out", str(pathlib.Path(tmp) / "site")])
        assert code == 2 and "left out" in err and "hold no valid records" in err and "Traceback" not in err


@pytest.mark.parametrize("flag", ["--out", "--results"])
def test_an_output_path_that_is_a_file_is_refused_before_any_work(tmp_path, flag):
    file = tmp_path / "a-file"
    file.write_text("mine")
    argv = {
        "--out": ["train", "rl2", "PointNav-OOS", "--budget", "smoke", "--out", str(file / "run")],
        "--results": ["reference", "oracle", "PointNav-OOS", "--splits", "train", "--results", str(file)],
    }[flag]
    code, err = refused(argv)
    assert code == 2 and one_line(err) and file.read_text() == "mine"
    from leaderboard.protocol import score_reference

    score_reference("oracle", "PointNav-OOS", tmp_path / "store", splits=["train"])
    code, err = refused(["leaderboard", "build", str(tmp_path / "store"), "--out", str(file)])
    assert code == 2 and one_line(err) and "is not a site built by shiftbench" in err and file.read_text() == "mine"


@pytest.mark.slow
def test_ctrl_c_stops_reproduce_at_checkpoints_in_one_line_and_leaves_no_process(tmp_path, long_smoke, processes):
    out = tmp_path / "reproduce"
    proc = subprocess.Popen(
        processes.command("reproduce", "PointNav-OOS", "--budget", "smoke", "--seeds", "0,1,2", "--out", str(out)),
        env=long_smoke(300),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal gives a command
    )
    logs = [out / "runs" / f"rl2-sac-PointNav-OOS-v0-seed{seed}" / "logs" / "0" / "progress.csv" for seed in (0, 1)]
    deadline = time.time() + 600
    while not all(log.exists() for log in logs) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    started = processes.descendants(proc.pid)  # the Ray cluster: its services and the workers training
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the group; the command cancels the Ray tasks
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130 and "Traceback" not in err, err
    assert err.strip().splitlines()[-1] == (
        f"shiftbench reproduce: reproduce PointNav-OOS-v0 stopped: finished stages, records and checkpoints are kept "
        f"in {out}; run the same command again to resume"
    )
    from baselines.runs import run_status

    for seed in (0, 1):  # each training stopped at a checkpoint of its own
        status = run_status(out / "runs" / f"rl2-sac-PointNav-OOS-v0-seed{seed}")
        assert status is not None and 0 < status["progress"] < 300 and not status["finished"]
    assert not (out / "runs" / "rl2-sac-PointNav-OOS-v0-seed2").exists()  # queued behind them: never started
    deadline = time.time() + 30
    while (_running_in_group(proc.pid) or any(map(processes.alive, started))) and time.time() < deadline:
        time.sleep(0.1)
    assert not _running_in_group(proc.pid)  # nothing of the group is left running
    assert not [pid for pid in started if processes.alive(pid)]  # nor of the cluster it started


def _running_in_group(pgid: int) -> list[int]:
    """The processes of group ``pgid`` that still run (a zombie waiting for its parent to reap it does not)."""
    running = []
    for stat in pathlib.Path("/proc").glob("[0-9]*/stat"):
        try:
            fields = stat.read_text().rsplit(")", 1)[1].split()
        except OSError:
            continue  # it ended while we looked
        state, group = fields[0], int(fields[2])
        if group == pgid and state != "Z":
            running.append(int(stat.parent.name))
    return running


def test_a_scoring_command_shows_each_split_and_ends_with_a_table_of_the_scores(tmp_path, capsys):
    assert main(["reference", "oracle", "PointNav-OOS", "--splits", "train,test-3", "--results", str(tmp_path)]) == 0
    out, err = capsys.readouterr()
    assert out.split() == [str(tmp_path / f"PointNav-OOS-v0__{s}__oracle__seed0.json") for s in ("train", "test-3")]
    lines = err.splitlines()  # not a terminal: one progress line per split, then the table
    assert lines[0].startswith("score oracle seed 0 on PointNav-OOS-v0: 1/2 split") and "split=train" in lines[0]
    assert lines[2].split() == ["suite", "split", "method", "seed", "score", "success"]
    assert lines[3].split()[:4] == ["PointNav-OOS-v0", "train", "oracle", "0"] and float(lines[3].split()[4]) > 50


def test_the_command_runs_as_a_module_too():
    import subprocess

    done = subprocess.run([sys.executable, "-m", "shiftbench_app.cli", "list"], capture_output=True, text=True)
    assert done.returncode == 0 and "ShiftBench/PointNav-OOS-v0" in done.stdout
