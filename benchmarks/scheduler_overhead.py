"""What scheduling on Ray costs: its start-up, and a whole ``shiftbench reproduce`` against another checkout's.

    python benchmarks/scheduler_overhead.py startup [--repeats 5]
    python benchmarks/scheduler_overhead.py reproduce --against DIR [--suite PointNav-OOS] [--budget smoke]
        [--seeds 0,1,2] [--methods rl2,diametr] [--workers 2] [--repeats 3] [--keep DIR]
    python benchmarks/scheduler_overhead.py order --times reproduce.json [--suite PointNav-OOS] [--seeds 0,1,2]
        [--methods rl2,diametr] [--workers 2]
    python benchmarks/scheduler_overhead.py processes [--seconds 300]
    python benchmarks/scheduler_overhead.py breakdown --times reproduce.json [--log PROGRESS] [--workers 2]

``startup``: the wall time of a :class:`baselines.scheduler.Scheduler` of ``--workers`` CPUs that runs one
trivial stage (start the local cluster, one task, shut it down), and of ``ray.init`` alone; medians.

``reproduce``: the same ``shiftbench reproduce`` command into a fresh directory, run with this checkout's code
and with the code of ``DIR`` (another checkout, e.g. ``git worktree add DIR 5933ca2``, the process pools Ray
replaced), alternately, ``--repeats`` times each (so machine noise hits both alike); the medians and the median
of the per-repeat ratios (this / DIR). Each run is a subprocess with ``PYTHONPATH`` set to its checkout. Where the
time goes: each run's stage wall times (its ``reproduce.json``, seconds measured in the stage's process) summed
per kind of stage (``rl2_training``, ``diametr_member``, ...), and the busy fraction, the stages' seconds over
``--workers`` x the run's wall time: a scheduler that leaves a CPU idle lowers it, a slower stage raises its kind's
sum. When the stages ran: each one's end is the elapsed time of its progress line (``done=LABEL``, whole seconds
from the progress bar's start), its start that end less its seconds; from those, the seconds during which 0, 1,
... ``--workers`` stages ran (a scheduler that hands out work late, or in an order that leaves one long stage
alone at the end, has more seconds below ``--workers``). ``--keep DIR`` also writes each run's stage times and its
progress output there (``<checkout>-<repeat>.json``, ``.log``).

``order``: what the order in which ready stages are handed out is worth, with the stage times of a run that was
made (``--times``: a ``reproduce.json``; a stage of a seed it does not have takes the mean of that stage over the
seeds it has, e.g. ``rl2_training_seedN``) replayed on ``--workers`` CPUs, no start-up and no gaps, for the stages
``shiftbench reproduce`` plans: in the order they became ready (what Ray does with the tasks it holds, and what
the process pools did) and in the scheduler's (:meth:`baselines.scheduler.Scheduler.chains`).

``processes``: beside a run under way (started elsewhere), the CPU seconds that each of Ray's processes (raylet,
GCS, agents, monitors, the workers by their task names) and the driver take over ``--seconds``, from Linux's
``/proc``: what Ray's own processes take from the stages while they run.

``breakdown``: which stage dominates a run that was made: its stage seconds summed per kind with their share,
the seconds of each stage, the busy fraction over the call's own wall time (``total_this_call``), and with
``--log`` (the call's progress output, its standard error) the seconds during which 0, 1, ... stages ran.
"""

from __future__ import annotations

import argparse
import collections
import json
import os
import pathlib
import re
import statistics
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]


def _nothing(_: object) -> bool:
    return True


def startup(workers: int, repeats: int) -> None:
    import ray

    from baselines.scheduler import Scheduler

    sys.modules.setdefault("scheduler_overhead", sys.modules[__name__])
    ray.cloudpickle.register_pickle_by_value(sys.modules[__name__])  # the workers cannot import this script
    whole, init = [], []
    for _ in range(repeats):
        start = time.perf_counter()
        ray.init(num_cpus=workers, include_dashboard=False, logging_level="warning")
        init.append(time.perf_counter() - start)
        ray.shutdown()
        scheduler = Scheduler("startup", workers=workers, progress=False)
        scheduler.add("nothing", _nothing, None)
        start = time.perf_counter()
        scheduler.run()
        whole.append(time.perf_counter() - start)
    print(f"ray.init ({workers} CPUs): median {statistics.median(init):.2f} s over {repeats}: {_list(init)}")
    print(
        f"scheduler, one trivial stage (start, run, shut down): median {statistics.median(whole):.2f} s: {_list(whole)}"
    )


def _reproduce(code: pathlib.Path, argv: list[str]) -> tuple[float, dict[str, float], str]:
    """One ``reproduce`` with ``code``'s package: its wall time (s), its stages' seconds by label and its
    progress output (stderr)."""
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(code)}
        command = [sys.executable, "-m", "shiftbench_app.cli", "reproduce", *argv, "--out", f"{tmp}/out"]
        start = time.perf_counter()
        done = subprocess.run(command, env=env, cwd=tmp, capture_output=True, text=True)
        seconds = time.perf_counter() - start
        if done.returncode != 0:
            raise SystemExit(f"{code}: {' '.join(command)} failed:\n{done.stderr[-2000:]}")
        saved = json.loads(pathlib.Path(f"{tmp}/out/reproduce.json").read_text())
    stages = {k: v["seconds"] if isinstance(v, dict) else v for k, v in saved.items() if k != "total_this_call"}
    return seconds, stages, done.stderr


#: A progress line's elapsed time (``[h:]mm:ss``) and the stage it reports done.
_DONE = re.compile(r"(?:(\d+):)?(\d+):(\d{2}) elapsed.*?done=([^,\s]+)")


def concurrency(log: str, stages: dict[str, float], workers: int) -> dict[int, float]:
    """Seconds (from the progress bar's start to the last stage's end) during which ``k`` stages ran, for ``k``
    in ``0..workers``: each stage runs from its progress line's elapsed time less its own seconds to that time.
    Stages with no progress line (none done in this call) are left out."""
    ends = {}
    for hours, minutes, secs, label in _DONE.findall(log):
        ends[label] = int(hours or 0) * 3600 + int(minutes) * 60 + int(secs)
    events = sorted(  # a start before an end at the same time
        [(max(0.0, end - stages[label]), 1) for label, end in ends.items() if label in stages]
        + [(float(end), -1) for label, end in ends.items() if label in stages],
        key=lambda event: (event[0], -event[1]),
    )
    seconds = dict.fromkeys(range(workers + 1), 0.0)
    running, now = 0, 0.0
    for time_s, step in events:
        seconds[min(running, workers)] += time_s - now
        running, now = running + step, time_s
    return seconds


def _kind(label: str) -> str:
    """A stage's kind: its label without its seed and epsilon (``rl2_training``, ``diametr_member``, ...)."""
    return re.sub(r"_seed\d+.*$", "", label)


def _by_kind(stages: dict[str, float]) -> dict[str, float]:
    """The stages' seconds summed per kind."""
    kinds: dict[str, float] = collections.defaultdict(float)
    for label, seconds in stages.items():
        kinds[_kind(label)] += seconds
    return kinds


def _keep(keep: pathlib.Path | None, name: str, repeat: int, stages: dict[str, float], log: str) -> None:
    if keep is None:
        return
    keep.mkdir(parents=True, exist_ok=True)
    for path, text in (
        (keep / f"{name}-{repeat}.json", json.dumps(stages, indent=1)),
        (keep / f"{name}-{repeat}.log", log),
    ):
        partial = path.with_name(path.name + ".partial")
        partial.write_text(text)
        partial.replace(path)


def reproduce(args: argparse.Namespace) -> None:
    against = pathlib.Path(args.against).resolve()
    argv = [args.suite, "--budget", args.budget, "--seeds", args.seeds, "--workers", str(args.workers)]
    argv += ["--methods", args.methods]
    keep = pathlib.Path(args.keep).resolve() if args.keep else None
    if keep is not None and keep.exists() and any(keep.iterdir()):
        raise SystemExit(f"--keep: {keep} is not empty; the stage times of earlier runs are never overwritten")
    ours, theirs = [], []
    stages: dict[pathlib.Path, list[dict[str, float]]] = {ROOT: [], against: []}
    for i in range(args.repeats):
        for code, times in ((ROOT, ours), (against, theirs))[:: 1 if i % 2 == 0 else -1]:
            seconds, run_stages, log = _reproduce(code, argv)
            times.append(seconds)
            stages[code].append(run_stages)
            _keep(keep, code.name, i, run_stages, log)
            busy = sum(run_stages.values()) / (args.workers * seconds)
            running = ", ".join(f"{k}: {v:.0f} s" for k, v in concurrency(log, run_stages, args.workers).items())
            print(
                f"repeat {i}: {code.name}: {seconds:.1f} s, busy fraction {busy:.3f}; stages running {running}",
                flush=True,
            )
    ratios = [a / b for a, b in zip(ours, theirs, strict=True)]
    print(f"\nshiftbench reproduce {' '.join(argv)}, {args.repeats} repeats each, alternately:")
    print(f"  this checkout ({ROOT.name}): median {statistics.median(ours):.1f} s: {_list(ours)}")
    print(f"  {against}: median {statistics.median(theirs):.1f} s: {_list(theirs)}")
    print(f"  ratio this / that, median of the repeats: {statistics.median(ratios):.3f} ({_list(ratios, 3)})")
    print("\nstage seconds summed per kind, median of the repeats: this / that (ratio)")
    mine = [_by_kind(run) for run in stages[ROOT]]
    other = [_by_kind(run) for run in stages[against]]
    for kind in sorted(set().union(*mine, *other)):
        a = statistics.median(run.get(kind, 0.0) for run in mine)
        b = statistics.median(run.get(kind, 0.0) for run in other)
        print(f"  {kind}: {a:.1f} / {b:.1f}" + (f" ({a / b:.3f})" if b else ""))


def replay(scheduler, seconds: dict[str, float], workers: int, chains: bool) -> float:
    """The wall time (s) of ``scheduler``'s stages taking ``seconds`` each on ``workers`` CPUs, ready stages handed
    out in the scheduler's order (:meth:`~baselines.scheduler.Scheduler.ready_stages`), or, with ``chains``
    false, in the order they became ready alone."""
    import heapq

    ready, running, now = scheduler.ready_stages(by_chain=chains), [], 0.0
    while ready or running:
        while ready and len(running) < workers:
            label = ready.pop()
            heapq.heappush(running, (now + seconds[label], label))
        now, label = heapq.heappop(running)
        ready.finished(label)
    return now


def order(args: argparse.Namespace) -> None:
    from baselines.scheduler import Scheduler
    from shiftbench_app.reproduce import Plan, publish_stage

    saved = json.loads(pathlib.Path(args.times).read_text())
    times = {k: v["seconds"] if isinstance(v, dict) else v for k, v in saved.items() if k != "total_this_call"}
    by_stage = collections.defaultdict(list)
    for label, seconds in times.items():
        by_stage[re.sub(r"seed\d+", "seedN", label)].append(seconds)
    with tempfile.TemporaryDirectory() as tmp:  # an empty output directory: every stage is planned
        scheduler = Scheduler("order", workers=args.workers, progress=False)
        seeds = [int(v) for v in args.seeds.split(",")]
        plan = Plan(args.suite, tmp, args.budget, seeds, tuple(args.methods.split(",")))
        publish_stage(scheduler, plan.out, [args.suite], plan.add_to(scheduler), [], 1, "", "publishing")
    seconds = {}
    for label in scheduler.stages:
        kind = re.sub(r"seed\d+", "seedN", label)
        if label not in times and kind not in by_stage:
            raise SystemExit(f"--times: {args.times} has no stage {label} nor any seed's {kind}")
        seconds[label] = times.get(label, statistics.mean(by_stage.get(kind, [0.0])))
    ready_order = replay(scheduler, seconds, args.workers, chains=False)
    chain_order = replay(scheduler, seconds, args.workers, chains=True)
    work = sum(seconds.values())
    print(f"{len(seconds)} stages of reproduce {args.suite} --seeds {args.seeds} on {args.workers} CPUs, stage times")
    print(f"from {args.times} ({work:.0f} s of work; {work / args.workers:.0f} s on {args.workers} CPUs at best):")
    print(f"  in the order they became ready: {ready_order:.0f} s")
    print(f"  the scheduler's order (longest chain of trainings first): {chain_order:.0f} s")
    print(f"  ratio scheduler's / ready order: {chain_order / ready_order:.3f}")


def _cpu_seconds() -> dict[int, tuple[str, float]]:
    """Per process of Ray's or of a ``shiftbench`` command: its name and CPU seconds so far (user + system)."""
    tick, found = os.sysconf("SC_CLK_TCK"), {}
    for proc in pathlib.Path("/proc").iterdir():
        if not proc.name.isdigit():
            continue
        try:
            command = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            fields = (proc / "stat").read_text().rsplit(")", 1)[1].split()
        except OSError:  # it ended
            continue
        name = re.search(r"ray::\S+|\w+\.py|gcs_server|raylet|shiftbench_app\.cli|shiftbench \w+", command)
        if name and ("ray" in command or "shiftbench" in command):
            found[int(proc.name)] = (name.group(), (int(fields[11]) + int(fields[12])) / tick)
    return found


def processes(seconds: float) -> None:
    before, start = _cpu_seconds(), time.monotonic()
    time.sleep(seconds)
    after, wall = _cpu_seconds(), time.monotonic() - start
    rows = sorted(
        ((name, cpu - before[pid][1]) for pid, (name, cpu) in after.items() if pid in before), key=lambda r: -r[1]
    )
    if not rows:
        raise SystemExit("no process of Ray's or of a shiftbench command ran throughout; start a run first")
    print(f"CPU seconds over {wall:.0f} s of wall time (share of one core):")
    for name, cpu in rows:
        print(f"  {name}: {cpu:.2f} s ({cpu / wall:.1%})")
    task = [name.startswith("ray::") and name != "ray::IDLE" and not name.endswith("Agent") for name, _ in rows]
    others = sum(cpu for (_, cpu), is_task in zip(rows, task, strict=True) if not is_task)
    print(f"  all but the tasks (Ray's own processes, idle workers, the driver): {others:.2f} s ({others / wall:.1%})")


def breakdown(args: argparse.Namespace) -> None:
    """Print where a made run's time went (``--times``, its ``reproduce.json``; ``--log``, its progress output)."""
    saved = json.loads(pathlib.Path(args.times).read_text())
    if "total_this_call" not in saved:
        raise SystemExit(f"--times: {args.times} has no total_this_call (not a reproduce.json)")
    stages = {k: v["seconds"] for k, v in saved.items() if k != "total_this_call"}
    wall, total = saved["total_this_call"]["seconds"], sum(stages.values())
    print(f"wall time {wall:.1f} s ({wall / 60:.1f} min); busy fraction {total / (args.workers * wall):.3f}")
    print("stage seconds summed per kind (share of all stage seconds; the fewest and most seconds of one stage)")
    for kind, seconds in sorted(_by_kind(stages).items(), key=lambda item: -item[1]):
        each = [v for label, v in stages.items() if _kind(label) == kind]
        share = 100 * seconds / total
        print(f"  {kind:<22} {seconds:9.1f} s {share:5.1f}%  {len(each)} x {min(each):.1f}-{max(each):.1f} s")
    if args.log:
        log = pathlib.Path(args.log).read_text().replace("\r", "\n")
        running = concurrency(log, stages, args.workers)
        print("seconds with k stages running: " + ", ".join(f"{k}: {v:.1f}" for k, v in running.items()))


def _list(values: list[float], digits: int = 2) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def _job_arguments(parser: argparse.ArgumentParser, budget: str) -> None:
    """The ``reproduce`` job's options."""
    parser.add_argument("--suite", default="PointNav-OOS")
    parser.add_argument("--budget", default=budget)
    parser.add_argument("--seeds", default="0,1,2")
    parser.add_argument("--methods", default="rl2,diametr")
    parser.add_argument("--workers", type=int, default=2)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    s = sub.add_parser("startup")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--repeats", type=int, default=5)
    r = sub.add_parser("reproduce")
    r.add_argument("--against", required=True, help="another checkout of the project")
    _job_arguments(r, budget="smoke")
    r.add_argument("--repeats", type=int, default=3)
    r.add_argument(
        "--keep", help="a folder for each run's stage times and progress output (<checkout>-<repeat>.json, .log)"
    )
    o = sub.add_parser("order")
    o.add_argument("--times", required=True, help="a reproduce.json (each stage's seconds)")
    _job_arguments(o, budget="default")
    c = sub.add_parser("processes")
    c.add_argument("--seconds", type=float, default=300.0)
    b = sub.add_parser("breakdown")
    b.add_argument("--times", required=True, help="a reproduce.json (each stage's seconds and total_this_call)")
    b.add_argument("--log", help="the call's progress output (its standard error), for when the stages ran")
    b.add_argument("--workers", type=int, default=2)
    args = parser.parse_args()
    if args.what == "breakdown":
        breakdown(args)
    elif args.what == "processes":
        processes(args.seconds)
    elif args.what == "startup":
        startup(args.workers, args.repeats)
    elif args.what == "order":
        order(args)
    else:
        reproduce(args)


if __name__ == "__main__":
    main()
