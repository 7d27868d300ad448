"""Issue 12, replay protection across restarts: the station epoch (fencing token) in every
command, the drone's boot id under the command MAC, stepping down (pure cores, no network;
the attacks from an outside process are in tests/test_security.py)."""

from __future__ import annotations

import pytest

from groundstation.config import DroneConfig
from groundstation.events import SteppedDown
from groundstation.station import DroneStation
from mambo.design.outer_lqr import design_outer
from mambo.errors import AuthError, SafetyError
from protocol.auth import CommandCodec, station_epoch
from protocol.messages import Command, DroneTelemetry, MocapFrame
from protocol.vocab import CommandFlags

KEY = bytes(range(32))
E1, E2 = 1_765_770_000, 1_765_770_100


def test_station_epoch_is_the_start_second_or_above_the_active_one():
    assert station_epoch(1_765_770_000.9) == E1
    assert station_epoch(1_765_770_000.9, active=E1) == E1 + 1  # same second: strictly above
    assert station_epoch(1_765_770_000.9, active=E2) == E2 + 1  # the active's clock was ahead
    assert station_epoch(E2 + 50.0, active=E1) == E2 + 50


def test_commands_of_a_lower_epoch_are_fenced_a_higher_one_switches_over():
    old, new, rx = CommandCodec("1", KEY), CommandCodec("1", KEY), CommandCodec("1", KEY)
    assert rx.decode(old.encode(Command(100, 1.0, 0.0, 0.0, epoch=E1))).epoch == E1
    assert rx.epoch == E1
    # the newer station: its seqs may even be lower (its own numbering): a fresh window
    assert rx.decode(new.encode(Command(50, 0.1, 0.0, 0.0, epoch=E2))).epoch == E2
    assert rx.epoch == E2
    with pytest.raises(AuthError, match="fenced"):
        rx.decode(old.encode(Command(101, 1.03, 0.0, 0.0, epoch=E1)))
    with pytest.raises(AuthError, match="fenced"):  # epoch 0 (absent on the wire) too
        rx.decode(old.encode(Command(102, 1.06, 0.0, 0.0)))
    assert rx.decode(new.encode(Command(51, 0.13, 0.0, 0.0, epoch=E2))).seq == 51
    with pytest.raises(AuthError, match="replayed"):
        rx.decode(new.encode(Command(51, 0.13, 0.0, 0.0, epoch=E2)))
    s = rx.stats.as_dict()
    assert (s["accepted"], s["fenced"], s["replayed"], s["bad_mac"]) == (3, 2, 1, 0)
    assert "fenced" not in CommandCodec("1", KEY).stats.as_dict()  # absent while 0 (lab JSON)


def test_a_command_made_for_another_boot_fails_the_mac():
    tx = CommandCodec("1", KEY, boot=0x1234)
    pkt = tx.encode(Command(1, 0.0, 0.0, 0.0, epoch=E1))
    assert CommandCodec("1", KEY, boot=0x1234).decode(pkt).epoch == E1
    restarted = CommandCodec("1", KEY, boot=0x9999)
    with pytest.raises(AuthError, match="bad MAC"):
        restarted.decode(pkt)
    assert restarted.stats.bad_mac == 1 and restarted.epoch == 0
    assert len(pkt) == len(CommandCodec("1", KEY).encode(Command(1, 0.0, 0.0, 0.0))) + 5  # uint32 epoch


@pytest.fixture(scope="module")
def design():
    return design_outer()


def _tel(mode: str, *, boot: int, epoch: int) -> DroneTelemetry:
    return DroneTelemetry(0.0, mode, *([0.0] * 13), boot=boot, epoch=epoch)


def _airborne(st: DroneStation, rx: CommandCodec) -> float:
    """Mocap at rest, take-off, climb: returns the time; the drone side decodes with ``rx``."""
    t = 0.0
    for i in range(40):
        t = i / 120
        st.on_mocap(t, MocapFrame(i, t, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0))
    st.on_drone_telemetry(t, _tel("idle", boot=rx.boot, epoch=0))
    st.operator(t, "takeoff")
    for k in range(60):
        t += 0.03
        st.on_mocap(t, MocapFrame(100 + k, t, 0.0, 0.0, min(1.0, 0.05 * k), 1.0, 0.0, 0.0, 0.0))
        st.on_drone_telemetry(t, _tel("flight", boot=rx.boot, epoch=rx.epoch))
        data, _ = st.tick(t)
        if data is not None:
            rx.decode(data)
    return t


def test_a_station_steps_down_when_the_drone_follows_a_higher_epoch(design):
    rx = CommandCodec("1", KEY, boot=77)  # the drone's codec (boot id 77)
    st = DroneStation(DroneConfig(), CommandCodec("1", KEY), design, epoch=E1)
    t = _airborne(st, rx)
    assert st.codec.boot == 77, "the boot id is learned from the drone's telemetry"
    assert rx.epoch == E1 and rx.stats.accepted > 10 and rx.stats.bad_mac <= 1
    assert st.mode == "flight"
    st.take_events()
    # a newer station took the drone over: its telemetry reports epoch E2
    t += 0.03
    st.on_drone_telemetry(t, _tel("flight", boot=77, epoch=E2))
    ev = st.take_events()
    down = [e for e in ev if isinstance(e, SteppedDown)]
    assert len(down) == 1 and (down[0].epoch, down[0].drone_epoch, down[0].mode) == (E1, E2, "flight")
    assert st.mode == "idle"
    for _ in range(10):
        t += 0.03
        data, _ = st.tick(t)
        assert data is None, "a stepped-down station sends nothing"
    s = st.status(t)
    assert s["stepped_down"] == E2 and s["epoch"] == E1 and s["drone_epoch"] == E2
    with pytest.raises(SafetyError, match="newer station"):
        st.operator(t, "takeoff")
    st.on_drone_telemetry(t, _tel("flight", boot=77, epoch=E2))
    assert not [e for e in st.take_events() if isinstance(e, SteppedDown)], "one event per epoch"
    st.epoch = E2 + 1  # taking over again (a standby's max(active + 1, now))
    assert st.stepped_down == 0


def test_estop_of_an_old_station_is_fenced_at_the_drone():
    rx = CommandCodec("1", KEY)
    new = CommandCodec("1", KEY)
    rx.decode(new.encode(Command(10, 0.0, 0.0, 0.0, flags=CommandFlags.ARM, epoch=E2)))
    old = CommandCodec("1", KEY)
    with pytest.raises(AuthError, match="fenced"):
        rx.decode(old.encode(Command(10**6, 0.0, 0.0, 0.0, flags=CommandFlags.ESTOP, epoch=E1)))


def test_operator_requests_are_bound_to_the_instance_and_expire():
    from protocol.auth import REQUEST_TTL_MAX, request_refusal
    from protocol.messages import OperatorRequest

    def code(req, bind=E1, now=100.0):
        why = request_refusal(req, bind, now)
        return None if why is None else why[0]

    assert code(OperatorRequest(1, 0.0, "status")) is None  # how an operator learns bind/now
    assert code(OperatorRequest(2, 0.0, "takeoff", {}, E1, 105.0)) is None
    assert code(OperatorRequest(3, 0.0, "takeoff")) == "other_instance"  # unbound
    assert code(OperatorRequest(4, 0.0, "estop", {}, E1 - 7, 105.0)) == "other_instance"  # old station
    assert code(OperatorRequest(5, 0.0, "estop", {}, E1, 99.9)) == "expired"
    assert code(OperatorRequest(6, 0.0, "land", {}, E1, 100.0 + REQUEST_TTL_MAX + 1)) == "expired"
    assert code(OperatorRequest(7, 0.0, "land", {}, E1, float("nan"))) == "expired"
    msgs = {request_refusal(OperatorRequest(8, 0.0, "land", {}, b, e), E1, 100.0)[1]  # type: ignore[index]
            for b, e in ((0, 105.0), (E1, 1.0))}
    assert all("refused" in m and "E1" not in m for m in msgs)  # fixed texts, nothing echoed


def test_sealed_samples_older_than_the_receivers_start_are_refused():
    from protocol.auth import SEAL_FRESHNESS, SealCodec, seal_counter0, seal_floor

    start = 1_765_770_000.0
    tx = SealCodec(MocapFrame, "1", KEY)
    f = MocapFrame(1, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    recorded = tx.encode(f, floor=seal_counter0(start - 60.0))  # a minute before the restart
    borderline = tx.encode(f, floor=seal_counter0(start - SEAL_FRESHNESS + 0.5))
    live = tx.encode(f, floor=seal_counter0(start + 1.0))
    rx = SealCodec(MocapFrame, "1", KEY)
    rx.min_counter = seal_floor(start)
    with pytest.raises(AuthError, match="stale"):
        rx.decode(recorded)
    assert rx.decode(borderline) == f  # within the clock-sync bound: accepted once
    assert rx.decode(live) == f
    with pytest.raises(AuthError):
        rx.decode(borderline)  # and never again (high-water mark)
    assert (rx.stats.accepted, rx.stats.replayed) == (2, 2)
    # the counter is the send time (µs) but never goes back
    c = SealCodec(MocapFrame, "1", KEY, counter0=seal_counter0(start + 10))
    c.encode(f, floor=seal_counter0(start))
    assert c.counter == seal_counter0(start + 10) + 1
