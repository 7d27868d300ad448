"""The daemon as a real process on loopback (no drone): operator CLI exit codes and
refusals, wrong drone id, absurd arguments, malformed network input, unauthenticated
requests, status, clean SIGTERM. Everything on 127.0.0.1 with free ports, bounded time."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable


def _env(tmp: Path, key: str) -> dict[str, str]:
    env = dict(os.environ)
    env["MAMBO_DRONE_KEY"] = key
    env["MAMBO_KEY_DIR"] = str(tmp / "keys")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


def gs(*args: str, env: dict, timeout: float = 30.0) -> subprocess.CompletedProcess:
    return subprocess.run([PY, "-m", "groundstation.cli", *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


@pytest.fixture(scope="module")
def daemon(tmp_path_factory):
    from protocol.zenoh_transport import free_tcp_port

    tmp = tmp_path_factory.mktemp("gs")
    env = _env(tmp, "ab" * 32)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = tmp / "gs.toml"
    cfg.write_text('[station]\nstatus_every = 0.0\n[drones.1]\n[drones.2]\nn_tau = 0\n')
    log = open(tmp / "daemon.log", "w")
    p = subprocess.Popen([PY, "-m", "groundstation.cli", "run", "--config", str(cfg), "--listen", ep],
                         env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    try:
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end:
            r = gs("status", "--connect", ep, "--timeout", "2", env=env)
            if r.returncode == 0:
                break
            assert p.poll() is None, (tmp / "daemon.log").read_text()
        else:
            pytest.fail("daemon did not come up: " + (tmp / "daemon.log").read_text())
        yield {"ep": ep, "env": env, "proc": p, "log": tmp / "daemon.log", "cfg": cfg}
    finally:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        log.close()


def test_status_json(daemon):
    r = gs("status", "--connect", daemon["ep"], "--json", env=daemon["env"])
    assert r.returncode == 0, r.stderr
    d = json.loads(r.stdout)
    assert d["ok"] and d["data"]["mode"] == "idle" and d["data"]["mocap"] == "none"
    for k in ("late_p50_ms", "late_p99_ms", "late_max_ms", "overruns", "ticks"):
        assert k in d["data"]
    # the ticks' own wall time (work), beside when they started (lateness): idle, a tick's
    # work is well under its 30 ms period, and the quantiles are ordered
    w = d["data"]
    assert 0.0 < w["work_p50_ms"] <= w["work_p99_ms"] <= w["work_max_ms"], w
    assert w["work_p50_ms"] < 30.0, w
    assert d["data"]["fsp"] is True and d["data"]["n_tau"] == 4  # default drone config
    r2 = gs("status", "--drone", "2", "--connect", daemon["ep"], "--json", env=daemon["env"])
    assert json.loads(r2.stdout)["data"]["fsp"] is False


def test_takeoff_refused_without_mocap(daemon):
    r = gs("takeoff", "--connect", daemon["ep"], env=daemon["env"])
    assert r.returncode == 1
    assert "REFUSED" in r.stderr and "no fresh mocap" in r.stderr


def test_goto_outside_volume_refused(daemon):
    r = gs("goto", "--x", "5", "--y", "0", "--connect", daemon["ep"], env=daemon["env"])
    assert r.returncode == 1 and "outside the flight volume" in r.stderr


@pytest.mark.parametrize(
    "args,needle",
    [
        (["goto", "--x", "nan", "--y", "0"], "argument --x: must be a number in [-1000, 1000], got 'nan'"),
        (["goto", "--x", "1e9", "--y", "0"], "argument --x: must be a number in [-1000, 1000], got '1e9'"),
        (["goto", "--x", "0.5"], "required: --y"),
        (["goto", "--x", "abc", "--y", "0"], "argument --x: not a number: 'abc'"),
        (["takeoff", "--z", "inf"], "argument --z: must be a number in [-1000, 1000], got 'inf'"),
    ],
)
def test_absurd_or_missing_args(daemon, args, needle):
    r = gs(*args, "--connect", daemon["ep"], env=daemon["env"])
    assert r.returncode == 2, (r.returncode, r.stdout, r.stderr)
    assert needle in r.stderr
    assert len([ln for ln in r.stderr.splitlines() if ln.strip()]) == 1 and "Traceback" not in r.stderr


def test_wrong_drone_id(daemon):
    r = gs("status", "--drone", "7", "--connect", daemon["ep"], "--timeout", "2", env=daemon["env"])
    assert r.returncode == 2
    assert "no ground station serves drone '7'" in r.stderr and "1, 2" in r.stderr


def test_no_daemon_unreachable(daemon):
    from protocol.zenoh_transport import free_tcp_port

    r = gs("status", "--connect", f"tcp/127.0.0.1:{free_tcp_port()}", "--timeout", "1", env=daemon["env"])
    assert r.returncode == 3 and "no ground station" in r.stderr


def test_bad_network_input_never_fatal(daemon):
    """Malformed mocap/telemetry, forged and unauthenticated operator requests: counted,
    answered or ignored; the daemon keeps running and says so in its status."""
    import zenoh

    from protocol.auth import OperatorCodec
    from protocol.keys import KeySpace
    from protocol.messages import OperatorReply, OperatorRequest
    from protocol.wire import decode_message, encode_message
    from protocol.zenoh_transport import open_session

    ks = KeySpace("1")
    s = open_session(connect=[daemon["ep"]])
    try:
        time.sleep(0.5)
        for payload in (b"", b"\x00garbage", b"\x93\x01\x03\xc0", os.urandom(300)):
            s.put(ks.mocap, payload)
            s.put(ks.telemetry_drone, payload)
        # wrong drone id inside the key space of drone 1: the MAC binds the id
        bad = OperatorCodec("2", bytes.fromhex("ab" * 32)).encode(OperatorRequest(1, 0.0, "takeoff", {}))
        forged = OperatorCodec("1", b"\x01" * 32).encode(OperatorRequest(2, 0.0, "takeoff", {}))
        plain = encode_message(OperatorRequest(3, 0.0, "takeoff", {}))
        codes = []
        for payload in (bad, forged, plain, b"junk"):
            for rep in s.get(ks.ctl, payload=payload, timeout=3.0, target=zenoh.QueryTarget.ALL):
                if rep.ok is not None:
                    r = decode_message(OperatorReply, rep.ok.payload.to_bytes())
                    assert not r.ok
                    codes.append(r.data["code"])
        assert codes == ["auth", "auth", "auth", "bad_request"], codes  # no MAC = bad MAC
        time.sleep(0.3)
    finally:
        s.close()
    r = gs("status", "--connect", daemon["ep"], "--json", env=daemon["env"])
    d = json.loads(r.stdout)["data"]
    assert d["bad_mocap"] >= 4 and d["bad_telemetry"] >= 4 and d["bad_requests"] >= 4
    assert d["mocap"] == "none"  # no garbage frame was taken for a position
    assert daemon["proc"].poll() is None


def test_telemetry_json_contract(daemon):
    r = gs("telemetry", "--json", "--count", "5", "--drone", "1", "--connect", daemon["ep"], "--timeout", "5",
           env=daemon["env"])
    assert r.returncode == 0, r.stderr
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) == 5
    for ln in lines:
        assert ln["drone"] == "1" and ln["source"] == "station"
        for k in ("t", "x", "y", "x_ref", "y_ref", "phi_r", "theta_r", "seq", "late_ms", "mode"):
            assert k in ln
    ts = [ln["t"] for ln in lines]
    assert all(b > a for a, b in zip(ts, ts[1:], strict=False))


def test_bad_config_is_a_clear_error(tmp_path):
    cfg = tmp_path / "bad.toml"
    cfg.write_text("[drones.1]\ntilt_maxx = 0.2\n")
    r = gs("run", "--config", str(cfg), env=_env(tmp_path, "cd" * 32), timeout=30)
    assert r.returncode == 2
    assert "drones.1.tilt_maxx: unknown key" in r.stderr
    assert "Traceback" not in r.stderr


def test_sigterm_clean_shutdown(daemon):
    p = daemon["proc"]
    p.send_signal(signal.SIGTERM)
    assert p.wait(15) == 0
    text = daemon["log"].read_text()
    assert "shutdown" in text and "stopped" in text and "Traceback" not in text
