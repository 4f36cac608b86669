"""Stage 1: the time base and the output rows (estimation.md §1).

The estimator runs on a uniform grid spanning the azimuth record, at the accelerometers'
rate (est. 1.1); the outputs sit on the recorder's own accelerometer clock where that is
not the grid (est. 1.2).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import windowed_median
from rascal_reduce.core.spill import Appender, Spill, windows
from rascal_reduce.estimation import faults as faults_mod
from rascal_reduce.estimation.align import PERIOD_WINDOW, nominal_period_ns, uniform_time_base
from rascal_reduce.estimation.setup import Chunk
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight

#: an accelerometer clock within this fraction of a period of the grid is the grid: its
#: jitter (1 µs at 1 kHz) moves a 1/rev angle by 1e-6 rad (est. 1.2)
OUT_CLOCK_TOLERANCE = 0.01



@dataclass(frozen=True)
class TimeBase:
    """The estimator's uniform grid and the output rows (estimation.md §1).

    Attributes
    ----------
    t_ns : ndarray of int64
        The grid.
    dt_s, fs_hz : float
        Its step and rate.
    t_out : ndarray of int64 or None
        The output rows where they are not the grid (the accelerometers' own clock,
        est. 1.2).
    periods : dict of topic to float
        Every topic's nominal sample period, ns (a median over its whole record).
    """

    t_ns: NDArray[np.int64]
    dt_s: float
    fs_hz: float
    t_out: NDArray[np.int64] | None
    periods: dict[str, float]

    @property
    def rows(self) -> NDArray[np.int64]:
        """The output rows."""
        return self.t_ns if self.t_out is None else self.t_out

    def output_rows(self, ch: Chunk) -> NDArray[np.int64]:
        """The output times within a chunk's core (est. 1.2): those of ``t_out`` from the
        core's first grid time up to the next core's (the last core: to the end)."""
        if self.t_out is None:
            return self.t_ns[ch.core]
        a = int(self.t_ns[ch.core.start])
        last = ch.core.stop >= self.t_ns.size
        i0 = int(np.searchsorted(self.t_out, a, side="left")) if ch.core.start > 0 else 0
        i1 = self.t_out.size if last else int(np.searchsorted(
            self.t_out, int(self.t_ns[ch.core.stop]), side="left"))
        return self.t_out[i0:i1]


def time_base(flight: Flight, accel_topics: list[str], spill: Spill | None = None
              ) -> TimeBase:
    """The grid over the azimuth record at the accelerometers' rate, and the output rows;
    made window by window, into ``spill`` when given (the same numbers)."""
    az = flight.topics[schemas.AZIMUTH_TOPIC]
    # once: each is a median over the whole record
    periods = {topic: nominal_period_ns(td.t_ns) for topic, td in flight.topics.items()}
    t_ns = uniform_time_base([flight.topics[t].t_ns for t in accel_topics],
                             int(az.t_ns[0]), int(az.t_ns[-1]),
                             [periods[t] for t in accel_topics], spill)
    dt_s = windowed_median(lambda a, b: np.diff(t_ns[max(a - 1, 0):b]), t_ns.size,
                           PERIOD_WINDOW) * 1e-9
    # the output rows: the accelerometers' own clock (est. 1.2)
    t_out = output_time_base(flight, accel_topics, t_ns, dt_s * 1e9, spill)
    return TimeBase(t_ns, dt_s, 1.0 / dt_s, t_out, periods)


def output_time_base(flight: Flight, accel_topics: list[str], t_ns: NDArray[np.int64],
                     period_ns: float, spill: Spill | None = None
                     ) -> NDArray[np.int64] | None:
    """The output rows (est. 1.2): the sample times of the accelerometer topic with the
    most samples, within the estimator's grid ``t_ns``, with the grid's own times filling
    that clock's dropouts; ``None`` where that clock is the grid itself.

    The outputs then sit on the recorder's own accelerometer clock, where its other data
    (and a simulator's truth) sit too: nothing resamples them again. The reader gives
    every topic strictly increasing, so the rows are put together in order, window by
    window (into ``spill`` when given); a clock that is not (a caller's own) is sorted,
    duplicates once, in RAM.
    """
    ref = max(accel_topics, key=lambda tp: (flight.topics[tp].t_ns.size, -accel_topics.index(tp)))
    tr = flight.topics[ref].t_ns
    if not all(bool(np.all(np.diff(tr[max(a - 1, 0):b]) > 0))
               for a, b, _, _ in windows(tr.size, PERIOD_WINDOW)):
        tr = sorted_unique(tr[(tr >= t_ns[0]) & (tr <= t_ns[-1])])
    else:
        tr = tr[int(np.searchsorted(tr, t_ns[0], side="left")):
                int(np.searchsorted(tr, t_ns[-1], side="right"))]
    tol = OUT_CLOCK_TOLERANCE * period_ns
    if tr.size == t_ns.size and all(bool(np.all(np.abs(tr[a:b] - t_ns[a:b]) <= tol))
                                    for a, b, _, _ in windows(tr.size, PERIOD_WINDOW)):
        return None  # the grid is the clock, to its jitter
    if not tr.size:
        return np.array(t_ns)
    gaps = np.concatenate([np.flatnonzero(np.diff(tr[a:min(b + 1, tr.size)])
                                          > faults_mod.DROPOUT_FACTOR * period_ns) + a
                           for a, b, _, _ in windows(tr.size, PERIOD_WINDOW)])
    out = Appender(spill)

    def clock(lo: int, hi: int) -> None:  # the clock's samples lo … hi − 1, by windows
        for a, b, _, _ in windows(hi - lo, PERIOD_WINDOW):
            out.append(np.array(tr[lo + a:lo + b]))

    # the grid beyond the clock's ends by more than half a period (integer keys, exact: a
    # float key would make searchsorted convert the whole grid)
    half = math.floor(period_ns / 2)
    out.append(t_ns[:int(np.searchsorted(t_ns, int(tr[0]) - half, side="left"))])
    prev = 0
    for g in gaps.tolist():  # the clock up to each dropout, then the grid inside it
        clock(prev, g + 1)
        out.append(t_ns[int(np.searchsorted(t_ns, tr[g], side="right")):
                        int(np.searchsorted(t_ns, tr[g + 1], side="left"))])
        prev = g + 1
    clock(prev, tr.size)
    out.append(t_ns[int(np.searchsorted(t_ns, int(tr[-1]) + half + 1, side="left")):])
    return out.done(np.int64)


def sorted_unique(t: NDArray[np.int64]) -> NDArray[np.int64]:
    """``np.unique`` of nearly sorted times, by a sort and a difference (numpy's hashed
    unique of int64 is several times slower)."""
    t = np.sort(t)
    return t[np.r_[True, np.diff(t) > 0]] if t.size else t
