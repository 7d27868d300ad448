"""A standby ground station: the active station's control state mirrored over zenoh, and the
takeover when the active one stops (``groundstation run --standby``, docs/faults.md).

Every tick the active daemon publishes, per drone, a :class:`StationState` (the outer loop's
integrators, derivative memory and Smith-predictor / observer filter states, the references
and the scenario's progress, the station mode, the command seq and session clock, the epoch),
all drones' in one fleet state sample per tick on ``<prefix>/station/fleet/state``
(:func:`pack_states`; one sample per drone on ``<prefix>/<id>/station/state`` before, still
followed), each state sealed with its drone's key in its own key domain
(:data:`STATE_DOMAIN`: a command, mocap frame or telemetry sample is worthless here and vice
versa) with a strictly increasing counter (:class:`StateCodec`; forgeries are refused in the
zenoh callback, before queueing, replays by the high-water mark). An unauthenticated state
sample is never looked at.

A standby daemon runs the same configuration: it ingests mocap and drone telemetry into its
own nodes (their mocap filters and drone views are live) but never ticks them, sends no
command, declares no operator queryable and no liveliness token; it follows the state samples
(:class:`Follower`). When they have been missing for ``station.takeover_after`` (100 ms by
default: kill -9, SIGSTOP, host or link loss) it takes over: each node is restored from the
last mirrored state (:meth:`groundstation.node.StationNode.restore`; the snapshot's age is
accounted for: mode timers, scenario progress and the session clock of ``t_send`` continue
where the active one would be), the command seq jumps :data:`SEQ_JUMP` ahead, the epoch is
one above the highest mirrored one, and it declares the queryable and the token and flies
on. The mirrored predictor is continued over the ticks nobody ran, with the old station's
last command held as the drone's jitter buffer held it
(:meth:`groundstation.node.StationNode.restore`), so the first command of the new station
continues the old trajectory with the commands in flight; only without fresh mocap or for a
snapshot older than :data:`groundstation.node.REPLAY_MAX` does it restart from fresh mocap
(the designed stall path, integrators kept). A standby holds off for
:data:`FOLLOW_HOLDOFF` after its own stall and after stepping down.

Split brain: the drone refuses commands of a lower epoch than the one it follows (counted as
``codec_fenced``; :class:`protocol.auth.CommandCodec`) and, further below, seqs more than its
replay window behind; an active station that hears an authenticated state sample of a higher
epoch from another station, or whose drone reports following a higher epoch, steps down and
becomes a standby itself.

The dataclasses and :class:`StateCodec`, :class:`Follower` are pure; :class:`Mirror` and
:func:`withdraw` / :func:`reinstate` are the daemon's zenoh side.
"""

from __future__ import annotations

import asyncio
import hmac
import json
import math
import time
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from typing import Any, cast

import msgpack

from mambo.errors import AuthError, ProtocolError
from protocol.auth import MAC_LEN, MacOf, _check_key, _drone_id_bytes, seal_counter0
from protocol.keys import KeySpace
from protocol.vocab import StationMode
from protocol.wire import CodecStats

STATE_DOMAIN = b"mambo-gsst-v1"
"""MAC personalisation of the mirrored station state (its own key domain, derived from the
drone key like every other one)."""
STATE_MAX_BYTES = 16384
"""Longest state sample accepted (a hover state is ~0.9 kB; a scenario's points travel too)."""
MAX_POINTS = 400
"""Scenario points carried in a state sample (the built-in paper scenario has 9)."""
SEQ_JUMP = 30
"""Seqs a station skips when it takes over (0.9 s of ticks). The old station, if it resumes,
is refused by its lower epoch (and a higher epoch starts a fresh replay window at the
drone: the seq is no fence). The jump stays within the drone's jitter-buffer consistency
tolerance (:class:`protocol.jitter_buffer.JitterBuffer`: a packet whose seq and send time
disagree by more than ~1 s is refused, ``resync_after`` = 10 in a row reset the buffer):
with the former 1000 the new station's first 9 commands were refused there and its first
command played out ~395 ms after it was sent instead of ~125 ms (the drone held the old
station's last command meanwhile). The seqs skipped are counted as lost by the buffer,
which holds the last command over them, as for the ticks nobody ran."""
COUNTER_LEN = 8


def state_key(prefix: str, drone: str) -> str:
    """``<prefix>/<id>/station/state``."""
    return f"{KeySpace(drone, prefix).root}/station/state"


def fleet_state_key(prefix: str) -> str:
    """``<prefix>/station/fleet/state``: the states of every drone of a station, one sample
    per tick (no drone's key: a drone's keys are ``<prefix>/<id>/<suffix>`` and no suffix is
    ``fleet/state``)."""
    return f"{prefix}/station/fleet/state"


FLEET_STATE_VERSION = 1
FLEET_STATE_MAX_BYTES = 30000
"""Largest fleet state sample (below zenoh's 32 KiB message,
``protocol.zenoh_transport.MAX_MESSAGE_BYTES``): more states go as several samples."""
FLEET_STATES_MAX = 1000
"""Most states in one fleet state sample."""


def pack_states(entries: list[tuple[str, bytes]], max_bytes: int = FLEET_STATE_MAX_BYTES) -> list[bytes]:
    """Sealed states (drone id, :meth:`StateCodec.encode` bytes) as fleet state samples:
    msgpack ``[1, [id, ...], [sealed, ...]]``, as few as fit in ``max_bytes`` each (a state
    larger than that alone goes in a sample of its own) (pure)."""
    from protocol.auth import pack_batches

    return pack_batches((FLEET_STATE_VERSION,), entries, max_bytes=max_bytes, max_entries=FLEET_STATES_MAX,
                        overhead=8)


def open_states(data: bytes) -> list[tuple[str, bytes]]:
    """Split a fleet state sample into (drone id, sealed state), **unverified** (each entry
    is its drone's :meth:`StateCodec.decode` business). ProtocolError for a sample that is
    not one (pure)."""
    try:
        if not isinstance(data, bytes) or not 0 < len(data) <= FLEET_STATE_MAX_BYTES + STATE_MAX_BYTES:
            raise ProtocolError("fleet state sample: bad length")
        obj = msgpack.unpackb(data, raw=False, max_bin_len=STATE_MAX_BYTES, max_str_len=32,
                              max_array_len=FLEET_STATES_MAX, max_map_len=0, max_ext_len=0)
        if type(obj) is not list or len(obj) != 3 or obj[0] != FLEET_STATE_VERSION:
            raise ProtocolError("fleet state sample: expected [1, ids, states]")
        ids, blobs = obj[1], obj[2]
        if type(ids) is not list or type(blobs) is not list or len(ids) != len(blobs):
            raise ProtocolError("fleet state sample: ids and states do not match")
        for did, blob in zip(ids, blobs, strict=True):
            if type(did) is not str or type(blob) is not bytes:
                raise ProtocolError("fleet state sample: bad entry")
        return list(zip(ids, blobs, strict=True))
    except ProtocolError:
        raise
    except Exception:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
        raise ProtocolError("malformed fleet state sample") from None


# ------------------------------------------------------------------------------------------
# the state (pure, typed)
# ------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class FilterState:
    """One Smith-predictor channel (:class:`mambo.design.smith_predictor.FSPChannel`)."""

    fr: tuple[float, ...]
    """State of the F_r(z) filter (direct form II transposed; m)."""
    s: tuple[float, ...]
    """State of the z S(z) filter (m)."""
    u: float
    """Command sent at the last tick, the filter's next input (rad)."""


@dataclass(frozen=True, slots=True)
class ObserverState:
    """One unknown-input observer channel (:class:`mambo.design.uio.UIOChannel`)."""

    x: tuple[float, ...]
    """Observer state (its model's units: m, m/s, m/s^2)."""
    u: tuple[float, ...]
    """Commands in flight (rad), a ring of d + 1."""
    i: int
    """Ring index."""
    innovation: float
    """Last innovation (m)."""
    predicted: float
    """Last predicted position (m)."""


@dataclass(frozen=True, slots=True)
class LoopState:
    """The outer loop's memory (:class:`groundstation.outer_loop.OuterLoop`)."""

    eix: float
    """x integrator e_ix (m s)."""
    eiy: float
    """y integrator e_iy (m s)."""
    first: bool
    """No derivative memory yet (the next velocity is 0)."""
    px: float
    """Predicted x at the last tick (m), the derivative memory."""
    py: float
    """Predicted y at the last tick (m)."""
    fx: FilterState | None
    fy: FilterState | None
    ox: ObserverState | None
    oy: ObserverState | None
    comp: tuple[float, float]
    """(theta_r, phi_r) observer compensation of the last tick (rad)."""
    anchor: tuple[float, float] | None = None
    """Reference (m) at which the tracking form of the law started (a smooth reference is
    playing), None otherwise (:meth:`groundstation.outer_loop.OuterLoop.step`)."""
    last_ref: tuple[float, float] = (0.0, 0.0)
    """The last reference of the tracking form (m)."""


@dataclass(frozen=True, slots=True)
class RefState:
    """The live references (:class:`groundstation.references.References`)."""

    name: str
    """Scenario name ('hold' for a go-to target)."""
    kind: str
    """'step' or 'linear'."""
    points: tuple[tuple[float, float, float, float], ...]
    """(t s, x m, y m, z m) of the scenario."""
    elapsed: float
    """Seconds of the scenario played at the snapshot."""


@dataclass(frozen=True, slots=True)
class StationState:
    """One drone's control state at one tick of the active station: what a standby needs to
    fly on (:meth:`groundstation.node.StationNode.snapshot` / ``restore``)."""

    drone: str
    station: str
    """Random id of the publishing station process (a station ignores its own samples)."""
    epoch: int
    """Epoch (fencing token) of the publishing station."""
    seq: int
    """Seq of the last command sent."""
    t_send: float
    """The session clock of the commands (``Command.t_send``) at the snapshot (s)."""
    mode: StationMode
    mode_age: float
    """Seconds in ``mode`` at the snapshot."""
    reason: str
    failure: str
    refs: RefState
    loop: LoopState
    attack_hold: bool
    crashed: bool
    crash_reason: str
    redundancy: int
    """Past commands per packet at the snapshot."""
    link0: tuple[tuple[str, float], ...] = ()
    """The drone's link counters when the take-off started."""


def _f(v: object) -> float:
    if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
        raise ValueError("not a finite number")
    return float(v)


def _i(v: object, lo: int, hi: int) -> int:
    if type(v) is not int or not lo <= v <= hi:
        raise ValueError("not an integer in range")
    return v


def _s(v: object, n: int = 256) -> str:
    if not isinstance(v, str) or len(v) > n:
        raise ValueError("not a short string")
    return v


def _b(v: object) -> bool:
    if type(v) is not bool:
        raise ValueError("not a boolean")
    return v


def _floats(v: object, n: int = 64) -> tuple[float, ...]:
    if not isinstance(v, list) or len(v) > n:
        raise ValueError("not a list of numbers")
    return tuple(_f(x) for x in v)


def _filter(d: object) -> FilterState | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError("filter state")
    return FilterState(_floats(d["fr"]), _floats(d["s"]), _f(d["u"]))


def _observer(d: object) -> ObserverState | None:
    if d is None:
        return None
    if not isinstance(d, dict):
        raise ValueError("observer state")
    return ObserverState(_floats(d["x"]), _floats(d["u"]), _i(d["i"], 0, 1000), _f(d["innovation"]),
                         _f(d["predicted"]))


def state_to_dict(st: StationState) -> dict[str, Any]:
    """JSON-able form (pure)."""
    lp = st.loop

    def filt(x: FilterState | None) -> dict[str, Any] | None:
        return None if x is None else {"fr": list(x.fr), "s": list(x.s), "u": x.u}

    def obs(x: ObserverState | None) -> dict[str, Any] | None:
        return None if x is None else {"x": list(x.x), "u": list(x.u), "i": x.i,
                                       "innovation": x.innovation, "predicted": x.predicted}

    return {
        "v": 1, "drone": st.drone, "station": st.station, "epoch": st.epoch, "seq": st.seq,
        "t_send": st.t_send, "mode": str(st.mode), "mode_age": st.mode_age, "reason": st.reason,
        "failure": st.failure,
        "refs": {"name": st.refs.name, "kind": st.refs.kind, "points": [list(p) for p in st.refs.points],
                 "elapsed": st.refs.elapsed},
        "loop": {"eix": lp.eix, "eiy": lp.eiy, "first": lp.first, "px": lp.px, "py": lp.py,
                 "fx": filt(lp.fx), "fy": filt(lp.fy), "ox": obs(lp.ox), "oy": obs(lp.oy),
                 "comp": list(lp.comp),
                 "anchor": None if lp.anchor is None else list(lp.anchor),
                 "last_ref": list(lp.last_ref)},
        "attack_hold": st.attack_hold, "crashed": st.crashed, "crash_reason": st.crash_reason,
        "redundancy": st.redundancy, "link0": [[k, v] for k, v in st.link0],
    }


def state_from_dict(d: Mapping[str, Any]) -> StationState:
    """The typed state from its JSON form; ProtocolError naming what is wrong (pure)."""
    try:
        if d.get("v") != 1:
            raise ValueError("unknown version")
        r = d["refs"]
        pts = r["points"]
        if not isinstance(pts, list) or not 1 <= len(pts) <= MAX_POINTS:
            raise ValueError("scenario points")
        points = tuple(tuple(_floats(p, 4)) for p in pts)
        if any(len(p) != 4 for p in points):
            raise ValueError("scenario points")
        lp = d["loop"]
        comp = _floats(lp["comp"], 2)
        if len(comp) != 2:
            raise ValueError("comp")
        anchor_raw = lp.get("anchor")
        anchor = None if anchor_raw is None else _floats(anchor_raw, 2)
        last_ref = _floats(lp.get("last_ref", [0.0, 0.0]), 2)
        if (anchor is not None and len(anchor) != 2) or len(last_ref) != 2:
            raise ValueError("anchor")
        link0 = d.get("link0", [])
        if not isinstance(link0, list) or len(link0) > 64:
            raise ValueError("link0")
        return StationState(
            drone=_s(d["drone"], 32), station=_s(d["station"], 32), epoch=_i(d["epoch"], 0, 2**32 - 1),
            seq=_i(d["seq"], 0, 2**32 - 1), t_send=_f(d["t_send"]), mode=StationMode(_s(d["mode"])),
            mode_age=_f(d["mode_age"]), reason=_s(d["reason"]), failure=_s(d["failure"]),
            refs=RefState(_s(r["name"], 128), _s(r["kind"], 16), points,  # type: ignore[arg-type]
                          _f(r["elapsed"])),
            loop=LoopState(_f(lp["eix"]), _f(lp["eiy"]), _b(lp["first"]), _f(lp["px"]), _f(lp["py"]),
                           _filter(lp["fx"]), _filter(lp["fy"]), _observer(lp["ox"]), _observer(lp["oy"]),
                           (comp[0], comp[1]),
                           None if anchor is None else (anchor[0], anchor[1]),
                           (last_ref[0], last_ref[1])),
            attack_hold=_b(d["attack_hold"]), crashed=_b(d["crashed"]), crash_reason=_s(d["crash_reason"]),
            redundancy=_i(d["redundancy"], 0, 64),
            link0=tuple((_s(k, 64), _f(v)) for k, v in link0),
        )
    except (KeyError, TypeError, ValueError, AttributeError) as exc:
        raise ProtocolError(f"malformed station state ({type(exc).__name__})") from None


def state_to_wire(st: StationState) -> list[Any]:
    """The packed form (pure): :func:`state_to_dict`'s values by position (``v`` = 2), for
    msgpack: ~half the bytes of the JSON form and a fraction of its encoding time."""
    lp = st.loop

    def filt(x: FilterState | None) -> list[Any] | None:
        return None if x is None else [list(x.fr), list(x.s), x.u]

    def obs(x: ObserverState | None) -> list[Any] | None:
        return None if x is None else [list(x.x), list(x.u), x.i, x.innovation, x.predicted]

    r = st.refs
    return [
        2, st.drone, st.station, st.epoch, st.seq, st.t_send, str(st.mode), st.mode_age, st.reason,
        st.failure, [r.name, r.kind, [list(p) for p in r.points], r.elapsed],
        [lp.eix, lp.eiy, lp.first, lp.px, lp.py, filt(lp.fx), filt(lp.fy), obs(lp.ox), obs(lp.oy),
         list(lp.comp), None if lp.anchor is None else list(lp.anchor), list(lp.last_ref)],
        st.attack_hold, st.crashed, st.crash_reason, st.redundancy, [[k, v] for k, v in st.link0],
    ]


def _packed_state(st: StationState) -> bytes:
    """msgpack of :func:`state_to_wire` (the same bytes: msgpack writes a tuple as the
    array a list is), without copying the tuples into lists (once per drone per tick)."""
    lp = st.loop
    fx, fy, ox, oy = lp.fx, lp.fy, lp.ox, lp.oy
    r = st.refs
    return cast(bytes, msgpack.packb([
        2, st.drone, st.station, st.epoch, st.seq, st.t_send, str(st.mode), st.mode_age, st.reason,
        st.failure, (r.name, r.kind, r.points, r.elapsed),
        (lp.eix, lp.eiy, lp.first, lp.px, lp.py,
         None if fx is None else (fx.fr, fx.s, fx.u), None if fy is None else (fy.fr, fy.s, fy.u),
         None if ox is None else (ox.x, ox.u, ox.i, ox.innovation, ox.predicted),
         None if oy is None else (oy.x, oy.u, oy.i, oy.innovation, oy.predicted),
         lp.comp, lp.anchor, lp.last_ref),
        st.attack_hold, st.crashed, st.crash_reason, st.redundancy, st.link0,
    ], use_bin_type=True))


def state_from_wire(w: object) -> StationState:
    """The typed state from its packed form (:func:`state_to_wire`), through the checks of
    :func:`state_from_dict`; ProtocolError naming what is wrong (pure)."""
    try:
        if not isinstance(w, list) or len(w) != 17 or w[0] != 2:
            raise ValueError("not a packed station state")
        r, lp = w[10], w[11]
        if not isinstance(r, list) or len(r) != 4 or not isinstance(lp, list) or len(lp) != 12:
            raise ValueError("refs or loop")

        def filt(x: object) -> dict[str, Any] | None:
            if x is None:
                return None
            if not isinstance(x, list) or len(x) != 3:
                raise ValueError("filter state")
            return {"fr": x[0], "s": x[1], "u": x[2]}

        def obs(x: object) -> dict[str, Any] | None:
            if x is None:
                return None
            if not isinstance(x, list) or len(x) != 5:
                raise ValueError("observer state")
            return {"x": x[0], "u": x[1], "i": x[2], "innovation": x[3], "predicted": x[4]}

        d = {
            "v": 1, "drone": w[1], "station": w[2], "epoch": w[3], "seq": w[4], "t_send": w[5],
            "mode": w[6], "mode_age": w[7], "reason": w[8], "failure": w[9],
            "refs": {"name": r[0], "kind": r[1], "points": r[2], "elapsed": r[3]},
            "loop": {"eix": lp[0], "eiy": lp[1], "first": lp[2], "px": lp[3], "py": lp[4],
                     "fx": filt(lp[5]), "fy": filt(lp[6]), "ox": obs(lp[7]), "oy": obs(lp[8]),
                     "comp": lp[9], "anchor": lp[10], "last_ref": lp[11]},
            "attack_hold": w[12], "crashed": w[13], "crash_reason": w[14], "redundancy": w[15],
            "link0": w[16],
        }
    except (TypeError, ValueError) as exc:
        raise ProtocolError(f"malformed station state ({type(exc).__name__})") from None
    return state_from_dict(d)


# ------------------------------------------------------------------------------------------
# the sealed wire form (pure)
# ------------------------------------------------------------------------------------------


class StateCodec:
    """``body || counter (8 B) || BLAKE2b-64 tag`` keyed with the drone key,
    personalisation :data:`STATE_DOMAIN`, over ``len(id) || id || body || counter``; a strict
    high-water mark on the counter (checked before the MAC, moved only on acceptance). The
    encoder numbers from ``counter0`` (:func:`protocol.auth.seal_counter0` of the wall clock:
    a restarted station continues above); a station taking over continues above the counters
    it accepted (:meth:`continue_above`). Raises only ProtocolError / AuthError, counted in
    ``stats``. The body is the packed form, msgpack of :func:`state_to_wire` (~0.3 kB at
    hover, encoded ~4x faster than the JSON of :func:`state_to_dict`, which was the body
    before and is still decoded: a body starting with ``{``)."""

    def __init__(self, drone_id: str, key: bytes, *, counter0: int = 0) -> None:
        self.drone_id = drone_id
        self._id = _drone_id_bytes(drone_id)
        self._key = _check_key(key)
        self._mac = MacOf(self._key, STATE_DOMAIN, self._id)
        self.counter = int(counter0)
        self._mark = -1
        """Highest counter accepted (-1: none yet)."""
        self.stats = CodecStats()

    def __repr__(self) -> str:
        return f"StateCodec(drone_id={self.drone_id!r})"

    def continue_above(self) -> None:
        """Number the next sample above every counter accepted so far."""
        self.counter = max(self.counter, self._mark + 1) & (2**64 - 1)

    def encode(self, st: StationState) -> bytes:
        body = _packed_state(st)
        signed = body + self.counter.to_bytes(COUNTER_LEN, "big")
        self.counter = (self.counter + 1) & (2**64 - 1)
        return signed + self._mac(signed)

    def verify(self, data: bytes) -> bool:
        """Length and MAC right (pure, stateless: for the zenoh callback)."""
        if not isinstance(data, bytes) or not COUNTER_LEN + MAC_LEN < len(data) <= STATE_MAX_BYTES:
            return False
        signed, tag = data[:-MAC_LEN], data[-MAC_LEN:]
        return hmac.compare_digest(tag, self._mac(signed))

    def decode(self, data: bytes) -> StationState:
        try:
            if not isinstance(data, bytes | bytearray | memoryview):
                raise ProtocolError(f"expected bytes, got {type(data).__name__}")
            data = bytes(data)
            if not COUNTER_LEN + MAC_LEN < len(data) <= STATE_MAX_BYTES:
                raise ProtocolError(f"station state of {len(data)} bytes has a bad length")
            ctr = int.from_bytes(data[-MAC_LEN - COUNTER_LEN:-MAC_LEN], "big")
            if ctr <= self._mark:
                self.stats.replayed += 1
                raise AuthError(f"stale or replayed station state (counter {ctr})")
            signed, tag = data[:-MAC_LEN], data[-MAC_LEN:]
            if not hmac.compare_digest(tag, self._mac(signed)):
                self.stats.bad_mac += 1
                raise AuthError("bad MAC on a station state (forged, or for another drone)")
            body = signed[:-COUNTER_LEN]
            if body[:1] == b"{":  # the JSON body of former stations
                raw = json.loads(body)
                if not isinstance(raw, dict):
                    raise ProtocolError("malformed station state (not an object)")
                st = state_from_dict(raw)
            else:
                st = state_from_wire(msgpack.unpackb(body, raw=False, strict_map_key=True,
                                                     max_bin_len=0, max_ext_len=0))
            if st.drone != self.drone_id:
                raise ProtocolError("station state for another drone")
        except AuthError:
            raise
        except ProtocolError:
            self.stats.malformed += 1
            raise
        except Exception:  # noqa: BLE001 - remote input: nothing but ProtocolError escapes
            self.stats.malformed += 1
            raise ProtocolError("malformed station state") from None
        self._mark = ctr
        self.stats.accepted += 1
        return st


# ------------------------------------------------------------------------------------------
# following the active station (pure)
# ------------------------------------------------------------------------------------------


FOLLOW_HOLDOFF = 1.0
"""Seconds after its own stall (a gap of more than ``takeover_after`` between two looks,
:meth:`Follower.due`) or after it stepped down (:meth:`Follower.reset`) during which a
standby does not take over: its receive threads are still handing over what queued meanwhile
(seen: 100+ ms with nothing new after a SIGCONT at SCHED_FIFO), so the silence it measures
is its own. Without it a station resumed from a 2.5 s SIGSTOP stepped down and took over
again 100 ms later from a state sample of the backlog; the drone, following its higher
epoch, dropped its (old-seq) commands as late and landed on its watchdog."""


@dataclass(slots=True)
class Follower:
    """What a standby knows of the active station: the newest state per drone and when it
    was current (s, the daemon's clock). ``due(now)`` once the samples stopped for
    ``takeover_after`` s (only after at least one was seen: a standby never starts flying a
    drone nobody was flying; never within :data:`FOLLOW_HOLDOFF` of its own stall or of a
    :meth:`reset`).

    ``t_rx[drone]`` is the *effective* receive time of the newest sample: its session clock
    ``t_send`` plus the smallest ``t_rx - t_send`` seen for that drone (the freshest
    sample's latency; the session clock is continued across takeovers), so a sample that
    arrives late (a backlog after our own stall, a congested link) counts as old as it is:
    the silence and the restore's age are the snapshot's true age, never less."""

    me: str
    takeover_after: float
    latest: dict[str, StationState] = field(default_factory=dict)
    t_rx: dict[str, float] = field(default_factory=dict)
    ignored_own: int = 0
    offset: dict[str, float] = field(default_factory=dict)
    """Per drone: the smallest ``t_rx - t_send`` seen (s; kept across :meth:`reset`)."""
    holdoffs: int = 0
    """Hold-offs started (own stalls and resets)."""
    _last_look: float | None = None
    _quiet_until: float = -math.inf
    _holdoff_pending: bool = False

    def on_state(self, t_rx: float, st: StationState) -> bool:
        """Record a state sample (authenticated already); False for our own."""
        if st.station == self.me:
            self.ignored_own += 1
            return False
        off = min(self.offset.get(st.drone, math.inf), t_rx - st.t_send)
        self.offset[st.drone] = off
        t_eff = st.t_send + off
        prev = self.latest.get(st.drone)
        if prev is not None and self.t_rx.get(st.drone, -math.inf) > t_eff:
            return True  # older than the one we have (reordered): keep the newer
        self.latest[st.drone] = st
        self.t_rx[st.drone] = t_eff
        return True

    def last_rx(self) -> float:
        return max(self.t_rx.values(), default=-math.inf)

    def silent(self, now: float) -> float:
        """Seconds since the newest state sample was current (inf before any)."""
        return now - self.last_rx()

    def due(self, now: float) -> bool:
        """Take over now? Called once per standby tick (a gap between two calls longer than
        ``takeover_after`` is our own stall: hold off)."""
        last, self._last_look = self._last_look, now
        if self._holdoff_pending or (last is not None and now - last > self.takeover_after):
            self._holdoff_pending = False
            self._quiet_until = now + FOLLOW_HOLDOFF
            self.holdoffs += 1
        if now < self._quiet_until:
            return False
        return bool(self.t_rx) and self.silent(now) > self.takeover_after

    def epoch(self) -> int:
        """Highest epoch mirrored (0 before any)."""
        return max((s.epoch for s in self.latest.values()), default=0)

    def reset(self) -> None:
        """Forget the followed state (we took over, or stepped down: then hold off at the
        next look)."""
        self.latest.clear()
        self.t_rx.clear()
        self._last_look = None
        self._holdoff_pending = True


# ------------------------------------------------------------------------------------------
# the daemon's zenoh side
# ------------------------------------------------------------------------------------------


class Mirror:
    """The daemon's zenoh side of the mirrored state. The active station publishes, once per
    tick, the states of all its drones in one fleet state sample on
    :func:`fleet_state_key` (:meth:`publish_all`; each state sealed with its own drone's key
    exactly as alone, :func:`pack_states`; best effort, express, real-time priority: a stale
    state is worthless) instead of one sample per drone (3 300 samples/s at N = 100, ~16 %
    of the loop thread). A follower subscribes that key (one zenoh callback thread, one
    bounded drop-oldest queue: :class:`protocol.zenoh_transport.RoutedSubscriber`) whose
    callback refuses a sample whose first state for a served drone is not authentic under
    that drone's key before queueing, and, for stations that still publish one sample per
    drone, the per-drone keys ``<prefix>/*/station/state`` (:meth:`StateCodec.verify` per
    drone). Neither delivers this station's own states (remote samples only). ``codecs``
    decode every state on the loop thread (MAC, counter, checks), each for its drone alone."""

    def __init__(self, session: Any, prefix: str, keys: Mapping[str, bytes],
                 loop: asyncio.AbstractEventLoop, *, wall_time: float | None = None) -> None:
        from protocol.zenoh_transport import Route, RoutedSubscriber, command_publisher

        c0 = seal_counter0(time.time() if wall_time is None else wall_time)
        self.codecs = {did: StateCodec(did, k, counter0=c0) for did, k in keys.items()}
        self.pubs: dict[str, Any] = {}
        self.published = 0
        """States published."""
        self.samples = 0
        """Samples put (fleet state samples, or per-drone ones through :meth:`publish`)."""
        self.publish_errors = 0
        self.entries_unknown = 0
        """States in fleet samples for drones this station does not serve."""
        self._did_of: dict[str, str] = {}
        self._prefix = prefix
        self._session = session
        routes: dict[str, Route] = {}
        for did, codec in self.codecs.items():
            key = state_key(prefix, did)
            self._did_of[key] = did
            routes[key] = Route(did, max_bytes=STATE_MAX_BYTES, accept=codec.verify)
        self.routes = routes
        self.sub: Any = RoutedSubscriber(session, f"{prefix}/*/station/state", routes, maxsize=max(64, 4 * len(routes)),
                                         loop=loop, max_bytes=STATE_MAX_BYTES, remote_only=True)
        self.fleet_pub: Any = command_publisher(session, fleet_state_key(prefix), None)
        self.fleet_routes = {did: Route(did) for did in self.codecs}
        self._fleet_forged = Route("fleet-state", accept=lambda _d: False)
        self.fleet_sub: Any = RoutedSubscriber(
            session, fleet_state_key(prefix), self.fleet_routes, maxsize=64, loop=loop,
            route_of=self._fleet_route, max_bytes=FLEET_STATE_MAX_BYTES + STATE_MAX_BYTES, remote_only=True)

    def _fleet_route(self, key: str, data: bytes) -> Any:
        """Zenoh thread: a fleet state sample's gate is that of its first state for a drone
        served here whose MAC verifies; none authentic: refused (``state_forged``); no drone
        of ours in it: unknown."""
        try:
            entries = open_states(data)
        except ProtocolError:
            return self._fleet_forged
        for did, blob in entries:
            codec = self.codecs.get(did)
            if codec is not None:
                return self.fleet_routes[did] if codec.verify(blob) else self._fleet_forged
        return None

    def publish(self, st: StationState) -> None:
        """One drone's state on its own key (the former form, one sample per drone)."""
        codec = self.codecs.get(st.drone)
        if codec is None:
            return
        try:
            pub = self.pubs.get(st.drone)
            if pub is None:
                from protocol.zenoh_transport import command_publisher

                pub = self.pubs[st.drone] = command_publisher(self._session, state_key(self._prefix, st.drone), None)
            pub.put(codec.encode(st))
            self.published += 1
            self.samples += 1
        except Exception:  # noqa: BLE001 - a failed put is counted, never fatal
            self.publish_errors += 1

    def publish_all(self, states: Iterable[StationState]) -> None:
        """Every drone's state of this tick in one fleet state sample (or a few, each below
        FLEET_STATE_MAX_BYTES)."""
        entries = []
        codecs = self.codecs
        for st in states:
            codec = codecs.get(st.drone)
            if codec is not None:
                entries.append((st.drone, codec.encode(st)))
        if not entries:
            return
        try:
            for data in pack_states(entries):
                self.fleet_pub.put(data)
                self.samples += 1
            self.published += len(entries)
        except Exception:  # noqa: BLE001 - a failed put is counted, never fatal
            self.publish_errors += 1

    def drain(self) -> list[tuple[float, StationState]]:
        """The authentic, fresh state samples received since the last call (decoded here):
        per-drone samples, then every state of the fleet samples, in arrival order."""
        out: list[tuple[float, StationState]] = []
        for r in self.sub.drain():
            did = self._did_of.get(r.key)
            if did is None:
                continue
            try:
                out.append((r.t_rx, self.codecs[did].decode(r.payload)))
            except ProtocolError:
                pass  # counted in codec.stats
        if self.fleet_sub is None:
            return out
        codecs = self.codecs
        for r in self.fleet_sub.drain():
            try:
                entries = open_states(r.payload)
            except ProtocolError:  # checked in the callback already
                continue
            for did, blob in entries:
                codec = codecs.get(did)
                if codec is None:
                    self.entries_unknown += 1
                    continue
                try:
                    out.append((r.t_rx, codec.decode(blob)))
                except ProtocolError:
                    pass  # counted in codec.stats
        return out

    def refused(self) -> dict[str, int]:
        """What was refused, summed over drones (callback + decoder)."""
        out = {"state_forged": self._fleet_forged.refused, "state_oversize": 0, "state_replayed": 0,
               "state_malformed": 0,
               # oversize before any route, or a drone this station does not serve
               "state_unknown": (int(self.sub.unknown) if self.sub is not None else 0)
               + (int(self.fleet_sub.unknown) if self.fleet_sub is not None else 0) + self.entries_unknown}
        for key, r in self.routes.items():
            out["state_forged"] += r.refused
            out["state_oversize"] += r.oversize
            st = self.codecs[self._did_of[key]].stats
            out["state_replayed"] += st.replayed
            out["state_malformed"] += st.malformed
        return out

    def close(self) -> None:
        for sub in (self.sub, self.fleet_sub):
            if sub is not None:
                sub.close()
        self.sub = self.fleet_sub = None
        for p in (*self.pubs.values(), self.fleet_pub):
            try:
                p.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        self.pubs.clear()


def withdraw(transport: Any) -> None:
    """A standby serves no operator request and shows no liveliness token: undeclare both
    on a :class:`groundstation.transport.ZenohStationTransport` (its pending ``next_query``
    then returns None)."""
    q = getattr(transport, "_queryable", None)
    if q is not None:
        q.close()
        transport._queryable = None
    for tok in getattr(transport, "_tokens", []):
        try:
            tok.undeclare()
        except Exception:  # noqa: BLE001 - withdrawing anyway
            pass
    if hasattr(transport, "_tokens"):
        transport._tokens.clear()


def reinstate(transport: Any, drones: Iterable[str], loop: asyncio.AbstractEventLoop) -> None:
    """The active station's queryable and liveliness tokens, declared again (a takeover)."""
    from groundstation.transport import QUERY_MAX_BYTES
    from protocol.zenoh_transport import AsyncQueryable, declare_token

    session = getattr(transport, "session", None)
    if session is None or getattr(transport, "_queryable", None) is not None:
        return
    prefix = transport.prefix
    for did in drones:
        transport._tokens.append(declare_token(session, KeySpace(did, prefix).liveliness("ground")))
    transport._queryable = AsyncQueryable(session, f"{prefix}/*/ctl", loop=loop, max_bytes=QUERY_MAX_BYTES)
