"""Public names loaded on first use (PEP 562), for the package and its group packages
(`model`, `solving`, `runtime`): `import ddts_jax` and the command line's start stay cheap
(no JAX until a name that needs it is used)."""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping
from typing import Any

__all__ = ["lazy_names"]


Exports = Mapping[str, "str | tuple[str, str]"]


def lazy_names(package: str, namespace: dict[str, Any], exports: Exports,
               submodules: tuple[str, ...] = ()) -> tuple[Callable, Callable]:  # fmt: skip
    """(`__getattr__`, `__dir__`) for `package` (its `__name__`; `namespace` its
    `globals()`): `exports` maps a public name to the module that defines it (relative to
    `package`: ``"_schema"``, or ``(".model._params", "Params")`` for another attribute
    name); `submodules` are returned as modules.  A loaded name is stored in `namespace`,
    so later look-ups do not come back here."""

    def __getattr__(name: str) -> Any:
        if name in submodules:
            return importlib.import_module(f".{name}", package)
        try:
            where = exports[name]
        except KeyError:
            raise AttributeError(f"module {package!r} has no attribute {name!r}") from None
        module, attr = (f".{where}", name) if isinstance(where, str) else where
        value = getattr(importlib.import_module(module, package), attr)
        namespace[name] = value
        return value

    def __dir__() -> list[str]:
        return sorted(set(namespace) | set(exports) | set(submodules))

    return __getattr__, __dir__
