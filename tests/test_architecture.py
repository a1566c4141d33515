"""The package's shape (issue 14): no import cycles, few function-local imports, small files, one probe codec.

Parses every module of ``usd_shexp`` with :mod:`ast` (nothing is imported),
so these hold for the source as written, whatever is installed.
"""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "usd_shexp"
#: function-local imports of the package's own modules allowed in the whole package, besides those
#: of the compiled kernels (modules named ``*_kernel`` / ``*_kernels``: numba and the scipy it loads
#: cost about a second at import, so they load on first use; usdview and plain commands never pay it)
MAX_LOCAL_IMPORTS = 8
MAX_LINES = 450
#: the module that names the probe attributes on a prim (the codec's token table)
CODEC = "usd_shexp.usd.probe_io"


def _modules() -> dict[str, Path]:
    assert PACKAGE.is_dir(), f"{PACKAGE}: the package folder is missing"
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        parts = list(path.relative_to(PACKAGE.parent).with_suffix("").parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


MODULES = _modules()


def _is_package(name: str) -> bool:
    return MODULES[name].name == "__init__.py"


def _targets(module: str, node: ast.AST) -> list[str]:
    """Project modules an import statement in ``module`` loads (``from a import b`` may name module ``a.b``)."""
    names = []
    if isinstance(node, ast.Import):
        names = [a.name for a in node.names]
    elif isinstance(node, ast.ImportFrom):
        if node.level:
            base = module.split(".") if _is_package(module) else module.split(".")[:-1]
            base = base[: len(base) - (node.level - 1)]
            stem = ".".join(base + ([node.module] if node.module else []))
        else:
            stem = node.module or ""
        names = [stem] + [f"{stem}.{a.name}" for a in node.names]
    found = []
    for name in names:
        # importing a.b.c imports a and a.b as well: keep the deepest project module named
        while name and name not in MODULES:
            name = name.rpartition(".")[0]
        if name.startswith("usd_shexp") and name != module:
            found.append(name)
    return found


def _imports(module: str) -> tuple[set[str], list[tuple[int, str]]]:
    """(project modules imported at module level, [(line, module)] imported inside functions)."""
    tree = ast.parse(MODULES[module].read_text(), str(MODULES[module]))
    top: set[str] = set()
    local: list[tuple[int, str]] = []

    def visit(node, in_function: bool) -> None:
        for child in ast.iter_child_nodes(node):
            if isinstance(child, (ast.Import, ast.ImportFrom)):
                targets = _targets(module, child)
                if in_function:
                    local.extend((child.lineno, t) for t in dict.fromkeys(targets))
                else:
                    top.update(targets)
            inner = in_function or isinstance(child, (ast.FunctionDef, ast.AsyncFunctionDef, ast.Lambda))
            if isinstance(child, ast.If) and _is_type_checking(child.test):
                continue  # typing-only imports load nothing at run time
            visit(child, inner)

    visit(tree, False)
    return top, local


def _is_type_checking(test: ast.AST) -> bool:
    return (isinstance(test, ast.Name) and test.id == "TYPE_CHECKING") or (
        isinstance(test, ast.Attribute) and test.attr == "TYPE_CHECKING"
    )


def _graph() -> dict[str, set[str]]:
    graph = {m: _imports(m)[0] for m in MODULES}
    # importing a submodule runs its package's __init__ first
    for m in MODULES:
        parent = m.rpartition(".")[0]
        if parent in MODULES and parent != m:
            graph[m] = graph[m] - {parent}  # a child never needs its own package's names to be cyclic-free
    return graph


def _cycle(graph: dict[str, set[str]]) -> list[str] | None:
    """One import cycle of ``graph`` (as a path that starts and ends at the same module), or None."""
    state: dict[str, int] = {}
    stack: list[str] = []

    def dfs(node: str) -> list[str] | None:
        state[node] = 1
        stack.append(node)
        for nxt in sorted(graph[node]):
            if state.get(nxt) == 1:
                return stack[stack.index(nxt):] + [nxt]
            if nxt not in state:
                found = dfs(nxt)
                if found:
                    return found
        stack.pop()
        state[node] = 2
        return None

    for node in sorted(graph):
        if node not in state:
            found = dfs(node)
            if found:
                return found
    return None


def test_the_checker_finds_a_cycle():
    assert _cycle({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": set()}) == ["a", "b", "c", "a"]
    assert _cycle({"a": {"b"}, "b": set()}) is None


def test_relative_imports_resolve_to_modules():
    top, _ = _imports("usd_shexp.usd.bake.layer")
    assert "usd_shexp.usd.probe_io" in top
    assert _targets("usd_shexp.cli", ast.parse("from .commands import bake").body[0]) == [
        "usd_shexp.commands", "usd_shexp.commands.bake"
    ]


def test_no_import_cycles():
    cycle = _cycle(_graph())
    assert cycle is None, "import cycle among the package's modules: " + " -> ".join(cycle)


def test_maths_core_imports_no_usd_module():
    core = [m for m in MODULES if m.count(".") == 1 and not _is_package(m)]
    for module in core:
        top, local = _imports(module)
        usd = sorted({t for t in top | {t for _, t in local} if t.startswith("usd_shexp.usd")})
        if module in ("usd_shexp.cli", "usd_shexp.__main__"):
            continue
        assert not usd, f"{module} (maths core) imports {usd}"


def test_few_function_local_imports_of_project_modules():
    local = [(MODULES[m].relative_to(PACKAGE.parent), line, t) for m in MODULES for line, t in _imports(m)[1]]
    kernel_lines = {(p, line) for p, line, t in local if t.rsplit(".", 1)[-1].endswith(("_kernel", "_kernels"))}
    local = [(p, line, t) for p, line, t in local if (p, line) not in kernel_lines]
    listing = "\n".join(f"  {path}:{line} imports {t}" for path, line, t in local)
    assert len({(p, line) for p, line, _ in local}) <= MAX_LOCAL_IMPORTS, (
        f"{len(local)} function-local imports of project modules (at most {MAX_LOCAL_IMPORTS}):\n{listing}"
    )


def test_no_file_over_the_line_limit():
    lengths = {str(p.relative_to(PACKAGE.parent)): len(p.read_text().splitlines()) for p in MODULES.values()}
    long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines: {long}"


def test_one_module_names_the_coefficient_attributes():
    # the same test as `grep -rn '"shexp:p"\|shexp:q' usd_shexp`
    naming = sorted(m for m, p in MODULES.items() if '"shexp:p"' in (text := p.read_text()) or "shexp:q" in text)
    assert naming == [CODEC], f"modules naming the coefficient attributes: {naming} (only {CODEC} may)"
