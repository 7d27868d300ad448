"""The envelope of every message but the command: msgpack ``[VERSION, type_id, *fields]``.

Field order, field count and validation of each message type are derived once, at import,
from the ``Annotated[...]`` declarations of its dataclass (:mod:`protocol.messages`,
:mod:`protocol.schema`); nothing here is written per message. The same checks run in
:func:`encode_message` (a sender never emits what peers reject) and :func:`decode_message`.

Every decode path raises only :class:`mambo.errors.ProtocolError`: any other exception met
while parsing or validating remote bytes (which would be a bug) is converted into one.
Pure: no clock, no I/O, no global mutable state.
"""

from __future__ import annotations

import dataclasses
import math
import operator
import struct
import typing
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Generic, TypeVar, cast

import msgpack

from mambo.errors import ConfigError, ProtocolError

from .messages import (
    MOCAP_POS_MAX,
    MOCAP_Q_MAX,
    SEQ_MAX,
    DroneTelemetry,
    FrozenDict,
    Message,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from .schema import (
    INT_END,
    INT_MIN,
    MAX_KEY,
    MAX_LIST,
    MAX_MAP,
    MAX_STR,
    After,
    Bool,
    FieldSpec,
    Map,
    MapValues,
    NormSquared,
    Real,
    Text,
    UInt,
)

VERSION = 1
"""Wire version of every message (first array element), the command included."""

TYPE_COMMAND = 1
"""Reserved for the command (which has its own layout, see protocol.auth)."""
TYPE_MOCAP = 2
TYPE_DRONE_TELEMETRY = 3
TYPE_STATION_TELEMETRY = 4
TYPE_OPERATOR_REQUEST = 5
TYPE_OPERATOR_REPLY = 6
TYPE_FLEET_MOCAP = 7
"""The fleet mocap frame (its own layout, :class:`protocol.auth.FleetMocapSealer`)."""
TYPE_DRONE_TELEMETRY_COMPACT = 8
"""The compact downlink: a ``DroneTelemetry`` sized for the link (:func:`encode_compact_telemetry`)."""
TYPE_FLEET_COMMANDS = 9
"""A fleet's commands of one tick in one sample (its own layout, :func:`protocol.auth.pack_fleet_commands`)."""

TYPE_IDS: dict[type[Message], int] = {
    MocapFrame: TYPE_MOCAP,
    DroneTelemetry: TYPE_DRONE_TELEMETRY,
    StationTelemetry: TYPE_STATION_TELEMETRY,
    OperatorRequest: TYPE_OPERATOR_REQUEST,
    OperatorReply: TYPE_OPERATOR_REPLY,
}
"""The second array element of each message class."""

MAX_MESSAGE_BYTES = 65536
"""Messages longer than this are rejected before any parsing."""
MAX_ARRAY = 1024
"""msgpack limit on array and map lengths while unpacking (before any field check)."""

_M = TypeVar("_M", bound=Message)
Check = Callable[[object], object]
"""Validates one wire value; returns the decoded Python value or raises ProtocolError."""


# ============================================================================================
# msgpack, header, unexpected errors
# ============================================================================================


_BYTES_LIKE = (bytes, bytearray, memoryview)
"""What :func:`unpack` takes (a tuple made once: ``bytes | bytearray | memoryview`` in the
call builds the union every time, ~0.3 us a message)."""


def unpack(data: object, limit: int) -> object:
    """msgpack-decode at most ``limit`` bytes with every msgpack length limit set; raises
    only ProtocolError."""
    if type(data) is not bytes and not isinstance(data, _BYTES_LIKE):
        raise ProtocolError(f"expected bytes, got {type(data).__name__}")
    if len(data) > limit:
        raise ProtocolError(f"message of {len(data)} bytes exceeds {limit}")
    if len(data) == 0:
        raise ProtocolError("empty message")
    try:
        return msgpack.unpackb(
            bytes(data),
            raw=False,
            strict_map_key=True,
            use_list=True,
            max_str_len=limit,
            max_bin_len=limit,
            max_array_len=MAX_ARRAY,
            max_map_len=MAX_ARRAY,
            max_ext_len=0,
        )
    except Exception as e:  # msgpack raises many types (ExtraData, ValueError, StackError...)
        raise ProtocolError(f"undecodable msgpack: {type(e).__name__}") from None


def _check_header(obj: object, type_id: int, n_fields: int) -> list[object]:
    if type(obj) is not list or len(obj) != n_fields + 2:
        raise ProtocolError(f"expected array of {n_fields + 2} elements")
    if obj[0] != VERSION or type(obj[0]) is not int:
        raise ProtocolError(f"unsupported version {obj[0]!r}")
    if obj[1] != type_id or type(obj[1]) is not int:
        raise ProtocolError(f"wrong message type {obj[1]!r}, expected {type_id}")
    return obj[2:]


def unexpected(where: str, e: Exception) -> ProtocolError:
    """The ProtocolError that replaces an unexpected exception raised while decoding remote
    input (a validator bug, an arithmetic error...): only the protocol's own error escapes."""
    return ProtocolError(f"{where}: rejected input ({type(e).__name__})")


# ============================================================================================
# one check per field constraint (protocol.schema)
# ============================================================================================


def _uint(spec: UInt, name: str) -> Check:
    hi = spec.max

    def check(v: object) -> object:
        if type(v) is not int:
            raise ProtocolError(f"{name}: expected int, got {type(v).__name__}")
        if not 0 <= v <= hi:
            raise ProtocolError(f"{name}: {v} out of range [0, {hi}]")
        return v

    return check


def _real(spec: Real, name: str, strict: bool) -> Check:
    """``strict``: apply ``finite`` and ``abs_max`` (False: the ``when`` field is false)."""
    finite = strict and spec.finite
    abs_max = spec.abs_max if strict else None

    def to_float(v: object) -> float:
        if type(v) is int:
            return float(v)
        raise ProtocolError(f"{name}: expected float, got {type(v).__name__}")

    if not finite and abs_max is None:

        def check(v: object) -> object:
            return v if type(v) is float else to_float(v)

        return check

    isfinite = math.isfinite

    def check_finite(v: object) -> object:
        x = v if type(v) is float else to_float(v)
        if finite and not isfinite(x):
            raise ProtocolError(f"{name}: not finite")
        if abs_max is not None and abs(x) > abs_max:
            raise ProtocolError(f"{name}: |{x}| > {abs_max}")
        return x

    return check_finite


def _bool(spec: Bool, name: str) -> Check:
    def check(v: object) -> object:
        if type(v) is not bool:
            raise ProtocolError(f"{name}: expected bool, got {type(v).__name__}")
        return v

    return check


def _text(spec: Text, name: str) -> Check:
    max_len = spec.max_len
    members = None if spec.choices is None else {m.value: m for m in spec.choices}

    def check(v: object) -> object:
        if not isinstance(v, str):  # str subclasses (StrEnum members) on the sending side
            raise ProtocolError(f"{name}: expected str, got {type(v).__name__}")
        if len(v) > max_len:
            raise ProtocolError(f"{name}: longer than {max_len}")
        if members is None:
            return v
        m = members.get(v)
        if m is None:
            raise ProtocolError(f"{name}: unknown value {v!r}")
        return m

    return check


def _finite_float(v: object, name: str) -> float:
    if type(v) is float:
        x = v
    elif type(v) is int:
        x = float(v)
    else:
        raise ProtocolError(f"{name}: expected float, got {type(v).__name__}")
    if not math.isfinite(x):
        raise ProtocolError(f"{name}: not finite")
    return x


def _scalar(x: object, name: str, lists: bool) -> object:
    """None, bool, str, int (msgpack range), finite float; with ``lists`` also a list/tuple
    of finite floats (returned as a tuple)."""
    if x is None or type(x) is bool:
        return x
    if type(x) is float:
        if not math.isfinite(x):
            raise ProtocolError(f"{name}: not finite")
        return x
    if isinstance(x, str):  # str subclasses (StrEnum members) on the sending side
        if len(x) > MAX_STR:
            raise ProtocolError(f"{name}: longer than {MAX_STR}")
        return x
    if isinstance(x, int):  # bool handled above; int subclasses on the sending side
        if not INT_MIN <= x < INT_END:
            raise ProtocolError(f"{name}: int out of range")
        return x
    if lists and (type(x) is list or type(x) is tuple):
        if len(x) > MAX_LIST:
            raise ProtocolError(f"{name}: list longer than {MAX_LIST}")
        return tuple(_finite_float(e, f"{name}[]") for e in x)
    raise ProtocolError(f"{name}: unsupported value type {type(x).__name__}")


def _map(spec: Map, name: str) -> Check:
    numbers = spec.values is MapValues.NUMBERS
    lists = spec.values is MapValues.SCALARS_OR_LISTS

    def check(v: object) -> object:
        tv = type(v)
        if tv is not dict and tv is not FrozenDict and not isinstance(v, Mapping):
            raise ProtocolError(f"{name}: expected map, got {tv.__name__}")
        # values of any type, tested through ``tx`` in the hot loop below (type(x) once per
        # value, so no narrowing for mypy): Any, the checks are the code's own
        m = cast(Mapping[object, Any], v)
        if len(m) > MAX_MAP:
            raise ProtocolError(f"{name}: more than {MAX_MAP} entries")
        out: dict[str, object] = {}
        for k, x in m.items():
            if type(k) is not str or len(k) > MAX_KEY:
                raise ProtocolError(f"{name}: keys must be str of <= {MAX_KEY} chars")
            tx = type(x)
            if numbers:
                if tx is float or tx is int and INT_MIN <= x < INT_END:
                    out[k] = x
                elif tx is int:
                    out[k] = float(x)
                else:
                    raise ProtocolError(f"{name}.{k}: expected float, got {tx.__name__}")
            elif tx is float:  # the common cases inline; the rest (and errors) in _scalar
                if x - x != 0.0:  # NaN or +-inf
                    raise ProtocolError(f"{name}.{k}: not finite")
                out[k] = x
            elif tx is str and len(x) <= MAX_STR or tx is bool or x is None:
                out[k] = x
            else:
                out[k] = _scalar(x, f"{name}.{k}", lists)
        return FrozenDict(out)

    return check


def _check(spec: FieldSpec, name: str, strict: bool = True) -> Check:
    if isinstance(spec, UInt):
        return _uint(spec, name)
    if isinstance(spec, Real):
        return _real(spec, name, strict)
    if isinstance(spec, Bool):
        return _bool(spec, name)
    if isinstance(spec, Text):
        return _text(spec, name)
    return _map(spec, name)


def _norm_squared(rule: NormSquared, index: Mapping[str, int]) -> Callable[[list[object]], None]:
    idx = tuple(index[f] for f in rule.fields)
    when = None if rule.when is None else index[rule.when]
    lo, hi, label = rule.lo, rule.hi, rule.label

    def check(vals: list[object]) -> None:
        if when is not None and not vals[when]:
            return
        n2 = 0.0
        for i in idx:
            n2 += cast(float, vals[i]) ** 2
        if not lo <= n2 <= hi:
            raise ProtocolError(f"{label} norm {math.sqrt(n2):.3f} is not ~1")

    return check


# ============================================================================================
# schemas derived from the dataclass declarations
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Schema:
    """Wire form of one message class, derived from its declaration by :func:`schema_of`."""

    cls: type[Message]
    type_id: int
    wire_names: tuple[str, ...]
    """Field names in wire order."""
    convert: Callable[[Sequence[object]], list[object]]
    """Wire-ordered values -> validated Python values in declaration order."""
    decode: Callable[[Sequence[object]], Message]
    """Wire-ordered values -> message (ProtocolError on invalid values)."""
    values: Callable[[Message], tuple[object, ...]]
    """Message -> its field values in wire order (unvalidated)."""


def _wire_order(names: list[str], after: dict[str, str]) -> list[str]:
    order = [n for n in names if n not in after]
    for n in names:
        if n in after:
            if after[n] not in order:
                raise TypeError(f"{n}: After({after[n]!r}) names no earlier wire field")
            order.insert(order.index(after[n]) + 1, n)
    return order


def schema_of(cls: type[Message], type_id: int) -> Schema:
    """Read the ``Annotated`` field declarations (and ``WIRE_RULES``) of ``cls``."""
    hints = typing.get_type_hints(cls, include_extras=True)
    names = [f.name for f in dataclasses.fields(cls)]
    specs: dict[str, FieldSpec] = {}
    after: dict[str, str] = {}
    for n in names:
        meta = getattr(hints[n], "__metadata__", ())
        found = [m for m in meta if isinstance(m, UInt | Real | Bool | Text | Map)]
        if len(found) != 1:
            raise TypeError(f"{cls.__name__}.{n}: needs exactly one wire constraint")
        specs[n] = found[0]
        after.update((n, m.field) for m in meta if isinstance(m, After))
    wire = _wire_order(names, after)
    decl = {n: i for i, n in enumerate(names)}
    rules = [_norm_squared(r, decl) for r in getattr(cls, "WIRE_RULES", ())]
    # fields whose constraint depends on a bool field are checked once that field is known
    plain: list[tuple[int, int, Check]] = []
    cond: list[tuple[int, int, int, Check, Check]] = []
    for wi, n in enumerate(wire):
        spec = specs[n]
        if isinstance(spec, Real) and spec.when is not None:
            if not isinstance(specs.get(spec.when), Bool):
                raise TypeError(f"{cls.__name__}.{n}: when={spec.when!r} is not a Bool field")
            cond.append((wi, decl[n], decl[spec.when], _check(spec, n), _check(spec, n, False)))
        else:
            plain.append((wi, decl[n], _check(spec, n)))
    make: Callable[..., Message] = cls  # the values are checked here, not by the type system
    if cond or rules:
        convert, decode = _general(make, len(names), plain, cond, rules)
    else:
        checks = tuple(c for _, _, c in plain)
        convert, decode = _one_pass(make, checks, tuple(wire.index(n) for n in names))
    return Schema(cls, type_id, tuple(wire), convert, decode, operator.attrgetter(*wire))


Convert = Callable[[Sequence[object]], list[object]]
Decode = Callable[[Sequence[object]], Message]


def _one_pass(
    make: Callable[..., Message], checks: tuple[Check, ...], perm: tuple[int, ...]
) -> tuple[Convert, Decode]:
    """Every field checked on its own, in wire order; ``perm``: declaration -> wire index."""
    if perm == tuple(range(len(perm))):

        def convert(f: Sequence[object]) -> list[object]:
            return [c(v) for c, v in zip(checks, f, strict=True)]

        def decode(f: Sequence[object]) -> Message:
            return make(*[c(v) for c, v in zip(checks, f, strict=True)])

        return convert, decode

    def convert_permuted(f: Sequence[object]) -> list[object]:
        w = [c(v) for c, v in zip(checks, f, strict=True)]
        return [w[i] for i in perm]

    def decode_permuted(f: Sequence[object]) -> Message:
        return make(*convert_permuted(f))

    return convert_permuted, decode_permuted


def _general(
    make: Callable[..., Message],
    count: int,
    plain: list[tuple[int, int, Check]],
    cond: list[tuple[int, int, int, Check, Check]],
    rules: list[Callable[[list[object]], None]],
) -> tuple[Convert, Decode]:
    """Fields with a ``when`` condition checked after the others, then the message rules."""

    def convert(f: Sequence[object]) -> list[object]:
        if len(f) != count:
            raise ProtocolError(f"expected {count} fields")
        out: list[object] = [None] * count
        for wi, di, c in plain:
            out[di] = c(f[wi])
        for wi, di, when, strict, lax in cond:
            out[di] = (strict if out[when] else lax)(f[wi])
        for rule in rules:
            rule(out)
        return out

    def decode(f: Sequence[object]) -> Message:
        return make(*convert(f))

    return convert, decode


_SCHEMAS: dict[type[object], Schema] = {cls: schema_of(cls, t) for cls, t in TYPE_IDS.items()}
"""The wire schema of every envelope message class."""


def schema(cls: type[object]) -> Schema:
    """The wire schema of a message class (ConfigError if it has none)."""
    try:
        return _SCHEMAS[cls]
    except (KeyError, TypeError):
        raise ConfigError("cls", f"unsupported message class {cls!r}") from None


# ============================================================================================
# encode / decode
# ============================================================================================


def compact_telemetry_prefix() -> bytes:
    """The first 3 bytes of every compact drone telemetry sample (msgpack fixarray 8,
    version, type id 8)."""
    return _COMPACT_PREFIX


def wire_prefix(cls: type[object]) -> bytes:
    """The first bytes of every message of ``cls`` that :func:`encode_message` writes: the
    canonical msgpack array header of its length, the version and the type id (3 to 5
    bytes). :func:`decode_message` would also accept non-canonical msgpack for them, which
    no sender of ours produces; a receiver that refuses anything else before its MAC check
    (:class:`protocol.zenoh_transport.AsyncSubscriber` ``prefix``) loses no sample of ours."""
    sch = schema(cls)
    return bytes(msgpack.Packer().pack_array_header(len(sch.wire_names) + 2)
                 + msgpack.packb(VERSION) + msgpack.packb(sch.type_id))


def encode_message(msg: Message) -> bytes:
    """Encode a non-command message to bytes. Raises ProtocolError if the message is invalid
    (the same checks as the receiver applies), so a sender never emits what peers reject."""
    sch = _SCHEMAS.get(type(msg))
    if sch is None:
        raise ProtocolError(f"cannot encode {type(msg).__name__} with encode_message")
    try:
        values = sch.values(msg)
        sch.convert(values)
        return cast(bytes, msgpack.packb([VERSION, sch.type_id, *values], use_bin_type=True))
    except ProtocolError:
        raise
    except Exception as e:
        raise ProtocolError(f"cannot encode {type(msg).__name__}: {e}") from None


_MOCAP_FAST = schema(MocapFrame).wire_names == (
    "seq", "t", "x", "y", "z", "qw", "qx", "qy", "qz", "valid")
"""The fast path below assumes this wire order (else every frame takes the schema path)."""


def _mocap_fast(f: Sequence[object]) -> MocapFrame | None:
    """A tracked ``MocapFrame`` as every sender of ours writes it (int seq, float64 numbers,
    valid true), checked inline: the common case without the per-field schema pass (about 5x
    cheaper). Anything else, or any check failing, returns None and takes the schema path,
    which accepts or refuses it with its own message: the fast path only ever accepts what
    the schema path accepts (tests/protocol/test_fleet_mocap.py compares them)."""
    seq, t, x, y, z, qw, qx, qy, qz, valid = f
    if valid is not True or type(seq) is not int or not 0 <= seq <= SEQ_MAX:
        return None
    if not (type(t) is float and type(x) is float and type(y) is float and type(z) is float
            and type(qw) is float and type(qx) is float and type(qy) is float and type(qz) is float):
        return None
    pm, qm = MOCAP_POS_MAX, MOCAP_Q_MAX
    if not (math.isfinite(t) and abs(x) <= pm and abs(y) <= pm and abs(z) <= pm
            and abs(qw) <= qm and abs(qx) <= qm and abs(qy) <= qm and abs(qz) <= qm):
        return None
    if not 0.81 <= qw * qw + qx * qx + qy * qy + qz * qz <= 1.21:
        return None
    return MocapFrame(seq, t, x, y, z, qw, qx, qy, qz, True)


def _with_fast_path(sch: Schema) -> Schema:
    general = sch.decode

    def decode(f: Sequence[object]) -> Message:
        m = _mocap_fast(f) if len(f) == 10 else None
        return m if m is not None else general(f)

    return dataclasses.replace(sch, decode=decode)


if _MOCAP_FAST:
    _SCHEMAS[MocapFrame] = _with_fast_path(_SCHEMAS[MocapFrame])


# --------------------------------------------------------------------------------------------
# the compact downlink (issue 14.3): DroneTelemetry sized for a 64 kbit/s link
# --------------------------------------------------------------------------------------------

COMPACT_LINK_KEYS = (
    "codec_accepted", "codec_bad_mac", "codec_malformed", "codec_replayed", "codec_fenced",
    "jb_received", "jb_applied", "jb_recovered", "jb_late", "jb_lost", "jb_held",
    "jb_duplicates", "jb_rejected", "jb_jitter", "jb_tick_error_max", "jb_delay_ms_mean",
    "jb_delay_ms_min", "jb_delay_ms_max", "rejected",
)
"""Link statistics sent by position in the compact form (no key names); any other link key
follows in a map, so the link statistics are complete."""
COMPACT_EXTRA_KEYS = (
    "failsafe", "crash_reason", "behind_ms", "catchup_max_ms", "cmd_seq", "cmd_t_send",
    "cmd_t_apply", "cmd_delay_ms", "vx_est", "vy_est", "armed", "crashed",
)
"""The ``extra`` entries the compact form keeps (what the station, its health monitor, the
attack detector and the telemetry view read); the others (estimator internals, sensor
values) stay on the drone: full detail on request (``ctl/drone`` status) or in full samples."""
_STATE = ("x", "y", "z", "phi", "theta", "psi", "z_est", "phi_est", "theta_est", "psi_est",
          "phi_r", "theta_r", "z_r")
_F32 = struct.Struct(">13f")
_COMPACT_PREFIX = bytes((0x98, VERSION, TYPE_DRONE_TELEMETRY_COMPACT))


def _int_or(v: object) -> object:
    return int(v) if type(v) is float and v.is_integer() and abs(v) < 2**53 else v


def encode_compact_telemetry(tel: DroneTelemetry) -> bytes:
    """The compact form of ``tel``: msgpack ``[1, 8, t, mode, state, link, extra, ids]`` with
    ``state`` the 13 state/estimate/reference floats as float32 (bin of 52 B), ``link`` the
    :data:`COMPACT_LINK_KEYS` values by position (nil if absent; integral counts as ints)
    then a map of the other link keys, ``extra`` only :data:`COMPACT_EXTRA_KEYS`, ``ids`` =
    [boot, epoch]; ~250 B instead of ~710 B. Checked as the full message is (ProtocolError)."""
    encode_message(tel)  # the receiver's checks
    link = dict(tel.link)
    pos = [_int_or(link.pop(k)) if k in link else None for k in COMPACT_LINK_KEYS]
    extra = {k: tel.extra[k] for k in COMPACT_EXTRA_KEYS if k in tel.extra}
    state = _F32.pack(*(getattr(tel, n) for n in _STATE))
    return cast(bytes, msgpack.packb([VERSION, TYPE_DRONE_TELEMETRY_COMPACT, tel.t, tel.mode, state,
                                      [pos, link], extra, [tel.boot, tel.epoch]], use_bin_type=True))


def _decode_compact(obj: object) -> DroneTelemetry:
    """A compact sample (already unpacked) -> the DroneTelemetry it stands for, validated by
    the DroneTelemetry schema (the values the full form would have carried, float32-rounded)."""
    if type(obj) is not list or len(obj) != 8 or obj[0] != VERSION or type(obj[0]) is not int:
        raise ProtocolError("compact telemetry: bad header")
    t, mode, state, link, extra, ids = obj[2:]
    if type(state) is not bytes or len(state) != _F32.size:
        raise ProtocolError("compact telemetry: bad state")
    if (type(link) is not list or len(link) != 2 or type(link[0]) is not list
            or len(link[0]) != len(COMPACT_LINK_KEYS) or type(link[1]) is not dict):
        raise ProtocolError("compact telemetry: bad link statistics")
    if type(ids) is not list or len(ids) != 2:
        raise ProtocolError("compact telemetry: bad ids")
    full = {k: v for k, v in zip(COMPACT_LINK_KEYS, link[0], strict=True) if v is not None}
    for k, v in link[1].items():
        full.setdefault(k, v)
    wire = [t, *_F32.unpack(state), mode, full, extra, ids[0], ids[1]]
    return cast(DroneTelemetry, _SCHEMAS[DroneTelemetry].decode(wire))


def decode_message(cls: type[_M], data: bytes) -> _M:
    """Decode bytes into a message of class ``cls``; ProtocolError on any bad input.

    Any other exception raised while parsing or validating is converted into a
    ProtocolError, so callers only ever need to catch ProtocolError."""
    try:
        sch = _SCHEMAS[cls]
    except (KeyError, TypeError):
        raise ProtocolError(f"decode_message: unsupported class {cls!r}") from None
    try:
        obj = unpack(data, MAX_MESSAGE_BYTES)
        if cls is DroneTelemetry and bytes(data[:3]) == _COMPACT_PREFIX:
            return cast(_M, _decode_compact(obj))
        return cast(_M, sch.decode(_check_header(obj, sch.type_id, len(sch.wire_names))))
    except ProtocolError:
        raise
    except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
        raise unexpected(f"decode {cls.__name__}", e) from None


@dataclass(slots=True)
class CodecStats:
    """Receive-side counters of a decoder (mutable, owned by the decoder)."""

    accepted: int = 0
    malformed: int = 0
    """ProtocolError other than auth (bad length, msgpack, fields, ranges)."""
    bad_mac: int = 0
    """MAC mismatch: forged, tampered, or addressed to another drone."""
    replayed: int = 0
    """Valid MAC but rejected by the replay window (replay or duplicate)."""
    fenced: int = 0
    """Valid MAC but from a lower station epoch than the one followed (a fenced-off, older
    station; commands only, :class:`protocol.auth.CommandCodec`)."""

    def as_dict(self) -> dict[str, int]:
        return {
            "accepted": self.accepted,
            "malformed": self.malformed,
            "bad_mac": self.bad_mac,
            "replayed": self.replayed,
            **({"fenced": self.fenced} if self.fenced else {}),  # commands only; the lab's JSON unchanged
        }


class MessageDecoder(Generic[_M]):
    """Counting receiver for one non-command message class: ``decode(data)`` returns the
    message or raises ProtocolError; every call is counted in ``stats`` (never anything else
    escapes)."""

    def __init__(self, cls: type[_M]) -> None:
        schema(cls)
        self.cls = cls
        self.stats = CodecStats()

    def decode(self, data: bytes) -> _M:
        try:
            msg = decode_message(self.cls, data)
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise unexpected(f"decode {self.cls.__name__}", e) from None
        self.stats.accepted += 1
        return msg
