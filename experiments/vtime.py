"""Virtual time: a minimal deterministic discrete-event scheduler.

The same step objects that the daemons drive from wall-clock deadlines are driven here from
a heap of events. Periodic tasks are scheduled at absolute instants ``t0 + k*period``
(integer k, no accumulated rounding), exactly as the real-time loops pace themselves.
Ties are broken by a fixed priority and then insertion order, so a run is a pure function
of its inputs and seed.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable
from dataclasses import dataclass
from itertools import count
from typing import Protocol

from mambo.schedule import DeadlineSchedule


class VirtualClock:
    """Event scheduler in virtual seconds."""

    def __init__(self) -> None:
        self.now = 0.0
        self._heap: list[tuple[float, int, int, Callable[[float], None]]] = []
        self._seq = count()
        self._lane: _Lane | None = None
        self._lane_priority: int | None = None

    def at(self, t: float, fn: Callable[[float], None], priority: int = 50) -> None:
        """Run ``fn(t)`` at virtual time ``t`` (lower priority value runs first on ties)."""
        if t < self.now:
            raise ValueError(f"cannot schedule in the past: t={t!r} < now={self.now!r}")
        if priority == self._lane_priority:
            raise ValueError(f"priority {priority} is the lane's (see VirtualClock.lane)")
        heapq.heappush(self._heap, (t, priority, next(self._seq), fn))

    def lane(self, period: float, fn: Callable[[float], None], *, t0: float = 0.0,
             priority: int = 50) -> None:
        """Run ``fn(t)`` at ``t0 + k*period`` for k = 0, 1, ... (no end), kept outside the
        event heap: for the one task that makes most of the events (the inner tick).

        The same instants as ``at(t0 + k*period, ...)`` re-armed after each ``fn`` returns
        (the same float expression) and the same order against every other event (time,
        then priority): ``priority`` is then the lane's alone (``at`` refuses it, so no tie
        needs the insertion order). One lane per clock."""
        if self._lane is not None:
            raise ValueError("this clock already has a lane")
        if period <= 0.0 or not math.isfinite(period) or not math.isfinite(t0):
            raise ValueError(f"lane: period {period!r} and t0 {t0!r} must be finite, period > 0")
        if t0 < self.now:
            raise ValueError(f"cannot schedule in the past: t={t0!r} < now={self.now!r}")
        if any(e[1] == priority for e in self._heap):
            raise ValueError(f"priority {priority} is already used by a scheduled event")
        self._lane = _Lane(fn, float(t0), float(period), priority)
        self._lane_priority = priority

    def every(self, period: float, fn: Callable[[float], None], *, t0: float = 0.0,
              priority: int = 50, until: float | None = None) -> None:
        """Run ``fn(t)`` at ``t0 + k*period`` for k = 0, 1, ... (until ``until``), on the
        same :class:`mambo.schedule.DeadlineSchedule` as the wall-time loops."""
        sched = DeadlineSchedule(period, t0)

        def tick(t: float) -> None:
            sched.wake(t)
            fn(t)
            nxt = sched.next_deadline()
            if until is None or nxt <= until + 1e-12:
                self.at(nxt, tick, priority)

        self.at(sched.next_deadline(), tick, priority)

    def run_until(self, t_end: float, stop: Callable[[], bool] | None = None) -> float:
        """Process events with time <= t_end (or until ``stop()`` is true); return now."""
        heap = self._heap
        if self._lane is not None:
            return self._run_lane(t_end, stop)
        while heap and heap[0][0] <= t_end + 1e-12:
            t, _, _, fn = heapq.heappop(heap)
            self.now = t
            fn(t)
            if stop is not None and stop():
                break
        else:
            self.now = t_end
        return self.now

    def _run_lane(self, t_end: float, stop: Callable[[], bool] | None) -> float:
        """:meth:`run_until` with the lane: its next instant against the heap's top, by
        (time, priority) as the heap orders them."""
        heap, pop = self._heap, heapq.heappop
        ln = self._lane
        assert ln is not None
        fl, t0, period, prio = ln.fn, ln.t0, ln.period, ln.priority
        k = ln.k
        tl = t0 + k * period
        lim = t_end + 1e-12
        stopped = False
        try:
            while True:
                if heap:
                    top = heap[0]
                    th = top[0]
                    if th < tl or (th == tl and top[1] < prio):
                        if th > lim:
                            break
                        t, _, _, fn = pop(heap)
                        self.now = t
                        fn(t)
                        if stop is not None and stop():
                            stopped = True
                            break
                        continue
                if tl > lim:
                    break
                self.now = tl
                fl(tl)
                k += 1
                tl = t0 + k * period
                if stop is not None and stop():
                    stopped = True
                    break
        finally:
            ln.k = k
        if not stopped:
            self.now = t_end
        return self.now


@dataclass(slots=True)
class _Lane:
    """The periodic task of :meth:`VirtualClock.lane`."""

    fn: Callable[[float], None]
    t0: float
    """First instant (s)."""
    period: float
    """Period (s)."""
    priority: int
    k: int = 0
    """Index of the next instant ``t0 + k * period``."""


class LinkScheduler(Protocol):
    """What :func:`link_sender` needs of a link model (:class:`protocol.link.LinkModel`)."""

    def send(self, now: float, data: bytes) -> None: ...

    def poll(self, now: float) -> list[bytes]: ...

    def next_due(self) -> float | None: ...


def link_sender(clock: VirtualClock, link: LinkScheduler, receive: Callable[[float, bytes], None],
                priority: int = 5) -> Callable[[float, bytes], None]:
    """``send(t, data)`` into ``link``; every delivery is an event on ``clock`` at its arrival
    time (``priority`` 5: a packet arriving at an inner-tick instant is received before that
    tick), handed to ``receive(t, data)``; one event per due time, re-armed after each."""
    armed: set[float] = set()

    def arm() -> None:
        due = link.next_due()
        if due is not None and due not in armed:
            armed.add(due)
            clock.at(max(due, clock.now), deliver, priority=priority)

    def deliver(t: float) -> None:
        armed.discard(t)
        for data in link.poll(t):
            receive(t, data)
        arm()

    def send(t: float, data: bytes) -> None:
        link.send(t, data)
        arm()

    return send



class FleetUplink:
    """The uplinks of a fleet's members, delivered at the fleet's own instants instead of
    one clock event per delivery (:func:`link_sender` per member costs a heap event, a
    closure and a set per command: ~100 events per station tick at N = 100).

    ``send(i, t, data)`` into member ``i``'s link; ``deliver(t)`` hands every packet due by
    ``t`` to its member's ``receive(t_due, data)``, each at its own delivery time and in its
    link's order, as :func:`link_sender`'s events would. Called first thing at every inner
    tick (and at the end of a run), it gives each member the same calls with the same
    arguments in the same order against that member's ticks: the event at a due time runs
    before an inner tick at that instant (priority 5 < 10) and after every earlier one, a
    link's ``send`` does not depend on what was polled (``LinkModel``: its queue limit
    counts the packets in flight by their delivery times), and the members share no state,
    so the order between members is free. ``tests/test_vtime.py`` checks it against
    :func:`link_sender`."""

    __slots__ = ("_links", "_receive", "_due", "_heap")

    def __init__(self, links: list[LinkScheduler],
                 receive: list[Callable[[float, bytes], object]]) -> None:
        if len(links) != len(receive):
            raise ValueError(f"{len(links)} links but {len(receive)} receivers")
        self._links = links
        self._receive = receive
        self._due = [math.inf] * len(links)
        """Per member: the delivery time its entry in the heap stands for (inf: none)."""
        self._heap: list[tuple[float, int]] = []
        """(due, member): one live entry per member with a packet in its link (stale ones,
        whose due is no longer the member's, are skipped)."""

    def send(self, i: int, t: float, data: bytes) -> None:
        """``data`` into member ``i``'s link at time ``t`` (s)."""
        link = self._links[i]
        link.send(t, data)
        due = link.next_due()
        if due is not None and due < self._due[i]:
            self._due[i] = due
            heapq.heappush(self._heap, (due, i))

    def sender(self, i: int) -> Callable[[float, bytes], None]:
        """``send(t, data)`` of member ``i`` (what :func:`link_sender` returns)."""
        def send(t: float, data: bytes) -> None:
            self.send(i, t, data)
        return send

    def next_due(self) -> float:
        """The earliest delivery time (s) of any member's link (inf when all are empty)."""
        heap, due = self._heap, self._due
        while heap and heap[0][0] != due[heap[0][1]]:
            heapq.heappop(heap)
        return heap[0][0] if heap else math.inf

    def deliver(self, t: float) -> None:
        """Every packet due by ``t`` (s) to its member, at its delivery time."""
        heap = self._heap
        if not heap or heap[0][0] > t:
            return
        due, links, receive = self._due, self._links, self._receive
        pop, push = heapq.heappop, heapq.heappush
        while heap and heap[0][0] <= t:
            d, i = pop(heap)
            if d != due[i]:
                continue  # stale: a packet due earlier was sent after it (delivered then)
            link = links[i]
            rcv = receive[i]
            for data in link.poll(d):
                rcv(d, data)
            nd = link.next_due()
            if nd is None:
                due[i] = math.inf
            else:
                due[i] = nd
                push(heap, (nd, i))
