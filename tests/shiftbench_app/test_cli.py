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


STOPPED_POOL = """
import multiprocessing as mp, time
from concurrent.futures import ProcessPoolExecutor
from shiftbench_app.cli import stop_workers_on_sigterm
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


LONG_SMOKE_REPRODUCE = """
import dataclasses, sys
from baselines.rl2 import config
for key in [k for k in config._TABLE if k[1] == "smoke"]:  # smoke RL2 runs long enough to be interrupted
    config._TABLE[key] = dataclasses.replace(config._TABLE[key], iterations=300, eval_every=0)
if __name__ == "__main__":
    from shiftbench_app.cli import main
    sys.exit(main(["reproduce", "PointNav-OOS", "--budget", "smoke", "--seeds", "0,1,2", "--out", sys.argv[1]]))
"""


def test_ctrl_c_stops_reproduce_at_checkpoints_in_one_line_and_leaves_no_process(tmp_path):
    out, script = tmp_path / "reproduce", tmp_path / "long_smoke_reproduce.py"
    script.write_text(LONG_SMOKE_REPRODUCE)  # a file: the spawned pool workers import it, and so its longer budget
    proc = subprocess.Popen(
        [sys.executable, str(script), str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # its own process group, as a terminal gives a command
    )
    logs = [out / "runs" / f"rl2-sac-PointNav-OOS-v0-seed{seed}" / "logs" / "0" / "progress.csv" for seed in (0, 1)]
    deadline = time.time() + 600
    while not all(log.exists() for log in logs) and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    os.killpg(proc.pid, signal.SIGINT)  # Ctrl-C reaches the whole group: the command and its workers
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
    while _running_in_group(proc.pid) and time.time() < deadline:
        time.sleep(0.1)
    assert not _running_in_group(proc.pid)  # nothing of the group is left running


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
    import sys

    done = subprocess.run([sys.executable, "-m", "shiftbench_app.cli", "list"], capture_output=True, text=True)
    assert done.returncode == 0 and "ShiftBench/PointNav-OOS-v0" in done.stdout
