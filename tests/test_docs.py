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
    for table in ("PointNav-OOS", "PointNav-IS", "WindNav-OOS", "overall"):
        assert f"tables/{table}.md" in (ROOT / "README.md").read_text()
