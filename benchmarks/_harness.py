"""The benchmark harness: worker processes, their protocol, timing summaries, the machine
record and atomic JSON writing, shared by `run.py`, its sections (`sections/`) and
`matched_accuracy.py`.  It imports no benchmark module and never JAX.

Every JAX measurement runs in a fresh worker process, `benchmarks/worker.py MODULE:FUNCTION`
(`Worker(fn, wargs)` names `fn` by its module and name), so compile times are first calls,
one measurement never warms another's caches, and the parent never imports JAX.  A worker
writes progress lines to stdout, `RESULT <tag> <json>` with its numbers (`emit`), and in the
batch protocol `READY` / `DONE <seconds>` while it reads `GO` / `EXIT` from stdin.
"""

from __future__ import annotations

import importlib
import json
import os
import platform
import queue
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

os.environ.setdefault("JAX_ENABLE_X64", "1")  # ddts_jax needs float64 (subprocesses inherit it)
HERE = Path(__file__).resolve().parent
#: the entry script of every worker process
WORKER_SCRIPT = HERE / "worker.py"
WORKER_TIMEOUT = 1800.0  # s, any single worker wait (compile of a 4096 batch included)


def summary(xs: list[float]) -> dict:
    return {
        "median": statistics.median(xs),
        "min": min(xs),
        "max": max(xs),
        "n": len(xs),
        "all": list(xs),
    }


T0 = time.perf_counter()


def log(msg: str) -> None:
    print(f"[{time.perf_counter() - T0:7.1f} s] {msg}", flush=True)


def emit(tag: str, obj) -> None:
    print(f"RESULT {tag} {json.dumps(obj)}", flush=True)


def maxrss_kib() -> int:
    import resource

    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss


# ============================================================================= worker side
def worker_spec(fn) -> str:
    """`MODULE:FUNCTION` of a worker function, as `worker.py` finds it again."""
    if fn.__module__ == "__main__":
        raise ValueError(f"worker {fn.__qualname__} is defined in a script run as __main__: "
                         "define it in a module the worker process can import")
    return f"{fn.__module__}:{fn.__qualname__}"


def worker_main(spec: str, wargs: dict) -> int:
    """Run the worker `MODULE:FUNCTION` (called by `benchmarks/worker.py`)."""
    module, _, name = spec.partition(":")
    getattr(importlib.import_module(module), name)(wargs)
    return 0


def w_rusage_wrap(a: dict) -> None:
    """Run `argv` as a child (stdin/stdout passed through), then report its peak RSS."""
    import resource
    import signal

    child = subprocess.Popen(a["argv"])
    signal.signal(signal.SIGTERM, lambda *_: child.terminate())
    rc = child.wait()
    emit(
        "rusage",
        {
            "ru_maxrss_children_kib": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss,
            "rc": rc,
        },
    )
    sys.exit(rc)


# ============================================================================= parent side
class Worker:
    """A worker process running `fn(wargs)` (a function of an importable module); a reader
    thread collects RESULT lines and protocol events.  With `wrap`, it runs under
    `w_rusage_wrap`, which reports the child's peak RSS."""

    def __init__(
        self, fn, wargs: dict, *, label: str, env: dict | None = None, wrap: bool = False
    ):
        argv = [
            sys.executable,
            str(WORKER_SCRIPT),
            "--worker",
            worker_spec(fn),
            "--wargs",
            json.dumps(wargs),
        ]
        if wrap:
            argv = [
                sys.executable,
                str(WORKER_SCRIPT),
                "--worker",
                worker_spec(w_rusage_wrap),
                "--wargs",
                json.dumps({"argv": argv}),
            ]
        full_env = dict(os.environ)
        full_env.update(env or {})
        self.label = label
        self.results: dict = {}
        self.events: queue.Queue = queue.Queue()
        self.proc = subprocess.Popen(
            argv, stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True, bufsize=1, env=full_env
        )
        self.thread = threading.Thread(target=self._read, daemon=True)
        self.thread.start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            line = line.rstrip("\n")
            if line.startswith("RESULT "):
                _, tag, payload = line.split(" ", 2)
                self.results[tag] = json.loads(payload)
            elif line == "READY" or line.startswith("DONE "):
                self.events.put(line)
            elif line.strip():
                log(f"    [{self.label}] {line}")
        self.events.put(None)

    def expect(self, prefix: str, timeout: float = WORKER_TIMEOUT) -> str:
        deadline = time.monotonic() + timeout
        while True:
            try:
                ev = self.events.get(timeout=max(0.0, deadline - time.monotonic()))
            except queue.Empty:
                raise TimeoutError(f"{self.label}: no {prefix} within {timeout:.0f} s") from None
            if ev is None:
                raise RuntimeError(f"{self.label}: exited (rc {self.proc.wait()}) before {prefix}")
            if ev.startswith(prefix):
                return ev

    def send(self, text: str) -> None:
        self.proc.stdin.write(text + "\n")
        self.proc.stdin.flush()

    def close(self, timeout: float = WORKER_TIMEOUT) -> dict:
        try:
            self.send("EXIT")
            self.proc.stdin.close()
        except (BrokenPipeError, OSError, ValueError):
            pass
        rc = self.proc.wait(timeout=timeout)
        self.thread.join(timeout=10)
        if rc != 0:
            raise RuntimeError(f"{self.label}: exit status {rc}")
        return self.results

    def kill(self) -> None:
        if self.proc.poll() is None:
            self.proc.terminate()
            try:
                self.proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait()


def run_worker(
    fn,
    wargs: dict | None = None,
    *,
    label: str | None = None,
    timeout: float = WORKER_TIMEOUT,
    env: dict | None = None,
) -> dict:
    """Run a non-interactive worker to the end; its RESULT payloads by tag."""
    w = Worker(fn, wargs or {}, label=label or fn.__name__.removeprefix("w_"), env=env)
    try:
        return w.close(timeout)
    except BaseException:
        w.kill()
        raise


def machine_info() -> dict:
    from importlib import metadata

    cpu = "unknown"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    mem = None
    try:
        for line in Path("/proc/meminfo").read_text().splitlines():
            if line.startswith("MemTotal"):
                mem = int(line.split()[1])
    except OSError:
        pass
    versions = {"python": platform.python_version()}
    for pkg in (
        "jax",
        "jaxlib",
        "diffrax",
        "equinox",
        "optimistix",
        "numpy",
        "scipy",
        "numba",
        "llvmlite",
        "matplotlib",
        "ddts_jax",
    ):
        try:
            versions[pkg] = metadata.version(pkg)
        except metadata.PackageNotFoundError:
            versions[pkg] = None
    commit = None
    try:
        git = ["git", "-C", str(HERE.parent)]
        commit = (
            subprocess.run(
                git + ["rev-parse", "HEAD"], capture_output=True, text=True, timeout=10
            ).stdout.strip()
            or None
        )
        dirty = subprocess.run(
            git + ["status", "--porcelain", "ddts_jax"], capture_output=True, text=True, timeout=10
        ).stdout.strip()
        if commit and dirty:
            commit += " (ddts_jax/ modified)"
    except (OSError, subprocess.SubprocessError):
        pass
    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "cores_available": len(os.sched_getaffinity(0)),
        "mem_total_kib": mem,
        "platform": platform.platform(),
        "versions": versions,
        "git_commit": commit,
        "xla_flags_env": os.environ.get("XLA_FLAGS", ""),
        "numba_num_threads_env": os.environ.get("NUMBA_NUM_THREADS"),
    }


def write_json(path: Path, obj: dict) -> None:
    """Write atomically: a temporary file beside `path`, then a rename."""
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=".tmp")
    try:
        with os.fdopen(fd, "w") as fh:
            json.dump(obj, fh, indent=1)
            fh.write("\n")
        os.chmod(tmp, 0o644)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise
