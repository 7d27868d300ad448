"""The station's share of the fleet in virtual time (issue 14.5): CPU per drone per tick.

    python bench/bench_station_lab.py [--n 100] [--t-stop 12] [--repeats 3] [--dwell 40]

Runs ``experiments.fleet.run_fleet(FleetCase(n, dwell=...), t_stop=...)`` (take-off at 0.5 s,
hover, the tour from 7.5 s) with the station's entry points timed (CPU, ``time.process_time``):
``StationCore.tick`` (every node's tick and the separation guard), ``StationNode.on_mocap``
(mocap ingest) and ``StationNode.on_telemetry`` (drone telemetry ingest). Prints per repeat
and as medians: the whole run's CPU, the station's part and its split, in us per drone per
30 ms station tick, and the load average before and after.

Not a test: figures depend on the machine and its load.

Measured (2026-12-15 16:17-16:20 UTC, 2 shared cores, load 3.6-4.4), N = 100, 12 simulated
s, three pairs alternating the tree before this session's station work (f3e7912^) and
ba44699 (each with its own emulator side: only the station's entry points are timed): the station
68.9 / 68.2 / 67.9 -> 57.9 / 53.4 / 53.7 us CPU per drone per tick (core tick 55 -> 42-46,
mocap ingest 12 -> 10, telemetry ingest 1.3 -> 1.1): ~1.25x, not the 3x of issue 14.5.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.fleet import FleetCase, run_fleet  # noqa: E402
from groundstation.node import StationCore, StationNode  # noqa: E402
from mambo import paper  # noqa: E402


def _load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"


def _timed(cls: type, name: str, acc: dict[str, float]) -> Any:
    orig = getattr(cls, name)
    clock = time.process_time

    def wrapper(*a: Any, **k: Any) -> Any:
        t0 = clock()
        try:
            return orig(*a, **k)
        finally:
            acc[name] += clock() - t0

    setattr(cls, name, wrapper)
    return orig


def one(n: int, t_stop: float, dwell: float) -> dict[str, float]:
    acc = {"tick": 0.0, "on_mocap": 0.0, "on_telemetry": 0.0}
    origs = [(StationCore, "tick", _timed(StationCore, "tick", acc)),
             (StationNode, "on_mocap", _timed(StationNode, "on_mocap", acc)),
             (StationNode, "on_telemetry", _timed(StationNode, "on_telemetry", acc))]
    try:
        res = run_fleet(FleetCase(n=n, dwell=dwell), t_stop=t_stop)
    finally:
        for cls, name, f in origs:
            setattr(cls, name, f)
    ticks = res.sim_seconds / paper.T_s_o
    per = 1e6 / (ticks * n)
    out = {k: v * per for k, v in acc.items()}
    out["station"] = sum(out.values())
    out["total"] = res.cpu_seconds * per
    out["speed"] = res.speed
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--t-stop", type=float, default=12.0)
    ap.add_argument("--dwell", type=float, default=40.0)
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    run_fleet(FleetCase(n=2, dwell=a.dwell), t_stop=1.0)  # kernels loaded
    rows = []
    l0 = _load()
    for _ in range(a.repeats):
        r = one(a.n, a.t_stop, a.dwell)
        rows.append(r)
        print("  " + ", ".join(f"{k} {v:.1f}" for k, v in r.items()), flush=True)
    med = {k: statistics.median(r[k] for r in rows) for k in rows[0]}
    print(f"N = {a.n}, {a.t_stop:g} simulated s, median of {len(rows)} (us CPU per drone per "
          f"{1e3 * paper.T_s_o:.0f} ms tick): station {med['station']:.1f} (core tick {med['tick']:.1f}, "
          f"mocap ingest {med['on_mocap']:.1f}, telemetry ingest {med['on_telemetry']:.1f}) of "
          f"{med['total']:.1f} for the whole run; {med['speed']:.2f}x real time; load {l0} -> {_load()}")


if __name__ == "__main__":
    main()
