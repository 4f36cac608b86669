"""The real-time estimator as a stream (docs/estimation.md §13.4, issue 27): one filter
against its step-by-step definition, in any blocks, with its breaks; and a simulated
flight pushed through the stream in blocks of 10 ms against the same flight as one block
(the ``run --mode realtime`` path)."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from rascal_reduce.estimation import kalman, stream
from rascal_reduce.estimation import realtime as rt
from rascal_reduce.estimation.filtering import MAX_BLIND_SAMPLES
from rascal_reduce.physics import mbc


def _model() -> rt.AxisModel:
    F0, Q0 = kalman.jerk_model(1e-3, 2000.0)
    R = np.array([[3e-7, -2e-4, 0, 0], [-2e-4, 0.35, 0, 0], [0, 0, 8e-8, 0],
                  [0, 0, 0, 1e-5]])
    return rt.AxisModel(F0, Q0, R, (rt.ErrorBand(12.0, 0.02, 1.0, -3.9e-4),))


def _data(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = np.arange(n) * 1e-3
    beta = 0.05 * np.cos(27 * t)
    z = np.column_stack([beta + rng.normal(0, 5e-4, n), -0.05 * 729 * np.cos(27 * t)
                         + rng.normal(0, 0.6, n), beta + rng.normal(0, 3e-4, n),
                         np.full(n, np.nan)])
    z[rng.random(n) < 0.5, 2] = np.nan
    z[300:315] = np.nan  # 15 rows without anything: predictions
    z[700:760] = np.nan  # 60: a break after 20
    age = np.where(np.isfinite(z[:, 2]), rng.uniform(0, 1e-3, n), np.nan)
    return z, age


#: the fixture's laser: every other row on average (its nominal period, 2 rows)
PERIOD_S = 2e-3


def _upd(P, H, R):
    """One measurement update of P (Joseph form), written out."""
    K = P @ H.T @ np.linalg.inv(H @ P @ H.T + R)
    IKH = np.eye(P.shape[0]) - K @ H
    return IKH @ P @ IKH.T + K @ R @ K.T


def _chain(m, age_s, pseudo, p=2, dt_s=1e-3):
    """The a-priori P of each phase (est. 13.2b), by running the time-varying Riccati
    recursion on the nominal pattern (the pseudo rows at every row, the laser at age
    ``age_s`` every ``p`` rows) until it repeats, then j rows on; the last phase the
    pseudo rows' own limit."""
    F, Q, H = rt.augmented(m, dt_s)
    sB = np.array([pseudo, pseudo, False, False])
    sL = sB | np.array([False, False, True, False])
    HL, RL = rt.aged(H, age_s)[sL], m.R[np.ix_(sL, sL)]
    HB, RB = H[sB], m.R[np.ix_(sB, sB)]

    def row(P, h, r):
        return F @ (_upd(P, h, r) if h.shape[0] else P) @ F.T + Q

    P = np.eye(F.shape[0]) * 1e-2
    for _ in range(20000):  # a priori at the row after a laser row
        P_old = P
        for _ in range(p - 1):
            P = row(P, HB, RB)
        P = row(P, HL, RL)
        if np.abs(P - P_old).max() <= 1e-15 * np.abs(P).max():
            break
    chain = {1: P}
    for j in range(2, stream.PHASES):
        chain[j] = row(chain[j - 1], HB, RB)
    if pseudo:
        P = np.eye(F.shape[0]) * 1e-2
        for _ in range(20000):
            P_old, P = P, row(P, HB, RB)
            if np.abs(P - P_old).max() <= 1e-15 * np.abs(P).max():
                break
        chain[stream.PHASES] = P
    else:
        chain[stream.PHASES] = row(chain[stream.PHASES - 1], HB, RB)
    return chain


def _definition(m: rt.AxisModel, z: np.ndarray, age: np.ndarray) -> np.ndarray:
    """Row by row: predict ``F x``, update ``x + K (z − H x)`` with the gain of the row's
    a-priori P, its phase's in the nominal pattern (:func:`_chain`: the rows since the
    previous laser row, at the row's age bin; the pattern with the pseudo rows if the row
    has them, else without); after 20 blind rows no estimate, and the next measured row
    starts from :func:`.realtime.restart_states`."""
    F, Q, H = rt.augmented(m, 1e-3)
    d = F.shape[0]
    out = np.full((z.shape[0], d), np.nan)
    x, live, blind, since = np.zeros(d), False, 0, stream.PHASES
    chains = {}
    for i in range(z.shape[0]):
        sel = np.isfinite(z[i])
        phase = min(since + 1, stream.PHASES)
        since = 0 if sel[2] else phase
        if not sel.any():
            blind += 1
            if live and blind <= MAX_BLIND_SAMPLES:
                x = F @ x
                out[i] = x
            else:
                live = False
            continue
        if not live:
            x = rt.restart_states(z[i:i + 1], d)[0]
        blind, live = 0, True
        b = int(np.rint(age[i] / rt.AGE_BIN_S)) if sel[2] else 0
        key = (b, bool(sel[0] and sel[1]))
        if key not in chains:
            chains[key] = _chain(m, b * rt.AGE_BIN_S, key[1])
        P = chains[key][phase]
        Ha = rt.aged(H, b * rt.AGE_BIN_S)[sel]
        K = P @ Ha.T @ np.linalg.inv(Ha @ P @ Ha.T + m.R[np.ix_(sel, sel)])
        xp = F @ x
        x = xp + K @ (z[i, sel] - Ha @ xp)
        out[i] = x
    return out


@pytest.fixture(scope="module")
def defined():
    """The fixture's rows and their definition (computed once: the oracle's Riccati
    recursions run to their limit)."""
    m = _model()
    z, age = _data(1200, 41)
    return m, z, age, _definition(m, z, age)


@pytest.mark.parametrize("cuts", ["whole", "10 rows", "random"])
def test_a_filter_in_any_blocks_is_its_definition(cuts, defined):
    """:func:`.stream.advance` over 1200 rows in one block (the chunked recursion), in
    blocks of 10 (the scan) and in blocks of 1 to 100 rows: the step-by-step definition,
    to 3e-12 of each state's scale (measured 1.0e-12), with the same rows without an
    estimate (the 60-row gap's last 40)."""
    m, z, age, want = defined
    cm = stream.compiled(m, 1e-3, period_s=PERIOD_S, pseudo=True)
    rng = np.random.default_rng(42)
    edges = {"whole": [0, 1200], "10 rows": list(range(0, 1201, 10)),
             "random": sorted({0, 1200, *rng.integers(1, 1200, 25).tolist()})}[cuts]
    c = stream.Carry(np.zeros(cm.d))
    parts = []
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        x, _, c = stream.advance(cm, z[a:b], age[a:b], c, rt.restart_states(z[a:b], cm.d))
        parts.append(x)
    got = np.vstack(parts)
    np.testing.assert_array_equal(np.isnan(got[:, 0]), np.isnan(want[:, 0]))
    assert np.isnan(want[720:760, 0]).all() and np.isfinite(want[700:720, 0]).all()
    ok = np.isfinite(want[:, 0])
    scale = np.abs(want[ok]).max(axis=0)
    assert (np.abs(got[ok] - want[ok]).max(axis=0) <= 3e-12 * scale).all()


#: blade 2's lasers are lost over this span of the fixture's flight, s
LOST_S = (3.0, 13.0)


@pytest.fixture(scope="module")
def captured(tmp_path_factory):
    """A simulated 14-s manoeuvre with timing scatter, blade 2's lasers lost (NaN) from
    3 to 13 s, reduced in the real-time mode; the stream's set-up, the flight, the
    whole-flight estimates that reduction used, and the truth."""
    from rascal_reduce.estimation.reduce import ReduceOptions, reduce_flight
    from rascal_reduce.flightlog.reader import read_flight
    from rascal_reduce.flightlog.writer import FlightWriter
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path
    from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight

    cfg = load_config(shipped_config_path())
    cal = load_calibration(shipped_calibration_path())
    s = simulate_flight(cfg, SimulationOptions(duration_s=14.0, seed=27, scenario="maneuver"))
    t, fields = s.series["/blade/2/laser"]
    ts = (t - t[0]) * 1e-9
    gone = (ts >= LOST_S[0]) & (ts < LOST_S[1])
    series = dict(s.series)
    series["/blade/2/laser"] = (t, {f: np.where(gone, np.nan, v) for f, v in fields.items()})
    path = tmp_path_factory.mktemp("stream") / "f.mcap"
    with FlightWriter(path, encoding="protobuf") as w:
        w.write_segment(series)
    flight = read_flight(path, workers=1)
    got = {}
    whole = stream.whole_flight

    def capture(su, fl, rows):
        got["su"], got["rows"] = su, rows
        got["est"] = whole(su, fl, rows)
        return got["est"]

    mp = pytest.MonkeyPatch()
    mp.setattr(stream, "whole_flight", capture)
    try:
        r = reduce_flight(flight, cfg, cal, ReduceOptions(mode="realtime", workers=1))
    finally:
        mp.undo()
    return got["su"], flight, got["rows"], got["est"], s.truth, r.realtime


def test_the_stream_in_10ms_blocks_is_the_whole_flight(captured):
    """The flight pushed through :class:`.stream.Stream` in blocks of 10 ms, each with
    the samples received in it, against the whole flight as one block: the same rows
    without an estimate; angles within 1e-12 rad, rates 2e-11 rad/s, accelerations
    1e-9 rad/s² (measured 3.2e-13, 7e-12, 3.3e-10, the largest where blade 2 has no
    lasers; the rotor's Ω̇, a second difference of ψ, carries the rounding into the
    accelerations). Since a block sees no sample after its own end,
    the whole flight's estimates are causal too."""
    su, flight, rows, want, _, _ = captured
    s = stream.Stream(su)
    out = [s.push(samples, r) for samples, r in stream.replay(flight, rows, 10_000_000)]
    np.testing.assert_array_equal(np.concatenate([o.t_ns for o in out]), rows)
    started = rows >= su.t_start_ns + int(1e9)
    for k in want.states:
        for axis in ("flap", "lag"):
            got = np.vstack([o.states[k][axis][0] for o in out])
            ref = want.states[k][axis][0]
            np.testing.assert_array_equal(np.isnan(got), np.isnan(ref))
            assert np.isfinite(ref[started]).all()
            for j, tol in enumerate((1e-12, 2e-11, 1e-9)):
                assert np.nanmax(np.abs(got[:, j] - ref[:, j])) <= tol, (k, axis, j)
        th = np.concatenate([o.theta[k][0] for o in out])
        assert np.nanmax(np.abs(th - want.theta[k][0])) <= 1e-12


def test_a_blade_whose_lasers_are_lost_is_estimated_from_its_accelerometers(captured):
    """Blade 2's lasers lost for 10 s: from 0.5 s after the loss to its end, its β and
    ζ from its accelerometers alone, the prior motion the blade ahead's at the same
    azimuth but for the blade's own flap estimate in the lag's known inputs
    (est. 13.5), within 0.028° and 0.040° RMS of the truth (measured 0.023°, 0.034°;
    β 0.025° with the plain jerk model before est. 13.3c, 0.039° for ζ with the blade
    ahead's β; the issue's target 0.05°); θ the other
    blades' swashplate's, within 0.065°
    (measured 0.055°). The other blades' estimates do not suffer: blade 1's β within
    0.0045° (measured 0.0041°). Its source is the other blades' there, its own lasers'
    before, and the summary's ``realtime.lost`` has that one span."""
    su, _, rows, est, truth, _ = captured
    t0 = int(truth.t_ns.iloc[0])
    ts = (rows - t0) * 1e-9
    win = (ts >= LOST_S[0] + 0.5) & (ts < LOST_S[1])
    tt = truth.t_ns.to_numpy()

    def rms_deg(k, axis, col):
        x = est.states[k][axis][0][win, 0] if axis else est.theta[k][0][win]
        ref = np.interp(rows[win], tt, truth[f"{col}_{k}"].to_numpy(float))
        assert np.isfinite(x).all()
        return float(np.degrees(np.sqrt(np.mean((x - ref) ** 2))))

    # where the prior and θ came from (the outputs' theta_source and laser_status): the
    # other blades' through the loss, blade 2's own lasers before it
    from rascal_reduce.estimation.rebuild import SRC_EXTRAP, SRC_LASER, SRC_REBUILT
    assert (est.source[2][win] == SRC_REBUILT).all()
    before = (ts > 1.5) & (ts < LOST_S[0])
    assert np.isin(est.source[2][before], (SRC_LASER, SRC_EXTRAP)).all()
    # the summary's span (realtime.lost): from two laser periods after the last sample
    # before the loss (the track stale; measured 5.0 ms after the loss) to its end, and
    # nothing else
    from rascal_reduce.estimation.reduce import lost_spans

    [span] = lost_spans(est, int(rows[0]), su.t_start_ns, su.dt_s)
    t_first = (int(rows[0]) - t0) * 1e-9
    assert (span["blade"], span["sensor"]) == (2, "laser")
    assert 0 < span["from_s"] + t_first - LOST_S[0] <= 3 * PERIOD_S + 1e-3
    assert abs(span["to_s"] + t_first - LOST_S[1]) <= PERIOD_S + 1e-3
    assert rms_deg(2, "flap", "beta") <= 0.028
    assert rms_deg(2, "lag", "zeta") <= 0.040
    assert rms_deg(2, None, "theta") <= 0.065
    assert rms_deg(1, "flap", "beta") <= 0.0045


def test_repeats_counts_exact_repeats_across_blocks():
    """:func:`.stream.repeats`: per column, how many samples in a row have read the very
    value of the one before, the count carried from one block into the next (a run that
    spans the cut counts on); NaN never repeats."""
    x = np.array([[1.0, 5.0], [1.0, 5.0], [1.0, 6.0], [2.0, 6.0], [2.0, np.nan],
                  [2.0, np.nan], [2.0, 7.0]])
    want = np.array([[0, 0], [1, 1], [2, 0], [0, 1], [1, 0], [2, 0], [3, 0]], float)
    got, last = stream.repeats(x, None, None)
    np.testing.assert_array_equal(got, want)
    a, la = stream.repeats(x[:4], None, None)
    b, _ = stream.repeats(x[4:], la, a[-1])
    np.testing.assert_array_equal(np.vstack([a, b]), want)
    np.testing.assert_array_equal(last, x[-1])


def test_a_quantised_channel_is_not_stuck_and_a_frozen_one_is():
    """A 16-bit accelerometer channel whose noise is 0.4 counts, on a still blade: 57 %
    of its samples repeat the one before, and healthy runs reach 30. With the fixed
    minimum of 8 repeats it would be lost 2408 times in 40 s; with the run scaled to its
    repeat share (pⁿ ≤ 10⁻⁹, :func:`.stream.stuck_runs`) never, and a freeze is still
    found, after 38 samples (the least n with 0.574ⁿ ≤ 10⁻⁹). Cut into any blocks, the
    flags are the same (integer counts carried)."""
    rng = np.random.default_rng(5)
    n, step = 60_000, 0.015
    t = np.arange(n) * 1e-3
    x = np.round((0.02 * np.sin(2 * np.pi * 0.3 * t) + rng.normal(0, 0.4 * step, n))
                 / step) * step
    x[40_000:45_000] = x[40_000]  # frozen at its last value
    x = x[:, None]
    runs, _ = stream.repeats(x, None, None)
    assert 0.5 < (runs[:40_000] >= 1).mean() < 0.65
    assert (runs[:40_000] >= stream.STUCK_REPEATS_ACCEL).sum() > 1000  # the fixed minimum
    flags, _ = stream.stuck(x, None, stream.STUCK_REPEATS_ACCEL)
    assert not flags[:40_000].any()
    first = int(np.flatnonzero(flags[40_000:45_000, 0])[0])
    assert first == 38 and flags[40_000 + first:45_000].all()
    # a float channel keeps the minimum
    f = rng.normal(size=(3000, 1))
    f[1000:1100] = f[1000]
    got, _ = stream.stuck(f, None, stream.STUCK_REPEATS_ACCEL)
    assert np.flatnonzero(got[:, 0])[0] == 1000 + stream.STUCK_REPEATS_ACCEL
    # any cutting, the same flags
    cuts = sorted({0, n, *rng.integers(1, n, 40).tolist()})
    carry, parts = None, []
    for a, b in zip(cuts[:-1], cuts[1:], strict=True):
        fl, carry = stream.stuck(x[a:b], carry, stream.STUCK_REPEATS_ACCEL)
        parts.append(fl)
    np.testing.assert_array_equal(np.vstack(parts), flags)


def test_the_swashplate_gives_a_blade_its_theta_from_the_others():
    """θ_j = θ₀ + θ₁c cos ψ_j + θ₁s sin ψ_j on four blades (coefficients varying in
    time): blade 2's θ and θ̇ from blades 1, 3 and 4 exactly (1e-12); every blade's at
    once (:func:`.stream.swashplates`) each blade's alone; with only two of them, none."""
    rng = np.random.default_rng(3)
    n = 500
    psi = np.cumsum(np.full(n, 27e-3))
    psi_k = np.column_stack([psi + j * np.pi / 2 for j in range(4)])
    c = rng.normal(size=(n, 3, 2))
    basis = np.stack([np.ones((n, 4)), np.cos(psi_k), np.sin(psi_k)], axis=2)
    theta = np.einsum("nji,nic->njc", basis, c)
    truth = theta[:, 1].copy()
    theta[:, 1] = np.nan
    got = stream.swashplates(psi_k, theta)[:, 1]
    np.testing.assert_allclose(got, truth, atol=1e-12)
    # every blade's at once is each blade's alone (mbc.rebuild_blade)
    full = np.einsum("nji,nic->njc", basis, c)
    every = stream.swashplates(psi_k, full)
    for k in range(1, 5):
        one = np.column_stack([mbc.rebuild_blade(full[:, :, j], psi_k, k) for j in (0, 1)])
        np.testing.assert_allclose(every[:, k - 1], one, rtol=0, atol=1e-14)
    theta[:, 3] = np.nan
    assert np.isnan(stream.swashplates(psi_k, theta)[:, 1]).all()


def test_a_frozen_laser_is_lost_after_four_repeats(captured):
    """Blade 1's lasers frozen at one sample's distances, after 3 s of their healthy
    samples (which never repeat: the minimum run holds): the next three samples are
    still used (the detector's latency), the fourth repeat and all after it are lost."""
    from dataclasses import replace

    su, flight, rows, _, _, _ = captured
    td = flight.topics["/blade/1/laser"]
    a = int(np.searchsorted(td.t_ns, rows[3000]))
    t = td.t_ns[a:a + 60]
    fields = {f: td.fields[f][a:a + 60].copy() for f in ("d1", "d2", "d3")}
    for v in fields.values():
        v[20:] = v[20]
    st = stream.start(su)
    r0 = rows[rows < t[0]]
    past = {"/blade/1/laser": (td.t_ns[:a], {f: td.fields[f][:a] for f in ("d1", "d2", "d3")})}
    before = stream._laser_rows(su, st, past, r0)[1]
    st = replace(st, blades={**st.blades, 1: replace(st.blades[1], laser_rep=before.rep)})
    r = rows[(rows >= t[0]) & (rows <= t[-1] + 2_000_000)]
    las = stream._laser_rows(su, st, {"/blade/1/laser": (t, fields)}, r)[1]
    at = np.searchsorted(r, t)  # the row each sample reaches
    np.testing.assert_array_equal(np.isfinite(las.either[at, 0]),
                                  np.arange(t.size) < 24)


def test_the_summary_names_each_identification(captured):
    """``summary.json`` ``realtime`` (docs/outputs.md): the first estimate 1 s after the
    first row; on a 14-s flight the windows 0–1.5, 0–3 and 0–6 s, each applying a
    quarter of its window after its end (0.5 s at least: its allowance), with the wall
    time it took and whether that was within the allowance; each with its bands per
    blade and axis, every band's frequency above 2.5/rev and below half the grid's
    rate."""
    su, _, rows, _, _, doc = captured
    assert doc["first_estimate_s"] == pytest.approx(1.0)
    assert [d["window_s"] for d in doc["identifications"]] == [[0, 1.5], [0, 3], [0, 6]]
    # each a quarter of its window after its end (at least 0.5 s): the time to compute it
    # (the 12-s window's would be ready after the flight: not computed)
    assert [d["applies_from_s"] for d in doc["identifications"]] == [2.0, 3.75, 7.5]
    assert all(d["compute_s"] > 0 for d in doc["identifications"])
    assert [d["allowance_s"] for d in doc["identifications"]] == [0.5, 0.75, 1.5]
    assert all(d["within_allowance"] == (d["compute_s"] <= d["allowance_s"])
               for d in doc["identifications"])
    rev_hz = su.cfg.rotor.nominal_speed_rad_s / (2 * np.pi)
    for d in doc["identifications"]:
        # the σ scales of est. 13.3b: per blade and axis, α's, α̇'s and α̈'s, at least 1
        assert sorted(d["sigma_scale"]) == ["1", "2", "3", "4"]
        assert all(len(v) == 3 and min(v) >= 1.0 for axes in d["sigma_scale"].values()
                   for v in axes.values())
        assert sorted(d["bands"]) == ["1", "2", "3", "4"]
        for axes in d["bands"].values():
            for bands in axes.values():
                assert all(2.4 * rev_hz < b["freq_hz"] < 0.5 / su.dt_s for b in bands)


def test_an_identifications_sigma_scale_scales_its_sigma_alone(captured):
    """Each identification's σ scales (est. 13.3b) multiply its axis filters' 1-σ of
    (α, α̇, α̈) from its time on, blade by blade and axis by axis, and leave the states
    (bit for bit) and every other σ as they were: the fixture's flight to 4.5 s (two
    identifications) with scales of 1 and with distinct ones."""
    su, flight, rows, _, _, _ = captured
    rows = rows[rows <= rows[0] + 4_500_000_000]
    plain = replace(su, idents=tuple(replace(i, sigma_scale={}) for i in su.idents))
    scales = {k: {a: (1.5 + k, 2.0 + j, 3.0 + k + j) for j, a in enumerate(("flap", "lag"))}
              for k in range(1, su.cfg.n_blades + 1)}
    scaled = replace(su, idents=tuple(replace(i, sigma_scale=scales) for i in su.idents))
    a, b = stream.whole_flight(plain, flight, rows), stream.whole_flight(scaled, flight, rows)
    on = rows >= su.ident_t_ns[0]
    assert on.any() and not on.all()
    for k in a.states:
        np.testing.assert_array_equal(a.theta[k][1], b.theta[k][1])
        for axis in ("flap", "lag"):
            np.testing.assert_array_equal(a.states[k][axis][0], b.states[k][axis][0])
            sa, sb = a.states[k][axis][1], b.states[k][axis][1]
            np.testing.assert_array_equal(sa[~on], sb[~on])  # the tracks' before it
            np.testing.assert_allclose(sb[on], sa[on] * np.array(scales[k][axis]),
                                       rtol=1e-15)


def test_the_whole_flight_in_long_blocks_is_the_same(captured):
    """``whole_flight`` steps through a flight in blocks of ``WHOLE_BLOCK_ROWS`` (its
    working arrays a block's): in blocks of 3000 rows it gives the one-block estimates,
    angles within 1e-12 rad and θ and its sources exactly alike in NaN and source."""
    su, flight, rows, want, _, _ = captured
    got = stream.whole_flight(su, flight, rows, block_rows=3000)
    np.testing.assert_array_equal(got.t_ns, rows)
    for k in want.states:
        for axis in ("flap", "lag"):
            a, b = got.states[k][axis][0], want.states[k][axis][0]
            np.testing.assert_array_equal(np.isnan(a), np.isnan(b))
            assert np.nanmax(np.abs(a[:, 0] - b[:, 0])) <= 1e-12
        np.testing.assert_array_equal(got.source[k], want.source[k])
        assert np.nanmax(np.abs(got.theta[k][0] - want.theta[k][0])) <= 1e-12


def test_the_channels_at_a_row_are_its_newest_readings():
    """:func:`.stream._channels`: at each row, the valid channels of the newest reading at
    or before it, none once that reading is more than three periods old; before the
    block's first reading, the carried one's."""
    t = np.array([10, 20, 30], np.int64)
    ok = np.array([[1, 1, 1, 1], [1, 0, 1, 1], [0, 0, 0, 0]], bool)
    rows = np.array([5, 10, 25, 30, 59, 61], np.int64)
    got = stream._channels(rows, t, ok, (0, np.array([1, 1, 0, 0], bool)), 10.0)
    np.testing.assert_array_equal(got, [2, 4, 3, 0, 0, 0])
    got = stream._channels(rows, t[:2], ok[:2], None, 10.0)
    np.testing.assert_array_equal(got, [0, 4, 3, 3, 0, 0])


def test_theta_through_the_swashplate_beats_each_laser(captured):
    """θ through the swashplate's multi-blade coordinates (est. 13.5b): blades 1, 3 and 4,
    whose lasers are there, from 2 s to the end, within 0.0036° RMS of the truth
    (measured 0.0033°, 0.0031°, 0.0031°; 0.0035°, 0.0034°, 0.0034° with the plain jerk
    tracks before 13.5c), where each blade's own laser samples err by about 0.011° (the
    acceptance flights: a1 0.0112° to 0.0066°)."""
    su, _, rows, est, truth, _ = captured
    ts = (rows - int(truth.t_ns.iloc[0])) * 1e-9
    win = (ts >= 2.0) & (ts < ts[-1] - 0.5)
    tt = truth.t_ns.to_numpy()
    for k in (1, 3, 4):
        ref = np.interp(rows[win], tt, truth[f"theta_{k}"].to_numpy(float))
        err = float(np.degrees(np.sqrt(np.mean((est.theta[k][0][win] - ref) ** 2))))
        assert err <= 0.0036


@pytest.mark.parametrize("N", [3, 4, 5])
def test_the_multi_blade_basis_is_square_and_its_derivative_is_exact(N):
    """:func:`.stream.mbc_basis` for 3, 4 and 5 blades: invertible, the collective and
    the 1/rev pair first; its ψ-derivative equals the basis's central difference (1e-8)."""
    psi = np.linspace(0, 7, 50)
    psi_k = psi[:, None] + 2 * np.pi * np.arange(N) / N
    B, dB = stream.mbc_basis(psi_k)
    assert B.shape == (50, N, N)
    np.testing.assert_allclose(np.linalg.inv(B) @ B, np.broadcast_to(np.eye(N), B.shape),
                               atol=1e-12)
    np.testing.assert_allclose(B[:, :, 1], np.cos(psi_k))
    h = 1e-6
    num = (stream.mbc_basis(psi_k + h)[0] - stream.mbc_basis(psi_k - h)[0]) / (2 * h)
    np.testing.assert_allclose(dB, num, atol=1e-8)


def _filterpy(F, Q, rows, x0, P0):
    """filterpy's time-varying KalmanFilter over ``rows``: per row ``(z, H, R)`` or
    None (a prediction); the a-posteriori states (n, d)."""
    from filterpy.kalman import KalmanFilter

    kf = KalmanFilter(dim_x=F.shape[0], dim_z=1)
    kf.F, kf.Q, kf.x, kf.P = F, Q, x0.copy(), P0.copy()  # 1-D x (filterpy 2.0)
    out = []
    for r in rows:
        kf.predict()
        if r is not None:
            z, H, R = r
            kf.dim_z = z.size
            kf.update(z, R=R, H=H)
        out.append(kf.x.copy())
    return np.array(out)


def test_periodic_gains_are_the_time_varying_filter_on_its_pattern():
    """A laser every other row and the pseudo rows at every row (a1's pattern): the
    constant gains of each phase (est. 13.2b) are the time-varying Kalman filter's limit
    on that pattern, so once filterpy's KalmanFilter has settled the two agree to 1e-9
    of each state's scale (measured 2.3e-12)."""
    m = _model()
    n = 3000
    rng = np.random.default_rng(7)
    t = np.arange(n) * 1e-3
    beta = 0.05 * np.cos(27 * t)
    z = np.column_stack([beta + rng.normal(0, 5e-4, n), -0.05 * 729 * np.cos(27 * t)
                         + rng.normal(0, 0.6, n), beta + rng.normal(0, 3e-4, n),
                         np.full(n, np.nan)])
    z[1::2, 2] = np.nan
    age = np.where(np.isfinite(z[:, 2]), 0.0, np.nan)
    cm = stream.compiled(m, 1e-3, period_s=2e-3, pseudo=True)
    got, _, _ = stream.advance(cm, z, age, stream.Carry(np.zeros(cm.d)),
                               rt.restart_states(z, cm.d))
    F, Q, H = rt.augmented(m, 1e-3)
    rows = []
    for i in range(n):
        sel = np.isfinite(z[i])
        rows.append((z[i, sel], H[sel], m.R[np.ix_(sel, sel)]))
    want = _filterpy(F, Q, rows, got[0], np.eye(cm.d))
    late = slice(1500, None)
    scale = np.abs(want[late]).max(axis=0)
    assert (np.abs(got[late] - want[late]).max(axis=0) <= 1e-9 * scale).all()


def test_a_laser_at_the_grid_rate_with_timing_scatter_stays_stable():
    """a2's pattern: the laser at the grid's own rate (263 Hz), stamped near the rows
    with a scatter of ±2 steps of 127 µs, so that a row often gets two samples (the
    newest kept) and the next none: 24 % of the rows. With the gain of each phase (est.
    13.2b) the laser's track errs by 1.13 times filterpy's time-varying filter on the
    same rows; with the every-row steady-state gain at every laser row (the gains
    before), by 1.99 times."""
    dt = 1 / 263.0
    n = 6000
    rng = np.random.default_rng(11)
    t_rows = np.arange(n) * dt
    t_s = t_rows + rng.integers(-2, 3, n) * 1.27e-4  # the sampler's quantised scatter
    theta = lambda t: 0.1 + 0.14 * np.cos(27 * t + 0.3) + 0.01 * np.sin(54 * t)  # noqa: E731
    sigma = 1.36e-4
    rows_ns = np.rint(t_rows * 1e9).astype(np.int64)
    s_ns = np.sort(np.rint(t_s * 1e9).astype(np.int64))
    held, age = rt.held(s_ns, theta(s_ns * 1e-9) + rng.normal(0, sigma, n), rows_ns,
                        dt * 1e9)
    assert 0.2 < np.isnan(held[200:]).mean() < 0.3  # rows without a sample
    F0, Q0 = kalman.jerk_model(dt, 3.16e5)
    R = np.full((4, 4), np.inf)
    R[2, 2] = sigma**2
    m = rt.AxisModel(F0, Q0, R)
    z = np.full((n, 4), np.nan)
    z[:, 2] = held
    cm = stream.compiled(m, dt, rt.TRACK_BIN_S, period_s=dt)
    got, _, _ = stream.advance(cm, z, age, stream.Carry(np.zeros(3)), rt.restart_states(z, 3))
    F, Q, H = rt.augmented(m, dt)
    b = np.rint(np.nan_to_num(age) / rt.TRACK_BIN_S) * rt.TRACK_BIN_S
    rows = [None if np.isnan(held[i]) else
            (held[i:i + 1], rt.aged(H, b[i])[2:3], R[2:3, 2:3]) for i in range(n)]
    first = int(np.flatnonzero(np.isfinite(held))[0])
    x0 = np.array([held[first], 0.0, 0.0])
    want = _filterpy(F, Q, rows[first + 1:], x0, np.diag([sigma**2, 1.0, 1e4]))
    truth = theta(t_rows[first + 1:])
    keep = slice(200, None)
    e_kf = np.sqrt(np.mean((want[keep, 0] - truth[keep]) ** 2))
    e_got = np.sqrt(np.mean((got[first + 1:][keep, 0] - truth[keep]) ** 2))
    assert e_got <= 1.2 * e_kf
    # the every-row steady state at each laser row's age bin, as before
    x, old, gains = x0.copy(), [], {}
    for i in range(first + 1, n):
        x = F @ x
        if np.isfinite(held[i]):
            if b[i] not in gains:
                Ha = rt.aged(H, b[i])[2:3]
                gains[b[i]] = (Ha, kalman.filter_steady_state(F, Q, Ha, R[2:3, 2:3])[0])
            Ha, K = gains[b[i]]
            x = x + K @ (held[i:i + 1] - Ha @ x)
        old.append(x[0])
    e_old = np.sqrt(np.nanmean((np.array(old)[keep] - truth[keep]) ** 2))
    assert e_old >= 1.8 * e_kf


def test_a_long_block_is_short_blocks_with_every_identified_model(captured):
    """Every identified axis model of the fixture's flight, over 4000 rows in one block
    (the chunked recursion, :func:`.stream._chunked`) and in blocks of 10 (the scan):
    within 1e-13 of each state's scale (measured 2.7e-14; the modal segmented recursion
    it replaced, 3.0e-12, and 1.4e-8 rad/s² against the stream on a 2.5-minute flight)."""
    su = captured[0]
    z, age = _data(4000, 43)
    for ax in su.axes:
        for k in ax:
            for a in ("flap", "lag"):
                cm = ax[k][a]
                c0 = stream.Carry(np.zeros(cm.d))
                xr = rt.restart_states(z, cm.d)
                one, _, _ = stream.advance(cm, z, age, c0, xr)
                parts, c = [], c0
                for j in range(0, len(z), 10):
                    x, _, c = stream.advance(cm, z[j:j + 10], age[j:j + 10], c, xr[j:j + 10])
                    parts.append(x)
                ten = np.vstack(parts)
                np.testing.assert_array_equal(np.isnan(one), np.isnan(ten))
                ok = np.isfinite(one[:, 0])
                scale = np.abs(ten[ok]).max(axis=0)
                assert (np.abs(one[ok] - ten[ok]).max(axis=0) <= 1e-13 * scale).all()


def test_every_blade_calibrated_at_once_is_each_alone():
    """The stream calibrates every blade's lasers in one pass (``stream._calibrated``):
    its angles inside the hangar grid and within the extrapolation margin equal
    ``calibration.apply_calibration``'s, blade by blade, for samples inside the grid,
    in its margin, beyond the distance envelope, invalid and lost, the blades
    interleaved, one blade's equations of a lower order than the others'."""
    from dataclasses import replace

    from rascal_reduce.physics import calibration as cal_mod
    from rascal_reduce.physics.calibration import load_calibration, shipped_calibration_path
    from rascal_reduce.physics.config import load_config, shipped_config_path

    cfg = load_config(shipped_config_path())
    cal = load_calibration(shipped_calibration_path())
    rng = np.random.default_rng(27)
    b3 = cal.blades[3]
    d_fit = b3.mean_m + rng.uniform(-1, 1, (400, 3)) * (b3.d_max_m - b3.d_min_m) / 2
    low = cal_mod.fit_blade(3, cal_mod.evaluate(b3, d_fit), d_fit, order=2)
    cal = replace(cal, blades={**cal.blades, 3: low})
    tab = stream.laser_tables(cal)
    assert tab.blades == (1, 2, 3, 4) and low.angles["beta"].order == 2
    assert max(f.order for f in cal.blades[1].angles.values()) > 2
    lo, hi = cfg.lasers.laser_min_m, cfg.lasers.laser_max_m
    n = 3000
    j = rng.integers(0, 4, n)
    d = np.empty((n, 3))
    for b, k in enumerate(tab.blades):
        bc = cal.blades[k]
        span = bc.d_max_m - bc.d_min_m
        at = j == b
        d[at] = bc.d_min_m - 0.3 * span + rng.uniform(0, 1.6, (at.sum(), 3)) * span
    d[rng.random(n) < 0.03, 1] = np.nan  # a lost reflection
    d[rng.random(n) < 0.03, 2] = lo - 0.01  # below the valid window
    grid, margin = stream._calibrated(tab, d, j, lo, hi)
    kinds = np.zeros(3, int)
    for b, k in enumerate(tab.blades):
        at = j == b
        la = cal_mod.apply_calibration(cal.blades[k], d[at], lo, hi)
        want_grid = np.column_stack([la.beta, la.zeta, la.theta])
        want_margin = np.where(la.in_margin()[:, None], la.extrapolated, np.nan)
        np.testing.assert_allclose(grid[at], want_grid, rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(margin[at], want_margin, rtol=1e-12, atol=1e-15)
        kinds += [np.isfinite(want_grid[:, 0]).sum(), np.isfinite(want_margin[:, 0]).sum(),
                  (np.isnan(want_grid[:, 0]) & np.isnan(want_margin[:, 0])).sum()]
    assert (kinds > 100).all()  # every kind of sample met: in the grid, its margin, neither


def test_the_multi_blade_basis_is_orthogonal_at_the_icds_azimuths():
    """θ's multi-blade coordinates are solved as ``(BᵀB)⁻¹ Bᵀ θ`` with ``BᵀB`` diagonal
    (``stream.mbc_weights``): the invariant, for 2 to 7 blades at random azimuths, and
    the coordinates equal numpy's solve of the square basis."""
    rng = np.random.default_rng(19)
    for N in range(2, 8):
        psi = rng.uniform(0, 2 * np.pi, 50)
        psi_k = psi[:, None] + np.arange(N) * 2 * np.pi / N
        B, _ = stream.mbc_basis(psi_k)
        BtB = np.einsum("nki,nkj->nij", B, B)
        np.testing.assert_allclose(BtB, np.broadcast_to(np.diag(1 / stream.mbc_weights(N)),
                                                        BtB.shape), atol=1e-12)
        th = rng.normal(size=(50, N))
        c = np.einsum("nkj,nk->nj", B, th) * stream.mbc_weights(N)
        np.testing.assert_allclose(c, np.linalg.solve(B, th[..., None])[..., 0], atol=1e-12)


def _burst_flight(flight, length_s: float):
    """``flight`` with an impact burst on blade 1's f2 from 8 s for ``length_s`` (ringing
    below 50 Hz, 300 m/s² RMS, clipped at the 500 m/s² rail), and its first sample's
    time."""
    from dataclasses import replace as dc_replace

    from scipy import signal

    topic = "/blade/1/accel"
    td = flight.topics[topic]
    ts = (td.t_ns - td.t_ns[0]) * 1e-9
    burst = (ts >= 8.0) & (ts < 8.0 + length_s)
    rng = np.random.default_rng(52)
    ring = signal.sosfilt(signal.butter(4, 50.0, fs=1000.0, output="sos"),
                          rng.normal(0, 1, burst.sum()))  # the impact rings below 50 Hz
    f2 = td.fields["f2"].copy()
    f2[burst] = np.clip(f2[burst] + 300 * ring / ring.std(), -500, 500)
    return (dc_replace(flight, topics={**flight.topics,
                                       topic: dc_replace(td, fields={**td.fields, "f2": f2})}),
            int(td.t_ns[burst][0]))


def test_an_impact_burst_below_the_rail_is_gated_out(captured, monkeypatch):
    """An impact burst on blade 1's f2 (0.09 s ringing below 50 Hz, 300 m/s² RMS, clipped
    at the 500 m/s² rail, so that the range test keeps most of it), pushed through the
    stream with the clean flight's set-up. Blade 1's flap pseudo-measurements are gated
    out against its fresh laser track (est. 13.5), so its β over the burst and the 0.2 s
    after it stays within 0.0035° RMS of the truth (measured 0.0032°); without the gate
    the same stream errs by 0.033° or more (measured 0.037°; 0.052° with the plain jerk
    model before est. 13.3c, whose larger density followed the burst further). No channel
    is read the other way (on this short burst even without the reversal test's hold;
    the next test needs it). Before the burst the estimates are the clean flight's
    exactly: the stream is causal."""
    su, flight, rows, clean, truth, _ = captured
    hit, t_b = _burst_flight(flight, 0.09)
    during = (rows >= t_b) & (rows < t_b + int(0.29e9))
    ref = np.interp(rows[during], truth.t_ns.to_numpy(), truth["beta_1"].to_numpy(float))

    def beta_err(est):
        return float(np.degrees(np.sqrt(np.mean((est.states[1]["flap"][0][during, 0] - ref)
                                                ** 2))))

    gated = stream.whole_flight(su, hit, rows)
    assert not any(v.any() for v in gated.reversed.values())  # no flip explains a burst
    before = rows < t_b
    np.testing.assert_array_equal(gated.states[1]["flap"][0][before],
                                  clean.states[1]["flap"][0][before])
    assert beta_err(gated) <= 0.0035
    monkeypatch.setattr(stream.rt, "GATE_SIGMAS", np.inf)
    assert beta_err(stream.whole_flight(su, hit, rows)) >= 0.033


def test_a_long_impact_burst_turns_no_channel(captured, monkeypatch):
    """The same burst for 0.25 s: no channel is read the other way, because no flip
    explains it for ``REVERSED_HOLD_S`` (est. 13.5). Without the hold, the CUSUM and
    the gate condition alone turn blade 1's f2 (measured)."""
    su, flight, rows, _, _, _ = captured
    hit, _ = _burst_flight(flight, 0.25)
    assert not any(v.any() for v in stream.whole_flight(su, hit, rows).reversed.values())
    monkeypatch.setattr(stream.rt, "REVERSED_HOLD_S", 0.0)
    turned = stream.whole_flight(su, hit, rows).reversed
    f2 = 1 << stream.CHANNELS.index("f2")
    assert (turned[1] == f2).any() and np.isin(turned[1], (0, f2)).all()
    assert not any(turned[k].any() for k in (2, 3, 4))


def _reversed_flight(flight, su, blade: int, channel: str, from_s: float):
    """``flight`` with ``channel`` of ``blade`` reading reversed from ``from_s`` (the
    ICD's reading = k·f + b with k turned negative, b kept: 2b − reading, b the last
    identification's), and the first reversed sample's time."""
    from dataclasses import replace as dc_replace

    topics = dict(flight.topics)
    td = topics[f"/blade/{blade}/accel"]
    ts = (td.t_ns - td.t_ns[0]) * 1e-9
    b = su.idents[-1].errs[blade][channel].bias_m_s2
    x = td.fields[channel]
    topics[f"/blade/{blade}/accel"] = dc_replace(
        td, fields={**td.fields, channel: np.where(ts >= from_s, 2 * b - x, x)})
    return dc_replace(flight, topics=topics), int(td.t_ns[ts >= from_s][0])


#: the reversal test's latency on the fixture's flight, s: at most ``REVERSED_HOLD_S``
#: and a row for a flap channel (measured 20.0 ms), more for a lag one (72 ms)
REVERSAL_LATENCY_S = {"f1": rt.REVERSED_HOLD_S + 1e-3, "l2": 0.08}


@pytest.mark.parametrize("channel", ["f1", "l2"])
def test_an_accelerometer_reversed_in_flight_is_read_the_other_way(captured, channel,
                                                                   monkeypatch):
    """Blade 2's ``channel`` turns reversed at 2.5 s, half a second before its lasers
    are lost for 10 s. The reversal test (est. 13.5) finds it while the lasers are
    fresh, within ``REVERSAL_LATENCY_S``, and from there that channel, and no other, is
    read the other way to the flight's end (through an identification that does not
    know it). Over the loss, the blade's β and ζ from its accelerometers are then the
    clean flight's: within 0.0005° of its RMS errors against the truth (0.0248°,
    0.0341°). Without the test, 0.3° or worse (measured f1: β 8.0°, ζ 4.7°; l2: 0.16°,
    2.4°). The stream cut inside the detection and at odd places gives the same rows read
    reversed and the same estimates."""
    su, flight, rows, clean, truth, _ = captured
    hit, t_on = _reversed_flight(flight, su, 2, channel, 2.5)
    t0 = int(flight.topics["/blade/2/accel"].t_ns[0])
    est = stream.whole_flight(su, hit, rows)
    on = est.reversed[2] == 1 << stream.CHANNELS.index(channel)
    first = int(rows[np.argmax(on)])
    assert on.any() and 0 < (first - t_on) * 1e-9 <= REVERSAL_LATENCY_S[channel]
    assert on[rows >= first].all() and not est.reversed[2][rows < first].any()
    for k in (1, 3, 4):
        assert not est.reversed[k].any()
    from rascal_reduce.estimation.reduce import reversed_spans

    assert reversed_spans(est, t0, su.dt_s) == [{"blade": 2, "channel": channel,
                                        "from_s": round((first - t0) * 1e-9, 6),
                                        "to_s": round((int(rows[-1]) - t0) * 1e-9, 6)}]
    win = (rows >= t0 + int((LOST_S[0] + 0.5) * 1e9)) & (rows < t0 + int(LOST_S[1] * 1e9))
    tt = truth.t_ns.to_numpy()

    def rms_deg(e, axis, col):
        ref = np.interp(rows[win], tt, truth[f"{col}_2"].to_numpy(float))
        return float(np.degrees(np.sqrt(np.mean((e.states[2][axis][0][win, 0] - ref) ** 2))))

    for axis, col in (("flap", "beta"), ("lag", "zeta")):
        assert abs(rms_deg(est, axis, col) - rms_deg(clean, axis, col)) <= 5e-4
    if channel == "l2":  # cut 30 ms after the onset, inside the test, and at odd places
        cut = int(np.searchsorted(rows, t_on + 30_000_000))
        edges = [0, cut, cut + 7, cut + 1000, cut + 3331, rows.size]
        st, parts, prev = stream.start(su), [], None
        for a, b in zip(edges[:-1], edges[1:], strict=True):
            st, part = stream.step(su, st, stream._stamped(hit, prev, int(rows[b - 1])),
                                   rows[a:b])
            parts.append(part)
            prev = int(rows[b - 1])
        cutup = stream._joined(parts)
        np.testing.assert_array_equal(cutup.reversed[2], est.reversed[2])
        for axis in ("flap", "lag"):
            assert np.nanmax(np.abs(cutup.states[2][axis][0][:, 0]
                                    - est.states[2][axis][0][:, 0])) <= 1e-12
    monkeypatch.setattr(stream.rt, "REVERSED_EVIDENCE", np.inf)
    blind = stream.whole_flight(su, hit, rows)
    assert not blind.reversed[2].any()
    assert max(rms_deg(blind, "flap", "beta"), rms_deg(blind, "lag", "zeta")) >= 0.3


def test_blades_of_two_geometries_at_once_are_each_blade_alone(captured):
    """With blade 3's accelerometers at other stations (a per-blade override, ICD
    section 5), the pseudo-measurements of every blade in one pass per geometry
    (``stream._by_geometry``) are each blade's computed alone, to rounding (any readings
    and motion: the passes are row by row)."""
    from dataclasses import replace as dc_replace

    from rascal_reduce.physics.accel_model import BladeMotion

    su, _, _, _, _, _ = captured
    other = dc_replace(su.cfg.accel_for(3), r_f1_m=0.6, r_f2_m=0.95, r_l1_m=0.65,
                       r_l2_m=1.1)
    su2 = dc_replace(su, cfg=dc_replace(su.cfg, blade_accelerometers={3: other}))
    ks, n = [1, 2, 3, 4], 40
    assert [at is None for _, at in stream._by_geometry(su2, ks, n)] == [False, False]
    rng = np.random.default_rng(8)
    K = len(ks)
    m_all = BladeMotion(*(rng.normal(0, 0.1, K * n) for _ in range(7)),
                        27 + rng.normal(0, 0.3, K * n), rng.normal(0, 0.5, K * n),
                        rng.uniform(0, 2 * np.pi, K * n))
    hub = rng.normal(0, 1, (K * n, 3)) + [0, 0, 9.8]
    y = rng.normal(0, 30, (K * n, 4))
    zeros = np.zeros(n)
    acc = {k: (None, zeros) for k in ks}
    las = {k: stream.LaserRows(np.zeros((n, 3)), np.zeros((n, 3)), zeros, zeros, None)
           for k in ks}
    tracks = {k: {a: (np.zeros((n, 3)), np.zeros((n, 1))) for a in stream.AXES} for k in ks}
    r = slice(0, n)
    together = stream._pseudo(su2, ks, r, n, acc, y, (m_all, hub), las, tracks)
    for b, k in enumerate(ks):
        idx = np.arange(b * n, (b + 1) * n)
        alone = stream._pseudo(su2, [k], r, n, acc, y[idx], (m_all.rows(idx), hub[idx]),
                               las, tracks)
        np.testing.assert_allclose(alone, together[2 * b:2 * b + 2], rtol=1e-12, atol=1e-15)


def test_the_axis_filters_read_each_laser_sample_with_its_own_noise(captured):
    """est. 13.2, ``realtime.held_laser_noise``: offline a laser slower than the rows
    enters every row, its variance times the rows per sample (2 here: lasers at 500 Hz
    on a 1-kHz grid); the real-time filter takes each sample once, so its laser row's
    variance is the sample's: the offline noise fit's sample variance
    (``NoiseFit.laser_var``) is the lasers' own tracks' (their noise from the first
    second: two estimates from a few seconds of samples) within 0.72–1.27 times
    (measured 0.76–1.21 over the identifications, blades and axes; before, the rows per
    sample times that), and the extrapolated row is that plus the extrapolation test's
    variance."""
    su = captured[0]
    cal = su.cal
    for i, ident in enumerate(su.axes):
        for k, axes in ident.items():
            for axis, name in (("flap", "beta"), ("lag", "zeta")):
                R = axes[axis].gains.R
                own = su.tracks[k][axis].gains.R[2, 2]
                assert 0.72 <= R[2, 2] / own <= 1.27, (i, k, axis, R[2, 2] / own)
                ext = cal.blades[k].angles[name].extrapolation_rms_rad
                assert R[3, 3] == pytest.approx(R[2, 2] + ext**2, rel=1e-12)
    R = np.diag([1.0, 2.0, 6.0, 100.0])
    got = rt.held_laser_noise(R, 2.0, 0.5)
    np.testing.assert_array_equal(np.diag(got), [1.0, 2.0, 2.0, 2.25])
    assert np.isinf(rt.held_laser_noise(R, 2.0, float("nan"))[3, 3])
    # a sample variance not known (the offline one assumed): the assumed value stays
    np.testing.assert_array_equal(np.diag(rt.held_laser_noise(R, float("nan"), 0.5)),
                                  [1.0, 2.0, 6.0, 6.25])
    assert R[2, 2] == 6.0  # not changed in place


def test_a_blade_without_lasers_where_no_blade_ahead_had_them_takes_its_own_track():
    """est. 13.5, ``stream._ahead``: a pull-up takes every blade's lasers beyond the grid
    at one azimuth, so no blade ahead has a track there either; the blade's own track,
    while it still predicts, is then its prior motion (without one the known inputs,
    and so the pseudo-measurements, would be lost). Where a blade ahead had its lasers,
    its track is taken as before; where nothing predicts, nothing is taken."""
    from types import SimpleNamespace

    N, n, L = 4, 60, 9  # a quarter turn: 9 rows
    su = SimpleNamespace(cfg=SimpleNamespace(n_blades=N, rotor=SimpleNamespace(
        nominal_speed_rad_s=2 * np.pi / (N * L * 1e-3))), dt_s=1e-3)
    assert stream.ahead_rows(su) == L  # type: ignore[arg-type]
    rng = np.random.default_rng(8)
    tracks = {k: {a: (rng.normal(size=(n, 3)), np.ones((n, 3))) for a in stream.ANGLES}
              for k in range(1, N + 1)}
    tracks[1]["flap"][0][50:] = np.nan  # blade 1's own track stops predicting at 50
    fresh = {k: np.ones(n, bool) for k in tracks}
    for k in tracks:
        fresh[k][:55] = False  # every blade's lasers gone at once (none before: NaN)
    fresh[2][30:36] = True  # but blade 2, ahead of blade 1, had them for 6 rows
    st = SimpleNamespace(history={})
    prior, _ = stream._ahead(su, st, tracks, fresh, np.zeros((n, 3)))  # type: ignore[arg-type]
    mine = np.column_stack([tracks[1][a][0] for a in stream.ANGLES])[:, :8]
    ahead = np.column_stack([tracks[2][a][0] for a in stream.ANGLES])[:, :8]
    np.testing.assert_array_equal(prior[1][39:45], ahead[30:36])  # blade 2's, L rows on
    np.testing.assert_array_equal(prior[1][:39], mine[:39])  # its own, predicted
    np.testing.assert_array_equal(prior[1][45:50], mine[45:50])
    assert np.isnan(prior[1][50:55, :3]).all()  # nothing predicts: no flap taken
    np.testing.assert_array_equal(prior[1][50:55, 3:], mine[50:55, 3:])
    np.testing.assert_array_equal(prior[1][55:], mine[55:])  # its own, fresh again


def _top_of_a_pull_up(flight, truth, n_blades: int):
    """``flight`` with every blade's laser samples gone (NaN) while its azimuth is within
    1.2 rad past 90° (44 ms at 27 rad/s), from 2 to 3 s: the lasers of a pull-up's top,
    beyond the calibration at one azimuth on every blade. And the gaps' rows (k: mask
    over ``truth``'s times)."""
    from dataclasses import replace as dc_replace

    from rascal_reduce.physics.frames import blade_azimuth

    tt = truth.t_ns.to_numpy()
    psi = np.unwrap(truth["psi"].to_numpy(float))
    t0 = int(tt[0])

    def gone(t_ns, k):
        ts = (t_ns - t0) * 1e-9
        a = np.mod(blade_azimuth(np.interp(t_ns, tt, psi), k, n_blades) - np.pi / 2,
                   2 * np.pi)
        return (ts >= 2.0) & (ts < 3.0) & (a < 1.2)

    topics = dict(flight.topics)
    for k in range(1, n_blades + 1):
        td = topics[f"/blade/{k}/laser"]
        cut = gone(td.t_ns, k)
        topics[f"/blade/{k}/laser"] = dc_replace(
            td, fields={f: np.where(cut, np.nan, v) for f, v in td.fields.items()})
    return dc_replace(flight, topics=topics), gone


def test_the_lasers_tracks_predict_through_a_gap_every_blade_shares(captured):
    """Every blade's lasers gone for 44 ms at the same azimuth once a revolution (a
    pull-up's top, :func:`_top_of_a_pull_up`): no blade ahead has its lasers there, so
    each blade's prior motion is its own laser track, which predicts on for a quarter
    revolution (``TRACK_HORIZON_REV``, est. 13.5d). Every blade keeps an estimate
    through every gap; with the tracks breaking after ``MAX_BLIND_SAMPLES`` rows, as
    every other filter does, each blade has none for part of each gap (measured 13–18
    rows of 177–208) and starts again from rest. Against the truth, over the gaps β
    within 0.065° and ζ within 0.028° RMS (measured 0.039–0.057° and 0.008–0.024°: the
    accelerometers alone, as for a blade whose lasers are lost, est. 13.6), and over the
    60 rows after each within 0.013° on the blades other than 2, whose lasers are lost
    from 3 s (measured 0.003–0.011°). θ over the gaps, the swashplate's filter fed the
    tracks' predictions, within 0.065° and better than with the tracks breaking (measured
    0.048–0.059° against 0.052–0.067°). The tracks' own σ says nothing beyond
    ``MAX_BLIND_SAMPLES`` rows without a sample: θ's σ is NaN there, finite in the gaps'
    first rows. Cut into blocks inside a gap and at odd places, the stream gives the
    whole flight's estimates (to 1e-12 rad)."""
    from dataclasses import replace as dc_replace

    su, flight, rows, _, truth, _ = captured
    N = su.cfg.n_blades
    hit, gone = _top_of_a_pull_up(flight, truth, N)
    short = dc_replace(su, tracks={k: {a: dc_replace(cm, max_blind=MAX_BLIND_SAMPLES)
                                       for a, cm in ms.items()}
                                   for k, ms in su.tracks.items()})
    est, cut = stream.whole_flight(su, hit, rows), stream.whole_flight(short, hit, rows)
    tt = truth.t_ns.to_numpy()
    for k in range(1, N + 1):
        g = gone(rows, k)
        starts = np.flatnonzero(g & ~np.r_[False, g[:-1]])
        ends = np.flatnonzero(g & ~np.r_[g[1:], False])
        assert len(starts) >= 4
        after = np.zeros(g.size, bool)
        for e in ends:
            after[e + 1:e + 61] = True
        for axis, col in (("flap", "beta"), ("lag", "zeta")):
            ref = np.interp(rows, tt, truth[f"{col}_{k}"].to_numpy(float))
            x = est.states[k][axis][0][:, 0]
            assert np.isfinite(x[g]).all() and np.isnan(cut.states[k][axis][0][g, 0]).sum() >= 10
            e = np.degrees(x - ref)
            assert np.sqrt(np.mean(e[g] ** 2)) <= {"beta": 0.065, "zeta": 0.028}[col], (k, col)
            if k != 2:
                assert np.sqrt(np.mean(e[after] ** 2)) <= 0.013, (k, col)
        truth_th = np.interp(rows, tt, truth[f"theta_{k}"].to_numpy(float))
        th, th_cut = (np.degrees(e.theta[k][0][g] - truth_th[g]) for e in (est, cut))
        assert np.sqrt(np.mean(th**2)) <= min(0.065, np.sqrt(np.mean(th_cut**2))), k
        sig = est.theta[k][1]
        for a, b in zip(starts, ends, strict=True):
            blind = np.arange(b - a + 1)  # rows since the last sample, less one or two
            assert np.isfinite(sig[a:b + 1][blind < MAX_BLIND_SAMPLES - 2]).all()
            assert np.isnan(sig[a:b + 1][blind > MAX_BLIND_SAMPLES + 2]).all()
    # cut into blocks inside a gap and at odd places: the whole flight's estimates
    g1 = np.flatnonzero(gone(rows, 1))
    edges = [0, int(g1[30]), int(g1[30]) + 7, int(g1[-5]), int(g1[-5]) + 1000, rows.size]
    st, parts, prev = stream.start(su), [], None
    for a, b in zip(edges[:-1], edges[1:], strict=True):
        st, part = stream.step(su, st, stream._stamped(hit, prev, int(rows[b - 1])), rows[a:b])
        parts.append(part)
        prev = int(rows[b - 1])
    cutup = stream._joined(parts)
    for k in range(1, N + 1):
        for axis in ("flap", "lag"):
            np.testing.assert_array_equal(np.isnan(cutup.states[k][axis][0]),
                                          np.isnan(est.states[k][axis][0]))
            assert np.nanmax(np.abs(cutup.states[k][axis][0][:, 0]
                                    - est.states[k][axis][0][:, 0])) <= 1e-12
        assert np.nanmax(np.abs(cutup.theta[k][0] - est.theta[k][0])) <= 1e-12
