"""The jitter buffer's inlined usual take (``JitterBuffer._current``'s fast path: command k
due, k + 1 here and not yet due) equals its general walk (``JitterBuffer._walk``) tick by
tick, bit for bit: the same setpoints, statistics, state in force, on streams with jitter,
losses, reordering, duplicates and a station restart."""

from __future__ import annotations

import numpy as np
import pytest

from protocol.jitter_buffer import JitterBuffer
from protocol.messages import Command
from protocol.vocab import CommandFlags


class _Walk(JitterBuffer):
    """The buffer without the fast path."""

    _current = JitterBuffer._walk
    current_due = JitterBuffer._walk


def _state(jb: JitterBuffer) -> tuple[object, ...]:
    c = jb.clock
    return (repr(jb.stats), jb._next, sorted(jb._pending), jb._ref, jb.in_force, jb._sp,
            c.c, c.skew, jb.quiet_until())


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_fast_take_equals_the_walk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = JitterBuffer(0.12, 0.03, 0.0), _Walk(0.12, 0.03, 0.0)
    arrivals: list[tuple[float, Command]] = []
    for k in range(1500):
        s = 0.03 * k + (100.0 if k >= 1000 else 0.0)  # a restart: the stream's time jumps
        seq = k if k < 1000 else k + 5000
        if rng.random() < 0.05:
            continue  # lost
        hist = tuple((float(rng.normal()), float(rng.normal())) for _ in range(int(rng.integers(0, 4))))
        cmd = Command(seq, s, float(rng.normal(0, 0.1)), float(rng.normal(0, 0.1)),
                      1.0 if k % 7 else None, CommandFlags(int(rng.integers(0, 2))), hist)
        d = 0.5 + 0.008 + float(rng.uniform(0, 0.02)) + (0.2 if rng.random() < 0.02 else 0.0)
        arrivals.append((s + d, cmd))
        if rng.random() < 0.03:
            arrivals.append((s + d + 0.001, cmd))  # duplicate
    arrivals.sort(key=lambda x: x[0])
    calls = {"walk": 0, "current": 0}
    walk, cur = a._walk, a._current

    def counted_walk(now: float) -> object:
        calls["walk"] += 1
        return walk(now)

    def counted_current(now: float) -> object:
        calls["current"] += 1
        return cur(now)

    a._walk = counted_walk  # type: ignore[method-assign,assignment]
    a._current = a.current_due = counted_current  # type: ignore[method-assign,assignment]
    j, now = 0, 0.0
    while j < len(arrivals):
        now += 0.005
        while j < len(arrivals) and arrivals[j][0] <= now:
            for jb in (a, b):
                jb.push(arrivals[j][0], arrivals[j][1])
            j += 1
        fn = "current" if int(now / 0.005) % 3 else "current_due"
        sa, sb = getattr(a, fn)(now), getattr(b, fn)(now)
        assert sa == sb and repr(sa) == repr(sb), now
        assert _state(a) == _state(b), now
    assert a.stats.applied > 1000 and a.stats.lost > 10 and a.stats.late > 0
    assert a.stats.recovered > 0 and a.stats.duplicates > 0 and a.resyncs == 1
    assert calls["current"] - calls["walk"] > 1000  # the fast path took most commands
