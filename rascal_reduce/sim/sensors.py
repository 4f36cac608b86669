"""Sensor models of the simulator: accelerometers, azimuth encoder and INS hub force.

Accelerometer chain (physics.md section 4.3, ``docs/simulator.md``)::

    exact specific force (accel_model, eqs. 2.1-2.7)
      -> scale factor and bias          reading = k·f + b            (ICD section 2)
      -> + elastic-mode and higher-harmonic content (2.8/rev flap, 4.6/rev lag, 3-5/rev)
      -> + broadband vibration, 20–130 Hz
      -> + noise (and fault bursts) through the anti-alias filter, sampled
      -> clip at ±range_m_s2

The rigid and elastic content lies below 30 Hz, far inside the anti-alias passband, so it
is evaluated directly at the sample times. The broadband parts (noise, impact bursts) are
generated on a 4× oversampled grid, passed through the anti-alias filter (6-pole
Butterworth at 0.4·fs, zero phase: the recorder's timestamps are compensated for its
group delay) and decimated.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import signal

from rascal_reduce.physics.frames import blade_azimuth
from rascal_reduce.physics.sensors import ACCEL_CHANNELS

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

#: white-noise RMS after the anti-alias filter, m/s²
ACCEL_NOISE_M_S2 = 0.05
#: INS hub specific-force noise RMS, m/s²
HUB_NOISE_M_S2 = 0.02
#: azimuth encoder resolution, counts per revolution
ENCODER_COUNTS = 2**14
#: anti-alias filter: order, cutoff as a fraction of the sample rate, oversampling factor
AA_ORDER, AA_CUTOFF_FRACTION, AA_OVERSAMPLE = 6, 0.4, 4
#: broadband vibration of the blade root (higher modes, hub and gearbox), m/s² RMS at the
#: outboard sensor in cruise, and its band, Hz: far above the rigid content, it fills the
#: spectrum where a white noise floor would be measured
VIBRATION_M_S2, VIBRATION_BAND_HZ = 0.35, (20.0, 130.0)


@dataclass(frozen=True)
class AccelError:
    """True sensitivity ratio and bias of one accelerometer: ``reading = k·f + b``."""

    scale_factor: float
    bias_m_s2: float


def draw_accel_errors(n_blades: int, rng: np.random.Generator, *, bad_blade: int
                      ) -> dict[int, dict[str, AccelError]]:
    """Scale factors and biases: ``bad_blade``'s four sensors read 30 % high, the rest ±3 %."""
    out: dict[int, dict[str, AccelError]] = {}
    for k in range(1, n_blades + 1):
        out[k] = {}
        for ch in ACCEL_CHANNELS:
            sf = 1.30 if k == bad_blade else float(rng.uniform(0.97, 1.03))
            out[k][ch] = AccelError(sf, float(rng.uniform(-0.3, 0.3)))
    return out


@dataclass(frozen=True)
class ElasticContent:
    """Per-blade elastic-mode and vibratory content (physics-checklist: 0.5–1 m/s²)."""

    phases: Array  # shape (n_blades, 4 channels, 5 components)

    @classmethod
    def draw(cls, n_blades: int, rng: np.random.Generator) -> ElasticContent:
        return cls(rng.uniform(0, 2 * np.pi, size=(n_blades, 4, 5)))

    def __call__(self, psi_rad: Array, k: int, n_blades: int, ch_index: int, level: Array,
                 radius_frac: float) -> Array:
        """Elastic content of channel ``ch_index`` of blade ``k``, m/s², shape (n,).

        ``level`` scales the content with flight condition (about 0.5 in hover, 1.3 in
        cruise); ``radius_frac`` grows it with the sensor's distance from the hinge.
        """
        ph = self.phases[k - 1, ch_index]
        psi_k = blade_azimuth(psi_rad, k, n_blades)
        flap = ch_index < 2
        mode_per_rev, mode_amp = (2.8, 0.7) if flap else (4.6, 0.6)
        a = mode_amp * radius_frac * level * np.cos(mode_per_rev * psi_k + ph[0])
        for j, (n, amp) in enumerate(((3, 0.30), (4, 0.40), (5, 0.20)), start=1):
            a = a + amp * radius_frac * level * np.cos(n * psi_k + ph[j])
        return a


def anti_aliased_noise(n: int, sigma: float, rng: np.random.Generator,
                       burst: Array | None = None) -> Array:
    """White noise (plus an optional broadband burst) through the anti-alias filter.

    Parameters
    ----------
    n : int
        Output samples.
    sigma : float
        RMS of the noise after filtering.
    burst : ndarray, shape (n * AA_OVERSAMPLE,), optional
        Extra content on the oversampled grid (an impact transient), m/s².

    Returns
    -------
    ndarray, shape (n,)
    """
    m = n * AA_OVERSAMPLE
    sos = signal.butter(AA_ORDER, AA_CUTOFF_FRACTION / AA_OVERSAMPLE * 2.0, output="sos")
    # white noise on the oversampled grid; after the filter its RMS is scaled to sigma
    raw = rng.standard_normal(m)
    keep = np.sqrt(2.0 * AA_CUTOFF_FRACTION / AA_OVERSAMPLE)  # fraction of band passed
    raw *= sigma / keep
    if burst is not None:
        raw = raw + burst
    return signal.sosfiltfilt(sos, raw)[::AA_OVERSAMPLE]


def vibration(n: int, fs_hz: float, rms_m_s2: float, rng: np.random.Generator) -> Array:
    """Broadband vibration in ``VIBRATION_BAND_HZ``, cut at the recorder's anti-alias corner
    (0.4·fs), RMS ``rms_m_s2``, shape (n,); zero where the band lies above the corner."""
    lo, hi = VIBRATION_BAND_HZ[0], min(VIBRATION_BAND_HZ[1], AA_CUTOFF_FRACTION * fs_hz)
    if hi <= 1.2 * lo or rms_m_s2 <= 0:
        return np.zeros(n)
    sos = signal.butter(2, (lo, hi), btype="bandpass", fs=fs_hz, output="sos")
    w = signal.sosfiltfilt(sos, rng.standard_normal(n + 2000))[1000:-1000]
    return rms_m_s2 * w / max(float(np.std(w)), 1e-300)


def quantise_azimuth(psi_rad: Array) -> Array:
    """Encoder reading: ψ wrapped to [0, 2π) and quantised to ``ENCODER_COUNTS`` per rev.

    The reading is the nearest count (the encoder's index is aligned half a count early),
    so the quantisation error is unbiased, ±q/2.
    """
    q = 2 * np.pi / ENCODER_COUNTS
    return np.mod(np.round(np.mod(psi_rad, 2 * np.pi) / q) * q, 2 * np.pi)
