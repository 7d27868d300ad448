"""Loop-timing benchmark of the ground station's 30 ms outer loop.

Runs the daemon's :class:`groundstation.pacing.Pacer` on the wall clock (absolute deadlines,
sleep until ``spin`` before the deadline, then ``time.sleep(0)`` spin) in asyncio for
``--duration`` seconds (default 120) with the per-tick work of ``--drones`` station nodes:
120 Hz synthetic mocap frames decoded into the gate, ``StationNode.tick`` (outer LQR +
filtered Smith predictor, n_tau = 4, command encoding + MAC, health, telemetry encoding); with ``--zenoh`` the commands and
telemetry are also published on a loopback zenoh session (best effort, DROP, REAL_TIME,
express). Prints lateness p50/p99/max (ms), overruns, tick compute time, as text and with
``--json`` as one JSON object.

    python bench/bench_loop_timing.py                 # 2 minutes, 1 drone
    python bench/bench_loop_timing.py --duration 10 --drones 4 --zenoh --json
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import os
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from groundstation.config import DroneConfig, HealthConfig, StationConfig  # noqa: E402
from groundstation.node import StationNode  # noqa: E402
from groundstation.pacing import Pacer  # noqa: E402
from mambo.clock import WallClock  # noqa: E402
from mambo.design.outer_lqr import design_outer  # noqa: E402
from protocol.auth import SealCodec  # noqa: E402
from protocol.messages import DroneTelemetry, MocapFrame  # noqa: E402


def _q(xs: list[float], p: float) -> float:
    return xs[min(len(xs) - 1, int(p * len(xs)))] if xs else math.nan


async def bench(duration: float, drones: int, use_zenoh: bool, spin: float, period: float,
                spin_yield: bool = True) -> dict:
    design = design_outer(Ts=period)
    key = os.urandom(32)
    stations = []
    for i in range(drones):
        d = DroneConfig(id=str(i + 1), n_tau=4)
        stations.append(StationNode(d, key, design, HealthConfig(), period=period))
    seals = {st.id: SealCodec(MocapFrame, st.id, key) for st in stations}
    pubs = []
    session = None
    if use_zenoh:
        from protocol.keys import KeySpace
        from protocol.zenoh_transport import (
            command_publisher,
            free_tcp_port,
            open_session,
            telemetry_publisher,
        )

        session = open_session(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"])
        for st in stations:
            ks = KeySpace(st.id)
            pubs.append((command_publisher(session, ks.cmd), telemetry_publisher(session, ks.telemetry_station)))
    pacer = Pacer(period, WallClock(spin, spin_yield))
    t_start = time.monotonic()
    seq = 0
    # feed mocap and take off every drone so that the full flying path runs
    for st in stations:
        for k in range(12):
            t = t_start - 0.1 + k / 120
            st.on_mocap(t, MocapFrame(k, t, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0))
        st.station.on_drone_telemetry(t_start, DroneTelemetry(t_start, "idle", *([math.nan] * 13), {}, {}))
        st.station.operator(t_start, "takeoff")  # a station takes off only a drone it heard
    work: list[float] = []
    t_mocap = t_start
    while True:
        now, late = await pacer.wait()
        if now - t_start >= duration:
            break
        t0 = time.perf_counter()
        while t_mocap <= now:  # 120 Hz frames since the last tick (a slow circle)
            seq += 1
            x, y = 0.3 * math.cos(0.5 * t_mocap), 0.3 * math.sin(0.5 * t_mocap)
            frame = MocapFrame(seq, t_mocap, x, y, 1.0, 1.0, 0.0, 0.0, 0.0)
            for st in stations:  # sealed by its emulator, verified per drone as the daemon does
                st.on_mocap_payload(t_mocap, seals[st.id].encode(frame))
            t_mocap += 1 / 120
        for i, st in enumerate(stations):
            st.station.on_drone_telemetry(now, DroneTelemetry(now, "flight", *([math.nan] * 13), {}, {}))
            out = st.tick(now, late)  # outer loop, FSP, encode, health, telemetry encode
            if pubs and out.command is not None:
                pubs[i][0].put(out.command)
                if out.telemetry_payload is not None:
                    pubs[i][1].put(out.telemetry_payload)
        work.append(time.perf_counter() - t0)
    if session is not None:
        session.close()
    s = pacer.stats()
    work.sort()
    s.update(
        duration_s=round(time.monotonic() - t_start, 2),
        period_ms=period * 1e3,
        spin_ms=spin * 1e3,
        drones=drones,
        zenoh=use_zenoh,
        spin_yield=spin_yield,
        work_p50_ms=round(1e3 * _q(work, 0.5), 4),
        work_p99_ms=round(1e3 * _q(work, 0.99), 4),
        work_max_ms=round(1e3 * (work[-1] if work else math.nan), 4),
        cpus=os.cpu_count(),
    )
    return s


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=120.0, help="seconds (default 120)")
    p.add_argument("--drones", type=int, default=1)
    p.add_argument("--zenoh", action="store_true", help="also publish on a loopback zenoh session")
    p.add_argument("--spin", type=float, default=StationConfig().spin, help="spin margin before each deadline (s)")
    p.add_argument("--period", type=float, default=StationConfig().period, help="tick period (s)")
    p.add_argument("--no-yield", action="store_true", help="spin without sleep(0) (no sched_yield)")
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
    if not (a.duration > 0 and a.drones >= 1 and 0 <= a.spin < a.period):
        p.error("need duration > 0, drones >= 1, 0 <= spin < period")
    s = asyncio.run(bench(a.duration, a.drones, a.zenoh, a.spin, a.period, not a.no_yield))
    if a.json:
        print(json.dumps(s))
    else:
        print(
            f"{s['ticks']} ticks of {s['period_ms']:g} ms over {s['duration_s']} s, {s['drones']} drone(s), "
            f"zenoh={s['zenoh']}, spin {s['spin_ms']:g} ms, {s['cpus']} CPUs\n"
            f"lateness p50 {s['late_p50_ms']:.3f} ms  p99 {s['late_p99_ms']:.3f} ms  max {s['late_max_ms']:.3f} ms  "
            f"overruns {s['overruns']}\n"
            f"tick work p50 {s['work_p50_ms']:.3f} ms  p99 {s['work_p99_ms']:.3f} ms  max {s['work_max_ms']:.3f} ms"
        )
    return 0


if __name__ == "__main__":
    sys.exit(main())
