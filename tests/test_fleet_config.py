"""``groundstation fleet-config`` against the emulator fleet it describes (issue 14.3).

- pure: the generated sections load through the station's config loader and agree with
  ``drone_emulator.fleet_runtime`` (ids, derived keys, one flight volume for all: the homes'
  grid widened by ``reach``);
- real processes on loopback: the file written by the CLI (mode 0600), ``drone-emulator run
  --fleet 3`` with the same fleet key and ``groundstation run --config <it>``: one member
  taken off through the operator client (its requests and the station's commands accepted
  under the derived key), confirmed airborne, the others idle, then landed.
"""

from __future__ import annotations

import os
import signal
import stat
import subprocess
import sys
import time
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_generated_config_matches_the_emulator_fleet(tmp_path: Path) -> None:
    from drone_emulator.config import EmulatorConfig
    from drone_emulator.fleet_runtime import member_configs, member_keys
    from groundstation.commands.fleet_config import REACH, fleet_toml
    from groundstation.config import StationConfig, resolve_key
    from protocol.auth import generate_key

    fk = generate_key()
    base = EmulatorConfig.from_dict({"drone": {"id": "sw"}, "plant": {"x0": 0.5, "y0": -0.25}})
    n, spacing = 7, 0.8
    cfg = StationConfig.from_dict(tomllib.loads(
        fleet_toml(n, "sw", spacing, x0=0.5, y0=-0.25, fleet_key=fk)))
    members = member_configs(base, n, spacing)
    ids = [m.drone.id for m in members]
    assert list(cfg.drones) == ids
    keys = member_keys(base, ids, fk, env={})
    for m, k in zip(members, keys, strict=True):
        d = cfg.drones[m.drone.id]
        assert resolve_key(d, env={}) == k
        assert d.volume.contains(m.plant.x0, m.plant.y0, d.z_r)
        assert d.volume == cfg.drones[ids[0]].volume  # one room for the fleet
    xs = [m.plant.x0 for m in members]
    ys = [m.plant.y0 for m in members]
    v = cfg.drones[ids[0]].volume
    assert abs(v.x[0] - (min(xs) - REACH)) < 1e-9 and abs(v.x[1] - (max(xs) + REACH)) < 1e-9, v.x
    assert abs(v.y[0] - (min(ys) - REACH)) < 1e-9 and abs(v.y[1] - (max(ys) + REACH)) < 1e-9, v.y
    # without a fleet key: no keys in the file (each member's own key, the usual rule)
    plain = fleet_toml(3, "sw")
    assert "\nkey = " not in plain
    assert list(StationConfig.from_dict(tomllib.loads(plain)).drones) == ["sw-000", "sw-001", "sw-002"]


def test_fleet_station_telemetry_at_10_hz_spread_over_the_ticks() -> None:
    """A generated fleet config sends each drone's station telemetry every 3rd tick (10 Hz;
    at N = 100 that is 1 111 samples/s instead of 3 333), and the core shifts the nodes'
    phases so that each tick encodes a third of them, every drone every 3rd tick."""
    from groundstation.commands.fleet_config import FLEET_TELEMETRY_EVERY, fleet_toml
    from groundstation.config import StationConfig
    from groundstation.health import HealthConfig
    from groundstation.node import StationCore, StationNode
    from mambo import paper
    from mambo.design.outer_lqr import design_outer

    cfg = StationConfig.from_dict(tomllib.loads(fleet_toml(6, "sw")))
    assert FLEET_TELEMETRY_EVERY == 3 and cfg.telemetry_every == 3
    design = design_outer()
    nodes = [StationNode(d, bytes(range(32)), design, HealthConfig(), period=paper.T_s_o,
                         telemetry_every=cfg.telemetry_every) for d in cfg.drones.values()]
    core = StationCore(nodes, HealthConfig())
    sent: dict[str, list[int]] = {n.id: [] for n in nodes}
    for k in range(9):
        outs, _ = core.tick(k * paper.T_s_o, 0.0)
        due = [o.drone for o in outs if o.telemetry_payload is not None]
        assert len(due) == 2, (k, due)  # a third of the 6 each tick
        for d in due:
            sent[d].append(k)
    for d, ks in sent.items():
        assert len(ks) == 3 and ks[1] - ks[0] == ks[2] - ks[1] == 3, (d, ks)


def test_a_fleet_of_3_flies_from_the_generated_config(tmp_path: Path) -> None:
    from groundstation.commands.operator import request, wait_airborne
    from groundstation.config import StationConfig
    from protocol.auth import generate_key
    from protocol.zenoh_transport import free_tcp_port, open_session

    kf = tmp_path / "fleet.key"
    kf.write_text(generate_key().hex())
    out = tmp_path / "station.toml"
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    r = subprocess.run([sys.executable, "-m", "groundstation.cli", "fleet-config", "--drones", "3",
                        "--id-prefix", "fc", "--fleet-key-file", str(kf), "--out", str(out)],
                       cwd=tmp_path, env=env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    assert stat.S_IMODE(out.stat().st_mode) == 0o600
    cfg = StationConfig.from_toml(out)
    assert list(cfg.drones) == ["fc-000", "fc-001", "fc-002"]

    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "--log-level", "WARNING", "run",
                           "--config", str(out), "--listen", ep],
                          cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--fleet", "3", "--id", "fc",
                            "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING"],
                           cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    session = None
    try:
        session = open_session(connect=[ep])
        fly = "fc-001"
        deadline = time.monotonic() + 60.0
        while True:  # the station's mocap of the member fresh: take-off accepted
            assert gs.poll() is None and emu.poll() is None, (gs.poll(), emu.poll())
            code, rep = request(fly, "takeoff", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
            if code == 0:
                break
            assert time.monotonic() < deadline, rep if isinstance(rep, str) else rep.message
            time.sleep(0.5)
        code, msg = wait_airborne(fly, cfg=cfg, connect=[ep], timeout=5.0, wait=30.0)
        assert code == 0, msg
        for other in ("fc-000", "fc-002"):
            code, st = request(other, "status", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
            assert code == 0 and st.data["mode"] not in ("takeoff", "flight"), st.data
        code, st = request(fly, "status", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
        assert code == 0 and st.data["mode"] == "flight", st.data
        code, rep = request(fly, "land", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
        assert code == 0, rep
    finally:
        if session is not None:
            session.close()
        for p in (emu, gs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (emu, gs):
            try:
                p.communicate(timeout=30)
            except subprocess.TimeoutExpired:
                p.kill()
                p.communicate()
    assert gs.returncode == 0, gs.stderr
    assert emu.returncode == 0, emu.stderr
