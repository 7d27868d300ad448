"""The station tells the truth about the drone: take-off confirmed by the drone and by mocap,
a take-off that the drone refuses fails with the reason, a crashed drone needs a reset, a
silent drone is landed, the drone's own landing is followed. Unit level (DroneStation with a
scripted drone) and through the real daemon in virtual time (key mismatch)."""

from __future__ import annotations

import math

import pytest

from experiments.vdaemon import Step, fly_daemon
from groundstation.config import DroneConfig, HealthConfig
from groundstation.node import StationNode
from groundstation.station import DroneStation
from mambo import paper
from mambo.errors import SafetyError
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame

KEY = bytes(range(32))
T = paper.T_s_o
N = math.nan


def tel(mode: str, *, accepted: int = 0, bad_mac: int = 0, extra: dict | None = None) -> DroneTelemetry:
    link = {"codec_accepted": accepted, "codec_bad_mac": bad_mac, "codec_malformed": 0, "codec_replayed": 0,
            "jb_lost": 0}
    return DroneTelemetry(0.0, mode, 0.0, 0.0, 0.0, 0, 0, 0, N, N, N, N, 0, 0, 1.0, link, extra or {})


class Rig:
    """A DroneStation with scripted mocap (altitude z) and drone telemetry."""

    def __init__(self, design) -> None:
        self.s = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
        self.t = 0.0
        self.seq = 0
        self.z = 0.0

    def run(self, seconds: float, drone=None) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            for j in range(4):
                tj = self.t + j * T / 4
                self.s.on_mocap(tj, MocapFrame(self.seq, tj, 0.0, 0.0, self.z, 1.0, 0.0, 0.0, 0.0))
                self.seq += 1
            if drone is not None:
                d = drone(self.t)
                if d is not None:
                    self.s.on_drone_telemetry(self.t, d)
            self.t += T
            self.s.tick(self.t)


@pytest.fixture
def rig(design):
    r = Rig(design)
    r.run(1.0, lambda t: tel("idle"))
    return r


def test_takeoff_confirmed_by_the_drone_and_by_mocap(rig):
    rig.s.operator(rig.t, "takeoff")
    rig.run(1.0, lambda t: tel("flight", accepted=int(t * 33)))  # the drone says flight, mocap: ground
    assert rig.s.mode == "takeoff"
    rig.z = 1.0  # mocap says up (the gate re-locks on it), the drone says takeoff
    rig.run(1.0, lambda t: tel("takeoff", accepted=int(t * 33)))
    assert rig.s.mode == "takeoff"
    rig.run(0.2, lambda t: tel("flight", accepted=int(t * 33)))  # both agree
    assert rig.s.mode == "flight" and rig.s.reason == "airborne"


def test_a_refused_takeoff_fails_fast_with_the_key_hint(rig):
    rig.s.operator(rig.t, "takeoff")
    t0 = rig.t
    rig.run(rig.s.reject_window + 0.1, lambda t: tel("idle", bad_mac=int((t - t0) * 33)))
    assert rig.s.mode == "landing"  # not the 15 s take-off timeout
    assert "the drone rejects our commands" in rig.s.reason and "key mismatch?" in rig.s.reason
    rig.run(1.0, lambda t: tel("idle", bad_mac=int((t - t0) * 33)))
    assert rig.s.mode == "idle"  # the drone is on the ground: nothing to land
    assert "key mismatch?" in rig.s.status(rig.t)["failure"]
    assert rig.s.status(rig.t)["drone_bad_mac"] > 40


def test_a_takeoff_that_never_leaves_the_ground_is_an_error(rig):
    rig.s.operator(rig.t, "takeoff")
    rig.run(rig.s.takeoff_timeout + 0.5, lambda t: tel("idle", accepted=int(t * 33)))
    assert rig.s.mode == "landing"
    assert rig.s.reason.startswith("take-off failed: not airborne after 15 s: drone reports idle")


def test_a_crashed_drone_refuses_takeoff_until_reset(rig):
    rig.run(0.1, lambda t: tel("crashed", extra={"crash_reason": "hit the ground at 4.3 m/s"}))
    with pytest.raises(SafetyError, match=r"crashed \(hit the ground at 4.3 m/s\).*groundstation reset"):
        rig.s.operator(rig.t, "takeoff")
    with pytest.raises(SafetyError, match="still reports crashed"):
        rig.s.operator(rig.t, "reset")
    rig.run(0.1, lambda t: tel("idle"))  # restarted / picked up: idle again, still latched
    with pytest.raises(SafetyError, match="crashed"):
        rig.s.operator(rig.t, "takeoff")
    assert rig.s.operator(rig.t, "reset")[0] == "crash acknowledged: take-off allowed again"
    assert rig.s.operator(rig.t, "takeoff")[0].startswith("taking off")


def _airborne(rig):
    rig.s.operator(rig.t, "takeoff")
    rig.z = 1.0
    rig.run(1.0, lambda t: tel("flight", accepted=int(t * 33)))
    assert rig.s.mode == "flight"


def test_a_silent_drone_is_landed_and_said_so(rig):
    _airborne(rig)
    t_last = rig.t
    rig.run(3.0, lambda t: None)  # telemetry stops; mocap still fine
    assert rig.s.mode == "landing"
    assert rig.s.reason.startswith("no drone telemetry for 2.0") and "landing it" in rig.s.reason
    assert rig.s.mode_since - t_last < rig.s.silent_timeout + 0.1
    rig.run(1.0, lambda t: tel("landed"))  # it answers again: the landing ends on its word
    assert rig.s.mode == "idle" and rig.s.reason == "drone landed"


def test_the_station_follows_the_drones_own_landing(rig):
    _airborne(rig)
    rig.run(0.3, lambda t: tel("landing", extra={"failsafe": "land"}))
    assert rig.s.mode == "landing" and rig.s.reason == "the drone is landing on its own (failsafe land)"
    rig.run(1.0, lambda t: tel("landed"))
    assert rig.s.mode == "idle"


def test_the_station_follows_a_landing_it_missed(rig):
    _airborne(rig)
    rig.run(0.1, lambda t: tel("landed"))  # battery landing seen only at its end
    assert rig.s.mode == "idle" and "landed on its own" in rig.s.reason


def test_node_warns_when_the_drone_refuses_commands(design):
    node = StationNode(DroneConfig(), KEY, design, HealthConfig(), period=T)
    warnings = []
    for k in range(40):
        t = k * T
        node.on_telemetry(t, tel("idle", bad_mac=3 * k))
        warnings += [e for e in node.tick(t).events if type(e).__name__ == "HealthWarning"]
    msgs = [w.detail for w in warnings if w.warning == "rejected"]
    assert msgs and "bad MAC: key mismatch?" in msgs[0]


def test_key_mismatch_through_the_real_daemon():
    """The emulator holds another key: its sealed mocap and telemetry are refused (bad MAC),
    so the take-off is refused at once, with the reason."""
    res = fly_daemon([Step(1.0, "takeoff"), Step(4.0, "status")], 6.0, seed=2, station_key=bytes(32))
    rep, st = res.replies[0][2], res.replies[-1][2].data
    assert not rep.ok and "key mismatch?" in rep.message and "bad MAC" in rep.message, rep
    assert st["mode"] == "idle" and "key mismatch?" in st["auth"], st
    assert st["bad_mocap"] > 100 and st["bad_telemetry"] > 40
    assert all(m in ("idle",) for _t, m in res.drone_modes)  # never left the ground


def test_takeoff_is_refused_while_the_drone_lands_on_its_own(rig):
    """One truth: the drone's watchdog landing runs to touchdown; a take-off meanwhile is
    refused with the reason (never an unplanned touch-and-go), and allowed once landed."""
    rig.s.operator(rig.t, "takeoff")
    rig.z = 1.0
    rig.run(0.5, lambda t: tel("flight", accepted=10))
    assert rig.s.mode == "flight"
    rig.run(0.3, lambda t: tel("landing", extra={"failsafe": "land"}))
    assert rig.s.mode == "landing"
    with pytest.raises(SafetyError, match=r"reports its own failsafe landing \(land\); wait until it reports landed"):
        rig.s.operator(rig.t, "takeoff")
    assert rig.s.mode == "landing"
    rig.z = 0.0
    rig.run(1.0, lambda t: tel("landed"))
    assert rig.s.mode == "idle"
    rig.s.operator(rig.t, "takeoff")  # landed: a take-off is fine again
    assert rig.s.mode == "takeoff"
