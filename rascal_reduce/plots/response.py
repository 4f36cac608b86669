"""The frequency response of flap estimates against a reference (issue 27; docs/report.md
"Frequency response"): gain and phase from 0.1 to 5/rev.

Each estimate's transfer from the reference is Welch's H₁ = S_re / S_rr: the cross
spectrum of the reference and the estimate over the reference's own spectrum, pooled
over the blades (sums of their spectra). Noise in the estimate that is not correlated
with the reference leaves H₁ unbiased; a delay τ shows as a phase of −360° f τ, a scale
error as a gain. Where the reference has no power (its coherence with the estimate below
``MIN_COHERENCE``) nothing is drawn.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.ticker import ScalarFormatter
from scipy import signal

from rascal_reduce.plots.style import Array, axes_grid, save

#: the band drawn, per rev
BAND_PER_REV = (0.1, 5.0)
#: the frequency resolution wanted, per rev: Welch segments of 1/this revolutions
RESOLUTION_PER_REV = 0.05
#: a frequency whose coherence between reference and estimate is below this is not drawn
MIN_COHERENCE = 0.5


@dataclass(frozen=True)
class Response:
    """One estimate's transfer from the reference: frequencies (per rev), H₁ (complex)
    and the coherence, pooled over blades."""

    per_rev: Array
    H: Array
    coherence: Array

    def at(self, per_rev: float) -> complex:
        """H₁ at the frequency nearest ``per_rev``."""
        return complex(self.H[int(np.argmin(np.abs(self.per_rev - per_rev)))])

    def delay_ms(self, per_rev: float, rev_hz: float) -> float:
        """The delay the phase at ``per_rev`` stands for, ms (−phase / (2π f))."""
        return float(-np.angle(self.at(per_rev)) / (2 * np.pi * per_rev * rev_hz) * 1e3)


def _common(ref: Array, est: Array) -> tuple[Array, Array]:
    """The span where both are finite at its ends, the NaN inside bridged linearly (a
    gap of a few rows moves the spectrum far less than leaving the series out)."""
    ok = np.isfinite(ref) & np.isfinite(est)
    if ok.sum() < 2:
        return ref[:0], est[:0]
    a, b = np.flatnonzero(ok)[[0, -1]]
    idx = np.arange(a, b + 1)
    keep = ok[a:b + 1]
    return (np.interp(idx, idx[keep], ref[a:b + 1][keep]),
            np.interp(idx, idx[keep], est[a:b + 1][keep]))


def response(ref: Mapping[int, Array], est: Mapping[int, Array], fs_hz: float,
             rev_hz: float) -> Response | None:
    """H₁ of ``est`` from ``ref`` (per blade, on the same rows), pooled over the blades
    that have both; ``None`` when no blade has enough of a record."""
    nper = int(2 ** np.ceil(np.log2(fs_hz / (RESOLUTION_PER_REV * rev_hz))))
    Srr = Sre = See = None
    f = None
    for k in sorted(set(ref) & set(est)):
        r, e = _common(np.asarray(ref[k], float), np.asarray(est[k], float))
        if r.size < 2 * nper:
            continue
        f, prr = signal.welch(r, fs=fs_hz, nperseg=nper)
        _, pee = signal.welch(e, fs=fs_hz, nperseg=nper)
        _, pre = signal.csd(r, e, fs=fs_hz, nperseg=nper)
        Srr = prr if Srr is None else Srr + prr
        See = pee if See is None else See + pee
        Sre = pre if Sre is None else Sre + pre
    if f is None or Srr is None or Sre is None or See is None:
        return None
    band = (f >= BAND_PER_REV[0] * rev_hz) & (f <= BAND_PER_REV[1] * rev_hz) & (Srr > 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        H = Sre[band] / Srr[band]
        coh = np.abs(Sre[band]) ** 2 / (Srr[band] * See[band])
    return Response(f[band] / rev_hz, H, coh)


def plot_response(responses: Mapping[str, Response], path: str | Path, reference: str,
                  rev_hz: float) -> Path:
    """Gain (dB) and phase (°) of each estimate against harmonic number, log axis from
    0.1 to 5/rev; the frequencies of low coherence left out; the delay each stands for
    at 1/rev in the legend."""
    fig, axes = axes_grid(2, 1, figsize=(10, 7), sharex=True)
    for name, r in responses.items():
        show = r.coherence >= MIN_COHERENCE
        gain = np.where(show, 20 * np.log10(np.abs(r.H)), np.nan)
        # unwrapped from the lowest frequency, so that a delay reads as one falling line
        phase = np.where(show, np.degrees(np.unwrap(np.angle(r.H))), np.nan)
        d = r.delay_ms(1.0, rev_hz)
        axes[0, 0].semilogx(r.per_rev, gain, lw=1.0, label=f"{name} (1/rev: {d:+.2f} ms)")
        axes[1, 0].semilogx(r.per_rev, phase, lw=1.0, label=name)
    for m in range(1, int(BAND_PER_REV[1]) + 1):
        for ax in axes[:, 0]:
            ax.axvline(m, color="k", lw=0.5, ls=":", alpha=0.5)
    axes[0, 0].axhline(0.0, color="k", lw=0.6)
    axes[1, 0].axhline(0.0, color="k", lw=0.6)
    axes[0, 0].set_ylabel("gain, dB")
    axes[1, 0].set_ylabel("phase, deg")
    axes[1, 0].set_xlabel("harmonic number f/(Ω/2π)")
    axes[1, 0].set_xlim(*BAND_PER_REV)
    axes[1, 0].xaxis.set_major_formatter(ScalarFormatter())
    axes[1, 0].set_xticks([0.1, 0.2, 0.5, 1, 2, 3, 4, 5])
    axes[0, 0].set_title(f"flap β against {reference}: H₁ pooled over blades "
                         f"(coherence ≥ {MIN_COHERENCE})")
    axes[0, 0].legend(loc="best")
    return save(fig, path)
