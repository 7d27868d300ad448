"""The real :class:`groundstation.daemon.Daemon` (not a copy of its logic) in virtual time,
with the emulator core as its drone (experiments.vdaemon): ten flights of the paper scenario
in ten simulated minutes, shutdown with a drone in the air, and remote bad input."""

from __future__ import annotations

import statistics
import time

from experiments.vdaemon import Step, VResult, fly_daemon, flight_iae, flights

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
    assert all(abs(v - med) < 0.3 * med for v in iae), iae


def test_shutdown_lands_a_flying_drone_before_the_daemon_exits():
    res = fly_daemon([Step(1.0, "takeoff")], 15.0, seed=4)
    assert res.stats["rc"] == 0 and not res.crashed
    assert res.drone_modes[-1][1] == "landed"
    assert res.stats["station_mode"] == "idle"
    assert res.t_end < 15.0 + 8.0  # within station.shutdown_timeout
