"""Spectra of blade motion in per-rev terms: PSD against harmonic number, spectrogram."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm

from .style import DEG, TIME_LABEL, Array, axes_grid, blade_color, no_data, save

_LABEL = {"beta": "flap β", "zeta": "lag ζ"}


def psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array, int]:
    """One-sided Welch PSD of ``x`` (unit²/Hz): Hann window, 50 % overlap, each segment's
    mean removed. Segments that contain a NaN are skipped, so that a gap or a fault never
    leaks into the spectrum.

    Returns
    -------
    f_hz, pxx, n_segments
        ``pxx`` is all-NaN when no segment is free of NaN.
    """
    L = int(nperseg)
    step = max(1, L // 2)
    w = np.hanning(L)
    scale = 1.0 / (fs_hz * np.sum(w**2))
    f: Array = np.fft.rfftfreq(L, 1.0 / fs_hz).astype(np.float64)
    acc = np.zeros(f.size)
    n = 0
    fin = np.isfinite(x)
    bad = np.concatenate([[0], np.cumsum(~fin)])
    for a in range(0, x.size - L + 1, step):
        if bad[a + L] - bad[a]:
            continue
        seg = x[a:a + L]
        spec = np.fft.rfft((seg - seg.mean()) * w)
        acc += np.abs(spec) ** 2
        n += 1
    if n == 0:
        return f, np.full(f.size, np.nan), 0
    pxx: Array = acc * scale / n
    pxx[1:-1 if L % 2 == 0 else None] *= 2.0
    return f, pxx, n


def segment_length(n: int, fs_hz: float, omega_rad_s: float, revs: float = 16.0) -> int:
    """A power-of-two Welch segment of at least ``revs`` revolutions (resolution better than
    1/``revs`` per rev), shortened to fit at least two segments in ``n`` samples."""
    want = revs * 2 * np.pi / omega_rad_s * fs_hz
    L = int(2 ** np.ceil(np.log2(max(want, 16.0))))
    while L > 64 and 2 * L > n:
        L //= 2
    return L


def plot_spectra(fs_hz: float, blades: Mapping[int, Mapping[str, Array]],
                 omega_rad_s: float, path: str | Path, *, max_harmonic: float = 10.0,
                 cutoff_hz: float | None = None, n_blades: int | None = None) -> Path:
    """PSD of every blade's flap and lag (deg²/Hz, log) against harmonic number f/(Ω/2π),
    with the integer per-rev lines marked (the N/rev multiples stronger) and, if given,
    the prefilter cutoff."""
    rev_hz = omega_rad_s / (2 * np.pi)
    fig, axes = axes_grid(2, 1, figsize=(11, 7.5), sharex=True)
    nb = n_blades or (max(blades) if blades else 4)
    for r, name in enumerate(("beta", "zeta")):
        ax = axes[r, 0]
        drawn = 0
        for k in sorted(blades):
            x = np.asarray(blades[k].get(name, []), dtype=float) * DEG
            if x.size < 64:
                continue
            L = segment_length(x.size, fs_hz, omega_rad_s)
            f, p, nseg = psd(x, fs_hz, L)
            if nseg == 0:
                continue
            h = f / rev_hz
            keep = (h > 0) & (h <= max_harmonic) & (p > 0)
            ax.semilogy(h[keep], p[keep], color=blade_color(k), lw=0.9,
                        label=f"blade {k} ({nseg} segments of {L / fs_hz:.1f} s)")
            drawn += 1
        for m in range(1, int(max_harmonic) + 1):
            strong = m % nb == 0
            ax.axvline(m, color="k", lw=0.9 if strong else 0.5, ls="-" if strong else ":",
                       alpha=0.6 if strong else 0.4)
        if cutoff_hz is not None and np.isfinite(cutoff_hz):
            ax.axvline(cutoff_hz / rev_hz, color="#d62728", ls="--", lw=0.9,
                       label=f"prefilter cutoff ({cutoff_hz:.1f} Hz)")
        if drawn == 0:
            no_data(ax, f"no NaN-free stretch of {_LABEL[name]} long enough for a spectrum")
        else:
            ax.legend(loc="upper right", ncol=2)
        ax.set_ylabel(f"PSD of {_LABEL[name]} (deg²/Hz)")
        ax.set_title(f"{_LABEL[name].capitalize()} spectrum; dotted lines: per-rev "
                     f"harmonics, solid: multiples of {nb}/rev", loc="left")
    axes[1, 0].set_xlabel(f"harmonic number f / (Ω/2π)  (per rev; Ω = {omega_rad_s:.3f} rad/s"
                          f" = {rev_hz:.3f} Hz)")
    axes[1, 0].set_xlim(0, max_harmonic)
    axes[1, 0].set_xticks(np.arange(0, int(max_harmonic) + 1))
    fig.tight_layout()
    return save(fig, path)


def plot_spectrogram(t_s: Array, x: Array, fs_hz: float, omega_rad_s: float,
                     path: str | Path, *, title: str = "flap β", window_revs: float = 8.0,
                     max_harmonic: float = 8.0) -> Path:
    """Spectrogram of one signal (rad): time against harmonic number, colour the PSD in
    deg²/Hz (log). Windows of ``window_revs`` revolutions with 75 % overlap; a window
    with a NaN is left blank."""
    rev_hz = omega_rad_s / (2 * np.pi)
    L = int(round(window_revs / rev_hz * fs_hz))
    fig, axes = axes_grid(1, 1, figsize=(11, 4.2))
    ax: Any = axes[0, 0]
    y = np.asarray(x, dtype=float) * DEG
    if y.size < 2 * L or L < 16:
        no_data(ax, "flight too short for a spectrogram")
        ax.set_xlabel(TIME_LABEL)
        ax.set_ylabel("harmonic number (per rev)")
        return save(fig, path)
    step = max(1, L // 4)
    starts = np.arange(0, y.size - L + 1, step)
    w = np.hanning(L)
    scale = 1.0 / (fs_hz * np.sum(w**2))
    f = np.fft.rfftfreq(L, 1.0 / fs_hz)
    keep = f / rev_hz <= max_harmonic
    S = np.full((starts.size, int(keep.sum())), np.nan)
    fin = np.isfinite(y)
    bad = np.concatenate([[0], np.cumsum(~fin)])
    for i, a in enumerate(starts):
        if bad[a + L] - bad[a]:
            continue
        seg = y[a:a + L]
        p = np.abs(np.fft.rfft((seg - seg.mean()) * w)) ** 2 * scale
        p[1:-1 if L % 2 == 0 else None] *= 2.0
        S[i] = p[keep]
    tc = t_s[starts + L // 2]
    pos = S[np.isfinite(S) & (S > 0)]
    if pos.size == 0:
        no_data(ax, "no NaN-free window")
    else:
        vmax = float(np.max(pos))
        norm = LogNorm(vmin=max(float(np.min(pos)), vmax * 1e-7), vmax=vmax)
        Sm = np.ma.masked_invalid(np.where(S > 0, S, np.nan))
        mesh = ax.pcolormesh(tc, f[keep] / rev_hz, Sm.T, shading="nearest", norm=norm,
                             cmap="magma", rasterized=True)
        cb = fig.colorbar(mesh, ax=ax, pad=0.01)
        cb.set_label(f"PSD of {title} (deg²/Hz)")
    for m in range(1, int(max_harmonic) + 1):
        ax.axhline(m, color="w", lw=0.5, ls=":", alpha=0.6)
    ax.grid(False)
    ax.set_xlabel(TIME_LABEL)
    ax.set_ylabel("harmonic number (per rev)")
    ax.set_title(f"Spectrogram of {title} ({window_revs:g}-rev windows, "
                 f"Ω = {omega_rad_s:.3f} rad/s)", loc="left")
    fig.tight_layout()
    return save(fig, path)
