"""Trajectory tracking of the outer loop: a smooth (minjerk) reference is previewed by the
delay and fed forward (velocity, acceleration, whole position error); step references keep
law (10) as the paper writes it; switching between the two forms is bumpless."""

from __future__ import annotations

import pytest

from groundstation.outer_loop import OuterLoop
from groundstation.references import Scenario
from mambo import paper
from mambo.design.outer_lqr import design_outer
from mambo.design.smith_predictor import design_fsp

D = 4
T = paper.T_s_o


def _fly(smooth: bool, ticks: int = 500) -> tuple[list[float], list[float], list[float]]:
    """x (m), reference (m) and theta_r (rad) of the delayed double integrator (the FSP's
    nominal plant) flown along a 1 m minimum-jerk move over 2-6 s, then holding; with
    ``smooth`` the station's way (preview by D T, feed-forward), else as a plain reference
    without feed-forward (law (10) on the same points)."""
    loop = OuterLoop(design_outer(), design_fsp(D, 0.8), tilt_max=0.2)
    sc = Scenario(((0.0, 0.0, 0.0, 1.0), (2.0, 0.0, 0.0, 1.0), (6.0, 1.0, 0.0, 1.0),
                   (12.0, 1.0, 0.0, 1.0)), "minjerk")
    x = v = 0.0
    pending = [0.0] * D
    xs, rs, us = [], [], []
    for k in range(1, ticks):
        now = k * T
        u = pending.pop(0)
        x, v = x + v * T + 0.5 * paper.g * u * T * T, v + paper.g * u * T
        on = smooth and now < sc.duration  # the scenario ends: a plain hold, law (10)
        t_ref = now + D * T if on else now
        xr, yr, _ = sc.at(t_ref)
        ff = sc.derivatives(t_ref) if on else None
        o = loop.step(x, 0.0, xr, yr, ff=ff)
        pending.append(o.theta_r)
        xs.append(x)
        rs.append(sc.at(now)[0])
        us.append(o.theta_r)
    return xs, rs, us


def test_feed_forward_tracks_a_trajectory() -> None:
    xs, rs, _ = _fly(True)
    xs0, rs0, _ = _fly(False)
    moving = [i for i, r in enumerate(rs) if 2.0 <= (i + 1) * T <= 8.0]
    err = max(abs(xs[i] - rs[i]) for i in moving)
    err0 = max(abs(xs0[i] - rs0[i]) for i in moving)
    assert err0 > 0.15, err0  # law (10): delta = 0.5 of a moving reference, then the integrator
    assert err < 0.2 * err0, (err, err0)
    assert err < 0.03, err
    # both end on the target
    assert xs[-1] == pytest.approx(1.0, abs=0.005)
    assert xs0[-1] == pytest.approx(1.0, abs=0.005)


def test_switching_forms_is_bumpless() -> None:
    _, _, us = _fly(True)
    # tracking starts at t = T (anchored at rest) and ends at t = 12 s (back to law (10)):
    # no jump in the command at either switch beyond what the motion itself asks
    k_end = round(12.0 / T) - 1
    assert abs(us[k_end] - us[k_end - 1]) < 1e-3, (us[k_end - 1], us[k_end])
    assert abs(us[1] - us[0]) < 1e-3


def test_step_references_are_unchanged_by_the_new_argument() -> None:
    a = OuterLoop(design_outer(), design_fsp(D, 0.8), tilt_max=0.2)
    b = OuterLoop(design_outer(), design_fsp(D, 0.8), tilt_max=0.2)
    for k in range(200):
        r = 0.0 if k < 50 else 0.8
        oa = a.step(0.01 * k, 0.0, r, 0.0)
        ob = b.step(0.01 * k, 0.0, r, 0.0, ff=None)
        assert oa == ob
