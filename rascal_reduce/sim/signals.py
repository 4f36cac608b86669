"""Smooth signals with exact derivatives, for the simulator's truth (physics.md section 4).

Every slow quantity of the simulated flight (controls, harmonic coefficients, rotor speed,
turbulence, mode envelopes) is a quintic interpolating spline through values on a uniform
knot grid. Its first and second derivatives are then the spline's own derivatives, exact
and continuous, so the truth's β̇ and β̈ are the true derivatives of the truth's β.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import interpolate, signal

Array = NDArray[Any]  # float64 arrays; dtype left to numpy


@dataclass(frozen=True)
class SmoothSignal:
    """A C⁴ quintic spline ``c(t)`` with its derivatives, ``t`` in s from the flight start."""

    spline: interpolate.BSpline
    d1: interpolate.BSpline
    d2: interpolate.BSpline

    @classmethod
    def from_knots(cls, t_s: Array, values: Array) -> SmoothSignal:
        """Interpolate ``values`` at the knot times ``t_s`` with a quintic spline."""
        sp = interpolate.make_interp_spline(t_s, values, k=5)
        return cls(sp, sp.derivative(1), sp.derivative(2))

    def __call__(self, t_s: Array) -> tuple[Array, Array, Array]:
        """``(c, ċ, c̈)`` at times ``t_s``."""
        return self.spline(t_s), self.d1(t_s), self.d2(t_s)


def smoothstep(t_s: Array, start_s: float, length_s: float) -> Array:
    """A C² ramp from 0 (before ``start_s``) to 1 (after ``start_s + length_s``)."""
    x = np.clip((t_s - start_s) / length_s, 0.0, 1.0)
    return x * x * x * (10.0 + x * (-15.0 + 6.0 * x))


def pulse(t_s: Array, start_s: float, rise_s: float, hold_s: float) -> Array:
    """A smooth pulse: smoothstep up over ``rise_s``, hold, smoothstep down over ``rise_s``."""
    return smoothstep(t_s, start_s, rise_s) - smoothstep(t_s, start_s + rise_s + hold_s, rise_s)


def band_limited_noise(
    t_s: Array, rng: np.random.Generator, *, sigma: float, corner_hz: float
) -> Array:
    """Zero-mean random signal on the knot grid, low-passed at ``corner_hz``, RMS ``sigma``.

    The knot grid must be uniform. A 2nd-order zero-phase Butterworth shapes white noise;
    the result is scaled to the requested RMS over the flight.
    """
    fs_hz = 1.0 / (t_s[1] - t_s[0])
    sos = signal.butter(2, corner_hz, fs=fs_hz, output="sos")
    w = signal.sosfiltfilt(sos, rng.standard_normal(t_s.size + 400))[200:-200]
    return sigma * w / max(float(np.std(w)), 1e-300)


def harmonic(
    c: tuple[Array, Array, Array], n: float, phase: Array, omega: Array, omega_dot: Array,
    kind: str,
) -> tuple[Array, Array, Array]:
    """Value and exact time derivatives of ``c(t)·cos(φ)`` or ``c(t)·sin(φ)``.

    ``φ = n·ψ_k + const``, so ``φ̇ = nΩ`` and ``φ̈ = nΩ̇`` (physics.md eq. 4.3).

    Parameters
    ----------
    c : (c, ċ, c̈), arrays of shape (n,)
    n : float
        Harmonic number (per rev); may be fractional for a rotating-frame mode.
    phase : ndarray, shape (n,)
        ``φ`` in rad.
    omega, omega_dot : ndarray, shape (n,)
        Ω and Ω̇.
    kind : {"cos", "sin"}
    """
    c0, c1, c2 = c
    cs, sn = np.cos(phase), np.sin(phase)
    w, wd = n * omega, n * omega_dot
    if kind == "cos":
        val = c0 * cs
        d1 = c1 * cs - c0 * w * sn
        d2 = c2 * cs - 2.0 * c1 * w * sn - c0 * wd * sn - c0 * w * w * cs
    else:
        val = c0 * sn
        d1 = c1 * sn + c0 * w * cs
        d2 = c2 * sn + 2.0 * c1 * w * cs + c0 * wd * cs - c0 * w * w * sn
    return val, d1, d2
