"""The package's import graph has no cycle, counting imports inside functions (the lazy ones that hide a cycle)."""

import ast
from pathlib import Path

import fishnb

PACKAGE = Path(fishnb.__file__).parent


def module_name(path: Path) -> str:
    parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def imported_modules(path: Path, modules: set[str], name: str | None = None) -> set[str]:
    """The fishnb modules ``path`` imports anywhere in its body, inside functions too.

    ``import a.b`` imports ``a.b``; ``from a import b`` imports ``a.b`` when that
    is a module, else the name ``b`` of ``a`` (its ``__init__``); relative
    imports are resolved.  Importing ``a.b.c`` runs ``a/__init__`` and
    ``a/b/__init__`` first, so those count too, except the packages that
    hold ``path`` itself (already being imported).
    """
    name = name or module_name(path)
    package = name if path.name == "__init__.py" else name.rpartition(".")[0]
    found = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                anchor = package.split(".")[: len(package.split(".")) - node.level + 1]
                base = ".".join([*anchor, *([base] if base else [])])
            found.update(f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names)
    own = {".".join(name.split(".")[:i]) for i in range(1, name.count(".") + 2)}
    with_packages = {".".join(m.split(".")[:i]) for m in found for i in range(1, m.count(".") + 2)}
    return {m for m in with_packages if m in modules and m not in own}


def import_graph() -> dict[str, set[str]]:
    paths = sorted(PACKAGE.rglob("*.py"))
    modules = {module_name(p) for p in paths}
    return {module_name(p): imported_modules(p, modules) for p in paths}


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle through each strongly connected component of more than one module (Tarjan's algorithm)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for target in sorted(graph[node]):
            if target not in index:
                visit(target)
                low[node] = min(low[node], low[target])
            elif target in on_stack:
                low[node] = min(low[node], index[target])
        if low[node] == index[node]:
            component = []
            while not component or component[-1] != node:
                component.append(stack.pop())
                on_stack.discard(component[-1])
            if len(component) > 1:
                found.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    return found


def test_the_cycle_finder_finds_a_cycle_hidden_in_a_function(tmp_path):
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert cycles(graph) == [["a", "b", "c"]]
    source = tmp_path / "m.py"
    source.write_text("import fishnb.rig\n\ndef f():\n    from fishnb import plotting\n    from fishnb.growth.analysis import fit_group\n")
    modules = {"fishnb", "fishnb.rig", "fishnb.plotting", "fishnb.growth", "fishnb.growth.analysis"}
    # fishnb.growth runs before fishnb.growth.analysis; fishnb itself holds every module
    assert imported_modules(source, modules, "fishnb.m") == {"fishnb.rig", "fishnb.plotting", "fishnb.growth", "fishnb.growth.analysis"}


def test_no_import_cycle():
    graph = import_graph()
    assert "fishnb.stereo.pipeline" in graph["fishnb.evaluate"]  # the graph is the package's
    assert cycles(graph) == []
