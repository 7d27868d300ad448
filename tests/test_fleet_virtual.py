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
