"""The layer rule of docs/architecture.md, read from the code's own imports.

Data flows one way (frame -> grounding -> z_t -> policy -> command -> simulator); a package imports
only the packages below it. ``sim_service`` and ``grounding_service`` never import each other or
anything above them, not even inside a function; the packages above them are held to the rule at
module level (a function may import a heavier layer lazily only where the table allows it).
"""

from __future__ import annotations

import ast
from collections.abc import Iterator
from pathlib import Path

import pytest

from tests.conftest import REPO_ROOT

#: Package -> the first-party packages it may import (besides itself).
ALLOWED: dict[str, frozenset[str]] = {
    "services": frozenset(),
    "sim_service": frozenset({"services"}),
    "grounding_service": frozenset({"services"}),
    "control_client": frozenset({"services", "grounding_service", "sim_service"}),
    "training": frozenset({"services", "sim_service", "grounding_service", "control_client"}),
    "sgnav": frozenset({"services", "sim_service", "grounding_service", "control_client", "training"}),
}
#: Packages whose every import, lazy ones included, must keep to the rule.
STRICT_AT_EVERY_LEVEL: frozenset[str] = frozenset({"services", "sim_service", "grounding_service"})
#: Imports a package may make only inside functions (heavy or optional at runtime), never at module level.
LAZY_ONLY: dict[str, frozenset[str]] = {"control_client": frozenset({"sim_service"})}
FIRST_PARTY = frozenset(ALLOWED)


def _modules() -> Iterator[tuple[str, Path]]:
    for package in sorted(FIRST_PARTY):
        for path in sorted((REPO_ROOT / package).rglob("*.py")):
            parts = path.relative_to(REPO_ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            yield name, path


def _is_type_checking(node: ast.If) -> bool:
    test = node.test
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _imported(node: ast.Import | ast.ImportFrom, module: str) -> list[str]:
    if isinstance(node, ast.Import):
        return [alias.name for alias in node.names]
    base = node.module or ""
    if node.level:  # relative import: resolve against the importing module's package
        prefix = ".".join(module.split(".")[: -node.level])
        base = f"{prefix}.{base}" if base else prefix
    # ``from a.b import c``: c may be a submodule, so the name is kept (``_resolve`` trims it).
    return [f"{base}.{alias.name}" for alias in node.names]


def _imports(tree: ast.Module, module: str, module_level_only: bool) -> list[tuple[int, str]]:
    """(line, imported module) for the imports that run when the module is imported (or for all)."""
    found: list[tuple[int, str]] = []

    def visit(nodes: list[ast.stmt], top: bool) -> None:
        for node in nodes:
            if isinstance(node, ast.Import | ast.ImportFrom):
                found.extend((node.lineno, name) for name in _imported(node, module))
            elif isinstance(node, ast.If) and _is_type_checking(node):
                continue  # annotations only: never run
            elif isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef | ast.Lambda):
                if not module_level_only:
                    visit(node.body, False)
            elif isinstance(node, ast.ClassDef):
                visit(node.body, top)
            else:
                for field in ("body", "orelse", "finalbody", "handlers"):
                    children = getattr(node, field, None)
                    if isinstance(children, list):
                        visit([c for c in children if isinstance(c, ast.stmt | ast.ExceptHandler)], top)
                if isinstance(node, ast.ExceptHandler):
                    visit(node.body, top)

    visit(tree.body, True)
    return found


def _package(module: str) -> str:
    return module.split(".", 1)[0]


def _graph(module_level_only: bool) -> dict[str, list[tuple[int, str]]]:
    graph = {}
    for name, path in _modules():
        tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
        graph[name] = [
            (line, imported)
            for line, imported in _imports(tree, name, module_level_only)
            if _package(imported) in FIRST_PARTY
        ]
    return graph


def _violations(module_level_only: bool) -> list[str]:
    problems = []
    for module, imports in _graph(module_level_only).items():
        package = _package(module)
        if not module_level_only and package not in STRICT_AT_EVERY_LEVEL:
            continue
        for line, imported in imports:
            target = _package(imported)
            if target == package:
                continue
            if target not in ALLOWED[package]:
                problems.append(f"{module}:{line} imports {imported} ({package} may not import {target})")
            elif module_level_only and target in LAZY_ONLY.get(package, frozenset()):
                problems.append(f"{module}:{line} imports {imported} at module level (only lazily allowed)")
    return problems


@pytest.mark.parametrize("module_level_only", [True, False], ids=["module-level", "every-level"])
def test_layer_rule(module_level_only: bool) -> None:
    problems = _violations(module_level_only)
    assert not problems, "imports against docs/architecture.md's layer table:\n" + "\n".join(problems)


def _resolve(imported: str, modules: set[str]) -> str | None:
    """The first-party module an import names (``a.b.c`` may be a module or a name in ``a.b``)."""
    while imported and imported not in modules:
        imported = imported.rpartition(".")[0]
    return imported or None


@pytest.mark.parametrize("module_level_only", [True, False], ids=["module-level", "every-level"])
def test_no_module_cycles(module_level_only: bool) -> None:
    """No two first-party modules import each other, directly or round a longer loop, even lazily."""
    graph = _graph(module_level_only)
    modules = set(graph)
    edges = {
        module: sorted({m for _, i in imports if (m := _resolve(i, modules)) and m != module})
        for module, imports in graph.items()
    }
    # A package's __init__ importing its own submodules is how packages work, not a cycle between layers.
    for module in edges:
        edges[module] = [m for m in edges[module] if not module.startswith(m + ".")]
    cycles: list[list[str]] = []
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> None:
        state[node] = 1
        stack.append(node)
        for nxt in edges[node]:
            if state.get(nxt) == 1:
                cycles.append(stack[stack.index(nxt) :] + [nxt])
            elif nxt not in state:
                visit(nxt)
        stack.pop()
        state[node] = 2

    for module in sorted(edges):
        if module not in state:
            visit(module)
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_rule_reads_real_imports() -> None:
    """The parser sees imports where they are: module level, try blocks, and inside functions."""
    source = (
        "import os\n"
        "from services import contract\n"
        "try:\n    from sim_service import env\nexcept ImportError:\n    pass\n"
        "if TYPE_CHECKING:\n    from sgnav import cli\n"
        "def f():\n    from training.ppo import envs\n"
    )
    tree = ast.parse(source)
    level = [m for _, m in _imports(tree, "x.y", True)]
    assert level == ["os", "services.contract", "sim_service.env"]
    every = [m for _, m in _imports(tree, "x.y", False)]
    assert every == ["os", "services.contract", "sim_service.env", "training.ppo.envs"]
