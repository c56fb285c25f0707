"""The paper's figures from a results store (matplotlib, each written as PNG and SVG).

- :func:`score_vs_shift`: IQM score per shift level with its 95% interval band, one line per method (Figs. 5,
  9, 10).
- :func:`adaptation_curves`: the mean score of each test-time adaptation iteration, one panel per split, mean
  over seeds with a bootstrap band (Figs. 11-15).
- :func:`chosen_epsilon`: the epsilon of the member a selector settled on, per shift level and seed (Fig. 19).
- :func:`visitation`: x-y visitation heat maps of agents (the family members, Fig. 20) on the held-out tasks
  of a split, for the navigation suites.

Every function returns the paths it wrote (``<stem>.png``, ``<stem>.svg``), each written atomically. Figures are
made with matplotlib's object API (no pyplot, no global backend state), so they draw headless anywhere.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Iterable, Mapping
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.figure import Figure

import shiftbench
from leaderboard.aggregate import grouped, interval
from leaderboard.tables import REFERENCES
from shiftbench.distributions import Uniform
from shiftbench.io import atomic_write

__all__ = ["FORMATS", "adaptation_curves", "chosen_epsilon", "score_vs_shift", "visitation"]

FORMATS = ("png", "svg")
#: Families whose observation starts with the agent's x-y position (the navigation suites).
NAV_FAMILIES = ("PointNav", "WindNav", "WheeledNav", "AntNav", "DenseAntNav")


def _save(fig: Figure, stem: str | os.PathLike) -> list[pathlib.Path]:
    stem = pathlib.Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in FORMATS:
        path = stem.with_name(f"{stem.name}.{fmt}")
        paths.append(atomic_write(path, lambda f, fmt=fmt: fig.savefig(f, format=fmt, dpi=120, bbox_inches="tight")))
    return paths


def literal(text: str) -> str:
    """``text`` as matplotlib draws it literally: ``$`` escaped (no math text), a leading ``_`` kept (matplotlib
    leaves labels that start with one out of legends)."""
    text = text.replace("$", "\\$")
    return "\u200b" + text if text.startswith("_") else text


def _style(method: str) -> dict[str, Any]:
    return {"linestyle": "--", "alpha": 0.8} if method in REFERENCES else {"linestyle": "-"}


def score_vs_shift(frame: pd.DataFrame, suite: str, stem: str | os.PathLike) -> list[pathlib.Path]:
    """IQM score vs shift level for one suite, a band per method (its 95% bootstrap interval over seeds).

    Args:
        frame: :func:`leaderboard.aggregate.aggregate` rows (other suites' rows are ignored).
        suite: the suite to draw.
        stem: output path without extension.
    """
    rows = frame[frame["suite"] == suite]
    if rows.empty:
        raise ValueError(f"no aggregated rows for suite {suite!r}")
    s = shiftbench.suite(suite)
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    for method, group in sorted(rows.groupby("method"), key=lambda kv: (kv[0] in REFERENCES, kv[0])):
        group = group.sort_values("split_index")
        x = group["split_index"].to_numpy()
        (line,) = ax.plot(
            x, group["iqm"], marker="o", label=literal(f"{method} (n={group['n_seeds'].max()})"), **_style(method)
        )
        ax.fill_between(x, group["iqm_low"], group["iqm_high"], color=line.get_color(), alpha=0.2, linewidth=0)
    ax.set_xticks(range(len(s.split_names)), s.split_names)
    ax.set_xlabel("shift level (split; train, then farther from the train tasks)")
    ax.set_ylabel("IQM score per meta-episode (eq. 14)")
    ax.set_title(f"{suite}: score under task-distribution shift")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8, loc="upper left", bbox_to_anchor=(1.01, 1.0))
    return _save(fig, stem)


def _curve_band(curves: np.ndarray, reps: int, seed: int, *names: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds of ``(n_seeds, iterations)`` curves and its bootstrap interval ``(2, iterations)``."""
    return interval(curves, lambda c: c.mean(axis=0), reps, seed, *names)


def adaptation_curves(
    records: Iterable[Mapping[str, Any]], suite: str, stem: str | os.PathLike, reps: int = 1000, seed: int = 0
) -> list[pathlib.Path]:
    """Test-time adaptation curves of one suite: a panel per split, a line per method that adapted.

    Each line is the mean over seeds of the records' ``adaptation.curve`` (mean score of each iteration's
    meta-episodes on tasks of the split), its band the 95% bootstrap interval over seeds.
    """
    groups = {k: g for k, g in grouped(records).items() if k[0] == suite and g[0]["adaptation"] is not None}
    if not groups:
        raise ValueError(f"no record of suite {suite!r} has an adaptation curve")
    s = shiftbench.suite(suite)
    splits = [sp for sp in s.split_names if any(k[1] == sp for k in groups)]
    cols = min(3, len(splits))
    rows = -(-len(splits) // cols)
    fig = Figure(figsize=(4.2 * cols, 3.2 * rows))
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    for ax, split in zip(axes.flat, splits, strict=False):
        for (_, sp, method), group in groups.items():
            if sp != split:
                continue
            lengths = {len(r["adaptation"]["curve"]) for r in group}
            if len(lengths) != 1:
                raise ValueError(f"({suite}, {split}, {method}): seeds adapted for different numbers of iterations")
            curves = np.array([r["adaptation"]["curve"] for r in group])
            mean, band = _curve_band(curves, reps, seed, suite, split, method)
            x = np.arange(1, curves.shape[1] + 1)
            (line,) = ax.plot(x, mean, marker=".", label=literal(f"{method} (n={len(group)})"))
            ax.fill_between(x, band[0], band[1], color=line.get_color(), alpha=0.2, linewidth=0)
        per = group[0]["adaptation"]["meta_episodes_per_iteration"]
        ax.set_title(split)
        ax.set_xlabel(f"adaptation iteration ({per} meta-episodes each)")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    for ax in axes[:, 0]:
        ax.set_ylabel("mean score per meta-episode")
    for ax in list(axes.flat)[len(splits) :]:
        ax.set_visible(False)
    fig.suptitle(f"{suite}: test-time adaptation")
    fig.tight_layout()
    return _save(fig, stem)


def chosen_epsilon(records: Iterable[Mapping[str, Any]], suite: str, stem: str | os.PathLike) -> list[pathlib.Path]:
    """The epsilon of the member each selector chose, per shift level: a dot per seed, the median joined."""
    chosen = [
        (r["split"], r["method"], r["seed"], r["selection"]["epsilons"][r["selection"]["chosen"]])
        for r in records
        if r["suite"] == suite and r.get("selection") is not None
    ]
    if not chosen:
        raise ValueError(f"no record of suite {suite!r} has a selection")
    s = shiftbench.suite(suite)
    frame = pd.DataFrame(chosen, columns=["split", "method", "seed", "epsilon"])
    frame["x"] = frame["split"].map(s.split_names.index)
    fig = Figure(figsize=(6.4, 4.0))
    ax = fig.subplots()
    methods = sorted(frame["method"].unique())
    for i, (method, group) in enumerate(frame.groupby("method")):
        offset = (i - (len(methods) - 1) / 2) * 0.08
        (line,) = ax.plot(
            *zip(*sorted(group.groupby("x")["epsilon"].median().items()), strict=True), label=literal(method)
        )
        ax.scatter(group["x"] + offset, group["epsilon"], color=line.get_color(), s=18, alpha=0.7)
    ax.set_xticks(range(len(s.split_names)), s.split_names)
    ax.set_xlabel("shift level (split)")
    ax.set_ylabel("epsilon of the chosen member (KL budget)")
    ax.set_title(f"{suite}: robustness chosen at test time (dots: seeds, line: median)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    return _save(fig, stem)


def _rings(ax: Axes, suite: shiftbench.Suite, split: str) -> None:
    theta = np.linspace(0, 2 * np.pi, 200)
    for name, color in (("train", "white"), (split, "cyan"))[: 1 if split == "train" else 2]:
        law = suite.split(name).magnitude
        if isinstance(law, Uniform):
            for r in {law.lo, law.hi} - {0.0}:
                ax.plot(r * np.cos(theta), r * np.sin(theta), color=color, linewidth=0.8, linestyle=":")


def visitation(
    agents: Mapping[str, Any],
    suite: str,
    split: str,
    stem: str | os.PathLike,
    bins: int = 60,
    extent: float | None = None,
) -> list[pathlib.Path]:
    """x-y visitation heat maps of ``agents`` (label -> :class:`baselines.agent.Agent`) on a split's held-out tasks.

    Each panel is the log-scaled count of the agent's positions over every step of one meta-episode per held-out
    task; dotted circles bound the train tasks (white) and the split's tasks (cyan), in task units.

    Args:
        extent: half-width of the drawn square; default: the split's farthest held-out task plus 20%.
    """
    from baselines.agent import run_heldout

    s = shiftbench.suite(suite)
    if s.family.name not in NAV_FAMILIES:
        raise ValueError(
            f"visitation maps are drawn for the navigation suites ({', '.join(NAV_FAMILIES)}), got {suite}"
        )
    if not agents:
        raise ValueError("agents must name at least one agent")
    tasks = s.heldout_tasks(split)
    half = extent or 1.2 * float(np.linalg.norm(tasks, axis=1).max())
    cols = min(5, len(agents))
    rows = -(-len(agents) // cols)
    fig = Figure(figsize=(3.4 * cols, 3.4 * rows))
    axes = fig.subplots(rows, cols, squeeze=False)
    for ax, (label, agent) in zip(axes.flat, agents.items(), strict=False):
        xy = run_heldout(agent, suite, split, trace=True).observations[..., :2].reshape(-1, 2)
        counts, _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=bins, range=[[-half, half], [-half, half]])
        ax.imshow(np.log1p(counts.T), origin="lower", extent=(-half, half, -half, half), cmap="magma")
        ax.scatter(tasks[:, 0], tasks[:, 1], s=4, color="lime", marker="x", linewidths=0.6)
        _rings(ax, s, split)
        ax.set_title(literal(str(label)), fontsize=9)
        ax.set_xlabel("x (task units)")
        ax.set_ylabel("y (task units)")
    for ax in list(axes.flat)[len(agents) :]:
        ax.set_visible(False)
    bounds = "train (white)" + ("" if split == "train" else f" and {split} (cyan)")
    fig.suptitle(f"{suite} {split}: where each agent goes, unadapted (log visits; x: targets; dotted: {bounds} bounds)")
    fig.tight_layout()
    return _save(fig, stem)
