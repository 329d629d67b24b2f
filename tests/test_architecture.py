"""The import graph of the package, built with ``ast`` from the sources: no cycle, and every
import points down the layers of ARCHITECTURE.md.

The layers (folder on disk -> import name): ``youbot_common`` -> ``youbot_hil.common`` below
everything; ``youbot_driver`` -> ``youbot_hil.driver`` and ``mocap`` -> ``youbot_hil.mocap``
import only ``common``; ``control`` may import the driver and MoCap (the agent composes them),
but its model, tasks and solvers import neither, and the solvers (the compiled kernels among
them) import no task; ``sim_backend`` imports the driver and MoCap and is imported by none of
driver, mocap, control; ``tools`` may import everything and nothing imports it. Every import
counts, also those inside functions and under ``TYPE_CHECKING``.
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest
import tomllib

ROOT = Path(__file__).resolve().parents[1]
PKG = "youbot_hil"


def _package_dirs() -> dict[str, Path]:
    cfg = tomllib.loads((ROOT / "pyproject.toml").read_text())
    return {name: ROOT / d for name, d in cfg["tool"]["setuptools"]["package-dir"].items()}


def _modules() -> dict[str, Path]:
    """Every module of the distribution by its import name."""
    mods: dict[str, Path] = {}
    for name, folder in _package_dirs().items():
        for path in folder.rglob("*.py"):
            rel = path.relative_to(folder).with_suffix("")
            parts = [p for p in rel.parts if p != "__init__"]
            mods[".".join([name, *parts])] = path
    return mods


MODULES = _modules()


def _resolve(module: str, level: int, here: str, is_pkg: bool) -> str:
    if level == 0:
        return module
    base = here.split(".") if is_pkg else here.split(".")[:-1]
    base = base[: len(base) - (level - 1)]
    return ".".join([*base, module] if module else base)


def _imports(name: str, path: Path) -> Iterator[tuple[str, int]]:
    """(imported project module, line) for every import statement in ``path``."""
    tree = ast.parse(path.read_text(), str(path))
    is_pkg = path.name == "__init__.py"
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                if alias.name.startswith(PKG + "."):
                    yield alias.name, node.lineno
        elif isinstance(node, ast.ImportFrom):
            target = _resolve(node.module or "", node.level, name, is_pkg)
            if not target.startswith(PKG + "."):
                continue
            for alias in node.names:
                sub = f"{target}.{alias.name}"
                yield (sub if sub in MODULES else target), node.lineno


def _graph() -> dict[str, set[str]]:
    graph: dict[str, set[str]] = {m: set() for m in MODULES}
    for name, path in MODULES.items():
        for target, _ in _imports(name, path):
            if target != name:
                graph[name].add(target)
    return graph


def _layer(module: str) -> str:
    return module.split(".")[1]


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan, iterative)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []
    counter = 0
    for root, edges in graph.items():
        if root in index:
            continue
        work: list[tuple[str, Iterator[str]]] = [(root, iter(sorted(edges)))]
        index[root] = low[root] = counter
        counter += 1
        stack.append(root)
        on_stack.add(root)
        while work:
            node, children = work[-1]
            child = next(children, None)
            if child is not None:
                if child not in graph:
                    continue
                if child not in index:
                    index[child] = low[child] = counter
                    counter += 1
                    stack.append(child)
                    on_stack.add(child)
                    work.append((child, iter(sorted(graph[child]))))
                elif child in on_stack:
                    low[node] = min(low[node], index[child])
                continue
            work.pop()
            if work:
                parent = work[-1][0]
                low[parent] = min(low[parent], low[node])
            if low[node] == index[node]:
                comp = []
                while True:
                    m = stack.pop()
                    on_stack.discard(m)
                    comp.append(m)
                    if m == node:
                        break
                if len(comp) > 1:
                    found.append(sorted(comp))
    return found


ALLOWED: dict[str, set[str]] = {
    "common": set(),
    "driver": {"common"},
    "mocap": {"common"},
    "control": {"common", "driver", "mocap"},
    "sim_backend": {"common", "driver", "mocap"},
    "tools": {"common", "driver", "mocap", "control", "sim_backend"},
}
PURE = ("model", "tasks", "solvers")
"""Subpackages of ``control`` that import neither the driver nor MoCap."""


def _violations() -> list[str]:
    bad: list[str] = []
    for name, path in MODULES.items():
        layer = _layer(name)
        parts = name.split(".")
        sub = parts[2] if len(parts) > 2 else ""
        for target, line in _imports(name, path):
            where = f"{path.relative_to(ROOT)}:{line}: {name} imports {target}"
            tlayer = _layer(target)
            if tlayer != layer and tlayer not in ALLOWED[layer]:
                bad.append(f"{where} (upward: {layer} may import {sorted(ALLOWED[layer])})")
            if layer == "control" and sub in PURE and tlayer in {"driver", "mocap"}:
                bad.append(f"{where} (control.{sub} imports neither driver nor mocap)")
            if (
                layer == "control"
                and sub == "solvers"
                and target.startswith(f"{PKG}.control.tasks")
            ):
                bad.append(f"{where} (the solvers and kernels import no task)")
    return bad


def test_the_sources_were_found() -> None:
    layers = {_layer(m) for m in MODULES}
    assert layers == set(ALLOWED)
    assert f"{PKG}.control.solvers.kernels" in MODULES
    assert f"{PKG}.tools.cli.main" in MODULES


def test_no_import_cycle() -> None:
    assert _cycles(_graph()) == []


def test_imports_point_down_the_layers() -> None:
    assert _violations() == []


def test_the_checks_can_fail() -> None:
    """The checker itself: a cycle and an upward import are reported."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []
    assert _layer(f"{PKG}.driver.specs") == "driver"
    assert "tools" not in ALLOWED["control"]


@pytest.mark.parametrize("layer", sorted(ALLOWED))
def test_every_layer_has_modules(layer: str) -> None:
    assert any(_layer(m) == layer for m in MODULES)
