"""``shiftbench sweep``: the grid runs to every record, runs again as a no-op, survives a killed worker and a
killed driver, runs on a two-node cluster by address, and refuses a bad spec in one line."""

import csv
import json
import os
import pathlib
import signal
import subprocess
import time

import pytest

from baselines.runs import run_status
from leaderboard.store import read_store
from shiftbench_app.cli import main
from shiftbench_app.sweep import load_spec, sweep

GRID = """
suites: [PointNav-OOS, WindNav-OOS]
methods: [rl2, diametr]
seeds: [0, 1]
budgets: [smoke]
"""

#: Per suite: RL2 and DiAMetR's three selectors x 2 seeds, the references once, on 6 splits each.
POINTNAV_RECORDS = (4 * 2 + 2) * 6
WINDNAV_RECORDS = (4 * 2 + 1) * 6


def _spec(tmp_path: pathlib.Path, text: str) -> pathlib.Path:
    path = tmp_path / "sweep.yaml"
    path.write_text(text)
    return path


@pytest.mark.slow
def test_a_sweep_finishes_with_every_record_and_a_second_run_starts_nothing(tmp_path, monkeypatch, capsys):
    out = tmp_path / "out"
    result = sweep(_spec(tmp_path, GRID), out, workers=2, reps=50, progress=False)
    records = read_store(out / "smoke" / "results")
    by_suite = {s: [r for r in records if r["suite"] == s] for s in ("PointNav-OOS-v0", "WindNav-OOS-v1")}
    assert len(by_suite["PointNav-OOS-v0"]) == POINTNAV_RECORDS and len(by_suite["WindNav-OOS-v1"]) == WINDNAV_RECORDS
    assert {r["method"] for r in records} >= {"rl2-sac", "diametr-adapt", "diametr-mid", "diametr-conservative"}
    assert {(r["seed"]) for r in records if r["method"] == "rl2-sac"} == {0, 1}
    page = result["sites"]["smoke"].read_text()
    assert "PointNav-OOS-v0" in page and "WindNav-OOS-v1" in page
    timings = json.loads((out / "sweep.json").read_text())
    assert timings["WindNav-OOS-v1/smoke/diametr_member_seed1_eps0.4"]["node"] != "driver"  # a Ray task

    from baselines import scheduler

    def never(*args):
        raise AssertionError("the finished sweep started a stage")

    monkeypatch.setattr(scheduler.Scheduler, "_run_ray", never)
    monkeypatch.setattr(scheduler.Scheduler, "_run_inline", never)
    stamps = {p.name: p.stat().st_mtime_ns for p in (out / "smoke" / "results").iterdir()}
    assert main(["sweep", str(tmp_path / "sweep.yaml"), "--out", str(out)]) == 0
    assert {p.name: p.stat().st_mtime_ns for p in (out / "smoke" / "results").iterdir()} == stamps
    assert "## smoke budget" in capsys.readouterr().out  # the tables, printed again


KILL_GRID = """
suites: [PointNav-OOS]
methods: [rl2]
seeds: [0, 1]
budgets: [smoke]
checkpoint_every_s: 0
"""
ITERATIONS = 40
#: Each of them at least this long: a run killed at iteration 5 is still training when its worker dies, however
#: fast the machine (Ray's workers outlive a killed driver by a second or more).
ITERATION_SECONDS = 0.3
RUN = "smoke/runs/rl2-sac-PointNav-OOS-v0-seed0"
LABEL = "PointNav-OOS-v0/smoke/rl2_training_seed0"


def _wait_for_progress(run: pathlib.Path, proc: subprocess.Popen, at_least: int) -> int:
    deadline = time.time() + 300
    while time.time() < deadline and proc.poll() is None:
        try:
            status = run_status(run)
        except ValueError:  # its checkpoint is being replaced
            status = None
        if status is not None and status["progress"] >= at_least:
            return status["progress"]
        time.sleep(0.05)
    raise AssertionError(f"{run} did not reach iteration {at_least} (exit {proc.poll()})")


def _sessions(run: pathlib.Path) -> list[list[int]]:
    """Per training session of the run (one per attempt), the iterations it logged."""
    sessions = []
    for log in sorted((run / "logs").iterdir(), key=lambda p: int(p.name)):
        with open(log / "progress.csv") as f:
            sessions.append([int(float(row["time/progress"])) for row in csv.DictReader(f)])
    return sessions


def _complete(out: pathlib.Path, run: pathlib.Path, killed_at: int) -> None:
    """Every record once and readable; the run trained to its end in two sessions, the second from the checkpoint
    of the first's last iteration (saved every iteration: at most the one being saved when it was killed is
    trained again), never from the start."""
    files = sorted((out / "smoke" / "results").iterdir())
    assert len(files) == (2 + 2) * 6 and all(p.suffix == ".json" for p in files)  # no temporary file left
    assert main(["leaderboard", "validate", *map(str, files)]) == 0  # none half-written or corrupt
    assert run_status(run)["finished"] and run_status(run)["progress"] == ITERATIONS
    first, second = _sessions(run)
    assert first[0] == 1 and first[-1] >= killed_at and second[-1] == ITERATIONS
    assert second[0] in (first[-1], first[-1] + 1)  # resumed from its last checkpoint


@pytest.mark.slow
def test_a_killed_worker_is_retried_and_its_training_resumes_from_its_checkpoint(tmp_path, long_smoke, processes):
    out, spec = tmp_path / "out", _spec(tmp_path, KILL_GRID)
    proc = subprocess.Popen(
        processes.command("sweep", str(spec), "--out", str(out), "--workers", "2"),
        env=long_smoke(ITERATIONS, ITERATION_SECONDS),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    killed_at = _wait_for_progress(out / RUN, proc, at_least=5)
    worker = processes.task_process(LABEL, proc.pid)
    assert worker is not None
    os.kill(worker, signal.SIGKILL)  # the worker, not the driver: Ray retries the task
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 0, err
    _complete(out, out / RUN, killed_at)


@pytest.mark.slow
def test_a_killed_driver_leaves_a_sweep_that_a_rerun_finishes(tmp_path, long_smoke, processes):
    out, spec = tmp_path / "out", _spec(tmp_path, KILL_GRID)
    argv = processes.command("sweep", str(spec), "--out", str(out), "--workers", "2")
    proc = subprocess.Popen(
        argv, env=long_smoke(ITERATIONS, ITERATION_SECONDS), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL
    )
    killed_at = _wait_for_progress(out / RUN, proc, at_least=5)
    worker = processes.task_process(LABEL, proc.pid)
    assert worker is not None
    proc.kill()
    proc.wait()
    deadline = time.time() + 60
    while processes.alive(worker) and time.time() < deadline:  # Ray's workers die with their driver
        time.sleep(0.1)
    assert not processes.alive(worker)
    assert not run_status(out / RUN)["finished"]
    again = subprocess.run(
        argv, env=long_smoke(ITERATIONS, ITERATION_SECONDS), capture_output=True, text=True, timeout=600
    )
    assert again.returncode == 0, again.stderr
    _complete(out, out / RUN, killed_at)


@pytest.mark.slow
def test_a_sweep_sent_to_a_cluster_by_address_runs_on_every_node(tmp_path):
    from ray.cluster_utils import Cluster

    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1})
    try:
        cluster.add_node(num_cpus=1)
        cluster.wait_for_nodes()
        spec = _spec(tmp_path, GRID.replace("[PointNav-OOS, WindNav-OOS]", "[PointNav-OOS]"))
        out = tmp_path / "out"
        sweep(spec, out, address=cluster.address, reps=50, progress=False)
        timings = json.loads((out / "sweep.json").read_text())
        nodes = {v["node"] for k, v in timings.items() if "node" in v}
        assert nodes == {node.node_id for node in cluster.list_all_nodes()}  # tasks ran on both nodes
        assert len(read_store(out / "smoke" / "results")) == POINTNAV_RECORDS
        from baselines.scheduler import Scheduler

        local = Scheduler("local", workers=2, progress=False)  # no address: a cluster of its own beside this one
        local.add("one", str, 1)
        result = local.run().results["one"]
        assert result["value"] == "1" and result["node"] not in nodes
    finally:
        cluster.shutdown()


@pytest.mark.parametrize(
    "text, message",
    [
        ("[1, 2]", "a sweep is a mapping"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]\nbudget: x", "unknown keys"),
        ("suites: [NoSuch-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]", "suites: .*NoSuch"),
        ("suites: [PointNav-OOS]\nmethods: [diametr]\nseeds: [0]\nbudgets: [smoke]", "diametr needs rl2"),
        ("suites: [PointNav-OOS]\nmethods: [rl3]\nseeds: [0]\nbudgets: [smoke]", "methods must be"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [-1]\nbudgets: [smoke]", "seeds: each seed"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0, 0]\nbudgets: [smoke]", "seeds must not repeat"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: []\nbudgets: [smoke]", "seeds must be a non-empty list"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [huge]", "each budget must be one of"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]", "budgets must be a non-empty list"),
        ("suites: [PointNav-OOS, PointNav-OOS-v0]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]", "one suite twice"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]\nepsilons: [0.4, 0.2]", "epsilons"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]\nepsilons: [yes]", "epsilons"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]\ncheckpoint_every_s: -1", "seconds"),
        ("suites: [PointNav-OOS]\nmethods: [rl2]\nseeds: [0]\nbudgets: [smoke]\nout: ''", "out must be"),
        ("suites: [PointNav-OOS\n", "not YAML"),
    ],
)
def test_a_bad_spec_is_refused_in_one_line_naming_the_key(tmp_path, capsys, text, message):
    spec = _spec(tmp_path, text)
    with pytest.raises(ValueError, match=message):
        load_spec(spec)
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith(f"shiftbench sweep: {spec}") and "Traceback" not in err[0]
    assert not (tmp_path / "out").exists()  # refused before anything is written


def test_a_family_on_a_suite_without_one_is_refused_before_anything_runs(tmp_path, capsys):
    spec = _spec(tmp_path, "suites: [BlockPush-OOS-v0]\nmethods: [rl2, diametr]\nseeds: [0]\nbudgets: [smoke]")
    assert main(["sweep", str(spec), "--out", str(tmp_path / "out")]) == 2
    assert "BlockPush-OOS-v0 has none yet" in capsys.readouterr().err
    assert not (tmp_path / "out").exists()


def test_a_spec_reads_its_defaults(tmp_path):
    spec = load_spec(_spec(tmp_path, "suites: [PointNav-OOS]\nmethods: [hyperx, rl2]\nseeds: [3]\nbudgets: [smoke]"))
    assert spec.suites == ("PointNav-OOS-v0",) and spec.methods == ("rl2", "hyperx")  # in METHODS order
    assert spec.epsilons is None and spec.checkpoint_every_s == 120.0 and spec.out == "sweep"
