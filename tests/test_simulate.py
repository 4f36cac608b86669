"""The simulator end to end: files, truth, sensor errors, faults, and both encodings.

Oracles: the truth (the simulator's own exact motion), the closed-form accelerometer model
(an implementation independent of the one the simulator uses), the ICD, and the plain
``mcap`` reader with the schemas embedded in the file.
"""

from __future__ import annotations

import json

import numpy as np
import orjson
import pandas as pd
import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from rascal_reduce.cli import main
from rascal_reduce.flightlog import schemas
from rascal_reduce.physics.accel_model import BladeMotion, specific_force_small_angle
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

CFG = load_config(shipped_config_path())


@pytest.fixture(scope="module")
def nominal():
    return simulate_flight(CFG, SimulationOptions(duration_s=20.0, seed=4, scenario="nominal"))


@pytest.fixture(scope="module")
def faulty():
    return simulate_flight(CFG, SimulationOptions(duration_s=40.0, seed=5, scenario="faults"))


def _truth_motion(truth: pd.DataFrame, k: int) -> BladeMotion:
    c = {n: truth[f"{n}_{k}"].to_numpy() for n in
         ("beta", "beta_dot", "beta_ddot", "zeta", "zeta_dot", "zeta_ddot", "theta")}
    psi_k = truth["psi"].to_numpy() + (k - 1) * np.pi / 2
    return BladeMotion(omega=truth["omega"].to_numpy(), omega_dot=truth["omega_dot"].to_numpy(),
                       psi_k=psi_k, **c)


def test_scale_factors_are_what_truth_says(nominal):
    """Regress each recorded channel on the closed-form specific force from the truth."""
    from rascal_reduce.sim.motion import MotionModel  # noqa: F401  (truth only via the frame)

    truth = nominal.truth
    sf = nominal.truth_summary()["accelerometers"]
    assert sorted(float(sf[str(k)]["f1"]["scale_factor"]) for k in range(1, 5))[-1] == 1.30
    t_ns = truth["t_ns"].to_numpy()
    for k in range(1, 5):
        t_acc, fields = nominal.series[f"/blade/{k}/accel"]
        np.testing.assert_array_equal(t_acc, t_ns)
        m = _truth_motion(truth, k)
        hub = np.array([0.0, 0.0, 9.80665])  # the mean hub force; the 1/rev part is small
        geo = CFG.accel_for(k)
        for ch, r, axis in (("f1", geo.r_f1_m, "flap"), ("f2", geo.r_f2_m, "flap"),
                            ("l1", geo.r_l1_m, "lag"), ("l2", geo.r_l2_m, "lag")):
            model = specific_force_small_angle(m, r, CFG.rotor.hinge_offset_m, hub, axis)
            A = np.column_stack([model, np.ones_like(model)])
            slope, _ = np.linalg.lstsq(A, fields[ch], rcond=None)[0]
            true_k = sf[str(k)][ch]["scale_factor"]
            tol = 0.01 if axis == "flap" else 0.04  # lag: smaller signal vs elastic content
            assert slope == pytest.approx(true_k, rel=tol), (k, ch)


def test_truth_and_sensor_sanity(nominal):
    truth = nominal.truth
    assert truth["t_ns"].dtype == np.int64
    assert np.all(np.diff(truth["t_ns"].to_numpy()) > 0)
    for k in range(1, 5):
        for name in ("beta", "zeta", "theta", "beta_dot", "zeta_dot", "beta_ddot", "zeta_ddot"):
            assert f"{name}_{k}" in truth
        t, d = nominal.series[f"/blade/{k}/laser"]
        assert np.all(np.isfinite(d["d1"]))
        for f in ("d1", "d2", "d3"):
            assert CFG.lasers.laser_min_m < d[f].min() and d[f].max() < CFG.lasers.laser_max_m
    rate = 1e9 / np.median(np.diff(nominal.series["/blade/1/laser"][0]))
    assert rate == pytest.approx(500.0, rel=1e-3)
    assert nominal.faults == []


@pytest.mark.slow
def test_faults_scenario_injects_every_kind(faulty):
    kinds = {(f.sensor, f.kind) for f in faulty.faults}
    assert {("laser", "stuck"), ("laser", "invalid"), ("accel", "dropout"),
            ("accel", "saturated")} <= kinds
    stuck = [f for f in faulty.faults if f.kind == "stuck"]
    assert len(stuck) == 3
    assert (stuck[0].end_ns - stuck[0].start_ns) / 1e9 == pytest.approx(10.0, abs=0.01)
    b = stuck[0].blade
    t, d = faulty.series[f"/blade/{b}/laser"]
    span = (t >= stuck[0].start_ns) & (t <= stuck[0].end_ns)
    assert np.ptp(d["d1"][span]) == 0.0
    sat = next(f for f in faulty.faults if f.kind == "saturated")
    t, a = faulty.series[f"/blade/{sat.blade}/accel"]
    assert np.max(np.abs(a[sat.channel])) == CFG.accel_for(sat.blade).range_m_s2
    drop = next(f for f in faulty.faults if f.kind == "dropout" and f.channel != "hub_force")
    t, _ = faulty.series[f"/blade/{drop.blade}/accel"]
    assert np.max(np.diff(t)) / 1e9 == pytest.approx(2.0, abs=0.01)


def test_faults_scenario_needs_thirty_seconds():
    from rascal_reduce.core.errors import InputError

    with pytest.raises(InputError, match="at least 30 s"):
        simulate_flight(CFG, SimulationOptions(duration_s=10.0, scenario="faults"))


def test_an_accelerometer_reversed_in_flight(tmp_path, capsys):
    """``reversed_in_flight`` (blade 2's l1 from 3 s): the same flight but for that
    channel, which reads as before up to 3 s and ``−k·f + b`` after: the two readings'
    mean there is the bias plus the noise (the same draws), their half-difference ``k·f``;
    a fault of kind ``reversed`` from the first reversed sample to the end. A blade, a
    channel or a time the flight has not is a clear error (exit 2 from the CLI)."""
    from dataclasses import replace

    from rascal_reduce.core.errors import InputError

    opt = SimulationOptions(duration_s=6.0, seed=21, scenario="maneuver")
    clean = simulate_flight(CFG, opt)
    turned = simulate_flight(CFG, replace(opt, reversed_in_flight=(2, "l1", 3.0)))
    t, a = clean.series["/blade/2/accel"]
    _, b = turned.series["/blade/2/accel"]
    after = (t - t[0]) * 1e-9 >= 3.0
    np.testing.assert_array_equal(a["l1"][~after], b["l1"][~after])
    for c in ("f1", "f2", "l2"):
        np.testing.assert_array_equal(a[c], b[c])
    err = clean.accel_errors[2]["l1"]
    mean = 0.5 * (a["l1"][after] + b["l1"][after])  # b + noise
    assert abs(float(np.mean(mean)) - err.bias_m_s2) < 0.01
    assert float(np.std(mean)) < 0.1 * float(np.std(0.5 * (a["l1"] - b["l1"])[after]))
    [f] = [f for f in turned.faults if f.kind == "reversed"]
    assert (f.blade, f.channel, f.start_ns, f.end_ns) == (2, "l1", int(t[after][0]), int(t[-1]))
    assert not [f for f in clean.faults if f.kind == "reversed"]
    for bad in ((5, "l1", 3.0), (2, "x1", 3.0), (2, "l1", 6.0)):
        with pytest.raises(InputError, match="reversed accelerometer"):
            simulate_flight(CFG, replace(opt, reversed_in_flight=bad))
    assert main(["simulate", "--out", str(tmp_path / "s"), "--reverse-accel", "2-l1"]) == 2
    assert "BLADE:CHANNEL:SECONDS" in capsys.readouterr().err


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_files_decode_with_an_independent_reader(tmp_path, nominal, encoding):
    out = write_simulation(tmp_path / "sim", nominal, CFG, encoding=encoding)
    for name in ("flight.mcap", "hangar.csv", "aircraft.toml", "truth.parquet", "truth.json"):
        assert (out / name).stat().st_size > 0
    assert load_config(out / "aircraft.toml").rotor == CFG.rotor
    hangar = pd.read_csv(out / "hangar.csv")
    assert list(hangar.columns) == ["blade", "beta_rad", "zeta_rad", "theta_rad",
                                    "d1_m", "d2_m", "d3_m"]
    truth_json = json.loads((out / "truth.json").read_text())
    assert set(truth_json["accelerometers"]) == {"1", "2", "3", "4"}
    # the plain mcap reader, decoding from the schemas embedded in the file
    got: dict[str, list] = {}
    with open(out / "flight.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        for schema, channel, message, decoded in reader.iter_decoded_messages() \
                if encoding == "protobuf" else ((s, c, m, None)
                                                for s, c, m in reader.iter_messages()):
            assert message.log_time == message.publish_time
            if encoding == "json":
                assert schema.encoding == "jsonschema"
                block = orjson.loads(message.data)
                assert block["t0_ns"] == message.log_time
                got.setdefault(channel.topic, []).append(np.array(block["f1"], float)
                                                         if "f1" in block else None)
            else:
                assert schema.encoding == "protobuf"
                assert decoded.t0_ns == message.log_time
                got.setdefault(channel.topic, []).append(np.array(decoded.f1)
                                                         if hasattr(decoded, "f1") else None)
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert meta["rascal.flight"]["flight_id"] == "SIM-nominal-4"
    f1 = np.concatenate(got["/blade/2/accel"])
    np.testing.assert_array_equal(f1, nominal.series["/blade/2/accel"][1]["f1"])
    assert len(got) == 10  # 4 accel + 4 laser + azimuth + hub force


def test_cli_simulate_refuses_to_clobber(tmp_path, capsys):
    out = tmp_path / "s"
    assert main(["simulate", "--out", str(out), "--duration", "6", "--rate-hz", "263"]) == 0
    before = (out / "flight.mcap").read_bytes()
    assert main(["simulate", "--out", str(out), "--duration", "6", "--seed", "9"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "not empty" in err[0] and str(out) in err[0]
    assert (out / "flight.mcap").read_bytes() == before
    assert main(["simulate", "--out", str(out), "--duration", "6", "--seed", "9",
                 "--overwrite"]) == 0
    assert (out / "flight.mcap").read_bytes() != before


def test_flight_content_that_changes_every_revolution():
    """issue 25's flights. ``edge``: the feathering passes the short hangar grid's top
    (``PULLUP_HANGAR_THETA_MAX_RAD``) in every revolution and stays under it for part of
    each; with ``short_hangar=False`` the same flight's hangar covers it. ``laser_toggle``:
    blade 1's ``d2`` reads the out-of-range code over a quarter of each revolution of its
    azimuth (closed form: 25 %), the rest of the flight unchanged."""
    from rascal_reduce.sim.scenarios import PULLUP_HANGAR_THETA_MAX_RAD

    cfg = load_config(shipped_config_path())
    edge = simulate_flight(cfg, SimulationOptions(duration_s=10.0, seed=3, scenario="edge"))
    th = edge.truth["theta_1"].to_numpy()
    revs = np.floor(np.unwrap(edge.truth["psi"].to_numpy()) / (2 * np.pi))
    above = [bool((th[revs == r] > PULLUP_HANGAR_THETA_MAX_RAD).any()) for r in np.unique(revs)]
    below = [bool((th[revs == r] < PULLUP_HANGAR_THETA_MAX_RAD).any()) for r in np.unique(revs)]
    assert all(above[1:-1]) and all(below[1:-1])
    full = simulate_flight(cfg, SimulationOptions(duration_s=10.0, seed=3, scenario="edge",
                                                  short_hangar=False))
    assert edge.hangar["theta_rad"].max() <= PULLUP_HANGAR_THETA_MAX_RAD + 1e-9
    assert full.hangar["theta_rad"].max() > th.max()
    plain = simulate_flight(cfg, SimulationOptions(duration_s=10.0, seed=3, scenario="maneuver"))
    tog = simulate_flight(cfg, SimulationOptions(duration_s=10.0, seed=3, scenario="maneuver",
                                                 laser_toggle=True))
    topic = schemas.laser_topic(1)
    d2 = tog.series[topic][1]["d2"]
    lost = d2 == 0.0
    assert lost.mean() == pytest.approx(0.25, abs=0.01)
    np.testing.assert_array_equal(d2[~lost], plain.series[topic][1]["d2"][~lost])
    np.testing.assert_array_equal(tog.series[schemas.laser_topic(2)][1]["d2"],
                                  plain.series[schemas.laser_topic(2)][1]["d2"])


def test_the_lasers_noise_is_a_level_of_the_same_draws(tmp_path):
    """``SimulationOptions.laser_noise_m`` (``--laser-noise-um``): the same flight at
    another laser noise differs only by the noise, the same draws scaled (45 µm against
    the default 10 µm: 4.5 times the difference from a noiseless flight, to rounding),
    every other topic bit-identical; a noise outside 0..1 mm is an InputError, and a bad
    value on the command line exits 2."""
    from dataclasses import replace

    from rascal_reduce.core.errors import InputError

    base = SimulationOptions(duration_s=5.0, seed=6, scenario="maneuver")
    runs = {s: simulate_flight(CFG, replace(base, laser_noise_m=s)).series
            for s in (0.0, 10e-6, 45e-6)}
    assert base.laser_noise_m == 10e-6
    for topic, (t, fields) in runs[10e-6].items():
        t0, f0 = runs[0.0][topic]
        t45, f45 = runs[45e-6][topic]
        np.testing.assert_array_equal(t, t45)
        for name, v in fields.items():
            if topic.endswith("/laser"):
                np.testing.assert_allclose(f45[name] - f0[name], 4.5 * (v - f0[name]),
                                           rtol=0, atol=1e-15)
                assert 8e-6 < np.std(v - f0[name]) < 12e-6
            else:
                np.testing.assert_array_equal(f45[name], v)
    with pytest.raises(InputError, match="laser noise"):
        simulate_flight(CFG, replace(base, laser_noise_m=-1e-6))
    assert main(["simulate", "--out", str(tmp_path / "x"), "--laser-noise-um", "-3"]) == 2
