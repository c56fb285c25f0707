"""The commands of ``shiftbench``, one function each: parsed arguments in, an exit status out (0 done, 1 invalid
records, 2 refused input, :data:`~shiftbench_app.cli.INTERRUPTED` after Ctrl-C).

Each imports what it runs when it runs, so that ``shiftbench list`` and ``--help`` start without torch.
"""

from __future__ import annotations

import argparse
import pathlib
import signal
import sys

__all__ = [
    "INTERRUPTED",
    "adapt",
    "build",
    "list_suites",
    "reference",
    "reproduce",
    "run_work",
    "score",
    "scores_table",
    "suites_table",
    "sweep",
    "train",
    "train_diametr",
    "validate",
    "visitation",
    "write_records",
]

#: Exit status after Ctrl-C stopped a training at a checkpoint (128 + SIGINT, as shells report it).
INTERRUPTED = 128 + signal.SIGINT


def suites_table(markdown: bool = False) -> str:
    """Every version of every suite of the registry as a text (or Markdown) table: ID, dims, H, k, train law,
    test laws, the fingerprint that records measured on it carry, and whether a later version supersedes it."""
    import shiftbench

    header = [
        "ID",
        "obs",
        "meta obs",
        "act",
        "H",
        "k",
        "shifts",
        "env",
        "train",
        "tests (test-0, test-1, ...)",
        "fingerprint",
        "status",
    ]
    rows = []
    for s in shiftbench.suites(all_versions=True):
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
                s.fingerprint,
                f"superseded by v{shiftbench.suite(s.name).version}" if s.superseded else "current",
            ]
        )
    if markdown:
        lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
        return "\n".join(lines + ["| " + " | ".join(r) + " |" for r in rows])
    widths = [max(len(r[i]) for r in [header, *rows]) for i in range(len(header))]
    fmt = "  ".join(f"{{:<{w}}}" for w in widths)
    notes = (
        "meta obs = [obs, prev_action, prev_reward, flag]; a meta-episode is k inner episodes of H steps.\n"
        "A suite's name without a version (PointNav-OOS) is its current version; superseded versions stay "
        "registered and scoreable, so the records measured on them can be reproduced."
    )
    return "\n".join([fmt.format(*r).rstrip() for r in [header, *rows]] + ["", notes])


def list_suites(args: argparse.Namespace) -> int:
    print(suites_table(markdown=args.markdown))
    return 0


def train(args: argparse.Namespace) -> int:
    if args.method == "diametr":
        return train_diametr(args)
    from baselines.runs import RunError, default_run_dir, train_run

    for flag in ("rl2", "task_model", "epsilons", "rejection_sampling", "imagined_prior"):
        if getattr(args, flag) not in (None, False):
            print(f"shiftbench train: --{flag.replace('_', '-')} applies to diametr only", file=sys.stderr)
            return 2
    if args.method != "rl2" and (args.backbone, args.cell) != (None, None):
        print(f"shiftbench train: --backbone and --cell apply to rl2 and diametr, not {args.method}", file=sys.stderr)
        return 2
    backbone = args.backbone or "sac"
    if args.method != "rl2":
        tag = args.method
    else:
        tag = "sac-memoryless" if args.cell == "none" else f"rl2-{backbone}"
    out = args.out or str(default_run_dir("runs", tag, args.suite, args.seed))
    overrides = {} if args.cell is None else {"cell": None if args.cell == "none" else args.cell}

    def work() -> str:
        if overrides and backbone != "sac":
            raise RunError("--cell applies to the sac backbone only")
        learner = train_run(
            args.suite,
            out,
            seed=args.seed,
            budget=args.budget,
            backbone=backbone,
            resume=args.resume,
            method=args.method,
            **overrides,
        )
        return f"trained {learner.title} on {args.suite} -> {out}"

    return run_work("train", work)


def run_work(command: str, work) -> int:
    """Run ``work()`` and print what it returns: 0; a refusal (a ValueError: RunError, FamilyError, a bad path)
    prints its message and is 2; a Ctrl-C that stopped a training at its checkpoint (``Interrupted``) is
    :data:`INTERRUPTED`."""
    from baselines.checkpoint import Interrupted

    try:
        done = work()
    except ValueError as e:
        print(f"shiftbench {command}: {e}", file=sys.stderr)
        return 2
    except Interrupted as e:
        print(f"shiftbench {command}: {e}", file=sys.stderr)
        return INTERRUPTED
    if done:
        print(done)
    return 0


def train_diametr(args: argparse.Namespace) -> int:
    from baselines.runs import default_run_dir, load_run
    from diametr.build import train_family
    from diametr.family import variant_tag

    backbone = args.backbone or "sac"
    rl2 = args.rl2 or str(default_run_dir("runs", f"rl2-{backbone}", args.suite, args.seed))
    overrides = {} if args.epsilons is None else {"epsilons": args.epsilons}
    if args.imagined_prior is not None:
        overrides["imagined_prior"] = args.imagined_prior

    def work() -> str:
        if args.cell is not None:
            raise ValueError("--cell applies to rl2; a family's members keep their RL2 run's")
        run = load_run(rl2)
        if run["method"] != "rl2":
            raise ValueError(f"{rl2} is a {run['method']} run: a family starts from an RL2 run (--rl2)")
        if run["backbone"] != backbone:
            raise ValueError(
                f"{rl2} is an RL2 run of the {run['backbone']} backbone: pass --backbone {run['backbone']}"
            )
        tag = variant_tag(args.task_model, args.rejection_sampling, backbone)
        out = args.out or str(default_run_dir("runs", f"diametr{tag}", args.suite, args.seed))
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
        return f"trained the DiAMetR family on {args.suite} -> {path.parent}"

    return run_work("train", work)


def adapt(args: argparse.Namespace) -> int:
    from leaderboard.protocol import score_family

    return write_records(
        "adapt",
        lambda: score_family(
            args.family_dir, args.results, selector=args.selector, splits=args.split, force=args.force, progress=True
        ),
    )


def write_records(command: str, write) -> int:
    """Run ``write()`` (which returns the paths it wrote: records, figures) and print them, one per line on
    standard output, then the scores of the records among them as a table on standard error (for the reader; the
    paths stay a list a script can read). A refusal (a ValueError) becomes exit status 2."""
    try:
        paths = write()
    except ValueError as e:  # RunError and RecordError are ValueErrors too
        print(f"shiftbench {command}: {e}", file=sys.stderr)
        return 2
    for path in paths:
        print(path)
    table = scores_table([p for p in paths if pathlib.Path(p).suffix == ".json"])
    if table:
        print(table, file=sys.stderr)
    return 0


def scores_table(paths) -> str:
    """The records at ``paths`` as a plain-text table: suite, split, method, seed, mean score, success rate (and
    the member a selection chose); '' for none."""
    from leaderboard.records import read_record

    rows = []
    for path in paths:
        r = read_record(path)
        chosen = r["selection"]["epsilons"][r["selection"]["chosen"]] if r["selection"] else None
        rows.append(
            [
                r["suite"],
                r["split"],
                r["method"],
                str(r["seed"]),
                f"{r['summary']['score_mean']:.1f}",
                f"{r['summary']['success_rate']:.2f}",
                "" if chosen is None else f"{chosen:g}",
            ]
        )
    if not rows:
        return ""
    head = ["suite", "split", "method", "seed", "score", "success", "epsilon"]
    if all(row[-1] == "" for row in rows):
        head, rows = head[:-1], [row[:-1] for row in rows]
    widths = [max(len(x) for x in column) for column in zip(head, *rows, strict=True)]
    return "\n".join("  ".join(x.ljust(w) for x, w in zip(row, widths, strict=True)).rstrip() for row in [head, *rows])


def score(args: argparse.Namespace) -> int:
    from diametr.family import RUN
    from leaderboard.protocol import score_run

    if (pathlib.Path(args.run_dir) / RUN).is_file():
        print(f"shiftbench score: {args.run_dir} is a DiAMetR family: score it with shiftbench adapt", file=sys.stderr)
        return 2
    return write_records(
        "score",
        lambda: score_run(
            args.run_dir, args.results, splits=args.splits, adapt=args.adapt, force=args.force, progress=True
        ),
    )


def reference(args: argparse.Namespace) -> int:
    from leaderboard.protocol import score_reference

    return write_records(
        "reference",
        lambda: score_reference(
            args.name, args.suite, args.results, splits=args.splits, force=args.force, progress=True
        ),
    )


def validate(args: argparse.Namespace) -> int:
    from leaderboard.store import validate_files

    problems = validate_files(args.files, store=args.store)
    for line in problems:
        print(line, file=sys.stderr)
    if not problems:
        print(f"{len(args.files)} record(s) valid")
    return 1 if problems else 0


def build(args: argparse.Namespace) -> int:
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
            progress=True,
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


def visitation(args: argparse.Namespace) -> int:
    from leaderboard.figures import visitation
    from leaderboard.protocol import load_agent

    def draw():
        from shiftbench.io import writable_dir

        writable_dir(pathlib.Path(args.out).parent, "--out's directory")
        agents = dict(load_agent(spec, args.suite) for spec in args.agents)
        if len(agents) != len(args.agents):
            raise ValueError("two agents have the same label: name each run or reference once")
        return visitation(agents, args.suite, args.split, args.out)

    return write_records("leaderboard visitation", draw)


def reproduce(args: argparse.Namespace) -> int:
    from shiftbench_app.reproduce import reproduce as run_reproduce

    def work() -> None:
        run_reproduce(
            args.suite,
            args.out,
            budget=args.budget,
            seeds=args.seeds,
            workers=args.workers,
            address=args.address,
            checkpoint_every_s=args.checkpoint_every,
            task_model=args.task_model,
            rejection_sampling=args.rejection_sampling,
            methods=args.methods,
        )

    return run_work("reproduce", work)


def sweep(args: argparse.Namespace) -> int:
    from shiftbench_app.sweep import sweep as run_sweep

    def work() -> None:
        run_sweep(args.spec, args.out, workers=args.workers, address=args.address)

    return run_work("sweep", work)
