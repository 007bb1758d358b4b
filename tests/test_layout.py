"""The package's structure (issue 22): the command line uses each subpackage through its
public API (no `from ..<subpackage>._private import` in `cli/`), and no module of ddts_jax
imports, at module level, a module that imports it back (directly or through others)."""

from __future__ import annotations

import ast
from pathlib import Path

PACKAGE = Path(__file__).resolve().parents[1] / "ddts_jax"
SUBPACKAGES = {p.name for p in PACKAGE.iterdir() if (p / "__init__.py").exists()}


def _modules() -> dict[str, Path]:
    out = {}
    for path in PACKAGE.rglob("*.py"):
        parts = path.relative_to(PACKAGE.parent).with_suffix("").parts
        name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
        out[name] = path
    return out


def _target(module: str, path: Path, node: ast.ImportFrom) -> str:
    package = module if path.name == "__init__.py" else module.rsplit(".", 1)[0]
    if not node.level:
        return node.module or ""
    base = package.split(".")
    base = base[: len(base) - node.level + 1]
    return ".".join(base + ([node.module] if node.module else []))


def test_the_cli_imports_no_private_module_of_a_subpackage():
    offenders = []
    for path in sorted((PACKAGE / "cli").glob("*.py")):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.ImportFrom) and node.level == 2 and node.module:
                head, _, rest = node.module.partition(".")
                if head in SUBPACKAGES and rest.startswith("_"):
                    offenders.append(f"{path.name}:{node.lineno} from ..{node.module}")
    assert offenders == [], offenders


def test_no_import_cycle_at_module_level():
    modules = _modules()
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for name, path in modules.items():
        for node in ast.parse(path.read_text()).body:  # module level: what runs on import
            if isinstance(node, ast.ImportFrom):
                target = _target(name, path, node)
                graph[name] |= {t for t in [target, *(f"{target}.{a.name}" for a in node.names)]
                                if t in modules and t != name}  # fmt: skip
            elif isinstance(node, ast.Import):
                graph[name] |= {a.name for a in node.names if a.name in modules}
    # the graph must be acyclic: repeatedly remove modules that import nothing left
    remaining = dict(graph)
    while True:
        leaves = [m for m, deps in remaining.items() if not deps & remaining.keys()]
        if not leaves:
            break
        for m in leaves:
            del remaining[m]
    assert remaining == {}, sorted(remaining)
