"""The station's own formation (tracking) error in ``status``: the worst and RMS 3-D distance
between the measured position and the playing scenario's reference at the same instant
(issue 14's "per-drone worst formation error" from ``groundstation status --json``)."""

from __future__ import annotations

import math

from groundstation.config import DroneConfig
from groundstation.station import DroneStation
from mambo import paper
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame

KEY = bytes(range(32))
T = paper.T_s_o


def _tel(mode: str) -> DroneTelemetry:
    n = math.nan
    return DroneTelemetry(0.0, mode, 0.0, 0.0, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0, {"codec_accepted": 100}, {})


def test_status_reports_the_formation_error_of_the_playing_scenario(design):
    s = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
    t, seq = 0.0, 0

    def fly(seconds: float, offset: tuple[float, float, float], mode: str = "flight") -> None:
        nonlocal t, seq
        end = t + seconds
        while t < end - 1e-9:
            t += T
            seq += 1
            xr, yr, zr = s.refs.at(t)
            s.on_mocap(t, MocapFrame(seq, t, xr + offset[0], yr + offset[1], zr + offset[2], 1.0, 0.0, 0.0, 0.0))
            s.on_drone_telemetry(t, _tel(mode))
            s.tick(t)

    fly(1.0, (0.0, 0.0, 0.0), "idle")
    s.operator(t, "takeoff")
    fly(2.0, (0.0, 0.0, 0.0))
    assert s.mode == "flight"
    st = s.status(t)
    assert st["track_scenario"] is None and st["track_ticks"] == 0  # a go-to / hold is no scenario
    s.operator(t, "scenario")  # the paper's steps
    fly(2.0, (0.03, -0.04, 0.0))  # 5 cm off the reference throughout
    st = s.status(t)
    assert st["track_scenario"] == "paper" and st["track_ticks"] >= 60, st
    assert abs(st["track_err_max_m"] - 0.05) < 1e-3 and abs(st["track_err_rms_m"] - 0.05) < 1e-3, st
    fly(1.0, (0.0, 0.0, 0.12))  # one 12 cm excursion raises the worst, not the whole RMS
    st = s.status(t)
    assert abs(st["track_err_max_m"] - 0.12) < 1e-3 and 0.05 < st["track_err_rms_m"] < 0.12, st
    s.operator(t, "scenario")  # a new scenario: the figures start again
    fly(0.5, (0.01, 0.0, 0.0))
    st = s.status(t)
    assert abs(st["track_err_max_m"] - 0.01) < 1e-3 and st["track_ticks"] <= 17, st
