"""The static site built from a results store: complete, escaped, rebuilt in place, and what it refuses.

The browser test of the page is test_site_browser.py.
"""

import json
import os
import re
import subprocess
import sys
import xml.etree.ElementTree as ET

import numpy as np
import pandas as pd
import pytest

import shiftbench
from leaderboard.site import MARKER, SiteError, build
from leaderboard.store import read_store, write_record
from shiftbench_app.cli import main

PNG = b"\x89PNG\r\n\x1a\n"


def _svg_text(path):
    return " ".join(t.text or "" for t in ET.parse(path).iter() if t.tag.endswith("text")) or path.read_text()


def test_the_site_is_complete_escaped_and_rebuilt_in_place(store, tmp_path):
    site = tmp_path / "site"
    index = build(store, site, reps=50)
    page = index.read_text()
    assert "<script>window.pwned=1</script>" not in page
    assert "&lt;script&gt;window.pwned=1&lt;/script&gt;" in page
    assert page.count("<script>") == 1  # the page's own sorting script only
    for name in (
        "PointNav-OOS-v0-score.png",
        "PointNav-OOS-v0-variants.png",  # the method named like a script is not in the main comparison
        "PointNav-OOS-v0-adaptation.svg",
        "PointNav-OOS-v0-epsilon.png",
        "normalized-iqm.png",  # rliable's plots
        "performance-profiles.png",
        "improvement.png",
    ):
        assert (site / "figures" / name).is_file() and f"figures/{name}" in page
    assert not (site / "figures" / "WindNav-OOS-v1-variants.png").exists()  # rl2-sac and the oracle only
    for name in ("PointNav-OOS-v0.md", "PointNav-OOS-v0.csv", "WindNav-OOS-v1.csv", "overall.md"):
        assert (site / "tables" / name).is_file()
    normalized = pd.read_csv(site / "normalized.csv")
    assert set(normalized["scope"]) == {"PointNav-OOS-v0", "WindNav-OOS-v1", "overall"}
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
    from leaderboard.store import write_record

    other = tmp_path / "other"
    write_record(rec("my-agent", 0, [10.0, 20.0]), other)
    index = build([store, other], tmp_path / "both", reps=20)
    assert "my-agent" in index.read_text()
    twin = next(store.glob("PointNav-OOS-v0__train__rl2-sac__seed0.json"))
    (other / twin.name).write_text(twin.read_text())
    with pytest.raises(
        SiteError, match=r"\(PointNav-OOS-v0, train, rl2-sac, seed 0\) has a record in both .*results and .*other"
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
    md = (tmp_path / "site" / "tables" / "PointNav-OOS-v0.md").read_text()
    (row,) = [line for line in md.splitlines() if "HYPERLINK" in line]
    cells = re.split(r"(?<!\\)\|", row)
    assert _markdown_literal(cells[1].strip()) == HOSTILE
    with open(tmp_path / "site" / "tables" / "PointNav-OOS-v0.csv", newline="") as f:
        methods = [r["method"] for r in csv.DictReader(f)]
    assert "'" + HOSTILE in methods  # a spreadsheet shows it as text
    aggregates = (tmp_path / "site" / "aggregates.csv").read_text()
    assert "'=HYPERLINK" in aggregates and ",=HYPERLINK" not in aggregates
    legend = _svg_text(tmp_path / "site" / "figures" / "PointNav-OOS-v0-score.svg")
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


def test_records_of_one_suite_measured_on_two_definitions_of_it_are_refused(store, tmp_path, rec, capsys):
    """A record whose suite fingerprint differs from the others' of its suite stops the build, naming both."""
    from leaderboard.store import write_record

    other = tmp_path / "other"
    changed = rec("my-agent", 0, [10.0, 20.0]) | {"suite_fingerprint": "0123456789abcdef"}
    write_record(changed, other)
    assert main(["leaderboard", "build", str(store), str(other), "--out", str(tmp_path / "site"), "--reps", "20"]) == 2
    err = capsys.readouterr().err
    assert "records of PointNav-OOS-v0 were measured on two definitions of it" in err
    assert "0123456789abcdef (my-agent seed 0 on train)" in err
    assert shiftbench.suite("PointNav-OOS").fingerprint in err
    assert not (tmp_path / "site").exists()
