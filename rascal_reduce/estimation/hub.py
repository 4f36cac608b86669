"""The hub specific force on the time base (faults.md, hub force; est. 4.3a).

The shaft's specific force enters every accelerometer's known input (physics.md eq. 2.5).
This stage aligns ``/hub/specific_force`` like every sensor (est. 1.1), finds the spans
it bridges by assumption, and measures its white noise, which enters the
pseudo-measurements' intercepts (est. 4.3a). Without the topic, the ICD's stationary
vertical shaft is assumed, with a warning.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from rascal_reduce.core.arrays import rows_finite
from rascal_reduce.core.errors import AssumptionWarning
from rascal_reduce.estimation import noise
from rascal_reduce.estimation.align import MAX_GAP_PERIODS, interp_gapped, topic_window
from rascal_reduce.estimation.faults import every_blade_dropout
from rascal_reduce.estimation.notes import Note
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight, TopicData
from rascal_reduce.physics.accel_model import G_M_S2

Array = NDArray[Any]
FIELDS = ("fx", "fy", "fz")


@dataclass(frozen=True)
class HubForce:
    """The hub specific force of one flight.

    Attributes
    ----------
    topic : TopicData or None
        ``/hub/specific_force``; ``None`` without it (the ICD's default is assumed).
    period_ns : float
        Its nominal sample period (0 without it).
    gaps : list of (int, int)
        Spans of the time base it bridges by assumption (:func:`hub_gaps`).
    var : (float, float, float)
        White-noise variance per axis and per row of the time base, (m/s²)² (est. 4.3a).
    """

    topic: TopicData | None
    period_ns: float
    gaps: list[tuple[int, int]]
    var: tuple[float, float, float]

    def at(self, t: NDArray[np.int64]) -> Array:
        """The force in S axes at times ``t``, shape (n, 3) (:func:`hub_force_at`)."""
        return hub_force_at(self.topic, t, self.period_ns)


def hub_stage(flight: Flight, t_ns: NDArray[np.int64], fs_hz: float,
              periods: dict[str, float], n_blades: int
              ) -> tuple[HubForce, list[dict[str, Any]], list[Note]]:
    """The hub force of a flight on the time base ``t_ns``: the :class:`HubForce`, the
    fault records of its gaps (one per blade: every blade's accelerometers are degraded
    there) and what was assumed."""
    hub = flight.topics.get(schemas.HUB_FORCE_TOPIC)
    notes: list[Note] = []
    if hub is None:
        notes.append(Note(AssumptionWarning,
                          f"{flight.path}: no {schemas.HUB_FORCE_TOPIC} topic: a stationary, "
                          "vertical shaft (hub specific force (0, 0, 9.80665) m/s², ICD section "
                          "2) is assumed throughout"))
        return HubForce(None, 0.0, [], (0.0, 0.0, 0.0)), [], notes
    period = periods[schemas.HUB_FORCE_TOPIC]
    gaps = hub_gaps(hub, int(t_ns[0]), int(t_ns[-1]), period)
    faults = every_blade_dropout("hub_force", gaps, n_blades)
    if gaps:
        lost_s = sum(b - a for a, b in gaps) * 1e-9
        notes.append(Note(AssumptionWarning,
                          f"{schemas.HUB_FORCE_TOPIC}: {len(gaps)} gap(s), {lost_s:.3g} s in all, "
                          "longer than the alignment bridges: the hub specific force is assumed "
                          "to change linearly across each (held beyond the record's ends); every "
                          "blade's accelerometers are degraded there (faults.md)"))
    var, assumed = hub_noise_var(hub, fs_hz, period)
    notes += assumed
    return HubForce(hub, period, gaps, var), faults, notes


def hub_force_at(hub: TopicData | None, t: NDArray[np.int64], period_ns: float) -> Array:
    """The hub specific force in S axes at times ``t``, shape (n, 3) (faults.md, hub force).

    Aligned like every sensor (est. 1.1). Across a gap longer than the alignment bridges,
    it is assumed to change linearly between the samples either side, and held beyond
    the record's ends: those spans are :func:`hub_gaps`, reported as faults. Without the
    topic, or without any valid sample, the ICD's stationary vertical shaft
    ``(0, 0, 9.80665)`` m/s².
    """
    if hub is None:
        return np.tile([0.0, 0.0, G_M_S2], (t.size, 1))
    gap = MAX_GAP_PERIODS * period_ns
    w = topic_window(hub, int(t[0]), int(t[-1]), 2 * gap)
    src = np.column_stack([hub.fields[f][w] for f in FIELDS])
    h = interp_gapped(hub.t_ns[w], src, t, gap)
    bad = ~rows_finite(h)
    if bad.any():  # across a gap: the valid samples either side, of the whole record
        allv = np.column_stack([hub.fields[f] for f in FIELDS])
        ok_all = rows_finite(allv)
        if not ok_all.any():
            h[bad] = (0.0, 0.0, G_M_S2)
            return h
        tv = hub.t_ns[ok_all]
        tq = (t[bad] - tv[0]).astype(float)
        tvs = (tv - tv[0]).astype(float)
        for j in range(3):
            h[bad, j] = np.interp(tq, tvs, allv[ok_all, j])
    return h


def hub_noise_var(hub: TopicData, fs_hz: float, period_ns: float
                  ) -> tuple[tuple[float, float, float], list[Note]]:
    """The hub force's white-noise variance per axis (est. 4.3a, 6.1), from its own record
    at its own times, per row of the time base: a slower topic's is multiplied by the
    ratio of the rates (its information per second is its own rate's). One that cannot be
    measured is assumed zero, with a warning."""
    ratio = max(1.0, fs_hz * period_ns * 1e-9)
    out, notes = [], []
    for f in FIELDS:
        v = noise.noise_sigma(hub.fields[f], hub.t_ns) ** 2
        if not np.isfinite(v):
            notes.append(Note(AssumptionWarning,
                              f"{schemas.HUB_FORCE_TOPIC}: the noise floor of {f} could not be "
                              "measured: it is assumed noiseless in the accelerometers' "
                              "measurement noise"))
            v = 0.0
        out.append(v * ratio)
    return (out[0], out[1], out[2]), notes


def hub_gaps(hub: TopicData, t_lo_ns: int, t_hi_ns: int, period_ns: float
             ) -> list[tuple[int, int]]:
    """Spans of the time base ``[t_lo_ns, t_hi_ns]`` that :func:`hub_force_at` bridges by
    assumption: between valid samples more than the alignment's gap apart, and beyond
    the first and last valid samples by more than half of it."""
    gap = MAX_GAP_PERIODS * period_ns
    ok = rows_finite(np.column_stack([hub.fields[f] for f in FIELDS]))
    tv = hub.t_ns[ok]
    if tv.size == 0:
        return [(t_lo_ns, t_hi_ns)]
    spans = []
    if tv[0] - t_lo_ns > gap / 2:
        spans.append((t_lo_ns, int(tv[0])))
    d = np.diff(tv)
    for i in np.flatnonzero(d > gap):
        spans.append((int(tv[i]), int(tv[i + 1])))
    if t_hi_ns - tv[-1] > gap / 2:
        spans.append((int(tv[-1]), t_hi_ns))
    return [(max(a, t_lo_ns), min(b, t_hi_ns)) for a, b in spans if b > t_lo_ns and a < t_hi_ns]
