"""Atomic outputs: write into a temporary sibling, then rename into place.

Nothing is clobbered without ``overwrite=True``; an interrupted or failed write leaves no
partial output folder or file behind (``docs/outputs.md``, ``docs/reliability.md``):

* the work happens in a temporary sibling ``.<name>.tmp-<pid>-<random>``, removed on any
  error or interruption;
* on success its files are flushed to disk (``fsync``) and it replaces the output in one
  rename (with ``overwrite``, an atomic exchange where the system has one), so a reader,
  a crash or a power cut sees the old folder or the complete new one, never a mixture;
* a failure to write (a folder that cannot be made, a full disk, ...) is an
  :class:`OutputWriteError`, exit code 1, naming the path;
* a SIGINT or SIGTERM during the work is never followed by the commit (see
  :class:`InterruptGuard`), and the worker processes the work forks die with it, even
  when it is killed (:func:`children_die_with_parent`);
* temporary siblings that a killed process (SIGKILL, power loss) left behind are removed
  by the next write of the same output, once their process is gone.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import signal
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from types import FrameType
from typing import Any

from .errors import OutputExistsError, ReductionError


class OutputWriteError(ReductionError, OSError):
    """An output that could not be written (exit code 1); nothing partial is left."""


def _why(exc: OSError) -> str:
    what = exc.strerror or str(exc) or type(exc).__name__
    name = getattr(exc, "filename", None)
    return f"{what}: {name}" if name else what


def check_output_dir(path: Path, overwrite: bool) -> None:
    """Refuse an existing, non-empty output folder unless ``overwrite``.

    Raises
    ------
    OutputExistsError
        ``path`` is a file, or a non-empty folder and not ``overwrite`` (exit code 2).
    OutputWriteError
        ``path`` cannot be inspected (exit code 1).
    """
    try:
        if path.exists() and not path.is_dir():
            raise OutputExistsError(f"{path}: exists and is not a folder")
        if path.is_dir() and not overwrite and any(path.iterdir()):
            raise OutputExistsError(f"{path}: output folder exists and is not empty "
                                    "(use --overwrite to replace it)")
    except OSError as exc:
        raise OutputWriteError(f"{path}: cannot inspect the output folder ({_why(exc)})"
                               ) from None


# --------------------------------------------------------------------------------------
# child processes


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


# --------------------------------------------------------------------------------------
# the folder


_RENAME_EXCHANGE = 2
_AT_FDCWD = -100


def _load_renameat2() -> Any:
    try:
        fn = ctypes.CDLL(None, use_errno=True).renameat2
    except (OSError, AttributeError):  # not Linux / glibc < 2.28
        return None
    fn.argtypes = [ctypes.c_int, ctypes.c_char_p, ctypes.c_int, ctypes.c_char_p,
                   ctypes.c_uint]
    fn.restype = ctypes.c_int
    return fn


_RENAMEAT2 = _load_renameat2()


def _exchange(a: Path, b: Path) -> bool:
    """Swap ``a`` and ``b`` in one step (Linux ``renameat2(RENAME_EXCHANGE)``).

    Returns False where the system or the file system cannot (the caller falls back to
    two renames).
    """
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), _RENAME_EXCHANGE) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(b))


def _fsync_tree(root: Path) -> None:
    """Flush every file and folder under ``root`` (and ``root``) to disk."""
    for dirpath, _dirs, files in os.walk(root):
        for name in files:
            fd = os.open(os.path.join(dirpath, name), os.O_RDONLY)
            try:
                os.fsync(fd)
            finally:
                os.close(fd)
        _fsync_dir(Path(dirpath))


def _fsync_dir(path: Path) -> None:
    try:
        fd = os.open(path, os.O_RDONLY | getattr(os, "O_DIRECTORY", 0))
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:  # some file systems cannot fsync a folder
        if exc.errno not in (errno.EINVAL, errno.ENOTSUP, errno.EBADF):
            raise
    finally:
        os.close(fd)


def _pid_alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # someone else's process
        return True
    return True


def _remove_stale(final: Path) -> None:
    """Remove the temporary siblings of ``final`` whose process is gone (killed by
    SIGKILL, or a power cut, in the middle of a write)."""
    pat = re.compile(rf"^\.{re.escape(final.name)}\.(?:tmp|old)-(\d+)(?:-.*)?$")
    try:
        entries = list(final.parent.iterdir())
    except OSError:
        return
    for p in entries:
        m = pat.match(p.name)
        if m and not _pid_alive(int(m.group(1))):
            shutil.rmtree(p, ignore_errors=True)


def _make_parents(folder: Path, made: list[Path]) -> None:
    """``mkdir -p folder``, noting in ``made`` the folders it created, deepest first."""
    missing: list[Path] = []
    p = folder
    while not os.path.lexists(p) and p.parent != p:
        missing.append(p)
        p = p.parent
    for p in reversed(missing):
        try:
            p.mkdir()
        except FileExistsError:
            continue
        made.insert(0, p)


@contextlib.contextmanager
def atomic_output_dir(path: str | Path, *, overwrite: bool = False) -> Iterator[Path]:
    """Yield a temporary folder; on success it replaces ``path`` in one rename.

    Raises
    ------
    OutputExistsError
        If ``path`` exists, is not empty, and ``overwrite`` is false.
    OutputWriteError
        If the folder cannot be made or written (permissions, a full disk, a read-only
        file system, ...); nothing is left behind.
    KeyboardInterrupt
        On SIGINT or SIGTERM during the work; nothing is left behind.
    """
    final = Path(path)
    check_output_dir(final, overwrite)
    made: list[Path] = []
    tmp: Path | None = None
    with InterruptGuard() as guard, children_die_with_parent():
        try:
            _make_parents(final.parent, made)
            _remove_stale(final)
            tmp = Path(tempfile.mkdtemp(prefix=f".{final.name}.tmp-{os.getpid()}-",
                                        dir=final.parent))
            umask = os.umask(0)
            os.umask(umask)
            os.chmod(tmp, 0o777 & ~umask)  # mkdtemp makes 0700; an output folder is ordinary
            yield tmp
            guard.check()
            _fsync_tree(tmp)
            guard.check()
            _commit(tmp, final, overwrite)
            _fsync_dir(final.parent)
        except BaseException as exc:
            guard.silence()
            if tmp is not None:
                shutil.rmtree(tmp, ignore_errors=True)
            for p in made:  # the parents this call created, if nothing else went there
                with contextlib.suppress(OSError):
                    p.rmdir()
            out = guard.translate(exc)
            if out is not exc:
                raise out from exc
            if isinstance(exc, OSError) and not isinstance(exc, OutputWriteError):
                raise OutputWriteError(f"{final}: cannot write the output folder "
                                       f"({_why(exc)}); nothing was written") from exc
            raise


def _commit(tmp: Path, final: Path, overwrite: bool) -> None:
    """Move ``tmp`` into place as ``final``; an existing ``final`` is replaced."""
    if not os.path.lexists(final):
        os.replace(tmp, final)
        return
    check_output_dir(final, overwrite)  # it may have appeared meanwhile
    if final.is_dir() and not any(final.iterdir()):
        os.replace(tmp, final)  # an empty folder: replaced by the rename itself
        return
    if _exchange(tmp, final):  # tmp now holds the old folder
        shutil.rmtree(tmp, ignore_errors=True)
        return
    old = final.with_name(f".{final.name}.old-{os.getpid()}")
    os.replace(final, old)
    try:
        os.replace(tmp, final)
    except BaseException:
        os.replace(old, final)  # put the old folder back
        raise
    shutil.rmtree(old, ignore_errors=True)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` through a temporary file in the same folder.

    Raises
    ------
    OutputWriteError
        The file cannot be written; neither it nor a temporary file is left behind.
    """
    p = Path(path)
    tmp: str | None = None
    try:
        fd, tmp = tempfile.mkstemp(prefix=f".{p.name}.tmp-", dir=p.parent)
        umask = os.umask(0)
        os.umask(umask)
        os.fchmod(fd, 0o666 & ~umask)  # mkstemp makes 0600; an output file is ordinary
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, p)
        tmp = None
    except OSError as exc:
        raise OutputWriteError(f"{p}: cannot write ({_why(exc)}); nothing was written"
                               ) from exc
    finally:
        if tmp is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp)
