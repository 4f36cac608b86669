"""Acceptance: the independent flights of ``../shared/acceptance/`` (issue 13).

An independent generator wrote them from the ICD alone; they share no code with the
project. Each case is reduced as a user would: ``calibrate fit`` on its ``hangar.csv``,
then ``run`` with its ``aircraft.toml``, from the CLI. The oracle is the case's own truth
(``truth.parquet``, ``truth.json``), scored by the README's rules (``sim/score.py``):
the truth interpolated linearly onto the reduction's rows, the first and last 2 s and each
blade's fault windows ±1 s left out, angles in degrees RMS, β̈ and ζ̈ in % of the truth's
RMS.

Bounds: the issue's targets, or, where the measurement is well inside a target, about
1.25 times what was measured (``MEASURED``), so that a regression shows. Where a target is
not met, the bound is the measurement's and ``OPEN`` says why; ``docs/accuracy.md`` has
the analysis. The figures are those of the flights as written again on 2026-12-24 (the
acceptance README, "Revisions").
"""

from __future__ import annotations

import json
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rascal_reduce.estimation.reduce import OFFLINE_CUTOFF_PER_REV
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.physics.calibration import load_calibration
from rascal_reduce.physics.config import load_config
from rascal_reduce.sim.floors import Floors, floors
from rascal_reduce.sim.score import Score, score_folder, sigma_calibration

ACCEPTANCE = Path(__file__).resolve().parents[2] / "shared" / "acceptance"
CASES = ("a1-maneuver", "a2-rascal263-protobuf", "a3-hover")

#: the issue's targets: deg for angles, rad/s for rates, % for accelerations
TARGETS = {"beta": 0.005, "zeta": 0.005, "theta": 0.005, "beta_dot": 0.003,
           "zeta_dot": 0.002, "beta_ddot": 2.0, "zeta_ddot": 8.0}
#: the worst blade measured per case and state, and its bound (about 1.25×, or the target)
MEASURED = {
    "a1-maneuver": {"beta": 0.0029, "zeta": 0.0020, "theta": 0.0027, "beta_dot": 0.0018,
                    "zeta_dot": 0.00066, "beta_ddot": 0.75, "zeta_ddot": 1.21},
    "a2-rascal263-protobuf": {"beta": 0.0038, "zeta": 0.0031, "theta": 0.0034,
                              "beta_dot": 0.0024, "zeta_dot": 0.0010, "beta_ddot": 0.67,
                              "zeta_ddot": 1.97},
    "a3-hover": {"beta": 0.0029, "zeta": 0.0021, "theta": 0.0031, "beta_dot": 0.0016,
                 "zeta_dot": 0.00074, "beta_ddot": 3.01, "zeta_ddot": 9.45},
}
#: targets not met, and why. The kind names the floor (sim/floors.py) that the target is
#: read against: "rigid_band", the best linear estimate with the accelerometers in the
#: rigid-blade band (lasers everywhere), or "all_bands", with them at every frequency (an
#: estimator that models the elastic modes), where that floor is above the target, so
#: that no estimator of the class meets it; or "estimator", where the rigid-band floor is
#: below the target, so that the filter, not the sensors, falls short (issue 24, part 2).
#: docs/accuracy.md, "Floors"
OPEN = {
    ("a3-hover", "beta_ddot"): (
        "rigid_band", "2.7 % of blade 4's β̈ RMS lies between 2.5 and 3/rev, under the flap "
        "pair's elastic mode at 2.78/rev (20–80× their noise there); the lasers' SNR there "
        "is about 1"),
    ("a3-hover", "zeta_ddot"): (
        "estimator", "blade 1's rigid-band floor is 7.77 %, under the target; the reduction "
        "is 1.22 times it: the one jerk spectral density of the quiet hover (q = 1.2) "
        "passes 85 % of its 2/rev lag and the rest of the band's lines (docs/accuracy.md, "
        "'Where the rest goes')"),
}
#: accelerometer errors: worst |k̂/k − 1| and |b̂ − b| measured per case
SCALE_MEASURED = {"a1-maneuver": (0.00053, 0.033), "a2-rascal263-protobuf": (0.00113, 0.059),
                  "a3-hover": (0.00176, 0.076)}
#: the tip-path plane on healthy stretches, worst coefficient, deg
TPP_MEASURED = {"a1-maneuver": 0.0016, "a2-rascal263-protobuf": 0.0022, "a3-hover": 0.0017}
#: the accelerations against the same blade's rigid-band floor, the worst ratio measured
#: per case (issue 24's target is 1.15; docs/accuracy.md, "Where the rest goes": a2's is
#: the jerk model's weight on the pseudo-β̈ at low frequency, 263-Hz sampling)
FLOOR_RATIO_MEASURED = {"a1-maneuver": 1.33, "a2-rascal263-protobuf": 1.71, "a3-hover": 1.33}


def _bound(measured: float, target: float) -> float:
    return max(min(1.25 * measured, target), measured * 1.05)


@pytest.fixture(scope="module", params=[  # one case in the quick subset (make test-fast)
    c if c == "a2-rascal263-protobuf" else pytest.param(c, marks=pytest.mark.slow)
    for c in CASES])
def case(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory,
         cli_reduce: Callable[..., Path]) -> tuple[str, Path, Path, Score]:
    """One case reduced from the CLI into a temporary folder, and its score."""
    name = request.param
    src = ACCEPTANCE / name
    if not (src / "flight.mcap").is_file():
        pytest.skip(f"{src} is not here (the acceptance flights live in ../shared/)")
    reduced = cli_reduce(src, src / "aircraft.toml", tmp_path_factory.mktemp(name))
    return name, src, reduced, score_folder(reduced, src, 4)


@pytest.fixture(scope="module")
def floors_of(case: tuple[str, Path, Path, Score]) -> Floors:
    """The case's floors (sim/floors.py), from its truth and its own sensors, with the
    calibration fitted to its hangar data; the rigid band is the offline prefilter's."""
    name, src, reduced, _ = case
    cfg = load_config(src / "aircraft.toml")
    truth = pd.read_parquet(src / "truth.parquet")
    rev_hz = float(np.mean(truth["omega"])) / (2 * np.pi)
    return floors(read_flight(src / "flight.mcap"), cfg,
                  load_calibration(reduced.parent / "cal.toml"), truth,
                  json.loads((src / "truth.json").read_text()),
                  OFFLINE_CUTOFF_PER_REV * rev_hz)


def test_blade_states(case: tuple[str, Path, Path, Score], floors_of: Floors) -> None:
    """Every blade, outside its fault windows: angles, rates and accelerations. A target
    not met is open with its reason: a floor above the target (no estimator of the class
    meets it), or a rigid-band floor below it (the estimator's own shortfall, issue 24)."""
    name, _, _, s = case
    for state, target in TARGETS.items():
        worst = max(s.blades[k][state] for k in s.blades)
        measured = MEASURED[name][state]
        if (name, state) in OPEN:
            assert measured > target  # still open: the bound is the measurement's
            kind, _why = OPEN[(name, state)]
            floor = floors_of.rigid_band if kind == "estimator" else getattr(floors_of, kind)
            reachable = max(floor[k][state] for k in floor) <= target
            assert reachable == (kind == "estimator"), (name, state, kind, floor)
            bound = measured * 1.05
        else:
            assert measured <= target, (name, state)
            bound = _bound(measured, target)
        assert worst <= bound, (name, state, worst, bound)


def test_accelerations_near_their_floors(case: tuple[str, Path, Path, Score],
                                         floors_of: Floors) -> None:
    """β̈ and ζ̈ of every blade against its floors: never below the floor of an estimator
    that models the elastic modes (less 5 % for the floors' spectral estimates), and
    within 1.1 × the case's measured worst ratio to its rigid-band floor."""
    name, _, _, s = case
    for state in ("beta_ddot", "zeta_ddot"):
        for k in s.blades:
            assert s.blades[k][state] >= 0.95 * floors_of.all_bands[k][state], (name, k, state)
            ratio = s.blades[k][state] / floors_of.rigid_band[k][state]
            assert ratio <= 1.1 * FLOOR_RATIO_MEASURED[name], (name, state, k, ratio)


def test_accelerometer_errors(case: tuple[str, Path, Path, Score]) -> None:
    """Every scale factor within ±0.5 % and every bias within ±0.1 m/s² (the issue's
    targets), and near what was measured; the 30 %-high and 25 %-low sensors included."""
    name, src, reduced, s = case
    sf = max(abs(v) for d in s.scale_factor_error.values() for v in d.values())
    bias = max(abs(v) for d in s.bias_error_m_s2.values() for v in d.values())
    sf_m, bias_m = SCALE_MEASURED[name]
    assert sf_m <= 0.005 and bias_m <= 0.1
    assert sf <= _bound(sf_m, 0.005), (name, sf)
    assert bias <= _bound(bias_m, 0.1), (name, bias)
    truth = json.loads((src / "truth.json").read_text())["accelerometers"]
    doc = json.loads((reduced / "summary.json").read_text())["accelerometers"]
    far = [(k, c) for k, ch in truth.items() for c, v in ch.items()
           if abs(v["scale_factor"] - 1) > 0.2]
    assert far  # each case has its mis-scaled blade
    for k, c in far:
        assert doc[k][c]["status"] == "fitted"


def test_faults(case: tuple[str, Path, Path, Score]) -> None:
    """Every injected fault found over at least 90 % of its window; nothing flagged on the
    hover, and at most 0.5 s of false flags elsewhere; while blade 3's lasers are stuck
    (a1), its flap from its accelerometers alone within 0.03°."""
    name, _, reduced, s = case
    for c in s.coverage:
        assert c["coverage"] >= 0.9, c
    doc = json.loads((reduced / "summary.json").read_text())
    if name == "a3-hover":
        assert doc["faults"] == [] and s.false_alarm_s == 0.0
    else:
        assert s.false_alarm_s <= 0.5
    if name == "a1-maneuver":
        assert {(c["blade"], c["kind"]) for c in s.coverage} == {(1, "lost"), (3, "stuck"),
                                                                 (4, "dropout")}
        # while blade 3's lasers are stuck, its flap and lag from its accelerometers, with
        # the prior refined from them (est. 4.6; before it 0.0084° and 0.034°)
        assert s.during_fault_deg[(3, "beta")] < 0.0072  # measured 0.0057°
        assert s.during_fault_deg[(3, "zeta")] < 0.0094  # measured 0.0075°
        # through the pull-up, θ beyond the hangar grid (0.385 against 0.35 rad): β and θ
        # of the blades with lasers within 0.01° (measured 0.0029 and 0.0028° RMS)
        b = pd.read_parquet(reduced / "blades.parquet")
        truth = pd.read_parquet(ACCEPTANCE / name / "truth.parquet")
        t = b["t_ns"].to_numpy()
        ts = (t - t[0]) * 1e-9
        rows = (ts > 20) & (ts < 26)
        for k in (1, 2, 4):
            for st in ("beta", "theta"):
                tru = np.interp(t[rows], truth["t_ns"].to_numpy(),
                                truth[f"{st}_{k}"].to_numpy(float))
                err = np.degrees(np.sqrt(np.nanmean((b[f"{st}_{k}"].to_numpy()[rows] - tru)
                                                    ** 2)))
                assert err < 0.0035, (k, st, err)
        assert any("ExtrapolationWarning" in w for w in doc["warnings"])


#: the 1-σ columns against the truth, per case: (share within ±2σ, median |error|/σ) of
#: β, ζ, θ over every blade, fault windows included (docs/estimation.md §12)
SIGMA_MEASURED = {
    "a1-maneuver": {"beta": (0.978, 0.57), "zeta": (0.991, 0.51), "theta": (0.972, 0.59),
                    "beta_dot": (0.955, 0.64), "zeta_dot": (0.986, 0.43),
                    "beta_ddot": (0.835, 0.87), "zeta_ddot": (0.925, 0.64)},
    "a2-rascal263-protobuf": {"beta": (0.975, 0.58), "zeta": (0.988, 0.58),
                              "theta": (0.963, 0.64), "beta_dot": (0.958, 0.66),
                              "zeta_dot": (0.992, 0.47), "beta_ddot": (0.8996, 0.78),
                              "zeta_ddot": (0.944, 0.56)},
    "a3-hover": {"beta": (0.971, 0.72), "zeta": (0.993, 0.57), "theta": (0.961, 0.65),
                 "beta_dot": (0.981, 0.51), "zeta_dot": (1.000, 0.41),
                 "beta_ddot": (0.829, 0.76), "zeta_ddot": (0.927, 0.77)},
}
#: bands not met, and why (docs/estimation.md §12)
_SURFACE = ("the error is four constant draws of the calibration surface's (one per blade), "
            "and with an exact σ such a flight passes each band only about half the time "
            "(tools/sigma_band.py)")
_ABOVE_BAND = ("the error is mostly the truth's content above the prefilter's band that the "
               "estimate does not pass, which neither system resolves (the lasers at an SNR "
               "of about 1, the accelerometers under their elastic mode at 2.78/rev), so "
               "est. 12.7 cannot count it; σ has the error's size (median 0.76-0.87)")
_SURFACE_RATE = ("ζ̇'s σ is mostly the surface's rate, Ω·σ_surf (est. 12.1b), an upper "
                 "estimate where the lag moves a small part of the hangar grid")
SIGMA_OPEN = {("a3-hover", "zeta"): "99.3 % within 2σ at a median ratio of 0.56: " + _SURFACE,
              ("a1-maneuver", "zeta"): "99.1 % within 2σ at a median ratio of 0.51, since "
              "est. 4.1b cut ζ's error by 9 %: " + _SURFACE,
              ("a1-maneuver", "beta_ddot"): "83.5 % within 2σ: " + _ABOVE_BAND,
              ("a3-hover", "beta_ddot"): "82.9 % within 2σ: " + _ABOVE_BAND,
              ("a2-rascal263-protobuf", "beta_ddot"): "89.96 % within 2σ, at the band's "
              "edge: " + _ABOVE_BAND,
              ("a2-rascal263-protobuf", "zeta_dot"): "99.2 % within 2σ: " + _SURFACE_RATE,
              ("a3-hover", "zeta_dot"): "100 % within 2σ: " + _SURFACE_RATE}
ANGLES = ("beta", "zeta", "theta")


def test_sigma_is_calibrated(case: tuple[str, Path, Path, Score]) -> None:
    """The per-sample σ of every state (issues 16 and 24): 90–99 % of the truth within
    ±2σ, and for the angles a median |error|/σ within 0.45–0.9, fault windows included;
    a band not met is open with its reason, at its measurement; and every cell within 1
    point and 0.03 of what was measured."""
    name, src, reduced, _ = case
    _sigma_bands(reduced, src, SIGMA_MEASURED[name], {st for n, st in SIGMA_OPEN if n == name})


def _sigma_bands(reduced: Path, src: Path, measured: dict[str, tuple[float, float]],
                 open_: set[str]) -> None:
    """A reduction's σ columns against the truth (``sigma_calibration``): in the bands
    (90–99 % within ±2σ; for the angles a median |error|/σ of 0.45–0.9) but for the
    states ``open_`` (still outside them), and every cell within 1 point and 0.03 of
    ``measured``."""
    cal = sigma_calibration(pd.read_parquet(reduced / "blades.parquet"),
                            pd.read_parquet(src / "truth.parquet"), 4)
    for st, (within, med) in measured.items():
        if st in open_:
            assert not 0.90 <= within <= 0.99, st  # still open
        else:
            assert 0.90 <= cal.within_2sigma[st] <= 0.991, (st, cal)
            if st in ANGLES:
                assert 0.45 <= cal.median_ratio[st] <= 0.9, (st, cal)
        assert abs(cal.within_2sigma[st] - within) <= 0.01, (st, cal)
        assert abs(cal.median_ratio[st] - med) <= 0.03, (st, cal)


def test_tip_path_plane(case: tuple[str, Path, Path, Score]) -> None:
    """Within 0.005° on healthy stretches (the issue's target), and near what was measured."""
    name, _, _, s = case
    worst = max(s.tpp_deg.values())
    assert TPP_MEASURED[name] <= 0.005
    assert worst <= _bound(TPP_MEASURED[name], 0.005), (name, s.tpp_deg)


#: the real-time mode's targets (issue 27): deg, rad/s, %; a blade's lasers lost, deg
REALTIME_TARGETS = {"beta": 0.008, "zeta": 0.008, "theta": 0.008, "beta_dot": 0.01,
                    "zeta_dot": 0.01, "beta_ddot": 10.0, "zeta_ddot": 10.0}
LOST_TARGET_DEG = 0.05
#: a1 in the real-time mode: the worst blade outside the fault windows (its ζ̈ misses
#: the target: docs/estimation.md §13.6), and the blades without their lasers through
#: their fault windows, onset included (blade 1's d2 null for 0.3 s, blade 3's lasers
#: stuck for 5 s)
REALTIME_MEASURED = {"beta": 0.00532, "zeta": 0.00366, "theta": 0.00657, "beta_dot": 0.00667,
                     "zeta_dot": 0.00481, "beta_ddot": 4.43, "zeta_ddot": 24.9}
LOST_MEASURED = {(1, "beta"): 0.0247, (1, "zeta"): 0.0122, (3, "beta"): 0.0269,
                 (3, "zeta"): 0.0262}
#: a2 in the real-time mode (263 Hz, no faults), the worst blade: θ through the
#: swashplate from the tracks that predict the 1/rev (est. 13.5c; 0.0133° with the plain
#: jerk tracks, the raw laser 0.0082–0.0089°); θ, β̇ and ζ̈ miss their targets
#: (docs/estimation.md §13.6). β met it with the axes' periodic model (est. 13.3c:
#: 0.008005° before)
REALTIME_MEASURED_A2 = {"beta": 0.00754, "zeta": 0.00569, "theta": 0.00868,
                        "beta_dot": 0.01046, "zeta_dot": 0.00620, "beta_ddot": 5.62,
                        "zeta_ddot": 19.7}


#: the real-time detectors' latency (est. 13.5), s: a laser sample invalid (a1's d2 null)
#: leaves the track stale after two laser periods (``FRESH_PERIODS``, 4 ms at 500 Hz; measured
#: 3 ms), a frozen laser is stuck after four repeats and stale two periods after its last
#: valid sample (12 ms; measured 11 ms), an accelerometer block is lost three of its
#: periods after its last reading (``MAX_AGE_PERIODS``, 3 ms at 1 kHz; measured 3 ms); a
#: row (1 ms) more for the rows' grid
REALTIME_LATENCY_S = {"lost": 0.005, "stuck": 0.013, "dropout": 0.004}


#: the real-time mode's 1-σ columns against the truth (as SIGMA_MEASURED: share within
#: ±2σ, median |error|/σ, every blade, fault windows included; docs/estimation.md §13.6):
#: θ's the real-time estimator's own (its laser track's), the axis filters' scaled by each
#: identification's window (est. 13.3b). Before 2026-12-25: θ 55–59 % within ±2σ at a
#: median ratio of 1.60–1.77 (the offline smoother's noise), β̈ and ζ̈ 75–91 %
REALTIME_SIGMA_MEASURED = {
    "a1-maneuver": {"beta": (0.971, 0.58), "zeta": (0.971, 0.62), "theta": (0.959, 0.62),
                    "beta_dot": (0.975, 0.60), "zeta_dot": (0.950, 0.67),
                    "beta_ddot": (0.951, 0.68), "zeta_ddot": (0.949, 0.70)},
    "a2-rascal263-protobuf": {"beta": (0.954, 0.66), "zeta": (0.964, 0.62),
                              "theta": (0.965, 0.60), "beta_dot": (0.965, 0.64),
                              "zeta_dot": (0.969, 0.61), "beta_ddot": (0.923, 0.77),
                              "zeta_ddot": (0.961, 0.66)},
}
REALTIME_SIGMA_OPEN: set[tuple[str, str]] = set()


def _realtime_sigma(out: Path, src: Path) -> None:
    """The real-time σ columns against the truth (:func:`_sigma_bands`)."""
    _sigma_bands(out, src, REALTIME_SIGMA_MEASURED[src.name],
                 {st for n, st in REALTIME_SIGMA_OPEN if n == src.name})


def _within_realtime(s: Score, measured: dict[str, float]) -> None:
    """Every state of the worst blade within the issue's target where the measurement
    meets it (:func:`_bound`), within 5 % of the measurement where not."""
    for state, target in REALTIME_TARGETS.items():
        worst = max(s.blades[k][state] for k in s.blades)
        m = measured[state]
        bound = _bound(m, target) if m <= target else 1.05 * m
        assert worst <= bound, (state, worst, bound)


@pytest.mark.slow
def test_realtime_mode_on_a1(tmp_path: Path, cli_reduce: Callable[..., Path]) -> None:
    """a1 reduced with ``--mode realtime`` (strictly causal, docs/estimation.md §13),
    scored by the README's rules: every blade outside its fault windows within the
    issue's targets where they are met and within 5 % of the measurement where not; and
    the blades whose lasers are lost, from their accelerometers with their own flap
    estimate in the lag's known inputs (est. 13.5), within 0.05° (the issue's target)
    and near what was measured: with the blade ahead's β there, blade 3's ζ erred by
    0.072° and blade 1's by 0.026°. β̈ meets 10 % since
    the identification's bands leave out the reference's untrusted edges
    (``realtime.trusted_reference``: 10.9 % before). Each of a1's three faults is
    flagged causally within its stated latency and to its end, nothing else is, and no
    channel is read reversed (est. 13.5). The σ columns describe the errors
    (:func:`_realtime_sigma`)."""
    src = ACCEPTANCE / "a1-maneuver"
    if not (src / "flight.mcap").is_file():
        pytest.skip(f"{src} is not here (the acceptance flights live in ../shared/)")
    out = cli_reduce(src, src / "aircraft.toml", tmp_path, "--mode", "realtime")
    doc = json.loads((out / "summary.json").read_text())["realtime"]
    # no channel read the other way: a1's sensors are all as recorded (its truth.json)
    assert doc["reversed"] == []
    # each fault flagged by the causal detectors, from the samples up to the row, within
    # its stated latency (REALTIME_LATENCY_S), to its end, and nothing else flagged
    truth = json.loads((src / "truth.json").read_text())
    t0 = int(pd.read_parquet(out / "blades.parquet", columns=["t_ns"])["t_ns"].iloc[0])
    assert len(doc["lost"]) == len(truth["faults"])
    for f, got in zip(sorted(truth["faults"], key=lambda f: f["start_ns"]),
                      sorted(doc["lost"], key=lambda d: d["from_s"]), strict=True):
        assert (got["blade"], got["sensor"]) == (f["blade"], f["sensor"]), (f, got)
        late = got["from_s"] - (f["start_ns"] - t0) * 1e-9
        assert 0 <= late <= REALTIME_LATENCY_S[f["kind"]], (f, got)
        assert abs(got["to_s"] - (f["end_ns"] - t0) * 1e-9) <= 2e-3, (f, got)
    s = score_folder(out, src, 4)
    _within_realtime(s, REALTIME_MEASURED)
    _realtime_sigma(out, src)
    for key, measured in LOST_MEASURED.items():
        assert measured <= LOST_TARGET_DEG
        assert s.during_fault_deg[key] <= 1.15 * measured, (key, s.during_fault_deg[key])


@pytest.mark.slow
def test_realtime_mode_on_a2(tmp_path: Path, cli_reduce: Callable[..., Path]) -> None:
    """a2 (every sensor at 263 Hz, protobuf, no faults) reduced with ``--mode realtime``
    and scored by the README's rules: every state of the worst blade within the issue's
    target where it is met and within 5 % of the measurement where not; nothing flagged
    lost or reversed; the σ columns describe the errors (:func:`_realtime_sigma`)."""
    src = ACCEPTANCE / "a2-rascal263-protobuf"
    if not (src / "flight.mcap").is_file():
        pytest.skip(f"{src} is not here (the acceptance flights live in ../shared/)")
    out = cli_reduce(src, src / "aircraft.toml", tmp_path, "--mode", "realtime")
    doc = json.loads((out / "summary.json").read_text())["realtime"]
    assert doc["reversed"] == [] and doc["lost"] == []
    assert doc["theta_track_omega_assumed"] is False
    # the speed of the first second (est. 13.5c), against the truth's mean there
    # (measured: 0.004 rad/s apart)
    tr = pd.read_parquet(src / "truth.parquet", columns=["t_ns", "omega"])
    first = tr["omega"][tr["t_ns"] <= tr["t_ns"].iloc[0] + 1_000_000_000].mean()
    assert abs(doc["theta_track_omega_rad_s"] - first) < 0.01
    _within_realtime(score_folder(out, src, 4), REALTIME_MEASURED_A2)
    _realtime_sigma(out, src)
