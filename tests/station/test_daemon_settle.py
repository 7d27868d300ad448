"""The daemon's settle after a gap in ticks (:meth:`groundstation.daemon.Daemon._settle`):
bounded in wall time, newest inputs only once its budget is spent, a lone drone's settle as
before (two rounds, every input)."""

from __future__ import annotations

import asyncio
import time

import pytest

from groundstation.config import StationConfig
from mambo import paper

KEY = bytes(range(32))
T = paper.T_s_o


class _Clock:
    """The daemon's clock: ``step`` s pass at every look (an ingest that costs time)."""

    def __init__(self, t: float, step: float = 0.0) -> None:
        self.t = t
        self.step = step

    def now(self) -> float:
        self.t += self.step
        return self.t

    async def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


def _daemon(ids: list[str], clock: _Clock):  # type: ignore[no-untyped-def]
    from groundstation.daemon import Daemon
    from groundstation.transport import MemoryStationTransport

    cfg = StationConfig.from_dict({"station": {"status_every": 0.0},
                                   "drones": {d: {"key": KEY.hex()} for d in ids}})
    tr = MemoryStationTransport()
    d = Daemon(cfg, transport=tr, clock=clock, handle_signals=False)
    asyncio.run(d._open())
    return d, tr


def test_settle_budget_leaves_the_tick_its_time() -> None:
    d, _ = _daemon(["a"], _Clock(100.0))
    top = d.SETTLE_ROUNDS * d.SETTLE_STEP
    assert d.settle_budget(0.0) == pytest.approx(top)  # a whole period left: the old bound
    assert d.settle_budget(0.9 * T) == pytest.approx(d.SETTLE_MIN)  # little left: two rounds
    d._tick_cost = 0.02  # a 20 ms tick (N = 100 on a loaded host)
    assert d.settle_budget(0.0) == pytest.approx(max(d.SETTLE_MIN, T - 0.02 - d.SETTLE_MARGIN * T))
    assert d.SETTLE_MIN <= d.settle_budget(2.0) <= top


def _seals(ids: list[str]):  # type: ignore[no-untyped-def]
    from protocol.auth import SealCodec, seal_counter0
    from protocol.messages import MocapFrame

    return {did: SealCodec(MocapFrame, did, KEY, counter0=seal_counter0(time.time())) for did in ids}


def test_lone_drone_settle_ingests_everything(frame, caplog) -> None:  # type: ignore[no-untyped-def]
    """Within the budget nothing is left out: every queued frame reaches the node."""
    clock = _Clock(100.0)
    d, tr = _daemon(["a"], clock)
    seal = _seals(["a"])["a"]
    for i in range(12):
        tr.push_mocap("a", 100.0 + i * 0.008, seal.encode(frame(100 + i, 100.0 + i * 0.008)))
    node = d.nodes["a"]
    with caplog.at_level("WARNING", logger="groundstation"):
        t, _late = asyncio.run(d._settle(100.1, 0.0))
    assert d.settles == {"settles": 1, "superseded": 0, "over_budget": 0}
    (gap,) = [r for r in caplog.records if getattr(r, "event", "") == "tick_gap"]
    assert gap.fields["rounds"] >= 2  # type: ignore[attr-defined]  # a lone drone: two rounds at least
    assert node.mocap_codec.stats.accepted == 12
    assert node.station._last_frame.seq == 111


def test_settle_over_budget_takes_the_newest_only(frame, caplog) -> None:  # type: ignore[no-untyped-def]
    """An ingest that costs 1 ms a drone (a large fleet): past the budget, each remaining
    drone gets only its newest frame (the older ones counted as superseded), and the settle
    ends within about its budget instead of draining everything."""
    ids = [f"f-{i:03d}" for i in range(30)]
    clock = _Clock(100.0, step=0.0)
    d, tr = _daemon(ids, clock)
    seals = _seals(ids)
    for did in ids:
        for i in range(8):
            tr.push_mocap(did, 100.0 + i * 0.008, seals[did].encode(frame(100 + i, 100.0 + i * 0.008)))
    clock.step = 0.001
    now = clock.now()
    with caplog.at_level("WARNING", logger="groundstation"):
        t, _late = asyncio.run(d._settle(now, 0.0))
    budget = d.settle_budget(0.0)
    (gap,) = [r for r in caplog.records if getattr(r, "event", "") == "tick_gap"]
    assert gap.fields["rounds"] == 0 and gap.fields["superseded"] > 0  # type: ignore[attr-defined]
    assert d.settles["superseded"] > 0
    assert t - now < budget + 0.05  # a look per drone past the end, not 240 frames' worth
    for did in ids:  # every drone decides on its newest frame
        assert d.nodes[did].station._last_frame.seq == 107
    late_ones = [did for did in ids if d.nodes[did].mocap_codec.stats.accepted == 1]
    assert late_ones and d.settles["superseded"] == 7 * len(late_ones)
    assert d.settles["over_budget"] == 1


def test_newest_fleet_frames_keeps_each_fleets_last_instant() -> None:
    from groundstation.daemon import newest_fleet_frames
    from groundstation.transport import Sample
    from protocol.auth import FleetMocapSealer, fleet_frame_seq

    s = FleetMocapSealer(["f-000", "f-001"], [KEY, KEY])
    pose = (0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)
    frames = [Sample(0.0, s.encode(k, 1.0 + k, [(0, pose), (1, pose)]), "m/fleet/f/mocap") for k in range(3)]
    frames.append(Sample(0.0, s.encode(2, 3.0, [(1, pose)]), "m/fleet/f/mocap"))  # the same instant, split
    frames.insert(1, Sample(0.0, s.encode(9, 1.0, [(0, pose)]), "m/fleet/g/mocap"))
    out = newest_fleet_frames(frames)
    assert [(x.key, fleet_frame_seq(x.payload)) for x in out] == [
        ("m/fleet/g/mocap", 9), ("m/fleet/f/mocap", 2), ("m/fleet/f/mocap", 2)]
    assert fleet_frame_seq(b"junk") == -1


def test_full_collections_are_timed_and_counted() -> None:
    import gc

    d, _ = _daemon(["a"], _Clock(100.0))
    d._watch_gc()
    try:
        gc.collect()
        assert d.gc_full["gc_full"] >= 1 and d.gc_full["gc_full_max_ms"] >= 0.0
    finally:
        gc.callbacks.remove(d._gc_cb)
