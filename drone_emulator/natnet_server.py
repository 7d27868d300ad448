"""An OptiTrack NatNet server (unicast and multicast) serving the emulator's mocap frames.

Purpose: let real NatNet clients -- OptiTrack's own NatNet SDK Python client
(``NatNetClient.py``, on PyPI as ``natnetsdk``) and libmotioncapture (the ``motioncapture``
package the ground station uses) -- receive emulated frames as they would from OptiTrack
Motive, so the NatNet mocap path is tested end to end.

Wire protocol (little endian, UDP), as the official client and libmotioncapture parse it:

* Command socket: the server binds ``host:command_port`` (Motive's "Local Interface" and
  command port, default 1510). Every packet starts with ``u16 message_id, u16
  payload_bytes``.

  - ``NAT_CONNECT`` (0) -> ``NAT_SERVERINFO`` (1): ``char name[256]``, ``u8 app_version[4]``,
    ``u8 natnet_version[4]``, ``u64 high_res_clock_frequency``, ``u16 data_port``,
    ``bool is_multicast``, ``u8 multicast_group[4]``. Clients take the NatNet version (the
    frame layout) and the data port from it. The official 4.x client's connect payload is
    ``"Ping"`` + zeros with its own NatNet version at bytes 265..268; it is recorded
    (``client_versions``) but, as with Motive, the reply carries the *server's* version.
    In unicast mode the sender's address ``(ip, port)`` becomes a subscriber.
  - ``NAT_REQUEST_MODELDEF`` (4) -> ``NAT_MODELDEF`` (5): one rigid-body description per
    configured body (type 1: name, id, parent id -1, offsets 0, 0 markers; from NatNet 4.1
    each description is preceded by its byte count). libmotioncapture adds the offsets to
    every position, so they are 0.
  - ``NAT_REQUEST`` (2), a NUL-terminated string command -> ``NAT_RESPONSE`` (3):
    ``"Bitstream"`` answers ``"Bitstream,<major>.<minor>"`` (the stream version of this
    client); ``"Bitstream,3.0"`` etc. switches *this unicast client's* stream to that
    version (the official client's ``set_nat_net_version``; refused with -1 in multicast
    mode, where one stream serves everybody, as the official client assumes); any other
    command (``TimelinePlay``, ...) is acknowledged with the int 0.
  - ``NAT_KEEPALIVE`` (10) refreshes (or registers) a unicast subscriber, ``NAT_DISCONNECT``
    (9) removes it, ``NAT_ECHOREQUEST`` (12) is answered with ``NAT_ECHORESPONSE`` (13); any
    other id is counted in ``stats["bad_requests"]`` and answered with
    ``NAT_UNRECOGNIZED_REQUEST`` (100). Malformed input never stops the server.

* Data, ``NAT_FRAMEOFDATA`` (7), one packet per published frame:

  - **unicast**: sent from the command socket to the *address each client's requests come
    from*. That is where the official client (NatNet SDK 4.x ``NatNetClient.py``) listens in
    unicast: it sends ``NAT_CONNECT`` and, after every packet it receives (or 2 s without
    one), ``NAT_KEEPALIVE`` from its command socket and processes ``NAT_FRAMEOFDATA`` in
    that socket's thread; its unicast "data socket" is bound to an ephemeral port it never
    announces. A subscriber that sends nothing for ``unicast_timeout`` seconds is dropped
    (the official client keeps itself alive; libmotioncapture 1.1 sends no keepalives and
    listens on ``0.0.0.0:data_port`` instead, which is why ``groundstation.mocap_natnet``
    subscribes on its behalf).
  - **multicast** (``multicast_group``, Motive's default 239.255.42.99): sent to
    ``(group, data_port)`` from a socket bound to ``(host, 0)`` with ``IP_MULTICAST_IF =
    host`` (unless ``host`` is 0.0.0.0), ``IP_MULTICAST_TTL = multicast_ttl`` (default 1:
    the local network only) and ``IP_MULTICAST_LOOP`` on (receivers on this host, e.g. the
    tests, get the packets too). Sent whether or not anybody connected, like Motive.

  Layout: frame number; marker sets (0); legacy unlabeled markers (0); rigid bodies
  ``(i32 id, f32 x y z, f32 qx qy qz qw, f32 mean_error, i16 params; bit 0 = tracking
  valid)``; skeletons (0); [4.1: assets (0)]; labeled markers (0); force plates (0); devices
  (0); timecode and subframe (2 x u32); f64 timestamp (s); u64 mid-exposure, data-received
  and transmit timestamps (high-res ticks); [4.0+: precision timestamp u32 seconds, u32
  fractional seconds, both 0 as from a Motive without an external (eSync/PTP) time source];
  i16 frame params; i32 end-of-data tag 0. NatNet 4.1 adds an ``i32 byte_count`` after every
  section count. 3.0 and 3.1 share a layout, as do the rigid-body parts of 4.0 and 4.1.

Quaternion order: NatNet sends **(qx, qy, qz, qw)**; the project order is **(w, x, y, z)**
(:mod:`mambo.frames`). :meth:`NatNetServer.publish` takes bodies in NatNet order
``(id, x, y, z, qx, qy, qz, qw[, valid])`` because it is the wire-level call;
:meth:`NatNetServer.publish_mocap` takes a project ``MocapFrame`` (``qw, qx, qy, qz``) and
converts at this boundary.

Coordinates: the project world is z up. Motive streams y up by default (its "Up Axis"
streaming setting can be switched to z up). With ``up_axis="z"`` (the emulator's default)
poses are sent unchanged; with ``up_axis="y"`` they are sent as a default-configured Motive
would, ``(x, y, z)_motive = (x, z, -y)_ours`` (a -90 deg rotation about x), applied to
positions and, as a change of basis, to the quaternion's vector part. The ground
station's ``NatNetSource(up_axis="y")`` applies the inverse.

The ``motioncapture`` binding keeps the Python GIL while it connects (it waits for the
SERVERINFO and MODELDEF replies in C++), so this server and a ``motioncapture`` client
must not share one Python process: run the server in the emulator process (or a
subprocess), as in deployment.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import math
import socket
import struct
import threading
import time
from collections.abc import AsyncIterable, Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST = 2
NAT_RESPONSE = 3
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_REQUEST_FRAMEOFDATA = 6
NAT_FRAMEOFDATA = 7
NAT_MESSAGESTRING = 8
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
NAT_ECHOREQUEST = 12
NAT_ECHORESPONSE = 13
NAT_UNRECOGNIZED_REQUEST = 100

DEFAULT_COMMAND_PORT = 1510
DEFAULT_DATA_PORT = 1511
DEFAULT_MULTICAST_GROUP = "239.255.42.99"
CLOCK_FREQUENCY = 1_000_000_000  # high-res timestamp ticks per second (ns)
SUPPORTED_VERSIONS = ((3, 0), (3, 1), (4, 0), (4, 1))
# The Motive release that streams each NatNet version (reported as the app version).
MOTIVE_VERSION = {(3, 0): (2, 0), (3, 1): (2, 1), (4, 0): (3, 0), (4, 1): (3, 1)}
_SERVERINFO_SIZE = 284  # sizeof(sResponse) in libmotioncapture (283 bytes + 1 padding)

Body = Sequence[Any]  # (id, x, y, z, qx, qy, qz, qw[, valid])
Address = tuple[str, int]


def y_up_from_z_up(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Project world (z up) -> Motive default world (y up)."""
    return x, z, -y


def z_up_from_y_up(x: float, y: float, z: float) -> tuple[float, float, float]:
    """Motive default world (y up) -> project world (z up)."""
    return x, -z, y


def parse_version(text: str) -> tuple[int, int]:
    """``"4.1"`` (or ``"4.1.0.0"``) -> ``(4, 1)``; ValueError if not supported."""
    parts = text.strip().split(".")
    try:
        v = (int(parts[0]), int(parts[1]) if len(parts) > 1 else 0)
    except ValueError:
        raise ValueError(f"bad NatNet version {text!r}") from None
    if v not in SUPPORTED_VERSIONS:
        raise ValueError(f"NatNet version {text!r} not one of {SUPPORTED_VERSIONS}")
    return v


@dataclass
class Subscriber:
    """A unicast client: where its requests come from, its stream version, last contact."""

    version: tuple[int, int]
    last_seen: float
    requested: tuple[int, ...] | None = None  # version in the official client's connect


class NatNetServer:
    """NatNet server for rigid bodies (see the module docstring for the wire format).

    ``host`` is the bind address (Motive's "Local Interface"); ``rigid_bodies`` maps
    streamed names to NatNet ids (default ``{"mambo1": 1}``); ``natnet_version`` is the
    announced NatNet version, one of :data:`SUPPORTED_VERSIONS`; ``multicast_group`` (e.g.
    :data:`DEFAULT_MULTICAST_GROUP`) selects multicast, None unicast.
    Thread safe: :meth:`publish` may be called from any thread while the command thread
    answers requests.
    """

    def __init__(
        self,
        host: str = "127.0.0.1",
        command_port: int = DEFAULT_COMMAND_PORT,
        data_port: int = DEFAULT_DATA_PORT,
        rigid_bodies: Mapping[str, int] | None = None,
        *,
        natnet_version: tuple[int, int] = (3, 0),
        up_axis: str = "z",
        multicast_group: str | None = None,
        multicast_ttl: int = 1,
        multicast_loop: bool = True,
        unicast_timeout: float | None = 10.0,
        app_name: str = "mambo-gs NatNet emulator",
    ) -> None:
        version = (int(natnet_version[0]), int(natnet_version[1]))
        if version not in SUPPORTED_VERSIONS:
            raise ValueError(f"natnet_version must be one of {SUPPORTED_VERSIONS}")
        if up_axis not in ("y", "z"):
            raise ValueError("up_axis must be 'y' or 'z'")
        socket.inet_aton(host)  # an IPv4 address (OSError otherwise)
        if multicast_group is not None:
            first = int(socket.inet_aton(multicast_group)[0])
            if not 224 <= first <= 239:
                raise ValueError(f"{multicast_group!r} is not an IPv4 multicast group")
        if not 0 <= int(multicast_ttl) <= 255:
            raise ValueError("multicast_ttl must be 0..255")
        self.host = host
        self.command_port = int(command_port)
        self.data_port = int(data_port)
        if not 0 < self.data_port < 65536:
            raise ValueError("data_port must be 1..65535")
        self.rigid_bodies = dict(rigid_bodies or {"mambo1": 1})
        for name, rb_id in self.rigid_bodies.items():
            if not name or len(name.encode()) > 255 or not isinstance(rb_id, int):
                raise ValueError(f"bad rigid body {name!r}: {rb_id!r}")
        self.natnet_version = version
        self.up_axis = up_axis
        self.multicast_group = multicast_group
        self.multicast_ttl = int(multicast_ttl)
        self.multicast_loop = bool(multicast_loop)
        self.unicast_timeout = unicast_timeout
        self.app_name = app_name
        self._lock = threading.Lock()
        self._subscribers: dict[Address, Subscriber] = {}
        self.client_versions: dict[Address, tuple[int, ...]] = {}  # from connect payloads
        self._cmd_sock: socket.socket | None = None
        self._mc_sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self.stats: dict[str, int] = {
            "connects": 0,
            "modeldef_requests": 0,
            "keepalives": 0,
            "requests": 0,
            "bad_requests": 0,
            "expired": 0,
            "frames_published": 0,
            "packets_sent": 0,
            "send_errors": 0,
        }

    @property
    def multicast(self) -> bool:
        return self.multicast_group is not None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> NatNetServer:
        if self._thread is not None:
            return self
        cmd = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            cmd.bind((self.host, self.command_port))
            cmd.settimeout(0.1)
            mc = None
            if self.multicast:
                mc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                try:
                    mc.bind((self.host, 0))
                    mc.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_TTL, self.multicast_ttl)
                    mc.setsockopt(
                        socket.IPPROTO_IP, socket.IP_MULTICAST_LOOP, int(self.multicast_loop)
                    )
                    if self.host != "0.0.0.0":
                        mc.setsockopt(
                            socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(self.host)
                        )
                except OSError:
                    mc.close()
                    raise
        except OSError:
            cmd.close()
            raise
        self.command_port = cmd.getsockname()[1]
        self._cmd_sock, self._mc_sock = cmd, mc
        self._stop.clear()
        self._thread = threading.Thread(target=self._command_loop, name="natnet-cmd", daemon=True)
        self._thread.start()
        return self

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=2.0)
            self._thread = None
        for s in (self._cmd_sock, self._mc_sock):
            if s is not None:
                s.close()
        self._cmd_sock = self._mc_sock = None

    def __enter__(self) -> NatNetServer:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    @property
    def subscribers(self) -> list[Address]:
        """Unicast subscribers ``(ip, port)`` (the addresses frames are sent to)."""
        with self._lock:
            return list(self._subscribers)

    def subscriber_version(self, addr: Address) -> tuple[int, int] | None:
        with self._lock:
            sub = self._subscribers.get(addr)
            return sub.version if sub else None

    # ---------------------------------------------------------------- commands
    def _command_loop(self) -> None:
        sock = self._cmd_sock
        assert sock is not None
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                continue
            except OSError:
                if self._stop.is_set():
                    return
                continue
            try:
                reply = self._handle(data, (addr[0], int(addr[1])))
            except Exception:  # bad remote input is counted, never fatal
                self.stats["bad_requests"] += 1
                continue
            if reply is not None:
                with contextlib.suppress(OSError):
                    sock.sendto(reply, addr)

    def _handle(self, data: bytes, addr: Address) -> bytes | None:
        if len(data) < 4:
            self.stats["bad_requests"] += 1
            return None
        msg_id, _n = struct.unpack_from("<HH", data)
        if msg_id == NAT_CONNECT:
            self.stats["connects"] += 1
            payload = data[4:]
            requested = None
            if len(payload) >= 269 and payload[:4] == b"Ping":
                requested = tuple(payload[265:269])
                self.client_versions[addr] = requested
            self._register(addr, requested, reset=True)
            return self.server_info_packet()
        if msg_id == NAT_REQUEST_MODELDEF:
            self.stats["modeldef_requests"] += 1
            self._touch(addr)
            return self.model_def_packet(self._version_of(addr))
        if msg_id == NAT_KEEPALIVE:
            self.stats["keepalives"] += 1
            self._register(addr)
            return None
        if msg_id == NAT_DISCONNECT:
            with self._lock:
                self._subscribers.pop(addr, None)
            return None
        if msg_id == NAT_ECHOREQUEST:
            payload = data[4:]
            body = payload + struct.pack("<Q", time.monotonic_ns())
            return struct.pack("<HH", NAT_ECHORESPONSE, len(body)) + body
        if msg_id == NAT_REQUEST:
            self.stats["requests"] += 1
            self._touch(addr)
            command = data[4:].split(b"\0", 1)[0].decode(errors="replace").strip()
            return self._command(command, addr)
        self.stats["bad_requests"] += 1
        return struct.pack("<HH", NAT_UNRECOGNIZED_REQUEST, 0)

    def _command(self, command: str, addr: Address) -> bytes:
        """String commands: the ``Bitstream`` query/switch; others acknowledged with 0."""
        name, _, arg = command.partition(",")
        if name.strip().lower() == "bitstream":
            if not arg:
                major, minor = self._version_of(addr)
                text = f"Bitstream,{major}.{minor}".encode() + b"\0"
                return struct.pack("<HH", NAT_RESPONSE, len(text)) + text
            try:
                version = parse_version(arg)
            except ValueError:
                return struct.pack("<HHi", NAT_RESPONSE, 4, -1)
            if self.multicast:  # one multicast stream for everybody: no per-client switch
                return struct.pack("<HHi", NAT_RESPONSE, 4, -1)
            self._register(addr)
            with self._lock:
                self._subscribers[addr].version = version
            return struct.pack("<HHi", NAT_RESPONSE, 4, 0)
        return struct.pack("<HHi", NAT_RESPONSE, 4, 0)

    def _register(
        self, addr: Address, requested: tuple[int, ...] | None = None, *, reset: bool = False
    ) -> None:
        now = time.monotonic()
        with self._lock:
            sub = self._subscribers.get(addr)
            if sub is None or reset:
                self._subscribers[addr] = Subscriber(self.natnet_version, now, requested)
            else:
                sub.last_seen = now

    def _touch(self, addr: Address) -> None:
        with self._lock:
            sub = self._subscribers.get(addr)
            if sub is not None:
                sub.last_seen = time.monotonic()

    def _version_of(self, addr: Address) -> tuple[int, int]:
        with self._lock:
            sub = self._subscribers.get(addr)
            return sub.version if sub is not None else self.natnet_version

    # ---------------------------------------------------------------- packets
    def server_info_packet(self) -> bytes:
        major, minor = self.natnet_version
        app_major, app_minor = MOTIVE_VERSION[self.natnet_version]
        name = self.app_name.encode()[:255]
        group = socket.inet_aton(self.multicast_group) if self.multicast_group else bytes(4)
        payload = struct.pack(
            "<256s4s4sQH?4s",
            name,
            bytes((app_major, app_minor, 0, 0)),
            bytes((major, minor, 0, 0)),
            CLOCK_FREQUENCY,
            self.data_port,
            self.multicast,
            group,
        )
        pkt = struct.pack("<HH", NAT_SERVERINFO, len(payload)) + payload
        return pkt.ljust(_SERVERINFO_SIZE, b"\0")

    def model_def_packet(self, version: tuple[int, int] | None = None) -> bytes:
        sized = (version or self.natnet_version) >= (4, 1)
        parts = [struct.pack("<i", len(self.rigid_bodies))]
        for name, rb_id in self.rigid_bodies.items():
            desc = (
                name.encode() + b"\0" + struct.pack("<iifffi", rb_id, -1, 0.0, 0.0, 0.0, 0)
            )  # id, parent, offsets, 0 markers (4.0+: no marker names either)
            parts.append(struct.pack("<i", 1))  # dataset type: rigid body
            if sized:
                parts.append(struct.pack("<i", len(desc)))
            parts.append(desc)
        payload = b"".join(parts)
        return struct.pack("<HH", NAT_MODELDEF, len(payload)) + payload

    def frame_packet(
        self,
        frame_number: int,
        t: float,
        bodies: Iterable[Body],
        version: tuple[int, int] | None = None,
    ) -> bytes:
        """One ``NAT_FRAMEOFDATA`` packet in the layout of ``version`` (default: the
        server's). Bodies as for :meth:`publish`."""
        version = version or self.natnet_version
        sized = version >= (4, 1)
        precision = version >= (4, 0)

        def section(count: int, content: bytes = b"") -> bytes:
            head = struct.pack("<i", count)
            if sized:
                head += struct.pack("<i", len(content))
            return head + content

        rb = []
        for b in bodies:
            rb_id, x, y, z, qx, qy, qz, qw = b[:8]
            valid = bool(b[8]) if len(b) > 8 else True
            if self.up_axis == "y":
                x, y, z = y_up_from_z_up(x, y, z)
                qx, qy, qz = y_up_from_z_up(qx, qy, qz)
            rb.append(
                struct.pack("<i7ffh", int(rb_id), x, y, z, qx, qy, qz, qw, 0.0, 1 if valid else 0)
            )
        ticks = int(t * CLOCK_FREQUENCY) & 0xFFFFFFFFFFFFFFFF
        parts = [
            struct.pack("<i", int(frame_number) & 0x7FFFFFFF),
            section(0),  # marker sets
            section(0),  # legacy unlabeled ("other") markers
            section(len(rb), b"".join(rb)),
            section(0),  # skeletons
        ]
        if sized:
            parts.append(section(0))  # assets (NatNet 4.1)
        parts += [
            section(0),  # labeled markers
            section(0),  # force plates
            section(0),  # devices
            struct.pack("<II", 0, 0),  # timecode, subframe
            struct.pack("<d", float(t)),
            struct.pack("<QQQ", ticks, ticks, ticks),  # mid-exposure, received, transmit
        ]
        if precision:
            parts.append(struct.pack("<II", 0, 0))  # precision timestamp s, fraction (4.0+)
        parts += [
            struct.pack("<h", 0),  # frame params (recording, models changed)
            struct.pack("<i", 0),  # end of data tag
        ]
        payload = b"".join(parts)
        if len(payload) > 0xFFFF:
            raise ValueError("frame too large for one NatNet packet")
        return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload

    # ---------------------------------------------------------------- publishing
    def publish(self, frame_number: int, t: float, bodies: Iterable[Body]) -> int:
        """Send one frame: to the multicast group, or to every unicast subscriber in its
        stream version. Bodies are ``(id, x, y, z, qx, qy, qz, qw[, valid])`` in NatNet
        quaternion order, positions in the project frame (z up). Returns packets sent."""
        bodies = list(bodies)
        self.stats["frames_published"] += 1
        sent = 0
        if self.multicast_group is not None:
            mc = self._mc_sock
            if mc is None:
                return 0
            pkt = self.frame_packet(frame_number, t, bodies)
            try:
                mc.sendto(pkt, (self.multicast_group, self.data_port))
                sent = 1
            except OSError:
                self.stats["send_errors"] += 1
            self.stats["packets_sent"] += sent
            return sent
        sock = self._cmd_sock
        if sock is None:
            return 0
        now = time.monotonic()
        targets: list[tuple[Address, tuple[int, int]]] = []
        with self._lock:
            for addr, sub in list(self._subscribers.items()):
                if self.unicast_timeout is not None and now - sub.last_seen > self.unicast_timeout:
                    del self._subscribers[addr]
                    self.stats["expired"] += 1
                else:
                    targets.append((addr, sub.version))
        packets: dict[tuple[int, int], bytes] = {}
        for addr, version in targets:
            packet = packets.get(version)
            if packet is None:
                packet = packets[version] = self.frame_packet(frame_number, t, bodies, version)
            try:
                sock.sendto(packet, addr)
                sent += 1
            except OSError:
                self.stats["send_errors"] += 1
        self.stats["packets_sent"] += sent
        return sent

    def publish_mocap(self, frame: Any, rigid_body_id: int | None = None) -> int:
        """Publish a project ``MocapFrame``-like object (duck typed: ``seq, t, x, y, z, qw,
        qx, qy, qz`` and optionally ``valid``); converts (w, x, y, z) -> NatNet (x, y, z, w)."""
        if rigid_body_id is None:
            rigid_body_id = next(iter(self.rigid_bodies.values()))
        valid = bool(getattr(frame, "valid", True))
        body = (
            rigid_body_id,
            frame.x,
            frame.y,
            frame.z,
            frame.qx,
            frame.qy,
            frame.qz,
            frame.qw,
            valid,
        )
        return self.publish(int(frame.seq), float(frame.t), [body])

    async def serve(
        self, frames: AsyncIterable[Any] | Iterable[Any], rigid_body_id: int | None = None
    ) -> None:
        """Publish every frame of ``frames`` (an async or plain iterable of MocapFrame-like
        objects; ``None`` items are skipped) as it arrives; starts the server if needed.
        The emulator runtime typically feeds an ``asyncio.Queue``-backed async generator
        filled from its ``MocapEmulator.sample(...)`` results."""
        self.start()
        if isinstance(frames, AsyncIterable):
            async for f in frames:
                if f is not None:
                    self.publish_mocap(f, rigid_body_id)
        else:
            for f in frames:
                if f is not None:
                    self.publish_mocap(f, rigid_body_id)
                await asyncio.sleep(0)


def server_from_options(
    command_port: int,
    rigid_bodies: Mapping[str, int],
    *,
    bind: str = "127.0.0.1",
    multicast: str | None = None,
    version: str = "3.0",
    up: str = "z",
    data_port: int = DEFAULT_DATA_PORT,
) -> NatNetServer:
    """A server from the ``drone-emulator run --natnet*`` options (strings as on the
    command line)."""
    return NatNetServer(
        bind,
        command_port,
        data_port,
        rigid_bodies,
        natnet_version=parse_version(version),
        up_axis=up,
        multicast_group=multicast,
    )


# -------------------------------------------------------------------- demo / test driver
def demo_pose(k: int) -> tuple[float, float, float, float, float, float, float]:
    """Deterministic pose for frame ``k`` (project frame, quaternion (w, x, y, z)): x encodes
    ``k`` (1 mm per frame, wrapping every 10000 frames) so a receiver that does not see
    frame numbers can recover ``k`` as ``round(1000 * x)`` and check every field."""
    kk = k % 10000
    x = 0.001 * kk
    y = 0.5 * math.sin(0.01 * k)
    z = 1.0 + 0.1 * math.cos(0.01 * k)
    psi = 0.002 * k
    phi = 0.05 * math.sin(0.03 * k)
    theta = 0.05 * math.cos(0.02 * k)
    cr, sr = math.cos(phi / 2), math.sin(phi / 2)
    cp, sp = math.cos(theta / 2), math.sin(theta / 2)
    cy, sy = math.cos(psi / 2), math.sin(psi / 2)
    qw = cr * cp * cy + sr * sp * sy
    qx = sr * cp * cy - cr * sp * sy
    qy = cr * sp * cy + sr * cp * sy
    qz = cr * cp * sy - sr * sp * cy
    return x, y, z, qw, qx, qy, qz


def run_demo(server: NatNetServer, rate_hz: float, duration_s: float, rigid_body_id: int) -> int:
    """Publish :func:`demo_pose` frames at ``rate_hz`` on absolute deadlines; the NatNet
    frame number of pose ``k`` is ``k``."""
    period = 1.0 / rate_hz
    t0 = time.monotonic()
    k = 0
    while duration_s <= 0 or k * period < duration_s:
        deadline = t0 + k * period
        delay = deadline - time.monotonic()
        if delay > 0:
            time.sleep(delay)
        elif delay < -period:  # skip missed ticks instead of bursting
            k += int(-delay / period)
            continue
        x, y, z, qw, qx, qy, qz = demo_pose(k)
        server.publish(k, time.monotonic(), [(rigid_body_id, x, y, z, qx, qy, qz, qw)])
        k += 1
    return k


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description="NatNet server with a demo trajectory")
    p.add_argument("--host", "--bind", dest="host", default="127.0.0.1",
                   help="address to bind (Motive's Local Interface)")
    p.add_argument("--command-port", type=int, default=DEFAULT_COMMAND_PORT)
    p.add_argument("--data-port", type=int, default=DEFAULT_DATA_PORT)
    p.add_argument("--multicast", nargs="?", const=DEFAULT_MULTICAST_GROUP, default=None,
                   metavar="GROUP", help=f"multicast (default group {DEFAULT_MULTICAST_GROUP})")
    p.add_argument("--ttl", type=int, default=1, help="multicast TTL")
    p.add_argument("--body", default="mambo1", help="rigid body name")
    p.add_argument("--body-id", type=int, default=1)
    p.add_argument("--rate", type=float, default=120.0)
    p.add_argument("--duration", type=float, default=0.0, help="seconds, 0 = forever")
    p.add_argument("--natnet-version", default="3.0",
                   choices=[f"{a}.{b}" for a, b in SUPPORTED_VERSIONS])
    p.add_argument("--up-axis", default="z", choices=["y", "z"])
    a = p.parse_args(argv)
    server = NatNetServer(
        a.host,
        a.command_port,
        a.data_port,
        {a.body: a.body_id},
        natnet_version=parse_version(a.natnet_version),
        up_axis=a.up_axis,
        multicast_group=a.multicast,
        multicast_ttl=a.ttl,
    )
    with server:
        mode = f"multicast {server.multicast_group}" if server.multicast else "unicast"
        print(
            f"natnet-server ready {server.host}:{server.command_port} "
            f"data {server.data_port} {mode}",
            flush=True,
        )
        try:
            n = run_demo(server, a.rate, a.duration, a.body_id)
        except KeyboardInterrupt:
            n = server.stats["frames_published"]
    print(f"natnet-server published {n} frames, stats {server.stats}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
