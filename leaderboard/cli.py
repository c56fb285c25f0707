"""``shiftbench``: the one console command (``list`` for now; train, score, adapt, reproduce come next)."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

__all__ = ["main", "suites_table"]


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


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="shiftbench", description=__doc__)
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")
    p = sub.add_parser("list", help="list every suite: ID, dims, H, k, train and test laws")
    p.add_argument("--markdown", action="store_true", help="print a Markdown table")
    p.set_defaults(func=_list)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    return args.func(args)


if __name__ == "__main__":
    sys.exit(main())
