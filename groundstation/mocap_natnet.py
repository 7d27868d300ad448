"""OptiTrack NatNet mocap ingest through libmotioncapture (the ``motioncapture`` package).

``NatNetSource`` runs the library's client (backend ``"optitrack"``; NatNet 2.x-4.1 over
UDP, unicast or multicast as the server announces) on its own thread and hands frames to
the asyncio daemon thread-safely (``loop.call_soon_threadsafe(on_frame, frame)``) and/or
via :meth:`NatNetSource.latest`. Frames are in the project conventions: world z up,
quaternion ``(w, x, y, z)``; the library already reorders NatNet's ``(qx, qy, qz, qw)``
into an Eigen quaternion, and ``up_axis="y"`` converts a default (y up) Motive stream to z
up: ``(x, y, z)_ours = (x, -z, y)_motive`` for positions and the quaternion vector part.

Facts about the installed client (motioncapture 1.1, checked by experiment and against
libmotioncapture ``src/optitrack.cpp`` / ``src/python_bindings.cpp``):

* the backend name is ``"optitrack"`` (``"natnet"`` raises "Unknown motion capture type!");
  options ``hostname`` (an IP address, not a host name), ``interface_ip`` (the interface on
  which it joins the multicast group) and ``port_command`` (default 1510);
* it sends ``NAT_CONNECT`` and ``NAT_REQUEST_MODELDEF`` from a temporary socket, reads the
  NatNet version, data port and multicast group from the SERVERINFO reply and then binds
  its data socket to ``0.0.0.0:<data port>`` -- hard-coded, ``interface_ip`` only selects
  the multicast membership -- and joins the group if the server multicasts; it parses
  NatNet 2.x-4.1 frames and reports only bodies flagged as tracked;
* it never sends keepalives and, in unicast, listens only on that data port, whereas a
  NatNet 4.x server (Motive 3.x, as OptiTrack's own SDK client shows, and the emulator)
  sends unicast frames to the address the client's requests come from. So in unicast this
  module subscribes itself: a socket bound to ``interface_ip`` sends ``NAT_CONNECT`` and
  keepalives, receives the frames and relays them to the library's data socket on
  loopback;
* ``connect`` keeps the GIL while it blocks on the replies, with no timeout; a silent
  server would freeze the whole process. So this module first probes the server from
  Python with a timeout and only then calls ``connect``;
* ``waitForNextFrame`` releases the GIL (fine on a thread) but has no timeout; ``close``
  wakes it with one empty datagram to the data port on loopback.

**Source binding** (issue 12 item 3; NatNet frames carry no authentication). The library's
data socket on ``0.0.0.0:<data port>`` would take a frame from anybody who can reach that
port. So, right after the library connects, this module finds that socket among the
process's file descriptors (the new UDP socket bound to the data port) and connects it
(``connect()``) to a private relay socket on ``127.0.0.1``: the kernel then drops every
datagram to it that does not come from the relay (and anything sent to another address of this host),
and what it had queued before is drained. Every frame reaches the library through the
relay, which forwards only frames from the server: unicast, received on the subscription
socket; multicast, on a socket of its own bound to ``(group, data port)`` and joined on
``interface_ip``. "From the server" = source address ``hostname`` and the source port of
the first frame (pinned; re-learnt only after ``repin_after`` s without a frame from the
pinned port, e.g. a server restart). Everything else is counted (``refused``) and logged
throttled (``natnet_refused``, one line per 5 s with the count). If the library's socket
cannot be found, ``start`` fails (:class:`NatNetError`) rather than run unbound. What this
cannot stop: frames forged with the server's own address and port (raw sockets, or a
machine in the path); the attack detector (``drones.<id>.detector``) is the answer there.

Frames carry ``seq`` (a local counter; the binding does not expose NatNet frame numbers)
and ``t`` (the station clock at receipt, ``time.monotonic()`` by default).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import os
import socket
import struct
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from protocol.messages import MocapFrame

__all__ = [
    "NatNetFrame",
    "NatNetSource",
    "NatNetError",
    "probe_server",
    "ServerInfo",
    "local_address_for",
]

NAT_CONNECT = 0
NAT_SERVERINFO = 1
NAT_REQUEST_MODELDEF = 4
NAT_MODELDEF = 5
NAT_FRAMEOFDATA = 7
NAT_DISCONNECT = 9
NAT_KEEPALIVE = 10
CLIENT_NATNET_VERSION = (4, 1, 0, 0)  # what libmotioncapture 1.1 parses, sent in NAT_CONNECT
REFUSED_LOG_EVERY = 2.0
"""Seconds between two ``natnet_refused`` log lines (each with the count since the last)."""

log = logging.getLogger("groundstation.natnet")
_LIBRARY_LOCK = threading.Lock()  # one library connect + socket search at a time


class NatNetError(RuntimeError):
    pass


@dataclass(frozen=True, slots=True)
class NatNetFrame(MocapFrame):
    """One mocap pose: a ``protocol.MocapFrame`` (the station core and its attack detector
    take only those: a frame of another type reached the gate but not the detector, which
    then never saw a NatNet position), marked as received from NatNet."""


@dataclass(frozen=True, slots=True)
class ServerInfo:
    app_name: str
    natnet_version: tuple[int, int, int, int]
    data_port: int
    multicast: bool
    multicast_group: str
    rigid_bodies: dict[str, int]  # name -> id (from the model definitions)


def connect_packet(version: tuple[int, int, int, int] = CLIENT_NATNET_VERSION) -> bytes:
    """``NAT_CONNECT`` as OptiTrack's NatNet 4.x client sends it: ``"Ping"``, zeros, the
    client's NatNet version at payload bytes 265..268, a NUL (271 payload bytes)."""
    payload = bytearray(271)
    payload[0:4] = b"Ping"
    payload[265:269] = bytes(version)
    return struct.pack("<HH", NAT_CONNECT, len(payload)) + bytes(payload)


def local_address_for(hostname: str, port: int = 1510) -> str:
    """The local IPv4 address the OS would use to reach ``hostname`` (no packet is sent)."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        try:
            s.connect((hostname, int(port)))
        except OSError as e:
            raise NatNetError(f"no route to NatNet server {hostname} ({e})") from None
        return str(s.getsockname()[0])


def _rigid_body_names(pkt: bytes, major: int, minor: int) -> dict[str, int]:
    """Rigid-body names/ids from a NAT_MODELDEF packet (used only to map an id to a name;
    poses always come from the library). Stops quietly at anything it does not know."""
    out: dict[str, int] = {}
    sized = major > 4 or (major == 4 and minor >= 1)
    try:
        msg_id, _ = struct.unpack_from("<HH", pkt)
        if msg_id != NAT_MODELDEF:
            return out
        (n,) = struct.unpack_from("<i", pkt, 4)
        p = 8
        for _ in range(n):
            (typ,) = struct.unpack_from("<i", pkt, p)
            p += 4
            size = 0
            if sized:
                (size,) = struct.unpack_from("<i", pkt, p)
                p += 4
            start = p
            if typ == 1:
                end = pkt.index(b"\0", p)
                name = pkt[p:end].decode(errors="replace")
                (rb_id,) = struct.unpack_from("<i", pkt, end + 1)
                out[name] = rb_id
                if not sized:  # only simple layouts without a size field: stop after RBs
                    p = end + 1 + 4 + 4 + 12
                    if major >= 3:
                        (nm,) = struct.unpack_from("<i", pkt, p)
                        p += 4 + nm * 16
                        if major >= 4:
                            for _m in range(nm):
                                p = pkt.index(b"\0", p) + 1
            elif not sized:
                break  # markersets/skeletons before 4.1: not needed here
            if sized:
                p = start + size
    except (struct.error, ValueError):
        pass
    return out


def _parse_server_info(info: bytes) -> tuple[str, tuple[int, int, int, int], int, bool, str]:
    name = info[4:260].split(b"\0", 1)[0].decode(errors="replace")
    v = info[264:268]
    data_port, multicast = struct.unpack_from("<H?", info, 276)
    group = ".".join(str(b) for b in info[279:283])
    return name, (v[0], v[1], v[2], v[3]), int(data_port), bool(multicast), group


def probe_server(
    hostname: str,
    command_port: int = 1510,
    timeout: float = 1.0,
    *,
    disconnect: bool = True,
    interface_ip: str = "",
) -> ServerInfo:
    """Ask a NatNet server for SERVERINFO and model definitions, with a timeout, from a
    socket bound to ``interface_ip`` (empty: any).

    Raises :class:`NatNetError` if it does not answer in ``timeout`` seconds."""
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    try:
        s.bind((interface_ip, 0))
        s.settimeout(timeout)
        addr = (hostname, int(command_port))
        deadline = time.monotonic() + timeout
        s.sendto(struct.pack("<HH", NAT_CONNECT, 0), addr)
        info = None
        while info is None:
            s.settimeout(max(1e-3, deadline - time.monotonic()))
            try:
                data, _ = s.recvfrom(65535)
            except (TimeoutError, ConnectionRefusedError, OSError) as e:
                raise NatNetError(
                    f"no NatNet server answered on {hostname}:{command_port} ({e})"
                ) from None
            if len(data) >= 283 and struct.unpack_from("<H", data)[0] == NAT_SERVERINFO:
                info = data
        name, ver, data_port, multicast, group = _parse_server_info(info)
        bodies: dict[str, int] = {}
        s.sendto(struct.pack("<HH", NAT_REQUEST_MODELDEF, 0), addr)
        with contextlib.suppress(TimeoutError, OSError):
            while True:
                s.settimeout(max(1e-3, deadline + timeout - time.monotonic()))
                data, _ = s.recvfrom(65535)
                if struct.unpack_from("<H", data)[0] == NAT_MODELDEF:
                    bodies = _rigid_body_names(data, ver[0], ver[1])
                    break
        if disconnect:
            with contextlib.suppress(OSError):
                s.sendto(struct.pack("<HH", NAT_DISCONNECT, 0), addr)
        return ServerInfo(name, ver, data_port, multicast, group, bodies)
    finally:
        s.close()


def _fd_list() -> list[int]:
    for d in ("/proc/self/fd", "/dev/fd"):
        try:
            return sorted(int(n) for n in os.listdir(d) if n.isdigit())
        except OSError:
            continue
    return list(range(3, 1024))


def udp_sockets_on(port: int) -> dict[int, int]:
    """UDP sockets of this process bound to ``0.0.0.0:port``: inode -> fd."""
    out: dict[int, int] = {}
    for fd in _fd_list():
        try:
            st = os.fstat(fd)
        except OSError:
            continue
        if (st.st_mode & 0o170000) != 0o140000:  # not a socket
            continue
        try:
            s = socket.socket(fileno=os.dup(fd))
        except OSError:
            continue
        try:
            if s.family == socket.AF_INET and s.type == socket.SOCK_DGRAM:
                if tuple(s.getsockname()) == ("0.0.0.0", int(port)):
                    out[st.st_ino] = fd
        except OSError:
            pass
        finally:
            s.close()  # the duplicate only
    return out


def bind_to_relay(fds: list[int], relay: tuple[str, int]) -> int:
    """``connect()`` each socket to ``relay`` (it then receives only from there) and drain
    what it had queued; returns the datagrams drained."""
    drained = 0
    for fd in fds:
        s = socket.socket(fileno=os.dup(fd))
        try:
            s.connect(relay)
            while True:  # MSG_DONTWAIT: per call (O_NONBLOCK would be the library's too)
                try:
                    s.recv(65535, socket.MSG_DONTWAIT)
                except (BlockingIOError, InterruptedError):
                    break
                except OSError:  # e.g. a queued ICMP error: keep draining
                    continue
                drained += 1
        finally:
            s.close()  # the duplicate only; the connection is the socket's
    return drained


RECONNECT_AFTER = 240
"""Consecutive frames (2 s at 120 Hz) without the body, which the server's model list has,
after which the library client is made anew (its model definitions were lost)."""


class NatNetSource:
    """Mocap frames of one or several rigid bodies from a NatNet server (OptiTrack Motive or
    the emulator's ``NatNetServer``), received by libmotioncapture on a thread.

    ``rigid_body`` is the streamed name, or its NatNet id (mapped to a name through the
    server's model definitions), or a list of them: one client for every body of the
    stream (a fleet), each NatNet frame routed to its bodies by name (``on_bodies``).
    ``timeout`` bounds the connection probe (s).
    ``interface_ip`` is this station's address on the network to the server: the unicast
    subscription socket is bound to it and the multicast group is joined on it; empty (the
    default) = the address the OS routes to ``hostname`` from (``127.0.0.1`` for a server
    on this host). ``keepalive`` is the unicast keepalive period (s).
    ``on_frame`` is called in ``loop`` (via ``call_soon_threadsafe``) for every frame of the
    first body; without it, poll :meth:`latest`. ``on_bodies`` is called in ``loop`` once
    per NatNet frame with ``[(body name, frame), ...]`` of every requested body tracked in it
    (one hand-over per capture instant, whatever the number of bodies). ``frame_factory`` builds frames from ``(seq, t, x, y,
    z, qw, qx, qy, qz, valid)``, e.g. ``protocol.MocapFrame``. Counters: ``frames``,
    ``untracked`` (packets without the body tracked), ``errors``, ``callback_errors``,
    ``relayed`` (frames handed to the library), ``refused`` (datagrams not from the
    server, see "Source binding" in the module docstring).

    In unicast, use one source per server in a process (the library's data sockets of
    two sources share the data port and only one would get the relayed frames); with
    several drones, stream by multicast.
    """

    def __init__(
        self,
        hostname: str,
        rigid_body: str | int | list[str | int],
        *,
        timeout: float = 2.0,
        command_port: int = 1510,
        interface_ip: str = "",
        up_axis: str = "z",
        keepalive: float = 1.0,
        on_frame: Callable[[Any], None] | None = None,
        on_bodies: Callable[[list[tuple[str, Any]]], None] | None = None,
        loop: asyncio.AbstractEventLoop | None = None,
        clock: Callable[[], float] = time.monotonic,
        frame_factory: Callable[..., Any] = NatNetFrame,
        repin_after: float = 2.0,
    ) -> None:
        if up_axis not in ("y", "z"):
            raise ValueError("up_axis must be 'y' or 'z'")
        if interface_ip == "0.0.0.0":
            raise ValueError("interface_ip must be this host's address (or empty for auto)")
        if interface_ip:
            socket.inet_aton(interface_ip)
        if (on_frame is not None or on_bodies is not None) and loop is None:
            try:
                loop = asyncio.get_running_loop()
            except RuntimeError:
                raise ValueError("on_frame needs an asyncio loop (pass loop=...)") from None
        self.hostname = hostname
        self.rigid_body = rigid_body
        self.bodies: list[str | int] = list(rigid_body) if isinstance(rigid_body, list) else [rigid_body]
        if not self.bodies:
            raise ValueError("rigid_body: at least one body")
        self.on_bodies = on_bodies
        self.body_names: list[str] = []
        """The streamed names of ``bodies``, in order (after :meth:`start`)."""
        self.timeout = float(timeout)
        self.command_port = int(command_port)
        self.interface_ip = interface_ip
        self.up_axis = up_axis
        self.keepalive = float(keepalive)
        self.on_frame = on_frame
        self.loop = loop
        self._clock = clock
        self._make = frame_factory
        self.server: ServerInfo | None = None
        self.body_name: str | None = None
        self.local_address: tuple[str, int] | None = None  # unicast subscription socket
        self.frames = 0
        self.untracked = 0
        self.errors = 0
        self.callback_errors = 0
        self.relayed = 0
        self.refused = 0
        """Datagrams refused by the source binding (not from the server's address/port)."""
        self.refused_from: str | None = None
        """Source ``ip:port`` of the last refused datagram."""
        self.source: tuple[str, int] | None = None
        """The server's frame source ``(ip, port)`` (pinned at its first frame)."""
        self.repin_after = float(repin_after)
        self.bound = 0
        """Library data sockets connected to the relay (the source binding is in place)."""
        self._last_ok = 0.0
        self._refused_logged = 0
        self._refused_log_t = -1e9
        self._out: socket.socket | None = None  # the relay's sender, the library's only peer
        self._mc_sock: socket.socket | None = None  # multicast receiver (group, data port)
        self.reconnects = 0
        """Library reconnections after the body stayed missing from its model list."""
        self.last_error: str | None = None
        self._latest: Any = None
        self._cond = threading.Condition()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._relay_thread: threading.Thread | None = None
        self._sub_sock: socket.socket | None = None
        self._mc: Any = None

    # ---------------------------------------------------------------- lifecycle
    def start(self) -> NatNetSource:
        """Probe the server (bounded by ``timeout``), connect the library, subscribe (in
        unicast) and start the threads. Raises :class:`NatNetError` if the server does not
        answer or lacks the body."""
        if self._thread is not None:
            return self

        iface = self.interface_ip or local_address_for(self.hostname, self.command_port)
        info = probe_server(self.hostname, self.command_port, self.timeout, interface_ip=iface)
        self.server = info
        self.interface_ip = iface
        self.body_names = [self._resolve(info, b) for b in self.bodies]
        self.body_name = self.body_names[0]
        out = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        out.bind(("127.0.0.1", 0))
        self._out = out
        try:
            try:
                self._mc = self._connect_library()
            except RuntimeError as e:
                raise NatNetError(f"motioncapture connect failed: {e}") from e
            self._stop.clear()
            if info.multicast:
                self._listen_multicast(iface)
            else:
                self._subscribe(iface)
        except BaseException:
            self._mc = None
            out.close()
            self._out = None
            raise
        log.info("natnet_bound transport=%s data_port=%d relay=127.0.0.1:%d library_sockets=%d",
                 "multicast" if info.multicast else "unicast", info.data_port,
                 out.getsockname()[1], self.bound)
        self._thread = threading.Thread(target=self._run, name="natnet-source", daemon=True)
        self._thread.start()
        return self

    @staticmethod
    def _resolve(info: ServerInfo, body: str | int) -> str:
        if isinstance(body, int):
            names = [n for n, i in info.rigid_bodies.items() if i == body]
            if not names:
                raise NatNetError(
                    f"rigid body id {body} not in the server's model definitions "
                    f"{info.rigid_bodies}; stream it in Motive or give its name"
                )
            return names[0]
        name = str(body)
        if info.rigid_bodies and name not in info.rigid_bodies:
            raise NatNetError(
                f"rigid body {name!r} not streamed; server has {sorted(info.rigid_bodies)}"
            )
        return name

    def _connect_library(self) -> Any:
        """A libmotioncapture client of the server (it fetches the model definitions),
        its data socket bound to the relay (:meth:`_bind_library`)."""
        import motioncapture

        port = self.server.data_port if self.server is not None else 0
        with _LIBRARY_LOCK:
            before = set(udp_sockets_on(port))
            mc = motioncapture.connect(
                "optitrack",
                {
                    "hostname": self.hostname,
                    "port_command": str(self.command_port),
                    "interface_ip": self.interface_ip or "",
                },
            )
            self._bind_library(before)
        return mc

    def _bind_library(self, before: set[int]) -> None:
        """Connect the library's new data socket(s) to the relay's sender: from then on the
        kernel gives it only what the relay forwards. Raises :class:`NatNetError` if there
        is none (an unbound library socket would take frames from anybody)."""
        port = self.server.data_port if self.server is not None else 0
        new = [fd for ino, fd in udp_sockets_on(port).items() if ino not in before]
        if not new or self._out is None:
            raise NatNetError(
                f"libmotioncapture's data socket on 0.0.0.0:{port} not found: refusing to "
                "receive NatNet frames without the source binding"
            )
        bind_to_relay(new, self._out.getsockname())
        self.bound += len(new)

    def _listen_multicast(self, iface: str) -> None:
        """Multicast: a socket of our own bound to ``(group, data port)``, joined on
        ``iface``; the relay thread checks the source and forwards to the library."""
        assert self.server is not None
        group, port = self.server.multicast_group, self.server.data_port
        m = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            m.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # the library's port too
            m.bind((group, port))
            m.setsockopt(socket.IPPROTO_IP, socket.IP_ADD_MEMBERSHIP,
                         socket.inet_aton(group) + socket.inet_aton(iface))
        except OSError as e:
            m.close()
            raise NatNetError(f"cannot join NatNet multicast {group}:{port} on {iface} ({e})") from None
        self._mc_sock = m
        self._relay_thread = threading.Thread(
            target=self._relay, args=(m, False), name="natnet-multicast", daemon=True
        )
        self._relay_thread.start()

    def _subscribe(self, iface: str) -> None:
        """Unicast: connect from a socket bound to ``iface`` and wait for SERVERINFO; the
        relay thread then keeps the subscription alive and forwards the frames."""
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((iface, 0))
            server = (self.hostname, self.command_port)
            deadline = time.monotonic() + self.timeout
            s.sendto(connect_packet(), server)
            while True:
                s.settimeout(max(1e-3, deadline - time.monotonic()))
                try:
                    data, addr = s.recvfrom(65535)
                except OSError as e:
                    raise NatNetError(
                        f"NatNet server {self.hostname}:{self.command_port} did not accept "
                        f"the unicast subscription ({e})"
                    ) from None
                if addr[0] == self.hostname and data[:2] == struct.pack("<H", NAT_SERVERINFO):
                    break
        except BaseException:
            s.close()
            raise
        self._sub_sock = s
        self.local_address = (str(s.getsockname()[0]), int(s.getsockname()[1]))
        self._relay_thread = threading.Thread(
            target=self._relay, args=(s, True), name="natnet-unicast", daemon=True
        )
        self._relay_thread.start()

    def close(self) -> None:
        """Stop the threads, unsubscribe and release the client (idempotent)."""
        self._stop.set()
        r = self._relay_thread
        if r is not None:
            r.join(timeout=2.0)
            self._relay_thread = None
        t = self._thread
        if t is not None:
            port = self.server.data_port if self.server else None
            out = self._out  # the library's only peer: the wake-up must come from it
            for _ in range(50):
                if not t.is_alive():
                    break
                if port and out is not None:
                    with contextlib.suppress(OSError):
                        out.sendto(b"\0", ("127.0.0.1", port))
                t.join(timeout=0.05)
            self._thread = None
            if t.is_alive():  # server kept the library busy: leave it to the daemon thread
                self.last_error = "receive thread did not stop"
                return
        self._log_refused(force=True)
        for s in (self._out, self._mc_sock):
            if s is not None:
                s.close()
        self._out = self._mc_sock = None
        self._mc = None

    def __enter__(self) -> NatNetSource:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ---------------------------------------------------------------- access
    def latest(self) -> Any:
        """The newest frame (or None before the first)."""
        return self._latest

    def wait_frame(self, after_seq: int = -1, timeout: float | None = None) -> Any:
        """Block (not in the event loop!) until a frame with ``seq > after_seq`` arrives."""
        with self._cond:
            self._cond.wait_for(
                lambda: self._latest is not None and self._latest.seq > after_seq, timeout
            )
            f = self._latest
        return f if f is not None and f.seq > after_seq else None

    def stats(self) -> dict[str, Any]:
        info = self.server
        return {
            "frames": self.frames,
            "untracked": self.untracked,
            "errors": self.errors,
            "callback_errors": self.callback_errors,
            "relayed": self.relayed,
            "refused": self.refused,
            "refused_from": self.refused_from,
            "source": f"{self.source[0]}:{self.source[1]}" if self.source else None,
            "bound": self.bound,
            "reconnects": self.reconnects,
            "last_error": self.last_error,
            "natnet_version": ".".join(map(str, info.natnet_version)) if info else None,
            "data_port": info.data_port if info else None,
            "transport": None if info is None else "multicast" if info.multicast else "unicast",
            "multicast_group": info.multicast_group if info and info.multicast else None,
            "interface_ip": self.interface_ip or None,
        }

    # ---------------------------------------------------------------- threads
    def _from_server(self, addr: tuple[str, int], now: float) -> bool:
        """The source binding: the server's address and its pinned frame source port."""
        if addr[0] != self.hostname:
            return False
        src = (str(addr[0]), int(addr[1]))
        if self.source is None or (src != self.source and now - self._last_ok > self.repin_after):
            if self.source is not None:
                log.warning("natnet_source_changed old=%s:%d new=%s:%d", *self.source, *src)
            self.source = src
        if src != self.source:
            return False
        self._last_ok = now
        return True

    def _log_refused(self, *, force: bool = False) -> None:
        """One ``natnet_refused`` line at the first refusal, then at most one per
        :data:`REFUSED_LOG_EVERY` s, each with the count since the previous line."""
        n = self.refused - self._refused_logged
        now = time.monotonic()
        if n <= 0 or (not force and now - self._refused_log_t < REFUSED_LOG_EVERY):
            return
        self._refused_logged, self._refused_log_t = self.refused, now
        log.warning("natnet_refused count=%d total=%d last_from=%s", n, self.refused,
                    self.refused_from)

    def _relay(self, sock: socket.socket, unicast: bool) -> None:
        """Hand each frame from the server to the library (unicast: on the subscription
        socket, kept alive; multicast: on our group socket); refuse and count the rest."""
        assert self.server is not None
        out = self._out
        assert out is not None
        target = ("127.0.0.1", self.server.data_port)
        server = (self.hostname, self.command_port)
        keepalive = struct.pack("<HH", NAT_KEEPALIVE, 0)
        frame_id = struct.pack("<H", NAT_FRAMEOFDATA)
        sock.settimeout(min(0.2, self.keepalive))
        next_keepalive = time.monotonic() + self.keepalive
        while not self._stop.is_set():
            try:
                data, addr = sock.recvfrom(65535)
            except TimeoutError:
                data, addr = b"", ("", 0)
            except OSError as e:  # e.g. ICMP port unreachable while the server restarts
                self.last_error = repr(e)
                data, addr = b"", ("", 0)
                time.sleep(0.05)
            now = time.monotonic()
            if addr[0]:
                if data[:2] == frame_id and self._from_server(addr, now):
                    try:
                        out.sendto(data, target)
                        self.relayed += 1
                    except OSError as e:
                        self.errors += 1
                        self.last_error = repr(e)
                elif data[:2] == frame_id or addr[0] != self.hostname:
                    self.refused += 1
                    self.refused_from = f"{addr[0]}:{addr[1]}"
            self._log_refused()
            if unicast and now >= next_keepalive:
                next_keepalive = now + self.keepalive
                with contextlib.suppress(OSError):
                    sock.sendto(keepalive, server)
        if unicast:
            with contextlib.suppress(OSError):
                sock.sendto(struct.pack("<HH", NAT_DISCONNECT, 0), server)
            sock.close()
            self._sub_sock = None

    def _run(self) -> None:
        mc = self._mc
        names = self.body_names or [str(self.body_name)]
        first = names[0]
        seqs = dict.fromkeys(names, 0)
        missing = 0
        while not self._stop.is_set():
            if mc is None:
                try:
                    mc = self._mc = self._connect_library()
                except Exception as e:  # noqa: BLE001 - counted; retried
                    self.errors += 1
                    self.last_error = f"library reconnect failed: {e!r}"
                    time.sleep(0.5)
                    continue
            try:
                mc.waitForNextFrame()
                if self._stop.is_set():
                    break
                t = self._clock()
                rbs = mc.rigidBodies
                got = [(n, rbs.get(n)) for n in names]
            except Exception as e:  # library error: counted, loop goes on
                self.errors += 1
                self.last_error = repr(e)
                time.sleep(0.01)
                continue
            out: list[tuple[str, Any]] = []
            for name, rb in got:
                if rb is None:
                    self.untracked += 1
                    continue
                frame = self._frame(seqs[name], t, rb)
                if frame is not None:
                    seqs[name] += 1
                    out.append((name, frame))
            if not out and all(rb is None for _, rb in got):
                missing += 1
                known = self.server is not None and any(n in self.server.rigid_bodies for n in names)
                if known and missing >= RECONNECT_AFTER:
                    # the server streams the body (its model list said so) but the library
                    # never learnt its name: its own model-definition request was lost
                    # (UDP, a loaded host); a new client asks again
                    missing = 0
                    self.reconnects += 1
                    self.last_error = f"{names[0]!r} missing from the library's model list: reconnected"
                    self._mc = mc = None  # the old client's sockets go first
                continue
            missing = 0
            if not out:
                continue
            head = out[0][1] if out[0][0] == first else None
            with self._cond:
                if head is not None:
                    self._latest = head
                self.frames += len(out)
                self._cond.notify_all()
            if self.loop is None:
                continue
            try:
                if self.on_frame is not None and head is not None:
                    self.loop.call_soon_threadsafe(self.on_frame, head)
                if self.on_bodies is not None:
                    self.loop.call_soon_threadsafe(self.on_bodies, out)
            except RuntimeError:  # loop closed
                self.callback_errors += 1

    def _frame(self, seq: int, t: float, rb: Any) -> Any:
        """One body's pose as a frame (project conventions), or None (counted) if the
        frame factory refuses it."""
        p = rb.position
        q = rb.rotation
        x, y, z = float(p[0]), float(p[1]), float(p[2])
        qw, qx, qy, qz = float(q.w), float(q.x), float(q.y), float(q.z)
        if self.up_axis == "y":
            x, y, z = x, -z, y
            qx, qy, qz = qx, -qz, qy
        try:
            return self._make(seq, t, x, y, z, qw, qx, qy, qz, True)
        except Exception as e:  # a bad pose for frame_factory: counted, loop goes on
            self.errors += 1
            self.last_error = repr(e)
            return None
