from experiments.vtime import VirtualClock


def test_periodic_absolute_deadlines_and_priorities():
    c = VirtualClock()
    log = []
    c.every(0.005, lambda t: log.append(("in", round(t, 9))), priority=10)
    c.every(0.030, lambda t: log.append(("out", round(t, 9))), t0=0.001, priority=20)
    c.run_until(1.0)
    ins = [t for k, t in log if k == "in"]
    outs = [t for k, t in log if k == "out"]
    assert len(ins) == 201 and len(outs) == 34
    # no accumulated drift: the 200th inner tick is exactly at 1.0 s
    assert ins[-1] == 1.0 and abs(outs[-1] - (0.001 + 33 * 0.030)) < 1e-12
    # ties: same-time events run in priority order
    c2 = VirtualClock()
    order = []
    c2.at(0.1, lambda t: order.append("b"), priority=2)
    c2.at(0.1, lambda t: order.append("a"), priority=1)
    c2.run_until(0.2)
    assert order == ["a", "b"]


def test_scheduling_in_the_past_is_refused():
    import pytest

    c = VirtualClock()
    c.at(1.0, lambda t: None)
    c.run_until(2.0)
    with pytest.raises(ValueError, match="past"):
        c.at(1.5, lambda t: None)


def _flight(use_lane: bool) -> list[tuple[str, float]]:
    """Three periodic tasks (one of them the lane or not) and events scheduled from inside
    them at the same instants, with lower and higher priorities: the order of everything."""
    from experiments.closed_loop import _every

    c = VirtualClock()
    log: list[tuple[str, float]] = []

    def inner(t: float) -> None:
        log.append(("in", t))
        if len(log) % 7 == 0:  # at the same instant, before the next inner tick: runs next
            c.at(t, lambda tt: log.append(("same-t", tt)), priority=5)
        if len(log) % 5 == 0:  # at the next inner instant, lower priority value: runs first
            c.at(t + 0.005, lambda tt: log.append(("before-in", tt)), priority=5)
            c.at(t + 0.005, lambda tt: log.append(("after-in", tt)), priority=15)

    def outer(t: float) -> None:
        log.append(("out", t))
        c.at(t + 0.0039, lambda tt: log.append(("late", tt)), priority=6)

    if use_lane:
        c.lane(0.005, inner, t0=0.0, priority=10)
    else:
        _every(c, 0.005, inner, t0=0.0, priority=10)
    _every(c, 0.03, outer, t0=0.0011, priority=30)
    _every(c, 0.02, lambda t: log.append(("tel", t)), t0=0.0012, priority=20)
    _every(c, 0.01, lambda t: log.append(("tie", t)), t0=0.0, priority=12)  # ties the lane
    c.run_until(0.4)
    c.run_until(0.9)  # resumed where it stopped
    return log


def test_lane_runs_in_the_heaps_order():
    ref, lane = _flight(False), _flight(True)
    assert lane == ref
    assert len([k for k, _ in ref if k == "in"]) == 181  # 0 .. 0.9 s
    assert {k for k, _ in ref} == {"in", "same-t", "before-in", "after-in", "out", "late", "tel", "tie"}


def test_lane_priority_is_its_own_and_stop_is_checked_after_lane_ticks():
    import pytest

    c = VirtualClock()
    seen: list[float] = []
    c.lane(0.005, seen.append, priority=10)
    with pytest.raises(ValueError, match="lane"):
        c.at(0.1, lambda t: None, priority=10)
    with pytest.raises(ValueError, match="lane"):
        c.lane(0.01, seen.append, priority=11)
    assert c.run_until(1.0, stop=lambda: len(seen) >= 3) == 0.01  # stopped after its 3rd tick
    assert c.run_until(0.02) == 0.02 and seen == [0.0, 0.005, 0.01, 0.015, 0.02]
    c2 = VirtualClock()
    c2.at(0.5, lambda t: None, priority=10)
    with pytest.raises(ValueError, match="already used"):
        c2.lane(0.005, seen.append, priority=10)
