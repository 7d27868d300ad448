"""Declarations of the per-field wire constraints of the messages (pure data).

A message field states its constraint once, in its annotation::

    seq: Annotated[int, UInt(SEQ_MAX)]

:mod:`protocol.wire` reads these declarations (``typing.get_type_hints(...,
include_extras=True)``) and derives from them the field order, the field count and the
validation applied both by ``encode_message`` (so a sender never emits what peers reject)
and by ``decode_message``. Nothing here validates anything by itself.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

MAX_STR = 256
"""Longest string (characters) in any message field or mapping value."""
MAX_MAP = 96
"""Most entries of a mapping field (the station's ``status`` reply with a drone connected
has ~68: its own, the loop's, the transport's refusal counters, the drone's link and epoch)."""
MAX_KEY = 64
"""Longest mapping key (characters)."""
MAX_LIST = 64
"""Longest list value of a mapping (``MapValues.SCALARS_OR_LISTS``)."""
INT_MIN, INT_END = -(2**63), 2**64
"""Integers in mapping values must lie in ``[INT_MIN, INT_END)`` (msgpack int64/uint64)."""


@dataclass(frozen=True, slots=True)
class UInt:
    """An ``int`` (not a bool) in ``[0, max]``."""

    max: int


@dataclass(frozen=True, slots=True)
class Real:
    """A ``float`` (an ``int`` is accepted on the wire and decoded as a float).

    ``finite``: NaN and +-inf are refused (else they mean "unknown"). ``abs_max``: ``|v| <=
    abs_max``, checked before anything is computed from the value. ``when``: the name of a
    bool field of the same message; ``finite`` and ``abs_max`` apply only when it is true,
    any float is accepted otherwise."""

    finite: bool = True
    abs_max: float | None = None
    when: str | None = None


@dataclass(frozen=True, slots=True)
class Bool:
    """A ``bool``."""


@dataclass(frozen=True, slots=True)
class Text:
    """A ``str`` of at most ``max_len`` characters; with ``choices``, one of the values of
    that ``StrEnum`` (decoded as the enum member)."""

    max_len: int = MAX_STR
    choices: type[enum.StrEnum] | None = None


class MapValues(enum.StrEnum):
    """What the values of a mapping field may be."""

    NUMBERS = "numbers"
    """int (in the msgpack range) or float, NaN/inf allowed (statistics)."""
    SCALARS = "scalars"
    """None, bool, str (<= MAX_STR), int (msgpack range) or finite float."""
    SCALARS_OR_LISTS = "scalars_or_lists"
    """A scalar, or a list of at most MAX_LIST finite floats (decoded as a tuple)."""


@dataclass(frozen=True, slots=True)
class Map:
    """A mapping with ``str`` keys of at most ``MAX_KEY`` characters and at most ``MAX_MAP``
    entries (decoded as a read-only ``FrozenDict``)."""

    values: MapValues


FieldSpec = UInt | Real | Bool | Text | Map
"""The constraint of one field (exactly one per message field)."""


@dataclass(frozen=True, slots=True)
class After:
    """Wire position: the field is sent right after the named field instead of in its
    declaration order (which positional construction of the dataclass relies on)."""

    field: str


@dataclass(frozen=True, slots=True)
class NormSquared:
    """Message-level rule: ``lo <= sum(f**2 for f in fields) <= hi`` (when the bool field
    ``when`` is true). The fields' own ``Real.abs_max`` bounds are checked first, so no huge
    value is ever squared."""

    fields: tuple[str, ...]
    lo: float
    hi: float
    label: str
    when: str | None = None


Rule = NormSquared
"""A constraint on several fields of one message (declared in ``WIRE_RULES``)."""
