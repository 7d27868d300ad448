"""The attack detector's command-age check on a live daemon's clocks: commands carry
``t_send`` on the station's session clock (``now - t0``), the drone echoes it in its
telemetry (``cmd_t_send``) and the station compares it with its own clock. A station whose
session did not start at 0 (every live daemon: ``t0`` = its start on the monotonic clock)
must not see a huge command age (found by tests/natnet/test_natnet_attacks.py: a ``delay``
alarm ~2 s into every flight with the detector on, landing the drone)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.config import DroneConfig
from groundstation.events import AttackDetected
from groundstation.station import DroneStation
from mambo import paper
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame

KEY = bytes(range(32))
T = paper.T_s_o


def _frame(seq: int, t: float, rng: np.random.Generator) -> MocapFrame:
    """A hovering drone's frame with 0.3 mm of measurement noise (a real stream is never
    bit-identical: the freeze test would fire)."""
    x, y, z = rng.normal(0.0, 3e-4, 3)
    return MocapFrame(seq, t, float(x), float(y), 1.0 + float(z), 1.0, 0.0, 0.0, 0.0)


def _fly(t0: float, delay_ticks: int) -> list[AttackDetected]:
    """Hover 6 s; the drone applies each command ``delay_ticks`` after it was sent and
    reports it (seq, t_send) as the emulator does. Returns the attack events."""
    st = DroneStation(DroneConfig(detector=True, n_tau=4), CommandCodec("1", KEY), t0=t0)
    rx = CommandCodec("1", KEY)
    n = math.nan
    rng = np.random.default_rng(1)
    now, seq = t0 + 100.0, 0
    sent: list[tuple[int, float]] = []

    def tel(mode: str) -> DroneTelemetry:
        extra = {}
        if len(sent) > delay_ticks:
            s, ts = sent[-1 - delay_ticks]
            extra = {"cmd_seq": s, "cmd_t_send": ts}
        return DroneTelemetry(now, mode, 0.0, 0.0, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0,
                              {"codec_accepted": len(sent)}, extra)

    for _ in range(120):
        seq += 1
        st.on_mocap(now, _frame(seq, now, rng))
        now += 1 / 120
    st.on_drone_telemetry(now, tel("idle"))
    st.operator(now, "takeoff")
    events: list[AttackDetected] = []
    for _ in range(200):
        for j in range(4):
            seq += 1
            st.on_mocap(now + j * T / 4, _frame(seq, now + j * T / 4, rng))
        now += T
        data, _ = st.tick(now)
        if data is not None:
            c = rx.decode(data, check_replay=False)
            sent.append((c.seq, c.t_send))
        st.on_drone_telemetry(now, tel("flight"))
        events += [e for e in st.take_events() if isinstance(e, AttackDetected)]
    return events


@pytest.mark.parametrize("t0", [0.0, 6 * 86400.0])
def test_no_delay_alarm_at_the_designed_delay_whatever_the_session_start(t0: float) -> None:
    assert [e.kind for e in _fly(t0, delay_ticks=4)] == []


@pytest.mark.parametrize("t0", [0.0, 6 * 86400.0])
def test_a_delay_beyond_tau_is_still_flagged(t0: float) -> None:
    kinds = {e.kind for e in _fly(t0, delay_ticks=12)}  # +240 ms past tau
    assert "delay" in kinds, kinds
