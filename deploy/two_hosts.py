#!/usr/bin/env python3
"""Two hosts on one machine: the ground station and the drone emulator in two network
namespaces joined by a veth pair, with a shaped link between them, hovering under each
link profile; prints the loss table of docs/protocol.md ("Commands over a bad link").

    sudo .venv/bin/python deploy/two_hosts.py                 # the whole table (~10 min)
    sudo .venv/bin/python deploy/two_hosts.py --only udp-relay-random --hover 15 --json

Needs root (``ip netns``, ``nft``). Topology: netns ``mgs-gs`` (10.211.0.1/24, veth
``mgs-g``) and ``mgs-drone`` (10.211.0.2/24, ``mgs-d``). How the link is shaped:

* ``tc netem`` where the kernel has ``sch_netem`` (this sandbox's kernel has not: the
  script says so and uses the two below);
* **kernel loss**: an ``nft`` rule on the drone namespace's input drops each packet from the
  station with probability p (``numgen random``): real packet loss for zenoh over TCP
  (retransmission, head-of-line blocking) or UDP; nft cannot delay or reorder;
* **the project's relay on the path** (:mod:`protocol.udp_relay` in the drone namespace): the
  station's command datagrams pass through a :class:`protocol.link.LinkModel` (loss, bursts,
  jitter, reordering) before they reach the drone.

Measured per run over the hover window (from the drone's own telemetry): commands missing
at their play-out deadline = lost / (applied + recovered + lost) of the drone's jitter
buffer, commands recovered from redundancy, and the hover error RMS of the true position.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PY = sys.executable
GS, DR = "mgs-gs", "mgs-drone"
GS_IP, DR_IP = "10.211.0.1", "10.211.0.2"
KEY = "5a" * 32


@dataclass(frozen=True)
class Case:
    name: str
    transport: str
    """``udp`` (command datagrams), ``tcp`` / ``udp-zenoh`` (commands over zenoh)."""
    redundancy: int | str
    shaping: str
    """``none``, ``nft`` (kernel loss) or ``relay`` (the project's LinkModel on the path)."""
    link: dict[str, object] = field(default_factory=dict)
    label: str = ""


RANDOM = {"loss": 0.10, "delay": 0.040, "jitter": 0.015, "jitter_dist": "uniform", "reorder": 0.05,
          "reorder_gap": 1}
BURSTY = {"loss_model": "gilbert", "ge_p": 0.025, "ge_r": 0.25, "ge_1mh": 1.0, "ge_1mk": 0.0,
          "delay": 0.040, "jitter": 0.015, "jitter_dist": "uniform", "reorder": 0.05, "reorder_gap": 1}

CASES = [
    Case("udp-none", "udp", "auto", "none", label="none"),
    Case("tcp-none", "tcp", "auto", "none", label="none"),
    Case("udp-relay-random-k0", "udp", 0, "relay", RANDOM, "10 % random + 40 +- 15 ms + 5 % reorder"),
    Case("udp-relay-random", "udp", "auto", "relay", RANDOM, "10 % random + 40 +- 15 ms + 5 % reorder"),
    Case("udp-relay-bursty-k0", "udp", 0, "relay", BURSTY, "10 % bursty (GE, bursts of 4) + jitter + reorder"),
    Case("udp-relay-bursty", "udp", "auto", "relay", BURSTY, "10 % bursty (GE, bursts of 4) + jitter + reorder"),
    Case("udp-nft-random-k0", "udp", 0, "nft", {"loss": 0.10}, "10 % random (kernel)"),
    Case("udp-nft-random", "udp", "auto", "nft", {"loss": 0.10}, "10 % random (kernel)"),
    Case("tcp-nft-random-k0", "tcp", 0, "nft", {"loss": 0.10}, "10 % random (kernel)"),
    Case("tcp-nft-random", "tcp", "auto", "nft", {"loss": 0.10}, "10 % random (kernel)"),
    Case("zudp-nft-random", "udp-zenoh", "auto", "nft", {"loss": 0.10}, "10 % random (kernel)"),
]


def sh(*cmd: str, check: bool = True) -> subprocess.CompletedProcess[str]:
    return subprocess.run(cmd, capture_output=True, text=True, check=check)


def netem_available() -> bool:
    sh("ip", "netns", "add", "mgs-probe", check=False)
    r = sh("ip", "netns", "exec", "mgs-probe", "tc", "qdisc", "add", "dev", "lo", "root", "netem", "delay", "1ms",
           check=False)
    sh("ip", "netns", "del", "mgs-probe", check=False)
    return r.returncode == 0


def setup() -> None:
    teardown()
    sh("ip", "netns", "add", GS)
    sh("ip", "netns", "add", DR)
    sh("ip", "link", "add", "mgs-g", "type", "veth", "peer", "name", "mgs-d")
    sh("ip", "link", "set", "mgs-g", "netns", GS)
    sh("ip", "link", "set", "mgs-d", "netns", DR)
    for ns, dev, ip in ((GS, "mgs-g", GS_IP), (DR, "mgs-d", DR_IP)):
        sh("ip", "netns", "exec", ns, "ip", "addr", "add", f"{ip}/24", "dev", dev)
        sh("ip", "netns", "exec", ns, "ip", "link", "set", dev, "up")
        sh("ip", "netns", "exec", ns, "ip", "link", "set", "lo", "up")


def teardown() -> None:
    for ns in (GS, DR):
        sh("ip", "netns", "del", ns, check=False)


def nft_loss(p: float | None) -> None:
    """Drop packets from the station at the drone's input with probability p (None: none)."""
    sh("ip", "netns", "exec", DR, "nft", "delete", "table", "inet", "mgs", check=False)
    if not p:
        return
    n = round(1.0 / p)
    sh("ip", "netns", "exec", DR, "nft", "add", "table", "inet", "mgs")
    sh("ip", "netns", "exec", DR, "nft", "add", "chain", "inet", "mgs", "in",
       "{ type filter hook input priority 0 ; }")
    sh("ip", "netns", "exec", DR, "nft", "add", "rule", "inet", "mgs", "in", "ip", "saddr", GS_IP,
       "numgen", "random", "mod", str(n), "0", "drop")


def spawn(ns: str, args: list[str], log: Path, env: dict[str, str]) -> subprocess.Popen[bytes]:
    return subprocess.Popen(["ip", "netns", "exec", ns, PY, *args], env=env, cwd=ROOT,
                            stdout=open(log, "wb"), stderr=subprocess.STDOUT)


def cli(args: list[str], env: dict[str, str], timeout: float = 40) -> subprocess.CompletedProcess[str]:
    return subprocess.run(["ip", "netns", "exec", GS, PY, "-m", "groundstation.cli", *args],
                          env=env, cwd=ROOT, capture_output=True, text=True, timeout=timeout)


def run_case(c: Case, hover: float, tmp: Path) -> dict[str, object]:
    proto = "udp" if c.transport == "udp-zenoh" else "tcp"
    ep = f"{proto}/{GS_IP}:7447"
    env = {k: v for k, v in os.environ.items() if not k.startswith("MAMBO_")}
    env.update(MAMBO_DRONE_KEY=KEY, MAMBO_KEY_DIR=str(tmp / "keys"), PYTHONPATH=str(ROOT))
    gs_cfg = tmp / f"{c.name}-gs.toml"
    gs_cfg.write_text(f'[station]\nlisten = ["{ep}"]\nstatus_every = 0.0\n'
                      f'command_udp = "{"auto" if c.transport == "udp" else ""}"\n'
                      f'[drones.1]\nredundancy = {json.dumps(c.redundancy)}\n')
    em_udp = "" if c.transport != "udp" else ("127.0.0.1:7460" if c.shaping == "relay" else "auto")
    em_cfg = tmp / f"{c.name}-em.toml"
    em_cfg.write_text(f'[runtime]\nconnect = ["{ep}"]\ncommand_udp = "{em_udp}"\n')
    nft_loss(float(c.link["loss"]) if c.shaping == "nft" else None)  # type: ignore[arg-type]
    procs = [spawn(GS, ["-m", "groundstation.cli", "run", "--config", str(gs_cfg)], tmp / f"{c.name}-gs.log", env)]
    if c.shaping == "relay":
        sets = [a for k, v in c.link.items() for a in ("--set", f"{k}={json.dumps(v)}")]
        procs.append(spawn(DR, ["-m", "protocol.udp_relay", "--listen", "127.0.0.1:7460", "--upstream",
                                f"{GS_IP}:7448", "--seed", "3", *sets], tmp / f"{c.name}-relay.log", env))
    procs.append(spawn(DR, ["-m", "drone_emulator", "run", "--config", str(em_cfg), "--seed", "5",
                            "--log-level", "WARNING"], tmp / f"{c.name}-em.log", env))
    out: dict[str, object] = {"case": c.name}
    try:
        t_end = time.monotonic() + 60
        while True:
            r = cli(["takeoff", "--connect", ep, "--timeout", "5"], env)
            if r.returncode == 0:
                break
            if time.monotonic() > t_end:
                out["error"] = (r.stdout + r.stderr).strip()[-300:]
                return out
            time.sleep(1.0)
        time.sleep(5.0)  # settle at 1 m
        r = cli(["telemetry", "--drone", "1", "--source", "drone", "--json", "--count", str(int(hover * 50)),
                 "--connect", ep, "--timeout", "20"], env, timeout=hover * 3 + 30)
        lines = [json.loads(x) for x in r.stdout.splitlines() if x.strip()]
        st = cli(["status", "--json", "--connect", ep], env)
        status = json.loads(st.stdout)["data"] if st.returncode == 0 else {}
        cli(["land", "--connect", ep], env)
        out.update(measure(lines), command_path=status.get("command_path"), redundancy=status.get("redundancy"))
        time.sleep(4.0)
        return out
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(15)
            except subprocess.TimeoutExpired:
                p.kill()
        nft_loss(None)


def measure(lines: list[dict[str, object]]) -> dict[str, object]:
    if len(lines) < 10:
        return {"error": f"only {len(lines)} telemetry samples"}
    a, b = lines[0]["link"], lines[-1]["link"]  # type: ignore[index]

    def d(k: str) -> float:
        return float(b.get(f"jb_{k}", 0) or 0) - float(a.get(f"jb_{k}", 0) or 0)  # type: ignore[union-attr]

    applied, recovered, lost = d("applied"), d("recovered"), d("lost")
    due = applied + recovered + lost
    xs = [(float(ln["x"]), float(ln["y"])) for ln in lines]  # type: ignore[arg-type]
    x0 = sum(x for x, _ in xs) / len(xs)
    y0 = sum(y for _, y in xs) / len(xs)
    rms = math.sqrt(sum((x - x0) ** 2 + (y - y0) ** 2 for x, y in xs) / len(xs))
    return {"samples": len(lines), "due": int(due), "missing_pct": round(100 * lost / due, 2) if due else None,
            "recovered": int(recovered), "hover_rms_mm": round(1e3 * rms, 2),
            "modes": sorted({str(ln["mode"]) for ln in lines})}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--only", action="append", help="run only these cases (repeatable): " +
                    ", ".join(c.name for c in CASES))
    ap.add_argument("--hover", type=float, default=30.0, help="hover window per case (s, default 30)")
    ap.add_argument("--json", action="store_true", help="one JSON line per case")
    a = ap.parse_args()
    if os.geteuid() != 0:
        print("two_hosts: needs root (ip netns, nft)", file=sys.stderr)
        return 2
    cases = [c for c in CASES if not a.only or c.name in a.only]
    unknown = set(a.only or ()) - {c.name for c in CASES}
    if unknown:
        print(f"two_hosts: unknown case {sorted(unknown)[0]!r}", file=sys.stderr)
        return 2
    if any(c.shaping == "nft" for c in cases) and shutil.which("nft") is None:
        print("two_hosts: nft not found (apt-get install nftables)", file=sys.stderr)
        return 2
    print(f"two_hosts: tc netem {'available' if netem_available() else 'NOT available (no sch_netem): using nft loss and the project relay'}",
          file=sys.stderr)
    tmp = Path(tempfile.mkdtemp(prefix="mgs-two-hosts-"))
    setup()
    rows = []
    try:
        for c in cases:
            print(f"two_hosts: {c.name} ...", file=sys.stderr, flush=True)
            r = run_case(c, a.hover, tmp)
            r.update(transport=c.transport, k=c.redundancy, link=c.label or c.shaping, shaping=c.shaping)
            rows.append(r)
            if a.json:
                print(json.dumps(r), flush=True)
    finally:
        teardown()
    if not a.json:
        print("| link | shaping | commands | redundancy | missing at deadline | recovered | hover RMS |")
        print("|---|---|---|---|---|---|---|")
        for r in rows:
            k = r.get("redundancy", r["k"])
            print(f"| {r['link']} | {r['shaping']} | {r.get('command_path') or r['transport']} | {k} | "
                  f"{r.get('missing_pct', '-')} % | {r.get('recovered', '-')} | {r.get('hover_rms_mm', '-')} mm |"
                  + (f" error: {r['error']}" if "error" in r else ""))
    print(f"two_hosts: logs in {tmp}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
