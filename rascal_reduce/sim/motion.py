"""Rigid-blade motion truth of a simulated flight (physics.md section 4).

Blade k's flap, lag and feathering are multi-blade sums (eq. 4.1)::

    beta_k  = beta_0 + Δβ_k + Σ_n (beta_nc cos nψ_k + beta_ns sin nψ_k)
    zeta_k  = zeta_0 + Δζ_k + Σ_n (zeta_nc cos nψ_k + zeta_ns sin nψ_k)
              + A(t) cos(ν ψ + 2π(k-1)/N + φ)                (lag regressive mode, ν ≈ 0.27)
    theta_k = theta_0 + Δθ_k + theta_1c cos ψ_k + theta_1s sin ψ_k + θ_flex,k(t)

with smooth coefficients (:mod:`.signals`), ``ψ = ψ0 + ∫Ω dt`` and exact first and second
derivatives by the product and chain rules (eq. 4.3). Nothing here is linearised.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.physics.accel_model import G_M_S2, BladeMotion
from rascal_reduce.physics.frames import blade_azimuth
from rascal_reduce.sim.scenarios import LAG_MODE_PER_REV, Profile
from rascal_reduce.sim.signals import SmoothSignal, band_limited_noise, harmonic

Array = NDArray[Any]  # float64 arrays; dtype left to numpy

_FLAP = ("beta_1c", "beta_1s", "beta_2c", "beta_2s", "beta_3c", "beta_3s")
_LAG = ("zeta_1c", "zeta_1s", "zeta_2c", "zeta_2s")
#: RMS of each blade's own feathering (pitch-link flexibility), rad
FLEX_THETA_RAD = 4e-4


@dataclass(frozen=True)
class RotorTruth:
    """Rotor azimuth and speed at a set of times, shape (n,)."""

    psi: Array  # unwrapped azimuth of blade 1, rad
    omega: Array  # rad/s
    omega_dot: Array  # rad/s²


@dataclass(frozen=True)
class MotionModel:
    """The smooth truth of one flight: splines of every coefficient, and per-blade offsets.

    Attributes
    ----------
    signals : dict of str to SmoothSignal
        The profile's schedules as quintic splines.
    psi_spline : scipy BSpline
        ``ψ(t) = ψ0 + ∫Ω dt``, unwrapped, rad.
    n_blades : int
    offsets : ndarray, shape (N, 3)
        Per-blade track offsets ``(Δβ, Δζ, Δθ)``, rad.
    flex : list of SmoothSignal
        Per-blade feathering of its own (pitch-link and blade torsional flexibility),
        band-limited below 3 Hz, 4e-4 rad RMS: what the swashplate does not command, so the
        other blades' multi-blade fit cannot rebuild it (eq. 4.1).
    lag_mode_phase : float
        ``φ`` of the lag regressive mode, rad.
    """

    signals: dict[str, SmoothSignal]
    psi_spline: Any
    n_blades: int
    offsets: Array
    lag_mode_phase: float
    flex: tuple[SmoothSignal, ...] = ()

    @classmethod
    def from_profile(cls, profile: Profile, n_blades: int, rng: np.random.Generator,
                     psi0_rad: float | None = None) -> MotionModel:
        """Fit the splines of ``profile`` and draw per-blade track differences."""
        t = profile.t_knots_s
        signals = {k: SmoothSignal.from_knots(t, v) for k, v in profile.coeffs.items()}
        psi0 = rng.uniform(0.0, 2 * np.pi) if psi0_rad is None else psi0_rad
        anti = signals["omega"].spline.antiderivative()
        psi_spline = _Shifted(anti, psi0 - float(anti(0.0)))
        offsets = rng.normal(0.0, 1.0, size=(n_blades, 3)) * np.array([0.002, 0.0008, 0.0015])
        phase = float(rng.uniform(0, 2 * np.pi))
        flex = tuple(SmoothSignal.from_knots(t, band_limited_noise(
            t, rng, sigma=FLEX_THETA_RAD, corner_hz=3.0)) for _ in range(n_blades))
        return cls(signals, psi_spline, n_blades, offsets, phase, flex)

    def rotor(self, t_s: Array) -> RotorTruth:
        """Azimuth (unwrapped), Ω and Ω̇ at ``t_s``."""
        w, wd, _ = self.signals["omega"](t_s)
        return RotorTruth(self.psi_spline(t_s), w, wd)

    def evaluate(self, t_s: Array) -> dict[str, tuple[Array, Array, Array]]:
        """Every schedule's ``(c, ċ, c̈)`` at ``t_s``, to share between blades."""
        return {name: sig(t_s) for name, sig in self.signals.items()}

    def blade(self, t_s: Array, k: int, rotor: RotorTruth | None = None,
              coeffs: dict[str, tuple[Array, Array, Array]] | None = None) -> BladeMotion:
        """Exact state of blade ``k`` (1-based) at ``t_s`` (eqs. 4.1–4.3).

        ``rotor`` and ``coeffs`` (from :meth:`rotor` and :meth:`evaluate` at the same
        ``t_s``) may be passed to avoid re-evaluating the splines for every blade.
        """
        rot = self.rotor(t_s) if rotor is None else rotor
        c = self.evaluate(t_s) if coeffs is None else coeffs
        W, Wd = rot.omega, rot.omega_dot
        psi_k = blade_azimuth(rot.psi, k, self.n_blades)
        d_beta, d_zeta, d_theta = self.offsets[k - 1]

        def series(base: str, names: tuple[str, ...], offset: float):
            v, d1, d2 = (a.copy() for a in c[base])
            v += offset
            for name in names:
                n = int(name.split("_")[1][0])
                kind = "cos" if name.endswith("c") else "sin"
                hv, h1, h2 = harmonic(c[name], n, n * psi_k, W, Wd, kind)
                v += hv
                d1 += h1
                d2 += h2
            return v, d1, d2

        beta, beta_dot, beta_ddot = series("beta_0", _FLAP, d_beta)
        zeta, zeta_dot, zeta_ddot = series("zeta_0", _LAG, d_zeta)
        # lag regressive mode: A(t) cos(nu psi + 2 pi (k-1)/N + phi)          (eq. 4.2)
        phase = LAG_MODE_PER_REV * rot.psi + 2 * np.pi * (k - 1) / self.n_blades
        hv, h1, h2 = harmonic(c["lag_mode"], LAG_MODE_PER_REV,
                              phase + self.lag_mode_phase, W, Wd, "cos")
        zeta, zeta_dot, zeta_ddot = zeta + hv, zeta_dot + h1, zeta_ddot + h2
        theta = (c["theta_0"][0] + d_theta + c["theta_1c"][0] * np.cos(psi_k)
                 + c["theta_1s"][0] * np.sin(psi_k))
        if self.flex:
            theta = theta + self.flex[k - 1].spline(t_s)
        return BladeMotion(beta, beta_dot, beta_ddot, zeta, zeta_dot, zeta_ddot, theta,
                           W, Wd, psi_k)

    def hub_force(self, t_s: Array, rotor: RotorTruth | None = None) -> Array:
        """True hub specific force in S axes, m/s², shape (n, 3) (physics.md eq. 4.4).

        Gravity and load factor on a shaft tilted by ``tilt`` (aft component positive)
        and banked by ``bank``, a longitudinal acceleration term, and N/rev vibration.
        """
        rot = self.rotor(t_s) if rotor is None else rotor
        nz = self.signals["nz"].spline(t_s)
        tilt = self.signals["tilt"].spline(t_s)
        bank = self.signals["bank"].spline(t_s)
        fx_extra = self.signals["fx_extra"].spline(t_s)
        N = self.n_blades
        psi = rot.psi
        g = nz * G_M_S2
        # f_S = n g (sin tilt cos bank, sin bank, cos tilt cos bank) + vibration  (eq. 4.4)
        fx = g * np.sin(tilt) * np.cos(bank) + fx_extra + 0.30 * np.cos(N * psi + 0.3)
        fy = g * np.sin(bank) + 0.25 * np.sin(N * psi + 1.1)
        fz = g * np.cos(tilt) * np.cos(bank) + 0.50 * np.cos(N * psi + 2.0) \
            + 0.10 * np.cos(2 * N * psi)
        return np.stack([fx, fy, fz], axis=-1)


@dataclass(frozen=True)
class _Shifted:
    """``f(t) + c`` for a spline ``f``."""

    f: object
    c: float

    def __call__(self, t_s: Array) -> Array:
        return self.f(t_s) + self.c  # type: ignore[operator]
