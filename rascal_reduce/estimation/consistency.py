"""Cross-system consistency: each blade's lasers against its accelerometers, sensor by
sensor (estimation.md §10).

Pass A predicts every accelerometer's specific force from the laser-derived motion
(est. 3.3). With the sensor's scale factor k and bias b, the residual

    r = y − (k f + b)

is the innovation of that sensor's reading against the laser system: white-ish, zero
mean, with the robust σ of the scale-factor fit, while both systems are healthy. Its
normalised square q = (r/σ)² is a one-degree-of-freedom chi-square variable, and the
mean of q over a window (0.5 s, every 0.1 s) a scaled chi-square with ν_eff degrees
of freedom. The residuals are correlated (both sides went through the same ~10 Hz
prefilter), so ν_eff is not the sample count: it is measured from the flight itself,
from the robust centre c and spread s of the window means (a scaled χ²_ν has mean c and
variance 2c²/ν), and the threshold is ``c · χ²_ν(1 − p)/ν``, but never below
``MIN_RATIO · c``.

**Attribution by redundancy.** A blade's four accelerometers share one laser-derived
motion. A laser fault (a knocked mount, a drifting transducer) therefore shows on
several of them at once; an accelerometer fault (a loosened sensor, a changed gain)
on that sensor alone. So, per window:

- two or more sensors inconsistent: the lasers failed (``sensor "laser"``, channel
  ``"*"``: the comparison cannot say which distance);
- exactly one: that accelerometer failed, unless the window is within a window length
  of a laser-attributed one (the edges of a laser fault reach the sensors unevenly).

A flagged run extends through the untested windows next to it (evidence blanked by a
per-channel fault at the onset, for example): they cannot be called healthy.

Both kinds are reported with kind ``inconsistent`` and excluded from the estimator like
any other fault: the lasers' angles, or the one accelerometer channel.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy import special

from rascal_reduce.estimation.faults import FaultInterval

Array = NDArray[Any]

WINDOW_S = 0.5
HOP_S = 0.1
#: false-alarm probability per window and sensor under the chi-square model
FALSE_ALARM_P = 1e-8
#: a window's mean normalised square must also exceed this many times the typical one:
#: the residuals' tails are heavier than χ² (turbulence, elastic content), and the χ²
#: bound alone gave a false 0.5-s window in 10 minutes of nominal flight (5.6 c)
MIN_RATIO = 10.0
#: the fraction of a window's expected samples that must be valid for it to be tested
MIN_VALID = 0.8


@dataclass(frozen=True)
class WindowedTest:
    """One sensor's windowed chi-square test.

    Attributes
    ----------
    start_ns : ndarray of int64, shape (w,)
        Window starts; each window spans ``[start, start + WINDOW_S)``.
    mean_q : ndarray, shape (w,)
        Mean of (r/σ)² over the window's valid samples; NaN if too few.
    centre, nu_eff, threshold : float
        Typical window mean, effective degrees of freedom, and the alarm level.
    flagged : ndarray of bool, shape (w,)
    """

    start_ns: NDArray[np.int64]
    mean_q: Array
    centre: float
    nu_eff: float
    threshold: float
    flagged: NDArray[np.bool_]


def window_starts(t0_ns: int, t1_ns: int) -> NDArray[np.int64]:
    """Starts of the windows inside ``[t0, t1]``, on a grid of ``HOP_S`` from ``t0``."""
    hop, win = int(HOP_S * 1e9), int(WINDOW_S * 1e9)
    n = max(0, (t1_ns - t0_ns - win) // hop + 1)
    return t0_ns + hop * np.arange(n, dtype=np.int64)


def windowed_test(t_ns: NDArray[np.int64], r: Array, sigma: float,
                  starts: NDArray[np.int64], expected: float) -> WindowedTest:
    """The windowed chi-square test of residuals ``r`` at sorted times ``t_ns``.

    ``expected`` is the number of samples a full window holds.
    """
    q = (r / sigma) ** 2 if sigma > 0 else np.full(r.shape, np.nan)
    ok = np.isfinite(q)
    cs = np.r_[0.0, np.cumsum(np.where(ok, q, 0.0))]
    cn = np.r_[0, np.cumsum(ok)]
    a = np.searchsorted(t_ns, starts, side="left")
    b = np.searchsorted(t_ns, starts + int(WINDOW_S * 1e9), side="left")
    count = cn[b] - cn[a]
    with np.errstate(invalid="ignore", divide="ignore"):
        mean_q = np.where(count >= MIN_VALID * expected, (cs[b] - cs[a]) / count, np.nan)
    good = mean_q[np.isfinite(mean_q)]
    if good.size < 10:
        return WindowedTest(starts, mean_q, float("nan"), float("nan"), float("inf"),
                            np.zeros(starts.size, dtype=bool))
    centre = float(np.median(good))
    spread = 1.4826 * float(np.median(np.abs(good - centre)))
    nu = float(np.clip(2.0 * centre**2 / spread**2, 1.0, 1e4)) if spread > 0 else 1e4
    thr = max(centre * float(special.chdtri(nu, FALSE_ALARM_P)) / nu, MIN_RATIO * centre)
    flagged = np.isfinite(mean_q) & (mean_q > thr)
    return WindowedTest(starts, mean_q, centre, nu, thr, flagged)


def attribute(blade: int, tests: dict[str, WindowedTest], merge_gap_ns: float = 0.0
              ) -> list[FaultInterval]:
    """Fault intervals of one blade from its sensors' tests (module docstring).

    ``tests`` maps each accelerometer channel to its test, all on the same windows.
    """
    if not tests:
        return []
    chans = sorted(tests)
    starts = tests[chans[0]].start_ns
    if starts.size == 0:  # a flight too short for any window clear of its ends
        return []
    flags = np.column_stack([_through_untested(tests[c]) for c in chans])  # (w, channels)
    n_flag = flags.sum(axis=1)
    laser = n_flag >= 2
    # a window within one window length of a laser window belongs to it
    reach = int(round(WINDOW_S / HOP_S))
    near = np.convolve(laser.astype(float), np.ones(2 * reach + 1), "same") > 0
    out = [FaultInterval(blade, "laser", "*", a, b, "inconsistent")
           for a, b in _runs(starts, laser, merge_gap_ns)]
    for j, c in enumerate(chans):
        alone = flags[:, j] & (n_flag == 1) & ~near
        out += [FaultInterval(blade, "accel", c, a, b, "inconsistent")
                for a, b in _runs(starts, alone, merge_gap_ns)]
    return out


def _through_untested(test: WindowedTest) -> NDArray[np.bool_]:
    """The flagged windows, each run extended through the untested windows next to it.

    Windows go untested where the evidence is missing, typically because a fault's
    onset tripped a per-channel detector (a step looks like a spike) and the prefilter
    then blanked its settling length. Next to an inconsistency, such a stretch cannot be
    called healthy: it is excluded with it, up to the first window that tests consistent.
    """
    f = test.flagged
    grow = f | ~np.isfinite(test.mean_q)
    if not f.any():
        return f
    # label the runs of `grow`; keep those that hold a flagged window
    edges = np.diff(np.r_[0, grow.astype(np.int8), 0])
    a, b = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    out = np.zeros_like(f)
    csum = np.r_[0, np.cumsum(f)]
    for i, j in zip(a, b, strict=True):
        if csum[j] > csum[i]:
            out[i:j] = True
    return out


def _runs(starts: NDArray[np.int64], mask: NDArray[np.bool_], merge_gap_ns: float
          ) -> list[tuple[int, int]]:
    """Runs of flagged windows as ``(first start, last start + WINDOW_S)``, ns."""
    idx = np.flatnonzero(mask)
    if idx.size == 0:
        return []
    win = int(WINDOW_S * 1e9)
    s = starts[idx]
    breaks = np.flatnonzero(s[1:] - s[:-1] > win + merge_gap_ns)
    first = np.r_[0, breaks + 1]
    last = np.r_[breaks, idx.size - 1]
    return [(int(s[i]), int(s[j]) + win) for i, j in zip(first, last, strict=True)]


def rows_in(t_ns: NDArray[np.int64], spans: list[tuple[int, int]]) -> list[tuple[int, int]]:
    """The rows ``[i0, i1)`` of sorted times ``t_ns`` in each of ``spans`` (inclusive)."""
    return [(int(np.searchsorted(t_ns, a, side="left")),
             int(np.searchsorted(t_ns, b, side="right"))) for a, b in spans]


def in_intervals(t_ns: NDArray[np.int64], spans: list[tuple[int, int]]) -> NDArray[np.bool_]:
    """Whether each time lies in one of ``spans`` (inclusive)."""
    m = np.zeros(t_ns.size, dtype=bool)
    for i0, i1 in rows_in(t_ns, spans):
        m[i0:i1] = True
    return m
