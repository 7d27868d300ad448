"""The station node: everything the ground station does for its drones, without I/O.

:class:`StationNode` is one drone's unit; :class:`StationCore` holds every node and the
station-wide loop health. Inputs are drained samples (bytes as they came off the network,
or already decoded frames), operator requests and ``now``; outputs are the command bytes,
the station telemetry (and its encoded payload when due), recording items and typed events
(:mod:`groundstation.events`). The wall-time daemon (:mod:`groundstation.daemon`) and the
lab's virtual-time loops (``experiments``) both drive this, so neither of them holds tick
logic: a shell only moves bytes and writes logs.

Per tick of a node (:meth:`StationNode.tick`): the control core
:class:`groundstation.station.DroneStation` (mocap tier, modes, outer loop + FSP, command
encoding), telemetry every ``telemetry_every`` ticks, the health monitor
(:class:`groundstation.health.Health`), recording items when ``record`` is on, and the
events of the tick. Bad remote input is counted and reported as throttled
:class:`~groundstation.events.BadInput` events, never raised.
"""

from __future__ import annotations

import itertools
import math
import traceback
from collections import deque
from collections.abc import Iterable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from groundstation.config import DroneConfig, HealthConfig
from groundstation.events import (
    BadInput,
    Event,
    HealthCleared,
    HealthWarning,
    InternalError,
    OperatorHandled,
    SeparationAlarm,
)
from groundstation.formation import SeparationMonitor, path_distance
from groundstation.health import Health
from groundstation.mocap_filter import MocapTier
from groundstation.references import Scenario
from groundstation.station import (
    FLYING,
    DroneStation,
    FspChoice,
    TelValues,
    drone_line,
    station_line,
    telemetry_of,
)
from mambo.errors import AuthError, ConfigError, MamboError, ProtocolError, SafetyError
from mambo.frozen import maker
from protocol.auth import CommandCodec, FleetFrame, OperatorCodec, SealCodec, request_refusal
from protocol.messages import (
    DroneTelemetry,
    FrozenDict,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
    StationTelemetry,
)
from protocol.vocab import Op, StationMode

if TYPE_CHECKING:
    from groundstation.standby import StationState
    from mambo.design.outer_lqr import OuterDesign
from protocol.wire import encode_message

GUARD_DT = 0.1
"""Sampling step (s) of the timed scenario check of the separation guard (at 0.5 m/s the
sampled minimum is at most ~2.5 cm above the true one)."""
SEPARATION_HORIZON = 1.0
"""Look-ahead (s) of the measured-separation guard: two drones predicted to come closer than
``station.min_separation`` within this time are held now. The prediction follows each
drone's own reference, offset by how far the drone is off it now and where its deviation
velocity takes it (:meth:`StationCore._predicted`)."""
DEVIATION_TAU = 0.3
"""Time (s) in which the outer loop takes back a drone's deviation from a playing scenario,
for the guard's prediction: a deviation velocity ``e'`` adds ``e' tau (1 - exp(-h / tau))``
at ``h`` ahead (at most 0.3 s of it), not ``e' h``. At the end of a move at the acceleration
limit a drone lags its reference by ~3 cm and then overshoots it at up to 0.3 m/s for a
few tenths of a second; extrapolated for the whole second, that predicted 0.3 m of
overshoot per pair and held two drones whose plan kept 0.45 m (and, in the 100-drone
tour, 1 332 alarms)."""
GRID_WINDOW = 600
"""Samples (at GUARD_DT: 60 s) of a playing scenario the guard keeps at a time."""
AUTO_START = 2
"""Redundancy of ``"auto"`` before the drone has reported any loss (42 B packets)."""
REPLAY_MAX = 0.4
"""Oldest snapshot (s) whose missed ticks a takeover replays with the last command held
(:meth:`StationNode._replay_held`): below the drone's 0.5 s command watchdog, after which
it levels instead of holding the command."""


def auto_redundancy(loss: float, n_tau: int) -> int:
    """Past commands per packet for a measured loss rate: the smallest k with
    loss^(k+1) <= 1e-3 (a command is lost only when its packet and the k after it are),
    between 1 and min(n_tau, 4) (later copies arrive after the command's play-out time)."""
    hi = max(1, min(4, n_tau))
    if loss <= 0.0:
        return 1
    if loss >= 1.0:
        return hi
    k = math.ceil(math.log(1e-3) / math.log(loss)) - 1
    return max(1, min(hi, k))


LOSS_WINDOW = 10.0
"""Seconds of the drone's jitter-buffer counters that ``"auto"`` redundancy looks at."""

BAD_INPUT_INTERVAL = 5.0
"""Seconds between two BadInput events of the same kind for one drone (counts in between)."""

REFUSED_WHILE_STOPPING = frozenset({Op.TAKEOFF, Op.ARM, Op.GOTO, Op.SCENARIO})


@dataclass(frozen=True, slots=True)
class Record:
    """One item for the recorder: topic, time on the station clock (s), JSON-able fields."""

    topic: str
    t: float
    data: dict[str, Any]


@dataclass(frozen=True, slots=True)
class TickOutput:
    """What one tick of one drone's node produced."""

    drone: str
    command: bytes | None
    """Authenticated command packet to send now (None: nothing to send)."""
    tel_values: TelValues
    """The tick's telemetry values (:attr:`DroneStation.tel_values`): :attr:`telemetry` is
    built from them when asked for (most ticks of a fleet never are)."""
    telemetry_payload: bytes | None
    """Encoded telemetry when due this tick (every ``telemetry_every`` ticks), else None."""
    records: tuple[Record, ...]
    events: tuple[Event, ...]

    @property
    def telemetry(self) -> StationTelemetry:
        """The station telemetry of this tick (:func:`groundstation.station.telemetry_of`)."""
        return telemetry_of(self.tel_values)


_tick_output = maker(TickOutput)
"""``TickOutput(drone, command, tel_values, payload, records, events)`` without the frozen
``__init__`` (:func:`mambo.frozen.maker`: half its cost, the same object; one per drone per tick)."""


def mocap_record(drone: str, t_rx: float, f: MocapFrame) -> Record:
    return Record(f"/mambo/{drone}/mocap", t_rx, {
        "seq": f.seq, "t": f.t, "x": f.x, "y": f.y, "z": f.z,
        "qw": f.qw, "qx": f.qx, "qy": f.qy, "qz": f.qz,
    })


class _Throttle:
    """Counts one kind of bad input and says when to report it (once per interval)."""

    __slots__ = ("total", "since", "last")

    def __init__(self) -> None:
        self.total = 0
        self.since = 0
        self.last = -math.inf

    def hit(self, now: float) -> int | None:
        """Count one; the number since the last report when a report is due now."""
        self.total += 1
        self.since += 1
        if now - self.last >= BAD_INPUT_INTERVAL:
            self.last = now
            n, self.since = self.since, 0
            return n
        return None


class StationNode:
    """One drone's part of the ground station (see the module docstring).

    Parameters
    ----------
    config : DroneConfig
    key : bytes
        The drone's key (commands and operator requests).
    design : OuterDesign
        The outer LQR design (shared by every node; default: designed for ``period``).
    health : HealthConfig
    period : float
        Outer period T_s^o (s), for the health monitor's tau.
    fsp : "auto" | FSPDesign | (FSPDesign, FSPDesign) | None
        As :class:`DroneStation`.
    initial_seq, t0 : as :class:`DroneStation`.
    redundancy : int, optional
        Past commands repeated in each packet (:class:`protocol.auth.CommandCodec`); default:
        the config's ``redundancy`` (``"auto"``: adapted to the loss the drone reports,
        :func:`auto_redundancy`).
    telemetry_every : int
        Encode the station telemetry every this many ticks (1 = every tick, 0 = never).
    record : bool
        Produce recording items.
    """

    def __init__(
        self,
        config: DroneConfig,
        key: bytes,
        design: OuterDesign,
        health: HealthConfig,
        *,
        period: float,
        fsp: FspChoice = "auto",
        initial_seq: int = 0,
        t0: float = 0.0,
        redundancy: int | None = None,
        telemetry_every: int = 1,
        record: bool = False,
    ) -> None:
        self.id = config.id
        self.config = config
        if redundancy is None:
            self.auto_redundancy = config.redundancy == "auto"
            redundancy = AUTO_START if self.auto_redundancy else int(config.redundancy)
        else:
            self.auto_redundancy = False
        self.station = DroneStation(
            config, CommandCodec(config.id, key, redundancy), design, fsp, initial_seq=initial_seq, t0=t0
        )
        self.ops = OperatorCodec(config.id, key)
        self.mocap_codec = SealCodec(MocapFrame, config.id, key)
        self.telemetry_codec = SealCodec(DroneTelemetry, config.id, key)
        """Sealed mocap / drone telemetry (authenticated, fresh counter): the only form
        :meth:`on_mocap_payload` / :meth:`on_telemetry_payload` accept."""
        self.upstream: Mapping[str, int] = {}
        """What the shell's transport refused before queueing (``mocap_forged``,
        ``telemetry_forged``, ...), set by the shell; counted in :meth:`auth_hint`."""
        self.health = Health(health, 1e3 * config.n_tau * period)
        self.telemetry_every = max(0, int(telemetry_every))
        self.telemetry_phase = 0
        """Ticks by which this node's telemetry is shifted (it is due when ``ticks +
        telemetry_phase`` is a multiple of ``telemetry_every``): :class:`StationCore` spreads
        a fleet's nodes over the ticks, so that no tick encodes every drone's at once."""
        self.record = record
        self.bad = {"mocap": _Throttle(), "telemetry": _Throttle(), "request": _Throttle()}
        self.errors = 0
        """Unexpected exceptions in this drone's ingest/tick (counted, first one reported)."""
        self._records: list[Record] = []
        self._events: list[Event] = []
        self._rej: deque[tuple[float, float, float]] = deque()
        self._rej_of: object = None
        """The read-only link mapping (a FrozenDict) ``_rej_vals`` was read from."""
        self._rej_vals: tuple[float, float] | None = None
        self._loss: deque[tuple[float, float, float, float]] = deque()
        self._loss_of: object = None
        """The read-only link mapping (a FrozenDict) ``_loss_vals`` was read from."""
        self._loss_vals: tuple[float, float, float] | None = None

    # -- epoch (fencing token) ---------------------------------------------------------------

    def set_epoch(self, epoch: int) -> None:
        """This station's epoch in every command from now on (:attr:`DroneStation.epoch`)."""
        self.station.epoch = epoch

    # -- counters ----------------------------------------------------------------------------

    def _upstream(self, kind: str) -> int:
        u = self.upstream
        return int(u.get(f"{kind}_forged", 0)) + int(u.get(f"{kind}_oversize", 0))

    @property
    def bad_mocap(self) -> int:
        """Refused mocap samples: here and (as of the last request) by the transport."""
        return self.bad["mocap"].total + self._upstream("mocap")

    @property
    def bad_telemetry(self) -> int:
        return self.bad["telemetry"].total + self._upstream("telemetry")

    @property
    def bad_requests(self) -> int:
        return self.bad["request"].total

    def _bad(self, now: float, kind: str, error: str) -> None:
        th = self.bad[kind]
        n = th.hit(now)
        if n is not None:
            self._events.append(BadInput(now, self.id, kind, n, th.total, error[:200]))

    def _error(self, now: float, where: str, exc: BaseException, *, land: bool) -> None:
        self.errors += 1
        if self.errors == 1:
            tb = "".join(traceback.format_exception(exc))
            self._events.append(InternalError(now, self.id, where, repr(exc)[:200], tb))
        if land:
            try:
                self.station.fail(now, f"internal error in {where}")
            except Exception:  # noqa: BLE001 - nothing more to do
                pass

    # -- inputs ------------------------------------------------------------------------------

    def on_mocap_payload(self, t_rx: float, payload: bytes) -> bool:
        """A mocap sample as received (bytes); True when the gate accepted the frame."""
        try:
            frame = self.mocap_codec.decode(payload)
        except ProtocolError as exc:
            self._bad(t_rx, "mocap", str(exc))
            return False
        return self.on_mocap(t_rx, frame)

    def on_fleet_mocap(self, t_rx: float, frame: FleetFrame, k: int) -> bool:
        """Body ``k`` of a fleet mocap frame (:func:`protocol.auth.parse_fleet_mocap`), this
        drone's: as :meth:`on_mocap_payload` of that body (its own key, freshness and replay
        window: a forged, stale or malformed body is a counted rejection for this drone alone)."""
        try:
            mf = self.mocap_codec.decode_fleet_member(frame, k)
        except ProtocolError as exc:
            self._bad(t_rx, "mocap", str(exc))
            return False
        return self.on_mocap(t_rx, mf)

    def on_mocap(self, t_rx: float, frame: MocapFrame) -> bool:
        """A decoded mocap frame received at ``t_rx`` (zenoh, NatNet or the lab)."""
        try:
            ok = self.station.on_mocap(t_rx, frame)
            if self.record:
                self._records.append(mocap_record(self.id, t_rx, frame))
            return ok
        except Exception as exc:  # noqa: BLE001 - one bad frame never stops the loop
            self.bad["mocap"].total += 1
            self._error(t_rx, "mocap", exc, land=False)
            return False

    def on_telemetry_payload(self, t_rx: float, payload: bytes) -> bool:
        """Drone telemetry as received; True when it was accepted (then the shell may
        forward the same bytes to observers)."""
        try:
            tel = self.telemetry_codec.decode(payload)
        except ProtocolError as exc:
            self._bad(t_rx, "telemetry", str(exc))
            return False
        return self.on_telemetry(t_rx, tel)

    def on_telemetry(self, t_rx: float, tel: DroneTelemetry) -> bool:
        try:
            ok = self.station.on_drone_telemetry(t_rx, tel)
            if ok and self.record:
                self._records.append(Record(f"/mambo/{self.id}/drone", t_rx, drone_line(self.id, tel)))
            return ok
        except Exception as exc:  # noqa: BLE001 - bad remote input is never fatal
            self.bad["telemetry"].total += 1
            self._error(t_rx, "telemetry", exc, land=False)
            return False

    # -- operator requests -------------------------------------------------------------------

    def open_request(self, now: float, payload: bytes) -> OperatorRequest | OperatorReply:
        """Authenticate and decode a request: the request, or the refusal to send back (a
        fixed message: no decoder or exception text goes back to the sender). A refused
        request is reported only through the throttled BadInput events (a flood of forged
        queries writes one line per kind per BAD_INPUT_INTERVAL, not one per query)."""
        try:
            req = self.ops.decode(payload)
            why = request_refusal(req, self.station.epoch, now)
            if why is None:
                return req
            self._bad(now, "request", why[0])
            return OperatorReply(False, why[1], {"by": "groundstation", "code": why[0],
                                                  "epoch": self.station.epoch, "now": now})
        except AuthError as exc:
            self._bad(now, "request", str(exc))
            return self._refusal(now, "?", "auth", "refused: authentication failed (wrong key, or a replayed request)",
                                 event=False)
        except ProtocolError as exc:
            self._bad(now, "request", str(exc))
            return self._refusal(now, "?", "bad_request", "malformed request", event=False)

    def auth_hint(self) -> str:
        """'' unless mocap or drone telemetry came with a bad MAC and none was ever
        accepted: then what was refused and the likely cause (a key mismatch)."""
        out = []
        for kind, codec in (("mocap", self.mocap_codec), ("telemetry", self.telemetry_codec)):
            n = codec.stats.bad_mac + int(self.upstream.get(f"{kind}_forged", 0))
            if n and not codec.stats.accepted:
                out.append(f"{n} {kind} samples")
        if not out:
            return ""
        return f"{' and '.join(out)} refused for a bad MAC, none accepted (key mismatch?)"

    def _refusal(self, now: float, op: str, code: str, message: str, *, event: bool = True) -> OperatorReply:
        if event:
            self._events.append(OperatorHandled(now, self.id, op, False, code, message))
        return OperatorReply(False, message[:256], {"by": "groundstation", "code": code})

    def apply_request(
        self,
        now: float,
        req: OperatorRequest,
        *,
        scenario: Scenario | None = None,
        stopping: bool = False,
        status_extra: Mapping[str, Any] | None = None,
    ) -> OperatorReply:
        """Apply an authenticated request; the reply to send. ``scenario``: what the shell
        resolved for a ``scenario`` request; ``stopping``: the station is shutting down
        (take-off, go-to and scenarios are refused); ``status_extra``: station-wide values
        added to a ``status`` reply (loop statistics)."""
        op = str(req.op)
        if stopping and req.op in REFUSED_WHILE_STOPPING:
            return self._refusal(now, op, "refused", f"{op} refused: the ground station is shutting down")
        try:
            message, data = self.station.operator(now, op, dict(req.args), scenario=scenario)
        except SafetyError as exc:
            hint = self.auth_hint()
            return self._refusal(now, op, "refused", f"{exc}; {hint}" if hint else str(exc))
        except ConfigError as exc:
            return self._refusal(now, op, "bad_request", f"bad argument {exc}")
        except MamboError as exc:
            return self._refusal(now, op, "bad_request", str(exc))
        if req.op == Op.STATUS:
            data = dict(data)
            data.update(status_extra or {})
            data.update({
                "bad_mocap": self.bad_mocap,
                "bad_telemetry": self.bad_telemetry,
                "bad_requests": self.bad_requests,
                "auth": self.auth_hint() or "ok",
                "now": now,
                "errors": self.errors,
                "warnings": "; ".join(self.health.active.values()) or "none",
            })
            if self.health.loss_rate is not None:
                data["loss_rate"] = round(self.health.loss_rate, 4)
        else:
            self._events.append(OperatorHandled(now, self.id, op, True, "ok", message))
        d: dict[str, Any] = {"by": "groundstation", "code": "ok"}
        d.update(scalars(data))
        return OperatorReply(True, message[:256], d)

    # -- the tick ----------------------------------------------------------------------------

    def tick(self, now: float, late: float = 0.0) -> TickOutput:
        """One outer tick at ``now`` (s); ``late``: this tick's lateness (s), for telemetry."""
        st = self.station
        data = st.step(now, late=late)
        vals = st.tel_values
        assert vals is not None
        every = self.telemetry_every
        due = every > 0 and (st.ticks + self.telemetry_phase) % every == 0
        tel = telemetry_of(vals) if due or self.record else None
        payload = encode_message(tel) if due and tel is not None else None
        if self.auto_redundancy:
            p = self._raw_loss(now)
            if p is not None:
                st.codec.history = auto_redundancy(p, self.config.n_tau)
        if self.record and tel is not None:
            self._records.append(Record(f"/mambo/{self.id}/station", now, station_line(self.id, tel)))
        events = self._events
        sev = st.events  # st.take_events(), inline
        if sev:
            events.extend(sev)
            st.events = []
        self._health(now, events, vals[11])
        if self._records:
            records = tuple(self._records)
            self._records.clear()
        else:
            records = ()
        self._events = []
        return _tick_output(self.id, data, vals, payload, records, tuple(events))

    def fail(self, now: float, where: str, exc: BaseException) -> TickOutput | None:
        """An exception escaped :meth:`tick`: counted, reported, the drone lands."""
        self._error(now, where, exc, land=True)
        return None

    def take_events(self) -> list[Event]:
        """Events produced outside a tick (ingest, requests) not yet returned by a tick."""
        ev = self._events
        self._events = []
        return ev

    def _raw_loss(self, now: float) -> float | None:
        """The link's packet loss before redundancy, over the last LOSS_WINDOW s, from the
        drone's jitter-buffer counters: (lost + recovered) / (applied + recovered + lost)
        (a recovered command is one whose own packet was lost). None until measurable."""
        link = self.station.drone_link
        if link is self._loss_of:  # the same read-only mapping as at the previous tick
            got = self._loss_vals
        else:
            vals = [link.get(f"jb_{k}") for k in ("applied", "recovered", "lost")]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
                got = None
            else:
                got = (float(vals[0]), float(vals[1]), float(vals[2]))  # type: ignore[arg-type]
            if type(link) is FrozenDict:
                self._loss_of, self._loss_vals = link, got
        if got is None:
            return None
        a, r, lo = got
        q = self._loss
        if not q or q[-1][0] < now:
            q.append((now, a, r, lo))
        while len(q) > 2 and q[1][0] <= now - LOSS_WINDOW:
            q.popleft()
        da, dr, dl = (q[-1][i] - q[0][i] for i in (1, 2, 3))
        total = da + dr + dl
        if total < 50 or min(da, dr, dl) < 0:
            return None
        return (dl + dr) / total

    def _rejections(self, now: float) -> str:
        """A warning when the drone refused commands of ours over the last health window
        (from its own link statistics), else ''."""
        link = self.station.drone_link
        if link is self._rej_of:  # the same read-only mapping as at the previous tick
            got = self._rej_vals
        else:
            vals = [link.get(k) for k in ("codec_bad_mac", "codec_malformed", "codec_replayed")]
            if not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in vals):
                got = None
            else:
                got = (float(vals[0]), float(sum(vals)))  # type: ignore[arg-type]
            if type(link) is FrozenDict:
                self._rej_of, self._rej_vals = link, got
        if got is None:
            return ""
        bad_mac, total = got
        q = self._rej
        if not q or q[-1][0] < now:
            q.append((now, total, bad_mac))
        while len(q) > 2 and q[1][0] <= now - self.health.cfg.window:
            q.popleft()
        d_total, d_mac = q[-1][1] - q[0][1], q[-1][2] - q[0][2]
        if d_total <= 0:
            return ""
        span = q[-1][0] - q[0][0]
        hint = f" ({int(d_mac)} bad MAC: key mismatch?)" if d_mac > 0 else ""
        return f"the drone refused {int(d_total)} of our commands in {span:.1f} s{hint}"

    def _health(self, now: float, out: list[Event], rate: float | None = None) -> None:
        """The health checks of this tick; ``rate``: the mocap rate at ``now`` when the tick
        has it (its telemetry values), else read here (the same number)."""
        st = self.station
        w = self.health.check(
            now,
            mocap_rate=st.filter.rate(now) if rate is None else rate,
            mocap_seen=st.filter.last is not None,
            flying=st.mode in FLYING,  # st.flying()
            link=st.drone_link,
            drone_age=now - st.drone_t_rx,
        )
        rej = self._rejections(now)
        if rej:
            w["rejected"] = rej
        due, cleared = self.health.due(now, w)
        for k, msg in due.items():
            out.append(HealthWarning(now, self.id, k, msg))
        for k in cleared:
            out.append(HealthCleared(now, self.id, k))


    # -- mirrored state (a standby station, groundstation.standby) ---------------------------

    def snapshot(self, now: float, station: str, epoch: int = 0) -> StationState:
        """This drone's control state (see :meth:`DroneStation.snapshot`)."""
        return self.station.snapshot(now, station, epoch)

    def restore(self, now: float, st: StationState, age: float = 0.0, *, seq_jump: int = 0) -> None:
        """Fly on from another station's snapshot (:meth:`DroneStation.restore`); ValueError
        when it does not fit. The "auto" redundancy goes on adapting from the drone's reports.

        A snapshot older than the stall bound (a takeover: the active station's samples
        stopped ``takeover_after`` ago) continues the mirrored predictor over the ticks
        nobody ran (:meth:`_replay_held`) instead of restarting it from fresh mocap, when
        the drone held the last command meanwhile (within :data:`REPLAY_MAX`) and this
        station's mocap is fresh."""
        self.station.restore(now, st, age, seq_jump=seq_jump)
        self._replay_held(now, st, age)
        self._events.extend(self.station.take_events())

    def _replay_held(self, now: float, st: StationState, age: float) -> int:
        """The ticks between the snapshot and ``now`` that no station ran: the drone's jitter
        buffer held the last command of the old station over them (``on_missing = "hold"``,
        until its watchdog at 0.5 s), so the predictor and the derivative memory advance
        over them with that command held (:meth:`OuterLoop.override`, integrators frozen),
        fed the position measured now carried back at its velocity; the first command of
        this station then continues the old one's trajectory, with the commands in flight
        still in the predictor. Returns the ticks replayed (0: nothing done, the
        restore's resync from fresh mocap stands)."""
        s = self.station
        if not s._resync or age > REPLAY_MAX:
            return 0
        f = s.filter
        if f.last is None or f.tier(now) != MocapTier.FRESH:
            return 0
        lp = st.loop
        if lp.ox is not None and lp.oy is not None:  # the totals sent, compensation included
            theta = lp.ox.u[(lp.ox.i - 1) % len(lp.ox.u)]
            phi = lp.oy.u[(lp.oy.i - 1) % len(lp.oy.u)]
        elif lp.fx is not None and lp.fy is not None:
            theta, phi = lp.fx.u, lp.fy.u
        else:
            return 0  # no predictor: nothing in flight to continue
        n = max(0, round(age / s.period) - 1)
        bx, by = f.bridged(now)
        vx, vy = f.velocity()
        for j in range(n, 0, -1):  # the oldest missed tick first
            back = j * s.period
            s.loop.override(bx - vx * back, by - vy * back, phi, theta, commit=True)
        s._resync = False
        return n

    def shadow(self) -> tuple[tuple[Record, ...], tuple[Event, ...]]:
        """A standby's turn instead of :meth:`tick`: the recording items and events of the
        ingest since the last call (taken, so nothing piles up), no command."""
        records = tuple(self._records)
        self._records.clear()
        events = self._events
        events.extend(self.station.take_events())
        self._events = []
        return records, tuple(events)


class StationCore:
    """Every drone's node plus the loop-wide health: the whole station, pure.

    :meth:`tick` ticks every node in order, each isolated: an exception in one node is
    counted, reported and lands that drone, the others go on.
    """

    def __init__(self, nodes: Iterable[StationNode], health: HealthConfig, *,
                 min_separation: float = 0.0, plan_margin: float = 0.1) -> None:
        self.nodes: dict[str, StationNode] = {n.id: n for n in nodes}
        for i, n in enumerate(self.nodes.values()):  # telemetry spread over the ticks
            n.telemetry_phase = i % n.telemetry_every if n.telemetry_every > 1 else 0
        self.loop_health = Health(health)
        self.min_separation = float(min_separation)
        """Separation guard (m, ``station.min_separation``): two flying drones predicted to
        come closer are both held; 0 disables the guard."""
        self.plan_margin = float(plan_margin)
        """Room (m, ``station.plan_margin``) a go-to, scenario or formation must leave above
        ``min_separation``: a plan accepted at exactly ``min_separation`` would be held by
        the measured guard at the first centimetre of tracking error."""
        self.separation = (SeparationMonitor(self.min_separation)
                           if self.min_separation > 0 and len(self.nodes) > 1 else None)
        self._grids: dict[str, tuple[Scenario, float, int, Any]] = {}
        """Per drone, the part of its playing scenario the guard samples: (scenario, its
        t0 on the station clock, first sample index, samples (k, 3) at GUARD_DT)."""

    @property
    def plan_separation(self) -> float:
        """Distance (m) every plan must keep between two drones: ``min_separation +
        plan_margin`` (0 when the guard is off)."""
        return self.min_separation + self.plan_margin if self.min_separation > 0 else 0.0

    def separation_why(self) -> str:
        """The settings behind a plan refusal, for its message."""
        return (f"station.min_separation {self.min_separation:g} m + station.plan_margin "
                f"{self.plan_margin:g} m")

    def flying(self) -> list[str]:
        return [n.id for n in self.nodes.values() if n.station.flying()]

    def land_all(self, now: float) -> list[str]:
        """Tell every flying drone that is not yet landing to land; their ids."""
        out = []
        for n in self.nodes.values():
            if n.station.flying() and n.station.mode != "landing":
                n.station.operator(now, "land")
                out.append(n.id)
        return out

    # -- the separation guard (groundstation.formation) ------------------------------------

    def _paths(self, now: float) -> tuple[list[str], list[list[tuple[float, float, float]]]]:
        """Every drone's path from now on, as the corner points of its reference: a flying
        drone's reference now and the rest of its scenario; a drone on the ground where it
        is measured (or nothing, without mocap)."""
        ids, paths = [], []
        for did, n in self.nodes.items():
            st = n.station
            if st.flying():
                pts = [st.refs.at(now)]
                sc, t = st.refs.scenario, st.refs.elapsed(now)
                pts += [(p[1], p[2], p[3]) for p in sc.points if p[0] > t]
            elif st.filter.last is not None:
                g = st.filter.last
                pts = [(g.x, g.y, g.z)]
            else:
                continue
            ids.append(did)
            paths.append(pts)
        return ids, paths

    def guard_request(self, now: float, drone: str, op: str, args: Mapping[str, Any],
                      scenario: Scenario | None = None) -> str | None:
        """Why a ``goto`` or ``scenario`` request for ``drone`` is refused by the separation
        guard, or None. The requested path (from the drone's reference now through the
        target or the scenario's points) is checked segment by segment against every other
        drone's path (:meth:`_paths`) at any relative timing: conservative."""
        if self.min_separation <= 0 or op not in (Op.GOTO, Op.SCENARIO) or drone not in self.nodes:
            return None
        st = self.nodes[drone].station
        if not st.flying():
            return None  # refused by the station itself
        start = st.refs.at(now)
        if op == Op.GOTO:
            try:
                x, y = float(args["x"]), float(args["y"])
                z = float(args.get("z", start[2]))
            except (KeyError, TypeError, ValueError):
                return None  # the station names the bad argument
            mine = [start, (x, y, z)]
        elif scenario is not None:
            return self.guard_scenarios(now, {drone: scenario})
        else:
            return None
        ids, paths = self._paths(now)
        worst: tuple[float, str] | None = None
        for other, path in zip(ids, paths, strict=True):
            if other == drone:
                continue
            d = path_distance(mine, path)
            if d < self.plan_separation and (worst is None or d < worst[0]):
                worst = (d, other)
        if worst is None:
            return None
        return (f"{op} refused: the path of drone {drone} comes within {worst[0]:.2f} m of drone "
                f"{worst[1]} ({self.separation_why()})")

    def guard_scenarios(self, now: float, scenarios: Mapping[str, Scenario], *,
                        with_each_other: bool = True) -> str | None:
        """Why starting ``scenarios`` (drone id -> scenario, all from ``now``) is refused by
        the separation guard, or None. Timed: the scenarios are sampled every GUARD_DT on one
        clock and compared with each other and with every other drone's reference at the
        same instants when it plays a scenario too; a drone holding (a go-to target, or on
        the ground) is the segment from where it is measured to its reference, at any timing.
        A fleet's formation move is checked as one request (synchronised moves that are safe
        together but not one at a time). ``with_each_other=False``: the scenarios are not
        compared with each other (the caller did, exactly: one plan's
        :func:`groundstation.formation.check_plan`), only with the other drones.

        Cost: pairs whose sampled paths' bounding boxes are ``min_separation`` apart are not
        compared instant by instant. 100 drones from a 0.8 m grid into a 12 m circle (a 43 s
        move), load 11: ~100 ms (690 ms before the boxes and numpy over the instants), with
        ``with_each_other=False`` nothing to compare when no other drone flies."""
        if self.min_separation <= 0:
            return None
        import numpy as np

        from groundstation.formation import polyline_segment_distance, sample_scenario

        dur = max((sc.duration for sc in scenarios.values()), default=0.0)
        ts = now + np.arange(0.0, dur + GUARD_DT, GUARD_DT)
        mine: dict[str, Any] = {did: sc for did, sc in scenarios.items()
                                if did in self.nodes and self.nodes[did].station.flying()}
        if not mine:
            return None
        timed: dict[str, Any] = {}
        held: dict[str, list[tuple[float, float, float]]] = {}
        for did, n in self.nodes.items():
            if did in mine:
                continue
            st = n.station
            g = st.filter.last
            if st.flying() and len(st.refs.scenario.points) > 1 and not st.refs.done(now):
                timed[did] = sample_scenario(st.refs.scenario, ts - (now - st.refs.elapsed(now)))
            elif st.flying():
                here = (g.x, g.y, g.z) if g is not None else st.refs.at(now)
                held[did] = [here, st.refs.at(now)]
            elif g is not None:
                held[did] = [(g.x, g.y, g.z)]
        if not (with_each_other or timed or held):
            return None
        mine = {did: sample_scenario(sc, ts - now) for did, sc in mine.items()}
        worst: tuple[float, str, str] | None = None
        sep = self.plan_separation
        names = list(mine)
        timed_names = list(timed)
        held_names = list(held)
        # every drone at every instant: the moving ones (m, T, 3), then the others playing
        paths = np.stack([mine[d] for d in names] + [timed[d] for d in timed_names])
        segs = np.array([[h[0], h[-1]] for h in held.values()]).reshape(-1, 2, 3)
        # bounding boxes: a pair whose boxes are sep apart cannot come closer (most pairs of
        # a fleet), only the others are compared instant by instant
        lo = np.concatenate([paths.min(axis=1), segs.min(axis=1)])
        hi = np.concatenate([paths.max(axis=1), segs.max(axis=1)])
        gap = np.maximum(0.0, np.maximum(lo[None, :, :] - hi[:, None, :], lo[:, None, :] - hi[None, :, :]))
        near = np.einsum("ijk,ijk->ij", gap, gap) < sep * sep
        others = names + timed_names
        for k, a in enumerate(names):
            pa = paths[k]
            cand = [j for j in range(k + 1 if with_each_other else len(names), len(others)) if near[k, j]]
            if cand:
                closest = np.min(np.linalg.norm(paths[cand] - pa, axis=2), axis=1)
                i = int(np.argmin(closest))
                d = float(closest[i])
                if d < sep and (worst is None or d < worst[0]):
                    worst = (d, a, others[cand[i]])
            for h, b in enumerate(held_names):
                if not near[k, len(others) + h]:
                    continue
                seg = held[b]
                d = polyline_segment_distance(pa, seg[0], seg[-1])
                if d < sep and (worst is None or d < worst[0]):
                    worst = (d, a, b)
        if worst is None:
            return None
        return (f"scenario refused: drone {worst[1]} comes within {worst[0]:.2f} m of drone "
                f"{worst[2]} ({self.separation_why()})")

    def _predicted(self, now: float) -> tuple[list[str], Any, Any]:
        """Every drone's predicted position over the next SEPARATION_HORIZON, for the guard:
        (ids, paths (n, k, 3) at GUARD_DT steps from now, valid (n,): flying with fresh
        mocap).

        Every drone is predicted along its own reference, plus its deviation from it: ``p(now
        + h) = p + (r(now + h) - r(now)) + e' h_eff(h)``, with ``p`` and the velocity ``v``
        measured (the mocap filter; horizontal), ``r`` the reference, ``e = p - r`` the
        deviation and ``e' = v - v_r`` its rate. While the deviation closes (``e'`` points
        back to the reference) it is extrapolated on a straight line until it would be
        closed, ``t_c = -e.e' / |e'|^2``; beyond that, or when it grows, for
        ``tau (1 - exp(-h / tau))`` (``tau`` = :data:`DEVIATION_TAU`): the outer loop takes
        a deviation back in a few tenths of a second.

        So a drone that follows its plan is predicted on its plan (the plan was checked for
        ``min_separation + plan_margin``); a drone flying to a go-to target (``r`` constant,
        ``e`` the way still to go) on a straight line at its measured velocity, as far as
        the target; a drone leaving its reference (a gust, a fault, the overshoot at the end
        of a move) where the next ~0.3 s take it: at 0.5 m/s 14 cm, more than the 12 cm it
        needs to stop (the delay tau and 2 m/s^2 of braking at the tilt limit)."""
        import numpy as np

        ids = list(self.nodes)
        n = len(ids)
        k = int(round(SEPARATION_HORIZON / GUARD_DT)) + 1
        hs = np.arange(k) * GUARD_DT
        pos = [(0.0, 0.0, 0.0)] * n
        dev = [(0.0, 0.0, 0.0, 0.0)] * n  # e_x, e_y, e'_x, e'_y: horizontal deviation, its rate
        ok = [False] * n
        # the playing ones, interpolated on their grids below all at once: drone, grid window
        # (k + 1, 3) from the sample before now, fraction of a step, step kind, (x, y, vx, vy)
        mv_i: list[int] = []
        mv_w: list[Any] = []
        mv_f: list[float] = []
        mv_step: list[bool] = []
        mv_g: list[tuple[float, float, float, float]] = []
        grids = self._grids
        for i, node in enumerate(self.nodes.values()):  # (ids is list(self.nodes))
            st = node.station
            flt = st.filter
            g = flt.last
            if g is None:
                if grids:
                    grids.pop(ids[i], None)
                continue
            pos[i] = g[2:]  # (g.x, g.y, g.z)
            # st.flying() and flt.tier(now) == FRESH (a frame, so fresh is its age <= fresh_max)
            if not (st.mode in FLYING and now - g.t_arrival <= flt.fresh_max):
                if grids:
                    grids.pop(ids[i], None)
                continue
            did = ids[i]
            ok[i] = True
            vx, vy = flt.velocity()
            refs = st.refs
            sc, el = refs._scenario, now - refs._t0  # refs.scenario, refs.elapsed(now)
            pts = sc.points
            if len(pts) < 2 or el >= pts[-1][0]:  # a point held: r constant (sc.duration)
                if grids:
                    grids.pop(did, None)
                rx, ry, _ = sc.at(el)
                dev[i] = (g.x - rx, g.y - ry, vx, vy)
                continue
            u = el / GUARD_DT
            k0 = int(u)
            c = grids.get(did)
            if (c is None or c[0] is not sc or abs(c[1] - (now - el)) > 1e-6
                    or k0 < c[2] or k0 + k + 1 > c[2] + len(c[3])):
                from groundstation.formation import sample_scenario

                n_s = max(GRID_WINDOW, k + 2)
                c = (sc, now - el, k0, sample_scenario(sc, (k0 + np.arange(n_s)) * GUARD_DT))
                grids[did] = c
            mv_i.append(i)
            mv_w.append(c[3][k0 - c[2]: k0 - c[2] + k + 1])
            mv_f.append(u - k0)
            mv_step.append(sc.kind == "step")
            mv_g.append((g.x, g.y, vx, vy))
        # (np.array of the flattened tuples, np.concatenate of the (k + 1, 3) windows: the
        # same arrays as np.array(pos), np.stack(mv_w), at a third of their cost)
        chain = itertools.chain.from_iterable
        paths = np.repeat(np.fromiter(chain(pos), dtype=float, count=3 * n).reshape(n, 1, 3), k, axis=1)
        devs = np.fromiter(chain(dev), dtype=float, count=4 * n).reshape(n, 4)
        if mv_i:
            # r(now + h) for h in hs, every playing drone at once (elementwise: the same
            # floats as one drone at a time)
            w = np.concatenate(mv_w).reshape(len(mv_w), k + 1, 3)
            f = np.array(mv_f)[:, None, None]
            r = w[:, :-1] * (1.0 - f) + w[:, 1:] * f
            dr = r - r[:, :1]
            paths[mv_i] += dr
            gm = np.array(mv_g)
            vr = dr[:, 1, :2] / GUARD_DT
            vr[np.array(mv_step)] = 0.0
            devs[mv_i] = np.column_stack([gm[:, 0] - r[:, 0, 0], gm[:, 1] - r[:, 0, 1],
                                          gm[:, 2] - vr[:, 0], gm[:, 3] - vr[:, 1]])
        # the deviation e + e' h while it closes (until e' has taken it back to the
        # reference: the closest point along e'), then decaying with DEVIATION_TAU
        ex, ey, dx, dy = devs.T
        num = -(ex * dx + ey * dy)
        den = dx * dx + dy * dy
        t_close = np.where((num > 0.0) & (den > 1e-12), num / np.where(den > 1e-12, den, 1.0), 0.0)
        t_close = np.minimum(t_close, hs[-1])[:, None]
        heff = np.minimum(hs, t_close) + DEVIATION_TAU * -np.expm1(-np.maximum(0.0, hs - t_close) / DEVIATION_TAU)
        paths[:, :, 0] += dx[:, None] * heff
        paths[:, :, 1] += dy[:, None] * heff
        return ids, paths, np.array(ok, dtype=bool)

    def _separation(self, now: float) -> list[Event]:
        """Hold every flying drone predicted too close to another (and say so once)."""
        mon = self.separation
        if mon is None:
            return []
        import numpy as np

        ids, paths, ok = self._predicted(now)
        before = mon.pairs
        mon.step_paths(paths, ok)
        events: list[Event] = []
        for i, j in sorted(mon.pairs - before):
            d = float(np.linalg.norm(paths[i, 0] - paths[j, 0]))
            closest = mon.distance(paths, i, j)
            for a, b in ((i, j), (j, i)):
                st = self.nodes[ids[a]].station
                if st.mode in (StationMode.TAKEOFF, StationMode.FLIGHT):
                    x, y, _ = paths[a, 0]
                    st.refs.goto(float(x), float(y), st.refs.at(now)[2])
                events.append(SeparationAlarm(now, ids[a], ids[b], d, closest))
        return events

    def tick(self, now: float, late: float = 0.0) -> tuple[list[TickOutput], list[Event]]:
        """One tick of every drone: (their outputs, loop-wide events)."""
        sep_events = self._separation(now)
        outs = []
        for n in self.nodes.values():
            try:
                outs.append(n.tick(now, late))
            except Exception as exc:  # noqa: BLE001 - one drone's failure never stops the others
                n.fail(now, "tick", exc)
        w = self.loop_health.check(now, late_ms=1e3 * late)
        due, _ = self.loop_health.due(now, w)
        loop_events: list[Event] = [HealthWarning(now, "station", k, msg) for k, msg in due.items()]
        if len(outs) < len(self.nodes):  # the events of a tick that raised
            ticked = {o.drone for o in outs}
            for did, n in self.nodes.items():
                if did not in ticked:
                    loop_events.extend(n.take_events())
        return outs, sep_events + loop_events



def scalars(d: Mapping[str, Any]) -> dict[str, Any]:
    """Reply data on the wire: scalars only (NaN/inf -> None, other types -> str)."""
    out: dict[str, Any] = {}
    for k, v in d.items():
        if v is None or isinstance(v, (bool, int, str)):
            out[k] = v
        elif isinstance(v, float):
            out[k] = v if math.isfinite(v) else None
        else:
            out[k] = str(v)
    return out
