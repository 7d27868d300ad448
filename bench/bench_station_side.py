"""The station side of the fleet in virtual time (experiments.fleet, issue 14.5): CPU per drone
per 30 ms station tick of :meth:`groundstation.node.StationCore.tick` and of the mocap and
drone-telemetry ingest (:meth:`StationNode.on_mocap`, :meth:`StationNode.on_telemetry`).

    python bench/bench_station_side.py [--n 100] [--t-stop 20] [--repeats 3] [--digest]

Each repeat runs ``run_fleet(FleetCase(n), t_stop=...)`` with those three methods wrapped
by a timer: the core's tick by ``thread_time_ns`` (the thread's CPU time: preemption on a
loaded machine does not count; a syscall, ~0.5-1.5 us, once per tick), the ingest calls (~2 us
each, 3.5 mocap frames per drone per tick) by ``perf_counter_ns`` (~0.07 us); per station
tick the sum of each part, per drone; printed: the median over ticks (preemption on a loaded machine
lands in a few ticks, not in the median) and the mean, median over repeats, with the
load average. ``--digest``: a BLAKE2b of every command byte the core produced and every
tick's telemetry values (repr), to compare two trees bit for bit.

Not a test: figures depend on the machine and its load.

Measured (2026-12-15 19:28-19:30 UTC, 2 shared cores, load 1.3-2.0), three alternating pairs
of the tree before this session's station work (148cca7 for groundstation/, protocol/auth.py,
protocol/messages.py, mambo/design/smith_predictor.py; everything else the same) and a7ef2f8,
``--repeats 1``: station side 48.6 / 49.9 / 58.7 -> 36.2 / 41.4 / 44.7 us per drone per tick
(core.tick 39.7 / 40.8 / 47.9 -> 28.6 / 32.2 / 35.4, mocap ingest 8.8 / 8.5 / 9.7 -> 7.5 /
7.6 / 8.2), per-pair ratio 0.74-0.83; ``--digest`` identical on both trees. What is left
(py-spy, share of the station side): DroneStation.step 41 % (outer loop + Smith predictor
14 %, command encode 12 %), the mocap ingest 18 %, the separation guard 18 % (its per-drone
gather 13 %, the pair test 4 %), the health checks 16 %.
"""

from __future__ import annotations

import argparse
import hashlib
import statistics
import sys
import time
from pathlib import Path
from typing import Any

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.fleet import FleetCase, run_fleet  # noqa: E402
from groundstation.node import StationCore, StationNode  # noqa: E402


def _load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"


class _Timers:
    def __init__(self) -> None:
        self.tick: list[int] = []
        self.mocap = 0
        self.tel = 0
        self.mocap_per: list[int] = []
        self.tel_per: list[int] = []
        self.digest = hashlib.blake2b(digest_size=16)
        self.dig = False


def _install(tm: _Timers) -> tuple[Any, Any, Any]:
    pc = time.thread_time_ns
    pw = time.perf_counter_ns  # the short ingest calls: vDSO (~0.07 us), preemption rare inside
    core_tick, on_mocap, on_tel = StationCore.tick, StationNode.on_mocap, StationNode.on_telemetry

    def tick(self: StationCore, now: float, late: float = 0.0) -> Any:
        t0 = pc()
        r = core_tick(self, now, late)
        tm.tick.append(pc() - t0)
        tm.mocap_per.append(tm.mocap)
        tm.tel_per.append(tm.tel)
        tm.mocap = tm.tel = 0
        if tm.dig:
            h = tm.digest
            for o in r[0]:
                h.update(o.drone.encode())
                h.update(o.command or b"-")
                h.update(repr(o.tel_values).encode())
                h.update(repr(o.events).encode())
            h.update(repr(r[1]).encode())
        return r

    def mocap(self: StationNode, t_rx: float, frame: Any) -> bool:
        t0 = pw()
        r = on_mocap(self, t_rx, frame)
        tm.mocap += pw() - t0
        return r

    def tel(self: StationNode, t_rx: float, t: Any) -> bool:
        t0 = pw()
        r = on_tel(self, t_rx, t)
        tm.tel += pw() - t0
        return r

    StationCore.tick = tick  # type: ignore[method-assign]
    StationNode.on_mocap = mocap  # type: ignore[method-assign]
    StationNode.on_telemetry = tel  # type: ignore[method-assign,assignment]
    return core_tick, on_mocap, on_tel


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--t-stop", type=float, default=20.0)
    ap.add_argument("--dwell", type=float, default=40.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--digest", action="store_true")
    a = ap.parse_args()
    run_fleet(FleetCase(n=2, dwell=a.dwell), t_stop=1.0)  # kernels loaded
    rows = []
    l0 = _load()
    digests = set()
    for _ in range(a.repeats):
        tm = _Timers()
        tm.dig = a.digest
        saved = _install(tm)
        try:
            res = run_fleet(FleetCase(n=a.n, dwell=a.dwell), t_stop=a.t_stop)
        finally:
            StationCore.tick, StationNode.on_mocap, StationNode.on_telemetry = saved  # type: ignore[method-assign]
        n = a.n
        per = [(t + m + e) / n / 1e3 for t, m, e in zip(tm.tick, tm.mocap_per, tm.tel_per, strict=True)]
        rows.append((statistics.median(x / n / 1e3 for x in tm.tick),
                     statistics.median(x / n / 1e3 for x in tm.mocap_per),
                     statistics.median(x / n / 1e3 for x in tm.tel_per),
                     statistics.median(per), statistics.fmean(per), res.speed))
        if a.digest:
            digests.add(tm.digest.hexdigest())
    med = [statistics.median(r[i] for r in rows) for i in range(6)]
    print(f"N = {a.n}, {a.t_stop:g} s simulated, repeats {a.repeats}, load {l0} -> {_load()}: "
          f"us per drone per tick (median over ticks): core.tick {med[0]:.1f}, mocap ingest {med[1]:.1f}, "
          f"telemetry ingest {med[2]:.1f}, station side {med[3]:.1f} (mean {med[4]:.1f}); "
          f"whole run {med[5]:.2f}x real time; per repeat station side "
          f"{', '.join(f'{r[3]:.1f}' for r in rows)}")
    if a.digest:
        print("digest", " ".join(sorted(digests)))


if __name__ == "__main__":
    main()
