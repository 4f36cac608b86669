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
- A large result does not go through the pipe. Pickling it and pushing it through the
  pipe took the worker 30 ms for each 16-MB chunk of pass B (a fifth of the chunk's
  time), and the worker can take no task meanwhile. Its arrays are written instead to a
  file in shared memory (``/dev/shm``), as pickle protocol 5's out-of-band buffers, and
  only the file's name crosses; the parent maps the file, unlinks it, and unpickles the
  result over the mapping (:func:`_share`, :func:`_unshare`). The arrays are the same
  bytes; where there is no ``/dev/shm``, or it is full, the result is pickled as before.

The process and interrupt handling every stage shares lives here too, below every other
layer (the flight reader, the reduction and the atomic outputs use it): the signals that
stop a run (:class:`InterruptGuard`), and forked children that die with their parent
(:func:`children_die_with_parent`, :func:`forking`).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import io
import itertools
import logging
import mmap
import multiprocessing
import os
import pickle
import signal
import threading
from collections import deque
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any, TypeVar

import numpy as np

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
    _keep_heap()


#: glibc ``mallopt`` parameters
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
#: a worker's arrays up to this size come from its heap, not from fresh mappings
_WORKER_MMAP_BYTES = 32 << 20
#: and its heap is given back to the system only above this much free at the top
_WORKER_TRIM_BYTES = 512 << 20


def _keep_heap() -> None:
    """In a worker: keep freed memory for the next task's arrays.

    glibc maps each array of more than its threshold afresh and gives back the free top
    of the heap, so every task faulted in its temporaries again: 10 000 page faults per
    pass-B chunk, a fifth of its system time. A worker's memory is one task's (the pages
    are reused, not added to), and it ends with its stage."""
    if _LIBC is None or not hasattr(_LIBC, "mallopt"):  # not glibc
        return
    mallopt = _LIBC.mallopt
    mallopt(_M_MMAP_THRESHOLD, _WORKER_MMAP_BYTES)
    mallopt(_M_TRIM_THRESHOLD, _WORKER_TRIM_BYTES)


def _call(i: int) -> Any:
    assert _TASK is not None
    try:
        return _share(_TASK(i))
    finally:
        release_mapped()  # the task's pages of the spilled arrays (core/spill.py)


# --------------------------------------------------------------------------------------
# large results through shared memory

#: where a worker's large results are written (tmpfs: memory, not disk)
SHARED_DIR = Path("/dev/shm")
#: results whose out-of-band buffers are smaller than this are pickled through the pipe
SHARED_MIN_BYTES = 1 << 20
#: each buffer starts on a cache line, so the arrays over the mapping are aligned
_ALIGN = 64
_PREFIX = "rascal-reduce-"
#: the running stage's file-name prefix (set in the parent before the fork)
_STAGE_PREFIX = ""
_STAGES = itertools.count()


@dataclass(frozen=True)
class _Shared:
    """A result whose buffers are in the file ``path``: its pickle (``head``, protocol 5)
    and each out-of-band buffer's ``(offset, nbytes)`` in the file."""

    head: bytes
    path: str
    size: int
    spans: tuple[tuple[int, int], ...]


class _Pickler(pickle.Pickler):
    """Protocol 5 with every large array out of band: a strided view (a column of a
    table) is pickled as its contiguous copy, which protocol 5 would otherwise copy into
    the pickle itself."""

    def reducer_override(self, obj: Any) -> Any:
        if type(obj) is np.ndarray and obj.nbytes >= _ALIGN and not (
                obj.flags.c_contiguous or obj.flags.f_contiguous):
            return np.ascontiguousarray(obj).__reduce_ex__(5)
        return NotImplemented


def _share(result: Any) -> Any:
    """``result``, or a :class:`_Shared` handle to it when its arrays are large (in a
    worker, before the result is pickled into the pipe)."""
    if not _STAGE_PREFIX:
        return result
    buffers: list[pickle.PickleBuffer] = []
    f = io.BytesIO()
    _Pickler(f, protocol=5, buffer_callback=buffers.append).dump(result)
    head = f.getvalue()
    raws = [b.raw() for b in buffers]
    if sum(r.nbytes for r in raws) < SHARED_MIN_BYTES:
        return result
    spans, end = [], 0
    for r in raws:
        spans.append((end, r.nbytes))
        end = -(-(end + r.nbytes) // _ALIGN) * _ALIGN
    path = SHARED_DIR / f"{_STAGE_PREFIX}{os.getpid()}-{next(_STAGES)}"
    try:
        fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_EXCL, 0o600)
    except OSError:
        return result
    try:  # written, not mapped: the kernel copies into its pages, with no page faults
        os.ftruncate(fd, max(end, 1))
        for (off, n), r in zip(spans, raws, strict=True):
            done = 0
            while done < n:
                done += os.pwrite(fd, r[done:], off + done)
    except OSError:  # /dev/shm full: through the pipe, as before
        path.unlink(missing_ok=True)
        return result
    finally:
        os.close(fd)
    return _Shared(head, str(path), max(end, 1), tuple(spans))


def _unshare(result: Any) -> Any:
    """:func:`_share` undone, in the parent: the result over a private (copy-on-write)
    mapping of its file, which is unlinked at once (the mapping keeps the pages)."""
    if not isinstance(result, _Shared):
        return result
    fd = os.open(result.path, os.O_RDONLY)
    try:
        m = mmap.mmap(fd, result.size, access=mmap.ACCESS_COPY)
    finally:
        os.close(fd)
        os.unlink(result.path)
    view = memoryview(m)
    return pickle.loads(result.head, buffers=[view[o:o + n] for o, n in result.spans])


def _stage_prefix() -> str:
    """A new stage's prefix for its shared files (``""``: none, no ``/dev/shm``); the
    files of earlier runs whose process is gone (killed before it could unlink them) are
    removed first."""
    if not SHARED_DIR.is_dir() or not os.access(SHARED_DIR, os.W_OK):
        return ""
    for p in SHARED_DIR.glob(f"{_PREFIX}*"):
        try:
            pid = int(p.name[len(_PREFIX):].split("-", 1)[0])
        except ValueError:
            continue
        if pid != os.getpid() and not Path(f"/proc/{pid}").exists():
            p.unlink(missing_ok=True)
    return f"{_PREFIX}{os.getpid()}-{next(_STAGES)}-"


def _remove_stage_files(prefix: str) -> None:
    """The files a stage's workers wrote that the parent never read (the stage ended
    early: an error, an interrupt)."""
    if prefix:
        for p in SHARED_DIR.glob(f"{prefix}*"):
            p.unlink(missing_ok=True)


def _load_libc() -> Any:
    try:
        return ctypes.CDLL("libc.so.6")
    except OSError:  # not glibc
        return None


#: glibc, for ``malloc_trim`` and ``mallopt`` (``None`` elsewhere)
_LIBC = _load_libc()
_TRIM: Callable[[int], int] | None = getattr(_LIBC, "malloc_trim", None)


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
    global _TASK, _STAGE_PREFIX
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
    _STAGE_PREFIX = prefix = _stage_prefix()
    release_free_memory()
    window = window or 2 * workers
    ex = ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("fork"),
                             initializer=_init_worker)
    pending: deque[Future] = deque()
    # the objects alive now are left out of the workers' garbage collections: a
    # collection writes to every object it visits, and each page it writes to is copied
    # (copy-on-write) into the worker
    gc.freeze()
    try:
        nxt = 0
        while nxt < n_tasks and len(pending) < window:
            pending.append(ex.submit(_call, nxt))
            nxt += 1
        while pending:
            try:
                result = _unshare(pending.popleft().result())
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
        gc.unfreeze()
        _TASK, _STAGE_PREFIX = None, ""
        _remove_stage_files(prefix)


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
