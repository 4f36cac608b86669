"""``rascal-reduce import``: CSV, Parquet and MATLAB recordings into the ICD flight log.

Oracles: a simulated flight (8 s ``nominal``, seed 5) read with ``read_flight`` and
written out per topic by the test's own exporters (CSV floats as ``repr``, exact); its
reduction (``blades.parquet``) against that of the imported flight; hand-computed unit
conversions (1 g = 9.80665 m/s², 1 in = 25.4 mm, 180° = π); an exact rational reference
(``fractions.Fraction``) for time in s; the ICD checks of the reader itself.
"""

from __future__ import annotations

import hashlib
import math
import warnings
from fractions import Fraction
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from scipy.io import savemat

from rascal_reduce.cli import main
from rascal_reduce.core.errors import AssumptionWarning
from rascal_reduce.flightlog.importer import (
    SourceError,
    SourceWarning,
    TimeMap,
    _Columns,
    _times,
    import_flight,
    time_unit_ns,
    topic_file_stem,
    topic_of_file_stem,
    unit_factor,
)
from rascal_reduce.flightlog.reader import Flight, read_flight
from rascal_reduce.flightlog.schemas import schema_for_topic
from rascal_reduce.physics.config import load_config, shipped_config_path
from rascal_reduce.sim.simulate import SimulationOptions, simulate_flight, write_simulation

#: the ICD's tolerance for the round trip (issue 16), rad
ROUND_TRIP_TOL_RAD = 1e-7
T0_NS = 1_772_445_600_000_000_000  # 2026-03-02T10:00:00Z
G0 = 9.80665  # standard gravity, m/s² (ISO 80000-3)
META = ["--flight-id", "F1", "--aircraft", "UH-60A 748", "--date", "2026-03-02",
        "--description", "test"]


@pytest.fixture(scope="module")
def sim(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The simulated flight, its laser calibration and its reduction (from the CLI)."""
    root = tmp_path_factory.mktemp("import")
    cfg = load_config(shipped_config_path())
    s = simulate_flight(cfg, SimulationOptions(duration_s=8.0, seed=5, scenario="nominal"))
    write_simulation(root / "sim", s, cfg)
    assert main(["-q", "calibrate", "fit", str(root / "sim" / "hangar.csv"), "--out",
                 str(root / "cal.toml")]) == 0
    paths = {"root": root, "flight": root / "sim" / "flight.mcap",
             "config": root / "sim" / "aircraft.toml", "cal": root / "cal.toml"}
    paths["reduced"] = _reduce(paths, paths["flight"], root / "reduced-original")
    return paths


@pytest.fixture(scope="module")
def original(sim: dict[str, Path]) -> Flight:
    return read_flight(sim["flight"], workers=1)


def _reduce(sim: dict[str, Path], flight: Path, out: Path) -> Path:
    assert main(["-q", "run", str(flight), "--config", str(sim["config"]), "--calibration",
                 str(sim["cal"]), "--out", str(out), "--no-plots", "--workers", "1"]) == 0
    return out


def _csv_text(v: np.ndarray) -> list[str]:
    """Floats as their shortest exact text, NaN as an empty cell."""
    return [repr(float(x)) if x == x else "" for x in v.tolist()]


def _write_csv(path: Path, header: list[str], cols: list[list[str]], sep: str = ",",
               after_header: tuple[str, ...] = ()) -> None:
    lines = [sep.join(header), *after_header] + [sep.join(r) for r in zip(*cols, strict=True)]
    path.write_text("\n".join(lines) + "\n")


def export_topics(flight: Flight, folder: Path, fmt: str) -> Path:
    """The test's own exporter: one file per topic, ``t_ns`` and the ICD fields."""
    folder.mkdir(parents=True)
    for topic, td in flight.topics.items():
        stem = folder / topic_file_stem(topic)
        if fmt == "csv":
            cols = [[str(t) for t in td.t_ns.tolist()]] + [_csv_text(v)
                                                           for v in td.fields.values()]
            _write_csv(stem.with_suffix(".csv"), ["t_ns", *td.fields], cols)
        elif fmt == "parquet":
            pd.DataFrame({"t_ns": td.t_ns, **td.fields}).to_parquet(
                stem.with_suffix(".parquet"), index=False)
        else:
            savemat(stem.with_suffix(".mat"), {"t_ns": td.t_ns.reshape(-1, 1),
                                               **{k: v.reshape(-1, 1)
                                                  for k, v in td.fields.items()}})
    return folder


def _err_lines(capsys: pytest.CaptureFixture[str]) -> list[str]:
    return [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]


def _same_samples(a: Flight, b: Flight) -> None:
    assert set(a.topics) == set(b.topics)
    for topic, ta in a.topics.items():
        tb = b.topics[topic]
        np.testing.assert_array_equal(tb.t_ns, ta.t_ns, err_msg=topic)
        for name, v in ta.fields.items():
            np.testing.assert_array_equal(tb.fields[name], v, err_msg=f"{topic} {name}")


# --------------------------------------------------------------------------- round trips


@pytest.mark.parametrize(("fmt", "encoding"), [("csv", "json"), ("parquet", "protobuf"),
                                               ("mat", "json")])
def test_round_trip_reduces_to_the_same_blades(sim: dict[str, Path], original: Flight,
                                               fmt: str, encoding: str) -> None:
    folder = export_topics(original, sim["root"] / f"src-{fmt}", fmt)
    out = sim["root"] / f"imported-{fmt}.mcap"
    assert main(["-q", "import", str(folder), "--out", str(out), "--encoding", encoding,
                 *META]) == 0
    back = read_flight(out, workers=1)
    # the reader's ICD checks: no problem, the encoding asked for, the metadata given
    assert back.problems == () and not back.truncated and back.ignored_topics == ()
    assert {td.message_encoding for td in back.topics.values()} == {encoding}
    assert back.metadata["flight_id"] == "F1" and back.metadata["aircraft"] == "UH-60A 748"
    assert back.metadata["import_source"] == str(folder)
    _same_samples(original, back)
    a = pd.read_parquet(sim["reduced"] / "blades.parquet")
    b = pd.read_parquet(_reduce(sim, out, sim["root"] / f"reduced-{fmt}") / "blades.parquet")
    assert list(a.columns) == list(b.columns) and len(a) == len(b) > 0
    np.testing.assert_array_equal(b["t_ns"], a["t_ns"])
    diff = np.abs(b.drop(columns="t_ns").to_numpy() - a.drop(columns="t_ns").to_numpy())
    assert np.array_equal(np.isnan(diff), np.isnan(a.drop(columns="t_ns").to_numpy()))
    assert np.nanmax(diff) <= ROUND_TRIP_TOL_RAD  # measured: 0 (bit for bit)


def test_file_names_of_every_topic() -> None:
    topics = ["/rotor/azimuth", "/aircraft/hub_force"] + [
        f"/blade/{k}/{s}" for k in (1, 2, 9, 10, 12) for s in ("accel", "laser")]
    for t in topics:
        assert topic_of_file_stem(topic_file_stem(t)) == t
    assert topic_file_stem("/aircraft/hub_force") == "aircraft_hub_force"
    for stem in ("blade_0_accel", "blade_01_accel", "blade1_accel", "rotor_azimuth_2",
                 "hangar"):
        assert topic_of_file_stem(stem) is None


# --------------------------------------------------------------------------- invalid samples


@pytest.mark.parametrize("encoding", ["json", "protobuf"])
def test_empty_cells_and_nan_are_invalid_samples(tmp_path: Path, encoding: str) -> None:
    rng = np.random.default_rng(11)
    n = 200
    t = T0_NS + np.arange(n, dtype=np.int64) * 1_000_000
    vals = rng.normal(0.0, 50.0, (4, n))
    bad = rng.random((4, n)) < 0.1
    src = tmp_path / "src"
    src.mkdir()
    text = ["t_ns,f1,f2,l1,l2"]
    spelled = ["", "NaN", "nan", "NA"]  # the spellings of an empty cell
    for i in range(n):
        cells = [spelled[(i + j) % 4] if bad[j, i] else repr(float(vals[j, i]))
                 for j in range(4)]
        text.append(",".join([str(t[i]), *cells]))
    (src / "blade_1_accel.csv").write_text("\n".join(text) + "\n")
    psi = rng.uniform(0.0, 2 * np.pi, n)
    psi[::17] = np.nan
    pd.DataFrame({"t_ns": t, "psi": pd.array(psi, dtype="Float64")}).to_parquet(
        src / "rotor_azimuth.parquet")  # NaN as Parquet nulls
    d = rng.uniform(0.05, 0.2, (3, n))
    d[1, 5:9] = np.nan
    savemat(src / "blade_1_laser.mat", {"t_ns": t[:, None], "d1": d[0][:, None],
                                        "d2": d[1][:, None], "d3": d[2][:, None]})
    res = import_flight(src, tmp_path / "f.mcap", encoding=encoding,
                        metadata=dict(zip(("flight_id", "aircraft", "date", "description"),
                                          META[1::2], strict=True)))
    fl = read_flight(res.path, workers=1)
    acc = fl.topics["/blade/1/accel"]
    for j, name in enumerate(("f1", "f2", "l1", "l2")):
        expect = np.where(bad[j], np.nan, vals[j])
        np.testing.assert_array_equal(acc.fields[name], expect)
        assert acc.n_nonfinite[name] == bad[j].sum()
    np.testing.assert_array_equal(fl.topics["/rotor/azimuth"].fields["psi"], psi)
    np.testing.assert_array_equal(fl.topics["/blade/1/laser"].fields["d2"], d[1])
    assert res.n_invalid["/blade/1/accel"] == bad.sum()
    assert res.n_invalid["/blade/1/laser"] == 4


# --------------------------------------------------------------------------- the map

MAP = """
[flight]
flight_id = "GS-0412"
aircraft = "RASCAL UH-60A 748"
date = 2026-03-02T10:00:00Z
test_card = 7

[[source]]
file = "wide.csv"
delimiter = ";"
skip_rows_after_header = 1
time = { column = "Time", unit = "s", start = "2026-03-02T10:00:00Z" }

[source.topics."/rotor/azimuth"]
psi = { column = "PSI", unit = "deg" }

[source.topics."/blade/1/accel"]
f1 = { column = "B1F1", unit = "g" }
f2 = { column = "B1F2", unit = "g", scale = 2.0, offset = -0.5 }
l1 = { column = "B1L1", unit = "m/s²", scale = -1 }
l2 = "B1L2"

[source.topics."/blade/1/laser"]
drop_empty_rows = true
d1 = { column = "B1D1", unit = "mm" }
d2 = { column = "B1D2", unit = "in" }
d3 = { column = "B1D3", unit = "mm", offset = 100.0 }

[source.topics."/aircraft/hub_force"]
fx = "AX"
fy = "AY"
fz = { column = "AZ", unit = "ft/s^2" }

[[source]]
file = "blade2.parquet"
time = { start_ns = 1772445600000000000, rate_hz = 3000.0 }

[source.topics."/blade/2/accel"]
f1 = "a"
f2 = "b"
l1 = "c"
l2 = "d"

[[source]]
file = "blade2_laser.mat"

[source.topics."/blade/2/laser"]
time = { column = "t", unit = "s" }
d1 = "x1"
d2 = "x2"
d3 = "x3"
"""


def _wide_sources(folder: Path, rng: np.random.Generator) -> dict[str, np.ndarray]:
    """The map's three files; returns their raw columns (the oracle's inputs)."""
    n = 1000
    raw = {"Time": np.arange(n) / 1000.0 + rng.uniform(-2e-4, 2e-4, n),
           "PSI": rng.uniform(-180.0, 540.0, n)}
    for c in ("B1F1", "B1F2", "B1L1", "B1L2", "AX", "AY", "AZ"):
        raw[c] = rng.normal(0.0, 3.0, n)
    for c in ("B1D1", "B1D2", "B1D3"):
        v = rng.uniform(1.0, 150.0, n)
        v[1::2] = np.nan  # the lasers at half rate: empty cells on odd rows
        raw[c] = v
    names = list(raw)
    _write_csv(folder / "wide.csv", names, [_csv_text(raw[c]) for c in names], sep=";",
               after_header=(";".join("-" for _ in names),))  # a units line, skipped
    b2 = {c: rng.normal(0.0, 10.0, 300) for c in "abcd"}
    pd.DataFrame(b2).to_parquet(folder / "blade2.parquet")
    t_s = 1_772_445_600.0 + np.cumsum(rng.uniform(1e-3, 3e-3, 50))  # absolute s, double
    lz = {f"x{i}": rng.uniform(0.05, 0.2, 50)[:, None] for i in (1, 2, 3)}
    savemat(folder / "blade2_laser.mat", {"t": t_s[:, None], **lz})
    return {**raw, **b2, "t": t_s, **{k: v[:, 0] for k, v in lz.items()}}


def _ns_of_seconds(t_s: np.ndarray, start_ns: int = 0) -> np.ndarray:
    """The slow, exact reference: each double's exact value in ns, rounded half to even."""
    return np.array([start_ns + round(Fraction(x) * 10**9) for x in t_s.tolist()],
                    dtype=np.int64)


def test_map_wide_file_units_scale_offset_and_time(tmp_path: Path,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    raw = _wide_sources(tmp_path, np.random.default_rng(3))
    (tmp_path / "gs.toml").write_text(MAP)
    out = tmp_path / "out" / "gs.mcap"  # a folder that does not exist yet
    assert main(["import", str(tmp_path), "--map", str(tmp_path / "gs.toml"), "--out",
                 str(out), "--flight-id", "GS-0412b", "--meta", "pilot=J. Doe"]) == 0
    err = _err_lines(capsys)
    fl = read_flight(out, workers=1)
    assert fl.problems == ()
    md = fl.metadata
    assert md["flight_id"] == "GS-0412b" and md["aircraft"] == "RASCAL UH-60A 748"
    assert md["date"] == "2026-03-02T10:00:00+00:00" and md["test_card"] == "7"
    assert md["pilot"] == "J. Doe" and md["import_map"] == str(tmp_path / "gs.toml")
    assert md["import_map_sha256"] == hashlib.sha256(MAP.encode()).hexdigest()
    # only the description was assumed, and the azimuth wrapped: the two warning lines
    assert [ln for ln in err if "warning" in ln and "assumed" in ln] == [
        ln for ln in err if "'description' not given" in ln]
    assert any("azimuth samples outside [0, 2π) wrapped" in ln for ln in err)

    t = _ns_of_seconds(raw["Time"], T0_NS)
    az = fl.topics["/rotor/azimuth"]
    np.testing.assert_array_equal(az.t_ns, t)
    np.testing.assert_allclose(az.fields["psi"], np.mod(raw["PSI"], 360.0) * np.pi / 180.0,
                               rtol=1e-12, atol=1e-12)
    assert az.fields["psi"].min() >= 0.0 and az.fields["psi"].max() < 2 * np.pi
    acc = fl.topics["/blade/1/accel"].fields
    np.testing.assert_allclose(acc["f1"], raw["B1F1"] * G0, rtol=1e-15)
    np.testing.assert_allclose(acc["f2"], (raw["B1F2"] * 2.0 - 0.5) * G0, rtol=1e-15)
    np.testing.assert_array_equal(acc["l1"], -raw["B1L1"])
    np.testing.assert_array_equal(acc["l2"], raw["B1L2"])  # no unit: SI, exact
    las = fl.topics["/blade/1/laser"]
    np.testing.assert_array_equal(las.t_ns, t[::2])  # the empty rows dropped
    np.testing.assert_allclose(las.fields["d1"], raw["B1D1"][::2] / 1000.0, rtol=1e-15)
    np.testing.assert_allclose(las.fields["d2"], raw["B1D2"][::2] * 0.0254, rtol=1e-15)
    np.testing.assert_allclose(las.fields["d3"], (raw["B1D3"][::2] + 100.0) / 1000.0,
                               rtol=1e-15)
    hub = fl.topics["/aircraft/hub_force"].fields
    np.testing.assert_allclose(hub["fz"], raw["AZ"] * 0.3048, rtol=1e-15)
    b2 = fl.topics["/blade/2/accel"]
    np.testing.assert_array_equal(  # start + round(i · 1e9 / rate)
        b2.t_ns, T0_NS + np.array([round(Fraction(i * 10**9, 3000)) for i in range(300)]))
    np.testing.assert_array_equal(b2.fields["l1"], raw["c"])
    l2 = fl.topics["/blade/2/laser"]
    np.testing.assert_array_equal(l2.t_ns, _ns_of_seconds(raw["t"]))
    np.testing.assert_array_equal(l2.fields["d3"], raw["x3"])


def test_unit_factors() -> None:
    """Hand-computed: 1 g = 9.80665 m/s² exactly, 1 in = 25.4 mm, 180 deg = π rad."""
    assert unit_factor("g", "m/s^2", "x") == G0
    for spelled in (" m/s2 ", "m s^-2", "m·s⁻²", "m/s/s", "m/s**2", "m/s²"):
        assert unit_factor(spelled, "m/s^2", "x") == 1.0, spelled
    assert unit_factor("in", "m", "x") == 25.4 * unit_factor("mm", "m", "x")
    assert 180.0 * unit_factor("deg", "rad", "x") == math.pi
    assert unit_factor("°", "rad", "x") == unit_factor("deg", "rad", "x")
    with pytest.raises(SourceError, match=r"^f\.csv: column 'A': unit 'mm' is a length"):
        unit_factor("mm", "m/s^2", "f.csv: column 'A'")


def test_time_in_seconds_is_rounded_to_the_exact_ns() -> None:
    """Against the exact rational value of each double: absolute epoch seconds (238 ns
    resolution), relative ms, negative times before a start."""
    rng = np.random.default_rng(8)
    for unit, scale, start in (("s", 1.0, 0), ("ms", 1.0, T0_NS), ("s", -1.0, T0_NS),
                               ("us", 1.0, T0_NS), ("µs", 1000.0, T0_NS)):
        v = (1.7e9 if start == 0 else 0.0) + scale * rng.uniform(0.0, 3600.0, 2000)
        per = time_unit_ns(unit, "x")
        assert per == {"s": 10**9, "ms": 10**6, "us": 10**3, "µs": 10**3}[unit]
        cols = _Columns(Path("x.csv"), ("t",), {"t": v}, {})
        got = _times(cols, TimeMap("t", per, start), np.arange(v.size))
        expect = [start + round(Fraction(x) * per) for x in v.tolist()]
        # the fraction of a unit is rounded once, in float64: at most 1 ns off
        assert np.max(np.abs(got - np.array(expect, dtype=np.int64))) <= 1
        assert np.mean(got == np.array(expect)) > 0.99


def test_metadata_defaults_are_warnings(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    t = T0_NS + np.arange(10) * 1_000_000
    pd.DataFrame({"t_ns": t, "psi": np.linspace(0, 6, 10)}).to_csv(
        src / "rotor_azimuth.csv", index=False)
    with warnings.catch_warnings(record=True) as got:
        warnings.simplefilter("always")
        res = import_flight(src, tmp_path / "F-17.mcap")
    assumed = [str(w.message) for w in got if issubclass(w.category, AssumptionWarning)]
    assert [a.split("'")[1] for a in assumed] == ["flight_id", "aircraft", "date",
                                                  "description"]
    assert res.metadata["flight_id"] == "F-17"
    assert res.metadata["date"] == "2026-03-02T10:00:00+00:00"
    assert read_flight(res.path, workers=1).metadata == res.metadata


def test_exact_repeated_rows_are_dropped(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    t = T0_NS + np.array([0, 1, 1, 2, 3, 3, 3, 4]) * 1_000_000
    psi = np.array([0.1, 0.2, 0.2, 0.3, np.nan, np.nan, np.nan, 0.5])
    pd.DataFrame({"t_ns": t, "psi": psi}).to_parquet(src / "rotor_azimuth.parquet")
    with pytest.warns(SourceWarning, match=r"column 't_ns': 3 rows repeat the previous row"):
        import_flight(src, tmp_path / "f.mcap", metadata={"flight_id": "x"})
    az = read_flight(tmp_path / "f.mcap", workers=1).topics["/rotor/azimuth"]
    np.testing.assert_array_equal(az.t_ns, T0_NS + np.arange(5) * 1_000_000)
    np.testing.assert_array_equal(az.fields["psi"], [0.1, 0.2, 0.3, np.nan, 0.5])


# --------------------------------------------------------------------------- errors


def _azimuth_csv(folder: Path, rows: list[str], header: str = "t_ns,psi",
                 name: str = "rotor_azimuth.csv") -> Path:
    folder.mkdir(exist_ok=True)
    (folder / name).write_text("\n".join([header, *rows]) + "\n")
    return folder


GOOD = [f"{T0_NS + i * 1_000_000},{0.1 * i}" for i in range(5)]
WIDE = "Time;B1F1;B1F2;B1L1;B1L2\n0.0;1;2;3;4\n0.001;1;2;3;4\n"
ACCEL_MAP = """
[[source]]
file = "w.csv"
delimiter = ";"
time = {{ column = "Time", unit = "s", start_ns = 1772445600000000000 }}
[source.topics."{topic}"]
f1 = {{ column = "B1F1", unit = "{unit}" }}
f2 = "B1F2"
l1 = "B1L1"
l2 = "B1L2"
{extra}
"""


def _map(folder: Path, *, topic: str = "/blade/1/accel", unit: str = "g", extra: str = "",
         text: str | None = None, data: str = WIDE) -> list[str]:
    folder.mkdir(exist_ok=True)
    (folder / "w.csv").write_text(data)
    (folder / "m.toml").write_text(text or ACCEL_MAP.format(topic=topic, unit=unit,
                                                            extra=extra))
    return [str(folder), "--map", str(folder / "m.toml")]


ISO_MAP = """
[[source]]
file = "w.csv"
time = { column = "Time", unit = "iso8601" }
[source.topics."/rotor/azimuth"]
psi = "PSI"
"""


def _case(name: str, tmp: Path) -> tuple[list[str], list[str]]:
    """The CLI arguments of one bad source, and what its one error line must contain."""
    src = tmp / "src"
    rows = list(GOOD)
    if name == "missing column":
        return [str(_azimuth_csv(src, rows, header="t_ns,phi"))], [
            "rotor_azimuth.csv: missing column 'psi'", "(the file has t_ns, phi)"]
    if name == "time not increasing":
        rows[3] = f"{T0_NS + 1_000_000},0.9"
        return [str(_azimuth_csv(src, rows))], [
            "rotor_azimuth.csv: column 't_ns': time does not increase at row 4"]
    if name == "same time, other values":
        rows[2] = rows[1].rsplit(",", 1)[0] + ",0.7"
        return [str(_azimuth_csv(src, rows))], ["column 't_ns': time does not increase at row 3"]
    if name == "empty time":
        rows[2] = ",0.2"
        return [str(_azimuth_csv(src, rows))], ["column 't_ns': empty or non-finite time at row 3"]
    if name == "not a number":
        rows[1] = f"{T0_NS + 1_000_000},abc"
        return [str(_azimuth_csv(src, rows))], ["rotor_azimuth.csv: column 'psi': not a number",
                                                "'abc'"]
    if name == "float ns":
        src.mkdir()
        pd.DataFrame({"t_ns": (T0_NS + np.arange(3) * 1e6).astype(float), "psi": [0.0] * 3}
                     ).to_parquet(src / "rotor_azimuth.parquet")
        return [str(src)], ["rotor_azimuth.parquet: column 't_ns': time in ns stored as floating"]
    if name == "unknown topic (folder)":
        return [str(_azimuth_csv(src, rows, name="blade1_accel.csv"))], [
            "blade1_accel.csv: unknown topic 'blade1_accel'"]
    if name == "unknown topic (map)":
        return _map(src, topic="/blade/1/acc"), ["m.toml: source[0]", "w.csv",
                                                 "unknown topic '/blade/1/acc'"]
    if name == "unit does not parse":
        return _map(src, unit="furlong"), ["w.csv: column 'B1F1'", "unit 'furlong' does not "
                                           "parse"]
    if name == "unit of another quantity":
        return _map(src, unit="mm"), ["w.csv: column 'B1F1'", "unit 'mm' is a length"]
    if name == "missing column (map)":
        return _map(src, text=ACCEL_MAP.format(topic="/blade/1/accel", unit="g", extra="")
                    .replace('"B1L2"', '"B1L9"')), ["w.csv: missing column 'B1L9'"]
    if name == "unknown map key":
        return _map(src, text=ACCEL_MAP.format(topic="/blade/1/accel", unit="g", extra="")
                    .replace('delimiter = ";"', 'delimter = ";"')), [
            "m.toml: unknown key 'source[0].delimter' (expected one of file, time,"]
    if name == "unknown field key":
        return _map(src, extra='f5 = "X"'), ["m.toml: source[0] topic '/blade/1/accel': "
                                             "unknown key 'f5'"]
    if name == "unknown key of a field":
        return _map(src, unit='g", colum = "X'), [
            "m.toml: source[0] topic '/blade/1/accel' field 'f1': unknown key 'colum' "
            "(expected one of column, unit, scale, offset)"]
    if name == "start without offset":
        return _map(src, text=ACCEL_MAP.format(topic="/blade/1/accel", unit="g", extra="")
                    .replace("start_ns = 1772445600000000000", 'start = "2026-03-02T10:00"')), [
            "m.toml: source[0] topic '/blade/1/accel' time 'start': '2026-03-02T10:00' has no "
            "UTC offset"]
    if name == "bad time unit":
        return _map(src, text=ACCEL_MAP.format(topic="/blade/1/accel", unit="g", extra="")
                    .replace('unit = "s"', 'unit = "sec"')), [
            "w.csv: column 'Time': time unit 'sec' does not parse"]
    if name == "text time without offset":
        data = "Time,PSI\n2026-03-02T10:00:00Z,0.1\n2026-03-02 10:00:00.001,0.2\n"
        return _map(src, text=ISO_MAP, data=data), [
            "w.csv: column 'Time': time '2026-03-02 10:00:00.001' at row 2 has no UTC offset"]
    assert name == "output exists"
    (tmp / "out.mcap").write_bytes(b"keep")
    return [str(_azimuth_csv(src, rows))], ["out.mcap: exists (use --overwrite to replace it)"]


CASES = ["missing column", "time not increasing", "same time, other values", "empty time",
         "not a number", "float ns", "unknown topic (folder)", "unknown topic (map)",
         "unit does not parse", "unit of another quantity", "missing column (map)",
         "unknown map key", "unknown field key", "unknown key of a field",
         "start without offset", "bad time unit", "text time without offset",
         "output exists"]


@pytest.mark.parametrize("case", CASES)
def test_bad_source_exits_2_with_one_line(tmp_path: Path, case: str,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    args, expect = _case(case, tmp_path)
    out = tmp_path / "out.mcap"
    before = out.read_bytes() if out.exists() else None
    assert main(["import", *args, "--out", str(out), *META]) == 2
    err = _err_lines(capsys)
    assert len(err) == 1, err
    assert err[0].startswith(("rascal-reduce: error: ", "rascal-reduce import: error: "))
    assert err[0].count("rascal-reduce") == 1, err[0]  # the program's name once
    for part in expect:
        assert part in err[0], (part, err[0])
    # nothing written, nothing left behind
    assert (out.read_bytes() if out.exists() else None) == before
    assert not [p for p in tmp_path.iterdir() if p.name.startswith(".out.mcap")]


def test_every_icd_field_is_a_column_name() -> None:
    """The folder layout's columns are the ICD's field names (the oracle of the docs)."""
    fields = {t: schema_for_topic(t).fields  # type: ignore[union-attr]
              for t in ("/rotor/azimuth", "/blade/1/accel", "/blade/1/laser",
                        "/aircraft/hub_force")}
    assert fields == {"/rotor/azimuth": ("psi",), "/blade/1/accel": ("f1", "f2", "l1", "l2"),
                      "/blade/1/laser": ("d1", "d2", "d3"),
                      "/aircraft/hub_force": ("fx", "fy", "fz")}


def test_one_file_with_a_map_and_overwrite(tmp_path: Path,
                                           capsys: pytest.CaptureFixture[str]) -> None:
    """SRC a file: the map's sources without ``file`` read it; ``--overwrite`` replaces."""
    (tmp_path / "w.csv").write_text(WIDE)
    text = ACCEL_MAP.format(topic="/blade/1/accel", unit="g", extra="").replace(
        'file = "w.csv"\n', "")
    (tmp_path / "m.toml").write_text(text)
    out = tmp_path / "f.mcap"
    out.write_bytes(b"old")
    args = ["-q", "import", str(tmp_path / "w.csv"), "--map", str(tmp_path / "m.toml"),
            "--out", str(out), *META]
    assert main(args) == 2 and out.read_bytes() == b"old"
    assert main([*args, "--overwrite"]) == 0
    acc = read_flight(out, workers=1).topics["/blade/1/accel"]
    np.testing.assert_array_equal(acc.t_ns, [T0_NS, T0_NS + 1_000_000])
    np.testing.assert_array_equal(acc.fields["f1"], [G0, G0])
    np.testing.assert_array_equal(acc.fields["l2"], [4.0, 4.0])
    capsys.readouterr()


def test_columns_a_per_topic_file_does_not_use_are_reported(tmp_path: Path) -> None:
    src = _azimuth_csv(tmp_path / "src", [f"{r},{i * 1e-3}" for i, r in enumerate(GOOD)],
                       header="t_ns,psi,time_s")
    with pytest.warns(SourceWarning, match=r"rotor_azimuth\.csv: columns time_s are not ICD"):
        import_flight(src, tmp_path / "f.mcap", metadata={"flight_id": "x"})


def test_a_date_that_is_not_iso_8601_exits_2(tmp_path: Path,
                                              capsys: pytest.CaptureFixture[str]) -> None:
    src = _azimuth_csv(tmp_path / "src", GOOD)
    assert main(["import", str(src), "--out", str(tmp_path / "f.mcap"), "--date",
                 "02/03/2026", "--flight-id", "x"]) == 2
    assert _err_lines(capsys) == ["rascal-reduce: error: flight metadata 'date': date "
                                  "'02/03/2026' is not ISO 8601 (e.g. 2026-03-02 or "
                                  "2026-03-02T10:00:00Z)"]
    assert not (tmp_path / "f.mcap").exists()


def test_iso_8601_text_times(tmp_path: Path) -> None:
    """To the ns, any offset; an empty time cell is an error, as for any time."""
    rows = ["2026-03-02T10:00:00.000000001Z", "2026-03-02 11:00:00.5+01:00",
            "2026-03-02T10:00:00.75+0000", "2026-03-02T05:00:01-05:00"]
    data = "Time,PSI\n" + "".join(f"{r},{0.1 * i}\n" for i, r in enumerate(rows))
    args = _map(tmp_path, text=ISO_MAP, data=data)
    res = import_flight(args[0], tmp_path / "f.mcap", map_path=args[2],
                        metadata={"flight_id": "x"})
    az = read_flight(res.path, workers=1).topics["/rotor/azimuth"]
    np.testing.assert_array_equal(az.t_ns - T0_NS, [1, 500_000_000, 750_000_000,
                                                    1_000_000_000])
    (tmp_path / "w.csv").write_text(data.replace(rows[2], ""))
    with pytest.raises(SourceError, match=r"w\.csv: column 'Time': empty or non-finite "
                                          r"time at row 3$"):
        import_flight(args[0], tmp_path / "g.mcap", map_path=args[2])


def test_topics_the_reduction_needs_are_named_when_absent(tmp_path: Path) -> None:
    src = tmp_path / "src"
    src.mkdir()
    t = T0_NS + np.arange(4) * 1_000_000
    pd.DataFrame({"t_ns": t, **{f: np.zeros(4) for f in ("f1", "f2", "l1", "l2")}}
                 ).to_parquet(src / "blade_2_accel.parquet")
    (src / "notes.txt").write_text("left alone")
    with pytest.warns(SourceWarning, match=r"^no samples for /rotor/azimuth, /blade/1/accel, "
                                           r"/blade/1/laser, /blade/2/laser;"):
        res = import_flight(src, tmp_path / "f.mcap", metadata={"flight_id": "x"})
    assert res.n_samples == {"/blade/2/accel": 4}
