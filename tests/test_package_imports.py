"""fashionnet's module graph runs one way: no import cycles (function-local imports
included), and first-party imports inside
functions only where start-up time needs them (the command line and the lazy
``fashionnet.FashionNet``). Read from the sources with ``ast``; nothing is imported."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE_ROOT = Path(__file__).resolve().parents[1] / "python" / "fashionnet"
#: Modules allowed to import first-party modules inside functions, and why.
LOCAL_IMPORTS_ALLOWED = {
    "fashionnet": "lazy FashionNet, so that `import fashionnet.heatmaps` builds no model",
    "fashionnet.cli": "subcommand handlers import their module when they run",
    "fashionnet.experiment.commands": "the handler imports the ablation runner when it runs",
}


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE_ROOT.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


MODULES = {module_name(p): p for p in sorted(PACKAGE_ROOT.rglob("*.py"))}


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _targets(name: str, node: ast.Import | ast.ImportFrom) -> list[str]:
    """First-party modules an import statement runs (parents included)."""
    if isinstance(node, ast.Import):
        wanted = [alias.name for alias in node.names]
    else:
        base = node.module or ""
        if node.level:
            package = name if _is_package(name) else name.rpartition(".")[0]
            for _ in range(node.level - 1):
                package = package.rpartition(".")[0]
            base = f"{package}.{base}" if base else package
        wanted = [base, *(f"{base}.{alias.name}" for alias in node.names)]
    found = []
    for target in wanted:
        if not target.startswith("fashionnet"):
            continue
        parts = target.split(".")
        for i in range(1, len(parts) + 1):
            candidate = ".".join(parts[:i])
            if candidate in MODULES:
                found.append(candidate)
    return found


def _type_checking_block(node: ast.AST) -> bool:
    return isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test)


def imports(name: str) -> tuple[set[str], set[str]]:
    """(modules imported at module level, modules imported inside functions) by ``name``;
    its own ancestor packages (already initialised when it runs) are left out."""
    tree = ast.parse(MODULES[name].read_text(encoding="utf-8"))
    module_level: set[str] = set()
    local: set[str] = set()

    def visit(node: ast.AST, in_function: bool) -> None:
        if _type_checking_block(node):
            return
        if isinstance(node, ast.Import | ast.ImportFrom):
            (local if in_function else module_level).update(_targets(name, node))
        inside = in_function or isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef)
        for child in ast.iter_child_nodes(node):
            visit(child, inside)

    visit(tree, False)
    ancestors = {name.rsplit(".", i)[0] for i in range(1, name.count(".") + 1)} | {name}
    return module_level - ancestors, local - ancestors


GRAPH = {name: imports(name)[0] for name in MODULES}
#: Every import, function-local ones too: a cycle through a function is still a cycle.
FULL_GRAPH = {name: set().union(*imports(name)) for name in MODULES}


def find_cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One cycle of ``graph`` as a list of nodes (first = last), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def visit(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for target in sorted(graph.get(node, ())):
            if state.get(target) == 1:
                return [*stack[stack.index(target) :], target]
            if target not in state and (cycle := visit(target)):
                return cycle
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state and (cycle := visit(node)):
            return cycle
    return None


def test_the_walker_sees_imports_and_finds_cycles():
    assert "fashionnet.runtime" in GRAPH["fashionnet.train"]
    assert "fashionnet.data.labels" in GRAPH["fashionnet.data.sample"]  # relative import
    assert find_cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}}) == ["a", "b", "c", "a"]
    assert find_cycle({"a": {"b"}, "b": set()}) is None


def test_imports_have_no_cycle():
    assert find_cycle(FULL_GRAPH) is None


@pytest.mark.parametrize("name", sorted(MODULES))
def test_first_party_imports_inside_functions_only_where_start_up_needs_them(name):
    local = imports(name)[1]
    if name not in LOCAL_IMPORTS_ALLOWED:
        assert not local, f"{name} imports {sorted(local)} inside functions"


def test_training_evaluation_and_prediction_share_helpers_below_them():
    for name in ("fashionnet.evaluate", "fashionnet.predict", "fashionnet.runtime"):
        assert "fashionnet.train" not in GRAPH[name]
    for name in ("fashionnet.train", "fashionnet.evaluate", "fashionnet.predictor"):
        assert "fashionnet.runtime" in GRAPH[name]
    assert "fashionnet.predictor" in GRAPH["fashionnet.predict"]  # one inference path
