"""Shared fixtures of the ground-station tests: the outer-loop design, a mocap frame factory
and a helper that takes a DroneStation off the ground (factories as fixtures, so that a test
file with its own module-level helpers of the same name keeps them)."""

from __future__ import annotations

import math

import pytest

from groundstation.station import DroneStation
from mambo import paper
from mambo.design.outer_lqr import design_outer
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame

T = paper.T_s_o


@pytest.fixture(scope="module")
def design():
    return design_outer()


def _frame(seq: int, t: float, x=0.0, y=0.0, z=1.0, qx=0.0) -> MocapFrame:
    return MocapFrame(seq, t, x, y, z, 1.0, qx, 0.0, 0.0)


def _hear(st: DroneStation, t: float, boot: int = 0) -> None:
    """One telemetry sample of a drone that follows the station (flying while it flies): a
    station takes off only a drone it has heard (boot id, mode)."""
    mode = {"takeoff": "flight", "flight": "flight", "landing": "landing"}.get(str(st.mode), "idle")
    n = math.nan
    st.on_drone_telemetry(t, DroneTelemetry(t, mode, n, n, n, n, n, n, n, n, n, n, n, n, n, {}, {},
                                            boot=boot))


@pytest.fixture
def hear():
    """``hear(station, t, boot=0)``: one telemetry sample of a drone that follows it."""
    return _hear


def _fly(st: DroneStation, rx: CommandCodec | None = None, t: float = 0.0, n: int = 40):
    """Fresh mocap at (0, 0, 1), take off, n ticks; returns (t, seq of mocap, commands)."""
    seq = 0
    for i in range(120):
        st.on_mocap(t + i / 120, _frame(seq, t + i / 120))
        seq += 1
    t += 1.0
    boot = rx.boot if rx is not None else 0
    _hear(st, t, boot)
    st.operator(t, "takeoff")
    cmds = []
    for _ in range(n):
        for j in range(4):
            st.on_mocap(t + j * T / 4, _frame(seq, t + j * T / 4))
            seq += 1
        t += T
        _hear(st, t, boot)
        data, _tel = st.tick(t)
        assert data is not None
        if rx is not None:
            cmds.append(rx.decode(data))
    return t, seq, cmds


@pytest.fixture
def frame():
    """``frame(seq, t, x=0, y=0, z=1, qx=0)``: a MocapFrame at 1 m, level unless qx."""
    return _frame


@pytest.fixture
def fly():
    """``fly(station, rx=None, t=0, n=40)``: 1 s of fresh mocap at (0, 0, 1), take-off, n
    ticks with 4 frames each; returns (t, next mocap seq, commands decoded by rx)."""
    return _fly
