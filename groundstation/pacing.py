"""The station's 30 ms pacer: :class:`mambo.schedule.DeadlineSchedule` on a :class:`mambo.clock.Clock`.

``now, late = await pacer.wait()`` returns at the next deadline ``t_k = t_0 + k T``; a
wake-up a whole period late skips the missed deadlines (counted in ``overruns``). Lateness
goes into a fixed-bin histogram (:class:`LatenessStats`): recording a tick is O(1) and a
quantile O(bins), whatever the uptime, so ``status`` never sorts on the loop thread.
"""

from __future__ import annotations

import math
from collections import deque

from mambo.clock import Clock
from mambo.schedule import DeadlineSchedule, Wake

RECENT_WINDOW = 5.0
"""Seconds of ticks behind the ``late_*_recent_ms`` statistics of :meth:`Pacer.stats`."""


class LatenessStats:
    """Streaming lateness quantiles with bounded memory.

    Bins of 10 us up to 10 ms, then of 1 ms up to 1 s, then one overflow bin; a quantile
    is the upper edge of its bin (at most 10 us / 1 ms pessimistic). ``max`` is exact and
    includes stalls (a wake-up several periods late counts its whole delay).
    """

    __slots__ = ("fine", "coarse", "over", "n", "max", "sum")
    FINE = 1e-5
    COARSE = 1e-3
    N_FINE = 1000
    N_COARSE = 990

    def __init__(self) -> None:
        self.fine = [0] * self.N_FINE
        self.coarse = [0] * self.N_COARSE
        self.over = 0
        self.n = 0
        self.max = 0.0
        self.sum = 0.0

    def add(self, late: float) -> None:
        """Record one lateness (s); negative values count as 0."""
        if late < 0.0:
            late = 0.0
        self.n += 1
        self.sum += late
        if late > self.max:
            self.max = late
        i = int(late / self.FINE)
        if i < self.N_FINE:
            self.fine[i] += 1
            return
        j = int((late - self.N_FINE * self.FINE) / self.COARSE)
        if j < self.N_COARSE:
            self.coarse[j] += 1
        else:
            self.over += 1

    def quantile(self, p: float) -> float:
        """Upper edge (s) of the bin holding the p-quantile, at most the max (0 with no
        sample)."""
        if self.n == 0:
            return 0.0
        rank = max(1, math.ceil(p * self.n))
        acc = 0
        for i, c in enumerate(self.fine):
            acc += c
            if acc >= rank:
                return min((i + 1) * self.FINE, self.max)
        for j, c in enumerate(self.coarse):
            acc += c
            if acc >= rank:
                return min(self.N_FINE * self.FINE + (j + 1) * self.COARSE, self.max)
        return self.max


class Pacer:
    """Absolute-deadline periodic wake-ups on ``clock``: ``now, late = await pacer.wait()``.

    The first call starts the schedule at the clock's current time (deadline 0 is then).
    """

    def __init__(self, period: float, clock: Clock) -> None:
        self.period = period
        self.clock = clock
        self.schedule: DeadlineSchedule | None = None
        self.ticks = 0
        self.late = LatenessStats()
        self.wake: Wake | None = None
        """The last wake-up (``missed`` > 0: deadlines were skipped, a gap in ticks)."""
        self.gaps = 0
        """Wake-ups after a gap (:meth:`after_gap`)."""
        self.recent: deque[float] = deque(maxlen=max(1, round(RECENT_WINDOW / period)))
        """The lateness (s) of the ticks of the last RECENT_WINDOW s (the ``*_recent`` stats:
        what the loop does now, e.g. during a flood, not since start)."""

    def after_gap(self) -> bool:
        """True when the last wake-up skipped deadlines or came more than 2 periods late:
        the loop stalled, inputs queued meanwhile (the shell drains them before deciding)."""
        w = self.wake
        return w is not None and (w.missed > 0 or w.late > 2 * self.period)

    @property
    def overruns(self) -> int:
        """Deadlines skipped because a wake-up came a whole period or more late."""
        return self.schedule.missed if self.schedule is not None else 0

    async def wait(self) -> tuple[float, float]:
        clock = self.clock
        if self.schedule is None:
            self.schedule = DeadlineSchedule(self.period, clock.now())
        sched = self.schedule
        await clock.sleep_until(sched.next_deadline())
        now = clock.now()
        w = sched.wake(now)
        self.wake = w
        if w.missed > 0 or w.late > 2 * self.period:
            self.gaps += 1
        self.ticks += 1
        late = w.late + w.missed * self.period
        self.late.add(late)
        self.recent.append(late)
        return now, w.late

    def stats(self) -> dict[str, float]:
        """ticks, overruns and lateness p50/p99/p99.9/max in ms (max includes stalls)."""
        s = self.late
        return {
            "ticks": self.ticks,
            "overruns": self.overruns,
            "gaps": self.gaps,
            "late_p50_ms": round(1e3 * s.quantile(0.50), 4),
            "late_p99_ms": round(1e3 * s.quantile(0.99), 4),
            "late_p999_ms": round(1e3 * s.quantile(0.999), 4),
            "late_max_ms": round(1e3 * s.max, 4),
            **self.recent_stats(),
        }

    def recent_stats(self) -> dict[str, float]:
        """Lateness p99 and max (ms) over the last RECENT_WINDOW s of ticks (sorting at most
        ~170 values, on request only)."""
        r = sorted(self.recent)
        if not r:
            return {"late_p99_recent_ms": 0.0, "late_max_recent_ms": 0.0}
        return {"late_p99_recent_ms": round(1e3 * r[min(len(r) - 1, math.ceil(0.99 * len(r)) - 1)], 4),
                "late_max_recent_ms": round(1e3 * r[-1], 4)}
