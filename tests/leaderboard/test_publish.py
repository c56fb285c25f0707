"""Tables, figures and the static site built from a results store (the browser test is test_site_browser.py)."""

import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

from leaderboard import figures, styles
from leaderboard.aggregate import aggregate, aggregate_normalized, performance_profile
from leaderboard.records import read_store, write_record
from leaderboard.site import MARKER, SiteError, build
from leaderboard.tables import best_marks, cells, ranks, table_csv, table_markdown
from shiftbench_app.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def test_tables_rank_mark_the_best_and_list_the_references_last(rec):
    store = [
        rec("a", 0, [10.0, 10.0]),
        rec("b", 0, [20.0, 20.0]),
        rec("oracle", 0, [60.0, 60.0]),  # a reference: listed last, never ranked or best
        rec("a", 0, [5.0, 5.0], split="test-0"),
        rec("b", 0, [5.0, 5.0], split="test-0"),  # a tie: both marked
    ]
    frame = aggregate(store, reps=20)
    # overall: scores over the oracle's mean on train (the one split with an oracle): a 10/60, b 20/60
    summary = aggregate_normalized(store, reps=20).query("scope == 'PointNav-OOS'")
    t = cells(frame, summary=summary)
    assert list(t.text.index) == ["b", "a", "oracle"] and t.columns == ["train", "test-0", "overall"]
    assert t.rank == {"b": 1, "a": 2}
    assert t.text.loc["b", "train"] == "20.0 (1 seed)" and t.text.loc["a", "overall"] == "0.17 (1 seed)"
    assert t.best["train"].tolist() == [True, False, False] and t.best["test-0"].tolist() == [True, True, False]
    assert t.best["overall"].tolist() == [True, False, False]
    md = table_markdown(frame, "PointNav-OOS", summary=summary)
    assert "| rank | method | seeds | train | test-0 | overall |" in md
    assert "| 1 | b | 1 | **20.0 (1 seed)** | **5.0 (1 seed)** | **0.33 (1 seed)** |" in md
    assert "|  | oracle | 1 | 60.0 (1 seed) |  |  |" in md  # no record of it on test-0: an empty cell
    assert "bold only where it is the best" in md and "rank: by overall" in md
    lines = table_csv(frame, summary=summary).splitlines()
    assert lines[0] == "rank,method,seeds,train,test-0,overall"
    assert lines[1] == "1,b,1,20.0 (1 seed) *,5.0 (1 seed) *,0.33 (1 seed) *" and lines[3].startswith(",oracle,1,")

    # without an oracle record there is nothing to normalise by: no overall column, no rank, names in order
    plain = cells(aggregate(store[:2], reps=20))
    assert list(plain.text.index) == ["a", "b"] and plain.columns == ["train"] and plain.rank == {}
    assert "| method | seeds | train |" in table_markdown(aggregate(store[:2], reps=20), "t")


def test_bold_marks_every_method_whose_interval_overlaps_the_best(rec):
    # Two seeds each, every seed the same on all tasks: a seeds 10 and 12 (IQM 11; a resample holds 10 and 10,
    # 10 and 12, or 12 and 12, so the 95% interval is [10, 12]), b 11 and 13 (IQM 12, [11, 13]: the best),
    # c 0 and 2 ([0, 2]: apart from b's). d has one seed at 11.5: no interval, and it is not the best.
    store = [
        rec(m, s, [v, v])
        for m, values in {"a": (10, 12), "b": (11, 13), "c": (0, 2)}.items()
        for s, v in enumerate(values)
    ]
    store.append(rec("d", 0, [11.5, 11.5]))
    frame = aggregate(store, reps=2000)
    b = frame.set_index("method").loc["b"]
    assert (b["iqm"], b["iqm_low"], b["iqm_high"]) == (12.0, 11.0, 13.0)
    t = cells(frame)
    assert t.best["train"].to_dict() == {"a": True, "b": True, "c": False, "d": False}

    # by hand: a best with one seed has its point for an interval; another single seed is bold only at a tie
    rows = pd.DataFrame(
        {
            "iqm": [20.0, 19.5, 10.5, 19.0, 20.0],
            "iqm_low": [np.nan, 18.0, 10.0, np.nan, np.nan],
            "iqm_high": [np.nan, 21.0, 11.0, np.nan, np.nan],
        },
        index=["s", "m", "n", "t", "tie"],
    )
    assert best_marks(rows, digits=1) == {"s", "tie", "m"}


def test_ranks_share_ties_and_leave_the_references_out():
    summary = pd.DataFrame({"method": ["a", "b", "c", "oracle", "scripted-searcher"], "iqm": [0.5, 0.8, 0.5, 1, 0.9]})
    assert ranks(summary).to_dict() == {"a": 2, "b": 1, "c": 2}


def test_markdown_escapes_method_names(rec):
    md = table_markdown(aggregate([rec("x|<b>", 0, [1.0])], reps=5), "t")
    assert "| x\\|&lt;b&gt; |" in md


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
    with pytest.raises(ValueError, match="no record of suite 'WindNav-OOS' has a selection"):
        figures.chosen_epsilon(records, "WindNav-OOS")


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


def test_the_site_is_complete_escaped_and_rebuilt_in_place(store, tmp_path):
    site = tmp_path / "site"
    index = build(store, site, reps=50)
    page = index.read_text()
    assert "<script>window.pwned=1</script>" not in page
    assert "&lt;script&gt;window.pwned=1&lt;/script&gt;" in page
    assert page.count("<script>") == 1  # the page's own sorting script only
    for name in (
        "PointNav-OOS-score.png",
        "PointNav-OOS-variants.png",  # the method named like a script is not in the main comparison
        "PointNav-OOS-adaptation.svg",
        "PointNav-OOS-epsilon.png",
        "normalized-iqm.png",  # rliable's plots
        "performance-profiles.png",
        "improvement.png",
    ):
        assert (site / "figures" / name).is_file() and f"figures/{name}" in page
    assert not (site / "figures" / "WindNav-OOS-variants.png").exists()  # rl2-sac and the oracle only
    for name in ("PointNav-OOS.md", "PointNav-OOS.csv", "WindNav-OOS.csv", "overall.md"):
        assert (site / "tables" / name).is_file()
    normalized = pd.read_csv(site / "normalized.csv")
    assert set(normalized["scope"]) == {"PointNav-OOS", "WindNav-OOS", "overall"}
    assert set(pd.read_csv(site / "improvement.csv")["method"]) >= {"diametr-adapt", "oracle"}
    info = json.loads((site / MARKER).read_text())
    assert info["records"] == len(read_store(store)) and info["reps"] == 50
    assert "code 0.1.0; budget smoke; seeds 0, 1;" in page  # a provenance line per row

    (site / "stale.txt").write_text("from an older build")
    build(store, site, reps=50)  # a site made by an earlier build is replaced whole
    assert not (site / "stale.txt").exists() and (site / "index.html").is_file()
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".")] == []


def test_the_site_refuses_what_it_must_not_touch_or_trust(store, tmp_path):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("precious")
    with pytest.raises(SiteError, match="exists and is not a site built by shiftbench"):
        build(store, mine, reps=10)
    assert [p.name for p in mine.iterdir()] == ["thesis.tex"]

    bad = json.loads(next(store.glob("*.json")).read_text())
    bad["summary"]["score_mean"] += 1.0
    (store / "tampered.json").write_text(json.dumps(bad))
    with pytest.raises(SiteError, match="tampered.json: field 'summary' score_mean"):
        build(store, tmp_path / "site", reps=10)
    assert not (tmp_path / "site").exists()
    (store / "tampered.json").unlink()
    with pytest.raises(SiteError, match="baseline 'ppo' has no records; the methods are"):
        build(store, tmp_path / "site", reps=10, baseline="ppo")
    with pytest.raises(SiteError, match="hold no valid records"):
        build(tmp_path / "mine", tmp_path / "site2", reps=10)


def test_a_site_of_several_stores_refuses_a_record_in_two(store, tmp_path, rec):
    from leaderboard.records import write_record

    other = tmp_path / "other"
    write_record(rec("my-agent", 0, [10.0, 20.0]), other)
    index = build([store, other], tmp_path / "both", reps=20)
    assert "my-agent" in index.read_text()
    twin = next(store.glob("PointNav-OOS__train__rl2-sac__seed0.json"))
    (other / twin.name).write_text(twin.read_text())
    with pytest.raises(
        SiteError, match=r"\(PointNav-OOS, train, rl2-sac, seed 0\) has a record in both .*results and .*other"
    ):
        build([store, other], tmp_path / "again", reps=20)
    assert not (tmp_path / "again").exists()


def test_cli_build(store, tmp_path, capsys):
    assert main(["leaderboard", "build", str(store), "--out", str(tmp_path / "s"), "--reps", "20"]) == 0
    assert capsys.readouterr().out.strip().endswith("index.html")
    assert main(["leaderboard", "build", str(tmp_path / "nowhere"), "--out", str(tmp_path / "t")]) == 2
    err = capsys.readouterr().err
    assert "results directory" in err and "nowhere does not exist" in err
    with pytest.raises(SystemExit):
        main(["leaderboard", "build", str(store), "--out", str(tmp_path / "u"), "--reps", "0"])


def test_same_seed_same_site_numbers(store, tmp_path):
    a = build(store, tmp_path / "a", reps=100, seed=3).parent / "aggregates.csv"
    b = build(store, tmp_path / "b", reps=100, seed=3).parent / "aggregates.csv"
    assert a.read_text() == b.read_text()
    frame = pd.read_csv(a)
    assert len(frame) == 6 * 4 + 2 * 2 and np.isfinite(frame[["mean", "iqm"]]).all(None)
    several = frame["n_seeds"] > 1  # an interval exactly where there is more than one seed
    assert several.any() and np.isfinite(frame.loc[several, ["iqm_low", "iqm_high"]]).all(None)
    assert frame.loc[~several, ["iqm_low", "iqm_high"]].isna().all(None)


def test_cli_visitation(tmp_path, capsys):
    out = tmp_path / "vis"
    assert main(["leaderboard", "visitation", "PointNav-OOS", "train", "oracle", "--out", str(out)]) == 0
    assert (tmp_path / "vis.png").read_bytes()[:8] == PNG and (tmp_path / "vis.svg").is_file()
    assert main(["leaderboard", "visitation", "PointNav-OOS", "train", "oracle", "oracle", "--out", str(out)]) == 2
    assert "two agents have the same label" in capsys.readouterr().err
    assert main(["leaderboard", "visitation", "PointNav-OOS", "test-9", "oracle", "--out", str(out)]) == 2
    assert "split must be one of" in capsys.readouterr().err
    assert main(["leaderboard", "visitation", "PointNav-OOS", "train", str(tmp_path), "--out", str(out)]) == 2
    assert "holds no run" in capsys.readouterr().err


HOSTILE = '=HYPERLINK("http://x") $\\alpha$ *b* _u_ [l](u) |p| <i>&amp; `c` ~s~'


def _markdown_literal(cell: str) -> str:
    """What a Markdown cell written by ``tables`` renders as: backslash escapes and entities undone."""
    import html
    import re

    return html.unescape(re.sub(r"\\(.)", r"\1", cell))


def test_a_hostile_method_name_renders_literally_in_every_output(rec, tmp_path):
    import csv
    import html

    store = tmp_path / "results"
    for seed in (0, 1):
        write_record(rec(HOSTILE, seed, [10.0 + seed, 20.0]), store)
        write_record(rec("_hidden", seed, [5.0, 5.0]), store)
    import matplotlib

    with matplotlib.rc_context({"svg.fonttype": "none"}):  # SVG text as text, to read the legend back
        site = build(store, tmp_path / "site", reps=20)  # math text in a label would stop matplotlib here
    md = (tmp_path / "site" / "tables" / "PointNav-OOS.md").read_text()
    (row,) = [line for line in md.splitlines() if "HYPERLINK" in line]
    cells = re.split(r"(?<!\\)\|", row)
    assert _markdown_literal(cells[1].strip()) == HOSTILE
    with open(tmp_path / "site" / "tables" / "PointNav-OOS.csv", newline="") as f:
        methods = [r["method"] for r in csv.DictReader(f)]
    assert "'" + HOSTILE in methods  # a spreadsheet shows it as text
    aggregates = (tmp_path / "site" / "aggregates.csv").read_text()
    assert "'=HYPERLINK" in aggregates and ",=HYPERLINK" not in aggregates
    legend = _svg_text(tmp_path / "site" / "figures" / "PointNav-OOS-score.svg")
    assert f"{HOSTILE} (n=2)" in legend and "_hidden (n=2)" in legend  # a leading _ is not dropped
    assert html.escape(HOSTILE) in site.read_text()


def test_a_bad_record_is_named_at_build_instead_of_blocking_it(rec, tmp_path, capsys):
    store = tmp_path / "results"
    write_record(rec("good", 0, [10.0]), store)
    (store / "broken.json").write_text("{not json")
    (store / "deep.json").write_text("[" * 100_000 + "]" * 100_000)
    (store / "latin1.json").write_bytes(b'{"method": "caf\xe9"}')
    assert main(["leaderboard", "build", str(store), "--out", str(tmp_path / "site"), "--reps", "10"]) == 0
    err = capsys.readouterr().err
    for name in ("broken.json", "deep.json", "latin1.json"):
        assert f"left out {store / name}: not a readable JSON file" in err
    page = (tmp_path / "site" / "index.html").read_text()
    assert "Record files left out (3)" in page and "good" in page and "Traceback" not in err
    assert main(["leaderboard", "validate", str(store / "deep.json"), str(store / "latin1.json")]) == 1
    err = capsys.readouterr().err
    assert "deep.json: not a readable JSON file (nested too deeply)" in err and "latin1.json: not a readable" in err


def test_a_killed_builds_temporary_directory_is_removed_by_the_next_build(store, tmp_path):
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".site.build-{int(dead.stdout)}-abc123"
    stale.mkdir()
    (stale / "index.html").write_text("half a page")
    running = tmp_path / f".site.build-{os.getpid()}-def456"  # a build still running in this process: kept
    running.mkdir()
    build(store, tmp_path / "site", reps=10)
    assert not stale.exists() and running.exists()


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
    headline, variants = styles.split_methods(frame.query("suite == 'PointNav-OOS'")["method"])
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


def test_the_style_map_gives_each_family_a_colour_and_each_variant_a_line_style(known_methods):
    assert set(styles.KNOWN) == {*known_methods, "oracle", "scripted-searcher"}
    for method in styles.KNOWN:
        assert styles.style_of(method) == styles.KNOWN[method]
    combos = [(s.color, s.linestyle) for s in styles.KNOWN.values()]
    assert len(set(combos)) == len(combos)
    assert styles.style_of("rl2-sac").color != styles.style_of("diametr-adapt").color  # the main comparison
    main = ("rl2-sac", "varibad", "hyperx", "diametr-adapt")
    assert len({styles.style_of(m).color for m in main}) == 4  # four families, four colours, all solid
    assert {styles.style_of(m).linestyle for m in main} == {"-"}
    assert {styles.style_of(m).color for m in known_methods if m.startswith("rl2")} == {styles.OKABE_ITO["blue"]}
    okabe_ito = set(styles.OKABE_ITO.values())
    assert all(styles.style_of(m).color in okabe_ito for m in known_methods)
    for ref in ("oracle", "scripted-searcher"):  # grey (r = g = b), dashed
        color, ls = styles.style_of(ref).color, styles.style_of(ref).linestyle
        assert color[1:3] == color[3:5] == color[5:7] and color not in okabe_ito and ls != "-"


def test_users_agents_get_deterministic_styles_apart_from_the_known_ones_and_from_each_other():
    known = {(s.color, s.linestyle) for s in styles.KNOWN.values()}
    users = [f"agent-{i}" for i in range(400)]
    assert all((styles.style_of(u).color, styles.style_of(u).linestyle) not in known for u in users)
    assert [styles.style_of(u) for u in users] == [styles.style_of(u) for u in users]
    # two names that hash to the same colour and line style are drawn apart when they meet
    by_combo = {}
    for u in users:
        by_combo.setdefault((styles.style_of(u).color, styles.style_of(u).linestyle), []).append(u)
    twins = next(names for names in by_combo.values() if len(names) > 1)[:2]
    assert styles.style_of(twins[0]).color == styles.style_of(twins[1]).color
    pair = styles.palette(twins)
    assert (pair[twins[0]].color, pair[twins[0]].linestyle) != (pair[twins[1]].color, pair[twins[1]].linestyle)
    everyone = styles.palette([*users, *styles.KNOWN])
    combos = [(s.color, s.linestyle) for s in everyone.values()]
    assert len(set(combos)) == len(combos) == 400 + len(styles.KNOWN)
    assert all(everyone[m] == styles.KNOWN[m] for m in styles.KNOWN)  # known methods never move


def test_performance_profile_by_hand():
    scores = np.array([[0.0, 0.5], [1.0, 1.0]])  # 2 runs x 2 tasks
    assert performance_profile(scores, np.array([-1.0, 0.0, 0.5, 0.99, 1.0])).tolist() == [1.0, 0.75, 0.5, 0.5, 0.0]
