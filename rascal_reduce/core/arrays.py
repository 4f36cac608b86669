"""Row-wise tests of tall, narrow arrays, without numpy's slow short-axis reductions.

``np.all(m, axis=1)`` on an (n, 3) array reduces along the short, contiguous axis, and
numpy's reduction machinery costs about 15 ns per row there: ten times what one
vectorised pass per column costs. The reduction tests every row of every chunk
(measurement availability, valid laser triples), so these helpers do it column by
column. The results are identical.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.spill import windows

Mask = NDArray[np.bool_]


def _rows(a: NDArray[Any]) -> NDArray[Any]:
    """``a`` as (rows, columns): its trailing axes flattened."""
    return a.reshape(a.shape[0], int(np.prod(a.shape[1:], dtype=np.int64)))


def _fold(m: NDArray[Any], op: np.ufunc, empty: bool) -> Mask:
    """``op`` over the columns of ``m``, one column at a time (``empty`` without any)."""
    m = _rows(np.asarray(m, bool))
    if m.shape[1] == 0:
        return np.full(m.shape[0], empty)
    out = m[:, 0].copy()
    for j in range(1, m.shape[1]):
        op(out, m[:, j], out=out)
    return out


def rows_all(m: NDArray[Any]) -> Mask:
    """``np.all(m, axis=1)`` for a 2-D boolean ``m`` (over the trailing axes if more)."""
    return _fold(m, np.logical_and, True)


def rows_any(m: NDArray[Any]) -> Mask:
    """``np.any(m, axis=1)`` for a 2-D boolean ``m`` (over the trailing axes if more)."""
    return _fold(m, np.logical_or, False)


def rows_finite(x: NDArray[Any]) -> Mask:
    """Rows of ``x`` whose every value is finite (``np.isfinite(x).all(axis=1)``); for a
    1-D ``x``, ``np.isfinite(x)``."""
    x = np.asarray(x)
    if x.ndim == 1:
        return np.isfinite(x)
    x = _rows(x)
    if x.shape[1] == 0:
        return np.ones(x.shape[0], dtype=bool)
    out = np.isfinite(x[:, 0])
    for j in range(1, x.shape[1]):
        out &= np.isfinite(x[:, j])
    return out


def windowed_median(part: Callable[[int, int], NDArray[Any]], n: int, window: int,
                    bins: int = 4096) -> float:
    """``np.median`` of a long array made window by window (``part(a, b)``: the values of
    samples ``a … b − 1``, a window's: :func:`~rascal_reduce.core.spill.windows`),
    exactly, holding one window at a time: the minimum and maximum, then a histogram,
    locate the middle values' bins; their values alone are sorted. NaN without values."""
    lo, hi, count = np.inf, -np.inf, 0
    for a, b, _, _ in windows(n, window):
        v = part(a, b)
        if v.size:
            lo, hi, count = min(lo, float(v.min())), max(hi, float(v.max())), count + v.size
    if not count:
        return float("nan")
    if lo == hi:
        return lo
    scale = bins / (hi - lo)

    def bin_of(v: NDArray[Any]) -> NDArray[np.intp]:
        # equal-width bins by arithmetic: monotone in v (each rounding is), which is all
        # the two passes need to agree on; a searchsorted over the edges costs 10× more
        return np.minimum(((v - lo) * scale).astype(np.intp), bins - 1)

    hist = np.zeros(bins, np.int64)
    for a, b, _, _ in windows(n, window):
        hist += np.bincount(bin_of(part(a, b)), minlength=bins)
    ks = ((count - 1) // 2, count // 2)  # the middle order statistics (one, if n is odd)
    cum = np.cumsum(hist)
    sel = sorted({int(np.searchsorted(cum, k, side="right")) for k in ks})
    vals = []
    for a, b, _, _ in windows(n, window):
        v = part(a, b)
        which = bin_of(v)
        vals.append(v[(which == sel[0]) | (which == sel[-1])])
    inside = np.sort(np.concatenate(vals))
    before = int(cum[sel[0] - 1]) if sel[0] > 0 else 0
    a_k, b_k = inside[ks[0] - before], inside[ks[1] - before]
    return float(a_k) if ks[0] == ks[1] else float(np.mean([a_k, b_k]))


class ValueMemo:
    """The last ``size`` results of an expensive pure function of arrays, keyed by the
    arguments' *values*: a hit returns exactly what a new call would. The keys are kept
    as copies (a view would keep a memory-mapped record alive), and compared shape first,
    so a miss costs little more than the call.

    It is for results shared between calls that see the same times: the sensors of a
    chunk that share a clock, the channels of one topic (estimation.md §1, faults.md);
    :class:`ScopedMemo` keeps one only while such calls run.
    """

    def __init__(self, size: int) -> None:
        self.size = size
        self._items: list[tuple[tuple[Any, ...], Any]] = []

    @staticmethod
    def _same(a: Any, b: Any) -> bool:
        if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
            a, b = np.asarray(a), np.asarray(b)
            return a.shape == b.shape and a.dtype == b.dtype and bool(np.array_equal(a, b))
        return bool(a == b)

    def get(self, key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """``make()``, or the result remembered for an equal ``key``."""
        for k, value in self._items:
            if len(k) == len(key) and all(self._same(a, b) for a, b in zip(k, key, strict=True)):
                return value
        value = make()
        self._items.insert(0, (tuple(np.array(a) if isinstance(a, np.ndarray) else a
                                     for a in key), value))
        del self._items[self.size:]
        return value


class ScopedMemo(threading.local):
    """A :class:`ValueMemo` that exists only inside :meth:`scope`: outside one, every
    :meth:`get` computes afresh, and nothing is kept. A stage opens a scope around the
    calls that share results (one chunk's blades, one window of a topic's channels), so
    that what is remembered is dropped with them and memory never holds more than one
    scope's worth. Scopes nest: an inner one uses the outer's memo. Each thread has its
    own (flights reduced in threads of one process, as a Dask worker may, do not meet)."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._memo: ValueMemo | None = None

    @contextmanager
    def scope(self) -> Iterator[None]:
        outer = self._memo
        if outer is None:
            self._memo = ValueMemo(self.size)
        try:
            yield
        finally:
            if outer is None:
                self._memo = None

    def get(self, key: tuple[Any, ...], make: Callable[[], Any]) -> Any:
        """``make()``, or inside a scope the result remembered for an equal ``key``."""
        return make() if self._memo is None else self._memo.get(key, make)
