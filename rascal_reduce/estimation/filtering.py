"""The filter and smoother on a blade's measurement blocks (estimation.md §5), the
process noise fitted by running that filter (§6.2), and what the steady state says of
the estimates' accuracy and of the chunks' margins (§8).

The process-noise fit is the pipeline's third loop (docs/architecture.md): each trial q
runs the steady-state filter over the likelihood window of the best-measured blades.
"""

from __future__ import annotations

from functools import partial
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.processes import fork_map
from rascal_reduce.estimation import kalman, noise
from rascal_reduce.estimation.fits import Window
from rascal_reduce.estimation.inputs import AXES

Array = NDArray[Any]
#: measurement rows of a block: (pseudo α, pseudo α̈, laser α inside the hangar grid,
#: laser α extrapolated within the margin, with its larger R; est. 5.1, cal. 2)
H_BLOCK = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
#: the masks of H_BLOCK's rows: every sensor, the accelerometers alone, the lasers alone,
#: the accelerometers with extrapolated lasers
ROWS_ALL, ROWS_ACCEL, ROWS_LASER, ROWS_EXTRAP = ((True, True, True, False),
                                                 (True, True, False, False),
                                                 (False, False, True, False),
                                                 (True, True, False, True))
#: log10 bounds of the jerk spectral density search, (rad/s³)²/Hz
Q_LOG10_BOUNDS = (0.0, 9.0)
#: blades whose innovations enter the process-noise likelihood (the best-measured ones)
ML_BLADES = 2
#: a run longer than this with no measurement at all is reported NaN, not extrapolated
MAX_BLIND_SAMPLES = 20
#: how far the filter's initial error and the smoother's terminal error must decay
SETTLE_TOLERANCE = 1e-12
#: the margin next to lost sensors is at most this long, s
MAX_MARGIN_S = 30.0
Models = dict[str, tuple[Array, Array]]  # per axis: the jerk model's F and Q


def initial_state(z: Array, dt_s: float) -> Array:
    """x_{−1} from the first valid measurements: α from the laser (else pseudo), α̈ from the
    pseudo-measurement, α̇ from a line through the first 20 ms of α."""
    n = min(z.shape[0], max(int(0.02 / dt_s), 3))
    a = z[:n, 2] if np.isfinite(z[:n, 2]).sum() >= 3 else z[:n, 0]
    ok = np.isfinite(a)
    x0 = np.zeros(3)
    if ok.sum() >= 2:
        tt = np.arange(n)[ok] * dt_s
        slope, icpt = np.polyfit(tt, a[ok], 1)
        x0[:2] = icpt - slope * dt_s, slope
    acc = z[:n, 1]
    if np.isfinite(acc).any():
        x0[2] = float(np.nanmean(acc))
    return x0


def _filter(F: Array, Q: Array, R: Array, z: Array, dt_s: float) -> kalman.FilterResult:
    return kalman.run_filter(F, Q, H_BLOCK, R, z, initial_state(z, dt_s),
                             max_blind=MAX_BLIND_SAMPLES,
                             reinit=lambda zr: initial_state(zr, dt_s))


def estimate(F: Array, Q: Array, R: Array, z: Array, dt_s: float, smooth: bool) -> Array:
    """The states (n, 3) of one block from its first row: the filter, and the smoother if
    asked. Too long without any measurement is a break (``MAX_BLIND_SAMPLES``): not
    estimable, and no bridge; the filter starts again after it."""
    fr = _filter(F, Q, R, z, dt_s)
    return kalman.rts_smooth(F, Q, H_BLOCK, R, fr).x if smooth else fr.x


def estimate_with_sigma(F: Array, Q: Array, R: Array, z: Array, dt_s: float, smooth: bool
                        ) -> tuple[Array, Array]:
    """:func:`estimate`, and the per-sample 1-σ (n, 3) of its states from the white-noise
    model: the smoother's steady-state covariance of each run of measurement availability
    (est. 5.6), or the filter's (est. 5.4) when not smoothing (``kalman.runs_sigma``)."""
    fr = _filter(F, Q, R, z, dt_s)
    n = fr.x.shape[0]
    if not smooth:
        return fr.x, kalman.runs_sigma(kalman.filter_P_runs(fr, Q, R), n)
    sr = kalman.rts_smooth(F, Q, H_BLOCK, R, fr)
    return sr.x, kalman.runs_sigma(sr.P_runs, n)


def fit_process_noise(windows: dict[str, list[Window]], dt_s: float, workers: int = 1
                      ) -> tuple[dict[str, float], dict[str, int]]:
    """log10 q per axis by maximum innovation likelihood over the blades' likelihood
    windows (est. 6.2), and the likelihood evaluations (0: no window, q assumed). The two
    axes are independent: with ``workers`` > 1 they run in parallel (core/processes.py;
    0.29 s in one process on a 10-minute flight, against 0.02–0.03 s for the fork)."""
    res = list(fork_map(partial(_fit_axis, windows, dt_s), len(AXES), workers))
    return ({a: r[0] for a, r in zip(AXES, res, strict=True)},
            {a: r[1] for a, r in zip(AXES, res, strict=True)})


def _fit_axis(windows: dict[str, list[Window]], dt_s: float, i: int) -> tuple[float, int]:
    """:func:`fit_process_noise` of axis ``AXES[i]``."""
    # two blades suffice for one spectral density per axis: those with the most data
    bl = sorted(windows[AXES[i]], key=lambda b: -int(np.isfinite(b[0]).all(axis=1).sum()))
    bl = bl[:ML_BLADES]
    if not bl:
        return 5.0, 0

    def loglik(log10q: float) -> float:
        F, Q = kalman.jerk_model(dt_s, 10.0**log10q)
        total = 0.0
        for zz, R in bl:
            fr = kalman.run_filter(F, Q, H_BLOCK, R, zz, initial_state(zz, dt_s))
            total += kalman.log_likelihood(fr, F, Q, H_BLOCK, R, skip=200)
        return total

    return noise.maximise_likelihood(loglik, *Q_LOG10_BOUNDS, xatol=0.1)


def settling_rows(R: dict[int, dict[str, Array]], models: Models, fs_hz: float) -> int:
    """Rows for the slowest closed-loop mode of any measurement set to decay by
    ``SETTLE_TOLERANCE`` (estimation.md §8): the margin a chunk edge needs where sensors
    are lost. The filter (I − KH)F and the smoother C share their spectral radius."""
    rho = 0.0
    for k in R:
        for axis in AXES:
            F, Q = models[axis]
            for mask in (ROWS_ALL, ROWS_ACCEL, ROWS_LASER, ROWS_EXTRAP):
                sel = np.array(mask)
                if not np.isfinite(R[k][axis][np.ix_(sel, sel)]).all():
                    continue  # rows that never occur (no extrapolation error known)
                ss = kalman.gains(F, Q, H_BLOCK, R[k][axis], mask)
                rho = max(rho, float(np.max(np.abs(np.linalg.eigvals(ss.A)))))
    if not 0.0 < rho < 1.0:
        return int(MAX_MARGIN_S * fs_hz)
    return min(int(np.ceil(np.log(SETTLE_TOLERANCE) / np.log(rho))), int(MAX_MARGIN_S * fs_hz))


def steady_state_sigma(R: dict[str, Array], models: Models) -> dict[str, float]:
    """A blade's steady-state smoothed 1-σ of β, ζ and their rates, with every measurement
    and with the accelerometers alone (lasers lost): the degradation of a blade whose
    lasers fail (estimation.md §4.5)."""
    sig = {}
    for axis, name in (("flap", "beta"), ("lag", "zeta")):
        F, Q = models[axis]
        for suffix, mask in (("", ROWS_ALL), ("_accel_only", ROWS_ACCEL)):
            ss = kalman.gains(F, Q, H_BLOCK, R[axis], mask)
            s = np.sqrt(np.diag(ss.P_smooth))
            sig.update({f"{name}_rad{suffix}": float(s[0]),
                        f"{name}_dot_rad_s{suffix}": float(s[1]),
                        f"{name}_ddot_rad_s2{suffix}": float(s[2])})
    return sig
