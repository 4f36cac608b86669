"""Spectra of blade motion in per-rev terms: PSD against harmonic number, spectrogram."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from matplotlib.colors import LogNorm
from scipy import signal

from rascal_reduce.estimation.noise import WELCH_DETREND, WELCH_WINDOW, welch_psd_gapped
from rascal_reduce.estimation.noise import segment_length as noise_segment_length
from rascal_reduce.plots.style import DEG, TIME_LABEL, Array, axes_grid, blade_color, no_data, save

_LABEL = {"beta": "flap β", "zeta": "lag ζ"}


def psd(x: Array, fs_hz: float, nperseg: int) -> tuple[Array, Array, int]:
    """One-sided Welch PSD of ``x`` (unit²/Hz), in the noise floors' convention
    (:func:`~rascal_reduce.estimation.noise.welch_psd_gapped`: periodic Hann window,
    50 % overlap, each segment's mean removed). No segment holds a NaN, so that a gap or
    a fault never leaks into the spectrum: each finite stretch is Welch-averaged on its
    own and the stretches are pooled by segment count.

    Returns
    -------
    f_hz, pxx, n_segments
        ``pxx`` is all-NaN when no stretch holds a segment.
    """
    return welch_psd_gapped(np.asarray(x, float), fs_hz, int(nperseg))


def segment_length(n: int, fs_hz: float, omega_rad_s: float, revs: float = 16.0) -> int:
    """A power-of-two Welch segment of at least ``revs`` revolutions (resolution better than
    1/``revs`` per rev), shortened to fit at least two segments in ``n`` samples
    (:func:`~rascal_reduce.estimation.noise.segment_length`)."""
    want = revs * 2 * np.pi / omega_rad_s * fs_hz
    return noise_segment_length(n, max(want, 16.0), min_segments=2, shortest=64)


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


#: the spectrogram's colour floor: this percentile of its positive values
SPECTROGRAM_FLOOR_PCT = 1.0


def plot_spectrogram(t_s: Array, x: Array, fs_hz: float, omega_rad_s: float,
                     path: str | Path, *, title: str = "flap β", window_revs: float = 8.0,
                     max_harmonic: float = 8.0) -> Path:
    """Spectrogram of one signal (rad): time against harmonic number, colour the PSD in
    deg²/Hz (log). Windows of ``window_revs`` revolutions with 75 % overlap, each in the
    Welch convention of :func:`psd`; a window with a NaN is left blank."""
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
    # each window in the Welch convention of the spectra (a window with a NaN is NaN)
    f, _, Sxx = signal.spectrogram(y, fs_hz, window=WELCH_WINDOW, nperseg=L,
                                   noverlap=L - step, detrend=WELCH_DETREND,
                                   scaling="density", mode="psd")
    keep = f / rev_hz <= max_harmonic
    S = Sxx[keep].T
    starts = step * np.arange(S.shape[0])
    tc = t_s[starts + L // 2]
    pos = S[np.isfinite(S) & (S > 0)]
    if pos.size == 0:
        no_data(ax, "no NaN-free window")
    else:
        # the colours span what the data hold: from their 1st percentile to their peak
        # (a floor at a fixed 1e-7 of the peak left everything above 2.2/rev, where the
        # smoother's band ends, one black)
        vmax = float(np.max(pos))
        norm = LogNorm(vmin=min(float(np.percentile(pos, SPECTROGRAM_FLOOR_PCT)), vmax * 0.999),
                       vmax=vmax)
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
