"""A fleet in virtual time: the real station nodes (one StationCore) and the real emulator
core for every drone, flying the formation tour (experiments.fleet)."""

from __future__ import annotations

import numpy as np
import pytest

from experiments.fleet import FleetCase, fleet_figures, run_fleet, tour_for
from groundstation.formation import check_plan, plan


@pytest.fixture(scope="module")
def fleet3():  # type: ignore[no-untyped-def]
    return run_fleet(FleetCase(n=3, dwell=10.0, seed=2))


def test_three_drones_fly_the_tour_and_land(fleet3) -> None:  # type: ignore[no-untyped-def]
    r = fleet3
    assert r.crashed == []
    s = r.summary()
    # every drone followed its own trajectory: the worst error is the transition lag
    # (no velocity feed-forward in the outer loop, ~0.3 m at 0.5 m/s), and between the
    # transitions each drone holds its slot
    assert s["formation_error_max_m"] < 0.6
    t = np.array(r.trace.t)
    err = np.linalg.norm(np.array(r.trace.pos) - np.array(r.trace.ref), axis=2)
    settled = np.zeros_like(t, dtype=bool)
    for tr in r.plan.transitions:
        settled |= (t > tr.t0 + tr.duration + 3.0) & (t < tr.t0 + 10.0)
    assert settled.any()
    assert err[settled].max() < 0.06, err[settled].max()
    # the drones never came near each other (plan checked at 0.3 m)
    assert r.min_distance > 0.3
    # landed at the end, every one of them (the drones' own modes)
    assert r.final_modes == ["landed"] * 3
    # the separation guard never had to step in on the planned tour
    assert r.separation_alarms == 0


def test_the_plan_the_fleet_flew_is_checked_for_separation() -> None:
    case = FleetCase(n=3, dwell=10.0)
    fp = plan(tour_for(case), np.column_stack([np.zeros((3, 2)) + [[0, 0], [0.8, 0], [1.6, 0]],
                                               np.ones(3)]))
    assert check_plan(fp, 0.3) == []
    # a too-close separation requirement refuses the run before anything flies
    with pytest.raises(ValueError, match="fleet plan refused: f00. and f00. come within"):
        run_fleet(FleetCase(n=3, dwell=10.0, spacing=0.4, min_separation=0.45))


def test_fleet_figures(fleet3, tmp_path) -> None:  # type: ignore[no-untyped-def]
    paths = fleet_figures(fleet3, str(tmp_path / "fleet"))
    assert [p.endswith(s) for p, s in zip(paths, ("-topdown.png", "-error.png"), strict=True)]
    for p in paths:
        assert (tmp_path / p.split("/")[-1]).stat().st_size > 10_000


def _hovering(n: int = 3):  # type: ignore[no-untyped-def]
    from experiments.fleet import FleetSim

    sim = FleetSim(FleetCase(n=n, dwell=10.0, seed=3))  # homes on a 0.8 m grid
    sim.at(0.5, lambda t: [sim.request(t, i, "takeoff") for i in range(n)])
    sim.run_until(6.0)
    assert all(str(nd.station.mode) == "flight" for nd in sim.nodes)
    return sim


def test_separation_guard_refuses_a_colliding_goto() -> None:
    sim = _hovering()
    a, b = sim.homes[0], sim.homes[1]  # f000 at (-0.4, -0.4), f001 at (0.4, -0.4)
    t = sim.clock.now
    # through f001 (and beyond it): refused, naming the other drone and the setting
    r = sim.request(t, 0, "goto", {"x": float(b[0]) + 0.8, "y": float(b[1]), "z": 1.0})
    assert not r.ok and r.data["code"] == "refused"
    assert "comes within 0.00 m of drone f001" in r.message and "station.min_separation 0.3 m + station.plan_margin 0.1 m" in r.message
    # a scenario through it too
    from groundstation.references import Scenario

    sc = Scenario(((0.0, float(a[0]), float(a[1]), 1.0), (4.0, float(b[0]), float(b[1]), 1.0)), "minjerk")
    r = sim.request(t, 0, "scenario", scenario=sc)
    assert not r.ok and "drone f001" in r.message
    # away from everyone: accepted, flown
    r = sim.request(t, 0, "goto", {"x": float(a[0]) - 0.5, "y": float(a[1]), "z": 1.0})
    assert r.ok, r.message
    sim.run_until(t + 6.0)
    assert sim.positions()[0][0] == pytest.approx(float(a[0]) - 0.5, abs=0.05)


def test_drones_measured_too_close_both_hold() -> None:
    from groundstation.events import SeparationAlarm

    sim = _hovering()
    b = sim.homes[1]
    t = sim.clock.now
    # bypass the request guard (as a stale plan or a drifting drone would): f000 flies at f001
    sim.nodes[0].apply_request(t, __import__("protocol.messages", fromlist=["OperatorRequest"]).OperatorRequest(
        99, t, "goto", {"x": float(b[0]), "y": float(b[1]), "z": 1.0}))
    closest = [9.0]
    sim.on_tick.append(lambda _t: closest.__setitem__(0, min(closest[0], float(
        np.linalg.norm(sim.positions()[0] - sim.positions()[1])))))
    sim.run_until(t + 8.0)
    alarms = [e for e in sim.events if isinstance(e, SeparationAlarm)]
    assert {(e.drone, e.other) for e in alarms} >= {("f000", "f001"), ("f001", "f000")}
    # both held where they were: they never touched, and stayed apart
    assert closest[0] > 0.2, closest[0]
    assert sim.drones[0].crashed is False and sim.drones[1].crashed is False
    assert all(str(nd.station.mode) == "flight" for nd in sim.nodes)


def test_a_dense_plan_flown_to_its_end_raises_no_alarm() -> None:
    """Two drones converge to places 0.45 m apart (above min_separation 0.3 + plan_margin
    0.1), each 0.175 m in 2.4 s: near the end they close at ~0.3 m/s and overshoot by
    ~2.5 cm each. A guard extrapolating the measured velocities 1 s ahead held them (the
    100-drone tour: 1 332 alarms); predicted along their references they are not, and they
    arrive."""
    from groundstation.events import SeparationAlarm
    from groundstation.references import Scenario

    sim = _hovering(2)
    a, b = sim.homes[0], sim.homes[1]
    mid = (a + b) / 2.0
    u = (b - a) / float(np.linalg.norm(b - a))
    goals = [mid - 0.225 * u, mid + 0.225 * u]
    t = sim.clock.now
    for i, (p, q) in enumerate(((a, goals[0]), (b, goals[1]))):
        sc = Scenario(((0.0, float(p[0]), float(p[1]), 1.0), (2.4, float(q[0]), float(q[1]), 1.0)), "minjerk")
        r = sim.request(t, i, "scenario", scenario=sc)
        assert r.ok, r.message
    closest = [9.0]
    sim.on_tick.append(lambda _t: closest.__setitem__(0, min(closest[0], float(
        np.linalg.norm(sim.positions()[0] - sim.positions()[1])))))
    sim.run_until(t + 5.0)
    assert [e for e in sim.events if isinstance(e, SeparationAlarm)] == []
    for i in range(2):
        assert float(np.linalg.norm(sim.positions()[i][:2] - goals[i][:2])) < 0.05
    assert closest[0] > 0.35, closest[0]
    # the same move planned 0.05 m closer (0.35 m: above the guard, inside the margin): refused
    sim2 = _hovering(2)
    sc = Scenario(((0.0, float(a[0]), float(a[1]), 1.0),
                   (1.6, float(mid[0] - 0.05 * u[0]), float(mid[1] - 0.05 * u[1]), 1.0)), "minjerk")
    r = sim2.request(sim2.clock.now, 0, "scenario", scenario=sc)
    assert r.ok, r.message  # f001 holds at b: 0.45 m from this goal
    sc = Scenario(((0.0, float(b[0]), float(b[1]), 1.0),
                   (1.6, float(mid[0] + 0.3 * u[0]), float(mid[1] + 0.3 * u[1]), 1.0)), "minjerk")
    r = sim2.request(sim2.clock.now, 1, "scenario", scenario=sc)
    assert not r.ok and "comes within 0.35 m" in r.message and "plan_margin 0.1 m" in r.message, r.message


def test_the_guard_predicts_along_the_reference() -> None:
    """The guard's prediction: a drone on its plan is predicted on its plan; one leaving it
    is predicted leaving it at its measured rate."""
    sim = _hovering(2)
    core = sim.core
    t = sim.clock.now
    ids, paths, ok = core._predicted(t)
    assert list(ok) == [True, True] and paths.shape == (2, 11, 3)
    # hovering at its target: predicted where it is
    for i in range(2):
        assert float(np.abs(paths[i] - paths[i, 0]).max()) < 0.05
    from groundstation.references import Scenario

    a = sim.homes[0]
    sc = Scenario(((0.0, float(a[0]), float(a[1]), 1.0), (4.0, float(a[0]) - 1.0, float(a[1]), 1.0)), "minjerk")
    assert sim.request(t, 0, "scenario", scenario=sc).ok
    sim.run_until(t + 1.5)
    now = sim.clock.now
    _, paths, _ = core._predicted(now)
    st = core.nodes[ids[0]].station
    r0, r1 = st.refs.at(now), st.refs.at(now + 1.0)
    here = paths[0, 0]
    # the predicted displacement over the horizon is the reference's (to the tracking-rate term)
    assert float(np.linalg.norm((paths[0, -1] - here) - (np.array(r1) - np.array(r0)))) < 0.05
