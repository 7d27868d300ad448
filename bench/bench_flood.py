"""Garbage flood on the mocap key while a drone hovers: the station's tick (issue 12).

    python bench/bench_flood.py [--seconds 10] [--attackers 3] [--attacker-nice -20]
                                [--rx-cpus 1 | --io-cpus 1] [--size 40 | --header --size 116]
                                [--variants as-is,switch5ms] [--repeats 1]

The real station and emulator as processes (``experiments.soak.Rig``, ``--realtime`` as
deployed: SCHED_FIFO 50 for every thread, memory locked), the drone hovering at 1 m.
``--attackers`` separate processes, each its own plain zenoh peer session connected to the
station (not the project's client), put random ``--size``-byte payloads (``--header``:
behind the valid 3-byte header of a sealed mocap frame, so that each costs the station a
MAC) on ``mambo/1/mocap`` as fast as they go for ``--seconds`` (``congestion_control=DROP``;
batched unless ``--express``).

How the attackers get CPU on a loaded 2-core machine: SCHED_OTHER at ``--attacker-nice``
(default -20: ahead of the machine's other, nice-0 work). Not SCHED_FIFO (``--attacker-prio``
exists to show it): spinning real-time attackers exhaust the kernel's real-time budget
(``sched_rt_runtime_us`` 950 000 of 1 000 000) and the throttling then stops every real-time
thread, the station's too, for ~50 ms a second (measured: 45-49 ms max lateness). The bench
process itself runs at SCHED_FIFO above the attackers (its ``status`` queries would
starve otherwise). ``--rx-cpus``: the bench pins every station thread but the loop (the
zenoh runtime, which runs the receive callbacks) to those CPUs; without it the station's
receive threads, at SCHED_FIFO 50, take the CPU the attackers need and the offered rate
stays at 0.2-0.35 M puts/s here; with ``--rx-cpus 1`` the attackers get CPU 0 and offer
~0.4-0.5 M puts/s (the station's cost per garbage sample also halves: fewer cross-CPU GIL
hand-overs). ``--io-cpus``: the same through the station's own setting (``[realtime]
io_cpus``, :func:`mambo.rt.pin_other_threads`), as a deployment would configure it.

Measured per run: the offered rate (puts/s summed over the attackers, counted at the
attacker), what reached the station's callback (``mocap_forged`` + ``mocap_oversize`` in
``status``), what was accepted (must be 0: ``bad_mocap`` equals the refused), the station's
tick lateness over exactly the flood's ticks (two ``status`` replies around it: the
difference of the cumulative ``late_below_ms`` counts gives the window's p50/p99/p99.9 as
"<= bin edge"; ``late_max_recent_ms`` is the max over the last 5 s), the station's CPU
(cores) and CPU per received sample, the drone's worst distance from the hover point during
and 1 s after the flood, mocap freshness, station RSS 1 s after minus before, and the
station's log lines. ``--variants`` runs the station once per variant (:data:`VARIANTS`) in
the same invocation, so that they are compared under the same machine load.

Not a test (tests/test_security.py asserts the behaviour), not in ``python -m bench`` (each
run takes ~80 s and loads both cores on purpose): the figures depend on the machine and its
load, printed with them.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from experiments.soak import Rig  # noqa: E402

ATTACKER = textwrap.dedent('''
    import json, os, sys, time
    import zenoh
    ep, seconds, size, prio, start = sys.argv[1], float(sys.argv[2]), int(sys.argv[3]), int(sys.argv[4]), float(sys.argv[5])
    nice, express, head = int(sys.argv[6]), sys.argv[7] == "1", bytes.fromhex(sys.argv[8])
    try:  # before zenoh.open: its threads inherit the policy / nice value
        if prio > 0:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        elif nice:
            os.nice(nice)
    except OSError:
        prio = -1
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps([ep]))
    conf.insert_json5("listen/endpoints", "[]")
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    pub = s.declare_publisher("mambo/1/mocap", congestion_control=zenoh.CongestionControl.DROP, express=express)
    payloads = [head + os.urandom(max(0, size - len(head))) for _ in range(4096)]
    time.sleep(max(0.0, start - time.time()))  # every attacker starts at once
    n, t0 = 0, time.monotonic()
    while time.monotonic() - t0 < seconds:
        for p in payloads:
            pub.put(p)
        n += len(payloads)
    dt = time.monotonic() - t0
    print(json.dumps({"sent": n, "seconds": dt, "prio": prio}), flush=True)
    s.close()
''')


def rss_mib(pid: int) -> float:
    for ln in open(f"/proc/{pid}/status"):
        if ln.startswith("VmRSS:"):
            return int(ln.split()[1]) / 1024
    return math.nan


CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int) -> float:
    """utime + stime (s) of a process."""
    f = open(f"/proc/{pid}/stat").read().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / CLK


def parse_below(text: str) -> dict[str, int]:
    """``status``'s ``late_below_ms`` ("0.1:n 0.2:n ...") as {edge: ticks below it}."""
    return {e: int(n) for e, n in (kv.split(":") for kv in str(text).split())}


def window_quantiles(t0: str, t1: str, ticks: int) -> dict[str, str]:
    """p50/p99/p99.9 of the ticks between two ``late_below_ms`` snapshots: the smallest edge
    below which that share of the window's ticks fell ("> 1000" past the last edge)."""
    b0, b1 = parse_below(t0), parse_below(t1)
    edges = sorted(b1, key=float)
    out = {}
    for name, p in (("p50", 0.5), ("p99", 0.99), ("p999", 0.999)):
        need = math.ceil(p * ticks)
        q = f"> {edges[-1]}"
        for e in edges:
            if b1[e] - b0.get(e, 0) >= need:
                q = f"<= {e}"
                break
        out[name] = q
    return out


def observer_realtime(prio: int) -> None:
    """Every thread of this process (the rig's zenoh session, the operator client) to
    SCHED_FIFO ``prio``, children reset to SCHED_OTHER at fork: above the FIFO attackers,
    which would otherwise starve the observer's ``status`` queries on 2 cores."""
    for tid in os.listdir("/proc/self/task"):
        try:
            os.sched_setscheduler(int(tid), os.SCHED_FIFO | os.SCHED_RESET_ON_FORK, os.sched_param(prio))
        except OSError:
            pass


VARIANTS: dict[str, dict[str, str]] = {
    "as-is": {},
    "switch5ms": {"MAMBO_GIL_SWITCH_INTERVAL": "0.005"},
}
"""Station variants (environment of ``groundstation run``): ``as-is`` the daemon's defaults
(GIL switch interval 0.5 ms); ``switch5ms`` CPython's 5 ms interval (before issue 12's flood
work)."""


def one_run(out: Path, args: argparse.Namespace, variant: str) -> dict[str, Any]:
    io = f"\n[realtime]\nio_cpus = [{args.io_cpus}]" if args.io_cpus else ""
    rig = Rig(out, realtime=not args.stock, station=io)
    rig.env.update(VARIANTS[variant])
    rig.start()
    try:
        ref = rig.takeoff()
        rig.pump(3.0)
        pos = (float(ref["x"]), float(ref["y"]), float(ref["z"]))
        if args.rx_cpus:  # every station thread but the loop (the main thread: tid = pid)
            for tid in os.listdir(f"/proc/{rig.gs.pid}/task"):
                if int(tid) != rig.gs.pid:
                    os.sched_setaffinity(int(tid), {int(c) for c in args.rx_cpus.split(",")})
        if args.attacker_prio > 0 or args.attacker_nice < 0:
            observer_realtime(min(49, args.attacker_prio + 10))
        head = b""
        if args.header:  # behind the fixed header of a sealed frame: every sample costs a MAC
            from protocol.messages import MocapFrame
            from protocol.wire import wire_prefix

            head = wire_prefix(MocapFrame)
        script = out / "flood_attacker.py"
        script.write_text(ATTACKER)
        lines0 = sum(1 for _ in open(out / "groundstation.log", errors="replace"))
        rss0 = rss_mib(rig.gs.pid)
        st0 = rig.status()
        start = time.time() + 2.0  # the attackers' sessions are open by then
        procs = [subprocess.Popen([sys.executable, str(script), rig.ep, str(args.seconds), str(args.size),
                                   str(args.attacker_prio), str(start), str(args.attacker_nice),
                                   "1" if args.express else "0", head.hex()], env=rig.env, stdout=subprocess.PIPE,
                                  stderr=subprocess.PIPE, text=True) for _ in range(args.attackers)]
        t0 = time.monotonic() + (start - time.time())
        rig.pump(max(0.0, start - time.time()))
        st_a = rig.status()  # the flood starts now
        c_a, w_a = cpu_s(rig.gs.pid), time.monotonic()
        rig.pump(args.seconds)
        c_b, w_b = cpu_s(rig.gs.pid), time.monotonic()
        st_b = rig.status()  # and ends about now
        res = []
        for p in procs:
            o, e = p.communicate(timeout=60)
            if p.returncode != 0:
                raise RuntimeError(f"attacker failed: {e[-2000:]}")
            res.append(json.loads(o.strip().splitlines()[-1]))
        rig.pump(1.0)
        st1 = rig.status()
        rss1 = rss_mib(rig.gs.pid)
        lines1 = sum(1 for _ in open(out / "groundstation.log", errors="replace"))
        dev = rig.deviation(*pos, t0)
        sent = sum(r["sent"] for r in res)
        offered = sum(r["sent"] / r["seconds"] for r in res)
        reached = (st1["mocap_forged"] - st0["mocap_forged"]) + (st1["mocap_oversize"] - st0["mocap_oversize"])
        accepted = reached - (st1["bad_mocap"] - st0["bad_mocap"])
        ticks = st_b["ticks"] - st_a["ticks"]
        q = window_quantiles(st_a["late_below_ms"], st_b["late_below_ms"], ticks)
        row = {
            "station": variant, "attackers": args.attackers,
            "attacker": (f"fifo {args.attacker_prio}" if args.attacker_prio > 0 else f"nice {args.attacker_nice}")
                        + (" express" if args.express else "") + (" header" if args.header else ""),
            "rx_cpus": args.rx_cpus or "-", "size_B": args.size,
            "sent": sent, "offered_Mps": offered / 1e6, "reached": reached,
            "reached_Mps": reached / args.seconds / 1e6, "accepted": accepted, "ticks": ticks,
            "overruns": st_b["overruns"] - st_a["overruns"],
            "late_p50_ms": q["p50"], "late_p99_ms": q["p99"], "late_p999_ms": q["p999"],
            "late_max_last5s_ms": st_b["late_max_recent_ms"], "late_p99_last5s_ms": st_b["late_p99_recent_ms"],
            "station_cpu": (c_b - c_a) / (w_b - w_a),
            "us_per_sample": 1e6 * (c_b - c_a) / max(1, reached),
            "dev_cm": 100 * dev, "mocap": st1["mocap"], "mode": rig.drone_mode(),
            "rss_delta_MiB": rss1 - rss0, "log_lines": lines1 - lines0,
            "load": os.getloadavg()[0],
        }
        rig.land()
        return row
    finally:
        rig.close()
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--seconds", type=float, default=10.0)
    ap.add_argument("--attackers", type=int, default=3)
    ap.add_argument("--attacker-prio", type=int, default=0,
                    help="SCHED_FIFO priority of the attackers (0: SCHED_OTHER at --attacker-nice)")
    ap.add_argument("--attacker-nice", type=int, default=-20)
    ap.add_argument("--header", action="store_true",
                    help="random bytes behind a valid sealed-mocap header (the MAC path; use --size 116)")
    ap.add_argument("--express", action="store_true", help="attackers' publishers express (no batching)")
    ap.add_argument("--size", type=int, default=40)
    ap.add_argument("--variants", default="as-is,switch5ms", help=f"station variants, one run each: {', '.join(VARIANTS)}")
    ap.add_argument("--rx-cpus", default="", help="pin the station's threads but the loop to these CPUs")
    ap.add_argument("--io-cpus", default="", help="the station's own [realtime] io_cpus setting, e.g. 1 (as deployed)")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--stock", action="store_true", help="station and emulator at stock priority")
    args = ap.parse_args()
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_flood_") as tmp:
        k = 0
        for _ in range(args.repeats):
            for v in args.variants.split(","):
                k += 1
                r = one_run(Path(tmp) / f"run{k}", args, v)
                rows.append(r)
                print("RUN " + json.dumps(r), file=sys.stderr, flush=True)
    cols = ["station", "attackers", "attacker", "rx_cpus", "size_B", "offered_Mps", "reached_Mps", "accepted",
            "ticks", "overruns", "late_p50_ms", "late_p99_ms", "late_p999_ms", "late_max_last5s_ms",
            "station_cpu", "us_per_sample", "dev_cm", "mocap", "rss_delta_MiB", "log_lines", "load"]
    print(f"{'station ' + ('stock priority' if args.stock else '--realtime (SCHED_FIFO 50)')}; "
          f"flood {args.seconds:g} s; load average before {rows[0]['load']:.1f}\n")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join(f"{r[c]:.3g}" if isinstance(r[c], float) else str(r[c]) for c in cols) + " |")


if __name__ == "__main__":
    main()
