"""``shiftbench``: the one console command, its parser and its entry point (the commands: :mod:`.commands`)."""

from __future__ import annotations

import argparse
import os
import signal
import sys
import threading
from collections.abc import Sequence

from shiftbench_app import commands
from shiftbench_app.commands import INTERRUPTED

__all__ = ["INTERRUPTED", "build_parser", "main"]

#: The optional dependencies (top-level modules) and the extra that installs each (pyproject.toml).
EXTRAS = {
    "torch": "train",
    "stable_baselines3": "train",
    "sb3_contrib": "train",
    "tensorboard": "train",
    "tqdm": "train",
    "ray": "train",
    "yaml": "train",
    "pandas": "leaderboard",
    "rliable": "leaderboard",
    "matplotlib": "leaderboard",
    "arch": "leaderboard",
}


def _items(value: str, what: str) -> list[str]:
    """The comma-separated items of an argument; an empty item (``"1,,2"``, ``""``) is refused, naming ``what``."""
    items = [v.strip() for v in value.split(",")]
    if not all(items):
        raise argparse.ArgumentTypeError(f"{what} must be a comma-separated list with no empty item, got {value!r}")
    return items


def _epsilon_list(value: str) -> tuple[float, ...]:
    from diametr.config import check_epsilons

    try:
        epsilons = [float(v) for v in _items(value, "epsilons")]
    except ValueError:
        raise argparse.ArgumentTypeError(f"epsilons must be comma-separated numbers, got {value!r}") from None
    try:
        return check_epsilons(epsilons)
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _split_list(value: str) -> str | list[str]:
    return "all" if value == "all" else _items(value, "splits")


def _method_list(value: str) -> list[str]:
    from shiftbench_app.reproduce import METHODS

    methods = _items(value, "methods")
    unknown = [m for m in methods if m not in METHODS]
    if unknown or len(set(methods)) != len(methods):
        raise argparse.ArgumentTypeError(f"methods must be distinct names of {', '.join(METHODS)}, got {value!r}")
    return methods


def _seed(value: str) -> int:
    from baselines.runs import MAX_SEED, check_run_seed

    try:
        if not value.isascii() or not value.isdigit():  # int() also reads " 3", "3_0" and other scripts' digits
            raise ValueError(value)
        return check_run_seed(int(value))
    except ValueError:
        raise argparse.ArgumentTypeError(f"seed must be an integer in [0, {MAX_SEED}], got {value!r}") from None


def _seed_list(value: str) -> list[int]:
    seeds = [_seed(v) for v in _items(value, "seeds")]
    if len(set(seeds)) != len(seeds):
        raise argparse.ArgumentTypeError(f"seeds must be distinct, got {value!r}")
    return seeds


def _seconds(value: str) -> float:
    from shiftbench_app.reproduce import check_checkpoint_every

    try:
        return check_checkpoint_every(float(value), "--checkpoint-every")
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number of seconds >= 0, got {value!r}") from None


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value!r}")
    return n


def build_parser() -> argparse.ArgumentParser:
    """The parser of every command; its choices come from the packages' registries (cheap to import)."""
    parser = argparse.ArgumentParser(prog="shiftbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("list", help="list every suite: ID, dims, H, k, train and test laws")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.set_defaults(func=commands.list_suites)
    _add_train(sub)
    _add_scoring(sub)
    _add_reproduce(sub)
    _add_leaderboard(sub)
    return parser


def _add_train(sub) -> None:
    from baselines import METHODS
    from baselines.rl2 import BACKBONES, BUDGETS
    from diametr import IMAGINED_PRIORS, TASK_MODELS

    p = sub.add_parser("train", help="train a method on a suite's train split")
    p.add_argument(
        "method",
        choices=[*METHODS, "diametr"],
        help="rl2, varibad, hyperx, or the DiAMetR family (from a finished RL2 run)",
    )
    p.add_argument("suite", type=_suite_name, help="the suite, e.g. PointNav-OOS (see `shiftbench list`)")
    p.add_argument(
        "--backbone",
        choices=BACKBONES,
        help="RL2's learner: off-policy recurrent SAC (default) or sb3-contrib RecurrentPPO; diametr: the backbone "
        "of its RL2 run, which its members train on",
    )
    p.add_argument("--seed", type=_seed, default=0, help="the run's seed, an integer in [0, 2**31 - 1]")
    p.add_argument(
        "--budget",
        choices=BUDGETS,
        default="default",
        help="smoke: seconds (tests); default: a laptop run; paper: the appendix's budget",
    )
    p.add_argument("--out", help="the run directory (default runs/rl2-BACKBONE-SUITE-seedN, runs/METHOD-SUITE-seedN)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out to its total budget")
    p.add_argument(
        "--cell",
        choices=["lstm", "gru", "none"],
        help="recurrent cell of the sac backbone (default lstm); none: the memoryless control",
    )
    p.add_argument("--rl2", help="diametr: the epsilon = 0 RL2 run (default runs/rl2-BACKBONE-SUITE-seedN)")
    p.add_argument(
        "--task-model",
        choices=TASK_MODELS,
        help="diametr, out of support: the task model (reward suites: structured, or vanilla for the Fig. 8 "
        "ablation; WindNav: dynamics); in-support suites learn none",
    )
    p.add_argument("--epsilons", type=_epsilon_list, help="diametr: the members' KL budgets, e.g. 0,0.2,0.4")
    p.add_argument(
        "--rejection-sampling",
        action="store_true",
        help="diametr: the Adapt-RS variant (appendix I), members of different support trained one after another",
    )
    p.add_argument(
        "--imagined-prior",
        choices=IMAGINED_PRIORS,
        help="diametr, out of support: the Gaussian q_phi's KL is taken against and its imagined tasks are drawn "
        "around: prior (eq. 10's N(0, I), the default) or aggregate (the task model's aggregate posterior over "
        "the train trajectories)",
    )
    p.set_defaults(func=commands.train)


def _add_records_out(p: argparse.ArgumentParser) -> None:
    """``--results`` and ``--force``, the options of every command that writes result records."""
    p.add_argument("--results", default="results", help="the results directory (default results/)")
    p.add_argument(
        "--force",
        action="append",
        default=[],
        metavar="RECORD",
        help="replace this existing record (its file name); repeat for several",
    )


def _add_scoring(sub) -> None:
    from diametr import SELECTORS

    p = sub.add_parser("adapt", help="DiAMetR at test time: select a member on a split, score its held-out tasks")
    p.add_argument("family_dir", help="a family directory made by `shiftbench train diametr`")
    p.add_argument("--split", type=_split_list, required=True, help="a split, a comma-separated list, or all")
    p.add_argument(
        "--selector",
        choices=SELECTORS,
        default="adapt",
        help="adapt: DiAMetR (Adapt), Thompson sampling over the members; cem: appendix J's CEM; mid and "
        "conservative: a fixed member",
    )
    _add_records_out(p)
    p.set_defaults(func=commands.adapt)

    p = sub.add_parser("score", help="score a trained run on every shift level: one result record per split")
    p.add_argument("run_dir", help="a run directory made by `shiftbench train rl2` (a family: `shiftbench adapt`)")
    p.add_argument("--splits", type=_split_list, default="all", help="'all' or a comma-separated list of splits")
    p.add_argument(
        "--adapt",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="test-time adaptation before scoring (appendix G: 10 iterations x 25 meta-episodes)",
    )
    _add_records_out(p)
    p.set_defaults(func=commands.score)

    p = sub.add_parser("reference", help="score a reference agent (scripted searcher, oracle) by the protocol")
    p.add_argument("name", choices=["scripted-searcher", "oracle"])
    p.add_argument("suite", type=_suite_name)
    p.add_argument("--splits", type=_split_list, default="all", help="'all' or a comma-separated list of splits")
    _add_records_out(p)
    p.set_defaults(func=commands.reference)


def _add_reproduce(sub) -> None:
    from baselines.rl2 import BUDGETS
    from diametr import TASK_MODELS

    p = sub.add_parser(
        "reproduce",
        help="the main job: RL2, DiAMetR, VariBAD and HyperX on a suite, every split scored, tables and figures",
    )
    p.add_argument("suite", type=_suite_name, help="the suite, e.g. PointNav-OOS")
    p.add_argument("--budget", choices=BUDGETS, default="default")
    p.add_argument("--seeds", type=_seed_list, default=[0, 1, 2], help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--out", default="reproduce", help="the output directory (default reproduce/); resumes there")
    _add_cluster(p)
    p.add_argument(
        "--methods",
        type=_method_list,
        help="what to train and score, comma-separated from rl2, diametr, varibad, hyperx (default all; diametr "
        "needs rl2; a DiAMetR variant: rl2,diametr)",
    )
    p.add_argument(
        "--task-model",
        choices=TASK_MODELS,
        help="out of support: DiAMetR's task model (vanilla: the Fig. 8 ablation, next to the structured runs in OUT)",
    )
    p.add_argument(
        "--rejection-sampling",
        action="store_true",
        help="DiAMetR (Adapt-RS, appendix I): members of different support, next to the runs in OUT",
    )
    p.add_argument(
        "--checkpoint-every",
        type=_seconds,
        default=120.0,
        metavar="SECONDS",
        help="a training's work between two of its checkpoints (default 120): what a killed task loses at most",
    )
    p.set_defaults(func=commands.reproduce)
    w = sub.add_parser(
        "sweep",
        help="a grid of suites x methods x seeds x budgets from a YAML file; what is done is skipped (resumes)",
    )
    w.add_argument("spec", help="the sweep's YAML file (keys: suites, methods, seeds, budgets, epsilons, out)")
    w.add_argument("--out", help="the output directory (default: the file's out, else sweep/); resumes there")
    _add_cluster(w)
    w.set_defaults(func=commands.sweep)


def _add_cluster(p) -> None:
    p.add_argument(
        "--workers", type=_positive_int, default=2, help="CPUs of the local Ray cluster (default 2; 1: no Ray)"
    )
    p.add_argument(
        "--address",
        type=_address,
        help="a running Ray cluster (host:port or ray://host:port; default $RAY_ADDRESS, else a local one); every "
        "node must mount --out at the same path",
    )


def _address(value: str) -> str:
    from baselines.scheduler import check_address

    try:
        return check_address(value, "--address")
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from None


def _add_leaderboard(sub) -> None:
    p = sub.add_parser("leaderboard", help="the results store: validate records, build the page (tables, figures)")
    board = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    v = board.add_parser("validate", help="check record files against the versioned schema; exit 1 on any problem")
    v.add_argument("files", nargs="+", help="record files (JSON)")
    v.add_argument("--store", help="a results directory: refuse records already in it")
    v.set_defaults(func=commands.validate)
    b = board.add_parser("build", help="build the static site of a results directory: tables, figures, index.html")
    b.add_argument("results_dir", nargs="+", help="results directories of records (one or several)")
    b.add_argument("--out", required=True, help="the site directory (replaced if an earlier build made it)")
    b.add_argument("--reps", type=_positive_int, default=2000, help="bootstrap replications per interval")
    b.add_argument("--seed", type=_seed, default=0, help="seed of the bootstraps (same seed, same numbers)")
    b.add_argument("--baseline", help="the method P(improvement) compares with (default rl2-sac, if it has records)")
    b.add_argument(
        "--figure",
        action="append",
        default=[],
        metavar="PNG",
        help="another figure for the page (e.g. from `leaderboard visitation`); its SVG beside it is copied too",
    )
    b.set_defaults(func=commands.build)
    m = board.add_parser("visitation", help="x-y visitation heat maps of agents on a split's held-out tasks (Fig. 20)")
    m.add_argument("suite", type=_suite_name, help="a navigation suite, e.g. PointNav-OOS")
    m.add_argument("split", help="the split whose held-out tasks the agents play")
    m.add_argument("agents", nargs="+", metavar="AGENT", help="a run directory, or oracle / scripted-searcher")
    m.add_argument("--out", required=True, help="output path without extension (writes .png and .svg)")
    m.set_defaults(func=commands.visitation)


def _suite_name(value: str) -> str:
    import shiftbench

    try:
        return shiftbench.suite(value).versioned_name
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def _exit_on_sigterm(signum, frame) -> None:
    """SIGTERM: exit through the Python stack, so a running scheduler kills its tasks and stops its Ray cluster
    (:mod:`baselines.scheduler`) instead of leaving workers writing into the run directories."""
    raise SystemExit(128 + signum)


def exit_on_sigterm() -> None:
    """Install :func:`_exit_on_sigterm` for SIGTERM (in the main thread only: signals are delivered there)."""
    if threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _exit_on_sigterm)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``shiftbench`` command; a refusal or a file that cannot be read or written is one line on stderr
    and exit status 2 (argparse's for a bad argument), never a traceback."""
    args = build_parser().parse_args(argv)
    exit_on_sigterm()
    try:
        return args.func(args)
    except ModuleNotFoundError as e:
        extra = EXTRAS.get((e.name or "").split(".")[0])
        if extra is None:
            raise
        print(
            f"shiftbench {args.command}: needs {e.name}, which `pip install shiftbench` alone does not install; "
            f"install the {extra} extra: pip install 'shiftbench[{extra}]' (or [all])",
            file=sys.stderr,
        )
        return 2
    except BrokenPipeError:  # the reader went away (``shiftbench list | head``): nothing left to say, as cat does
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())  # no second error when Python flushes
        return 128 + signal.SIGPIPE
    except OSError as e:  # a path the checks before the work could not foresee (a disk that filled up, ...)
        print(f"shiftbench {args.command}: {e}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:  # a Ctrl-C outside a training (which stops at its checkpoint) or a second one
        print(
            f"shiftbench {args.command}: interrupted; what was finished is kept, run it again to go on", file=sys.stderr
        )
        return INTERRUPTED


if __name__ == "__main__":
    sys.exit(main())
