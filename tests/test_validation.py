"""The declarative TOML validation (``core/validation.py``): the shipped files load, and a
bad input to each of the three models is one line naming the file and the key."""

from __future__ import annotations

import tomllib
from pathlib import Path

import pytest

from rascal_reduce.campaign.manifest import load_campaign
from rascal_reduce.core.errors import CalibrationError, ConfigError
from rascal_reduce.core.resources import calibrations_dir
from rascal_reduce.physics.calibration import load_calibration, parse_calibration, to_toml
from rascal_reduce.physics.config import load_config, parse_config

SHIPPED = sorted(calibrations_dir().glob("*.toml"))
CONFIG = calibrations_dir() / "rascal-uh60.toml"
CAL = calibrations_dir() / "rascal-uh60-lasers.toml"


def _raises(error: type[Exception], path: Path, load, *words: str) -> str:
    with pytest.raises(error) as info:
        load(path)
    text = str(info.value)
    assert "\n" not in text and text.startswith(f"{path}: "), text
    for w in words:
        assert w in text, text
    return text


def test_every_shipped_file_loads():
    assert len(SHIPPED) >= 3
    for p in SHIPPED:
        is_cal = "format" in tomllib.loads(p.read_text())
        obj = load_calibration(p) if is_cal else load_config(p)
        assert obj.source == str(p) and len(obj.sha256) == 64


@pytest.mark.parametrize(("old", "new", "words"), [
    ("r_f1_m = 0.75", "r_f1_m = 'x'", ["'accelerometers.r_f1_m' must be a number, got 'x'"]),
    ("blades = 4", "blades = 4\nspeed = 1", ["unknown key 'rotor.speed'", "expected one of"]),
    ("[lasers]", "[blade.2.accelerometers]\nr_f1_m = inf\n\n[lasers]",
     ["'blade.2.accelerometers.r_f1_m' must be finite"]),
    ("[lasers]", "[blade.two.accelerometers]\n\n[lasers]", ["unknown key 'blade.two'"]),
    ("[lasers]", "[blade.1.accelerometers]\nr_l2_m = 0.75\n\n[lasers]",
     ["'blade.1.accelerometers.r_l1_m' = 0.75 m must be less than", "cannot tell the angle"]),
    ("laser_min_m = 0.03\n", "", ["missing key 'lasers.laser_min_m'"]),
    ("nominal_speed_rad_s = 27.0", "nominal_speed_rad_s = -27",
     ["'rotor.nominal_speed_rad_s' = -27 must be > 0"]),
    ("[rotor]", "rotor = []\n[rotor_]", ["unknown key 'rotor_'"]),
])
def test_bad_aircraft_toml_names_file_and_key(tmp_path, old, new, words):
    text = CONFIG.read_text()
    assert old in text
    p = tmp_path / "aircraft.toml"
    p.write_text(text.replace(old, new, 1))
    _raises(ConfigError, p, load_config, *words)


def test_aircraft_toml_takes_an_integer_for_a_number(tmp_path):
    text = CONFIG.read_text().replace("radius_m = 8.178", "radius_m = 8").replace(
        "range_m_s2 = 500.0", "range_m_s2 = 500")
    p = tmp_path / "aircraft.toml"
    p.write_text(text + "\n[blade.2.accelerometers]\nr_f2_m = 1\n")
    cfg = load_config(p)
    assert cfg.rotor.radius_m == 8.0 and type(cfg.rotor.radius_m) is float
    assert type(cfg.accelerometers.range_m_s2) is float
    assert cfg.accel_for(2).r_f2_m == 1.0 and type(cfg.accel_for(2).r_f2_m) is float


@pytest.mark.parametrize(("old", "new", "words"), [
    ("format = 1", "format = 3", ["unknown calibration format 3"]),
    ("order = 4", "order = 6", ["'blade.1.beta.order' = 6 must be <= 4"]),
    ("exponents = [[0, 0, 0]", "exponents = [[0, 0, 1]", ["'blade.1.beta.exponents' do not match"]),
    ("d_margin_m = [", "d_margin_m = [1.0, ", ["'blade.1.d_margin_m' has the wrong shape"]),
    ("d_margin_m = [0.0067971598999999995", "d_margin_m = [-0.1",
     ["'blade.1.d_margin_m[0]' = -0.1 must be >= 0"]),
    ("scale_m = [", "scale_m = [true, ", ["'blade.1.scale_m[0]' must be a number, got True"]),
    ("n_points = 395", "n_points = '395'", ["'blade.1.beta.n_points' must be an integer"]),
    ("[blade.1]", "[blade.0]", ["unknown key 'blade.0' (expected a blade number)"]),
    ("cv_rms_by_order_rad = {", "cv_rms_by_order_rad = { x = 1.0,",
     ["unknown key 'blade.1.beta.cv_rms_by_order_rad.x'"]),
])
def test_bad_calibration_toml_names_file_and_key(tmp_path, old, new, words):
    text = CAL.read_text()
    assert old in text
    p = tmp_path / "cal.toml"
    p.write_text(text.replace(old, new, 1))
    _raises(CalibrationError, p, load_calibration, *words)


def test_calibration_keeps_reading_what_it_read_before():
    """A format-1 file (no ``extrapolation_rms_rad``) written back with
    ``extrapolation_rms_rad = nan`` reads again."""
    doc = tomllib.loads(CAL.read_text())
    del doc["blade"]["2"]["beta"]["extrapolation_rms_rad"]
    cal = parse_calibration(doc)
    again = parse_calibration(tomllib.loads(to_toml(cal)))
    assert str(again.blades[2].angles["beta"].extrapolation_rms_rad) == "nan"


@pytest.mark.parametrize("where", ["top", "blade", "angle"])
def test_calibration_refuses_a_key_it_does_not_know(where):
    """extra="forbid": a misspelt key is an error naming it, not silently ignored."""
    doc = tomllib.loads(CAL.read_text())
    {"top": doc, "blade": doc["blade"]["1"], "angle": doc["blade"]["1"]["beta"]}[where][
        "fixtrue"] = "B"
    with pytest.raises(CalibrationError, match="fixtrue"):
        parse_calibration(doc)


@pytest.mark.parametrize(("body", "words"), [
    ('[[flight]]\npath = "F1.mcap"\ntags = "hover"\n', ["flight[0].tags must be an array"]),
    ('[[flight]]\npath = "F1.mcap"\ndate = "2026-03-05"\n', ["flight[0].date must be a TOML date"]),
    ('[[flight]]\npath = "F1.mcap"\nid = 7\n', ["flight[0].id must be a string, got 7"]),
    ('[[flight]]\npath = "F1.mcap"\n[[flight]]\npaht = "F1.mcap"\n',
     ["unknown key flight[1].paht (expected one of path, id,"]),
    ('[[calibration_set]]\nfrom = 2026-03-02T10:00:00\nconfig = "a.toml"\n'
     '[[flight]]\npath = "F1.mcap"\n', ["calibration_set[0].from must be a TOML date"]),
    ('[defaults]\nconfig = "gone.toml"\n[[flight]]\npath = "F1.mcap"\n',
     ["defaults.config:", "gone.toml does not exist"]),
])
def test_bad_manifest_names_file_and_key(tmp_path, body, words):
    (tmp_path / "a.toml").write_text("")
    p = tmp_path / "campaign.toml"
    p.write_text(body)
    _raises(ConfigError, p, load_campaign, *words)


def test_a_control_character_in_a_key_stays_on_one_line():
    doc = tomllib.loads(CONFIG.read_text())
    doc["rotor"]["bla\ndes"] = 4
    with pytest.raises(ConfigError, match=r"unknown key 'rotor\.bla\\ndes'"):
        parse_config(doc, source="x.toml")
