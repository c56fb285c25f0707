"""The built page in a real browser: Debian's headless Chromium, driven by Playwright (.ci/run installs both).

Off CI the test is skipped when /usr/bin/chromium is missing (``apt-get install chromium``); on CI it fails.
"""

import os
import pathlib

import pytest

from leaderboard.site import build

CHROMIUM = pathlib.Path(os.environ.get("SHIFTBENCH_CHROMIUM", "/usr/bin/chromium"))

if not CHROMIUM.exists():
    if os.environ.get("CI"):
        raise RuntimeError(f"{CHROMIUM} is missing on CI: .ci/run must install Debian's chromium package")
    pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)", allow_module_level=True)

sync_api = pytest.importorskip("playwright.sync_api")


@pytest.fixture(scope="module")
def browser():
    with sync_api.sync_playwright() as p:
        # --no-sandbox: CI runs as root, where Chromium's sandbox cannot start.
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=["--no-sandbox"])
        yield b
        b.close()


def methods(page, table):
    """The method names of a table's rows, top to bottom."""
    return page.eval_on_selector_all(
        f"#{table} tbody tr", "rows => rows.map(r => r.querySelector('td.method').textContent)"
    )


def test_the_page_renders_sorts_loads_its_figures_and_shows_scripts_as_text(store, tmp_path, browser):
    index = build(store, tmp_path / "site", reps=50)
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(index.as_uri())

    script = "<script>window.pwned=1</script>"
    # one table per suite (+ overall + P(improve)), a row per method
    assert page.locator("#table-PointNav-OOS-v0 tbody tr").count() == 4  # rl2-sac, diametr-adapt, <script>, oracle
    assert page.locator("#table-WindNav-OOS-v1 tbody tr").count() == 2
    # overall: train and test-0 have an oracle on both suites, and only rl2-sac is on both; test-1.. on one suite
    overall = dict(
        page.eval_on_selector_all(
            "#table-overall tbody tr", "rows => rows.map(r => [r.cells[1].textContent, r.cells[3].textContent])"
        )
    )
    assert set(overall) == {"rl2-sac", "diametr-adapt", script}
    assert overall["diametr-adapt"] == overall[script] == "" and overall["rl2-sac"].startswith("0.")
    # rank, method, seeds, 6 splits, overall, provenance
    assert page.locator("#table-PointNav-OOS-v0 thead th").count() == 3 + 6 + 1 + 1

    # a method named like a script is text, and it did not run
    assert script in methods(page, "table-PointNav-OOS-v0")
    assert page.evaluate("typeof window.pwned") == "undefined"

    # sorting by a column reorders the rows by that column's values, a second click reverses them, and the
    # references stay last either way
    column = page.locator("#table-PointNav-OOS-v0 thead th", has_text="test-4")
    column.click()
    values = page.eval_on_selector_all(
        "#table-PointNav-OOS-v0 tbody tr", "rows => rows.map(r => parseFloat(r.cells[8].dataset.value))"
    )
    assert values[:-1] == sorted(values[:-1], reverse=True) and methods(page, "table-PointNav-OOS-v0")[-1] == "oracle"
    assert column.get_attribute("aria-sort") == "descending"
    column.click()
    values = page.eval_on_selector_all(
        "#table-PointNav-OOS-v0 tbody tr", "rows => rows.map(r => parseFloat(r.cells[8].dataset.value))"
    )
    assert values[:-1] == sorted(values[:-1]) and methods(page, "table-PointNav-OOS-v0")[-1] == "oracle"
    page.locator("#table-PointNav-OOS-v0 thead th", has_text="method").click()
    competing = methods(page, "table-PointNav-OOS-v0")[:-1]
    assert competing == sorted(competing, reverse=True)

    # every figure loads
    images = page.locator("img")
    assert images.count() >= 4
    widths = page.eval_on_selector_all("img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)")
    assert all(w > 100 for w in widths), widths
    assert errors == []
    page.close()


REFERENCES = ("oracle", "scripted-searcher")


def test_every_sort_of_every_table_keeps_the_references_last(board_store, tmp_path, browser):
    index = build(board_store, tmp_path / "site", reps=20)
    page = browser.new_page()
    page.goto(index.as_uri())
    tables = page.eval_on_selector_all("table.board", "ts => ts.map(t => t.id)")
    assert {"table-overall", "table-PointNav-OOS-v0", "table-WindNav-OOS-v1", "improve-PointNav-OOS-v0"} <= set(tables)
    for table in tables:
        before = methods(page, table)
        refs = [m for m in before if m in REFERENCES]
        assert before[len(before) - len(refs) :] == refs  # as built
        for i in range(page.locator(f"#{table} thead th").count()):
            header = page.locator(f"#{table} thead th").nth(i)
            for direction in ("descending", "ascending"):
                header.click()
                assert header.get_attribute("aria-sort") == direction
                rows = methods(page, table)
                assert sorted(rows) == sorted(before), (table, i)  # the same rows
                assert rows[len(rows) - len(refs) :] == refs, (table, i, direction)
    page.close()


def test_the_page_fits_its_window_from_phone_to_desktop(board_store, tmp_path, browser):
    index = build(board_store, tmp_path / "site", reps=20)
    shots = pathlib.Path(os.environ.get("SHIFTBENCH_SCREENSHOTS") or tmp_path / "screenshots")
    shots.mkdir(parents=True, exist_ok=True)
    for width in (390, 1024, 1920):
        page = browser.new_page(viewport={"width": width, "height": 900})
        page.goto(index.as_uri())
        page.wait_for_load_state("load")
        page.screenshot(path=str(shots / f"leaderboard-{width}.png"), full_page=True)
        scroll, inner = page.evaluate("[document.documentElement.scrollWidth, window.innerWidth]")
        assert scroll <= inner, f"the page is {scroll} px wide in a {inner} px window"
        # a table wider than the window scrolls inside its own box, and the provenance wraps
        boxes = page.eval_on_selector_all(
            "div.scroll", "ds => ds.map(d => [getComputedStyle(d).overflowX, d.getBoundingClientRect().right])"
        )
        assert boxes and all(overflow == "auto" and right <= inner for overflow, right in boxes)
        assert page.eval_on_selector("td.prov", "td => getComputedStyle(td).whiteSpace") == "normal"
        page.close()
