"""inspect_flight on files with known rates, a known dropout and known invalid samples."""

from __future__ import annotations

import json

import numpy as np
from test_flightlog_helpers import T0_NS, cut_blocks, write_bytes, write_plain_mcap

from rascal_reduce.flightlog import read_flight
from rascal_reduce.flightlog.schemas import AZIMUTH_TOPIC, HUB_FORCE_TOPIC, laser_topic
from rascal_reduce.products.inspect import inspect_flight


def _series():
    """Azimuth at exactly 1 kHz for 10 s with a 2 s dropout; lasers at 500 Hz with 7 nulls;
    hub force at 200 Hz, no gaps."""
    t_az = T0_NS + np.arange(10_000, dtype=np.int64) * 1_000_000
    # drop every sample strictly inside (3 s, 5 s): one interval of exactly 2 s remains
    rel = t_az - T0_NS
    t_az = t_az[(rel <= 3_000_000_000) | (rel >= 5_000_000_000)]
    t_l = T0_NS + np.arange(5_000, dtype=np.int64) * 2_000_000
    d1 = np.full(t_l.size, 0.1)
    d1[[3, 10, 500, 501, 502, 4000, 4999]] = np.nan
    t_h = T0_NS + 250_000 + np.arange(2_000, dtype=np.int64) * 5_000_000
    return {
        AZIMUTH_TOPIC: (t_az, {"psi": np.zeros(t_az.size)}),
        laser_topic(1): (t_l, {"d1": d1, "d2": np.ones(t_l.size), "d3": np.ones(t_l.size)}),
        HUB_FORCE_TOPIC: (t_h, {f: np.zeros(t_h.size) for f in ("fx", "fy", "fz")}),
    }


def test_rates_gaps_and_invalid_samples(tmp_path):
    rng = np.random.default_rng(1)
    data = write_plain_mcap(
        cut_blocks(_series(), rng),
        encoding="json",
        metadata={"flight_id": "G2"},
        extra_topics=["/video"],
    )
    ins = inspect_flight(read_flight(write_bytes(tmp_path, data)))
    by = {t.topic: t for t in ins.topics}
    az = by[AZIMUTH_TOPIC]
    assert az.rate_hz == 1000.0
    assert az.n_gaps == 1 and az.longest_gap_s == 2.0
    assert az.n_samples == 10_000 - 1999
    assert az.start_ns == T0_NS and az.end_ns == T0_NS + 9_999_000_000
    assert az.duration_s == 9.999
    las = by[laser_topic(1)]
    assert las.rate_hz == 500.0 and las.n_gaps == 0 and las.longest_gap_s is None
    assert las.invalid == {"d1": 7, "d2": 0, "d3": 0}
    hub = by[HUB_FORCE_TOPIC]
    assert hub.rate_hz == 200.0 and hub.n_gaps == 0
    assert [t.topic for t in ins.topics] == sorted(by)
    assert ins.start_ns == T0_NS and ins.end_ns == T0_NS + 9_999_000_000
    assert ins.metadata == {"flight_id": "G2"} and ins.ignored_topics == ("/video",)
    assert not ins.truncated and ins.problems == ()

    d = ins.to_dict()
    assert json.loads(json.dumps(d)) == d  # JSON-able as is
    assert d["topics"][2]["topic"] == AZIMUTH_TOPIC and d["topics"][2]["n_gaps"] == 1

    text = ins.format_text()
    assert "flight_id=G2" in text and "2023-11-14T22:13:20.000Z" in text
    row = next(line for line in text.splitlines() if line.startswith(AZIMUTH_TOPIC))
    assert row.split()[-3:] == ["1", "2.000", "0"]  # gaps, longest gap, invalid
    row = next(line for line in text.splitlines() if line.startswith(laser_topic(1)))
    assert row.split()[-1] == "d1=7" and "500.0" in row.split()


def test_truncated_flight_is_reported(tmp_path):
    rng = np.random.default_rng(2)
    data = write_plain_mcap(cut_blocks(_series(), rng), encoding="protobuf")
    fl = read_flight(write_bytes(tmp_path, data[: len(data) // 2]))
    ins = inspect_flight(fl)
    assert ins.truncated and ins.recovered_until_ns == fl.recovered_until_ns
    assert ins.end_ns == fl.recovered_until_ns
    assert "TRUNCATED: recovered until" in ins.format_text()
    assert ins.to_dict()["problems"] == list(fl.problems)


def _other_mcap(path):
    """An MCAP file of another tool: a 100 Hz IMU topic (100 messages, 0.99 s), a
    10 Hz status topic without a schema, an empty channel, and a metadata record."""
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2")
        sid = w.register_schema(name="imu.Sample", encoding="jsonschema",
                                data=b'{"type":"object"}')
        imu = w.register_channel(topic="/imu", message_encoding="json", schema_id=sid)
        st = w.register_channel(topic="/status", message_encoding="text", schema_id=0)
        w.register_channel(topic="/quiet", message_encoding="json", schema_id=sid)
        for i in range(100):
            w.add_message(imu, log_time=T0_NS + i * 10_000_000, data=b'{"ax": 1}',
                          publish_time=T0_NS)
        for i in range(10):
            w.add_message(st, log_time=T0_NS + i * 100_000_000, data=b"ok", publish_time=T0_NS)
        w.add_metadata("session", {"pilot": "A", "tail": "N123"})
        w.finish()
    return path


def test_inspect_shows_any_mcap(tmp_path, capsys):
    """An MCAP file without ICD topics is listed as `mcap info` lists it: each channel's
    topic, schema, encodings, message count, span and rate, and the metadata; then that
    no ICD topics were found and how to map them. Exit 0; `run` still refuses it (2)."""
    from rascal_reduce.cli import main

    path = _other_mcap(tmp_path / "other.mcap")
    assert main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out.splitlines()
    assert out[0] == f"{path}: an MCAP file without ICD topics (profile 'ros2')"
    rows = {ln.split()[0]: ln.split() for ln in out[2:5]}
    assert rows["/imu"] == ["/imu", "imu.Sample", "(jsonschema)", "json", "100", "0.990",
                           "100.0"]
    assert rows["/status"] == ["/status", "(none)", "text", "10", "0.900", "10.0"]
    assert rows["/quiet"] == ["/quiet", "imu.Sample", "(jsonschema)", "json", "0", "-", "-"]
    assert "metadata session: pilot=A, tail=N123" in out
    assert out[-1].startswith("No ICD topics") and "rascal-reduce import" in out[-1]
    assert main(["inspect", str(path), "--json"]) == 0
    doc = json.loads(capsys.readouterr().out)
    assert doc["icd"] is False and doc["metadata"] == {"session": {"pilot": "A", "tail": "N123"}}
    imu = next(c for c in doc["channels"] if c["topic"] == "/imu")
    assert imu["n_messages"] == 100 and abs(imu["rate_hz"] - 100.0) < 1e-9
    assert main(["run", str(path), "--out", str(tmp_path / "o")]) == 2
    assert "no ICD topics" in capsys.readouterr().err
