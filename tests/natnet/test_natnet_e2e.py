"""NatNet end to end on loopback: emulator NatNetServer (own process) -> libmotioncapture,
alone and inside the ground station's NatNetSource, NatNet 3.0 and 4.1, unicast and
multicast. Poses are checked exactly (float32 on the wire, the frame number is encoded in
x because libmotioncapture does not expose it).

The server runs in a subprocess because the motioncapture binding holds the GIL while it
connects (see groundstation/mocap_natnet.py); that is also the deployment layout.
Multicast works here in the normal network namespace: the server sends with
IP_MULTICAST_IF 127.0.0.1 and libmotioncapture joins the group on 127.0.0.1.
"""

from __future__ import annotations

import asyncio
import socket
import time
from typing import Any

import motioncapture  # a declared dependency: a missing one must fail, not skip
import pytest
from natnet_harness import ServerProc, frame_of, free_udp_port, project_pose

from groundstation.mocap_natnet import NatNetError, NatNetFrame, NatNetSource, probe_server

GROUP = "239.255.42.99"


def check_pose(x: float, y: float, z: float, qw: float, qx: float, qy: float, qz: float) -> int:
    """Exact (float32) check of a project-frame pose against the demo trajectory."""
    k = frame_of(x)
    assert (x, y, z, qw, qx, qy, qz) == project_pose(k), k
    return k


def increasing(ks: list[int]) -> bool:
    return all(a < b for a, b in zip(ks, ks[1:], strict=False))


@pytest.mark.parametrize(
    "server",
    [
        pytest.param({"version": "3.0", "up": "z", "multicast": GROUP}, id="natnet3.0-zup"),
        pytest.param({"version": "4.1", "up": "y", "multicast": GROUP}, id="natnet4.1-yup"),
    ],
    indirect=True,
)
def test_raw_motioncapture_client_multicast(server: ServerProc) -> None:
    """The stock library alone (no project code on the client side), multicast. With a
    y-up server it sees Motive-default coordinates: (x, y, z)_motive = (x, z, -y)_ours."""
    mc = motioncapture.connect(
        "optitrack",
        {"hostname": "127.0.0.1", "port_command": str(server.command_port),
         "interface_ip": "127.0.0.1"},
    )  # fmt: skip
    ks = []
    t0 = time.monotonic()
    while len(ks) < 120 and time.monotonic() - t0 < 20:
        mc.waitForNextFrame()
        bodies = mc.rigidBodies
        assert set(bodies) == {"mambo1"}
        p, q = bodies["mambo1"].position, bodies["mambo1"].rotation
        if server.up == "y":
            ks.append(check_pose(p[0], -p[2], p[1], q.w, q.x, -q.z, q.y))
        else:
            ks.append(check_pose(p[0], p[1], p[2], q.w, q.x, q.y, q.z))
    assert len(ks) >= 120
    assert increasing(ks)
    del mc


SOURCE_CASES = [
    pytest.param({"version": "3.0", "up": "z"}, id="natnet3.0-unicast-zup"),
    pytest.param({"version": "4.1", "up": "y"}, id="natnet4.1-unicast-yup"),
    pytest.param({"version": "3.0", "up": "y", "multicast": GROUP}, id="natnet3.0-multicast-yup"),
    pytest.param({"version": "4.1", "up": "z", "multicast": GROUP}, id="natnet4.1-multicast-zup"),
]


@pytest.mark.parametrize("server", SOURCE_CASES, indirect=True)
async def test_natnet_source_end_to_end(server: ServerProc) -> None:
    """The station's NatNetSource: in unicast it subscribes from 127.0.0.1 (the interface
    of the route to the server) and relays to libmotioncapture; in multicast the library
    joins the group on that interface. Every frame exact, in order, none twice."""
    frames: list[Any] = []
    src = NatNetSource(
        "127.0.0.1",
        "mambo1",
        command_port=server.command_port,
        timeout=5.0,
        up_axis=server.up,
        on_frame=frames.append,
    )
    await asyncio.get_running_loop().run_in_executor(None, src.start)
    try:
        deadline = time.monotonic() + 20
        while len(frames) < 150 and time.monotonic() < deadline:
            await asyncio.sleep(0.05)
    finally:
        src.close()
    st = src.stats()
    print(f"NatNet {server.version} up={server.up}: {len(frames)} frames, stats {st}")
    assert len(frames) >= 150
    ks = [check_pose(f.x, f.y, f.z, f.qw, f.qx, f.qy, f.qz) for f in frames]
    assert increasing(ks)  # in order, no duplicates
    assert [f.seq for f in frames] == list(range(len(frames)))
    assert all(isinstance(f, NatNetFrame) and f.valid for f in frames)
    assert src.errors == 0 and src.untracked == 0
    assert src.latest() == frames[-1]
    assert st["natnet_version"] == server.version + ".0.0"
    assert st["interface_ip"] == "127.0.0.1"
    if server.multicast:
        assert st["transport"] == "multicast" and st["multicast_group"] == GROUP
        assert src.local_address is None and st["relayed"] >= len(frames)  # via the source check
    else:
        assert st["transport"] == "unicast" and st["relayed"] >= len(frames)
        assert src.local_address is not None and src.local_address[0] == "127.0.0.1"


@pytest.mark.parametrize("server", [{"body": "cf7", "body_id": 7}], indirect=True)
def test_rigid_body_by_id_poll_and_missing_bodies(server: ServerProc) -> None:
    info = probe_server("127.0.0.1", server.command_port, 1.0)
    assert info.rigid_bodies == {"cf7": 7} and info.data_port == server.data_port
    assert not info.multicast and info.natnet_version[:2] == (3, 0)
    with pytest.raises(NatNetError, match="not in the server"):
        NatNetSource("127.0.0.1", 99, command_port=server.command_port).start()
    with pytest.raises(NatNetError, match="not streamed"):
        NatNetSource("127.0.0.1", "nope", command_port=server.command_port).start()
    with pytest.raises(ValueError, match="interface_ip"):
        NatNetSource("127.0.0.1", 7, interface_ip="0.0.0.0")
    try:
        from protocol.messages import MocapFrame as factory
    except Exception:  # protocol package not landed: the built-in frame type
        factory = NatNetFrame  # type: ignore[assignment,misc]
    with NatNetSource(
        "127.0.0.1", 7, command_port=server.command_port, frame_factory=factory,
        interface_ip="127.0.0.1",
    ) as src:  # fmt: skip
        f = src.wait_frame(timeout=30.0)  # returns at the first frame; generous for a loaded machine
        assert isinstance(f, factory)
        assert f is not None and src.body_name == "cf7"
        check_pose(f.x, f.y, f.z, f.qw, f.qx, f.qy, f.qz)
        g = src.wait_frame(after_seq=f.seq + 10, timeout=30.0)
        assert g is not None and g.seq > f.seq + 10


def test_no_server_is_a_clear_error_not_a_hang() -> None:
    port = free_udp_port()
    t0 = time.monotonic()
    with pytest.raises(NatNetError, match="no NatNet server answered"):
        NatNetSource("127.0.0.1", "mambo1", command_port=port, timeout=0.5).start()
    assert time.monotonic() - t0 < 10.0  # bounded (0.5 s plus slack for a loaded machine)


def test_probe_binds_the_interface() -> None:
    """The probe (and the unicast subscription) come from the configured interface: a
    server bound to 127.0.0.2 sees requests from 127.0.0.2 when told to."""
    srv = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    srv.bind(("127.0.0.1", 0))
    srv.settimeout(5.0)
    port = srv.getsockname()[1]
    try:
        with pytest.raises(NatNetError):
            probe_server("127.0.0.1", port, 0.3, interface_ip="127.0.0.2")
        _data, addr = srv.recvfrom(100)
        assert addr[0] == "127.0.0.2"
    finally:
        srv.close()
