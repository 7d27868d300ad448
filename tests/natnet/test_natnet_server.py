"""NatNetServer in process: request handling, where frames go (unicast to the requesting
address, multicast to the group), packet layouts of every version as OptiTrack's own
client parses them, the Bitstream command, quaternion order, serve(), CLI options."""

from __future__ import annotations

import asyncio
import socket
import struct
import time
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Any

import pytest
from natnet_harness import f32
from natnetsdk.NatNetClient import NatNetClient

from drone_emulator.natnet_server import (
    DEFAULT_MULTICAST_GROUP,
    NAT_CONNECT,
    NAT_DISCONNECT,
    NAT_ECHORESPONSE,
    NAT_FRAMEOFDATA,
    NAT_KEEPALIVE,
    NAT_MODELDEF,
    NAT_REQUEST,
    NAT_REQUEST_MODELDEF,
    NAT_RESPONSE,
    NAT_SERVERINFO,
    NAT_UNRECOGNIZED_REQUEST,
    SUPPORTED_VERSIONS,
    NatNetServer,
    server_from_options,
)
from groundstation.mocap_natnet import connect_packet


@dataclass(frozen=True, slots=True)
class FakeMocapFrame:  # duck-typed protocol.MocapFrame
    seq: int
    t: float
    x: float
    y: float
    z: float
    qw: float
    qx: float
    qy: float
    qz: float
    valid: bool = True


def udp(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.settimeout(5.0)
    return s


@pytest.fixture
def srv() -> Iterator[NatNetServer]:
    with NatNetServer("127.0.0.1", 0, 1511, {"mambo1": 1, "other": 2}) as s:
        yield s


def request(sock: socket.socket, srv: NatNetServer, msg_id: int, payload: bytes = b"") -> bytes:
    sock.sendto(struct.pack("<HH", msg_id, len(payload)) + payload, (srv.host, srv.command_port))
    return sock.recvfrom(65535)[0]


def command(sock: socket.socket, srv: NatNetServer, text: str) -> bytes:
    return request(sock, srv, NAT_REQUEST, text.encode() + b"\0")


def no_packet(sock: socket.socket, wait: float = 0.2) -> bool:
    sock.settimeout(wait)
    try:
        sock.recvfrom(65535)
    except TimeoutError:
        return True
    finally:
        sock.settimeout(5.0)
    return False


def official_unpack(pkt: bytes, version: tuple[int, int]) -> tuple[int, Any]:
    """OptiTrack's client's own frame parser (a private method of NatNetClient)."""
    assert struct.unpack_from("<HH", pkt) == (NAT_FRAMEOFDATA, len(pkt) - 4)
    unpack = NatNetClient()._NatNetClient__unpack_mocap_data  # type: ignore[attr-defined]
    offset, data = unpack(pkt[4:], len(pkt) - 4, *version)
    return int(offset), data


def test_serverinfo_modeldef_and_bad_requests(srv: NatNetServer) -> None:
    with udp() as cmd:
        info = request(cmd, srv, NAT_CONNECT)
        assert len(info) == 284 and struct.unpack_from("<H", info)[0] == NAT_SERVERINFO
        assert info[4:28] == b"mambo-gs NatNet emulator"
        assert tuple(info[260:264]) == (2, 0, 0, 0)  # Motive 2.0 streamed NatNet 3.0
        assert tuple(info[264:268]) == (3, 0, 0, 0)
        assert struct.unpack_from("<QH?4s", info, 268) == (10**9, 1511, False, bytes(4))
        assert srv.subscribers == [cmd.getsockname()]
        md = request(cmd, srv, NAT_REQUEST_MODELDEF)
        assert struct.unpack_from("<Hhi", md) == (NAT_MODELDEF, len(md) - 4, 2)
        assert struct.unpack_from("<i", md, 8)[0] == 1 and md[12:19] == b"mambo1\0"
        assert struct.unpack_from("<ii", md, 19) == (1, -1)
        echo = request(cmd, srv, 12, b"abcd")
        assert struct.unpack_from("<H", echo)[0] == NAT_ECHORESPONSE and echo[4:8] == b"abcd"
        assert struct.unpack_from("<H", request(cmd, srv, 77))[0] == NAT_UNRECOGNIZED_REQUEST
        cmd.sendto(b"\x01", (srv.host, srv.command_port))  # runt packet: ignored, counted
        request(cmd, srv, NAT_CONNECT)  # still alive
        assert srv.stats["bad_requests"] == 2 and srv.stats["connects"] == 2


def test_official_connect_payload_is_recorded_and_answered_with_the_server_version() -> None:
    with NatNetServer("127.0.0.1", 0, natnet_version=(3, 0)) as srv, udp() as cmd:
        cmd.sendto(connect_packet((4, 1, 0, 0)), (srv.host, srv.command_port))
        info = cmd.recvfrom(65535)[0]
        assert tuple(info[264:268]) == (3, 0, 0, 0)
        assert srv.client_versions == {cmd.getsockname(): (4, 1, 0, 0)}


@pytest.mark.parametrize("version", SUPPORTED_VERSIONS, ids=lambda v: f"{v[0]}.{v[1]}")
@pytest.mark.parametrize("up", ["z", "y"])
def test_frame_layout_as_the_official_client_parses_it(version: tuple[int, int], up: str) -> None:
    """3.0/3.1: no precision timestamp; 4.0: + precision timestamp; 4.1: + byte counts and
    assets. The official parser must consume exactly the packet (bar the end-of-data tag,
    which it does not read) and find every value."""
    srv = NatNetServer(natnet_version=version, up_axis=up, rigid_bodies={"a": 1, "b": 2})
    bodies = [(1, 0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7), (2, 1.0, 2.0, 3.0, 0.0, 0.0, 0.0, 1.0, False)]
    pkt = srv.frame_packet(7, 1.5, bodies)
    offset, data = official_unpack(pkt, version)
    assert offset == len(pkt) - 4 - 4 and pkt[-4:] == bytes(4)
    assert len(pkt) - 4 == {(3, 0): 154, (3, 1): 154, (4, 0): 162, (4, 1): 198}[version]
    assert data.prefix_data.frame_number == 7
    rbs = data.rigid_body_data.rigid_body_list
    assert [(r.id_num, r.tracking_valid) for r in rbs] == [(1, True), (2, False)]
    if up == "z":
        assert rbs[0].pos == (f32(0.1), f32(0.2), f32(0.3))
        assert rbs[0].rot == (f32(0.4), f32(0.5), f32(0.6), f32(0.7))
    else:  # Motive default: (x, y, z)_motive = (x, z, -y)_ours, same for the vector part
        assert rbs[0].pos == (f32(0.1), f32(0.3), f32(-0.2))
        assert rbs[0].rot == (f32(0.4), f32(0.6), f32(-0.5), f32(0.7))
    suffix = data.suffix_data
    assert suffix.timestamp == 1.5
    assert suffix.stamp_camera_mid_exposure == suffix.stamp_transmit == 1_500_000_000
    assert suffix.param == 0
    if version >= (4, 0):
        assert suffix.prec_timestamp_secs == 0 and suffix.prec_timestamp_frac_secs == 0
    md = srv.model_def_packet()
    unpack_dd = NatNetClient()._NatNetClient__unpack_data_descriptions  # type: ignore[attr-defined]
    off, dd = unpack_dd(md[4:], len(md) - 4, *version)
    assert off == len(md) - 4
    assert [(r.sz_name, r.id_num, r.parent_id) for r in dd.rigid_body_list] == [
        (b"a", 1, -1),
        (b"b", 2, -1),
    ]


def test_unicast_goes_to_each_requesting_address_only() -> None:
    """Frames go to where NAT_CONNECT came from (as the official client expects), for
    every client, not to (client ip, data port); disconnect and keepalive as in Motive."""
    with udp() as data_port_listener:
        data_port = data_port_listener.getsockname()[1]
        with NatNetServer("127.0.0.1", 0, data_port) as srv, udp() as a, udp() as b:
            request(a, srv, NAT_CONNECT)
            request(b, srv, NAT_CONNECT)
            assert set(srv.subscribers) == {a.getsockname(), b.getsockname()}
            assert srv.publish(1, 0.0, [(1, 0, 0, 0, 0, 0, 0, 1)]) == 2
            for s in (a, b):
                pkt, addr = s.recvfrom(65535)
                assert struct.unpack_from("<Hhi", pkt) == (NAT_FRAMEOFDATA, len(pkt) - 4, 1)
                assert addr == (srv.host, srv.command_port)  # sent from the command socket
            assert no_packet(data_port_listener)
            a.sendto(struct.pack("<HH", NAT_DISCONNECT, 0), (srv.host, srv.command_port))
            b.sendto(struct.pack("<HH", NAT_KEEPALIVE, 0), (srv.host, srv.command_port))
            deadline = time.monotonic() + 5
            while srv.stats["keepalives"] < 1 and time.monotonic() < deadline:
                time.sleep(0.01)
            assert srv.subscribers == [b.getsockname()]
            assert srv.publish(2, 0.0, []) == 1
            assert no_packet(a)


def test_silent_unicast_subscribers_expire() -> None:
    with NatNetServer("127.0.0.1", 0, unicast_timeout=0.2) as srv, udp() as a:
        request(a, srv, NAT_CONNECT)
        assert srv.publish(1, 0.0, []) == 1
        time.sleep(0.5)
        assert srv.publish(2, 0.0, []) == 0
        assert srv.subscribers == [] and srv.stats["expired"] == 1


def test_bitstream_query_and_per_client_switch() -> None:
    """``Bitstream`` reports the client's stream version; ``Bitstream,3.0`` switches only
    that unicast client (the official client's set_nat_net_version)."""
    with NatNetServer("127.0.0.1", 0, natnet_version=(4, 1)) as srv, udp() as a, udp() as b:
        request(a, srv, NAT_CONNECT)
        request(b, srv, NAT_CONNECT)
        assert command(a, srv, "Bitstream") == struct.pack("<HH", NAT_RESPONSE, 14) + b"Bitstream,4.1\0"
        assert command(a, srv, "Bitstream,3.0") == struct.pack("<HHi", NAT_RESPONSE, 4, 0)
        assert command(a, srv, "Bitstream,2.9") == struct.pack("<HHi", NAT_RESPONSE, 4, -1)
        assert command(a, srv, "TimelinePlay") == struct.pack("<HHi", NAT_RESPONSE, 4, 0)
        assert command(a, srv, "Bitstream")[4:] == b"Bitstream,3.0\0"
        assert srv.subscriber_version(a.getsockname()) == (3, 0)
        assert srv.subscriber_version(b.getsockname()) == (4, 1)
        srv.publish(9, 2.0, [(1, 0.25, 0.5, 1.0, 0.0, 0.0, 0.0, 1.0)])
        for s, version in ((a, (3, 0)), (b, (4, 1))):
            pkt = s.recvfrom(65535)[0]
            offset, data = official_unpack(pkt, version)
            assert offset == len(pkt) - 8
            assert data.rigid_body_data.rigid_body_list[0].pos == (0.25, 0.5, 1.0)
    with NatNetServer("127.0.0.1", 0, multicast_group=DEFAULT_MULTICAST_GROUP) as srv, udp() as a:
        request(a, srv, NAT_CONNECT)
        assert command(a, srv, "Bitstream,3.0") == struct.pack("<HHi", NAT_RESPONSE, 4, -1)


def test_multicast_to_the_group_from_the_bind_address() -> None:
    group = DEFAULT_MULTICAST_GROUP
    member = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    member.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    member.setsockopt(
        socket.IPPROTO_IP,
        socket.IP_ADD_MEMBERSHIP,
        socket.inet_aton(group) + socket.inet_aton("127.0.0.1"),
    )
    member.bind((group, 0))
    member.settimeout(5.0)
    data_port = member.getsockname()[1]
    with member, NatNetServer(
        "127.0.0.1", 0, data_port, multicast_group=group, natnet_version=(4, 1)
    ) as srv, udp() as client:
        info = request(client, srv, NAT_CONNECT)
        assert struct.unpack_from("<H?4s", info, 276) == (data_port, True, socket.inet_aton(group))
        assert srv.publish(3, 1.0, [(1, 0.5, 0.25, 2.0, 0.0, 0.0, 0.0, 1.0)]) == 1
        pkt, addr = member.recvfrom(65535)
        assert addr[0] == "127.0.0.1"
        _, data = official_unpack(pkt, (4, 1))
        assert data.prefix_data.frame_number == 3
        assert data.rigid_body_data.rigid_body_list[0].pos == (0.5, 0.25, 2.0)
        assert no_packet(client)  # no unicast copy in multicast mode
        assert srv.stats["packets_sent"] == 1


def test_bind_address() -> None:
    """The server answers only on its bind address (Motive's Local Interface)."""
    with NatNetServer("127.0.0.2", 0) as srv, udp() as cmd:
        assert srv.host == "127.0.0.2"
        request(cmd, srv, NAT_CONNECT)
        srv.publish(1, 0.0, [])
        assert cmd.recvfrom(65535)[1] == ("127.0.0.2", srv.command_port)
        cmd.sendto(struct.pack("<HH", NAT_CONNECT, 0), ("127.0.0.1", srv.command_port))
        assert no_packet(cmd)


def rigid_bodies_of(pkt: bytes) -> list[tuple[Any, ...]]:
    """NatNet 3.0 frame: header, frame no., 0 marker sets, 0 other markers, rigid bodies."""
    assert struct.unpack_from("<H", pkt)[0] == NAT_FRAMEOFDATA
    assert struct.unpack_from("<H", pkt, 2)[0] == len(pkt) - 4
    (n,) = struct.unpack_from("<i", pkt, 16)
    return [struct.unpack_from("<i7ffh", pkt, 20 + 38 * i) for i in range(n)]


def test_publish_mocap_converts_wxyz_to_natnet_xyzw(srv: NatNetServer) -> None:
    with udp() as cmd:
        request(cmd, srv, NAT_CONNECT)
        f = FakeMocapFrame(5, 1.25, 0.1, -0.2, 1.0, 0.9, 0.1, 0.2, 0.3)
        assert srv.publish_mocap(f, 1) == 1
        pkt = cmd.recvfrom(65535)[0]
        assert struct.unpack_from("<i", pkt, 4)[0] == 5
        (rb,) = rigid_bodies_of(pkt)
        assert rb[0] == 1
        assert rb[1:4] == (f32(0.1), f32(-0.2), 1.0)
        assert rb[4:8] == (f32(0.1), f32(0.2), f32(0.3), f32(0.9))  # qx, qy, qz, qw
        assert rb[9] & 1 == 1
        srv.publish_mocap(FakeMocapFrame(6, 1.3, 0, 0, 0, 1, 0, 0, 0, valid=False), 2)
        (rb,) = rigid_bodies_of(cmd.recvfrom(65535)[0])
        assert rb[0] == 2 and rb[9] & 1 == 0  # untracked: the client drops it


def test_options_are_validated() -> None:
    with pytest.raises(ValueError):
        NatNetServer(natnet_version=(2, 9))
    with pytest.raises(ValueError):
        NatNetServer(up_axis="x")
    with pytest.raises(ValueError, match="multicast"):
        NatNetServer(multicast_group="10.0.0.1")
    with pytest.raises(OSError):
        NatNetServer(host="not-an-address")


async def test_serve_async_iterable(srv: NatNetServer) -> None:
    with udp() as cmd:
        request(cmd, srv, NAT_CONNECT)
        q: asyncio.Queue[Any] = asyncio.Queue()

        async def frames() -> Any:
            while (f := await q.get()) is not False:
                yield f

        task = asyncio.create_task(srv.serve(frames(), rigid_body_id=1))
        for k in range(5):
            await q.put(FakeMocapFrame(k, k / 120, 0.01 * k, 0, 1, 1, 0, 0, 0))
        await q.put(None)  # skipped (a lost mocap sample)
        await q.put(False)
        await asyncio.wait_for(task, 5)
        got = [struct.unpack_from("<i", cmd.recvfrom(65535)[0], 4)[0] for _ in range(5)]
        assert got == [0, 1, 2, 3, 4]
        assert srv.stats["frames_published"] == 5


def test_drone_emulator_run_natnet_options() -> None:
    from drone_emulator.cli import build_parser

    p = build_parser()
    a = p.parse_args(["run", "--natnet", "1510"])
    assert (a.natnet, a.natnet_bind, a.natnet_multicast, a.natnet_version, a.natnet_up) == (
        1510, "127.0.0.1", None, "3.0", "z",
    )  # fmt: skip
    a = p.parse_args(["run", "--natnet", "0", "--natnet-multicast", "--natnet-version", "4.1",
                      "--natnet-up", "y", "--natnet-bind", "127.0.0.2"])  # fmt: skip
    assert (a.natnet_multicast, a.natnet_version, a.natnet_up, a.natnet_bind) == (
        "239.255.42.99", "4.1", "y", "127.0.0.2",
    )  # fmt: skip
    a = p.parse_args(["run", "--natnet", "0", "--natnet-multicast", "239.1.2.3"])
    assert a.natnet_multicast == "239.1.2.3"
    with pytest.raises(SystemExit):
        p.parse_args(["run", "--natnet-version", "4.0"])
    srv = server_from_options(0, {"mambo1": 1}, bind="127.0.0.2", multicast="239.1.2.3",
                              version="4.1", up="y")  # fmt: skip
    assert (srv.host, srv.multicast_group, srv.natnet_version, srv.up_axis, srv.data_port) == (
        "127.0.0.2", "239.1.2.3", (4, 1), "y", 1511,
    )  # fmt: skip
