"""Clocks for the asyncio shells: the one thing that differs between wall and virtual time.

A shell (the ground-station daemon, the emulator runtime) never reads ``time.monotonic()``
itself: it is handed a :class:`Clock` and asks it for ``now()`` and to ``sleep_until(t)``.
:class:`WallClock` is the real one; the lab's virtual clock
(:class:`experiments.vdaemon.VirtualAsyncClock`) advances simulated time instead, so the same
daemon class runs in both.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol


class Clock(Protocol):
    """What a shell needs of time."""

    def now(self) -> float:
        """The current time (s) on this clock (monotonic)."""
        ...

    async def sleep_until(self, t: float) -> None:
        """Return at (or as soon as possible after) time ``t`` on this clock; yields to the
        event loop at least once."""
        ...


class WallClock:
    """``time.monotonic()`` with a precise wake-up: asyncio sleep until ``spin`` s before the
    deadline, then spin (with ``time.sleep(0)``, yielding the GIL to zenoh threads, when
    ``spin_yield``; a pure busy-wait otherwise)."""

    __slots__ = ("spin", "spin_yield")

    def __init__(self, spin: float = 0.0015, spin_yield: bool = True) -> None:
        self.spin = spin
        self.spin_yield = spin_yield

    def now(self) -> float:
        return time.monotonic()

    async def sleep_until(self, t: float) -> None:
        clock = time.monotonic
        dt = t - clock() - self.spin
        await asyncio.sleep(dt if dt > 0 else 0)  # let the loop breathe even when late
        if self.spin_yield:
            while clock() < t:
                time.sleep(0)
        else:
            while clock() < t:
                pass
