"""Outer-loop commands as plain UDP datagrams, beside zenoh.

Why not zenoh for the commands: over zenoh's UDP transport a best-effort sample that arrives
out of order is discarded (a plain zenoh pair with jitter alone delivered 908 of 1000), and
over TCP one lost segment holds back every command queued behind it until it is
retransmitted, often past tau. The command packets need neither: each one is authenticated
(MAC), numbered (seq) and carries the previous commands (redundancy), and the drone's jitter
buffer re-orders, de-duplicates and plays them out at a constant delay. So each command
packet (:class:`protocol.auth.CommandCodec` bytes, unchanged) travels as one UDP datagram;
zenoh keeps discovery, liveliness, telemetry, mocap and operator traffic.

The return path: the drone sends a **hello** to the station's command port every
``HELLO_PERIOD`` s from the socket it receives commands on; the station sends that drone's
commands to the source address of its newest valid hello (works through NAT, no drone
address in any config). A hello is ``b"MH1" || msgpack([drone_id, boot_nonce, counter]) ||
MAC`` (keyed BLAKE2b, domain ``mambo-hello-v1``, the drone's key): a forged hello is
refused; a replayed one is refused too (the counter must grow within a boot, and a boot
nonce seen before may not come back), so nobody can redirect a drone's commands by
replaying what it sent.

Pure parts: :class:`HelloCodec`, :class:`HelloTracker`. Shells (asyncio datagram
endpoints): :class:`StationCommandSocket`, :class:`DroneCommandSocket`.
"""

from __future__ import annotations

import asyncio
import hmac
import logging
import secrets
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass

import msgpack

from mambo.errors import AuthError, ConfigError, ProtocolError

from .auth import mac
from .ids import check_drone_id

log = logging.getLogger(__name__)

MAGIC = b"MH1"
DOMAIN = b"mambo-hello-v1"
MAC_LEN = 8
HELLO_PERIOD = 1.0
"""Seconds between two hellos of a drone."""
HELLO_STALE = 3.5
"""A drone whose newest hello is older than this (s) gets its commands over zenoh again."""
MAX_DATAGRAM = 512


def parse_hostport(text: str, key: str) -> tuple[str, int]:
    """``"host:port"`` (or ``"[v6]:port"``) -> (host, port); ConfigError naming ``key``."""
    host, sep, port = text.rpartition(":")
    if not sep or not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise ConfigError(key, f"{text!r} is not host:port")
    return host.strip("[]"), int(port)


def endpoint_hostport(endpoint: str) -> tuple[str, int] | None:
    """``"tcp/127.0.0.1:7447"`` -> ("127.0.0.1", 7447); None for what is not proto/host:port."""
    _proto, sep, rest = endpoint.partition("/")
    if not sep:
        return None
    rest = rest.split("#", 1)[0]
    try:
        return parse_hostport(rest, "endpoint")
    except ConfigError:
        return None


@dataclass(frozen=True, slots=True)
class Hello:
    drone_id: str
    nonce: bytes
    """8 random bytes drawn at the drone's start (its boot)."""
    counter: int
    """+1 per hello within a boot."""


class HelloCodec:
    """Hellos of one drone (its id and key)."""

    def __init__(self, drone_id: str, key: bytes) -> None:
        self.drone_id = check_drone_id(drone_id)
        self._id = drone_id.encode()
        self._key = key

    def encode(self, nonce: bytes, counter: int) -> bytes:
        packed: bytes = msgpack.packb([self.drone_id, nonce, counter], use_bin_type=True)
        body = MAGIC + packed
        return body + mac(self._key, DOMAIN, self._id, body)

    def decode(self, data: bytes) -> Hello:
        """The hello, or AuthError (bad MAC) / ProtocolError (anything else)."""
        if len(data) <= len(MAGIC) + MAC_LEN or len(data) > MAX_DATAGRAM or not data.startswith(MAGIC):
            raise ProtocolError("not a hello")
        body, tag = data[:-MAC_LEN], data[-MAC_LEN:]
        if not hmac.compare_digest(tag, mac(self._key, DOMAIN, self._id, body)):
            raise AuthError("bad MAC on hello")
        h = peek(data)
        if h.drone_id != self.drone_id:
            raise AuthError("hello for another drone")
        return h


def peek(data: bytes) -> Hello:
    """The unauthenticated content of a hello (to find which drone's key checks it)."""
    if not data.startswith(MAGIC) or len(data) <= len(MAGIC) + MAC_LEN or len(data) > MAX_DATAGRAM:
        raise ProtocolError("not a hello")
    try:
        obj = msgpack.unpackb(data[len(MAGIC):-MAC_LEN], raw=False, max_str_len=64, max_bin_len=16,
                              max_array_len=3, max_map_len=0, max_ext_len=0)
    except Exception as exc:  # noqa: BLE001 - remote input: only ProtocolError escapes
        raise ProtocolError(f"undecodable hello: {type(exc).__name__}") from None
    if (type(obj) is not list or len(obj) != 3 or type(obj[0]) is not str or type(obj[1]) is not bytes
            or len(obj[1]) != 8 or type(obj[2]) is not int or not 0 <= obj[2] < 2**63):
        raise ProtocolError("malformed hello")
    return Hello(obj[0], obj[1], obj[2])


class HelloTracker:
    """Where one drone's commands go: the source of its newest valid, fresh hello (pure)."""

    def __init__(self, keep_nonces: int = 64) -> None:
        self.addr: tuple[str, int] | None = None
        self.t_last = -float("inf")
        self.nonce: bytes | None = None
        self.counter = -1
        self._old: deque[bytes] = deque(maxlen=keep_nonces)
        self.accepted = 0
        self.replayed = 0

    def offer(self, now: float, h: Hello, addr: tuple[str, int]) -> bool:
        """An authenticated hello from ``addr``: True when it is fresh (then it decides)."""
        if h.nonce == self.nonce:
            if h.counter <= self.counter:
                self.replayed += 1
                return False
        elif h.nonce in self._old:
            self.replayed += 1
            return False
        else:
            if self.nonce is not None:
                self._old.append(self.nonce)
            self.nonce = h.nonce
        self.counter = h.counter
        self.addr = addr
        self.t_last = now
        self.accepted += 1
        return True

    def target(self, now: float) -> tuple[str, int] | None:
        """The drone's command address while its hellos are fresh, else None."""
        return self.addr if now - self.t_last <= HELLO_STALE else None


class _Proto(asyncio.DatagramProtocol):
    def __init__(self, on_datagram: Callable[[bytes, tuple[str, int]], None]) -> None:
        self.on_datagram = on_datagram

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.on_datagram(data, addr)

    def error_received(self, exc: Exception) -> None:
        log.debug("udp error: %s", exc)


class StationCommandSocket:
    """The station's command port: receives hellos, sends each drone's commands to it."""

    def __init__(self, keys: dict[str, bytes], clock: Callable[[], float] = time.monotonic) -> None:
        self.codecs = {did: HelloCodec(did, k) for did, k in keys.items()}
        self.trackers = {did: HelloTracker() for did in keys}
        self.clock = clock
        self.transport: asyncio.DatagramTransport | None = None
        self.bad_hellos = 0
        self.sent: dict[str, int] = dict.fromkeys(keys, 0)
        self.local: tuple[str, int] | None = None

    async def open(self, host: str, port: int) -> None:
        loop = asyncio.get_running_loop()
        tr, _ = await loop.create_datagram_endpoint(lambda: _Proto(self._received), local_addr=(host, port))
        self.transport = tr
        self.local = tr.get_extra_info("sockname")[:2]

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        try:
            did = peek(data).drone_id
            codec = self.codecs.get(did)
            if codec is None:
                raise ProtocolError("hello from a drone this station does not serve")
            h = codec.decode(data)
        except ProtocolError:  # AuthError included
            self.bad_hellos += 1
            return
        self.trackers[did].offer(self.clock(), h, addr)

    def target(self, drone: str) -> tuple[str, int] | None:
        tr = self.trackers.get(drone)
        return tr.target(self.clock()) if tr is not None else None

    def send(self, drone: str, data: bytes) -> bool:
        """Send one command datagram; False when the drone has no fresh hello (use zenoh)."""
        addr = self.target(drone)
        if addr is None or self.transport is None:
            return False
        self.transport.sendto(data, addr)
        self.sent[drone] += 1
        return True

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()


class DroneCommandSocket:
    """The drone's side: a hello to the station every HELLO_PERIOD s, command datagrams in."""

    def __init__(self, drone_id: str, key: bytes, station: tuple[str, int],
                 on_command: Callable[[bytes], None]) -> None:
        self.codec = HelloCodec(drone_id, key)
        self.station = station
        self.on_command = on_command
        self.nonce = secrets.token_bytes(8)
        self.counter = 0
        self.transport: asyncio.DatagramTransport | None = None
        self.received = 0
        self.t_hello = -float("inf")

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        tr, _ = await loop.create_datagram_endpoint(lambda: _Proto(self._received), remote_addr=self.station)
        self.transport = tr

    def _received(self, data: bytes, addr: tuple[str, int]) -> None:
        if len(data) > MAX_DATAGRAM:
            return
        self.received += 1
        self.on_command(data)

    def tick(self, now: float) -> None:
        """Send the next hello when it is due (call every loop tick)."""
        if self.transport is None or now - self.t_hello < HELLO_PERIOD:
            return
        self.t_hello = now
        self.counter += 1
        try:
            self.transport.sendto(self.codec.encode(self.nonce, self.counter))
        except OSError:
            pass  # nobody listening yet: the next hello retries

    def close(self) -> None:
        if self.transport is not None:
            self.transport.close()
