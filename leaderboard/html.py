"""The leaderboard page's HTML: inline style and script, escaping, the sortable tables and the page frame.

Every string that comes from a record passes through :func:`escape`; the page loads nothing from elsewhere.
"""

from __future__ import annotations

import html
import pathlib
from collections.abc import Mapping
from typing import Any

import pandas as pd

from leaderboard import styles, tables

__all__ = ["CSS", "JS", "board", "escape", "figure", "improvement", "method_cell", "page", "row", "table"]


#: Characters of a method name beyond which its table cell wraps (shorter names stay on one line).
LONG_NAME = 30


CSS = """
*, *::before, *::after { box-sizing: border-box; }
body { font-family: system-ui, sans-serif; margin: 2rem auto; max-width: 1800px; padding: 0 1rem; color: #222;
  line-height: 1.4; }
h1 { font-size: 1.6rem; }
p, li, figcaption, h1, h2, h3 { overflow-wrap: anywhere; }
.scroll { overflow-x: auto; max-width: 100%; margin: 0.5rem 0 1.5rem; }
table { border-collapse: collapse; font-size: 0.9rem; }
th, td { border: 1px solid #ccc; padding: 0.3rem 0.5rem; text-align: right; white-space: nowrap; }
th { background: #f3f3f3; cursor: pointer; user-select: none; }
th[aria-sort="ascending"]::after { content: " \\25B2"; }
th[aria-sort="descending"]::after { content: " \\25BC"; }
td.method, th.method, td.prov, th.prov { text-align: left; }
td.method.long { white-space: normal; overflow-wrap: anywhere; min-width: 16rem; }
td.best { font-weight: bold; background: #eef7ee; }
tr.reference td { font-style: italic; color: #555; }
td.prov { font-size: 0.75rem; color: #666; white-space: normal; overflow-wrap: anywhere; min-width: 14rem;
  max-width: 24rem; }
.swatch { display: inline-block; width: 0.8em; height: 0.8em; margin-right: 0.35em; border-radius: 2px;
  vertical-align: baseline; }
figure { margin: 1rem 0; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
.note { color: #555; font-size: 0.85rem; }
"""


JS = """
document.querySelectorAll("table.board").forEach(function (table) {
  table.querySelectorAll("th").forEach(function (th, col) {
    th.addEventListener("click", function () {
      var descending = th.getAttribute("aria-sort") !== "descending";
      table.querySelectorAll("th").forEach(function (h) { h.removeAttribute("aria-sort"); });
      th.setAttribute("aria-sort", descending ? "descending" : "ascending");
      var numeric = th.dataset.type === "num";
      var body = table.tBodies[0];
      var rows = Array.prototype.slice.call(body.rows);
      var references = rows.filter(function (r) { return r.classList.contains("reference"); });
      var competing = rows.filter(function (r) { return !r.classList.contains("reference"); });
      competing.sort(function (a, b) {
        var x = a.cells[col].dataset.value, y = b.cells[col].dataset.value;
        var xEmpty = x === "" || x === undefined, yEmpty = y === "" || y === undefined;
        if (xEmpty || yEmpty) { return xEmpty - yEmpty; }
        var c = numeric ? parseFloat(x) - parseFloat(y) : x.localeCompare(y);
        return descending ? -c : c;
      });
      competing.concat(references).forEach(function (r) { body.appendChild(r); });
    });
  });
});
"""


def escape(value: Any) -> str:
    """``value`` as HTML text (quotes escaped: safe in attributes too)."""
    return html.escape(str(value), quote=True)


def method_cell(method: str, palette: Mapping[str, styles.Style]) -> str:
    """A method's cell: a swatch of its figure colour, then its name."""
    swatch = f'<span class="swatch" style="background:{palette[method].color}" aria-hidden="true"></span>'
    cls = "method long" if len(method) > LONG_NAME else "method"
    return f'<td class="{cls}" data-value="{escape(method)}">{swatch}{escape(method)}</td>'


def table(table_id: str, head: str, rows: list[str]) -> str:
    return (
        f'<div class="scroll"><table class="board" id="{escape(table_id)}"><thead><tr>{head}</tr></thead>'
        f"<tbody>{''.join(rows)}</tbody></table></div>"
    )


def row(method: str, cells: list[str]) -> str:
    cls = ' class="reference"' if method in tables.REFERENCES else ""
    return f"<tr{cls}>" + "".join(cells) + "</tr>"


def board(
    frame: pd.DataFrame,
    table_id: str,
    digits: int,
    provenance: Mapping[str, str],
    summary: pd.DataFrame,
    palette: Mapping[str, styles.Style],
) -> str:
    """One sortable HTML table (:func:`leaderboard.tables.cells`): rank, method, seeds, IQM per shift level, the
    overall normalised IQM when ``summary`` has rows, provenance."""
    t = tables.cells(frame, digits, summary)
    values = frame.pivot(index="method", columns="split", values="iqm")
    if tables.OVERALL_COLUMN in t.columns:
        values[tables.OVERALL_COLUMN] = summary.set_index("method")["iqm"]
    head = '<th data-type="num">rank</th><th class="method" data-type="text">method</th><th data-type="num">seeds</th>'
    head += "".join(f'<th data-type="num">{escape(c)}</th>' for c in t.columns)
    head += '<th class="prov" data-type="text">provenance</th>'
    rows = []
    for method in t.text.index:
        rank = t.rank.get(method, "")
        cells = [f'<td data-value="{rank}">{rank}</td>', method_cell(method, palette)]
        seeds = t.seeds[method]
        cells.append(f'<td data-value="{escape(seeds.split("/")[-1])}">{escape(seeds)}</td>')
        for column in t.columns:
            value = values.loc[method, column] if method in values.index and column in values.columns else None
            data = "" if value is None or pd.isna(value) else f"{value:.6g}"
            mark = ' class="best"' if t.best.loc[method, column] else ""
            cells.append(f'<td{mark} data-value="{data}">{escape(t.text.loc[method, column])}</td>')
        prov = provenance.get(method, "")
        cells.append(f'<td class="prov" data-value="{escape(prov)}">{escape(prov)}</td>')
        rows.append(row(method, cells))
    return table(table_id, head, rows)


def improvement(frame: pd.DataFrame, table_id: str, palette: Mapping[str, styles.Style]) -> str:
    """A sortable table of P(method > baseline) per shift level, ``p [low, high]``; references last."""
    rows = frame.dropna(subset=["p_improve"])
    if rows.empty:
        return ""
    text = rows.assign(
        cell=[tables.estimate_text(r.p_improve, r.p_improve_low, r.p_improve_high, 2) for r in rows.itertuples()]
    )
    splits = frame.sort_values("split_index")["split"].drop_duplicates().tolist()
    head = '<th class="method" data-type="text">method</th>' + "".join(
        f'<th data-type="num">{escape(s)}</th>' for s in splits
    )
    body = []
    groups = dict(list(text.groupby("method")))
    for method in styles.order(groups):
        by = groups[method].set_index("split")
        cells = [method_cell(method, palette)]
        for split in splits:
            if split in by.index:
                cells.append(f'<td data-value="{by.loc[split, "p_improve"]:.6g}">{escape(by.loc[split, "cell"])}</td>')
            else:
                cells.append('<td data-value=""></td>')
        body.append(row(method, cells))
    return table(table_id, head, body)


def figure(path: pathlib.Path, root: pathlib.Path, caption: str) -> str:
    rel = path.relative_to(root).as_posix()
    svg = path.with_suffix(".svg")
    link = f' (<a href="{escape(svg.relative_to(root).as_posix())}">SVG</a>)' if svg.exists() else ""
    return (
        f'<figure><a href="{escape(rel)}"><img src="{escape(rel)}" alt="{escape(caption)}"></a>'
        f"<figcaption>{escape(caption)}{link}</figcaption></figure>"
    )


def page(title: str, info: dict[str, Any], sections: str) -> str:
    """``index.html``: the header with the build's provenance, the left-out records, then ``sections``."""
    refused = info["refused"]
    return (
        f'<!DOCTYPE html><html lang="en"><head><meta charset="utf-8">'
        f'<meta name="viewport" content="width=device-width, initial-scale=1"><title>{escape(title)}</title>'
        f"<style>{CSS}</style></head><body><h1>{escape(title)}</h1>"
        f'<p class="note">Built {escape(info["built"])} by shiftbench {escape(info["shiftbench"])} from '
        f"{info['records']} records of {escape(info['source'])}. Intervals: percentile bootstrap over seeds "
        "(whole runs resampled), "
        f"{info['reps']} replications, seed {info['seed']}. Every table as numbers: "
        '<a href="aggregates.csv">aggregates.csv</a>.</p>'
        + (
            f'<section id="refused"><h2>Record files left out ({len(refused)})</h2><ul class="note">'
            + "".join(f"<li>{escape(line)}</li>" for line in refused)
            + "</ul></section>"
            if refused
            else ""
        )
        + sections
        + f"<script>{JS}</script></body></html>\n"
    )
