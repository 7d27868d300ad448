"""A marker dropout while the drone moves: the station carries the position on at the
measured velocity (MocapFilter.bridged) instead of freezing it, so the command does not
jump when the frames return (the jump reached the derivative term through the predictor's
filter: a saturated, wrong-sign transient; seen as a 46 cm, 10 s oscillation in a fleet
run; here, on the predictor's own nominal plant, 5.4 cm frozen against 0.9 cm bridged)."""

from __future__ import annotations

import pytest

from groundstation.mocap_filter import MocapFilter
from groundstation.outer_loop import OuterLoop
from mambo import paper
from mambo.design.outer_lqr import design_outer
from mambo.design.smith_predictor import design_fsp

RATE = 120.0
V = 0.5  # m/s along x


def test_bridged_carries_the_newest_frame_on_at_its_velocity() -> None:
    f = MocapFilter()
    for k in range(13):  # 0.1 s of frames at 120 Hz, moving at V along x, 0.1 along y
        t = k / RATE
        f.push(t, t, V * t, 0.1 * t, 1.0)
    t_last = 12 / RATE
    assert f.velocity() == pytest.approx((V, 0.1), rel=1e-9)
    # fresh: the frame itself
    assert f.bridged(t_last + 0.01) == pytest.approx((V * t_last, 0.1 * t_last))
    # older than bridge_after: carried on for the part beyond it
    x, y = f.bridged(t_last + 0.1)
    assert x == pytest.approx(V * (t_last + 0.1 - f.bridge_after))
    assert y == pytest.approx(0.1 * (t_last + 0.1 - f.bridge_after))
    # never beyond the hold tier
    x, _ = f.bridged(t_last + 10.0)
    assert x == pytest.approx(V * (t_last + f.stale_hold - f.bridge_after))


def _flight(gap: tuple[float, float] | None, bridge: bool) -> list[float]:
    """x (m) of a delayed double integrator (x'' = g theta applied n_tau = 4 ticks late: the
    FSP's nominal plant) flown by the outer loop + FSP along a 1 m minimum-jerk move over
    2-6 s, mocap at 120 Hz (5 ms latency) with the frames of ``gap`` missing."""
    from groundstation.references import Scenario

    d = 4
    loop = OuterLoop(design_outer(), design_fsp(d, 0.8), tilt_max=0.2)
    ref = Scenario(((0.0, 0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 1.0), (6.0, 1.0, 0.0, 1.0)), "minjerk")
    f = MocapFilter()
    T = paper.T_s_o
    x = v = 0.0
    pending = [0.0] * d
    xs = []
    k_frame = 0
    for k in range(1, 400):
        now = k * T
        u = pending.pop(0)
        # the plant over [now - T, now] with the command applied now (constant over the tick)
        while k_frame / RATE <= now - 0.005:
            tc = k_frame / RATE
            k_frame += 1
            h = tc - (now - T)
            if gap is None or not gap[0] <= tc < gap[1]:
                f.push(tc + 0.005, tc, x + v * h + 0.5 * paper.g * u * h * h, 0.0, 1.0)
        x, v = x + v * T + 0.5 * paper.g * u * T * T, v + paper.g * u * T
        g = f.last
        assert g is not None
        mx, my = f.bridged(now) if bridge else (g.x, g.y)
        xr, yr, _ = ref.at(now)
        o = loop.step(mx, my, xr, yr)
        pending.append(o.theta_r)
        xs.append(x)
    return xs


def test_no_transient_after_a_dropout_while_moving() -> None:
    clean = _flight(None, bridge=True)
    gap = (3.9, 4.1)  # 200 ms of frames lost at the fastest part of the move
    dropped = _flight(gap, bridge=True)
    frozen = _flight(gap, bridge=False)
    dev_bridge = max(abs(a - b) for a, b in zip(dropped, clean, strict=True))
    dev_frozen = max(abs(a - b) for a, b in zip(frozen, clean, strict=True))
    assert dev_frozen > 0.03, dev_frozen  # the frozen position: centimetres off the clean flight
    assert dev_bridge < 0.3 * dev_frozen, (dev_bridge, dev_frozen)
