"""Per-channel fault detectors (rascal_reduce/estimation/faults.py), one focused test per kind.

Each test builds a hand-made channel: a smooth blade-like signal (1/rev and 2/rev at
27 rad/s) plus white noise. It checks that the injected fault is found, and that the
same signal without it gives no alarm.
"""

from __future__ import annotations

import numpy as np
import pytest

from rascal_reduce.estimation import faults

FS = 500.0
PERIOD_NS = 1e9 / FS


def _channel(seed: int, seconds: float = 20.0, sigma: float = 1e-5):
    rng = np.random.default_rng(seed)
    n = int(seconds * FS)
    t_ns = (np.arange(n) * PERIOD_NS).astype(np.int64) + 1_700_000_000_000_000_000
    ts = np.arange(n) / FS
    x = 0.12 + 0.006 * np.cos(27 * ts + 0.3) + 0.001 * np.sin(54 * ts) \
        + rng.normal(0, sigma, n)
    return t_ns, x, sigma


def _kinds(h):
    return [(f.kind, f.start_ns, f.end_ns) for f in h.faults]


def _health(t, x, **kw):
    return faults.channel_health(2, "laser", "d1", t, x, PERIOD_NS, **kw)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_clean_channel_gives_no_alarm(seed):
    t, x, sigma = _channel(seed, seconds=60.0)
    h = _health(t, x, lo=0.03, hi=0.25)
    assert h.faults == []
    assert not h.exclude.any()
    assert h.sigma == pytest.approx(sigma, rel=0.1)  # the channel's own noise estimate


def test_noise_sigma_from_third_differences():
    t, x, sigma = _channel(4, sigma=3e-5)
    assert faults.noise_sigma(x) == pytest.approx(3e-5, rel=0.05)


def test_invalid_nan_and_out_of_window():
    t, x, _ = _channel(5)
    x[1000:1150] = 0.0  # lost reflection: below laser_min_m
    x[4000] = np.nan  # the sensor flagged one sample
    h = _health(t, x, lo=0.03, hi=0.25)
    assert [k for k, *_ in _kinds(h)] == ["invalid", "invalid"]
    f = h.faults[0]
    assert (f.start_ns, f.end_ns) == (t[1000], t[1149])
    assert h.exclude[1000:1150].all() and h.exclude[4000] and h.exclude.sum() == 151


def test_saturated_burst():
    t, x, _ = _channel(6)
    x = x * 1000.0  # an accelerometer-like scale, m/s²
    x[3000:3100] = np.where(np.arange(100) % 2, 500.0, -500.0)  # clipped at ±range
    h = faults.channel_health(1, "accel", "f2", t, x, PERIOD_NS, range_abs=500.0)
    kinds = {k for k, *_ in _kinds(h)}
    assert kinds == {"saturated"}
    assert h.exclude[3000:3100].all()


def test_stuck_held_or_below_the_floor_is_stuck():
    """A held reading, and one that toggles by less than the channel's floor (an ADC's
    last bit), are stuck; each interval covers its stretch."""
    t, x, sigma = _channel(7)
    x[2000:7000] = x[2000]  # held reading
    x[8000:9000] = 0.121 + 0.1 * sigma * (np.arange(1000) % 2)  # toggles by 0.1 σ
    h = _health(t, x, lo=0.03, hi=0.25)
    got = [f for f in h.faults if f.kind == "stuck"]
    assert len(got) == 2
    for f, (a, b) in zip(got, ((2000, 6999), (8000, 8999)), strict=True):
        covered = (min(f.end_ns, t[b]) - max(f.start_ns, t[a])) / (t[b] - t[a])
        assert covered >= 0.9
        assert f.start_ns >= t[a] - 0.3e9 and f.end_ns <= t[b] + 0.3e9
    assert {f.kind for f in h.faults} == {"stuck"}


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_still_blade_with_live_noise_is_not_stuck(seed):
    """A blade that barely moves (1 µm at 1/rev against 20 µm of noise, a quiet hover's
    lag laser) is not stuck: the reading still changes by its own noise (issue 13)."""
    rng = np.random.default_rng(seed)
    n = int(60 * FS)
    t = (np.arange(n) * PERIOD_NS).astype(np.int64) + 1_700_000_000_000_000_000
    x = 0.12 + 1e-6 * np.cos(27 * np.arange(n) / FS) + rng.normal(0, 20e-6, n)
    h = _health(t, x, lo=0.03, hi=0.25)
    assert h.faults == [] and not h.exclude.any()


def test_quantised_channel_floor_is_its_quantum():
    """A sensor quantised coarser than its noise: its floor is q/√12, so a still but
    live reading (it hops between levels) is not stuck, and a held one is."""
    rng = np.random.default_rng(31)
    n = int(30 * FS)
    t = (np.arange(n) * PERIOD_NS).astype(np.int64)
    q = 5e-5
    x = np.round((0.12 + rng.normal(0, 0.6 * q, n)) / q) * q
    assert faults.floor(faults.noise_sigma(x, t), faults.quantum(x)) >= q / np.sqrt(12)
    assert faults.quantum(x) == pytest.approx(q, rel=1e-6)
    h = _health(t, x, lo=0.03, hi=0.25)
    assert not [f for f in h.faults if f.kind == "stuck"]
    x[5000:6000] = x[5000]
    h = _health(t, x, lo=0.03, hi=0.25)
    (f,) = [f for f in h.faults if f.kind == "stuck"]
    assert t[5000] - 0.3e9 <= f.start_ns and f.end_ns <= t[5999] + 0.3e9


def test_noise_sigma_ignores_timing_scatter():
    """±15 % of a period of scatter on a fast blade signal: the σ from the cubic residual
    at the true times is the noise's; treating the samples as uniform is not."""
    rng = np.random.default_rng(32)
    n = int(20 * FS)
    t = ((np.arange(n) + rng.uniform(-0.15, 0.15, n)) * PERIOD_NS).astype(np.int64)
    s = t * 1e-9
    x = 0.12 + 0.006 * np.cos(27 * s) + rng.normal(0, 1e-5, n)
    assert faults.noise_sigma(x, t) == pytest.approx(1e-5, rel=0.05)
    assert faults.noise_sigma(x) > 1.8e-5  # the scatter (0.16 mm/s × 0.17 ms RMS) as noise


def test_spikes_are_found_and_steps_at_gaps_are_not():
    t, x, sigma = _channel(9)
    x[[1234, 5678, 9000]] += np.array([40, -25, 60]) * sigma
    h = _health(t, x, lo=0.03, hi=0.25)
    spikes = [f for f in h.faults if f.kind == "spike"]
    assert [f.start_ns for f in spikes] == [t[1234], t[5678], t[9000]]
    # a dropout: the samples either side of the gap are not spikes
    keep = np.ones(t.size, bool)
    keep[3000:3500] = False
    h = _health(t[keep], x[keep], lo=0.03, hi=0.25)
    assert {f.kind for f in h.faults} == {"spike", "dropout"}


def test_dropout_interval_spans_the_gap():
    t, x, _ = _channel(10)
    keep = np.ones(t.size, bool)
    keep[4000:5000] = False  # 2 s without samples
    h = _health(t[keep], x[keep], lo=0.03, hi=0.25)
    (f,) = h.faults
    assert f.kind == "dropout" and (f.start_ns, f.end_ns) == (t[3999], t[5000])
    assert not h.exclude.any()  # there is no sample to exclude


def test_dropout_boundary_is_one_and_a_half_periods():
    """A sample interval of exactly 1.5 nominal periods is not a dropout; one nanosecond
    more is (faults.md, ``DROPOUT_FACTOR``), whatever the period."""
    from rascal_reduce.estimation.faults import DROPOUT_FACTOR, dropouts

    assert DROPOUT_FACTOR == 1.5
    for period in (1_000_000, 2_000_000, 3_802_281):  # 1 kHz, 500 Hz, 263 Hz
        at = int(1.5 * period)
        t = np.cumsum([0, period, at, period, at + 1, period]).astype(np.int64)
        assert dropouts(t, float(period)) == [(int(t[3]), int(t[4]))], period


def test_timing_duplicates_and_backwards_clock():
    t, x, _ = _channel(11)
    t = t.copy()
    t[600] = t[599]  # a duplicate timestamp
    t[2000:2003] -= int(5 * PERIOD_NS)  # the clock jumps back
    h = _health(t, x, lo=0.03, hi=0.25)
    timing = [f for f in h.faults if f.kind == "timing"]
    assert len(timing) == 2
    assert {(f.blade, f.sensor, f.channel) for f in timing} == {(2, "laser", "d1")}
    assert h.exclude[600] and h.exclude[2000]
    assert faults.timing(np.array([1, 2, 2, 3, 1, 5])).tolist() == [False, False, True, False,
                                                                      True, False]


def test_intervals_merge_close_runs():
    t = np.arange(100, dtype=np.int64) * 1000
    m = np.zeros(100, bool)
    m[[10, 11, 13, 50]] = True
    assert faults.intervals(t, m, 2500) == [(10_000, 13_000), (50_000, 50_000)]


# --------------------------------------------------------------------------- end to end


@pytest.mark.slow
def test_faults_scenario_reduction_finds_and_excludes_every_fault(tmp_path):
    """The simulator's `faults` flight: every injected fault is reported with >= 90 % of its
    interval covered. The blade whose lasers stick keeps a flap estimate from its two flap
    accelerometers, de-rotated by a θ rebuilt from the other blades, within 0.05° RMS of
    the truth. The other blades stay accurate, and the tip-path plane keeps all four."""
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

    cfg = load_config(shipped_config_path())
    sim = simulate_flight(cfg, SimulationOptions(duration_s=40.0, seed=3, scenario="faults"))
    write_simulation(tmp_path / "sim", sim, cfg)
    r = reduce_flight(read_flight(tmp_path / "sim" / "flight.mcap"), cfg,
                      load_calibration(shipped_calibration_path()), ReduceOptions())
    found = r.faults
    for tf in sim.faults:
        span = max(tf.end_ns - tf.start_ns, 1)
        cov = sum(max(0, min(f["end_ns"], tf.end_ns) - max(f["start_ns"], tf.start_ns))
                  for f in found if (f["blade"], f["sensor"], f["channel"], f["kind"])
                  == (tf.blade, tf.sensor, tf.channel, tf.kind))
        hit = any((f["blade"], f["channel"], f["kind"]) == (tf.blade, tf.channel, tf.kind)
                  and f["start_ns"] <= tf.end_ns and f["end_ns"] >= tf.start_ns for f in found)
        assert hit and (tf.end_ns == tf.start_ns or cov >= 0.9 * span), tf
    # nothing reported that was not injected
    assert len(found) == len(sim.faults)
    truth = sim.truth
    T = r.column("t_ns")
    stuck = next(f for f in sim.faults if f.kind == "stuck")
    during = (T >= stuck.start_ns) & (T <= stuck.end_ns)
    k = stuck.blade
    beta_k = r.column(f"beta_{k}")[during]
    true_k = np.interp(T, truth["t_ns"], truth[f"beta_{k}"])[during]
    assert np.isfinite(beta_k).all()
    assert np.sqrt(np.mean((beta_k - true_k) ** 2)) * 180 / np.pi < 0.05
    theta_k = r.column(f"theta_{k}")[during]
    # rebuilt from the other blades: each blade's own feathering (pitch-link flex, 0.023°
    # RMS in the simulator) is beyond any rebuild, and measured 0.044°
    assert np.sqrt(np.mean((theta_k - np.interp(T, truth["t_ns"], truth[f"theta_{k}"])[during])
                           ** 2)) * 180 / np.pi < 0.06
    assert set(np.unique(r.column("blades_used")[during])) == {15}
    edge = slice(1000, -1000)
    for b in range(1, 5):
        est = r.column(f"beta_{b}")[edge]
        tru = np.interp(T, truth["t_ns"], truth[f"beta_{b}"])[edge]
        ok = np.isfinite(est)
        assert np.sqrt(np.mean((est[ok] - tru[ok]) ** 2)) * 180 / np.pi < 0.01, b
    # health: the stuck lasers failed, the dropped-out accelerometers failed, the saturated
    # one degraded its blade's accelerometer system (three channels left)
    from rascal_reduce.estimation.reduce import HEALTH_DEGRADED, HEALTH_FAILED, HEALTH_OK

    assert (r.column(f"laser_status_{k}")[during] == HEALTH_FAILED).all()
    assert r.health_s[k]["laser"]["failed"] == pytest.approx(10.0, abs=0.05)  # the 10 s stuck
    assert r.sigma[k]["beta_rad_accel_only"] > 3 * r.sigma[k]["beta_rad"]  # degraded, and says so
    # θ too: rebuilt, its σ is the others' scatter about their fit, and covers its error
    assert r.sigma[k]["theta_rad_rebuilt"] > 3 * r.sigma[k]["theta_rad"]
    theta_err = r.column(f"theta_{k}")[during] - np.interp(T, truth["t_ns"],
                                                           truth[f"theta_{k}"])[during]
    assert np.sqrt(np.mean(theta_err**2)) < 2 * r.sigma[k]["theta_rad_rebuilt"]
    assert (r.column(f"laser_status_{k}")[~during][1000:-1000] == HEALTH_OK).mean() > 0.99
    drop = next(f for f in sim.faults if f.kind == "dropout" and f.channel != "hub_force")
    span = (T > drop.start_ns) & (T < drop.end_ns)
    assert (r.column(f"accel_status_{drop.blade}")[span] == HEALTH_FAILED).mean() > 0.9
    sat = next(f for f in sim.faults if f.kind == "saturated")
    span = (T > sat.start_ns) & (T < sat.end_ns)
    status = r.column(f"accel_status_{sat.blade}")[span]
    # the clipped peaks of the burst leave the other three channels: degraded, not failed
    assert (status == HEALTH_DEGRADED).mean() > 0.3 and not (status == HEALTH_FAILED).any()
    # the same answer whatever the chunking, with a chunk edge inside the stuck stretch
    # (chunks of 12.2 s: the edge at 24.4 s): windows that start inside invalid samples
    # do not extrapolate, and the edge's margin widens to the accelerometers' settling
    flight = read_flight(tmp_path / "sim" / "flight.mcap")
    cal = load_calibration(shipped_calibration_path())
    short = reduce_flight(flight, cfg, cal, ReduceOptions(chunk_s=10.0))
    whole = reduce_flight(flight, cfg, cal, ReduceOptions(chunk_s=1000.0))
    starts = [c.t_ns[0] for c in short.chunks]
    assert any(stuck.start_ns < t < stuck.end_ns for t in starts)
    for col, tol in ((f"beta_{k}", 1e-10), (f"zeta_{k}", 1e-10), (f"theta_{k}", 1e-12),
                     ("beta_0", 1e-10)):
        np.testing.assert_allclose(short.column(col), whole.column(col), rtol=0, atol=tol)
    # the hub-force gap: every blade's accelerometers degraded across it, and said
    hub = [f for f in sim.faults if f.channel == "hub_force"]
    assert len(hub) == 4
    span = (T > hub[0].start_ns) & (T < hub[0].end_ns)
    for b in range(1, 5):
        assert (r.column(f"accel_status_{b}")[span] != HEALTH_OK).all()
    assert any(w.startswith("AssumptionWarning: /aircraft/hub_force") for w in r.warnings)
    # the reversed accelerometer: a fault, corrected by its negative scale factor, and said
    rev = next(f for f in sim.faults if f.kind == "reversed")
    assert r.accel_errors[rev.blade][rev.channel].scale_factor < 0
    assert any(w.startswith("SensorFaultWarning") and "reversed" in w for w in r.warnings)
    # scale factors: the faulted spans do not bias them
    true_sf = sim.truth_summary()["accelerometers"]
    for b in range(1, 5):
        for c in ("f1", "f2", "l1", "l2"):
            assert r.accel_errors[b][c].scale_factor == pytest.approx(
                true_sf[str(b)][c]["scale_factor"], rel=0.005), (b, c)


def test_hub_force_gap_policy_and_chunk_invariance():
    """A hub-force gap longer than the alignment bridges (faults.md): linear between the
    samples either side, held beyond the record's ends, reported as spans; and a chunk's
    window gives what the whole record gives (the fill reads the whole record)."""
    from types import SimpleNamespace

    from rascal_reduce.estimation.reduce import hub_force_at, hub_gaps

    per = 5e6  # 200 Hz
    t = (np.arange(2000) * per).astype(np.int64) + 1_000_000_000
    keep = (t < 3_000_000_000) | (t > 5_000_000_000)  # 2 s without samples
    fz = 9.81 + 0.5 * (t - t[0]) * 1e-9 / 10.0  # a slow ramp: linear is exact across it
    hub = SimpleNamespace(t_ns=t[keep], fields={"fx": np.zeros(keep.sum()),
                                                "fy": np.zeros(keep.sum()), "fz": fz[keep]})
    grid = (np.arange(0, 11_000) * 1e6).astype(np.int64) + 500_000_000
    whole = hub_force_at(hub, grid, per)
    np.testing.assert_allclose(whole[:, 2][(grid > t[0]) & (grid < t[keep][-1])],
                               (9.81 + 0.5 * (grid - t[0]) * 1e-9 / 10.0)[
                                   (grid > t[0]) & (grid < t[keep][-1])], atol=1e-9)
    assert whole[0, 2] == fz[0] and whole[-1, 2] == fz[keep][-1]  # held beyond the ends
    part = hub_force_at(hub, grid[3000:4000], per)  # a window inside the gap
    np.testing.assert_array_equal(part, whole[3000:4000])
    spans = hub_gaps(hub, int(grid[0]), int(grid[-1]), per)
    assert spans[0] == (int(grid[0]), int(t[0]))  # before the first sample
    assert (int(t[keep][t[keep] < 3e9][-1]), int(t[keep][t[keep] > 5e9][0])) in spans
    assert spans[-1][1] == int(grid[-1])  # after the last


# ----------------------------------------------- mutation survivors (issue 26): pinned by oracles


def test_spikes_on_sample_numbers_breaks_and_a_given_residual():
    """``spikes`` judged on sample numbers (no times) finds the planted spikes alone, as at
    the true times of a uniform clock; with the dropout's index in ``breaks`` a step
    across it is no spike, and without it the step is; a residual passed in gives the
    same as the one computed."""
    from rascal_reduce.estimation.noise import cubic_residual

    t, x, sigma = _channel(41, seconds=4.0)
    planted = [300, 800, 1500]
    x[planted] += np.array([40, -30, 50]) * sigma
    assert np.flatnonzero(faults.spikes(x)).tolist() == planted
    assert np.flatnonzero(faults.spikes(x, t)).tolist() == planted
    # a 1 mm step between samples 1000 and 1001, a break there: the stencils end at it
    xs, ts = x.copy(), t.copy()
    xs[1001:] += 1e-3
    brk = np.array([1000])
    assert np.flatnonzero(faults.spikes(xs, ts, brk)).tolist() == planted
    assert set(np.flatnonzero(faults.spikes(xs, ts)).tolist()) - set(planted)
    given = cubic_residual(ts, xs, brk)
    assert np.array_equal(faults.spikes(xs, ts, brk, residual=given),
                          faults.spikes(xs, ts, brk))
    assert not faults.spikes(x[:15]).any()  # fewer than 16 valid samples: not judged


def test_quantum_is_the_smallest_step_and_nan_without_one():
    """The smallest nonzero step between successive valid readings, NaN ignored; NaN
    when the valid readings do not change."""
    assert faults.quantum(np.array([0.0, 0.5, np.nan, 0.5, 1.25, 0.25])) == 0.5
    assert np.isnan(faults.quantum(np.array([0.2, 0.2, np.nan, 0.2])))
    assert np.isnan(faults.quantum(np.array([0.2])))


def test_two_samples_with_a_gap_are_a_dropout():
    """The shortest record that can have a gap: two samples."""
    assert faults.dropouts(np.array([0, 3_000_000], np.int64), 1e6) == [(0, 3_000_000)]
    assert faults.dropouts(np.array([0], np.int64), 1e6) == []


def test_channel_health_names_its_blade_sensor_and_honours_the_upper_bound():
    """A channel's faults carry the blade and sensor given; a reading above ``hi`` is
    invalid (the window's upper edge, as the lower)."""
    t, x, _ = _channel(42, seconds=4.0)
    x[1000:1010] = 0.3  # beyond laser_max_m = 0.25
    h = faults.channel_health(3, "laser", "d2", t, x, PERIOD_NS, lo=0.03, hi=0.25)
    (f,) = h.faults
    assert (f.blade, f.sensor, f.channel, f.kind) == (3, "laser", "d2", "invalid")
    assert h.exclude[1000:1010].all() and h.exclude.sum() == 10
    unbounded = faults.channel_health(3, "laser", "d2", t, x, PERIOD_NS, lo=0.03).faults
    assert "invalid" not in {f.kind for f in unbounded}


def test_topic_health_window_by_window_equals_the_whole_record(monkeypatch):
    """The detectors run window by window (``HEALTH_WINDOW`` samples with context); on a
    record four windows long, with a dropout, spikes, a NaN next to an absurd reading
    and a stuck stretch in later windows, the faults and exclusions are those of one
    window over the whole record, and each planted fault is found."""
    t, x, sigma = _channel(43, seconds=4 * faults.HEALTH_WINDOW / FS)
    n = t.size
    keep = np.ones(n, bool)
    keep[150_000:150_600] = False  # a 1.2-s dropout in the third window
    t, x = t[keep], x[keep]
    x[[70_000, 200_000]] += 50 * sigma
    x[100_000] = np.nan
    x[100_001] = 5e3  # beyond twice the range
    x[230_000:231_000] = x[230_000]
    kw = {"range_abs": 1e3}
    by_window = faults.channel_health(1, "accel", "f1", t, x, PERIOD_NS, **kw)
    monkeypatch.setattr(faults, "HEALTH_WINDOW", 1 << 22)
    whole = faults.channel_health(1, "accel", "f1", t, x, PERIOD_NS, **kw)
    assert by_window.faults == whole.faults
    np.testing.assert_array_equal(by_window.exclude, whole.exclude)
    kinds = {f.kind for f in whole.faults}
    assert {"dropout", "spike", "invalid", "stuck"} <= kinds, kinds
    assert whole.exclude[[100_000, 100_001]].all()
    # the NaN and the absurd reading are one invalid interval (NaN is invalid too)
    assert [(f.start_ns, f.end_ns) for f in whole.faults if f.kind == "invalid"] == \
        [(t[100_000], t[100_001])]


def test_a_bursts_unclipped_shoulders_are_saturated_and_a_spike_elsewhere_is_not():
    """The readings either side of a clipped burst, below the range but far off the
    signal, look like spikes; within 0.5 s of the burst they are its shoulders, saturated
    (faults.md), and a spike 6 s away is still a spike. Each record names its blade,
    sensor and channel."""
    t, x, sigma = _channel(44)
    x = x * 1000.0
    x[3000:3100] = np.where(np.arange(100) % 2, 500.0, -500.0)  # clipped at ±range
    x[2980] = 470.0  # unclipped shoulders, 40 ms out: far off the signal, below the range
    x[3120] = -470.0
    x[6000] += 60 * sigma * 1000.0
    h = faults.channel_health(2, "accel", "l1", t, x, PERIOD_NS, range_abs=500.0)
    assert {(f.blade, f.sensor, f.channel) for f in h.faults} == {(2, "accel", "l1")}
    sat = [f for f in h.faults if f.kind == "saturated"]
    spk = [f for f in h.faults if f.kind == "spike"]
    assert [f.start_ns for f in spk] == [t[6000]]
    assert min(f.start_ns for f in sat) <= t[2980] and max(f.end_ns for f in sat) >= t[3120]
    assert h.exclude[[2980, 3120]].all()
