"""The scheduler: stages in the order their dependencies allow, in this process or as Ray tasks; a failure skips
what needs it and nothing else; refusals name the argument."""

import pathlib
import sys
import time

import pytest

from baselines.scheduler import Scheduler, check_address


def _write(job: tuple[str, str]) -> bool:
    """Write ``text`` to ``path`` (refusing to write a file twice)."""
    path, text = job
    with open(path, "x") as f:
        f.write(text)
    return True


def _concat(job: tuple[str, str, str]) -> bool:
    """Write ``a``'s and ``b``'s texts to ``out``: it can only run after the stages that write them."""
    a, b, out = job
    pathlib.Path(out).write_text(pathlib.Path(a).read_text() + pathlib.Path(b).read_text())
    return True


def _fail(message: str) -> None:
    raise ValueError(message)


def _dag(scheduler: Scheduler, tmp: pathlib.Path) -> None:
    """a, b; c after a and b; f fails; g after f; h after g (both skipped); i after nothing."""
    scheduler.add("a", _write, (str(tmp / "a"), "A"))
    scheduler.add("b", _write, (str(tmp / "b"), "B"))
    scheduler.add("c", _concat, (str(tmp / "a"), str(tmp / "b"), str(tmp / "c")), after=["a", "b"])
    scheduler.add("f", _fail, "no such task model")
    scheduler.add("g", _write, (str(tmp / "g"), "G"), after=["f"])
    scheduler.add("h", _write, (str(tmp / "h"), "H"), after=["g", "done-before"])
    scheduler.add("i", _write, (str(tmp / "i"), "I"))


def _check(outcome, tmp: pathlib.Path, node: str | None) -> None:
    assert (tmp / "c").read_text() == "AB" and (tmp / "i").read_text() == "I"
    assert set(outcome.results) == {"a", "b", "c", "i"} and not outcome.interrupted
    assert list(outcome.failed) == ["f"] and outcome.skipped == ["g", "h"]
    assert not (tmp / "g").exists() and not (tmp / "h").exists()
    assert all(r["value"] is True and r["seconds"] >= 0 for r in outcome.results.values())
    nodes = {r["node"] for r in outcome.results.values()}
    assert nodes == {"driver"} if node is None else len(nodes) == 1 and "driver" not in nodes
    with pytest.raises(ValueError, match="no such task model"):  # the stage's own exception, not Ray's
        outcome.raise_failure()


def test_one_worker_runs_the_stages_in_this_process_in_order(tmp_path, capsys):
    done = []
    scheduler = Scheduler("test", workers=1, progress=False, on_done=lambda label, result: done.append(label))
    _dag(scheduler, tmp_path)
    assert scheduler.inline
    _check(scheduler.run(), tmp_path, node=None)
    assert done == ["a", "b", "c", "i"]


@pytest.mark.slow
def test_ray_runs_each_stage_after_those_it_needs_and_skips_what_a_failure_stops(tmp_path, capsys):
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import a test module
    scheduler = Scheduler("test", workers=2, progress=True)
    _dag(scheduler, tmp_path)
    assert not scheduler.inline
    _check(scheduler.run(), tmp_path, node="ray")
    err = capsys.readouterr().err
    assert "test: 4/7 task" in err and "failed=1" in err  # a line per stage off a terminal
    import ray

    assert not ray.is_initialized()  # the local cluster it started is stopped


def _started(job: tuple[str, str, str]) -> bool:
    """Note when this stage started (a line in ``log``), then take a moment, as a stage does; with ``other``, hold
    the CPU until ``other`` has started too (at most 60 s), so that a slow worker start does not free a CPU for a
    stage the scheduler handed out after ``other``."""
    log, label, other = job
    with open(log, "a") as f:
        f.write(f"{label}\n")
    deadline = time.monotonic() + 60.0
    while other and other not in pathlib.Path(log).read_text().split() and time.monotonic() < deadline:
        time.sleep(0.05)
    time.sleep(0.3)
    return True


def test_the_longest_chain_of_trainings_goes_first():
    """Two seeds' RL2 trainings (long), each with a scoring job and two members (long) after it, and the members'
    scoring; the references need nothing. Ready stages go by how many trainings their longest chain holds, then
    by when they became ready."""
    scheduler = Scheduler("test", workers=2)
    scheduler.add("references", _fail, "")
    for seed in (0, 1):
        scheduler.add(f"rl2_{seed}", _fail, "", long=True)
        scheduler.add(f"rl2_scoring_{seed}", _fail, "", after=[f"rl2_{seed}"])
        members = [scheduler.add(f"member_{seed}_{e}", _fail, "", after=[f"rl2_{seed}"], long=True) for e in (0, 1)]
        scheduler.add(f"family_scoring_{seed}", _fail, "", after=members)
    scheduler.add("publishing", _fail, "", after=["references", "rl2_scoring_0", "family_scoring_0"])
    chains = scheduler.chains()
    assert chains["rl2_0"] == chains["rl2_1"] == 2 and chains["member_1_0"] == 1
    assert chains["references"] == chains["rl2_scoring_0"] == chains["family_scoring_1"] == chains["publishing"] == 0
    assert scheduler.needed_by()["rl2_0"] == ["rl2_scoring_0", "member_0_0", "member_0_1"]

    def hand_out(ready) -> list[str]:  # hand out all that is ready, then finish the oldest running
        handed, running = [], []
        while len(ready) or running:
            while len(ready):
                running.append(ready.pop())
                handed.append(running[-1])
            ready.finished(running.pop(0))
        return handed

    by_chain = hand_out(scheduler.ready_stages())
    assert by_chain[:3] == ["rl2_0", "rl2_1", "references"]
    assert by_chain.index("member_0_0") < by_chain.index("rl2_scoring_0")  # members (long) before the scoring
    assert by_chain.index("publishing") > by_chain.index("family_scoring_0")  # only once all it needs finished
    assert sorted(by_chain) == sorted(scheduler.stages)  # each stage once
    ready_order = hand_out(scheduler.ready_stages(by_chain=False))
    assert ready_order[:3] == ["references", "rl2_0", "rl2_1"]
    assert ready_order.index("rl2_scoring_0") < ready_order.index("member_0_0")  # as added


@pytest.mark.slow
def test_ray_hands_out_the_trainings_first_and_the_short_stages_in_between(tmp_path):
    """On two CPUs: of the four stages ready at the start, the two trainings start first, though added last; the
    short ones wait for a free CPU, and the one that needs a training starts after the short ones already ready."""
    import ray.cloudpickle

    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])
    log = str(tmp_path / "started")
    scheduler = Scheduler("test", workers=2, progress=False)
    for label in ("short_a", "short_b"):
        scheduler.add(label, _started, (log, label, ""))
    for label, other in (("long_a", "long_b"), ("long_b", "long_a")):
        scheduler.add(label, _started, (log, label, other), long=True)
    scheduler.add("scoring_a", _started, (log, "scoring_a", ""), after=["long_a"])
    outcome = scheduler.run()
    assert len(outcome.results) == 5 and not outcome.failed
    started = pathlib.Path(log).read_text().split()
    assert set(started[:2]) == {"long_a", "long_b"} and started.index("scoring_a") > started.index("short_a")


def test_nothing_to_run_starts_nothing():
    outcome = Scheduler("test", workers=2, address="127.0.0.1:1").run()  # an address nobody listens on
    assert outcome.results == {} and not outcome.failed and not outcome.interrupted


def test_bad_arguments_are_refused_naming_them(monkeypatch):
    with pytest.raises(ValueError, match="workers must be an integer >= 1, got 0"):
        Scheduler("x", workers=0)
    with pytest.raises(ValueError, match="retries must be an integer >= 0"):
        Scheduler("x", retries=-1)
    scheduler = Scheduler("x")
    scheduler.add("a", _fail, "")
    with pytest.raises(ValueError, match="stage 'a' was added twice"):
        scheduler.add("a", _fail, "")
    monkeypatch.setenv("RAY_ADDRESS", "no-port")
    with pytest.raises(ValueError, match="RAY_ADDRESS must be 'auto', 'host:port' or 'ray://host:port'"):
        Scheduler("x")
    monkeypatch.setenv("RAY_ADDRESS", "10.0.0.1:6379")
    assert Scheduler("x").address == "10.0.0.1:6379" and not Scheduler("x", workers=1).inline
    assert Scheduler("x", address="auto").address == "auto"


@pytest.mark.parametrize("address", ["", " ", "host", "host:", "host:0", "host:70000", ":6379", "ray://", "a b:1", 5])
def test_a_bad_address_is_refused(address):
    with pytest.raises(ValueError, match="address must be 'auto', 'host:port' or 'ray://host:port'"):
        check_address(address)


@pytest.mark.parametrize("address", ["auto", "127.0.0.1:6379", "ray://head:10001", "head.local:6379"])
def test_a_good_address_is_kept(address):
    assert check_address(address) == address


def test_a_task_takes_the_stop_file_as_one_sigint_and_one_that_starts_after_it_does_nothing(tmp_path):
    from baselines.checkpoint import Interrupted, StopRequest
    from baselines.scheduler import _execute, _StopWatch

    stop_file = tmp_path / "stop"
    steps = []

    def train(limit: int) -> int:  # a training loop: stops at the first step after the request
        with StopRequest() as stop:
            while not stop.requested and len(steps) < limit:
                steps.append(len(steps))
                if len(steps) == 3:
                    stop_file.touch()  # the scheduler asks the tasks to stop while this one runs
                time.sleep(0.01)
            return len(steps)

    result = _execute(train, 500, str(stop_file))
    assert 3 <= result["value"] < 500  # it stopped soon after the request, by its own loop (no exception)
    with pytest.raises(Interrupted, match="before it started"):  # a queued task that starts now does nothing
        with _StopWatch(str(stop_file)):
            steps.append("ran")
    assert "ran" not in steps
    assert _execute(len, "abc", None)["value"] == 3  # in the driver's process nothing watches
