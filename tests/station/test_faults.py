"""Faults as designed cases (docs/faults.md): stalls of the station (virtual time and real
processes), stalls of the emulator, mocap blackouts, kill -9 and restarts of either side, a
full disk for the recorder. Each test fails if the behaviour regresses; the real-process ones
have bounded time and generous bounds (a loaded machine runs them late, never wrong)."""

from __future__ import annotations

import math

import pytest

from experiments.vdaemon import Step, fly_daemon
from groundstation.config import DroneConfig
from groundstation.station import DroneStation
from mambo import paper
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame
from protocol.vocab import CommandFlags

KEY = bytes(range(32))
T = paper.T_s_o


# -- the station core after a gap in its ticks (virtual time) --------------------------------


def _after(res, t_from: float, t_to: float) -> list[int]:
    return [i for i, t in enumerate(res.trace["t"]) if t_from <= t <= t_to]


@pytest.mark.parametrize(("at", "gap", "scenario"), [(10.0, 2.0, False), (30.0, 2.0, True), (20.0, 1.2, True)])
def test_a_stalled_daemon_resumes_without_a_jump_and_without_landing(at, gap, scenario):
    """The real daemon in virtual time oversleeps ``gap`` s (SIGSTOP, a loaded host): it
    drains what queued, the predictor restarts from fresh mocap (no jump of the predicted
    position, no saturated command of the wrong sign) and the drone flies on."""
    steps = [Step(1.0, "takeoff"), Step(45.0, "land")]
    if scenario:
        steps.insert(1, Step(4.0, "scenario", {"name": "paper"}))
    res = fly_daemon(steps, 48.0, seed=2, gaps=[(at, gap)])
    tr = res.trace
    t_back = at + gap
    idx = _after(res, t_back, t_back + 0.5)
    assert idx, "no tick after the gap"
    for i in idx:  # the prediction starts at the measurement (the jump was ~1.4 m at t=32 s)
        assert abs(tr["x_pred"][i] - tr["x"][i]) < 0.05 and abs(tr["y_pred"][i] - tr["y"][i]) < 0.05, i
    tm = DroneConfig().tilt_max
    for i in idx:  # a saturated command pushes toward the reference (x'' = g theta, y'' = -g phi)
        ex, ey = tr["x_ref"][i] - tr["x"][i], tr["y_ref"][i] - tr["y"][i]
        if abs(tr["theta_r"][i]) >= tm - 1e-9 and abs(ex) > 0.02:
            assert math.copysign(1, tr["theta_r"][i]) == math.copysign(1, ex), (tr["t"][i], ex)
        if abs(tr["phi_r"][i]) >= tm - 1e-9 and abs(ey) > 0.02:
            assert math.copysign(1, tr["phi_r"][i]) == -math.copysign(1, ey), (tr["t"][i], ey)
    # the station kept flying (mode code 2 = flight) through the gap and after it
    assert all(tr["mode"][i] == 2.0 for i in _after(res, at - 1.0, t_back + 3.0))
    assert [m for _t, m in res.drone_modes][:3] == ["idle", "takeoff", "flight"]
    assert not any(m == "landing" and t < 45.0 for t, m in res.drone_modes)
    assert not res.crashed and res.stats["pacer"]["gaps"] == 1


def _tel(mode: str) -> DroneTelemetry:
    n = math.nan
    return DroneTelemetry(0.0, mode, 0.0, 0.0, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0,
                          {"codec_accepted": 100}, {})


class _Core:
    """A DroneStation in flight at 1 m with scripted mocap and drone telemetry."""

    def __init__(self, design) -> None:
        self.s = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
        self.t, self.seq = 0.0, 0
        self.tick(1.0)
        self.s.operator(self.t, "takeoff")
        self.tick(2.0, "flight")
        assert self.s.mode == "flight"

    def frame(self) -> None:
        self.seq += 1
        self.s.on_mocap(self.t, MocapFrame(self.seq, self.t, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0))

    def tick(self, seconds: float, mode: str = "idle", mocap: bool = True) -> None:
        end = self.t + seconds
        while self.t < end - 1e-9:
            self.t += T
            if mocap:
                self.frame()
            self.s.on_drone_telemetry(self.t, _tel(mode))
            self.s.tick(self.t)


def test_the_core_holds_when_mocap_is_back_within_the_hold_tier(design):
    """The first tick after a 2 s gap may come before any fresh input (receive threads not
    yet through their backlog): the core holds the drone rather than landing it, and flies
    on once fresh mocap is back (within ``stale_land`` of the resume)."""
    c = _Core(design)
    c.t += 2.0  # no tick, no input for 2 s
    c.s.tick(c.t)  # mocap 2 s old (tier land), drone telemetry 2 s old: not our drone's fault
    assert c.s.mode == "flight" and c.s.gaps == 1
    assert c.s.flags & CommandFlags.HOLD  # level hover until fresh mocap
    c.t += 0.1
    c.tick(1.0, "flight")
    assert c.s.mode == "flight"
    assert abs(c.s.out.phi_r) < 0.05 and abs(c.s.out.theta_r) < 0.05


def test_the_core_holds_while_inputs_are_late_after_its_stall_then_flies_on(design):
    """After a 2 s gap zenoh may deliver nothing for ~1 s more (seen with real processes):
    within ``stale_land`` of the resume the core holds (HOLD), and flies on when mocap is
    back."""
    c = _Core(design)
    c.t += 2.0
    c.s.tick(c.t)
    c.tick(1.0, "flight", mocap=False)  # no mocap, and no telemetry either would be alike
    assert c.s.mode == "flight" and c.s.flags & CommandFlags.HOLD
    c.tick(1.0, "flight")
    assert c.s.mode == "flight" and not c.s.flags & CommandFlags.HOLD


def test_the_core_lands_when_mocap_stays_stale_after_the_grace(design):
    c = _Core(design)
    c.t += 2.0
    c.s.tick(c.t)
    assert c.s.mode == "flight"
    c.tick(1.2, "flight", mocap=False)  # within the grace (stale_land after the resume)
    assert c.s.mode == "flight"
    c.tick(0.5, "flight", mocap=False)  # still nothing 1.7 s after: a real loss, landing
    assert c.s.mode == "landing" and c.s.reason == "mocap lost"


def test_the_core_restarts_its_predictor_when_mocap_returns_after_a_level_hover(design):
    """Mocap silent for 0.4 s (past ``stale_hold``: a level hover, HOLD) while the drone
    moved 6 cm (an emulator stall, a blackout): when frames return, the predictor and the
    derivative memory restart at the fresh measurement, as after a stall of the station
    itself. Before: the frozen-then-jumping position went through the predictor's filter
    and the derivative: x_pred swung 10-15 cm beyond the drone and the station sent ~4
    saturated ticks of each sign (real processes, SIGSTOP of the emulator 0.4 s)."""
    c = _Core(design)
    c.tick(0.4, "flight", mocap=False)
    assert c.s.flags & CommandFlags.HOLD and c.s.tier == "level"
    x0 = 0.06  # where the drone is now, moving back at 0.1 m/s
    tm = DroneConfig().tilt_max
    worst = 0.0
    for k in range(20):
        c.t += T
        c.seq += 1
        x = x0 - 0.1 * k * T
        c.s.on_mocap(c.t, MocapFrame(c.seq, c.t, x, -x, 1.0, 1.0, 0.0, 0.0, 0.0))
        c.s.on_drone_telemetry(c.t, _tel("flight"))
        c.s.tick(c.t)
        o = c.s.out
        worst = max(worst, abs(o.x_pred - x), abs(o.y_pred + x))
        # x'' = g theta, y'' = -g phi: never saturated away from the hover point (0, 0)
        assert not (abs(o.theta_r) >= tm - 1e-9 and o.theta_r * x > 0), (k, o)
        assert not (abs(o.phi_r) >= tm - 1e-9 and o.phi_r * x > 0), (k, o)  # y = -x
    assert c.s.mode == "flight" and not c.s.flags & CommandFlags.HOLD
    assert worst < 0.04, worst


# -- real processes ---------------------------------------------------------------------------

import os  # noqa: E402
import signal  # noqa: E402
import time  # noqa: E402

from experiments.soak import Rig  # noqa: E402


def _hover(rig: Rig) -> tuple[float, float, float]:
    ref = rig.takeoff()
    rig.pump(2.0)  # settle
    return float(ref["x"]), float(ref["y"]), float(ref["z"])


def _report(name: str, **kv: object) -> None:
    print(f"\nFAULT {name}: " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                         for k, v in kv.items()))


def _settle(rig: Rig, x: float, y: float, z: float, band: float = 0.03, timeout: float = 8.0) -> None:
    """Wait (bounded) until the drone is back within ``band`` of its hover point."""
    def near() -> bool:
        d = rig.latest.get("drone", {})
        return d.get("x") is not None and math.dist((x, y, z), (float(d["x"]), float(d["y"]), float(d["z"]))) < band

    rig.wait(near, timeout)


@pytest.fixture
def rig(tmp_path):
    # as deployed (deploy/systemd: --realtime): under a CPU hog on both cores a stock-priority
    # station resumed from a 2 s SIGSTOP too late for the drone's 2.5 s watchdog landing
    r = Rig(tmp_path / "rig", record=True, record_path="/dev/full/flight.mcap", realtime=True)
    r.start()
    try:
        yield r
    finally:
        r.close()


STALLS = (("gs", 0.4, 0.15), ("gs", 1.2, 0.30), ("gs", 2.0, 0.30), ("em", 0.4, 0.15))
"""(who, seconds of SIGSTOP, worst deviation allowed (m)): the station for 0.4 / 1.2 / 2 s
(observed over the CI runs of this session: 1.2 s 4.8-19.6 cm, 2 s 4.6-20.6 cm; the
original failure was a 1.45 m excursion or a landing: the bound separates those)
(its drone's watchdog levels from 0.5 s), the emulator within its catch-up bound (CATCHUP_MAX)
(a 1 s emulator stall: :func:`test_emulator_stall_of_one_second_is_caught_up`)."""


def test_stalls_and_blackouts_in_one_flight(rig):
    """SIGSTOP of the station (0.4, 1.2, 2 s) and of the emulator (0.4 s), mocap
    blackouts of 0.2 and 1 s mid-hover: the drone flies on near its hover point and the
    station never lands it; then a 5 s blackout: the station lands it (mocap lost). The
    recording could not be opened (a full/unusable disk): the station flies anyway and says
    so. Recovered: seconds from the fault until the true position is back within 2 cm of the
    hover point after its worst deviation (figures for docs/faults.md, not asserted)."""
    x, y, z = _hover(rig)
    st = rig.status()
    assert st["mode"] == "flight" and st.get("recording_error"), st
    for who, secs, dev_max in STALLS:
        t0 = time.monotonic()
        rig.stall(who, secs)
        rig.pump(4.0)
        dev = rig.deviation(x, y, z, t0)
        att = rig.attitude_error(t0)
        rec = rig.recovered(x, y, z, t0, 0.02)
        _report(f"SIGSTOP {who} {secs} s", worst_deviation_m=dev, attitude_est_error_deg=att, recovered_s=rec,
                skipped_ticks=rig.latest.get("drone", {}).get("skipped_ticks"))
        _settle(rig, x, y, z)  # the next fault starts from the hover point, not from this one's residue
        assert rig.alive() == {"gs": True, "em": True}
        assert rig.drone_mode() == "flight" and rig.station_mode() == "flight", (who, rig.status())
        assert dev < dev_max, (who, dev)
        assert att < 5.0, (who, att)
    st = rig.status()
    assert st["stalls"] >= 1 and st["mode"] == "flight", st
    for secs, dev_max in ((0.2, 0.15), (1.0, 0.45)):  # level hover from 0.25 s: it drifts
        t0 = time.monotonic()
        rig.signal("em", signal.SIGUSR1)
        rig.pump(secs)
        rig.signal("em", signal.SIGUSR2)
        rig.pump(3.0)
        dev = rig.deviation(x, y, z, t0)
        _report(f"mocap blackout {secs} s", worst_deviation_m=dev, recovered_s=rig.recovered(x, y, z, t0, 0.02))
        assert rig.station_mode() == "flight" and rig.drone_mode() == "flight", secs
        assert dev < dev_max, (secs, dev)
    t0 = time.monotonic()
    rig.signal("em", signal.SIGUSR1)
    assert rig.wait(lambda: rig.station_mode() in ("landing", "idle"), 10.0)
    assert rig.wait(lambda: rig.drone_mode() == "landed", 30.0), rig.drone_mode()
    rig.signal("em", signal.SIGUSR2)
    st = rig.status()
    _report("mocap blackout 5 s", landed_after_s=time.monotonic() - t0, failure=st.get("failure"))
    assert st.get("failure") == "mocap lost", st


@pytest.mark.soak
def test_emulator_stall_of_one_second_is_caught_up(rig):
    """SIGSTOP of the emulator for 1 s: within its catch-up bound (CATCHUP_MAX = 5 s) every
    missed 5 ms tick is run in order after SIGCONT (closed loop on the drone's own estimator,
    the commands that arrived meanwhile handed over late), as for a real drone whose firmware
    kept running while its host stalled. Asserted: nothing skipped, both processes live on,
    the drone still flies and lands. (With the former 0.5 s bound the first half was
    integrated open loop: 20-58 cm and one fly-away crash in 5 runs, docs/faults.md.) Under
    the soak marker: a 1 s stall on a loaded CI machine is long."""
    x, y, z = _hover(rig)
    t0 = time.monotonic()
    rig.stall("em", 1.0)
    rig.pump(4.0)
    d = rig.latest.get("drone", {})
    dev = rig.deviation(x, y, z, t0)
    _report("SIGSTOP em 1.0 s", worst_deviation_m=dev,
            attitude_est_error_deg=rig.attitude_error(t0), recovered_s=rig.recovered(x, y, z, t0, 0.02),
            caught_up_ticks=d.get("catchup_ticks"), skipped_ticks=d.get("skipped_ticks"), drone=d.get("mode"))
    assert int(d.get("skipped_ticks") or 0) == 0, d.get("skipped_ticks")
    assert int(d.get("catchup_ticks") or 0) >= 150, d.get("catchup_ticks")
    assert rig.alive() == {"gs": True, "em": True}
    assert rig.drone_mode() == "flight" and rig.station_mode() == "flight", (rig.drone_mode(), rig.station_mode())
    assert dev < 0.5, dev  # generous: the figure goes to docs/faults.md
    assert rig.land()


@pytest.mark.soak
def test_longer_emulator_stalls_and_a_2_s_blackout(rig):
    """The rest of issue 13.7's list: SIGSTOP of the emulator for 1.2 s (its mocap and
    telemetry stop too, within ``stale_land``: the station holds, the drone flies on) and
    for 2 s (past ``stale_land``: the station lands it, "mocap lost", and the caught-up
    drone lands without crashing); then a 2 s mocap blackout: the station lands it at
    1.5 s and the frames returning at 2 s do not resume the flight (the landing goes on)."""
    x, y, z = _hover(rig)
    t0 = time.monotonic()
    rig.stall("em", 1.2)
    rig.pump(4.0)
    dev = rig.deviation(x, y, z, t0)
    _report("SIGSTOP em 1.2 s", worst_deviation_m=dev, recovered_s=rig.recovered(x, y, z, t0, 0.02),
            skipped_ticks=rig.latest.get("drone", {}).get("skipped_ticks"))
    assert rig.drone_mode() == "flight" and rig.station_mode() == "flight", (rig.drone_mode(), rig.status())
    assert dev < 0.5, dev
    _settle(rig, x, y, z)
    t0 = time.monotonic()
    rig.stall("em", 2.0)
    assert rig.wait(lambda: rig.drone_mode() == "landed", 30.0), rig.drone_mode()
    st = rig.status()
    d = rig.latest.get("drone", {})
    _report("SIGSTOP em 2 s", landed_after_s=time.monotonic() - t0, failure=st.get("failure"),
            crashed=d.get("crashed"), worst_xy_deviation_m=rig.deviation(x, y, z, t0))
    assert st.get("failure") == "mocap lost", st
    assert not d.get("crashed"), d
    assert rig.alive() == {"gs": True, "em": True}
    x, y, z = _hover(rig)
    t0 = time.monotonic()
    rig.signal("em", signal.SIGUSR1)
    assert rig.wait(lambda: rig.station_mode() in ("landing", "idle"), 5.0), rig.station_mode()
    rig.pump(max(0.0, t0 + 2.0 - time.monotonic()))
    rig.signal("em", signal.SIGUSR2)
    modes = set()
    end = time.monotonic() + 30.0
    while time.monotonic() < end and rig.drone_mode() != "landed":
        rig.pump(0.1)
        modes.add(rig.station_mode())
    d = rig.latest.get("drone", {})
    st = rig.status()
    _report("mocap blackout 2 s", landed_after_s=time.monotonic() - t0, failure=st.get("failure"),
            station_modes=sorted(modes))
    assert rig.drone_mode() == "landed" and not d.get("crashed"), d
    assert "flight" not in modes and "takeoff" not in modes, modes
    assert st.get("failure") == "mocap lost", st


def test_kill_and_restart_either_side_mid_flight(rig):
    """kill -9 of the station mid-hover: the drone's own watchdog levels and lands it; a
    restarted station refuses a take-off while the drone lands (one truth), flies it again
    once landed. kill -9 of the emulator: the station lands (silent drone) and goes idle; a
    restarted emulator flies again."""
    x, y, z = _hover(rig)
    t0 = time.monotonic()
    rig.kill("gs")
    rig.restart("gs")
    assert rig.wait(lambda: rig.drone_mode() == "landing", 15.0), rig.drone_mode()
    code, rep = rig.ask("takeoff", timeout=5.0)
    # retry while the restarted station is not up yet or has no mocap yet (both refusals)
    while (code != 0 and any(w in str(getattr(rep, "message", rep))
                             for w in ("no ground station", "no fresh mocap", "no telemetry from drone"))
           and time.monotonic() - t0 < 30):
        rig.pump(0.5)
        if rig.drone_mode() != "landing":
            break
        code, rep = rig.ask("takeoff", timeout=5.0)
    if code == 0:
        # accepted: the station saw the drone landed, or still flying in its watchdog's level
        # tier (the station's view of the drone is a tick or two older than the rig's, which
        # may already say "landing": both seen in CI). Either way the drone's own landing must
        # run to its touchdown: its mode stream never goes from landing back up.
        assert rig.land()
        modes = [str(ln.get("mode")) for ln in rig.drone_window(t0, time.monotonic())]
        runs = [m for i, m in enumerate(modes) if i == 0 or m != modes[i - 1]]
        ups = {("landing", "takeoff"), ("landing", "flight")}
        assert "landing" in runs and not ups & set(zip(runs[:-1], runs[1:], strict=True)), runs
    elif rig.drone_mode() == "landing":
        assert "wait until it reports landed" in rep.message, rep
    assert rig.wait(lambda: rig.drone_mode() == "landed", 30.0), rig.drone_mode()
    dev = rig.deviation(x, y, z, t0)
    _report("kill -9 station + restart", landed_after_s=time.monotonic() - t0, worst_xy_deviation_m=dev)
    x, y, z = _hover(rig)  # the restarted station flies it again
    t0 = time.monotonic()
    rig.kill("em")
    assert rig.wait(lambda: rig.station_mode() in ("landing", "idle"), 10.0), rig.station_mode()
    t_react = time.monotonic() - t0
    st = rig.status()
    assert "no drone telemetry" in str(st.get("reason")) or "mocap" in str(st.get("reason")), st
    rig.restart("em")
    assert rig.wait(lambda: rig.drone_mode() == "idle", 30.0)
    assert rig.wait(lambda: rig.station_mode() == "idle", 30.0), rig.station_mode()
    _report("kill -9 emulator + restart", station_reacted_s=t_react, reason=st.get("reason"))
    _hover(rig)
    assert rig.land()


def test_recorder_survives_a_full_disk(tmp_path):
    """ENOSPC in the middle of a recording: counted, the recorder never raises."""
    from groundstation.recording import Recorder

    r = Recorder(tmp_path / "x.mcap", drones=["1"])
    full = os.open("/dev/full", os.O_WRONLY)
    try:
        os.dup2(full, r._file._fd)  # the disk is full from now on
        for i in range(20_000):
            r.write("/mambo/1/station", i * 0.03, {"x": 1.0, "mode": "flight"})
        time.sleep(1.5)
        r.write("/mambo/1/station", 700.0, {"x": 1.0})
        r.close()
    finally:
        os.close(full)
    assert r.write_errors >= 1 and isinstance(r.error, OSError) and r.error.errno == 28
