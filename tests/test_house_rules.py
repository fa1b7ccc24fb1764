"""The package's house rules, checked on its source: module size, private names, import circles, skips,
lazy imports.

The layer contract (import-linter, ``make lint``) says which package may import which; these say what
it does not: no module over 600 lines, no private (underscored) name used across modules, no circle
of module-level imports inside the package, the light modules stay light, and an import sits inside
a function only where it has a reason (:data:`OPTIONAL`, :data:`LIGHT`, or ``# lazy: <reason>``).
"""

from __future__ import annotations

import ast
import re
import sys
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


# ----------------------------------------------------------------------------- light modules, lazy imports

#: Optional dependencies: imported inside the function that needs them, anywhere (extras, the OmniSafe
#: venv, or a package only a figure or a Ray run needs).
OPTIONAL = {"ray", "torch", "stable_baselines3", "omnisafe", "matplotlib"}

#: What a JAX-free module may load: no JAX, no CasADi, no SciPy, no PyArrow.
NO_JAX = {"numpy", "gymnasium", "yaml", "tqdm", "pandas"}

#: The modules that must stay light at import, each with the third-party packages that importing it
#: may load (through module-level imports, transitively) and why.  A function-level import in a module
#: one of them loads is justified when moving it to module level would load another package.
LIGHT = {
    # Python 3.10 + numpy 1.x (the OmniSafe stack) has only numpy and gymnasium: the model, the task,
    # the Gymnasium env and load_policy run there (tests/compat/py310_smoke.py)
    "exotherm": {"numpy", "gymnasium"},
    # `exotherm --help`, the parsers, the registry and the run config's validation load no JAX, pandas
    # or matplotlib (test_registry); the work is imported when a command runs
    "exotherm.cli": {"numpy", "gymnasium", "yaml"},
    # controller specs are data that Ray workers unpickle and build; the Python controllers (PI, NMPC,
    # users' own, SB3) and `exotherm simulate` run without JAX
    "exotherm.evaluation.catalogue": NO_JAX,
    # the Ray drivers and the jobs they pickle to workers (units, baselines, robustness points):
    # the driver schedules without JAX, a job loads it when it runs
    "exotherm.experiments.sweep": NO_JAX,
    "exotherm.experiments.robustness": NO_JAX,
}

LAZY_MARK = re.compile(r"#\s*lazy:\s*\S")


def _resolve(mod: str, node: ast.Import | ast.ImportFrom, mods: dict[str, Path]) -> list[str]:
    """The modules ``node`` (in ``mod``) names: exotherm module paths or third-party/stdlib dotted names."""
    if isinstance(node, ast.Import):
        return [a.name for a in node.names]
    base = node.module or ""
    if node.level:  # relative: from the package of ``mod``
        pkg = mod if mods[mod].name == "__init__.py" else mod.rpartition(".")[0]
        for _ in range(node.level - 1):
            pkg = pkg.rpartition(".")[0]
        base = f"{pkg}.{base}" if base else pkg
    return [f"{base}.{a.name}" if f"{base}.{a.name}" in mods else base for a in node.names]


def _third_party(name: str) -> str | None:
    top = name.partition(".")[0]
    return None if top == "exotherm" or top in sys.stdlib_module_names else top


def _loads(mods: dict[str, Path]) -> dict[str, tuple[set[str], set[str]]]:
    """module -> (the exotherm modules, the third-party packages) that importing it loads.

    Module-level imports (not those under ``if TYPE_CHECKING:``), transitively, with every parent
    package of an imported module (``import a.b.c`` runs ``a`` and ``a.b``)."""
    direct: dict[str, tuple[set[str], set[str]]] = {}
    for mod, path in mods.items():
        inner, outer = {mod.rpartition(".")[0]} - {""}, set()
        for node in _top_level_imports(ast.parse(path.read_text())):
            for target in _resolve(mod, node, mods):
                if (top := _third_party(target)) is not None:
                    outer.add(top)
                elif target.partition(".")[0] == "exotherm":
                    inner.add(target)
        parents = {".".join(t.split(".")[:i]) for t in inner for i in range(1, t.count(".") + 2)}
        direct[mod] = ({t for t in parents if t in mods and t != mod}, outer)
    out = {}
    for mod in mods:
        seen, todo, pkgs = set(), [mod], set()
        while todo:
            m = todo.pop()
            if m not in seen:
                seen.add(m)
                todo += direct[m][0]
                pkgs |= direct[m][1]
        out[mod] = (seen, pkgs)
    return out


def _function_imports(tree: ast.Module) -> list[ast.Import | ast.ImportFrom]:
    found = {}
    for fn in ast.walk(tree):
        if isinstance(fn, ast.FunctionDef | ast.AsyncFunctionDef):
            for node in ast.walk(fn):
                if isinstance(node, ast.Import | ast.ImportFrom):
                    found[id(node)] = node
    return sorted(found.values(), key=lambda n: n.lineno)


def _unjustified(mods: dict[str, Path], light: dict[str, set[str]]) -> list[str]:
    """``module:line`` of each function-level import without a reason (see :data:`LIGHT`)."""
    loads = _loads(mods)
    # module -> the packages its lightest root allows (intersection over the roots that load it)
    allowed: dict[str, set[str]] = {}
    for root, pkgs in light.items():
        for m in loads[root][0]:
            allowed[m] = allowed[m] & pkgs if m in allowed else set(pkgs)
    out = []
    for mod, path in mods.items():
        text = path.read_text()
        lines = text.splitlines()
        for node in _function_imports(ast.parse(text)):
            if any(LAZY_MARK.search(line) for line in lines[node.lineno - 1:node.end_lineno]):
                continue
            needed = set()
            for target in _resolve(mod, node, mods):
                if (top := _third_party(target)) is not None:
                    needed.add(top)
                elif target in loads:
                    needed |= loads[target][1]
            if needed & OPTIONAL or (mod in allowed and needed - allowed[mod]):
                continue
            out.append(f"{mod}:{node.lineno} {ast.unparse(node)}")
    return out


def test_light_modules_stay_light() -> None:
    loads = _loads(_modules())
    heavy = {root: sorted(loads[root][1] - pkgs) for root, pkgs in LIGHT.items() if loads[root][1] - pkgs}
    assert not heavy, f"light modules that load more than LIGHT allows (move those imports into functions): {heavy}"


def test_lazy_import_checker_finds_an_unjustified_import(tmp_path) -> None:
    pkg = tmp_path / "exotherm"
    pkg.mkdir()
    (pkg / "__init__.py").write_text("")
    (pkg / "heavy.py").write_text("import jax\n")
    (pkg / "light.py").write_text(
        "def f():\n    import json\n    import torch\n    from exotherm import heavy\n"
        "    import yaml  # lazy: a reason\n")
    (pkg / "other.py").write_text("import numpy\n\ndef g():\n    import numpy as np\n    from exotherm import heavy\n")
    mods = {"exotherm": pkg / "__init__.py", "exotherm.heavy": pkg / "heavy.py",
            "exotherm.light": pkg / "light.py", "exotherm.other": pkg / "other.py"}
    assert _unjustified(mods, {"exotherm.light": {"numpy"}}) == [
        "exotherm.light:2 import json", "exotherm.other:4 import numpy as np",
        "exotherm.other:5 from exotherm import heavy"]


def test_function_level_imports_have_a_reason() -> None:
    found = _unjustified(_modules(), LIGHT)
    assert not found, (
        "imports inside functions without a reason -- move them to module level, or, if they are of an "
        "optional dependency (OPTIONAL), keep a LIGHT module light, or break an import circle, say so "
        "(OPTIONAL/LIGHT in tests/test_house_rules.py, or `# lazy: <reason>` on the line):\n" + "\n".join(found))
