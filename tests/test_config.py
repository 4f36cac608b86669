"""Aircraft configuration (ICD section 5): loading, overrides, and every error naming its key."""

from __future__ import annotations

import tomllib
from dataclasses import replace

import orjson
import pytest

from rascal_reduce.core.errors import ConfigError
from rascal_reduce.physics.config import (
    config_differences,
    config_document,
    load_config,
    parse_config,
    shipped_config_path,
    to_toml,
)

BASE = """
[rotor]
blades = 4
radius_m = 8.178
hinge_offset_m = 0.381
nominal_speed_rad_s = 27.0

[accelerometers]
r_f1_m = 0.75
r_f2_m = 1.05
r_l1_m = 0.75
r_l2_m = 1.05
range_m_s2 = 500.0

[lasers]
laser_min_m = 0.03
laser_max_m = 0.25
"""


def write(tmp_path, text):
    p = tmp_path / "aircraft.toml"
    p.write_text(text)
    return p


def test_shipped_config_is_the_uh60():
    # Reference values: UH-60A, 4 blades, R = 26.83 ft, e = 1.25 ft, 258 rpm.
    cfg = load_config(shipped_config_path())
    assert cfg.n_blades == 4
    assert cfg.rotor.radius_m == pytest.approx(8.178)
    assert cfg.rotor.hinge_offset_m == pytest.approx(0.381)
    assert cfg.rotor.nominal_speed_rad_s == pytest.approx(27.0)
    a = cfg.accelerometers
    assert a.r_f2_m - a.r_f1_m == pytest.approx(0.3048, abs=0.01)  # one foot apart
    assert len(cfg.sha256) == 64


def test_per_blade_override_merges_over_defaults(tmp_path):
    cfg = load_config(write(tmp_path, BASE + "\n[blade.2.accelerometers]\nr_f2_m = 1.10\n"))
    assert cfg.accel_for(2).r_f2_m == 1.10
    assert cfg.accel_for(2).r_f1_m == 0.75
    assert cfg.accel_for(1).r_f2_m == 1.05


def test_round_trip_through_toml(tmp_path):
    cfg = load_config(write(tmp_path, BASE + "\n[blade.3.accelerometers]\nrange_m_s2 = 250.0\n"))
    again = load_config(write(tmp_path, to_toml(cfg)))
    assert again.rotor == cfg.rotor
    assert again.accelerometers == cfg.accelerometers
    assert dict(again.blade_accelerometers) == dict(cfg.blade_accelerometers)


@pytest.mark.parametrize(
    ("edit", "message"),
    [
        (("blades = 4", "blades = 4\ncolour = 'red'"), "unknown key 'rotor.colour'"),
        (("[lasers]", "[laser]"), "unknown key 'laser'"),
        (("hinge_offset_m = 0.381", "hinge_offset_m = 0.0"), "rotor.hinge_offset_m"),
        (("hinge_offset_m = 0.381", "hinge_offset_m = -0.1"), "0 < e"),
        (("r_f1_m = 0.75", "r_f1_m = 0.30"), "'accelerometers.r_f1_m' = 0.3 m must lie between"),
        (("r_f1_m = 0.75", "r_f1_m = 1.20"), "'accelerometers.r_f1_m' = 1.2 m must be less than"),
        (("blades = 4", "blades = 2"), "'rotor.blades' = 2"),
        (("blades = 4", "blades = 4.5"), "'rotor.blades' must be an integer"),
        (("radius_m = 8.178", "radius_m = 'big'"), "'rotor.radius_m' must be a number"),
        (("radius_m = 8.178\n", ""), "missing key 'rotor.radius_m'"),
        (("laser_max_m = 0.25", "laser_max_m = 0.01"), "'lasers.laser_min_m' = 0.03"),
        (("range_m_s2 = 500.0", "range_m_s2 = 0"), "range_m_s2"),
    ],
)
def test_bad_configuration_names_the_key(tmp_path, edit, message):
    old, new = edit
    assert old in BASE
    with pytest.raises(ConfigError, match=message.replace("(", r"\(").replace(".", r"\.")):
        load_config(write(tmp_path, BASE.replace(old, new, 1)))


@pytest.mark.parametrize(
    ("extra", "message"),
    [
        ("\n[blade.5.accelerometers]\nr_f1_m = 0.8\n", "'blade.5'"),
        ("\n[blade.2.lasers]\nlaser_min_m = 0.01\n", "'blade.2.lasers'"),
        ("\n[blade.2.accelerometers]\nr_f2_m = 0.70\n", "'blade.2.accelerometers.r_f1_m'"),
        ("\n[blade.2.accelerometers]\ngain = 1.0\n", "'blade.2.accelerometers.gain'"),
    ],
)
def test_bad_override_names_the_key(tmp_path, extra, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.")):
        load_config(write(tmp_path, BASE + extra))


def test_unreadable_and_non_toml_files_name_the_path(tmp_path):
    with pytest.raises(ConfigError, match="missing.toml"):
        load_config(tmp_path / "missing.toml")
    with pytest.raises(ConfigError, match="is a directory"):
        load_config(tmp_path)
    with pytest.raises(ConfigError, match="not valid TOML"):
        load_config(write(tmp_path, "[rotor\nblades = 4"))


def test_config_is_frozen():
    cfg = parse_config(__import__("tomllib").loads(BASE))
    with pytest.raises(AttributeError):
        cfg.rotor.blades = 5  # type: ignore[misc]


# ------------------------------------------------ the flight's own record of its configuration


def _cfg(extra: str = "", **edits: str):
    text = BASE
    for old, new in edits.items():
        text = text.replace(old.replace("__", " = "), new)
    return parse_config(tomllib.loads(text + extra))


def test_the_document_is_the_icd_table_and_gives_the_configuration_back():
    """``config_document`` is the section-5 document ``tomllib`` reads from ``to_toml``,
    overrides only where they differ; parsed, it is the configuration again (both shipped
    files, one with a per-blade override)."""
    from rascal_reduce.core.resources import calibrations_dir

    for name in ("rascal-uh60.toml", "rascal-uh60-separate-stations.toml"):
        cfg = load_config(calibrations_dir() / name)
        doc = config_document(cfg)
        assert doc == tomllib.loads(to_toml(cfg))
        assert replace(parse_config(doc), source=cfg.source, sha256=cfg.sha256) == cfg
    sep = config_document(load_config(calibrations_dir() / "rascal-uh60-separate-stations.toml"))
    assert sep["blade"] == {"3": {"accelerometers": {"r_l2_m": 1.08}}}
    same = _cfg("\n[blade.2.accelerometers]\nr_f1_m = 0.75\n")  # an override equal to the table
    assert "blade" not in config_document(same)


_B3_F2 = "\n[blade.3.accelerometers]\nr_f2_m = 1.0\n"


@pytest.mark.parametrize("recorded_extra, extra, edits, want", [
    ("", "", {}, []),
    ("", "", {"r_l1_m__0.75": "r_l1_m = 0.85"}, ["accelerometers.r_l1_m: 0.75 vs 0.85"]),
    ("", "", {"radius_m__8.178": "radius_m = 8.2", "laser_max_m__0.25": "laser_max_m = 0.3"},
     ["rotor.radius_m: 8.178 vs 8.2", "lasers.laser_max_m: 0.25 vs 0.3"]),
    # one blade's own value: that blade alone, by its ICD key
    ("", "\n[blade.3.accelerometers]\nr_l2_m = 1.08\n", {},
     ["blade.3.accelerometers.r_l2_m: 1.05 vs 1.08"]),
    # the table's value changed, blade 3 overridden in the run's only: said apart
    ("", _B3_F2, {"r_f2_m__1.05": "r_f2_m = 1.1"},
     ["accelerometers.r_f2_m: 1.05 vs 1.1", "blade.3.accelerometers.r_f2_m: 1.05 vs 1.0"]),
    # blade 3 overridden alike in both: the table's change alone, blade 3 agreeing
    (_B3_F2, _B3_F2, {"r_f2_m__1.05": "r_f2_m = 1.1"},
     ["accelerometers.r_f2_m: 1.05 vs 1.1", "blade.3.accelerometers.r_f2_m: 1.0 vs 1.0"]),
    # another blade count: the rotor's line, the blades' values not compared
    ("", "", {"blades__4": "blades = 5", "r_f1_m__0.75": "r_f1_m = 0.7"},
     ["rotor.blades: 4 vs 5"]),
])
def test_differences_name_each_key_with_both_values(recorded_extra, extra, edits, want):
    """``config_differences(recorded, used)``: every differing value, the flight's first."""
    recorded, used = _cfg(recorded_extra), _cfg(extra, **edits)
    assert config_differences(recorded, used) == want
    flipped = [" vs ".join(reversed(w.split(": ", 1)[1].split(" vs "))) for w in want]
    assert [d.split(": ", 1)[1] for d in config_differences(used, recorded)] == flipped


def test_metadata_naming_another_configuration_is_a_warning():
    """``metadata_notes``: no ``aircraft_config`` says nothing; the run's own configuration
    says nothing; another is a ConfigurationMismatchWarning naming the aircraft, the file
    and each key with both values; an unreadable record is a warning naming the key."""
    from rascal_reduce.core.errors import ConfigurationMismatchWarning
    from rascal_reduce.products.pipeline import metadata_notes

    cfg = replace(_cfg(), source="here.toml")
    assert metadata_notes({"aircraft": "UH-60A 82-23748"}, cfg) == []
    own = orjson.dumps(config_document(cfg)).decode()
    assert metadata_notes({"aircraft_config": own}, cfg) == []
    other = orjson.dumps(config_document(_cfg(**{"r_l1_m__0.75": "r_l1_m = 0.82"}))).decode()
    [note] = metadata_notes({"aircraft": "UH-60A 82-23748", "aircraft_config": other}, cfg)
    assert note.cls is ConfigurationMismatchWarning
    assert "here.toml is not the configuration aircraft 'UH-60A 82-23748' was recorded" in note.line
    assert "accelerometers.r_l1_m: 0.82 vs 0.75" in note.line
    for bad, says in (("{not json", "aircraft_config is not an ICD section-5"),
                      ('{"rotor": {}}', "rotor.blades")):
        [note] = metadata_notes({"aircraft_config": bad}, cfg)
        assert note.cls is ConfigurationMismatchWarning and says in note.line, note.line
