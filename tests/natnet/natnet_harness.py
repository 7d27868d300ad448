"""NatNet test harness (imported by the tests/natnet modules): the emulator's NatNet server in its own process (optionally in a
private network namespace), OptiTrack's client in another, expected poses to float32.

Multicast on loopback, as found on this machine: ``lo`` has no MULTICAST flag, yet a
socket that joins a group on 127.0.0.1 receives what a sender with ``IP_MULTICAST_IF =
127.0.0.1`` sends (libmotioncapture and ``NatNetSource`` join on the configured interface,
so they run in the normal namespace). OptiTrack's Python client joins on and *binds its
data socket to* ``local_ip_address``; on Linux a socket bound to a unicast address never
receives multicast, so with it multicast only works with ``local_ip_address = 0.0.0.0``,
which joins on the interface of the route to the group -- eth0 here. Rather than change
this host's routes, those tests run server and client in a new network namespace (``unshare
-n``; as non-root ``unshare -rn``) whose only interface is ``lo``, brought up with a route
``224.0.0.0/4 dev lo``; the client joins it with ``nsenter``. The namespace lives as long
as the server process. Neither ``lo``'s flags nor this host's routes are touched.
"""

from __future__ import annotations

import json
import os
import shutil
import socket
import struct
import subprocess
import sys
from pathlib import Path
from typing import Any

import pytest

from drone_emulator.natnet_server import MOTIVE_VERSION, demo_pose, parse_version, y_up_from_z_up

REPO = Path(__file__).resolve().parents[2]
RATE = 120.0
MOTIVE_OF = {v: MOTIVE_VERSION[parse_version(v)] for v in ("3.0", "4.1")}
NETNS_SETUP = "ip link set lo up && ip route add 224.0.0.0/4 dev lo && exec \"$0\" \"$@\""


def free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def f32(v: float) -> float:
    """``v`` rounded to float32, as a Python float (what a NatNet client unpacks)."""
    return float(struct.unpack("<f", struct.pack("<f", v))[0])


def project_pose(k: int) -> tuple[float, ...]:
    """Demo pose ``k`` in the project frame, ``(x, y, z, qw, qx, qy, qz)``, to float32."""
    return tuple(f32(v) for v in demo_pose(k))


def wire_pose(k: int, up: str) -> tuple[list[float], list[float]]:
    """Demo pose ``k`` as the server puts it on the wire: position and NatNet-order
    quaternion ``(qx, qy, qz, qw)`` in the stream's frame (y up = Motive's default)."""
    x, y, z, qw, qx, qy, qz = demo_pose(k)
    if up == "y":
        x, y, z = y_up_from_z_up(x, y, z)
        qx, qy, qz = y_up_from_z_up(qx, qy, qz)
    return [f32(x), f32(y), f32(z)], [f32(qx), f32(qy), f32(qz), f32(qw)]


def frame_of(x: float) -> int:
    """The demo trajectory encodes its frame number in x (1 mm per frame)."""
    return round(1000 * x)


def netns_commands() -> tuple[list[str], list[str]]:
    """(prefix to start a process in a new network namespace, prefix to join it with
    ``{pid}`` to fill in)."""
    if shutil.which("unshare") is None or shutil.which("nsenter") is None:
        pytest.fail("multicast tests with OptiTrack's client need unshare and nsenter")
    if os.geteuid() == 0:
        return ["unshare", "-n", "--"], ["nsenter", "--net=/proc/{pid}/ns/net", "--"]
    return (
        ["unshare", "-r", "-n", "--"],
        ["nsenter", "--preserve-credentials", "-U", "-n", "-t", "{pid}", "--"],
    )


class ServerProc:
    """``python -m drone_emulator.natnet_server`` (demo trajectory, frame number = pose k)."""

    def __init__(
        self,
        *,
        version: str = "3.0",
        up: str = "z",
        multicast: str | None = None,
        netns: bool = False,
        body: str = "mambo1",
        body_id: int = 1,
        duration: float = 20.0,
        bind: str = "127.0.0.1",
    ) -> None:
        self.version, self.up, self.multicast, self.netns = version, up, multicast, netns
        self.bind = bind
        self.data_port = free_udp_port()
        cmd = [sys.executable, "-m", "drone_emulator.natnet_server", "--host", bind,
               "--command-port", "0", "--data-port", str(self.data_port), "--rate", str(RATE),
               "--duration", str(duration), "--natnet-version", version, "--up-axis", up,
               "--body", body, "--body-id", str(body_id)]  # fmt: skip
        if multicast:
            cmd += ["--multicast", multicast]
        self.join_prefix: list[str] = []
        if netns:
            start, join = netns_commands()
            cmd = [*start, "sh", "-c", NETNS_SETUP, *cmd]
        self.proc = subprocess.Popen(
            cmd, cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )  # fmt: skip
        assert self.proc.stdout is not None
        line = self.proc.stdout.readline()
        if not line.startswith("natnet-server ready"):
            self.stop()
            pytest.fail(f"NatNet server did not start: {line!r} {self.proc.stderr.read()!r}")
        self.command_port = int(line.split()[2].rsplit(":", 1)[1])
        if netns:
            self.join_prefix = [a.replace("{pid}", str(self.proc.pid)) for a in join]

    def stop(self) -> str:
        if self.proc.poll() is None:
            self.proc.terminate()
        try:
            out, _ = self.proc.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            out, _ = self.proc.communicate()
        return out or ""

    def official_client(self, *, frames: int = 120, timeout: float = 30.0) -> dict[str, Any]:
        """Run OptiTrack's client (tests/natnet/official_client.py) against this server;
        in multicast it listens on 0.0.0.0 (see the module docstring)."""
        cmd = [*self.join_prefix, sys.executable, str(REPO / "tests/natnet/official_client.py"),
               "--server-ip", self.bind, "--command-port", str(self.command_port),
               "--data-port", str(self.data_port), "--frames", str(frames),
               "--timeout", str(timeout)]  # fmt: skip
        if self.multicast:
            cmd += ["--local-ip", "0.0.0.0", "--multicast", self.multicast]
        else:
            cmd += ["--local-ip", "127.0.0.1"]
        r = subprocess.run(
            cmd, cwd=REPO, capture_output=True, text=True, timeout=timeout + 30,
            env={**os.environ, "PYTHONPATH": str(REPO)},
        )  # fmt: skip
        assert r.returncode == 0, r.stderr
        result: dict[str, Any] = json.loads(r.stdout.strip().splitlines()[-1])
        return result


