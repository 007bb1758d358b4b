"""The traced chunk function kept on disk (`jax.export`), so that a sweep process skips the
trace.

JAX's persistent compilation cache keeps the *compiled* chunk function, but finds it by the
lowered computation, so every process still traces and lowers the model first: 2-4 s for
a chunk function (benchmarks/sweep_results.json, "vs_engine"), paid again by each worker of
each sweep.  Here the lowered function is serialized with `jax.export` next to that cache
(`<cache folder>/ddts_sweep_exports/<key>.jaxexport`); a later process deserializes it
(milliseconds), wraps it in `jax.jit` (a fraction of a second to lower) and the compile is
a persistent-cache hit as before.  The results are those of the traced function (the
same StableHLO; tests/test_sweep.py).

The key is everything the traced computation depends on: the sweep's compile key (keys, t1,
rates, settle, chunk, solver settings, gradients, histories), the arguments' structure,
shapes and dtypes (not the base values, which are arguments), the static parts of the
parameters and the command, the versions of JAX, jaxlib, equinox, diffrax, optimistix and
lineax, and a hash of ddts_jax's own source files.  Used only when the compilation cache
is on, the sweep has no user metrics (their code is not in the key) and `jax.export` can
serialize (it needs the `flatbuffers` package); otherwise the chunk function is traced as
before.  A file that cannot be read is ignored and written anew.  File names start with a
hash of the versions (`version_prefix`); each write removes the exports of other versions and
keeps the newest `MAX_EXPORTS` of this one (`prune`), so the folder does not grow with every
change of the source.
"""

from __future__ import annotations

import hashlib
import importlib.metadata
import json
import os
from pathlib import Path
from typing import Any

import equinox as eqx
import jax

from .._cache import compilation_cache_dir

FOLDER = "ddts_sweep_exports"
_DEPENDENCIES = ("jax", "jaxlib", "equinox", "diffrax", "optimistix", "lineax")
_SOURCE_HASH: str | None = None


def source_hash() -> str:
    """sha256 of every .py file of the ddts_jax package (path and contents)."""
    global _SOURCE_HASH
    if _SOURCE_HASH is None:
        root = Path(__file__).resolve().parents[1]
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


def _versions() -> dict[str, str]:
    out = {}
    for name in _DEPENDENCIES:
        try:
            out[name] = importlib.metadata.version(name)
        except importlib.metadata.PackageNotFoundError:
            out[name] = "?"
    return out


#: exports kept per version of ddts_jax and its dependencies (the newest; module docs)
MAX_EXPORTS = 32


def version_prefix() -> str:
    """The file-name prefix of this version's exports: a hash of ddts_jax's source and the
    dependencies' versions (an export of another version is never loaded again)."""
    text = json.dumps([source_hash(), _versions()], sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def prune(folder: Path, keep: int = MAX_EXPORTS) -> list[Path]:
    """Remove the exports of other versions from `folder`, and all but the `keep` most
    recently written of this version's; returns the files removed.  Files another process
    removes meanwhile are skipped."""
    prefix = version_prefix() + "-"
    files = []
    for path in folder.glob("*.jaxexport"):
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


class ExportedChunk:
    """`fn(params, command, values)` through a `jax.export`ed copy of `traced` (the jitted
    chunk function), loaded from or written to the export folder on the first call."""

    def __init__(self, traced, compile_key: tuple, folder: Path, name: str = "sweep_chunk"):
        self.traced, self.compile_key, self.folder = traced, compile_key, folder
        self.name = name
        self._call = None
        self._signature = None  # the structure and static parts the export was made for
        self._compiled = None  # compiled ahead of time by `warm`
        self.loaded: bool | None = None  # (after the first call) from the file or traced

    def _split(self, params, command):
        dp, sp = eqx.partition(params, eqx.is_array)
        dc, sc = eqx.partition(command, eqx.is_array)
        lp, tp = jax.tree.flatten(dp)
        lc, tc = jax.tree.flatten(dc)
        return (lp, lc), (tp, sp, tc, sc)

    def _key(self, leaves, trees, values) -> str:
        lp, lc = leaves
        tp, sp, tc, sc = trees
        shapes = [(tuple(x.shape), str(x.dtype)) for x in (*lp, *lc, values)]
        text = json.dumps({
            "compile_key": repr(self.compile_key), "trees": [str(tp), str(tc)],
            "static": [repr(sp), repr(sc)], "shapes": shapes, "versions": _versions(),
            "source": source_hash(), "x64": bool(jax.config.jax_enable_x64),
            "backend": jax.default_backend(),
        }, sort_keys=True)  # fmt: skip
        return hashlib.sha256(text.encode()).hexdigest()[:32]

    def _prepare(self, leaves, trees, values) -> None:
        tp, sp, tc, sc = trees
        path = self.folder / f"{version_prefix()}-{self._key(leaves, trees, values)}.jaxexport"
        exported = None
        try:
            exported = jax.export.deserialize(bytearray(path.read_bytes()))
            self.loaded = True
        except Exception:  # noqa: BLE001  (missing, truncated, another version's format)
            exported = None
        if exported is None:
            traced = self.traced

            def flat(lp, lc, values):
                params = eqx.combine(jax.tree.unflatten(tp, lp), sp)
                command = eqx.combine(jax.tree.unflatten(tc, lc), sc)
                return traced(params, command, values)

            try:
                exported = _export(jax.jit(flat), leaves, values)
            except Exception:  # noqa: BLE001  (not exportable: keep tracing, as before)
                self._call, self.loaded = self.traced, None
                return
            self.loaded = False
            try:
                self.folder.mkdir(parents=True, exist_ok=True)
                tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
                tmp.write_bytes(exported.serialize())
                os.replace(tmp, path)
                prune(self.folder)
            except OSError:
                pass  # a read-only cache: this process still uses its export
        def call(*args):
            return exported.call(*args)

        # the compiled computation keeps the traced function's name (jit_sweep_chunk, ...:
        # what the compilation cache's entries and logs show)
        call.__name__ = call.__qualname__ = self.name
        self._call = jax.jit(call)

    @staticmethod
    def _sig(leaves, trees, values) -> tuple:
        tp, sp, tc, sc = trees
        shapes = tuple((tuple(x.shape), str(x.dtype)) for x in (*leaves[0], *leaves[1], values))
        return str(tp), repr(sp), str(tc), repr(sc), shapes

    def _ready(self, params, command, values) -> tuple[list, bool]:
        """The arguments' leaves, and whether the export serves them (prepared on first
        use).  It does not when the function is not exportable, or for another structure
        or static part than the export's (e.g. another model choice under the same compile
        key): those are traced, as eqx.filter_jit retraces for them."""
        leaves, trees = self._split(params, command)
        sig = self._sig(leaves, trees, values)
        if self._call is None:
            self._signature = sig
            self._prepare(leaves, trees, values)
        return leaves, self._call is not self.traced and sig == self._signature

    def warm(self, params, command, values) -> bool:
        """Load (or export) and compile for arguments like these, without running: a
        worker does this while it waits for its first chunk.  `values` may be a
        `jax.ShapeDtypeStruct`.  Returns whether a compiled function is now ready."""
        leaves, served = self._ready(params, command, values)
        if served and self._compiled is None:
            self._compiled = self._call.lower(*leaves, values).compile()
        return served

    def __call__(self, params, command, values) -> Any:
        leaves, served = self._ready(params, command, values)
        if not served:
            return self.traced(params, command, values)
        fn = self._call if self._compiled is None else self._compiled
        return fn(*leaves, values)


def _export(jitted, leaves, values):
    """`jax.export` of `jitted`; custom calls (LAPACK's, in the adaptive solver's linear
    solves) are allowed: an export is only ever read back by the same jaxlib (its version
    is in the key), so their lack of a cross-version guarantee does not matter."""
    try:
        return jax.export.export(jitted)(*leaves, values)
    except ValueError as err:
        if "custom calls" not in str(err):
            raise
    import re

    text = jitted.lower(*leaves, values).as_text()
    targets = sorted(set(re.findall(r"custom_call @([\w.$-]+)", text)))
    checks = [jax.export.DisabledSafetyCheck.custom_call(t) for t in targets]
    return jax.export.export(jitted, disabled_checks=checks)(*leaves, values)


def maybe_exported(traced, compile_key: tuple, has_user_metrics: bool,
                   name: str = "sweep_chunk"):  # fmt: skip
    """`traced` behind an `ExportedChunk` where that is possible (module docs), else as is."""
    if has_user_metrics or not available():
        return traced
    folder = compilation_cache_dir()
    if folder is None:
        return traced
    return ExportedChunk(traced, compile_key, Path(folder) / FOLDER, name)
