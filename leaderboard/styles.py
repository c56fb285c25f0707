"""One drawing style per method, the same in every figure and on the page: colour by family, line style and
marker by variant; and how figures list methods (order, labels, one legend beside the axes).

Colours are the Okabe-Ito palette (distinct under the common colour-vision deficiencies); the reference agents
are grey and dashed. :data:`KNOWN` fixes the style of every method the project trains; any other name (a user's
agent) gets a style hashed from its name into colour x dash combinations that no known method uses, and
:func:`palette` resolves the collisions of such names so that no two methods of one figure share both colour and
line style. Line styles are matplotlib's: ``"-"`` or ``(offset, (on, off, ...))`` in points.
"""

from __future__ import annotations

import itertools
import textwrap
import zlib
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import Any

from matplotlib.figure import Figure

from leaderboard.tables import REFERENCES

__all__ = [
    "BAND_ALPHA",
    "KNOWN",
    "MAIN_COMPARISON",
    "OKABE_ITO",
    "Style",
    "band_alpha",
    "figure_legend",
    "label",
    "legend_figure",
    "literal",
    "order",
    "palette",
    "resolve",
    "split_methods",
    "style_of",
]

#: The headline comparison: RL2, VariBAD, HyperX and DiAMetR (Adapt); the references are drawn beside it.
MAIN_COMPARISON = ("rl2-sac", "varibad", "hyperx", "diametr-adapt")
#: Opacity of an interval band.
BAND_ALPHA = 0.15

#: Okabe & Ito (2008), "Color Universal Design": name -> hex.
OKABE_ITO = {
    "black": "#000000",
    "orange": "#e69f00",
    "sky blue": "#56b4e9",
    "bluish green": "#009e73",
    "yellow": "#f0e442",
    "blue": "#0072b2",
    "vermillion": "#d55e00",
    "reddish purple": "#cc79a7",
}

SOLID = "-"
DASHED = (0, (6.0, 2.0))
DASHDOT = (0, (6.0, 2.0, 1.0, 2.0))
DOTTED = (0, (1.0, 1.5))
LONG_DASH = (0, (10.0, 3.0))
SHORT_DASHDOT = (0, (3.0, 2.0, 1.0, 2.0))

#: Line width of every method's line (points); a dash pattern is drawn in units of it.
LINE_WIDTH = 1.6


@dataclass(frozen=True)
class Style:
    """How a method is drawn: ``color`` (hex), ``linestyle`` (matplotlib's), ``marker`` (filled for the project's
    methods, hollow for users' agents); ``family`` names the colour's group (``"RL2"``, ``"DiAMetR"``,
    ``"reference"``, ``"user"``)."""

    color: str
    linestyle: str | tuple[float, tuple[float, ...]]
    marker: str
    family: str

    def line(self) -> dict[str, Any]:
        """Keyword arguments of ``Axes.plot`` for this style."""
        fill = "none" if self.family == "user" else "full"
        return {
            "color": self.color,
            "linestyle": self.linestyle,
            "marker": self.marker,
            "fillstyle": fill,
            "linewidth": LINE_WIDTH,
        }


def _family(name: str, color: str, members: Iterable[tuple[str, Any, str]]) -> dict[str, Style]:
    return {method: Style(OKABE_ITO[color], ls, marker, name) for method, ls, marker in members}


#: The fixed style of every method the project trains and of the references (grey, dashed).
KNOWN: dict[str, Style] = {
    **_family("RL2", "blue", [("rl2-sac", SOLID, "o"), ("rl2-ppo", DASHED, "s")]),
    **_family("VariBAD", "orange", [("varibad", SOLID, "D")]),
    **_family("HyperX", "bluish green", [("hyperx", SOLID, "^")]),
    **_family(
        "SAC", "black", [("sac-memoryless", SOLID, "v"), ("sac-scratch", DASHED, "<"), ("sac-finetune", DASHDOT, ">")]
    ),
    **_family(
        "DiAMetR",
        "vermillion",
        [
            ("diametr-adapt", SOLID, "o"),
            ("diametr-mid", DASHED, "s"),
            ("diametr-conservative", DASHDOT, "^"),
            ("diametr-cem", DOTTED, "D"),
            ("diametr-uniform", LONG_DASH, "v"),
        ],
    ),
    **_family(
        "DiAMetR, vanilla VAE",
        "reddish purple",
        [
            ("diametr-vanilla-adapt", SOLID, "o"),
            ("diametr-vanilla-mid", DASHED, "s"),
            ("diametr-vanilla-conservative", DASHDOT, "^"),
        ],
    ),
    **_family(
        "DiAMetR, rejection sampling",
        "sky blue",
        [
            ("diametr-adapt-rs", SOLID, "o"),
            ("diametr-mid-rs", DASHED, "s"),
            ("diametr-conservative-rs", DASHDOT, "^"),
        ],
    ),
    "oracle": Style("#555555", DASHED, "*", "reference"),
    "scripted-searcher": Style("#999999", SHORT_DASHDOT, "x", "reference"),
}

#: Colours of users' agents: Okabe-Ito without yellow (too faint on white).
_USER_COLORS = tuple(v for k, v in OKABE_ITO.items() if k != "yellow")
_USER_MARKERS = ("o", "s", "^", "v", "D", "P", "X", "h", "<", ">")
_ON = (2.0, 4.0, 8.0, 3.0, 5.0)
_OFF = (1.0, 3.0)
#: Combinations a user's name hashes into (the first few dash patterns x colours); collisions probe further.
_HASHED = len(_USER_COLORS) * len(_ON) * len(_OFF)


def _user_dash(j: int) -> tuple[float, tuple[float, ...]]:
    """The ``j``-th dash pattern of users' agents: ``(on, off)`` then ``j // 10`` dots; all distinct, and none a
    known method's (whose gaps are 1.5 or 2 points, or whose dash is 1, 6 or 10)."""
    on, off = _ON[j % len(_ON)], _OFF[(j // len(_ON)) % len(_OFF)]
    return (0, (on, off) + (1.0, off) * (j // (len(_ON) * len(_OFF))))


def _user_style(i: int, marker: str) -> Style:
    return Style(_USER_COLORS[i % len(_USER_COLORS)], _user_dash(i // len(_USER_COLORS)), marker, "user")


def _hash(method: str) -> int:
    return zlib.crc32(method.encode("utf-8"))


def style_of(method: str) -> Style:
    """The style of ``method`` on its own: :data:`KNOWN`'s, else one hashed from the name (deterministic)."""
    if method in KNOWN:
        return KNOWN[method]
    h = _hash(method)
    return _user_style(h % _HASHED, _USER_MARKERS[(h // _HASHED) % len(_USER_MARKERS)])


def palette(methods: Iterable[str]) -> dict[str, Style]:
    """Styles of ``methods`` drawn together: no two share colour and line style.

    Known methods keep :data:`KNOWN`'s style; users' agents, taken by name, keep their :func:`style_of` unless an
    earlier one holds its colour and line style, and then take the next free combination. Pass the palette of
    every method of a page to each of its figures, so a method looks the same in all of them.
    """
    methods = sorted(set(methods))
    out = {m: KNOWN[m] for m in methods if m in KNOWN}
    taken = {(s.color, s.linestyle) for s in out.values()}
    for method in (m for m in methods if m not in KNOWN):
        style = style_of(method)
        start = _hash(method) % _HASHED
        for i in itertools.count(start):
            candidate = _user_style(i, style.marker)
            if (candidate.color, candidate.linestyle) not in taken:
                break
        out[method] = candidate
        taken.add((candidate.color, candidate.linestyle))
    return out


def literal(text: str) -> str:
    """``text`` as matplotlib draws it literally: ``$`` escaped (no math text), a leading ``_`` kept (matplotlib
    leaves labels that start with one out of legends)."""
    text = text.replace("$", "\\$")
    return "\u200b" + text if text.startswith("_") else text


#: Characters per line of a label; a longer one (a method name takes up to 100) wraps.
LABEL_WIDTH = 40


def label(text: str) -> str:
    """:func:`literal` of ``text``, wrapped to lines of at most :data:`LABEL_WIDTH` characters (at spaces where it
    can, else inside a word)."""
    return literal("\n".join(textwrap.wrap(text, LABEL_WIDTH, break_on_hyphens=False)) or text)


def order(methods: Iterable[str]) -> list[str]:
    """The order methods are drawn and listed in: the main comparison, the other known methods family by family
    (:data:`KNOWN`'s order), users' agents by name, then the references."""
    rank = {m: i for i, m in enumerate([*MAIN_COMPARISON, *(m for m in KNOWN if m not in MAIN_COMPARISON)])}
    methods = set(methods)
    competing = sorted((m for m in methods if m not in REFERENCES), key=lambda m: (rank.get(m, len(rank)), m))
    return competing + [m for m in REFERENCES if m in methods]


def resolve(methods: Iterable[str], given: Mapping[str, Style] | None) -> Mapping[str, Style]:
    """The styles to draw ``methods`` with: ``given`` (a page's :func:`palette`), checked to hold all of them, or
    by default their own :func:`palette`."""
    methods = set(methods)
    if given is None:
        return palette(methods)
    missing = sorted(methods - set(given))
    if missing:
        raise ValueError(f"the palette has no style for {', '.join(map(repr, missing))}")
    return given


#: Legend font size (points) and the inches a legend's character and line take at it.
LEGEND_FONT = 8
_CHAR_IN, _LINE_IN = 0.075, 0.19


def legend_size(labels: Iterable[str]) -> tuple[float, float]:
    """``(width, height)`` in inches of a one-column legend of ``labels`` (wrapped lines), beside the axes."""
    lines = [line for text in labels for line in text.split("\n")]
    return 0.8 + _CHAR_IN * max((len(x) for x in lines), default=0), 0.4 + _LINE_IN * len(lines)


def legend_figure(axes_size: tuple[float, float], labels: Iterable[str]) -> Figure:
    """A constrained-layout figure with room for axes of ``axes_size`` inches and a legend of ``labels`` right of
    them (as tall as the legend needs)."""
    width, height = legend_size(labels)
    return Figure(figsize=(axes_size[0] + width, max(axes_size[1], height + 0.6)), layout="constrained")


def figure_legend(fig: Figure) -> None:
    """One legend for the figure, right of the axes (outside the data): each label once, in drawing order."""
    handles, labels, seen = [], [], set()
    for ax in fig.axes:
        for h, text in zip(*ax.get_legend_handles_labels(), strict=True):
            if text not in seen:
                seen.add(text)
                handles.append(h)
                labels.append(text)
    if handles:
        fig.legend(handles, labels, loc="outside right upper", fontsize=LEGEND_FONT, frameon=False)


def band_alpha(n_methods: int) -> float:
    """Opacity of an interval band: fainter when many bands overlap."""
    return BAND_ALPHA if n_methods <= 6 else BAND_ALPHA / 2


def split_methods(methods: Iterable[str]) -> tuple[list[str], list[str]]:
    """``(headline, variants)`` of a suite's methods: the main comparison and the references, and every other
    method (with the references beside them). Without any main-comparison method every method is a headline one
    and there are no variants."""
    methods = set(methods)
    main = [m for m in methods if m in MAIN_COMPARISON]
    if not main:
        return order(methods), []
    refs = [m for m in methods if m in REFERENCES]
    others = [m for m in methods if m not in MAIN_COMPARISON and m not in REFERENCES]
    return order(main + refs), order(others + refs) if others else []
