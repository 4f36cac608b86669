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
from scipy import ndimage, signal

from rascal_reduce.estimation import MODES

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: the paper's causal prefilter
PAPER_ORDER, PAPER_CUTOFF_HZ = 6, 12.0
#: the share of a filter's impulse-response energy (one side) a bridged residual may
#: carry before the output next to a gap is not trusted (est. 3.0b)
RESIDUAL_ENERGY = 0.05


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
        """``scipy.signal.sosfilt_zi(sos)``: the steady state of a unit step, shape
        (n_sections, 2)."""
        zi: Array = signal.sosfilt_zi(self.sos)
        return zi

    @cached_property
    def residual_samples(self) -> int:
        """Samples from a gap beyond which its bridge carries at most
        ``RESIDUAL_ENERGY`` of the impulse response's energy, one side (est. 3.0b): where
        a bridged residual of noise-like content no longer matters."""
        imp = self._impulse
        if self.mode == "offline":  # forwards and backwards: the autocorrelation
            imp = np.correlate(imp, imp, mode="full")[imp.size - 1:]
        tail = np.cumsum((imp**2)[::-1])[::-1] / float(np.sum(imp**2))
        return int(np.flatnonzero(tail > RESIDUAL_ENERGY)[-1]) + 1

    @cached_property
    def _impulse(self) -> Array:
        """The one-pass impulse response, 20 corner periods long."""
        imp: Array = signal.sosfilt(self.sos, np.r_[1.0, np.zeros(int(20 * self.fs_hz
                                                                        / self.cutoff_hz))])
        return imp

    @cached_property
    def settle_samples(self) -> int:
        """Samples after which the impulse response has decayed to 1e-4 of its peak."""
        imp = self._impulse
        big = np.flatnonzero(np.abs(imp) > 1e-4 * np.abs(imp).max())
        return int(big[-1]) + 1


@lru_cache(maxsize=64)
def design(mode: str, fs_hz: float, order: int, cutoff_hz: float) -> Prefilter:
    """Design the Butterworth prefilter (SOS, ``fs`` in Hz); the same design is returned
    for the same arguments, with its ``settle_samples`` computed once."""
    if mode not in MODES:
        raise ValueError(f"mode must be one of {MODES}, got {mode!r}")
    if not 0 < cutoff_hz < 0.5 * fs_hz:
        raise ValueError(f"prefilter cutoff {cutoff_hz} Hz must lie inside (0, {fs_hz / 2}) Hz")
    sos = signal.butter(order, cutoff_hz, fs=fs_hz, output="sos")
    return Prefilter(sos, mode, order, cutoff_hz, fs_hz)


def apply(pf: Prefilter, x: Array, spread: int | None = None) -> Array:
    """Filter each column of ``x`` (shape (n,) or (n, m)) along time, NaN-aware: the
    samples within ``spread`` of a gap (default the settling length) are NaN."""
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
        y[_spread(bad, pf.settle_samples if spread is None else spread, pf.mode)] = np.nan
    return y


def filtfilt(pf: Prefilter, x: Array) -> Array:
    """Zero-phase filtering along axis 0: ``scipy.signal.sosfiltfilt(pf.sos, x, axis=0)``,
    with its default edge handling (odd extension of ``3 (2 n_sections + 1)`` samples,
    steady-state initial conditions both ways), bit for bit.

    Its steps are scipy's, with ``sosfilt_zi`` computed once per design
    (:attr:`Prefilter.zi`) instead of once per call: that was 0.9 s of a 10-minute
    flight's 15 CPU-seconds (``make bench``'s profile, docs/accuracy.md), for about 900
    calls of a few thousand samples each.
    """
    x = np.asarray(x, float)
    n_sections = pf.sos.shape[0]
    ntaps = 2 * n_sections + 1 - min(int((pf.sos[:, 2] == 0).sum()),
                                     int((pf.sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    if x.shape[0] <= edge:
        raise ValueError(f"The length of the input vector x must be greater than padlen, "
                         f"which is {edge}.")
    ext = np.concatenate((2 * x[:1] - x[edge:0:-1], x, 2 * x[-1:] - x[-2:-(edge + 2):-1]))
    zi = pf.zi.reshape((n_sections, 2) + (1,) * (x.ndim - 1))
    y, _ = signal.sosfilt(pf.sos, ext, axis=0, zi=zi * ext[:1])
    y, _ = signal.sosfilt(pf.sos, y[::-1], axis=0, zi=zi * y[-1:])
    out: Array = y[::-1][edge:-edge]
    return out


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
    """Mark the samples a gap contaminates: the ``n`` after it (causal), or the ``n``
    either side (offline); a sliding maximum along axis 0, nothing beyond the ends."""
    if mode == "causal":  # the window [i − n, i]
        return ndimage.maximum_filter1d(bad, n + 1, axis=0, mode="constant", cval=False,
                                        origin=n // 2)
    return ndimage.maximum_filter1d(bad, 2 * n + 1, axis=0, mode="constant", cval=False)
