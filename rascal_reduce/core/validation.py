"""Declarative validation of the TOML inputs, and its one-line messages.

The aircraft configuration (ICD section 5), the laser calibration (``docs/calibration.md``)
and the campaign manifest (``docs/campaign.md``) are each described by strict pydantic
models. :func:`validate` runs one and turns a :class:`pydantic.ValidationError` into the
project's own error: one line naming the file, the dotted key and the rule::

    aircraft.toml: 'rotor.blades' must be an integer, got 4.5
    aircraft.toml: unknown key 'rotor.colour' (expected one of blades, radius_m, ...)

A validator's ``ValueError`` message follows the key it validated (``"= 2, but ..."``);
one raised by a model validator of the whole document names its keys itself.
"""

from __future__ import annotations

import hashlib
import reprlib
import tomllib
from collections.abc import Callable
from pathlib import Path
from typing import Annotated, Any, TypeVar, get_args, get_origin

from pydantic import BaseModel, ConfigDict, ValidationError

from rascal_reduce.core.errors import InputError

#: TOML models: no coercion (but an int is a number: TOML writes ``1`` for ``1.0``), no
#: unknown key, immutable, and no NaN or infinity
STRICT = ConfigDict(strict=True, extra="forbid", frozen=True, allow_inf_nan=False)

M = TypeVar("M", bound=BaseModel)

_REASONS = {
    "int_type": "must be an integer, got {input}",
    "float_type": "must be a number, got {input}",
    "finite_number": "must be finite, got {input}",
    "string_type": "must be a string, got {input}",
    "date_type": "must be a TOML date like 2026-03-02, got {input}",
    "list_type": "must be an array, got {kind}",
    "dict_type": "must be a table, got {kind}",
    "model_type": "must be a table, got {kind}",
    "literal_error": "must be {expected}, got {input}",
    "greater_than": "= {input} must be > {gt}",
    "greater_than_equal": "= {input} must be >= {ge}",
    "less_than_equal": "= {input} must be <= {le}",
}
_repr = reprlib.Repr()
_repr.maxstring = _repr.maxother = 40


def _show(key: object) -> str:
    """A key as it goes into a one-line message (control characters escaped)."""
    return "".join(c if c.isprintable() else repr(c)[1:-1] for c in str(key))


def number_key(what: str, first: int = 1) -> Callable[[str], str]:
    """A check of table keys that number things from ``first``, as ``[blade.2]`` does
    (TOML keys are strings): ASCII digits. ``Annotated[str, AfterValidator(...)]``."""

    def check(key: str) -> str:
        if not (key.isascii() and key.isdigit() and int(key) >= first):
            raise ValueError(f"expected {what}")
        return key

    return check


def _keys_at(t: Any, loc: tuple[int | str, ...]) -> list[str]:
    """The keys allowed in the table at ``loc`` of model ``t`` (none if it is no model)."""
    while get_origin(t) is Annotated:
        t = get_args(t)[0]
    if get_origin(t) in (dict, list):  # into the values, past the key or index
        return _keys_at(get_args(t)[-1], loc[1:]) if loc else []
    if get_origin(t) is not None:  # X | None
        args = [a for a in get_args(t) if a is not type(None)]
        return _keys_at(args[0], loc) if len(args) == 1 else []
    if not (isinstance(t, type) and issubclass(t, BaseModel)):
        return []
    fields = {f.alias or n: f.annotation for n, f in t.model_fields.items()}
    if not loc:
        return list(fields)
    return _keys_at(fields[loc[0]], loc[1:]) if loc[0] in fields else []


def message(exc: ValidationError, source: object, model: type[BaseModel], *,
            quote: bool = True) -> str:
    """One line, ``source: key reason``, for the first error of ``exc`` (an unknown key
    first: a misspelt key is both unknown and missing, and the unknown one is the typo).

    ``quote`` puts the dotted key in quotes (``'rotor.blades'``), as the configuration and
    calibration messages do; the manifest's go bare (``flight[0].id``).
    """
    errors = exc.errors(include_url=False)
    e = next((e for e in errors if e["type"] == "extra_forbidden"), errors[0])
    kind, ctx, loc = e["type"], e.get("ctx", {}), tuple(e["loc"])
    is_key = loc[-1:] == ("[key]",)  # a bad key of a dict: blade numbers, orders, ...
    loc = loc[:-1] if is_key else loc
    dotted = ""
    for p in loc:
        dotted += f"[{p}]" if isinstance(p, int) else f".{_show(p)}" if dotted else _show(p)
    key = f"'{dotted}'" if quote else dotted
    if kind == "value_error":
        reason = str(ctx["error"])
    elif kind == "literal_error" and is_key:
        reason = f"expected {ctx['expected']}"
    elif kind in _REASONS:
        reason = _REASONS[kind].format(
            input=_repr.repr(e["input"]), kind=type(e["input"]).__name__,
            **{k: f"{v:g}" if isinstance(v, float) else v for k, v in ctx.items()})
    else:  # pydantic's own words, for a rule no model here uses yet
        reason = "is invalid: " + e["msg"]
    if is_key:
        text = f"unknown key {key} ({reason})"
    elif kind == "missing":
        text = f"missing key {key}"
    elif kind == "extra_forbidden":
        allowed = ", ".join(_keys_at(model, loc[:-1]))
        text = f"unknown key {key}" + (f" (expected one of {allowed})" if allowed else "")
    else:
        text = f"{key} {reason}" if loc else reason
    return " ".join(f"{source}: {text}".splitlines())


def validate(model: type[M], doc: object, source: object, error: type[InputError], *,
             quote: bool = True) -> M:
    """``model`` validated from ``doc`` (a parsed TOML document).

    Raises
    ------
    InputError
        Of class ``error``, one line naming ``source`` and the key (:func:`message`).
    """
    try:
        return model.model_validate(doc)
    except ValidationError as exc:
        raise error(message(exc, source, model, quote=quote)) from None


def read_input(path: str | Path, error: type[InputError], file_kind: str, reading: str
               ) -> bytes:
    """An input file's bytes, or ``error`` naming the file: ``file_kind`` says what a
    directory there should have been ("an aircraft TOML file"), ``reading`` what could
    not be read ("aircraft configuration")."""
    p = Path(path)
    try:
        return p.read_bytes()
    except IsADirectoryError:
        raise error(f"{p}: is a directory, expected {file_kind}") from None
    except OSError as exc:
        raise error(f"{p}: cannot read {reading} ({exc.strerror})") from None


def read_toml(path: str | Path, error: type[InputError], file_kind: str, reading: str
              ) -> tuple[dict[str, Any], str]:
    """A TOML file's document and the SHA-256 of its bytes, or ``error`` naming the file
    (:func:`read_input`; not TOML)."""
    p = Path(path)
    raw = read_input(p, error, file_kind, reading)
    try:
        doc = tomllib.loads(raw.decode("utf-8"))
    except (UnicodeDecodeError, tomllib.TOMLDecodeError) as exc:
        raise error(f"{p}: not valid TOML ({exc})") from None
    return doc, hashlib.sha256(raw).hexdigest()
