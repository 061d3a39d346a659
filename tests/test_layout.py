"""The package's layout rules (docs/architecture.md): the modules at the root are commands and
nothing imports them; no two modules import each other, directly or round a longer loop."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parent.parent / "calibration"
COMMANDS = {p.stem for p in PACKAGE.glob("*.py")} - {"__init__"}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imports() -> dict[str, set[str]]:
    """Module → the package's modules it imports anywhere (lazy imports inside functions too)."""
    known = {module_name(p) for p in PACKAGE.rglob("*.py")}
    graph = {}
    for path in PACKAGE.rglob("*.py"):
        found = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                found |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                found.add(node.module)
                found |= {f"{node.module}.{a.name}" for a in node.names}
        graph[module_name(path)] = {m for m in found if m in known and m != "calibration"}
    return graph


def test_commands_at_the_root_are_imported_by_no_module():
    assert {"train", "evaluate", "plan", "study", "reproduce", "report"} <= COMMANDS
    commands = {f"calibration.{c}" for c in COMMANDS}
    importers = {(mod, dep) for mod, deps in imports().items() for dep in deps & commands}
    assert not importers, f"commands imported as libraries: {sorted(importers)}"


def test_no_import_circle():
    graph = imports()
    state: dict[str, int] = {}  # 1: on the current path, 2: done

    def visit(mod: str, path: list[str]) -> None:
        state[mod] = 1
        for dep in sorted(graph.get(mod, ())):
            if dep.startswith(f"{mod}."):
                continue  # a package's __init__ handing on its own submodule
            assert state.get(dep) != 1, f"import circle: {' -> '.join([*path, mod, dep])}"
            if dep not in state:
                visit(dep, [*path, mod])
        state[mod] = 2

    for mod in sorted(graph):
        if mod not in state:
            visit(mod, [])
