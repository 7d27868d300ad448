"""The real :class:`groundstation.daemon.Daemon` (not a copy of its logic) in virtual time,
with the emulator core as its drone (experiments.vdaemon): ten flights of the paper scenario
in ten simulated minutes, shutdown with a drone in the air, and scenario resolution in the shell."""

from __future__ import annotations

import statistics
import time

from experiments.vdaemon import Step, VResult, flight_iae, flights, fly_daemon

FLIGHTS = 10
PERIOD = 60.0


def _cycles(modes: list[tuple[float, str]]) -> int:
    seq = [m for _t, m in modes]
    return sum(1 for a, b, c, d in zip(seq, seq[1:], seq[2:], seq[3:], strict=False)
               if (a, b, c, d) == ("takeoff", "flight", "landing", "landed"))


def test_ten_minutes_of_flights_through_the_real_daemon():
    t0 = time.perf_counter()
    res: VResult = fly_daemon(flights(FLIGHTS, period=PERIOD), FLIGHTS * PERIOD, seed=3)
    wall = time.perf_counter() - t0
    print(f"\n{res.t_end:.0f} s simulated in {wall:.1f} s of wall time "
          f"({res.t_end / wall:.0f}x real time)")
    assert res.t_end >= 600.0
    # every scripted request was answered and accepted
    assert len(res.replies) == 4 * FLIGHTS
    assert all(rep.ok for _t, _op, rep in res.replies), [r.message for _t, _o, r in res.replies if not r.ok]
    # the drone flew and landed ten times, never crashed; the station ends idle
    assert not res.crashed
    assert _cycles(res.drone_modes) == FLIGHTS
    s = res.stats
    assert s["rc"] == 0 and s["station_mode"] == "idle"
    # the pacer ran every deadline of the virtual clock exactly on time
    assert s["pacer"]["ticks"] >= 20_000 and s["pacer"]["overruns"] == 0
    assert s["pacer"]["late_max_ms"] == 0.0
    assert s["work"]["work_max_ms"] == 0.0  # a tick takes no virtual time
    # nothing was malformed, nothing failed; every command the link delivered was applied
    assert (s["bad_mocap"], s["bad_telemetry"], s["bad_requests"], s["errors"], s["drone_rejected"]) == (0,) * 5
    jb, link = s["jitter_buffer"], s["link"]
    assert link["sent"] == s["sent"] and jb["received"] == link["delivered"]
    assert abs(jb["delay_ms_mean"] - 120.0) < 2.0  # tau = 4 x 30 ms, held by the jitter buffer
    # every flight tracked the paper scenario alike (same design, different noise)
    iae = []
    for i in range(FLIGHTS):
        a = 1.0 + i * PERIOD
        ix, iy = flight_iae(res, a + 3.0, a + 45.0)
        iae.append(ix + iy)
    med = statistics.median(iae)
    assert med < 7.0, iae  # no-FSP at n_tau = 4 oscillates at ~9 m s
    # no flight went wrong: none more than 30 % worse than the median. (The first flight is
    # consistently the best one, 3.2-4.2 m s against 5.0-5.9 for the nine after it, with or
    # without the station's mocap bridge; the bridge took it to 35 % below the median, which
    # the former two-sided check counted as a failure.)
    assert all(v < 1.3 * med for v in iae), iae
    assert min(iae) > 0.5 * med, iae


def test_shutdown_lands_a_flying_drone_before_the_daemon_exits():
    res = fly_daemon([Step(1.0, "takeoff")], 15.0, seed=4)
    assert res.stats["rc"] == 0 and not res.crashed
    assert res.drone_modes[-1][1] == "landed"
    assert res.stats["station_mode"] == "idle"
    assert res.t_end < 15.0 + 8.0  # within station.shutdown_timeout


def test_daemon_resolves_scenarios_in_the_shell(tmp_path):
    """Names come from the station's scenario_dir, points may travel in the request, and a
    refusal is a fixed message with a reason code (no path, no file contents)."""
    d = tmp_path / "scen"
    d.mkdir()
    (d / "square.csv").write_text("t,x,y\n0,0,0\n2,0.3,0\n4,0.3,0.3\n")
    (d / "broken.toml").write_text('kind = "zigzag"\n[[point]]\nt = 0\nx = 0\ny = 0\n')
    steps = [Step(1.0, "takeoff"), Step(4.0, "scenario", {"name": "square"}),
             Step(5.0, "scenario", {"name": "../../etc/passwd"}), Step(5.5, "scenario", {"name": "broken"}),
             Step(6.0, "scenario", {"points": [0.0, 0.0, 0.0, 1.0, 2.0, -0.2, 0.0, 1.0], "name": "inline"}),
             Step(10.0, "land")]
    res = fly_daemon(steps, 16.0, seed=5, station={"scenario_dir": str(d)})
    by_t = {round(t, 1): rep for t, _op, rep in res.replies}
    assert by_t[4.0].ok and by_t[4.0].data["name"] == "square"
    assert not by_t[5.0].ok and by_t[5.0].data["code"] == "bad_request"
    assert "plain name" in by_t[5.0].message and "passwd" not in by_t[5.0].message
    assert not by_t[5.5].ok and by_t[5.5].message == "scenario 'broken' cannot be used (see the ground-station log)"
    assert "zigzag" not in by_t[5.5].message
    assert by_t[6.0].ok and by_t[6.0].data["name"] == "inline"
    assert not res.crashed and res.drone_modes[-1][1] == "landed"
