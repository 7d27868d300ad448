"""The one deadline schedule (mambo.schedule) and its drivers: the station pacer (wall and
virtual clock), the emulator scheduler, the virtual-time event heap."""

from __future__ import annotations

import asyncio
import time

import pytest
from hypothesis import given
from hypothesis import strategies as st

from experiments.vtime import VirtualClock
from groundstation.pacing import LatenessStats, Pacer
from mambo.clock import WallClock
from mambo.schedule import DeadlineSchedule

T = 0.03


def test_on_time_wakes_serve_each_deadline_once():
    s = DeadlineSchedule(T, 10.0)
    for k in range(5):
        assert s.next_deadline() == pytest.approx(10.0 + k * T)
        w = s.wake(10.0 + k * T + 0.001)
        assert (w.k, w.missed) == (k, 0) and w.late == pytest.approx(0.001)
    assert s.missed == 0


def test_a_stall_skips_the_missed_deadlines_without_a_burst():
    s = DeadlineSchedule(T, 0.0)
    for k in range(12):
        s.wake(k * T)
    # woken 4.5 periods after deadline 12: deadlines 12..15 are skipped, 16 is served late by T/2
    w = s.wake(12 * T + 4.5 * T)
    assert (w.k, w.missed) == (16, 4) and w.late == pytest.approx(0.5 * T)
    assert s.next_deadline() == pytest.approx(17 * T)  # the next one is in the future: no burst
    assert s.missed == 4


def test_an_early_wake_is_negative_lateness_not_a_skip():
    s = DeadlineSchedule(T, 0.0)
    w = s.wake(-0.002)
    assert w.k == 0 and w.missed == 0 and w.late == pytest.approx(-0.002)


def test_bad_period_names_itself():
    with pytest.raises(ValueError, match="period must be > 0 s"):
        DeadlineSchedule(0.0)


@given(st.lists(st.floats(0.0, 5.0), min_size=1, max_size=50))
def test_served_deadline_is_the_newest_one_not_in_the_future(gaps):
    """For any wake-up times at or after the pending deadline, the deadline served is the
    newest one <= now, on the grid t0 + k T, and every deadline is served or skipped once."""
    s = DeadlineSchedule(T, 1.0)
    served = skipped = 0
    for g in gaps:
        now = s.next_deadline() + g * T
        w = s.wake(now)
        assert w.deadline <= now + 1e-12 and now - w.deadline < T + 1e-9
        assert w.deadline == pytest.approx(1.0 + w.k * T)
        served += 1
        skipped += w.missed
    assert served + skipped == s.k


def test_lateness_histogram_quantiles_and_max():
    h = LatenessStats()
    for _ in range(990):
        h.add(0.00004)  # 40 us
    for _ in range(10):
        h.add(0.004)  # 4 ms
    h.add(0.25)  # one stall of 250 ms
    assert h.quantile(0.5) == pytest.approx(5e-5)
    assert h.quantile(0.995) == pytest.approx(0.00401)
    assert h.max == 0.25 and h.quantile(1.0) == 0.25
    assert LatenessStats().quantile(0.99) == 0.0


class _StepClock:
    """A clock that jumps to each deadline, plus an optional stall once."""

    def __init__(self) -> None:
        self.t = 100.0
        self.stall_at: float | None = None

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)
        if self.stall_at is not None and self.t >= self.stall_at:
            self.t += 0.1  # 3.3 periods
            self.stall_at = None
        await asyncio.sleep(0)


def test_pacer_on_an_injected_clock_counts_stalls():
    c = _StepClock()
    p = Pacer(T, c)

    async def main():
        c.stall_at = 100.0 + 10 * T
        return [await p.wait() for _ in range(20)]

    out = asyncio.run(main())
    assert out[0] == (100.0, 0.0)
    assert p.overruns == 3 and p.ticks == 20
    s = p.stats()
    assert 100.0 <= s["late_max_ms"] <= 101.0  # the stall shows, whole
    assert s["late_p50_ms"] == pytest.approx(0.01)  # on time: the first 10 us bin


def test_pacer_on_the_wall_clock_keeps_the_grid():
    async def main():
        p = Pacer(0.01, WallClock(0.001))
        t = []
        for i in range(30):
            now, _late = await p.wait()
            t.append(now)
            if i == 10:
                time.sleep(0.045)  # a stall of 4.5 periods
        return p, t

    p, t = asyncio.run(main())
    assert p.overruns >= 3  # the missed deadlines are skipped, not replayed in a burst
    gaps = [b - a for a, b in zip(t, t[1:], strict=False)]
    assert sum(g < 0.002 for g in gaps) <= 1
    assert p.schedule is not None
    k_last = p.schedule.k - 1
    assert abs(t[-1] - (p.schedule.t0 + k_last * 0.01)) < 0.005  # no drift
    assert p.stats()["late_max_ms"] >= 35.0


def test_virtual_clock_every_uses_the_same_grid():
    vc = VirtualClock()
    seen: list[float] = []
    vc.every(T, seen.append, t0=0.0011, until=0.3)
    vc.run_until(1.0)
    assert seen == [pytest.approx(0.0011 + k * T) for k in range(10)]
