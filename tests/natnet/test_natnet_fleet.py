"""A fleet over NatNet (issue 14.2): the emulator fleet's NatNet server streams every member
as a rigid body, one NatNet frame per capture instant with all the bodies; the ground
station's ``NatNetSource`` receives them with one client and routes each body by name.

Real processes: the fleet shell (``drone_emulator.fleet_runtime.FleetRuntime`` with
``natnet=PORT``, what ``drone-emulator run --fleet N --natnet PORT`` would run) in a
subprocess, libmotioncapture in this one (it keeps the GIL while it connects).
"""

from __future__ import annotations

import asyncio
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from natnet_harness import free_udp_port

from groundstation.mocap_natnet import NatNetError, NatNetSource, probe_server
from protocol.keys import grid_offsets

ROOT = Path(__file__).resolve().parents[2]

FLEET = """
import asyncio, sys
from drone_emulator.config import EmulatorConfig
from drone_emulator.fleet_runtime import FleetRuntime
port, zport, multicast = int(sys.argv[1]), int(sys.argv[2]), sys.argv[3]
cfg = EmulatorConfig.from_dict({{"drone": {{"id": "nf"}}, "runtime": {{"listen": [f"tcp/127.0.0.1:{{zport}}"],
                                "connect": [], "command_udp": ""}}}})
opts = {{"bind": "127.0.0.1", "version": "4.1"}}
if multicast:
    opts["multicast"] = multicast
rt = FleetRuntime(cfg, 3, fleet_key=bytes(range(32)), natnet=port, natnet_options=opts)
st = asyncio.run(rt.run({duration}))
print("stats", rt.natnet.stats if rt.natnet else None, st.publish_errors, flush=True)
"""


@pytest.mark.parametrize("multicast", ["", "239.255.42.99"], ids=["unicast", "multicast"])
async def test_fleet_bodies_in_one_natnet_stream(multicast: str) -> None:
    from protocol.zenoh_transport import free_tcp_port

    port = free_udp_port()
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen([sys.executable, "-c", FLEET.format(duration=60.0), str(port),
                             str(free_tcp_port()), multicast], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    names = ["nf-000", "nf-001", "nf-002"]
    got: dict[str, list[Any]] = {n: [] for n in names}
    hand_overs: list[int] = []

    def on_bodies(frames: list[tuple[str, Any]]) -> None:
        hand_overs.append(len(frames))
        for name, f in frames:
            got[name].append(f)

    loop = asyncio.get_running_loop()
    src = None
    try:
        t_end = time.monotonic() + 30.0
        while True:  # the fleet process needs a moment to start its server
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            src = NatNetSource("127.0.0.1", [*names[:2], 3], command_port=port, on_bodies=on_bodies,
                               loop=loop, timeout=1.0)
            try:
                await loop.run_in_executor(None, src.start)
                break
            except Exception:
                src.close()
                src = None
                if time.monotonic() > t_end:
                    raise
                await asyncio.sleep(0.5)
        assert src.body_names == names  # NatNet id 3 is the third member
        while min(len(v) for v in got.values()) < 60 and time.monotonic() < t_end + 20.0:
            await asyncio.sleep(0.1)
        homes = grid_offsets(3, 1.0)
        for n, (hx, hy) in zip(names, homes, strict=True):
            assert len(got[n]) >= 60, {k: len(v) for k, v in got.items()}
            f = got[n][-1]
            assert abs(f.x - hx) < 0.02 and abs(f.y - hy) < 0.02 and abs(f.z) < 0.02, (n, f)
            assert [g.seq for g in got[n][:10]] == list(range(10))
        # one hand-over per NatNet frame, carrying the bodies of that capture instant
        assert max(hand_overs) == 3 and len(hand_overs) < 1.5 * len(got[names[0]])
        assert src.stats()["frames"] == sum(len(v) for v in got.values())
    finally:
        if src is not None:
            src.close()
        proc.terminate()
        out, err = proc.communicate(timeout=30)
    assert "stats" in out, err


STATION_FLEET = """
import asyncio, sys
from drone_emulator.config import EmulatorConfig
from drone_emulator.fleet_runtime import FleetRuntime
port, ep, key = int(sys.argv[1]), sys.argv[2], bytes.fromhex(sys.argv[3])
cfg = EmulatorConfig.from_dict({"drone": {"id": "ns"}, "runtime": {"connect": [ep], "command_udp": ""}})
rt = FleetRuntime(cfg, 3, fleet_key=key, natnet=port, natnet_options={"bind": "127.0.0.1"})
asyncio.run(rt.run(60.0))
print("done", flush=True)
"""


def test_station_takes_a_fleet_from_one_natnet_server(tmp_path: Path) -> None:
    """``groundstation run`` with three drones on ``mocap = "natnet"`` of one server: one
    client (one ``natnet_connected`` line naming the three bodies), every drone's mocap."""
    import secrets
    import signal

    from groundstation.commands.operator import request
    from groundstation.config import StationConfig
    from protocol.zenoh_transport import free_tcp_port, open_session

    port = free_udp_port()
    kf = tmp_path / "fleet.key"
    key = secrets.token_hex(32)
    kf.write_text(key)
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    os.environ["MAMBO_KEY_DIR"] = env["MAMBO_KEY_DIR"]
    toml = tmp_path / "station.toml"
    subprocess.run([sys.executable, "-m", "groundstation.cli", "fleet-config", "--drones", "3",
                    "--id-prefix", "ns", "--fleet-key-file", str(kf), "--out", str(toml)],
                   check=True, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    text = toml.read_text()
    ids = ["ns-000", "ns-001", "ns-002"]
    for i in ids:
        text = text.replace(f"[drones.{i}]\n", f'[drones.{i}]\nmocap = "natnet"\nnatnet_port = {port}\n')
    toml.write_text(text)
    cfg = StationConfig.from_toml(toml)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    log = tmp_path / "gs.log"
    emu = subprocess.Popen([sys.executable, "-c", STATION_FLEET, str(port), ep, key], cwd=ROOT, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    t_end = time.monotonic() + 30.0
    while True:  # the fleet's NatNet server first (the station would retry only after 5 s)
        assert emu.poll() is None, emu.stderr.read() if emu.stderr else ""
        try:
            probe_server("127.0.0.1", port, 0.5)
            break
        except (NatNetError, OSError):
            assert time.monotonic() < t_end
    with open(log, "w") as gs_err:
        gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(toml),
                               "--listen", ep], cwd=tmp_path, env=env, stdout=subprocess.DEVNULL,
                              stderr=gs_err)
    session = open_session(connect=[ep])
    try:
        def rate(d: str) -> float:
            code, r = request(d, "status", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
            return float(r.data.get("mocap_rate_hz") or 0.0) if code == 0 else 0.0

        t_end = time.monotonic() + 60.0  # the station retries its NatNet client every 5 s
        rates: dict[str, float] = {}
        while time.monotonic() < t_end:
            assert gs.poll() is None and emu.poll() is None
            rates = {d: rate(d) for d in ids}
            if all(r > 60.0 for r in rates.values()):
                break
            time.sleep(0.3)
        assert all(r > 60.0 for r in rates.values()), (rates, log.read_text()[-2000:])
        connected = [ln for ln in log.read_text().splitlines() if "natnet_connected" in ln]
        assert len(connected) == 1 and "ns-000,ns-001,ns-002" in connected[0], connected
    finally:
        session.close()
        for p in (gs, emu):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        emu.communicate(timeout=30)
        gs.wait(timeout=30)
    assert gs.returncode == 0
