"""Traced programs kept on disk (`jax.export`), so that a later process skips the trace.

JAX's persistent compilation cache (`_cache.py`) keeps the *compiled* programs, but finds
them by the lowered computation, so every process still traces and lowers the model first
(a warm `ddts simulate --t1 0.1` spent 2.6 s tracing and 1.0 s lowering against 0.5 s
loading the compiled program: benchmarks/latency_split.json before this module).  Here
the traced program (an `eqx.filter_jit` function of pytrees) is serialized with
`jax.export` next to that cache (`<cache folder>/<folder>/<prefix>-<key>.jaxexport`); a
later process reads it (milliseconds), wraps it in `jax.jit` (lowering that wrapper takes
a fraction of a second) and the compile is a persistent-cache hit as before.  The results
are those of the traced program (the same StableHLO; tests/test_export_simulate.py,
tests/test_sweep_accuracy.py).

The arguments are split as `eqx.filter_jit` splits them: the arrays (their shapes and
dtypes) are arguments of the exported program, everything else (Python numbers, strings,
model choices, the solver) is structure, baked into the trace and part of the key.  The
key is: the program's name and the caller's extra key, the arguments' tree structure and
their static part (`repr`), the arrays' shapes and dtypes, the versions of JAX, jaxlib,
equinox, diffrax, optimistix and lineax, a hash of ddts_jax's own source files, float64
mode, the backend and equinox's error mode (`EQX_ON_ERROR`, which changes the program).
A static part whose `repr` names a memory address (a Python function, say) cannot be
keyed across processes: such a call is traced as before.  So are calls with JAX tracers
among the arguments (under the caller's `jit`, `vmap` or `grad`: the exported program has
no derivative or batching rule here), and programs `jax.export` cannot serialize (host
callbacks; `flatbuffers` missing).

File format: `MAGIC`, the length (8 bytes, little-endian) of a pickle of the result's
structure (the tree with placeholders and its static part), that pickle, then the
serialized `jax.export.Exported`.  A file that cannot be read (missing, truncated,
another format) is ignored and written anew, atomically (a temporary file, then renamed).
File names start with a hash of the versions (`version_prefix`); each write removes the
exports of other versions from its folder and keeps the newest `MAX_EXPORTS` of this one
(`prune`), so the folder does not grow with every change of the source.  Clearing it is
deleting the folder; it is rebuilt as needed.

Used by the sweep's chunk function (`sweep/_export.py`, folder `ddts_sweep_exports`), by
`simulate`'s programs (`on_disk`, folder `ddts_simulate_exports`) and by the dwells and the
linearisation (`analysis/_dwell.py`, `analysis/_linearize.py`, folder
`ddts_analysis_exports`) and by identification's residual and Jacobian programs
(`identify/_lm.py`, folder `ddts_identify_exports`), only while the compilation cache is on (the library never turns
it on itself).
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
import pickle
import re
from collections.abc import Callable
from pathlib import Path
from typing import Any

import equinox as eqx
import jax

from ._cache import compilation_cache_dir

#: the folder (under the compilation cache's) of `simulate`'s programs
SIMULATE_FOLDER = "ddts_simulate_exports"
#: exports kept per version of ddts_jax and its dependencies (the newest; module docs)
MAX_EXPORTS = 32
MAGIC = b"DDTSEXPORT1\n"
_DEPENDENCIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax")
_SOURCE_HASH: str | None = None
_VERSIONS: dict[str, str] | None = None


def source_hash() -> str:
    """sha256 of every .py file of the ddts_jax package (path and contents)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        root = Path(__file__).resolve().parent
        h = hashlib.sha256()
        for path in sorted(root.rglob("*.py")):
            h.update(str(path.relative_to(root)).encode() + b"\0" + path.read_bytes() + b"\0")
        _SOURCE_HASH = h.hexdigest()
    return _SOURCE_HASH


def available() -> bool:
    """Whether `jax.export` can serialize here (it imports `flatbuffers`)."""
    try:
        import flatbuffers  # noqa: F401
    except ImportError:
        return False
    return True


def versions() -> dict[str, str]:
    """The installed versions of JAX, jaxlib and the solver libraries."""
    global _VERSIONS
    if _VERSIONS is None:
        out = {}
        for name in _DEPENDENCIES:
            try:
                out[name] = importlib.metadata.version(name)
            except importlib.metadata.PackageNotFoundError:
                out[name] = "?"
        _VERSIONS = out
    return _VERSIONS


def on_error_mode() -> str:
    """equinox's runtime-error mode (read from `EQX_ON_ERROR` when equinox was imported)."""
    try:
        from equinox import _config

        return str(_config.EQX_ON_ERROR)
    except (ImportError, AttributeError):
        return os.environ.get("EQX_ON_ERROR", "raise")


def version_prefix() -> str:
    """The file-name prefix of this version's exports: a hash of ddts_jax's source and the
    dependencies' versions (an export of another version is never loaded again)."""
    text = json.dumps([source_hash(), versions()], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def prune(folder: Path, keep: int = MAX_EXPORTS) -> list[Path]:
    """Remove the exports of other versions from `folder`, and all but the `keep` most
    recently written of this version's; returns the files removed.  Files another process
    removes meanwhile are skipped."""
    prefix = version_prefix() + "-"
    files = []
    for path in Path(folder).glob("*.jaxexport"):
        try:
            files.append((path.stat().st_mtime, path))
        except OSError:
            continue
    mine = sorted((f for f in files if f[1].name.startswith(prefix)), reverse=True)
    stale = [p for _, p in files if not p.name.startswith(prefix)] + [p for _, p in mine[keep:]]
    removed = []
    for path in stale:
        try:
            path.unlink()
            removed.append(path)
        except OSError:
            pass
    return removed


def export_jitted(jitted, *args) -> jax.export.Exported:
    """`jax.export` of `jitted` at `args`; custom calls (LAPACK's, in the adaptive solver's
    linear solves) are allowed: an export is only ever read back by the same jaxlib (its
    version is in the key), so their lack of a cross-version guarantee does not matter.
    The targets are read from the refusal, which names every one (jax 0.10.1)."""
    try:
        return jax.export.export(jitted)(*args)
    except ValueError as err:
        if "custom calls" not in str(err):
            raise
        text = str(err)  # (it lists every custom call not allowed)
    targets = sorted(set(re.findall(r"custom_call @([\w.$-]+)", text)))
    checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
    return jax.export.export(jitted, disabled_checks=checks)(*args)


def _is_argument(x) -> bool:
    """An argument of the exported program: an array, or the shape of one (`warm`)."""
    return eqx.is_array(x) or isinstance(x, jax.ShapeDtypeStruct)


def _traced(leaves) -> bool:
    return any(isinstance(x, jax.core.Tracer) for x in leaves)


class _Entry:
    """One exported signature: the jitted call of the export and the result's structure."""

    def __init__(self, call, out_tree, out_static, loaded: bool):
        self.call, self.out_tree, self.out_static, self.loaded = call, out_tree, out_static, loaded
        self.compiled = None  # compiled ahead of time (`ExportedFunction.warm`)


class ExportedFunction:
    """`traced(*args)` through a `jax.export`ed copy of `traced` (an `eqx.filter_jit` or
    `jax.jit` function), read from or written to `folder` on the first call with each
    signature (module docs).  `key` (any object with a process-stable `repr`) is added to
    the file key: what the traced program depends on that its arguments do not show.
    `name`: the name of the compiled program (what the compilation cache's entries and
    JAX's logs show: keep the traced function's)."""

    def __init__(self, traced: Callable, folder: Path, name: str, key: Any = ()):
        self.traced, self.folder, self.name, self.key = traced, Path(folder), name, key
        self._entries: dict[str, _Entry | None] = {}  # None: traced (not exportable)
        self.last: _Entry | None = None  # the export of the last signature prepared
        self.loaded: bool | None = None  # (the last signature prepared) from the file or not

    def file_key(self, treedef, static, leaves) -> str | None:
        """The key of the export for these arguments (None: not keyable, module docs)."""
        shapes = [(tuple(x.shape), str(x.dtype)) for x in leaves]
        text = json.dumps({
            "name": self.name, "key": repr(self.key), "tree": str(treedef),
            "static": repr(static), "shapes": shapes, "versions": versions(),
            "source": source_hash(), "x64": bool(jax.config.jax_enable_x64),
            "backend": jax.default_backend(), "on_error": on_error_mode(),
        }, sort_keys=True)  # fmt: skip
        if re.search(r" at 0x[0-9a-fA-F]+", text):
            return None
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def path(self, key: str) -> Path:
        return self.folder / f"{version_prefix()}-{key}.jaxexport"

    def _read(self, path: Path) -> _Entry | None:
        try:
            data = path.read_bytes()
            if not data.startswith(MAGIC):
                return None
            at = len(MAGIC)
            n = int.from_bytes(data[at : at + 8], "little")
            out_skeleton, out_static = pickle.loads(data[at + 8 : at + 8 + n])
            exported = jax.export.deserialize(bytearray(data[at + 8 + n :]))
            out_tree = jax.tree.structure(out_skeleton)
        except Exception:  # noqa: BLE001  (missing, truncated, another version's format)
            return None
        if out_tree.num_leaves != len(exported.out_avals):
            return None
        return _Entry(self._jit(exported), out_tree, out_static, loaded=True)

    def _jit(self, exported):
        def call(*leaves):
            return exported.call(*leaves)

        call.__name__ = call.__qualname__ = self.name
        return jax.jit(call)

    def _export(self, path: Path, treedef, static, leaves) -> _Entry | None:
        traced = self.traced
        out_parts: list = []

        def flat(*dynamic):
            out = traced(*eqx.combine(jax.tree.unflatten(treedef, list(dynamic)), static))
            dyn, out_static = eqx.partition(out, eqx.is_array)
            out_leaves, out_tree = jax.tree.flatten(dyn)
            out_parts[:] = [jax.tree.unflatten(out_tree, [0] * len(out_leaves)), out_static]
            return out_leaves

        flat.__name__ = flat.__qualname__ = self.name
        try:
            exported = export_jitted(jax.jit(flat), *leaves)
            header = pickle.dumps(tuple(out_parts))
        except Exception:  # noqa: BLE001  (not exportable: keep tracing, as before)
            return None
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
            tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
            tmp.write_bytes(MAGIC + len(header).to_bytes(8, "little") + header
                            + exported.serialize())  # fmt: skip
            os.replace(tmp, path)
            prune(self.folder)
        except OSError:
            pass  # a read-only cache: this process still uses its export
        out_tree = jax.tree.structure(out_parts[0])
        return _Entry(self._jit(exported), out_tree, out_parts[1], loaded=False)

    def _entry(self, args) -> tuple[_Entry | None, list]:
        """The export serving `args` (prepared on first use; None: traced) and the leaves."""
        dynamic, static = eqx.partition(args, _is_argument)
        leaves, treedef = jax.tree.flatten(dynamic)
        if _traced(leaves):
            return None, leaves
        key = self.file_key(treedef, static, leaves)
        if key is None:
            return None, leaves
        if key not in self._entries:
            path = self.path(key)
            entry = self._read(path) or self._export(path, treedef, static, leaves)
            self._entries[key] = self.last = entry
            self.loaded = None if entry is None else entry.loaded
        return self._entries[key], leaves

    def warm(self, *args) -> bool:
        """Read (or export) and compile for arguments like `args` (arrays or
        `jax.ShapeDtypeStruct`s), without running.  Returns whether a compiled program is
        now ready."""
        entry, leaves = self._entry(args)
        if entry is None:
            return False
        if entry.compiled is None:
            entry.compiled = entry.call.lower(*leaves).compile()
        return True

    def __call__(self, *args):
        entry, leaves = self._entry(args)
        if entry is None:
            return self.traced(*args)
        fn = entry.call if entry.compiled is None else entry.compiled
        out = jax.tree.unflatten(entry.out_tree, fn(*_committed(leaves)))
        return eqx.combine(out, entry.out_static)


def _committed(leaves: list) -> list:
    """Every array committed to the device it is on.  `jax.jit` keys its compiled code by
    whether each argument is committed to a device (an array made by `jnp.asarray` is not;
    one returned by a compiled program is), and the two kinds lower to different programs:
    a fit whose first trial point came from `jnp.asarray` and the next ones from the solver
    compiled the exported Jacobian program twice (`tests/test_export_simulate.py`)."""
    out = []
    for x in leaves:
        if isinstance(x, jax.Array) and not getattr(x, "committed", True):
            x = jax.device_put(x, next(iter(x.devices())))
        out.append(x)
    return out


class on_disk:  # noqa: N801  (used as a decorator-like wrapper)
    """`traced` served by an `ExportedFunction` in `<cache folder>/SIMULATE_FOLDER` while
    the compilation cache is on, `jax.export` can serialize and equinox's error mode is
    "nan" (the command line's; with "raise" the solves contain host callbacks, which
    neither `jax.export` nor the cache keeps); otherwise `traced` itself.  `key`: what
    `traced` depends on that its arguments do not show (`ExportedFunction`)."""

    def __init__(self, traced: Callable, name: str, folder: str = SIMULATE_FOLDER,
                 key: Any = ()):  # fmt: skip
        self.traced, self.name, self.folder, self.key = traced, name, folder, key
        self._by_folder: dict[str, ExportedFunction] = {}

    def exported(self) -> ExportedFunction | None:
        """The `ExportedFunction` in use now (None: the traced function is called)."""
        cache = compilation_cache_dir()
        if cache is None or on_error_mode() != "nan" or not available():
            return None
        if cache not in self._by_folder:
            self._by_folder[cache] = ExportedFunction(self.traced, Path(cache) / self.folder,
                                                      self.name, self.key)  # fmt: skip
        return self._by_folder[cache]

    def __call__(self, *args):
        fn = self.exported()
        return self.traced(*args) if fn is None else fn(*args)
