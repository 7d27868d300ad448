"""Bad bytes into the core: Drone.receive_command never raises, counts every reject."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from protocol.auth import CommandCodec
from protocol.messages import Command

_DRONE = Drone(EmulatorConfig(), np.random.default_rng(0))


@settings(max_examples=400, deadline=None)
@given(st.binary(max_size=300))
def test_receive_random_bytes(data):
    before = _DRONE.rejected
    assert _DRONE.receive_command(1.0, data) is False
    assert _DRONE.rejected == before + 1


def test_receive_odd_objects_and_valid_command():
    d = Drone(EmulatorConfig(), np.random.default_rng(0))
    for junk in (None, 42, "text", bytearray(b"\x01" * 20), memoryview(b"abc"), [1, 2]):
        assert d.receive_command(0.5, junk) is False  # type: ignore[arg-type]
    c = CommandCodec(d.id, d.key)
    assert d.receive_command(0.5, c.encode(Command(1, 0.5, 0.1, 0.0)))
    assert not d.receive_command(0.51, c.encode(Command(1, 0.5, 0.1, 0.0)))  # replay
    assert d.codec.stats.replayed == 1
    for k in range(40):
        d.tick(0.5 + 0.005 * (k + 1))
    assert d.setpoint.status in ("fresh", "held")


def test_link_stage_in_front_of_the_jitter_buffer():
    cfg = EmulatorConfig()
    cfg = cfg.replace(link=cfg.link.replace(profile="bluetooth"))
    d = Drone(cfg, np.random.default_rng(0))
    c = CommandCodec(d.id, d.key)
    for k in range(1, 201):
        t = 0.03 * k
        d.receive_command(t, c.encode(Command(k, t, 0.0, 0.0)))
        for j in range(6):
            d.tick(t + 0.005 * (j + 1) - 0.03 + 0.03)
    assert d.link.stats.sent == 200
    assert 150 <= d.codec.stats.accepted <= 200
    tel = d.telemetry(d.t)
    assert tel.link["link_sent"] == 200
