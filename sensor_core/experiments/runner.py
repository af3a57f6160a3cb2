"""Runs experiment tasks on any concurrent.futures.Executor, with a result cache and a progress bar.

This is the harness around the pure tasks (the one place in sensor_core that touches files):
- Cache: one JSON file per task under DIR/<code fingerprint>/<task hash>.json. The fingerprint
  hashes sensor_core's source and the resources/ data the pipeline loads, so a change of the model
  or of a shipped table never serves stale results; equal parameters hit the cache across
  experiments (Fig. 9 reuses most of Table 1's trials). Files are written atomically.
- Executors: InlineExecutor (jobs 1: in this process, easy to debug), ProcessPoolExecutor (jobs
  N), or a dask.distributed cluster's executor (`--scheduler ADDRESS`, optional extra). Tasks are
  submitted sorted by scene so that a worker's renderer cache stays warm.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import sys
import time
from concurrent.futures import Executor, Future, ProcessPoolExecutor, as_completed
from pathlib import Path

from .tasks import Task, run_task

PACKAGE_DIR = Path(__file__).resolve().parents[1]
RESOURCES_DIR = PACKAGE_DIR.parent / "resources"


def default_cache_dir() -> Path:
    base = os.environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "vs-groundstation" / "experiments"


def code_fingerprint() -> str:
    """Hash of everything a task result depends on: sensor_core's modules and the shipped data."""
    h = hashlib.sha256()
    files = sorted(PACKAGE_DIR.rglob("*.py")) + sorted(RESOURCES_DIR.glob("*.json"))
    for f in files:
        if f.parent.name == "experiments" and f.name not in ("tasks.py",):
            continue              # the harness, summaries and plots do not change task results
        h.update(f.relative_to(PACKAGE_DIR.parent).as_posix().encode())
        h.update(f.read_bytes())
    return h.hexdigest()[:16]


def json_safe(value):
    """JSON cannot hold NaN: store None, read it back as NaN."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    return value


def from_json(value):
    if value is None:
        return math.nan
    if isinstance(value, dict):
        return {k: from_json(v) for k, v in value.items()}
    if isinstance(value, list):
        return [from_json(v) for v in value]
    return value


class Cache:
    """Task results on disk, keyed by the task's parameters and the code fingerprint."""

    def __init__(self, root: Path | None, fingerprint: str | None = None):
        self.root = None if root is None else Path(root) / (fingerprint or code_fingerprint())
        if self.root is not None:
            self.root.mkdir(parents=True, exist_ok=True)

    @staticmethod
    def key(task: Task) -> str:
        blob = json.dumps(task.describe(), sort_keys=True)
        return hashlib.sha256(blob.encode()).hexdigest()[:24]

    def _path(self, task: Task) -> Path:
        return self.root / f"{self.key(task)}.json"

    def get(self, task: Task):
        """(result, seconds it took to compute), or None when the task must be computed."""
        if self.root is None:
            return None
        try:
            doc = json.loads(self._path(task).read_text())
        except (OSError, ValueError):
            return None               # missing or half-written: compute again
        if doc.get("task") != task.describe() or "result" not in doc:
            return None
        return from_json(doc["result"]), float(doc.get("seconds", 0.0))

    def put(self, task: Task, result: dict, seconds: float = 0.0) -> None:
        if self.root is None:
            return
        path = self._path(task)
        tmp = path.with_suffix(f".{os.getpid()}.tmp")
        tmp.write_text(json.dumps({"task": task.describe(), "result": json_safe(result), "seconds": seconds}))
        os.replace(tmp, path)


class InlineExecutor(Executor):
    """Runs each task at submit time in the calling process (jobs 1)."""

    def submit(self, fn, /, *args, **kwargs):
        f: Future = Future()
        try:
            f.set_result(fn(*args, **kwargs))
        except BaseException as exc:  # the caller sees it through the future, as with a pool
            f.set_exception(exc)
        return f


class Progress:
    """A one-line progress bar on stderr (a line every 10 % when stderr is not a terminal)."""

    def __init__(self, label: str, total: int, stream=None, enabled: bool = True, skipped: int = 0):
        self.label, self.total = label, total
        self.stream = stream or sys.stderr
        self.enabled = enabled and total > 0
        self.done = 0
        self.skipped = skipped           # cache hits: done without taking time
        self.t0 = time.monotonic()
        self._tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._next_report = 0.1

    def update(self, n: int = 1) -> None:
        self.done += n
        if not self.enabled:
            return
        frac = self.done / self.total
        elapsed = time.monotonic() - self.t0
        computed = self.done - self.skipped
        eta = elapsed / computed * (self.total - self.done) if computed > 0 else math.nan
        bar = "#" * int(30 * frac) + "." * (30 - int(30 * frac))
        left = f"~{eta:4.0f} s left" if math.isfinite(eta) else "from the cache"
        line = f"{self.label} [{bar}] {self.done}/{self.total}  {elapsed:5.0f} s, {left}"
        if self._tty:
            self.stream.write("\r" + line + ("\n" if self.done == self.total else ""))
            self.stream.flush()
        elif frac >= self._next_report or self.done == self.total:
            self.stream.write(line + "\n")
            self.stream.flush()
            self._next_report = math.floor(frac * 10 + 1) / 10


def timed_task(task: Task) -> tuple[dict, float]:
    """What the executors run: the task's result and the seconds it took on its worker."""
    t0 = time.perf_counter()
    result = run_task(task)
    return result, time.perf_counter() - t0


def _sort_key(task: Task):
    a = task.args
    return (str(a.get("scene", "")), a.get("seed", 0), task.kind, json.dumps(task.describe(), sort_keys=True))


def run_tasks(tasks, executor: Executor, cache: Cache, label: str = "tasks", progress: bool = True,
              stream=None) -> tuple[dict, dict]:
    """Results of every task (from the cache or computed on the executor) and run statistics."""
    unique = list(dict.fromkeys(tasks))
    results, todo = {}, []
    task_seconds = 0.0
    for t in unique:
        hit = cache.get(t)
        if hit is None:
            todo.append(t)
        else:
            results[t] = hit[0]
            task_seconds += hit[1]
    bar = Progress(label, len(unique), stream=stream, enabled=progress, skipped=len(results))
    bar.update(len(results))
    t0 = time.monotonic()
    futures = {executor.submit(timed_task, t): t for t in sorted(todo, key=_sort_key)}
    for f in as_completed(futures):
        t = futures[f]
        result, seconds = f.result()
        cache.put(t, result, seconds)
        task_seconds += seconds
        results[t] = from_json(json_safe(result))        # the same values a cache hit would give
        bar.update()
    return results, {"tasks": len(unique), "cached": len(unique) - len(todo), "computed": len(todo),
                     "seconds": time.monotonic() - t0, "task_seconds": task_seconds}


class ExecutorFactory:
    """Opens the executor the command line asks for and closes it (and a dask client) after."""

    def __init__(self, jobs: int = 1, scheduler: str | None = None):
        self.jobs, self.scheduler = jobs, scheduler
        self._client = None
        self.executor: Executor | None = None

    def __enter__(self) -> Executor:
        if self.scheduler:
            try:
                from distributed import Client
            except ImportError:
                raise RuntimeError("--scheduler needs dask.distributed: pip install 'vs-groundstation[cluster]'") from None
            try:
                self._client = Client(self.scheduler, timeout="10s")
            except (OSError, TimeoutError, ValueError) as exc:
                raise RuntimeError(f"cannot reach the dask scheduler at {self.scheduler}: {exc}") from None
            self.executor = self._client.get_executor()
        elif self.jobs <= 1:
            self.executor = InlineExecutor()
        else:
            self.executor = ProcessPoolExecutor(self.jobs)
        return self.executor

    def __exit__(self, *exc) -> None:
        if self.executor is not None:
            self.executor.shutdown(wait=True)
        if self._client is not None:
            self._client.close()
