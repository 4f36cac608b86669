"""Row-wise tests of tall, narrow arrays, without numpy's slow short-axis reductions.

``np.all(m, axis=1)`` on an (n, 3) array reduces along the short, contiguous axis, and
numpy's reduction machinery costs about 15 ns per row there: ten times what one
vectorised pass per column costs. The reduction tests every row of every chunk
(measurement availability, valid laser triples), so these helpers do it column by
column. The results are identical.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray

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
