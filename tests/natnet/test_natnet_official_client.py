"""OptiTrack's own NatNet SDK Python client (PyPI ``natnetsdk`` 4.1.1: the SDK's
``NatNetClient.py``, unmodified) against the emulator's server, in its own process, for
NatNet 3.0 and 4.1, unicast and multicast (multicast in a private network namespace: see
conftest.py). Every received frame is checked exactly: frame number, rigid-body id,
position and quaternion equal to the served pose rounded to float32."""

from __future__ import annotations

from typing import Any

import natnetsdk.NatNetClient  # noqa: F401 - a declared test dependency: missing must fail
import pytest
from natnet_harness import MOTIVE_OF, ServerProc, wire_pose

GROUP = "239.255.42.99"  # Motive's default multicast group

CASES = [
    pytest.param({"version": "3.0", "up": "z"}, id="natnet3.0-unicast-zup"),
    pytest.param({"version": "4.1", "up": "y"}, id="natnet4.1-unicast-yup"),
    pytest.param(
        {"version": "3.0", "up": "y", "multicast": GROUP, "netns": True},
        id="natnet3.0-multicast-yup",
    ),
    pytest.param(
        {"version": "4.1", "up": "z", "multicast": GROUP, "netns": True},
        id="natnet4.1-multicast-zup",
    ),
]


def check_frames(r: dict[str, Any], server: ServerProc, n_min: int) -> None:
    major, minor = (int(v) for v in server.version.split("."))
    assert r["run"] and r["connected"], r
    assert r["natnet_version"] == [major, minor, 0, 0]  # from SERVERINFO
    assert r["stream_version"] == [major, minor, 0, 0]  # the layout it parses with
    assert r["server_version"] == [*MOTIVE_OF[server.version], 0, 0]
    assert r["application"] == "mambo-gs NatNet emulator"
    # neither of the client's threads died on a frame it could not parse
    assert r["command_thread_alive"] and r["data_thread_alive"]
    frames = r["frames"]
    assert len(frames) >= n_min, f"{len(frames)} frames, skipped {r['skipped']}"
    numbers = [f["frame"] for f in frames]
    assert all(a < b for a, b in zip(numbers, numbers[1:], strict=False)), numbers
    stamps = [f["timestamp"] for f in frames]
    assert all(a < b for a, b in zip(stamps, stamps[1:], strict=False))
    for f in frames:
        pos, rot = wire_pose(f["frame"], server.up)
        assert f["rigid_body_count"] == 1
        assert f["bodies"] == [[1, pos, rot]], f  # exact: float32 on the wire


@pytest.mark.parametrize("server", CASES, indirect=True)
def test_official_client_receives_exact_frames(server: ServerProc) -> None:
    """Unicast: the client listens on its command socket (the address its NAT_CONNECT and
    keepalives come from), so frames reach it only if the server sends them there.
    Multicast: it joins the group on its data socket, the server sends to the group."""
    r = server.official_client(frames=120)
    check_frames(r, server, 100)
    if not server.multicast:
        assert r["command_socket"][0] == "127.0.0.1"


@pytest.mark.parametrize(
    "server", [pytest.param({"version": "4.1", "body": "cf7", "body_id": 7}, id="id7")],
    indirect=True,
)  # fmt: skip
def test_two_official_clients_each_get_the_unicast_stream(server: ServerProc) -> None:
    """Unicast subscribers are addresses, not hosts: two clients on one host both get
    every frame (with the old per-IP subscriber list only one could)."""
    import concurrent.futures

    with concurrent.futures.ThreadPoolExecutor(2) as ex:
        results = list(ex.map(lambda _: server.official_client(frames=60), range(2)))
    for r in results:
        assert r["natnet_version"] == [4, 1, 0, 0]
        assert len(r["frames"]) >= 50
        for f in r["frames"]:
            pos, rot = wire_pose(f["frame"], server.up)
            assert f["bodies"] == [[7, pos, rot]]
    assert results[0]["command_socket"] != results[1]["command_socket"]
