"""Regression tests of the ground-station review: overflow-safe mocap gate and per-drone
isolation in the daemon, seq continuity across restarts, tilt_max vs the wire limit and a
failed encode, the per-channel inner-loop-aware Smith predictor, the gate lock-up on a
far-future timestamp, the session-relative t_send, the operator seq, unreadable scenario
files, and the tau mismatch health warning."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from groundstation.commands.operator import next_operator_seq
from groundstation.config import DroneConfig, HealthConfig, StationConfig
from groundstation.events import MocapIngestFailed
from groundstation.health import Health
from groundstation.mocap_filter import MocapFilter
from groundstation.outer_loop import OuterLoop
from groundstation.references import MAX_FILE_BYTES, Scenario
from groundstation.station import DroneStation, fsp_designs, inner_design
from mambo import paper
from mambo.design.inner_lqr import lifted_channel
from mambo.design.outer_lqr import design_outer
from mambo.design.smith_predictor import design_fsp, for_y_channel
from mambo.errors import AuthError, ConfigError, ProtocolError
from protocol.messages import (
    ANGLE_MAX,
    CommandCodec,
    MocapFrame,
    OperatorCodec,
    OperatorRequest,
    initial_seq,
)

KEY = bytes(range(32))
T = paper.T_s_o


@pytest.fixture(scope="module")
def design():
    return design_outer()


def frame(seq: int, t: float, x=0.0, y=0.0, z=1.0, qx=0.0) -> MocapFrame:
    return MocapFrame(seq, t, x, y, z, 1.0, qx, 0.0, 0.0)


def fly(st: DroneStation, rx: CommandCodec | None = None, t: float = 0.0, n: int = 40):
    """Fresh mocap at (0, 0, 1), take off, n ticks; returns (t, seq of mocap, commands)."""
    seq = 0
    for i in range(120):
        st.on_mocap(t + i / 120, frame(seq, t + i / 120))
        seq += 1
    t += 1.0
    st.operator(t, "takeoff")
    cmds = []
    for _ in range(n):
        for j in range(4):
            st.on_mocap(t + j * T / 4, frame(seq, t + j * T / 4))
            seq += 1
        t += T
        data, _tel = st.tick(t)
        assert data is not None
        if rx is not None:
            cmds.append(rx.decode(data))
    return t, seq, cmds


# ------------------------------------------------------------------- 1. overflow / isolation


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


def test_on_mocap_counts_anything_that_raises(design):
    st = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
    assert not st.on_mocap(0.0, frame(0, 0.0, x=1e200, qx=-1e192))

    class Evil:
        valid = True
        t = 0.0
        y = z = 0.0

        @property
        def x(self):
            raise OverflowError("boom")

    assert not st.on_mocap(0.01, Evil())
    assert not st.on_mocap(0.02, Evil())
    assert st.mocap_errors == 2 and st.filter.rejected == 3
    assert [e for e in st.events if isinstance(e, MocapIngestFailed)] == [
        MocapIngestFailed(0.01, "1", "OverflowError: boom")]
    assert st.on_mocap(0.03, frame(1, 0.03))


class _FixedClock:
    def __init__(self, t: float) -> None:
        self.t = t

    def now(self) -> float:
        return self.t

    async def sleep_until(self, t: float) -> None:
        self.t = max(self.t, t)


def test_daemon_isolates_a_failing_drone(monkeypatch, caplog):
    """The real Daemon on a memory transport: one drone's bad sample is counted, another
    drone whose tick raises lands, is logged once, and the first one keeps flying."""
    from groundstation.daemon import Daemon
    from groundstation.transport import MemoryStationTransport
    from protocol.messages import encode_message

    cfg = StationConfig.from_dict({"station": {"status_every": 0.0}, "drones": {
        "a": {"key": KEY.hex()}, "b": {"key": KEY.hex()}}})
    tr = MemoryStationTransport()
    d = Daemon(cfg, transport=tr, clock=_FixedClock(100.0), handle_signals=False)
    d._open()
    t = 100.0
    for node in d.nodes.values():
        fly(node.station, t=t, n=5)
        node.station.take_events()
    t += 1.0 + 5 * T
    a, b = d.nodes["a"], d.nodes["b"]

    # drone a: a frame whose ingest raises (not a ProtocolError) among good ones
    calls = {"n": 0}
    real = a.station.on_mocap

    def flaky(now, f):
        calls["n"] += 1
        if calls["n"] == 2:
            raise OverflowError("x**2")
        return real(now, f)

    monkeypatch.setattr(a.station, "on_mocap", flaky)
    # drone b: its tick raises every time
    monkeypatch.setattr(b.station, "tick", lambda now, late=0.0: (_ for _ in ()).throw(RuntimeError("bug")))
    for i in range(12):  # good frames for both
        for did in ("a", "b"):
            tr.push_mocap(did, t + i * T, encode_message(frame(1000 + i, t + i * T)))
    with caplog.at_level("ERROR", logger="groundstation"):
        for k in range(20):
            d.tick(t + k * T, 0.0)

    def sent(did: str) -> list[bytes]:
        return [p for kind, p in tr.sent[did] if kind == "cmd"]

    # a: one bad sample counted, every tick still sent a command, still flying
    assert a.errors == 1 and a.bad_mocap == 1
    assert len(sent("a")) == 20 and a.station.mode == "flight"
    # b: every tick failed, counted, logged once, its station went to landing
    assert b.errors == 20 and sent("b") == []
    assert b.station.mode == "landing" and "internal error" in b.station.reason
    errs = [r for r in caplog.records if getattr(r, "event", "") == "drone_error"]
    assert [r.fields["drone"] for r in errs] == ["a", "b"]


# ------------------------------------------------------------------- 2. seq across restarts


def test_restarted_station_is_accepted_by_the_drone(design):
    """The drone's decoder saw the old station's stream; a station restarted 5 s later with
    initial_seq(wall time) is accepted at once; one restarted at seq 0 is rejected."""
    drone = CommandCodec("1", KEY)
    w0 = 1_765_000_000.0
    old = DroneStation(DroneConfig(), CommandCodec("1", KEY), design, initial_seq=initial_seq(w0))
    _t, _s, cmds = fly(old, drone, n=200)
    assert [c.seq for c in cmds] == list(range(initial_seq(w0) + 1, initial_seq(w0) + 201))
    w1 = w0 + 200 * T + 5.0
    new = DroneStation(DroneConfig(), CommandCodec("1", KEY), design, initial_seq=initial_seq(w1))
    _t, _s, cmds2 = fly(new, drone, n=10)
    assert all(c.seq > cmds[-1].seq for c in cmds2) and drone.stats.replayed == 0
    naive = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)  # seq from 0
    with pytest.raises(AuthError, match="replayed or too old"):
        fly(naive, drone, n=1)


def test_daemon_uses_wall_clock_seq_and_session_clock():
    import time

    from groundstation.daemon import Daemon

    cfg = StationConfig.from_dict({"drones": {"1": {"key": KEY.hex()}}})
    w = time.time()
    d = Daemon(cfg)
    st = d.nodes["1"].station
    assert initial_seq(w) <= st.seq <= initial_seq(time.time())
    assert st.t0 == d.started


# ------------------------------------------------------------------- 3. tilt_max / encode


def test_tilt_max_limited_to_the_wire_limit():
    StationConfig.from_dict({"drones": {"1": {"tilt_max": ANGLE_MAX}}})
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"drones": {"1": {"tilt_max": 0.55}}})
    assert ei.value.key == "drones.1.tilt_max" and "0.5" in str(ei.value)


class _FailingCodec(CommandCodec):
    fail_at: set[int] = set()

    def __init__(self, *a, **kw) -> None:
        super().__init__(*a, **kw)
        self.calls = 0

    def encode(self, cmd):
        self.calls += 1
        if self.calls in self.fail_at:
            raise ProtocolError("phi_r: |0.6| > 0.5 rad")
        return super().encode(cmd)


def test_failed_encode_does_not_desynchronize_the_predictor(design):
    codec = _FailingCodec("1", KEY)
    st = DroneStation(DroneConfig(n_tau=4), codec, design)
    rx = CommandCodec("1", KEY)
    fly(st, rx, n=10)
    st.operator(10.0, "goto", {"x": 0.5, "y": 0.0})
    t = 10.0
    u_before = st.loop._fx._u
    seq_before = st.seq
    codec.fail_at = {codec.calls + 1}
    data, tel = st.tick(t + T, frame(10_000, t + T))
    assert data is None and st.encode_errors == 1
    assert st.loop._fx._u == u_before and st.seq == seq_before  # nothing recorded, no seq used
    data, tel = st.tick(t + 2 * T, frame(10_001, t + 2 * T))
    assert rx.decode(data).seq == seq_before + 1


class _DelayedDI:
    """ZOH double integrator with a d-sample input delay; holds the last command when one
    is missing (the drone's jitter buffer, on_missing = "hold")."""

    def __init__(self, d: int) -> None:
        self.x = self.vx = 0.0
        self.buf = [0.0] * d
        self.u = 0.0

    def step(self, u: float | None) -> None:
        self.buf.append(u)
        v = self.buf.pop(0)
        if v is not None:
            self.u = v
        a = paper.g * self.u
        self.x += T * self.vx + 0.5 * T * T * a
        self.vx += T * a


def test_commit_after_send_keeps_the_prediction_exact(design):
    """A command that is never sent (failed encode): with commit-after-send the predictor
    assumes the held command, exactly what the drone applies: x_pred[k] == x[k + d]."""
    d = 4
    for commit_unsent, exact in ((False, True), (True, False)):
        loop = OuterLoop(design, design_fsp(d, 0.7), tilt_max=0.3)
        plant = _DelayedDI(d)
        xs, preds = [], []
        for k in range(300):
            out = loop.step(plant.x, 0.0, 0.5, 0.0, commit=False)
            sent = k not in (40, 41, 90)
            if sent or commit_unsent:
                loop.sent(out.phi_r, out.theta_r)
            xs.append(plant.x)
            preds.append(out.x_pred)
            plant.step(out.theta_r if sent else None)
        err = max(abs(preds[k] - xs[k + d]) for k in range(295))
        assert (err < 1e-9) == exact, (commit_unsent, err)


# ------------------------------------------------------------------- 4. per-channel FSP


class _Lifted:
    """Exact lifted channel (inner loop closed, lifted to T_s^o) with a d-sample input delay."""

    def __init__(self, abc, d: int) -> None:
        self.A, self.B, self.C = abc
        self.s = np.zeros((4, 1))
        self.buf = [0.0] * d

    @property
    def pos(self) -> float:
        return float((self.C @ self.s)[0, 0])

    def step(self, u: float) -> None:
        self.buf.append(u)
        self.s = self.A @ self.s + self.B * self.buf.pop(0)


def _refs(k: int) -> tuple[float, float]:
    t = k * T
    return (-0.8 if t >= 1.0 else 0.0), (-0.5 if t >= 6.0 else 0.0)


def _run(loop: OuterLoop, inner, d: int, n: int):
    px, py = _Lifted(lifted_channel(inner, "x", T), d), _Lifted(lifted_channel(inner, "y", T), d)
    xs, ys, outs = [], [], []
    for k in range(n):
        out = loop.step(px.pos, py.pos, *_refs(k))
        xs.append(px.pos)
        ys.append(py.pos)
        outs.append(out)
        px.step(out.theta_r)
        py.step(out.phi_r)
    return xs, ys, outs


@pytest.mark.parametrize("scale", [1.0, 100.0])
def test_inner_loop_fsp_smith_principle_on_both_channels(design, scale):
    d, n = 4, 500
    cfg = DroneConfig().replace(n_tau=d, fsp_model="inner_loop", inner_attitude_weight_scale=scale)
    fx, fy = fsp_designs(cfg, T)
    assert fx.nominal.gain_sign == 1 and fy.nominal.gain_sign == -1
    inner = inner_design(scale)
    x0, y0, o0 = _run(OuterLoop(design, tilt_max=0.1), inner, 0, n)
    xd, yd, od = _run(OuterLoop(design, fx, tilt_max=0.1, fsp_y=fy), inner, d, n + d)
    # Smith principle: the prediction is the undelayed closed-loop position, on x and y
    assert max(abs(od[k].x_pred - x0[k]) for k in range(n)) < 1e-6
    assert max(abs(od[k].y_pred - y0[k]) for k in range(n)) < 1e-6
    assert max(abs(xd[k + d] - x0[k]) + abs(yd[k + d] - y0[k]) for k in range(n)) < 1e-6
    assert min(y0) < -0.4 and min(x0) < -0.7  # both channels really moved
    # the station builds the same loop from its config ("auto")
    st = DroneStation(cfg, CommandCodec("1", KEY), design)
    assert isinstance(st.fsp, tuple) and st.fsp[1].S_num == fy.S_num


def test_outer_loop_fsp_y_and_station_fsp_forms(design):
    fx = design_fsp(4, 0.7)
    with pytest.raises(ValueError, match="gain_sign -1"):
        OuterLoop(design, fx, tilt_max=0.1, fsp_y=fx)
    with pytest.raises(ValueError, match="needs fsp"):
        OuterLoop(design, None, tilt_max=0.1, fsp_y=for_y_channel(fx))
    with pytest.raises(ValueError, match="d=8"):
        OuterLoop(design, fx, tilt_max=0.1, fsp_y=for_y_channel(design_fsp(8, 0.9)))
    # one design (mirrored for y), a pair, None, auto: same default predictor as before
    c = DroneConfig(n_tau=4)
    one = DroneStation(c, CommandCodec("1", KEY), design, fsp=fx)
    pair = DroneStation(c, CommandCodec("1", KEY), design, fsp=(fx, for_y_channel(fx)))
    auto = DroneStation(c, CommandCodec("1", KEY), design)
    none = DroneStation(c, CommandCodec("1", KEY), design, fsp=None)
    assert not none.loop.has_fsp and fsp_designs(c.replace(n_tau=0), T) is None
    outs = [s.loop.step(0.1, 0.2, 0.5, -0.5) for s in (one, pair, auto)]
    outs += [s.loop.step(0.12, 0.18, 0.5, -0.5) for s in (one, pair, auto)]
    assert outs[0] == outs[1] == outs[2] and outs[3] == outs[4] == outs[5]
    with pytest.raises(ValueError, match="auto"):
        DroneStation(c, CommandCodec("1", KEY), design, fsp="on")


@pytest.mark.parametrize("key,val", [("fsp_model", "smith"), ("inner_attitude_weight_scale", 0.0),
                                     ("inner_attitude_weight_scale", -1.0)])
def test_fsp_model_config_checked(key, val):
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"drones": {"1": {key: val}}})
    assert ei.value.key == f"drones.1.{key}"
    ok = StationConfig.from_dict({"drones": {"1": {"fsp_model": "inner_loop", "inner_attitude_weight_scale": 100}}})
    assert ok.drones["1"].inner_attitude_weight_scale == 100.0


# ------------------------------------------------------------------- 5. gate lock-up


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


# ------------------------------------------------------------------- 6. session clock


def test_t_send_is_session_relative(design):
    rx = CommandCodec("1", KEY)
    up = 6 * 86400.0  # host up for 6 days
    rel = DroneStation(DroneConfig(), CommandCodec("1", KEY), design, t0=up)
    raw = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
    sizes = []
    for st in (rel, raw):
        for i in range(120):
            st.on_mocap(up + i / 120, frame(i, up + i / 120))
        st.operator(up + 1.0, "takeoff")
        data, _ = st.tick(up + 1.0 + T, frame(200, up + 1.0 + T))
        sizes.append(len(data))
        cmd = rx.decode(data, check_replay=False)
        if st is rel:
            assert cmd.t_send == pytest.approx(1.0 + T, abs=1e-4)
    assert sizes[1] - sizes[0] >= 4  # float64 instead of the integer wire form


# ------------------------------------------------------------------- 7. operator seq


def test_operator_seq_never_goes_backwards(tmp_path):
    f = tmp_path / "keys" / "drone-1.opseq"
    w = 1_765_000_000.5
    a = next_operator_seq(f, w)
    b = next_operator_seq(f, w)  # same second (another CLI process)
    c = next_operator_seq(f, w - 3600.0)  # the wall clock stepped back
    e = next_operator_seq(f, w + 10.0)
    assert a == int(w) and b == a + 1 and c == a + 2 and e == int(w) + 10
    assert (f.stat().st_mode & 0o777) == 0o600
    # no usable state file: the wall time in whole seconds (no 49.7-day wrap)
    assert next_operator_seq(None, w) == int(w)
    assert next_operator_seq(tmp_path, w) == int(w)  # a directory: falls back
    # the daemon's replay window accepts them in order
    op = OperatorCodec("1", KEY)
    for s in (a, b, c, e):
        op.decode(op.encode(OperatorRequest(s, 0.0, "status", {})))


# ------------------------------------------------------------------- 8. scenario files


def test_unreadable_scenario_files_are_config_errors(tmp_path, monkeypatch, design):
    b = tmp_path / "bin.csv"
    b.write_bytes(bytes(range(256)) * 4)
    with pytest.raises(ConfigError, match="not a UTF-8"):
        Scenario.from_file(b)
    nul = tmp_path / "nul.csv"
    nul.write_bytes(b"0,0,0\n1,\x00,0\n")
    with pytest.raises(ConfigError):
        Scenario.from_file(nul)
    big = tmp_path / "big.csv"
    big.write_text("0,0,0\n" + "#" * (MAX_FILE_BYTES + 1) + "\n")
    with pytest.raises(ConfigError, match="larger than"):
        Scenario.from_file(big)
    ok = tmp_path / "ok.toml"
    ok.write_text("[[point]]\nt = 0\nx = 0\ny = 0\n")
    real_open = Path.open

    def denied(self, *a, **kw):
        if self.name == "ok.toml":
            raise PermissionError(13, "Permission denied")
        return real_open(self, *a, **kw)

    monkeypatch.setattr(Path, "open", denied)
    with pytest.raises(ConfigError, match="cannot read .*Permission denied"):
        Scenario.from_file(ok)
    monkeypatch.undo()
    # through the shell's library: a fixed refusal (the daemon replies bad_request), the
    # file's problem only in the detail for the station's log
    from groundstation.scenarios import ScenarioError, ScenarioLibrary

    with pytest.raises(ScenarioError) as ei:
        ScenarioLibrary(tmp_path).resolve({"name": "bin"}, "paper", 1.0)
    assert ei.value.message == "scenario 'bin' cannot be used (see the ground-station log)"
    assert "UTF-8" in ei.value.detail


def test_scenario_times_precomputed():
    sc = Scenario.paper()
    assert sc._ts == tuple(p[0] for p in sc.points)
    assert sc == Scenario.paper() and "_ts" not in repr(sc)
    lin = Scenario(((0.0, 0.0, 0.0, 1.0), (2.0, 1.0, 0.0, 1.0)), "linear")
    assert lin.at(1.0) == (0.5, 0.0, 1.0) and lin.at(5.0) == (1.0, 0.0, 1.0)


# ------------------------------------------------------------------- 9. tau mismatch


@pytest.mark.parametrize("link,warn", [
    ({"jb_delay_ms_mean": 120.5}, False),
    ({"jb_delay_ms_mean": 60.5}, True),     # drone tau 60 ms < station 120 ms
    ({"jb_delay_ms_mean": 180.5}, True),    # drone tau larger (below the latency warning)
    ({"jb_tau": 0.12, "jb_delay_ms_mean": 200.0}, False),  # reported tau wins
    ({"jb_tau": 0.09}, True),
    ({"tau_ms": 150.0}, True),
    ({"jb_lost": 0.0}, False),              # nothing to tell
])
def test_tau_mismatch_warning(link, warn):
    h = Health(HealthConfig(), tau_ms=120.0)
    w = h.check(1.0, link=link)
    assert ("tau" in w) == warn, w
    if warn:
        assert "station tau 120 ms" in w["tau"]
    assert (h.drone_tau_ms is None) == (link == {"jb_lost": 0.0})
    assert "latency" not in w or link.get("jb_delay_ms_mean", 0) > 220


def test_tau_tolerance_config():
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict({"health": {"tau_tolerance_ms": 0.0}})
    assert ei.value.key == "health.tau_tolerance_ms"
    assert math.isclose(StationConfig().health.tau_tolerance_ms, 15.0)
