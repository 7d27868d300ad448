"""Virtual time: a minimal deterministic discrete-event scheduler.

The same step objects that the daemons drive from wall-clock deadlines are driven here from
a heap of events. Periodic tasks are scheduled at absolute instants ``t0 + k*period``
(integer k, no accumulated rounding), exactly as the real-time loops pace themselves.
Ties are broken by a fixed priority and then insertion order, so a run is a pure function
of its inputs and seed.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable
from itertools import count
from typing import Protocol

from mambo.schedule import DeadlineSchedule


class VirtualClock:
    """Event scheduler in virtual seconds."""

    def __init__(self) -> None:
        self.now = 0.0
        self._heap: list[tuple[float, int, int, Callable[[float], None]]] = []
        self._seq = count()

    def at(self, t: float, fn: Callable[[float], None], priority: int = 50) -> None:
        """Run ``fn(t)`` at virtual time ``t`` (lower priority value runs first on ties)."""
        if t < self.now:
            raise ValueError(f"cannot schedule in the past: t={t!r} < now={self.now!r}")
        heapq.heappush(self._heap, (t, priority, next(self._seq), fn))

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
        while heap and heap[0][0] <= t_end + 1e-12:
            t, _, _, fn = heapq.heappop(heap)
            self.now = t
            fn(t)
            if stop is not None and stop():
                break
        else:
            self.now = t_end
        return self.now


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

