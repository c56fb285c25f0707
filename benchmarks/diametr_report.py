"""Summarise a ``shiftbench reproduce`` output: the figures of the DiAMetR issue's note.

    python benchmarks/diametr_report.py reproduce/            # or any OUT of shiftbench reproduce

Prints, per suite in ``OUT/results``: each DiAMetR method's mean score over seeds divided by RL2's per split
(the ``>= 1.5x`` and ``within 10%`` bars); the epsilon Thompson sampling chose per split and seed (Fig. 19);
per family in ``OUT/runs``, each member's KL reached (and its mean over the member's last 100 iterations: the
multiplier makes the KL oscillate around epsilon), its final lambda and the snapshot kept; and the stage wall times of
``OUT/reproduce*.json`` summed by kind (RL2, task model, members, scoring).
"""

from __future__ import annotations

import argparse
import json
import pathlib
import re
from collections import defaultdict

import numpy as np

from leaderboard.store import read_store
from shiftbench_app.reproduce import Timings


def ratios(records: list[dict], baseline: str = "rl2-sac") -> None:
    means = defaultdict(list)
    for r in records:
        means[(r["suite"], r["method"], r["split"])].append(r["summary"]["score_mean"])
    for suite in sorted({k[0] for k in means}):
        splits = sorted({k[2] for k in means if k[0] == suite}, key=lambda s: (s != "train", s))
        methods = sorted({k[1] for k in means if k[0] == suite and k[1].startswith("diametr")})
        print(f"\n### {suite}: mean score over seeds / {baseline}'s\n")
        print("| method | " + " | ".join(splits) + " |")
        print("|---" * (len(splits) + 1) + "|")
        for method in methods:
            cells = []
            for split in splits:
                base, mine = means.get((suite, baseline, split)), means.get((suite, method, split))
                cells.append(f"{np.mean(mine) / np.mean(base):.2f}x" if base and mine and np.mean(base) else "")
            print(f"| {method} | " + " | ".join(cells) + " |")


def chosen_epsilons(records: list[dict]) -> None:
    chosen = defaultdict(dict)
    for r in records:
        if r.get("selection"):
            s = r["selection"]
            chosen[(r["suite"], r["method"], r["split"])][r["seed"]] = s["epsilons"][s["chosen"]]
    for suite, method in sorted({(k[0], k[1]) for k in chosen}):
        print(f"\n{suite} {method}: the epsilon chosen per split, mean [per seed]")
        splits = sorted({k[2] for k in chosen if k[:2] == (suite, method)}, key=lambda s: (s != "train", s))
        for split in splits:
            per_seed = chosen[(suite, method, split)]
            values = ", ".join(f"{per_seed[seed]:g}" for seed in sorted(per_seed))
            print(f"  {split}: {np.mean(list(per_seed.values())):.2f} [{values}]")


def families(runs: pathlib.Path) -> None:
    for path in sorted(runs.glob("diametr*/family.json")):
        meta = json.loads(path.read_text())
        cells = []
        for m in meta["members"]:
            lam = f" lambda {m['lambda']:.2f}" if m["lambda"] is not None else ""
            member = json.loads((path.parent / pathlib.Path(m["path"]).parent / "member.json").read_text())
            kls = member["trace"].get("kl", [])[-100:]
            recent = f" (last 100 mean {sum(kls) / len(kls):.2f})" if kls else ""
            kept = f", kept iteration {m['snapshots']['kept']}" if "snapshots" in m else ""
            cells.append(f"eps {m['epsilon']:g}: KL {m['kl']:.3f}{recent}{lam}{kept}")
        members = ", ".join(cells)
        print(f"{path.parent.name} ({meta['task_model']}): {members}")


def wall_times(out: pathlib.Path) -> None:
    for path in sorted(out.glob("reproduce*.json")):
        timings = Timings(path).values  # {stage: {"seconds", "node"}} (older files: the seconds alone)
        kinds = defaultdict(float)
        for stage, entry in timings.items():
            kinds[re.sub(r"_seed\d+.*$", "", stage)] += entry["seconds"]
        total = timings.get("total_this_call", {}).get("seconds")
        stages = ", ".join(f"{k} {v / 60:.1f} min" for k, v in kinds.items() if k != "total_this_call")
        print(f"\n{path.name} (summed over seeds): {stages}")
        if total is not None:
            print(f"  whole call (wall): {total / 60:.1f} min")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("out", help="the output directory of shiftbench reproduce")
    args = parser.parse_args()
    out = pathlib.Path(args.out)
    records = read_store(out / "results")
    ratios(records)
    chosen_epsilons(records)
    print()
    families(out / "runs")
    wall_times(out)


if __name__ == "__main__":
    main()
