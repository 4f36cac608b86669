"""Anti-spillover prefilter of the accelerometers (seed paper; ``docs/estimation.md`` §3).

A Butterworth low-pass in second-order sections, always designed with ``fs`` in Hz:

* ``offline``: applied forwards and backwards (``sosfiltfilt``), zero phase, no delay;
* ``causal``: applied forwards only (``sosfilt``), as a flight-control system would. The
  paper's filter is 6-pole at about 12 Hz, with about 51 ms of low-frequency group delay.

Gaps (NaN) are bridged by linear interpolation for the filter's sake, and the samples
within the filter's settling length of a gap are returned as NaN.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property, lru_cache
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

MODES = ("offline", "causal")
#: the paper's causal prefilter
PAPER_ORDER, PAPER_CUTOFF_HZ = 6, 12.0


@dataclass(frozen=True)
class Prefilter:
    """A designed prefilter.

    Attributes
    ----------
    sos : ndarray, shape (n_sections, 6)
    mode : {"offline", "causal"}
    order : int
    cutoff_hz, fs_hz : float
    """

    sos: Array
    mode: str
    order: int
    cutoff_hz: float
    fs_hz: float

    @property
    def group_delay_s(self) -> float:
        """Low-frequency group delay: 0 offline; the causal filter's delay at DC."""
        if self.mode == "offline":
            return 0.0
        # the sum of the sections' delays: a cascade's high-order (b, a) loses the digits
        # (style.md §12) and makes scipy warn at high sample rates
        gd = sum(float(signal.group_delay((sec[:3], sec[3:]), w=[1e-4 * np.pi])[1][0])
                 for sec in self.sos)
        return gd / self.fs_hz

    @cached_property
    def zi(self) -> Array:
        """Steady-state initial conditions per unit step, shape (n_sections, 2)."""
        return signal.sosfilt_zi(self.sos)

    @cached_property
    def settle_samples(self) -> int:
        """Samples after which the impulse response has decayed to 1e-4 of its peak."""
        imp = signal.sosfilt(self.sos, np.r_[1.0, np.zeros(int(20 * self.fs_hz / self.cutoff_hz))])
        big = np.flatnonzero(np.abs(imp) > 1e-4 * np.abs(imp).max())
        return int(big[-1]) + 1


@lru_cache(maxsize=64)
def design(mode: str, fs_hz: float, order: int, cutoff_hz: float) -> Prefilter:
    """Design the Butterworth prefilter (SOS, ``fs`` in Hz); the same design is returned
    for the same arguments, with its ``zi`` and ``settle_samples`` computed once."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not 0 < cutoff_hz < 0.5 * fs_hz:
        raise ValueError(f"prefilter cutoff {cutoff_hz} Hz must lie inside (0, {fs_hz / 2}) Hz")
    sos = signal.butter(order, cutoff_hz, fs=fs_hz, output="sos")
    return Prefilter(sos, mode, order, cutoff_hz, fs_hz)


def apply(pf: Prefilter, x: Array) -> Array:
    """Filter each column of ``x`` (shape (n,) or (n, m)) along time, NaN-aware."""
    x = np.asarray(x, float)
    bad = ~np.isfinite(x)
    if bad.all():
        return np.full_like(x, np.nan)
    filled = _bridge(x, bad) if bad.any() else x
    if pf.mode == "offline":
        y = filtfilt(pf, filled)
    else:
        y = signal.sosfilt(pf.sos, filled, axis=0)
    if bad.any():
        y[_spread(bad, pf.settle_samples, pf.mode)] = np.nan
    return y


def filtfilt(pf: Prefilter, x: Array) -> Array:
    """Zero-phase filtering along axis 0, as ``scipy.signal.sosfiltfilt(sos, x, axis=0)``
    (odd extension of ``3 (2 n_sections + 1)`` samples, steady-state initial conditions
    both ways), with the initial conditions designed once per filter, not per call."""
    sos = pf.sos
    n_sec = sos.shape[0]
    ntaps = 2 * n_sec + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    if x.shape[0] <= edge:
        raise ValueError(f"filtfilt: {x.shape[0]} samples, the padding needs more than {edge}")
    ext = np.concatenate([2 * x[:1] - x[edge:0:-1], x, 2 * x[-1:] - x[-2:-edge - 2:-1]])
    zi = pf.zi.reshape((n_sec, 2) + (1,) * (x.ndim - 1))
    y, _ = signal.sosfilt(sos, ext, axis=0, zi=zi * ext[:1])
    y, _ = signal.sosfilt(sos, y[::-1], axis=0, zi=zi * y[-1:])
    return y[::-1][edge:-edge]


def _bridge(x: Array, bad: NDArray[np.bool_]) -> Array:
    out = x.copy()
    idx = np.arange(x.shape[0])
    cols = [slice(None)] if x.ndim == 1 else [np.s_[:, j] for j in range(x.shape[1])]
    for c in cols:
        b = bad[c]
        if b.any() and not b.all():
            out[c][b] = np.interp(idx[b], idx[~b], x[c][~b])
        elif b.all():
            out[c][:] = 0.0
    return out


def _spread(bad: NDArray[np.bool_], n: int, mode: str) -> NDArray[np.bool_]:
    """Mark the samples a gap contaminates: after it (causal), or both sides (offline)."""
    k = np.ones(n + 1)
    b = bad.astype(float)
    if mode == "causal":
        spread = signal.lfilter(k, [1.0], b, axis=0) > 0
    else:
        spread = np.apply_along_axis(lambda v: np.convolve(v, np.ones(2 * n + 1), "same"), 0,
                                     b) > 0
    return spread
