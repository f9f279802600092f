"""Run independent tasks in this process, on a local process pool or on a Dask cluster.

One way to fan work out, shared by ``fpev-can sweep`` (a point per task) and
``fpev-can replay`` over many logs (a log per task). A task is ``(key, args)``; the
function must be importable (a module-level function) and its arguments plain data.
Outcomes come back as they finish: ``(key, result, error, seconds)``, with ``error`` the
exception text of a task that raised (the other tasks go on).
"""

from __future__ import annotations

import multiprocessing
import signal
import time
from collections.abc import Callable, Iterator
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from typing import Any

from fpev_can.errors import FpevError

Task = tuple[str, tuple]
Outcome = tuple[str, Any, str | None, float]   # key, result, error, seconds


def _ignore_sigint() -> None:
    # Ctrl-C goes to the whole process group: the parent handles it, workers finish quietly.
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _timed(fn: Callable[..., Any], args: tuple) -> tuple[Any, float]:
    t0 = time.perf_counter()
    result = fn(*args)
    return result, time.perf_counter() - t0


def _error(exc: BaseException) -> str:
    return f"{type(exc).__name__}: {exc}"


def run_tasks(fn: Callable[..., Any], tasks: list[Task], *, workers: int = 1,
              scheduler: str | None = None, connect_timeout_s: float = 20.0,
              key_prefix: str = "fpev") -> tuple[str, Iterator[Outcome]]:
    """(where the tasks run, their outcomes as they finish).

    ``scheduler`` (a Dask address) wins over ``workers``; ``workers`` 1 runs in this
    process. Closing the iterator early (Ctrl-C) cancels what has not run.
    """
    if scheduler:
        return f"Dask scheduler {scheduler}", _dask(fn, tasks, scheduler, connect_timeout_s,
                                                     key_prefix)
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
    ctx = multiprocessing.get_context("spawn")     # no fork of a threaded parent
    ex = ProcessPoolExecutor(max_workers=workers, mp_context=ctx, initializer=_ignore_sigint)
    futures = {ex.submit(_timed, fn, args): key for key, args in tasks}
    pending = set(futures)
    try:
        while pending:
            done, pending = wait(pending, return_when=FIRST_COMPLETED)
            for f in done:
                yield _outcome(futures[f], f)
    finally:
        if pending:            # stopped early (Ctrl-C): do not wait for the running tasks
            for f in pending:
                f.cancel()
            # ProcessPoolExecutor has no public terminate; its workers are in _processes.
            for proc in list(getattr(ex, "_processes", {}).values()):
                proc.terminate()
        ex.shutdown(wait=True, cancel_futures=True)


def _dask(fn: Callable[..., Any], tasks: list[Task], address: str, timeout_s: float,
          key_prefix: str) -> Iterator[Outcome]:
    try:
        from dask.distributed import Client, as_completed
    except ImportError:
        raise FpevError("--scheduler needs dask.distributed: pip install 'fpev-can[sweep]'") \
            from None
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
        if left:               # stopped early (Ctrl-C): drop the tasks not yet run
            client.cancel(list(left))
        client.close()
