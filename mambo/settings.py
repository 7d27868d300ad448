"""Typed configuration on pydantic v2: the one machinery of every config file of mambo-gs.

The ground station (:mod:`groundstation.config`) and the drone emulator
(:mod:`drone_emulator.config`) declare their settings as :class:`Settings` models driven by
type annotations::

    t_level: Annotated[Seconds, Field(gt=0, le=60)] = 0.5

and get from here, identically:

- strict types: no boolean for a number, no float for an integer (``n_tau = 4.5``), no
  number for a boolean (``fsp = 0``); an integer is accepted where a float is expected;
  TOML lists are read as tuples; non-finite numbers are refused;
- unit strings (``"500 ms"``, ``"60 deg"``, ``"120 Hz"``, ``"2 %"``) for every quantity
  annotated with a :class:`Unit` (:data:`UNITS` lists the kinds and spellings); a bare
  number is in the documented unit;
- frozen models that forbid unknown keys and validate on construction, also from Python
  (``DroneConfig(tilt_max=5)`` raises), and a validating :meth:`Settings.replace`;
- every error as one :class:`mambo.errors.ConfigError` line naming the dotted key, the value
  and the expected type and range::

      station.period: 30 is out of range: expected a period in seconds in [0.001, 1] (did you mean "30 ms"?)
      drones.1.tilt_mx: unknown key (did you mean tilt_max?)
      drones.1.n_tau: 4.5 is a float: expected an integer in [0, 100]

- :func:`load_toml`: a missing file, a directory, an unreadable file or a TOML syntax error
  is one line naming the path.
"""

from __future__ import annotations

import contextvars
import dataclasses
import difflib
import json
import math
import re
import tomllib
import types
import typing
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import Annotated, Any, ClassVar, Literal, NoReturn, Self

import annotated_types
from pydantic import BaseModel, BeforeValidator, ConfigDict, ValidationError
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails, PydanticCustomError, core_schema

from mambo.errors import ConfigError

__all__ = [
    "UNITS", "Unit", "Expect", "Secret", "Section", "Settings", "load_toml", "parse_quantity",
    "invalid", "one_of", "unknown_key", "show", "kind_of", "format_error", "config_error",
    "as_tuple", "Tuple", "Seconds", "Period",
    "Milliseconds", "Hertz", "Meters", "MetersPerSecond", "MetersPerSecond2", "Radians",
    "RadiansPerSecond", "Celsius", "Kilograms", "Ratio",
]

# --- units -----------------------------------------------------------------------------------
_DEG = math.pi / 180.0
UNITS: dict[str, dict[str, float]] = {
    "s": {"s": 1.0, "ms": 1e-3, "us": 1e-6, "min": 60.0},
    "ms": {"ms": 1.0, "s": 1e3, "us": 1e-3, "min": 6e4},
    "Hz": {"hz": 1.0, "khz": 1e3},
    "m": {"m": 1.0, "cm": 1e-2, "mm": 1e-3},
    "m/s": {"m/s": 1.0, "cm/s": 1e-2, "mm/s": 1e-3},
    "m/s^2": {"m/s^2": 1.0, "m/s2": 1.0, "mg": 9.80665e-3},
    "rad": {"rad": 1.0, "mrad": 1e-3, "deg": _DEG},
    "rad/s": {"rad/s": 1.0, "deg/s": _DEG, "mrad/s": 1e-3},
    "rad/s/degC": {"rad/s/degc": 1.0, "deg/s/degc": _DEG, "rad/s/k": 1.0, "deg/s/k": _DEG},
    "rad/s/sqrt(s)": {"rad/s/sqrt(s)": 1.0, "deg/s/sqrt(s)": _DEG},
    "m/sqrt(s)": {"m/sqrt(s)": 1.0, "cm/sqrt(s)": 1e-2},
    "degC": {"degc": 1.0, "c": 1.0},
    "kg": {"kg": 1.0, "g": 1e-3},
    "N": {"n": 1.0, "mn": 1e-3},
    "N s/m": {"n s/m": 1.0, "ns/m": 1.0, "kg/s": 1.0},
    "1": {"": 1.0, "%": 1e-2},
}
"""Unit kinds (the documented SI unit of a quantity) and the spellings accepted in a unit
string, lower case, with the factor to the documented unit."""

_NOUNS: dict[str, str] = {
    "s": "a time in seconds", "ms": "a time in ms", "Hz": "a rate in Hz", "m": "a length in m",
    "m/s": "a speed in m/s", "m/s^2": "an acceleration in m/s^2", "rad": "an angle in rad",
    "rad/s": "an angular rate in rad/s", "rad/s/degC": "a drift in rad/s/degC",
    "rad/s/sqrt(s)": "a random walk in rad/s/sqrt(s)", "m/sqrt(s)": "a random walk in m/sqrt(s)",
    "degC": "a temperature in degC", "kg": "a mass in kg", "N": "a thrust in N",
    "N s/m": "a drag coefficient in N s/m", "1": "a number",
}
_QTY = re.compile(r"^\s*([-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?)\s*(.*?)\s*$")


def _units_hint(unit: str) -> str:
    return f"(units: {', '.join(sorted(u for u in UNITS[unit] if u))})"


def _quantity(value: str, unit: str) -> float:
    """``"<number> <unit>"`` in ``unit``; PydanticCustomError naming the problem."""
    m = _QTY.match(value)
    if not m:
        raise invalid("is not a number with a unit", hint=_units_hint(unit))
    u = m.group(2).strip().lower()
    table = UNITS[unit]
    if u not in table:
        kinds = [k for k, t in UNITS.items() if u in t and k not in ("1", "ms")]
        if kinds:
            what = _NOUNS[kinds[0]].split(" in ")[0]
            raise invalid(f"has the wrong unit ({m.group(2)} is {what})", hint=_units_hint(unit))
        raise invalid(f"has an unknown unit {json.dumps(m.group(2))}", hint=_units_hint(unit))
    v = float(m.group(1)) * table[u]
    if not math.isfinite(v):
        raise invalid("is not finite")
    return v


def parse_quantity(key: str, value: object, unit: str) -> float:
    """A number (in ``unit``) or a ``"<number> <unit>"`` string to a float in ``unit``;
    :class:`ConfigError` naming ``key`` otherwise."""
    noun = _NOUNS.get(unit, f"a quantity in {unit}")
    if isinstance(value, bool) or not isinstance(value, (int, float, str)):
        raise ConfigError(key, f"{show(value)} is {kind_of(value)}: expected {noun}")
    if isinstance(value, str):
        try:
            v = _quantity(value, unit)
        except PydanticCustomError as exc:
            ctx = exc.context or {}
            hint = f" {ctx['hint']}" if ctx.get("hint") else ""
            raise ConfigError(key, f"{show(value)} {ctx.get('problem')}: expected {noun}{hint}") from None
        return v
    v = float(value)
    if not math.isfinite(v):
        raise ConfigError(key, f"{show(value)} is not finite: expected {noun}")
    return v


# --- annotation markers ----------------------------------------------------------------------
@dataclasses.dataclass(frozen=True, slots=True)
class Unit:
    """Marks a float as a quantity in ``unit`` (a key of :data:`UNITS`): unit strings are
    converted before the strict float check; ``noun`` describes it in errors."""

    unit: str
    noun: str = ""

    def __get_pydantic_core_schema__(
        self, source: Any, handler: Callable[[Any], core_schema.CoreSchema]
    ) -> core_schema.CoreSchema:
        return core_schema.no_info_before_validator_function(self._parse, handler(source))

    def _parse(self, value: object) -> object:
        return _quantity(value, self.unit) if isinstance(value, str) else value

    @property
    def description(self) -> str:
        return self.noun or _NOUNS.get(self.unit, f"a quantity in {self.unit}")


@dataclasses.dataclass(frozen=True, slots=True)
class Expect:
    """What a value must be, in words, for error messages (``a drone id (...)``)."""

    text: str


@dataclasses.dataclass(frozen=True, slots=True)
class Secret:
    """The value is never shown in an error message."""


@dataclasses.dataclass(frozen=True, slots=True)
class Section:
    """The field (of another type, e.g. a stdlib dataclass) is validated as this model:
    error messages describe the nested keys from it."""

    model: type[BaseModel]


def as_tuple(value: object) -> object:
    """TOML arrays (lists) are read as tuples."""
    return tuple(value) if isinstance(value, list) else value


Tuple = BeforeValidator(as_tuple)
"""Annotation of a tuple field: accepts a TOML list (``Annotated[tuple[...], Tuple]``)."""

Seconds = Annotated[float, Unit("s")]
Period = Annotated[float, Unit("s", "a period in seconds")]
Milliseconds = Annotated[float, Unit("ms")]
Hertz = Annotated[float, Unit("Hz")]
Meters = Annotated[float, Unit("m")]
MetersPerSecond = Annotated[float, Unit("m/s")]
MetersPerSecond2 = Annotated[float, Unit("m/s^2")]
Radians = Annotated[float, Unit("rad")]
RadiansPerSecond = Annotated[float, Unit("rad/s")]
Celsius = Annotated[float, Unit("degC")]
Kilograms = Annotated[float, Unit("kg")]
Ratio = Annotated[float, Unit("1")]
"""A dimensionless number; ``"2 %"`` is 0.02."""


# --- custom errors ---------------------------------------------------------------------------
_NO_VALUE = object()


def invalid(problem: str, *, field: str | tuple[str, ...] | None = None, value: object = _NO_VALUE,
            expected: str | None = None, hint: str | None = None) -> PydanticCustomError:
    """An error for a validator to raise: ``<key>: <value> <problem>: expected <expected>
    <hint>``. ``field`` names a field below the validated model (model validators),
    ``value`` the value shown (default: the validated input), ``expected`` overrides the
    description derived from the annotation."""
    ctx: dict[str, object] = {"problem": problem}
    if field is not None:
        ctx["field"] = field
    if value is not _NO_VALUE:
        ctx["value"] = value
    if expected is not None:
        ctx["expected"] = expected
    if hint is not None:
        ctx["hint"] = hint
    return PydanticCustomError("mambo", "{problem}", ctx)


def one_of(value: object, choices: Sequence[str], *, field: str | tuple[str, ...] | None = None) -> NoReturn:
    """Raise the error of a value that is not one of ``choices`` (like a Literal field)."""
    raise invalid("is not allowed", field=field, value=value,
                  expected="one of " + ", ".join(json.dumps(c) for c in choices),
                  hint=_did_you_mean(value, choices, quote=True))


def unknown_key(key: str, name: str, known: Sequence[str]) -> ConfigError:
    """``<key>: unknown key (did you mean <close match>?)``, else the known keys."""
    hint = _did_you_mean(name, known) or (f"(known: {', '.join(known)})" if known else "")
    return ConfigError(key, f"unknown key {hint}".rstrip())


def show(value: object) -> str:
    """A value as written in TOML, shortened: ``true``, ``4.5``, ``"abc"``, ``[1, 2]``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return repr(value)
    if isinstance(value, str):
        s = value if len(value) <= 40 else value[:37] + "..."
        return json.dumps(s, ensure_ascii=False)
    if isinstance(value, (list, tuple)):
        return _short("[" + ", ".join(show(v) for v in value) + "]")
    if isinstance(value, Mapping):
        return _short("{" + ", ".join(f"{k} = {show(v)}" for k, v in value.items()) + "}")
    if isinstance(value, BaseModel):
        return _short("{" + ", ".join(f"{k} = {show(v)}" for k, v in value) + "}")
    if value is None:
        return "nothing"
    return f"a {type(value).__name__}"


def _short(s: str) -> str:
    return s if len(s) <= 60 else s[:55] + " ..." + s[-1]


def kind_of(value: object) -> str:
    """What a value is, in TOML words: ``a boolean``, ``a float``, ``a table``."""
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, int):
        return "an integer"
    if isinstance(value, float):
        return "a float"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, (list, tuple)):
        return "a list"
    if isinstance(value, (Mapping, BaseModel)):
        return "a table"
    return f"a {type(value).__name__}"


def _did_you_mean(value: object, choices: Sequence[str], *, quote: bool = False) -> str | None:
    if not isinstance(value, str):
        return None
    m = difflib.get_close_matches(value, list(choices), n=1, cutoff=0.6)
    if not m:
        return None
    return f"(did you mean {json.dumps(m[0]) if quote else m[0]}?)"


# --- what the annotation at an error location says -------------------------------------------
@dataclasses.dataclass(slots=True)
class _Info:
    tp: Any
    meta: list[Any]


def _unwrap(tp: Any, meta: list[Any]) -> _Info:
    """Strip Annotated (collecting its metadata, FieldInfo flattened) and ``X | None``."""
    while True:
        if typing.get_origin(tp) is Annotated:
            args = typing.get_args(tp)
            tp = args[0]
            for m in args[1:]:
                if isinstance(m, FieldInfo):
                    meta.extend(m.metadata)
                else:
                    meta.append(m)
            continue
        if typing.get_origin(tp) in (typing.Union, types.UnionType):
            members = [a for a in typing.get_args(tp) if a is not type(None)]
            if len(members) == 1:
                tp = members[0]
                continue
        break
    for m in meta:
        if isinstance(m, Section):
            tp = m.model
    return _Info(tp, meta)


def _field_info(model: type[BaseModel], name: str) -> _Info | None:
    f = model.model_fields.get(name)
    if f is None:
        return None
    return _unwrap(f.annotation, list(f.metadata))


def _info_at(root: type[BaseModel], loc: Sequence[str | int]) -> _Info | None:
    """The type and annotation metadata of the value at ``loc`` below ``root``."""
    info: _Info | None = _Info(root, [])
    for i, part in enumerate(loc):
        if info is None:
            return None
        if part == "[key]":
            continue
        tp = info.tp
        origin = typing.get_origin(tp)
        if isinstance(tp, type) and issubclass(tp, BaseModel):
            info = _field_info(tp, str(part)) if isinstance(part, str) else None
        elif origin is dict:
            k, v = typing.get_args(tp)
            info = _unwrap(k if tuple(loc[i + 1:i + 2]) == ("[key]",) else v, [])
        elif origin is tuple:
            args = typing.get_args(tp)
            if not isinstance(part, int):
                return None
            if len(args) == 2 and args[1] is Ellipsis:
                info = _unwrap(args[0], [])
            elif part < len(args):
                info = _unwrap(args[part], [])
            else:
                return None
        else:
            return None
    return info


def _bounds(meta: list[Any]) -> tuple[Any, bool, Any, bool]:
    lo: Any = None
    hi: Any = None
    lo_incl = hi_incl = True
    for m in meta:
        if isinstance(m, annotated_types.Interval):
            parts: list[Any] = [annotated_types.Gt(m.gt) if m.gt is not None else None,
                                annotated_types.Ge(m.ge) if m.ge is not None else None,
                                annotated_types.Lt(m.lt) if m.lt is not None else None,
                                annotated_types.Le(m.le) if m.le is not None else None]
        else:
            parts = [m]
        for p in parts:
            if isinstance(p, annotated_types.Gt):
                lo, lo_incl = p.gt, False
            elif isinstance(p, annotated_types.Ge):
                lo, lo_incl = p.ge, True
            elif isinstance(p, annotated_types.Lt):
                hi, hi_incl = p.lt, False
            elif isinstance(p, annotated_types.Le):
                hi, hi_incl = p.le, True
    return lo, lo_incl, hi, hi_incl


def _num(x: float) -> str:
    if isinstance(x, int):
        return str(x)
    return str(int(x)) if x == int(x) and abs(x) < 1e15 else f"{x:g}"


def _range_text(meta: list[Any]) -> str:
    lo, lo_incl, hi, hi_incl = _bounds(meta)
    if lo is not None and hi is not None:
        return f" in {'[' if lo_incl else '('}{_num(lo)}, {_num(hi)}{']' if hi_incl else ')'}"
    if lo is not None:
        return f" {'>=' if lo_incl else '>'} {_num(lo)}"
    if hi is not None:
        return f" {'<=' if hi_incl else '<'} {_num(hi)}"
    return ""


def _in_range(v: float, meta: list[Any]) -> bool:
    lo, lo_incl, hi, hi_incl = _bounds(meta)
    if lo is not None and (v < lo or (v == lo and not lo_incl)):
        return False
    return not (hi is not None and (v > hi or (v == hi and not hi_incl)))


def _noun(info: _Info) -> str:
    for m in info.meta:
        if isinstance(m, Expect):
            return m.text
    for m in info.meta:
        if isinstance(m, Unit):
            return m.description
    tp = info.tp
    origin = typing.get_origin(tp)
    if tp is bool:
        return "true or false"
    if tp is int:
        return "an integer"
    if tp is float:
        return "a number"
    if tp is str:
        return "a string"
    if origin is Literal:
        return "one of " + ", ".join(json.dumps(a) for a in typing.get_args(tp))
    if origin is tuple:
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return f"a list of {_plural(_noun(_unwrap(args[0], [])))}"
        return f"a list of {len(args)} {_plural(_noun(_unwrap(args[0], [])))}"
    if origin is dict or (isinstance(tp, type) and (issubclass(tp, BaseModel) or dataclasses.is_dataclass(tp))):
        return "a table"
    return f"a {getattr(tp, '__name__', str(tp))}"


def _plural(noun: str) -> str:
    """``a length in m`` -> ``lengths in m`` (for list descriptions)."""
    words = noun.split(" ")
    if words[0] in ("a", "an") and len(words) > 1:
        words = words[1:]
        words[0] = words[0] + ("es" if words[0].endswith("s") else "s")
    return " ".join(words)


def _expected(info: _Info | None) -> str:
    if info is None:
        return "a valid value"
    noun = _noun(info)
    if typing.get_origin(info.tp) is tuple:
        args = typing.get_args(info.tp)
        return noun + (_range_text(_unwrap(args[0], []).meta) if args else "")
    return noun + _range_text(info.meta)


def _unit_of(info: _Info | None) -> Unit | None:
    if info is None:
        return None
    return next((m for m in info.meta if isinstance(m, Unit)), None)


_SLIPS: dict[str, tuple[str, ...]] = {
    "s": ("ms",), "rad": ("deg",), "rad/s": ("deg/s",), "m": ("cm", "mm"),
    "m/s": ("cm/s", "mm/s"), "1": ("%",),
}
"""Smaller units a bare number too large for the documented unit was probably meant in."""


def _slip_hint(value: object, info: _Info) -> str | None:
    """A bare number above the range that fits in a smaller unit: ``(did you mean "30 ms"?)``."""
    unit = _unit_of(info)
    if unit is None or isinstance(value, bool) or not isinstance(value, (int, float)):
        return None
    _, _, hi, _ = _bounds(info.meta)
    if hi is None or value <= hi:
        return None
    for u in _SLIPS.get(unit.unit, ()):
        if _in_range(value * UNITS[unit.unit][u], info.meta):
            return f'(did you mean "{show(value)} {u}"?)'
    return None


# --- error formatting ------------------------------------------------------------------------
_RANGE_ERRORS = {"greater_than", "greater_than_equal", "less_than", "less_than_equal"}


def _dotted(parts: Sequence[str | int]) -> str:
    out = ""
    for p in parts:
        if isinstance(p, int):
            out += f"[{p}]"
        else:
            out += ("." if out else "") + p
    return out or "<root>"


def _key_parts(root: type[BaseModel], loc: Sequence[str | int]) -> list[str | int]:
    # a bad dict key (loc ..., <key>, "[key]") is reported at the dict, showing the key
    parts = [p for i, p in enumerate(loc) if p != "[key]" and tuple(loc[i + 1:i + 2]) != ("[key]",)]
    prefix: str = getattr(root, "toml_prefix", "")
    if prefix and parts and parts[0] not in getattr(root, "toml_tables", ()):
        return [prefix, *parts]
    return parts


def format_error(err: ErrorDetails, root: type[BaseModel]) -> tuple[str, str]:
    """``(dotted key, message)`` of one pydantic error below model ``root``."""
    loc: list[str | int] = list(err["loc"])
    typ = err["type"]
    ctx: dict[str, Any] = dict(err.get("ctx") or {})
    value = err.get("input")
    if typ == "mambo" and "field" in ctx:
        f = ctx["field"]
        loc.extend(f if isinstance(f, tuple) else (f,))
    if typ == "mambo" and "value" in ctx:
        value = ctx["value"]
    if typ == "missing" and loc and isinstance(loc[-1], int):
        loc = loc[:-1]  # a fixed-length tuple with too few elements
    if typ == "too_long" or typ == "too_short" or (typ == "missing" and isinstance(value, (list, tuple))):
        typ = "length"
    key = _dotted(_key_parts(root, loc))
    if typ == "extra_forbidden":
        parent = _info_at(root, loc[:-1])
        known: list[str] = []
        if parent is not None and isinstance(parent.tp, type) and issubclass(parent.tp, BaseModel):
            known = [n for n in parent.tp.model_fields if n not in getattr(parent.tp, "hidden_keys", ())]
        e = unknown_key(key, str(loc[-1]), known)
        return e.key, e.message
    info = _info_at(root, loc)
    if typ == "mambo" and "expected" in ctx:
        expected = ctx["expected"]
    else:
        expected = _expected(info)
    shown = "<hidden>" if info is not None and any(isinstance(m, Secret) for m in info.meta) else show(value)
    unit = _unit_of(info)
    if isinstance(value, str) and unit is not None and typ in _RANGE_ERRORS:
        m = _QTY.match(value)
        if m and m.group(2).strip().lower() != unit.unit.lower():
            shown += f" (= {_num(_quantity(value, unit.unit))} {unit.unit})"
    hint: str | None = None
    if typ == "mambo":
        problem = ctx["problem"]
        hint = ctx.get("hint")
    elif typ in _RANGE_ERRORS:
        problem = "is out of range"
        hint = _slip_hint(value, info) if info is not None else None
    elif typ == "finite_number":
        problem = "is not finite"
    elif typ == "literal_error":
        problem = "is not allowed"
        if info is not None and typing.get_origin(info.tp) is Literal:
            hint = _did_you_mean(value, [str(a) for a in typing.get_args(info.tp)], quote=True)
    elif typ == "string_pattern_mismatch":
        problem = "is not allowed"
    elif typ == "length":
        n = len(value) if isinstance(value, (list, tuple, str, Mapping)) else ctx.get("actual_length")
        what = "character" if isinstance(value, str) else "element"
        problem = f"has {n} {what}{'' if n == 1 else 's'}"
    elif typ.endswith("_type") or typ in ("is_instance_of", "model_attributes_type", "dataclass_exact_type"):
        problem = f"is {kind_of(value)}"
    elif typ == "value_error" and isinstance(ctx.get("error"), ConfigError):
        return key, str(ctx["error"]).split(": ", 1)[-1]
    else:
        problem = f"is not valid ({err['msg']})"
    msg = f"{shown} {problem}: expected {expected}"
    return key, f"{msg} {hint}" if hint else msg


def config_error(exc: ValidationError, root: type[BaseModel]) -> ConfigError:
    """The :class:`ConfigError` of a validation error: the first error; every error, one
    line each, in ``.errors``."""
    lines = [format_error(e, root) for e in exc.errors(include_url=False)]
    key, msg = lines[0]
    return ConfigError(key, msg, errors=tuple(f"{k}: {m}" for k, m in lines))


# --- the base model --------------------------------------------------------------------------
_DEPTH: contextvars.ContextVar[int] = contextvars.ContextVar("mambo_settings_depth", default=0)


class Settings(BaseModel):
    """Base of every configuration model: frozen, unknown keys refused, strict types (an int
    is accepted for a float), finite numbers, defaults validated, errors as ConfigError.

    Class attributes: ``toml_prefix`` is the file's table of the fields of a top-level
    model except those in ``toml_tables`` (``StationConfig.period`` is ``station.period``,
    ``StationConfig.health`` is ``health``); ``hidden_keys`` are fields not offered as
    suggestions for an unknown key.
    """

    model_config = ConfigDict(frozen=True, extra="forbid", strict=True, allow_inf_nan=False,
                              validate_default=True, revalidate_instances="never")

    toml_prefix: ClassVar[str] = ""
    toml_tables: ClassVar[tuple[str, ...]] = ()
    hidden_keys: ClassVar[tuple[str, ...]] = ()

    def __init__(self, /, **data: Any) -> None:
        # pydantic calls __init__ of nested models too: only the outermost converts the
        # ValidationError (so that nested errors keep their location)
        token = _DEPTH.set(_DEPTH.get() + 1)
        try:
            super().__init__(**data)
        except ValidationError as exc:
            if _DEPTH.get() > 1:
                raise
            raise config_error(exc, type(self)) from None
        finally:
            _DEPTH.reset(token)

    @classmethod
    def from_mapping(cls, data: object) -> Self:
        """Validate a nested mapping (as read from TOML); errors as ConfigError. (Use this
        rather than ``model_validate``, which reports a ConfigError inside a ValidationError.)"""
        token = _DEPTH.set(_DEPTH.get() + 1)
        try:
            return cls.model_validate(data)
        except ValidationError as exc:
            if _DEPTH.get() > 1:
                raise
            raise config_error(exc, cls) from None
        finally:
            _DEPTH.reset(token)

    def replace(self, **changes: object) -> Self:
        """A copy with ``changes``, validated like a new object (``dataclasses.replace`` of
        the old config classes did not validate)."""
        current = {name: getattr(self, name) for name in type(self).model_fields}
        return type(self).from_mapping({**current, **changes})


# --- files -----------------------------------------------------------------------------------
def load_toml(path: str | Path) -> dict[str, Any]:
    """The table of a TOML file; a missing file, a directory, an unreadable file or a syntax
    error is one :class:`ConfigError` line naming the path."""
    p = Path(path)
    try:
        text = p.read_bytes().decode("utf-8")
    except FileNotFoundError:
        raise ConfigError(str(p), "no such file") from None
    except IsADirectoryError:
        raise ConfigError(str(p), "is a directory, not a TOML file") from None
    except UnicodeDecodeError as exc:
        raise ConfigError(str(p), f"cannot read: not UTF-8 text (byte {exc.start})") from None
    except OSError as exc:
        raise ConfigError(str(p), f"cannot read: {exc.strerror or exc}") from None
    try:
        return tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(str(p), f"not valid TOML: {exc}") from None
