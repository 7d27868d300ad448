"""End to end with real processes on loopback: ``drone-emulator run`` + ``groundstation run``
+ the CLI. The drone takes off, hovers at ~1 m, follows a go-to target and a short
scenario, lands; all observed through ``groundstation telemetry --json --count N``; the
daemon's MCAP recording is complete and readable. Then the NatNet path (real client
library) and SIGTERM while flying (the drone is landed)."""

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

pytestmark = pytest.mark.slow


def _env(tmp: Path) -> dict[str, str]:
    import secrets

    env = dict(os.environ)
    env["MAMBO_DRONE_KEY"] = secrets.token_hex(32)
    env["MAMBO_KEY_DIR"] = str(tmp / "keys")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Rig:
    def __init__(self, tmp: Path, natnet: bool = False) -> None:
        from protocol.zenoh_transport import free_tcp_port, free_udp_port

        self.tmp = tmp
        self.env = _env(tmp)
        self.ep = f"tcp/127.0.0.1:{free_tcp_port()}"
        self.rec = tmp / "flight.mcap"
        self.gs_log = open(tmp / "gs.log", "w")
        self.em_log = open(tmp / "em.log", "w")
        gs_extra: list[str] = []
        em_extra: list[str] = []
        if natnet:  # mocap through the emulator's NatNet server and the real client library
            port = free_udp_port()
            cfg = tmp / "natnet.toml"
            cfg.write_text(f'[drones.1]\nmocap = "natnet"\nnatnet_port = {port}\nrigid_body = "mambo1"\n')
            gs_extra = ["--config", str(cfg)]
            em_extra = ["--natnet", str(port)]
        self.em = subprocess.Popen(
            [PY, "-m", "drone_emulator", "run", "--connect", self.ep, "--seed", "7", "--log-level", "WARNING",
             *em_extra],
            env=self.env, cwd=ROOT, stdout=self.em_log, stderr=subprocess.STDOUT)
        if natnet:
            time.sleep(1.0)  # let the NatNet server bind before the station probes it
        self.gs = subprocess.Popen(
            [PY, "-m", "groundstation.cli", "run", "--listen", self.ep, "--record", str(self.rec), *gs_extra],
            env=self.env, cwd=ROOT, stdout=self.gs_log, stderr=subprocess.STDOUT)

    def cli(self, *args: str, timeout: float = 30.0) -> subprocess.CompletedProcess:
        return subprocess.run([PY, "-m", "groundstation.cli", *args, "--connect", self.ep], env=self.env,
                              cwd=ROOT, capture_output=True, text=True, timeout=timeout)

    def op(self, *args: str) -> subprocess.CompletedProcess:
        """An operator command (``status``, ``takeoff``, ``goto`` ...) as a user runs it, with the
        CLI's own default ``--timeout`` (5 s for the reply): run again when it found no
        station at all (rc 3, "no ground station running"), at most twice. That message comes
        from the CLI's first-contact probe (``groundstation.commands.operator.PROBE``, 1.5 s
        from its own session's start, not extended by ``--timeout``) before anything was sent:
        at load 11 the new CLI process did not see the daemon's liveliness token in time once,
        the daemon running and answering the next one. Anything else is returned as it is: a
        request sent and not answered within the timeout (rc 3 "no reply") fails the test, and
        three misses in a row (a daemon that stopped answering) too."""
        for _ in range(3):
            self.check_alive()
            r = self.cli(*args)
            if not (r.returncode == 3 and "no ground station running" in r.stderr):
                return r
        return r

    def status(self) -> dict:
        """The daemon's ``status --json`` data (see :meth:`op`)."""
        r = self.op("status", "--json")
        assert r.returncode == 0, f"status: rc {r.returncode}: {r.stderr}\n--- gs.log ---\n{self.log()}"
        return json.loads(r.stdout)["data"]

    def sample(self, n: int = 60) -> tuple[dict, dict, list[dict]]:
        """Newest drone and station lines from ``telemetry --json --count n``."""
        r = self.cli("telemetry", "--drone", "1", "--json", "--count", str(n), "--timeout", "10")
        assert r.returncode == 0, r.stderr
        lines = [json.loads(x) for x in r.stdout.splitlines()]
        for ln in lines:  # the contract
            assert ln["drone"] == "1" and ln["source"] in ("drone", "station") and isinstance(ln["t"], float)
            keys = ("x", "y", "z", "mode") if ln["source"] == "drone" else (
                "x", "y", "x_ref", "y_ref", "phi_r", "theta_r", "seq", "late_ms")
            assert all(k in ln for k in keys), ln
        d = [ln for ln in lines if ln["source"] == "drone"]
        s = [ln for ln in lines if ln["source"] == "station"]
        assert d and s, lines[:3]
        return d[-1], s[-1], lines

    def wait_for(self, pred, timeout: float, what: str) -> tuple[dict, dict]:
        t_end = time.monotonic() + timeout
        last = None
        while time.monotonic() < t_end:
            self.check_alive()
            d, s, _ = self.sample()
            last = (d, s)
            if pred(d, s):
                return d, s
        pytest.fail(f"timeout waiting for {what}; last drone={last and last[0]}, station={last and last[1]}"
                    f"\n--- gs.log ---\n{self.log()}")

    def check_alive(self) -> None:
        assert self.gs.poll() is None, self.log()
        assert self.em.poll() is None, (self.tmp / "em.log").read_text()

    def log(self) -> str:
        self.gs_log.flush()
        return (self.tmp / "gs.log").read_text()[-4000:]

    def close(self) -> None:
        for p in (self.gs, self.em):
            if p.poll() is None:
                p.send_signal(signal.SIGINT)
        for p in (self.gs, self.em):
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
                p.wait(5)
        self.gs_log.close()
        self.em_log.close()


@pytest.fixture
def rig(tmp_path):
    r = Rig(tmp_path)
    try:
        yield r
    finally:
        r.close()


def test_fly_takeoff_hover_goto_scenario_land(rig, tmp_path):
    # mocap must be flowing before the station accepts a take-off
    t_end = time.monotonic() + 30
    while True:
        r = rig.cli("status", "--json", "--timeout", "3")
        if r.returncode == 0 and json.loads(r.stdout)["data"]["mocap"] == "fresh":
            break
        assert time.monotonic() < t_end, f"no mocap: {r.stdout} {r.stderr}\n{rig.log()}"
        time.sleep(0.5)
    r = rig.op("takeoff")
    assert r.returncode == 0, r.stderr
    assert "taking off" in r.stdout
    # hover at ~1 m
    d, s = rig.wait_for(lambda d, s: d["mode"] == "flight" and abs(d["z"] - 1.0) < 0.1 and s["mode"] == "flight",
                        40, "hover at 1 m")
    assert abs(d["x"]) < 0.3 and abs(d["y"]) < 0.3
    # the commands travel as UDP datagrams (the drone said hello on the station's port)
    st = rig.status()
    assert st["command_path"].startswith("udp 127.0.0.1:"), st
    assert st["drone_bad_mac"] == 0 and st["drone_accepted"] > 50 and st["redundancy"] >= 1
    # go-to: refused outside the volume, accepted inside, followed
    r = rig.op("goto", "--x", "3", "--y", "0")
    assert r.returncode == 1 and "outside the flight volume" in r.stderr
    r = rig.op("goto", "--x", "-0.5", "--y", "0.3")
    assert r.returncode == 0, r.stderr
    d, s = rig.wait_for(lambda d, s: abs(d["x"] + 0.5) < 0.08 and abs(d["y"] - 0.3) < 0.08, 40, "go-to (-0.5, 0.3)")
    assert s["x_ref"] == -0.5 and s["y_ref"] == 0.3
    assert abs(d["z"] - 1.0) < 0.15
    # a short step scenario from a file (the paper's runs 45 s: same code path)
    sc = tmp_path / "steps.csv"
    sc.write_text("t,x,y\n0,0.0,0.0\n4,0.2,-0.3\n")
    r = rig.op("scenario", str(sc))
    assert r.returncode == 0, r.stderr
    d, s = rig.wait_for(lambda d, s: s["x_ref"] == 0.2 and abs(d["x"] - 0.2) < 0.08 and abs(d["y"] + 0.3) < 0.08,
                        45, "scenario second step")
    st = rig.status()
    # overruns are counted, not judged: a loaded host (a CPU hog on both cores) makes a few
    # (6 seen); the figures live in bench/. A sanity bound: under 5 % of the ticks.
    assert st["overruns"] <= 0.05 * st["ticks"] and st["fsp"] is True
    # land
    r = rig.op("land")
    assert r.returncode == 0 and "landing" in r.stdout
    d, s = rig.wait_for(lambda d, s: d["mode"] in ("landed", "idle") and d["z"] < 0.1 and s["mode"] == "idle",
                        40, "landed")
    # clean stop; the recording has every sample and reads back
    rig.gs.send_signal(signal.SIGINT)
    assert rig.gs.wait(20) == 0
    from groundstation.recording import read_recording

    rec = read_recording(rig.rec)
    topics = {}
    for topic, _t, _msg in rec:
        topics[topic] = topics.get(topic, 0) + 1
    assert topics.get("/mambo/1/station", 0) > 300 and topics.get("/mambo/1/drone", 0) > 300
    st_msgs = [m for tp, _t, m in rec if tp == "/mambo/1/station"]
    seqs = [m["seq"] for m in st_msgs if m["sent"]]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))  # no station sample missing
    print(f"\nrecording: {topics}")


def test_natnet_path_flies_and_sigterm_lands(tmp_path):
    """The station flies the emulated drone from NatNet frames received through the real
    client library (motioncapture) instead of the zenoh mocap topic; SIGTERM while flying
    makes the station land the drone before it exits."""
    rig = Rig(tmp_path, natnet=True)
    try:
        t_end = time.monotonic() + 30
        while True:
            r = rig.cli("takeoff")
            if r.returncode == 0:
                break
            # still starting (no station yet: rc 3), no NatNet frames or no drone telemetry
            # yet (refused: rc 1)
            assert (r.returncode == 3 and "no ground station running" in r.stderr) or (
                r.returncode == 1 and ("mocap" in r.stderr or "no telemetry from drone" in r.stderr)), r.stderr
            assert time.monotonic() < t_end, rig.log()
            time.sleep(0.5)
        d, s = rig.wait_for(lambda d, s: d["mode"] == "flight" and abs(d["z"] - 1.0) < 0.1, 40, "hover via NatNet")
        r = rig.op("goto", "--x", "0.3", "--y", "-0.2")
        assert r.returncode == 0, r.stderr
        d, s = rig.wait_for(lambda d, s: abs(d["x"] - 0.3) < 0.08 and abs(d["y"] + 0.2) < 0.08, 40, "go-to via NatNet")
        assert abs(s["x"] - d["x"]) < 0.05  # the station's mocap position is the drone's
        rig.gs_log.flush()  # the whole log: on a loaded host "late" warnings fill rig.log()'s tail
        assert "natnet_connected" in (rig.tmp / "gs.log").read_text()
        rig.gs.send_signal(signal.SIGTERM)
        assert rig.gs.wait(20) == 0
        text = rig.log()
        # the station told the drone to land and kept ticking until the drone reported it was down
        assert "landing=True" in text and "old=flight new=landing" in text
        assert "all_landed" in text, text
    finally:
        rig.close()
