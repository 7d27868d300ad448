"""Fleet coordination core: formations, minimum-jerk limits, the separation guard."""

from __future__ import annotations

import math

import numpy as np
import pytest

from groundstation.formation import (
    FleetPlan,
    FleetScenario,
    Limits,
    SeparationMonitor,
    Shape,
    Step,
    Transition,
    check_goto,
    check_plan,
    circle,
    grid,
    line,
    min_jerk_duration,
    plan,
)
from mambo import paper
from mambo.errors import ConfigError


def _start(n: int, spacing: float = 0.8) -> np.ndarray:
    return np.column_stack([grid(n, spacing), np.full(n, paper.z_r)])


def test_formations_have_the_requested_spacing() -> None:
    g = grid(10, 0.8)
    d = np.linalg.norm(g[:, None] - g[None], axis=2) + np.eye(10) * 9
    assert d.min() == pytest.approx(0.8)
    c = circle(12, 2.0)
    assert np.linalg.norm(c, axis=1) == pytest.approx(np.full(12, 2.0))
    ln = line(5, 0.5, heading=math.pi / 2)
    assert ln[:, 0] == pytest.approx(np.zeros(5), abs=1e-12)
    assert np.diff(ln[:, 1]) == pytest.approx(np.full(4, 0.5))
    ranks = line(100, 0.5, rows=4)
    assert sorted(set(np.round(ranks[:, 1], 9))) == [-0.75, -0.25, 0.25, 0.75]
    assert ranks[:, 0].max() == pytest.approx(6.0)


def test_min_jerk_respects_speed_and_acceleration_limits() -> None:
    lim = Limits(v_max=0.4, a_max=0.3)
    sc = FleetScenario((Step(0.0, Shape.GRID, spacing=0.8), Step(20.0, Shape.CIRCLE, radius=3.0)))
    fp = plan(sc, _start(20), lim)
    tr = fp.transitions[1]
    assert tr.duration == pytest.approx(min_jerk_duration(np.linalg.norm(tr.goal - tr.start, axis=1), lim))
    ts = np.linspace(tr.t0, tr.t0 + tr.duration, 4001)
    v = np.array([fp.velocity(t) for t in ts])
    speed = np.linalg.norm(v, axis=2)
    acc = np.linalg.norm(np.diff(v, axis=0), axis=2) / (ts[1] - ts[0])
    assert speed.max() <= lim.v_max * (1 + 1e-6)
    assert acc.max() <= lim.a_max * 1.01
    # one of the two limits is active (the duration is the shortest possible)
    assert speed.max() > 0.99 * lim.v_max or acc.max() > 0.98 * lim.a_max
    # rest to rest, and the plan ends exactly on the slots
    assert np.abs(fp.velocity(tr.t0)).max() == 0.0
    assert fp.at(tr.t0 + tr.duration + 1.0) == pytest.approx(tr.goal)


def test_the_tour_for_100_drones_is_safe_and_fits_its_steps() -> None:
    sc = FleetScenario.tour(spacing=0.8, radius=6.0, dwell=25.0, rows=4)
    fp = plan(sc, _start(100), Limits(v_max=0.5, a_max=0.5))
    assert [t.t0 for t in fp.transitions] == [0.0, 25.0, 50.0, 75.0]
    assert all(t.duration < 25.0 for t in fp.transitions)
    assert check_plan(fp, 0.3) == []
    # the assignment keeps every slot used once
    for order in fp.order:
        assert sorted(order) == list(range(100))


def test_check_plan_finds_a_crossing_exactly() -> None:
    # two drones swapping places on the x axis meet in the middle at s = 0.5
    start = np.array([[-1.0, 0.0, 1.0], [1.0, 0.0, 1.0]])
    tr = Transition(0.0, 10.0, start, start[::-1].copy())
    fp = FleetPlan((tr,), ((1, 0),), Limits())
    (c,) = check_plan(fp, 0.3)
    assert (c.i, c.j) == (0, 1)
    assert c.distance == pytest.approx(0.0, abs=1e-12)
    assert c.t == pytest.approx(5.0, abs=1e-6)
    assert "come within 0.00 m at t = 5.0 s" in c.describe()


def test_a_step_too_short_for_the_limits_is_refused_with_its_name() -> None:
    sc = FleetScenario((Step(0.0, Shape.GRID), Step(2.0, Shape.CIRCLE, radius=4.0), Step(3.0, Shape.LINE)))
    with pytest.raises(ConfigError, match=r"step\[1\].*needs .* s within the limits"):
        plan(sc, _start(8))


def test_check_goto_refuses_a_path_through_another_drone() -> None:
    refs = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    goals = refs.copy()
    bad = check_goto(refs, goals, 0, [2.0, 0.0, 1.0], 0.4)  # straight through drone 1
    assert [(c.i, c.j) for c in bad] == [(0, 1)]
    assert bad[0].distance == pytest.approx(0.0)
    assert check_goto(refs, goals, 0, [0.0, -1.0, 1.0], 0.4) == []
    # drone 2 is moving down to y = 0.5: a go-to of drone 0 along y = 0.5 would cross its path
    goals[2] = [0.5, 0.5, 1.0]
    assert [c.j for c in check_goto(refs, goals, 0, [0.5, 0.6, 1.0], 0.4)] == [2]


def test_separation_monitor_flags_and_releases_with_hysteresis() -> None:
    mon = SeparationMonitor(0.3, hysteresis=0.1)
    p = np.array([[0.0, 0.0, 1.0], [1.0, 0.0, 1.0], [0.0, 2.0, 1.0]])
    assert mon.step(p) == set()
    p[1, 0] = 0.25
    assert mon.step(p) == {0, 1}
    p[1, 0] = 0.35  # beyond the separation, inside the hysteresis: still held
    assert mon.step(p) == {0, 1}
    p[1, 0] = 0.45
    assert mon.step(p) == set()
    # a drone without valid mocap is not compared (but a flagged pair is not released by it)
    p[1, 0] = 0.1
    assert mon.step(p, valid=[True, False, True]) == set()


def test_fleet_scenario_toml(tmp_path) -> None:  # type: ignore[no-untyped-def]
    f = tmp_path / "tour.toml"
    f.write_text('spacing = 0.7\nz = 1.2\n[[step]]\nt = 0\nformation = "grid"\n'
                 '[[step]]\nt = 15\nformation = "circle"\nradius = 2.5\n')
    sc = FleetScenario.from_file(f)
    assert sc.name == "tour" and [s.shape for s in sc.steps] == [Shape.GRID, Shape.CIRCLE]
    assert sc.steps[0].spacing == 0.7 and sc.steps[1].radius == 2.5 and sc.steps[1].z == 1.2
    f.write_text('[[step]]\nt = 0\nformation = "triangle"\n')
    with pytest.raises(ConfigError, match=r"step\[0\]\.formation: must be one of"):
        FleetScenario.from_file(f)
    f.write_text('[[step]]\nt = 1\nformation = "grid"\n')
    with pytest.raises(ConfigError, match="times must start at 0"):
        FleetScenario.from_file(f)
    f.write_text('[[step]]\nt = 0\nformation = "grid"\nspeed = 3\n')
    with pytest.raises(ConfigError, match=r"step\[0\]\.speed: unknown key"):
        FleetScenario.from_file(f)


def test_minjerk_scenario_gives_consistent_derivatives() -> None:
    from groundstation.references import References, Scenario

    sc = Scenario(((0.0, 0.0, 0.0, 1.0), (4.0, 1.0, -0.5, 1.0), (6.0, 1.0, -0.5, 1.0)), "minjerk", "mj")
    assert sc.smooth and not Scenario.paper().smooth
    h = 1e-5
    for t in (0.3, 1.0, 2.0, 3.7):
        x0, y0, _ = sc.at(t - h)
        x1, y1, _ = sc.at(t + h)
        vx, vy, ax, ay = sc.derivatives(t)
        assert vx == pytest.approx((x1 - x0) / (2 * h), rel=1e-5)
        assert vy == pytest.approx((y1 - y0) / (2 * h), rel=1e-5)
        vxa, vya, _, _ = sc.derivatives(t + h)
        vxb, vyb, _, _ = sc.derivatives(t - h)
        assert ax == pytest.approx((vxa - vxb) / (2 * h), rel=1e-4, abs=1e-9)
        assert ay == pytest.approx((vya - vyb) / (2 * h), rel=1e-4, abs=1e-9)
    assert sc.at(2.0)[:2] == pytest.approx((0.5, -0.25))  # half way at half time
    assert sc.derivatives(5.0) == (0.0, 0.0, 0.0, 0.0)  # holding
    # step scenarios have no derivatives (the paper's references are unchanged)
    assert Scenario.paper().derivatives(10.0) == (0.0, 0.0, 0.0, 0.0)
    r = References()
    r.play(sc, 10.0)
    assert r.derivatives(12.0) == sc.derivatives(2.0)
