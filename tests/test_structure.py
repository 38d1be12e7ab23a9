"""The package's shape: no import cycle, a module map equal to the tree.

The import graph is read from the source with ``ast`` (every ``import``
statement, at module level, inside functions and under ``TYPE_CHECKING``
alike), so a cycle hidden in a function-local import counts as much as one at
the top of a file.
"""

import ast
import re
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "verne_mb"


def _module_name(path):
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules():
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _resolve(module, node, known):
    """The verne_mb modules one import statement names.

    ``from a.b import c`` names module ``a.b.c`` when it exists and ``a.b`` (its
    ``__init__``) when ``c`` is an attribute of it; the ancestors Python imports
    on the way are no dependency of the importing module.
    """
    if isinstance(node, ast.Import):
        candidates = [alias.name for alias in node.names]
    else:
        if node.level:
            is_package = known[module].name == "__init__.py"
            base = module.split(".")
            base = base if is_package else base[:-1]
            base = base[: len(base) - (node.level - 1)]
            prefix = ".".join(base + ([node.module] if node.module else []))
        else:
            prefix = node.module or ""
        candidates = [f"{prefix}.{alias.name}" if f"{prefix}.{alias.name}" in known else prefix for alias in node.names]
    found = set()
    for name in candidates:
        while name and name not in known:
            name = name.rpartition(".")[0]
        if name.startswith("verne_mb"):
            found.add(name)
    return found


def import_graph():
    """Module -> the verne_mb modules it imports (anywhere in its source)."""
    known = _modules()
    graph = {}
    for module, path in known.items():
        edges = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import | ast.ImportFrom):
                edges |= _resolve(module, node, known)
        graph[module] = edges - {module}
    return graph


def _package(module):
    """First-level subpackage or top-level module: verne_mb.model.params -> model."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else "verne_mb"


def package_graph():
    graph = {}
    for module, edges in import_graph().items():
        src = _package(module)
        graph.setdefault(src, set())
        graph[src] |= {_package(m) for m in edges} - {src}
    return graph


def cycles(graph):
    """Strongly connected components with more than one node (Tarjan)."""
    index, low, stack, on_stack, found = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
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
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_cycle_finder_finds_a_planted_cycle():
    assert cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert cycles({"a": {"b"}, "b": set()}) == []


def test_import_graph_sees_function_local_imports():
    graph = import_graph()
    # verne_mb/__init__.py imports the closure module only inside load()
    assert "verne_mb.kinematics.closure" in graph["verne_mb"]


def test_no_import_cycle_between_modules():
    assert cycles(import_graph()) == []


def test_no_import_cycle_between_packages():
    assert cycles(package_graph()) == []


def test_module_map_equals_the_tree():
    """docs/README.md's module map names every module of verne_mb/ and no other."""
    text = (ROOT / "docs" / "README.md").read_text()
    section = text.split("### `verne_mb/`", 1)[1].split("\n### ", 1)[0]
    documented = set()
    for cell in re.findall(r"^\| (.+?) \|", section, flags=re.M):
        documented |= set(re.findall(r"`([\w/]+\.py)`", cell))

    def holds_code(path):  # a subpackage's __init__ with only its docstring is no module of its own
        body = ast.parse(path.read_text()).body
        return path.parent == PACKAGE or len(body) > 1

    tree = {str(p.relative_to(PACKAGE)) for p in PACKAGE.rglob("*.py") if p.name != "__init__.py" or holds_code(p)}
    assert documented == tree


_FLAG = re.compile(r"(?<![\w-])--[a-z][a-z0-9-]*")


def library_strings_naming_a_flag(root=PACKAGE):
    """String literals outside the command line that name a ``--flag`` (docstrings and git's argv excepted)."""
    hits = []
    for path in sorted(root.rglob("*.py")):
        rel = path.relative_to(root)
        if rel.parts[0] in ("cli", "cli.py"):
            continue
        tree = ast.parse(path.read_text())
        skip = set()
        for node in ast.walk(tree):
            body = getattr(node, "body", None)
            if isinstance(node, ast.Module | ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef) and body:
                if isinstance(body[0], ast.Expr) and isinstance(body[0].value, ast.Constant):
                    skip.add(id(body[0].value))
            if isinstance(node, ast.List) and node.elts and getattr(node.elts[0], "value", None) == "git":
                skip |= {id(e) for e in node.elts}
        for node in ast.walk(tree):
            if isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in skip:
                if _FLAG.search(node.value):
                    hits.append(f"{rel}:{node.lineno}: {node.value!r}")
    return hits


def test_flag_finder_sees_a_flag(tmp_path):
    (tmp_path / "m.py").write_text('"""Doc naming --tool."""\n\nraise ValueError("--tool: bad")\n')
    assert library_strings_naming_a_flag(tmp_path) == ["m.py:3: '--tool: bad'"]


def test_only_the_command_line_names_flags():
    """The library names arguments (``tool_mm``); the command line maps them to ``--tool``."""
    assert library_strings_naming_a_flag() == []
