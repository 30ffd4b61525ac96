"""Where a sweep's runs execute: in this process, in local worker processes, or on a Dask cluster.

Every backend calls the same ``function(context, task)`` (a module-level function, so that it
pickles by name) and yields ``(task, row or exception, attempts)`` as each run finishes, in
completion order; the caller writes the rows. A run whose worker died is run again once, elsewhere
(:data:`RETRIES`); a second death is yielded as the exception, so the run is counted once either way.

- serial (``workers=1``): in this process.
- local (``workers>1``): spawned worker processes, started once for the whole sweep and sent the
  context once each; tasks go to them in chunks and rows come back one by one, as each run ends, so
  a worker never waits for the parent. A killed worker loses only its run in progress (the first
  it has not answered): that run is retried once and the rest of its chunk is sent elsewhere.
- Dask (``scheduler``): chunks of runs as tasks on a running ``dask.distributed`` scheduler, the
  context scattered to every worker once. The scheduler reschedules a dead worker's task itself up
  to its ``distributed.scheduler.allowed-failures``; a chunk that still fails (``KilledWorker``) has
  each of its runs retried once alone.
"""

from __future__ import annotations

import collections
import contextlib
import multiprocessing
import os
import pickle
import signal
import sys
import time
from collections.abc import Callable, Generator, Sequence
from multiprocessing.connection import Connection, wait
from typing import Any, TextIO

RETRIES = 1
Outcome = tuple[Any, "dict[str, Any] | BaseException", int]


class ClusterUnavailable(RuntimeError):
    """``--scheduler`` without Dask installed, or no scheduler at the address."""


def check_cluster() -> None:
    """Raise :class:`ClusterUnavailable` unless Dask's distributed scheduler can be used."""
    try:
        import distributed  # noqa: F401
    except ImportError:
        raise ClusterUnavailable(
            "--scheduler needs Dask's distributed scheduler: pip install 'microvis-rs[cluster]'"
        ) from None


def default_workers() -> int:
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def execute(
    function: Callable[[Any, Any], dict[str, Any]],
    context: Any,
    tasks: Sequence[Any],
    *,
    workers: int = 1,
    scheduler: str | None = None,
) -> Generator[Outcome, None, None]:
    if scheduler is not None:
        return _dask(function, context, tasks, scheduler)
    if workers < 1:
        raise ValueError(f"workers: expected at least 1, got {workers}")
    if workers == 1:
        return ((t, function(context, t), 1) for t in tasks)
    return _local(function, context, tasks, workers)


# Runs a worker is sent ahead of time: at least one, at most MAX_CHUNK; the remaining runs over
# CHUNKS_PER_WORKER x workers, so that chunks shrink towards the end and the workers finish together.
MAX_CHUNK, CHUNKS_PER_WORKER = 16, 4


def chunk_size(remaining: int, workers: int) -> int:
    return max(1, min(MAX_CHUNK, -(-remaining // (CHUNKS_PER_WORKER * workers))))


def _serve(connection: Connection, payload: bytes) -> None:
    """A worker: unpickle ``(function, context)`` once, say so, then run every chunk of tasks it is
    sent, sending each row back as soon as it is made; ``None`` ends it."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    function, context = pickle.loads(payload)
    connection.send(None)
    while (chunk := connection.recv()) is not None:
        for task in chunk:
            connection.send((task.index, function(context, task)))


# Read by numpy's BLAS when it loads. The runs' matrices are tiny, and idle OpenBLAS threads spin:
# two workers with a thread per core each ran no faster than one process (x0.95 against x1.6 with
# one thread each, 2,005 scene runs). Dask's nanny sets the same for its workers.
BLAS_THREADS = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")


@contextlib.contextmanager
def _one_blas_thread() -> Generator[None, None, None]:
    """The environment a worker is spawned with: one BLAS thread, unless the user chose."""
    added = [name for name in BLAS_THREADS if name not in os.environ]
    os.environ.update(dict.fromkeys(added, "1"))
    try:
        yield
    finally:
        for name in added:
            os.environ.pop(name, None)


class _Worker:
    """A spawned worker process (the parent may hold threads of the simulated rig, which ``fork``
    would copy mid-state) and the runs it was sent and has not answered yet, in order: it runs them
    one after the other, so the first is the one in progress."""

    def __init__(self, spawn: Any, payload: bytes) -> None:
        self.connection, child = spawn.Pipe()
        self.process = spawn.Process(target=_serve, args=(child, payload), daemon=True)
        with _one_blas_thread():
            self.process.start()
        child.close()
        self.ready = False
        self.sent: collections.deque[Any] = collections.deque()

    def send(self, chunk: list[Any]) -> bool:
        """Sends ``chunk``; False when the worker is already gone (its pipe broke): then none of it
        counts as sent, and the death is handled as any other."""
        try:
            self.connection.send(chunk)
        except OSError:
            return False
        self.sent.extend(chunk)
        return True

    def receive(self) -> tuple[list[tuple[Any, dict[str, Any]]], bool]:
        """The rows that have arrived, and whether the worker is still alive (asked first: what a
        dead worker sent is all there to read)."""
        alive = self.process.is_alive()
        rows = []
        try:
            while self.connection.poll():
                message = self.connection.recv()
                if message is None:
                    self.ready = True
                    continue
                index, row = message
                task = self.sent.popleft()
                assert task.index == index, f"worker answered run {index} for run {task.index}"
                rows.append((task, row))
        except (EOFError, OSError):  # gone (a torn last message is not a row)
            return rows, False
        return rows, alive

    def stop(self, wait: bool) -> None:
        if wait:
            with contextlib.suppress(OSError):
                self.connection.send(None)
            self.process.join(timeout=10)
        if self.process.is_alive():
            self.process.terminate()
            self.process.join(timeout=10)
        self.connection.close()


def _local(
    function: Callable[[Any, Any], dict[str, Any]], context: Any, tasks: Sequence[Any], workers: int
) -> Generator[Outcome, None, None]:
    """Workers started once and kept: the context is pickled once and sent once to each, the tasks
    in chunks, the rows back one at a time. A worker that dies loses only the run in progress: it
    is run again once (:data:`RETRIES`) and the rest of its chunks go back to the queue."""
    pending = collections.deque(tasks)
    attempts: collections.Counter[int] = collections.Counter()  # deaths while running each run
    spawn = multiprocessing.get_context("spawn")
    payload = pickle.dumps((function, context))
    pool: list[_Worker] = []
    finished = False
    killed_starting = 0
    try:
        pool = [_Worker(spawn, payload) for _ in range(min(workers, len(pending)))]
        while pending or any(w.sent for w in pool):
            for worker in pool:
                size = chunk_size(len(pending), len(pool))
                if worker.ready and pending and len(worker.sent) < size:
                    chunk = [pending.popleft() for _ in range(min(size, len(pending)))]
                    if not worker.send(chunk):  # it died since its last answer: back to the queue
                        pending.extendleft(reversed(chunk))
            wait([w.connection for w in pool] + [w.process.sentinel for w in pool])
            for worker in list(pool):
                rows, alive = worker.receive()
                yield from ((task, row, attempts[task.index] + 1) for task, row in rows)
                if alive:
                    continue
                worker.process.join(timeout=5)  # its exit code (a closed pipe can come first)
                code = worker.process.exitcode
                if not worker.ready:
                    # Killed by a signal while starting (nothing sent to it yet): replaced, a few
                    # times at most; one that fails by itself would fail again.
                    killed_starting += 1
                    if code is None or code >= 0 or killed_starting > workers:
                        raise RuntimeError(f"a sweep worker failed to start (exit code {code})")
                pool.remove(worker)
                worker.stop(wait=False)
                if worker.sent:
                    lost = worker.sent.popleft()
                    attempts[lost.index] += 1
                    pending.extendleft(reversed(worker.sent))
                    if attempts[lost.index] > RETRIES:
                        yield lost, ChildProcessError(f"worker exit code {code}"), attempts[lost.index]
                    else:
                        pending.appendleft(lost)
                if pending:
                    pool.append(_Worker(spawn, payload))
        finished = True
    finally:  # interrupted (or closed early): stop the runs in flight too (nothing more is written)
        for worker in pool:
            worker.stop(wait=finished)


def chunks(tasks: Sequence[Any], workers: int) -> list[list[Any]]:
    """``tasks`` cut in chunks of :func:`chunk_size`, shrinking towards the end."""
    out, start = [], 0
    while start < len(tasks):
        size = chunk_size(len(tasks) - start, workers)
        out.append(list(tasks[start : start + size]))
        start += size
    return out


def _run_chunk(
    function: Callable[[Any, Any], dict[str, Any]], context: Any, chunk: Sequence[Any]
) -> list[dict[str, Any]]:
    return [function(context, task) for task in chunk]


def _dask(
    function: Callable[[Any, Any], dict[str, Any]], context: Any, tasks: Sequence[Any], scheduler: str
) -> Generator[Outcome, None, None]:
    """Chunks of runs as Dask tasks (a task costs the scheduler ~ms, a scene-plant run ~10 ms); a
    chunk's rows arrive when all of it is done. A chunk that fails (its worker died more often than
    the scheduler retries) is split and each of its runs retried once alone, so that one run that
    kills its worker loses only itself."""
    check_cluster()
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise ClusterUnavailable(f"--scheduler {scheduler}: no Dask scheduler there ({exc})") from None
    futures: dict[Any, tuple[list[Any], int]] = {}
    try:
        shared = [client.scatter(context, broadcast=True)]
        prefix = f"microvis-sweep-{context.digest()}-{os.getpid()}-{time.time_ns()}"
        workers = max(1, len(client.scheduler_info().get("workers", {})))

        def submit(chunk: list[Any], attempt: int) -> Any:
            if shared[0].status != "finished":  # every worker holding it died: scatter it again
                shared[0] = client.scatter(context, broadcast=True)
            key = f"{prefix}-{chunk[0].index}-{len(chunk)}-{attempt}"
            future = client.submit(_run_chunk, function, shared[0], chunk, key=key)
            futures[future] = (chunk, attempt)
            return future

        running = as_completed([submit(chunk, 1) for chunk in chunks(tasks, workers)])
        for future in running:
            chunk, attempt = futures.pop(future)
            if future.status == "finished":
                yield from ((task, row, attempt) for task, row in zip(chunk, future.result(), strict=True))
            elif attempt > RETRIES:
                try:
                    error = future.exception()
                except BaseException as exc:  # cancelled (its data lost with its workers)
                    error = exc
                yield from ((task, error, attempt) for task in chunk)
            else:
                for task in chunk:
                    running.add(submit([task], attempt + 1))
    finally:
        client.cancel(list(futures))
        client.close()


class Progress:
    """done / total, failures so far, rate and time left: a bar on a terminal (tqdm), else a plain
    line at most every ``every_s`` seconds and at the end."""

    def __init__(
        self, total: int, done: int = 0, failed: int = 0, stream: TextIO | None = None, every_s: float = 10.0
    ) -> None:
        self.stream = stream or sys.stderr
        self.total, self.done, self.failed = total, done, failed
        self.resumed = done
        self.started = self.last = time.monotonic()
        self.every_s = every_s
        self.bar = None
        if self.stream.isatty():
            from tqdm import tqdm

            self.bar = tqdm(total=total, initial=done, file=self.stream, unit="run", desc="sweep")
            self.bar.set_postfix(failed=failed)

    def update(self, success: bool) -> None:
        self.done += 1
        self.failed += not success
        if self.bar is not None:
            if not success:  # the bar redraws itself at most every 0.1 s; a postfix would redraw it
                self.bar.set_postfix(failed=self.failed, refresh=False)
            self.bar.update(1)
            return
        now = time.monotonic()
        if now - self.last >= self.every_s or self.done == self.total:
            self.last = now
            print(f"[microvis] {self.line(now)}", file=self.stream, flush=True)

    def line(self, now: float) -> str:
        new = self.done - self.resumed
        rate = new / max(now - self.started, 1e-9)
        left = (self.total - self.done) / rate if rate > 0 else float("inf")
        eta = "?" if left == float("inf") else time.strftime("%H:%M:%S", time.gmtime(left))
        return (
            f"sweep: {self.done}/{self.total} runs, {self.failed} failed, {60 * rate:.0f} runs/min, ETA {eta}"
        )

    def close(self) -> None:
        if self.bar is not None:
            self.bar.close()
