"""The formation tour flown by real processes (issue 14.4; soak: ~1-2 min): ``groundstation
run`` + ``drone-emulator run --fleet 4``, ``takeoff --drone all``, ``formation --drone all
tour`` (grid -> circle -> line -> grid, one request), the fleet view (one ``fleet_status``
per poll) followed through the tour: every drone within 0.3 m of its reference all along (never
'degraded') and
at its last slot within 0.1 m at the end, no separation alarm; ``land --drone all``."""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
GS = [sys.executable, "-m", "groundstation.cli"]


def _here(args: list[str]) -> tuple[int, str, str]:
    from groundstation.cli import main

    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        rc = main(args)
    return rc, out.getvalue(), err.getvalue()


@pytest.mark.soak
def test_the_formation_tour_in_real_processes(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    from groundstation.fleet_view import POS_ERR_WARN
    from protocol.auth import generate_key
    from protocol.zenoh_transport import free_tcp_port

    kf = tmp_path / "fleet.key"
    kf.write_text(generate_key().hex())
    cfg = tmp_path / "station.toml"
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    monkeypatch.setenv("MAMBO_KEY_DIR", env["MAMBO_KEY_DIR"])
    monkeypatch.delenv("MAMBO_DRONE_KEY", raising=False)
    rc, _o, err = _here(["fleet-config", "--drones", "4", "--id-prefix", "ft", "--fleet-key-file", str(kf),
                         "--reach", "3", "--out", str(cfg)])
    assert rc == 0, err
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    common = ["--config", str(cfg), "--connect", ep]
    gs = subprocess.Popen([*GS, "--log-level", "WARNING", "run", "--config", str(cfg), "--listen", ep, "--realtime"],
                          cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    emu = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--fleet", "4", "--id", "ft",
                            "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING", "--realtime"],
                           cwd=tmp_path, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ids = [f"ft-{i:03d}" for i in range(4)]
    try:
        deadline = time.monotonic() + 60.0
        while True:  # every drone airborne (a take-off without fresh mocap yet is retried)
            assert gs.poll() is None and emu.poll() is None, (gs.poll(), emu.poll())
            rc, out, err = _here(["takeoff", "--drone", "all", *common])
            if rc == 0:
                break
            assert time.monotonic() < deadline, (out, err)
            time.sleep(1.0)
        dwell = 8.0
        rc, out, err = _here(["formation", "--drone", "all", "tour", "--dwell", str(dwell), "--spacing", "1.0",
                              "--radius", "1.0", "--json", *common])
        assert rc == 0, (out, err)
        got = json.loads(out)
        goals = {d["drone"]: d["goal"] for d in got["drones"]}
        end = time.monotonic() + got["data"]["duration"]
        worst = dict.fromkeys(ids, 0.0)
        polls = 0
        while True:
            rc, out, err = _here(["fleet", "--json", *common])
            assert rc == 0, err
            rows = {d["drone"]: d for d in json.loads(out)["drones"]}
            polls += 1
            for d in ids:
                assert rows[d]["data"]["mode"] == "flight", rows[d]
                e = rows[d]["row"]["pos_err_m"]
                worst[d] = max(worst[d], e if e is not None else 0.0)
            if time.monotonic() > end + 2.0:
                break
            time.sleep(0.25)
        assert polls > 20, polls
        print(f"worst position error per drone during the tour (m): {worst}")
        assert max(worst.values()) < POS_ERR_WARN, worst  # never 'degraded' in the fleet view
        for d in ids:
            ref = [rows[d]["data"][k] for k in ("x_ref", "y_ref", "z_ref")]
            assert max(abs(a - b) for a, b in zip(ref, goals[d], strict=True)) < 1e-3, (d, ref, goals[d])
            assert rows[d]["row"]["pos_err_m"] < 0.1, rows[d]["row"]
        rc, out, err = _here(["land", "--drone", "all", *common])
        assert rc == 0, err
    finally:
        logs = []
        for p in (emu, gs):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in (emu, gs):
            try:
                logs.append(p.communicate(timeout=30)[1])
            except subprocess.TimeoutExpired:
                p.kill()
                logs.append(p.communicate()[1])
    assert "separation" not in logs[1], logs[1][-3000:]
