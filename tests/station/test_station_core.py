"""DroneStation / MocapFilter / References / config: staleness, refusals, bad input."""

from __future__ import annotations

import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from groundstation.config import DroneConfig, StationConfig, load, resolve_key
from groundstation.events import MocapIngestFailed, ModeChanged
from groundstation.mocap_filter import MocapFilter
from groundstation.references import References, Scenario
from groundstation.station import DroneStation, drone_line, station_line
from mambo import paper
from mambo.design.outer_lqr import design_outer
from mambo.errors import AuthError, ConfigError, ProtocolError, SafetyError
from protocol.auth import CommandCodec, initial_seq
from protocol.messages import DroneTelemetry, MocapFrame, StationTelemetry
from protocol.vocab import CommandFlags
from protocol.wire import decode_message, encode_message

KEY = bytes(range(32))
T = paper.T_s_o


@pytest.fixture(scope="module")
def design():
    return design_outer()


def make(design, **kw) -> tuple[DroneStation, CommandCodec]:
    cfg = DroneConfig().replace(**kw)
    st_ = DroneStation(cfg, CommandCodec("1", KEY), design)
    return st_, CommandCodec("1", KEY)


def frame(seq: int, t: float, x=0.0, y=0.0, z=0.0) -> MocapFrame:
    return MocapFrame(seq, t, x, y, z, 1.0, 0.0, 0.0, 0.0)


def hear(st_: DroneStation, t: float) -> None:
    """One telemetry sample of a drone that follows the station (the station takes off only a
    drone it has heard)."""
    mode = {"takeoff": "flight", "flight": "flight", "landing": "landing"}.get(str(st_.mode), "idle")
    n = math.nan
    st_.on_drone_telemetry(t, DroneTelemetry(t, mode, n, n, n, n, n, n, n, n, n, n, n, n, n, {}, {}))


def feed(st_: DroneStation, t0: float, t1: float, pos=(0.0, 0.0, 0.0), rate=120.0, seq0=0, heard=True):
    """Mocap at ``rate`` over [t0, t1) and, unless ``heard`` is False, one drone telemetry sample."""
    if heard:
        hear(st_, t0)
    n = int(round((t1 - t0) * rate))
    for i in range(n):
        t = t0 + i / rate
        st_.on_mocap(t, frame(seq0 + i, t, *pos))
    return seq0 + n


# ---------------------------------------------------------------------------- take-off


def test_takeoff_refused_without_mocap(design):
    s, _ = make(design)
    with pytest.raises(SafetyError, match="no fresh mocap.*no mocap frame"):
        s.operator(1.0, "takeoff")
    assert s.mode == "idle"
    data, tel = s.tick(1.0)
    assert data is None and isinstance(tel, StationTelemetry)


def test_takeoff_refused_with_stale_mocap(design):
    s, _ = make(design)
    feed(s, 0.0, 1.0)
    with pytest.raises(SafetyError, match=r"no fresh mocap.*s old"):
        s.operator(1.5, "takeoff")
    assert s.mode == "idle"


def test_takeoff_and_commands(design):
    s, rx = make(design)
    feed(s, 0.0, 1.0, (0.3, -0.2, 0.0))
    msg, data = s.operator(1.0, "takeoff")
    assert "taking off" in msg and data["z"] == paper.z_r
    assert s.mode == "takeoff"
    b, tel = s.tick(1.0)
    cmd = rx.decode(b)
    assert cmd.flags == CommandFlags.ARM | CommandFlags.TAKEOFF
    assert cmd.z_r == pytest.approx(paper.z_r)
    # the take-off target is the current position: no tilt at start
    assert abs(cmd.phi_r) < 1e-3 and abs(cmd.theta_r) < 1e-3
    assert tel.x_ref == pytest.approx(0.3) and tel.y_ref == pytest.approx(-0.2)
    # already in take-off: a second take-off is refused
    with pytest.raises(SafetyError, match="already"):
        s.operator(1.0, "takeoff")


def test_takeoff_outside_volume_refused(design):
    s, _ = make(design)
    feed(s, 0.0, 1.0, (2.5, 0.0, 0.0))
    with pytest.raises(SafetyError, match="outside the flight volume"):
        s.operator(1.0, "takeoff")
    s2, _ = make(design)
    feed(s2, 0.0, 1.0)
    with pytest.raises(SafetyError, match="z=5 m is outside"):
        s2.operator(1.0, "takeoff", {"z": 5.0})


# ---------------------------------------------------------------------------- staleness


def flying(design, **kw):
    s, rx = make(design, **kw)
    seq = feed(s, 0.0, 1.0, (0.0, 0.0, 1.0))
    s.operator(1.0, "takeoff")
    t = 1.0
    while t < 2.0:
        seq = feed(s, t, t + T, (0.0, 0.0, 1.0), seq0=seq)
        b, _ = s.tick(t + T)
        rx.decode(b)
        t += T
    assert s.mode == "flight"  # mocap z >= 0.9 z_r
    return s, rx, t, seq


def test_staleness_hold_level_land(design):
    s, rx, t, _ = flying(design)
    t_last = s.filter.last.t_arrival
    seen = {}
    while t < t_last + 3.0:
        t += T
        b, tel = s.tick(t)
        age = t - t_last
        cmd = rx.decode(b) if b else None
        seen.setdefault(tel.extra["mocap"], []).append((age, cmd, s.mode))
    # hold: last good estimate, normal commands (no HOLD flag)
    assert all(c.flags & CommandFlags.HOLD == 0 for a, c, m in seen["hold"])
    assert all(0.1 < a <= 0.25 + 1e-9 for a, c, m in seen["hold"])
    # level hover: HOLD flag, zero tilt
    lv = seen["level"]
    assert lv and all(c.flags & CommandFlags.HOLD and c.phi_r == 0 and c.theta_r == 0 for a, c, m in lv)
    # then land (station mode landing, LAND flag)
    ld = seen["land"]
    assert ld and all(m == "landing" and c.flags & CommandFlags.LAND for a, c, m in ld)
    assert min(a for a, c, m in ld) > 1.5
    assert any(isinstance(ev, ModeChanged) and ev.reason == "mocap lost" and ev.alarming for ev in s.events)


def test_stale_then_fresh_again_resumes(design):
    s, rx, t, seq = flying(design)
    t += 0.4  # 0.4 s gap: level hover
    b, tel = s.tick(t)
    assert rx.decode(b).flags & CommandFlags.HOLD
    seq = feed(s, t, t + 0.1, (0.0, 0.0, 1.0), seq0=seq)
    b, tel = s.tick(t + 0.1)
    assert tel.extra["mocap"] == "fresh" and not rx.decode(b).flags & CommandFlags.HOLD
    assert s.mode == "flight"


def test_gate_rejects_jump_and_relocks():
    f = MocapFilter(relock_frames=10)
    for i in range(50):
        assert f.push(i / 100, i / 100, 0.0, 0.0, 1.0)
    # a 1 m jump in 10 ms: implausible (gate 4 m/s)
    assert not f.push(0.50, 0.50, 1.0, 0.0, 1.0)
    assert f.last.x == 0.0 and f.rejected_jump == 1
    # a single outlier then back: fine
    assert f.push(0.51, 0.51, 0.0, 0.0, 1.0)
    # the body really moved (tracker swap): re-lock after 10 consistent frames
    acc = [f.push(0.52 + i / 100, 0.52 + i / 100, 1.0, 0.0, 1.0) for i in range(10)]
    assert acc == [False] * 9 + [True]
    assert f.relocks == 1 and f.last.x == 1.0
    # old / duplicate frames and NaN rejected
    assert not f.push(1.0, 0.1, 1.0, 0.0, 1.0)
    assert not f.push(1.0, 2.0, math.nan, 0.0, 1.0)
    assert f.rejected_old == 1 and f.rejected_invalid == 1


def test_tiers_and_rate():
    f = MocapFilter(fresh_max=0.1, stale_hold=0.25, stale_land=1.5)
    assert f.tier(0.0) == "none" and math.isinf(f.age(0.0))
    for i in range(120):
        f.push(i / 120, i / 120, 0, 0, 0)
    assert f.rate(1.0) == pytest.approx(120, abs=2)
    last = 119 / 120
    assert f.tier(last + 0.05) == "fresh"
    assert f.tier(last + 0.2) == "hold"
    assert f.tier(last + 1.0) == "level"
    assert f.tier(last + 2.0) == "land"


@settings(max_examples=60, deadline=None)
@given(st.lists(st.tuples(st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.floats(allow_nan=True, allow_infinity=True, width=32),
                          st.floats(-1e6, 1e6)), max_size=60))
def test_filter_never_crashes(frames):
    f = MocapFilter()
    for i, (x, y, t) in enumerate(frames):
        f.push(i * 0.01, t, x, y, 1.0)
        f.tier(i * 0.01)
    assert f.accepted + f.rejected == len(frames)


def test_untracked_and_garbage_frames_counted(design):
    s, _ = make(design)
    bad = MocapFrame(1, 0.0, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, math.nan, valid=False)
    assert not s.on_mocap(0.0, bad)
    assert not s.on_mocap(0.0, object())
    assert not s.on_mocap(0.0, None)
    assert s.filter.rejected == 3 and s.filter.last is None


# ---------------------------------------------------------------------------- operator


def test_goto_refusals_and_bad_args(design):
    s, rx, t, _ = flying(design)
    with pytest.raises(SafetyError, match="x=5 m is outside the flight volume"):
        s.operator(t, "goto", {"x": 5.0, "y": 0.0})
    with pytest.raises(SafetyError, match="z=0.05 m is outside"):
        s.operator(t, "goto", {"x": 0.0, "y": 0.0, "z": 0.05})
    with pytest.raises(ConfigError, match="y: missing"):
        s.operator(t, "goto", {"x": 0.5})
    with pytest.raises(ConfigError, match="must be finite"):
        s.operator(t, "goto", {"x": math.nan, "y": 0.0})
    with pytest.raises(ConfigError, match="absurd"):
        s.operator(t, "goto", {"x": 1e9, "y": 0.0})
    with pytest.raises(ConfigError, match="must be a number"):
        s.operator(t, "goto", {"x": "left", "y": 0.0})
    with pytest.raises(ConfigError, match="must be a number"):
        s.operator(t, "goto", {"x": True, "y": 0.0})
    with pytest.raises(ConfigError, match="speed: unexpected argument"):
        s.operator(t, "goto", {"x": 0.0, "y": 0.0, "speed": 2.0})
    with pytest.raises(ConfigError, match="unknown operation"):
        s.operator(t, "fly_away")
    msg, data = s.operator(t, "goto", {"x": -0.5, "y": 0.3})
    assert data == {"x": -0.5, "y": 0.3, "z": paper.z_r}
    _, tel = s.tick(t + T)
    assert (tel.x_ref, tel.y_ref, tel.z_ref) == (-0.5, 0.3, paper.z_r)


def test_goto_and_scenario_refused_when_not_flying(design):
    s, _ = make(design)
    feed(s, 0.0, 1.0)
    with pytest.raises(SafetyError, match="not flying"):
        s.operator(1.0, "goto", {"x": 0.1, "y": 0.1})
    with pytest.raises(SafetyError, match="not flying"):
        s.operator(1.0, "scenario", {"name": "paper"})
    msg, _ = s.operator(1.0, "land")
    assert "not flying" in msg


def test_scenario_paper_builtin_and_handed_scenarios(design):
    """The core reads no file: ``paper`` is built in, anything else comes resolved by the
    shell as a Scenario, and its points are checked against the flight volume."""
    s, rx, t, _ = flying(design)
    msg, data = s.operator(t, "scenario", {"name": "paper"})
    assert data["name"] == "paper"
    assert s.refs.at(t + 26.0)[:2] == (-0.8, 0.0)
    with pytest.raises(ConfigError, match="unknown scenario '/etc/passwd' \\(built in: paper\\)"):
        s.operator(t, "scenario", {"name": "/etc/passwd"})
    far = Scenario(((0.0, 0.0, 0.0, 1.0), (5.0, 3.0, 0.0, 1.0)), "step", "far")
    with pytest.raises(SafetyError, match=r"point\[1\].*outside the flight volume"):
        s.operator(t, "scenario", {}, scenario=far)
    ok = Scenario(((0.0, 0.0, 0.0, 1.0), (5.0, 0.3, 0.0, 1.0)), "linear", "mine")
    msg, data = s.operator(t, "scenario", {"ignored": 1}, scenario=ok)
    assert data["name"] == "mine" and s.refs.at(t + 2.5)[0] == pytest.approx(0.15)


def test_land_and_estop(design):
    s, rx, t, seq = flying(design)
    s.operator(t, "land")
    b, _ = s.tick(t + T)
    assert rx.decode(b).flags == CommandFlags.ARM | CommandFlags.LAND
    # drone reports it is down -> idle, nothing sent
    s.on_drone_telemetry(t + 1.0, _dtel("landed"))
    b, _ = s.tick(t + 1.0)
    assert s.mode == "idle" and b is None
    s.operator(t + 1.1, "estop")
    b, _ = s.tick(t + 1.2)
    assert rx.decode(b).flags == CommandFlags.ESTOP
    s.tick(t + 2.5)
    assert s.mode == "idle"


def test_status(design):
    s, rx, t, _ = flying(design)
    _, st_ = s.operator(t, "status")
    assert st_["mode"] == "flight" and st_["mocap"] in ("fresh", "hold") and st_["drone"] == "1"


# ---------------------------------------------------------------------------- telemetry


def _dtel(mode="flying") -> DroneTelemetry:
    n = math.nan
    return DroneTelemetry(1.0, mode, 0.1, 0.2, 1.0, 0, 0, 0, n, n, n, n, 0, 0, 1.0, {"lost": 0, "applied": 10}, {})


def test_telemetry_lines_contract(design):
    s, rx, t, _ = flying(design)
    _, tel = s.tick(t + T)
    tel2 = decode_message(StationTelemetry, encode_message(tel))  # what goes on the wire
    line = station_line("1", tel2)
    for k in ("drone", "source", "t", "x", "y", "x_ref", "y_ref", "phi_r", "theta_r", "seq", "late_ms"):
        assert k in line
    assert line["source"] == "station" and line["drone"] == "1"
    dl = drone_line("1", _dtel())
    for k in ("drone", "source", "t", "x", "y", "z", "mode"):
        assert k in dl
    assert dl["source"] == "drone" and dl["link"]["applied"] == 10
    assert dl["z_est"] is None  # NaN -> null


def test_malformed_drone_telemetry_counted(design):
    s, _ = make(design)
    assert not s.on_drone_telemetry(0.0, {"mode": "flying"})
    assert not s.on_drone_telemetry(0.0, None)
    assert s.drone_rejected == 2
    assert s.on_drone_telemetry(0.0, _dtel())


# ---------------------------------------------------------------------------- references


def test_paper_scenario():
    sc = Scenario.paper()
    assert sc.at(0.0) == (0.0, 0.0, paper.z_r)
    assert sc.at(24.99) == (0.0, 0.0, paper.z_r)
    assert sc.at(25.0) == (-0.8, 0.0, paper.z_r)
    assert sc.at(31.0) == (-0.8, -0.5, paper.z_r)
    assert sc.at(40.0) == (-0.6, -0.2, paper.z_r)
    r = References()
    r.play(sc, 100.0)
    assert r.at(126.0)[:2] == (-0.8, 0.0)
    r.goto(0.5, 0.5, 1.2)
    assert r.at(0.0) == (0.5, 0.5, 1.2)


def test_scenario_files(tmp_path):
    c = tmp_path / "s.csv"
    c.write_text("# steps\nt,x,y,z\n0,0,0,1\n2,0.5,0,1\n4,0.5,0.5\n")
    sc = Scenario.from_file(c)
    assert sc.at(3.0) == (0.5, 0.0, 1.0) and sc.at(9.0) == (0.5, 0.5, paper.z_r)
    tml = tmp_path / "w.toml"
    tml.write_text('kind = "linear"\nz = 0.8\n[[point]]\nt = 0\nx = 0\ny = 0\n[[point]]\nt = 2\nx = 1\ny = 0\n')
    w = Scenario.from_file(tml)
    assert w.at(1.0) == pytest.approx((0.5, 0.0, 0.8))
    bad = tmp_path / "b.toml"
    bad.write_text("[[point]]\nt = 0\nx = 0\ny = 0\nspeed = 3\n")
    with pytest.raises(ConfigError, match=r"point\[0\].speed: unknown key"):
        Scenario.from_file(bad)
    bad2 = tmp_path / "b.csv"
    bad2.write_text("0,0,0\n1,abc,0\n")
    with pytest.raises(ConfigError, match="row 2"):
        Scenario.from_file(bad2)
    bad3 = tmp_path / "c.csv"
    bad3.write_text("0,0,0\n0,1,0\n")
    with pytest.raises(ConfigError, match="strictly increasing"):
        Scenario.from_file(bad3)


# ---------------------------------------------------------------------------- config


def test_default_config_flies_drone_1():
    cfg = load(None)
    assert list(cfg.drones) == ["1"]
    assert cfg.listen == ("tcp/127.0.0.1:7447",)
    assert cfg.period == paper.T_s_o


@pytest.mark.parametrize(
    "data,key",
    [
        ({"stations": {}}, "stations"),
        ({"station": {"perod": 0.03}}, "station.perod"),
        ({"health": {"loss": 0.1}}, "health.loss"),
        ({"drones": {"1": {"tilt": 0.1}}}, "drones.1.tilt"),
        ({"drones": {"1": {"volume": {"w": [0, 1]}}}}, "drones.1.volume.w"),
        ({"drones": {"1": {"tilt_max": "big"}}}, "drones.1.tilt_max"),
        ({"drones": {"1": {"tilt_max": 3.0}}}, "drones.1.tilt_max"),
        ({"drones": {"1": {"n_tau": 1.5}}}, "drones.1.n_tau"),
        ({"drones": {"1": {"alpha": 1.0}}}, "drones.1.alpha"),
        ({"drones": {"1": {"mocap": "vicon"}}}, "drones.1.mocap"),
        ({"drones": {"1": {"volume": {"x": [1, -1]}}}}, "drones.1.volume.x"),
        ({"drones": {"1": {"stale_land": 0.1}}}, "drones.1.stale_land"),
        ({"drones": {}}, "drones"),
        ({"station": {"listen": 7447}}, "station.listen"),
    ],
)
def test_config_errors_name_the_key(data, key):
    with pytest.raises(ConfigError) as ei:
        StationConfig.from_dict(data)
    assert ei.value.key == key, str(ei.value)


def test_config_file_errors(tmp_path):
    p = tmp_path / "gs.toml"
    p.write_text("[station]\nperiod = 0.03\n[drones.1]\nn_tau = 4\nbogus = 1\n")
    with pytest.raises(ConfigError, match="drones.1.bogus: unknown key"):
        StationConfig.from_toml(p)
    p.write_text("[station\n")
    with pytest.raises(ConfigError, match="not valid TOML"):
        StationConfig.from_toml(p)
    with pytest.raises(ConfigError, match="no such file"):
        StationConfig.from_toml(tmp_path / "missing.toml")


def test_config_fsp_defaults():
    cfg = StationConfig.from_dict({"drones": {"a": {"n_tau": 4}, "b": {"n_tau": 8}, "c": {"n_tau": 0}, "d": {"n_tau": 4, "fsp": False}, "e": {}}})
    assert cfg.fsp_params("a") == (4, 0.7)
    assert cfg.fsp_params("b") == (8, 0.9)
    assert cfg.fsp_params("c") is None and cfg.fsp_params("d") is None
    assert cfg.fsp_params("e") == (4, 0.7)  # default: n_tau = 4 like the emulator


def test_resolve_key(tmp_path):
    d = DroneConfig(id="1", key="00" * 32)
    assert resolve_key(d, {}) == bytes(32)
    kf = tmp_path / "k"
    kf.write_text("11" * 16 + "\n")
    assert resolve_key(DroneConfig(id="1", key_file=str(kf)), {}) == b"\x11" * 16
    assert resolve_key(DroneConfig(id="x"), {"MAMBO_DRONE_KEY": "22" * 20, "MAMBO_KEY_DIR": str(tmp_path)}) == b"\x22" * 20
    with pytest.raises(ConfigError, match="no authentication key"):
        resolve_key(DroneConfig(id="y"), {"MAMBO_KEY_DIR": str(tmp_path)})
    with pytest.raises(ConfigError, match="must be hex"):
        resolve_key(DroneConfig(id="y"), {"MAMBO_DRONE_KEY": "zz"})
    k = resolve_key(DroneConfig(id="z"), {"MAMBO_KEY_DIR": str(tmp_path)}, create=True)
    assert len(k) == 32 and resolve_key(DroneConfig(id="z"), {"MAMBO_KEY_DIR": str(tmp_path)}) == k
    assert (tmp_path / "drone-z.key").stat().st_mode & 0o777 == 0o600


_values = st.one_of(
    st.none(), st.booleans(), st.integers(-(2**40), 2**40), st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=20), st.lists(st.floats(), max_size=3),
)


@settings(max_examples=200, deadline=None)
@given(op=st.sampled_from(["takeoff", "land", "goto", "scenario", "estop", "status", "arm", "x", ""]),
       args=st.dictionaries(st.sampled_from(["x", "y", "z", "name", "speed", ""]), _values, max_size=4))
def test_operator_fuzz_only_clear_errors(op, args):
    """Whatever arrives in a request, the station answers or refuses with its own errors."""
    s = _FUZZ_STATION
    try:
        msg, data = s.operator(2.0, op, args)
        assert isinstance(msg, str) and isinstance(data, dict)
    except (SafetyError, ConfigError) as exc:
        assert str(exc)
    s.tick(2.0)


def _fuzz_station() -> DroneStation:
    s = DroneStation(DroneConfig(), CommandCodec("1", KEY), design_outer())
    feed(s, 0.0, 2.0, (0.0, 0.0, 1.0))
    return s


_FUZZ_STATION = _fuzz_station()


def test_render_view():
    from groundstation.commands.telemetry import render

    st_line = {"mode": "flight", "mocap": "fresh", "x": 0.1, "x_ref": 0.0, "y": None, "y_ref": 0.0,
               "phi_r": 0.01, "theta_r": -0.02, "late_ms": 0.05}
    dr_line = {"mode": "flight", "z": 1.0, "link": {"jb_lost": 1, "jb_applied": 99}}
    text = render({"1": {"station": st_line, "drone": dr_line}}, 3)
    assert "flight" in text and " 1.0" in text and "malformed samples skipped: 3" in text
    assert "rad" in text and " ms " in text  # units under the column names


def test_landing_ends_on_mocap_touchdown(design):
    s, rx, t, seq = flying(design)
    s.operator(t, "land")
    # on the ground per mocap while the drone still reports "landing": idle after 1 s
    modes = []
    for _ in range(50):
        t += T
        seq = feed(s, t - T, t, (0.0, 0.0, 0.01), seq0=seq)
        s.on_drone_telemetry(t, _dtel("landing"))
        s.tick(t)
        modes.append(s.mode)
    assert modes[:30] == ["landing"] * 30
    assert s.mode == "idle" and s.reason == "touched down"


# -------------------------------------- mocap ingest, command seq, encode, session clock
# (these take conftest.py's `frame` fixture, a frame at z = 1 m with an optional qx, which
# shadows this module's `frame`, and its `fly` fixture)


def test_on_mocap_counts_anything_that_raises(design, frame):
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


def test_restarted_station_is_accepted_by_the_drone(design, fly):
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


def test_failed_encode_does_not_desynchronize_the_predictor(design, frame, fly):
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


def test_t_send_is_session_relative(design, frame):
    rx = CommandCodec("1", KEY)
    up = 6 * 86400.0  # host up for 6 days
    rel = DroneStation(DroneConfig(), CommandCodec("1", KEY), design, t0=up)
    raw = DroneStation(DroneConfig(), CommandCodec("1", KEY), design)
    sizes = []
    for st_ in (rel, raw):
        for i in range(120):
            st_.on_mocap(up + i / 120, frame(i, up + i / 120))
        hear(st_, up + 1.0)
        st_.operator(up + 1.0, "takeoff")
        data, _ = st_.tick(up + 1.0 + T, frame(200, up + 1.0 + T))
        sizes.append(len(data))
        cmd = rx.decode(data, check_replay=False)
        if st_ is rel:
            assert cmd.t_send == pytest.approx(1.0 + T, abs=1e-4)
    assert sizes[1] - sizes[0] >= 4  # float64 instead of the integer wire form
