"""Leaderboard tables: methods x shift levels, each cell ``IQM [low, high]``, a rank and an overall column.

Built from :func:`leaderboard.aggregate.aggregate` (one table per suite, raw eq. 14 scores) and
:func:`leaderboard.aggregate.aggregate_overall` (one table across suites, oracle-normalised); the ``overall``
column and the rank come from :func:`leaderboard.aggregate.aggregate_normalized` (the IQM of oracle-normalised
scores pooled over the splits). Per column the best IQM is marked together with every method whose interval
overlaps the best's: those the data cannot tell apart from it. Reference agents (the oracle is the ceiling and
the scripted searcher knows the train disc) anchor a table: listed last, never ranked or marked.
"""

from __future__ import annotations

from typing import NamedTuple

import pandas as pd

import shiftbench

__all__ = [
    "INTERVAL_NOTE",
    "OVERALL_COLUMN",
    "REFERENCES",
    "Table",
    "best_marks",
    "cells",
    "csv_cell",
    "estimate_text",
    "notes",
    "ranks",
    "suite_title",
    "table_csv",
    "table_markdown",
]

#: Reference agents (``shiftbench reference``): listed last, never ranked, never marked best.
REFERENCES = ("oracle", "scripted-searcher")

#: What a cell's interval is (the tables' and the page's footnote).
INTERVAL_NOTE = "95% bootstrap interval over seeds (whole runs resampled); none with a single seed"

#: The column of the one-number summary (:func:`leaderboard.aggregate.aggregate_normalized`).
OVERALL_COLUMN = "overall"

#: Decimals of the oracle-normalised numbers (1 = the oracle's mean).
NORMALIZED_DIGITS = 2


def estimate_text(value: float, low: float, high: float, digits: int = 1) -> str:
    """``"42.2 [41.5, 42.9]"``, or ``"42.2 (1 seed)"`` when the interval is NaN (a single seed)."""
    if pd.isna(low) or pd.isna(high):
        return f"{value:.{digits}f} (1 seed)"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def best_marks(rows: pd.DataFrame, digits: int) -> set[str]:
    """The methods marked best in one column: the highest IQM (ties at ``digits`` decimals all count) and every
    method whose interval overlaps a best one's interval (its point, when it has a single seed).

    A method with a single seed has no interval, so it is marked only where it is the best.

    Args:
        rows: competing methods (index) with iqm, iqm_low, iqm_high (NaN bounds with one seed).
    """
    if rows.empty:
        return set()
    point = rows["iqm"].round(digits)
    best = rows[point == point.max()]
    marked = set(best.index)
    spread = rows.dropna(subset=["iqm_low", "iqm_high"])  # the methods with an interval
    for b in best.itertuples():
        lo, hi = (b.iqm, b.iqm) if pd.isna(b.iqm_low) else (b.iqm_low, b.iqm_high)
        marked |= set(spread.index[(spread["iqm_low"] <= hi) & (spread["iqm_high"] >= lo)])
    return marked


def ranks(summary: pd.DataFrame, digits: int = NORMALIZED_DIGITS) -> pd.Series:
    """Rank of each competing method by its summary IQM: 1 for the highest, ties (at ``digits``) share the
    better rank.

    Args:
        summary: rows of :func:`~leaderboard.aggregate.aggregate_normalized` for one scope (method, iqm).

    Returns:
        method -> rank (int), for the methods of ``summary`` that are not references.
    """
    competing = summary[~summary["method"].isin(REFERENCES)]
    iqm = competing.set_index("method")["iqm"].round(digits)
    return iqm.rank(method="min", ascending=False).astype(int)


class Table(NamedTuple):
    """One leaderboard table's content.

    ``text`` and ``best`` are methods x ``columns`` (the splits in shift order, then :data:`OVERALL_COLUMN` when
    a summary was given): :func:`estimate_text` of each IQM (``""`` where a method has no record) and the marks;
    ``rank`` maps the ranked methods to their rank; ``seeds`` the runs per cell (``"2"``, or ``"1/2"`` when the
    splits differ). Rows: ranked methods by rank (then name), unranked ones by name, then the references.
    """

    text: pd.DataFrame
    best: pd.DataFrame
    columns: list[str]
    rank: dict[str, int]
    seeds: dict[str, str]


def _order(methods, rank: dict[str, int]) -> list[str]:
    methods = sorted(set(methods))
    competing = sorted((m for m in methods if m not in REFERENCES), key=lambda m: (rank.get(m, len(methods) + 1), m))
    return competing + [m for m in REFERENCES if m in methods]


def cells(frame: pd.DataFrame, digits: int = 1, summary: pd.DataFrame | None = None) -> Table:
    """The table of ``frame``'s rows, with a rank and an overall column when ``summary`` is given.

    Args:
        frame: rows of :func:`~leaderboard.aggregate.aggregate` for one suite, or of
            :func:`~leaderboard.aggregate.aggregate_overall`; needs split, split_index, method, n_seeds, iqm,
            iqm_low, iqm_high.
        digits: decimals of the split columns.
        summary: rows of :func:`~leaderboard.aggregate.aggregate_normalized` for the same scope (method, iqm,
            iqm_low, iqm_high); its column has :data:`NORMALIZED_DIGITS` decimals and ranks the methods.
    """
    splits = frame.sort_values("split_index")["split"].drop_duplicates().tolist()
    summary = None if summary is None or summary.empty else summary
    rank = {} if summary is None else ranks(summary).to_dict()
    methods = _order([*frame["method"], *([] if summary is None else summary["method"])], rank)
    columns = splits + ([] if summary is None else [OVERALL_COLUMN])
    text = pd.DataFrame("", index=methods, columns=columns)
    best = pd.DataFrame(False, index=methods, columns=columns)
    parts = [(frame, "split", digits)]
    if summary is not None:
        parts.append((summary.assign(column=OVERALL_COLUMN), "column", NORMALIZED_DIGITS))
    for rows, column, places in parts:
        for r in rows.itertuples():
            text.loc[r.method, getattr(r, column)] = estimate_text(r.iqm, r.iqm_low, r.iqm_high, places)
        competing = rows[~rows["method"].isin(REFERENCES)]
        for name, group in competing.groupby(column):
            for method in best_marks(group.set_index("method")[["iqm", "iqm_low", "iqm_high"]], places):
                best.loc[method, name] = True
    seeds = _seeds(frame)
    if summary is not None:
        for r in summary.itertuples():
            seeds.setdefault(r.method, str(r.n_seeds))
    return Table(text, best, columns, rank, seeds)


def notes(overall: str | None) -> str:
    """The footnote of a table: what its cells, its overall column and rank, and its bold mean.

    Args:
        overall: what the overall column pools (e.g. ``"the suite's splits"``), or ``None`` for a table without one.
    """
    text = f"Cells: IQM over seeds x held-out tasks [{INTERVAL_NOTE}]; seeds: runs per cell."
    if overall is not None:
        text += (
            f" {OVERALL_COLUMN}: IQM of the scores divided by the oracle's mean on each split (1 = the oracle), "
            f"pooled over {overall} that have an oracle record; rank: by {OVERALL_COLUMN} (a method missing one of "
            "those splits has none)."
        )
    return text + (
        " Bold: per column, the best IQM and every method whose interval overlaps the best's; a method with a "
        "single seed has no interval and is bold only where it is the best. References (oracle, scripted-searcher) "
        "are listed last, never ranked or bold."
    )


def _seeds(frame: pd.DataFrame) -> dict[str, str]:
    counts = frame.groupby("method")["n_seeds"].agg(lambda n: "/".join(map(str, sorted(set(n)))))
    return counts.to_dict()


#: Characters that Markdown (GitHub's, with its math) would read as markup inside a table cell.
_MARKDOWN = "\\`*_[]|$~"


def _escape_md(text: str) -> str:
    """``text`` as a Markdown table cell that renders literally: markup characters backslash-escaped, ``&``,
    ``<`` and ``>`` as entities."""
    text = text.replace("&", "&amp;").replace("<", "&lt;").replace(">", "&gt;")
    return "".join("\\" + c if c in _MARKDOWN else c for c in text)


def csv_cell(value: object) -> object:
    """A CSV cell that a spreadsheet shows as text instead of evaluating: a string that starts with ``=``, ``+``,
    ``-``, ``@``, a tab or a carriage return gets a leading ``'``; other values pass unchanged."""
    if isinstance(value, str) and value[:1] in ("=", "+", "-", "@", "\t", "\r"):
        return "'" + value
    return value


def table_markdown(
    frame: pd.DataFrame,
    title: str,
    digits: int = 1,
    summary: pd.DataFrame | None = None,
    overall: str = "the splits",
) -> str:
    """A Markdown table with a title line and the :func:`notes` footnote; marked cells in bold; a rank column
    when there are ranks. Method names are escaped (``|``, ``<``, ``>``). ``summary``, ``overall``: see
    :func:`cells` and :func:`notes`."""
    t = cells(frame, digits, summary)
    ranked = bool(t.rank)
    lines = [f"### {_escape_md(title)}", ""]
    lines.append("|" + (" rank |" if ranked else "") + " method | seeds | " + " | ".join(t.columns) + " |")
    lines.append("|" + ("---|" if ranked else "") + "---|---|" + "---|" * len(t.columns))
    for method in t.text.index:
        row = [f"**{v}**" if t.best.loc[method, c] else v for c, v in t.text.loc[method].items()]
        rank = f" {t.rank.get(method, '')} |" if ranked else ""
        lines.append(f"|{rank} {_escape_md(method)} | {t.seeds[method]} | " + " | ".join(row) + " |")
    lines += ["", notes(overall if OVERALL_COLUMN in t.columns else None)]
    return "\n".join(lines) + "\n"


def table_csv(frame: pd.DataFrame, digits: int = 1, summary: pd.DataFrame | None = None) -> str:
    """The same table as CSV: ``rank, method, seeds, <split>..., overall``; a marked cell ends in ``" *"``."""
    t = cells(frame, digits, summary)
    out = t.text.where(~t.best, t.text + " *")
    out.insert(0, "seeds", [t.seeds[m] for m in out.index])
    out.insert(0, "method", list(out.index))
    out.insert(0, "rank", [t.rank.get(m, "") for m in out.index])
    return out.map(csv_cell).to_csv(index=False, lineterminator="\n")


def suite_title(suite: str) -> str:
    """``"PointNav-OOS (k = 2, H = 60): score per meta-episode (eq. 14)"``."""
    f = shiftbench.suite(suite).family
    return f"{suite} (k = {f.k}, H = {f.horizon}): score per meta-episode (eq. 14)"
