"""Before any estimate: the inputs checked, and the chunk plan (estimation.md §8).

:func:`check_configuration` is light (no scipy): the CLI calls it before the flight is
read, and :func:`~rascal_reduce.estimation.reduce.reduce_flight` calls it again for a
library caller. Everything here is pure.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rascal_reduce.core.errors import AssumptionWarning, InputError, SensorFaultWarning
from rascal_reduce.estimation import MODES
from rascal_reduce.estimation.notes import Note
from rascal_reduce.flightlog import schemas
from rascal_reduce.flightlog.reader import Flight
from rascal_reduce.physics.calibration import Calibration, require_blades
from rascal_reduce.physics.config import AircraftConfig


def check_configuration(cfg: AircraftConfig, cal: Calibration, figure_blade: int,
                        mode: str = "offline") -> None:
    """The options against the configuration and the calibration (exit 2 at the CLI).

    Raises
    ------
    CalibrationError
        The calibration lacks one of the configuration's blades.
    InputError
        An unknown mode, or a figure-4 blade the rotor does not have.
    """
    require_blades(cal, cfg.n_blades)
    if mode not in MODES:
        raise InputError(f"--mode must be offline or causal, got {mode!r}")
    if not 1 <= figure_blade <= cfg.n_blades:
        raise InputError(f"--blade {figure_blade} is not a blade of this rotor "
                         f"(1..{cfg.n_blades}, from {cfg.source})")


def blades_in_flight(flight: Flight) -> list[int]:
    """Blade numbers that have an accel or laser topic in the flight."""
    ks = {schemas.blade_of_topic(t) for t in flight.topics}
    return sorted(k for k in ks if k is not None)


def check_flight(flight: Flight, cfg: AircraftConfig) -> tuple[list[str], list[dict[str, Any]],
                                                                list[Note]]:
    """The flight against the configuration: its accelerometer topics, and a fault record
    and a note for each blade topic that is missing (its ``start_ns``/``end_ns`` are 0
    until the time base is known).

    Raises
    ------
    InputError
        ``/rotor/azimuth`` missing; more blades in the flight than in the configuration;
        no accelerometer topic at all.
    """
    N = cfg.n_blades
    if schemas.AZIMUTH_TOPIC not in flight.topics:
        raise InputError(f"{flight.path}: topic {schemas.AZIMUTH_TOPIC} is missing; the "
                         "reduction needs the rotor azimuth")
    present = blades_in_flight(flight)
    if present and max(present) > N:
        raise InputError(f"{flight.path}: the flight has {max(present)} blades but the "
                         f"configuration {cfg.source} has {N}")
    accel_topics = [schemas.accel_topic(k) for k in range(1, N + 1)
                    if schemas.accel_topic(k) in flight.topics]
    if not accel_topics:
        raise InputError(f"{flight.path}: no /blade/k/accel topic; nothing to reduce")
    faults, notes = [], []
    for k in range(1, N + 1):
        for topic, sensor in ((schemas.laser_topic(k), "laser"), (schemas.accel_topic(k), "accel")):
            if topic in flight.topics:
                continue
            msg = f"blade {k}: topic {topic} is missing; its {sensor} measurements are absent"
            if sensor == "laser" and N >= 4:
                msg += ("; its angles are rebuilt from the other blades' multi-blade fit, "
                        "with an assumed track offset of 0 (estimation.md §4.5)")
            notes.append(Note(AssumptionWarning if sensor == "laser" else SensorFaultWarning, msg))
            faults.append({"blade": k, "sensor": sensor, "channel": "*",
                           "start_ns": 0, "end_ns": 0, "kind": "missing_topic"})
    return accel_topics, faults, notes


# --------------------------------------------------------------------------- chunk plan


@dataclass(frozen=True)
class Chunk:
    """Rows of the time base: ``core``, whose estimates this chunk delivers, and ``ext``,
    the rows it computes, margins included (estimation.md §8)."""

    core: slice
    ext: slice

    @property
    def lo(self) -> int:
        """Index of the core's first row within the extended rows."""
        return self.core.start - self.ext.start


def chunks_of(n: int, length: int, margin: int) -> list[Chunk]:
    """Cores of ``length`` rows over ``n`` (no tiny last one), ``margin`` rows each side."""
    starts = list(range(0, n, length))
    if len(starts) > 1 and n - starts[-1] < length // 4:  # no tiny last chunk
        starts.pop()
    out = []
    for i, a in enumerate(starts):
        b = starts[i + 1] if i + 1 < len(starts) else n
        out.append(Chunk(slice(a, b), slice(max(0, a - margin), min(n, b + margin))))
    return out


#: the shortest likelihood window of the process-noise fit, s (est. 6.2)
Q_WINDOW_MIN_S = 10.0
#: a chunk's margin, in prefilter settling times (the samples for its impulse response
#: to decay to 1e-4; est. 8): pass A's (its evidence sets every sample's scale factor),
#: and pass B's
MARGIN_SETTLES = 2
MARGIN_SETTLES_B = 2
#: pass A's chunks, in pass B's chunk lengths
PASS_A_CHUNKS = 3


@dataclass(frozen=True)
class ChunkPlan:
    """How one flight is cut (estimation.md §8).

    Attributes
    ----------
    pass_a : list of Chunk
        Pass A's chunks (the scale-factor evidence), ``PASS_A_CHUNKS`` pass-B lengths each.
    pass_b : list of Chunk
        Pass B's cores with the normal margin (:func:`.rebuild.pass_b_chunks` widens
        them next to lost sensors).
    mid : int
        The pass-B chunk holding the flight's middle row (figure 4, the causal delay).
    noise : Chunk
        The noise window: 10 % of the flight, 6 to 60 s, around its middle, at least the
        likelihood window plus two prefilter settling lengths each side.
    q_window_s : float
        The process-noise likelihood window, s (est. 6.2).
    margin, margin_b : int
        Pass A's and pass B's margins, rows.
    """

    pass_a: list[Chunk]
    pass_b: list[Chunk]
    mid: int
    noise: Chunk
    q_window_s: float
    margin: int
    margin_b: int


def chunk_plan(n: int, fs_hz: float, settle_samples: int, chunk_s: float, margin_s: float,
               q_window_s: float | None) -> ChunkPlan:
    """The :class:`ChunkPlan` of ``n`` rows at ``fs_hz`` for a prefilter that settles in
    ``settle_samples``."""
    margin = max(int(margin_s * fs_hz), MARGIN_SETTLES * settle_samples)
    margin_b = max(int(margin_s * fs_hz), MARGIN_SETTLES_B * settle_samples)
    length = max(int(chunk_s * fs_hz), 4 * margin)
    chunks = chunks_of(n, length, margin)
    mid = next(i for i, c in enumerate(chunks) if c.core.start <= n // 2 < c.core.stop)
    duration_s = n / fs_hz
    # at least 10 s: on shorter windows the likelihood's q scatters (a 20-s flight's 3 s
    # gave twice the flap q of its 10 s, and 0.0032 rad/s of β̇ against 0.0026)
    q_win = q_window_s or float(np.clip(0.1 * duration_s, Q_WINDOW_MIN_S, 30.0))
    # the noise window: 10 % of the flight, 6 to 60 s, so its cost grows with the flight.
    # It needs no margins: the likelihood window sits in its middle, at least two
    # prefilter settling lengths from either end
    edge_s = 2 * settle_samples / fs_hz
    nw = min(n, int(max(q_win + 2 * edge_s, float(np.clip(0.1 * duration_s, 6.0, 60.0)))
                    * fs_hz))
    a0 = (n - nw) // 2
    # pass A holds its chunks at about 100 Hz: longer ones cost no memory, and fewer
    # margins less time
    return ChunkPlan(chunks_of(n, PASS_A_CHUNKS * length, margin), chunks, mid,
                     Chunk(slice(a0, a0 + nw), slice(a0, a0 + nw)), q_win, margin, margin_b)
