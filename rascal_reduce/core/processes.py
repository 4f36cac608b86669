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
- After every task, in a worker or inline, the resident pages of the spilled full-rate
  arrays are given back (:func:`~rascal_reduce.core.spill.release_mapped`): a stage's
  memory is one task's, not the flight's.
- Where ``fork`` is unavailable (not Linux), or with one worker or one task, the tasks
  run inline, in order, in the caller: the results are the same.

The process and interrupt handling every stage shares lives here too, below every other
layer (the flight reader, the reduction and the atomic outputs use it): the signals that
stop a run (:class:`InterruptGuard`), and forked children that die with their parent
(:func:`children_die_with_parent`, :func:`forking`).
"""

from __future__ import annotations

import contextlib
import ctypes
import logging
import multiprocessing
import os
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from types import FrameType
from typing import Any, TypeVar

from rascal_reduce.core.errors import ReductionError
from rascal_reduce.core.spill import release_mapped

log = logging.getLogger(__name__)
T = TypeVar("T")

#: ``progress(stage, flight_s, duration_s)``: how far a read or a reduction has got, in
#: flight seconds (``cli.RunProgress`` draws it)
Progress = Callable[[str, float, float], None]

#: the running stage's task function, read by the forked workers
_TASK: Callable[[int], Any] | None = None


def _init_worker() -> None:
    signal.signal(signal.SIGINT, signal.SIG_IGN)


def _call(i: int) -> Any:
    assert _TASK is not None
    try:
        return _TASK(i)
    finally:
        release_mapped()  # the task's pages of the spilled arrays (core/spill.py)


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
            try:
                out = fn(i)
            finally:
                release_mapped()
            yield out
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


# --------------------------------------------------------------------------------------
# interrupts and child processes



#: signals that interrupt a run
STOP_SIGNALS = frozenset({signal.SIGINT, signal.SIGTERM})
_PR_SET_PDEATHSIG = 1
#: the forking thread's state; a child sees its parent thread's values
_fork_state = threading.local()


def _load_prctl() -> Any:
    try:
        return ctypes.CDLL(None, use_errno=True).prctl
    except (OSError, AttributeError):  # not Linux
        return None


_PRCTL = _load_prctl()


def _after_fork_in_child() -> None:
    """In a child forked inside :func:`children_die_with_parent`: ask the kernel to kill
    it when the parent dies (even by SIGKILL), ignore SIGINT, and take SIGTERM again."""
    parent = getattr(_fork_state, "parent", None)
    if parent is None:
        return
    _fork_state.parent = None
    _fork_state.depth = 0
    if _PRCTL is not None:
        _PRCTL(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
        if os.getppid() != parent:  # the parent died before that took effect
            os._exit(1)
    # the parent alone handles Ctrl-C (sent to the whole process group), as the workers
    # of ``workers.fork_map`` do; ignored before it is unblocked, so that one arriving
    # while the worker starts cannot kill it with a traceback
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if hasattr(signal, "pthread_sigmask"):
        signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_after_fork_in_child)


@contextlib.contextmanager
def children_die_with_parent() -> Iterator[None]:
    """Processes forked by this thread inside the block die when this process dies.

    Worker processes (``concurrent.futures``, ``multiprocessing``) hold both ends of their
    task queue, so when their parent is killed (SIGKILL, the out-of-memory killer) they
    would wait for a task forever, each holding its copy of the flight. Linux only
    (``PR_SET_PDEATHSIG``), and only from the main thread: the kernel ties the signal to
    the forking thread, which must outlive its children.
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    depth = getattr(_fork_state, "depth", 0)
    _fork_state.depth = depth + 1
    _fork_state.parent = os.getpid()
    try:
        yield
    finally:
        _fork_state.depth = depth
        if not depth:
            _fork_state.parent = None


@contextlib.contextmanager
def forking() -> Iterator[None]:
    """Fork worker processes inside this block: they die with this process, and SIGINT /
    SIGTERM are held back meanwhile, delivered when the block ends.

    CPython drops an exception raised by a signal handler inside an at-fork callback
    ("Exception ignored in ..."), and a signal that arrives during a fork is typically
    handled there, so without this a Ctrl-C while the workers start would be lost.
    """
    with children_die_with_parent():
        if threading.current_thread() is not threading.main_thread() or not hasattr(
            signal, "pthread_sigmask"
        ):
            yield
            return
        old = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
        try:
            yield
        finally:
            signal.pthread_sigmask(signal.SIG_SETMASK, old)  # a held-back signal raises here


# --------------------------------------------------------------------------------------
# interruption


class InterruptGuard:
    """Makes a SIGINT or SIGTERM stick until the guarded work has unwound.

    The process's own Python handlers (for SIGINT, ``KeyboardInterrupt``; the CLI maps
    SIGTERM to it too) are wrapped, not replaced: the interrupt is still raised where it
    lands. What the guard adds is that the interrupt cannot get lost. CPython drops an
    exception raised inside an at-fork callback ("Exception ignored in ..."), and a
    signal that arrives while worker processes are being forked is typically handled
    there; a ``KeyboardInterrupt`` inside a C extension's import comes out as an
    ``ImportError``, which a library's optional-import fallback may swallow. So:

    * a signal that lands inside ``os.fork`` is deferred, and delivered again 50 ms
      later;
    * :meth:`check` raises ``KeyboardInterrupt`` once an interrupt has arrived (call it
      before committing anything);
    * :meth:`translate` turns whatever exception unwinds the work after an interrupt
      into ``KeyboardInterrupt``.

    :meth:`start` and :meth:`stop` (or ``with``) bracket the work. Only the main thread
    can set handlers; elsewhere the guard records nothing and changes nothing.
    """

    SIGNALS = tuple(sorted(STOP_SIGNALS))
    DEFER_S = 0.05

    def __init__(self) -> None:
        self.old: dict[int, Any] = {}
        self.pending: int | None = None  # a signal recorded but not yet raised
        self.raised = False
        self.timer: threading.Timer | None = None
        self.quiet = False
        self.active = False

    @property
    def interrupted(self) -> bool:
        """Whether a SIGINT or SIGTERM arrived while the guard was on."""
        return self.pending is not None or self.raised

    def start(self) -> InterruptGuard:
        if self.active or threading.current_thread() is not threading.main_thread():
            return self
        for s in self.SIGNALS:
            h = signal.getsignal(s)
            if callable(h):  # handled in Python: wrap it (SIG_DFL and SIG_IGN stay)
                self.old[s] = h
                signal.signal(s, self._handle)
        self.active = True
        return self

    def __enter__(self) -> InterruptGuard:
        return self.start()

    def _handle(self, signum: int, frame: FrameType | None) -> None:
        old = self.old[signum]
        if not self.active:  # stopped, but a later handler still chains to this one
            old(signum, frame)
            return
        self.pending = signum
        if self.quiet:  # cleaning up: the interrupt is already unwinding the work
            return
        if _inside_fork(frame):
            self._defer(signum)
            return
        self.pending = None
        try:
            old(signum, frame)
        except BaseException:
            self.raised = True  # if something drops it, check() still raises it
            raise

    def _defer(self, signum: int) -> None:
        if self.timer is not None and self.timer.is_alive():
            return
        self.timer = threading.Timer(self.DEFER_S, os.kill, (os.getpid(), signum))
        self.timer.daemon = True
        self.timer.start()

    def check(self) -> None:
        """Raise ``KeyboardInterrupt`` if an interrupt arrived during the work."""
        if self.interrupted:
            raise KeyboardInterrupt

    def translate(self, exc: BaseException) -> BaseException:
        """The exception to raise for ``exc``, which unwinds the work: a
        ``KeyboardInterrupt`` if an interrupt arrived (``exc`` may be what it became)."""
        if self.interrupted and not isinstance(exc, KeyboardInterrupt):
            out = KeyboardInterrupt()
            out.__cause__ = exc
            return out
        return exc

    def silence(self) -> None:
        """From now on signals are only recorded (the work is being cleaned up)."""
        self.quiet = True
        if self.timer is not None:
            self.timer.cancel()

    def stop(self) -> None:
        """Put the handlers back (where nothing has replaced this guard's since)."""
        if not self.active:
            return
        self.silence()
        for s, h in self.old.items():
            if signal.getsignal(s) == self._handle:
                signal.signal(s, h)
        self.active = False

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _inside_fork(frame: FrameType | None) -> bool:
    """Whether ``frame`` runs inside ``os.fork`` (an at-fork callback of a
    ``multiprocessing`` fork), where a raised exception would be dropped."""
    f = frame
    while f is not None:
        code = f.f_code
        if code.co_name == "_launch" and code.co_filename.endswith("popen_fork.py"):
            return True
        f = f.f_back
    return False
