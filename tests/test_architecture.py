"""The package's shape (issues 14, 22): subpackages that follow the pipeline, no import cycles
(function-local imports included), function-local imports only where they buy something,
small files and packages, pxr only on the USD side, one probe codec.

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
#: modules a subpackage may hold besides its ``__init__`` (issue 22: "no subpackage over about 12")
MAX_PACKAGE_MODULES = 12
#: where ``pxr`` may be imported: the USD side, the commands, and the plugin registration
PXR_ALLOWED = ("usd_shexp.usd", "usd_shexp.commands", "usd_shexp.plugins")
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


def _graph(local: bool = True) -> dict[str, set[str]]:
    """Module -> project modules it imports; with ``local``, function-local imports count too
    (they run on first call, and a cycle through them is still a cycle)."""
    graph = {}
    for m in MODULES:
        top, inner = _imports(m)
        graph[m] = top | ({t for _, t in inner} if local else set())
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


def _imports_pxr(module: str) -> list[int]:
    """Lines of ``module`` that import ``pxr`` (at any depth)."""
    tree = ast.parse(MODULES[module].read_text())
    lines = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import) and any(a.name.split(".")[0] == "pxr" for a in node.names):
            lines.append(node.lineno)
        elif isinstance(node, ast.ImportFrom) and not node.level and (node.module or "").split(".")[0] == "pxr":
            lines.append(node.lineno)
    return lines


def _on_usd_side(module: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in PXR_ALLOWED)


def test_pxr_only_on_the_usd_side():
    """The maths core (model, envmap, capture, fitting, baselines, qa, export) imports neither pxr nor usd_shexp.usd."""
    for module in MODULES:
        if _on_usd_side(module) or module in ("usd_shexp.cli", "usd_shexp.__main__"):
            continue
        top, local = _imports(module)
        usd = sorted({t for t in top | {t for _, t in local} if t.startswith("usd_shexp.usd")})
        assert not usd, f"{module} (maths core) imports {usd}"
        assert not _imports_pxr(module), f"{module} (maths core) imports pxr on lines {_imports_pxr(module)}"


def test_the_pxr_rule_sees_an_import():
    assert _imports_pxr("usd_shexp.usd.probe_io"), "probe_io imports pxr: the rule's parser must see it"
    assert not _imports_pxr("usd_shexp.model.sh")


def test_local_import_cycles_count():
    """A cycle closed only through a function-local import is found (prefilter_kernel <-> splitsum was one)."""
    assert _cycle({"a": {"b"}, "b": set()}) is None
    graph = _graph(local=True)
    assert set(graph["usd_shexp.baselines.splitsum"]) >= {"usd_shexp.baselines.prefilter_kernel"}


def _packages() -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for m in MODULES:
        if not _is_package(m):
            out.setdefault(m.rpartition(".")[0], []).append(m)
    return out


def test_no_package_over_the_module_limit():
    big = {pkg: len(mods) for pkg, mods in _packages().items() if len(mods) > MAX_PACKAGE_MODULES}
    assert not big, f"packages over {MAX_PACKAGE_MODULES} modules: {big}"


def test_every_package_init_maps_its_modules():
    """Each subpackage's ``__init__`` docstring is its map: it names every module and subpackage in it."""
    for pkg, mods in _packages().items():
        doc = ast.get_docstring(ast.parse(MODULES[pkg].read_text())) or ""
        children = [m.rpartition(".")[2] for m in mods if m.rpartition(".")[2] not in ("__main__",)]
        children += [m.rpartition(".")[2] for m in MODULES if _is_package(m) and m.rpartition(".")[0] == pkg]
        missing = [c for c in children if f"``{c}" not in doc and f":mod:`.{c}`" not in doc]
        assert not missing, f"{MODULES[pkg]}: its docstring map does not name {missing}"


def _local_import_sites() -> list[tuple[str, int, str]]:
    return [(m, line, t) for m in MODULES for line, t in _imports(m)[1]]


def _says_why(module: str, line: int) -> bool:
    lines = MODULES[module].read_text().splitlines()
    return "#" in lines[line - 1] or lines[line - 2].strip().startswith("#")


def _is_kernel(target: str) -> bool:
    return target.rsplit(".", 1)[-1].endswith(("_kernel", "_kernels")) or target.endswith(".embree_packets")


def test_function_local_imports_of_project_modules_say_why():
    """Only where they buy something (a compiled kernel's numba import, a command's pxr for --help,
    usdview's start-up), and each with its reason in a comment on the line or the line above."""
    silent = sorted({f"{MODULES[m].relative_to(PACKAGE.parent)}:{line} imports {t}"
                     for m, line, t in _local_import_sites() if not _says_why(m, line)})
    assert not silent, "function-local imports without a reason:\n  " + "\n  ".join(silent)


def test_few_function_local_imports_of_project_modules():
    """Besides the compiled kernels and the commands' lazy library imports, at most MAX_LOCAL_IMPORTS."""
    kernel_sites = {(m, line) for m, line, t in _local_import_sites() if _is_kernel(t)}
    # the commands import their library side on first use by design (--help loads no pxr): not counted
    sites = {(m, line) for m, line, t in _local_import_sites()
             if (m, line) not in kernel_sites and not m.startswith("usd_shexp.commands.")}
    listing = "\n".join(f"  {MODULES[m].relative_to(PACKAGE.parent)}:{line}" for m, line in sorted(sites))
    assert len(sites) <= MAX_LOCAL_IMPORTS, (
        f"{len(sites)} function-local imports of project modules besides compiled kernels "
        f"(at most {MAX_LOCAL_IMPORTS}):\n{listing}"
    )


def test_no_file_over_the_line_limit():
    lengths = {str(p.relative_to(PACKAGE.parent)): len(p.read_text().splitlines()) for p in MODULES.values()}
    long = {name: n for name, n in lengths.items() if n > MAX_LINES}
    assert not long, f"files over {MAX_LINES} lines: {long}"


def test_one_module_names_the_coefficient_attributes():
    # the same test as `grep -rn '"shexp:p"\|shexp:q' usd_shexp`
    naming = sorted(m for m, p in MODULES.items() if '"shexp:p"' in (text := p.read_text()) or "shexp:q" in text)
    assert naming == [CODEC], f"modules naming the coefficient attributes: {naming} (only {CODEC} may)"


def test_docs_api_layout_table_names_every_module():
    """docs/api.md's layout table has a row per subpackage that names each of its modules (docs match the code)."""
    table = (PACKAGE.parent / "docs" / "api.md").read_text()
    rows = {line.split("`")[1]: line for line in table.splitlines() if line.startswith("| `usd_shexp/")}
    for pkg, mods in _packages().items():
        if pkg == "usd_shexp":
            continue
        key = pkg.replace(".", "/") + "/"
        assert key in rows, f"docs/api.md has no layout row for {key}"
        missing = [m.rpartition(".")[2] for m in mods if f"`{m.rpartition('.')[2]}`" not in rows[key]]
        assert not missing, f"docs/api.md's row for {key} does not name {missing}"
