"""Commands as UDP datagrams beside zenoh (protocol.command_udp): authenticated hellos that
cannot be forged or replayed to redirect a drone's commands, and a loopback round trip
through the real asyncio endpoints (reordered datagrams are delivered, not dropped)."""

from __future__ import annotations

import asyncio

import pytest

from mambo.errors import AuthError, ConfigError, ProtocolError
from protocol.auth import CommandCodec
from protocol.command_udp import (
    DroneCommandSocket,
    HelloCodec,
    HelloTracker,
    StationCommandSocket,
    endpoint_hostport,
    parse_hostport,
    peek,
)
from protocol.messages import Command

KEY = bytes(range(32))


def test_hello_round_trip_and_refusals():
    c = HelloCodec("d1", KEY)
    data = c.encode(b"n" * 8, 5)
    h = c.decode(data)
    assert (h.drone_id, h.nonce, h.counter) == ("d1", b"n" * 8, 5) and peek(data) == h
    with pytest.raises(AuthError):
        HelloCodec("d1", bytes(32)).decode(data)  # another key
    with pytest.raises(AuthError):
        c.decode(data[:-1] + bytes([data[-1] ^ 1]))  # tampered tag
    with pytest.raises(AuthError):
        HelloCodec("d2", KEY).decode(HelloCodec("d2", KEY).encode(b"n" * 8, 1)[:-8] + data[-8:])
    for junk in (b"", b"MH1", b"XX1" + data[3:], data[:5] + b"\xc1" + data[6:], b"MH1" + b"\x00" * 600):
        with pytest.raises(ProtocolError):
            c.decode(junk)


def test_tracker_refuses_replays_and_old_boots():
    t = HelloTracker()
    a, b = ("10.0.0.2", 4000), ("10.9.9.9", 6666)
    n1, n2 = b"1" * 8, b"2" * 8
    assert t.offer(0.0, peek(HelloCodec("d", KEY).encode(n1, 1)), a)
    assert not t.offer(0.5, peek(HelloCodec("d", KEY).encode(n1, 1)), b)  # replayed counter
    assert t.offer(1.0, peek(HelloCodec("d", KEY).encode(n1, 2)), a)
    assert t.offer(2.0, peek(HelloCodec("d", KEY).encode(n2, 1)), a)  # the drone rebooted
    assert not t.offer(2.5, peek(HelloCodec("d", KEY).encode(n1, 99)), b)  # an old boot's hello
    assert t.target(3.0) == a and t.replayed == 2
    assert t.target(10.0) is None  # stale: back to zenoh


def test_addresses():
    assert parse_hostport("127.0.0.1:7448", "k") == ("127.0.0.1", 7448)
    assert parse_hostport("[::1]:9", "k") == ("::1", 9)
    assert endpoint_hostport("tcp/127.0.0.1:7447") == ("127.0.0.1", 7447)
    assert endpoint_hostport("udp/[::1]:7447#iface=lo") == ("::1", 7447)
    with pytest.raises(ConfigError, match="runtime.command_udp: 'x' is not host:port"):
        parse_hostport("x", "runtime.command_udp")


async def test_loopback_round_trip_delivers_reordered_datagrams():
    station = StationCommandSocket({"d1": KEY})
    await station.open("127.0.0.1", 0)
    got: list[bytes] = []
    drone = DroneCommandSocket("d1", KEY, station.local, got.append)
    await drone.open()
    enc = CommandCodec("d1", KEY)
    pkts = [enc.encode(Command(s, 0.03 * s, 0.01, 0.0)) for s in range(1, 11)]
    assert not station.send("d1", pkts[0])  # no hello yet: the caller falls back to zenoh
    drone.tick(0.0)
    for _ in range(100):
        await asyncio.sleep(0.01)
        if station.target("d1") is not None:
            break
    assert station.target("d1") is not None
    order = [1, 0, 3, 2, 5, 4, 7, 6, 9, 8]  # every pair swapped
    for i in order:
        assert station.send("d1", pkts[i])
    for _ in range(100):
        await asyncio.sleep(0.01)
        if len(got) == 10:
            break
    assert got == [pkts[i] for i in order]  # nothing dropped for arriving out of order
    dec = CommandCodec("d1", KEY)
    assert sorted(dec.decode(p).seq for p in got) == list(range(1, 11))
    station._received(b"MH1junk", ("127.0.0.1", 1))
    assert station.bad_hellos == 1
    drone.close()
    station.close()
