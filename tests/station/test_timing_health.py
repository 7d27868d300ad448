"""Health warnings, the benchmark script, the
deploy files, and DroneStation in virtual time behind an exact delay."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from groundstation.config import DroneConfig, HealthConfig, StationConfig
from groundstation.health import Health
from groundstation.references import Scenario
from groundstation.station import DroneStation
from mambo import paper
from mambo.clock import WallClock
from protocol.auth import CommandCodec
from protocol.messages import DroneTelemetry, MocapFrame

ROOT = Path(__file__).resolve().parents[2]


def test_health_warnings():
    h = Health(HealthConfig(loss_max=0.2, window=2.0, latency_max_ms=100), tau_ms=120)
    w = h.check(0.0, mocap_rate=1.0, mocap_seen=True, flying=False, drone_age=0.1)
    assert w == {}  # first frames: the 1 s rate window is not full yet
    w = h.check(0.0, mocap_rate=120.0, mocap_seen=True, flying=True, drone_age=0.1)
    assert w == {}
    w = h.check(0.1, mocap_rate=30.0, mocap_seen=True, flying=True, drone_age=2.0, late_ms=7.0)
    assert set(w) == {"mocap_rate", "drone_silent", "late"}
    assert "30 Hz" in w["mocap_rate"]
    due, cleared = h.due(0.1, w)
    assert set(due) == set(w)
    due, cleared = h.due(0.2, w)
    assert due == {}  # rate-limited
    link0 = {"jb_lost": 0.0, "jb_applied": 0.0, "jb_delay_ms_mean": 121.0}
    link1 = {"jb_lost": 50.0, "jb_applied": 50.0, "jb_delay_ms_mean": 250.0}
    h.check(1.0, link=link0)
    w = h.check(2.0, link=link1)
    assert "loss" in w and "50 %" in w["loss"] and "latency" in w
    assert h.loss_rate == pytest.approx(0.5)
    due, cleared = h.due(2.0, w)
    assert "mocap_rate" in cleared


def test_benchmark_script_runs():
    r = subprocess.run([sys.executable, str(ROOT / "bench" / "bench_loop_timing.py"), "--duration", "3", "--json"],
                       capture_output=True, text=True, timeout=60, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    s = json.loads(r.stdout)
    # a smoke test of the benchmark: every deadline of the 3 s accounted for (a tick or an
    # overrun), most of them kept, sane medians. Not its figures (bench/, docs/benchmarks.md):
    # the overruns and the maximum depend on the machine's load (a stock-priority loop; 10
    # overruns at load 8-10, the per-tick work's p99 25 ms under a CPU hog on both cores)
    assert s["ticks"] + s["overruns"] >= 90 and s["overruns"] <= s["ticks"]
    assert s["late_p50_ms"] < 5 and s["work_p50_ms"] < 10 and s["late_max_ms"] >= s["late_p50_ms"]


def test_deploy_files_are_the_defaults():
    cfg = StationConfig.from_toml(ROOT / "deploy" / "groundstation.toml")
    assert cfg == StationConfig()
    sc = Scenario.from_file(ROOT / "deploy" / "scenario-paper.toml")
    assert sc.points == Scenario.paper().points


def test_station_in_virtual_time_behind_exact_delay():
    """DroneStation (codec, FSP n_tau=4) driving a linear double-integrator drone whose
    commands take exactly 4 ticks: take off, go to a target, no steady-state error. The
    same objects the experiments harness wires with the emulator and the link model."""
    T = paper.T_s_o
    key = bytes(32)
    st = DroneStation(DroneConfig(n_tau=4), CommandCodec("1", key))
    rx = CommandCodec("1", key)
    x = y = vx = vy = 0.0
    z = 0.0
    pipe = [(0.0, 0.0)] * 4
    seq = 0
    now = 0.0
    for i in range(5):
        st.on_mocap(now + i * 0.008, MocapFrame(i, now + i * 0.008, x, y, z, 1, 0, 0, 0))
        seq = i
    now = 0.04
    st.on_drone_telemetry(now, DroneTelemetry(now, "idle", *([math.nan] * 13), {}, {}))
    st.operator(now, "takeoff")
    xs = []
    for k in range(1500):
        now += T
        if k == 100:
            st.operator(now, "goto", {"x": -0.5, "y": 0.3})
        st.on_drone_telemetry(now, DroneTelemetry(now, "flight", *([math.nan] * 13), {}, {}))
        data, tel = st.tick(now)
        cmd = rx.decode(data)
        pipe.append((cmd.phi_r, cmd.theta_r))
        phi, theta = pipe.pop(0)
        ax, ay = paper.g * theta, -paper.g * phi
        x += T * vx + 0.5 * T * T * ax
        y += T * vy + 0.5 * T * T * ay
        vx += T * ax
        vy += T * ay
        z = min(1.0, z + 0.5 * T)
        for j in range(4):  # 4 mocap frames per tick (~133 Hz)
            seq += 1
            st.on_mocap(now + j * T / 4, MocapFrame(seq, now + j * T / 4, x, y, z, 1, 0, 0, 0))
        xs.append((x, y))
    assert st.mode == "flight"
    assert math.hypot(xs[-1][0] + 0.5, xs[-1][1] - 0.3) < 2e-3
    assert max(abs(tel.phi_r), abs(tel.theta_r)) < 1e-3


def test_spin_yield_is_configurable_and_reaches_the_pacer(tmp_path):
    """station.spin_yield = false selects the busy spin (the p99 <= 0.5 ms mode)."""
    from groundstation.config import load
    from groundstation.daemon import Daemon

    f = tmp_path / "gs.toml"
    f.write_text(f"[station]\nspin_yield = false\n[drones.1]\nkey = \"{'ab' * 32}\"\n")
    cfg = load(f)
    assert cfg.spin_yield is False
    d = Daemon(cfg)
    assert isinstance(d.clock, WallClock) and d.clock.spin_yield is False
    assert load(None).spin_yield is True


# -------------------------------------------------------------------------- tau mismatch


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
