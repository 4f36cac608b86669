"""The flight simulator: truth, sensors, faults, and the files ``simulate`` writes.

:func:`simulate_flight` is pure (arrays in, arrays out). :func:`write_simulation` is the
I/O edge: ``flight.mcap``, ``hangar.csv``, ``aircraft.toml``, ``truth.parquet`` and
``truth.json`` in one atomically renamed folder. See ``docs/simulator.md``.
"""

from __future__ import annotations

import logging
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np
import orjson
import pandas as pd
from numpy.typing import NDArray

from rascal_reduce import __version__
from rascal_reduce.core.errors import InputError
from rascal_reduce.core.files import atomic_output_dir
from rascal_reduce.estimation.faults import FaultInterval as Fault
from rascal_reduce.flightlog import schemas
from rascal_reduce.physics.accel_model import BladeMotion, specific_force_exact
from rascal_reduce.physics.config import (
    METADATA_KEY,
    AircraftConfig,
    config_document,
    to_toml,
)
from rascal_reduce.sim import hangar as hangar_rig
from rascal_reduce.sim import lasers as laser_model
from rascal_reduce.sim.motion import MotionModel
from rascal_reduce.sim.scenarios import PULLUP_HANGAR_THETA_MAX_RAD, make_profile
from rascal_reduce.sim.sensors import (
    AA_OVERSAMPLE,
    ACCEL_CHANNELS,
    ACCEL_NOISE_M_S2,
    HUB_NOISE_M_S2,
    VIBRATION_M_S2,
    AccelError,
    ElasticContent,
    anti_aliased_noise,
    draw_accel_errors,
    quantise_azimuth,
    vibration,
)

Array = NDArray[Any]  # float64 arrays; dtype left to numpy
log = logging.getLogger(__name__)

#: flight start, ns since the Unix epoch: 2026-03-02T10:00:00Z
DEFAULT_T_START_NS = 1_772_445_600_000_000_000
#: laser noise (1 sigma), m
LASER_NOISE_M = 10e-6
#: timestamp jitter (1 sigma), ns
JITTER_NS = 1_000
#: the recorder's sampling scatter: each sample's true time lies within ± this fraction of
#: a period of its nominal time, uniformly (ICD section 3: per-sample dt_ns)
TIMING_SCATTER = 0.06


@dataclass(frozen=True)
class SensorRates:
    """Sample rates of the sensor groups, Hz (RASCAL itself logged everything at 263 Hz)."""

    accel_hz: float = 1000.0
    laser_hz: float = 500.0
    azimuth_hz: float = 1000.0
    hub_hz: float = 200.0

    @classmethod
    def all_at(cls, rate_hz: float) -> SensorRates:
        return cls(rate_hz, rate_hz, rate_hz, rate_hz)


class SampleClock(Protocol):
    """Sample times that a recorder's format fixes (a PCM stream's word instants,
    ``sim/ch10.py``): each topic's times, and each field's instant after its topic's."""

    def times_ns(self, topic: str, t_start_ns: int, duration_s: float
                 ) -> NDArray[np.int64]: ...

    def offsets_ns(self, topic: str) -> dict[str, float]: ...


@dataclass(frozen=True)
class SimulationOptions:
    """What to simulate."""

    duration_s: float = 60.0
    seed: int = 0
    scenario: str = "nominal"
    rates: SensorRates = field(default_factory=SensorRates)
    t_start_ns: int = DEFAULT_T_START_NS
    laser_geometry_seed: int = 0  # the aircraft's own mounting: fixed, not per flight
    #: every topic's sampling scatter, in periods (0 to 0.45): on by default, as on a real
    #: recorder
    timing_scatter: float = TIMING_SCATTER
    #: a recorder's own sample times instead of the rates and the scatter (a PCM frame's
    #: word instants); with ``word_instants`` each field is sampled at its own instant
    #: (its word's), else all fields of a topic at the topic's time. The random draws do
    #: not depend on either, so the two give the same flight sampled two ways.
    clock: SampleClock | None = None
    word_instants: bool = False
    #: the hangar run short of the flight's feathering (PULLUP_HANGAR_THETA_MAX_RAD);
    #: ``None``: as the scenario has it (``pullup`` and ``edge``: short)
    short_hangar: bool | None = None
    #: a laser whose reflection comes and goes once a revolution: blade 1's ``d2`` reads
    #: the out-of-range code over a quarter of each turn of its azimuth (an obstruction)
    laser_toggle: bool = False
    #: an accelerometer that turns reversed in flight: (blade, channel, s from the start),
    #: reading = −k·f + b from then on (a connector re-made backwards between two runs
    #: of one recording); a fault of kind ``reversed`` from there to the end
    reversed_in_flight: tuple[int, str, float] | None = None
    #: the lasers' distance noise in flight (1 σ), m: 10 µm by default; the independent
    #: acceptance generator's lasers read about 4.5 times noisier in angle (a1's β
    #: 0.0118° against 0.0026°): 45 µm gives β 0.0116° (docs/simulator.md). The same
    #: draws at any level
    laser_noise_m: float = LASER_NOISE_M


@dataclass(frozen=True)
class SimulatedFlight:
    """Everything one simulated flight consists of.

    Attributes
    ----------
    series : dict of topic to (t_ns, fields)
        Sensor samples per ICD topic: ``t_ns`` int64 (n,), fields float64 (n,).
    truth : pandas.DataFrame
        ``t_ns, psi, omega, omega_dot`` and per blade ``beta_k, zeta_k, theta_k, beta_dot_k,
        zeta_dot_k, beta_ddot_k, zeta_ddot_k`` at the accelerometer sample times.
    accel_errors : dict
        True scale factor and bias per blade and channel.
    faults : list of Fault
    hangar : pandas.DataFrame
        The hangar calibration run (ICD section 4).
    metadata : dict of str to str
        The ``rascal.flight`` metadata.
    """

    series: dict[str, tuple[NDArray[np.int64], dict[str, Array]]]
    truth: pd.DataFrame
    accel_errors: dict[int, dict[str, AccelError]]
    faults: list[Fault]
    hangar: pd.DataFrame
    metadata: dict[str, str]
    options: SimulationOptions
    events_s: dict[str, float]

    def truth_summary(self) -> dict[str, Any]:
        """``truth.json``: the ICD section-6 summary structure, holding the true values."""
        return {
            "accelerometers": {
                str(k): {ch: {"scale_factor": e.scale_factor, "bias_m_s2": e.bias_m_s2}
                         for ch, e in chans.items()}
                for k, chans in self.accel_errors.items()
            },
            "faults": [f.to_dict() for f in self.faults],
            "simulation": {
                "scenario": self.options.scenario,
                "seed": self.options.seed,
                "duration_s": self.options.duration_s,
                "rates_hz": self.options.rates.__dict__,
                "t_start_ns": self.options.t_start_ns,
                "events_s": self.events_s,
                "software_version": __version__,
            },
        }


def sample_times_ns(t_start_ns: int, duration_s: float, fs_hz: float, offset_ns: int,
                    rng: np.random.Generator, scatter: float = 0.0) -> NDArray[np.int64]:
    """Sample clock: nominal period, a fixed offset, ± ``scatter`` periods of uniform
    sampling scatter and 1 µs of jitter, strictly increasing."""
    n = int(np.floor(duration_s * fs_hz))
    period = 1e9 / fs_hz
    nominal = np.round(np.arange(n) * period).astype(np.int64) + offset_ns
    jitter = np.clip(np.round(rng.normal(0.0, JITTER_NS, n)), -3 * JITTER_NS, 3 * JITTER_NS)
    if scatter > 0:
        jitter += np.round(rng.uniform(-scatter, scatter, n) * period)
    return t_start_ns + nominal + jitter.astype(np.int64)


def _seconds(t_ns: NDArray[np.int64], t_start_ns: int) -> Array:
    return (t_ns - t_start_ns).astype(np.float64) * 1e-9


def simulate_flight(cfg: AircraftConfig, opt: SimulationOptions) -> SimulatedFlight:
    """Simulate one flight with full nonlinear kinematics (physics.md sections 2 and 4).

    About 90 lines, on purpose: the simulation's steps in the order physics.md derives
    them (motion, lasers, accelerometers, hub, encoder, faults, timing), each a call.

    Raises
    ------
    InputError
        For an unknown scenario, or a duration too short for it.
    """
    if opt.scenario == "faults" and opt.duration_s < 30.0:
        raise InputError(f"--duration must be at least 30 s for the 'faults' scenario, "
                         f"got {opt.duration_s}")
    for name, hz in opt.rates.__dict__.items():
        if not 20.0 <= hz <= 20000.0:
            raise InputError(f"rate {name} = {hz} Hz is outside 20..20000 Hz")
    if not 0.0 <= opt.timing_scatter <= 0.45:
        raise InputError(f"timing scatter {opt.timing_scatter} is outside 0..0.45 periods")
    if not (np.isfinite(opt.laser_noise_m) and 0.0 <= opt.laser_noise_m <= 1e-3):
        raise InputError(f"laser noise {opt.laser_noise_m} m is outside 0..1e-3 m")
    if opt.reversed_in_flight is not None:
        kr, cr, tr = opt.reversed_in_flight
        if not (1 <= kr <= cfg.n_blades and cr in ACCEL_CHANNELS
                and 0.0 <= tr < opt.duration_s):
            raise InputError(f"reversed accelerometer {kr}:{cr}:{tr}: expected a blade "
                             f"1..{cfg.n_blades}, a channel {'/'.join(ACCEL_CHANNELS)} and a "
                             f"time within the flight's {opt.duration_s} s")
    rng = np.random.default_rng(opt.seed)
    N = cfg.n_blades
    e = cfg.rotor.hinge_offset_m
    profile = make_profile(opt.scenario, opt.duration_s, rng, cfg.rotor.nominal_speed_rad_s)
    model = MotionModel.from_profile(profile, N, rng)
    bad_blade = int(rng.integers(1, N + 1))
    errors = draw_accel_errors(N, rng, bad_blade=bad_blade)
    elastic = ElasticContent.draw(N, rng)
    geoms = {k: laser_model.rascal_laser_geometry(k, seed=opt.laser_geometry_seed)
             for k in range(1, N + 1)}
    T0, D, R = opt.t_start_ns, opt.duration_s, opt.rates

    # ---- clocks
    sc = opt.timing_scatter
    clock = opt.clock
    if clock is None:
        t_acc = sample_times_ns(T0, D, R.accel_hz, 0, rng, sc)
        t_las = sample_times_ns(T0, D, R.laser_hz, 250_000, rng, sc)
        t_azi = sample_times_ns(T0, D, R.azimuth_hz, 100_000, rng, sc)
        t_hub = sample_times_ns(T0, D, R.hub_hz, 400_000, rng, sc)
        acc_clocks = {k: t_acc for k in range(1, N + 1)}
        las_clocks = {k: t_las for k in range(1, N + 1)}
    else:
        acc_clocks = {k: clock.times_ns(schemas.accel_topic(k), T0, D) for k in range(1, N + 1)}
        las_clocks = {k: clock.times_ns(schemas.laser_topic(k), T0, D) for k in range(1, N + 1)}
        t_acc, t_las = acc_clocks[1], las_clocks[1]
        t_azi = clock.times_ns(schemas.AZIMUTH_TOPIC, T0, D)
        t_hub = clock.times_ns(schemas.HUB_FORCE_TOPIC, T0, D)

    def offsets(topic: str) -> dict[str, float]:
        return clock.offsets_ns(topic) if clock is not None and opt.word_instants else {}

    ts_acc = _seconds(t_acc, T0)

    # ---- truth at the accelerometer clock (blade 1's, with a recorder's clock)
    rot = model.rotor(ts_acc)
    coeffs = model.evaluate(ts_acc)
    hub_true = model.hub_force(ts_acc, rot)
    level = 0.5 + 2.7 * coeffs["mu"][0]  # elastic content grows with speed
    truth: dict[str, Array] = {"t_ns": t_acc, "psi": np.mod(rot.psi, 2 * np.pi),
                               "omega": rot.omega, "omega_dot": rot.omega_dot}
    series: dict[str, tuple[NDArray[np.int64], dict[str, Array]]] = {}
    faults: list[Fault] = []
    fault_plan = _fault_plan(opt, N)
    if fault_plan.reversed_accel is not None:  # wired backwards: reading = −|k|·f + b
        kr, cr = fault_plan.reversed_accel
        e_r = errors[kr][cr]
        errors[kr][cr] = AccelError(-e_r.scale_factor, e_r.bias_m_s2)
    for k in range(1, N + 1):
        m = model.blade(ts_acc, k, rot, coeffs)
        for name in ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot",
                     "zeta_ddot"):
            truth[f"{name}_{k}"] = getattr(m, name)
        t_k = acc_clocks[k]
        offs = offsets(schemas.accel_topic(k))
        shifted = None
        if t_k is not t_acc or offs:
            shifted = _shifted_motion(model, k, t_k, T0, offs)
        series[schemas.accel_topic(k)] = _accelerometers(
            cfg, k, m, e, hub_true, errors[k], elastic, level, rot.psi, rng, fault_plan,
            t_k, faults, shifted)
    # ---- lasers at their own clock
    rot_l = model.rotor(_seconds(t_las, T0))
    coeffs_l = model.evaluate(_seconds(t_las, T0))
    for k in range(1, N + 1):
        t_k = las_clocks[k]
        offs = offsets(schemas.laser_topic(k))
        if t_k is t_las and not offs:
            m = model.blade(_seconds(t_las, T0), k, rot_l, coeffs_l)
            d = laser_model.laser_distances(geoms[k], m.beta, m.zeta, m.theta)
        else:  # each distance at its own instant (its PCM word's)
            d = np.empty((t_k.size, 3))
            for j in range(3):
                tj = _seconds(t_k, T0) + offs.get(f"d{j + 1}", 0.0) * 1e-9
                mj = model.blade(tj, k, model.rotor(tj), model.evaluate(tj))
                d[:, j] = laser_model.laser_distances(geoms[k], mj.beta, mj.zeta,
                                                      mj.theta)[:, j]
        d = d + opt.laser_noise_m * rng.normal(0.0, 1.0, d.shape)
        if opt.laser_toggle and k == 1:  # lost over a quarter of each revolution
            lost = np.mod(model.rotor(_seconds(t_k, T0)).psi, 2 * np.pi) < np.pi / 2
            d[lost, 1] = 0.0  # the transducer's out-of-range code
            faults.append(Fault(k, "laser", "d2", int(t_k[0]), int(t_k[-1]), "invalid"))
        series[schemas.laser_topic(k)] = _laser_faults(
            k, t_k, d, fault_plan, rng, faults, opt)
    # ---- azimuth encoder and INS
    series[schemas.AZIMUTH_TOPIC] = (t_azi, {"psi": quantise_azimuth(
        model.rotor(_seconds(t_azi, T0)).psi)})
    ts_hub = _seconds(t_hub, T0)
    offs = offsets(schemas.HUB_FORCE_TOPIC)
    if offs:
        hub = np.stack([model.hub_force(ts_hub + offs.get(c, 0.0) * 1e-9)[:, i]
                        for i, c in enumerate(("fx", "fy", "fz"))], axis=1)
    else:
        hub = model.hub_force(ts_hub)
    hub = hub + rng.normal(0.0, HUB_NOISE_M_S2, (t_hub.size, 3))
    if fault_plan.hub_gap is not None:  # the INS feed drops out: no samples
        start_s, length_s = fault_plan.hub_gap
        gap = (ts_hub >= start_s) & (ts_hub < start_s + length_s)
        idx = np.flatnonzero(gap)
        a, b = int(t_hub[idx[0] - 1]), int(t_hub[idx[-1] + 1])
        for k in range(1, N + 1):  # every blade's accelerometer model loses its hub term
            faults.append(Fault(k, "accel", "hub_force", a, b, "dropout"))
        t_hub, hub = t_hub[~gap], hub[~gap]
    series[schemas.HUB_FORCE_TOPIC] = (t_hub, {"fx": hub[:, 0], "fy": hub[:, 1],
                                               "fz": hub[:, 2]})
    envelope = laser_model.HANGAR_ENVELOPE
    short = opt.scenario in ("pullup", "edge") if opt.short_hangar is None else opt.short_hangar
    if short:  # a hangar run short of the flight's feathering
        envelope = envelope._replace(theta_rad=(envelope.theta_rad[0],
                                                PULLUP_HANGAR_THETA_MAX_RAD))
    hangar = hangar_rig.hangar_points(geoms, rng=np.random.default_rng([opt.seed, 7]),
                                      envelope=envelope)
    flight_id = f"SIM-{opt.scenario}-{opt.seed}"
    metadata = {
        "flight_id": flight_id,
        "aircraft": "RASCAL UH-60A (simulated)",
        "date": pd.Timestamp(T0, unit="ns", tz="UTC").isoformat(),
        "description": f"rascal-reduce {__version__} simulator, scenario {opt.scenario}, "
                       f"seed {opt.seed}, {D:g} s",
        # the configuration the flight was made with: a run with another is warned
        METADATA_KEY: orjson.dumps(config_document(cfg)).decode(),
    }
    faults.sort(key=lambda f: (f.start_ns, f.blade, f.sensor, f.channel))
    return SimulatedFlight(series, pd.DataFrame(truth), errors, faults, hangar, metadata,
                           opt, dict(profile.events_s))


@dataclass(frozen=True)
class _FaultPlan:
    """When and where the ``faults`` scenario breaks things (times in s from start)."""

    stuck_laser: tuple[int, float, float] | None = None  # blade, start, length
    lost_reflection: tuple[int, str, float, float] | None = None  # blade, channel, ...
    accel_dropout: tuple[int, float, float] | None = None
    saturation: tuple[int, str, float, float] | None = None
    sporadic_laser_rate_hz: float = 0.0  # isolated invalid laser samples, per blade
    #: a knocked laser mount: blade, channel, start, length, shift (m); every sample
    #: stays valid and smooth, only the two systems' comparison can see it
    laser_shift: tuple[int, str, float, float, float] | None = None
    #: a loosened accelerometer: blade, channel, start, length, gain factor
    accel_gain: tuple[int, str, float, float, float] | None = None
    #: an accelerometer wired backwards for the whole flight: blade, channel
    reversed_accel: tuple[int, str] | None = None
    #: one that turns reversed in flight: blade, channel, start (s)
    reversed_from: tuple[int, str, float] | None = None
    #: the INS hub-force feed drops out: start, length
    hub_gap: tuple[float, float] | None = None


def _fault_plan(opt: SimulationOptions, n_blades: int) -> _FaultPlan:
    if opt.scenario != "faults":
        return _FaultPlan(reversed_from=opt.reversed_in_flight)
    D = opt.duration_s

    def blade(k: int) -> int:
        return (k - 1) % n_blades + 1

    return _FaultPlan(
        stuck_laser=(blade(3), 0.40 * D, 10.0),
        lost_reflection=(blade(2), "d2", 0.22 * D, 0.3),
        accel_dropout=(blade(4), 0.62 * D, 2.0),
        saturation=(blade(1), "f2", 0.80 * D, 0.25),
        sporadic_laser_rate_hz=0.05,
        laser_shift=(blade(1), "d1", 0.10 * D, 4.0, 1.0e-3),
        accel_gain=(blade(2), "f2", 0.84 * D, 3.0, 0.8),
        reversed_accel=(blade(3), "f1"),
        hub_gap=(0.28 * D, 2.0),
        reversed_from=opt.reversed_in_flight,
    )


def _shifted_motion(model: MotionModel, k: int, t_ns: NDArray[np.int64], t0_ns: int,
                    offsets_ns: dict[str, float]
                    ) -> Callable[[str], tuple[BladeMotion, Array, Array]]:
    """Per accelerometer channel: the blade's motion, the hub force and ψ at the topic's
    times plus that channel's own offset (its PCM word's instant)."""
    memo: dict[float, tuple[BladeMotion, Array, Array]] = {}

    def at(ch: str) -> tuple[BladeMotion, Array, Array]:
        off = float(offsets_ns.get(ch, 0.0))
        if off not in memo:
            ts = _seconds(t_ns, t0_ns) + off * 1e-9
            rot = model.rotor(ts)
            memo[off] = (model.blade(ts, k, rot, model.evaluate(ts)),
                         model.hub_force(ts, rot), rot.psi)
        return memo[off]

    return at


def _accelerometers(cfg: AircraftConfig, k: int, m: BladeMotion, e: float, hub_true: Array,
                    errs: dict[str, AccelError], elastic: ElasticContent, level: Array,
                    psi: Array, rng: np.random.Generator, plan: _FaultPlan,
                    t_ns: NDArray[np.int64], faults: list[Fault],
                    shifted: Callable[[str], tuple[BladeMotion, Array, Array]] | None = None):
    """One blade's four accelerometer channels, with the planned faults; ``shifted``
    gives a channel's own motion, hub force and ψ where its times are not the truth's."""
    geo = cfg.accel_for(k)
    out: dict[str, Array] = {}
    radii = {"f1": geo.r_f1_m, "f2": geo.r_f2_m, "l1": geo.r_l1_m, "l2": geo.r_l2_m}
    r_ref = max(geo.r_f2_m, geo.r_l2_m) - e
    n = t_ns.size
    fs_hz = 1e9 / float(np.median(np.diff(t_ns)))
    for j, ch in enumerate(ACCEL_CHANNELS):
        r = radii[ch]
        axis = "flap" if ch.startswith("f") else "lag"
        mc, hub_c, psi_c = (m, hub_true, psi) if shifted is None else shifted(ch)
        f = specific_force_exact(mc, r, e, hub_c, axis)
        f = f + elastic(psi_c, k, cfg.n_blades, j, level, (r - e) / r_ref)
        f = f + vibration(n, fs_hz, VIBRATION_M_S2 * (r - e) / r_ref, rng) * level / 1.3
        burst = None
        if plan.saturation is not None and plan.saturation[:2] == (k, ch):
            _, _, start_s, length_s = plan.saturation
            burst = _impact_burst(n, t_ns, start_s, length_s, 900.0)
        err = errs[ch]
        gain = np.ones(n)
        if plan.reversed_accel == (k, ch):  # its true scale factor is negative (truth.json)
            faults.append(Fault(k, "accel", ch, int(t_ns[0]), int(t_ns[-1]), "reversed"))
        if plan.reversed_from is not None and plan.reversed_from[:2] == (k, ch):
            ts = (t_ns - t_ns[0]) * 1e-9
            turned = ts >= plan.reversed_from[2]
            gain[turned] = -1.0  # reading = −k·f + b from there
            idx = np.flatnonzero(turned)
            faults.append(Fault(k, "accel", ch, int(t_ns[idx[0]]), int(t_ns[-1]), "reversed"))
        if plan.accel_gain is not None and plan.accel_gain[:2] == (k, ch):
            _, _, start_s, length_s, factor = plan.accel_gain
            ts = (t_ns - t_ns[0]) * 1e-9
            span = (ts >= start_s) & (ts < start_s + length_s)
            gain[span] *= factor
            idx = np.flatnonzero(span)
            faults.append(Fault(k, "accel", ch, int(t_ns[idx[0]]), int(t_ns[idx[-1]]),
                                "inconsistent"))
        # reading = k_true * specific_force + bias + noise                   (ICD section 2)
        reading = gain * err.scale_factor * f + err.bias_m_s2 + anti_aliased_noise(
            n, ACCEL_NOISE_M_S2, rng, burst)
        rng_m_s2 = geo.range_m_s2
        clipped = np.abs(reading) >= rng_m_s2
        reading = np.clip(reading, -rng_m_s2, rng_m_s2)
        if clipped.any():
            idx = np.flatnonzero(clipped)
            faults.append(Fault(k, "accel", ch, int(t_ns[idx[0]]), int(t_ns[idx[-1]]),
                                "saturated"))
        out[ch] = reading
    keep = np.ones(n, dtype=bool)
    if plan.accel_dropout is not None and plan.accel_dropout[0] == k:
        _, start_s, length_s = plan.accel_dropout
        ts = (t_ns - t_ns[0]) * 1e-9
        gap = (ts >= start_s) & (ts < start_s + length_s)
        keep &= ~gap
        idx = np.flatnonzero(gap)
        for ch in ACCEL_CHANNELS:
            faults.append(Fault(k, "accel", ch, int(t_ns[idx[0]]), int(t_ns[idx[-1]]),
                                "dropout"))
    return t_ns[keep], {ch: v[keep] for ch, v in out.items()}


def _impact_burst(n: int, t_ns: NDArray[np.int64], start_s: float, length_s: float,
                  amp_m_s2: float) -> Array:
    """A decaying 60 Hz impact transient on the oversampled grid that drives a sensor
    into its range."""
    dt_s = float(np.median(np.diff(t_ns))) * 1e-9 / AA_OVERSAMPLE
    ts = np.arange(n * AA_OVERSAMPLE) * dt_s  # s from the first sample
    ts0 = (ts - start_s)
    on = (ts0 >= 0) & (ts0 < length_s)
    b = np.zeros_like(ts)
    b[on] = amp_m_s2 * np.sin(2 * np.pi * 60.0 * ts0[on]) * np.exp(-ts0[on] / (0.6 * length_s))
    return b


def _laser_faults(k: int, t_ns: NDArray[np.int64], d: Array, plan: _FaultPlan,
                  rng: np.random.Generator, faults: list[Fault], opt: SimulationOptions):
    ts = (t_ns - opt.t_start_ns) * 1e-9
    d = d.copy()
    busy = np.zeros(t_ns.size, dtype=bool)  # spans of a larger fault: no sporadic events
    if plan.stuck_laser is not None and plan.stuck_laser[0] == k:
        _, start_s, length_s = plan.stuck_laser
        span = (ts >= start_s) & (ts < start_s + length_s)
        idx = np.flatnonzero(span)
        d[span] = d[idx[0]]
        busy |= span
        for j in range(3):
            faults.append(Fault(k, "laser", f"d{j + 1}", int(t_ns[idx[0]]), int(t_ns[idx[-1]]),
                                "stuck"))
    if plan.lost_reflection is not None and plan.lost_reflection[0] == k:
        _, ch, start_s, length_s = plan.lost_reflection
        span = (ts >= start_s) & (ts < start_s + length_s)
        idx = np.flatnonzero(span)
        d[span, int(ch[1]) - 1] = 0.0  # the transducer's out-of-range code
        busy |= span
        faults.append(Fault(k, "laser", ch, int(t_ns[idx[0]]), int(t_ns[idx[-1]]), "invalid"))
    if plan.laser_shift is not None and plan.laser_shift[0] == k:
        _, ch, start_s, length_s, shift_m = plan.laser_shift
        span = (ts >= start_s) & (ts < start_s + length_s)
        idx = np.flatnonzero(span)
        d[span, int(ch[1]) - 1] += shift_m
        busy |= span
        # the comparison cannot tell which distance moved: the lasers as a system
        faults.append(Fault(k, "laser", "*", int(t_ns[idx[0]]), int(t_ns[idx[-1]]),
                            "inconsistent"))
    if plan.sporadic_laser_rate_hz > 0:
        n_events = rng.poisson(plan.sporadic_laser_rate_hz * opt.duration_s)
        for i in rng.integers(0, t_ns.size, n_events):
            if busy[max(i - 1, 0):i + 2].any():
                continue
            j = int(rng.integers(0, 3))
            d[i, j] = np.nan  # flagged invalid by the sensor: null in JSON
            faults.append(Fault(k, "laser", f"d{j + 1}", int(t_ns[i]), int(t_ns[i]), "invalid"))
    return t_ns, {f"d{j + 1}": d[:, j] for j in range(3)}


def write_simulation(out_dir: str | Path, sim: SimulatedFlight, cfg: AircraftConfig, *,
                     encoding: str = "json", overwrite: bool = False,
                     segment_s: float = 10.0,
                     extra: Callable[[Path], dict[str, Any]] | None = None) -> Path:
    """Write the five simulator files into ``out_dir`` atomically.

    ``extra`` writes more files into the folder being made (a recorder's, ``sim/ch10.py``)
    and returns what ``truth.json`` says of them (keys added to it).

    Returns
    -------
    Path
        The output folder.
    """
    from rascal_reduce.flightlog.writer import FlightWriter

    with atomic_output_dir(out_dir, overwrite=overwrite) as tmp:
        with FlightWriter(tmp / "flight.mcap", encoding=encoding,
                          metadata=sim.metadata) as w:
            w.write_series(sim.series, segment_ns=int(segment_s * 1e9))
        hangar_rig.write_hangar_csv(sim.hangar, tmp / "hangar.csv")
        (tmp / "aircraft.toml").write_text(to_toml(cfg))
        sim.truth.to_parquet(tmp / "truth.parquet", index=False)
        doc = sim.truth_summary()
        if extra is not None:
            doc.update(extra(tmp))
        (tmp / "truth.json").write_bytes(orjson.dumps(doc, option=orjson.OPT_INDENT_2))
    log.info("simulated %s flight written to %s", sim.options.scenario, out_dir)
    return Path(out_dir)
