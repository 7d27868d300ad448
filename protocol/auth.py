"""Authentication and the authenticated codecs: MAC, replay window, the command's compact
fixed-point layout (:class:`CommandCodec`) and operator requests (:class:`OperatorCodec`).

Pure: no clock, no I/O, no global mutable state. Decoding raises only
:class:`mambo.errors.ProtocolError` or its subclass :class:`mambo.errors.AuthError` (MAC or
replay), counts every rejection, and never logs or shows a key.

Command wire form (``docs/protocol.md`` section 2): ``body || tag`` with ``body`` the msgpack
array ``[VERSION, seq, t, phi, theta, z_or_nil, flags, epoch?, h1_phi, h1_theta, h2_phi, ...]``
(``epoch`` present, >= 1, exactly when the array length is even; absent = 0, the lab's) and ``tag`` = BLAKE2b-64 keyed with the drone key, personalisation ``mambo-cmd-v2``, over
``len(id) || id || boot (4 B, big-endian) || body``: ``epoch`` is the station's fencing token
(uint32 on the wire), ``boot`` the drone's boot id (never on the wire: a command made for
another boot of the drone fails the MAC). Fixed point:

======== ================================================ =================================
field    wire                                             range
======== ================================================ =================================
seq      uint                                             0 .. SEQ_MAX
t_send   uint in TIME_LSB (0.1 ms), or float64 (s)        >= 0, finite; int while
                                                          round(t / TIME_LSB) <= TIME_INT_MAX
phi_r    int in ANGLE_LSB (1e-4 rad)                      abs <= ANGLE_MAX (0.5 rad)
theta_r  int in ANGLE_LSB                                 abs <= ANGLE_MAX
z_r      nil, or int in ALT_LSB (1 mm)                    Z_MIN .. Z_MAX (-5 .. 30 m)
flags    uint (CommandFlags bits)                         0 .. FLAGS_ALL
epoch    uint (station epoch, fencing token)              0 .. EPOCH_MAX
history  pairs of int in ANGLE_LSB (phi, theta)           at most MAX_HISTORY pairs
======== ================================================ =================================
"""

from __future__ import annotations

import hashlib
import hmac
import math
import secrets
import struct
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Generic, Literal, TypeVar, cast

import msgpack

from mambo import paper
from mambo.errors import AuthError, ConfigError, ProtocolError

from .ids import check_drone_id
from .messages import (
    MOCAP_POS_MAX,
    MOCAP_Q_MAX,
    SEQ_MAX,
    Command,
    DroneTelemetry,
    Message,
    MocapFrame,
    OperatorRequest,
)
from .vocab import FLAGS_ALL, CommandFlags
from .wire import (
    MAX_MESSAGE_BYTES,
    TYPE_FLEET_COMMANDS,
    TYPE_FLEET_MOCAP,
    VERSION,
    CodecStats,
    decode_message,
    encode_compact_telemetry,
    encode_message,
    unexpected,
    unpack,
)

MAC_LEN = 8
"""Bytes of the truncated keyed BLAKE2b tag appended to commands and operator requests."""

MAX_COMMAND_BYTES = 256
"""Commands longer than this are rejected before any parsing."""
MAX_HISTORY = 8
"""Maximum number of redundant past commands carried in one command packet."""

# --- command fixed-point layout (docs/protocol.md) ------------------------------------------
ANGLE_LSB = 1e-4
"""Resolution of phi_r, theta_r on the wire (rad per count); int16 range."""
ALT_LSB = 1e-3
"""Resolution of z_r on the wire (m per count)."""
TIME_LSB = 1e-4
"""Resolution of t_send on the wire when sent as an integer (s per count)."""
TIME_INT_MAX = 2**32 - 1
"""t_send values with round(t_send / TIME_LSB) > this (t_send > 429 496.7295 s) are sent as
float64 instead (+4 bytes): use a session-relative clock, see :func:`session_clock`."""
ANGLE_MAX = 0.5
"""|phi_r|, |theta_r| limit (rad)."""
Z_MIN, Z_MAX = -5.0, 30.0
"""Accepted altitude reference range (m)."""

_ANGLE_Q = round(ANGLE_MAX / ANGLE_LSB)
_Z_Q_MIN, _Z_Q_MAX = round(Z_MIN / ALT_LSB), round(Z_MAX / ALT_LSB)
_FLAGS_MAX = FLAGS_ALL.value
_FLAGS = tuple(CommandFlags(v) for v in range(_FLAGS_MAX + 1))
"""CommandFlags of every valid wire value (decoding indexes this instead of calling the
enum, which is ~20 times slower)."""


# ============================================================================================
# keys, MAC, clocks
# ============================================================================================


def _check_key(key: bytes) -> bytes:
    if not isinstance(key, bytes | bytearray) or not 16 <= len(key) <= 64:
        raise ConfigError("key", "must be 16..64 bytes (BLAKE2b key)")
    return bytes(key)


def _drone_id_bytes(drone_id: str) -> bytes:
    """The drone id as authenticated in every MAC (ASCII, 1..32 bytes): the one drone-id
    rule, :func:`protocol.ids.check_drone_id`."""
    return check_drone_id(drone_id).encode()


def mac(key: bytes, domain: bytes, drone_id: bytes, body: bytes) -> bytes:
    """The MAC_LEN-byte keyed BLAKE2b tag (personalisation ``domain``) over
    ``len(drone_id) || drone_id || body`` (:class:`MacOf`, the one construction)."""
    return MacOf(key, domain, drone_id)(body)


class MacOf:
    """:func:`mac` for one (key, domain, drone id): the keyed state after the drone id made
    once and copied per tag (the same tag at about half the cost: one per sample received)."""

    __slots__ = ("_h0",)

    def __init__(self, key: bytes, domain: bytes, drone_id: bytes) -> None:
        h = hashlib.blake2b(key=key, digest_size=MAC_LEN, person=domain)
        h.update(len(drone_id).to_bytes(1, "big"))
        h.update(drone_id)
        self._h0 = h

    def __call__(self, body: bytes) -> bytes:
        h = self._h0.copy()
        h.update(body)
        return h.digest()

    def parts(self, a: bytes, b: bytes) -> bytes:
        """The tag of ``a + b`` (without joining them)."""
        h = self._h0.copy()
        h.update(a)
        h.update(b)
        return h.digest()

    def __repr__(self) -> str:
        return "MacOf(...)"  # never the key


EPOCH_MAX = 2**32 - 1
"""Largest station epoch (uint32)."""
BOOT_MAX = 2**32 - 1
"""Largest drone boot id (uint32)."""


def station_epoch(wall_time: float, active: int | None = None) -> int:
    """The epoch (fencing token) of a ground station started at Unix time ``wall_time`` (s):
    its whole seconds, or, for a standby taking over from a station of epoch ``active``,
    ``max(active + 1, whole seconds)``, so the new epoch is above every epoch the drone has
    followed (as long as the wall clock does not go back by more than the gap between two
    takeovers)."""
    e = int(wall_time)
    if active is not None:
        e = max(int(active) + 1, e)
    if not 0 <= e <= EPOCH_MAX:
        raise ConfigError("epoch", f"{e} out of range 0 .. {EPOCH_MAX}")
    return e


def _boot_bytes(boot: int) -> bytes:
    if type(boot) is not int or not 0 <= boot <= BOOT_MAX:
        raise ConfigError("boot", f"must be an int in 0 .. {BOOT_MAX}")
    return boot.to_bytes(4, "big")


def session_clock(t: float, t0: float) -> float:
    """The ``Command.t_send`` to use for a command sent at local clock ``t`` (s) by a sender
    whose session started at ``t0`` (same clock, e.g. both ``time.monotonic()``):
    ``max(0, t - t0)``. Keeps t_send in the compact integer wire form (< 429 496.7295 s)
    for ~4.97 days of session, however long the host has been up."""
    return max(0.0, t - t0)


def initial_seq(wall_time: float, period: float = paper.T_s_o) -> int:
    """First command seq for a ground station started at Unix time ``wall_time`` (s):
    ``floor(wall_time / period) mod 2^32``. A restarted station then continues above every
    seq it used before (as long as the wall clock does not go back), so the drone's replay
    window never has to be reset (wraps after ~4 years at 30 ms)."""
    return int(wall_time // period) & SEQ_MAX


def generate_key() -> bytes:
    """A fresh random 32-byte per-drone key (for tests and demos; never commit keys)."""
    return secrets.token_bytes(32)


class ReplayWindow:
    """RFC 4303 (IPsec ESP) style anti-replay sliding window over uint32 sequence numbers.

    ``accept(seq)`` returns True exactly once per sequence number that is newer than
    ``highest - size``; it updates the window only on acceptance, so call it only after the
    MAC has been verified. Pure state, no clock.
    """

    __slots__ = ("size", "highest", "_mask")

    def __init__(self, size: int = 64) -> None:
        if size < 1:
            raise ConfigError("size", "replay window size must be >= 1")
        self.size = size
        self.highest: int | None = None
        self._mask = 0  # bit i set <=> seq (highest - i) already seen

    def check(self, seq: int) -> bool:
        """Would ``seq`` be accepted? (does not update)"""
        if self.highest is None or seq > self.highest:
            return True
        diff = self.highest - seq
        return diff < self.size and not (self._mask >> diff) & 1

    def accept(self, seq: int) -> bool:
        """Accept ``seq`` (True) or reject it as a replay/too old (False)."""
        if self.highest is None:
            self.highest, self._mask = seq, 1
            return True
        if seq > self.highest:
            shift = seq - self.highest
            self._mask = (
                ((self._mask << shift) | 1) & ((1 << self.size) - 1) if shift < self.size else 1
            )
            self.highest = seq
            return True
        diff = self.highest - seq
        if diff >= self.size or (self._mask >> diff) & 1:
            return False
        self._mask |= 1 << diff
        return True

    def reset(self) -> None:
        """Forget everything (e.g. when the peer's liveliness token reappears)."""
        self.highest, self._mask = None, 0


# ============================================================================================
# command fixed point
# ============================================================================================


def _int(v: object, name: str, lo: int, hi: int) -> int:
    if type(v) is not int:
        raise ProtocolError(f"{name}: expected int, got {type(v).__name__}")
    if not lo <= v <= hi:
        raise ProtocolError(f"{name}: {v} out of range [{lo}, {hi}]")
    return v


def _float(v: object, name: str) -> float:
    """A finite float (an int is accepted)."""
    if type(v) is int:
        x = float(v)
    elif type(v) is float:
        x = v
    else:
        raise ProtocolError(f"{name}: expected float, got {type(v).__name__}")
    if not math.isfinite(x):
        raise ProtocolError(f"{name}: not finite")
    return x


def _q_angle(v: object, name: str) -> int:
    x = _float(v, name)
    if abs(x) > ANGLE_MAX:
        raise ProtocolError(f"{name}: |{x}| > {ANGLE_MAX} rad")
    return round(x / ANGLE_LSB)


def _dq_angle(v: object, name: str) -> float:
    if type(v) is not int:
        raise ProtocolError(f"{name}: expected int, got {type(v).__name__}")
    if not -_ANGLE_Q <= v <= _ANGLE_Q:
        raise ProtocolError(f"{name}: {v} out of range [{-_ANGLE_Q}, {_ANGLE_Q}]")
    return v * ANGLE_LSB


def _q_history(arr: list[Any], hist: Sequence[object]) -> None:
    """Append a command's past (phi_r, theta_r) pairs to its wire array, quantized."""
    if len(hist) > MAX_HISTORY:
        raise ProtocolError(f"history: more than {MAX_HISTORY} entries")
    for i, h in enumerate(hist):
        if not isinstance(h, tuple | list) or len(h) != 2:
            raise ProtocolError(f"history[{i}]: expected (phi_r, theta_r)")
        arr.append(_q_angle(h[0], f"history[{i}].phi_r"))
        arr.append(_q_angle(h[1], f"history[{i}].theta_r"))


def _q_flags(v: object) -> int:
    """CommandFlags or a plain int (not a bool) with only defined bits -> the wire int."""
    if type(v) is int:
        x = v
    elif type(v) is CommandFlags:
        x = int(v)  # its value (``v.value`` is an enum property: ~0.5 us, int(v) ~0.1)
    else:
        raise ProtocolError(f"flags: expected int, got {type(v).__name__}")
    if not 0 <= x <= _FLAGS_MAX:
        raise ProtocolError(f"flags: {x} out of range [0, {_FLAGS_MAX}]")
    return x


def quantize(cmd: Command) -> Command:
    """The command as the receiver will see it (fixed-point rounding applied)."""
    tq = round(cmd.t_send / TIME_LSB)
    return Command(
        cmd.seq,
        tq * TIME_LSB if tq <= TIME_INT_MAX else cmd.t_send,
        round(cmd.phi_r / ANGLE_LSB) * ANGLE_LSB,
        round(cmd.theta_r / ANGLE_LSB) * ANGLE_LSB,
        None if cmd.z_r is None else round(cmd.z_r / ALT_LSB) * ALT_LSB,
        CommandFlags(cmd.flags),
        tuple(
            (round(p / ANGLE_LSB) * ANGLE_LSB, round(t / ANGLE_LSB) * ANGLE_LSB)
            for p, t in cmd.history
        ),
        cmd.epoch,
    )


class CommandCodec:
    """Encoder/decoder of authenticated commands for one drone (layout: module docstring),
    MAC personalisation ``b"mambo-cmd-v2"``.

    ``boot``: the drone's boot id covered by the MAC (the drone's own; the station's copy is
    what the drone's authenticated telemetry last reported; 0 = none, the lab's default).
    ``epoch`` (decoder side): the highest station epoch accepted since this codec was made
    (one boot of the drone). ``decode`` refuses a command of a lower epoch (``fenced``,
    counted in ``stats.fenced``); a higher one switches over (and starts a fresh replay
    window: the new station numbers its own seqs).

    ``history`` is the number of past (phi_r, theta_r) pairs the encoder appends (kept from
    previous ``encode`` calls of consecutive seqs unless ``cmd.history`` is given).
    ``decode`` verifies the MAC, parses, validates and (``check_replay=True``) passes the seq
    through a :class:`ReplayWindow`; it raises only ProtocolError / AuthError and counts every
    rejection in ``stats``. The key is never logged or included in any repr or error.
    """

    DOMAIN = b"mambo-cmd-v2"

    def __init__(
        self, drone_id: str, key: bytes, history: int = 0, replay_window: int = 64, *, boot: int = 0
    ) -> None:
        self.drone_id = drone_id
        self._boot = _boot_bytes(boot)
        self.epoch = 0
        """Decoder: the highest station epoch accepted (commands of a lower one are fenced)."""
        self._id = _drone_id_bytes(drone_id)
        self._key = _check_key(key)
        if not 0 <= history <= MAX_HISTORY:
            raise ConfigError("history", f"must be in 0..{MAX_HISTORY}")
        self.history = history
        self._past: list[tuple[int, int, int]] = []  # (seq, phi, theta) of recent encodes, quantized
        self.replay = ReplayWindow(replay_window)
        self.stats = CodecStats()
        self._mac0 = self._mac_state()
        self._pack = msgpack.Packer(use_bin_type=True).pack
        """``msgpack.packb(o, use_bin_type=True)`` is ``Packer(use_bin_type=True).pack(o)``:
        the encoder's own packer, kept (a third of packb's time; one codec per drone, its
        encodes never concurrent: the history they keep is not either)."""

    def __repr__(self) -> str:
        return f"CommandCodec(drone_id={self.drone_id!r}, history={self.history})"

    @property
    def boot(self) -> int:
        """The drone boot id covered by the MAC (uint32)."""
        return int.from_bytes(self._boot, "big")

    @boot.setter
    def boot(self, value: int) -> None:
        self._boot = _boot_bytes(value)
        self._mac0 = self._mac_state()

    def _mac_state(self) -> Any:
        """The keyed BLAKE2b state after ``len(id) || id || boot``: every tag continues a copy
        of it (a copy costs a fraction of a keyed initialisation; the same tag as
        :func:`mac`)."""
        h = hashlib.blake2b(key=self._key, digest_size=MAC_LEN, person=self.DOMAIN)
        h.update(len(self._id).to_bytes(1, "big"))
        h.update(self._id)
        h.update(self._boot)
        return h

    def _tag(self, body: bytes) -> bytes:
        h = self._mac0.copy()
        h.update(body)
        tag: bytes = h.digest()
        return tag

    # -- encode ------------------------------------------------------------------------------
    def body(self, cmd: Command) -> bytes:
        """The msgpack body (without MAC) of ``cmd``; raises ProtocolError if invalid."""
        seq = _int(cmd.seq, "seq", 0, SEQ_MAX)
        t = _float(cmd.t_send, "t_send")
        if t < 0:
            raise ProtocolError("t_send: negative")
        tq = round(t / TIME_LSB)
        t_wire: int | float = tq if tq <= TIME_INT_MAX else t
        arr: list[int | float | None] = [
            VERSION,
            seq,
            t_wire,
            _q_angle(cmd.phi_r, "phi_r"),
            _q_angle(cmd.theta_r, "theta_r"),
        ]
        if cmd.z_r is None:
            arr.append(None)
        else:
            z = _float(cmd.z_r, "z_r")
            if not Z_MIN <= z <= Z_MAX:
                raise ProtocolError(f"z_r: {z} out of [{Z_MIN}, {Z_MAX}]")
            arr.append(round(z / ALT_LSB))
        arr.append(_q_flags(cmd.flags))
        epoch = _int(cmd.epoch, "epoch", 0, EPOCH_MAX)
        if epoch:  # epoch 0 (the lab) is sent as nothing: an odd array length
            arr.append(epoch)
        _q_history(arr, cmd.history)
        packed: bytes = msgpack.packb(arr, use_bin_type=True)
        return packed

    def encode(self, cmd: Command) -> bytes:
        """Authenticated bytes of ``cmd``. If ``cmd.history`` is empty and ``history > 0``,
        the codec fills it from the previously encoded consecutive commands. The same bytes
        as ``body(cmd with that history) + tag`` (tests/protocol/test_command_fast.py), built
        without a second Command, from the quantized past, the MAC state kept (~3x faster:
        one encode per drone per tick)."""
        return self.encode_fields(cmd.seq, cmd.t_send, cmd.phi_r, cmd.theta_r, cmd.z_r, cmd.flags,
                                  cmd.epoch, cmd.history)

    def encode_fields(self, seq: int, t: float, phi: float, theta: float, z: float | None,
                      flags: int, epoch: int = 0, hist: tuple[object, ...] = ()) -> bytes:
        """:meth:`encode` of ``Command(seq, t, phi, theta, z, flags, hist, epoch)`` without
        making the Command (a frozen dataclass costs ~1.5 us to build): the same bytes, the
        same errors, the same history kept (the station's tick encodes one per drone)."""
        if type(seq) is not int or not 0 <= seq <= SEQ_MAX:
            _int(seq, "seq", 0, SEQ_MAX)
        if type(t) is not float or not 0.0 <= t < math.inf:
            t = _float(t, "t_send")
            if t < 0:
                raise ProtocolError("t_send: negative")
        tq = round(t / TIME_LSB)
        if type(phi) is float and type(theta) is float and -ANGLE_MAX <= phi <= ANGLE_MAX \
                and -ANGLE_MAX <= theta <= ANGLE_MAX:
            qphi, qtheta = round(phi / ANGLE_LSB), round(theta / ANGLE_LSB)
        else:
            qphi, qtheta = _q_angle(phi, "phi_r"), _q_angle(theta, "theta_r")
        qz: int | None = None
        if z is not None:
            if type(z) is not float or not Z_MIN <= z <= Z_MAX:
                z = _float(z, "z_r")
                if not Z_MIN <= z <= Z_MAX:
                    raise ProtocolError(f"z_r: {z} out of [{Z_MIN}, {Z_MAX}]")
            qz = round(z / ALT_LSB)
        arr: list[int | float | None] = [VERSION, seq, tq if tq <= TIME_INT_MAX else t, qphi, qtheta, qz,
                                         _q_flags(flags)]
        if type(epoch) is not int or not 0 <= epoch <= EPOCH_MAX:
            _int(epoch, "epoch", 0, EPOCH_MAX)
        if epoch:  # epoch 0 (the lab) is sent as nothing: an odd array length
            arr.append(epoch)
        if hist:
            _q_history(arr, hist)
        elif self.history:
            past = {ps: (pp, pt) for ps, pp, pt in self._past}
            for i in range(1, self.history + 1):
                q = past.get(seq - i)
                if q is None:
                    break
                arr.append(q[0])
                arr.append(q[1])
        body: bytes = self._pack(arr)  # msgpack.packb(arr, use_bin_type=True)
        if self.history:
            self._past.append((seq, qphi, qtheta))
            del self._past[: -self.history]
        h = self._mac0.copy()
        h.update(body)
        tag: bytes = h.digest()
        return body + tag

    # -- decode ------------------------------------------------------------------------------
    def decode(self, data: bytes, *, check_replay: bool = True) -> Command:
        """Verify, parse and validate; raises ProtocolError/AuthError, counted in stats."""
        try:
            cmd = self._decode(data)
        except AuthError:
            self.stats.bad_mac += 1
            raise
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise unexpected("decode Command", e) from None
        if check_replay:
            if cmd.epoch < self.epoch:
                self.stats.fenced += 1
                raise AuthError(f"fenced: station epoch {cmd.epoch} below the followed {self.epoch}")
            if cmd.epoch > self.epoch:  # a newer station takes over: its own seqs from now on
                self.epoch = cmd.epoch
                self.replay.reset()
            if not self.replay.accept(cmd.seq):
                self.stats.replayed += 1
                raise AuthError(f"replayed or too old seq {cmd.seq}")
        self.stats.accepted += 1
        return cmd

    def _decode(self, data: bytes) -> Command:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ProtocolError(f"expected bytes, got {type(data).__name__}")
        data = bytes(data)
        if len(data) > MAX_COMMAND_BYTES:
            raise ProtocolError(f"command of {len(data)} bytes exceeds {MAX_COMMAND_BYTES}")
        if len(data) <= MAC_LEN:
            raise ProtocolError(f"command of {len(data)} bytes is too short")
        body, tag = data[:-MAC_LEN], data[-MAC_LEN:]
        if not hmac.compare_digest(tag, self._tag(body)):
            raise AuthError("bad MAC (forged, tampered, for another drone or another boot of it)")
        obj = unpack(body, MAX_COMMAND_BYTES)
        if type(obj) is not list or not 7 <= len(obj) <= 8 + 2 * MAX_HISTORY:
            raise ProtocolError("command: bad array length")
        if obj[0] != VERSION or type(obj[0]) is not int:
            raise ProtocolError(f"command: unsupported version {obj[0]!r}")
        seq = _int(obj[1], "seq", 0, SEQ_MAX)
        tw = obj[2]
        if type(tw) is int:
            t = _int(tw, "t_send", 0, TIME_INT_MAX) * TIME_LSB
        else:
            t = _float(tw, "t_send")
            if t < 0:
                raise ProtocolError("t_send: negative")
        phi = _dq_angle(obj[3], "phi_r")
        theta = _dq_angle(obj[4], "theta_r")
        zw = obj[5]
        z = None if zw is None else _int(zw, "z_r", _Z_Q_MIN, _Z_Q_MAX) * ALT_LSB
        flags = _FLAGS[_int(obj[6], "flags", 0, _FLAGS_MAX)]
        h0 = 7 + (len(obj) % 2 == 0)  # an even length carries the epoch at [7]
        epoch = _int(obj[7], "epoch", 1, EPOCH_MAX) if h0 == 8 else 0
        hist = tuple(
            (_dq_angle(obj[i], "history.phi_r"), _dq_angle(obj[i + 1], "history.theta_r"))
            for i in range(h0, len(obj), 2)
        )
        return Command(seq, t, phi, theta, z, flags, hist, epoch)


# ============================================================================================
# operator requests
# ============================================================================================


class OperatorCodec:
    """Authenticated operator requests for one drone: ``encode_message(req) || tag`` with
    personalisation ``b"mambo-op-v1"`` and a replay window on ``req.seq``. Replies are not
    authenticated (they move nothing) and use plain :func:`protocol.wire.encode_message`."""

    DOMAIN = b"mambo-op-v1"

    DOMAIN_DRONE = b"mambo-opdrone-v1"
    """Requests to the drone's own queryable ``<prefix>/<id>/ctl/drone``: another MAC
    domain, so a request made for the station is worthless at the drone and vice versa."""

    def __init__(self, drone_id: str, key: bytes, replay_window: int = 64, *,
                 target: Literal["station", "drone"] = "station") -> None:
        if target not in ("station", "drone"):
            raise ConfigError("target", f"must be 'station' or 'drone', got {target!r}")
        self.drone_id = drone_id
        self.target = target
        self._id = _drone_id_bytes(drone_id)
        self._key = _check_key(key)
        self._domain = self.DOMAIN if target == "station" else self.DOMAIN_DRONE
        self.replay = ReplayWindow(replay_window)
        self.stats = CodecStats()

    def __repr__(self) -> str:
        return f"OperatorCodec(drone_id={self.drone_id!r}, target={self.target!r})"

    def encode(self, req: OperatorRequest) -> bytes:
        body = encode_message(req)
        return body + mac(self._key, self._domain, self._id, body)

    def decode(self, data: bytes, *, check_replay: bool = True) -> OperatorRequest:
        try:
            if not isinstance(data, bytes | bytearray | memoryview):
                raise ProtocolError(f"expected bytes, got {type(data).__name__}")
            data = bytes(data)
            if len(data) <= MAC_LEN or len(data) > MAX_MESSAGE_BYTES:
                raise ProtocolError(f"request of {len(data)} bytes has a bad length")
            body, tag = data[:-MAC_LEN], data[-MAC_LEN:]
            if not hmac.compare_digest(tag, mac(self._key, self._domain, self._id, body)):
                raise AuthError("bad MAC on operator request")
            req = decode_message(OperatorRequest, body)
        except AuthError:
            self.stats.bad_mac += 1
            raise
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise unexpected("decode OperatorRequest", e) from None
        if check_replay and not self.replay.accept(req.seq):
            self.stats.replayed += 1
            raise AuthError(f"replayed or too old operator request seq {req.seq}")
        self.stats.accepted += 1
        return req


REQUEST_TTL = 10.0
"""Lifetime (s) an operator gives a request: ``expires = <target's now> + REQUEST_TTL``."""
REQUEST_TTL_MAX = 60.0
"""A request whose expiry is further ahead than this on the target's clock is refused."""


def request_refusal(req: OperatorRequest, bind: int, now: float) -> tuple[str, str] | None:
    """Why an authenticated request must be refused by the target instance ``bind`` (a
    station's epoch, a drone's boot id) at ``now`` on its clock: ``(code, message)`` with a
    fixed code, or None to serve it. ``status`` (read-only, how an operator learns ``bind``
    and ``now``) is served unbound; everything else must name this instance and not be
    expired (``now <= expires <= now + REQUEST_TTL_MAX``), so a request recorded before a
    restart of the target, or made for another station, or replayed late, moves nothing."""
    if req.op == "status":
        return None
    if req.bind != bind:
        return ("other_instance", "refused: request bound to another instance (restarted "
                "station/drone?): ask status again")
    e = req.expires
    if not (math.isfinite(e) and now <= e <= now + REQUEST_TTL_MAX):
        return ("expired", "refused: request expired (or expiry too far ahead): ask status again")
    return None


# ============================================================================================
# sealed messages: mocap frames and drone telemetry (docs/protocol.md section 3a)
# ============================================================================================

_S = TypeVar("_S", bound=Message)

COUNTER_LEN = 8
"""Bytes of the sealed envelope's counter (uint64, big-endian)."""
SEAL_LEN = COUNTER_LEN + MAC_LEN
"""Bytes a seal adds to the plain message: counter + tag."""
COUNTER_MAX = 2**64 - 1

SEAL_DOMAINS: dict[type[object], bytes] = {
    MocapFrame: b"mambo-mocap-v1",
    DroneTelemetry: b"mambo-dtel-v1",
}
"""MAC personalisation of each sealed message type (one key domain per direction)."""

SEAL_MAX_BYTES: dict[type[object], int] = {
    MocapFrame: 512,
    DroneTelemetry: 16384,
}
"""Largest sealed sample accepted per type (a mocap frame is ~116 B, drone telemetry ~1.5 kB);
longer ones are refused before the MAC is computed."""


def seal_counter0(wall_time: float) -> int:
    """First counter of a sender started at Unix time ``wall_time`` (s): microseconds since
    the epoch. +1 per message, so a restarted sender (at < 10^6 messages/s) continues above
    every counter it used before, as long as its wall clock does not go back. A sender that
    passes ``floor=seal_counter0(time.time())`` to every :meth:`SealCodec.encode` makes its
    counter a send timestamp (µs), which a receiver can check for freshness
    (:func:`seal_floor`)."""
    return int(wall_time * 1e6) & COUNTER_MAX


SEAL_FRESHNESS = 2.0
"""Bound (s) on how much older than the receiver's start a sealed sample may be: a station
started at Unix time T refuses counters below ``seal_counter0(T - SEAL_FRESHNESS)``
(:func:`seal_floor`). Assumes the senders' wall clocks are within this bound of the
station's (NTP on a LAN: ms); a sender whose clock lags by more is refused until its clock
passes the floor."""


def seal_floor(start_wall_time: float, bound: float = SEAL_FRESHNESS) -> int:
    """The lowest counter a receiver started at Unix time ``start_wall_time`` accepts: a
    sample sealed (with timestamp counters) more than ``bound`` s before the receiver
    started, i.e. recorded before a restart of the station, is refused."""
    return seal_counter0(max(0.0, start_wall_time - bound))


class SealCodec(Generic[_S]):
    """Authenticated envelope of one message type from one drone's side (mocap emulator or
    drone -> station): ``encode_message(msg) || counter (8 B, big-endian) || tag (8 B)``,
    tag = BLAKE2b-64 keyed with the drone key, personalisation :data:`SEAL_DOMAINS` of the
    type, over ``len(id) || id || body || counter``.

    The encoder numbers its messages from ``counter0`` (use :func:`seal_counter0` of the
    wall clock); the decoder checks, in this order: length (``max_bytes``), the counter
    against the high-water mark (cheap, before any MAC), the MAC, then the message itself,
    and only then moves the mark. ``replay_window=1`` (default): a strict high-water mark,
    every counter must exceed the last accepted one (an older sample, reordered or held
    back and replayed, is worthless for control anyway); a larger window
    (:class:`ReplayWindow`) tolerates that much reordering. It raises only ProtocolError / AuthError and counts every rejection in
    ``stats``. The key never appears in a repr or an error."""

    def __init__(self, cls: type[_S], drone_id: str, key: bytes, *, counter0: int = 0,
                 replay_window: int = 1, max_bytes: int | None = None) -> None:
        if cls not in SEAL_DOMAINS:
            raise ConfigError("cls", f"no sealed form for {getattr(cls, '__name__', cls)!r}")
        self.cls = cls
        self.drone_id = drone_id
        self._id = _drone_id_bytes(drone_id)
        self._key = _check_key(key)
        self._domain = SEAL_DOMAINS[cls]
        self._fleet = cls is MocapFrame
        """A mocap codec also opens the bodies of fleet mocap frames (section 3b)."""
        self._mac = MacOf(self._key, self._domain, self._id)
        self._fleet_mac = MacOf(self._key, FLEET_MOCAP_DOMAIN, self._id)
        """The tags of a fleet mocap body (a mocap codec's; unused by the others)."""
        self.max_bytes = SEAL_MAX_BYTES[cls] if max_bytes is None else max_bytes
        if type(counter0) is not int or not 0 <= counter0 <= COUNTER_MAX:
            raise ConfigError("counter0", "must be an int in 0 .. 2^64-1")
        self.counter = counter0
        """Counter of the next encoded message."""
        self.min_counter = 0
        """Decoder: counters below this are refused as stale (:func:`seal_floor` of the
        receiver's start; 0 = no floor), counted in ``stats.replayed``."""
        self.replay = ReplayWindow(replay_window)
        self.stats = CodecStats()

    def __repr__(self) -> str:
        return f"SealCodec({self.cls.__name__}, drone_id={self.drone_id!r})"

    def encode(self, msg: _S, *, floor: int = 0) -> bytes:
        """Seal ``msg``; its counter is ``max(next counter, floor)`` (``floor``: the send time
        in µs, ``seal_counter0(time.time())``, makes the counter a freshness timestamp)."""
        if type(msg) is not self.cls:
            raise ProtocolError(f"expected {self.cls.__name__}, got {type(msg).__name__}")
        return self.seal_body(encode_message(msg), floor=floor)

    def encode_compact(self, msg: DroneTelemetry, *, floor: int = 0) -> bytes:
        """Seal the compact form of a drone telemetry sample
        (:func:`protocol.wire.encode_compact_telemetry`, the link-sized downlink); the
        receiver's :meth:`decode` returns the ``DroneTelemetry`` it stands for."""
        if self.cls is not DroneTelemetry:
            raise ProtocolError("only drone telemetry has a compact form")
        return self.seal_body(encode_compact_telemetry(msg), floor=floor)

    def seal_body(self, body: bytes, *, floor: int = 0) -> bytes:
        """Seal ``body``, the ``encode_message`` bytes of a ``cls`` message already encoded
        (a sender's fast path that builds no message object, e.g. the emulator fleet's
        mocap); the counter as in :meth:`encode`. The body is not checked."""
        if floor > self.counter:
            self.counter = floor & COUNTER_MAX
        ctr = self.counter.to_bytes(COUNTER_LEN, "big")
        self.counter = (self.counter + 1) & COUNTER_MAX
        signed = body + ctr
        return signed + self._mac(signed)

    def verify(self, data: bytes) -> bool:
        """True when the length and the MAC are right (pure, no state: usable from another
        thread to drop forgeries before they are queued). A mocap codec also verifies a fleet
        body (:func:`open_fleet_mocap`)."""
        if not isinstance(data, bytes):
            return False
        if self._fleet and len(data) == FLEET_BODY_LEN and data[0] == FLEET_BODY_MARK:
            return hmac.compare_digest(data[-MAC_LEN:], self._fleet_mac(data[:-MAC_LEN]))
        if not SEAL_LEN < len(data) <= self.max_bytes:
            return False
        signed, tag = data[:-MAC_LEN], data[-MAC_LEN:]
        return hmac.compare_digest(tag, self._mac(signed))

    def decode(self, data: bytes, *, check_replay: bool = True) -> _S:
        if self._fleet and type(data) is bytes and data[:1] == b"\xc1":
            return cast(_S, self._decode_fleet_body(data, check_replay))
        try:
            if not isinstance(data, bytes | bytearray | memoryview):
                raise ProtocolError(f"expected bytes, got {type(data).__name__}")
            data = bytes(data)
            if not SEAL_LEN < len(data) <= self.max_bytes:
                raise ProtocolError(f"sealed {self.cls.__name__} of {len(data)} bytes has a bad length")
            ctr = int.from_bytes(data[-SEAL_LEN:-MAC_LEN], "big")
            if check_replay and ctr < self.min_counter:
                self.stats.replayed += 1
                raise AuthError(f"stale {self.cls.__name__}: sealed before this receiver started (counter {ctr})")
            if check_replay and not self.replay.check(ctr):
                self.stats.replayed += 1
                raise AuthError(f"stale or replayed {self.cls.__name__} (counter {ctr})")
            signed, tag = data[:-MAC_LEN], data[-MAC_LEN:]
            if not hmac.compare_digest(tag, self._mac(signed)):
                self.stats.bad_mac += 1
                raise AuthError(f"bad MAC on {self.cls.__name__} (forged, or for another drone)")
            msg = decode_message(self.cls, signed[:-COUNTER_LEN])
        except AuthError:
            raise
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise unexpected(f"decode sealed {self.cls.__name__}", e) from None
        if check_replay:
            self.replay.accept(ctr)
        self.stats.accepted += 1
        return msg

    def _decode_fleet_body(self, data: bytes, check_replay: bool) -> MocapFrame:
        """One body of a fleet mocap frame (``0xC1 || header || pose || tag``): length,
        freshness and replay as a sealed frame (the same window: the counter is the frame's
        send time), the MAC in ``mambo-fmocap-v1``, then the ranges of ``MocapFrame``
        (:meth:`_fleet_member`)."""
        if len(data) != FLEET_BODY_LEN:
            self.stats.malformed += 1
            raise ProtocolError(f"fleet mocap body of {len(data)} bytes has a bad length")
        ctr, seq, t = FLEET_HEADER.unpack_from(data, 1)
        return self._fleet_member(ctr, seq, t, data[:_FB_HDR_END], data, _FB_HDR_END, data[-MAC_LEN:],
                                  check_replay)

    def decode_fleet_member(self, frame: FleetFrame, k: int, *, check_replay: bool = True) -> MocapFrame:
        """Body ``k`` of a parsed fleet mocap frame (:func:`parse_fleet_mocap`), for this
        codec's drone: the same checks and result as :meth:`decode` of that body
        (``frame.body(k)``), without building it (one per drone per frame in the daemon)."""
        off = FLEET_POSE.size * k
        return self._fleet_member(frame.ctr, frame.seq, frame.t, frame.lead, frame.poses, off,
                                  frame.tags[MAC_LEN * k: MAC_LEN * (k + 1)], check_replay)

    def _fleet_member(self, ctr: int, seq: int, t: float, lead: bytes, poses: bytes, off: int, tag: bytes,
                      check_replay: bool) -> MocapFrame:
        """A fleet mocap body given as its header (``ctr, seq, t``; ``lead`` = ``0xC1 ||
        header``), its pose at ``off`` in ``poses`` and its tag: freshness, replay window, MAC
        over ``lead || pose``, ranges."""
        try:
            if check_replay and ctr < self.min_counter:
                self.stats.replayed += 1
                raise AuthError(f"stale fleet mocap body: sealed before this receiver started (counter {ctr})")
            if check_replay and not self.replay.check(ctr):
                self.stats.replayed += 1
                raise AuthError(f"stale or replayed fleet mocap body (counter {ctr})")
            if not hmac.compare_digest(tag, self._fleet_mac.parts(lead, poses[off: off + FLEET_POSE.size])):
                self.stats.bad_mac += 1
                raise AuthError("bad MAC on a fleet mocap body (forged, or for another drone)")
            x, y, z, qw, qx, qy, qz, v = FLEET_POSE.unpack_from(poses, off)
            if v > 1:
                raise ProtocolError(f"fleet mocap body: valid must be 0 or 1, got {v}")
            if v:
                pm, qm = MOCAP_POS_MAX, MOCAP_Q_MAX
                if not (math.isfinite(t) and abs(x) <= pm and abs(y) <= pm and abs(z) <= pm):
                    raise ProtocolError("fleet mocap body: time or position not finite or out of range")
                if not (abs(qw) <= qm and abs(qx) <= qm and abs(qy) <= qm and abs(qz) <= qm):
                    raise ProtocolError("fleet mocap body: quaternion component out of range")
                n2 = qw * qw + qx * qx + qy * qy + qz * qz
                if not 0.81 <= n2 <= 1.21:
                    raise ProtocolError(f"quaternion norm {math.sqrt(n2):.3f} is not ~1")
            frame = MocapFrame(seq, t, x, y, z, qw, qx, qy, qz, v == 1)
        except AuthError:
            raise
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise unexpected("decode fleet mocap body", e) from None
        if check_replay:
            self.replay.accept(ctr)
        self.stats.accepted += 1
        return frame


def seal_counter(data: bytes) -> int:
    """The counter of a sealed envelope, **unverified** (call after the MAC check, e.g. in a
    transport's pre-queue gate); -1 when too short."""
    if len(data) <= SEAL_LEN:
        return -1
    return int.from_bytes(data[-SEAL_LEN:-MAC_LEN], "big")


def sealed_body(data: bytes) -> bytes:
    """The plain message inside a sealed envelope, **unverified** (for observers without the
    key, e.g. the telemetry view): the bytes without counter and tag."""
    if len(data) <= SEAL_LEN:
        raise ProtocolError("too short for a sealed message")
    return bytes(data[:-SEAL_LEN])


# ============================================================================================
# fleet mocap frames: every rigid body of one capture instant in one sample (issue 14.2)
# ============================================================================================

FLEET_MOCAP_DOMAIN = b"mambo-fmocap-v1"
"""MAC personalisation of one body of a fleet mocap frame (the drone's key; another domain
than ``mambo-mocap-v1``: a body tag is worthless as a per-drone frame's and vice versa)."""
FLEET_BODY_MARK = 0xC1
"""First byte of a fleet body handed to :meth:`SealCodec.decode` (msgpack's never-used byte:
a sealed per-drone ``MocapFrame`` starts with 0x9c, so the two forms cannot be confused)."""
FLEET_HEADER = struct.Struct(">QId")
"""The frame header, shared by every body: counter (uint64, the send time in µs as a seal's
counter), seq (uint32, the capture instant's frame number), t (float64, capture time, s)."""
FLEET_POSE = struct.Struct(">7dB")
"""One body: x, y, z (m), qw, qx, qy, qz (float64, big-endian), valid (uint8, 0 or 1)."""
FLEET_BODY_LEN = 1 + FLEET_HEADER.size + FLEET_POSE.size + MAC_LEN
"""Bytes of the self-contained body :func:`open_fleet_mocap` yields (86)."""
FLEET_BODIES_MAX = 256
"""Most bodies in one fleet frame: a larger fleet sends its capture instant as several frames
(:meth:`FleetMocapSealer.encode_all`), so that a frame stays below zenoh's message limit
(``protocol.zenoh_transport.MAX_MESSAGE_BYTES``, 32 KiB) with 32-character ids."""
FLEET_MOCAP_MAX_BYTES = 32768
"""Largest fleet mocap frame accepted (256 bodies of 32-character ids: ~25 kB)."""
_FLEET_PREFIX = bytes((0x96, VERSION, TYPE_FLEET_MOCAP))
_FLEET_HDR_BIN = bytes((0xC4, FLEET_HEADER.size))
_FB_HDR_END = 1 + FLEET_HEADER.size
_FB_POSE_END = _FB_HDR_END + FLEET_POSE.size


def fleet_mocap_prefix() -> bytes:
    """The first 5 bytes of every fleet mocap frame: msgpack fixarray 6, version, type id 7,
    the header's bin8 tag and length (for :class:`protocol.zenoh_transport.AsyncSubscriber`
    ``prefix``)."""
    return _FLEET_PREFIX + _FLEET_HDR_BIN


def fleet_counter(data: bytes) -> int:
    """The counter of a fleet mocap frame, **unverified** (-1 when not one)."""
    if len(data) < 5 + FLEET_HEADER.size or not data.startswith(_FLEET_PREFIX + _FLEET_HDR_BIN):
        return -1
    return int.from_bytes(data[5:13], "big")


def fleet_frame_seq(data: bytes) -> int:
    """The capture instant's seq of a fleet mocap frame, **unverified** (-1 when not one)."""
    if len(data) < 5 + FLEET_HEADER.size or not data.startswith(_FLEET_PREFIX + _FLEET_HDR_BIN):
        return -1
    return int.from_bytes(data[13:17], "big")


class FleetMocapSealer:
    """Sender of fleet mocap frames (the emulator fleet, a mocap bridge) for members ``ids``
    with their keys: ``encode(seq, t, bodies)`` -> one frame carrying every body of one
    capture instant, each body tagged with its drone's key (``docs/protocol.md`` 3b). The
    counter is a seal's: ``max(previous + 1, floor)``, ``floor`` the send time in µs
    (:func:`seal_counter0` of ``time.time()``). A pose the receiver would refuse (not finite,
    |position| > MOCAP_POS_MAX, quaternion norm outside [0.9, 1.1]) is left out of the frame
    and counted in ``refused``."""

    def __init__(self, ids: list[str], keys: list[bytes], counter0: int = 0) -> None:
        if len(ids) != len(keys) or not ids:
            raise ConfigError("fleet", f"{len(ids)} ids and {len(keys)} keys")
        self._ids = [_drone_id_bytes(i) for i in ids]
        self._packed_ids = [msgpack.packb(i) for i in ids]
        self._keys = [_check_key(k) for k in keys]
        if type(counter0) is not int or not 0 <= counter0 <= COUNTER_MAX:
            raise ConfigError("counter0", "must be an int in 0 .. 2^64-1")
        self.counter = counter0
        self.refused = 0
        """Bodies left out: a pose the receiver would refuse."""

    def __repr__(self) -> str:
        return f"FleetMocapSealer({len(self._ids)} members)"

    def encode_all(self, seq: int, t: float, bodies: Sequence[tuple[int, Sequence[float]]], *,
                   floor: int = 0) -> list[bytes]:
        """The frames of one capture instant: one, or one per FLEET_BODIES_MAX bodies."""
        m = FLEET_BODIES_MAX
        return [self.encode(seq, t, bodies[k:k + m], floor=floor) for k in range(0, max(1, len(bodies)), m)]

    def encode(self, seq: int, t: float, bodies: Iterable[tuple[int, Sequence[float]]], *,
               floor: int = 0, valid: bool = True) -> bytes:
        """One frame: ``bodies`` = (member index, (x, y, z, qw, qx, qy, qz)) of the capture
        instant ``seq`` at time ``t`` (s); ``valid=False`` sends them as untracked."""
        if type(seq) is not int or not 0 <= seq <= SEQ_MAX or not math.isfinite(t):
            raise ProtocolError(f"fleet mocap: bad seq {seq!r} or time {t!r}")
        if floor > self.counter:
            self.counter = floor & COUNTER_MAX
        hdr = FLEET_HEADER.pack(self.counter, seq, float(t))
        self.counter = (self.counter + 1) & COUNTER_MAX
        lead = bytes((FLEET_BODY_MARK,)) + hdr
        pm = MOCAP_POS_MAX
        ids: list[bytes] = []
        poses: list[bytes] = []
        tags: list[bytes] = []
        pack = FLEET_POSE.pack
        keys, bids, pids = self._keys, self._ids, self._packed_ids
        v = 1 if valid else 0
        for i, pose in bodies:
            x, y, z, qw, qx, qy, qz = pose
            if valid:
                n2 = qw * qw + qx * qx + qy * qy + qz * qz
                if not (abs(x) <= pm and abs(y) <= pm and abs(z) <= pm and 0.81 <= n2 <= 1.21
                        and abs(qw) <= MOCAP_Q_MAX and abs(qx) <= MOCAP_Q_MAX
                        and abs(qy) <= MOCAP_Q_MAX and abs(qz) <= MOCAP_Q_MAX):
                    self.refused += 1
                    continue
            p = pack(x, y, z, qw, qx, qy, qz, v)
            bid = bids[i]
            h = hashlib.blake2b(key=keys[i], digest_size=MAC_LEN, person=FLEET_MOCAP_DOMAIN)
            h.update(len(bid).to_bytes(1, "big"))
            h.update(bid)
            h.update(lead)
            h.update(p)
            ids.append(pids[i])
            poses.append(p)
            tags.append(h.digest())
        n = len(ids)
        if n > FLEET_BODIES_MAX:
            raise ProtocolError(f"fleet mocap: {n} bodies in one frame (at most {FLEET_BODIES_MAX})")
        out = bytearray(_FLEET_PREFIX)
        out += _FLEET_HDR_BIN
        out += hdr
        out += _array_header(n)
        for b in ids:
            out += b
        out += _bin_header(FLEET_POSE.size * n)
        out += b"".join(poses)
        out += _bin_header(MAC_LEN * n)
        out += b"".join(tags)
        return bytes(out)


def _array_header(n: int) -> bytes:
    return bytes(msgpack.Packer().pack_array_header(n))


def _bin_header(n: int) -> bytes:
    if n < 256:
        return bytes((0xC4, n))
    if n < 65536:
        return b"\xc5" + n.to_bytes(2, "big")
    return b"\xc6" + n.to_bytes(4, "big")


@dataclass(frozen=True, slots=True)
class FleetFrame:
    """A fleet mocap frame split but **unverified** (:func:`parse_fleet_mocap`): its header
    (counter, capture seq, time), ``lead`` = ``0xC1 || header`` and, per body ``k``, the
    drone ``ids[k]``, its pose at ``k * FLEET_POSE.size`` in ``poses`` and its tag at ``k *
    MAC_LEN`` in ``tags``. Each body is verified by its drone's codec
    (:meth:`SealCodec.decode_fleet_member`)."""

    ctr: int
    seq: int
    t: float
    lead: bytes
    ids: list[str]
    poses: bytes
    tags: bytes

    def body(self, k: int) -> bytes:
        """Body ``k`` as a self-contained 86-byte body (``0xC1 || header || pose || tag``)."""
        ps = FLEET_POSE.size
        return self.lead + self.poses[ps * k: ps * (k + 1)] + self.tags[MAC_LEN * k: MAC_LEN * (k + 1)]


def parse_fleet_mocap(data: bytes) -> FleetFrame:
    """Split a fleet mocap frame, **unverified** (see :func:`open_fleet_mocap`). Raises
    ProtocolError for a frame that is not one (layout, lengths, more than FLEET_BODIES_MAX
    bodies, a bad body id)."""
    try:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ProtocolError(f"expected bytes, got {type(data).__name__}")
        data = bytes(data)
        if not data.startswith(_FLEET_PREFIX + _FLEET_HDR_BIN):
            raise ProtocolError("not a fleet mocap frame")
        obj = unpack(data, FLEET_MOCAP_MAX_BYTES)
        if type(obj) is not list or len(obj) != 6:
            raise ProtocolError("fleet mocap: expected array of 6 elements")
        hdr, ids, poses, tags = obj[2], obj[3], obj[4], obj[5]
        if type(hdr) is not bytes or len(hdr) != FLEET_HEADER.size:
            raise ProtocolError("fleet mocap: bad header")
        if type(ids) is not list or len(ids) > FLEET_BODIES_MAX:
            raise ProtocolError("fleet mocap: bad body list")
        n = len(ids)
        if type(poses) is not bytes or len(poses) != FLEET_POSE.size * n:
            raise ProtocolError("fleet mocap: poses do not match the ids")
        if type(tags) is not bytes or len(tags) != MAC_LEN * n:
            raise ProtocolError("fleet mocap: tags do not match the ids")
        for did in ids:
            if type(did) is not str or not 0 < len(did) <= 32:
                raise ProtocolError("fleet mocap: bad body id")
        ctr, seq, t = FLEET_HEADER.unpack(hdr)
        return FleetFrame(ctr, seq, t, bytes((FLEET_BODY_MARK,)) + hdr, ids, poses, tags)
    except ProtocolError:
        raise
    except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
        raise unexpected("open fleet mocap", e) from None


def open_fleet_mocap(data: bytes) -> list[tuple[str, bytes]]:
    """Split a fleet mocap frame into its bodies, **unverified**: ``(drone id, body)`` per
    body, ``body`` the self-contained 86 bytes ``0xC1 || header || pose || tag`` that the
    drone's own ``SealCodec(MocapFrame, id, key).decode`` verifies (MAC, freshness, ranges),
    so each body is accepted or refused for its drone alone. Raises ProtocolError for a frame
    that is not one (layout, lengths, more than FLEET_BODIES_MAX bodies)."""
    f = parse_fleet_mocap(data)
    return [(did, f.body(k)) for k, did in enumerate(f.ids)]


# ============================================================================================
# fleet commands: every command of one tick for the members of one fleet in one sample
# ============================================================================================

FLEET_CMDS_MAX = 256
"""Most commands in one fleet command sample (a larger fleet's tick goes as several)."""
FLEET_CMD_MAX_BYTES = 30000
"""Largest fleet command sample sent or accepted (below zenoh's 32 KiB message)."""
_FLEET_CMD_PREFIX = bytes((0x94, VERSION, TYPE_FLEET_COMMANDS))


def fleet_commands_prefix() -> bytes:
    """The first 3 bytes of every fleet command sample: msgpack fixarray 4, version, type 9."""
    return _FLEET_CMD_PREFIX


def pack_batches(head: Sequence[int], entries: Sequence[tuple[str, bytes]], *, max_bytes: int,
                 max_entries: int, overhead: int) -> list[bytes]:
    """``(id, blob)`` entries as msgpack samples ``[*head, [id, ...], [blob, ...]]``, as few as
    fit in ``max_bytes`` (counting ``overhead`` bytes per entry and 16 for the frame) and
    ``max_entries`` each; an entry larger than that alone goes in a sample of its own (pure).
    The fleet command batch (:func:`pack_fleet_commands`) and the standby's fleet state
    samples (``groundstation.standby.pack_states``)."""
    out: list[bytes] = []
    ids: list[str] = []
    blobs: list[bytes] = []
    size = 0
    for did, blob in entries:
        n = len(did) + len(blob) + overhead
        if ids and (size + n > max_bytes - 16 or len(ids) >= max_entries):
            out.append(msgpack.packb([*head, ids, blobs], use_bin_type=True))
            ids, blobs, size = [], [], 0
        ids.append(did)
        blobs.append(blob)
        size += n
    if ids:
        out.append(msgpack.packb([*head, ids, blobs], use_bin_type=True))
    return out


def pack_fleet_commands(entries: Sequence[tuple[str, bytes]]) -> list[bytes]:
    """Commands of one tick, (member id, :meth:`CommandCodec.encode` bytes, each sealed
    with its member's own key exactly as alone), as fleet command samples: msgpack
    ``[1, 9, [id, ...], [command, ...]]`` (docs/protocol.md 2b), as few as fit in
    FLEET_CMD_MAX_BYTES and FLEET_CMDS_MAX each. The batch itself carries no MAC: each
    command is verified by its member's codec, so a forged or altered entry is that
    member's counted rejection."""
    return pack_batches((VERSION, TYPE_FLEET_COMMANDS), entries, max_bytes=FLEET_CMD_MAX_BYTES,
                        max_entries=FLEET_CMDS_MAX, overhead=4)


def open_fleet_commands(data: bytes) -> list[tuple[str, bytes]]:
    """Split a fleet command sample into (member id, command bytes), **unverified** (each
    command is its member's ``CommandCodec.decode`` business). ProtocolError for a sample
    that is not one (layout, lengths, more than FLEET_CMDS_MAX entries, an entry that is not
    an id and bytes)."""
    try:
        if not isinstance(data, bytes | bytearray | memoryview):
            raise ProtocolError(f"expected bytes, got {type(data).__name__}")
        data = bytes(data)
        if len(data) > FLEET_CMD_MAX_BYTES or not data.startswith(_FLEET_CMD_PREFIX):
            raise ProtocolError("not a fleet command sample")
        obj = unpack(data, FLEET_CMD_MAX_BYTES)
        if type(obj) is not list or len(obj) != 4:
            raise ProtocolError("fleet commands: expected array of 4 elements")
        ids, cmds = obj[2], obj[3]
        if type(ids) is not list or type(cmds) is not list or len(ids) != len(cmds) or len(ids) > FLEET_CMDS_MAX:
            raise ProtocolError("fleet commands: ids and commands do not match")
        for did, c in zip(ids, cmds, strict=True):
            if type(did) is not str or not 0 < len(did) <= 32 or type(c) is not bytes:
                raise ProtocolError("fleet commands: bad entry")
        return list(zip(ids, cmds, strict=True))
    except ProtocolError:
        raise
    except Exception as e:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
        raise unexpected("open fleet commands", e) from None
