"""The package layout: no module reaches into another package's private names, and no module is too long.

The packages form one chain, ``shiftbench <- baselines <- diametr <- leaderboard <- shiftbench_app``: each imports
only the packages before it, and uses them through their public names only. The scan reads every module's source
(``ast``), and the benchmark scripts', and finds:

- ``from A.x import _y`` and imports of a private module ``A._x`` of another package ``A``;
- attribute chains on a module or object imported from another package, ``A.x._y`` or ``alias._y``;
- a class that subclasses another package's class and overrides its private methods, or reads or writes its
  private attributes (``self._x``, ``super()._x``), instead of using a public hook.

An object another package returns (``envs = make(...); envs._x``) is beyond what the scan can see.
"""

from __future__ import annotations

import ast
import importlib
import inspect
import pathlib
import textwrap

import pytest

ROOT = pathlib.Path(__file__).resolve().parents[1]
PACKAGES = ("shiftbench", "baselines", "diametr", "leaderboard", "shiftbench_app")
#: The most lines a module of the packages may have.
MAX_LINES = 500


def _sources(root: pathlib.Path = ROOT) -> list[tuple[str, pathlib.Path]]:
    """``(package, path)`` of every module of the packages and of every benchmark script."""
    found = [(p, path) for p in PACKAGES for path in sorted((root / p).rglob("*.py"))]
    return found + [("benchmarks", path) for path in sorted((root / "benchmarks").glob("*.py"))]


def _private(name: str) -> bool:
    return name.startswith("_") and not (name.startswith("__") and name.endswith("__"))


def _foreign(dotted: str, package: str) -> bool:
    """Whether ``dotted`` (a module or an object's import path) belongs to another of the packages."""
    root = dotted.split(".")[0]
    return root in PACKAGES and root != package


def _bindings(tree: ast.Module) -> dict[str, str]:
    """Local name -> the dotted path it was imported as, for every import in the module (top level or not)."""
    names: dict[str, str] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.asname:
                    names[alias.asname] = alias.name
                else:
                    names[alias.name.split(".")[0]] = alias.name.split(".")[0]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            for alias in node.names:
                names[alias.asname or alias.name] = f"{node.module}.{alias.name}"
    return names


def _chain(node: ast.Attribute) -> tuple[ast.expr, list[str]]:
    """The base of an attribute chain and its attributes in order: ``a.b.c`` -> ``(Name a, ["b", "c"])``."""
    attrs = []
    while isinstance(node, ast.Attribute):
        attrs.append(node.attr)
        node = node.value
    return node, attrs[::-1]


def _import_violations(tree: ast.Module, package: str) -> list[str]:
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom) and node.module and node.level == 0 and _foreign(node.module, package):
            for part in node.module.split("."):
                if _private(part):
                    found.append(f"line {node.lineno}: from {node.module} import (a private module)")
            for alias in node.names:
                if _private(alias.name):
                    found.append(f"line {node.lineno}: from {node.module} import {alias.name}")
        elif isinstance(node, ast.Import):
            for alias in node.names:
                if _foreign(alias.name, package) and any(_private(p) for p in alias.name.split(".")):
                    found.append(f"line {node.lineno}: import {alias.name}")
    return found


def _attribute_violations(tree: ast.Module, package: str) -> list[str]:
    names, found = _bindings(tree), []
    for node in ast.walk(tree):
        if not isinstance(node, ast.Attribute) or isinstance(getattr(node, "_parent", None), ast.Attribute):
            continue
        base, attrs = _chain(node)
        if isinstance(base, ast.Name) and _foreign(names.get(base.id, ""), package):
            private = [a for a in attrs if _private(a)]
            if private:
                found.append(f"line {node.lineno}: {base.id}.{'.'.join(attrs)} uses {private[0]}")
    return found


def _resolve(node: ast.expr, names: dict[str, str]):
    """The class a base-class expression names, when it was imported from one of the packages; else ``None``."""
    base, attrs = _chain(node) if isinstance(node, ast.Attribute) else (node, [])
    if not isinstance(base, ast.Name) or base.id not in names:
        return None
    dotted = ".".join([names[base.id], *attrs])
    module, _, name = dotted.rpartition(".")
    try:
        return getattr(importlib.import_module(module), name)
    except (ImportError, AttributeError):
        return None


def _private_names_of(cls: type, package: str) -> set[str]:
    """The private methods and attributes (``self._x``) of ``cls``'s bases from packages other than ``package``."""
    private: set[str] = set()
    for klass in inspect.getmro(cls):
        if not _foreign(klass.__module__, package):
            continue
        private |= {name for name in vars(klass) if _private(name)}
        tree = ast.parse(textwrap.dedent(inspect.getsource(klass)))
        for node in ast.walk(tree):
            if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and node.value.id == "self":
                if _private(node.attr):
                    private.add(node.attr)
    return private


def _subclass_violations(tree: ast.Module, package: str) -> list[str]:
    names, found = _bindings(tree), []
    for node in ast.walk(tree):
        if not isinstance(node, ast.ClassDef):
            continue
        bases = [b for b in (_resolve(e, names) for e in node.bases) if isinstance(b, type)]
        private = set().union(*(_private_names_of(b, package) for b in bases)) if bases else set()
        for child in ast.walk(node):
            if isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef)) and child.name in private:
                found.append(f"line {child.lineno}: {node.name} overrides {child.name}")
            elif isinstance(child, ast.Attribute) and child.attr in private:
                owner = child.value
                is_self = isinstance(owner, ast.Name) and owner.id == "self"
                is_super = isinstance(owner, ast.Call) and getattr(owner.func, "id", None) == "super"
                if is_self or is_super:
                    found.append(f"line {child.lineno}: {node.name} uses {child.attr} of its base")
    return found


def private_name_uses(root: pathlib.Path = ROOT) -> dict[str, list[str]]:
    """Per module (its path relative to ``root``), where it uses another package's private names."""
    report = {}
    for package, path in _sources(root):
        tree = ast.parse(path.read_text())
        for parent in ast.walk(tree):
            for child in ast.iter_child_nodes(parent):
                child._parent = parent  # so that an attribute chain is scanned once, from its outermost node
        found = _import_violations(tree, package) + _attribute_violations(tree, package)
        found += _subclass_violations(tree, package)
        if found:
            report[str(path.relative_to(root))] = sorted(set(found))
    return report


def test_no_module_uses_another_packages_private_names():
    assert private_name_uses() == {}


def test_the_scan_finds_each_kind_of_private_use(tmp_path):
    """A positive control: a fake package tree whose modules do each thing the scan looks for."""
    (tmp_path / "shiftbench").mkdir()
    for package in ("baselines", "diametr", "leaderboard"):
        (tmp_path / package).mkdir()
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "diametr" / "bad.py").write_text(
        textwrap.dedent(
            """
            import shiftbench.vector
            from shiftbench.envs import _canvas
            from shiftbench.distributions import _check_n
            from shiftbench.vector import NavVectorEnv
            from diametr import _ours  # its own package: allowed

            shiftbench.vector.NavVectorEnv._masked({}, None)

            class Sub(NavVectorEnv):
                def _start(self, rows, seeds, tasks):
                    super()._start(rows, seeds, tasks)
                    self._state[rows] = 0
                    self._mine = 1  # its own attribute: allowed
            """
        )
    )
    (found,) = private_name_uses(tmp_path).values()
    text = "\n".join(found)
    assert "from shiftbench.envs import _canvas" in text and "from shiftbench.distributions import _check_n" in text
    assert "shiftbench.vector.NavVectorEnv._masked uses _masked" in text
    assert "Sub overrides _start" in text and "uses _start of its base" in text and "uses _state of its base" in text
    assert "_ours" not in text and "_mine" not in text


MODULES = [path for package, path in _sources() if package in PACKAGES]


def upward_imports(root: pathlib.Path = ROOT) -> dict[str, list[str]]:
    """Per module of the packages, the packages it imports that come after its own in :data:`PACKAGES`."""
    report = {}
    for package, path in _sources(root):
        if package not in PACKAGES:
            continue
        imported = {dotted.split(".")[0] for dotted in _bindings(ast.parse(path.read_text())).values()}
        above = sorted(p for p in imported if p in PACKAGES and PACKAGES.index(p) > PACKAGES.index(package))
        if above:
            report[str(path.relative_to(root))] = above
    return report


def test_each_package_imports_only_the_packages_below_it(tmp_path):
    assert upward_imports() == {}
    for package in PACKAGES:  # a positive control: the scan sees an import of a package above
        (tmp_path / package).mkdir()
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "diametr" / "bad.py").write_text("import shiftbench\nfrom leaderboard.records import read_record\n")
    assert upward_imports(tmp_path) == {"diametr/bad.py": ["leaderboard"]}


@pytest.mark.parametrize("path", MODULES, ids=[str(path.relative_to(ROOT)) for path in MODULES])
def test_no_module_of_the_packages_is_longer_than_max_lines(path):
    assert len(path.read_text().splitlines()) <= MAX_LINES


#: Test files that span modules, with what they test.
CROSS_CUTTING = {
    "tests/test_docs.py": "the README's examples and pointers",
    "tests/test_layout.py": "this layout",
    "tests/test_packaging.py": "the installed distribution",
    "tests/shiftbench/test_fuzz.py": "every env's arguments, fuzzed",
    "tests/shiftbench/test_mujoco_envs.py": "the MuJoCo families of shiftbench.envs together",
    "tests/leaderboard/test_site_browser.py": "the page of leaderboard.site in a browser",
}


def unmirrored_tests(root: pathlib.Path = ROOT) -> list[str]:
    """Test files ``tests/<package>/.../test_<name>.py`` with no module or subpackage ``<package>/.../<name>``."""
    found = []
    for path in sorted((root / "tests").rglob("test_*.py")):
        rel = path.relative_to(root / "tests")
        name = rel.with_name(rel.name.removeprefix("test_")).with_suffix("")
        if (root / f"{name}.py").is_file() or (root / name).is_dir() or str(path.relative_to(root)) in CROSS_CUTTING:
            continue
        found.append(str(path.relative_to(root)))
    return found


def test_tests_mirror_the_modules(tmp_path):
    assert unmirrored_tests() == []
    (tmp_path / "tests" / "diametr").mkdir(parents=True)
    (tmp_path / "diametr").mkdir()
    (tmp_path / "diametr" / "member.py").write_text("")
    for name in ("test_member.py", "test_misc.py"):
        (tmp_path / "tests" / "diametr" / name).write_text("")
    assert unmirrored_tests(tmp_path) == ["tests/diametr/test_misc.py"]


#: Schedulers of our own that Ray replaces (baselines.scheduler): no module of the packages imports them.
HOME_MADE_SCHEDULERS = ("multiprocessing", "concurrent.futures")


def home_made_schedulers(root: pathlib.Path = ROOT) -> dict[str, list[str]]:
    """Per module of the packages, the process-pool modules it imports."""
    report = {}
    for package, path in _sources(root):
        if package not in PACKAGES:
            continue
        imported = _bindings(ast.parse(path.read_text())).values()
        found = sorted({m for m in HOME_MADE_SCHEDULERS for d in imported if d == m or d.startswith(m + ".")})
        if found:
            report[str(path.relative_to(root))] = found
    return report


def test_no_module_schedules_work_but_through_ray(tmp_path):
    assert home_made_schedulers() == {}
    for package in PACKAGES:
        (tmp_path / package).mkdir()
    (tmp_path / "benchmarks").mkdir()
    (tmp_path / "diametr" / "pool.py").write_text("import multiprocessing as mp\n")
    (tmp_path / "leaderboard" / "futures.py").write_text("from concurrent.futures import ProcessPoolExecutor\n")
    assert home_made_schedulers(tmp_path) == {
        "diametr/pool.py": ["multiprocessing"],
        "leaderboard/futures.py": ["concurrent.futures"],
    }
