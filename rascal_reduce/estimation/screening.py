"""Stage 0 and stage 2: every sensor channel screened for faults, the lasers calibrated
without their faulted samples, and the rotor track (faults.md; calibration.md, cal. 1;
estimation.md §2).

The tasks are independent and run in worker processes, the longest first: the rotor
track, each laser topic whole (its three distances, then its calibration), each
accelerometer channel. Each worker gets the task's plain data through :func:`_task`.
"""

from __future__ import annotations

from dataclasses import dataclass, field, fields
from functools import partial
from typing import Any

import numpy as np

from rascal_reduce.core.processes import fork_map
from rascal_reduce.core.spill import Appender, Spill, stow, unstow, windows
from rascal_reduce.estimation import faults as faults_mod
from rascal_reduce.estimation.measurements import CHANNELS
from rascal_reduce.estimation.notes import Note
from rascal_reduce.estimation.rotor import (
    RotorTrack,
    azimuth_gap_faults,
    rotor_track,
    unwrap_gap_s,
)
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics import calibration as cal_mod
from rascal_reduce.physics.calibration import Calibration
from rascal_reduce.physics.config import AircraftConfig

LASER_DISTANCES = ("d1", "d2", "d3")
Health = dict[tuple[str, str], faults_mod.ChannelHealth]


@dataclass(frozen=True)
class Screening:
    """Stage 0's findings: the rotor track, each channel's health (keyed by topic and
    channel) and each blade's calibrated laser angles; the encoder's gaps as fault
    records and their warning (:func:`~.rotor.azimuth_gap_faults`)."""

    track: RotorTrack
    health: Health
    lasers: dict[int, cal_mod.LaserAngles]
    track_faults: list[dict[str, Any]] = field(default_factory=list)
    track_notes: list[Note] = field(default_factory=list)

    def fault_records(self) -> list[dict[str, Any]]:
        """The encoder's fault records, then every channel's (summary.json ``faults``)."""
        return self.track_faults + [f.to_dict() for h in self.health.values()
                                    for f in h.faults]


def screen(flight: Flight, cfg: AircraftConfig, cal: Calibration, periods: dict[str, float],
           t0_ns: int, workers: int, spill: Spill | None = None) -> Screening:
    """Stage 0 and the rotor track, in parallel. With a ``spill``, the fault masks and the
    calibrated laser angles (whole-flight arrays) are written to it by the workers and
    come back memory-mapped (core/spill.py)."""
    tasks: list[tuple[str, tuple[str, ...]]] = [
        (t, LASER_DISTANCES) for t in sorted(flight.topics)
        if schemas.blade_of_topic(t) is not None and t.endswith("/laser")]
    # one task per topic: its channels share their times, and the fault detectors'
    # stencils with them (faults.topic_health)
    tasks += [(t, CHANNELS) for t in sorted(flight.topics) if schemas.blade_of_topic(t)
              is not None and not t.endswith("/laser")]
    results = fork_map(partial(_task, flight, cfg, cal, periods, t0_ns, tasks, spill),
                       len(tasks) + 1, workers)
    track: RotorTrack = unstow(next(results))
    health: Health = {}
    lasers: dict[int, cal_mod.LaserAngles] = {}
    for h_i, l_i in results:
        health.update({key: unstow(h) for key, h in h_i.items()})
        lasers.update({k: unstow(la) for k, la in l_i.items()})
    return Screening(track, health, lasers, *azimuth_gap_faults(track, cfg.n_blades))


def _task(flight: Flight, cfg: AircraftConfig, cal: Calibration, periods: dict[str, float],
          t0_ns: int, tasks: list[tuple[str, tuple[str, ...]]], spill: Spill | None,
          i: int) -> Any:
    if i == 0:
        az = flight.topics[schemas.AZIMUTH_TOPIC]
        return stow(spill, rotor_track(az.t_ns, az.fields["psi"], t0_ns,
                                       max_gap_s=unwrap_gap_s(cfg.rotor.nominal_speed_rad_s),
                                       spill=spill))
    topic, channels = tasks[i - 1]
    health, lasers = check_topic(flight, cfg, cal, periods[topic], topic, channels, spill)
    return ({key: stow(spill, h) for key, h in health.items()},
            {k: stow(spill, la) for k, la in lasers.items()})


def check_topic(flight: Flight, cfg: AircraftConfig, cal: Calibration, period_ns: float,
                topic: str, channels: tuple[str, ...], spill: Spill | None = None
                ) -> tuple[Health, dict[int, cal_mod.LaserAngles]]:
    """The fault detectors on ``channels`` of a blade topic (faults.py) and, for a
    laser topic (all three distances), the calibration applied to its whole record
    without the faulted samples (cal. 1), window by window (it is sample by sample), into
    ``spill`` when given."""
    k = schemas.blade_of_topic(topic)
    assert k is not None
    td = flight.topics[topic]
    laser = topic.endswith("/laser")
    kw: dict[str, Any] = ({"lo": cfg.lasers.laser_min_m, "hi": cfg.lasers.laser_max_m}
                          if laser else {"range_abs": cfg.accel_for(k).range_m_s2})
    by_channel = faults_mod.topic_health(k, "laser" if laser else "accel", td.t_ns,
                                         {ch: td.fields[ch] for ch in channels}, period_ns,
                                         spill=spill, **kw)
    health = {(topic, ch): h for ch, h in by_channel.items()}
    if not laser:
        return health, {}
    names = [f.name for f in fields(cal_mod.LaserAngles)]
    parts = {name: Appender(spill) for name in names}
    for a, b, _, _ in windows(td.n_samples, faults_mod.HEALTH_WINDOW):
        # a faulted distance invalidates the sample: the angles need all three
        d = np.column_stack([np.where(health[(topic, f)].exclude[a:b], np.nan,
                                      td.fields[f][a:b]) for f in LASER_DISTANCES])
        la = cal_mod.apply_calibration(cal.blades[k], d, cfg.lasers.laser_min_m,
                                       cfg.lasers.laser_max_m)
        for name in names:
            parts[name].append(getattr(la, name))
    return health, {k: cal_mod.LaserAngles(*(parts[name].done() for name in names))}
