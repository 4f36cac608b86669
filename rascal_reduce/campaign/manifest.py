"""What a campaign is: its flights, and each flight's configuration and calibration
(``docs/campaign.md``).

A campaign is either a folder of ``.mcap`` flights (each flight's id is its file's stem)
or a ``campaign.toml`` manifest::

    [defaults]
    config = "aircraft.toml"            # paths relative to the manifest
    calibration = "cal-A.toml"
    mode = "offline"

    [[calibration_set]]                 # date-ranged: the latest `from` not after the date
    from = 2026-03-02
    calibration = "cal-B.toml"          # and/or config = "..."

    [[flight]]
    path = "flights/F012.mcap"
    id = "F012"                         # default: the file's stem
    tags = ["hover", "gw-16k"]
    date = 2026-03-05                   # default: the log's rascal.flight metadata date,
                                        # else the day of its first message (UTC)
    calibration = "cal-C.toml"          # per flight: beats every set

    [[flight]]                          # a recorder's IRIG 106 Chapter 10 file (known by
    path = "rec/F013.ch10"              # its content): imported once, then reduced
    map = "map.toml"                    # its import map (default: [defaults] map)
    tmats = "setup.tmats"               # optional: a TMATS file over its setup record

A folder campaign holds ``.mcap`` flights and Chapter 10 recordings (any name, known by
their packet sync pattern); the recordings take ``batch --map`` (and ``--tmats``).
"""

from __future__ import annotations

import datetime as dt
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Annotated, Any, Literal

from pydantic import AfterValidator, BaseModel, Field, model_validator

from rascal_reduce.core.errors import ConfigError, InputError
from rascal_reduce.core.validation import STRICT, validate

#: a flight id is also a folder name under OUT: letters, digits, ``._-``, 1–64 long
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a campaign, with what it is reduced with (``None``: the shipped or
    command-line default). ``map`` and ``tmats`` are a Chapter 10 recording's import map
    and TMATS file (``None``: the manifest's defaults, then the command line's)."""

    id: str
    path: Path
    tags: tuple[str, ...] = ()
    date: dt.date | None = None
    config: Path | None = None
    calibration: Path | None = None
    map: Path | None = None
    tmats: Path | None = None


@dataclass(frozen=True)
class Campaign:
    """The flights, in manifest (or sorted file) order, and the campaign's defaults."""

    source: Path
    flights: tuple[FlightSpec, ...]
    mode: str = "offline"
    config: Path | None = None
    calibration: Path | None = None
    sets: tuple[tuple[dt.date, Path | None, Path | None], ...] = field(default=())
    map: Path | None = None
    tmats: Path | None = None


def load_campaign(path: str | Path) -> Campaign:
    """A folder of ``.mcap`` files, or a ``campaign.toml`` manifest.

    Raises
    ------
    InputError
        The path is neither; the folder holds no flight.
    ConfigError
        The manifest breaks a rule; the message names the key and the rule.
    """
    from rascal_reduce.flightlog.ch10.recording import is_chapter10

    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.is_file() and not f.name.startswith(".")
                       and (f.suffix == ".mcap" or is_chapter10(f)))
        if not files:
            raise InputError(f"{p}: no .mcap flight or Chapter 10 recording in this folder")
        flights = tuple(FlightSpec(_check_id(f.stem, p, f"file {f.name}"), f) for f in files)
        _unique(flights, p)
        return Campaign(p, flights)
    if not p.is_file():
        raise InputError(f"{p}: no such campaign folder or manifest")
    try:
        doc = tomllib.loads(p.read_text(encoding="utf-8"))
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ConfigError(f"{p}: not a TOML manifest ({exc})") from None
    return _from_manifest(p, doc)


def _no_nul(v: str) -> str:
    if "\0" in v:  # TOML can write one ("\u0000"); no file system can
        raise ValueError(f"is not a path, got {v!r}")
    return v


_Path = Annotated[str, AfterValidator(_no_nul)]


class _Defaults(BaseModel):
    model_config = STRICT
    config: _Path | None = None
    calibration: _Path | None = None
    mode: Literal["offline", "causal", "realtime"] = "offline"
    map: _Path | None = None
    tmats: _Path | None = None


class _Set(BaseModel):
    model_config = STRICT
    start: dt.date = Field(alias="from")
    config: _Path | None = None
    calibration: _Path | None = None

    @model_validator(mode="after")
    def _sets_something(self) -> _Set:
        if self.config is None and self.calibration is None:
            raise ValueError("sets neither config nor calibration")
        return self


class _Flight(BaseModel):
    model_config = STRICT
    path: _Path
    id: str | None = None
    tags: list[str] = Field(default_factory=list)
    date: dt.date | None = None
    config: _Path | None = None
    calibration: _Path | None = None
    map: _Path | None = None
    tmats: _Path | None = None


class _Manifest(BaseModel):
    """``campaign.toml`` (the module docstring): every key checked, dates TOML dates. The
    paths are checked as files once read, relative to the manifest."""

    model_config = STRICT
    defaults: _Defaults = _Defaults()
    calibration_set: list[_Set] = Field(default_factory=list)
    flight: list[_Flight] = Field(default_factory=list)

    @model_validator(mode="after")
    def _some_flight(self) -> _Manifest:
        if not self.flight:
            raise ValueError("no [[flight]] entry")
        return self


def _from_manifest(p: Path, doc: dict[str, Any]) -> Campaign:
    m = validate(_Manifest, doc, p, ConfigError, quote=False)
    base = p.parent

    def path(v: str | None, where: str) -> Path | None:
        out = None if v is None else (base / v).resolve()
        if out is not None and not out.is_file():
            raise ConfigError(f"{p}: {where}: {out} does not exist")
        return out

    sets = sorted(((s.start, path(s.config, f"calibration_set[{i}].config"),
                    path(s.calibration, f"calibration_set[{i}].calibration"))
                   for i, s in enumerate(m.calibration_set)), key=lambda x: x[0])
    flights = []
    for i, f in enumerate(m.flight):
        where = f"flight[{i}]"
        fp = (base / f.path).resolve()
        fid = _check_id(fp.stem if f.id is None else f.id, p, where + ".id")
        flights.append(FlightSpec(fid, fp, tuple(f.tags), f.date, path(f.config, where + ".config"),
                                  path(f.calibration, where + ".calibration"),
                                  path(f.map, where + ".map"), path(f.tmats, where + ".tmats")))
    _unique(flights, p)
    return Campaign(p, tuple(flights), m.defaults.mode,
                    path(m.defaults.config, "defaults.config"),
                    path(m.defaults.calibration, "defaults.calibration"), tuple(sets),
                    path(m.defaults.map, "defaults.map"), path(m.defaults.tmats, "defaults.tmats"))


def resolve(c: Campaign, f: FlightSpec, flight_date: dt.date | None,
            cli_config: Path | None, cli_calibration: Path | None
            ) -> tuple[Path | None, Path | None]:
    """The configuration and calibration a flight is reduced with, most specific first:
    the flight's own entry; the latest calibration set not after its date; the command
    line; the manifest's defaults; ``None`` (the shipped files)."""
    date = f.date or flight_date
    set_cfg = set_cal = None
    if date is not None:
        for start, s_cfg, s_cal in c.sets:  # sorted by start: the latest match wins
            if start <= date:
                set_cfg = s_cfg or set_cfg
                set_cal = s_cal or set_cal
    cfg = f.config or set_cfg
    cal = f.calibration or set_cal
    return (cfg or cli_config or c.config, cal or cli_calibration or c.calibration)


def _check_id(fid: str, p: Path, where: str) -> str:
    if not ID_RE.match(fid) or fid in (".", ".."):
        raise ConfigError(f"{p}: {where}: flight id {fid!r} is not safe as a folder name "
                          "(letters, digits, '.', '_', '-'; at most 64; not starting with "
                          "'.', '_' or '-')")
    return fid


def _unique(flights: tuple[FlightSpec, ...] | list[FlightSpec], p: Path) -> None:
    seen: dict[str, Path] = {}
    for f in flights:
        if f.id in seen:
            raise ConfigError(f"{p}: flight id {f.id!r} is used twice ({seen[f.id]} and "
                              f"{f.path}); ids must be unique")
        seen[f.id] = f.path
