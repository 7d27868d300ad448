"""One fleet state sample per tick for the standby mirror (groundstation.standby): the
packed state form, the fleet sample's layout and limits, and two Mirrors on real zenoh
sessions (every drone's state in one sample, each sealed with its own key; a forged or
malformed sample refused and counted, never a crash)."""

from __future__ import annotations

import asyncio
import json
import time

import pytest

from groundstation.config import DroneConfig
from groundstation.standby import (
    FLEET_STATE_MAX_BYTES,
    StateCodec,
    fleet_state_key,
    open_states,
    pack_states,
    state_from_wire,
    state_to_dict,
    state_to_wire,
)
from groundstation.station import DroneStation
from mambo.errors import ProtocolError
from protocol.auth import CommandCodec, mac

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))


def _state(design, drone: str = "1"):  # type: ignore[no-untyped-def]
    s = DroneStation(DroneConfig(id=drone), CommandCodec(drone, KEY, 2), design, epoch=7)
    return s.snapshot(10.0, "aaaa", 7)


def test_packed_state_round_trips_and_the_json_body_is_still_read(design) -> None:  # type: ignore[no-untyped-def]
    st = _state(design)
    assert state_from_wire(state_to_wire(st)) == st
    enc, dec = StateCodec("1", KEY, counter0=5), StateCodec("1", KEY)
    packed = enc.encode(st)
    body = json.dumps(state_to_dict(st), separators=(",", ":")).encode() + (9).to_bytes(8, "big")
    old = body + mac(KEY, b"mambo-gsst-v1", b"1", body)  # what a former station sent
    assert len(packed) < len(old)
    assert dec.decode(packed) == st and dec.decode(old) == st
    for bad in ([2] * 17, [3, *state_to_wire(st)[1:]], "x", state_to_wire(st)[:-1]):
        with pytest.raises(ProtocolError):
            state_from_wire(bad)


def test_fleet_state_samples_split_below_the_limit_and_refuse_garbage() -> None:
    entries = [(f"f-{i:03d}", bytes([i % 256]) * 400) for i in range(200)]
    samples = pack_states(entries)
    assert len(samples) > 1 and all(len(s) <= FLEET_STATE_MAX_BYTES for s in samples)
    assert [e for s in samples for e in open_states(s)] == entries
    assert open_states(pack_states(entries[:3])[0]) == entries[:3]
    import msgpack

    for junk in (b"", b"\x93\x01", msgpack.packb([1, ["a"], [b"x", b"y"]]), msgpack.packb([2, [], []]),
                 msgpack.packb([1, [1], [b"x"]]), msgpack.packb([1, ["a" * 40], [b"x"]]), b"\xc1" * 50):
        with pytest.raises(ProtocolError):
            open_states(junk)


def test_two_mirrors_one_fleet_sample_per_tick(design) -> None:  # type: ignore[no-untyped-def]
    asyncio.run(_two_mirrors(design))


async def _two_mirrors(design) -> None:  # type: ignore[no-untyped-def]
    from groundstation.standby import Mirror
    from protocol.zenoh_transport import free_tcp_port, open_session

    ids = [f"f-{i:03d}" for i in range(60)]
    keys = {d: KEY for d in ids}
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    b = open_session(listen=[ep])  # the standby: peers do not route between other peers
    a, c = open_session(connect=[ep]), open_session(connect=[ep])
    loop = asyncio.get_running_loop()
    try:
        active = Mirror(a, "mambo", keys, loop)
        standby = Mirror(b, "mambo", keys, loop)
        states = [_state(design, d) for d in ids]
        mallory = c.declare_publisher(fleet_state_key("mambo"))
        await asyncio.sleep(0.5)
        forged = StateCodec(ids[0], OTHER, counter0=2**40)
        mallory.put(pack_states([(ids[0], forged.encode(states[0]))])[0])  # another key: refused
        mallory.put(b"\x93\x01\x02")  # not a fleet sample
        active.publish_all(states)
        got: list = []
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and (len(got) < len(ids) or standby.refused()["state_forged"] < 2):
            await asyncio.sleep(0.05)
            got += standby.drain()
        assert active.samples == 1 and active.published == len(ids)
        assert sorted(st.drone for _t, st in got) == ids
        assert [st for _t, st in got] == sorted(states, key=lambda s: ids.index(s.drone))
        assert active.drain() == []  # its own samples never come back
        r = standby.refused()
        assert r["state_forged"] == 2, r
        active.close()
        standby.close()
    finally:
        for s in (c, b, a):
            s.close()


def test_the_packed_body_is_msgpack_of_the_wire_form(design, fly, hear) -> None:  # type: ignore[no-untyped-def]
    """StateCodec packs the state's tuples as they are (groundstation.standby._packed_state):
    the same bytes as msgpack of state_to_wire, for a station on the ground and a flying one
    with the predictor, the observer, a playing scenario and the take-off's link counters."""
    import msgpack

    from groundstation.references import Scenario
    from groundstation.standby import _packed_state

    idle = _state(design)
    s = DroneStation(DroneConfig(id="2", n_tau=4, fsp=True, uio=True), CommandCodec("2", KEY, 2), design)
    t, _seq, _ = fly(s, n=10)
    s.operator(t, "scenario", scenario=Scenario(((0.0, 0.0, 0.0, 1.0), (5.0, 0.5, 0.0, 1.0),
                                                 (9.0, 0.5, 0.5, 1.0)), kind="minjerk", name="m"))
    s._link0 = {"jb_lost": 1.0, "codec_accepted": 3.0}  # what a take-off after link reports keeps
    flying = s.snapshot(t + 1.0, "aaaa", 7)
    assert flying.loop.ox is not None and flying.loop.fx is not None and flying.link0
    for st in (idle, flying):
        assert _packed_state(st) == msgpack.packb(state_to_wire(st), use_bin_type=True)
