"""What scheduling on Ray costs: its start-up, and a whole ``shiftbench reproduce`` against another checkout's.

    python benchmarks/scheduler_overhead.py startup [--repeats 5]
    python benchmarks/scheduler_overhead.py reproduce --against DIR [--suite PointNav-OOS] [--budget smoke]
        [--seeds 0,1,2] [--methods rl2,diametr] [--workers 2] [--repeats 3]

``startup``: the wall time of a :class:`baselines.scheduler.Scheduler` of ``--workers`` CPUs that runs one
trivial stage (start the local cluster, one task, shut it down), and of ``ray.init`` alone; medians.

``reproduce``: the same ``shiftbench reproduce`` command into a fresh directory, run with this checkout's code
and with the code of ``DIR`` (another checkout, e.g. ``git worktree add DIR 5933ca2``, the process pools Ray
replaced), alternately, ``--repeats`` times each (so machine noise hits both alike); the medians and the median
of the per-repeat ratios (this / DIR). Each run is a subprocess with ``PYTHONPATH`` set to its checkout.
"""

from __future__ import annotations

import argparse
import os
import pathlib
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


def _reproduce(code: pathlib.Path, argv: list[str]) -> float:
    with tempfile.TemporaryDirectory() as tmp:
        env = {**os.environ, "PYTHONPATH": str(code)}
        command = [sys.executable, "-m", "shiftbench_app.cli", "reproduce", *argv, "--out", f"{tmp}/out"]
        start = time.perf_counter()
        done = subprocess.run(command, env=env, cwd=tmp, capture_output=True, text=True)
        seconds = time.perf_counter() - start
    if done.returncode != 0:
        raise SystemExit(f"{code}: {' '.join(command)} failed:\n{done.stderr[-2000:]}")
    return seconds


def reproduce(args: argparse.Namespace) -> None:
    against = pathlib.Path(args.against).resolve()
    argv = [args.suite, "--budget", args.budget, "--seeds", args.seeds, "--workers", str(args.workers)]
    argv += ["--methods", args.methods]
    ours, theirs = [], []
    for i in range(args.repeats):
        for code, times in ((ROOT, ours), (against, theirs))[:: 1 if i % 2 == 0 else -1]:
            times.append(_reproduce(code, argv))
            print(f"repeat {i}: {code.name}: {times[-1]:.1f} s", flush=True)
    ratios = [a / b for a, b in zip(ours, theirs, strict=True)]
    print(f"\nshiftbench reproduce {' '.join(argv)}, {args.repeats} repeats each, alternately:")
    print(f"  this checkout ({ROOT.name}): median {statistics.median(ours):.1f} s: {_list(ours)}")
    print(f"  {against}: median {statistics.median(theirs):.1f} s: {_list(theirs)}")
    print(f"  ratio this / that, median of the repeats: {statistics.median(ratios):.3f} ({_list(ratios, 3)})")


def _list(values: list[float], digits: int = 2) -> str:
    return ", ".join(f"{v:.{digits}f}" for v in values)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = parser.add_subparsers(dest="what", required=True)
    s = sub.add_parser("startup")
    s.add_argument("--workers", type=int, default=2)
    s.add_argument("--repeats", type=int, default=5)
    r = sub.add_parser("reproduce")
    r.add_argument("--against", required=True, help="another checkout of the project")
    r.add_argument("--suite", default="PointNav-OOS")
    r.add_argument("--budget", default="smoke")
    r.add_argument("--seeds", default="0,1,2")
    r.add_argument("--methods", default="rl2,diametr")
    r.add_argument("--workers", type=int, default=2)
    r.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    if args.what == "startup":
        startup(args.workers, args.repeats)
    else:
        reproduce(args)


if __name__ == "__main__":
    main()
