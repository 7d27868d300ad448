"""Sealed mocap frames and drone telemetry, and the operator requests' two targets
(protocol.auth.SealCodec, OperatorCodec(target=...); docs/protocol.md section 3a)."""

from __future__ import annotations

import pytest

from mambo.errors import AuthError, ConfigError, ProtocolError
from protocol.auth import SEAL_LEN, OperatorCodec, SealCodec, generate_key, seal_counter0
from protocol.messages import DroneTelemetry, MocapFrame, OperatorRequest, StationTelemetry
from protocol.wire import encode_message

KEY = bytes(range(32))
F = MocapFrame(7, 1.25, 0.1, -0.2, 1.0, 1.0, 0.0, 0.0, 0.0)


def test_round_trip_and_counters() -> None:
    tx, rx = SealCodec(MocapFrame, "d1", KEY, counter0=10), SealCodec(MocapFrame, "d1", KEY)
    for _ in range(3):
        assert rx.decode(tx.encode(F)) == F
    assert tx.counter == 13 and rx.replay.highest == 12
    assert len(tx.encode(F)) == len(encode_message(F)) + SEAL_LEN


@pytest.mark.parametrize("who", ["no key", "other key", "other drone", "telemetry domain"])
def test_forgeries_are_refused(who: str) -> None:
    rx = SealCodec(MocapFrame, "d1", KEY)
    if who == "no key":
        data = encode_message(F) + bytes(SEAL_LEN)
    elif who == "other key":
        data = SealCodec(MocapFrame, "d1", generate_key()).encode(F)
    elif who == "other drone":
        data = SealCodec(MocapFrame, "d2", KEY).encode(F)
    else:  # the drone's telemetry key domain is not the mocap's
        rx = SealCodec(DroneTelemetry, "d1", KEY)
        data = SealCodec(MocapFrame, "d1", KEY).encode(F)
    with pytest.raises(AuthError):
        rx.decode(data)
    assert rx.stats.bad_mac == 1 and rx.stats.accepted == 0
    with pytest.raises(ProtocolError):
        rx.decode(encode_message(F))  # the plain message: refused too
    assert rx.stats.accepted == 0


def test_replay_and_stale_are_refused() -> None:
    tx, rx = SealCodec(MocapFrame, "d1", KEY, counter0=1000), SealCodec(MocapFrame, "d1", KEY)
    old = [tx.encode(F) for _ in range(100)]
    for d in old[50:]:
        rx.decode(d)
    for d in old:  # every one of them again: the 50 seen and the 50 older
        with pytest.raises(AuthError):
            rx.decode(d)
    assert rx.stats.accepted == 50 and rx.stats.replayed == 100


def test_restarted_sender_continues_above() -> None:
    rx = SealCodec(MocapFrame, "d1", KEY)
    a = SealCodec(MocapFrame, "d1", KEY, counter0=seal_counter0(1.7e9))
    for _ in range(1000):
        rx.decode(a.encode(F))
    b = SealCodec(MocapFrame, "d1", KEY, counter0=seal_counter0(1.7e9 + 1.0))  # 1 s later
    rx.decode(b.encode(F))
    assert rx.stats.accepted == 1001


def test_size_and_garbage() -> None:
    rx = SealCodec(DroneTelemetry, "d1", KEY)
    for junk in (b"", b"x" * SEAL_LEN, b"\xff" * 40, b"\x00" * 70000, bytearray(b"y" * 100)):
        with pytest.raises(ProtocolError):
            rx.decode(junk)  # type: ignore[arg-type]
    assert rx.stats.accepted == 0 and not rx.verify(b"\x00" * 70000)
    with pytest.raises(ConfigError):
        SealCodec(StationTelemetry, "d1", KEY)  # type: ignore[type-var]
    assert "key" not in repr(rx).lower().replace("drone_id", "")


def test_operator_targets_do_not_cross() -> None:
    req = OperatorRequest(5, 0.0, "estop")
    to_station = OperatorCodec("d1", KEY).encode(req)
    to_drone = OperatorCodec("d1", KEY, target="drone").encode(req)
    with pytest.raises(AuthError):
        OperatorCodec("d1", KEY, target="drone").decode(to_station)
    with pytest.raises(AuthError):
        OperatorCodec("d1", KEY).decode(to_drone)
    assert OperatorCodec("d1", KEY, target="drone").decode(to_drone) == req
    with pytest.raises(ConfigError):
        OperatorCodec("d1", KEY, target="relay")  # type: ignore[arg-type]
