"""Telemetry and mocap frames always encode on the wire, in every mode (incl. crashed)."""

from __future__ import annotations

import numpy as np
from emulator_sim import make_sim

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import Drone
from drone_emulator.mocap import MocapEmulator
from protocol.messages import DroneTelemetry, MocapFrame
from protocol.wire import decode_message, encode_message


def _roundtrip(d, t):
    tel = d.telemetry(t)
    back = decode_message(DroneTelemetry, encode_message(tel))
    assert back.mode == d.mode
    return back


def test_telemetry_encodes_in_every_mode():
    d = Drone(EmulatorConfig(), np.random.default_rng(0))
    _roundtrip(d, 0.0)  # before the first tick
    sim = make_sim(seed=3)
    d = sim.drone
    seen = set()
    m = MocapEmulator(d.config, np.random.default_rng(1))
    sim.run_for(1.0)
    seen.add(_roundtrip(d, sim.t).mode)
    d.operator(sim.t, "arm")
    d.operator(sim.t, "takeoff")
    for _ in range(3000):
        sim.step()
        if sim.k % 10 == 0:
            seen.add(_roundtrip(d, sim.t).mode)
        f = m.sample(sim.t, d.true_state)
        if f is not None:
            assert decode_message(MocapFrame, encode_message(f)) == f
    d.operator(sim.t, "estop")
    sim.run_until(lambda: d.crashed, 3.0)
    tel = _roundtrip(d, sim.t)
    seen.add(tel.mode)
    assert {"idle", "takeoff", "flight", "crashed"} <= seen
    assert tel.extra["crashed"] is True and "impact" in tel.extra["crash_reason"]
