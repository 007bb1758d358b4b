"""The repository's structure (issue 22): the command line uses each subpackage through its
public API (no `from ..<subpackage>._private import` in `cli/`); no module of the repository
(ddts_jax/, benchmarks/, experiments/, tests/) imports, at module level, a module that
imports it back, directly or through others; and no module is over 500 lines."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGE = ROOT / "ddts_jax"
SUBPACKAGES = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}
#: the folders whose modules are checked; each is a package by its path (benchmarks/,
#: experiments/ and tests/ have no __init__.py: their scripts import each other through
#: `sys.path`, by bare names, which `_resolve` finds by looking up the folders)
DIRS = ("ddts_jax", "benchmarks", "experiments", "tests")
MAX_LINES = 500


def _modules(root: Path = ROOT, dirs: tuple[str, ...] = DIRS) -> dict[str, Path]:
    """Dotted name (by path) -> file, of every Python module under `dirs`."""
    out = {}
    for top in dirs:
        for path in sorted((root / top).rglob("*.py")):
            parts = path.relative_to(root).with_suffix("").parts
            if any(p.startswith(".") or p == "__pycache__" for p in parts):
                continue
            out[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    return out


def _package(module: str, path: Path) -> str:
    return module if path.name == "__init__.py" else module.rpartition(".")[0]


def _resolve(name: str, package: str, modules: dict) -> str | None:
    """The repository module an absolute import `name` in `package` loads, None for one from
    outside.  In a real package (ddts_jax/) only `name` itself; in a folder of scripts
    (benchmarks/, experiments/, tests/: no __init__.py at the top, their folder is on
    sys.path) also `name` within `package` or one of its parents, nearest first."""
    if name in modules:
        return name
    base = package.split(".") if package else []
    if not base or f"{base[0]}" in modules:  # the top folder is a package: no script lookup
        return None
    for cut in range(len(base), 0, -1):
        cand = ".".join(base[:cut] + [name])
        if cand in modules:
            return cand
    return None


def _imports(tree: ast.Module, functions: bool = False):
    """Import statements that run on import (everything but function bodies and `if
    TYPE_CHECKING:` blocks); with `functions`, also those in function bodies (a lazy import
    defers a dependency, it does not remove it)."""
    stack = list(tree.body)
    while stack:
        node = stack.pop()
        if not functions and isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef,
                                                ast.Lambda)):  # fmt: skip
            continue
        if isinstance(node, ast.If) and "TYPE_CHECKING" in ast.unparse(node.test):
            stack.extend(node.orelse)
            continue
        if isinstance(node, (ast.Import, ast.ImportFrom)):
            yield node
            continue
        stack.extend(ast.iter_child_nodes(node))


def _import_graph(modules: dict[str, Path], functions: bool = False) -> dict[str, set[str]]:
    """module -> the repository's modules it imports at module level (with `functions`, also
    in function bodies; relative imports resolved against its package, absolute ones by
    `_resolve`)."""
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        package, deps = _package(name, path), set()
        for node in _imports(ast.parse(path.read_text()), functions):
            if isinstance(node, ast.Import):
                deps |= {_resolve(a.name, package, modules) for a in node.names}
                continue
            if node.level:
                base = package.split(".")
                target = ".".join(base[: len(base) - node.level + 1] + ([node.module] if
                                                                        node.module else []))
                target = target if target in modules else None
            else:
                target = _resolve(node.module, package, modules)
            if target is not None:  # `from pkg import mod` loads pkg.mod too
                deps |= {target} | {f"{target}.{a.name}" for a in node.names
                                    if f"{target}.{a.name}" in modules}  # fmt: skip
        graph[name] = deps - {None, name}
    return graph


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """One cycle (a path back to its first module) through each strongly connected component
    of more than one module (Tarjan's algorithm), sorted."""
    index, low, stack, on, comps = {}, {}, [], set(), []

    def visit(v):
        index[v] = low[v] = len(index)
        stack.append(v)
        on.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = set()
            while True:
                w = stack.pop()
                on.discard(w)
                comp.add(w)
                if w == v:
                    break
            if len(comp) > 1:
                comps.append(comp)

    for v in sorted(graph):
        if v not in index:
            visit(v)
    out = []
    for comp in comps:  # shortest path from the first module back to itself, inside comp
        start = min(comp)
        prev, frontier, back = {start: None}, [start], None
        while frontier and back is None:
            nxt = []
            for v in frontier:
                for w in sorted(graph[v] & comp):
                    if w == start:
                        back = v
                        break
                    if w not in prev:
                        prev[w] = v
                        nxt.append(w)
                if back is not None:
                    break
            frontier = nxt
        path, v = [start], back
        while v is not None and v != start:
            path.insert(1, v)
            v = prev[v]
        out.append(path + [start])
    return sorted(out)


def test_the_cli_imports_no_private_module_of_a_subpackage():
    offenders = []
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 2 and node.module:
                head, _, rest = node.module.partition(".")
                if head in SUBPACKAGES and rest.startswith("_"):
                    offenders.append(f"{path.name}:{node.lineno} from ..{node.module}")
    assert offenders == [], offenders


def _cycle_message(cycles: list[list[str]]) -> str:
    return "import cycles:\n" + "\n".join(" -> ".join(c) for c in cycles)


def test_no_import_cycle_at_module_level():
    cycles = _cycles(_import_graph(_modules()))
    assert cycles == [], _cycle_message(cycles)


def test_no_script_in_an_import_cycle_even_through_imports_in_functions():
    """benchmarks/, experiments/, tests/: no cycle even through an import in a function
    (benchmarks/run.py imported matched_accuracy.py in a function, which imported run.py)."""
    cycles = [c for c in _cycles(_import_graph(_modules(), functions=True))
              if any(not m.startswith("ddts_jax") for m in c)]  # fmt: skip
    assert cycles == [], _cycle_message(cycles)


def test_no_package_module_in_an_import_cycle_even_through_imports_in_functions():
    cycles = _cycles(_import_graph(_modules(dirs=("ddts_jax",)), functions=True))
    assert cycles == [], _cycle_message(cycles)


def test_the_cycle_check_finds_a_cycle(tmp_path):
    """The check itself: two scripts that import each other at module level (as run.py and
    matched_accuracy.py once did, through `sys.path`), the same through a package's
    relative import, and a module that imports one of them without being in the cycle."""
    (tmp_path / "bench" / "sub").mkdir(parents=True)
    files = {
        "bench/run.py": "import os\nimport helper\nimport other\n",
        "bench/other.py": "import sys\nsys.path.insert(0, '.')\nimport run as R\n",
        "bench/helper.py": "def f():\n    import run\n",  # in a function: not at import
        "bench/sub/__init__.py": "from . import a\n",
        "bench/sub/a.py": "from .b import x\nimport helper\n",
        "bench/sub/b.py": "try:\n    from .a import y\nexcept ImportError:\n    pass\n",
        "bench/user.py": "import run\n",
        "bench/lazy.py": "import lazy2\n",
        "bench/lazy2.py": "def f():\n    from lazy import g\n",
    }
    for name, text in files.items():
        (tmp_path / name).write_text(text)
    modules = _modules(tmp_path, ("bench",))
    at_import = [["bench.other", "bench.run", "bench.other"],
                 ["bench.sub.a", "bench.sub.b", "bench.sub.a"]]  # fmt: skip
    assert _cycles(_import_graph(modules)) == at_import
    # run, other and helper are now one strongly connected component: one cycle through it
    assert _cycles(_import_graph(modules, functions=True)) == [
        ["bench.helper", "bench.run", "bench.helper"],
        ["bench.lazy", "bench.lazy2", "bench.lazy"],
        ["bench.sub.a", "bench.sub.b", "bench.sub.a"],
    ]


def test_no_module_over_500_lines():
    long = {name: n for name, path in _modules().items()
            if (n := len(path.read_text().splitlines())) > MAX_LINES}  # fmt: skip
    assert long == {}, f"modules over {MAX_LINES} lines: {long}"


#: the package's layers, lowest first: a module may import only from its own layer or a
#: lower one (README, "Development": dependencies run one way)
LAYERS = (
    ("_errors", "_lazy"), ("model",), ("_units",), ("runtime",), ("solving",), ("io",),
    ("identify",), ("analysis",), ("drive", "sweep"), ("plots",), ("cli", "__main__", ""),
)  # fmt: skip


def _layer(module: str) -> int:
    parts = module.split(".")
    head = parts[1] if len(parts) > 1 else ""
    return next(i for i, names in enumerate(LAYERS) if head in names)


def test_dependencies_run_one_way_between_the_layers():
    """model < runtime < solving < io < identify < analysis < drive, sweep < cli: no
    import (in functions too) from a lower layer into a higher one."""
    graph = _import_graph(_modules(dirs=("ddts_jax",)), functions=True)
    # (the package itself, `ddts_jax`, is a leaf to import from: its __init__ imports
    # nothing at module level; `__version__` and the names it loads on first use)
    upward = sorted(f"{m} -> {d}" for m, deps in graph.items() for d in deps
                    if d != "ddts_jax" and _layer(d) > _layer(m))  # fmt: skip
    assert upward == [], upward
