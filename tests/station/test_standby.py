"""The standby station (groundstation.standby): the mirrored state, its sealed wire form, the
restore, and the takeover with real processes (a SIGSTOPped active station, then resumed:
refused by the drone's epoch fence and stepping down)."""

from __future__ import annotations

import math
import signal
import time

import pytest

from groundstation.config import DroneConfig
from groundstation.references import Scenario
from groundstation.standby import (
    SEQ_JUMP,
    Follower,
    StateCodec,
    state_from_dict,
    state_to_dict,
)
from groundstation.station import DroneStation
from mambo import paper
from mambo.errors import AuthError, ProtocolError
from protocol.auth import CommandCodec
from protocol.messages import Command, DroneTelemetry, MocapFrame

KEY = bytes(range(32))
OTHER = bytes(range(1, 33))
T = paper.T_s_o


def _tel(mode: str, epoch: int = 0) -> DroneTelemetry:
    n = math.nan
    return DroneTelemetry(0.0, mode, 0.0, 0.0, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0,
                          {"codec_accepted": 100}, {}, epoch=epoch)


class _Sim:
    """Mocap of a drone that moves as a smooth, deterministic curve (the same frames go to
    every station fed with it)."""

    def __init__(self) -> None:
        self.seq = 0

    def frame(self, t: float) -> MocapFrame:
        self.seq += 1
        return MocapFrame(self.seq, t, 0.05 * math.sin(0.7 * t), 0.03 * math.cos(0.9 * t), 1.0,
                          1.0, 0.0, 0.0, 0.0)


def _flying(design, epoch: int = 7) -> tuple[DroneStation, _Sim, float]:
    s = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design, epoch=epoch)
    sim = _Sim()
    t = 0.0
    for _ in range(40):
        t += T
        s.on_mocap(t, sim.frame(t))
        s.on_drone_telemetry(t, _tel("idle"))
        s.tick(t)
    s.operator(t, "takeoff")
    for _ in range(60):
        t += T
        s.on_mocap(t, sim.frame(t))
        s.on_drone_telemetry(t, _tel("flight"))
        s.tick(t)
    assert s.mode == "flight"
    s.operator(t, "scenario", scenario=Scenario.paper(1.0))
    for _ in range(100):  # 3 s into the scenario: integrators and predictor are non-trivial
        t += T
        s.on_mocap(t, sim.frame(t))
        s.on_drone_telemetry(t, _tel("flight"))
        s.tick(t)
    return s, sim, t


def test_a_restored_station_flies_on_exactly_as_the_original(design):
    """Snapshot -> sealed bytes -> decoded -> restored into a fresh station: fed the same
    inputs, it sends the same commands as the original would (bit for bit), with its seq
    SEQ_JUMP ahead and the same session clock; integrators, predictor and scenario progress
    really were carried (a station that was not restored commands something else)."""
    a, sim, t = _flying(design)
    st = a.snapshot(t, "aaaa", a.epoch)
    enc, dec = StateCodec("1", KEY, counter0=5), StateCodec("1", KEY)
    st2 = dec.decode(enc.encode(st))
    assert st2 == st and state_from_dict(state_to_dict(st)) == st
    b = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design)
    fresh = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design)
    for s in (b, fresh):
        s.on_mocap(t, sim.frame(t) if s is b else MocapFrame(sim.seq, t, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0))
        s.on_drone_telemetry(t, _tel("flight"))
    b.restore(t, st2, 0.0, seq_jump=SEQ_JUMP)
    assert b.mode == "flight" and b.refs.playing == "paper" and b.seq == a.seq + SEQ_JUMP
    assert b.loop.integrators == a.loop.integrators != (0.0, 0.0)
    diffs = []
    for _ in range(60):
        t += T
        f = sim.frame(t)
        for s in (a, b):
            s.on_mocap(t, f)
            s.on_drone_telemetry(t, _tel("flight"))
        da, _ = a.tick(t)
        db, _ = b.tick(t)
        assert da is not None and db is not None
        assert (a.out.phi_r, a.out.theta_r, a.out.x_pred, a.refs.at(t)) == (b.out.phi_r, b.out.theta_r,
                                                                          b.out.x_pred, b.refs.at(t))
        diffs.append(abs(a.out.theta_r) + abs(a.out.phi_r))
    assert b.seq == a.seq + SEQ_JUMP
    assert math.isclose(b.t0, a.t0, abs_tol=1e-9)
    assert max(diffs) > 0.0


def test_an_old_snapshot_restarts_the_predictor_from_fresh_mocap(design):
    """A snapshot older than the stall bound restored into the station core alone
    (DroneStation.restore): the mode timer and scenario progress include its age, the
    predictor restarts at the fresh measurement (no jump), integrators kept. (The daemon's
    takeover, StationNode.restore, continues the predictor instead when it can: next test.)"""
    a, sim, t = _flying(design)
    st = a.snapshot(t, "aaaa", a.epoch)
    b = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design)
    t += 0.15
    f = sim.frame(t)
    b.on_mocap(t, f)
    b.on_drone_telemetry(t, _tel("flight"))
    b.restore(t, st, 0.15, seq_jump=SEQ_JUMP)
    assert math.isclose(b.refs.elapsed(t), a.refs.elapsed(t), abs_tol=1e-9)
    assert math.isclose(t - b.mode_since, t - a.mode_since, abs_tol=1e-9)
    b.tick(t)
    assert abs(b.out.x_pred - f.x) < 1e-9 and abs(b.out.y_pred - f.y) < 1e-9
    assert b.loop.integrators != (0.0, 0.0)


def _lost_run(a: DroneStation, sim: _Sim, t: float, n: int) -> tuple[float, list[MocapFrame]]:
    """The old station ticks on for ``n`` ticks with every command lost (its predictor then
    holds the last command sent, as the drone's jitter buffer does): the reference for what
    a takeover after ``n`` missed ticks should predict. Returns t and the frames fed."""
    def lost(*_a: object, **_k: object) -> bytes:
        raise ProtocolError("lost")

    a.codec.encode = lost  # type: ignore[method-assign]
    frames = []
    for _ in range(n):
        t += T
        f = sim.frame(t)
        frames.append(f)
        a.on_mocap(t, f)
        a.on_drone_telemetry(t, _tel("flight"))
        a.tick(t)
    return t, frames


def test_a_takeover_continues_the_predictor_over_the_missed_ticks(design):
    """The real takeover path (StationNode.restore, 4 ticks = 120 ms after the last
    sample): the mirrored predictor is continued over the 3 ticks nobody ran with the old
    station's last command held (what the drone did), not restarted at the measurement: its
    first prediction is the one the old station would have made with its commands lost (to
    the extrapolated measurement), the commands in flight included. Beyond REPLAY_MAX (the
    drone's watchdog levels it) or on stale mocap: the resync from fresh mocap as before."""
    from groundstation.config import HealthConfig
    from groundstation.node import REPLAY_MAX, StationNode

    a, sim, t0 = _flying(design)
    st = a.snapshot(t0, "aaaa", a.epoch)
    frames0 = [sim.frame(t0 - 0.3 + k * T) for k in range(10)]  # the standby's own mocap before
    t, frames = _lost_run(a, sim, t0, 4)
    late = [sim.frame(t0 + k * T) for k in range(1, round(REPLAY_MAX / T) + 2)]
    preds = {}
    for age, fresh in ((4 * T, True), (4 * T, False), (REPLAY_MAX + T, True)):
        b = StationNode(DroneConfig(), KEY, design, HealthConfig(), period=T)
        for f in frames0 + (late if age > REPLAY_MAX else frames if fresh else []):
            b.on_mocap(f.t, f)
            b.on_telemetry(f.t, _tel("flight"))
        now = t if age < REPLAY_MAX else late[-1].t
        b.restore(now, st, age, seq_jump=SEQ_JUMP)
        out = b.tick(now)
        assert out.command is not None
        preds[(round(age, 3), fresh)] = (b.station.out, b.station.filter.last)
    xp, yp = preds[(round(4 * T, 3), True)][0][2:]
    err = math.hypot(xp - a.out.x_pred, yp - a.out.y_pred)
    in_flight = math.hypot(a.out.x_pred - frames[-1].x, a.out.y_pred - frames[-1].y)
    assert err < 2e-4 and in_flight > 20 * err, (err, in_flight)
    o, g = preds[(round(REPLAY_MAX + T, 3), True)]  # resync: the predictor at the measurement
    assert abs(o.x_pred - g.x) < 1e-9 and abs(o.y_pred - g.y) < 1e-9
    o, g = preds[(round(4 * T, 3), False)]  # stale mocap: level hover until a fresh frame
    assert (o.phi_r, o.theta_r) == (0.0, 0.0)


def test_a_state_that_does_not_fit_is_refused_and_changes_nothing(design):
    a, _sim, t = _flying(design)
    st = a.snapshot(t, "aaaa", a.epoch)
    no_fsp = DroneStation(DroneConfig(n_tau=0), CommandCodec("1", KEY), design)
    with pytest.raises(ValueError, match="predictor x"):
        no_fsp.restore(t, st)
    assert no_fsp.mode == "idle" and no_fsp.seq == 0
    other = DroneStation(DroneConfig(id="2"), CommandCodec("2", KEY), design)
    with pytest.raises(ValueError, match="drone '1'"):
        other.restore(t, st)


def test_state_samples_are_authenticated_fresh_and_counted(design):
    """Only a sample sealed with this drone's key, in the state domain, newer than the last:
    another key, another drone, a replay, a flipped bit, garbage are refused and counted."""
    a, _sim, t = _flying(design)
    st = a.snapshot(t, "aaaa", a.epoch)
    good = StateCodec("1", KEY, counter0=100)
    dec = StateCodec("1", KEY)
    p1 = good.encode(st)
    assert dec.verify(p1) and dec.decode(p1) == st
    with pytest.raises(AuthError, match="replayed"):
        dec.decode(p1)
    forged = StateCodec("1", OTHER, counter0=500).encode(st)
    assert not dec.verify(forged)
    with pytest.raises(AuthError, match="bad MAC"):
        dec.decode(forged)
    p2 = bytearray(good.encode(st))
    p2[10] ^= 0x01
    with pytest.raises(AuthError, match="bad MAC"):
        dec.decode(bytes(p2))
    with pytest.raises(AuthError, match="bad MAC"):  # drone 2's codec, same key: the id is in the MAC
        StateCodec("2", KEY).decode(good.encode(st))
    for junk in (b"", b"x" * 5, b"\xff" * 20_000):
        with pytest.raises(ProtocolError):
            dec.decode(junk)
    # a command or a sealed telemetry sample is worthless here (other key domains)
    cmd = CommandCodec("1", KEY).encode(Command(1, 0.0, 0.0, 0.0, 1.0, 0))
    assert not dec.verify(cmd)
    s = dec.stats
    assert (s.accepted, s.replayed, s.bad_mac, s.malformed) == (1, 1, 2, 3)
    dec.decode(good.encode(st))  # a newer one after all that is accepted
    assert dec.stats.accepted == 2


def test_the_follower_takes_over_only_after_silence_and_never_for_its_own_samples(design):
    a, _sim, t = _flying(design)
    f = Follower("me", 0.1)
    assert not f.due(100.0)  # nobody flying: never
    assert not f.on_state(1.0, a.snapshot(t, "me", 3))
    assert not f.due(100.0) and f.ignored_own == 1
    assert f.on_state(1.0, a.snapshot(t, "them", 3))
    assert not f.due(1.09) and f.due(1.11) and f.epoch() == 3


def test_the_follower_holds_off_after_its_own_stall_and_after_stepping_down(design):
    """A station resumed from its own stall (or one that just stepped down) hears the active
    one's samples late, in a burst, then nothing while its receive threads catch up: it does
    not take over for FOLLOW_HOLDOFF (it did, 100 ms after stepping down, from a backlog
    sample, and the drone landed). A sample that arrives late counts as old as its session
    clock says (the smallest latency seen), so a restore's age is never too small."""
    from groundstation.standby import FOLLOW_HOLDOFF

    def first_due(f: Follower, t0: float, t1: float) -> float:
        """Look every tick (as the daemon does) from t0; the first time due, else inf."""
        n = 0
        while t0 + n * T <= t1:
            if f.due(t0 + n * T):
                return t0 + n * T
            n += 1
        return math.inf

    a, _sim, t = _flying(design)
    st = a.snapshot(t, "them", 3)
    f = Follower("me", 0.1)
    f.on_state(10.0, st)  # the latency reference: t_rx - t_send
    off = 10.0 - st.t_send
    assert math.isclose(first_due(f, 10.0, 11.0), 10.12)
    # a 2 s stall of ours: the backlog comes in late; the newest is 0.2 s old by its clock
    late = a.snapshot(t + 1.9, "them", 3)
    f.on_state(12.1, late)
    assert math.isclose(f.t_rx["1"], late.t_send + off) and math.isclose(f.silent(12.1), 0.2)
    due = first_due(f, 12.1, 14.0)  # our own stall: hold off, then nothing came: take over
    assert 12.1 + FOLLOW_HOLDOFF <= due < 12.1 + FOLLOW_HOLDOFF + 2 * T, due
    f.reset()  # stepped down / took over: hold off at the next look
    f.on_state(20.0, a.snapshot(t + 9.9, "them", 4))
    due = first_due(f, 20.03, 22.0)
    assert 20.03 + FOLLOW_HOLDOFF <= due < 20.03 + FOLLOW_HOLDOFF + 2 * T, due
    assert f.holdoffs == 2


def test_the_drone_plays_the_new_stations_first_command_on_time(design):
    """A takeover 120 ms after the last sample: the drone's jitter buffer (as the emulator
    runs it: tau = n_tau periods, hold on a missing command) holds the old station's last
    command over the gap and plays the new station's first command ~tau after it was sent,
    refusing none (the seq jump stays consistent with the send time: with a 1000-seq jump
    the first 9 were refused and it played ~395 ms after)."""
    from protocol.jitter_buffer import JitterBuffer

    cfg = DroneConfig()
    a, sim, t = _flying(design, epoch=7)
    drone, jb = CommandCodec("1", KEY), JitterBuffer(cfg.n_tau * T, T)
    for _ in range(20):
        t += T
        a.on_mocap(t, sim.frame(t))
        a.on_drone_telemetry(t, _tel("flight"))
        jb.push(t + 0.002, drone.decode(a.tick(t)[0]))
        jb.current(t + 0.002)
    st = a.snapshot(t, "aaaa", a.epoch)
    age = 4 * T
    b = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design, epoch=8)
    b.on_mocap(t + age, sim.frame(t + age))
    b.on_drone_telemetry(t + age, _tel("flight"))
    b.restore(t + age, st, age, seq_jump=SEQ_JUMP)
    t_first, first, applied = t + age, None, None
    for k in range(40):
        now = t_first + k * T
        if k:
            b.on_mocap(now, sim.frame(now))
            b.on_drone_telemetry(now, _tel("flight", epoch=8))
        cmd = drone.decode(b.tick(now)[0])
        first = first if first is not None else cmd.seq
        jb.push(now + 0.002, cmd)
        for i in range(6):  # the drone's 5 ms inner ticks
            sp = jb.current(now + 0.002 + 0.005 * i)
            if applied is None and sp.seq == first:
                applied = now + 0.002 + 0.005 * i
    assert jb.stats.rejected == 0 and jb.resyncs == 0
    assert applied is not None and applied - t_first < cfg.n_tau * T + 0.02, applied - t_first


def test_the_old_station_is_fenced_by_the_drone_and_steps_down(design):
    """Split brain in the cores: the restored station (a higher epoch) and the old one both
    send; the drone's decoder follows the higher epoch and refuses every command of the old
    one (counted as fenced); the old station, told by the drone's telemetry, steps down and
    sends nothing more."""
    a, sim, t = _flying(design, epoch=7)
    st = a.snapshot(t, "aaaa", a.epoch)
    b = DroneStation(DroneConfig(), CommandCodec("1", KEY, 2), design)
    b.on_mocap(t, sim.frame(t))
    b.on_drone_telemetry(t, _tel("flight"))
    b.restore(t, st, 0.0, seq_jump=SEQ_JUMP)
    b.epoch = 8
    drone = CommandCodec("1", KEY)
    accepted_new = refused_old = 0
    for i in range(30):
        t += T
        f = sim.frame(t)
        for s in (a, b):
            s.on_mocap(t, f)
            s.on_drone_telemetry(t, _tel("flight", epoch=drone.epoch if i > 5 else 7))
        for s, data in ((b, b.tick(t)[0]), (a, a.tick(t)[0])):
            if data is None:
                continue
            try:
                drone.decode(data)
                accepted_new += s is b
            except AuthError:
                refused_old += s is a
    assert drone.epoch == 8 and accepted_new == 30
    assert refused_old >= 5 and drone.stats.fenced == refused_old
    assert a.stepped_down == 8 and a.mode == "idle"


# -- real processes ---------------------------------------------------------------------------

from drone_emulator.config import EmulatorConfig  # noqa: E402
from experiments.soak import Rig  # noqa: E402


def _report(name: str, **kv: object) -> None:
    print(f"\nSTANDBY {name}: " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                           for k, v in kv.items()))


def _assert_before_the_watchdog(rig: Rig, fig: dict[str, float], t0: float, settle: float) -> None:
    """The takeover came before the drone's watchdog would act, as the drone itself saw it: the
    command in force never got older than the first tier's ``t_level`` (0.5 s: level and hold;
    ``t_level + t_land`` lands), measured on the drone's clock, and no telemetry sample of the
    window shows a tier. The wall-clock ``takeover_s`` (goal < 0.3 s, docs/faults.md) is only
    printed here; bench/takeover_series.py measures it."""
    t_level = EmulatorConfig().modes.t_level
    assert fig["command_age_s"] < t_level, fig  # nan (no drone sample with a command) fails too
    assert rig.failsafes(t0, t0 + settle) == {""}, rig.failsafes(t0, t0 + settle)


def _stall_takeover(rig: Rig, logs: dict[str, str]) -> tuple[float, float, float, dict[str, float]]:
    """Hover, SIGSTOP the active station, the standby takes over, SIGCONT: the old one steps
    down; (x, y, z) of the hover and the takeover figures."""
    ref = rig.takeoff()
    x, y, z = float(ref["x"]), float(ref["y"]), float(ref["z"])
    rig.pump(1.5)
    assert rig.log_events("standby", "standby station="), "the standby did not start as a standby"
    old = rig.active_station()
    new = "sb" if old == "gs" else "gs"
    steps0 = len(rig.log_events(logs[old], " stepped_down "))
    t0 = time.monotonic()
    rig.signal(old, signal.SIGSTOP)
    try:
        fig = rig.takeover(x, y, z, t0, settle=2.5)
        modes = [ln.get("mode") for t, src, ln in rig.samples if src == "drone" and t >= t0]
    finally:
        rig.signal(old, signal.SIGCONT)
    _report(f"SIGSTOP of the active station ({old})", **fig)
    assert rig.active_station() == new, "no takeover logged"
    assert fig["epoch_after"] > fig["epoch_before"] > 0, fig
    _assert_before_the_watchdog(rig, fig, t0, 2.5)
    # the goal is < 3 cm: 0.7-3.3 cm over 24 takeovers, 1.1-1.6 cm under a CPU hog on both
    # cores (docs/faults.md); before the predictor continued over the missed ticks and the
    # seq jump fit the drone's jitter buffer: 1.0-6.0 cm
    assert fig["deviation_m"] < 0.05, fig
    assert modes and all(m == "flight" for m in modes), sorted(set(modes))
    # the old station resumes: it steps down, the drone stays with the new one
    assert rig.wait(lambda: len(rig.log_events(logs[old], " stepped_down ")) > steps0, 10.0), \
        "the old station did not step down"
    rig.pump(1.0)
    d = rig.latest["drone"]
    assert d["mode"] == "flight" and int(d["epoch"]) >= int(fig["epoch_after"]), d
    # operator requests reach the active station only (a stepped-down one withdrew its
    # queryable; idle, it would refuse a go-to as not flying)
    code, rep = rig.ask("goto", {"x": x, "y": y, "z": z})
    assert code == 0, rep
    _report("old station resumed", fenced=d["link"].get("codec_fenced", 0),
            replayed=d["link"].get("codec_replayed"))
    assert rig.alive() == {"gs": True, "em": True, "sb": True}
    return x, y, z, fig


def test_standby_takes_over_a_stalled_station_and_the_old_one_steps_down(tmp_path):
    """Active station, standby, emulator as processes; hover. SIGSTOP the active one: the
    standby takes over (the drone follows its higher epoch) before the drone's 0.5 s
    watchdog, the drone flies on near its hover point, never in the watchdog's landing.
    SIGCONT the old one: it steps down (its log), the drone stays on the new epoch; operator
    requests now reach the new active station. (On a loaded host the active one may stall
    beyond takeover_after on its own: a real takeover too; the test stops whichever is
    active.)"""
    # as deployed (deploy/systemd: --realtime, the standby too): stock priority on a loaded
    # CI machine gave a 15 cm deviation once (takeover 0.19 s)
    with Rig(tmp_path / "rig", standby=True, realtime=True) as rig:
        _stall_takeover(rig, {"gs": "groundstation", "sb": "standby"})
        assert rig.land()


@pytest.mark.soak
def test_standby_kill_and_restart_mid_flight(tmp_path):
    """As above, then kill -9 of the new active station: the old one, a standby since it
    stepped down, takes over in turn; the killed one, restarted mid-flight, rejoins as a
    standby and only follows (~50 s: under the soak marker)."""
    logs = {"gs": "groundstation", "sb": "standby"}
    with Rig(tmp_path / "rig", standby=True, realtime=True) as rig:
        x, y, z, fig = _stall_takeover(rig, logs)
        rig.pump(0.5)
        killed = rig.active_station()
        t1 = time.monotonic()
        rig.kill(killed)
        fig2 = rig.takeover(x, y, z, t1, settle=2.5)
        _report(f"kill -9 of the active station ({killed})", **fig2)
        assert fig2["epoch_after"] > fig["epoch_after"], fig2
        _assert_before_the_watchdog(rig, fig2, t1, 2.5)
        assert fig2["deviation_m"] < 0.05, fig2
        assert rig.active_station() != killed
        assert rig.drone_mode() == "flight" and rig.station_mode() == "flight"
        # restarted mid-flight, the killed station rejoins as a standby: it follows, never flies
        n_sb = len(rig.log_events(logs[killed], "standby station="))
        if killed == "sb":
            rig.restart("sb")
        else:  # the first station, restarted as a standby this time
            rig.start_station(standby=True)
        assert rig.wait(lambda: len(rig.log_events(logs[killed], "standby station=")) > n_sb, 30.0)
        rig.pump(1.0)
        assert rig.drone_mode() == "flight" and int(rig.latest["drone"]["epoch"]) == int(fig2["epoch_after"])
        assert rig.land()


@pytest.mark.soak
def test_a_second_active_station_started_by_mistake_takes_nothing_over(tmp_path):
    """A second station started without --standby next to a flying one has a higher epoch
    (a later start) but flies nothing: the flying station does not step down for its state
    samples, the drone flies on with the first one."""
    import subprocess
    import sys

    from protocol.zenoh_transport import free_tcp_port

    # as deployed (--realtime; the second one too): at stock priority under a CPU hog on both
    # cores the flying station itself let the drone drift 44 cm while the second one started
    with Rig(tmp_path / "rig", realtime=True) as rig:
        ref = rig.takeoff()
        x, y, z = float(ref["x"]), float(ref["y"]), float(ref["z"])
        rig.pump(1.0)
        e0 = int(rig.latest["drone"]["epoch"])
        t0 = time.monotonic()
        second = subprocess.Popen(
            [sys.executable, "-m", "groundstation.cli", "run", "--config", str(rig.gs_cfg), "--listen",
             f"tcp/127.0.0.1:{free_tcp_port()}", "--connect", rig.ep, "--connect", rig.ep_drone, "--realtime"],
            env=rig.env, stdout=rig._log("second"), stderr=subprocess.STDOUT)
        try:
            assert rig.wait(lambda: bool(rig.log_events("second", " started ")), 60.0)  # start-up: slow under load
            rig.pump(3.0)
            assert not rig.log_events("groundstation", "stepped_down")
            assert rig.drone_mode() == "flight" and rig.station_mode() == "flight"
            assert int(rig.latest["drone"]["epoch"]) == e0
            dev = rig.deviation(x, y, z, t0)
            _report("a second active station started", worst_deviation_m=dev)
            assert dev < 0.05, dev
        finally:
            second.terminate()
            second.wait(15)
        assert rig.land()
