"""Aircraft configuration (ICD section 5): load, validate, and per-blade overrides.

The TOML file is read with :mod:`tomllib` into the frozen :class:`AircraftConfig`. Every
key is checked: an unknown key, a missing key, a value of the wrong type and a
non-physical geometry are all :class:`~rascal_reduce.errors.ConfigError` naming the key.
"""

from __future__ import annotations

import hashlib
import math
import tomllib
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Any

from .errors import ConfigError

#: more blades than any rotorcraft has: a typo, not a rotor
MAX_BLADES = 12


def _show(key: object) -> str:
    """A key as it goes into a one-line message (control characters escaped)."""
    text = str(key)
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in text)


def _is_number(name: object) -> bool:
    return isinstance(name, str) and name.isascii() and name.isdigit()


@dataclass(frozen=True)
class RotorConfig:
    """``[rotor]``: blade count, radius ``R``, hinge offset ``e`` and nominal speed."""

    blades: int
    radius_m: float
    hinge_offset_m: float
    nominal_speed_rad_s: float


@dataclass(frozen=True)
class AccelerometerConfig:
    """``[accelerometers]``: radii of the flap (f1, f2) and lag (l1, l2) sensors, and range."""

    r_f1_m: float
    r_f2_m: float
    r_l1_m: float
    r_l2_m: float
    range_m_s2: float


@dataclass(frozen=True)
class LaserConfig:
    """``[lasers]``: the valid distance window; outside it a reading is a lost reflection."""

    laser_min_m: float
    laser_max_m: float


@dataclass(frozen=True)
class AircraftConfig:
    """A validated aircraft configuration.

    Attributes
    ----------
    rotor, accelerometers, lasers
        The ICD section-5 tables.
    blade_accelerometers : dict of int to AccelerometerConfig
        Per-blade overrides, already merged over ``accelerometers``. Blades without an
        override are absent; use :meth:`accel_for`.
    source : str
        Where the configuration came from (a path, or ``"<built-in>"``).
    sha256 : str
        Hex digest of the source bytes, for provenance.
    """

    rotor: RotorConfig
    accelerometers: AccelerometerConfig
    lasers: LaserConfig
    blade_accelerometers: Mapping[int, AccelerometerConfig]
    source: str = "<built-in>"
    sha256: str = ""

    @property
    def n_blades(self) -> int:
        """Number of blades N."""
        return self.rotor.blades

    def accel_for(self, blade: int) -> AccelerometerConfig:
        """Accelerometer geometry of blade ``blade`` (1-based), with its overrides applied."""
        if not 1 <= blade <= self.rotor.blades:
            raise ConfigError(f"blade {blade} is not in 1..{self.rotor.blades}")
        return self.blade_accelerometers.get(blade, self.accelerometers)


def _check_table(table: Any, where: str, cls: type, path: str, partial: bool = False) -> dict:
    if not isinstance(table, Mapping):
        raise ConfigError(f"{path}: [{where}] must be a table, got {type(table).__name__}")
    known = {f.name: f.type for f in fields(cls)}
    out: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            raise ConfigError(
                f"{path}: unknown key '{where}.{_show(key)}' (expected one of "
                f"{', '.join(known)})"
            )
        want = known[key]
        if want == "int":
            if isinstance(value, bool) or not isinstance(value, int):
                raise ConfigError(f"{path}: '{where}.{key}' must be an integer, got {value!r}")
        else:
            if isinstance(value, bool) or not isinstance(value, int | float):
                raise ConfigError(f"{path}: '{where}.{key}' must be a number, got {value!r}")
            value = float(value)
            if not math.isfinite(value):
                raise ConfigError(f"{path}: '{where}.{key}' must be finite, got {value!r}")
        out[key] = value
    if not partial:
        for key in known:
            if key not in out:
                raise ConfigError(f"{path}: missing key '{where}.{key}'")
    return out


def _validate_accel(a: AccelerometerConfig, e_m: float, radius_m: float, where: str, path: str):
    for pair in (("r_f1_m", "r_f2_m"), ("r_l1_m", "r_l2_m")):
        for key in pair:
            r = getattr(a, key)
            if not e_m < r < radius_m:
                raise ConfigError(
                    f"{path}: '{where}.{key}' = {r} m must lie between the hinge offset "
                    f"e = {e_m} m and the radius R = {radius_m} m"
                )
        r1, r2 = getattr(a, pair[0]), getattr(a, pair[1])
        if not r1 < r2:
            why = ("two sensors at one station cannot tell the angle from its acceleration: "
                   "the rigid-blade solve needs their difference, physics.md §2.4"
                   if r1 == r2 else "ICD section 5 orders the pair inboard first")
            raise ConfigError(
                f"{path}: '{where}.{pair[0]}' = {r1} m must be less than "
                f"'{where}.{pair[1]}' = {r2} m ({why})"
            )
    if not a.range_m_s2 > 0:
        raise ConfigError(f"{path}: '{where}.range_m_s2' = {a.range_m_s2} must be > 0")


def parse_config(doc: Mapping[str, Any], *, source: str = "<built-in>",
                 sha256: str = "") -> AircraftConfig:
    """Validate a parsed TOML document into an :class:`AircraftConfig`.

    Raises
    ------
    ConfigError
        Naming the key and the rule broken.
    """
    path = source
    allowed = {"rotor", "accelerometers", "lasers", "blade"}
    for key in doc:
        if key not in allowed:
            raise ConfigError(
                f"{path}: unknown key '{_show(key)}' (expected one of "
                f"{', '.join(sorted(allowed))})"
            )
    for key in ("rotor", "accelerometers", "lasers"):
        if key not in doc:
            raise ConfigError(f"{path}: missing table [{key}]")
    rotor = RotorConfig(**_check_table(doc["rotor"], "rotor", RotorConfig, path))
    if rotor.blades < 3:
        raise ConfigError(
            f"{path}: 'rotor.blades' = {rotor.blades}, but the tip-path plane needs at least 3"
        )
    if rotor.blades > MAX_BLADES:
        raise ConfigError(
            f"{path}: 'rotor.blades' = {rotor.blades} is not a rotor (at most {MAX_BLADES})"
        )
    if not rotor.radius_m > 0:
        raise ConfigError(f"{path}: 'rotor.radius_m' = {rotor.radius_m} must be > 0")
    if not 0 < rotor.hinge_offset_m < rotor.radius_m:
        raise ConfigError(
            f"{path}: 'rotor.hinge_offset_m' = {rotor.hinge_offset_m} must satisfy "
            f"0 < e < radius_m = {rotor.radius_m}"
        )
    if not rotor.nominal_speed_rad_s > 0:
        raise ConfigError(
            f"{path}: 'rotor.nominal_speed_rad_s' = {rotor.nominal_speed_rad_s} must be > 0"
        )
    e, radius = rotor.hinge_offset_m, rotor.radius_m
    accel = AccelerometerConfig(
        **_check_table(doc["accelerometers"], "accelerometers", AccelerometerConfig, path)
    )
    _validate_accel(accel, e, radius, "accelerometers", path)
    lasers = LaserConfig(**_check_table(doc["lasers"], "lasers", LaserConfig, path))
    if not 0 <= lasers.laser_min_m < lasers.laser_max_m:
        raise ConfigError(
            f"{path}: 'lasers.laser_min_m' = {lasers.laser_min_m} must be >= 0 and less than "
            f"'lasers.laser_max_m' = {lasers.laser_max_m}"
        )
    overrides: dict[int, AccelerometerConfig] = {}
    blade_tables = doc.get("blade", {})
    if not isinstance(blade_tables, Mapping):
        raise ConfigError(f"{path}: [blade] must be a table of per-blade overrides")
    for name, table in blade_tables.items():
        if not (_is_number(name) and 1 <= int(name) <= rotor.blades):
            raise ConfigError(
                f"{path}: unknown key 'blade.{_show(name)}' (expected a blade number "
                f"1..{rotor.blades})"
            )
        if not isinstance(table, Mapping):
            raise ConfigError(f"{path}: [blade.{name}] must be a table")
        for sub in table:
            if sub != "accelerometers":
                raise ConfigError(
                    f"{path}: unknown key 'blade.{name}.{_show(sub)}' (expected "
                    "'accelerometers')"
                )
        if "accelerometers" not in table:
            raise ConfigError(
                f"{path}: missing key 'blade.{name}.accelerometers' (a [blade.{name}] table "
                f"holds the overrides in [blade.{name}.accelerometers])"
            )
        where = f"blade.{name}.accelerometers"
        values = _check_table(table["accelerometers"], where, AccelerometerConfig, path, True)
        merged = replace(accel, **values)
        _validate_accel(merged, e, radius, where, path)
        overrides[int(name)] = merged
    return AircraftConfig(rotor, accel, lasers, overrides, source=source, sha256=sha256)


def load_config(path: str | Path) -> AircraftConfig:
    """Read and validate an aircraft TOML file (ICD section 5).

    Raises
    ------
    ConfigError
        If the file is missing, unreadable, not TOML, or breaks a rule; the message
        names the file and the key.
    """
    p = Path(path)
    try:
        raw = p.read_bytes()
    except IsADirectoryError:
        raise ConfigError(f"{p}: is a directory, expected an aircraft TOML file") from None
    except OSError as exc:
        raise ConfigError(f"{p}: cannot read aircraft configuration ({exc.strerror})") from None
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(f"{p}: not valid TOML ({exc})") from None
    return parse_config(doc, source=str(p), sha256=hashlib.sha256(raw).hexdigest())


def shipped_config_path() -> Path:
    """Path of the shipped RASCAL UH-60 configuration, ``calibrations/rascal-uh60.toml``."""
    from .resources import calibrations_dir

    return calibrations_dir() / "rascal-uh60.toml"


def to_toml(cfg: AircraftConfig) -> str:
    """Serialise a configuration back to ICD section-5 TOML (overrides included)."""
    lines = ["[rotor]"]
    for name, table in (("rotor", cfg.rotor), ("accelerometers", cfg.accelerometers),
                        ("lasers", cfg.lasers)):
        if name != "rotor":
            lines += ["", f"[{name}]"]
        for f in fields(table):
            lines.append(f"{f.name} = {getattr(table, f.name)!r}")
    for k, a in sorted(cfg.blade_accelerometers.items()):
        lines += ["", f"[blade.{k}.accelerometers]"]
        for f in fields(a):
            v = getattr(a, f.name)
            if v != getattr(cfg.accelerometers, f.name):
                lines.append(f"{f.name} = {v!r}")
    return "\n".join(lines) + "\n"
