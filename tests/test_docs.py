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
