"""The fleet's batched uplink (:class:`experiments.vtime.FleetUplink`, what
:class:`experiments.fleet.FleetSim` uses) makes every member the calls of one clock event
per delivery (:func:`experiments.vtime.link_sender`): the same ``receive(t, data)``, in the
same order, between the same inner ticks, bit for bit; and the fleet in virtual time built
on it equals the one built on per-member senders. The run's closest approach
(``experiments.fleet._closest_airborne``) equals the former (n, n, 3) formula."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import pytest

from experiments.vtime import FleetUplink, VirtualClock, link_sender
from protocol.link import LinkConfig, LinkModel

N = 7
TICK = 0.005
PERIOD = 0.03


def _configs() -> list[LinkConfig]:
    # the fleet's link, one reordering and duplicating, one of zero delay, one dropping at its queue
    bt = LinkConfig.profile("bluetooth")
    return [bt, LinkConfig.profile("wifi"),
            LinkConfig(delay=0.02, jitter=0.015, jitter_dist="normal", reorder=0.2, duplicate=0.1),
            LinkConfig(), bt.replace(rate_bps=2_000.0, queue_limit=3),
            LinkConfig(delay=0.004, jitter=0.002, jitter_dist="pareto", loss=0.1),
            bt]


def _run(batched: bool, t_end: float) -> list[list[tuple[object, ...]]]:
    """Per member: its calls, ("rx", t, data) and ("tick", t) in the order it saw them."""
    clock = VirtualClock()
    logs: list[list[tuple[object, ...]]] = [[] for _ in range(N)]
    links = [LinkModel(c, np.random.default_rng(10 + i)) for i, c in enumerate(_configs())]
    recv = [lambda t, d, i=i: logs[i].append(("rx", t, d)) for i in range(N)]
    uplink = FleetUplink(links, recv) if batched else None  # type: ignore[arg-type]
    sends = ([uplink.sender(i) for i in range(N)] if uplink is not None else
             [link_sender(clock, links[i], recv[i]) for i in range(N)])
    rng = np.random.default_rng(5)

    def inner(t: float) -> None:
        if uplink is not None:
            uplink.deliver(t)
        for lg in logs:
            lg.append(("tick", t))

    def station(t: float) -> None:
        for i in range(N):
            if rng.random() < 0.9:
                sends[i](t, bytes(rng.integers(0, 256, 20 + i, dtype=np.uint8)))

    clock.every(TICK, inner, priority=10)
    clock.every(PERIOD, station, t0=0.0011, priority=30)
    for t in (0.7, 0.7, 1.3, t_end):  # in pieces, as FleetSim.run_until is called
        clock.run_until(t)
        if uplink is not None:
            uplink.deliver(t + 1e-12)
        for lg in logs:
            lg.append(("end", t))
    return logs


def test_batched_uplink_equals_one_event_per_delivery() -> None:
    a, b = _run(False, 3.0), _run(True, 3.0)
    for i in range(N):
        assert a[i] == b[i], i
    assert sum(1 for lg in a for e in lg if e[0] == "rx") > 500


class _PerMember:
    def __init__(self, senders: list[Callable[[float, bytes], None]]) -> None:
        self.senders = senders

    def send(self, i: int, t: float, data: bytes) -> None:
        self.senders[i](t, data)

    def deliver(self, t: float) -> None:
        """Done by the clock's events."""


def test_fleet_sim_on_the_batched_uplink_equals_per_member_senders(monkeypatch: pytest.MonkeyPatch) -> None:
    from experiments import fleet as ef

    def states(per_member: bool) -> list[object]:
        sims: list[ef.FleetSim] = []
        init = ef.FleetSim.__init__

        def spy(self: ef.FleetSim, *a: object, **k: object) -> None:
            init(self, *a, **k)  # type: ignore[arg-type]
            if per_member:  # the former wiring: one link_sender (clock events) per drone
                links = self.uplink._links
                senders = [link_sender(self.clock, links[i], d.receive_command)
                           for i, d in enumerate(self.drones)]
                self.uplink = _PerMember(senders)  # type: ignore[assignment]
            sims.append(self)

        with monkeypatch.context() as m:
            m.setattr(ef.FleetSim, "__init__", spy)
            r = ef.run_fleet(ef.FleetCase(n=4, dwell=10.0), t_stop=9.0)
        sim = sims[-1]
        return [np.array(r.trace.pos).tobytes(), sim.fleet.S.tobytes(), sim.fleet.E.tobytes(),
                [repr(d.jitter.stats) for d in sim.drones],
                [repr(d.telemetry(sim.clock.now)) for d in sim.drones]]

    assert states(True) == states(False)


def test_closest_airborne_equals_the_distance_array() -> None:
    import math

    from experiments.fleet import _closest_airborne

    def reference(p: np.ndarray) -> float:  # the former formula of run_fleet's record
        air = p[:, 2] > 0.2
        if air.sum() <= 1:
            return math.inf
        q = p[air]
        dq = q[:, None] - q[None]
        d2 = (dq * dq).sum(axis=2)
        np.fill_diagonal(d2, math.inf)
        return math.sqrt(float(d2.min()))

    for seed in range(300):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(1, 120))
        p = rng.normal(size=(n, 3)) * 10.0 ** rng.uniform(-4, 1)
        p[:, 2] = np.where(rng.random(n) < 0.2, 0.0, np.abs(p[:, 2]) + 0.21)
        if seed % 7 == 0:
            p[:, 0] = np.round(p[:, 0], 1)  # ties and repeated coordinates
        assert _closest_airborne(p) == reference(p), seed
        if seed % 50 == 0 and n > 3:
            p[int(rng.integers(0, n)), 0] = math.nan  # a NaN: NaN in both
            r = reference(p)
            got = _closest_airborne(p)
            assert math.isnan(got) if math.isnan(r) else got == r, seed
        a, b = _closest_airborne(np.asfortranarray(p)), _closest_airborne(p)  # any layout
        assert a == b or (math.isnan(a) and math.isnan(b)), seed
