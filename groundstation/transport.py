"""How the daemon's bytes come and go: zenoh in deployment, memory in the lab and in tests.

The daemon (:mod:`groundstation.daemon`) only sees :class:`StationTransport`: drain the
samples received per drone, put command/telemetry bytes, answer operator queries. Two
implementations:

* :class:`ZenohStationTransport`: the zenoh session of ``groundstation run`` (callbacks hand
  samples to the loop through the protocol's bounded bridges; nothing is decoded there);
* :class:`MemoryStationTransport`: plain queues, filled and emptied by whoever drives it (the
  virtual-time lab :mod:`experiments.vdaemon`, unit tests).
"""

from __future__ import annotations

import asyncio
from collections import deque
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any, Protocol

from protocol.keys import KeySpace


@dataclass(frozen=True, slots=True)
class Sample:
    """A received payload and its reception time on the daemon's clock (s)."""

    t_rx: float
    payload: bytes
    key: str = ""
    """The key it came on, where it matters (fleet mocap frames: one key per fleet)."""


@dataclass(slots=True)
class Inputs:
    """Everything received since the last drain, drained once per tick: per drone (in
    arrival order) mocap and drone telemetry, and the fleet mocap frames (each carrying the
    bodies of many drones, :func:`protocol.auth.open_fleet_mocap`)."""

    mocap: dict[str, list[Sample]] = field(default_factory=dict)
    telemetry: dict[str, list[Sample]] = field(default_factory=dict)
    fleet_mocap: list[Sample] = field(default_factory=list)


class Query(Protocol):
    """An operator query: its key expression, payload, and one reply."""

    @property
    def key(self) -> str: ...

    @property
    def payload(self) -> bytes: ...

    def reply(self, payload: bytes) -> None:
        """Send the one reply (and finish the query)."""
        ...

    def drop(self) -> None:
        """Finish the query without a reply."""
        ...


def forwarded_key(ks: KeySpace) -> str:
    """Where the station re-publishes the drone telemetry it receives, unchanged:
    ``<prefix>/<id>/telemetry/forwarded/drone``. In peer mode zenoh peers do not route
    between other peers, so a client connected to the station (the CLI, a script) would not
    see the drone's own ``telemetry/drone`` samples otherwise."""
    return f"{ks.root}/telemetry/forwarded/drone"


class StationTransport(Protocol):
    async def open(self, drones: Iterable[str], zenoh_mocap: Iterable[str]) -> None:
        """Start serving ``drones``; subscribe to mocap on the network for ``zenoh_mocap``."""
        ...

    def drain_inputs(self) -> Inputs:
        """Everything received since the last call (the daemon calls it once per tick)."""
        ...

    def put_command(self, drone: str, data: bytes) -> None: ...

    def put_telemetry(self, drone: str, data: bytes) -> None: ...

    def forward_telemetry(self, drone: str, data: bytes) -> None: ...

    def command_path(self, drone: str) -> str:
        """How this drone's commands travel now (for status)."""
        ...

    async def next_query(self) -> Query | None:
        """The next operator query, or None once the transport is closed."""
        ...

    def close(self) -> None: ...


# ------------------------------------------------------------------------------------------
# zenoh
# ------------------------------------------------------------------------------------------


class _ZenohQuery:
    __slots__ = ("_q", "key", "payload")

    def __init__(self, q: Any) -> None:
        self._q = q
        self.key = str(q.key_expr)
        self.payload = q.payload.to_bytes() if q.payload is not None else b""

    def reply(self, payload: bytes) -> None:
        from protocol.zenoh_transport import encoding_of

        try:
            self._q.reply(self._q.key_expr, payload, encoding=encoding_of("OperatorReply"))
        finally:
            self._q.drop()

    def drop(self) -> None:
        self._q.drop()


QUERY_MAX_BYTES = 16384
"""Operator queries with a longer payload are finalised unanswered, never queued."""
MOCAP_RATE_MAX = 1000.0
"""Authentic mocap samples per second let through per drone (token bucket, burst 240): the
emulator sends 120/s; more is a compromised or broken sender (``mocap_rate_limited``)."""
TELEMETRY_RATE_MAX = 200.0
"""Authentic drone telemetry samples per second let through per drone (burst 100)."""
FLEET_CMD_HOLD = 1.0
"""Seconds a drone stays a fleet member for the batched commands after its last authentic
body in that fleet's mocap frames (then its commands go on its own key again)."""


class ZenohStationTransport:
    """The daemon's zenoh session: per drone a command publisher (best effort, express),
    telemetry publishers, bounded subscribers for mocap and drone telemetry, a liveliness
    token; one queryable ``<prefix>/*/ctl`` for operator requests. With ``command_udp``
    (host, port) and the drones' keys, commands go as UDP datagrams to every drone that said
    hello there (:mod:`protocol.command_udp`), over zenoh to the others. ``batch_commands``
    (default on): the commands of one tick for the members of one emulator fleet (drones
    ``<fleet-id>-NNN`` whose authentic bodies came in that fleet's mocap frames within
    FLEET_CMD_HOLD s, :meth:`note_fleet_member`) go as one sample on
    ``<prefix>/fleet/<fleet-id>/cmd`` (:func:`protocol.auth.pack_fleet_commands`, each
    command sealed for its drone as alone) instead of one per drone; any other drone's on
    its own key. ``mode`` (peer or
    client) and ``zenoh_config`` (a json5 file, "" none) go to
    :func:`protocol.zenoh_transport.open_session`. Every sample declares its encoding
    (:func:`protocol.zenoh_transport.encoding_of`)."""

    def __init__(self, *, listen: Iterable[str], connect: Iterable[str], prefix: str = "mambo",
                 command_udp: tuple[str, int] | None = None, keys: dict[str, bytes] | None = None,
                 mode: str = "peer", zenoh_config: str = "", batch_commands: bool = True) -> None:
        self.batch_commands = batch_commands
        self.members: dict[str, tuple[str, float]] = {}
        """Drone id -> (fleet id, daemon time of its last authentic fleet mocap body)."""
        self.batches = 0
        """Fleet command samples put."""
        self.listen = tuple(listen)
        self.connect = tuple(connect)
        self.mode = mode
        self.zenoh_config = zenoh_config
        self.prefix = prefix
        self.command_udp = command_udp
        self.keys = dict(keys or {})
        self.udp: Any = None
        """The StationCommandSocket once open (None: zenoh only)."""
        self.udp_error = ""
        self.zenoh_commands: dict[str, int] = {}
        self.session: Any = None
        self._pubs: dict[tuple[str, str], Any] = {}
        self._subs: dict[str, Any] = {}
        self._key_of: dict[str, str] = {}
        self._routes: dict[tuple[str, str], Any] = {}
        """(input, drone id) -> its Route (for ``input_stats``)."""
        """Sample key -> drone id (mocap and telemetry of the drones served)."""
        self._fleet_routes: dict[str, Any] = {}
        self._fleet_verify: dict[str, Callable[[bytes], bool]] = {}
        from protocol.zenoh_transport import Route

        self._fleet_forged = Route("fleet", accept=lambda _d: False)
        """Where fleet frames without one authentic body of ours are counted (``refused``)."""
        self._tokens: list[Any] = []
        self._queryable: Any = None

    async def open(self, drones: Iterable[str], zenoh_mocap: Iterable[str]) -> None:
        drones = list(drones)
        if self.command_udp is not None:
            from protocol.command_udp import StationCommandSocket

            udp = StationCommandSocket({d: self.keys[d] for d in drones if d in self.keys})
            try:
                await udp.open(*self.command_udp)
                self.udp = udp
            except OSError as exc:  # e.g. the port is taken: commands over zenoh only
                self.udp_error = f"{self.command_udp[0]}:{self.command_udp[1]}: {exc.strerror or exc}"
        from protocol.auth import (
            FLEET_MOCAP_MAX_BYTES,
            SEAL_MAX_BYTES,
            SealCodec,
            fleet_counter,
            seal_counter,
        )
        from protocol.messages import DroneTelemetry, MocapFrame
        from protocol.wire import compact_telemetry_prefix, wire_prefix
        from protocol.zenoh_transport import (
            AsyncQueryable,
            Route,
            RoutedSubscriber,
            command_publisher,
            declare_token,
            encoding_of,
            open_session,
            telemetry_publisher,
        )

        mocap = set(zenoh_mocap)
        tel_routes: dict[str, Route] = {}
        moc_routes: dict[str, Route] = {}
        self.session = open_session(listen=list(self.listen), connect=list(self.connect),
                                    mode=self.mode, config_file=self.zenoh_config or None)
        loop = asyncio.get_running_loop()
        for did in drones:
            ks = KeySpace(did, self.prefix)
            self._pubs[did, "cmd"] = command_publisher(self.session, ks.cmd, encoding_of("Command"))
            self._pubs[did, "tel"] = telemetry_publisher(self.session, ks.telemetry_station,
                                                         encoding_of("StationTelemetry"))
            self._pubs[did, "fwd"] = telemetry_publisher(self.session, forwarded_key(ks),
                                                         encoding_of("DroneTelemetry"))
            # flood resistance: oversize samples and forgeries never reach the queues
            key = self.keys.get(did)
            # issue 12: past the MAC, a per-source gate (one authentic source per sealed key):
            # counters must grow (replayed authentic samples take no queue slot) and a token
            # bucket caps the rate well above the nominal one (mocap 120 Hz, telemetry 20 Hz)
            ctr = seal_counter if key else None
            tel_routes[ks.telemetry_drone] = Route(
                did, max_bytes=SEAL_MAX_BYTES[DroneTelemetry],
                accept=SealCodec(DroneTelemetry, did, key).verify if key else None,
                counter=ctr, rate=TELEMETRY_RATE_MAX if key else 0.0, burst=100.0,
                prefix=(wire_prefix(DroneTelemetry), compact_telemetry_prefix()) if key else b"")
            self._key_of[ks.telemetry_drone] = did
            self._routes["tel", did] = tel_routes[ks.telemetry_drone]
            if did in mocap:
                moc_codec = SealCodec(MocapFrame, did, key) if key else None
                moc_routes[ks.mocap] = Route(
                    did, max_bytes=SEAL_MAX_BYTES[MocapFrame],
                    accept=moc_codec.verify if moc_codec else None,
                    counter=ctr, rate=MOCAP_RATE_MAX if key else 0.0, burst=240.0,
                    prefix=wire_prefix(MocapFrame) if key else b"")
                self._key_of[ks.mocap] = did
                self._routes["mocap", did] = moc_routes[ks.mocap]
                if moc_codec is not None:  # the drone's bodies in fleet frames: their own gate
                    self._fleet_routes[did] = Route(did, counter=fleet_counter, rate=MOCAP_RATE_MAX,
                                                    burst=240.0)
                    self._fleet_verify[did] = moc_codec.verify
                    self._routes["fleet", did] = self._fleet_routes[did]
            self._tokens.append(declare_token(self.session, ks.liveliness("ground")))
        # one wildcard subscriber per input (one zenoh callback thread each, drained once
        # per tick), not one per drone and input
        self._subs["tel"] = RoutedSubscriber(self.session, f"{self.prefix}/*/telemetry/drone", tel_routes,
                                             maxsize=64 * max(1, len(tel_routes)), loop=loop)
        if moc_routes:
            self._subs["mocap"] = RoutedSubscriber(self.session, f"{self.prefix}/*/mocap", moc_routes,
                                                   maxsize=256 * len(moc_routes), loop=loop)
        if self._fleet_routes:
            self._subs["fleet"] = RoutedSubscriber(
                self.session, f"{self.prefix}/fleet/*/mocap", self._fleet_routes,
                maxsize=256, loop=loop, route_of=self._fleet_route, max_bytes=FLEET_MOCAP_MAX_BYTES)
        self._queryable = AsyncQueryable(self.session, f"{self.prefix}/*/ctl", loop=loop,
                                         max_bytes=QUERY_MAX_BYTES)

    def _fleet_route(self, key: str, data: bytes) -> Any:
        """Zenoh thread: the gate of a fleet mocap frame is that of the first body for a drone
        of ours whose MAC verifies (an authentic sender holding that drone's key); a frame
        without one is refused (``fleet_mocap_forged``), one with no drone of ours is unknown."""
        from mambo.errors import ProtocolError
        from protocol.auth import fleet_mocap_prefix, open_fleet_mocap

        if not data.startswith(fleet_mocap_prefix()):
            return self._fleet_forged
        try:
            bodies = open_fleet_mocap(data)
        except ProtocolError:
            return self._fleet_forged
        routes = self._fleet_routes
        for did, body in bodies:
            r = routes.get(did)
            if r is not None:
                return r if self._fleet_verify[did](body) else self._fleet_forged
        return None

    def input_stats(self, drone: str) -> dict[str, int]:
        """What the zenoh callbacks refused for ``drone`` before queueing (for status):
        ``<input>_oversize``, ``<input>_forged`` (bad length or MAC), ``<input>_dropped``
        (pushed out of the full queue), ``<input>_stale``, ``<input>_rate_limited``; for the
        fleet mocap frames (``fleet_mocap_*``) this drone's gate, and the frames refused as
        forged or carrying no drone of ours (``fleet_mocap_forged``, ``fleet_mocap_unknown``)."""
        out: dict[str, int] = {}
        for what, name in (("tel", "telemetry"), ("mocap", "mocap"), ("fleet", "fleet_mocap")):
            sub = self._subs.get(what)
            if sub is None:
                continue
            r = self._routes.get((what, drone))
            if r is None:
                continue
            out[f"{name}_oversize"] = r.oversize
            out[f"{name}_forged"] = r.refused
            out[f"{name}_dropped"] = r.dropped
            out[f"{name}_stale"] = r.stale
            out[f"{name}_rate_limited"] = r.rate_limited
            if what == "fleet":
                out["fleet_mocap_forged"] = self._fleet_forged.refused
                out["fleet_mocap_unknown"] = sub.unknown
        if self._queryable is not None:
            out["requests_oversize"] = self._queryable.oversize
            out["requests_dropped"] = self._queryable.dropped
        return out

    def drain_inputs(self) -> Inputs:
        out = Inputs()
        key_of = self._key_of
        for what, into in (("mocap", out.mocap), ("tel", out.telemetry)):
            sub = self._subs.get(what)
            if sub is None:
                continue
            for r in sub.drain():
                did = key_of.get(r.key)
                if did is not None:
                    into.setdefault(did, []).append(Sample(r.t_rx, r.payload))
        sub = self._subs.get("fleet")
        if sub is not None:
            out.fleet_mocap = [Sample(r.t_rx, r.payload, r.key) for r in sub.drain()]
        return out

    def put_command(self, drone: str, data: bytes) -> None:
        if self.udp is not None and self.udp.send(drone, data):
            return
        self.zenoh_commands[drone] = self.zenoh_commands.get(drone, 0) + 1
        self._pubs[drone, "cmd"].put(data)

    def note_fleet_member(self, drone: str, key: str, t_rx: float) -> None:
        """An authentic body of ``drone`` came in the fleet mocap frame on ``key``
        (``<prefix>/fleet/<fleet-id>/mocap``) at ``t_rx``: its commands may go in that
        fleet's batch (when its id is ``<fleet-id>-NNN``)."""
        m = self.members.get(drone)
        if m is not None:
            self.members[drone] = (m[0], t_rx)
            return
        from protocol.keys import fleet_of

        parts = key.split("/")
        fid = parts[-2] if len(parts) >= 3 else ""
        if fid and fleet_of(drone) == fid:
            self.members[drone] = (fid, t_rx)

    def put_commands(self, items: list[tuple[str, bytes]], now: float) -> list[tuple[str, Exception]]:
        """The commands of one tick: UDP where the drone's hellos are fresh, one sample per
        fleet for its members (``batch_commands``), the others on their own keys. Returns the
        (drone, error) of every command that could not be put (never raises)."""
        failed: list[tuple[str, Exception]] = []
        groups: dict[str, list[tuple[str, bytes]]] = {}
        members, hold, udp = self.members, FLEET_CMD_HOLD, self.udp
        zc = self.zenoh_commands
        for did, data in items:
            try:
                if udp is not None and udp.send(did, data):
                    continue
                zc[did] = zc.get(did, 0) + 1
                m = members.get(did) if self.batch_commands else None
                if m is not None and now - m[1] <= hold:
                    groups.setdefault(m[0], []).append((did, data))
                else:
                    self._pubs[did, "cmd"].put(data)
            except Exception as exc:  # noqa: BLE001 - transport errors: counted, never fatal
                failed.append((did, exc))
        if groups:
            from protocol.auth import pack_fleet_commands

            for fid, entries in groups.items():
                try:
                    pub = self._pubs.get((fid, "fleet-cmd"))
                    if pub is None:
                        from protocol.keys import fleet_cmd_key
                        from protocol.zenoh_transport import command_publisher, encoding_of

                        pub = self._pubs[fid, "fleet-cmd"] = command_publisher(
                            self.session, fleet_cmd_key(self.prefix, fid), encoding_of("FleetCommands"))
                    for data in pack_fleet_commands(entries):
                        pub.put(data)
                        self.batches += 1
                except Exception as exc:  # noqa: BLE001 - counted for every drone of the batch
                    failed.extend((did, exc) for did, _d in entries)
        return failed

    def command_path(self, drone: str) -> str:
        """``udp host:port`` while the drone's hellos are fresh, ``zenoh fleet <id>`` while
        its commands go in its fleet's batch, else ``zenoh``."""
        addr = self.udp.target(drone) if self.udp is not None else None
        if addr:
            return f"udp {addr[0]}:{addr[1]}"
        m = self.members.get(drone) if self.batch_commands else None
        return f"zenoh fleet {m[0]}" if m is not None else "zenoh"

    def put_telemetry(self, drone: str, data: bytes) -> None:
        self._pubs[drone, "tel"].put(data)

    def forward_telemetry(self, drone: str, data: bytes) -> None:
        self._pubs[drone, "fwd"].put(data)

    async def next_query(self) -> Query | None:
        if self._queryable is None:
            return None
        try:
            q = await self._queryable.get()
        except StopAsyncIteration:
            return None
        return _ZenohQuery(q)

    def close(self) -> None:
        if self.udp is not None:
            self.udp.close()
        for sub in self._subs.values():
            sub.close()
        for obj in (*self._pubs.values(), *self._tokens):
            try:
                obj.undeclare()
            except Exception:  # noqa: BLE001 - closing anyway
                pass
        if self._queryable is not None:
            self._queryable.close()
        if self.session is not None:
            self.session.close()
        self._subs.clear()
        self._pubs.clear()
        self._tokens.clear()


# ------------------------------------------------------------------------------------------
# memory
# ------------------------------------------------------------------------------------------


@dataclass(slots=True)
class MemoryQuery:
    """A query in memory: ``reply`` hands the payload to ``on_reply``."""

    key: str
    payload: bytes
    on_reply: Callable[[bytes | None], None] = field(default=lambda _p: None)

    def reply(self, payload: bytes) -> None:
        self.on_reply(payload)

    def drop(self) -> None:
        self.on_reply(None)


class MemoryStationTransport:
    """Queues instead of a network. The driver pushes with :meth:`push_mocap`,
    :meth:`push_telemetry`, :meth:`submit` and reads what the daemon sent from ``sent``
    (or gets it through the ``on_*`` callbacks, e.g. straight into an emulated drone)."""

    def __init__(
        self,
        *,
        on_command: Callable[[str, bytes], None] | None = None,
        on_telemetry: Callable[[str, bytes], None] | None = None,
        keep: int = 1000,
    ) -> None:
        self.on_command = on_command
        self.on_telemetry = on_telemetry
        self.mocap: dict[str, deque[Sample]] = {}
        self.telemetry: dict[str, deque[Sample]] = {}
        self.fleet_mocap: deque[Sample] = deque(maxlen=256)
        self.sent: dict[str, deque[tuple[str, bytes]]] = {}
        self.keep = keep
        self._queries: asyncio.Queue[MemoryQuery | None] | None = None
        self.closed = False

    async def open(self, drones: Iterable[str], zenoh_mocap: Iterable[str]) -> None:
        for did in drones:
            self.mocap[did] = deque(maxlen=256)
            self.telemetry[did] = deque(maxlen=64)
            self.sent[did] = deque(maxlen=self.keep)
        self._queries = asyncio.Queue()

    # driver side
    def push_mocap(self, drone: str, t_rx: float, payload: bytes) -> None:
        self.mocap[drone].append(Sample(t_rx, payload))

    def push_telemetry(self, drone: str, t_rx: float, payload: bytes) -> None:
        self.telemetry[drone].append(Sample(t_rx, payload))

    def submit(self, query: MemoryQuery) -> None:
        assert self._queries is not None, "transport not open"
        self._queries.put_nowait(query)

    def push_fleet_mocap(self, t_rx: float, payload: bytes) -> None:
        self.fleet_mocap.append(Sample(t_rx, payload))

    # daemon side
    def drain_inputs(self) -> Inputs:
        out = Inputs()
        for src, into in ((self.mocap, out.mocap), (self.telemetry, out.telemetry)):
            for did, q in src.items():
                if q:
                    into[did] = list(q)
                    q.clear()
        if self.fleet_mocap:
            out.fleet_mocap = list(self.fleet_mocap)
            self.fleet_mocap.clear()
        return out

    def command_path(self, drone: str) -> str:
        return "memory"

    def put_command(self, drone: str, data: bytes) -> None:
        self.sent[drone].append(("cmd", data))
        if self.on_command is not None:
            self.on_command(drone, data)

    def put_telemetry(self, drone: str, data: bytes) -> None:
        self.sent[drone].append(("tel", data))
        if self.on_telemetry is not None:
            self.on_telemetry(drone, data)

    def forward_telemetry(self, drone: str, data: bytes) -> None:
        self.sent[drone].append(("fwd", data))

    async def next_query(self) -> Query | None:
        if self._queries is None:
            return None
        return await self._queries.get()

    def close(self) -> None:
        self.closed = True
        if self._queries is not None:
            self._queries.put_nowait(None)
