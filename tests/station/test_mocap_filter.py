"""MocapFilter (groundstation.mocap_filter): the sanity gate is overflow-safe, a far-future
timestamp is rejected without locking the gate up, and the gate relocks after a bogus first
frame or a reset of the mocap time base. (More gate tests: test_station_core.py.)"""

from __future__ import annotations

import pytest

from groundstation.mocap_filter import MocapFilter


def test_gate_is_overflow_safe_and_sane():
    f = MocapFilter()
    assert f.push(0.0, 0.0, 0.0, 0.0, 1.0)
    for i, (x, y, z) in enumerate([(1e200, 0, 1), (-1e200, 1e200, 1), (0, 0, 1e155), (10**400, 0, 1),
                                   (1001.0, 0, 1)]):
        t = 0.01 * (i + 1)
        assert f.push(t, t, x, y, z) is False  # outside the sanity range: invalid, never raises
    assert f.rejected_invalid == 5 and f.last.x == 0.0
    # the first frame too
    g = MocapFilter()
    assert not g.push(0.0, 0.0, 1e200, 0.0, 1.0) and g.last is None
    assert f.push(0.1, 0.1, 0.01, 0.0, 1.0)


def test_far_future_frame_mid_stream_is_rejected():
    f = MocapFilter()
    for i in range(20):
        assert f.push(i / 120, i / 120, 0.0, 0.0, 1.0)
    assert not f.push(20 / 120, 1e9, 0.0, 0.0, 1.0)
    assert f.rejected_future == 1
    # genuine frames go on being accepted: no lock-up
    assert all(f.push(i / 120, i / 120, 0.0, 0.0, 1.0) for i in range(21, 60))
    assert f.last.t_frame == pytest.approx(59 / 120)


def test_gate_relocks_after_a_bogus_first_frame_or_a_time_base_reset():
    f = MocapFilter(relock_frames=15)
    assert f.push(0.0, 1e9, 0.0, 0.0, 1.0)  # a bogus first frame is accepted (nothing to compare)
    acc = [f.push(0.01 + i / 120, 0.01 + i / 120, 0.0, 0.0, 1.0) for i in range(20)]
    assert acc == [False] * 14 + [True] * 6 and f.relocks == 1
    assert f.accepted + f.rejected == 21
    # a legitimate reset of the mocap time base (server restarted): timestamps start again at 0
    t = 1.0
    for i in range(30):
        assert f.push(t + i / 120, t + i / 120, 0.0, 0.0, 1.0)
    acc = [f.push(1.25 + i / 120, i / 120, 0.0, 0.0, 1.0) for i in range(20)]
    assert acc == [False] * 14 + [True] * 6 and f.relocks == 2
    assert f.rejected_old == 14 + 14
