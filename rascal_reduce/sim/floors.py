"""Floors: what the best linear estimator could reach on a flight with truth.

The acceptance figures of β̈ and ζ̈ (``score.py``) are read against two floors, both
computed from the truth and the flight's own sensors, never from the reduction
(``docs/accuracy.md``, "Floors"):

* **the truth's own consistency.** A truth's accelerations should be the derivatives of
  its rates. Where ``beta_ddot`` or ``zeta_ddot`` holds content its ``beta_dot`` or
  ``zeta_dot`` lacks, no estimate of the motion can follow it: the score of the
  derivative of the truth's own rate (:func:`consistent_truth`) is a floor for every
  estimator.
* **the Wiener floor.** Per frequency, the error variance of the best linear estimate of
  the acceleration ``x`` from every sensor, with the signal's spectrum ``S`` (the
  consistent truth's) and the sensors' noise spectra known exactly::

      1 / E(f) = 1 / S(f) + Hₐᴴ Nₐ(f)⁻¹ Hₐ + H_L² / N_L(f)

  with ``Nₐ`` the cross-spectral matrix of the pair's residuals against the exact readings
  of the truth (``accel_model.specific_force_exact``: sensor noise, elastic modes, hub
  vibration, the hub force's noise), ``N_L`` the spectrum of the laser angle's error
  against the truth (the calibration's errors included), and the gains of the rigid
  blade (physics.md eq. 2.14, first order): a flap reading at ``ρ = r − e`` is
  ``eΩ²β + ρ(β̈ + Ω²β)``, a lag reading ``eΩ²ζ + ρζ̈``; with ``β = −β̈/ω²`` at the
  frequency ω, ``H_i = ρ_i − Ω²(e + ρ_i)/ω²`` (flap) and ``ρ_i − eΩ²/ω²`` (lag), and
  ``H_L = −1/ω²``. The floor is ``∫ E df`` plus the inconsistency's variance, in % of the
  raw truth's RMS.

  ``accel_band_hz`` limits the accelerometers to a band, as a rigid-blade prefilter does
  (the lasers still count everywhere): the floor of any estimator that respects the band.
  Without it the accelerometers count at every frequency with their full cross-spectra,
  which separates an elastic mode from the rigid motion by its different ratio between
  the two stations: the floor of an estimator that models the modes.

Approximations: stationary spectra over the longest scored stretch (Welch, 4-s
segments); each axis alone (the lag pair's view of the flap through θ, about sin²θ of
the information, is left out); Ω its mean. Pure: frames and arrays in, a
:class:`Floors` out.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from numpy.typing import NDArray
from scipy import signal

from rascal_reduce.estimation.align import derivative
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.accel_model import BladeMotion, specific_force_exact
from rascal_reduce.physics.calibration import Calibration, apply_calibration
from rascal_reduce.physics.config import AircraftConfig
from rascal_reduce.physics.sensors import FLAP_CHANNELS, LAG_CHANNELS

Array = NDArray[Any]

#: the accelerations and the rate each is the derivative of
RATE_OF = {"beta_ddot": "beta_dot", "zeta_ddot": "zeta_dot"}
#: Welch segment length, s
SEGMENT_S = 4.0


def consistent_truth(truth: pd.DataFrame) -> pd.DataFrame:
    """The truth with each blade's ``beta_ddot`` and ``zeta_ddot`` replaced by the
    derivative of its own ``beta_dot`` and ``zeta_dot``: the five-point central difference
    (est. 3.2) on a uniform truth (within 1 ns a sample), second-order differences at the
    true times otherwise."""
    t_ns = truth["t_ns"].to_numpy()
    t_s = (t_ns - t_ns[0]) * 1e-9
    dt = np.diff(t_ns)
    uniform = dt.size > 0 and int(dt.max() - dt.min()) <= 1
    out = truth.copy()
    for col in truth.columns:
        for acc, rate in RATE_OF.items():
            if col.startswith(acc + "_"):
                v = truth[f"{rate}_{col[len(acc) + 1:]}"].to_numpy(float)
                out[col] = derivative(v, float(np.mean(dt)) * 1e-9) if uniform else \
                    np.gradient(v, t_s)
    return out


@dataclass(frozen=True)
class WienerSpectra:
    """Per frequency, the error spectral density of the best linear estimate of an
    acceleration (its units²/Hz, one-sided): ``band`` with the accelerometers limited to
    the band, ``every`` with them at every frequency; ``f_hz`` and the signal's ``S``."""

    f_hz: Array
    S: Array
    band: Array
    every: Array


@dataclass(frozen=True)
class Floors:
    """Per blade and acceleration (``beta_ddot``, ``zeta_ddot``), in % of the truth's RMS
    over the longest scored stretch.

    Attributes
    ----------
    inconsistency : dict of blade to dict of state to float
        The truth's acceleration against the derivative of its own rate.
    rigid_band : dict of blade to dict of state to float
        Wiener floor with the accelerometers limited to ``accel_band_hz``, the
        inconsistency added.
    all_bands : dict of blade to dict of state to float
        Wiener floor with the accelerometers at every frequency, the inconsistency added.
    spectra : dict of blade to dict of state to WienerSpectra
        The floors per frequency, over the same stretch (where an estimate loses).
    """

    inconsistency: dict[int, dict[str, float]]
    rigid_band: dict[int, dict[str, float]]
    all_bands: dict[int, dict[str, float]]
    spectra: dict[int, dict[str, WienerSpectra]]


def wiener_error(f_hz: Array, S: Array, H: Array, N: Array, H_laser: Array,
                 N_laser: Array, accel_band_hz: float) -> WienerSpectra:
    """The error spectrum of the best linear (Wiener) estimate of a signal ``x`` of
    spectrum ``S`` from sensors ``yᵢ = Hᵢ(f) x + nᵢ`` with noise cross-spectra ``N`` (f, m,
    m) and a laser ``y_L = H_L x + n_L`` of spectrum ``N_laser`` (∞ where it has none)::

        1 / E(f) = 1 / S(f) + Hᴴ N(f)⁻¹ H + |H_L|² / N_L(f)

    (the information of independent Gaussian observations adds, per frequency, for a
    stationary signal; ``E = 0`` where ``S = 0``). Pure."""
    Ha = np.einsum("fi,fi->f", np.conj(H), np.linalg.solve(
        N, H[..., None].astype(complex))[..., 0]).real
    laser_info = np.where(np.isfinite(N_laser), np.abs(H_laser) ** 2
                          / np.where(np.isfinite(N_laser), N_laser, 1.0), 0.0)
    with np.errstate(divide="ignore"):
        prior = np.where(S > 0, 1.0 / np.where(S > 0, S, 1.0), np.inf)
    in_band = f_hz <= accel_band_hz
    band = np.where(np.isinf(prior), 0.0, 1.0 / (prior + laser_info + np.where(in_band, Ha, 0.0)))
    every = np.where(np.isinf(prior), 0.0, 1.0 / (prior + laser_info + Ha))
    return WienerSpectra(f_hz, S, band, every)


def acceleration_floor(x: Array, raw: Array, residuals: Array, H: Array, H_laser: Array,
                       N_laser: Array, fs_hz: float, nperseg: int, accel_band_hz: float
                       ) -> tuple[float, float, float, WienerSpectra]:
    """One acceleration's floors from samples (module doc): the truth's own inconsistency,
    the rigid-band and the all-bands Wiener floors, in % of the raw truth's RMS, and the
    spectra. Pure.

    Parameters
    ----------
    x, raw : ndarray, shape (n,)
        The consistent and the raw truth of the acceleration.
    residuals : ndarray, shape (m, n)
        Each sensor's reading less its exact reading of the truth: its noise.
    H : ndarray, shape (nf, m)
        Each sensor's gain from the acceleration, per frequency of
        ``np.fft.rfftfreq(nperseg, 1/fs)``.
    H_laser, N_laser : ndarray, shape (nf,)
        The laser's gain and its error spectrum (∞ where it has none).
    """
    f, S = signal.welch(x, fs_hz, nperseg=nperseg)
    m = residuals.shape[0]
    N = np.empty((f.size, m, m), complex)
    for i in range(m):  # Hermitian: the upper triangle, and its conjugate below
        for j in range(i, m):
            _, N[:, i, j] = signal.csd(residuals[i], residuals[j], fs_hz, nperseg=nperseg)
            N[:, j, i] = np.conj(N[:, i, j])
    spec = wiener_error(f, S, H, N, H_laser, N_laser, accel_band_hz)
    df = f[1] - f[0]
    v_inc = float(np.mean((raw - x) ** 2))
    rms = float(np.sqrt(np.mean(raw**2)))
    return (100 * np.sqrt(v_inc) / rms, 100 * np.sqrt(spec.band.sum() * df + v_inc) / rms,
            100 * np.sqrt(spec.every.sum() * df + v_inc) / rms, spec)


def _longest_run(mask: NDArray[np.bool_]) -> slice:
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return slice(0, 0)
    runs = np.split(idx, np.flatnonzero(np.diff(idx) > 1) + 1)
    run = max(runs, key=len)
    return slice(int(run[0]), int(run[-1]) + 1)


def _scored(t_ns: NDArray[np.int64], faults: list[dict[str, Any]], blade: int,
            edge_s: float, pad_s: float) -> NDArray[np.bool_]:
    keep = (t_ns >= t_ns[0] + edge_s * 1e9) & (t_ns <= t_ns[-1] - edge_s * 1e9)
    for f in faults:
        if int(f["blade"]) == blade:
            keep &= ~((t_ns >= int(f["start_ns"]) - pad_s * 1e9)
                      & (t_ns <= int(f["end_ns"]) + pad_s * 1e9))
    return keep


def _laser_error_psd(flight: Flight, cfg: AircraftConfig, cal: Calibration,
                     truth: pd.DataFrame, k: int, t_lo: int, t_hi: int,
                     f_hz: Array) -> dict[str, Array]:
    """One-sided PSD of blade k's laser β and ζ errors against the truth, on ``f_hz``
    (infinite beyond the laser's Nyquist rate)."""
    td = flight.topics.get(schemas.laser_topic(k))
    out = {a: np.full(f_hz.size, np.inf) for a in ("beta", "zeta")}
    if td is None:
        return out
    w = (td.t_ns >= t_lo) & (td.t_ns <= t_hi)
    t = td.t_ns[w]
    if t.size < 64:
        return out
    d = np.column_stack([td.fields[c][w] for c in ("d1", "d2", "d3")])
    la = apply_calibration(cal.blades[k], d, cfg.lasers.laser_min_m, cfg.lasers.laser_max_m)
    tt = truth["t_ns"].to_numpy()
    fs = 1e9 / float(np.mean(np.diff(t)))
    grid = t[0] + np.arange(int((t[-1] - t[0]) * 1e-9 * fs)) * (1e9 / fs)
    for a in out:
        e = getattr(la, a) - np.interp((t - tt[0]).astype(float), (tt - tt[0]).astype(float),
                                       truth[f"{a}_{k}"].to_numpy(float))
        ok = np.isfinite(e)
        e_u = np.interp(grid - t[0], (t[ok] - t[0]).astype(float), e[ok])
        f, P = signal.welch(e_u - e_u.mean(), fs, nperseg=min(e_u.size, int(SEGMENT_S * fs)))
        Pi = np.interp(f_hz, f, P)
        out[a] = np.where(f_hz < fs / 2, Pi, np.inf)
    return out


def floors(flight: Flight, cfg: AircraftConfig, cal: Calibration, truth: pd.DataFrame,
           truth_summary: dict[str, Any], accel_band_hz: float, edge_s: float = 2.0,
           fault_pad_s: float = 1.0) -> Floors:
    """The module's floors for every blade of a flight with truth.

    Parameters
    ----------
    flight, cfg, cal
        The flight as read, its aircraft configuration and the laser calibration fitted to
        its hangar data.
    truth, truth_summary
        ``truth.parquet`` and ``truth.json`` (the true scale factors and biases correct
        the readings; the faults' windows are left out, as in ``score.py``).
    accel_band_hz : float
        The band of the rigid-band floor (the offline prefilter's, 2.5/rev).
    """
    t = truth["t_ns"].to_numpy()
    t_s = (t - t[0]) * 1e-9
    fs = 1e9 / float(np.median(np.diff(t)))
    cons = consistent_truth(truth)
    omega = truth["omega"].to_numpy(float)
    W = float(np.mean(omega))
    omega_dot = np.gradient(omega, t_s)
    psi = np.unwrap(truth["psi"].to_numpy(float))
    hub = flight.topics.get(schemas.HUB_FORCE_TOPIC)
    if hub is not None:
        h = np.column_stack([np.interp((t - t[0]).astype(float), (hub.t_ns - t[0]).astype(float),
                                       hub.fields[c]) for c in ("fx", "fy", "fz")])
    else:
        h = np.broadcast_to(np.array([0.0, 0.0, 9.80665]), (t.size, 3))
    e = cfg.rotor.hinge_offset_m
    faults = list(truth_summary.get("faults", []))
    inc: dict[int, dict[str, float]] = {}
    rigid: dict[int, dict[str, float]] = {}
    every: dict[int, dict[str, float]] = {}
    spectra: dict[int, dict[str, WienerSpectra]] = {}
    for k in range(1, cfg.n_blades + 1):
        run = _longest_run(_scored(t, faults, k, edge_s, fault_pad_s))
        col = {s: cons[f"{s}_{k}"].to_numpy(float)[run] for s in
               ("beta", "beta_dot", "beta_ddot", "zeta", "zeta_dot", "zeta_ddot", "theta")}
        m = BladeMotion(**col, omega=omega[run], omega_dot=omega_dot[run],
                        psi_k=psi[run] + 2 * np.pi * (k - 1) / cfg.n_blades)
        acc = flight.topics[schemas.accel_topic(k)]
        geo = cfg.accel_for(k)
        nper = min(run.stop - run.start, int(SEGMENT_S * fs))
        f = np.fft.rfftfreq(nper, 1.0 / fs)
        w = 2 * np.pi * np.maximum(f, f[1] if f.size > 1 else 1.0)
        laser_psd = _laser_error_psd(flight, cfg, cal, truth, k, int(t[run][0]),
                                     int(t[run][-1]), f)
        inc[k], rigid[k], every[k], spectra[k] = {}, {}, {}, {}
        for axis, chans, name in (("flap", FLAP_CHANNELS, "beta"), ("lag", LAG_CHANNELS, "zeta")):
            res, rho = [], []
            for c in chans:
                r = getattr(geo, f"r_{c}_m")
                rho.append(r - e)
                tk = truth_summary["accelerometers"][str(k)][c]
                y = np.interp((t[run] - t[0]).astype(float), (acc.t_ns - t[0]).astype(float),
                              acc.fields[c])
                y = (y - tk["bias_m_s2"]) / tk["scale_factor"]
                res.append(y - specific_force_exact(m, r, e, h[run], axis))
            rh = np.asarray(rho)
            if axis == "flap":
                H = rh[None, :] - W * W * (e + rh[None, :]) / w[:, None] ** 2
            else:
                H = rh[None, :] - e * W * W / w[:, None] ** 2
            st = f"{name}_ddot"
            inc[k][st], rigid[k][st], every[k][st], spectra[k][st] = acceleration_floor(
                cons[f"{name}_ddot_{k}"].to_numpy(float)[run],
                truth[f"{name}_ddot_{k}"].to_numpy(float)[run], np.asarray(res), H,
                1.0 / w**2, laser_psd[name], fs, nper, accel_band_hz)
    return Floors(inc, rigid, every, spectra)
