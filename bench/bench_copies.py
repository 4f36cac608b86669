"""The library calls against the hand-written copies they replaced, on a reduction's arrays.

Run: ``.venv/bin/python bench/bench_copies.py [--repeat N]``. Each line gives the best of
N runs of the old copy (kept here, verbatim, as the reference) and of the library call,
their ratio (old / library: above 1, the library is faster), and the largest difference
of their results. The rule: a hand-written copy stays only where it is at least 2× faster.

Sizes are the reduction's: 4 accelerometer columns × 60 s × 1 kHz, the order-16 offline
and order-6 causal prefilters, NaN-gapped as the fault detectors leave them (bridged
and blanked by ``prefilter.apply``), the encoder's order-4 smoothing, the noise floor's
2¹⁷-sample Welch estimate, the report's spectra and the 6-s delay search.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from rascal_reduce.estimation import align, noise, prefilter
from rascal_reduce.plots import spectra

Array = NDArray[Any]
FS = 1000.0
OMEGA = 27.0


# --------------------------------------------------------------------------- old copies


def old_filtfilt(pf: prefilter.Prefilter, x: Array) -> Array:
    sos = pf.sos
    n_sec = sos.shape[0]
    ntaps = 2 * n_sec + 1 - min(int((sos[:, 2] == 0).sum()), int((sos[:, 5] == 0).sum()))
    edge = 3 * ntaps
    ext = np.concatenate([2 * x[:1] - x[edge:0:-1], x, 2 * x[-1:] - x[-2:-edge - 2:-1]])
    zi = _ZI.setdefault(id(pf), signal.sosfilt_zi(sos)).reshape((n_sec, 2) + (1,) * (x.ndim - 1))
    y, _ = signal.sosfilt(sos, ext, axis=0, zi=zi * ext[:1])
    y, _ = signal.sosfilt(sos, y[::-1], axis=0, zi=zi * y[-1:])
    return y[::-1][edge:-edge]


_ZI: dict[int, Array] = {}  # the old Prefilter.zi, designed once per filter


def old_spread(bad: NDArray[np.bool_], n: int, mode: str) -> NDArray[np.bool_]:
    k = np.ones(n + 1)
    b = bad.astype(float)
    if mode == "causal":
        spread = signal.lfilter(k, [1.0], b, axis=0) > 0
    else:
        spread = np.apply_along_axis(lambda v: np.convolve(v, np.ones(2 * n + 1), "same"), 0,
                                     b) > 0
    return spread


def old_apply(pf: prefilter.Prefilter, x: Array) -> Array:
    bad = ~np.isfinite(x)
    filled = prefilter._bridge(x, bad) if bad.any() else x
    if pf.mode == "offline":
        y = old_filtfilt(pf, filled)
    else:
        y = signal.sosfilt(pf.sos, filled, axis=0)
    if bad.any():
        y[old_spread(bad, pf.settle_samples, pf.mode)] = np.nan
    return y


def old_welch_psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array]:
    step = nperseg // 2
    segs = np.lib.stride_tricks.sliding_window_view(x, nperseg)[::step]
    win = signal.get_window("hann", nperseg)
    X = np.fft.rfft((segs - segs.mean(axis=1, keepdims=True)) * win, axis=1)
    P = (X.real**2 + X.imag**2).mean(axis=0) / (fs_hz * float(np.sum(win**2)))
    P[1:-1 if nperseg % 2 == 0 else None] *= 2.0
    return np.fft.rfftfreq(nperseg, 1.0 / fs_hz), P


def old_psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array, int]:
    L = int(nperseg)
    step = max(1, L // 2)
    w = np.hanning(L)
    scale = 1.0 / (fs_hz * np.sum(w**2))
    f: Array = np.fft.rfftfreq(L, 1.0 / fs_hz).astype(np.float64)
    acc = np.zeros(f.size)
    n = 0
    bad = np.concatenate([[0], np.cumsum(~np.isfinite(x))])
    for a in range(0, x.size - L + 1, step):
        if bad[a + L] - bad[a]:
            continue
        seg = x[a:a + L]
        acc += np.abs(np.fft.rfft((seg - seg.mean()) * w)) ** 2
        n += 1
    if n == 0:
        return f, np.full(f.size, np.nan), 0
    pxx: Array = acc * scale / n
    pxx[1:-1 if L % 2 == 0 else None] *= 2.0
    return f, pxx, n


def old_spectrogram(y: Array, fs_hz: float, L: int, window: Array) -> Array:
    step = max(1, L // 4)
    starts = np.arange(0, y.size - L + 1, step)
    scale = 1.0 / (fs_hz * np.sum(window**2))
    S = np.full((starts.size, L // 2 + 1), np.nan)
    bad = np.concatenate([[0], np.cumsum(~np.isfinite(y))])
    for i, a in enumerate(starts):
        if bad[a + L] - bad[a]:
            continue
        seg = y[a:a + L]
        p = np.abs(np.fft.rfft((seg - seg.mean()) * window)) ** 2 * scale
        p[1:-1 if L % 2 == 0 else None] *= 2.0
        S[i] = p
    return S


def old_delay_ms(ref: Array, est: Array, dt_s: float, max_lag_s: float = 0.12) -> float:
    ok = np.isfinite(ref) & np.isfinite(est)
    if ok.sum() < 1000:
        return float("nan")
    a = np.where(ok, ref - np.nanmean(ref[ok]), 0.0)
    b = np.where(ok, est - np.nanmean(est[ok]), 0.0)
    L = int(max_lag_s / dt_s)
    n = a.size
    lags = np.arange(-L, L + 1)
    c = np.array([np.dot(a[max(0, -int(k)):n - max(0, int(k))],
                         b[max(0, int(k)):n - max(0, -int(k))]) for k in lags])
    i = int(np.argmax(c))
    frac = 0.0
    if 0 < i < c.size - 1:
        den = c[i - 1] - 2 * c[i] + c[i + 1]
        frac = 0.5 * (c[i - 1] - c[i + 1]) / den if den != 0 else 0.0
    return float((lags[i] + frac) * dt_s * 1e3)


# --------------------------------------------------------------------------- workload


def accelerometers(seconds: float = 60.0, gapped: bool = False, seed: int = 1) -> Array:
    """4 columns of rotor-harmonic content plus noise; gapped: the faults flight's pattern
    (a few dropouts and stuck stretches of 0.5-2 s, scattered spikes)."""
    rng = np.random.default_rng(seed)
    t = np.arange(int(seconds * FS)) / FS
    x = np.column_stack([np.sin(OMEGA * t * k + k) * 3 + np.sin(2 * OMEGA * t) for k in
                         range(1, 5)]) + 0.05 * rng.normal(size=(t.size, 4))
    if gapped:
        for j in range(4):
            for _ in range(3):
                a = int(rng.integers(0, t.size - 2000))
                x[a:a + int(rng.integers(500, 2000)), j] = np.nan
            x[rng.integers(0, t.size, 20), j] = np.nan
    return x


def best(fn: Callable[[], Any], repeat: int) -> tuple[float, Any]:
    out = fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def diff(a: Any, b: Any) -> float:
    a, b = np.asarray(a, float), np.asarray(b, float)
    if a.shape != b.shape:
        return float("inf")
    if not np.array_equal(np.isnan(a), np.isnan(b)):
        return float("inf")
    m = ~np.isnan(a)
    scale = max(float(np.max(np.abs(a[m]), initial=0.0)), 1e-300)
    return float(np.max(np.abs(a[m] - b[m]), initial=0.0)) / scale


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--repeat", type=int, default=7)
    n = ap.parse_args().repeat
    pf16 = prefilter.design("offline", FS, 16, 10.7)
    pf6 = prefilter.design("causal", FS, 6, 12.0)
    pf4 = prefilter.design("offline", 500.0, 4, 8.0)
    x = accelerometers()
    xg = accelerometers(gapped=True)
    enc = np.cumsum(np.random.default_rng(2).normal(size=30000)) * 1e-4
    seg = xg[:1 << 17, 0] if xg.shape[0] >= 1 << 17 else accelerometers(140.0)[:1 << 17, 0]
    beta = x[:, 0] / 3
    y1 = beta * 57.3
    y1g = xg[:, 0] / 3 * 57.3
    L_psd = spectra.segment_length(y1.size, FS, OMEGA)
    L_sg = int(round(8.0 / (OMEGA / (2 * np.pi)) * FS))
    causal = signal.sosfilt(pf6.sos, beta)[27000:33000]
    rows: list[tuple[str, Callable[[], Any], Callable[[], Any]]] = [
        ("filtfilt 60000×4 order 16 (sosfiltfilt)", lambda: old_filtfilt(pf16, x),
         lambda: prefilter.filtfilt(pf16, x)),
        ("filtfilt 30000 order 4, encoder (sosfiltfilt)", lambda: old_filtfilt(pf4, enc),
         lambda: prefilter.filtfilt(pf4, enc)),
        ("filtfilt 3000 order 16, short stretch", lambda: old_filtfilt(pf16, x[:3000, 0]),
         lambda: prefilter.filtfilt(pf16, x[:3000, 0])),
        ("apply offline 60000×4 o16, NaN-gapped", lambda: old_apply(pf16, xg),
         lambda: prefilter.apply(pf16, xg)),
        ("apply causal 60000×4 o6, NaN-gapped", lambda: old_apply(pf6, xg),
         lambda: prefilter.apply(pf6, xg)),
        ("Welch floor 2^17, nperseg 4096", lambda: old_welch_psd(seg, FS, 4096),
         lambda: noise.welch_psd(seg, FS, 4096)),
        (f"report PSD 60000, gapped, nperseg {L_psd}", lambda: old_psd(y1g, FS, L_psd),
         lambda: spectra.psd(y1g, FS, L_psd)),
        (f"report spectrogram 60000, gapped, L {L_sg}",
         lambda: old_spectrogram(y1g, FS, L_sg, signal.get_window("hann", L_sg)),
         lambda: signal.spectrogram(y1g, FS, window=noise.WELCH_WINDOW, nperseg=L_sg,
                                    noverlap=L_sg - L_sg // 4, detrend=noise.WELCH_DETREND,
                                    scaling="density", mode="psd")[2].T),
        ("delay_ms 6000 samples, ±120 lags", lambda: old_delay_ms(beta[27000:33000], causal, 1e-3),
         lambda: align.delay_ms(beta[27000:33000], causal, 1e-3)),
        ("derivative 60000×4 vs savgol_filter(5, 3, deriv=1) [not replaced]",
         lambda: align.derivative(x, 1e-3),
         lambda: signal.savgol_filter(x, 5, 3, deriv=1, delta=1e-3, axis=0, mode="interp")),
    ]
    print(f"{'workload':66s} {'old ms':>9s} {'lib ms':>9s} {'old/lib':>8s}  max rel diff")
    for name, old, new in rows:
        t_old, r_old = best(old, n)
        t_new, r_new = best(new, n)
        if isinstance(r_old, tuple):  # (f, P[, n]): compare the PSDs
            r_old, r_new = r_old[1], r_new[1]
        d = diff(r_old, r_new)
        print(f"{name:66s} {t_old * 1e3:9.2f} {t_new * 1e3:9.2f} {t_old / t_new:8.2f}  {d:.2e}")


if __name__ == "__main__":
    main()
