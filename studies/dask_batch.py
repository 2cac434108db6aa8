"""Batches of independent tasks on Dask, memoised by a hash of each task's specification.

What :mod:`studies.sweep` (a grid of designs) and :mod:`studies.campaign_dask` (a Monte-Carlo HIL campaign)
share:

* :func:`task_digest` -- the hash of one task: SHA-256 of the canonical JSON (sorted keys, no whitespace) of
  its kind, its specification (every input value, the checksums of the input files), :data:`TASK_FORMAT` and
  the versions of the packages that shape a result (:func:`synthesis.artifact.package_versions`);
* :class:`ResultStore` -- ``<out>/results/<digest>.json``, one file per finished task, written atomically
  (a temporary file and :func:`os.replace`), so that a re-run runs only the tasks whose file is missing;
* :func:`open_client` -- a :class:`distributed.Client` on an embedded :class:`distributed.LocalCluster`
  (bound to 127.0.0.1, ``processes=True``, one thread per worker, one BLAS thread per worker process, no
  dashboard) or on an existing scheduler (``scheduler="tcp://127.0.0.1:8786"``);
* :func:`run_batch` -- submits the tasks that are not in the store (each under its digest as the Dask key,
  with ``retries``), gathers them with :func:`distributed.as_completed`, stores each result as it arrives
  and calls ``on_progress(done, total, what)``.

A task function returns its row (a dict of JSON values).  It catches the errors that are findings about the
case (the project's own :class:`~suspension_core.errors.SuspensionError`: an infeasible design, a refused
configuration) and returns them as a row with ``error`` set; those rows are stored like any other.  Any
other exception escapes, so that Dask runs the task again (``retries``); once the retries are spent the
row records the exception and is *not* stored (a re-run tries it again).  A worker that dies mid-task (killed,
out of memory) loses nothing: the scheduler gives the task to another worker (up to
``distributed.scheduler.allowed-failures`` times, 3 by default) and the task, which only reads its inputs
and returns its row, gives the same row there.

Examples
--------
>>> d = task_digest("demo", {"x": 1})
>>> len(d), d == task_digest("demo", {"x": 1}), d == task_digest("demo", {"x": 2})
(64, True, False)
"""

from __future__ import annotations

import contextlib
import hashlib
import json
import logging
import os
import time
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from suspension_core.errors import ConfigError

__all__ = ["BLAS_ENV", "ERROR_COLUMNS", "TASK_FORMAT", "BatchReport", "BatchTask", "ResultStore", "check_cluster_args",
           "one_blas_thread",
           "open_client", "run_batch", "task_digest"]

log = logging.getLogger(__name__)

#: bumped when a task's row changes meaning, so that older stored results are not reused
TASK_FORMAT = 1
#: the worker processes' environment: one BLAS / OpenMP thread each (the workers are the parallelism)
BLAS_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}
#: the columns every row has: the task's digest, whether it was reused from the store, its error (or "")
ERROR_COLUMNS = ("digest", "reused", "error")


def task_digest(kind: str, spec: Mapping[str, Any]) -> str:
    """The hash a task is memoised by (see the module docstring).

    Parameters
    ----------
    kind : str
        the task's kind (``"sweep-design"``, ``"campaign-run"``, ...).
    spec : mapping
        every input of the task as JSON values (numbers, strings, lists, dicts), with the checksums of the
        files it reads.

    Returns
    -------
    str
        64 hex digits.
    """
    from synthesis.artifact import package_versions

    blob = json.dumps({"format": TASK_FORMAT, "kind": kind, "spec": spec, "versions": package_versions()},
                      sort_keys=True, separators=(",", ":"), allow_nan=False)
    return hashlib.sha256(blob.encode()).hexdigest()


@dataclass(frozen=True)
class BatchTask:
    """One task of a batch: ``fn(arg)`` on a worker gives its row.

    Attributes
    ----------
    digest : str
        :func:`task_digest` of its specification (its Dask key and its result file's name).
    label : str
        a short name for progress and messages.
    fn : callable
        a module-level function (pickled by reference to the workers).
    arg : object
        its one argument (a picklable frozen dataclass).
    """

    digest: str
    label: str
    fn: Callable[[Any], dict[str, Any]] = field(repr=False, compare=False)
    arg: Any = field(repr=False, compare=False)


class ResultStore:
    """``folder/<digest>.json``: each finished task's record ``{"digest", "label", "row"}``.

    Examples
    --------
    >>> import tempfile
    >>> with tempfile.TemporaryDirectory() as d:
    ...     s = ResultStore(d)
    ...     _ = s.put("ab" * 32, "demo", {"x": 1.5})
    ...     s.get("ab" * 32), s.get("cd" * 32)
    ({'x': 1.5}, None)
    """

    def __init__(self, folder: str | Path) -> None:
        self.folder = Path(folder)

    def path(self, digest: str) -> Path:
        return self.folder / f"{digest}.json"

    def get(self, digest: str) -> dict[str, Any] | None:
        """The stored row of ``digest``, or None (absent, or unreadable: it is run again)."""
        p = self.path(digest)
        try:
            rec = json.loads(p.read_text(encoding="utf-8"))
        except FileNotFoundError:
            return None
        except (OSError, ValueError) as exc:
            log.warning("%s: unreadable (%s): running the task again", p, exc)
            return None
        if not isinstance(rec, dict) or rec.get("digest") != digest or not isinstance(rec.get("row"), dict):
            log.warning("%s: not a result of this task: running it again", p)
            return None
        return rec["row"]

    def put(self, digest: str, label: str, row: Mapping[str, Any]) -> Path:
        """Write the record atomically (a temporary file in the same folder, then :func:`os.replace`)."""
        self.folder.mkdir(parents=True, exist_ok=True)
        p = self.path(digest)
        tmp = p.with_name(f".{p.name}.{os.getpid()}.tmp")
        text = json.dumps({"digest": digest, "label": label, "row": dict(row)}, indent=1, sort_keys=True,
                          allow_nan=True) + "\n"
        try:
            with open(tmp, "w", encoding="utf-8", newline="\n") as f:
                f.write(text)
                f.flush()
                os.fsync(f.fileno())
            os.replace(tmp, p)
        finally:
            tmp.unlink(missing_ok=True)
        return p


@contextlib.contextmanager
def one_blas_thread() -> Iterator[None]:
    """Inside a task: limit the BLAS / OpenMP pools of this process to one thread (:mod:`threadpoolctl`), also on
    the workers of a cluster this package did not start (the embedded cluster's start with :data:`BLAS_ENV`)."""
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1):
        yield


def check_cluster_args(scheduler: str | None, n_workers: int | None) -> None:
    """Refuse a bad ``n_workers``, or one given with a ``scheduler`` (an existing cluster has its own workers).

    Raises
    ------
    ConfigError
        one line naming the value.
    """
    if n_workers is not None and (isinstance(n_workers, bool) or not isinstance(n_workers, int) or
                                  not 1 <= n_workers <= 256):
        raise ConfigError(f"workers = {n_workers!r}: expected an integer in 1..256")
    if scheduler is not None:
        if n_workers is not None:
            raise ConfigError(f"workers = {n_workers} with scheduler {scheduler!r}: an existing cluster has its own "
                              "workers (give one or the other)")
        if not isinstance(scheduler, str) or not scheduler.strip():
            raise ConfigError(f"scheduler = {scheduler!r}: expected an address such as tcp://127.0.0.1:8786")


@contextlib.contextmanager
def open_client(scheduler: str | None = None, n_workers: int | None = None) -> Iterator[Any]:
    """A :class:`distributed.Client`: on the scheduler at ``scheduler``, or (None) on an embedded
    :class:`distributed.LocalCluster` of ``n_workers`` worker processes (default: the CPU count) bound to
    127.0.0.1, one thread each, the environment :data:`BLAS_ENV`, no dashboard; both closed on exit.

    Raises
    ------
    ConfigError
        ``n_workers`` not a positive integer, or with ``scheduler`` (an existing cluster has its own).
    """
    from dask.distributed import Client, LocalCluster

    check_cluster_args(scheduler, n_workers)
    if scheduler is not None:
        try:
            client = Client(scheduler.strip(), timeout="20s")
        except (OSError, TimeoutError) as exc:
            raise ConfigError(f"scheduler {scheduler!r}: cannot connect ({exc})") from None
        with client:
            yield client
        return
    n = n_workers or max(1, os.cpu_count() or 1)
    # the scheduler's HTTP routes (health, metrics) on a free loopback port too, not 8787
    with LocalCluster(n_workers=n, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None,
                      scheduler_kwargs={"dashboard_address": "127.0.0.1:0"}, env=dict(BLAS_ENV),
                      silence_logs=logging.ERROR) as cluster, Client(cluster) as client:
        yield client


@dataclass(frozen=True)
class BatchReport:
    """What :func:`run_batch` did.

    Attributes
    ----------
    rows : dict
        digest -> row (each with :data:`ERROR_COLUMNS`).
    ran, reused, failed : int
        tasks run now; taken from the store; rows with an error (stored or not).
    wall_s : float
        wall time of the batch (submission to the last result), s.
    workers : int
        workers of the cluster when the batch started (0: nothing to run, no cluster used).
    scheduler : str
        the scheduler's address ("" when no cluster was used).
    """

    rows: dict[str, dict[str, Any]]
    ran: int
    reused: int
    failed: int
    wall_s: float
    workers: int
    scheduler: str = ""


def run_batch(tasks: Sequence[BatchTask], store: ResultStore, *, scheduler: str | None = None,
              n_workers: int | None = None, retries: int = 2, force: bool = False,
              on_progress: Callable[[int, int, str], None] | None = None) -> BatchReport:
    """Run the tasks that are not in ``store`` on Dask and store each row as it arrives.

    Parameters
    ----------
    tasks : sequence of BatchTask
        the same digest twice is one task.
    store : ResultStore
    scheduler, n_workers :
        :func:`open_client`'s; no cluster is started (nor connected to) when every task is stored.
    retries : int
        how many times Dask runs a task again whose function raised (``Client.submit(retries=...)``); a
        worker that dies mid-task is handled by the scheduler (the task goes to another worker) whatever this is.
    force : bool
        run every task, stored or not.
    on_progress : callable, optional
        ``on_progress(done, total, what)`` after each result (stored ones count as done at the start).

    Returns
    -------
    BatchReport
    """
    check_cluster_args(scheduler, n_workers)
    t0 = time.perf_counter()
    unique: dict[str, BatchTask] = {}
    for t in tasks:
        unique.setdefault(t.digest, t)
    rows: dict[str, dict[str, Any]] = {}
    todo: list[BatchTask] = []
    for t in unique.values():
        row = None if force else store.get(t.digest)
        if row is None:
            todo.append(t)
        else:
            rows[t.digest] = {**row, "digest": t.digest, "reused": True}
    total, reused = len(unique), len(rows)
    if on_progress is not None:
        on_progress(reused, total, f"{reused} stored, {len(todo)} to run")
    failed = sum(1 for r in rows.values() if r.get("error"))
    if not todo:
        return BatchReport(rows=rows, ran=0, reused=reused, failed=failed, wall_s=time.perf_counter() - t0, workers=0)
    with open_client(scheduler, n_workers) as client:
        address = str(client.scheduler.address)
        workers = len(client.scheduler_info(n_workers=-1).get("workers", {}))
        failed += _gather(client, todo, store, rows, total, retries, on_progress)
    return BatchReport(rows=rows, ran=len(todo), reused=reused, failed=failed, wall_s=time.perf_counter() - t0,
                       workers=workers, scheduler=address)


def _gather(client: Any, todo: Sequence[BatchTask], store: ResultStore, rows: dict[str, dict[str, Any]], total: int,
            retries: int, on_progress: Callable[[int, int, str], None] | None) -> int:
    """Submit ``todo``, store and collect each row as it completes; the number of rows with an error."""
    from dask.distributed import as_completed

    futures = {client.submit(t.fn, t.arg, key=f"{t.label}-{t.digest[:16]}", retries=retries, pure=False): t
               for t in todo}
    failed = 0
    for fut in as_completed(list(futures)):
        t = futures[fut]
        try:
            row = dict(fut.result())
        except Exception as exc:   # retries spent, or a worker died too often: a row, not stored
            log.warning("task %s failed: %s: %s", t.label, type(exc).__name__, exc)
            row = {"error": f"{type(exc).__name__}: {' '.join(str(exc).split())}"}
            stored = False
        else:
            row.setdefault("error", "")
            stored = True
        if stored:
            store.put(t.digest, t.label, row)
        rows[t.digest] = {**row, "digest": t.digest, "reused": False}
        failed += bool(row.get("error"))
        fut.release()
        if on_progress is not None:
            on_progress(len(rows), total, t.label)
    return failed
