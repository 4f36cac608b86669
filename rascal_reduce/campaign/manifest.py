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
"""

from __future__ import annotations

import datetime as dt
import re
import tomllib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from ..errors import ConfigError, InputError

#: a flight id is also a folder name under OUT: letters, digits, ``._-``, 1–64 long
ID_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
MODES = ("offline", "causal")


@dataclass(frozen=True)
class FlightSpec:
    """One flight of a campaign, with what it is reduced with (``None``: the shipped or
    command-line default)."""

    id: str
    path: Path
    tags: tuple[str, ...] = ()
    date: dt.date | None = None
    config: Path | None = None
    calibration: Path | None = None


@dataclass(frozen=True)
class Campaign:
    """The flights, in manifest (or sorted file) order, and the campaign's defaults."""

    source: Path
    flights: tuple[FlightSpec, ...]
    mode: str = "offline"
    config: Path | None = None
    calibration: Path | None = None
    sets: tuple[tuple[dt.date, Path | None, Path | None], ...] = field(default=())


def load_campaign(path: str | Path) -> Campaign:
    """A folder of ``.mcap`` files, or a ``campaign.toml`` manifest.

    Raises
    ------
    InputError
        The path is neither; the folder holds no flight.
    ConfigError
        The manifest breaks a rule; the message names the key and the rule.
    """
    p = Path(path)
    if p.is_dir():
        files = sorted(f for f in p.iterdir() if f.suffix == ".mcap" and f.is_file())
        if not files:
            raise InputError(f"{p}: no .mcap flight in this folder")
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


def _from_manifest(p: Path, doc: dict[str, Any]) -> Campaign:
    base = p.parent
    _keys(doc, {"defaults", "calibration_set", "flight"}, p, "")
    d = _table(doc.get("defaults", {}), p, "defaults")
    _keys(d, {"config", "calibration", "mode"}, p, "defaults.")
    mode = d.get("mode", "offline")
    if mode not in MODES:
        raise ConfigError(f"{p}: defaults.mode must be offline or causal, got {mode!r}")
    sets = []
    for i, s in enumerate(_list(doc.get("calibration_set", []), p, "calibration_set")):
        where = f"calibration_set[{i}]"
        s = _table(s, p, where)
        _keys(s, {"from", "config", "calibration"}, p, where + ".")
        start = s.get("from")
        if not isinstance(start, dt.date) or isinstance(start, dt.datetime):
            raise ConfigError(f"{p}: {where}.from must be a TOML date like 2026-03-02")
        if "config" not in s and "calibration" not in s:
            raise ConfigError(f"{p}: {where} sets neither config nor calibration")
        sets.append((start, _path(s, "config", base, p, where),
                     _path(s, "calibration", base, p, where)))
    sets.sort(key=lambda x: x[0])
    flights = []
    rows = _list(doc.get("flight", []), p, "flight")
    if not rows:
        raise ConfigError(f"{p}: no [[flight]] entry")
    for i, f in enumerate(rows):
        where = f"flight[{i}]"
        f = _table(f, p, where)
        _keys(f, {"path", "id", "tags", "date", "config", "calibration"}, p, where + ".")
        if not isinstance(f.get("path"), str):
            raise ConfigError(f"{p}: {where}.path is missing (a string, the flight file)")
        fp = (base / f["path"]).resolve()
        fid = f.get("id", fp.stem)
        if not isinstance(fid, str):
            raise ConfigError(f"{p}: {where}.id must be a string")
        tags = f.get("tags", [])
        if not (isinstance(tags, list) and all(isinstance(t, str) for t in tags)):
            raise ConfigError(f"{p}: {where}.tags must be a list of strings")
        date = f.get("date")
        if date is not None and (not isinstance(date, dt.date) or isinstance(date, dt.datetime)):
            raise ConfigError(f"{p}: {where}.date must be a TOML date like 2026-03-05")
        flights.append(FlightSpec(_check_id(fid, p, where + ".id"), fp, tuple(tags), date,
                                  _path(f, "config", base, p, where),
                                  _path(f, "calibration", base, p, where)))
    _unique(flights, p)
    return Campaign(p, tuple(flights), mode, _path(d, "config", base, p, "defaults"),
                    _path(d, "calibration", base, p, "defaults"), tuple(sets))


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


def _keys(d: dict[str, Any], allowed: set[str], p: Path, prefix: str) -> None:
    for k in d:
        if k not in allowed:
            raise ConfigError(f"{p}: unknown key {prefix}{k} (allowed: "
                              f"{', '.join(sorted(allowed))})")


def _table(v: Any, p: Path, where: str) -> dict[str, Any]:
    if not isinstance(v, dict):
        raise ConfigError(f"{p}: {where} must be a table")
    return v


def _list(v: Any, p: Path, where: str) -> list[Any]:
    if not isinstance(v, list):
        raise ConfigError(f"{p}: {where} must be an array of tables ([[{where}]])")
    return v


def _path(d: dict[str, Any], key: str, base: Path, p: Path, where: str) -> Path | None:
    v = d.get(key)
    if v is None:
        return None
    if not isinstance(v, str):
        raise ConfigError(f"{p}: {where}.{key} must be a string (a path)")
    out = (base / v).resolve()
    if not out.is_file():
        raise ConfigError(f"{p}: {where}.{key}: {out} does not exist")
    return out
