"""Aircraft configuration (ICD section 5): load, validate, and per-blade overrides.

The TOML file is read with :mod:`tomllib`, validated by strict pydantic models (one per
table) and built into the frozen :class:`AircraftConfig`. Every key is checked: an unknown
key, a missing key, a value of the wrong type and a non-physical geometry are all
:class:`~rascal_reduce.core.errors.ConfigError` naming the key
(:mod:`rascal_reduce.core.validation`).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, fields, replace
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import (
    AfterValidator,
    BaseModel,
    Field,
    ValidationInfo,
    field_validator,
    model_validator,
)

from rascal_reduce.core.errors import ConfigError
from rascal_reduce.core.validation import STRICT, number_key, read_toml, validate

#: more blades than any rotorcraft has: a typo, not a rotor
MAX_BLADES = 12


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


class _Rotor(BaseModel):
    model_config = STRICT
    blades: int
    radius_m: Annotated[float, Field(gt=0)]
    hinge_offset_m: float
    nominal_speed_rad_s: Annotated[float, Field(gt=0)]

    @field_validator("blades")
    @classmethod
    def _a_rotor(cls, n: int) -> int:
        if n < 3:
            raise ValueError(f"= {n}, but the tip-path plane needs at least 3")
        if n > MAX_BLADES:
            raise ValueError(f"= {n} is not a rotor (at most {MAX_BLADES})")
        return n

    @field_validator("hinge_offset_m")
    @classmethod
    def _inside(cls, e: float, info: ValidationInfo) -> float:
        radius = info.data.get("radius_m", math.inf)
        if not 0 < e < radius:
            raise ValueError(f"= {e} must satisfy 0 < e < radius_m = {radius}")
        return e


class _Accelerometers(BaseModel):
    model_config = STRICT
    r_f1_m: float
    r_f2_m: float
    r_l1_m: float
    r_l2_m: float
    range_m_s2: float


class _Lasers(BaseModel):
    model_config = STRICT
    laser_min_m: float
    laser_max_m: float


_BladeKey = Annotated[str, AfterValidator(number_key("a blade number"))]


class _Blade(BaseModel):
    model_config = STRICT
    #: any of the [accelerometers] keys (ICD section 5)
    accelerometers: dict[Literal["r_f1_m", "r_f2_m", "r_l1_m", "r_l2_m", "range_m_s2"], float]


class _AircraftToml(BaseModel):
    """The TOML document of ICD section 5. The geometry that spans tables (sensor radii
    against the hinge and the tip, the blade numbers) is checked once all are read."""

    model_config = STRICT
    rotor: _Rotor
    accelerometers: _Accelerometers
    lasers: _Lasers
    blade: dict[_BladeKey, _Blade] = Field(default_factory=dict)

    @model_validator(mode="after")
    def _geometry(self) -> _AircraftToml:
        e, radius = self.rotor.hinge_offset_m, self.rotor.radius_m
        accel = self.accelerometers.model_dump()
        _check_accel(accel, e, radius, "accelerometers")
        lo, hi = self.lasers.laser_min_m, self.lasers.laser_max_m
        if not 0 <= lo < hi:
            raise ValueError(f"'lasers.laser_min_m' = {lo} must be >= 0 and less than "
                             f"'lasers.laser_max_m' = {hi}")
        for k, b in self.blade.items():
            if int(k) > self.rotor.blades:
                raise ValueError(f"unknown key 'blade.{k}' (expected a blade number "
                                 f"1..{self.rotor.blades})")
            _check_accel(accel | b.accelerometers, e, radius, f"blade.{k}.accelerometers")
        return self


def _check_accel(a: Mapping[str, float], e_m: float, radius_m: float, where: str) -> None:
    for pair in (("r_f1_m", "r_f2_m"), ("r_l1_m", "r_l2_m")):
        for key in pair:
            if not e_m < a[key] < radius_m:
                raise ValueError(f"'{where}.{key}' = {a[key]} m must lie between the hinge "
                                 f"offset e = {e_m} m and the radius R = {radius_m} m")
        r1, r2 = a[pair[0]], a[pair[1]]
        if not r1 < r2:
            why = ("two sensors at one station cannot tell the angle from its acceleration: "
                   "the rigid-blade solve needs their difference, physics.md §2.4"
                   if r1 == r2 else "ICD section 5 orders the pair inboard first")
            raise ValueError(f"'{where}.{pair[0]}' = {r1} m must be less than "
                             f"'{where}.{pair[1]}' = {r2} m ({why})")
    if not a["range_m_s2"] > 0:
        raise ValueError(f"'{where}.range_m_s2' = {a['range_m_s2']} must be > 0")


def parse_config(doc: Mapping[str, Any], *, source: str = "<built-in>",
                 sha256: str = "") -> AircraftConfig:
    """Validate a parsed TOML document into an :class:`AircraftConfig`.

    Raises
    ------
    ConfigError
        Naming the key and the rule broken.
    """
    m = validate(_AircraftToml, doc, source, ConfigError)
    accel = AccelerometerConfig(**m.accelerometers.model_dump())
    return AircraftConfig(
        RotorConfig(**m.rotor.model_dump()), accel, LaserConfig(**m.lasers.model_dump()),
        {int(k): replace(accel, **b.accelerometers) for k, b in m.blade.items()},
        source=source, sha256=sha256)


def load_config(path: str | Path) -> AircraftConfig:
    """Read and validate an aircraft TOML file (ICD section 5).

    Raises
    ------
    ConfigError
        If the file is missing, unreadable, not TOML, or breaks a rule; the message
        names the file and the key.
    """
    doc, sha = read_toml(path, ConfigError, "an aircraft TOML file", "aircraft configuration")
    return parse_config(doc, source=str(Path(path)), sha256=sha)


def shipped_config_path() -> Path:
    """Path of the shipped RASCAL UH-60 configuration, ``calibrations/rascal-uh60.toml``."""
    from rascal_reduce.core.resources import calibrations_dir

    return calibrations_dir() / "rascal-uh60.toml"


#: the ``rascal.flight`` metadata key with the configuration a flight was made with
#: (:func:`config_document` as JSON, docs/icd-extensions.md)
METADATA_KEY = "aircraft_config"


def config_document(cfg: AircraftConfig) -> dict[str, Any]:
    """The ICD section-5 document of ``cfg`` (as ``tomllib`` reads it), per-blade overrides
    kept only where they differ from ``[accelerometers]``: ``parse_config`` of it gives
    ``cfg`` back. The simulator records it in the flight's metadata
    (:data:`METADATA_KEY`, docs/icd-extensions.md)."""
    doc: dict[str, Any] = {name: {f.name: getattr(table, f.name) for f in fields(table)}
                           for name, table in (("rotor", cfg.rotor),
                                               ("accelerometers", cfg.accelerometers),
                                               ("lasers", cfg.lasers))}
    blades = {}
    for k, a in sorted(cfg.blade_accelerometers.items()):
        changed = {f.name: getattr(a, f.name) for f in fields(a)
                   if getattr(a, f.name) != getattr(cfg.accelerometers, f.name)}
        if changed:
            blades[str(k)] = {"accelerometers": changed}
    if blades:
        doc["blade"] = blades
    return doc


def to_toml(cfg: AircraftConfig) -> str:
    """Serialise a configuration back to ICD section-5 TOML (overrides included)."""
    doc = config_document(cfg)
    lines: list[str] = []
    for name in ("rotor", "accelerometers", "lasers"):
        lines += [*([""] if lines else []), f"[{name}]"]
        lines += [f"{key} = {v!r}" for key, v in doc[name].items()]
    for k, b in doc.get("blade", {}).items():
        lines += ["", f"[blade.{k}.accelerometers]"]
        lines += [f"{key} = {v!r}" for key, v in b["accelerometers"].items()]
    return "\n".join(lines) + "\n"


def config_differences(recorded: AircraftConfig, used: AircraftConfig) -> list[str]:
    """Each value in which ``used`` differs from ``recorded``, as ``key: recorded vs used``
    with the ICD key (``accelerometers.r_l1_m``; a blade's own value as
    ``blade.3.accelerometers.r_l2_m`` where a blade's pair of values is not the table's).
    With another blade count the blades' values are not compared."""
    out = []
    for name in ("rotor", "lasers"):
        a, b = getattr(recorded, name), getattr(used, name)
        out += [f"{name}.{f.name}: {getattr(a, f.name)!r} vs {getattr(b, f.name)!r}"
                for f in fields(a) if getattr(a, f.name) != getattr(b, f.name)]
    if recorded.n_blades != used.n_blades:
        return out

    def pair(k: int | None, key: str) -> tuple[float, float]:
        a, b = ((recorded.accelerometers, used.accelerometers) if k is None
                else (recorded.accel_for(k), used.accel_for(k)))
        return getattr(a, key), getattr(b, key)

    # the ICD table's value once, then each blade whose pair is not the table's
    for f in fields(AccelerometerConfig):
        base = pair(None, f.name)
        if base[0] != base[1]:
            out.append(f"accelerometers.{f.name}: {base[0]!r} vs {base[1]!r}")
        for k in range(1, used.n_blades + 1):
            p = pair(k, f.name)
            if p != base and (p[0] != p[1] or base[0] != base[1]):
                out.append(f"blade.{k}.accelerometers.{f.name}: {p[0]!r} vs {p[1]!r}")
    return out
