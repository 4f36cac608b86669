"""Full-rate arrays kept on disk, memory-mapped, instead of in RAM (docs/architecture.md,
"Memory").

A long flight's decoded samples, and the whole-flight arrays derived from them (the
calibrated laser angles, the fault masks), grow with its duration: about 0.6 GB an hour
of a 4-blade flight at 1 kHz. A :class:`Spill` writes them once to files in a folder
(``rascal-reduce run`` uses one next to its output's temporary folder, removed when the
run ends) and hands back read-only ``numpy.memmap`` views. Their pages are the kernel's
page cache: clean, shared, dropped under pressure, never swapped.

A mapped page that a process has touched still counts in its resident set until the
mapping lets go of it. :func:`release_mapped` does that for every live spill mapping
(``madvise(MADV_DONTNEED)``: the page table entries go, the data stays in the page cache
and comes back on the next access by a minor fault). ``core.processes.fork_map`` calls it
after every task, in the workers and inline, so a stage's resident memory is bounded by
one task's window, not by the flight.

Workers write their own large results to the same folder and send back
:class:`Stowed` handles (:func:`stow`, :func:`unstow`): only a path crosses the pipe.
"""

from __future__ import annotations

import dataclasses
import itertools
import mmap
import os
import weakref
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TypeVar

import numpy as np

#: arrays smaller than this stay in RAM (a page table entry costs more than they do)
MIN_SPILL_BYTES = 1 << 20

_MAPS: weakref.WeakSet[mmap.mmap] = weakref.WeakSet()
_COUNTER = itertools.count()
T = TypeVar("T")


@dataclass(frozen=True)
class Stowed:
    """An array written to a spill file: what a worker sends back instead of the data."""

    path: str
    dtype: str
    shape: tuple[int, ...]


class Spill:
    """A folder of memory-mapped arrays. The folder is the caller's (it removes it)."""

    def __init__(self, folder: str | os.PathLike[str]) -> None:
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)

    def new_path(self, stem: str = "a") -> Path:
        """A file name not used before in this folder (by this process or a forked one)."""
        return self.folder / f"{stem}-{os.getpid()}-{next(_COUNTER)}.bin"

    def put(self, a: np.ndarray) -> np.ndarray:
        """``a`` written to a new file and mapped back read-only (small arrays: ``a``)."""
        return open_mapped(self.stow_array(a)) if a.nbytes >= MIN_SPILL_BYTES else a

    def stow_array(self, a: np.ndarray) -> Stowed:
        a = np.ascontiguousarray(a)
        p = self.new_path()
        with open(p, "wb") as f:
            f.write(a.data.cast("B") if a.size else b"")
        return Stowed(str(p), a.dtype.str, tuple(a.shape))


class Appender:
    """A whole-record array built window by window: in ``spill``'s file as it grows (the
    windows are not kept), or, without a spill, concatenated in RAM at the end."""

    def __init__(self, spill: Spill | None) -> None:
        self.spill = spill
        self.parts: list[np.ndarray] = []
        self.path: Path | None = None
        self.n = 0
        self.dtype: np.dtype | None = None
        self.tail: tuple[int, ...] = ()

    def append(self, a: np.ndarray) -> None:
        self.dtype, self.tail = a.dtype, tuple(a.shape[1:])
        if self.spill is None:
            self.parts.append(a)
            return
        if self.path is None:
            self.path = self.spill.new_path()
        with open(self.path, "ab") as f:
            f.write(np.ascontiguousarray(a).data.cast("B"))
        self.n += a.shape[0]

    def done(self, dtype: type = np.float64) -> np.ndarray:
        """The whole array (read-only and mapped, with a spill); ``dtype`` if nothing was
        appended."""
        if self.spill is None or self.path is None:
            return np.concatenate(self.parts) if self.parts else np.empty(0, dtype)
        assert self.dtype is not None
        return open_mapped(Stowed(str(self.path), self.dtype.str, (self.n, *self.tail)))


#: a windowed pass gives back the pages it read after this many samples (4 MB of each
#: float record it reads)
RELEASE_SAMPLES = 1 << 19


def windows(n: int, size: int, ctx: int = 0) -> Iterator[tuple[int, int, int, int]]:
    """The windows of a record of ``n`` samples, ``size`` each: ``(a, b, a0, b0)``, the
    core ``[a, b)`` and, ``ctx`` samples wider each side, what it reads ``[a0, b0)``; one
    empty window for an empty record (so that what is built from the windows has its
    shape). After every ``RELEASE_SAMPLES`` samples of windows, and after the last, the
    pages they read of the spilled records are given back (:func:`release_mapped`): a
    windowed pass over hours of samples holds a few MB of each record it reads. (After
    every window of 2¹⁶ samples, the calls were an eighth of fault detection's time: each
    visits every live mapping.)"""
    if n == 0:
        yield 0, 0, 0, 0
        return
    every = max(1, RELEASE_SAMPLES // max(size, 1))
    for i, a in enumerate(range(0, n, size)):
        yield a, min(a + size, n), max(a - ctx, 0), min(a + size + ctx, n)
        if (i + 1) % every == 0 or a + size >= n:
            release_mapped()


def open_mapped(s: Stowed) -> np.ndarray:
    """The stowed array, memory-mapped read-only (registered for :func:`release_mapped`)."""
    if 0 in s.shape:
        return np.empty(s.shape, dtype=np.dtype(s.dtype))
    m = np.memmap(s.path, dtype=np.dtype(s.dtype), mode="r", shape=s.shape)
    _MAPS.add(m._mmap)  # type: ignore[attr-defined]
    return m


def release_mapped() -> None:
    """Drop this process's resident pages of every live spill mapping (their data stays
    in the page cache, and in the file)."""
    for m in list(_MAPS):
        try:
            m.madvise(mmap.MADV_DONTNEED)
        except (ValueError, OSError):  # closed meanwhile
            pass


def stow(spill: Spill | None, obj: T) -> T:
    """A frozen dataclass with each large array field replaced by its :class:`Stowed`
    handle (in a worker, before its result is pickled); ``obj`` itself without a spill."""
    if spill is None:
        return obj
    changes: dict[str, Any] = {}
    for f in dataclasses.fields(obj):  # type: ignore[arg-type]
        v = getattr(obj, f.name)
        if isinstance(v, np.ndarray) and v.nbytes >= MIN_SPILL_BYTES:
            changes[f.name] = _handle(v) or spill.stow_array(v)
    return dataclasses.replace(obj, **changes) if changes else obj  # type: ignore[type-var]


def _handle(v: np.ndarray) -> Stowed | None:
    """The handle of an array that is a whole spill file mapped already (no copy)."""
    if isinstance(v, np.memmap) and v.base is getattr(v, "_mmap", None) and v.filename \
            and v.offset == 0 and os.path.getsize(v.filename) == v.nbytes:
        return Stowed(str(v.filename), v.dtype.str, tuple(v.shape))
    return None


def unstow(obj: T) -> T:
    """:func:`stow` undone: each :class:`Stowed` field mapped back (in the parent)."""
    changes = {f.name: open_mapped(v) for f in dataclasses.fields(obj)  # type: ignore[arg-type]
               if isinstance(v := getattr(obj, f.name), Stowed)}
    return dataclasses.replace(obj, **changes) if changes else obj  # type: ignore[type-var]
