"""Leaderboard tables: methods x shift levels, each cell ``IQM [low, high]``, the best per column marked.

Built from :func:`leaderboard.aggregate.aggregate` (one table per suite, raw eq. 14 scores) and
:func:`leaderboard.aggregate.aggregate_overall` (one table across suites, oracle-normalised). "Best" is the
highest IQM among the methods that are not reference agents (the oracle is the ceiling and the scripted
searcher knows the train disc: they anchor a table, they do not compete in it); ties are all marked.
"""

from __future__ import annotations

import pandas as pd

import shiftbench

__all__ = [
    "INTERVAL_NOTE",
    "REFERENCES",
    "cells",
    "csv_cell",
    "estimate_text",
    "suite_title",
    "table_csv",
    "table_markdown",
]

#: Reference agents (``shiftbench reference``): listed last, never marked best.
REFERENCES = ("oracle", "scripted-searcher")

#: What a cell's interval is (the tables' and the page's footnote).
INTERVAL_NOTE = "95% bootstrap interval over seeds (whole runs resampled); none with a single seed"


def estimate_text(value: float, low: float, high: float, digits: int = 1) -> str:
    """``"42.2 [41.5, 42.9]"``, or ``"42.2 (1 seed)"`` when the interval is NaN (a single seed)."""
    if pd.isna(low) or pd.isna(high):
        return f"{value:.{digits}f} (1 seed)"
    return f"{value:.{digits}f} [{low:.{digits}f}, {high:.{digits}f}]"


def _order(methods) -> list[str]:
    methods = sorted(set(methods))
    return [m for m in methods if m not in REFERENCES] + [m for m in REFERENCES if m in methods]


def cells(frame: pd.DataFrame, digits: int = 1) -> tuple[pd.DataFrame, pd.DataFrame, list[str]]:
    """The table's text cells, the best-per-column mask, and the columns (shift levels) in shift order.

    Args:
        frame: rows of :func:`~leaderboard.aggregate.aggregate` for one suite, or of
            :func:`~leaderboard.aggregate.aggregate_overall`; needs split, split_index, method, n_seeds, iqm,
            iqm_low, iqm_high.
        digits: decimals of every number.

    Returns:
        ``text`` (methods x splits, :func:`estimate_text` of the IQM, ``""`` where a method has no record),
        ``best`` (same shape, bool), and the split order. Rows: competing methods by name, then the references.
    """
    splits = frame.sort_values("split_index")["split"].drop_duplicates().tolist()
    methods = _order(frame["method"])
    text = pd.DataFrame("", index=methods, columns=splits)
    best = pd.DataFrame(False, index=methods, columns=splits)
    for r in frame.itertuples():
        text.loc[r.method, r.split] = estimate_text(r.iqm, r.iqm_low, r.iqm_high, digits)
    competing = frame[~frame["method"].isin(REFERENCES)]
    for split, group in competing.groupby("split"):
        top = group["iqm"].round(digits).max()
        for method in group.loc[group["iqm"].round(digits) == top, "method"]:
            best.loc[method, split] = True
    return text, best, splits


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


def table_markdown(frame: pd.DataFrame, title: str, digits: int = 1) -> str:
    """A Markdown table with a title line; best cells in bold. Method names are escaped (``|``, ``<``, ``>``)."""
    text, best, splits = cells(frame, digits)
    seeds = _seeds(frame)
    lines = [f"### {_escape_md(title)}", "", "| method | seeds | " + " | ".join(splits) + " |"]
    lines.append("|---|---|" + "---|" * len(splits))
    for method in text.index:
        row = [f"**{v}**" if best.loc[method, s] else v for s, v in text.loc[method].items()]
        lines.append(f"| {_escape_md(method)} | {seeds[method]} | " + " | ".join(row) + " |")
    lines += ["", f"IQM over seeds x held-out tasks [{INTERVAL_NOTE}]; seeds: runs per cell; bold: best per column."]
    return "\n".join(lines) + "\n"


def table_csv(frame: pd.DataFrame, digits: int = 1) -> str:
    """The same table as CSV: ``method, seeds, <split>...``; a best cell ends in ``" *"``."""
    text, best, _ = cells(frame, digits)
    out = text.where(~best, text + " *")
    out.insert(0, "seeds", [_seeds(frame)[m] for m in out.index])
    out = out.map(csv_cell)
    out.index = [csv_cell(m) for m in out.index]
    out.index.name = "method"
    return out.to_csv(lineterminator="\n")


def suite_title(suite: str) -> str:
    """``"PointNav-OOS (k = 2, H = 60): score per meta-episode (eq. 14)"``."""
    f = shiftbench.suite(suite).family
    return f"{suite} (k = {f.k}, H = {f.horizon}): score per meta-episode (eq. 14)"
