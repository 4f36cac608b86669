"""A recorder's Chapter 10 file in, reduced like any ICD flight (issue 23, parts 1, 3, 4,
6 and 7).

The simulator writes the same flight twice (``sim/ch10.py``): as the recorder's own
Chapter 10 file (a PCM stream whose every word is sampled at its own instant, 16-bit
words through the C group calibrations, its counter drifting 25 ppm) and as the ICD MCAP
(every field at its topic's instant). The oracles: that MCAP's reduction, the truth, the
frames the simulated recorder damaged (``truth.json`` ``recording.lost``), the word
instants of the PCM plan (closed form), and each bad map's one-line message.
"""

from __future__ import annotations

import io
import json
import shutil
import warnings
from contextlib import redirect_stderr, redirect_stdout
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from rascal_reduce.cli import main
from rascal_reduce.flightlog.importer import SourceError, import_flight
from rascal_reduce.flightlog.reader import read_flight
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC, accel_topic, laser_topic
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.ch10 import RecordingOptions, simulate_recording, write_recording_folder
from rascal_reduce.sim.simulate import SimulationOptions

CFG = load_config(shipped_config_path())
DATA = Path(__file__).parent / "data" / "ch10"


def _cli(*args: str) -> tuple[int, str, str]:
    out, err = io.StringIO(), io.StringIO()
    with redirect_stdout(out), redirect_stderr(err):
        code = main(["-q", *args])
    return code, out.getvalue(), err.getvalue()


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A 20-s manoeuvre written by the simulated recorder, with every recorder fault."""
    d = tmp_path_factory.mktemp("ch10") / "sim"
    srec = simulate_recording(CFG, SimulationOptions(duration_s=20.0, seed=3,
                                                     scenario="maneuver"),
                              RecordingOptions("packed", ("checksum", "cut", "lock", "gap")))
    return write_recording_folder(d, srec, CFG)


@pytest.fixture(scope="module")
def clean(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same kind of flight without recorder faults (seed 4)."""
    d = tmp_path_factory.mktemp("ch10c") / "sim"
    srec = simulate_recording(CFG, SimulationOptions(duration_s=20.0, seed=4,
                                                     scenario="maneuver"))
    return write_recording_folder(d, srec, CFG)


def test_import_then_reduce_agrees_with_the_mcap_to_the_quantisation(
        clean: Path, tmp_path: Path, cli_reduce) -> None:
    """The recording, imported and reduced, against the same flight's ICD MCAP reduced:
    β, ζ, θ within 0.0005° RMS on every blade (the issue's bound; measured on this flight
    7e-5, 6e-5 and 1.1e-4°: 16-bit quantisation and the interpolation of each field onto
    its topic's instants); the rates close too (7e-5 rad/s)."""
    code, out, err = _cli("import", str(clean / "flight.ch10"), "--map",
                          str(clean / "import-map.toml"), "--out", str(tmp_path / "f.mcap"),
                          "--encoding", "protobuf")
    assert code == 0, err
    assert "imported 10 topics" in out
    shutil.copy(clean / "hangar.csv", tmp_path / "hangar.csv")
    shutil.copy(tmp_path / "f.mcap", tmp_path / "flight.mcap")
    (tmp_path / "a").mkdir()
    (tmp_path / "b").mkdir()
    a = pd.read_parquet(cli_reduce(clean, clean / "aircraft.toml", tmp_path / "a") /
                        "blades.parquet")
    b = pd.read_parquet(cli_reduce(tmp_path, clean / "aircraft.toml", tmp_path / "b") /
                        "blades.parquet")
    t = a["t_ns"].to_numpy()
    ts = (t - t[0]) * 1e-9
    rows = (ts > 2) & (ts < ts[-1] - 2)
    worst = {}
    for st in ("beta", "zeta", "theta", "beta_dot", "zeta_dot"):
        for k in range(1, 5):
            vb = np.interp(t[rows], b["t_ns"].to_numpy(), b[f"{st}_{k}"].to_numpy())
            d = a[f"{st}_{k}"].to_numpy()[rows] - vb
            worst[st] = max(worst.get(st, 0.0), float(np.sqrt(np.nanmean(d ** 2))))
    deg = {k: np.degrees(v) for k, v in worst.items()}
    assert deg["beta"] < 0.0005 and deg["zeta"] < 0.0005 and deg["theta"] < 0.0005, deg
    # measured on this flight: 7.2e-5, 6.2e-5, 1.14e-4 deg; 6.8e-5 and 3.4e-5 rad/s (the
    # pseudo-measurements' R is read from each recording's own data, est. 6.1b, so the
    # two filters differ a little too)
    assert deg["beta"] < 9.0e-5 and deg["zeta"] < 7.8e-5 and deg["theta"] < 1.42e-4, deg
    assert worst["beta_dot"] < 8.5e-5 and worst["zeta_dot"] < 4.3e-5, worst


def test_each_sample_has_its_own_instant(clean: Path, tmp_path: Path) -> None:
    """The imported samples' times are the PCM plan's word instants (frame start plus
    the word's bit offset over the bit rate), to the counter's 100 ns; the accelerometers'
    two samples a frame are not evenly spaced (the sync's 32 bits), and blade 2's are
    timed at its own words, 4 words (114 µs) after blade 1's."""
    res = import_flight(clean / "flight.ch10", tmp_path / "f.mcap",
                        map_path=clean / "import-map.toml")
    f = read_flight(res.path, workers=1)
    from rascal_reduce.sim.ch10 import PcmPlan

    plan = PcmPlan(4, 500.0)
    t0 = json.loads((clean / "truth.json").read_text())["simulation"]["t_start_ns"]
    for topic in (accel_topic(1), accel_topic(2), laser_topic(3), AZIMUTH_TOPIC):
        want = plan.times_ns(topic, t0, 20.0)
        got = f.topics[topic].t_ns
        assert got.size == want.size and np.max(np.abs(got - want)) <= 100, topic
    d = np.diff(f.topics[accel_topic(1)].t_ns)
    assert set(np.unique(np.round(d / 1000)).tolist()) == {1029.0, 971.0}  # µs
    assert np.all(np.abs(f.topics[accel_topic(2)].t_ns - f.topics[accel_topic(1)].t_ns
                         - round(64 * 1e9 / plan.layout.bit_rate_bps)) <= 100)


def test_recorder_faults_lose_only_what_they_damaged(recorded: Path, tmp_path: Path,
                                                     cli_reduce) -> None:
    """A checksum error, a packet cut short, 30 minor frames without lock and a packet
    missing from the sequence: each is one warning, and one lost span, from the end of
    the last good frame before it to the first good frame after (exactly the frames
    truth.json ``recording.lost`` says were damaged); no sample lies inside one; ``run``
    reports them in ``input.lost_spans_ns`` and every channel's dropout over them."""
    err = io.StringIO()
    with redirect_stderr(err):
        code = main(["import", str(recorded / "flight.ch10"), "--map",
                     str(recorded / "import-map.toml"), "--out", str(tmp_path / "flight.mcap")])
    assert code == 0, err.getvalue()
    text = err.getvalue()
    for why in ("data checksum mismatch (32-bit)", "cut short: the next packet starts",
                "minor frames without lock (30); left out", "1 packet(s) missing"):
        assert why in text, why
    spans_said = [ln.split("): ", 1)[1] for ln in text.splitlines() if "nothing from" in ln]
    assert sorted(w.split(":")[0].split(" (")[0] for w in spans_said) == sorted([
        "data checksum mismatch", "cut short", "minor frames without lock or with a wrong "
        "sync pattern", "1 packet(s) missing"]), spans_said
    truth = json.loads((recorded / "truth.json").read_text())["recording"]["lost"]
    f = read_flight(tmp_path / "flight.mcap", workers=1)
    spans = f.lost_spans_ns
    assert len(spans) == 4
    frame = 2_000_000
    for lost in truth:  # a frame's start times: the first and the last frame lost
        got = [s for s in spans if s[0] <= lost["start_ns"] + 100 and s[1] > lost["end_ns"]]
        assert len(got) == 1, lost
        a, b = got[0]
        assert abs(a - lost["start_ns"]) <= 100 and abs(b - lost["end_ns"] - frame) <= 100
        for td in f.topics.values():
            assert not np.any((td.t_ns > a) & (td.t_ns < b)), lost["kind"]
    shutil.copy(recorded / "hangar.csv", tmp_path / "hangar.csv")
    (tmp_path / "out").mkdir()
    red = cli_reduce(tmp_path, recorded / "aircraft.toml", tmp_path / "out")
    doc = json.loads((red / "summary.json").read_text())
    assert [tuple(s) for s in doc["input"]["lost_spans_ns"]] == list(spans)
    for a, b in spans:
        for k in range(1, 5):
            hit = [x for x in doc["faults"] if x["blade"] == k and x["kind"] == "dropout"
                   and x["channel"] == "d1" and x["start_ns"] <= b and x["end_ns"] >= a]
            assert hit, (k, a, b)


def test_modes_and_a_separate_tmats_and_a_year_from_the_date(tmp_path: Path) -> None:
    """Unpacked and throughput recordings of one flight import to the packed one's values;
    a separate TMATS file (--tmats) takes precedence over the setup record (its C group
    doubled: the values double); a recording without its date (R-1\\RI4) needs --date,
    and says so in one line, exit 2."""
    got = {}
    for mode in ("packed", "unpacked", "throughput"):
        d = tmp_path / mode
        srec = simulate_recording(CFG, SimulationOptions(duration_s=6.0, seed=5),
                                  RecordingOptions(mode, (), mode != "throughput"))
        write_recording_folder(d, srec, CFG)
        args = ["import", str(d / "flight.ch10"), "--map", str(d / "import-map.toml"), "--out",
                str(d / "f.mcap")]
        if mode == "throughput":
            code, _, err = _cli(*args)
            assert code == 2 and "--date" in err and len(err.strip().splitlines()) == 1, err
            args += ["--date", "2026-03-02"]
        code, _, err = _cli(*args)
        assert code == 0, err
        got[mode] = read_flight(d / "f.mcap", workers=1)
    for mode in ("unpacked", "throughput"):
        for topic, td in got["packed"].topics.items():
            other = got[mode].topics[topic]
            assert np.max(np.abs(other.t_ns - td.t_ns)) <= 100, (mode, topic)
            for fld, v in td.fields.items():
                np.testing.assert_allclose(other.fields[fld], v, rtol=0, atol=1e-6 * np.nanmax(
                    np.abs(v)) + 1e-12, err_msg=f"{mode} {topic} {fld}")
    d = tmp_path / "packed"
    text = (d / "flight.tmats").read_text(encoding="latin-1")
    name = "B1_LSR_D1"
    i = text.index(f"DCN:{name};")
    c = text[:i].rsplit("C-", 1)[1].split("\\", 1)[0]
    a1 = text.split(f"C-{c}\\CO-1:")[1].split(";")[0]
    (d / "double.tmats").write_text(text.replace(f"C-{c}\\CO-1:{a1};",
                                                 f"C-{c}\\CO-1:{2 * float(a1)!r};"),
                                    encoding="latin-1")
    code, _, err = _cli("import", str(d / "flight.ch10"), "--map", str(d / "import-map.toml"),
                        "--out", str(d / "g.mcap"), "--tmats", str(d / "double.tmats"))
    assert code == 0, err
    g = read_flight(d / "g.mcap", workers=1)
    np.testing.assert_allclose(g.topics[laser_topic(1)].fields["d1"],
                               2 * got["packed"].topics[laser_topic(1)].fields["d1"])
    np.testing.assert_array_equal(g.topics[laser_topic(1)].fields["d2"],
                                  got["packed"].topics[laser_topic(1)].fields["d2"])


def _write_map(tmp: Path, rec: Path, fields: dict[str, str], topic: str = "/rotor/azimuth",
               extra: str = "") -> Path:
    body = "\n".join(f"{k} = {v}" for k, v in fields.items())
    p = tmp / "m.toml"
    p.write_text(f'[[source]]\nfile = "{rec}"\n{extra}\n[source.topics."{topic}"]\n{body}\n')
    return p


@pytest.mark.parametrize("fields, extra, message", [
    ({"psi": '{ measurement = "NO_SUCH" }'}, "", "measurement 'NO_SUCH' is not in the TMATS"),
    ({"psi": '{ measurement = "MR_GBX_OIL_T" }'}, "", "unit 'DEGC' does not parse"),
    ({"psi": '{ measurement = "B1_ACC_F1" }'}, "", "unit 'G' is an acceleration, but the field "
     "is an angle"),
    ({"psi": "{ channel = 3, word = 99, scale = 1.0 }"}, "", "word position 99 is not in the "
     "minor frame (data words 1–68"),
    ({"psi": "{ channel = 3, word = 2 }"}, "", "needs 'scale'"),
    ({"psi": "{ channel = 7, word = 2, scale = 1.0 }"}, "", "channel 7 is in no TMATS R group"),
    ({"psi": "{ channel = 3, subchannel = 1, scale = 1.0 }"}, "", "no sample rate"),
    ({"psi": '{ measurement = "ROTOR_AZ", word = 3 }'}, "", "needs exactly one of"),
    ({"psi": '"ROTOR_AZ"'}, 'time = { column = "t", unit = "s" }', "key 'time' is for a table "
     "file"),
])
def test_a_bad_map_is_one_line_naming_the_key(clean: Path, tmp_path: Path, fields, extra,
                                             message) -> None:
    """Every map mistake: exit 2, one line, naming the map key and what is wrong (a
    measurement the TMATS lacks, units that cannot become the ICD's, a word outside the
    frame, an address without its scale, a channel without a P group, an analog rate
    missing, two addresses at once, a table file's key)."""
    m = _write_map(tmp_path, clean / "flight.ch10", fields, extra=extra)
    code, _, err = _cli("import", str(clean / "flight.ch10"), "--map", str(m), "--out",
                        str(tmp_path / "x.mcap"))
    lines = [ln for ln in err.strip().splitlines() if "warning" not in ln]
    assert code == 2 and len(lines) == 1, err
    assert message in lines[0] and "m.toml" in lines[0], lines[0]
    assert not (tmp_path / "x.mcap").exists()


def test_recognised_by_content_not_name(clean: Path, tmp_path: Path) -> None:
    """A recording named ``.tmp`` (as recorders leave them) is a Chapter 10 recording; a
    CSV named ``.ch10`` is not (it is a table file of an unknown type); a recording
    without --map is told to give one."""
    shutil.copy(clean / "flight.ch10", tmp_path / "REC0001.tmp")
    m = _write_map(tmp_path, tmp_path / "REC0001.tmp", {"psi": '"ROTOR_AZ"'})
    res = import_flight(tmp_path / "REC0001.tmp", tmp_path / "a.mcap", map_path=m)
    assert res.n_samples == {AZIMUTH_TOPIC: 20_000}  # 20 s at 1 kHz
    (tmp_path / "fake.ch10").write_text("t,psi\n0,0.1\n1,0.2\n")
    m2 = _write_map(tmp_path, tmp_path / "fake.ch10", {"psi": '"psi"'},
                    extra='time = { column = "t", unit = "s" }')
    with pytest.raises(SourceError, match="unknown file type '.ch10'"):
        import_flight(tmp_path / "fake.ch10", tmp_path / "b.mcap", map_path=m2)
    with pytest.raises(SourceError, match="give --map"):
        import_flight(clean / "flight.ch10", tmp_path / "c.mcap")


def test_real_recording_words_through_import(tmp_path: Path) -> None:
    """pcm.c10 (the Heim METS pattern, no D or C groups): its frame counter (channel 55,
    word 2) imported by location into an ICD topic with a scale, every frame's value and
    time; the day-of-year time takes its year from the TMATS recording date."""
    m = _write_map(tmp_path, DATA / "pcm.c10",
                   {"psi": "{ channel = 55, word = 2, scale = 1e-5, unit = \"rad\" }"})
    res = import_flight(DATA / "pcm.c10", tmp_path / "p.mcap", map_path=m)
    f = read_flight(res.path, workers=1)
    v = np.rint(f.topics[AZIMUTH_TOPIC].fields["psi"] / 1e-5).astype(int)
    assert v.size == 884 and np.all(np.diff(v) == 1) and v[0] == 0x48E0
    assert str(np.datetime64(int(f.topics[AZIMUTH_TOPIC].t_ns[0]), "ns"))[:10] == "2009-04-07"
    # the packets not read, counted by type: pychapter10's walk counts the same
    import ch10_reference as ref
    from mcap.reader import make_reader

    with open(res.path, "rb") as fh:
        md = next(m for m in make_reader(fh).iter_metadata() if m.name == "rascal.import")
    skipped = json.loads(md.metadata["packets_not_read"])
    theirs = [q["data_type"] for q in ref.packets(DATA / "pcm.c10")]
    assert skipped["0x19 MIL-STD-1553 F1"] == theirs.count(0x19) == 16
    assert skipped["0x38 ARINC 429 F0"] == theirs.count(0x38)
    assert skipped["0x09 PCM F1"] == theirs.count(0x09) - 1  # all but channel 55's


@pytest.mark.slow
def test_batch_imports_once_then_reduces(tmp_path: Path) -> None:
    """A campaign whose flight is a Chapter 10 recording (named ``.tmp``, its map in the
    manifest): imported into ``OUT/.imports/``, then reduced; rerun: skipped; a new
    calibration: reduced again from the same import (not imported again); the map
    changed: imported again and reduced; a recording without a map: that flight fails,
    saying so."""
    clean = write_recording_folder(tmp_path / "sim", simulate_recording(
        CFG, SimulationOptions(duration_s=8.0, seed=6, scenario="maneuver")), CFG)
    shutil.copy(clean / "flight.ch10", tmp_path / "R1.tmp")
    shutil.copy(clean / "import-map.toml", tmp_path / "map.toml")
    shutil.copy(clean / "flight.ch10", tmp_path / "R2.ch10")
    man = tmp_path / "campaign.toml"
    man.write_text(f'[defaults]\nconfig = "{clean / "aircraft.toml"}"\n\n'
                   '[[flight]]\npath = "R1.tmp"\nid = "R1"\nmap = "map.toml"\n\n'
                   '[[flight]]\npath = "R2.ch10"\n')
    out = tmp_path / "out"
    args = ["-q", "batch", str(man), "--out", str(out), "--no-plots", "--workers", "1"]
    err = io.StringIO()
    with redirect_stderr(err), redirect_stdout(io.StringIO()):
        assert main(args) == 1  # R2 has no map
    t = pd.read_parquet(out / "campaign.parquet").set_index("id")
    assert t.loc["R1", "status"] == "ok", t.loc["R1", "error"]
    assert t.loc["R2", "status"] == "failed" and "needs an import map" in t.loc["R2", "error"]
    imp = out / ".imports" / "R1.mcap"
    assert imp.is_file() and (out / "R1" / "summary.json").is_file()
    stamp = imp.stat().st_mtime_ns
    man.write_text(man.read_text().replace('path = "R2.ch10"\n', 'path = "R2.ch10"\n'
                                           'map = "map.toml"\n'))
    with redirect_stderr(io.StringIO()), redirect_stdout(io.StringIO()):
        assert main(args) == 0
    t = pd.read_parquet(out / "campaign.parquet").set_index("id")
    assert t.loc["R1", "status"] == "skipped" and t.loc["R2", "status"] == "ok"
    from rascal_reduce.physics.calibration import shipped_calibration_path

    cal = tmp_path / "cal.toml"
    cal.write_text(shipped_calibration_path().read_text() + "\n# recalibrated\n")
    with redirect_stderr(io.StringIO()), redirect_stdout(io.StringIO()):
        assert main([*args, "--calibration", str(cal)]) == 0
    t = pd.read_parquet(out / "campaign.parquet").set_index("id")
    assert t.loc["R1", "status"] == "ok" and imp.stat().st_mtime_ns == stamp
    (tmp_path / "map.toml").write_text((tmp_path / "map.toml").read_text() + "# edited\n")
    with redirect_stderr(io.StringIO()), redirect_stdout(io.StringIO()):
        assert main([*args, "--calibration", str(cal)]) == 0
    t = pd.read_parquet(out / "campaign.parquet").set_index("id")
    assert t.loc["R1", "status"] == "ok" and imp.stat().st_mtime_ns != stamp


def test_analog_azimuth_and_a_lost_time_source(tmp_path: Path) -> None:
    """The azimuth recorded as an analog channel (a resolver digitised at 1 kHz, Analog
    Format 1, named in the TMATS R group ``AMN``): imported by its name at its own
    instants (1 ms apart from the flight's start), equal to the MCAP's azimuth to the
    16-bit step; the IRIG source lost for 3 s and back: two warnings, the time
    continuous through them (the recorder keeps its own), and both problem lines of the
    imported flight when it is read."""
    d = write_recording_folder(tmp_path / "sim", simulate_recording(
        CFG, SimulationOptions(duration_s=8.0, seed=7),
        RecordingOptions(faults=("time",), analog_azimuth=True)), CFG)
    with pytest.warns(Warning) as ws:
        res = import_flight(d / "flight.ch10", tmp_path / "a.mcap", map_path=d / "import-map.toml")
    text = [str(w.message) for w in ws]
    assert any("the external time source is lost" in t for t in text)
    assert any("the external time source is back" in t for t in text)
    assert not res.lost_spans_ns
    flight = read_flight(res.path, workers=1)  # the reader says so again, as problems
    said = [p for p in flight.problems if p.startswith("the recording: ")]
    assert len(said) == 2 and "lost" in said[0] and "back" in said[1], flight.problems
    a = flight.topics[AZIMUTH_TOPIC]
    b = read_flight(d / "flight.mcap", workers=1).topics[AZIMUTH_TOPIC]
    assert a.t_ns.size == b.t_ns.size == 8000
    assert np.max(np.abs(a.t_ns - b.t_ns)) <= 100 and np.all(np.abs(np.diff(a.t_ns) - 1e6) <= 100)
    step = 2 * np.pi / 65536
    err = np.angle(np.exp(1j * (a.fields["psi"] - b.fields["psi"])))
    assert np.max(np.abs(err)) <= step / 2 + 1e-12


def test_mutated_recordings_are_read_to_the_damage_or_refused(tmp_path: Path) -> None:
    """A short recording, damaged 60 ways (bytes flipped at random, runs of garbage
    written over it, the file cut anywhere; seeded): ``inspect`` and ``import`` never fail
    with anything but one of the project's errors (exit 2, one line), and an import that
    succeeds keeps only samples outside the spans it reports lost."""
    from rascal_reduce.core.errors import RascalError

    d = write_recording_folder(tmp_path / "sim", simulate_recording(
        CFG, SimulationOptions(duration_s=5.0, seed=8)), CFG)
    good = (d / "flight.ch10").read_bytes()
    rng = np.random.default_rng(23)
    outcomes = {"imported": 0, "refused": 0}
    for i in range(60):
        b = bytearray(good)
        kind = i % 3
        if kind == 0:
            for pos in rng.integers(0, len(b), int(rng.integers(1, 40))):
                b[int(pos)] ^= int(rng.integers(1, 256))
        elif kind == 1:
            a = int(rng.integers(0, len(b) - 2000))
            b[a:a + int(rng.integers(10, 2000))] = rng.integers(
                0, 256, 2000, dtype=np.uint8).tobytes()[:len(b[a:a + 2000])]
        else:
            b = b[:int(rng.integers(30, len(b)))]
        p = tmp_path / f"m{i}.ch10"
        p.write_bytes(bytes(b))
        code, _out, err = _cli("inspect", str(p))
        assert code in (0, 2), err
        try:
            with warnings.catch_warnings(record=True):
                warnings.simplefilter("always")
                res = import_flight(p, tmp_path / f"m{i}.mcap",
                                    map_path=d / "import-map.toml")
        except RascalError as exc:
            assert exc.exit_code == 2 and "\n" not in str(exc), exc
            outcomes["refused"] += 1
            continue
        outcomes["imported"] += 1
        f = read_flight(res.path, workers=1)
        for a, b_ in res.lost_spans_ns:
            for td in f.topics.values():
                assert not np.any((td.t_ns > a) & (td.t_ns < b_)), (i, a, b_)
    assert outcomes["imported"] > 20 and outcomes["refused"] > 0, outcomes


def test_batch_dates_a_recording_by_its_setup_record_alone(clean: Path, tmp_path: Path) -> None:
    """``batch`` dates a Chapter 10 flight (for date-ranged calibration sets) by its TMATS
    recording date (R-1\\RI4): the flight's first day (truth.json), read from the setup
    record at the recording's start, so the walk stops after that one packet; the setup
    record's text is the one the whole recording opens with."""
    import datetime as dt

    from rascal_reduce.campaign.batch import _flight_date
    from rascal_reduce.campaign.manifest import FlightSpec
    from rascal_reduce.flightlog.ch10.packets import TMATS, scan_packets
    from rascal_reduce.flightlog.ch10.recording import open_recording, setup_tmats

    t0 = json.loads((clean / "truth.json").read_text())["simulation"]["t_start_ns"]
    day = dt.datetime.fromtimestamp(t0 / 1e9, dt.UTC).date()
    assert _flight_date(FlightSpec("c", clean / "flight.ch10")) == day
    data = (clean / "flight.ch10").read_bytes()
    lead = scan_packets(data, leading=TMATS).packets
    assert len(lead) == 1 and int(lead.data_type[0]) == TMATS
    (tmp_path / "head.ch10").write_bytes(data[:int(lead.packet_length[0])])
    assert _flight_date(FlightSpec("h", tmp_path / "head.ch10")) == day
    with open_recording(clean / "flight.ch10") as rec:
        assert rec.tmats is not None
        setup = setup_tmats(clean / "flight.ch10")
        assert setup is not None and setup.text == rec.tmats.text
