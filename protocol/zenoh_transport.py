"""Thin zenoh shell: session factory, real-time publishers, asyncio bridges, liveliness.

Rules: zenoh callbacks never block and never call zenoh; they only append the sample to a
bounded drop-oldest deque (under a short lock) and, when no wake-up is pending, wake the
asyncio loop with ``loop.call_soon_threadsafe``. Everything protocol-related (decoding,
authentication, buffering) happens in the pure core on the loop thread.
"""

from __future__ import annotations

import asyncio
import json
import logging
import os
import re
import socket
import threading
import time
from collections import deque
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Generic, Self, TypeVar

import zenoh

from mambo.errors import ConfigError

log = logging.getLogger(__name__)

MAX_MESSAGE_BYTES = 32768
"""zenoh's defragmentation limit on our sessions (``transport/link/rx/max_message_size``,
zenoh's default 1 GiB; a project default, so a config file may set its own): a larger sample
is dropped by zenoh before it is reassembled (the largest message of ours, an operator
request, is <= 16 KiB)."""

DEFAULT_LEASE_MS = 1000
"""Transport lease (ms): a silent peer is declared gone after this; liveliness tokens of a
killed process disappear within about one lease (keep-alives every lease/4)."""


def _endpoints(name: str, eps: Iterable[str] | None) -> list[str]:
    out: list[str] = []
    for e in eps or ():
        if not isinstance(e, str) or "/" not in e:
            raise ConfigError(name, f"endpoint {e!r} must look like 'udp/127.0.0.1:7447'")
        out.append(e)
    return out


MODES = ("peer", "client", "router")
"""Session modes :func:`open_session` accepts (the programs use peer or client; router is for
``groundstation router``)."""

_ZENOH_DEFAULTS: zenoh.Config | None = None


def _zenoh_default(key: str) -> object:
    """zenoh's own default of a config path (``null`` when it depends on the mode)."""
    global _ZENOH_DEFAULTS
    if _ZENOH_DEFAULTS is None:
        _ZENOH_DEFAULTS = zenoh.Config()
    return json.loads(_ZENOH_DEFAULTS.get_json(key))


_SERDE_MESSAGE = re.compile(r'Message \{ msg: "(.*?)", location: (?:Some\(Location \{ line: '
                            r'(\d+), column: (\d+) \}\)|None) \}', re.S)


def error_text(e: Exception) -> str:
    """zenoh's error text on one line, without its Rust source location; a json5 syntax or
    schema error as "line L, column C: what"."""
    text = str(e).strip()
    cut = text.rfind(" at /")
    if cut > 0 and ".rs:" in text[cut:]:
        text = text[:cut].rstrip()
    m = _SERDE_MESSAGE.search(text)
    if m:
        where = f"line {m[2]}, column {m[3]}: " if m[2] else ""
        text = text[:m.start()] + where + m[1] + text[m.end():]
        text = text.replace("JSON error: ", "")
    if "\n" in text:  # a parser's report with a caret: its position and its message
        pos = re.search(r"-->\s*(\d+):(\d+)", text)
        what = [ln.strip()[2:] for ln in text.splitlines() if ln.strip().startswith("= ")]
        if pos and what:
            return f"line {pos[1]}, column {pos[2]}: {'; '.join(what)}"
        text = " ".join(ln.strip() for ln in text.splitlines() if ln.strip())
    return text


def load_config_file(path: str | os.PathLike[str]) -> zenoh.Config:
    """A zenoh json5 (or json/yaml) config file; a ConfigError naming the file otherwise."""
    p = Path(path)
    if not p.is_file():
        raise ConfigError("zenoh_config", f"{p}: no such file")
    try:
        return zenoh.Config.from_file(str(p))
    except zenoh.ZError as e:
        raise ConfigError("zenoh_config", f"{p}: {error_text(e)}") from None


def make_config(
    *,
    listen: Sequence[str] | None = (),
    connect: Sequence[str] | None = (),
    mode: str = "peer",
    scouting: bool = False,
    lease_ms: int = DEFAULT_LEASE_MS,
    extra: Mapping[str, object] | None = None,
    config_file: str | os.PathLike[str] | None = None,
) -> zenoh.Config:
    """A zenoh.Config: explicit endpoints, multicast scouting and gossip off unless asked,
    short lease. ``extra`` maps config paths (e.g. "transport/link/tx/batch_size") to JSON
    values.

    With ``config_file`` (json5, e.g. TLS settings) the file is the base and our settings go
    on top: ``mode`` always; ``listen`` / ``connect`` when given (non-empty; an empty list
    keeps the file's endpoints); the project defaults (no endpoints, multicast scouting and
    gossip off unless ``scouting``, ``lease_ms``, keep-alive lease/4) only where the file
    leaves zenoh's own default; ``extra`` always, last. A missing or malformed file is a
    ConfigError naming it."""
    if mode not in MODES:
        raise ConfigError("mode", f"must be peer, client or router, got {mode!r}")
    if type(lease_ms) is not int or lease_ms < 100:
        raise ConfigError("lease_ms", "must be an int >= 100")
    listen_eps = _endpoints("listen", listen)
    connect_eps = _endpoints("connect", connect)
    if config_file is not None and str(config_file) == "":
        config_file = None
    conf = zenoh.Config() if config_file is None else load_config_file(config_file)
    where = "zenoh" if config_file is None else f"zenoh_config {config_file}"

    def ours(key: str, value: object) -> None:
        """A project default: only where the file leaves zenoh's default."""
        if config_file is None or json.loads(conf.get_json(key)) == _zenoh_default(key):
            conf.insert_json5(key, json.dumps(value))

    try:
        conf.insert_json5("mode", json.dumps(mode))
        for key, eps in (("listen/endpoints", listen_eps), ("connect/endpoints", connect_eps)):
            if eps:
                conf.insert_json5(key, json.dumps(eps))
            else:  # none given: the file's, or none (never zenoh's default tcp/[::]:0)
                ours(key, [])
        if scouting:
            conf.insert_json5("scouting/multicast/enabled", "true")
            conf.insert_json5("scouting/gossip/enabled", "true")
        else:
            ours("scouting/multicast/enabled", False)
            ours("scouting/gossip/enabled", False)
        ours("transport/link/tx/lease", lease_ms)
        ours("transport/link/tx/keep_alive", 4)
        ours("transport/link/rx/max_message_size", MAX_MESSAGE_BYTES)
        # issue 12: no shared memory. With it on (zenoh 1.x default), a peer on the same host
        # negotiates SHM and sends big payloads through its own pool, which the receiver maps
        # and keeps: +19 MiB of RSS per connecting attacker with 64 KiB samples, never given
        # back (measured: 22.4 / 19.3 / 19.3 MiB for three attackers' bursts of 2000; off:
        # 2.2 / 0.9 / 0.0 MiB). Our messages are < 2 kB: SHM buys nothing here.
        ours("transport/shared_memory/enabled", False)
        for k, v in (extra or {}).items():
            conf.insert_json5(k, json.dumps(v))
    except zenoh.ZError as e:
        raise ConfigError(where, error_text(e)) from None
    return conf


def open_session(
    *,
    listen: Sequence[str] | None = (),
    connect: Sequence[str] | None = (),
    mode: str = "peer",
    scouting: bool = False,
    lease_ms: int = DEFAULT_LEASE_MS,
    extra: Mapping[str, object] | None = None,
    config_file: str | os.PathLike[str] | None = None,
) -> zenoh.Session:
    """Open a zenoh session (the caller closes it). See :func:`make_config`; ``mode`` is
    ``peer`` (default), ``client`` (everything through the one router or peer it connects
    to: the mode behind a zenoh router, docs/protocol.md "Deployment") or ``router``."""
    conf = make_config(
        listen=listen, connect=connect, mode=mode, scouting=scouting, lease_ms=lease_ms,
        extra=extra, config_file=config_file,
    )
    try:
        return zenoh.open(conf)
    except zenoh.ZError as e:
        via = f", zenoh_config {config_file}" if config_file else ""
        raise ConfigError(
            "zenoh",
            f"cannot open {mode} session (listen={list(listen or ())}, "
            f"connect={list(connect or ())}{via}): {error_text(e)}",
        ) from None


# ------------------------------------------------------------------------------------------
# declared encodings: what a sample holds, for third-party tools (docs/protocol.md section 4)
# ------------------------------------------------------------------------------------------

MSGPACK = "application/msgpack"
"""The messages of :func:`protocol.wire.encode_message` are one plain msgpack array."""
AUTHENTICATED = "application/octet-stream"
"""Commands and operator requests are ``msgpack body || 8-byte MAC``, mocap frames and drone
telemetry ``msgpack body || counter || MAC`` (sealed): not plain msgpack."""

ENCODINGS: Mapping[str, str] = {
    "Command": f"{AUTHENTICATED};mambo.Command",
    "OperatorRequest": f"{AUTHENTICATED};mambo.OperatorRequest",
    "MocapFrame": f"{AUTHENTICATED};mambo.MocapFrame",
    "FleetMocap": f"{AUTHENTICATED};mambo.FleetMocap",
    "FleetCommands": f"{AUTHENTICATED};mambo.FleetCommands",
    "DroneTelemetry": f"{AUTHENTICATED};mambo.DroneTelemetry",
    "StationTelemetry": f"{MSGPACK};mambo.StationTelemetry",
    "OperatorReply": f"{MSGPACK};mambo.OperatorReply",
}
"""Declared encoding of each message type's samples: ``<format>;mambo.<MessageType>``."""

_ENCODING_CACHE: dict[str, zenoh.Encoding] = {}


def encoding_of(message_type: str) -> zenoh.Encoding:
    """The zenoh.Encoding declared on samples of ``message_type`` (a key of :data:`ENCODINGS`,
    e.g. "StationTelemetry")."""
    enc = _ENCODING_CACHE.get(message_type)
    if enc is None:
        try:
            enc = zenoh.Encoding(ENCODINGS[message_type])
        except KeyError:
            raise ConfigError("encoding", f"unknown message type {message_type!r}: "
                              f"one of {', '.join(ENCODINGS)}") from None
        _ENCODING_CACHE[message_type] = enc
    return enc


def command_publisher(
    session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None
) -> zenoh.Publisher:
    """Publisher for real-time commands: best effort, DROP on congestion, REAL_TIME priority,
    express (no batching). A stale command is worthless: never queue, never retransmit.
    Every sample declares ``encoding`` (default: ``encoding_of("Command")``)."""
    return session.declare_publisher(
        key,
        encoding=encoding if encoding is not None else encoding_of("Command"),
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.REAL_TIME,
        express=True,
        reliability=zenoh.Reliability.BEST_EFFORT,
    )


def telemetry_publisher(
    session: zenoh.Session, key: str, encoding: zenoh.Encoding | None = None
) -> zenoh.Publisher:
    """Publisher for telemetry: best effort, DROP, DATA priority, batched; every sample
    declares ``encoding`` (e.g. ``encoding_of("StationTelemetry")``; None: zenoh's default)."""
    return session.declare_publisher(
        key,
        encoding=encoding,
        congestion_control=zenoh.CongestionControl.DROP,
        priority=zenoh.Priority.DATA,
        reliability=zenoh.Reliability.BEST_EFFORT,
    )


def free_udp_port() -> int:
    """A currently free UDP port on 127.0.0.1 (for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


def free_tcp_port() -> int:
    """A currently free TCP port on 127.0.0.1 (for tests)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        port: int = s.getsockname()[1]
        return port


@dataclass(frozen=True, slots=True)
class Received:
    """One sample handed to asyncio."""

    key: str
    """Key expression of the sample."""
    payload: bytes
    """Payload bytes."""
    t_rx: float
    """time.monotonic() in the zenoh callback thread at reception (s)."""


_T = TypeVar("_T")


class _Bridge(Generic[_T]):
    """Bounded, drop-oldest queue filled thread-safely from zenoh callbacks.

    The zenoh thread appends to a ``deque(maxlen=maxsize)`` under a lock (a full queue
    discards its oldest item, counted in ``dropped``) and schedules a wake-up on the loop with
    ``call_soon_threadsafe`` only when none is pending; the loop side drains the deque. So the
    memory held is at most ``maxsize`` items plus one loop callback, whatever the sample rate
    and however long the loop is blocked (asyncio's own ready queue never grows with it).
    """

    def __init__(self, maxsize: int, loop: asyncio.AbstractEventLoop | None) -> None:
        if maxsize < 1:
            raise ConfigError("maxsize", "must be >= 1")
        self._loop = loop or asyncio.get_running_loop()
        self._q: deque[_T] = deque(maxlen=maxsize)
        self._maxsize = maxsize
        self._lock = threading.Lock()
        self._wake_pending = False
        self._waiter: asyncio.Future[None] | None = None
        self._closed = False
        self.received = 0
        """Items handed over by zenoh (including the dropped ones)."""
        self.dropped = 0
        """Items discarded because the queue was full (oldest first)."""
        self.wakeups = 0
        """Wake-ups scheduled on the loop (``call_soon_threadsafe`` calls), <= received."""
        self.oversize = 0
        """Samples refused in the callback for their size (never queued, not in received)."""
        self.refused = 0
        """Samples refused in the callback by the subscriber's ``accept`` check (never
        queued, not in received)."""

    def _refuse(self, oversize: bool) -> None:  # zenoh thread
        with self._lock:
            if oversize:
                self.oversize += 1
            else:
                self.refused += 1

    def _hand(self, item: _T) -> None:  # zenoh thread: never blocks, never calls zenoh
        with self._lock:
            if self._closed:
                return
            self.received += 1
            if len(self._q) >= self._maxsize:
                self.dropped += 1  # the deque's maxlen discards the oldest on append
                self._dropped_locked(self._q[0])
            self._q.append(item)
            self._accept_locked(item)
            if self._wake_pending:
                return
            self._wake_pending = True
            self.wakeups += 1
        try:
            self._loop.call_soon_threadsafe(self._wake)
        except RuntimeError:  # loop closed: nothing to deliver to (flag stays set)
            pass

    def _accept_locked(self, item: _T) -> None:
        """Hook, zenoh thread, lock held: every item handed over, dropped later or not."""

    def _dropped_locked(self, item: _T) -> None:
        """Hook, zenoh thread, lock held: ``item`` (the oldest) is pushed out of the full queue."""

    def _sync_locked(self) -> None:
        """Hook, loop thread, lock held: apply what ``_accept_locked`` recorded."""

    def _wake(self) -> None:  # loop thread
        with self._lock:
            self._wake_pending = False
            self._sync_locked()
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)

    def get_nowait(self) -> _T:
        """Next item or raise asyncio.QueueEmpty."""
        with self._lock:
            self._sync_locked()
            if not self._q:
                raise asyncio.QueueEmpty
            return self._q.popleft()

    def drain(self) -> list[_T]:
        """All queued items (possibly none)."""
        with self._lock:
            self._sync_locked()
            items = list(self._q)
            self._q.clear()
        return items

    def qsize(self) -> int:
        return len(self._q)

    async def get(self) -> _T:
        while True:
            try:
                return self.get_nowait()
            except asyncio.QueueEmpty:
                pass
            if self._closed:
                raise StopAsyncIteration
            self._waiter = self._loop.create_future()
            try:
                # re-check after publishing the waiter: an item that arrived meanwhile has
                # scheduled (or will schedule) a wake-up, which resolves this future
                if not self._q:
                    await self._waiter
            finally:
                self._waiter = None

    def __aiter__(self) -> Self:
        return self

    async def __anext__(self) -> _T:
        return await self.get()

    def _close(self) -> None:
        with self._lock:
            self._closed = True
        w = self._waiter
        if w is not None and not w.done():
            w.set_result(None)


class AsyncSubscriber(_Bridge[Received]):
    """Subscriber whose samples (:class:`Received`) are consumed from asyncio:
    ``async for r in sub`` or ``await sub.get()``; bounded, drop-oldest (``dropped``).

    Flood resistance, in the callback, before anything is copied or queued: a sample longer
    than ``max_bytes`` (0: no limit) is counted in ``oversize`` and dropped (its payload is
    never copied out of zenoh); ``accept`` (optional, pure and thread-safe, e.g.
    :meth:`protocol.auth.SealCodec.verify`) refuses forgeries (``refused``), so a flood of
    garbage cannot push good samples out of the bounded queue; ``prefix`` (optional, e.g.
    :func:`protocol.wire.wire_prefix`) refuses, before ``accept``, a sample that does not start with the
    bytes every valid one starts with (also counted in ``refused``): the cheapest reject for
    random garbage, whose flood then costs the callback no MAC.

    Authenticated samples, i.e. the one legitimate source of a sealed key (issue 12):
    ``counter`` (optional, e.g. :func:`protocol.auth.seal_counter`) makes the callback
    refuse a sample whose counter does not exceed the highest one it has let through
    (``stale``: replays of recorded authentic samples, which ``accept`` alone cannot tell
    from live ones, never take a queue slot); ``rate``/``burst`` (samples/s, 0: off) is a
    token bucket on what passes ``accept``: above it samples are dropped before queueing
    (``rate_limited``), so not even a sender holding the key floods the loop."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        maxsize: int = 256,
        loop: asyncio.AbstractEventLoop | None = None,
        *,
        max_bytes: int = 0,
        accept: Callable[[bytes], bool] | None = None,
        counter: Callable[[bytes], int] | None = None,
        rate: float = 0.0,
        burst: float = 0.0,
        prefix: bytes = b"",
    ) -> None:
        super().__init__(maxsize, loop)
        self.key = key
        self.max_bytes = max_bytes
        self.prefix = prefix
        self.stale = 0
        """Authentic samples refused in the callback: counter not above the highest let through."""
        self.rate_limited = 0
        """Authentic samples dropped in the callback above ``rate`` (token bucket)."""
        hand, refuse, lock = self._hand, self._refuse, self._lock
        gate = {"hi": -1, "tokens": float(burst or rate), "t": time.monotonic()}
        cap = float(burst or rate)

        def cb(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if max_bytes and len(payload) > max_bytes:
                refuse(True)
                return
            data = payload.to_bytes()
            # the cheapest reject first: random garbage fails the fixed header (~0.5 us)
            # long before a MAC (~5 us) would be computed for it
            if prefix and not data.startswith(prefix):
                refuse(False)
                return
            if accept is not None and not accept(data):
                refuse(False)
                return
            now = time.monotonic()
            if counter is not None or rate > 0.0:
                with lock:
                    if counter is not None:
                        c = counter(data)
                        if c <= gate["hi"]:
                            self.stale += 1
                            return
                    if rate > 0.0:
                        tok = min(cap, gate["tokens"] + (now - gate["t"]) * rate)
                        gate["t"] = now
                        if tok < 1.0:
                            gate["tokens"] = tok
                            self.rate_limited += 1
                            return
                        gate["tokens"] = tok - 1.0
                    if counter is not None:
                        gate["hi"] = c
            hand(Received(str(sample.key_expr), data, now))

        self._sub = session.declare_subscriber(key, cb)

    def close(self) -> None:
        self._close()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass

    def __enter__(self) -> Self:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


@dataclass(slots=True)
class Route:
    """One source of a :class:`RoutedSubscriber` (e.g. one drone's key): the checks of
    :class:`AsyncSubscriber` for that source alone, and its counters (written by the zenoh
    thread under the subscriber's lock; read them from the loop)."""

    name: str
    """Who the samples are for (a drone id); ``Received`` items carry the sample's key."""
    max_bytes: int = 0
    accept: Callable[[bytes], bool] | None = None
    counter: Callable[[bytes], int] | None = None
    rate: float = 0.0
    burst: float = 0.0
    prefix: bytes | tuple[bytes, ...] = b""
    """What every valid sample starts with (or one of several forms)."""
    received: int = 0
    oversize: int = 0
    refused: int = 0
    stale: int = 0
    rate_limited: int = 0
    dropped: int = 0
    hi: int = -1
    tokens: float = -1.0
    t: float = 0.0


class RoutedSubscriber(_Bridge[Received]):
    """One subscriber on a wildcard key (e.g. ``mambo/*/telemetry/drone``) for many sources:
    one zenoh callback thread and one bounded drop-oldest queue, drained once per tick,
    instead of one subscriber (and one Python callback thread) per key. Each sample goes to
    the :class:`Route` ``route_of(key, data)`` returns (default: ``routes[key]``), whose
    checks are :class:`AsyncSubscriber`'s, in the same order (size, prefix, ``accept``,
    ``counter``, token bucket) and counted per route; a sample no route takes is counted in
    ``unknown`` and never queued. ``remote_only``: samples put by this session itself are
    not delivered (zenoh ``Locality.REMOTE``)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        routes: Mapping[str, Route],
        maxsize: int = 256,
        loop: asyncio.AbstractEventLoop | None = None,
        *,
        route_of: Callable[[str, bytes], Route | None] | None = None,
        max_bytes: int = 0,
        remote_only: bool = False,
    ) -> None:
        super().__init__(maxsize, loop)
        self.key = key
        self.routes = dict(routes)
        self.unknown = 0
        """Samples no route took (another drone's key, or refused by ``route_of``)."""
        self._by_key: dict[str, Route] = {}
        hand, lock, get = self._hand, self._lock, self.routes.get
        by_key = self._by_key
        mono = time.monotonic
        for r in self.routes.values():
            r.tokens = float(r.burst or r.rate)

        def cb(sample: zenoh.Sample) -> None:
            payload = sample.payload
            if max_bytes and len(payload) > max_bytes:
                with lock:
                    self.unknown += 1
                return
            k = str(sample.key_expr)
            if route_of is None:
                r = get(k)
                if r is None:
                    with lock:
                        self.unknown += 1
                    return
                if r.max_bytes and len(payload) > r.max_bytes:
                    with lock:
                        r.oversize += 1
                    return
                data = payload.to_bytes()
            else:
                data = payload.to_bytes()
                r = route_of(k, data)
                if r is None:
                    with lock:
                        self.unknown += 1
                    return
            if (r.prefix and not data.startswith(r.prefix)) or (r.accept is not None and not r.accept(data)):
                with lock:
                    r.refused += 1
                return
            now = mono()
            with lock:
                if r.counter is not None:
                    c = r.counter(data)
                    if c <= r.hi:
                        r.stale += 1
                        return
                if r.rate > 0.0:
                    tok = min(r.burst or r.rate, r.tokens + (now - r.t) * r.rate)
                    r.t = now
                    if tok < 1.0:
                        r.tokens = tok
                        r.rate_limited += 1
                        return
                    r.tokens = tok - 1.0
                if r.counter is not None:
                    r.hi = c
                r.received += 1
                by_key[k] = r
            hand(Received(k, data, now))

        if remote_only:  # not this session's own puts (e.g. a station's own mirrored state)
            self._sub = session.declare_subscriber(key, cb, allowed_origin=zenoh.Locality.REMOTE)
        else:
            self._sub = session.declare_subscriber(key, cb)

    def _dropped_locked(self, item: Received) -> None:
        r = self._by_key.get(item.key)
        if r is not None:
            r.dropped += 1

    def close(self) -> None:
        self._close()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


@dataclass(frozen=True, slots=True)
class LivelinessEvent:
    """A liveliness token appeared (alive=True) or disappeared (alive=False)."""

    key: str
    """Key of the token, e.g. mambo/d1/alive/ground."""
    alive: bool
    """True on appearance, False on disappearance."""
    t_rx: float
    """time.monotonic() at reception (s)."""


class LivelinessWatcher(_Bridge[LivelinessEvent]):
    """Watches liveliness tokens matching ``key`` (e.g. KeySpace.liveliness_all), including
    the tokens alive at declaration (history). Items are :class:`LivelinessEvent`;
    ``alive`` is the current set of live keys (updated on the loop thread)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        maxsize: int = 256,
        loop: asyncio.AbstractEventLoop | None = None,
    ) -> None:
        super().__init__(maxsize, loop)
        self.alive: set[str] = set()
        self._pending_alive: dict[str, bool] = {}  # latest state per key, under the lock
        hand = self._hand

        def cb(sample: zenoh.Sample) -> None:
            hand(
                LivelinessEvent(
                    str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT, time.monotonic()
                )
            )

        self._sub = session.liveliness().declare_subscriber(key, cb, history=True)

    def _accept_locked(self, item: LivelinessEvent) -> None:  # zenoh thread, also for items dropped later
        if isinstance(item, LivelinessEvent):
            self._pending_alive[item.key] = item.alive

    def _sync_locked(self) -> None:  # loop thread: `alive` is only ever mutated here
        if self._pending_alive:
            for k, up in self._pending_alive.items():
                (self.alive.add if up else self.alive.discard)(k)
            self._pending_alive.clear()

    def close(self) -> None:
        self._close()
        try:
            self._sub.undeclare()
        except zenoh.ZError:
            pass


def declare_token(session: zenoh.Session, key: str) -> zenoh.LivelinessToken:
    """Declare this process's liveliness token (undeclared on close / process death)."""
    return session.liveliness().declare_token(key)


class AsyncQueryable(_Bridge[zenoh.Query]):
    """Queryable whose queries (zenoh.Query) are consumed from asyncio; the loop replies with
    ``query.reply(query.key_expr, payload)`` and then ``query.drop()``. Queries dropped for a
    full queue are finalised by zenoh (the querier sees no reply); so are queries whose
    payload is longer than ``max_bytes`` (0: no limit; counted in ``oversize``, never
    queued)."""

    def __init__(
        self,
        session: zenoh.Session,
        key: str,
        maxsize: int = 64,
        loop: asyncio.AbstractEventLoop | None = None,
        *,
        max_bytes: int = 0,
    ) -> None:
        super().__init__(maxsize, loop)
        hand, refuse = self._hand, self._refuse

        def cb(query: zenoh.Query) -> None:
            p = query.payload
            if max_bytes and p is not None and len(p) > max_bytes:
                refuse(True)  # the Query goes out of scope here: zenoh finalises it
                return
            hand(query)

        self._qbl = session.declare_queryable(key, cb if max_bytes else self._hand)

    def close(self) -> None:
        self._close()
        for q in self.drain():
            try:
                q.drop()
            except Exception:  # noqa: BLE001 - finalising on close, nothing to report
                pass
        try:
            self._qbl.undeclare()
        except zenoh.ZError:
            pass
