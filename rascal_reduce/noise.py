"""Noise levels from the data (``docs/estimation.md`` §6).

* **Measurement noise.** Use the white-noise floor of a signal's power spectral density,
  in a band above the rotor harmonics and the elastic modes, and below any anti-alias
  roll-off. For one-sided PSD level ``S`` (unit²/Hz) at sample rate ``fs``, the
  per-sample variance of white noise is ``σ² = S · fs / 2``.                    (est. 6.1)
* **Process noise** (the jerk spectral density q of each axis). Maximise the innovation
  log-likelihood of the steady-state filter over log q (est. 6.2). This is a bounded
  scalar search. Each evaluation is one vectorised filter pass over a window of the
  flight.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import optimize, signal

Array = NDArray[Any]  # float64 arrays; dtype left to numpy


def white_noise_variance(x: Array, fs_hz: float, f_lo_hz: float, f_hi_hz: float) -> float:
    """σ² of the white floor of ``x`` between ``f_lo_hz`` and ``f_hi_hz`` (est. 6.1).

    NaNs are dropped. The longest finite run is used, so that no gap enters the
    spectrum. The mean of the Welch PSD over the band is used; Welch averages many
    segments, so it is a stable estimate.
    """
    x = np.asarray(x, float)
    ok = np.isfinite(x)
    if ok.sum() < 256:
        return float("nan")
    # longest finite run
    edges = np.diff(np.r_[0, ok.astype(np.int8), 0])
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    i = int(np.argmax(stops - starts))
    seg = x[starts[i]:stops[i]][: 1 << 17]  # 2^17 samples give a stable floor
    nper = int(min(4096, 2 ** np.floor(np.log2(max(seg.size // 8, 256)))))
    f, P = welch_psd(seg, fs_hz, nper)
    band = (f >= f_lo_hz) & (f <= min(f_hi_hz, 0.5 * fs_hz))
    if band.sum() < 3:
        return float("nan")
    # σ² = S fs / 2                                                           (est. 6.1)
    return float(np.mean(P[band]) * fs_hz / 2.0)


def welch_psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array]:
    """One-sided PSD by Welch's method, as ``scipy.signal.welch(x, fs, nperseg=nperseg,
    detrend="constant")``: periodic Hann window, half-overlapping segments, each less
    its mean, density scaling, mean over segments. All segments in one FFT call.
    """
    step = nperseg // 2
    segs = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step]
    win = signal.get_window("hann", nperseg)
    X = np.fft.rfft((segs - segs.mean(axis=1, keepdims=True)) * win, axis=1)
    P = (X.real**2 + X.imag**2).mean(axis=0) / (fs_hz * float(np.sum(win**2)))
    P[1:-1 if nperseg % 2 == 0 else None] *= 2.0  # one-sided: DC and Nyquist once
    return np.fft.rfftfreq(nperseg, 1.0 / fs_hz), P


def maximise_likelihood(loglik: Callable[[float], float], lo_log10: float, hi_log10: float,
                        xatol: float = 0.05) -> tuple[float, int]:
    """Maximise ``loglik(log10 q)`` over ``[lo, hi]`` (est. 6.2); returns (log10 q, evals)."""
    res = optimize.minimize_scalar(lambda v: -loglik(v), bounds=(lo_log10, hi_log10),
                                   method="bounded", options={"xatol": xatol})
    return float(res.x), int(res.nfev)
