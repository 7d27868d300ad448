"""The Daemon in process on a memory transport: per-drone isolation of failures, the
wall-clock command seq and the session clock. (The daemon as a real process:
test_daemon.py; in virtual time: test_daemon_virtual_time.py.)"""

from __future__ import annotations

import asyncio
import time

from groundstation.config import StationConfig
from mambo import paper
from protocol.auth import initial_seq

KEY = bytes(range(32))
T = paper.T_s_o


class _FixedClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


def test_daemon_isolates_a_failing_drone(monkeypatch, caplog, frame, fly):
    """The real Daemon on a memory transport: one drone's bad sample is counted, another
    drone whose tick raises lands, is logged once, and the first one keeps flying."""
    from groundstation.daemon import Daemon
    from groundstation.transport import MemoryStationTransport
    from protocol.auth import SealCodec, seal_counter0
    from protocol.messages import MocapFrame

    seals = {did: SealCodec(MocapFrame, did, KEY, counter0=seal_counter0(time.time()))  # fresh (issue 12)
             for did in ("a", "b")}
    cfg = StationConfig.from_dict({"station": {"status_every": 0.0}, "drones": {
        "a": {"key": KEY.hex()}, "b": {"key": KEY.hex()}}})
    tr = MemoryStationTransport()
    d = Daemon(cfg, transport=tr, clock=_FixedClock(100.0), handle_signals=False)
    asyncio.run(d._open())
    t = 100.0
    for node in d.nodes.values():
        fly(node.station, t=t, n=5)
        node.station.take_events()
    t += 1.0 + 5 * T
    a, b = d.nodes["a"], d.nodes["b"]

    # drone a: a frame whose ingest raises (not a ProtocolError) among good ones
    calls = {"n": 0}
    real = a.station.on_mocap

    def flaky(now, f):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OverflowError("x**2")
        return real(now, f)

    monkeypatch.setattr(a.station, "on_mocap", flaky)
    # drone b: its tick raises every time
    # (the node ticks its station through DroneStation.step; tick is step + telemetry)
    for name in ("tick", "step"):
        monkeypatch.setattr(b.station, name, lambda now, late=0.0: (_ for _ in ()).throw(RuntimeError("bug")))
    for i in range(12):  # good frames for both
        for did in ("a", "b"):
            tr.push_mocap(did, t + i * T, seals[did].encode(frame(1000 + i, t + i * T)))
    with caplog.at_level("ERROR", logger="groundstation"):
        for k in range(20):
            d.tick(t + k * T, 0.0)

    def sent(did: str) -> list[bytes]:
        return [p for kind, p in tr.sent[did] if kind == "cmd"]

    # a: one bad sample counted, every tick still sent a command, still flying
    assert a.errors == 1 and a.bad_mocap == 1
    assert len(sent("a")) == 20 and a.station.mode == "flight"
    # b: every tick failed, counted, logged once, its station went to landing
    assert b.errors == 20 and sent("b") == []
    assert b.station.mode == "landing" and "internal error" in b.station.reason
    errs = [r for r in caplog.records if getattr(r, "event", "") == "drone_error"]
    assert [r.fields["drone"] for r in errs] == ["a", "b"]


def test_daemon_uses_wall_clock_seq_and_session_clock():
    import time

    from groundstation.daemon import Daemon

    cfg = StationConfig.from_dict({"drones": {"1": {"key": KEY.hex()}}})
    w = time.time()
    d = Daemon(cfg)
    st = d.nodes["1"].station
    assert initial_seq(w) <= st.seq <= initial_seq(time.time())
    assert st.t0 == d.started


def test_daemon_applies_the_separation_settings():
    """station.min_separation and station.plan_margin reach the fleet's guard: its plans are
    checked for 0.3 + 0.25 = 0.55 m, and its refusals name both settings."""
    from groundstation.daemon import Daemon

    cfg = StationConfig.from_dict({"station": {"min_separation": 0.3, "plan_margin": 0.25},
                                   "drones": {"a": {"key": KEY.hex()}, "b": {"key": KEY.hex()}}})
    d = Daemon(cfg)
    assert (d.core.min_separation, d.core.plan_margin) == (0.3, 0.25)
    assert abs(d.core.plan_separation - 0.55) < 1e-12
    assert "station.plan_margin 0.25 m" in d.core.separation_why()
