"""The jaxslam modules import each other without cycles.

Every `import` and `from ... import` of a jaxslam module counts, at module
level or inside a function (a lazy import hides a cycle, it does not remove
it). `from jaxslam.x import y` depends on the submodule jaxslam.x.y when
that is what y names, else on the package jaxslam.x, that is on its
__init__ (which imports whatever it re-exports).
"""

from __future__ import annotations

import ast
import importlib
import pkgutil
import types
from pathlib import Path

import jaxslam


def jaxslam_modules() -> dict[str, types.ModuleType]:
    """Every module under jaxslam, imported, by name."""
    names = ["jaxslam"] + [info.name for info in pkgutil.walk_packages(jaxslam.__path__, "jaxslam.")]
    return {name: importlib.import_module(name) for name in names}


def _absolute(name: str, is_package: bool, node: ast.ImportFrom) -> str:
    """The module a `from ... import` reads from, relative imports resolved against module `name`."""
    if not node.level:
        return node.module
    parts = name.split(".")
    parts = parts[: len(parts) - node.level + is_package]
    return ".".join(parts + ([node.module] if node.module else []))


def imported_modules(name: str, source: str, modules: dict[str, types.ModuleType]) -> set[str]:
    """The modules among `modules` (name -> imported module) that the source of module `name` imports anywhere."""
    found = set()
    for node in ast.walk(ast.parse(source)):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            parent = _absolute(name, hasattr(modules[name], "__path__"), node)
            for alias in node.names:
                sub = f"{parent}.{alias.name}"
                names_submodule = sub in modules and getattr(modules.get(parent), alias.name, None) is modules[sub]
                found.add(sub if names_submodule else parent)
    return {target for target in found if target in modules and target != name}


def import_graph() -> dict[str, set[str]]:
    """jaxslam module -> the jaxslam modules it imports."""
    modules = jaxslam_modules()
    return {name: imported_modules(name, Path(module.__file__).read_text(), modules) for name, module in modules.items()}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """A cycle [a, b, ..., a] of the directed graph (node -> successors), or None when it is acyclic."""
    on_path: dict[str, bool] = {}  # True while on the current path, False once finished
    path: list[str] = []

    def visit(node: str) -> list[str] | None:
        on_path[node] = True
        path.append(node)
        for nxt in sorted(graph.get(node, ())):
            if on_path.get(nxt):
                return path[path.index(nxt) :] + [nxt]
            if nxt not in on_path and (cycle := visit(nxt)):
                return cycle
        path.pop()
        on_path[node] = False
        return None

    for node in sorted(graph):
        if node not in on_path and (cycle := visit(node)):
            return cycle
    return None


def test_find_cycle_finds_cycles_and_only_cycles():
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": {"c", "d"}, "d": {"b"}}) == ["b", "d", "b"]
    assert find_cycle({"a": {"a"}}) == ["a", "a"]
    assert find_cycle({"a": {"b", "c"}, "b": {"c"}, "c": set()}) is None


def test_imported_modules_sees_lazy_relative_and_package_imports():
    modules = {name: types.ModuleType(name) for name in ("jaxslam", "jaxslam.a", "jaxslam.a.b", "jaxslam.a.c", "jaxslam.d", "jaxslam.e")}
    modules["jaxslam.a"].__path__ = []
    modules["jaxslam.a"].b = modules["jaxslam.a.b"]
    modules["jaxslam.a"].c = lambda: None  # the package re-exports a function named like its submodule c
    modules["jaxslam"].e = modules["jaxslam.e"]
    source = "import numpy\nfrom jaxslam.a import b, name\ndef f():\n    import jaxslam.d\n    from .c import x\n    from jaxslam import e\n"
    assert imported_modules("jaxslam.a.c", source, modules) == {"jaxslam.a", "jaxslam.a.b", "jaxslam.d", "jaxslam.e"}
    assert imported_modules("jaxslam.d", "from jaxslam.a import c\n", modules) == {"jaxslam.a"}
    assert imported_modules("jaxslam.a", "from . import b\nfrom .c import x\n", modules) == {"jaxslam.a.b", "jaxslam.a.c"}


def test_no_import_cycles():
    cycle = find_cycle(import_graph())
    assert cycle is None, "import cycle: " + " -> ".join(cycle)
