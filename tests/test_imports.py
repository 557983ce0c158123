"""The package's import graph has no cycle: every import statement, at any depth (module level,
inside functions, under ``if TYPE_CHECKING``), read from the source with ``ast``."""
import ast
import graphlib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def import_graph(root: Path, package: str) -> dict[str, set[str]]:
    """{module: the package's modules it imports}; ``from . import x`` counts x when x is a module,
    an import of the module's own enclosing package does not count (Python runs it first anyway)."""
    files = {}
    for path in (root / package).rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        files[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph = {}
    for mod, path in files.items():
        base = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        names = []
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names += [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                head = base[: len(base) - node.level + 1] if node.level else []
                target = ".".join(head + ([node.module] if node.module else []))
                names += [target] + [f"{target}.{a.name}" for a in node.names]
        graph[mod] = set()
        for name in names:
            while name and name not in files:
                name = name.rpartition(".")[0]
            if name and name != mod and not mod.startswith(name + "."):
                graph[mod].add(name)
    return graph


def cycle(graph):
    """One import cycle (a list of modules, first == last) or None."""
    try:
        tuple(graphlib.TopologicalSorter(graph).static_order())
    except graphlib.CycleError as err:
        return err.args[1]
    return None


def test_no_import_cycle():
    graph = import_graph(ROOT, "omnijax")
    assert "omnijax.setup" in graph["omnijax.engine"]  # module level
    assert "omnijax.engine" in graph["omnijax.cell"]  # inside a function
    found = cycle(graph)
    assert found is None, "import cycle: " + " -> ".join(found)


@pytest.mark.parametrize("where", ["top", "function"])
def test_a_cycle_is_found(tmp_path, where):
    """The check sees a cycle through a relative import, at module level or inside a function."""
    pkg = tmp_path / "pkg"
    (pkg / "sub").mkdir(parents=True)
    (pkg / "__init__.py").write_text("")
    (pkg / "sub" / "__init__.py").write_text("")
    (pkg / "a.py").write_text("from .sub import b\n")
    body = "from .. import a\n" if where == "top" else "def f():\n    from ..a import x\n    return x\n"
    (pkg / "sub" / "b.py").write_text(body)
    found = cycle(import_graph(tmp_path, "pkg"))
    assert found is not None and set(found) == {"pkg.a", "pkg.sub.b"}
    (pkg / "sub" / "b.py").write_text("import pkg.sub\n")  # its own package: not a cycle
    assert cycle(import_graph(tmp_path, "pkg")) is None
