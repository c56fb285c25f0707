"""The leaderboard page: a self-contained static site built from a results store.

``build(RESULTS_DIR, SITE_DIR)`` (``shiftbench leaderboard build``) reads and validates every record, aggregates
them (:mod:`leaderboard.aggregate`), and writes::

    SITE_DIR/index.html          rliable's summary plots, sortable tables per suite (and across suites), figures,
                                 a provenance line per row
    SITE_DIR/tables/*.md, *.csv  the same tables as Markdown and CSV (leaderboard.tables)
    SITE_DIR/aggregates.csv      every aggregate as numbers (one row per suite, split, method)
    SITE_DIR/normalized.csv      oracle-normalised IQM and mean per suite and overall (one row per scope, method)
    SITE_DIR/improvement.csv     P(improvement over the baseline) per suite and overall, pooled over the splits
    SITE_DIR/figures/*.png, *.svg
    SITE_DIR/.shiftbench-site    what built it (JSON)

The page has no external resource (inline CSS and script, figures beside it) and escapes every string that
comes from a record. It fits windows from 390 px wide up (tables scroll sideways inside their own box), and each
method's swatch has its colour in the figures (:mod:`leaderboard.styles`). The site is built in a temporary
directory and moved into place at the end, so a failed build leaves nothing half-written; an existing
``SITE_DIR`` is replaced only if an earlier build made it.
"""

from __future__ import annotations

import datetime as dt
import json
import os
import pathlib
import shutil
import tempfile
from collections.abc import Iterable, Mapping, Sequence
from typing import Any

import shiftbench
from baselines.progress import Progress
from leaderboard import figures, styles, tables
from leaderboard.aggregate import (
    BASELINE,
    OVERALL,
    aggregate,
    aggregate_improvement,
    aggregate_normalized,
    aggregate_overall,
)
from leaderboard.html import board, escape, figure, improvement, page
from leaderboard.records import RecordError
from leaderboard.store import check_fingerprints, read_store, record_key
from shiftbench.io import writable_dir

__all__ = ["MARKER", "SiteError", "build", "publish"]

MARKER = ".shiftbench-site"


class SiteError(ValueError):
    """A site that cannot be built as asked; the message says why."""


# Click a header to sort its table by that column (numbers by data-value, empty cells last); click again to flip.
# The references (rows of class "reference") stay last, in their order, whatever the sort.


def _provenance(records: list[Mapping[str, Any]]) -> dict[tuple[str, str], str]:
    """Per (suite, method): code versions, budgets, seeds and the dates the records were made."""
    by: dict[tuple[str, str], list[Mapping[str, Any]]] = {}
    for r in records:
        by.setdefault((r["suite"], r["method"]), []).append(r)
    out = {}
    for key, group in by.items():
        dates = sorted({r["created"][:10] for r in group})
        out[key] = (
            f"code {', '.join(sorted({r['code_version'] for r in group}))}; "
            f"budget {', '.join(sorted({r['budget'] for r in group}))}; "
            f"seeds {', '.join(map(str, sorted({r['seed'] for r in group})))}; "
            f"{dates[0] if len(dates) == 1 else dates[0] + ' to ' + dates[-1]}"
        )
    return out


def _saved(fig: Any, root: pathlib.Path, stem: str, caption: str) -> tuple[pathlib.Path, str]:
    """Save ``fig`` as ``root/figures/<stem>.png`` (and SVG); ``(png, caption)`` for :func:`_figure`."""
    return figures.save(fig, root / "figures" / stem)[0], caption


def _write(path: pathlib.Path, text: str) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding="utf-8")


def _render(
    records: list[Mapping[str, Any]],
    root: pathlib.Path,
    reps: int,
    seed: int,
    baseline: str | None,
    title: str,
    source: str,
    extra_figures: Iterable[tuple[str | os.PathLike, str]],
    refused: Sequence[str],
    progress: bool = False,
) -> dict[str, Any]:
    """Write the page's numbers (CSV), tables, figures and ``index.html`` into ``root``; returns the build's info."""
    methods = {r["method"] for r in records}
    if baseline is None:
        baseline = BASELINE
    elif baseline not in methods:
        raise SiteError(f"baseline {baseline!r} has no records; the methods are: {', '.join(sorted(methods))}")
    n_suites = len({r["suite"] for r in records})
    bar = Progress(2 + n_suites, "leaderboard build", "step", enabled=progress, every_s=0)
    frame = aggregate(records, reps=reps, seed=seed, baseline=baseline)
    overall = aggregate_overall(records, reps=reps, seed=seed)
    summary = aggregate_normalized(records, reps=reps, seed=seed)
    gains = aggregate_improvement(records, reps=reps, seed=seed, baseline=baseline)
    frame.map(tables.csv_cell).to_csv(root / "aggregates.csv", index=False, lineterminator="\n")
    summary.map(tables.csv_cell).to_csv(root / "normalized.csv", index=False, lineterminator="\n")
    gains.map(tables.csv_cell).to_csv(root / "improvement.csv", index=False, lineterminator="\n")
    bar.update(1, done="intervals")
    palette = styles.palette(methods)
    scope = {name: rows for name, rows in summary.groupby("scope")}
    scope_of = lambda name: scope.get(name, summary.iloc[:0])  # noqa: E731 (the normalised rows of a scope)
    prov = _provenance(records)
    sections = [
        _summary_section(records, summary, gains, baseline, palette, root, reps, seed),
        _overall_section(overall, scope_of(OVERALL), palette, root),
    ]
    bar.update(1, done="summary figures")
    for suite, rows in frame.groupby("suite"):
        suite_prov = {m: p for (s, m), p in prov.items() if s == suite}
        suite_records = [r for r in records if r["suite"] == suite]
        sections.append(
            _suite_section(suite, rows, suite_records, scope_of(suite), suite_prov, baseline, palette, root, reps, seed)
        )
        bar.update(1, done=suite)
    sections.append(_extra_section(extra_figures, root))
    built = dt.datetime.now(dt.timezone.utc).isoformat(timespec="seconds")
    info = {
        "built": built,
        "shiftbench": shiftbench.__version__,
        "records": len(records),
        "refused": list(refused),
        "reps": reps,
        "seed": seed,
        "baseline": baseline,
        "source": source,
    }
    _write(root / "index.html", page(title, info, "".join(sections)))
    _write(root / MARKER, json.dumps(info, indent=1) + "\n")
    bar.close()
    return info


def _summary_section(records, summary, gains, baseline, palette, root, reps, seed) -> str:
    """rliable's interval estimates, performance profiles and probability of improvement ('' without data)."""
    summary_figures = []
    if not summary.empty:
        caption = "oracle-normalised IQM per suite and overall, 95% run-bootstrap intervals (rliable)"
        summary_figures.append(_saved(figures.interval_estimates(summary, palette), root, "normalized-iqm", caption))
        fig = figures.performance_profiles(records, reps, seed, palette)
        caption = "performance profiles: fraction of runs x held-out tasks above an oracle-normalised score (rliable)"
        summary_figures.append(_saved(fig, root, "performance-profiles", caption))
    if not gains.empty:
        caption = f"probability of improvement over {baseline}, pooled over the splits (rliable)"
        summary_figures.append(_saved(figures.improvement(gains, baseline, palette), root, "improvement", caption))
    if not summary_figures:
        return ""
    return (
        '<section id="summary"><h2>Summary</h2><p class="note">rliable\'s plots on these records; every '
        "interval is a 95% percentile bootstrap that resamples whole runs (seeds). Normalised: a score divided "
        "by the oracle's mean on the same suite and split, pooled over the splits with an oracle record; a "
        "method enters a panel when it has every one of them. Numbers: "
        '<a href="normalized.csv">normalized.csv</a>, <a href="improvement.csv">improvement.csv</a>.</p>'
        + "".join(figure(p, root, c) for p, c in summary_figures)
        + "</section>"
    )


def _overall_section(overall, across, palette, root) -> str:
    """The overall table, suites side by side ('' when no method has every suite)."""
    if overall.empty:
        return ""
    title, pooled = "Overall (oracle-normalised)", "every suite's splits"
    _write(root / "tables" / "overall.md", tables.table_markdown(overall, title, 2, across, pooled))
    _write(root / "tables" / "overall.csv", tables.table_csv(overall, 2, across))
    suites_of = {m: "suites " + s.replace(",", ", ") for m, s in overall.groupby("method")["suites"].first().items()}
    return (
        '<section id="overall"><h2>Overall</h2><p class="note">Per shift level: scores divided by the '
        "oracle's mean on the same suite and split (1 = the ceiling), suites side by side; only methods scored "
        f"on every suite with an oracle record. {escape(tables.notes(pooled if not across.empty else None))} "
        'Click a header to sort. Tables: <a href="tables/overall.md">Markdown</a>, '
        '<a href="tables/overall.csv">CSV</a>.</p>'
        + board(overall, "table-overall", 2, suites_of, across, palette)
        + "</section>"
    )


def _suite_section(suite, rows, records, mine, prov, baseline, palette, root, reps, seed) -> str:
    """One suite's table, probability of improvement and figures (score vs shift, adaptation, epsilon chosen)."""
    _write(
        root / "tables" / f"{suite}.md",
        tables.table_markdown(rows, tables.suite_title(suite), 1, mine, "the suite's splits"),
    )
    _write(root / "tables" / f"{suite}.csv", tables.table_csv(rows, 1, mine))
    headline, variants = styles.split_methods(rows["method"])
    shift = "under task-distribution shift"
    fig = figures.score_vs_shift(rows, suite, headline, f"{suite}: the main comparison {shift}", palette)
    figs = [_saved(fig, root, f"{suite}-score", "IQM score vs shift")]
    if variants:
        fig = figures.score_vs_shift(rows, suite, variants, f"{suite}: variants and ablations {shift}", palette)
        figs.append(_saved(fig, root, f"{suite}-variants", "IQM score vs shift, variants and ablations"))
    if any(r["adaptation"] is not None for r in records):
        fig = figures.adaptation_curves(records, suite, reps, seed, palette)
        figs.append(_saved(fig, root, f"{suite}-adaptation", "adaptation"))
    if any(r["selection"] is not None for r in records):
        fig = figures.chosen_epsilon(records, suite, palette)
        figs.append(_saved(fig, root, f"{suite}-epsilon", "epsilon chosen per shift level"))
    f = shiftbench.suite(suite).family
    note = tables.notes("the suite's splits" if not mine.empty else None)
    gains = (
        f"<h3>Probability of improvement over {escape(baseline)}</h3>" + improvement(rows, f"improve-{suite}", palette)
        if rows["p_improve"].notna().any()
        else ""
    )
    return (
        f'<section id="suite-{escape(suite)}"><h2>{escape(suite)}</h2>'
        f'<p class="note">{escape(f.name)}: k = {f.k} inner episodes of H = {f.horizon} steps per meta-episode; '
        f"scores: eq. 14 per meta-episode. {escape(note)} References in italics. Click a header to sort. "
        f'Tables: <a href="tables/{escape(suite)}.md">Markdown</a>, <a href="tables/{escape(suite)}.csv">CSV</a>.</p>'
        + board(rows, f"table-{suite}", 1, prov, mine, palette)
        + gains
        + "".join(figure(p, root, f"{suite}: {c}") for p, c in figs)
        + "</section>"
    )


def _extra_section(extra_figures, root) -> str:
    """The caller's further figures, copied into the site (with an SVG beside a PNG); '' when none."""
    extras = []
    for i, (path, caption) in enumerate(extra_figures):
        path = pathlib.Path(path)
        if not path.is_file():
            raise SiteError(f"extra figure {path} does not exist")
        target = root / "figures" / f"extra-{i}-{path.name}"
        shutil.copyfile(path, target)
        if path.with_suffix(".svg").is_file() and path.suffix != ".svg":
            shutil.copyfile(path.with_suffix(".svg"), target.with_suffix(".svg"))
        extras.append(figure(target, root, caption))
    return '<section id="more"><h2>More figures</h2>' + "".join(extras) + "</section>" if extras else ""


def _remove_stale_builds(out: pathlib.Path) -> None:
    """Remove ``.OUT.build-PID-*`` and ``.OUT.old-PID`` directories whose build process no longer runs."""
    for path in out.parent.glob(f".{out.name}.*"):
        kind, _, rest = path.name[len(out.name) + 2 :].partition("-")
        pid = rest.split("-")[0]
        if kind in ("build", "old") and pid.isdigit() and path.is_dir() and not _running(int(pid)):
            shutil.rmtree(path, ignore_errors=True)


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def publish(
    records: list[Mapping[str, Any]],
    out_dir: str | os.PathLike,
    reps: int = 2000,
    seed: int = 0,
    baseline: str | None = None,
    title: str = "ShiftBench leaderboard",
    source: str = "a results store",
    extra_figures: Iterable[tuple[str | os.PathLike, str]] = (),
    refused: Sequence[str] = (),
    progress: bool = False,
) -> pathlib.Path:
    """Write the site of ``records`` (validated records) to ``out_dir``, atomically; returns ``index.html``.

    Args:
        baseline: the method P(improvement) compares with; ``None``: RL2 (``rl2-sac``) where it has records.
            A baseline named but absent from the records is refused.
        extra_figures: ``(png_path, caption)`` pairs copied into the page (e.g. visitation maps); an SVG beside
            a PNG is copied too.
        refused: lines naming record files that were left out (listed on the page).
        progress: show each step (intervals, summary figures, each suite) as it is done.

    Temporary directories of earlier builds of ``out_dir`` that were killed before they finished are removed.

    Raises:
        SiteError: no records, or ``out_dir`` exists and was not made by an earlier build.
    """
    if not records:
        raise SiteError("no records to publish")
    try:
        check_fingerprints(records)
    except RecordError as e:
        raise SiteError(str(e)) from None
    out = pathlib.Path(out_dir)
    if out.exists() and not (out / MARKER).is_file():
        raise SiteError(f"{out} exists and is not a site built by shiftbench (no {MARKER}): choose another --out")
    try:
        writable_dir(out.parent, "the site's parent directory")
    except ValueError as e:
        raise SiteError(str(e)) from None
    _remove_stale_builds(out)
    tmp = pathlib.Path(tempfile.mkdtemp(dir=out.parent, prefix=f".{out.name}.build-{os.getpid()}-"))
    try:
        _render(list(records), tmp, reps, seed, baseline, title, source, extra_figures, refused, progress)
        tmp.chmod(0o755)
        if out.exists():
            old = out.with_name(f".{out.name}.old-{os.getpid()}")
            out.rename(old)
            tmp.rename(out)
            shutil.rmtree(old)
        else:
            tmp.rename(out)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp)
    return out / "index.html"


def build(
    results_dir: str | os.PathLike | Sequence[str | os.PathLike],
    out_dir: str | os.PathLike,
    reps: int = 2000,
    seed: int = 0,
    baseline: str | None = None,
    title: str = "ShiftBench leaderboard",
    extra_figures: Iterable[tuple[str | os.PathLike, str]] = (),
    refused: list[str] | None = None,
    progress: bool = False,
) -> pathlib.Path:
    """The site of every valid record in ``results_dir`` (one results directory or several; see :func:`publish`).

    An invalid record file is left out and named, one line each, in ``refused`` (and on the page), so one bad file
    does not block the leaderboard; without ``refused`` it stops the build. A (suite, split, method, seed) found in
    two of the directories stops it.
    """
    dirs = [results_dir] if isinstance(results_dir, (str, os.PathLike)) else list(results_dir)
    records, where, left_out = [], {}, []
    for directory in map(pathlib.Path, dirs):
        try:
            found = read_store(directory, refused=None if refused is None else left_out)
        except RecordError as e:
            raise SiteError(f"cannot build from {directory}: {e}") from None
        for record in found:
            key = record_key(record)
            if key in where:
                raise SiteError(
                    f"({key[0]}, {key[1]}, {key[2]}, seed {key[3]}) has a record in both {where[key]} and {directory}"
                )
            where[key] = directory
        records += found
    if refused is not None:
        refused += left_out
    if not records:
        raise SiteError(f"{', '.join(map(str, dirs))} hold no valid records (*.json)")
    # each store by its name (a store called results/ by its folder's: windnav-oos/results)
    names = [pathlib.Path(d).absolute() for d in dirs]
    source = ", ".join(f"{d.parent.name}/{d.name}" if d.name == "results" else d.name for d in names)
    return publish(
        records,
        out_dir,
        reps,
        seed,
        baseline,
        title,
        source=source,
        extra_figures=extra_figures,
        refused=left_out,
        progress=progress,
    )
