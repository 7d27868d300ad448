"""Faults as designed cases (docs/faults.md): stalls of the station (virtual time and real
processes), stalls of the emulator, mocap blackouts, kill -9 and restarts of either side, a
full disk for the recorder. Each test fails if the behaviour regresses; the real-process ones
have bounded time and generous bounds (a loaded machine runs them late, never wrong)."""

from __future__ import annotations

import math

import pytest

from experiments.vdaemon import Step, fly_daemon
from groundstation.config import DroneConfig
from groundstation.station import DroneStation
from mambo import paper
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame
from protocol.vocab import CommandFlags

KEY = bytes(range(32))
T = paper.T_s_o


# -- the station core after a gap in its ticks (virtual time) --------------------------------


def _after(res, t_from: float, t_to: float) -> list[int]:
    return [i for i, t in enumerate(res.trace["t"]) if t_from <= t <= t_to]


@pytest.mark.parametrize(("at", "gap", "scenario"), [(10.0, 2.0, False), (30.0, 2.0, True), (20.0, 1.2, True)])
def test_a_stalled_daemon_resumes_without_a_jump_and_without_landing(at, gap, scenario):
    """The real daemon in virtual time oversleeps ``gap`` s (SIGSTOP, a loaded host): it
    drains what queued, the predictor restarts from fresh mocap (no jump of the predicted
    position, no saturated command of the wrong sign) and the drone flies on."""
    steps = [Step(1.0, "takeoff"), Step(45.0, "land")]
    if scenario:
        steps.insert(1, Step(4.0, "scenario", {"name": "paper"}))
    res = fly_daemon(steps, 48.0, seed=2, gaps=[(at, gap)])
    tr = res.trace
    t_back = at + gap
    idx = _after(res, t_back, t_back + 0.5)
    assert idx, "no tick after the gap"
    for i in idx:  # the prediction starts at the measurement (the jump was ~1.4 m at t=32 s)
        assert abs(tr["x_pred"][i] - tr["x"][i]) < 0.05 and abs(tr["y_pred"][i] - tr["y"][i]) < 0.05, i
    tm = DroneConfig().tilt_max
    for i in idx:  # a saturated command pushes toward the reference (x'' = g theta, y'' = -g phi)
        ex, ey = tr["x_ref"][i] - tr["x"][i], tr["y_ref"][i] - tr["y"][i]
        if abs(tr["theta_r"][i]) >= tm - 1e-9 and abs(ex) > 0.02:
            assert math.copysign(1, tr["theta_r"][i]) == math.copysign(1, ex), (tr["t"][i], ex)
        if abs(tr["phi_r"][i]) >= tm - 1e-9 and abs(ey) > 0.02:
            assert math.copysign(1, tr["phi_r"][i]) == -math.copysign(1, ey), (tr["t"][i], ey)
    # the station kept flying (mode code 2 = flight) through the gap and after it
    assert all(tr["mode"][i] == 2.0 for i in _after(res, at - 1.0, t_back + 3.0))
    assert [m for _t, m in res.drone_modes][:3] == ["idle", "takeoff", "flight"]
    assert not any(m == "landing" and t < 45.0 for t, m in res.drone_modes)
    assert not res.crashed and res.stats["pacer"]["gaps"] == 1


def _tel(mode: str) -> DroneTelemetry:
    n = math.nan
    return DroneTelemetry(0.0, mode, 0.0, 0.0, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0,
                          {"codec_accepted": 100}, {})


class _Core:
    """A DroneStation in flight at 1 m with scripted mocap and drone telemetry."""

    def __init__(self, design) -> None:
        self.s = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
        self.t, self.seq = 0.0, 0
        self.tick(1.0)
        self.s.operator(self.t, "takeoff")
        self.tick(2.0, "flight")
        assert self.s.mode == "flight"

    def frame(self) -> None:
        self.seq += 1
        self.s.on_mocap(self.t, MocapFrame(self.seq, self.t, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0))

    def tick(self, seconds: float, mode: str = "idle", mocap: bool = True) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t += T
            if mocap:
                self.frame()
            self.s.on_drone_telemetry(self.t, _tel(mode))
            self.s.tick(self.t)


def test_the_core_holds_when_mocap_is_back_within_the_hold_tier(design):
    """The first tick after a 2 s gap may come before any fresh input (receive threads not
    yet through their backlog): the core levels the drone rather than landing it, and flies
    on once fresh mocap is back within ``stale_hold``."""
    c = _Core(design)
    c.t += 2.0  # no tick, no input for 2 s
    c.s.tick(c.t)  # mocap 2 s old (tier land), drone telemetry 2 s old: not our drone's fault
    assert c.s.mode == "flight" and c.s.gaps == 1
    assert c.s.flags & CommandFlags.HOLD  # level hover until fresh mocap
    c.t += 0.1
    c.tick(1.0, "flight")
    assert c.s.mode == "flight"
    assert abs(c.s.out.phi_r) < 0.05 and abs(c.s.out.theta_r) < 0.05


def test_the_core_lands_when_mocap_stays_stale_after_the_grace(design):
    c = _Core(design)
    c.t += 2.0
    c.s.tick(c.t)
    assert c.s.mode == "flight"
    c.tick(0.4, "flight", mocap=False)  # mocap does not come back: a real loss, landing
    assert c.s.mode == "landing" and c.s.reason == "mocap lost"
