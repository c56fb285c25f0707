"""The examples users read must run: README's Python blocks and the docstring examples."""

import doctest
import importlib
import pathlib
import re

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
README_BLOCKS = re.findall(r"```python\n(.*?)```", (ROOT / "README.md").read_text(), re.S)


@pytest.mark.parametrize("block", README_BLOCKS, ids=[f"block{i}" for i in range(len(README_BLOCKS))])
def test_readme_python_blocks_run(block):
    namespace: dict = {}
    exec(compile(block, "README.md", "exec"), namespace)
    if "select_member" in block:
        assert namespace["result"].chosen == 2  # what the README says


@pytest.mark.parametrize("module", ["shiftbench.distributions", "shiftbench.suites"])
def test_docstring_examples_run(module):
    result = doctest.testmod(importlib.import_module(module))
    assert result.attempted > 0 and result.failed == 0


def test_the_committed_leaderboard_links_only_files_it_has():
    site = ROOT / "docs" / "leaderboard"
    page = (site / "index.html").read_text()
    links = re.findall(r'(?:src|href)="([^"#:]+)"', page)
    assert len(links) > 10
    assert [link for link in links if not (site / link).is_file()] == []
    tables = sorted(path.name for path in (site / "tables").glob("*.md"))
    assert len(tables) >= 5 and "overall.md" in tables
    readme = (ROOT / "README.md").read_text()
    assert [name for name in tables if f"(docs/leaderboard/tables/{name})" not in readme] == []  # each linked


def test_every_name_the_readme_layout_points_to_exists():
    """The Layout section's ``package.module.Name`` pointers resolve: a rename must update the map."""
    import importlib

    text = (ROOT / "README.md").read_text()
    layout = text[text.index("## Layout") : text.index("## Benchmarks")]
    packages = ("shiftbench", "baselines", "diametr", "leaderboard", "shiftbench_app")
    names = [n for n in re.findall(r"`([a-z_]+(?:\.[A-Za-z_0-9]+)+)`", layout) if n.split(".")[0] in packages]
    assert len(names) >= 15
    for dotted in names:
        parts = dotted.split(".")
        for cut in range(len(parts), 0, -1):  # the longest importable module, then attributes
            try:
                obj = importlib.import_module(".".join(parts[:cut]))
            except ModuleNotFoundError:
                continue
            for attribute in parts[cut:]:
                assert hasattr(obj, attribute), f"README Layout: {dotted} does not exist"
                obj = getattr(obj, attribute)
            break
        else:
            raise AssertionError(f"README Layout: no module of {dotted}")


def test_every_pointer_to_the_measurements_names_a_section():
    """A default's docstring points to ``docs/measurements.md#name``: that section must exist (and each be used)."""
    sections = set(re.findall(r"^## ([a-z0-9-]+)$", (ROOT / "docs" / "measurements.md").read_text(), re.M))
    pointers = set()
    for package in ("shiftbench", "baselines", "diametr", "leaderboard", "shiftbench_app"):
        for path in (ROOT / package).rglob("*.py"):
            pointers |= set(re.findall(r"docs/measurements\.md#([a-z0-9-]+)", path.read_text()))
    assert pointers and pointers <= sections, sorted(pointers - sections)
    assert sections <= pointers, f"sections nothing points to: {sorted(sections - pointers)}"
