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
    return page.eval_on_selector_all(f"#{table} tbody tr", "rows => rows.map(r => r.cells[0].textContent)")


def test_the_page_renders_sorts_loads_its_figures_and_shows_scripts_as_text(store, tmp_path, browser):
    index = build(store, tmp_path / "site", reps=50)
    page = browser.new_page()
    errors = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    page.goto(index.as_uri())

    script = "<script>window.pwned=1</script>"
    # one table per suite (+ overall + P(improve)), a row per method
    assert page.locator("#table-PointNav-OOS tbody tr").count() == 4  # rl2-sac, diametr-adapt, <script>, oracle
    assert page.locator("#table-WindNav-OOS tbody tr").count() == 2
    # overall: train and test-0 have an oracle on both suites, and only rl2-sac is on both; test-1.. on one suite
    overall = dict(
        page.eval_on_selector_all(
            "#table-overall tbody tr", "rows => rows.map(r => [r.cells[0].textContent, r.cells[2].textContent])"
        )
    )
    assert set(overall) == {"rl2-sac", "diametr-adapt", script}
    assert overall["diametr-adapt"] == overall[script] == "" and overall["rl2-sac"].startswith("0.")
    assert page.locator("#table-PointNav-OOS thead th").count() == 2 + 6 + 1  # method, seeds, 6 splits, provenance

    # a method named like a script is text, and it did not run
    assert script in methods(page, "table-PointNav-OOS")
    assert page.evaluate("typeof window.pwned") == "undefined"

    # sorting by a column reorders the rows by that column's values, and a second click reverses them
    column = page.locator("#table-PointNav-OOS thead th", has_text="test-4")
    column.click()
    values = page.eval_on_selector_all(
        "#table-PointNav-OOS tbody tr", "rows => rows.map(r => parseFloat(r.cells[7].dataset.value))"
    )
    assert values == sorted(values, reverse=True) and methods(page, "table-PointNav-OOS")[0] == "oracle"
    assert column.get_attribute("aria-sort") == "descending"
    column.click()
    assert methods(page, "table-PointNav-OOS")[-1] == "oracle"
    page.locator("#table-PointNav-OOS thead th", has_text="method").click()
    assert methods(page, "table-PointNav-OOS") == sorted(methods(page, "table-PointNav-OOS"), reverse=True)

    # every figure loads
    images = page.locator("img")
    assert images.count() >= 4
    widths = page.eval_on_selector_all("img", "imgs => imgs.map(i => i.complete ? i.naturalWidth : 0)")
    assert all(w > 100 for w in widths), widths
    assert errors == []
    page.close()
