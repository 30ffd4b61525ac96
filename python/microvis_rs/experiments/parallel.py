"""Where a sweep's runs execute: in this process, in local worker processes, or on a Dask cluster.

Every backend calls the same ``function(context, task)`` (a module-level function, so that it
pickles by name) and yields ``(task, row or exception, attempts)`` as each run finishes, in
completion order; the caller writes the rows. A run whose worker died is run again once, elsewhere
(:data:`RETRIES`); a second death is yielded as the exception, so the run is counted once either way.

- serial (``workers=1``): in this process.
- local (``workers>1``): a ``ProcessPoolExecutor`` of spawned processes (the parent may hold threads
  of the simulated rig, which ``fork`` would copy mid-state); the context goes to each worker once.
  A killed worker breaks the whole pool (``BrokenProcessPool``): every run in flight is retried on
  a fresh pool, as the pool cannot say which run was on the dead worker.
- Dask (``scheduler``): each run a task on a running ``dask.distributed`` scheduler, the context
  scattered to every worker once. The scheduler reschedules a dead worker's task itself up to its
  ``distributed.scheduler.allowed-failures``; what still fails (``KilledWorker``) is retried once.
"""

from __future__ import annotations

import collections
import multiprocessing
import os
import signal
import sys
import time
from collections.abc import Callable, Generator, Sequence
from concurrent.futures import FIRST_COMPLETED, Future, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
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


_WORKER: tuple[Callable[[Any, Any], dict[str, Any]], Any] | None = None


def _init_worker(function: Callable[[Any, Any], dict[str, Any]], context: Any) -> None:
    global _WORKER
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle
    _WORKER = (function, context)


def _call(task: Any) -> dict[str, Any]:
    assert _WORKER is not None, "worker not initialised"
    function, context = _WORKER
    return function(context, task)


def _local(
    function: Callable[[Any, Any], dict[str, Any]], context: Any, tasks: Sequence[Any], workers: int
) -> Generator[Outcome, None, None]:
    pending = collections.deque(tasks)
    attempts: collections.Counter[int] = collections.Counter()
    spawn = multiprocessing.get_context("spawn")
    while pending:
        pool = ProcessPoolExecutor(
            workers, mp_context=spawn, initializer=_init_worker, initargs=(function, context)
        )
        inflight: dict[Future[dict[str, Any]], Any] = {}
        broken = False
        finished = False

        def refill(pool: ProcessPoolExecutor = pool, inflight: dict[Future[Any], Any] = inflight) -> None:
            # At most one run per worker in flight: a broken pool then retries only those.
            while pending and len(inflight) < workers:
                task = pending.popleft()
                attempts[task.index] += 1
                inflight[pool.submit(_call, task)] = task

        try:
            while pending or inflight:
                if not broken:
                    refill()
                if not inflight:
                    break
                done, _ = wait(inflight, return_when=FIRST_COMPLETED)
                ready: list[Outcome] = []
                for future in done:
                    task = inflight.pop(future)
                    try:
                        ready.append((task, future.result(), attempts[task.index]))
                    except BrokenProcessPool as exc:
                        broken = True
                        if attempts[task.index] > RETRIES:
                            ready.append((task, exc, attempts[task.index]))
                        else:
                            pending.appendleft(task)
                if not broken:  # before handing the rows on: no worker waits while they are written
                    refill()
                yield from ready
            finished = True
        finally:
            pool.shutdown(wait=finished, cancel_futures=True)
            if not finished:  # interrupted: stop the runs in flight too (nothing more is written)
                for child in multiprocessing.active_children():
                    child.terminate()


def _dask(
    function: Callable[[Any, Any], dict[str, Any]], context: Any, tasks: Sequence[Any], scheduler: str
) -> Generator[Outcome, None, None]:
    check_cluster()
    from distributed import Client, as_completed

    try:
        client = Client(scheduler, timeout=10)
    except OSError as exc:
        raise ClusterUnavailable(f"--scheduler {scheduler}: no Dask scheduler there ({exc})") from None
    futures: dict[Any, Any] = {}
    try:
        shared = client.scatter(context, broadcast=True)
        prefix = f"microvis-sweep-{context.digest()}-{os.getpid()}-{time.time_ns()}"
        attempts: collections.Counter[int] = collections.Counter()

        def submit(task: Any) -> Any:
            attempts[task.index] += 1
            future = client.submit(
                function, shared, task, key=f"{prefix}-{task.index}-{attempts[task.index]}"
            )
            futures[future] = task
            return future

        running = as_completed([submit(t) for t in tasks])
        for future in running:
            task = futures.pop(future)
            if future.status == "finished":
                yield task, future.result(), attempts[task.index]
                continue
            if attempts[task.index] > RETRIES:
                yield task, future.exception(), attempts[task.index]
            else:
                running.add(submit(task))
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
            self.bar.update(1)
            self.bar.set_postfix(failed=self.failed)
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
