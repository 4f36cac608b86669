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

A single file is written the same way by :func:`atomic_file` (streaming: a context manager
or an :class:`AtomicFile` held open over many writes) and :func:`atomic_write_bytes` (the
bytes at hand): a temporary sibling ``.<name>.tmp-<pid>-<random>``, flushed to disk and
renamed into place, removed on any error or interruption.
"""

from __future__ import annotations

import contextlib
import ctypes
import errno
import os
import re
import shutil
import tempfile
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import IO, Any

from rascal_reduce.core.errors import InputError, OutputExistsError, ReductionError
from rascal_reduce.core.processes import InterruptGuard, children_die_with_parent


class OutputWriteError(ReductionError, OSError):
    """An output that could not be written (exit code 1); nothing partial is left."""


def _why(exc: OSError) -> str:
    what = exc.strerror or str(exc) or type(exc).__name__
    name = getattr(exc, "filename", None)
    return f"{what}: {name}" if name else what


def make_parent(path: Path) -> None:
    """``mkdir -p`` of an output file's folder; :class:`InputError` (exit code 2, one line
    naming the folder) if it cannot be made."""
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise InputError(f"{path.parent}: cannot create the output folder "
                         f"({exc.strerror or exc})") from None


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
# the folder


_RENAME_NOREPLACE = 1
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
    return _renameat2(a, b, _RENAME_EXCHANGE)


def _renameat2(a: Path, b: Path, flags: int) -> bool:
    """``renameat2(a, b, flags)``; False where the system or the file system cannot."""
    if _RENAMEAT2 is None:
        return False
    if _RENAMEAT2(_AT_FDCWD, os.fsencode(a), _AT_FDCWD, os.fsencode(b), flags) == 0:
        return True
    err = ctypes.get_errno()
    if err in (errno.EINVAL, errno.ENOSYS, errno.ENOTSUP, errno.EOPNOTSUPP):
        return False
    raise OSError(err, os.strerror(err), os.fspath(b))


def start_writeback(fd: int) -> None:
    """Start writing the open file's dirty pages to disk, without waiting for them.

    An output written over minutes is then mostly on disk when it is committed, and the
    commit's ``fsync`` (:func:`_fsync_tree`) waits only for its tail: on a 10-minute
    flight the commit took 0.055–0.112 s in three runs against 0.139 s in one before,
    and the whole ``run`` 0.98 of its time (6 pairs, ``farm-bench``). Linux's
    ``posix_fadvise(POSIX_FADV_DONTNEED)`` starts the writeback of the dirty pages (and
    drops the clean ones, which an output being appended to does not read again);
    elsewhere nothing is done."""
    advise = getattr(os, "posix_fadvise", None)
    if advise is not None:
        with contextlib.suppress(OSError):
            advise(fd, 0, 0, os.POSIX_FADV_DONTNEED)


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
            if p.is_dir() and not p.is_symlink():
                shutil.rmtree(p, ignore_errors=True)
            else:  # a file's temporary sibling (atomic_file)
                with contextlib.suppress(OSError):
                    p.unlink()


def _ordinary(bits: int) -> int:
    """``bits`` less the process's umask: the mode a plain ``open`` or ``mkdir`` gives."""
    umask = os.umask(0)
    os.umask(umask)
    return bits & ~umask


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
            os.chmod(tmp, _ordinary(0o777))  # mkdtemp makes 0700; an output folder is ordinary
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


# --------------------------------------------------------------------------------------
# one file


class AtomicFile:
    """A file written through a temporary sibling and renamed into place on :meth:`commit`.

    The temporary file ``.<name>.tmp-<pid>-<random>`` is created in ``path``'s folder (which
    must exist) when the object is made; :attr:`file` is open on it. :meth:`commit` flushes
    it to disk (``fsync``), gives it the mode of a plain ``open(path, "w")`` (0666 less the
    umask) and renames it over ``path`` in one step; :meth:`abort` closes and removes it.
    As a context manager (see :func:`atomic_file`) the block's success commits and any
    exception, ``KeyboardInterrupt`` included, aborts; held open over many writes (a
    writer object's lifetime), the owner calls :meth:`commit` or :meth:`abort` itself.
    Temporary siblings a killed process left behind are removed when the next one is made.

    Parameters
    ----------
    path : path-like
        The destination.
    overwrite : bool
        Replace an existing ``path``. Without it an existing ``path`` is refused, both
        here and at :meth:`commit` (the rename then never replaces a file that appeared
        meanwhile, where the system can tell: Linux ``renameat2(RENAME_NOREPLACE)``).
    mode : {"wb", "w"}
        Binary or text.
    encoding, newline
        For text mode, as :func:`open` takes them.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is false (exit code 2).
    OutputWriteError
        The temporary file cannot be made, written or renamed into place (exit code 1);
        nothing is left behind.
    """

    def __init__(self, path: str | os.PathLike[str], *, overwrite: bool = False,
                 mode: str = "wb", encoding: str | None = None,
                 newline: str | None = None) -> None:
        if mode not in ("wb", "w", "wt"):
            raise ValueError(f"mode {mode!r}: expected 'wb' or 'w'")
        self.path = Path(path)
        self.overwrite = overwrite
        self.committed = False
        self._done = False
        if not overwrite:
            self._refuse_existing()
        _remove_stale(self.path)
        try:
            fd, tmp = tempfile.mkstemp(prefix=f".{self.path.name}.tmp-{os.getpid()}-",
                                       dir=self.path.parent)
        except OSError as exc:  # (its file name would be the temporary one)
            raise OutputWriteError(f"{self.path}: cannot create ({exc.strerror or exc})"
                                   ) from None
        self.tmp = Path(tmp)
        try:
            os.fchmod(fd, _ordinary(0o666))  # mkstemp makes 0600; an output file is ordinary
            if mode == "wb":
                self.file: IO[Any] = os.fdopen(fd, "wb")
            else:
                self.file = os.fdopen(fd, "w", encoding=encoding, newline=newline)
        except BaseException as exc:
            with contextlib.suppress(OSError):
                os.close(fd)
            self._unlink_tmp()
            self._done = True
            if isinstance(exc, OSError):
                raise OutputWriteError(f"{self.path}: cannot create ({_why(exc)})") from None
            raise

    def _refuse_existing(self) -> None:
        if os.path.lexists(self.path):
            raise OutputExistsError(f"{self.path}: exists (use --overwrite to replace it)")

    def _unlink_tmp(self) -> None:
        with contextlib.suppress(OSError):
            os.unlink(self.tmp)

    def commit(self) -> Path:
        """Flush the file to disk and rename it into place; returns ``path``.

        Raises
        ------
        OutputExistsError
            ``path`` appeared meanwhile and ``overwrite`` is false; the file is dropped.
        OutputWriteError
            It cannot be flushed or renamed (a full disk, ...); the file is dropped.
        """
        if self._done:
            if self.committed:
                return self.path
            raise OutputWriteError(f"{self.path}: commit after abort; nothing was written")
        try:
            self.file.flush()
            os.fsync(self.file.fileno())
            self.file.close()
            if self.overwrite:
                os.replace(self.tmp, self.path)
            elif not _renameat2(self.tmp, self.path, _RENAME_NOREPLACE):
                self._refuse_existing()  # no atomic no-replace rename here: check, rename
                os.replace(self.tmp, self.path)
            _fsync_dir(self.path.parent)  # the rename itself reaches the disk, as a folder's
        except FileExistsError:
            self.abort()
            raise OutputExistsError(f"{self.path}: exists (use --overwrite to replace it)"
                                    ) from None
        except OSError as exc:
            self.abort()
            if isinstance(exc, OutputWriteError):
                raise
            raise OutputWriteError(f"{self.path}: cannot write ({_why(exc)}); nothing was "
                                   "written") from exc
        except BaseException:
            self.abort()
            raise
        self._done = self.committed = True
        return self.path

    def abort(self) -> None:
        """Close and remove the temporary file; ``path`` is left as it was."""
        if self._done and self.committed:
            return
        self._done = True
        with contextlib.suppress(OSError):
            self.file.close()
        self._unlink_tmp()

    def __enter__(self) -> IO[Any]:
        return self.file

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        if exc_type is None:
            self.commit()
            return
        self.abort()
        if isinstance(exc, OSError) and not isinstance(exc, OutputWriteError):
            raise OutputWriteError(f"{self.path}: cannot write ({_why(exc)}); nothing was "
                                   "written") from exc


def atomic_file(path: str | os.PathLike[str], *, overwrite: bool = False, mode: str = "wb",
                encoding: str | None = None, newline: str | None = None) -> AtomicFile:
    """A file that appears at ``path`` in one rename when the ``with`` block succeeds.

    ::

        with atomic_file(path, overwrite=True) as f:
            f.write(b"...")

    The returned :class:`AtomicFile` can also be held open over many writes and ended
    with its :meth:`~AtomicFile.commit` or :meth:`~AtomicFile.abort`. An ``OSError``
    inside the block becomes an :class:`OutputWriteError` naming ``path``; any exception
    leaves no file, temporary or final.

    Raises
    ------
    OutputExistsError
        ``path`` exists and ``overwrite`` is false.
    OutputWriteError
        The file cannot be created, written or renamed into place.
    """
    return AtomicFile(path, overwrite=overwrite, mode=mode, encoding=encoding,
                      newline=newline)


def atomic_write_bytes(path: str | Path, data: bytes) -> None:
    """Write ``data`` to ``path`` (replacing it) through a temporary file in the same
    folder (:func:`atomic_file`).

    Raises
    ------
    OutputWriteError
        The file cannot be written; neither it nor a temporary file is left behind.
    """
    with atomic_file(path, overwrite=True) as f:
        f.write(data)
