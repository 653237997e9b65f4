"""The package layout of docs/architecture.md, checked by parsing every module's imports.

Parts, lowest first; a part may import only the parts listed before it (``errors`` and
``_version`` are leaves everyone may import). ``nlpplan/__init__.py`` is the public API: it
exposes names of every part lazily (PEP 562), so it imports no part at module level.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PACKAGE = Path(__file__).resolve().parents[2] / "nlpplan"

# part -> parts it may import (besides itself and ``errors``)
ALLOWED = {
    "errors": set(),
    "_version": set(),
    "_atomic": set(),
    "model": set(),
    "problem": {"model"},
    "solvers": {"model", "problem"},
    "codegen": {"model", "problem", "solvers"},
    "estimation": {"model"},
    "scenes": {"model", "estimation"},
    "planner": {"model", "problem", "solvers", "codegen", "estimation"},
    "loop": {"model", "problem", "solvers", "codegen", "estimation", "scenes", "planner"},
    "app": {"model", "problem", "solvers", "codegen", "estimation", "scenes", "planner",
            "loop"},
}
LEAVES = ("errors", "_version", "_atomic")  # modules every part may import
MAX_FUNCTION_LINES = 80
MAX_CLASS_LINES = 250


def _module_name(path: Path) -> str:
    rel = path.relative_to(PACKAGE.parent).with_suffix("")
    parts = list(rel.parts)
    if parts[-1] == "__init__":
        parts = parts[:-1]
    return ".".join(parts)


def _modules() -> dict[str, Path]:
    return {_module_name(p): p for p in sorted(PACKAGE.rglob("*.py"))}


def _imports(name: str, path: Path, known: set[str]) -> list[tuple[str, int]]:
    """Package modules that ``name`` imports anywhere in its body, with line numbers."""
    tree = ast.parse(path.read_text(), filename=str(path))
    is_pkg = path.name == "__init__.py"
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            targets = [a.name for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            if node.level:
                base = name.split(".")
                base = base[: len(base) - node.level + (1 if is_pkg else 0)]
                mod = ".".join(base + ([node.module] if node.module else []))
            else:
                mod = node.module or ""
            # "from pkg import module" names a module; "from module import name" does not
            targets = [f"{mod}.{a.name}" if f"{mod}.{a.name}" in known else mod
                       for a in node.names]
        else:
            continue
        out += [(t, node.lineno) for t in targets if t == "nlpplan" or t.startswith("nlpplan.")]
    return out


def _part(module: str) -> str | None:
    parts = module.split(".")
    return parts[1] if len(parts) > 1 else None


def _graph():
    mods = _modules()
    known = set(mods)
    return mods, {m: _imports(m, p, known) for m, p in mods.items()}


def test_every_module_belongs_to_a_part():
    mods, _ = _graph()
    strays = [m for m in mods if m != "nlpplan" and _part(m) not in ALLOWED
              and _part(m) not in ("__main__",)]
    assert not strays, f"modules outside the documented parts: {strays}"


def test_imports_point_down_the_layers():
    mods, graph = _graph()
    bad = []
    for mod, imports in graph.items():
        src = _part(mod)
        if src is None or src == "__main__":
            continue
        for target, line in imports:
            dst = _part(target)
            if dst is None:
                bad.append(f"{mod}:{line} imports the package root {target}")
            elif dst != src and dst not in LEAVES and dst not in ALLOWED[src]:
                bad.append(f"{mod}:{line} ({src}) imports {target} ({dst})")
    assert not bad, "\n".join(bad)


def test_package_root_imports_nothing_eagerly():
    tree = ast.parse((PACKAGE / "__init__.py").read_text())
    eager = [n.lineno for n in tree.body if isinstance(n, (ast.Import, ast.ImportFrom))
             and not (isinstance(n, ast.ImportFrom) and n.module in ("__future__",
                                                                       "nlpplan._version"))
             and not (isinstance(n, ast.Import) and n.names[0].name == "importlib")]
    assert not eager, f"nlpplan/__init__.py imports at module level (lines {eager})"


def test_no_import_cycles():
    _, graph = _graph()
    edges = {m: {t for t, _ in imps if t in graph and t != m} for m, imps in graph.items()}
    # a package's own __init__ importing its submodules is how packages export names
    for m in edges:
        edges[m] = {t for t in edges[m] if not t.startswith(m + ".")}
    state: dict[str, int] = {}
    cycles = []

    def visit(m, stack):
        state[m] = 1
        stack.append(m)
        for t in sorted(edges[m]):
            if state.get(t) == 1:
                cycles.append(stack[stack.index(t):] + [t])
            elif t not in state:
                visit(t, stack)
        stack.pop()
        state[m] = 2

    for m in sorted(edges):
        if m not in state:
            visit(m, [])
    assert not cycles, "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_matplotlib_only_in_app():
    bad = []
    for mod, path in _modules().items():
        if _part(mod) == "app":
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            names = ([a.name for a in node.names] if isinstance(node, ast.Import)
                     else [node.module or ""] if isinstance(node, ast.ImportFrom) else [])
            bad += [f"{mod}:{node.lineno}" for n in names if n.split(".")[0] == "matplotlib"]
    assert not bad, f"matplotlib imported outside app/: {bad}"


def test_no_function_over_limit():
    long = []
    for mod, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_FUNCTION_LINES:
                    long.append(f"{mod}.{node.name}: {n} lines")
    assert not long, "functions over the limit:\n" + "\n".join(long)


def test_no_class_over_limit():
    long = []
    for mod, path in _modules().items():
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ClassDef):
                n = node.end_lineno - node.lineno + 1
                if n > MAX_CLASS_LINES:
                    long.append(f"{mod}.{node.name}: {n} lines")
    assert not long, "classes over the limit:\n" + "\n".join(long)


def test_config_only_in_app():
    """Only ``app/`` reads a config: no module below it imports ``app`` (the layers) or
    names the config's loader."""
    bad = [f"{mod}" for mod, path in _modules().items()
           if _part(mod) not in ("app", None, "__main__")
           and ("load_config" in path.read_text() or "cfg." in path.read_text())]
    assert not bad, f"modules below app/ that read a config: {bad}"


def test_no_reference_to_design_notes():
    hits = [f"{p.relative_to(PACKAGE.parent)}" for p in PACKAGE.rglob("*")
            if p.is_file() and p.suffix in (".py", ".c", ".h", ".md")
            and "DESIGN.md" in p.read_text(errors="replace")]
    assert not hits, f"references to a design document outside the repository: {hits}"


@pytest.mark.parametrize("part", sorted(ALLOWED))
def test_parts_exist(part):
    assert (PACKAGE / part).is_dir() or (PACKAGE / f"{part}.py").is_file()


def test_public_api_resolves():
    import nlpplan

    missing = [name for name in nlpplan.__all__ if getattr(nlpplan, name, None) is None]
    assert not missing, f"public names that do not resolve: {missing}"


# Parts that use the problem, solver and image-source protocols: they call what the
# protocol declares and never ask an object what it has.
PROTOCOL_USERS = ("solvers", "codegen", "planner", "loop")


def _probes(tree: ast.AST) -> list[tuple[int, str]]:
    """``hasattr(...)``, ``getattr(obj, name, default)`` and ``__getattr__`` delegation."""
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Call) and isinstance(node.func, ast.Name):
            if node.func.id == "hasattr" or (node.func.id == "getattr" and len(node.args) > 2):
                out.append((node.lineno, node.func.id))
        elif isinstance(node, ast.FunctionDef) and node.name == "__getattr__":
            out.append((node.lineno, "__getattr__"))
    return out


def test_no_protocol_probing():
    bad = [f"{mod}:{line} {what}" for mod, path in _modules().items()
           if _part(mod) in PROTOCOL_USERS
           for line, what in _probes(ast.parse(path.read_text()))]
    assert not bad, "attribute probing instead of the protocol:\n" + "\n".join(bad)


def test_the_probe_detector_finds_probes():
    src = ("def f(p):\n    return getattr(p, 'x', 0) + hasattr(p, 'y')\n"
           "class A:\n    def __getattr__(self, n):\n        return 1\n")
    assert sorted(w for _, w in _probes(ast.parse(src))) == ["__getattr__", "getattr", "hasattr"]
