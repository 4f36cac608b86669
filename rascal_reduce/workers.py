"""Process-parallel map over the independent tasks of one stage (estimation.md §8.1).

numpy's many small operations hold the GIL, so threads gain little on the reduction's
per-chunk work (about 1.1× on two cores, measured). Forked processes do scale: each
worker inherits the parent's memory as it is at the fork (the decoded flight, the
calibration, what earlier stages computed), copy-on-write, so a task needs only its
index and sends back only its result.

The rules that keep this simple:

- A stage's function is taken as it is when the stage starts; workers are forked then,
  and they see the parent's state of that moment. Stages therefore run one at a time.
- Results come back in task order, while later tasks still run, with at most
  ``window`` tasks in flight, so that a slow consumer bounds the memory held in results.
- Workers ignore SIGINT: the parent alone handles Ctrl-C, and shuts the stage down.
- Where ``fork`` is unavailable (not Linux), or with one worker or one task, the tasks
  run inline, in order, in the caller: the results are the same.
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from typing import Any, TypeVar

from .errors import ReductionError

log = logging.getLogger(__name__)
T = TypeVar("T")

#: the running stage's task function, read by the forked workers
_TASK: Callable[[int], Any] | None = None


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(i: int) -> Any:
    assert _TASK is not None
    return _TASK(i)


def _load_trim() -> Callable[[int], int] | None:
    try:
        return ctypes.CDLL("libc.so.6").malloc_trim  # type: ignore[no-any-return]
    except (OSError, AttributeError):  # not glibc
        return None


_TRIM = _load_trim()


def release_free_memory() -> None:
    """Give the allocator's free pages back to the system (glibc ``malloc_trim``).

    numpy's arrays of a few MB come from the heap, and freed heap pages stay with the
    process. Before a fork they would be inherited, and counted in every worker that
    writes to them. (Trimming in the workers between tasks costs more time in page
    faults than it saves memory.)
    """
    if _TRIM is not None:
        _TRIM(0)


def cpu_count() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not Linux
        return os.cpu_count() or 1


def resolve_workers(requested: int) -> int:
    """``requested`` worker processes, or with 0 one per CPU (at most 8)."""
    return requested if requested > 0 else min(8, cpu_count())


def can_fork() -> bool:
    return "fork" in multiprocessing.get_all_start_methods()


def fork_map(fn: Callable[[int], T], n_tasks: int, workers: int,
             window: int | None = None) -> Iterator[T]:
    """``fn(0)``, ``fn(1)``, … ``fn(n_tasks − 1)``, yielded in order.

    With ``workers`` > 1 the calls run in that many forked processes; ``fn`` may be any
    callable (a closure over large arrays costs nothing: it is inherited, not pickled),
    but its results must pickle.

    Raises
    ------
    ReductionError
        A worker process died (killed, or out of memory).
    """
    global _TASK
    workers = min(workers, n_tasks)
    if workers <= 1 or not can_fork():
        for i in range(n_tasks):
            yield fn(i)
        return
    if _TASK is not None:
        raise RuntimeError("fork_map: stages run one at a time")
    _TASK = fn
    release_free_memory()
    window = window or 2 * workers
    ex = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                             initializer=_init_worker)
    pending: deque[Future] = deque()
    try:
        nxt = 0
        while nxt < n_tasks and len(pending) < window:
            pending.append(ex.submit(_call, nxt))
            nxt += 1
        while pending:
            try:
                result = pending.popleft().result()
            except BrokenProcessPool:
                raise ReductionError("a worker process died (killed, or out of memory); "
                                     "nothing was written") from None
            if nxt < n_tasks:
                pending.append(ex.submit(_call, nxt))
                nxt += 1
            yield result
    finally:
        for f in pending:
            f.cancel()
        ex.shutdown(wait=True, cancel_futures=True)
        _TASK = None
