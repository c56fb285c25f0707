"""``shiftbench``: the one console command (``list``, ``train``, ``score``, ``reference``; more to come)."""

from __future__ import annotations

import argparse
import multiprocessing as mp
import pathlib
import signal
import sys
import threading
from collections.abc import Sequence

__all__ = ["INTERRUPTED", "main", "suites_table"]

#: The optional dependencies (top-level modules) and the extra that installs each (pyproject.toml).
EXTRAS = {
    "torch": "train",
    "stable_baselines3": "train",
    "sb3_contrib": "train",
    "tensorboard": "train",
    "tqdm": "train",
    "pandas": "leaderboard",
    "rliable": "leaderboard",
    "matplotlib": "leaderboard",
    "arch": "leaderboard",
}
#: Exit status after Ctrl-C stopped a training at a checkpoint (128 + SIGINT, as shells report it).
INTERRUPTED = 128 + signal.SIGINT


def suites_table(markdown: bool = False) -> str:
    """Every suite of the registry as a text (or Markdown) table: ID, dims, H, k, train law, test laws."""
    import shiftbench

    header = ["ID", "obs", "meta obs", "act", "H", "k", "shifts", "env", "train", "tests (test-0, test-1, ...)"]
    rows = []
    for s in shiftbench.suites():
        f = s.family
        rows.append(
            [
                s.env_id,
                str(f.obs_dim),
                str(f.meta_obs_dim),
                str(f.action_dim),
                str(f.horizon),
                str(f.k),
                f.shifts,
                "yes" if s.has_env else "planned",
                str(s.train),
                ", ".join(str(t.magnitude) for t in s.tests),
            ]
        )
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    notes = "meta obs = [obs, prev_action, prev_reward, flag]; a meta-episode is k inner episodes of H steps."
    return "\n".join([fmt.format(*r).rstrip() for r in [header, *rows]] + ["", notes])


def _list(args: argparse.Namespace) -> int:
    print(suites_table(markdown=args.markdown))
    return 0


def _train(args: argparse.Namespace) -> int:
    if args.method == "diametr":
        return _train_diametr(args)
    from baselines.checkpoint import Interrupted
    from baselines.rl2.train import RunError, train_rl2

    for flag in ("rl2", "task_model", "epsilons", "rejection_sampling"):
        if getattr(args, flag) not in (None, False):
            print(f"shiftbench train: --{flag.replace('_', '-')} applies to diametr only", file=sys.stderr)
            return 2
    tag = "sac-memoryless" if args.cell == "none" else f"rl2-{args.backbone}"
    out = args.out or f"runs/{tag}-{args.suite}-seed{args.seed}"
    overrides = {} if args.cell is None else {"cell": None if args.cell == "none" else args.cell}
    try:
        if overrides and args.backbone != "sac":
            raise RunError("--cell applies to the sac backbone only")
        train_rl2(
            args.suite, out, seed=args.seed, budget=args.budget, backbone=args.backbone, resume=args.resume, **overrides
        )
    except ValueError as e:  # RunError, CheckpointError, a bad path
        print(f"shiftbench train: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"shiftbench train: {e}", file=sys.stderr)
        return INTERRUPTED
    print(f"trained RL2 ({args.backbone}) on {args.suite} -> {out}")
    return 0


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


def _train_diametr(args: argparse.Namespace) -> int:
    from baselines.checkpoint import Interrupted
    from diametr.build import train_family
    from diametr.family import variant_tag

    if args.cell is not None or args.backbone != "sac":
        print(
            "shiftbench train: DiAMetR builds on the sac backbone; --cell and --backbone do not apply", file=sys.stderr
        )
        return 2
    rl2 = args.rl2 or f"runs/rl2-sac-{args.suite}-seed{args.seed}"
    tag = variant_tag(args.task_model, args.rejection_sampling)
    out = args.out or f"runs/diametr{tag}-{args.suite}-seed{args.seed}"
    overrides = {} if args.epsilons is None else {"epsilons": args.epsilons}
    try:
        path = train_family(
            args.suite,
            rl2,
            out,
            budget=args.budget,
            seed=args.seed,
            task_model=args.task_model,
            resume=args.resume,
            rejection_sampling=args.rejection_sampling,
            **overrides,
        )
    except ValueError as e:  # FamilyError, RunError
        print(f"shiftbench train: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"shiftbench train: {e}", file=sys.stderr)
        return INTERRUPTED
    print(f"trained the DiAMetR family on {args.suite} -> {path.parent}")
    return 0


def _adapt(args: argparse.Namespace) -> int:
    from leaderboard.protocol import score_family

    return _write_records(
        "adapt",
        lambda: score_family(
            args.family_dir, args.results, selector=args.selector, splits=args.split, force=args.force
        ),
    )


def _split_list(value: str) -> str | list[str]:
    return "all" if value == "all" else _items(value, "splits")


def _write_records(command: str, write) -> int:
    """Run ``write()`` (which returns the paths it wrote: records, figures) and print them; a refusal (a
    ValueError) becomes exit status 2."""
    try:
        paths = write()
    except ValueError as e:  # RunError and RecordError are ValueErrors too
        print(f"shiftbench {command}: {e}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    return 0


def _score(args: argparse.Namespace) -> int:
    from leaderboard.protocol import score_run

    return _write_records(
        "score",
        lambda: score_run(args.run_dir, args.results, splits=args.splits, adapt=args.adapt, force=args.force),
    )


def _reference(args: argparse.Namespace) -> int:
    from leaderboard.protocol import score_reference

    return _write_records(
        "reference",
        lambda: score_reference(args.name, args.suite, args.results, splits=args.splits, force=args.force),
    )


def _validate(args: argparse.Namespace) -> int:
    from leaderboard.records import validate_files

    problems = validate_files(args.files, store=args.store)
    for line in problems:
        print(line, file=sys.stderr)
    if not problems:
        print(f"{len(args.files)} record(s) valid")
    return 1 if problems else 0


def _build(args: argparse.Namespace) -> int:
    from leaderboard.site import SiteError, build

    refused: list[str] = []
    try:
        index = build(
            args.results_dir,
            args.out,
            reps=args.reps,
            seed=args.seed,
            baseline=args.baseline,
            extra_figures=[(path, pathlib.Path(path).stem) for path in args.figure],
            refused=refused,
        )
    except (SiteError, ValueError) as e:
        for line in refused:
            print(f"shiftbench leaderboard build: left out {line}", file=sys.stderr)
        print(f"shiftbench leaderboard build: {e}", file=sys.stderr)
        return 2
    for line in refused:
        print(f"shiftbench leaderboard build: left out {line}", file=sys.stderr)
    print(index)
    return 0


def _visitation(args: argparse.Namespace) -> int:
    from leaderboard.figures import visitation
    from leaderboard.protocol import load_agent

    def draw():
        from shiftbench.io import writable_dir

        writable_dir(pathlib.Path(args.out).parent, "--out's directory")
        agents = dict(load_agent(spec, args.suite) for spec in args.agents)
        if len(agents) != len(args.agents):
            raise ValueError("two agents have the same label: name each run or reference once")
        return visitation(agents, args.suite, args.split, args.out)

    return _write_records("leaderboard visitation", draw)


def _reproduce(args: argparse.Namespace) -> int:
    from baselines.checkpoint import Interrupted
    from leaderboard.reproduce import reproduce

    try:
        reproduce(
            args.suite,
            args.out,
            budget=args.budget,
            seeds=args.seeds,
            workers=args.workers,
            task_model=args.task_model,
            rejection_sampling=args.rejection_sampling,
        )
    except ValueError as e:
        print(f"shiftbench reproduce: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"shiftbench reproduce: {e}", file=sys.stderr)
        return INTERRUPTED
    return 0


def _seed(value: str) -> int:
    from baselines.rl2.train import MAX_SEED, check_run_seed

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


def _positive_int(value: str) -> int:
    try:
        n = int(value)
    except ValueError:
        n = 0
    if n < 1:
        raise argparse.ArgumentTypeError(f"must be an integer >= 1, got {value!r}")
    return n


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="shiftbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("list", help="list every suite: ID, dims, H, k, train and test laws")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.set_defaults(func=_list)

    p = sub.add_parser("train", help="train a method on a suite's train split")
    p.add_argument("method", choices=["rl2", "diametr"], help="rl2, or the DiAMetR family (from a finished RL2 run)")
    p.add_argument("suite", type=_suite_name, help="the suite, e.g. PointNav-OOS (see `shiftbench list`)")
    p.add_argument(
        "--backbone",
        choices=["sac", "ppo"],
        default="sac",
        help="RL2's learner: off-policy recurrent SAC (default) or sb3-contrib RecurrentPPO",
    )
    p.add_argument("--seed", type=_seed, default=0, help="the run's seed, an integer in [0, 2**31 - 1]")
    p.add_argument(
        "--budget",
        choices=["smoke", "default", "paper"],
        default="default",
        help="smoke: seconds (tests); default: a laptop run; paper: the appendix's budget",
    )
    p.add_argument("--out", help="the run directory (default runs/rl2-BACKBONE-SUITE-seedN)")
    p.add_argument("--resume", action="store_true", help="continue the run in --out to its total budget")
    p.add_argument(
        "--cell",
        choices=["lstm", "gru", "none"],
        help="recurrent cell of the sac backbone (default lstm); none: the memoryless control",
    )
    p.add_argument("--rl2", help="diametr: the epsilon = 0 RL2 run (default runs/rl2-sac-SUITE-seedN)")
    p.add_argument(
        "--task-model",
        choices=["structured", "vanilla", "dynamics"],
        help="diametr, out of support: the task model (reward suites: structured, or vanilla for the Fig. 8 "
        "ablation; WindNav: dynamics); in-support suites learn none",
    )
    p.add_argument("--epsilons", type=_epsilon_list, help="diametr: the members' KL budgets, e.g. 0,0.2,0.4")
    p.add_argument(
        "--rejection-sampling",
        action="store_true",
        help="diametr: the Adapt-RS variant (appendix I), members of different support trained one after another",
    )
    p.set_defaults(func=_train)

    p = sub.add_parser("adapt", help="DiAMetR at test time: select a member on a split, score its held-out tasks")
    p.add_argument("family_dir", help="a family directory made by `shiftbench train diametr`")
    p.add_argument("--split", type=_split_list, required=True, help="a split, a comma-separated list, or all")
    p.add_argument(
        "--selector",
        choices=["thompson", "cem", "uniform", "mid", "conservative"],
        default="thompson",
        help="thompson: DiAMetR (Adapt); mid and conservative: a fixed member",
    )
    p.add_argument("--results", default="results")
    p.add_argument("--force", action="append", default=[], metavar="RECORD")
    p.set_defaults(func=_adapt)

    p = sub.add_parser("score", help="score a trained run on every shift level: one result record per split")
    p.add_argument("run_dir", help="a run directory made by `shiftbench train`")
    p.add_argument("--splits", type=_split_list, default="all", help="'all' or a comma-separated list of splits")
    p.add_argument(
        "--adapt",
        action=argparse.BooleanOptionalAction,
        default=True,
        help="test-time adaptation before scoring (appendix G: 10 iterations x 25 meta-episodes)",
    )
    p.add_argument("--results", default="results", help="the results directory (default results/)")
    p.add_argument(
        "--force",
        action="append",
        default=[],
        metavar="RECORD",
        help="replace this existing record (its file name); repeat for several",
    )
    p.set_defaults(func=_score)

    p = sub.add_parser("reference", help="score a reference agent (scripted searcher, oracle) by the protocol")
    p.add_argument("name", choices=["scripted-searcher", "oracle"])
    p.add_argument("suite", type=_suite_name)
    p.add_argument("--splits", type=_split_list, default="all")
    p.add_argument("--results", default="results")
    p.add_argument("--force", action="append", default=[], metavar="RECORD")
    p.set_defaults(func=_reference)

    p = sub.add_parser(
        "reproduce", help="the main job: RL2 and DiAMetR on a suite, every split scored, tables and figures"
    )
    p.add_argument("suite", type=_suite_name, help="the suite, e.g. PointNav-OOS")
    p.add_argument("--budget", choices=["smoke", "default", "paper"], default="default")
    p.add_argument("--seeds", type=_seed_list, default=[0, 1, 2], help="comma-separated seeds (default 0,1,2)")
    p.add_argument("--out", default="reproduce", help="the output directory (default reproduce/); resumes there")
    p.add_argument("--workers", type=_positive_int, default=2, help="processes for per-seed stages (default 2)")
    p.add_argument(
        "--task-model",
        choices=["structured", "vanilla", "dynamics"],
        help="out of support: DiAMetR's task model (vanilla: the Fig. 8 ablation, next to the structured runs in OUT)",
    )
    p.add_argument(
        "--rejection-sampling",
        action="store_true",
        help="DiAMetR (Adapt-RS, appendix I): members of different support, next to the runs in OUT",
    )
    p.set_defaults(func=_reproduce)

    p = sub.add_parser("leaderboard", help="the results store: validate records, build the page (tables, figures)")
    board = p.add_subparsers(dest="action", required=True, metavar="ACTION")
    v = board.add_parser("validate", help="check record files against the versioned schema; exit 1 on any problem")
    v.add_argument("files", nargs="+", help="record files (JSON)")
    v.add_argument("--store", help="a results directory: refuse records already in it")
    v.set_defaults(func=_validate)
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
    b.set_defaults(func=_build)
    m = board.add_parser("visitation", help="x-y visitation heat maps of agents on a split's held-out tasks (Fig. 20)")
    m.add_argument("suite", type=_suite_name, help="a navigation suite, e.g. PointNav-OOS")
    m.add_argument("split", help="the split whose held-out tasks the agents play")
    m.add_argument("agents", nargs="+", metavar="AGENT", help="a run directory, or oracle / scripted-searcher")
    m.add_argument("--out", required=True, help="output path without extension (writes .png and .svg)")
    m.set_defaults(func=_visitation)
    return parser


def _suite_name(value: str) -> str:
    import shiftbench

    try:
        return shiftbench.suite(value).name
    except ValueError as e:
        raise argparse.ArgumentTypeError(str(e)) from e


def _stop_with_workers(signum, frame) -> None:
    """SIGTERM: stop the worker processes too (training members, scoring), then exit. Without this a killed
    ``shiftbench reproduce`` leaves its pool workers finishing their jobs and writing into the run directories."""
    for child in mp.active_children():
        child.terminate()
    raise SystemExit(128 + signum)


def stop_workers_on_sigterm() -> None:
    """Install :func:`_stop_with_workers` for SIGTERM (in the main thread of the command's own process)."""
    if mp.parent_process() is None and threading.current_thread() is threading.main_thread():
        signal.signal(signal.SIGTERM, _stop_with_workers)


def main(argv: Sequence[str] | None = None) -> int:
    """Run one ``shiftbench`` command; a refusal or a file that cannot be read or written is one line on stderr
    and exit status 2 (argparse's for a bad argument), never a traceback."""
    args = build_parser().parse_args(argv)
    stop_workers_on_sigterm()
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
