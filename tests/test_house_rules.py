"""The package's house rules, checked on its source: module size, private names, import circles, skips.

The layer contract (import-linter, ``make lint``) says which package may import which; these say what
it does not: no module over 600 lines, no private (underscored) name used across modules, and no
circle of module-level imports inside the package.
"""

from __future__ import annotations

import ast
from pathlib import Path

SRC = Path(__file__).resolve().parents[1] / "src"
PKG = SRC / "exotherm"
MAX_LINES = 600


def _modules() -> dict[str, Path]:
    out = {}
    for p in sorted(PKG.rglob("*.py")):
        parts = p.relative_to(SRC).with_suffix("").parts
        out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = p
    return out


def _private(name: str) -> bool:
    return name.startswith("_") and not name.startswith("__")


def _top_level_imports(tree: ast.Module) -> list[ast.stmt]:
    """Module-level import statements, without those under ``if TYPE_CHECKING:``."""
    out: list[ast.stmt] = []
    for node in tree.body:
        if isinstance(node, ast.Import | ast.ImportFrom):
            out.append(node)
        elif isinstance(node, ast.Try):
            out += [n for n in node.body if isinstance(n, ast.Import | ast.ImportFrom)]
    return out


def test_no_module_over_600_lines() -> None:
    long = {m: n for m, p in _modules().items() if (n := len(p.read_text().splitlines())) > MAX_LINES}
    assert not long, f"modules over {MAX_LINES} lines: {long}"


def test_no_private_name_used_across_modules() -> None:
    found = []
    for mod, path in _modules().items():
        tree = ast.parse(path.read_text())
        aliases = {}  # local name -> exotherm module it names
        for node in ast.walk(tree):
            if isinstance(node, ast.ImportFrom) and (node.module or "").startswith("exotherm"):
                for a in node.names:
                    if _private(a.name):
                        found.append(f"{mod}:{node.lineno} imports {node.module}.{a.name}")
                    aliases[a.asname or a.name] = f"{node.module}.{a.name}"
            elif isinstance(node, ast.Import):
                for a in node.names:
                    if a.name.startswith("exotherm") and a.asname:
                        aliases[a.asname] = a.name
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and _private(node.attr) and isinstance(node.value, ast.Name)
                    and node.value.id in aliases and node.attr not in ("_replace", "_fields", "_asdict", "_make")):
                found.append(f"{mod}:{node.lineno} uses {aliases[node.value.id]}.{node.attr}")
    assert not found, "private names used across modules:\n" + "\n".join(found)


def _graph() -> dict[str, set[str]]:
    mods = _modules()
    graph: dict[str, set[str]] = {m: set() for m in mods}
    for mod, path in mods.items():
        for node in _top_level_imports(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets = [a.name for a in node.names]
            else:
                base = node.module or ""
                targets = [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]
            graph[mod] |= {t for t in targets if t in mods and t != mod}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return out


def test_cycle_finder_finds_a_circle() -> None:
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set()}) == []


def test_no_import_circle() -> None:
    graph = _graph()
    # a package's __init__ that imports its own submodules is not a circle of the code
    for mod in graph:
        graph[mod] = {t for t in graph[mod] if not (t.startswith(mod + ".") or mod.startswith(t + "."))}
    assert not _cycles(graph), f"import circles: {_cycles(graph)}"


def _importorskips(tree: ast.AST) -> list[int]:
    """Lines of ``pytest.importorskip(...)`` / ``importorskip(...)`` calls."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call):
            f = node.func
            name = f.attr if isinstance(f, ast.Attribute) else getattr(f, "id", None)
            if name == "importorskip":
                out.append(node.lineno)
    return out


def test_no_test_skips_on_a_missing_dependency() -> None:
    # every library the tests use is a dependency (pyproject's, dev extras included): a missing one is a
    # broken install and must fail, not pass as skips; OmniSafe and Chromium have conftest's REQUIRE gates
    tests = Path(__file__).resolve().parent
    found = [f"{p.relative_to(tests.parent)}:{line}" for p in sorted(tests.rglob("*.py"))
             for line in _importorskips(ast.parse(p.read_text(encoding="utf-8")))]
    assert not found, "importorskip of a dependency (import it; a missing one must fail):\n" + "\n".join(found)


def test_importorskip_finder_finds_a_call() -> None:
    assert _importorskips(ast.parse('import pytest\n\ncasadi = pytest.importorskip("casadi")\n')) == [3]
