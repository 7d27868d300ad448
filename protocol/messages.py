"""The messages of mambo-gs: frozen dataclasses, their units and their wire constraints.

This module holds the message *types* only. Each field states, once, its unit (in its
docstring) and its wire constraint (in its ``Annotated[...]`` annotation, see
:mod:`protocol.schema`); the envelope of :mod:`protocol.wire` derives field order, count and
validation from these declarations. Byte layouts: ``docs/protocol.md``.

* :class:`Command` (ground -> drone, every T_s^o = 30 ms) has its own compact fixed-point
  layout and MAC: :class:`protocol.auth.CommandCodec`.
* :class:`MocapFrame`, :class:`DroneTelemetry`, :class:`StationTelemetry`,
  :class:`OperatorRequest`, :class:`OperatorReply` travel as ``[VERSION, type_id, *fields]``
  (:func:`protocol.wire.encode_message` / :func:`protocol.wire.decode_message`); operator
  requests are authenticated by :class:`protocol.auth.OperatorCodec`.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, ClassVar, NoReturn, TypeVar, cast

from .schema import After, Bool, Map, MapValues, NormSquared, Real, Rule, Text, UInt
from .vocab import CommandFlags, Op

SEQ_MAX = 2**32 - 1
"""Largest sequence / frame number (uint32)."""
MOCAP_POS_MAX = 1000.0
"""Sanity range of a valid MocapFrame position: |x|, |y|, |z| <= 1000 m (any real capture
volume is far smaller; larger values are refused as malformed)."""
MOCAP_Q_MAX = 1.1
"""|qw|, |qx|, |qy|, |qz| <= 1.1 for a valid MocapFrame (implied by the norm check, tested
first so that no huge component is ever squared)."""

Scalar = None | bool | int | float | str
"""A value of a free-form mapping (``extra``)."""
ArgValue = Scalar | tuple[float, ...]
"""A value of an operator mapping (``args``, ``data``); lists are stored as tuples."""

U32 = Annotated[int, UInt(SEQ_MAX)]
"""uint32 on the wire."""
Unknowable = Annotated[float, Real(finite=False)]
"""float64 on the wire; NaN or +-inf mean "unknown" (telemetry)."""
Finite = Annotated[float, Real()]
"""float64 on the wire, finite."""
Tracked = Annotated[float, Real(when="valid")]
"""float64, finite when the frame is ``valid`` (else anything, typically NaN)."""
TrackedPos = Annotated[float, Real(abs_max=MOCAP_POS_MAX, when="valid")]
"""float64 (m), finite and within +-MOCAP_POS_MAX when the frame is ``valid``."""
TrackedQ = Annotated[float, Real(abs_max=MOCAP_Q_MAX, when="valid")]
"""float64, finite and within +-MOCAP_Q_MAX when the frame is ``valid``."""


_V = TypeVar("_V")


class FrozenDict(dict[str, _V]):
    """A read-only dict: the mapping fields of the frozen messages. It is a real ``dict``
    (JSON-serialisable, ``dataclasses.asdict``/``copy``/``pickle`` work), hashable when its
    values are, and every mutating method raises TypeError."""

    __slots__ = ()

    def _readonly(self, *args: object, **kwargs: object) -> NoReturn:
        raise TypeError("message mappings are read-only; copy with dict(...)")

    __setitem__ = __delitem__ = clear = pop = popitem = setdefault = update = _readonly
    __ior__ = _readonly

    def __hash__(self) -> int:  # type: ignore[override]  # typeshed: dict.__hash__ is None
        return hash(frozenset(self.items()))

    def __reduce__(self) -> tuple[type[FrozenDict[_V]], tuple[dict[str, _V]]]:
        return (FrozenDict, (dict(self),))

    def __copy__(self) -> FrozenDict[_V]:
        return self

    def __deepcopy__(self, memo: dict[int, object]) -> FrozenDict[_V]:
        return self  # values are immutable scalars or tuples

    def __repr__(self) -> str:
        return dict.__repr__(self)


def _ro(d: Mapping[str, _V] | None) -> FrozenDict[_V]:
    """A read-only snapshot of a mapping (list values become tuples, as after decoding)."""
    if type(d) is FrozenDict:
        return d
    return FrozenDict(
        {k: cast(_V, tuple(v)) if isinstance(v, list) else v for k, v in (d or {}).items()}
    )


# ============================================================================================
# the outer-loop command (fixed-point layout and MAC: protocol.auth.CommandCodec)
# ============================================================================================


@dataclass(frozen=True, slots=True)
class Command:
    """Outer-loop command, ground -> drone, one per outer tick (T_s^o).

    Its wire form is the compact fixed-point layout of :class:`protocol.auth.CommandCodec`
    (ranges and resolutions there, ``protocol.auth.ANGLE_MAX`` etc.), not the generic
    envelope; values outside those ranges are refused by the encoder."""

    seq: int
    """Sequence number, uint32, +1 per outer tick."""
    t_send: float
    """Ground-station clock at send (s), >= 0. Senders must use a **session-relative** clock,
    ``session_clock(now, t0)`` = ``now - t0`` with ``t0`` the monotonic time at which the
    station started: values below 429 496.7295 s (~4.97 days) cost 5 bytes on the wire at
    0.1 ms resolution. A raw ``time.monotonic()`` (seconds since boot) exceeds that on any
    host up for more than ~5 days; such values are still valid but are sent as float64
    (9 bytes, +4 per packet). The drone only uses differences of t_send and re-synchronises
    by itself when a restarted station starts again near 0."""
    phi_r: float
    """Roll reference (rad), |phi_r| <= 0.5, resolution 1e-4 rad on the wire."""
    theta_r: float
    """Pitch reference (rad), |theta_r| <= 0.5, resolution 1e-4 rad on the wire."""
    z_r: float | None = None
    """Altitude reference (m), optional, in [-5, 30], resolution 1 mm on the wire."""
    flags: CommandFlags = CommandFlags(0)
    """Mode bits (:class:`protocol.vocab.CommandFlags`; uint8 on the wire, a plain int with
    only those bits is accepted by the encoder; decoded as CommandFlags)."""
    history: tuple[tuple[float, float], ...] = ()
    """Redundancy (RFC 2198 style): (phi_r, theta_r) of seq-1, seq-2, ... (rad)."""
    epoch: int = 0
    """The sending station's epoch, the fencing token (uint32, whole seconds of its start
    Unix time, :func:`protocol.auth.station_epoch`; 0 in the lab): the drone follows the
    highest epoch it has accepted in its current boot and refuses lower ones."""


# ============================================================================================
# envelope messages: [VERSION, type_id, *fields] (protocol.wire)
# ============================================================================================


@dataclass(frozen=True, slots=True)
class MocapFrame:
    """One motion-capture sample of one rigid body (world frame, z up, quaternion w,x,y,z)."""

    seq: U32
    """Frame number (uint32)."""
    t: Tracked
    """Capture time (s), ground-station clock."""
    x: TrackedPos
    """Position x (m)."""
    y: TrackedPos
    """Position y (m)."""
    z: TrackedPos
    """Position z (m), up."""
    qw: TrackedQ
    """Attitude quaternion, scalar part (unit quaternion, Hamilton, R_WB)."""
    qx: TrackedQ
    """Attitude quaternion x."""
    qy: TrackedQ
    """Attitude quaternion y."""
    qz: TrackedQ
    """Attitude quaternion z."""
    valid: Annotated[bool, Bool()] = True
    """False when the body is not tracked (then the numbers may be NaN and are not checked)."""

    WIRE_RULES: ClassVar[tuple[Rule, ...]] = (
        NormSquared(("qw", "qx", "qy", "qz"), 0.81, 1.21, "quaternion", when="valid"),
    )
    """A tracked frame's quaternion has a norm in [0.9, 1.1]."""


@dataclass(frozen=True, slots=True)
class DroneTelemetry:
    """Drone -> ground status, once per outer tick or slower. NaN means "unknown"."""

    t: Unknowable
    """Drone clock (s)."""
    mode: Annotated[str, Text(), After("z_r")]
    """Flight mode: a :class:`protocol.vocab.DroneMode` value (idle, takeoff, flight,
    landing, landed, crashed) from the emulator; any str of <= 256 chars is accepted on the
    wire (decoded as a plain str). Sent after ``z_r``."""
    x: Unknowable
    """True x (m) when emulated, else NaN."""
    y: Unknowable
    """True y (m) when emulated, else NaN."""
    z: Unknowable
    """True/measured altitude (m)."""
    phi: Unknowable
    """Roll (rad)."""
    theta: Unknowable
    """Pitch (rad)."""
    psi: Unknowable
    """Yaw (rad)."""
    z_est: Unknowable
    """Kalman altitude estimate (m)."""
    phi_est: Unknowable
    """Kalman roll estimate (rad)."""
    theta_est: Unknowable
    """Kalman pitch estimate (rad)."""
    psi_est: Unknowable
    """Kalman yaw estimate (rad)."""
    phi_r: Unknowable
    """Roll reference in force (rad)."""
    theta_r: Unknowable
    """Pitch reference in force (rad)."""
    z_r: Unknowable
    """Altitude reference in force (m)."""
    link: Annotated[Mapping[str, float], Map(MapValues.NUMBERS)] = field(default_factory=dict)
    """Jitter-buffer / link statistics, str -> number (counts, s; read-only FrozenDict)."""
    extra: Annotated[Mapping[str, Scalar], Map(MapValues.SCALARS)] = field(default_factory=dict)
    """Free-form scalars, str -> number | str | bool | None (read-only FrozenDict)."""
    boot: U32 = 0
    """The drone's boot id (uint32, random per start of the drone; 0 in the lab): command MACs
    cover it, so the station must use the one its authenticated telemetry reports."""
    epoch: U32 = 0
    """The station epoch the drone follows (uint32; 0: none accepted yet in this boot)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "link", _ro(self.link))
        object.__setattr__(self, "extra", _ro(self.extra))


@dataclass(frozen=True, slots=True)
class StationTelemetry:
    """Ground-station status, once per outer tick. NaN means "unknown"."""

    t: Unknowable
    """Ground clock (s)."""
    x: Unknowable
    """Measured x (m, mocap)."""
    y: Unknowable
    """Measured y (m)."""
    z: Unknowable
    """Measured z (m)."""
    x_ref: Unknowable
    """Reference x (m)."""
    y_ref: Unknowable
    """Reference y (m)."""
    z_ref: Unknowable
    """Reference z (m)."""
    x_pred: Unknowable
    """Smith-predictor (undelayed) x prediction (m)."""
    y_pred: Unknowable
    """Smith-predictor y prediction (m)."""
    phi_r: Unknowable
    """Roll reference sent (rad)."""
    theta_r: Unknowable
    """Pitch reference sent (rad)."""
    seq: U32
    """Sequence number of the last command sent (uint32)."""
    late_ms: Unknowable
    """Lateness of the outer tick w.r.t. its schedule (ms)."""
    mode: Annotated[str, Text()]
    """Station mode: a :class:`protocol.vocab.StationMode` value (idle, takeoff, flight,
    landing, estop); any str of <= 256 chars is accepted on the wire (decoded as a str)."""
    extra: Annotated[Mapping[str, Scalar], Map(MapValues.SCALARS)] = field(default_factory=dict)
    """Free-form scalars, str -> number | str | bool | None (read-only FrozenDict)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "extra", _ro(self.extra))


@dataclass(frozen=True, slots=True)
class OperatorRequest:
    """Operator -> station/drone request (over the ``ctl`` queryable)."""

    seq: U32
    """Request number (uint32), strictly increasing per operator (replay window)."""
    t: Finite
    """Operator clock at send (s)."""
    op: Annotated[str, Text(choices=Op)]
    """The operation (:class:`protocol.vocab.Op`: arm, takeoff, land, goto, scenario, estop,
    status, reset); decoded as an ``Op`` member."""
    args: Annotated[Mapping[str, ArgValue], Map(MapValues.SCALARS_OR_LISTS)] = field(
        default_factory=dict
    )
    """Arguments, str -> finite number | str | bool | None | list of finite numbers.
    E.g. goto: {"x": m, "y": m, "z": m}; takeoff: {"z": m}; scenario: {"name": str}."""
    bind: U32 = 0
    """The instance the request is for (uint32): the station's epoch (``ctl``) or the drone's
    boot id (``ctl/drone``), as the target's ``status`` reply reports it (``epoch`` /
    ``boot``); 0 = unbound, served for ``status`` only."""
    expires: Unknowable = math.inf
    """Expiry (s) on the target's clock (the ``now`` its ``status`` reply reports): refused
    after it, or if more than ``protocol.auth.REQUEST_TTL_MAX`` ahead (NaN/inf: unbound)."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "args", _ro(self.args))


@dataclass(frozen=True, slots=True)
class OperatorReply:
    """Reply to an OperatorRequest."""

    ok: Annotated[bool, Bool()]
    """True when the request was accepted."""
    message: Annotated[str, Text()]
    """Human-readable result or reason of refusal (<= 256 chars)."""
    data: Annotated[Mapping[str, ArgValue], Map(MapValues.SCALARS_OR_LISTS)] = field(
        default_factory=dict
    )
    """Result values, same value types as OperatorRequest.args."""

    def __post_init__(self) -> None:
        object.__setattr__(self, "data", _ro(self.data))


Message = MocapFrame | DroneTelemetry | StationTelemetry | OperatorRequest | OperatorReply
"""Every message of the generic envelope (everything but :class:`Command`)."""

