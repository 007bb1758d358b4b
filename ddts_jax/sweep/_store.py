"""Sweep results on disk: one part file per chunk, then one Parquet table (host side).

While a sweep runs, every finished chunk is written atomically to `<out>.parts/`
(`chunk_NNNNNN.parquet`, and `chunk_NNNNNN.npy` with its time histories, written first), next
to a `manifest.json` holding the sweep's definition hash.  A rerun skips the chunks whose part
file exists, so an interruption at any moment (Ctrl-C, kill -9, a lost worker) loses at most
the chunks in flight.  At the end the parts are merged, in sample order, into `<out>` (and
the histories into the HDF5 file), atomically, and the parts folder is removed.  The merged
table is a pure function of the rows, so a resumed sweep ends with the same bytes as an
uninterrupted one.  The definition hash is also stored in the Parquet schema metadata: a
rerun of a finished sweep is recognised, and a different sweep is refused.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from ..io import atomic_write, atomic_write_bytes
from ._spec import SweepError, SweepSpec

META_KEY = b"ddts_sweep"


def table_from_chunk(spec: SweepSpec, names: tuple[str, ...], out: dict[str, Any]) -> pa.Table:
    """The rows of one chunk's results as a pyarrow Table (the column order of the file)."""
    cols: dict[str, Any] = {"sample": pa.array(out["sample"], pa.int64())}
    for j, key in enumerate(spec.keys):
        cols[key] = pa.array(out["values"][:, j], pa.float64())
    for j, name in enumerate(names):
        cols[name] = pa.array(out["metrics"][:, j], pa.float64())
    cols["n_steps"] = pa.array(np.asarray(out["n_steps"], np.int64), pa.int64())
    cols["t_end"] = pa.array(out["t_end"], pa.float64())
    cols["status"] = pa.array(out["status_text"], pa.string())
    if spec.accuracy is not None:  # which solver gave the row, and the fixed step's estimate
        cols["solver"] = pa.array(list(out["solver"]), pa.string())
        cols["error_estimate"] = pa.array(out["error_estimate"], pa.float64())
    grads = out["grads"]
    for g, metric in enumerate(spec.gradient_names()):
        for j, key in enumerate(spec.keys):
            cols[f"d_{metric}/d_{key}"] = pa.array(grads[:, g, j], pa.float64())
    return pa.table(cols)


def _with_meta(table: pa.Table, spec: SweepSpec) -> pa.Table:
    meta = {"hash": spec.definition_hash(), "definition": spec.definition()}
    return table.replace_schema_metadata({META_KEY: json.dumps(meta, sort_keys=True)})


def _file_meta(path: Path) -> dict | None:
    try:
        meta = pq.read_schema(path).metadata or {}
        return json.loads(meta[META_KEY])
    except (KeyError, ValueError, OSError, pa.ArrowException):
        return None


def file_hash(path: Path) -> str | None:
    """The definition hash stored in a sweep result file (None if it is not one)."""
    meta = _file_meta(path)
    return None if meta is None else meta.get("hash")


def definition_differences(stored: dict | None, current: dict, most: int = 4) -> str:
    """The settings in which two sweep definitions differ, e.g.
    "t1 2.0 -> 3.0; vary.hydraulics.beta_e 'uniform:4e8:9e8' -> 'uniform:5e8:9e8'"."""

    def flat(d: dict, prefix: str = "") -> dict:
        out = {}
        for k, v in d.items():
            if isinstance(v, dict):
                out.update(flat(v, f"{prefix}{k}."))
            else:
                out[f"{prefix}{k}"] = v
        return out

    if not isinstance(stored, dict):
        return "its settings are not recorded"
    a = flat(json.loads(json.dumps(stored, default=repr)))
    b = flat(json.loads(json.dumps(current, default=repr)))
    keys = sorted(k for k in set(a) | set(b) if a.get(k) != b.get(k))
    if not keys:
        return "the same settings, another ddts_jax version"
    shown = [f"{k} {a.get(k, '(none)')!r} -> {b.get(k, '(none)')!r}" for k in keys[:most]]
    more = f"; and {len(keys) - most} more" if len(keys) > most else ""
    return "; ".join(shown) + more


class PartStore:
    """The `<out>.parts/` folder of a running sweep."""

    def __init__(self, spec: SweepSpec, out: Path, histories: Path | None):
        self.spec, self.out, self.histories = spec, out, histories
        self.dir = out.with_name(out.name + ".parts")
        self.hash = spec.definition_hash()

    def check(self) -> None:
        """Refuse an output (or parts folder) that belongs to a different sweep."""
        if self.out.exists() and not self.dir.exists():
            meta = _file_meta(self.out)
            if meta is None:
                raise SweepError(f"{self.out}: exists and is not a ddts sweep result; "
                                 "remove it or choose another output file")  # fmt: skip
            if meta.get("hash") != self.hash:
                diff = definition_differences(meta.get("definition"), self.spec.definition())
                raise SweepError(f"{self.out}: holds a different sweep ({diff}); remove it or "
                                 "choose another output file")  # fmt: skip
        if self.dir.exists():
            manifest = self.dir / "manifest.json"
            try:
                stored = json.loads(manifest.read_text())
                got = stored["hash"]
            except (OSError, ValueError, KeyError, TypeError):
                raise SweepError(f"{self.dir}: not a ddts sweep parts folder (no readable "
                                 "manifest.json); remove it") from None  # fmt: skip
            if got != self.hash:
                diff = definition_differences(stored.get("definition"), self.spec.definition())
                raise SweepError(f"{self.dir}: partial results of a different sweep ({diff}); "
                                 "rerun that sweep to finish it, or remove the folder")  # fmt: skip

    @property
    def finished(self) -> bool:
        """The merged file exists and is this sweep (nothing left to run)."""
        return self.out.exists() and not self.dir.exists() and file_hash(self.out) == self.hash

    def open(self) -> None:
        if not self.dir.exists():
            self.dir.mkdir()
            manifest = {"hash": self.hash, "n_chunks": self.spec.n_chunks,
                        "definition": self.spec.definition()}  # fmt: skip
            text = json.dumps(manifest, sort_keys=True, indent=1, default=repr)
            atomic_write_bytes(self.dir / "manifest.json", text.encode())
        for stale in self.dir.glob(".*.tmp"):  # left by a process killed while writing
            stale.unlink(missing_ok=True)

    def part(self, index: int, suffix: str = ".parquet") -> Path:
        return self.dir / f"chunk_{index:06d}{suffix}"

    def done(self) -> int:
        """Chunks already stored in the parts folder."""
        return self.spec.n_chunks - len(self.pending()) if self.dir.exists() else 0

    def pending(self) -> list[int]:
        return [i for i in range(self.spec.n_chunks) if not self.part(i).exists()]

    def write(self, index: int, table: pa.Table, history: np.ndarray | None) -> None:
        if history is not None:  # the Parquet part marks the chunk done: write it last
            atomic_write(self.part(index, ".npy"), lambda tmp: _save_npy(tmp, history))
        atomic_write(self.part(index), lambda tmp: pq.write_table(table, tmp))

    def merge(self) -> pa.Table:
        """Merge the parts into `out` (and the histories file); remove the parts folder."""
        parts = [pq.read_table(self.part(i)) for i in range(self.spec.n_chunks)]
        table = _with_meta(pa.concat_tables(parts), self.spec)
        atomic_write(self.out, lambda tmp: pq.write_table(table, tmp))
        if self.histories is not None:
            atomic_write(self.histories, self._write_histories)
        shutil.rmtree(self.dir)
        return table

    def _write_histories(self, tmp: str) -> None:
        spec = self.spec
        first = np.load(self.part(0, ".npy"))
        write_histories_file(
            tmp, spec, (np.load(self.part(i, ".npy")) for i in range(spec.n_chunks)), first.shape
        )


def _save_npy(tmp: str, array: np.ndarray) -> None:
    with open(tmp, "wb") as fh:
        np.save(fh, array)


def history_channel_names(spec: SweepSpec) -> list[str]:
    from ..model._commands import POSE_NAMES

    names = []
    for c in spec.history_channels:
        if c in ("pose", "cmd_pose"):
            prefix = "" if c == "pose" else "cmd_"
            names += [f"{prefix}{n}" for n in POSE_NAMES]
        else:
            names += [f"{c}_{leg}" for leg in range(1, 7)]
    return names


def write_histories_file(path, spec: SweepSpec, chunks, chunk_shape) -> None:
    """HDF5: dataset `histories` (sample x time x channel), `t`, `sample`; attribute
    `channels` (the channel order) and the definition hash.  Written chunk by chunk."""
    import h5py

    n_t, n_c = chunk_shape[1], chunk_shape[2]
    with h5py.File(path, "w") as f:
        dset = f.create_dataset("histories", (spec.n_samples, n_t, n_c), dtype="f8",
                                chunks=(min(spec.chunk, spec.n_samples), n_t, n_c))  # fmt: skip
        from ..solving._simulate import sample_times

        t = sample_times(0.0, float(spec.t1), float(spec.rate))[:: spec.history_stride]
        f.create_dataset("t", data=t)
        f.create_dataset("sample", data=np.arange(spec.n_samples, dtype=np.int64))
        f.attrs["channels"] = history_channel_names(spec)
        f.attrs["ddts_sweep_hash"] = spec.definition_hash()
        start = 0
        for block in chunks:
            dset[start : start + len(block)] = block
            start += len(block)
