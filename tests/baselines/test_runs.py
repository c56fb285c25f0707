"""Run directories (RL2, VariBAD, HyperX): config, checkpoints, logs, resume after SIGKILL or Ctrl-C, refusals, the
CLI, learning."""

import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from baselines.checkpoint import load_checkpoint
from baselines.runs import CHECKPOINT, RunError, evaluate, load_run, run_status, train_run
from shiftbench.provenance import PROVENANCE, code_commit, machine
from shiftbench_app.cli import main

SUITE = "PointNav-OOS"


def params(algo):
    return torch.cat([p.detach().flatten().float() for p in algo.policy_state().values()])


def test_same_seed_same_training(tmp_path):
    a = train_run(SUITE, tmp_path / "a", seed=3, budget="smoke", progress=False)
    b = train_run(SUITE, tmp_path / "b", seed=3, budget="smoke", progress=False)
    c = train_run(SUITE, tmp_path / "c", seed=4, budget="smoke", progress=False)
    assert torch.equal(params(a), params(b))
    assert not torch.equal(params(a), params(c))


def test_a_run_directory_has_config_checkpoint_and_logs(tmp_path):
    algo = train_run(SUITE, tmp_path / "run", seed=0, budget="smoke", progress=False)
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["suite"] == "PointNav-OOS-v0" and config["budget"] == "smoke" and config["seed"] == 0
    assert algo.iteration == config["sac"]["iterations"] == 3
    assert algo.env_steps == 3 * config["sac"]["num_envs"] * 120
    checkpoint = load_checkpoint(tmp_path / "run" / CHECKPOINT)
    assert checkpoint["iteration"] == 3 and checkpoint["env_steps"] == algo.env_steps
    status = run_status(tmp_path / "run")  # read from the manifest, without building a learner
    expected = {"suite": "PointNav-OOS-v0", "method": "rl2", "backbone": "sac", "progress": 3, "total": 3}
    assert status == {**expected, "finished": True}
    progress = (tmp_path / "run" / "logs" / "0" / "progress.csv").read_text().splitlines()
    assert "eval/score" in progress[0] and len(progress) == 4
    assert list((tmp_path / "run" / "logs" / "0").glob("events.out.tfevents.*"))
    provenance = json.loads((tmp_path / "run" / "logs" / "0" / PROVENANCE).read_text())  # what trained this session
    assert provenance["machine"] == machine() and provenance["packages"]["torch"] == torch.__version__
    assert provenance["code_commit"] == code_commit()[0] and provenance["code_version"] == config["code_version"]


def test_a_run_made_before_suites_had_versions_loads_as_version_0(tmp_path):
    """A ``config.json`` naming its suite without a version predates versions: it is version 0, not the current
    one (WindNav-OOS is v1 now), and resuming or scoring it builds v0's envs."""
    train_run("WindNav-OOS-v0", tmp_path / "run", seed=0, budget="smoke", progress=False)
    path = tmp_path / "run" / "config.json"
    config = json.loads(path.read_text())
    assert config["suite"] == "WindNav-OOS-v0"
    path.write_text(json.dumps({**config, "suite": "WindNav-OOS"}))  # as runs were written before versions
    assert load_run(tmp_path / "run")["suite"] == "WindNav-OOS-v0"
    assert load_run(tmp_path / "run", "WindNav-OOS-v0")["suite"] == "WindNav-OOS-v0"
    with pytest.raises(RunError, match="is a run of WindNav-OOS-v0, not of WindNav-OOS-v1"):
        load_run(tmp_path / "run", "WindNav-OOS")
    learner = train_run("WindNav-OOS-v0", tmp_path / "run", resume=True, progress=False)
    assert learner.suite.versioned_name == "WindNav-OOS-v0" and learner.finished


ITERATIONS = 20


KILL_SCRIPT = f"""
import sys
ITERATIONS = {ITERATIONS}
from baselines.runs import train_run
train_run("PointNav-OOS", sys.argv[1], seed=1, budget="smoke", iterations=ITERATIONS, eval_every=0,
          checkpoint_every_s=0.0, progress=False, method=sys.argv[2])
"""


@pytest.mark.parametrize("method", ["rl2", "varibad", "hyperx"])
def test_sigkill_then_resume_reaches_the_budget_exactly(tmp_path, method):
    run = tmp_path / "run"
    proc = subprocess.Popen([sys.executable, "-c", KILL_SCRIPT, str(run), method])
    checkpoint = run / "checkpoints" / "latest.json"
    deadline = time.time() + 600  # generous: a loaded machine is slow to write the first checkpoint
    while not checkpoint.exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert proc.returncode == -signal.SIGKILL, "the run finished before it could be killed"
    assert checkpoint.exists(), "no checkpoint was written within 600 s"
    state = load_checkpoint(checkpoint)
    killed_at = state["iteration"]
    assert 1 <= killed_at < ITERATIONS
    assert state["env_steps"] == killed_at * 4 * 120  # the checkpoint's counters agree

    resumed = train_run(SUITE, run, resume=True, progress=False)
    assert resumed.iteration == ITERATIONS and resumed.env_steps == ITERATIONS * 4 * 120
    assert not [p for p in run.rglob("*") if p.name.endswith(".tmp")]  # no partial files
    assert len(list((run / "checkpoints").glob("latest.*.pt"))) == 1  # earlier saves' state files removed
    assert len(list((run / "logs").iterdir())) == 2  # one log session per start, each with its provenance
    assert all((session / PROVENANCE).is_file() for session in (run / "logs").iterdir())
    # the killed-and-resumed run equals an uninterrupted one
    straight = train_run(
        SUITE,
        tmp_path / "straight",
        seed=1,
        budget="smoke",
        iterations=ITERATIONS,
        eval_every=0,
        progress=False,
        method=method,
    )
    assert torch.equal(params(resumed), params(straight))


def test_resume_refuses_what_it_cannot_continue(tmp_path):
    with pytest.raises(RunError, match="holds no run"):
        train_run(SUITE, tmp_path / "empty", resume=True, progress=False)
    train_run(SUITE, tmp_path / "run", budget="smoke", progress=False)
    with pytest.raises(RunError, match="is a run of PointNav-OOS-v0, not of WindNav-OOS-v1"):
        train_run("WindNav-OOS", tmp_path / "run", resume=True, progress=False)
    with pytest.raises(RunError, match="already holds a run; pass --resume"):
        train_run(SUITE, tmp_path / "run", budget="smoke", progress=False)
    (checkpoint,) = (tmp_path / "run" / "checkpoints").glob("latest.*.pt")
    checkpoint.write_bytes(checkpoint.read_bytes()[: os.path.getsize(checkpoint) // 2])
    with pytest.raises(RunError, match=r"latest\..*\.pt is corrupt .*delete the directory"):
        train_run(SUITE, tmp_path / "run", resume=True, progress=False)


def test_cli_trains_and_reports_errors(tmp_path, capsys):
    out = tmp_path / "cli-run"
    assert main(["train", "rl2", SUITE, "--budget", "smoke", "--out", str(out), "--seed", "2"]) == 0
    assert json.loads((out / "config.json").read_text())["seed"] == 2
    assert main(["train", "rl2", SUITE, "--budget", "smoke", "--out", str(out)]) == 2
    assert "already holds a run" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        main(["train", "rl2", "PointNav-XX"])
    assert "suite must be one of" in capsys.readouterr().err
    assert run_status(out)["finished"]
    # the backbone and the cell reach the run's config
    assert main(["train", "rl2", SUITE, "--budget", "smoke", "--cell", "none", "--out", str(tmp_path / "m")]) == 0
    config = json.loads((tmp_path / "m" / "config.json").read_text())
    assert config["backbone"] == "sac" and config["sac"]["cell"] is None
    assert main(["train", "rl2", SUITE, "--budget", "smoke", "--backbone", "ppo", "--out", str(tmp_path / "p")]) == 0
    assert json.loads((tmp_path / "p" / "config.json").read_text())["backbone"] == "ppo"
    assert main(["train", "rl2", SUITE, "--backbone", "ppo", "--cell", "gru", "--out", str(tmp_path / "q")]) == 2
    assert "--cell applies to the sac backbone only" in capsys.readouterr().err
    # VariBAD and HyperX: their own run directories, named by the method
    for method in ("varibad", "hyperx"):
        assert main(["train", method, SUITE, "--budget", "smoke", "--out", str(tmp_path / method)]) == 0
        assert capsys.readouterr().out.startswith(f"trained {'VariBAD' if method == 'varibad' else 'HyperX'} on ")
        config = json.loads((tmp_path / method / "config.json").read_text())
        assert config["method"] == method and "backbone" not in config and config[method]["latent_dim"] == 5
        assert run_status(tmp_path / method) == {
            "suite": "PointNav-OOS-v0", "method": method, "backbone": None, "progress": 3, "total": 3, "finished": True,
        }  # fmt: skip
    assert main(["train", "varibad", SUITE, "--backbone", "ppo", "--out", str(tmp_path / "v")]) == 2
    assert "--backbone and --cell apply to rl2 and diametr, not varibad" in capsys.readouterr().err
    family = ["train", "diametr", SUITE, "--budget", "smoke", "--rl2", str(tmp_path / "hyperx"), "--out", str(tmp_path)]
    assert main(family) == 2  # a family starts from an RL2 run only
    assert "is a hyperx run: a family starts from an RL2 run" in capsys.readouterr().err
    from diametr.build import train_family
    from diametr.family import FamilyError

    with pytest.raises(FamilyError, match="is a varibad run: a family starts from an RL2 run"):
        train_family(SUITE, tmp_path / "varibad", tmp_path / "family", progress=False, budget="smoke")


@pytest.mark.slow
def test_rl2_learns_to_reach_the_target_against_the_wind(tmp_path):
    """A learning test (about a minute): on WindNav-OOS v0 recurrent SAC goes from a score of 0 to near the
    oracle's 22 within 200 iterations (measured: 21.9 at 180, 0 before 60)."""
    algo = train_run("WindNav-OOS-v0", tmp_path / "run", seed=0, iterations=200, eval_every=0, progress=False)
    assert evaluate(algo.agent(), "WindNav-OOS-v0")["eval/score"] >= 18.0


INTERRUPT_SCRIPT = """
import dataclasses, sys
from baselines.rl2 import config
for key in [k for k in config._TABLE if k[1] == "smoke"]:  # a smoke run long enough to be interrupted
    config._TABLE[key] = dataclasses.replace(config._TABLE[key], iterations=100, eval_every=0)
from shiftbench.provenance import PROVENANCE, code_commit, machine
from shiftbench_app.cli import main
sys.exit(main(["train", "rl2", "PointNav-OOS", "--budget", "smoke", "--seed", "1", "--out", sys.argv[1]]))
"""


@pytest.mark.slow
def test_ctrl_c_checkpoints_says_how_to_resume_and_the_resumed_run_is_exact(tmp_path):
    run = tmp_path / "run"
    proc = subprocess.Popen(
        [sys.executable, "-c", INTERRUPT_SCRIPT, str(run)], stderr=subprocess.PIPE, stdout=subprocess.DEVNULL, text=True
    )
    deadline = time.time() + 600
    while not (run / "logs" / "0" / "progress.csv").exists() and time.time() < deadline and proc.poll() is None:
        time.sleep(0.05)
    time.sleep(0.2)  # a few iterations in
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=600)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith("shiftbench train: RL2 (sac) on PointNav-OOS-v0 stopped at iteration ")
    assert last.endswith(f"checkpoint saved; resume with: shiftbench train rl2 PointNav-OOS-v0 --out {run} --resume")
    stopped = int(last.split("stopped at iteration ")[1].split()[0])
    assert run_status(run)["progress"] == stopped < 100  # the checkpoint is of the iteration it stopped after
    resumed = train_run(SUITE, run, resume=True, progress=False)
    straight = train_run(
        SUITE, tmp_path / "straight", seed=1, budget="smoke", iterations=100, eval_every=0, progress=False
    )
    assert resumed.iteration == 100 and torch.equal(params(resumed), params(straight))


def test_the_cli_resumes_a_run_directory_named_before_versions(tmp_path, monkeypatch):
    """``shiftbench train rl2 PointNav-OOS --resume`` finds ``runs/rl2-sac-PointNav-OOS-seed0`` (the default name
    before suites had versions) and continues it, making no second run directory."""
    monkeypatch.chdir(tmp_path)
    legacy = tmp_path / "runs" / "rl2-sac-PointNav-OOS-seed0"
    train_run(SUITE, legacy, seed=0, budget="smoke", iterations=2, progress=False)
    config = json.loads((legacy / "config.json").read_text())
    (legacy / "config.json").write_text(json.dumps({**config, "suite": "PointNav-OOS"}))
    assert main(["train", "rl2", "PointNav-OOS", "--resume"]) == 0
    assert sorted(p.name for p in (tmp_path / "runs").iterdir()) == ["rl2-sac-PointNav-OOS-seed0"]
    assert run_status(legacy)["progress"] == 2 and run_status(legacy)["finished"]
