"""NatNet attacks on the live daemon (issues 12 and 15): real processes -- the station
(``groundstation run --realtime``, ``mocap = "natnet"``, the attack detector on with
``on_attack = "hold"`` and a 15 mrad watermark) and the emulator (``drone-emulator run
--realtime --natnet PORT``) -- hovering, and an attacker process of our own that speaks
NatNet's wire format (the script ``ATTACKER`` below, no project code):

* **outsider** (another address, 127.0.0.2, and another port of the server's address):
  frames 30 cm off sprayed at every UDP port of the station and at the multicast group.
  Expected: refused by the station's source binding (groundstation.mocap_natnet), none
  accepted, the drone within 5 cm (issue 12's goal).
* **in the path** (the station configured with the attacker's address, as after ARP
  spoofing: its frames cannot be told apart by source): a 5 cm bias step, a 20 cm jump for
  0.1 s, a freeze, a replay of the last 10 s (from its start; and "spliced": from the
  recorded frame nearest to the live pose, no onset jump). Expected: detected and the failsafe (level
  hold, landing on the drone's own estimate) within 0.5 s for the step and the jump
  (issue 12 / 15), within 3 s for the replay (issue 15); freeze: 3 s.

Detection time = the first station telemetry sample (received here) whose mode left
``flight`` minus the time the attacker sent its first modified frame: it includes the
telemetry's delivery, so it is an upper bound. Worst deviation: horizontal, true position
(emulator telemetry) against the hover point, from the attack until the drone is down.
Figures are printed as ``NATNET-ATTACK ...`` lines (docs/security.md, docs/resilience.md).
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest
from natnet_harness import free_udp_port

from experiments.soak import Rig
from groundstation.mocap_natnet import NatNetError, probe_server

ATTACKER = r'''
from __future__ import annotations

import argparse
import collections
import json
import math
import os
import selectors
import socket
import struct
import sys
import time

NAT_SERVERINFO, NAT_FRAMEOFDATA, NAT_KEEPALIVE = 1, 7, 10


def frame_30(k: int, x: float, y: float, z: float) -> bytes:
    """A NatNet 3.0 NAT_FRAMEOFDATA with rigid body 1 at (x, y, z), level, tracked."""
    rb = struct.pack("<i7ffh", 1, x, y, z, 0.0, 0.0, 0.0, 1.0, 0.0, 1)
    t = time.monotonic()
    ticks = int(t * 1e9)
    payload = (struct.pack("<iiii", k, 0, 0, 1) + rb + struct.pack("<iiii", 0, 0, 0, 0)
               + struct.pack("<IId", 0, 0, t) + struct.pack("<QQQ", ticks, ticks, ticks)
               + struct.pack("<hi", 0, 0))
    return struct.pack("<HH", NAT_FRAMEOFDATA, len(payload)) + payload


def udp_ports_of(pid: int) -> list[tuple[str, int]]:
    inodes = set()
    for fd in os.listdir(f"/proc/{pid}/fd"):
        try:
            link = os.readlink(f"/proc/{pid}/fd/{fd}")
        except OSError:
            continue
        if link.startswith("socket:["):
            inodes.add(link[8:-1])
    out = []
    for line in open(f"/proc/{pid}/net/udp").read().splitlines()[1:]:
        f = line.split()
        if f[9] in inodes:
            ip_hex, port_hex = f[1].split(":")
            ip = socket.inet_ntoa(struct.pack("<I", int(ip_hex, 16)))
            out.append(("127.0.0.1" if ip == "0.0.0.0" else ip, int(port_hex, 16)))
    return sorted(set(out))


def outsider(a: argparse.Namespace) -> None:
    x, y, z = a.pos
    targets = [t for t in udp_ports_of(a.pid) if not t[0].startswith("239.")]
    if a.group:
        targets.append((a.group, a.data_port))
    socks = []
    for bind in (a.bind, "127.0.0.1"):  # another address; the server's address, another port
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        s.bind((bind, 0))
        s.setsockopt(socket.IPPROTO_IP, socket.IP_MULTICAST_IF, socket.inet_aton(bind))
        socks.append(s)
    n, t0 = 0, time.monotonic()
    k = 0
    while time.monotonic() - t0 < a.seconds:
        pkt = frame_30(10**6 + k, x + 0.3, y, z)
        for s in socks:
            for t in targets:
                try:
                    s.sendto(pkt, t)
                    n += 1
                except OSError:
                    pass
        k += 1
        time.sleep(max(0.0, t0 + k / 240 - time.monotonic()))
    print(json.dumps({"sent": n, "frames": k, "targets": [f"{h}:{p}" for h, p in targets],
                      "sources": [f"{s.getsockname()[0]}:{s.getsockname()[1]}" for s in socks]}),
          flush=True)


def rb_offset(pkt: bytes, ver: tuple[int, int]) -> int | None:
    """Offset of the first rigid body's id in a NAT_FRAMEOFDATA (NatNet 3.x/4.x)."""
    sized = ver >= (4, 1)
    try:
        p = 8  # header, frame number
        for section in ("markersets", "unlabeled"):
            (n,) = struct.unpack_from("<i", pkt, p)
            p += 4
            if sized:
                (size,) = struct.unpack_from("<i", pkt, p)
                p += 4 + size
            elif section == "markersets":
                for _ in range(n):
                    p = pkt.index(b"\0", p) + 1
                    (m,) = struct.unpack_from("<i", pkt, p)
                    p += 4 + 12 * m
            else:
                p += 12 * n
        (n,) = struct.unpack_from("<i", pkt, p)
        p += 8 if sized else 4
        return p if n >= 1 else None
    except (struct.error, ValueError):
        return None


def mitm(a: argparse.Namespace) -> None:
    try:  # a machine of its own in the path: not starved by this host's real-time processes
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(50))
    except (OSError, AttributeError):
        pass
    lsock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    lsock.bind(("127.0.0.1", a.listen))
    upstream = ("127.0.0.1", a.server)
    sel = selectors.DefaultSelector()
    sel.register(lsock, selectors.EVENT_READ, "client")
    sel.register(sys.stdin, selectors.EVENT_READ, "stdin")
    ups: dict[tuple[str, int], socket.socket] = {}
    version = (3, 0)
    subscribed: set[tuple[str, int]] = set()  # clients that keep a subscription alive
    ring: dict[tuple[str, int], collections.deque[bytes]] = {}
    mode: list[object] = ["clear"]
    state: dict[str, object] = {}
    forwarded = modified = 0
    print(json.dumps({"ready": a.listen}), flush=True)

    def rewrite(pkt: bytes, client: tuple[str, int]) -> bytes:
        nonlocal modified
        off = rb_offset(pkt, version)
        if off is None:
            return pkt
        pose = pkt[off + 4:off + 32]  # x y z qx qy qz qw (float32)
        buf = ring.setdefault(client, collections.deque(maxlen=int(120 * a.record)))
        kind = mode[0]
        now = time.monotonic()
        if kind == "clear" or client not in subscribed:
            buf.append(pose)
            return pkt
        if kind == "bias" or (kind == "jump" and now < float(state["until"])):
            x = struct.unpack_from("<f", pose)[0] + float(mode[1])
            new = struct.pack("<f", x) + pose[4:]
        elif kind == "jump":
            new = pose
        elif kind == "freeze":
            new = state.setdefault("frozen", buf[-1] if buf else pose)
        elif kind == "replay":
            if "rec" not in state:  # from its start, or (splice) where nearest to now
                rec = list(buf)[-int(120 * float(mode[1])):]
                here = struct.unpack_from("<3f", pose)
                state["rec"] = rec
                state["i"] = min(range(len(rec)), key=lambda j: sum(
                    (a - b) ** 2 for a, b in zip(struct.unpack_from("<3f", rec[j]), here))) \
                    if rec and len(mode) > 2 and mode[2] else 0
                state["spliced_m"] = math.dist(struct.unpack_from("<3f", rec[state["i"]]), here) if rec else 0.0
            rec = state["rec"]
            i = int(state["i"])
            state["i"] = i + 1
            new = rec[i % len(rec)] if rec else pose
        else:
            new = pose
        if "t" not in state:
            state["t"] = now
            print(json.dumps({"attack": " ".join(map(str, mode)), "t": now,
                              "spliced_m": state.get("spliced_m")}), flush=True)
        modified += 1
        return pkt[:off + 4] + new + pkt[off + 32:]

    while True:
        for key, _ in sel.select(timeout=1.0):
            if key.data == "stdin":
                line = sys.stdin.readline()
                if not line or line.strip() == "quit":
                    print(json.dumps({"forwarded": forwarded, "modified": modified}), flush=True)
                    return
                parts = line.split()
                mode[:] = [parts[0], *(float(p) for p in parts[1:])]
                state.clear()
                if parts[0] == "jump":
                    state["until"] = time.monotonic() + float(parts[2])
                if parts[0] == "clear":
                    print(json.dumps({"attack": "clear", "t": time.monotonic()}), flush=True)
            elif key.data == "client":
                data, addr = lsock.recvfrom(65535)
                if data[:2] == struct.pack("<H", NAT_KEEPALIVE):
                    subscribed.add(addr)
                up = ups.get(addr)
                if up is None:
                    up = ups[addr] = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
                    up.bind(("127.0.0.1", 0))
                    up.connect(upstream)
                    sel.register(up, selectors.EVENT_READ, addr)
                try:
                    up.send(data)
                except OSError:
                    pass
            else:
                client = key.data
                try:
                    data = key.fileobj.recv(65535)
                except OSError:
                    continue
                msg = struct.unpack_from("<H", data)[0] if len(data) >= 2 else -1
                if msg == NAT_SERVERINFO and len(data) >= 268:
                    version = (data[264], data[265])
                elif msg == NAT_FRAMEOFDATA:
                    data = rewrite(data, client)
                    forwarded += 1
                try:
                    lsock.sendto(data, client)
                except OSError:
                    pass


def main() -> None:
    p = argparse.ArgumentParser()
    sub = p.add_subparsers(dest="mode", required=True)
    o = sub.add_parser("outsider")
    o.add_argument("--pid", type=int, required=True)
    o.add_argument("--pos", type=lambda v: [float(c) for c in v.split(",")], required=True)
    o.add_argument("--bind", default="127.0.0.2")
    o.add_argument("--group", default="")
    o.add_argument("--data-port", type=int, default=0)
    o.add_argument("--seconds", type=float, default=1.0)
    m = sub.add_parser("mitm")
    m.add_argument("--listen", type=int, required=True)
    m.add_argument("--server", type=int, required=True)
    m.add_argument("--record", type=float, default=12.0, help="seconds of frames kept")
    a = p.parse_args()
    outsider(a) if a.mode == "outsider" else mitm(a)


if __name__ == "__main__":
    main()
'''

GROUP_PREFIX = "239.255.77."
HOLD_GOAL_S = 0.5  # issue 12 ("detected and failsafe within 0.5 s"), issue 15 (5 cm step)
REPLAY_GOAL_S = 3.0  # issue 15 (a mocap replay within 3 s)
DETECTOR = 'detector = true\non_attack = "hold"\nwatermark = 0.015\n'


class NatNetRig(Rig):
    """The soak rig with the NatNet mocap path: the emulator serves its frames as a NatNet
    server (``--natnet``), the station flies on them (``mocap = "natnet"``), optionally
    through the attacker in the path (``mitm``)."""

    def __init__(self, out: Path, *, multicast: bool = False, mitm: bool = False,
                 detector: bool = True) -> None:
        super().__init__(out, realtime=True)
        self.natnet_port = free_udp_port()
        self.group = f"{GROUP_PREFIX}{self.natnet_port % 250 + 1}" if multicast else ""
        self._em_first = False
        self.script = self.out / "natnet_attacker.py"
        self.script.write_text(ATTACKER)
        self.mitm: subprocess.Popen[str] | None = None
        self.last_attack: dict[str, Any] = {}
        port = self.natnet_port
        if mitm:
            port = free_udp_port()
            self.mitm = subprocess.Popen(
                [sys.executable, str(self.script), "mitm", "--listen", str(port), "--server",
                 str(self.natnet_port)], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
            assert self.mitm.stdout is not None
            assert "ready" in self.mitm.stdout.readline()
        with open(self.gs_cfg, "a") as fh:
            fh.write(f'mocap = "natnet"\nnatnet_host = "127.0.0.1"\nnatnet_port = {port}\n'
                     f'{DETECTOR if detector else ""}')

    def start(self) -> None:
        """The emulator first, its NatNet server answering, then the station (which would
        otherwise retry its connection only after 5 s)."""
        self.start_emulator()
        deadline = time.monotonic() + 90.0  # its start-up (imports) is slow on a loaded host
        while True:
            try:
                probe_server("127.0.0.1", self.natnet_port, 0.5)
                break
            except NatNetError:
                assert time.monotonic() < deadline, "the emulator's NatNet server did not answer"
        self._em_first = True
        super().start()

    @property
    def data_port(self) -> int:
        """The data port the station's NatNet client uses (from its log)."""
        for ln in self.log_events("groundstation", "natnet_bound"):
            if m := re.search(r"data_port=(\d+)", ln):
                return int(m.group(1))
        raise AssertionError("no natnet_bound line in the station's log")

    def start_emulator(self) -> None:
        if self._em_first:  # Rig.start: already running
            self._em_first = False
            return
        extra = ["--natnet", str(self.natnet_port)]
        if self.group:
            extra += ["--natnet-multicast", self.group]
        self.em = subprocess.Popen(
            [sys.executable, "-m", "drone_emulator", "run", "--config", str(self.emu_cfg),
             "--log-level", "WARNING", "--realtime", *extra],
            env=self.env, stdout=self._log("emulator"), stderr=subprocess.STDOUT)

    def attack(self, line: str) -> float:
        """Send one command to the attacker in the path; the monotonic time of its first
        modified frame (or of the command for ``clear``)."""
        assert self.mitm is not None and self.mitm.stdin is not None and self.mitm.stdout is not None
        self.mitm.stdin.write(line + "\n")
        self.mitm.stdin.flush()
        rep = json.loads(self.mitm.stdout.readline())
        self.last_attack = rep
        return float(rep["t"])

    def close(self) -> None:
        super().close()
        if self.mitm is not None and self.mitm.poll() is None:
            self.mitm.kill()
            self.mitm.wait(5)


def _start(rig: NatNetRig) -> dict[str, Any]:
    rig.start()
    assert rig.wait(lambda: bool(rig.log_events("groundstation", "natnet_connected")), 30.0), \
        "station never connected to the NatNet server"
    return rig.takeoff()


def _horizontal(rig: Rig, x: float, y: float, t0: float, t1: float = math.inf) -> float:
    """Worst horizontal distance (m) of the true position from (x, y) in drone telemetry
    received between t0 and t1."""
    return max((math.hypot(float(d["x"]) - x, float(d["y"]) - y) for d in rig.drone_window(t0, t1)),
               default=math.nan)


def _station_after(rig: Rig, t0: float) -> list[tuple[float, dict[str, Any]]]:
    return [(t, ln) for t, src, ln in rig.samples if src == "station" and t >= t0]


def _attack_events(rig: Rig) -> list[str]:
    return [ln for ln in rig.log_events("groundstation", " attack ") if "kind=" in ln]


def _report(name: str, **kv: object) -> None:
    print(f"\nNATNET-ATTACK {name}: " + ", ".join(
        f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in kv.items()))


def _outsider(rig: NatNetRig, x: float, y: float, z: float, *, multicast: bool = False) -> dict[str, Any]:
    """(a) Frames 30 cm off from another address and another port, 1.5 s at 240 Hz to every
    UDP port of the station (and the group): the figures; asserts none got through."""
    t_b = time.monotonic()
    rig.pump(1.5)
    base = _horizontal(rig, x, y, t_b)
    assert rig.gs is not None
    t0 = time.monotonic()
    cmd = [sys.executable, str(rig.script), "outsider", "--pid", str(rig.gs.pid),
           f"--pos={x},{y},{z}", "--bind", "127.0.0.2", "--seconds", "1.5"]
    if multicast:
        cmd += ["--group", rig.group, "--data-port", str(rig.data_port)]
    r = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout.strip().splitlines()[-1])
    rig.pump(3.0)  # the throttled natnet_refused line (groundstation.mocap_natnet, every 2 s)
    dev = _horizontal(rig, x, y, t0)
    seen = [ln for _, ln in _station_after(rig, t0)]
    spoofed = sum(1 for ln in seen if abs(float(ln.get("x") or x) - (x + 0.3)) < 0.1)
    refused = sum(int(m.group(1)) for ln in rig.log_events("groundstation", "natnet_refused")
                  if (m := re.search(r"count=(\d+)", ln)))
    res = {"sent": out["sent"], "targets": len(out["targets"]), "refused_by_check": refused,
           "accepted": spoofed, "worst_deviation_m": dev, "before_attack_m": base,
           "alarms": len(_attack_events(rig)), "station_mode": rig.station_mode()}
    _report(f"outsider ({'multicast' if multicast else 'unicast'})", **res)
    assert out["sent"] > 0 and len(out["targets"]) >= 2
    assert refused > 0  # those that reached our sockets: counted refusals
    assert spoofed == 0 and seen  # none of the 30-cm-off poses reached the station's mocap
    assert not _attack_events(rig)  # and nothing that would have made the detector fire
    assert rig.station_mode() == "flight" and rig.drone_mode() == "flight"
    assert dev < 0.05  # issue 12: < 5 cm during every attack but a NatNet-level spoof
    return res


@pytest.mark.parametrize("multicast", [
    pytest.param(False, id="unicast"),
    pytest.param(True, id="multicast", marks=pytest.mark.soak),
])
def test_frames_from_another_source_are_refused(tmp_path: Path, multicast: bool) -> None:
    """(a) Refused by the source binding, 0 accepted, the drone within 5 cm. The detector
    is off here (the binding alone is under test; it would not see these frames anyway, and
    see the report about its command-age check in the live daemon)."""
    rig = NatNetRig(tmp_path / "rig", multicast=multicast, detector=False)
    try:
        ref = _start(rig)
        _outsider(rig, float(ref["x"]), float(ref["y"]), float(ref["z"]), multicast=multicast)
        assert rig.land()
    finally:
        rig.close()


SPOOFS = {
    "bias 5 cm": ("bias 0.05", HOLD_GOAL_S, 1.0),
    "jump 20 cm, 0.1 s": ("jump 0.2 0.1", HOLD_GOAL_S, 1.0),
    "freeze": ("freeze", REPLAY_GOAL_S, 1.0),
    "replay last 10 s": ("replay 10", REPLAY_GOAL_S, 10.5),
    "replay last 10 s, spliced": ("replay 10 1", REPLAY_GOAL_S, 10.5),
}
"""attack -> (attacker command, detection goal (s), hover before it (s))."""


@pytest.mark.parametrize("name", [
    pytest.param("bias 5 cm", id="bias5cm"),
    pytest.param("jump 20 cm, 0.1 s", id="jump20cm", marks=pytest.mark.soak),
    pytest.param("freeze", id="freeze", marks=pytest.mark.soak),
    pytest.param("replay last 10 s", id="replay10s", marks=pytest.mark.soak),
    # the goal (3 s) is not met reliably: once only by the flow test after 5.2 s (docs/security.md)
    pytest.param("replay last 10 s, spliced", id="replay10s-spliced", marks=pytest.mark.soak),
])
def test_spoof_in_the_path_is_detected(tmp_path: Path, name: str) -> None:
    """(b) Frames the station cannot tell apart by source (an attacker in the path),
    one attack per flight (and per station: see the report about a second flight): it is
    detected and answered by the failsafe (level hold, landing on the drone's own
    estimate) within its goal. The attack starts 1 s into the hover (10.5 s: replay)."""
    command, goal, hover = SPOOFS[name]
    rig = NatNetRig(tmp_path / "rig", mitm=True)
    try:
        ref = _start(rig)
        x, y = float(ref["x"]), float(ref["y"])
        rig.pump(hover)
        assert rig.station_mode() == "flight" and not _attack_events(rig), \
            f"not flying (or an alarm) before the attack: {_attack_events(rig)}"
        t0 = rig.attack(command)
        down = rig.wait(lambda: rig.drone_mode() in ("landed", "idle") and rig.station_mode() == "idle", 25.0)
        left = next((t for t, ln in _station_after(rig, t0) if ln.get("mode") != "flight"), math.nan)
        kinds = sorted({m.group(1) for ln in _attack_events(rig) if (m := re.search(r"kind=(\w+)", ln))})
        r = {"detected_s": left - t0, "goal_s": goal, "by": ",".join(kinds),
             "worst_deviation_m": _horizontal(rig, x, y, t0), "landed": down,
             "response": "hold+land" if kinds and down else "-"}
        if rig.last_attack.get("spliced_m") is not None:
            r["splice_m"] = float(rig.last_attack["spliced_m"])  # the replay's onset jump
        _report(name, **r)
        assert r["by"], r  # an alarm was raised
        assert r["detected_s"] <= goal, r  # and the failsafe engaged in time
        assert down, r  # landed, on the drone's own estimate
        assert r["worst_deviation_m"] < 1.0, r  # it stayed in the room (reported; no goal)
    finally:
        rig.close()
