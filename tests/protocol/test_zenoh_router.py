"""Zenoh as deployed across hosts: ``groundstation router`` (with deploy/zenoh/router.json5)
between the station (``groundstation run``), the drone emulator (``drone-emulator run``) and
the CLI, each a zenoh **client** connected only to the router (docs/protocol.md
"Deployment").

Must show: the CLI's ``status`` is answered through the router; the station sees fresh mocap
from the emulator and the drone's telemetry (drone_mode "idle"); the CLI's telemetry sees the
drone; a plain zenoh client reads the declared encoding of every kind of sample (station
telemetry, drone telemetry, mocap, an operator reply of the station and of the drone).
Everything on 127.0.0.1 with free ports, in bounded time (generous bounds: the programs
import scipy/python-control on a shared 2-core machine).
"""

from __future__ import annotations

import json
import os
import queue
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
import zenoh

from protocol.zenoh_transport import free_tcp_port, open_session

ROOT = Path(__file__).resolve().parents[2]
PY = sys.executable
KEY = "cd" * 32
pytestmark = pytest.mark.timeout(240)


def env_for(tmp: Path) -> dict[str, str]:
    env = dict(os.environ)
    env["MAMBO_DRONE_KEY"] = KEY
    env["MAMBO_KEY_DIR"] = str(tmp / "keys")
    env["PYTHONPATH"] = str(ROOT) + os.pathsep + env.get("PYTHONPATH", "")
    return env


class Proc:
    """A subprocess whose output is collected by a thread (readable while it runs)."""

    def __init__(self, name: str, argv: list[str], env: dict[str, str], cwd: Path) -> None:
        self.name = name
        self.p = subprocess.Popen(argv, env=env, cwd=cwd, stdout=subprocess.PIPE,
                                  stderr=subprocess.STDOUT, text=True, bufsize=1)
        self.lines: queue.SimpleQueue[str] = queue.SimpleQueue()
        self.out: list[str] = []
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        assert self.p.stdout is not None
        for line in self.p.stdout:
            self.out.append(line)
            self.lines.put(line)

    def wait_line(self, needle: str, timeout: float) -> str:
        t_end = time.monotonic() + timeout
        while time.monotonic() < t_end:
            try:
                line = self.lines.get(timeout=0.2)
            except queue.Empty:
                if self.p.poll() is not None:
                    break
                continue
            if needle in line:
                return line
        pytest.fail(f"{self.name}: no {needle!r} within {timeout:g} s:\n{self.text()}")

    def text(self) -> str:
        return "".join(self.out[-60:])

    def stop(self) -> None:
        if self.p.poll() is None:
            self.p.send_signal(signal.SIGTERM)
            try:
                self.p.wait(20)
            except subprocess.TimeoutExpired:
                self.p.kill()
                self.p.wait(5)


def start_router(env: dict[str, str], *args: str, proto: str = "tcp") -> tuple[Proc, str]:
    """``groundstation router ARGS --listen PROTO/127.0.0.1:<free port>``, once it says it
    is ready; (the process, the endpoint)."""
    for _attempt in range(3):  # a free port may be taken meanwhile: retry on another
        ep = f"{proto}/127.0.0.1:{free_tcp_port()}"
        r = Proc("router", [PY, "-m", "groundstation.cli", "router", *args, "--listen", ep],
                 env, ROOT)
        t_end = time.monotonic() + 60
        while time.monotonic() < t_end and r.p.poll() is None:
            try:
                line = r.lines.get(timeout=0.2)
            except queue.Empty:
                continue
            if "ready" in line:
                assert ep in line, line
                return r, ep
        r.stop()
    pytest.fail("router did not start:\n" + r.text())


def gs(*args: str, env: dict[str, str], timeout: float = 60.0) -> subprocess.CompletedProcess[str]:
    return subprocess.run([PY, "-m", "groundstation.cli", *args], env=env, cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def station_toml(path: Path, connect: str, *, zenoh_config: str = "") -> Path:
    path.write_text(
        "[station]\n"
        "listen = []\n"
        f'connect = ["{connect}"]\n'
        'zenoh_mode = "client"\n'
        f'zenoh_config = "{zenoh_config}"\n'
        'command_udp = ""\n'
        "status_every = 0.0\n"
        "[drones.1]\n")
    return path


@pytest.fixture(scope="module")
def stack(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict[str, Any]]:
    """router <- station, emulator (clients); the CLI's config is the station's."""
    tmp = tmp_path_factory.mktemp("router")
    env = env_for(tmp)
    procs: list[Proc] = []
    try:
        router, ep = start_router(env, "--config", str(ROOT / "deploy/zenoh/router.json5"))
        procs.append(router)
        gs_toml = station_toml(tmp / "gs.toml", ep)
        em_toml = tmp / "emu.toml"
        em_toml.write_text(
            "[runtime]\n"
            "listen = []\n"
            f'connect = ["{ep}"]\n'
            'zenoh_mode = "client"\n'
            'command_udp = ""\n')
        procs.append(Proc("station", [PY, "-m", "groundstation.cli", "run", "--config",
                                      str(gs_toml)], env, ROOT))
        procs.append(Proc("emulator", [PY, "-m", "drone_emulator", "run", "--config",
                                       str(em_toml)], env, ROOT))
        yield {"ep": ep, "env": env, "gs_toml": gs_toml, "procs": procs, "tmp": tmp}
    finally:
        for p in reversed(procs):
            p.stop()


def logs(stack: dict[str, Any]) -> str:
    return "\n".join(f"--- {p.name} (rc {p.p.poll()}):\n{p.text()}" for p in stack["procs"])


def status_until(stack: dict[str, Any], pred: Any, timeout: float) -> dict[str, Any]:
    """``groundstation status --json`` (the CLI as a client of the router) until ``pred``."""
    t_end = time.monotonic() + timeout
    last: Any = None
    while time.monotonic() < t_end:
        r = gs("status", "--config", str(stack["gs_toml"]), "--json", "--timeout", "5",
               env=stack["env"])
        if r.returncode == 0:
            last = json.loads(r.stdout)["data"]
            if pred(last):
                return last
        else:
            last = (r.returncode, r.stderr.strip())
        for p in stack["procs"]:
            assert p.p.poll() is None, logs(stack)
        time.sleep(0.5)
    pytest.fail(f"status never satisfied the condition within {timeout:g} s; last: {last}\n{logs(stack)}")


def test_status_mocap_and_drone_telemetry_through_the_router(stack: dict[str, Any]) -> None:
    d = status_until(stack, lambda d: d.get("mocap") == "fresh" and d.get("drone_mode") == "idle",
                     timeout=120)
    assert d["mode"] == "idle"
    assert d["command_path"] == "zenoh"


def test_cli_telemetry_through_the_router(stack: dict[str, Any]) -> None:
    status_until(stack, lambda d: d.get("drone_mode") == "idle", timeout=120)
    r = gs("telemetry", "--config", str(stack["gs_toml"]), "--json", "--count", "3", "--source",
           "drone", "--timeout", "20", env=stack["env"])
    assert r.returncode == 0, (r.stderr, logs(stack))
    lines = [json.loads(x) for x in r.stdout.splitlines()]
    assert len(lines) == 3 and all(x["source"] == "drone" and x["drone"] == "1" for x in lines)


def test_every_sample_declares_its_encoding(stack: dict[str, Any]) -> None:
    """A plain zenoh client (no project code on the receiving side but the session factory)
    reads the encoding of each kind of sample and of the operator replies."""
    from protocol.auth import OperatorCodec
    from protocol.messages import OperatorReply, OperatorRequest
    from protocol.wire import decode_message

    status_until(stack, lambda d: d.get("mocap") == "fresh" and d.get("drone_mode") == "idle",
                 timeout=120)
    seen: dict[str, str] = {}
    lock = threading.Lock()

    def cb(sample: zenoh.Sample) -> None:
        with lock:
            seen.setdefault(str(sample.key_expr), str(sample.encoding))

    s = open_session(connect=[stack["ep"]], mode="client")
    try:
        sub = s.declare_subscriber("mambo/1/**", cb)
        want = {
            "mambo/1/telemetry/station": "application/msgpack;mambo.StationTelemetry",
            "mambo/1/telemetry/drone": "application/octet-stream;mambo.DroneTelemetry",
            "mambo/1/telemetry/forwarded/drone": "application/octet-stream;mambo.DroneTelemetry",
            "mambo/1/mocap": "application/octet-stream;mambo.MocapFrame",
        }
        t_end = time.monotonic() + 20
        while time.monotonic() < t_end and not set(want) <= set(seen):
            time.sleep(0.1)
        with lock:
            assert {k: seen.get(k) for k in want} == want, seen
        sub.undeclare()
        codecs = {t: OperatorCodec("1", bytes.fromhex(KEY), target=t) for t in ("station", "drone")}
        for key, seq, target in (("mambo/1/ctl", int(time.time()) + 100, "station"),
                                 ("mambo/1/ctl/drone", 1, "drone")):
            payload = codecs[target].encode(OperatorRequest(seq, 0.0, "status", {}))
            replies = [r.ok for r in s.get(key, payload=payload, timeout=10.0) if r.ok is not None]
            assert replies, key
            assert str(replies[0].encoding) == "application/msgpack;mambo.OperatorReply", key
            assert isinstance(decode_message(OperatorReply, replies[0].payload.to_bytes()),
                              OperatorReply)
    finally:
        s.close()
