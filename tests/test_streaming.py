"""Memory that does not grow with the flight (issue 15, docs/architecture.md "Memory").

The oracles: the in-RAM read and reduction, bit for bit (a spill changes where the
arrays live, never a value); the kernel's own count of this process's resident pages
(``/proc/self/smaps_rollup``); scipy's ``sosfiltfilt``; and what a terminal shows.
"""

from __future__ import annotations

import io
import os
import time
from pathlib import Path

import numpy as np
import pytest
from scipy import signal

from rascal_reduce.cli import RunProgress
from rascal_reduce.core import spill as spill_mod
from rascal_reduce.core.processes import fork_map
from rascal_reduce.core.spill import Spill, open_mapped, release_mapped, stow, unstow
from rascal_reduce.estimation import prefilter as pf_mod
from rascal_reduce.estimation.faults import ChannelHealth
from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import fit_calibration, read_hangar_csv
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.products.pipeline import SPILL_FOLDER, run_flight
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

CFG = load_config(shipped_config_path())


@pytest.fixture(scope="module")
def faults_flight(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """30 s with every fault kind, timing scatter (seeded)."""
    d = tmp_path_factory.mktemp("faults")
    sim = simulate_flight(CFG, SimulationOptions(duration_s=30.0, seed=11, scenario="faults",
                                                 timing_scatter=0.1))
    return write_simulation(d / "sim", sim, CFG)


def _same_flight(a, b) -> None:
    assert list(a.topics) == list(b.topics)
    assert a.problems == b.problems and a.truncated == b.truncated
    for t, ta in a.topics.items():
        tb = b.topics[t]
        assert np.array_equal(ta.t_ns, tb.t_ns) and ta.t_ns.dtype == tb.t_ns.dtype
        assert np.array_equal(ta.block_start, tb.block_start)
        for f, v in ta.fields.items():
            assert np.array_equal(v, tb.fields[f], equal_nan=True), (t, f)


@pytest.mark.parametrize("workers", [1, 2])
def test_spilled_read_is_the_read(faults_flight: Path, tmp_path: Path, workers: int) -> None:
    """Spilled columns hold exactly what the in-RAM read holds, serially and in parallel;
    the big ones are file mappings, not RAM."""
    ram = read_flight(faults_flight / "flight.mcap", workers=workers)
    spilled = read_flight(faults_flight / "flight.mcap", workers=workers,
                          spill=Spill(tmp_path / "s"))
    _same_flight(ram, spilled)
    accel = spilled.topics["/blade/1/accel"].fields
    assert all(isinstance(v, np.memmap) for v in accel.values())
    assert len(list((tmp_path / "s").iterdir())) >= 4 * 5  # every accel column, at least


def test_spilled_truncated_read(faults_flight: Path, tmp_path: Path) -> None:
    """A truncated file (the serial reader's file-order path) spills the same samples."""
    data = (faults_flight / "flight.mcap").read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    ram = read_flight(cut)
    assert ram.truncated
    _same_flight(ram, read_flight(cut, spill=Spill(tmp_path / "s")))


@pytest.mark.parametrize("workers", [1, 2])
def test_spilled_reduction_is_the_reduction(faults_flight: Path, tmp_path: Path, workers: int,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """Flight, laser angles and fault masks on disk (every array of them, however small):
    every output column bit for bit the in-RAM reduction's, with the workers and inline."""
    monkeypatch.setattr(spill_mod, "MIN_SPILL_BYTES", 1)
    cal = fit_calibration(read_hangar_csv(faults_flight / "hangar.csv"))
    opts = ReduceOptions(workers=workers)
    ram = reduce_flight(read_flight(faults_flight / "flight.mcap"), CFG, cal, opts)
    spill = Spill(tmp_path / "s")
    calls: list[tuple[str, float, float]] = []
    out = reduce_flight(read_flight(faults_flight / "flight.mcap", spill=spill), CFG, cal,
                        opts, spill=spill, progress=lambda *a: calls.append(a))
    # the progress: every stage in order, flight seconds that never go back, to the end
    assert [c[0] for c in calls][:4] == ["screening", "screening", "pass A", "fits"]
    pos = [c[1] for c in calls]
    assert pos == sorted(pos) and pos[0] == 0.0
    assert pos[-1] == pytest.approx(out.duration_s) and calls[-1][2] == out.duration_s
    assert any(p.name.startswith("a-") for p in (tmp_path / "s").iterdir())  # derived arrays
    assert out.faults == ram.faults
    for name in ("t_ns", "psi_rad", "tpp_beta_0", *(f"{c}_{k}" for c in (
            "beta", "zeta", "theta", "beta_ddot", "zeta_ddot", "laser_status", "accel_status")
            for k in range(1, 5))):
        if name.startswith("tpp") and name not in ram.chunks[0].tpp:
            continue
        assert np.array_equal(ram.column(name), out.column(name), equal_nan=True), name


def test_run_leaves_no_spill(faults_flight: Path, tmp_path: Path) -> None:
    """``run`` spills inside its temporary output folder and removes it before the
    commit: the output holds only its products."""
    run_flight(faults_flight / "flight.mcap", tmp_path / "out",
               config_path=faults_flight / "aircraft.toml", plots=False, workers=2)
    names = {p.name for p in (tmp_path / "out").iterdir()}
    assert SPILL_FOLDER not in names and "blades.parquet" in names
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out")]


def _rss_file_kib() -> int:
    for line in Path("/proc/self/smaps_rollup").read_text().splitlines():
        if line.startswith("Rss:"):
            return int(line.split()[1])
    raise AssertionError("no Rss line")


def test_release_mapped_gives_the_pages_back(tmp_path: Path) -> None:
    """A spilled array that was read whole is resident; after ``release_mapped`` it is
    not, and it still reads the same (from the page cache)."""
    rng = np.random.default_rng(5)
    a = rng.normal(size=8_000_000)  # 64 MB
    m = Spill(tmp_path).put(a)
    del a
    before = _rss_file_kib()
    total = float(m.sum())  # touches every page
    touched = _rss_file_kib()
    release_mapped()
    after = _rss_file_kib()
    assert touched - before > 55_000  # about 62 500 KiB mapped in
    assert touched - after > 55_000
    assert float(m.sum()) == total


def _stow_task(spill: Spill, i: int) -> ChannelHealth:
    mask = np.zeros(3_000_000, bool)
    mask[i::7] = True
    return stow(spill, ChannelHealth(mask, [], float(i)))


def test_stowed_results_cross_the_pipe(tmp_path: Path) -> None:
    """A worker's large result comes back as a path and maps to the same values."""
    from functools import partial

    spill = Spill(tmp_path)
    got = [unstow(h) for h in fork_map(partial(_stow_task, spill), 3, 2)]
    for i, h in enumerate(got):
        assert isinstance(h.exclude, np.memmap) and h.sigma == i
        assert np.array_equal(np.flatnonzero(h.exclude), np.arange(i, 3_000_000, 7))
    assert stow(None, got[0]) is got[0]
    assert open_mapped(spill.stow_array(np.empty(0))).size == 0


@pytest.mark.parametrize("order", [3, 6, 16])
def test_filtfilt_is_scipys(order: int) -> None:
    """The prefilter's zero-phase pass with its initial conditions computed once: bit for
    bit ``scipy.signal.sosfiltfilt``."""
    rng = np.random.default_rng(order)
    pf = pf_mod.design("offline", 1000.0, order, 11.0)
    for shape in ((4000,), (4000, 3), (3 * (2 * pf.sos.shape[0] + 1) + 1, 2)):
        x = rng.normal(size=shape)
        assert np.array_equal(pf_mod.filtfilt(pf, x), signal.sosfiltfilt(pf.sos, x, axis=0))
    with pytest.raises(ValueError, match="padlen"):
        pf_mod.filtfilt(pf, np.ones(10))


class _Tty(io.StringIO):
    def isatty(self) -> bool:
        return True


def test_progress_bar_on_a_terminal() -> None:
    """A 10-minute flight on a terminal: a bar by flight seconds, with its stage, rate and
    the time remaining, to the end; nothing when not a terminal or for a short flight."""
    tty = _Tty()
    bar = RunProgress(tty)
    for stage, s in (("read", 300.0), ("read", 600.0), ("screening", 0.0),
                     ("screening", 150.0), ("pass A", 240.0), ("fits", 300.0),
                     ("pass B", 450.0), ("pass B", 600.0)):
        if stage in ("fits", "pass B") and s < 600:  # click's ETA: its rate, once a second
            time.sleep(1.05)
        bar(stage, s, 600.0)
    bar.close()
    text = tty.getvalue()
    # the read fills the first 30 % of the bar, the reduction the rest
    for pos in ("90/600  read", "180/600", "495/600", "600/600"):
        assert pos in text, (pos, text)
    assert "pass B" in text and "flight-s/s" in text
    eta = text.split("495/600")[1].split()[0]  # about 1 s left: 00:00:01
    assert eta.startswith("00:00:0"), text
    for file, duration in ((io.StringIO(), 600.0), (_Tty(), 59.0)):
        quiet = RunProgress(file)
        quiet("pass B", duration, duration)
        quiet.close()
        assert file.getvalue() == ""


def _faulty_channel(rng: np.random.Generator, n: int, per_ns: float):
    t = (np.arange(n) * per_ns + rng.normal(0, 0.1 * per_ns, n)).astype(np.int64) + 10**18
    t[n // 2:] += int(5 * per_ns)  # a dropout
    t[n // 3] = t[n // 3 - 1]  # a timing fault
    x = 50 * np.sin(np.arange(n) * 2 * np.pi / 200) + rng.normal(0, 0.3, n)
    k = rng.integers(0, n, 20)
    x[k] += rng.normal(0, 40, 20)  # spikes
    x[1000:1600] = x[1000]  # stuck
    x[rng.integers(0, n, 5)] = np.nan
    x[200:260] = 600.0  # saturated
    return t, x


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_channel_health_is_window_invariant(seed: int, monkeypatch: pytest.MonkeyPatch,
                                            tmp_path: Path) -> None:
    """The fault detectors window by window (down to 7 samples, the residuals spilled or
    not) find exactly what one window over the whole record finds: every fault kind."""
    from rascal_reduce.estimation import faults

    rng = np.random.default_rng(seed)
    t, x = _faulty_channel(rng, 12_000 + 997 * seed, 1e6)
    monkeypatch.setattr(faults, "HEALTH_WINDOW", 1 << 20)
    whole = faults.channel_health(1, "accel", "f1", t, x, 1e6, range_abs=500.0)
    assert {f.kind for f in whole.faults} == {"invalid", "saturated", "stuck", "spike",
                                              "dropout", "timing"}
    for w, spill in ((7, None), (613, Spill(tmp_path)), (4096, None)):
        monkeypatch.setattr(faults, "HEALTH_WINDOW", w)
        got = faults.channel_health(1, "accel", "f1", t, x, 1e6, range_abs=500.0,
                                    spill=spill)
        assert np.array_equal(got.exclude, whole.exclude) and got.faults == whole.faults
        assert got.sigma == whole.sigma


@pytest.mark.parametrize("w", [613, 1 << 16])
def test_topic_health_is_each_channels_alone(w: int, monkeypatch: pytest.MonkeyPatch) -> None:
    """A topic's channels screened together, sharing their residual stencils where their
    valid samples agree, give each channel exactly what it gives alone: a channel with
    faults of its own, two without any, one that is all NaN; any window."""
    from rascal_reduce.estimation import faults, noise

    rng = np.random.default_rng(5)
    t, x1 = _faulty_channel(rng, 9_000, 1e6)
    x2, x3 = (50 * np.cos(np.arange(t.size) * 2 * np.pi / p) + rng.normal(0, 0.3, t.size)
              for p in (200, 300))
    xs = {"f1": x1, "f2": x2, "l1": x3, "l2": np.full(t.size, np.nan)}
    monkeypatch.setattr(faults, "HEALTH_WINDOW", w)
    alone = {c: faults.channel_health(1, "accel", c, t, x, 1e6, range_abs=500.0)
             for c, x in xs.items()}
    calls = []
    make = noise._residual_stencil
    monkeypatch.setattr(noise, "_residual_stencil", lambda *a: calls.append(1) or make(*a))
    together = faults.topic_health(1, "accel", t, xs, 1e6, range_abs=500.0)
    assert list(together) == list(xs)
    for c in xs:
        assert np.array_equal(together[c].exclude, alone[c].exclude), c
        assert together[c].faults == alone[c].faults
        np.testing.assert_array_equal(together[c].sigma, alone[c].sigma)  # NaN for l2
    assert {f.kind for f in together["f1"].faults} >= {"spike", "stuck", "saturated"}
    # shared: the two clean channels (the same valid samples) one stencil per block; f1
    # and l2 theirs, and f1's residuals again without its stuck span (five alone)
    blocks = -(-t.size // w)
    assert len(calls) <= 4 * blocks, (len(calls), blocks)
    assert noise._RESIDUAL_STENCILS._memo is None


def test_rotor_track_is_window_invariant(faults_flight: Path, tmp_path: Path,
                                         monkeypatch: pytest.MonkeyPatch) -> None:
    """The rotor track smoothed in windows of 5 s (each with its 10-s margins) is the
    whole record's to rounding (1e-12 rad at ψ ≈ 2000 rad), and spilling changes
    nothing."""
    from rascal_reduce.estimation import rotor

    az = read_flight(faults_flight / "flight.mcap").topics["/rotor/azimuth"]
    t0 = int(az.t_ns[0])
    q = np.linspace(az.t_ns[0], az.t_ns[-1], 40_001).astype(np.int64)
    whole = rotor.rotor_track(az.t_ns, az.fields["psi"], t0).at(q)
    spilled = rotor.rotor_track(az.t_ns, az.fields["psi"], t0, spill=Spill(tmp_path)).at(q)
    for a, b in zip(whole.__dict__.values(), spilled.__dict__.values(), strict=True):
        assert np.array_equal(a, b, equal_nan=True)
    monkeypatch.setattr(rotor, "TRACK_WINDOW", 5000)
    win = rotor.rotor_track(az.t_ns, az.fields["psi"], t0).at(q)
    assert np.nanmax(np.abs(win.psi_rad - whole.psi_rad)) < 1e-12
    assert np.nanmax(np.abs(win.omega_rad_s - whole.omega_rad_s)) < 1e-10
    assert np.array_equal(np.isnan(win.psi_rad), np.isnan(whole.psi_rad))


@pytest.mark.parametrize("n", [1, 2, 5, 1000, 20_001])
def test_windowed_median_is_numpys(n: int) -> None:
    """Exactly ``np.median``, odd and even counts, ties, any window."""
    from rascal_reduce.core.arrays import windowed_median

    rng = np.random.default_rng(n)
    for x in (rng.normal(size=n), np.round(rng.normal(size=n), 1), np.full(n, 1e-3)):
        for w in (1, 7, 4096):
            assert windowed_median(lambda a, b, x=x: x[a:b], n, w) == np.median(x)


def test_windowed_median_of_clock_intervals_is_numpys() -> None:
    """The sample intervals of a clock: integers in ns, most of them equal, a few
    dropouts a million times longer (the bins by arithmetic see the extremes)."""
    from rascal_reduce.core.arrays import windowed_median

    rng = np.random.default_rng(7)
    for d in (np.full(30_001, 1_000_000, np.int64),
              rng.integers(999_990, 1_000_010, 30_000),
              np.r_[rng.integers(999_990, 1_000_010, 30_000), [10**12, 1, 10**15]]):
        d = d.astype(np.int64)
        for w in (3, 4096, 1 << 16):
            assert windowed_median(lambda a, b, d=d: d[a:b], d.size, w) == np.median(d)


def test_value_memo_gives_what_a_new_call_would() -> None:
    """A hit needs equal values (not the same object); a changed key, or one evicted,
    is computed afresh; a key changed after the call does not change the memo."""
    from rascal_reduce.core.arrays import ValueMemo

    calls = []
    memo = ValueMemo(2)

    def make(t: np.ndarray, g: float):
        calls.append(1)
        return float(t.sum()) * g

    t = np.arange(5)
    assert memo.get((t, 2.0), lambda: make(t, 2.0)) == 20.0
    assert memo.get((t.copy(), 2.0), lambda: make(t, 2.0)) == 20.0 and len(calls) == 1
    assert memo.get((t, 3.0), lambda: make(t, 3.0)) == 30.0 and len(calls) == 2
    t2 = t.copy()
    t2[0] = 9
    assert memo.get((t2, 2.0), lambda: make(t2, 2.0)) == 38.0 and len(calls) == 3
    assert memo.get((t, 2.0), lambda: make(t, 2.0)) == 20.0 and len(calls) == 4  # evicted
    t[0] = 9  # the memo kept a copy of its key
    assert memo.get((np.arange(5), 2.0), lambda: 0.0) == 20.0 and len(calls) == 4
    assert memo.get((t.astype(float), 2.0), lambda: -1.0) == -1.0  # dtype is part of it


def test_shared_stencils_give_each_call_its_own_result() -> None:
    """interp_gapped with its stencils remembered equals it computed afresh, bit for
    bit, for columns that share the times, that differ in their NaNs (their own valid
    rows), and for other times; a NaN in one column never reaches another call."""
    from rascal_reduce.estimation import align

    rng = np.random.default_rng(11)
    n = 3000
    ts = (10**18 + np.arange(n) * 1_000_000 + rng.integers(-150_000, 150_000, n)).astype(np.int64)
    td = (10**18 + 400_000 + np.arange(n - 5) * 1_000_000).astype(np.int64)
    x = rng.normal(size=(n, 3))
    x_nan = x.copy()
    x_nan[[10, 11, 500, 2000], 1] = np.nan
    cases = [(ts, x, td), (ts, x[:, 0], td), (ts, x_nan, td), (ts, x_nan[:, 1], td),
             (ts, x, td[::2]), (ts[:-40], x[:-40], td), (ts, x[:, 2], ts[100:200])]
    fresh = [align.interp_gapped(t_src, v, t_dst, 3e6) for t_src, v, t_dst in cases]
    assert align._STENCILS._memo is None  # outside a scope nothing is kept
    with align.shared_stencils():
        for _ in range(2):  # every call after the first of its times is a hit
            for (t_src, v, t_dst), want in zip(cases, fresh, strict=True):
                got = align.interp_gapped(t_src, v, t_dst, 3e6)
                np.testing.assert_array_equal(got, want)
        assert align._STENCILS._memo is not None and len(align._STENCILS._memo._items) == 5
    assert align._STENCILS._memo is None  # dropped with the scope


@pytest.mark.slow
def test_spilled_memory_does_not_grow_with_the_flight(tmp_path: Path, traced_reduction) -> None:
    """With a spill, the read holds nothing of the flight in RAM (its staging and window
    buffers: measured 40–42 MiB), and the reduction's RAM grows by a fifth of what the
    decoded flight grows from 80 to 160 s (measured 0.173 three times in a row here and
    0.202 once in a fresh clone's CI; without a spill it is the decoded growth plus 0.87
    of it: test_reliability). Some growth is by design: the noise window is 10 % of the
    flight up to its 60-s cap (estimation.md §6); how much of the 0.17 it is was not
    measured. Measured with tracemalloc, which sees numpy's buffers (not the mapped
    files)."""
    res = {}
    for seconds in (80.0, 160.0):
        decoded, held, read_peak, work_peak = traced_reduction(tmp_path, seconds, spill=True)
        assert held < 2**20 + 0.02 * decoded, (seconds, held, decoded)
        assert read_peak < 48 * 2**20, (seconds, read_peak)
        res[seconds] = (decoded, work_peak)
    (d1, w1), (d2, w2) = res[80.0], res[160.0]
    assert w2 - w1 < 0.25 * (d2 - d1), res


def test_read_progress_reaches_the_end(tmp_path: Path) -> None:
    """A parallel read reports the flight time its chunks have reached, never going
    back, up to the chunk headers' span; a serial read reports nothing."""
    from rascal_reduce.flightlog.reader import start_read
    from rascal_reduce.flightlog.writer import FlightWriter

    s = simulate_flight(CFG, SimulationOptions(duration_s=60.0, seed=4, scenario="maneuver"))
    path = tmp_path / "f.mcap"
    t0 = min(int(t[0]) for t, _ in s.series.values())
    with FlightWriter(path) as w:
        for a in range(0, 61, 5):  # 5-s segments: many chunks
            lo, hi = t0 + a * 10**9, t0 + (a + 5) * 10**9
            w.write_segment({tp: (t[(t >= lo) & (t < hi)],
                                  {f: v[(t >= lo) & (t < hi)] for f, v in fl.items()})
                             for tp, (t, fl) in s.series.items()})
    calls: list[tuple[str, float, float]] = []
    with start_read(path, workers=2, progress=lambda *a: calls.append(a)) as r:
        r.result()
    assert r.parallel and len(calls) >= 2
    pos = [c[1] for c in calls]
    assert pos == sorted(pos) and {c[0] for c in calls} == {"read"}
    assert pos[-1] == pytest.approx(calls[-1][2]) and 59.0 < calls[-1][2] < 61.0
    serial: list[tuple[str, float, float]] = []
    with start_read(path, workers=1, progress=lambda *a: serial.append(a)) as r:
        r.result()
    assert serial == []


def test_process_noise_fit_in_parallel_is_inline() -> None:
    """The two axes' likelihood fits (est. 6.2) run in two workers give what they give
    inline, bit for bit, and find the jerk density the data were made with (10^4 and
    10^6, within the search's own tolerance of 0.1 decade; measured 0.010 and 0.011)."""
    from rascal_reduce.estimation import kalman
    from rascal_reduce.estimation.filtering import H_BLOCK, fit_process_noise

    rng = np.random.default_rng(21)
    dt, n = 1e-3, 6000
    R = np.diag([1e-6, 4.0, 1e-8, 1e-8])
    windows = {}
    for axis, log_q in (("flap", 4.0), ("lag", 6.0)):
        F, Q = kalman.jerk_model(dt, 10.0**log_q)
        x = np.zeros(3)
        L = np.linalg.cholesky(Q + 1e-30 * np.eye(3))
        xs = np.empty((n, 3))
        for i in range(n):  # the truth, one step at a time (a test's loop)
            x = F @ x + L @ rng.normal(size=3)
            xs[i] = x
        z = xs @ H_BLOCK.T + rng.normal(size=(n, 4)) * np.sqrt(np.diag(R))
        z[:, 3] = np.nan  # no extrapolated laser
        windows[axis] = [(z, R)]
    inline = fit_process_noise(windows, dt, workers=1)
    parallel = fit_process_noise(windows, dt, workers=2)
    assert inline == parallel
    assert abs(inline[0]["flap"] - 4.0) < 0.1 and abs(inline[0]["lag"] - 6.0) < 0.1, inline


def test_topic_health_in_lockstep_costs_one_channels_memory(tmp_path: Path) -> None:
    """Pass 1 of a topic's channels in lockstep holds no whole-record array per channel
    (its invalid and saturated tests made per window, what it gathers spilled): four
    channels peak at 1.11× one channel's traced memory (measured, 400 000 samples)."""
    import tracemalloc

    from rascal_reduce.estimation import faults

    rng = np.random.default_rng(3)
    n = 400_000
    t = (np.arange(n) * 1e6 + rng.normal(0, 1e5, n)).astype(np.int64) + 10**18
    xs = {c: 50 * np.sin(np.arange(n) * 2 * np.pi / p) + rng.normal(0, 0.3, n)
          for c, p in zip(("f1", "f2", "l1", "l2"), (200, 210, 220, 230), strict=True)}
    peaks = []
    for chans in (("f1",), tuple(xs)):
        tracemalloc.start()
        faults.topic_health(1, "accel", t, {c: xs[c] for c in chans}, 1e6, range_abs=500.0,
                            spill=Spill(tmp_path / str(len(chans))))
        peaks.append(tracemalloc.get_traced_memory()[1])
        tracemalloc.stop()
    assert peaks[1] < 1.2 * peaks[0], peaks


def test_scoped_memo_is_each_threads_own() -> None:
    """Two threads in their own scopes at once (two flights in one Dask worker) have two
    memos, and one's scope ending leaves the other's in place."""
    import threading

    from rascal_reduce.core.arrays import ScopedMemo

    memo = ScopedMemo(2)
    inside, first_done, seen = threading.Event(), threading.Event(), {}

    def first() -> None:
        with memo.scope():
            seen["first"] = memo._memo
            inside.set()
        first_done.set()

    def second() -> None:
        with memo.scope():
            inside.wait(5)
            first_done.wait(5)
            seen["second"] = memo._memo
            seen["second_value"] = memo.get((np.arange(3),), lambda: 1)
            seen["second_hit"] = memo.get((np.arange(3),), lambda: 2)

    threads = [threading.Thread(target=f) for f in (second, first)]
    for t in threads:
        t.start()
    for t in threads:
        t.join(10)
    assert seen["first"] is not None and seen["second"] is not None
    assert seen["first"] is not seen["second"]
    assert (seen["second_value"], seen["second_hit"]) == (1, 1)
    assert memo._memo is None


def _big_result(i: int) -> dict:
    """A task result with large arrays of several dtypes and layouts (seeded)."""
    rng = np.random.default_rng(i)
    return {"i": i, "x": rng.normal(size=(300_000, 3)), "t": np.arange(400_000, dtype=np.int64),
            "codes": rng.integers(0, 3, 100_001).astype(np.int8),
            "strided": rng.normal(size=(1000, 400))[:, ::2], "small": np.ones(3)}


def _shared_files(prefix: str = "rascal-reduce-") -> list[Path]:
    from rascal_reduce.core import processes

    return sorted(processes.SHARED_DIR.glob(f"{prefix}{os.getpid()}-*"))


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm")
def test_large_results_cross_in_shared_memory() -> None:
    """A worker's large result comes back through a file in /dev/shm (only its name
    crosses the pipe): the same arrays, bit for bit, aligned and writable; no file is
    left behind."""
    from rascal_reduce.core import processes

    got = list(fork_map(_big_result, 4, 2))
    for i, r in enumerate(got):
        want = _big_result(i)
        assert r.keys() == want.keys() and r["i"] == i
        for k in ("x", "t", "codes", "strided", "small"):
            assert r[k].dtype == want[k].dtype and np.array_equal(r[k], want[k]), k
        assert r["x"].flags.aligned and r["x"].flags.writeable
        r["x"][0, 0] = 1.0  # a private copy: writing to it touches no one else's pages
    assert _shared_files() == []
    # what went through the pipe: the handle, not the data
    processes._STAGE_PREFIX = f"rascal-reduce-{os.getpid()}-test-"
    try:
        h = processes._share(_big_result(0))
        assert isinstance(h, processes._Shared) and len(h.head) < 10_000
        assert Path(h.path).exists()
        back = processes._unshare(h)
        assert not Path(h.path).exists()  # unlinked once mapped
        assert np.array_equal(back["x"], _big_result(0)["x"])
        assert processes._share({"small": np.ones(10)})["small"].size == 10  # not shared
    finally:
        processes._remove_stage_files(processes._STAGE_PREFIX)  # nothing left if it failed
        processes._STAGE_PREFIX = ""


def _fails(i: int) -> dict:
    if i == 3:
        raise RuntimeError("task 3")
    return _big_result(i)


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm")
def test_shared_files_of_a_stage_that_fails_are_removed(tmp_path: Path) -> None:
    """A stage that ends early (a task raises) leaves no file in /dev/shm, whether the
    parent read it or not; and a file of a run that was killed (its process gone) is
    removed by the next stage."""
    from rascal_reduce.core import processes

    dead = processes.SHARED_DIR / "rascal-reduce-999999999-0-1-0"
    dead.write_bytes(b"x")
    with pytest.raises(RuntimeError, match="task 3"):
        for _ in fork_map(_fails, 6, 2):
            pass
    assert _shared_files() == [] and not dead.exists()


@pytest.mark.skipif(not Path("/dev/shm").is_dir(), reason="no /dev/shm")
def test_without_shared_memory_results_go_through_the_pipe(monkeypatch) -> None:
    """No usable /dev/shm: the results are pickled through the pipe, the same."""
    from rascal_reduce.core import processes

    monkeypatch.setattr(processes, "SHARED_DIR", Path("/nonexistent-shm"))
    got = list(fork_map(_big_result, 2, 2))
    assert np.array_equal(got[1]["x"], _big_result(1)["x"])
