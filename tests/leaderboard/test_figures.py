"""The leaderboard's figures: PNG and SVG with their labels, axes and legends, one style per method."""

import xml.etree.ElementTree as ET

import numpy as np
import pytest

from leaderboard import figures, styles
from leaderboard.aggregate import aggregate, aggregate_normalized, performance_profile
from leaderboard.store import read_store

PNG = b"\x89PNG\r\n\x1a\n"


def _svg_text(path):
    return " ".join(t.text or "" for t in ET.parse(path).iter() if t.tag.endswith("text")) or path.read_text()


def test_each_figure_writes_png_and_svg_with_its_labels(store, tmp_path):
    records = read_store(store)
    frame = aggregate(records, reps=50)
    out = tmp_path / "fig"
    made = [
        figures.save(figures.score_vs_shift(frame, "PointNav-OOS"), out / "score"),
        figures.save(figures.adaptation_curves(records, "PointNav-OOS", reps=50), out / "adapt"),
        figures.save(figures.chosen_epsilon(records, "PointNav-OOS"), out / "eps"),
    ]
    for png, svg in made:
        assert png.read_bytes()[:8] == PNG and svg.suffix == ".svg"
        ET.parse(svg)  # well-formed
    svg_text = (out / "score.svg").read_text()
    assert "IQM score per meta-episode (eq. 14)" in svg_text or "IQM" in _svg_text(out / "score.svg")
    assert not list(out.glob(".*.tmp"))  # nothing half-written left behind
    with pytest.raises(ValueError, match="no record of suite 'WindNav-OOS-v1' has a selection"):
        figures.chosen_epsilon(records, "WindNav-OOS")


def test_the_same_figure_saves_to_the_same_bytes(store, tmp_path):
    frame = aggregate(read_store(store), reps=50)
    first = figures.save(figures.score_vs_shift(frame, "PointNav-OOS"), tmp_path / "a" / "score")
    again = figures.save(figures.score_vs_shift(frame, "PointNav-OOS"), tmp_path / "b" / "score")
    for one, other in zip(first, again, strict=True):
        assert one.read_bytes() == other.read_bytes()
    assert "<dc:date>" not in first[1].read_text()


def test_chosen_epsilon_reads_the_member_each_selection_chose(store, tmp_path):
    records = [r for r in read_store(store) if r["selection"] is not None]
    chosen = {(r["split"], r["seed"]): r["selection"]["epsilons"][r["selection"]["chosen"]] for r in records}
    assert chosen[("train", 0)] == 0.0 and chosen[("test-4", 1)] == 0.8  # what the fixture's selector chose


def test_visitation_maps_of_agents(tmp_path):
    from baselines.scripted import Oracle, ScriptedSearcher

    agents = {"oracle": Oracle("PointNav-OOS"), "searcher r=0.3": ScriptedSearcher()}
    png, svg = figures.visitation(agents, "PointNav-OOS", "test-3", tmp_path / "vis")
    assert png.read_bytes()[:8] == PNG
    assert "visits per bin (log scale)" in svg.read_text()  # the colour bar's label
    with pytest.raises(ValueError, match="visitation maps are drawn for the navigation suites"):
        figures.visitation(agents, "ObjectLoc-OOS", "train", tmp_path / "x")


def test_the_headline_figure_holds_the_main_comparison_and_the_rest_go_to_variants():
    headline, variants = styles.split_methods(["oracle", "diametr-mid", "my-agent", "rl2-sac", "diametr-adapt"])
    assert headline == ["rl2-sac", "diametr-adapt", "oracle"]
    assert variants == ["diametr-mid", "my-agent", "oracle"]  # the references anchor both
    assert styles.split_methods(["rl2-sac", "oracle"]) == (["rl2-sac", "oracle"], [])
    assert styles.split_methods(["b", "a"]) == (["a", "b"], [])  # no main comparison: one figure of all


def _drawn(fig):
    """A figure laid out as it is written (constrained layout and legends placed)."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    FigureCanvasAgg(fig)
    fig.draw_without_rendering()
    return fig


def test_score_axes_start_at_zero_and_legends_sit_right_of_the_axes(board_store):
    records = read_store(board_store)
    frame = aggregate(records, reps=20)
    wind = _drawn(figures.score_vs_shift(frame, "WindNav-OOS"))  # scores 21 to 22
    assert wind.axes[0].get_ylim()[0] == 0.0 and wind.axes[0].get_ylim()[1] > 22.0
    adaptation = _drawn(figures.adaptation_curves(records, "PointNav-OOS", reps=20))
    assert all(ax.get_ylim()[0] == 0.0 for ax in adaptation.axes)
    for fig in (wind, adaptation, _drawn(figures.score_vs_shift(frame, "PointNav-OOS"))):
        assert [ax.get_legend() for ax in fig.axes] == [None] * len(fig.axes) and len(fig.legends) == 1
        legend = fig.legends[0].get_window_extent()
        assert all(legend.x0 >= ax.get_window_extent().x1 for ax in fig.axes)  # outside every panel


def _dash(line):
    # matplotlib keeps no public getter of a custom dash pattern; the normalised one is what it draws
    return line._unscaled_dash_pattern


def _expected_dash(linestyle):
    from matplotlib.lines import _get_dash_pattern

    return _get_dash_pattern(linestyle)


def test_no_two_methods_of_a_figure_share_colour_and_line_style_and_each_keeps_its_style(board_store, tmp_path):
    from matplotlib.colors import to_hex
    from matplotlib.lines import Line2D
    from matplotlib.patches import Rectangle

    from leaderboard.aggregate import aggregate_improvement

    records = read_store(board_store)
    frame = aggregate(records, reps=20)
    methods = sorted({r["method"] for r in records})
    palette = styles.palette(methods)
    headline, variants = styles.split_methods(frame.query("suite == 'PointNav-OOS-v0'")["method"])
    drawn = {
        "headline": figures.score_vs_shift(frame, "PointNav-OOS", headline, palette=palette),
        "variants": figures.score_vs_shift(frame, "PointNav-OOS", variants, palette=palette),
        "WindNav": figures.score_vs_shift(frame, "WindNav-OOS", palette=palette),
        "adaptation": figures.adaptation_curves(records, "PointNav-OOS", reps=20, palette=palette),
        "epsilon": figures.chosen_epsilon(records, "PointNav-OOS", palette=palette),
        "profiles": figures.performance_profiles(records, reps=20, palette=palette),
        "intervals": figures.interval_estimates(aggregate_normalized(records, reps=20), palette=palette),
        "improvement": figures.improvement(aggregate_improvement(records, reps=20), palette=palette),
    }
    seen = {}  # method -> (colour, dash) over every figure with lines
    for name, fig in drawn.items():
        lines = [a for ax in fig.axes for a in ax.get_children() if isinstance(a, Line2D) and a.get_gid()]
        bars = [a for ax in fig.axes for a in ax.get_children() if isinstance(a, Rectangle) and a.get_gid()]
        assert lines or bars, name
        styles_here = {}
        for line in lines:
            method, drawn_style = line.get_gid(), (to_hex(line.get_color()), _dash(line))
            assert drawn_style == (palette[method].color, _expected_dash(palette[method].linestyle)), (name, method)
            assert styles_here.setdefault(method, drawn_style) == drawn_style  # one style across panels
            assert seen.setdefault(method, drawn_style) == drawn_style, (name, method)  # and across figures
        assert len(set(styles_here.values())) == len(styles_here), name  # no two methods alike
        for bar in bars:  # the bar plots: a method's bar has its colour
            assert to_hex(bar.get_facecolor(), keep_alpha=False) == palette[bar.get_gid()].color, name
    assert set(seen) == set(methods)  # every method drawn with lines somewhere, users' agents and references too


def test_performance_profile_by_hand():
    scores = np.array([[0.0, 0.5], [1.0, 1.0]])  # 2 runs x 2 tasks
    assert performance_profile(scores, np.array([-1.0, 0.0, 0.5, 0.99, 1.0])).tolist() == [1.0, 0.75, 0.5, 0.5, 0.0]
