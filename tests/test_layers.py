"""The library's layering, read from the source: what may import what, and no cycles."""

from __future__ import annotations

import ast
from pathlib import Path

from tests.helpers.project import ROOT

LIBRARY = ROOT / "dcur_ros"


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _imports(path: Path) -> set[str]:
    """Every module that `path` imports, at top level or inside functions."""
    tree = ast.parse(path.read_text())
    found: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found.add(node.module)
            found.update(f"{node.module}.{alias.name}" for alias in node.names)
    return found


def _library_modules() -> dict[str, set[str]]:
    return {_module_name(path): _imports(path) for path in LIBRARY.rglob("*.py")}


def test_the_library_never_imports_rclpy_or_the_nodes():
    for module, imports in _library_modules().items():
        bad = sorted(name for name in imports
                     if name.split(".")[0] in ("rclpy", "dcur_nodes", "nodes", "dcur_interfaces"))
        assert not bad, f"{module} imports {bad}"


def test_nothing_below_the_cli_imports_it():
    for module, imports in _library_modules().items():
        if module.startswith("dcur_ros.cli"):
            continue
        bad = sorted(name for name in imports if name.startswith("dcur_ros.cli"))
        assert not bad, f"{module} imports the CLI: {bad}"


def test_the_nodes_do_not_import_the_cli():
    for path in (ROOT / "nodes" / "dcur_nodes").rglob("*.py"):
        bad = sorted(name for name in _imports(path) if name.startswith("dcur_ros.cli"))
        assert not bad, f"{path.name} imports the CLI: {bad}"


def test_no_import_cycles_between_library_modules():
    modules = _library_modules()
    graph = {module: {name for name in imports if name in modules and name != module}
             for module, imports in modules.items()}
    # A package's __init__ re-exporting its own submodules is not a cycle of the design.
    for module in graph:
        graph[module] = {name for name in graph[module] if not module.startswith(name + ".")}
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(module: str) -> None:
        state[module] = 1
        stack.append(module)
        for name in sorted(graph[module]):
            if state.get(name) == 1:
                cycle = [*stack[stack.index(name):], name]
                raise AssertionError("import cycle: " + " -> ".join(cycle))
            if name not in state:
                visit(name)
        stack.pop()
        state[module] = 2

    for module in sorted(graph):
        if module not in state:
            visit(module)


def test_the_library_is_grouped_by_layer():
    for package in ("cli", "launch", "results", "appendix", "algos", "bag", "deploy", "render"):
        assert (LIBRARY / package / "__init__.py").exists(), package
    top_level = {path.stem for path in LIBRARY.glob("*.py")}
    assert not {name for name in top_level if name.startswith("cli")}, "CLI modules live in dcur_ros/cli/"


def test_every_library_package_is_in_the_wheel():
    import tomllib

    listed = set(tomllib.loads((ROOT / "pyproject.toml").read_text())["tool"]["setuptools"]["packages"])
    packages = {_module_name(path.parent / "__init__.py") for path in LIBRARY.rglob("__init__.py")}
    missing = sorted(packages - listed)
    assert not missing, f"add {missing} to [tool.setuptools] packages in pyproject.toml"
