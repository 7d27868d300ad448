"""The lone drone's fast per-tick path (readings left in the sensors' array, made into a
Readings only when read; telemetry's mappings made directly) against its general path (a
drone whose sensors' ``sample`` is wrapped, so Drone.tick takes the Readings route):
the same readings, telemetry, estimate and truth, bit for bit, through take-off, commanded
flight with a lossy link stage, a command cut (watchdog) and landing."""

from __future__ import annotations

import math

import numpy as np
from emulator_sim import make_sim

from drone_emulator.config import EmulatorConfig
from drone_emulator.mocap import MocapEmulator


def _general(sim):
    sens = sim.drone.sensors
    orig = sens.sample

    def sample(now, plant, motors_on):  # an instance attribute: Drone.tick's general path
        return orig(now, plant, motors_on)

    sens.sample = sample
    return sim


def _same(a, b):
    """Equal, NaN equal to NaN (telemetry carries NaN for unknown values)."""
    if isinstance(a, float) and isinstance(b, float):
        return a == b or (math.isnan(a) and math.isnan(b))
    return a == b


def test_fast_path_equals_the_general_path_bit_for_bit():
    cfg = EmulatorConfig.from_dict({"link": {"profile": "wifi"}})  # the drone's own lossy stage
    fast = make_sim(cfg, seed=7, cut_commands_at=6.0)
    slow = _general(make_sim(cfg, seed=7, cut_commands_at=6.0))
    for s in (fast, slow):
        s.run_for(0.5)
        s.drone.operator(s.t, "arm")
        s.drone.operator(s.t, "takeoff")
    mf, ms = (MocapEmulator(s.drone.config, np.random.default_rng(5)) for s in (fast, slow))
    n_tel = 0
    for k in range(2400):  # 12 s: climb, hold, the cut at 6 s, the watchdog's landing
        fast.step()
        slow.step()
        a, b = fast.drone, slow.drone
        assert a.true_state == b.true_state and a.estimate == b.estimate
        assert a.thrust_cmd == b.thrust_cmd and a.mode == b.mode
        if k % 3 == 0:  # read only some ticks: the lazy readings must not depend on it
            assert a.readings == b.readings
        if k % 4 == 0:
            ta, tb = a.telemetry(fast.t), b.telemetry(slow.t)
            assert list(ta.link) == list(tb.link) and list(ta.extra) == list(tb.extra)
            assert all(_same(ta.link[x], tb.link[x]) for x in ta.link)
            assert all(_same(ta.extra[x], tb.extra[x]) for x in ta.extra)
            assert type(ta.link).__name__ == "FrozenDict" == type(ta.extra).__name__
            n_tel += 1
        state = a.true_state if k % 2 else list(a.true_state)  # a tuple or any sequence
        assert mf.sample(fast.t, state) == ms.sample(slow.t, b.true_state)
    assert n_tel == 600
    assert fast.drone.failsafe == slow.drone.failsafe
    assert mf.stats == ms.stats and mf.stats["delivered"] > 1000
