"""The paper's figures and rliable's summary plots from a results store (matplotlib, each written as PNG and SVG).

- :func:`score_vs_shift`: IQM score per shift level with its 95% interval band, one line per method (Figs. 5,
  9, 10); a page draws it twice per suite, the main comparison with the references and the variants and
  ablations (:func:`leaderboard.styles.split_methods`).
- :func:`adaptation_curves`: the mean score of each test-time adaptation iteration, one panel per split, mean
  over seeds with a bootstrap band (Figs. 11-15).
- :func:`chosen_epsilon`: the epsilon of the member a selector settled on, per shift level and seed (Fig. 19).
- :func:`visitation`: x-y visitation heat maps of agents (the family members, Fig. 20) on the held-out tasks
  of a split, for the navigation suites, with a colour bar of visits per bin (log scale).
- rliable's plots (``rliable.plot_utils``) on our data, every interval resampling whole runs
  (:func:`leaderboard.aggregate.interval`): :func:`interval_estimates` of the oracle-normalised IQM per suite and
  overall, :func:`performance_profiles` (fraction of runs x held-out tasks above a normalised score tau), and
  :func:`improvement` (probability of improvement over RL2).

Every method has one style (:mod:`leaderboard.styles`) in every figure; a ``palette`` argument takes the styles
of all methods of a page so that users' agents keep theirs too. Legends sit outside the axes, score axes start at
0. Each function returns the :class:`~matplotlib.figure.Figure` (the artists of a method carry its name as
``gid``) and :func:`save` writes it as ``<stem>.png`` and ``<stem>.svg``, each atomically; :func:`visitation`,
which runs agents, writes its own. Figures use matplotlib's object API; only rliable's ``plot_interval_estimates``
makes its figure with pyplot, and it is closed (left to pyplot no longer) at once.
"""

from __future__ import annotations

import os
import pathlib
from collections.abc import Iterable, Mapping
from typing import Any

import matplotlib
import numpy as np
import pandas as pd
from matplotlib.axes import Axes
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

import shiftbench
from leaderboard import styles
from leaderboard.aggregate import BASELINE, OVERALL, grouped, interval, normalized_runs, performance_profile
from leaderboard.styles import band_alpha, figure_legend, label, legend_figure, literal, order, resolve
from leaderboard.tables import REFERENCES
from shiftbench.distributions import Uniform
from shiftbench.io import atomic_write

__all__ = [
    "FORMATS",
    "adaptation_curves",
    "chosen_epsilon",
    "improvement",
    "interval_estimates",
    "performance_profiles",
    "save",
    "score_vs_shift",
    "visitation",
]

FORMATS = ("png", "svg")
#: Families whose observation starts with the agent's x-y position (the navigation suites).
NAV_FAMILIES = ("PointNav", "WindNav", "WheeledNav", "AntNav", "DenseAntNav")
#: Thresholds of a performance profile (oracle-normalised score).
PROFILE_POINTS = 101
#: Height (inches) of a method's row in the bar plots.
ROW_HEIGHT = 0.42


def save(fig: Figure, stem: str | os.PathLike) -> list[pathlib.Path]:
    """Write ``fig`` to ``<stem>.png`` and ``<stem>.svg`` (each atomically); returns the two paths.

    The same figure gives the same bytes: the SVG carries no date, and its element ids are salted by the file's
    name instead of at random, so a rebuilt site differs from the last only where a figure did."""
    stem = pathlib.Path(stem)
    stem.parent.mkdir(parents=True, exist_ok=True)
    paths = []
    for fmt in FORMATS:
        path = stem.with_name(f"{stem.name}.{fmt}")
        metadata = {"Date": None} if fmt == "svg" else None
        with matplotlib.rc_context({"svg.hashsalt": path.name}):
            paths.append(
                atomic_write(
                    path,
                    lambda f, fmt=fmt, m=metadata: fig.savefig(f, format=fmt, dpi=120, bbox_inches="tight", metadata=m),
                )
            )
    return paths


def _floor_at_zero(ax: Axes, values: Iterable[float]) -> None:
    """Start the y-axis at 0 (or at the lowest value drawn, when below), with 5% headroom over the highest."""
    finite = [float(v) for v in values if np.isfinite(v)]
    low, high = min([0.0, *finite]), max([0.0, *finite])
    ax.set_ylim(low, high + 0.05 * (high - low) if high > low else low + 1.0)


def score_vs_shift(
    frame: pd.DataFrame,
    suite: str,
    methods: Iterable[str] | None = None,
    title: str | None = None,
    palette: Mapping[str, styles.Style] | None = None,
) -> Figure:
    """IQM score vs shift level for one suite, a band per method (its 95% bootstrap interval over seeds).

    Args:
        frame: :func:`leaderboard.aggregate.aggregate` rows (other suites' rows are ignored).
        suite: the suite to draw.
        methods: the methods to draw (default: all of the suite's).
        title: default ``"<suite>: score under task-distribution shift"``.
        palette: styles of (at least) the drawn methods; default :func:`leaderboard.styles.palette` of them.
    """
    suite = shiftbench.suite(suite).versioned_name
    rows = frame[frame["suite"] == suite]
    if methods is not None:
        rows = rows[rows["method"].isin(list(methods))]
    if rows.empty:
        raise ValueError(f"no aggregated rows for suite {suite!r}")
    palette = resolve(rows["method"], palette)
    s = shiftbench.suite(suite)
    methods = order(rows["method"])
    labels = {m: label(f"{m} (n={_seed_counts(rows.loc[rows['method'] == m, 'n_seeds'])})") for m in methods}
    fig = legend_figure((6.4, 4.0), labels.values())
    ax = fig.subplots()
    alpha = band_alpha(len(methods))
    for method in methods:
        group = rows[rows["method"] == method].sort_values("split_index")
        x = group["split_index"].to_numpy()
        style = palette[method]
        ax.plot(x, group["iqm"], label=labels[method], gid=method, markersize=5, **style.line())
        ax.fill_between(x, group["iqm_low"], group["iqm_high"], color=style.color, alpha=alpha, linewidth=0)
    _floor_at_zero(ax, rows[["iqm", "iqm_low", "iqm_high"]].to_numpy().ravel())
    ax.set_xticks(range(len(s.split_names)), s.split_names)
    ax.set_xlabel("shift level (split; train, then farther from the train tasks)")
    ax.set_ylabel("IQM score per meta-episode (eq. 14)")
    ax.set_title(title or f"{suite}: score under task-distribution shift", fontsize="medium")
    ax.grid(alpha=0.3)
    figure_legend(fig)
    return fig


def _seed_counts(counts: Iterable[int]) -> str:
    """``"2"``, or ``"1-3"`` when the cells of one line stand on different numbers of seeds."""
    counts = sorted(set(int(n) for n in counts))
    return str(counts[0]) if len(counts) == 1 else f"{counts[0]}-{counts[-1]}"


def _curve_band(curves: np.ndarray, reps: int, seed: int, *names: str) -> tuple[np.ndarray, np.ndarray]:
    """Mean over seeds of ``(n_seeds, iterations)`` curves and its bootstrap interval ``(2, iterations)``."""
    return interval(curves, lambda c: c.mean(axis=0), reps, seed, *names)


def adaptation_curves(
    records: Iterable[Mapping[str, Any]],
    suite: str,
    reps: int = 1000,
    seed: int = 0,
    palette: Mapping[str, styles.Style] | None = None,
) -> Figure:
    """Test-time adaptation curves of one suite: a panel per split, a line per method that adapted.

    Each line is the mean over seeds of the records' ``adaptation.curve`` (mean score of each iteration's
    meta-episodes on tasks of the split), its band the 95% bootstrap interval over seeds. One legend for the
    figure, right of the panels.
    """
    suite = shiftbench.suite(suite).versioned_name
    groups = {k: g for k, g in grouped(records).items() if k[0] == suite and g[0]["adaptation"] is not None}
    if not groups:
        raise ValueError(f"no record of suite {suite!r} has an adaptation curve")
    palette = resolve({m for _, _, m in groups}, palette)
    seeds: dict[str, list[int]] = {}
    for (_, _, method), group in groups.items():
        seeds.setdefault(method, []).append(len(group))
    s = shiftbench.suite(suite)
    splits = [sp for sp in s.split_names if any(k[1] == sp for k in groups)]
    cols = min(3, len(splits))
    rows = -(-len(splits) // cols)
    labels = {m: label(f"{m} (n={_seed_counts(n)})") for m, n in seeds.items()}
    fig = legend_figure((4.0 * cols, 3.0 * rows), labels.values())
    axes = fig.subplots(rows, cols, squeeze=False, sharey=True)
    alpha = band_alpha(len(labels))
    drawn = []
    for ax, split in zip(axes.flat, splits, strict=False):
        for method in order(m for (_, sp, m) in groups if sp == split):
            group = groups[(suite, split, method)]
            lengths = {len(r["adaptation"]["curve"]) for r in group}
            if len(lengths) != 1:
                raise ValueError(f"({suite}, {split}, {method}): seeds adapted for different numbers of iterations")
            curves = np.array([r["adaptation"]["curve"] for r in group])
            mean, band = _curve_band(curves, reps, seed, suite, split, method)
            x = np.arange(1, curves.shape[1] + 1)
            style = palette[method]
            ax.plot(x, mean, label=labels[method], gid=method, markersize=4, **style.line())
            ax.fill_between(x, band[0], band[1], color=style.color, alpha=alpha, linewidth=0)
            drawn += [*mean, *band.ravel()]
            per = group[0]["adaptation"]["meta_episodes_per_iteration"]
        ax.set_title(split)
        ax.set_xlabel(f"adaptation iteration ({per} meta-episodes each)")
        ax.xaxis.get_major_locator().set_params(integer=True)
        ax.grid(alpha=0.3)
    _floor_at_zero(axes.flat[0], drawn)
    for ax in axes[:, 0]:
        ax.set_ylabel("mean score per meta-episode")
    for ax in list(axes.flat)[len(splits) :]:
        ax.set_visible(False)
    fig.suptitle(f"{suite}: test-time adaptation")
    figure_legend(fig)
    return fig


def chosen_epsilon(
    records: Iterable[Mapping[str, Any]], suite: str, palette: Mapping[str, styles.Style] | None = None
) -> Figure:
    """The epsilon of the member each selector chose, per shift level: a dot per seed, the median joined."""
    suite = shiftbench.suite(suite).versioned_name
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
    palette = resolve(frame["method"], palette)
    methods = order(frame["method"].unique())
    labels = {m: label(m) for m in methods}
    fig = legend_figure((6.4, 4.0), labels.values())
    ax = fig.subplots()
    for i, method in enumerate(methods):
        group = frame[frame["method"] == method]
        offset = (i - (len(methods) - 1) / 2) * 0.08
        style = palette[method]
        x, median = zip(*sorted(group.groupby("x")["epsilon"].median().items()), strict=True)
        ax.plot(x, median, label=labels[method], gid=method, markersize=0, **style.line())
        ax.scatter(group["x"] + offset, group["epsilon"], color=style.color, marker=style.marker, s=18, alpha=0.7)
    top = max(1e-3, float(frame["epsilon"].max()))
    ax.set_ylim(-0.04 * top, 1.05 * top)  # from 0, the dots at 0 and at the top drawn whole
    ax.set_xticks(range(len(s.split_names)), s.split_names)
    ax.set_xlabel("shift level (split)")
    ax.set_ylabel("epsilon of the chosen member (KL budget)")
    ax.set_title(f"{suite}: robustness chosen at test time (dots: seeds, line: median)", fontsize="medium")
    ax.grid(alpha=0.3)
    figure_legend(fig)
    return fig


def _scopes(keys: Iterable[str]) -> list[str]:
    """Suites by name, then the overall scope."""
    keys = set(keys)
    return sorted(keys - {OVERALL}) + ([OVERALL] if OVERALL in keys else [])


def interval_estimates(summary: pd.DataFrame, palette: Mapping[str, styles.Style] | None = None) -> Figure:
    """rliable's interval-estimate plot of the oracle-normalised IQM: a panel per suite and one overall, a bar
    per method (its 95% run-bootstrap interval; a method with one seed has only its point, a black tick).

    Args:
        summary: :func:`leaderboard.aggregate.aggregate_normalized` rows (scope, method, iqm, iqm_low, iqm_high).

    Methods run bottom to top by their overall IQM (the best on top; a method without one by its mean over the
    suites), the references at the bottom.
    """
    import matplotlib.pyplot as plt
    from rliable import plot_utils

    if summary.empty:
        raise ValueError("no normalised scores to draw (no suite has an oracle record)")
    scopes = _scopes(summary["scope"])
    palette = resolve(summary["method"], palette)
    by = summary.set_index(["scope", "method"])
    overall = summary[summary["scope"] == OVERALL].set_index("method")["iqm"]
    mean = summary.groupby("method")["iqm"].mean()
    methods = sorted(
        summary["method"].unique(),
        key=lambda m: (m not in REFERENCES, m in overall.index, overall.get(m, mean[m]), m),
    )
    labels = {m: label(m) for m in methods}
    points, intervals = {}, {}
    for m in methods:
        rows = [by.loc[(sc, m)] if (sc, m) in by.index else None for sc in scopes]
        point = np.array([np.nan if r is None else r["iqm"] for r in rows])
        low = np.array([np.nan if r is None else r["iqm_low"] for r in rows])
        high = np.array([np.nan if r is None else r["iqm_high"] for r in rows])
        single = np.isnan(low)
        points[labels[m]] = point
        intervals[labels[m]] = np.stack([np.where(single, point, low), np.where(single, point, high)])
    fig, axes = plot_utils.plot_interval_estimates(
        points,
        intervals,
        metric_names=[literal(sc) for sc in scopes],
        algorithms=[labels[m] for m in methods],
        colors={labels[m]: palette[m].color for m in methods},
        xlabel="oracle-normalised IQM (1 = the oracle's mean), pooled over the splits",
        subfigure_width=3.2,
        row_height=ROW_HEIGHT,
    )
    plt.close(fig)
    axes = np.atleast_1d(axes)
    for ax in axes:
        for bar, method in zip(ax.patches, methods, strict=True):
            bar.set_gid(method)
        ax.set_ylim(-0.6, len(methods) - 0.4)  # the same rows in every panel, also where methods are missing
        ax.tick_params(labelsize="small")
        ax.title.set_fontsize("medium")
        ax.axvline(1.0, color=styles.KNOWN["oracle"].color, linestyle="--", linewidth=0.8)
    (xlabel,) = fig.texts
    xlabel.set_fontsize("medium")
    xlabel.set_y(axes[0].get_position().y0 - 0.5 / fig.get_figheight())  # half an inch below the axes
    return fig


def performance_profiles(
    records: Iterable[Mapping[str, Any]],
    reps: int = 1000,
    seed: int = 0,
    palette: Mapping[str, styles.Style] | None = None,
) -> Figure:
    """rliable's performance profiles: per suite and overall, the fraction of runs x held-out tasks whose
    oracle-normalised score exceeds tau, with its 95% run-bootstrap band (none with one seed).

    The matrices are :func:`leaderboard.aggregate.normalized_runs`'; tau runs from 0 to the larger of 1 and the
    99th percentile of every score drawn.
    """
    from rliable import plot_utils

    runs = normalized_runs(records)
    if not runs:
        raise ValueError("no normalised scores to draw (no suite has an oracle record)")
    palette = resolve({m for _, m in runs}, palette)
    pooled = np.concatenate([m.ravel() for m in runs.values()])
    top = max(1.0, float(np.ceil(10 * np.quantile(pooled, 0.99)) / 10))
    taus = np.linspace(0.0, top, PROFILE_POINTS)
    scopes = _scopes(sc for sc, _ in runs)
    labels = {m: label(m) for m in order(m for _, m in runs)}
    fig = legend_figure((3.6 * len(scopes), 3.4), labels.values())
    axes = np.atleast_1d(fig.subplots(1, len(scopes), sharey=True, squeeze=False)[0])
    for ax, scope in zip(axes, scopes, strict=True):
        methods = order(m for sc, m in runs if sc == scope)
        profiles, bands = {}, {}
        for m in methods:
            point, band = interval(
                runs[(scope, m)], lambda x: performance_profile(x, taus), reps, seed, "profile", scope, m
            )
            profiles[labels[m]], bands[labels[m]] = point, band
        plot_utils.plot_performance_profiles(
            profiles,
            taus,
            performance_profile_cis=bands,
            ax=ax,
            colors={labels[m]: palette[m].color for m in methods},
            linestyles={labels[m]: palette[m].linestyle for m in methods},
            alpha=band_alpha(len(methods)),
            xlabel=r"oracle-normalised score $\tau$",
            ylabel=r"fraction of runs x tasks $> \tau$" if ax is axes[0] else "",
            labelsize="medium",
            ticklabelsize="small",
        )
        for line, m in zip(ax.get_lines(), methods, strict=True):
            line.set_gid(m)
        ax.set_title(literal(scope), fontsize="medium")
    figure_legend(fig)
    return fig


#: Joins a pair's names for rliable; no printable method name holds it.
_PAIR = "\x1f"


def improvement(
    frame: pd.DataFrame, baseline: str = BASELINE, palette: Mapping[str, styles.Style] | None = None
) -> Figure:
    """rliable's probability-of-improvement plot: P(method > ``baseline``) per suite and overall, a bar per
    method (its 95% run-bootstrap interval; a method with one seed, or a baseline with one, has only its point).

    Args:
        frame: :func:`leaderboard.aggregate.aggregate_improvement` rows (scope, method, p_improve, p_improve_low,
            p_improve_high).
    """
    from rliable import plot_utils

    if frame.empty:
        raise ValueError(f"no probability of improvement over {baseline!r} to draw")
    scopes = _scopes(frame["scope"])
    palette = resolve(frame["method"], palette)
    heights = [frame["scope"].eq(sc).sum() for sc in scopes]
    fig = Figure(figsize=(7.0, 0.9 + ROW_HEIGHT * sum(heights) + 0.8 * len(scopes)), layout="constrained")
    axes = fig.subplots(len(scopes), 1, squeeze=False, height_ratios=heights)[:, 0]
    for ax, scope in zip(axes, scopes, strict=True):
        rows = frame[frame["scope"] == scope].set_index("method")
        methods = list(reversed(order(rows.index)))
        estimates, intervals = {}, {}
        for m in methods:
            r = rows.loc[m]
            key = label(m) + _PAIR + label(baseline)
            single = pd.isna(r["p_improve_low"])
            estimates[key] = r["p_improve"]
            intervals[key] = [r["p_improve"], r["p_improve"]] if single else [r["p_improve_low"], r["p_improve_high"]]
        plot_utils.plot_probability_of_improvement(
            estimates,
            intervals,
            pair_separator=_PAIR,
            ax=ax,
            colors=[palette[m].color for m in methods],
            xticks=[0.0, 0.25, 0.5, 0.75, 1.0],
            xlabel=f"P(X > {literal(baseline)})" if ax is axes[-1] else "",
            left_ylabel="X",
            right_ylabel="Y",
            labelsize="medium",
            ticklabelsize="small",
        )
        for bar, m in zip(ax.patches, methods, strict=True):
            bar.set_gid(m)
        ax.set_xlim(0.0, 1.0)
        ax.axvline(0.5, color="#555555", linestyle="--", linewidth=0.8)
        ax.set_title(f"{literal(scope)}: pooled over the splits", fontsize="medium")
    return fig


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

    Each panel counts the agent's positions over every step of one meta-episode per held-out task in a
    ``bins x bins`` grid; the colour is the count on a log scale shared by all panels (one colour bar; a bin never
    visited has the darkest colour). Dotted circles bound the train tasks (white) and the split's tasks (cyan), in
    task units.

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
    counts = {}
    for name, agent in agents.items():
        xy = run_heldout(agent, suite, split, trace=True).observations[..., :2].reshape(-1, 2)
        counts[name], _, _ = np.histogram2d(xy[:, 0], xy[:, 1], bins=bins, range=[[-half, half], [-half, half]])
    norm = LogNorm(vmin=1.0, vmax=max(1.0, *(float(c.max()) for c in counts.values())))
    cols = min(5, len(agents))
    rows = -(-len(agents) // cols)
    fig = Figure(figsize=(3.4 * cols + 1.0, 3.4 * rows + 0.4), layout="constrained")
    axes = fig.subplots(rows, cols, squeeze=False)
    cmap = _visits_colormap()
    for ax, (name, c) in zip(axes.flat, counts.items(), strict=False):
        image = ax.imshow(
            np.ma.masked_less(c.T, 1.0), origin="lower", extent=(-half, half, -half, half), cmap=cmap, norm=norm
        )
        ax.scatter(tasks[:, 0], tasks[:, 1], s=4, color="lime", marker="x", linewidths=0.6)
        _rings(ax, s, split)
        ax.set_title(literal(str(name)), fontsize=9)
        ax.set_xlabel("x (task units)")
        ax.set_ylabel("y (task units)")
    for ax in list(axes.flat)[len(agents) :]:
        ax.set_visible(False)
    fig.colorbar(image, ax=axes.ravel().tolist(), label="visits per bin (log scale)", shrink=0.9)
    bounds = "train (white)" + ("" if split == "train" else f" and {split} (cyan)")
    fig.suptitle(f"{suite} {split}: where each agent goes, unadapted (x: targets; dotted: {bounds} bounds)")
    return save(fig, stem)


def _visits_colormap():
    """``magma`` with never-visited bins (masked) in its darkest colour."""
    from matplotlib import colormaps

    magma = colormaps["magma"]
    return magma.with_extremes(bad=magma(0.0))
