"""Run independent tasks in this process, on a local process pool or on a Dask cluster.

One way to fan work out, shared by ``fpev-can sweep`` (a point per task) and
``fpev-can replay`` over many logs (a log per task). A task is ``(key, args)``; the
function must be importable (a module-level function) and its arguments plain data.
Outcomes come back as they finish: ``(key, result, error, seconds)``, with ``error`` the
exception text of a task that raised (the other tasks go on).
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import signal
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from fpev_can.errors import FpevError

Task = tuple[str, tuple]
Outcome = tuple[str, Any, str | None, float]  # key, result, error, seconds


_PR_SET_PDEATHSIG = 1  # linux/prctl.h


def _worker_init(parent_pid: int) -> None:
    """In each pool worker: ignore Ctrl-C (it goes to the whole process group: the parent
    handles it) and die with the parent, however it ends (SIGTERM, SIGKILL, a crash), so
    no worker runs on holding the terminal's or a pipe's stdout open."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    die_with_parent(parent_pid)


def die_with_parent(parent_pid: int) -> None:
    """This process gets SIGKILL when its parent ``parent_pid`` ends, however it ends
    (Linux's PR_SET_PDEATHSIG); exits at once if that parent is already gone."""
    try:
        import ctypes

        libc = ctypes.CDLL(None, use_errno=True)
        libc.prctl(_PR_SET_PDEATHSIG, signal.SIGKILL, 0, 0, 0)
    except (OSError, AttributeError):  # not Linux: the parent's SIGTERM handler remains
        pass
    if os.getppid() != parent_pid:  # the parent died before prctl took effect
        os._exit(1)


def make_pool(workers: int) -> ProcessPoolExecutor:
    """A local process pool: spawned workers that die with this process."""
    ctx = multiprocessing.get_context("spawn")  # no fork of a threaded parent
    return ProcessPoolExecutor(
        max_workers=workers, mp_context=ctx, initializer=_worker_init, initargs=(os.getpid(),)
    )


class TermAsInterrupt:
    """While tasks run in the main thread, SIGTERM stops them as Ctrl-C does: the pool's
    workers are terminated and a sweep's folder stays resumable."""

    def __enter__(self) -> TermAsInterrupt:
        self.old: Any = None
        with contextlib.suppress(ValueError):  # not the main thread: leave SIGTERM alone
            self.old = signal.signal(signal.SIGTERM, self._raise)
        return self

    @staticmethod
    def _raise(signum: int, _frame: Any) -> None:
        raise KeyboardInterrupt(f"signal {signum}")

    def __exit__(self, *exc: object) -> None:
        if self.old is not None:
            signal.signal(signal.SIGTERM, self.old)


def _timed(fn: Callable[..., Any], args: tuple) -> tuple[Any, float]:
    t0 = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - t0


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_tasks(
    fn: Callable[..., Any],
    tasks: list[Task],
    *,
    workers: int = 1,
    scheduler: str | None = None,
    connect_timeout_s: float = 20.0,
    key_prefix: str = "fpev",
) -> tuple[str, Iterator[Outcome]]:
    """(where the tasks run, their outcomes as they finish).

    ``scheduler`` (a Dask address) wins over ``workers``; ``workers`` 1 runs in this
    process. Closing the iterator early (Ctrl-C) cancels what has not run.
    """
    if scheduler:
        return f"Dask scheduler {scheduler}", _dask(
            fn, tasks, scheduler, connect_timeout_s, key_prefix
        )
    n = max(1, min(workers, len(tasks)))
    if n == 1:
        return "this process", _serial(fn, tasks)
    return f"{n} local worker processes", _pool(fn, tasks, n)


def _serial(fn: Callable[..., Any], tasks: list[Task]) -> Iterator[Outcome]:
    for key, args in tasks:
        try:
            result, dt = _timed(fn, args)
        except Exception as exc:  # noqa: BLE001 - reported per task, the rest go on
            yield key, None, _error(exc), 0.0
        else:
            yield key, result, None, dt


def _outcome(key: str, future: Any) -> Outcome:
    """(key, result, error, seconds) of a finished future (pool or Dask)."""
    try:
        result, dt = future.result()
    except Exception as exc:  # noqa: BLE001 - a failed task is reported, not raised
        return key, None, _error(exc), 0.0
    return key, result, None, dt


def _pool(fn: Callable[..., Any], tasks: list[Task], workers: int) -> Iterator[Outcome]:
    ex = make_pool(workers)
    futures = {ex.submit(_timed, fn, args): key for key, args in tasks}
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield _outcome(futures[f], f)
    finally:
        if pending:  # stopped early (Ctrl-C): do not wait for the running tasks
            for f in pending:
                f.cancel()
            # ProcessPoolExecutor has no public terminate; its workers are in _processes.
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
        ex.shutdown(wait=True, cancel_futures=True)


def _dask(
    fn: Callable[..., Any], tasks: list[Task], address: str, timeout_s: float, key_prefix: str
) -> Iterator[Outcome]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise FpevError(
            "--scheduler needs dask.distributed: pip install 'fpev-can[sweep]'"
        ) from None
    try:
        client = Client(address, timeout=timeout_s)
    except (OSError, TimeoutError, ValueError) as exc:
        raise FpevError(f"--scheduler {address}: cannot connect: {exc}") from None
    futures: dict = {}
    left: set = set()
    try:
        for key, args in tasks:
            f = client.submit(_timed, fn, args, key=f"{key_prefix}-{key}", pure=False)
            futures[f] = key
        left.update(futures)
        for f in as_completed(list(futures)):
            left.discard(f)
            yield _outcome(futures[f], f)
    finally:
        if left:  # stopped early (Ctrl-C): drop the tasks not yet run
            client.cancel(list(left))
        client.close()
