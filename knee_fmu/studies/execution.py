"""Where a study's samples run and where their results go.

Three modes give identical numbers for the same samples (every sample is a
pure function of its parameters; nothing is shared between samples):

- ``serial``: in this process, in order;
- ``processes`` (default): a local process pool over the machine's cores, nothing to start;
- ``dask``: an existing Dask distributed cluster (``--scheduler ADDRESS`` or the environment
  variable ``KNEE_FMU_SCHEDULER``), or a ``LocalCluster`` started for the study (``--scheduler local``).

Results go to a :class:`SampleStore` on disk (JSON lines, one row per sample: id, parameters,
outcomes, status, error, checksum) as they finish. A study that is started again with the same store
resumes: rows already stored are never recomputed. A torn last line (an interrupted write) is cut off and
a row whose checksum does not match its content is rejected; both are reported (``SampleStore.problems``,
and on stderr) and their samples recomputed. A sample whose task raises is stored as ``failed`` with its
error and does not stop the study. Bad options raise :class:`StudyError` before any sample runs.

Pool workers watch their parent: when it dies (even by SIGKILL) they exit within about a second, and
with them the multiprocessing resource tracker, so a killed study leaves no processes behind.
"""

from __future__ import annotations

import hashlib
import json
import math
import os
import re
import sys
import threading
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from ..core.errors import KneeFmuError

SCHEDULER_ENV = "KNEE_FMU_SCHEDULER"
MODES = ("serial", "processes", "dask")
STATUSES = ("ok", "partial", "failed")      # partial: the sample ran but some outcomes did not converge
NAMED_SCHEDULERS = ("processes", "serial", "local")
CHECKSUM_KEY = "sha256"
PARENT_POLL_S = 0.5                         # how often a pool worker checks that its parent is alive
# a Dask scheduler address: [protocol://]host:port (host a name, IPv4 or [IPv6])
_ADDRESS = re.compile(r"^([a-z][a-z0-9+.-]*://)?(\[[0-9a-fA-F:.]+\]|[A-Za-z0-9_.-]+):[0-9]{1,5}/?$")


class StudyError(KneeFmuError, ValueError):
    """Bad study options or an unusable store/scheduler, raised before any sample runs."""


def available_cores() -> int:
    """Cores this process may use (affinity mask where the OS has one)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except AttributeError:  # pragma: no cover - macOS, Windows
        return max(1, os.cpu_count() or 1)


@dataclass(frozen=True)
class ExecutionPlan:
    """How to run samples: ``mode`` in MODES, ``workers`` (processes or Dask workers), Dask ``address``."""

    mode: str = "processes"
    workers: int = 1
    address: str | None = None      # "local" = start a LocalCluster; otherwise a scheduler address

    def describe(self) -> str:
        if self.mode == "serial":
            return "serial (this process)"
        if self.mode == "processes":
            return f"local process pool, {self.workers} worker(s)"
        if self.address == "local":
            return f"Dask LocalCluster, {self.workers} worker process(es)"
        return f"Dask scheduler {self.address}"


def plan_execution(scheduler=None, workers=None, environ=None) -> ExecutionPlan:
    """Resolve the execution options.

    Args:
        scheduler: None (then ``$KNEE_FMU_SCHEDULER``, else the process pool), ``"serial"``,
            ``"processes"``, ``"local"`` (Dask LocalCluster) or a Dask scheduler address
            (``tcp://host:8786``, ``host:8786``).
        workers: worker count for the pool or the LocalCluster; default: the machine's cores.
    Raises:
        StudyError: workers < 1, or a scheduler that is neither a known name nor a host:port address.
    """
    environ = os.environ if environ is None else environ
    source = "--scheduler"
    if scheduler is None or scheduler == "":
        source = f"${SCHEDULER_ENV}" if environ.get(SCHEDULER_ENV) else source
        scheduler = environ.get(SCHEDULER_ENV) or "processes"
    scheduler = str(scheduler).strip()
    if scheduler not in NAMED_SCHEDULERS and not _ADDRESS.match(scheduler):
        raise StudyError(f"{source} {scheduler!r}: must be 'processes' (local process pool), 'serial' (this process), "
                         "'local' (a Dask LocalCluster) or a Dask scheduler address host:port, e.g. tcp://127.0.0.1:8786")
    if workers is not None:
        if isinstance(workers, bool) or int(workers) != workers or workers < 1:
            raise StudyError(f"--workers = {workers!r}: must be an integer >= 1")
        workers = int(workers)
    n = workers or available_cores()
    if scheduler == "serial":
        return ExecutionPlan("serial", 1)
    if scheduler == "processes":
        return ExecutionPlan("processes", n)
    if scheduler == "local":
        return ExecutionPlan("dask", n, "local")
    return ExecutionPlan("dask", n, scheduler)


# ---------------------------------------------------------------------------
# the on-disk store

class SampleStore:
    """Append-only JSON-lines file of sample rows, with a header that identifies the study.

    The first line is ``{"header": {...}, "fingerprint": "..."}``; every other line is one row
    ``{"id", "params", "outcomes", "status", "error", "wall_s", ..., "sha256"}``; ``sha256`` is the
    checksum of the row's other fields (:func:`row_checksum`). Rows are flushed as they are written
    (fsync at most once a second), so an interrupted study loses at most the samples in flight.

    When the store is opened again, a torn last line is cut off (the file is truncated) and a line that is
    not valid JSON or whose checksum does not match is rejected (the file is rewritten without it). Each
    repair is a message in ``problems`` (also printed to stderr); the samples concerned are not in
    ``rows``, so the study recomputes them. Rows without a checksum (stores written before checksums)
    are used, with one message saying how many.
    """

    def __init__(self, path, header: dict | None = None):
        self.path = Path(path) if path is not None else None
        self.header = dict(header or {})
        self.fingerprint = fingerprint(self.header)
        self.rows: dict = {}
        self.problems: list = []
        self._fh = None
        self._last_sync = 0.0
        if self.path is not None:
            self._open()

    @classmethod
    def memory(cls, header=None) -> "SampleStore":
        """A store that keeps rows in memory only (inner loops of an optimizer)."""
        return cls(None, header)

    def _open(self):
        self.path.parent.mkdir(parents=True, exist_ok=True)
        if self.path.exists() and self.path.stat().st_size > 0:
            self._load()
        new = not self.path.exists() or self.path.stat().st_size == 0
        self._fh = open(self.path, "a")
        if new:
            self._write({"header": self.header, "fingerprint": self.fingerprint}, sync=True)

    def _report(self, message):
        self.problems.append(message)
        print(f"knee-fmu: warning: {message}", file=sys.stderr)

    def _load(self):
        """Read the rows; cut a torn last line, drop rejected lines (rewriting the file), report both."""
        with open(self.path, "rb") as fh:
            data = fh.read()
        lines = data.split(b"\n")
        keep = []               # raw lines (without newline) that stay in the file
        rejected = 0
        unchecked = 0
        torn = None
        for k, raw in enumerate(lines):
            last = k == len(lines) - 1
            if not raw.strip():
                if not last:
                    keep.append(raw)
                continue
            if last:            # no newline yet: the row was being written
                torn = raw
                break
            try:
                doc = json.loads(raw)
            except (json.JSONDecodeError, UnicodeDecodeError):
                doc = None
            if k == 0:
                if not isinstance(doc, dict) or doc.get("fingerprint") != self.fingerprint:
                    old = doc.get("header", {}) if isinstance(doc, dict) else {}
                    raise StudyError(
                        f"the store {self.path} belongs to a different study "
                        f"({_header_diff(old, self.header)}); "
                        "use another --out folder or delete the store to start again")
                keep.append(raw)
                continue
            problem = _row_problem(doc)
            if problem is not None:
                rejected += 1
                self._report(f"store {self.path}, line {k + 1}: row rejected ({problem}); its sample will be recomputed")
                continue
            if CHECKSUM_KEY not in doc:
                unchecked += 1
            keep.append(raw)
            self.rows[int(doc["id"])] = doc
        if torn is not None:
            self._report(f"store {self.path}: torn last line ({len(torn)} bytes, an interrupted write) cut off; "
                         "its sample will be recomputed")
        if unchecked:
            self._report(f"store {self.path}: {unchecked} row(s) without a checksum (an older store) used unchecked")
        if rejected or torn is not None:
            text = b"".join(raw + b"\n" for raw in keep)
            if rejected:        # rewrite without the rejected lines (atomically)
                tmp = self.path.with_name(self.path.name + ".tmp")
                tmp.write_bytes(text)
                os.replace(tmp, self.path)
            else:
                with open(self.path, "r+b") as fh:
                    fh.truncate(len(text))

    def _write(self, doc, sync=False):
        self._fh.write(json.dumps(doc, allow_nan=False) + "\n")
        self._fh.flush()
        now = time.monotonic()
        if sync or now - self._last_sync > 1.0:
            os.fsync(self._fh.fileno())
            self._last_sync = now

    def append(self, row: dict):
        """Store one finished sample (replaces nothing: a stored id is never recomputed)."""
        row = _json_safe(row)
        row.pop(CHECKSUM_KEY, None)
        row[CHECKSUM_KEY] = row_checksum(row)
        self.rows[int(row["id"])] = row
        if self._fh is not None:
            self._write(row)

    def close(self):
        if self._fh is not None:
            self._fh.flush()
            os.fsync(self._fh.fileno())
            self._fh.close()
            self._fh = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()


def row_checksum(row: dict) -> str:
    """SHA-256 (hex) of a row's canonical JSON without its checksum field."""
    body = {k: v for k, v in row.items() if k != CHECKSUM_KEY}
    return hashlib.sha256(json.dumps(body, sort_keys=True, allow_nan=False).encode()).hexdigest()


def _row_problem(doc):
    """Why a parsed store line cannot be used as a row (None if it can)."""
    if not isinstance(doc, dict):
        return "not valid JSON"
    try:
        int(doc["id"])
    except (KeyError, TypeError, ValueError):
        return "no integer id"
    for key in ("params", "outcomes", "status"):
        if key not in doc:
            return f"no {key!r} field"
    if CHECKSUM_KEY in doc and doc[CHECKSUM_KEY] != row_checksum(doc):
        return f"checksum mismatch for sample {doc['id']}: the row was changed after it was written"
    return None


def fingerprint(header: dict) -> str:
    return hashlib.sha256(json.dumps(_json_safe(header), sort_keys=True).encode()).hexdigest()[:16]


def _header_diff(old, new):
    keys = sorted(set(old) | set(new))
    diff = [k for k in keys if json.dumps(_json_safe(old.get(k)), sort_keys=True) != json.dumps(_json_safe(new.get(k)), sort_keys=True)]
    return "differs in: " + ", ".join(diff) if diff else "different fingerprint"


def _json_safe(value):
    """NaN/inf -> None, numpy scalars/arrays -> Python, recursively."""
    if isinstance(value, dict):
        return {str(k): _json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_json_safe(v) for v in value]
    if hasattr(value, "tolist") and not isinstance(value, (str, bytes)):
        return _json_safe(value.tolist())
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    return value


# ---------------------------------------------------------------------------
# running samples

def run_one(task, context, sample_id, params) -> dict:
    """Run ``task(context, params)`` and turn its result or its exception into a store row.

    The task returns ``{"outcomes": {...}, "status": "ok"|"partial", "error": str|None, ...}``;
    any extra keys are kept in the row. An exception (not KeyboardInterrupt) makes a failed row.
    """
    t = time.perf_counter()
    try:
        result = dict(task(context, params))
        result.setdefault("status", "ok")
        result.setdefault("error", None)
        result.setdefault("outcomes", {})
    except Exception as exc:  # noqa: BLE001 - a failing sample is a result, not a crash
        tb = traceback.extract_tb(exc.__traceback__)
        where = f" at {Path(tb[-1].filename).name}:{tb[-1].lineno}" if tb else ""
        result = {"status": "failed", "error": f"{type(exc).__name__}: {exc}{where}", "outcomes": {}}
    result.update(id=int(sample_id), params=params, wall_s=time.perf_counter() - t, pid=os.getpid())
    return result


_WORKER_CONTEXT = {}


def _pool_init(context, parent_pid=None):
    _WORKER_CONTEXT["context"] = context
    _WORKER_CONTEXT["pid"] = os.getpid()
    if parent_pid is not None:
        watch_parent(parent_pid)


def watch_parent(parent_pid, interval=PARENT_POLL_S):
    """Exit this process as soon as ``parent_pid`` is no longer its parent (the parent died: we were re-parented).

    A daemon thread polls ``os.getppid()``; ``os._exit`` ends the process even while the main thread
    computes a sample, so a SIGKILLed study leaves no workers (and hence no resource tracker) behind.
    """
    def watch():
        while os.getppid() == parent_pid:
            time.sleep(interval)
        os._exit(1)

    if os.getppid() != parent_pid:
        os._exit(1)
    threading.Thread(target=watch, name="knee-fmu-parent-watch", daemon=True).start()


def _pool_call(task, sample_id, params):
    return run_one(task, _WORKER_CONTEXT["context"], sample_id, params)


def _pool_ping():
    return os.getpid()


def _dask_call(task, context, sample_id, params):
    return run_one(task, context, sample_id, params)


class Runner:
    """Opens the plan's executor once (pool, LocalCluster or client) and runs batches of samples on it.

    Use as a context manager. ``open()`` connects to the scheduler, so an unreachable one fails
    before any work. The process pool (and the Dask copy of the context) is kept between
    ``run`` calls with the same context, so an optimizer's many small batches pay the start once.
    """

    def __init__(self, plan: ExecutionPlan, connect_timeout=5.0):
        self.plan = plan
        self.connect_timeout = connect_timeout
        self._client = None
        self._cluster = None
        self._pool = None
        self._pool_context = None
        self._scattered = None        # (context, future)

    def open(self):
        if self.plan.mode != "dask" or self._client is not None:
            return self
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:  # pragma: no cover
            raise StudyError("the Dask scheduler needs dask[distributed]: pip install 'knee_fmu[studies]'") from exc
        if self.plan.address == "local":
            self._cluster = LocalCluster(n_workers=self.plan.workers, threads_per_worker=1, processes=True,
                                         dashboard_address=None, silence_logs=40)
            self._client = Client(self._cluster)
        else:
            try:
                self._client = Client(self.plan.address, timeout=self.connect_timeout)
            except (OSError, TimeoutError, ValueError) as exc:
                raise StudyError(f"cannot reach the Dask scheduler {self.plan.address!r} "
                                 f"(from --scheduler or ${SCHEDULER_ENV}): {exc}") from None
        return self

    def close(self):
        if self._pool is not None:
            self._pool.shutdown(wait=True, cancel_futures=True)
            self._pool = None
            self._pool_context = None
        self._scattered = None
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self):
        return self.open()

    def __exit__(self, *exc):
        self.close()

    def run(self, task, context, samples, store: SampleStore, desc="samples", progress=True, on_row=None):
        """Run the samples that ``store`` does not hold yet; returns ``(rows by id, number computed)``.

        Args:
            task: top-level function ``task(context, params) -> dict`` (picklable by reference).
            context: read-only data shared by every sample (sent once per worker).
            samples: list of ``(id, params)``; params must be JSON-serialisable.
            store: where rows go as they finish; ids already stored are skipped.
            on_row: optional callback for each finished row.
        """
        todo = [(int(i), p) for i, p in samples if int(i) not in store.rows]
        ids = [int(i) for i, _ in samples]
        bar = _progress_bar(len(ids), len(ids) - len(todo), desc, progress)
        failed = sum(1 for i in ids if store.rows.get(i, {}).get("status") == "failed")
        bar.set_postfix(failed=failed, refresh=False)

        def finish(row):
            nonlocal failed
            store.append(row)
            failed += row["status"] == "failed"
            bar.set_postfix(failed=failed, refresh=False)
            bar.update(1)
            if on_row is not None:
                on_row(row)

        try:
            if todo:
                if self.plan.mode == "serial":
                    for i, p in todo:
                        finish(run_one(task, context, i, p))
                elif self.plan.mode == "processes":
                    self._run_pool(task, context, todo, finish)
                else:
                    self.open()
                    self._run_dask(task, context, todo, finish)
        finally:
            bar.close()
        return {i: store.rows[i] for i in sorted(set(ids)) if i in store.rows}, len(todo)

    def prepare(self, context):
        """Start the worker processes for ``context`` now (they import and load while this process works)."""
        if self.plan.mode == "processes":
            self._ensure_pool(context)
            for _ in range(self.plan.workers):
                self._pool.submit(_pool_ping)
        return self

    def _ensure_pool(self, context):
        import multiprocessing as mp
        from concurrent.futures import ProcessPoolExecutor

        if self._pool is None or self._pool_context is not context:
            if self._pool is not None:
                self._pool.shutdown(wait=True)
            # spawn: no threads or locks of this process leak into the workers
            self._pool = ProcessPoolExecutor(max_workers=self.plan.workers, mp_context=mp.get_context("spawn"),
                                             initializer=_pool_init, initargs=(context, os.getpid()))
            self._pool_context = context

    def _run_pool(self, task, context, todo, finish):
        from concurrent.futures import FIRST_COMPLETED, wait

        self._ensure_pool(context)
        pending = {self._pool.submit(_pool_call, task, i, p) for i, p in todo}
        try:
            while pending:
                done, pending = wait(pending, return_when=FIRST_COMPLETED)
                for fut in done:
                    finish(fut.result())
        except BaseException:
            for fut in pending:
                fut.cancel()
            self._pool.shutdown(wait=False, cancel_futures=True)
            self._pool = None
            self._pool_context = None
            raise

    def _run_dask(self, task, context, todo, finish):
        from distributed import as_completed

        client = self._client
        if self._scattered is None or self._scattered[0] is not context:
            self._scattered = (context, client.scatter(context, broadcast=True, hash=False))
        ctx = self._scattered[1]
        futures = [client.submit(_dask_call, task, ctx, i, p, pure=False) for i, p in todo]
        try:
            for fut in as_completed(futures):
                finish(fut.result())
        except BaseException:
            client.cancel(futures)
            raise


def _progress_bar(total, initial, desc, enabled):
    from tqdm import tqdm

    return tqdm(total=total, initial=initial, desc=desc, unit="sample", file=sys.stderr, disable=not enabled,
                dynamic_ncols=True, smoothing=0.1)


__all__ = ["ExecutionPlan", "Runner", "SampleStore", "StudyError", "SCHEDULER_ENV", "available_cores",
           "plan_execution", "run_one", "fingerprint", "row_checksum", "watch_parent"]
