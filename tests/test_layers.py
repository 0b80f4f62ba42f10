"""The package's dependency rule (docs/architecture.md): layers import downwards only, and no
import cycle exists anywhere, function-level imports included."""

from __future__ import annotations

import ast
from functools import cache
from pathlib import Path

import pytest

SRC = Path(__file__).resolve().parents[1] / "src"

# Top to bottom. A module may import from its own package and from packages in lower layers;
# packages in one layer never import each other. The root package (the public API) may import
# anything and is imported by nothing inside the package.
LAYERS: tuple[tuple[str, ...], ...] = (
    ("__main__",),  # python -m pivot_vlm
    ("cli", "client"),  # entry points: argument parsing and I/O; the HTTP API's client
    ("web",),  # the web demo (Gradio), served by the server
    ("server",),  # the HTTP API: requests, runs, shared models
    ("embodied",),  # policies and experiments in worlds
    ("evaluation",),  # datasets × configurations → results, tables, the arrow study
    ("datasets", "worlds"),  # examples with ground truth; MuJoCo environments
    ("engine",),  # the PIVOT loop: config, optimizer, runner
    ("baselines",),  # direct pointing
    ("prompting",),  # images, marks drawn, prompt templates and messages
    ("vlm",),  # the VLM protocol, providers, simulator, wrappers
    ("trace", "spaces", "judges", "parsing", "hub"),
    ("camera", "marks", "usage", "validation"),
    ("errors",),
)
LAYER = {package: depth for depth, group in enumerate(LAYERS) for package in group}


def _modules() -> dict[str, Path]:
    found = {}
    for path in (SRC / "pivot_vlm").rglob("*.py"):
        parts = list(path.relative_to(SRC).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        found[".".join(parts)] = path
    return found


MODULES = _modules()


def _imports(name: str, path: Path) -> set[str]:
    """The package's modules that importing ``name`` runs, at any level of its code: each
    module named and its enclosing packages (whose ``__init__`` runs first), except its own
    packages (a package's ``__init__`` importing its members is not a cycle)."""
    named = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.ImportFrom) and node.level:
            raise AssertionError(f"{name}: relative import (the package imports absolutely)")
        if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pivot_vlm"):
            for alias in node.names:
                member = f"{node.module}.{alias.name}"
                named.add(member if member in MODULES else node.module)
        elif isinstance(node, ast.Import):
            named |= {a.name for a in node.names if a.name.startswith("pivot_vlm")}
    ancestors = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 1)}
    out = set()
    for module in named:
        parts = module.split(".")
        out |= {".".join(parts[:i]) for i in range(2, len(parts) + 1)}
    return {m for m in out if m in MODULES and m != name and m not in ancestors}


@cache
def _graph() -> dict[str, set[str]]:
    """Each module → the package's modules importing it runs (parsed when first asked, not
    at collection: each test worker collects this file)."""
    return {name: _imports(name, path) for name, path in MODULES.items()}


def _package(module: str) -> str:
    return module.split(".")[1]


def test_every_package_has_a_layer() -> None:
    packages = {_package(m) for m in MODULES if m != "pivot_vlm"}
    assert packages <= set(LAYER), f"add to LAYERS: {sorted(packages - set(LAYER))}"


@pytest.mark.parametrize("module", sorted(MODULES))
def test_imports_go_down_the_layers(module: str) -> None:
    if module == "pivot_vlm":
        return
    here = LAYER[_package(module)]
    wrong = []
    for target in sorted(_graph()[module]):
        if target == "pivot_vlm":
            wrong.append(f"{target} (the public API is imported by users, not by the package)")
        elif _package(target) != _package(module) and LAYER[_package(target)] <= here:
            wrong.append(target)
    assert not wrong, f"{module} imports from its own layer or above: {wrong}"


def test_no_import_cycles() -> None:
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    cycles = []
    graph = _graph()

    def visit(v: str) -> None:  # Tarjan's strongly connected components
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in graph[v]:
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    assert not cycles, f"import cycles: {cycles}"


def test_the_rule_sees_lazy_imports(tmp_path: Path) -> None:
    path = tmp_path / "probe.py"
    path.write_text("def f():\n    from pivot_vlm.cli.app import main\n    return main\n")
    assert "pivot_vlm.cli.app" in _imports("pivot_vlm.engine.probe", path)
    assert "pivot_vlm.cli" in _imports("pivot_vlm.engine.probe", path)  # its __init__ runs


def test_no_module_imports_another_modules_private_names() -> None:
    private = []
    for name, path in MODULES.items():
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("pivot_vlm"):
                private += [
                    f"{name}: {node.module}.{a.name}" for a in node.names if a.name[0] == "_"
                ]
    assert not private
