"""Benchmark of the batched fleet core (drone_emulator.fleet.Fleet) against N lone drones.

    python bench/bench_fleet.py [--sizes 1,10,50,100,200] [--ticks 400] [--repeats 5]
                                [--against REV]

Every drone hovers (airborne start, ``plant.z0 = 1``, all sensor imperfections on) and
receives an authenticated level command every 30 ms (encoded outside the timed region), so
the jitter buffer is streaming as in flight. Timed: one ``Fleet.tick`` (all N drones) per
5 ms tick, and one ``Drone.tick`` of a lone drone under the same conditions; the table
gives the fleet tick's median and p99 (wall clock, ``time.perf_counter``) pooled over the
repeats, the spread of the per-repeat medians, the median CPU time of the thread
(``time.thread_time``, which a loaded machine inflates less), the share of the 5 ms budget,
and the ratio to N x the lone drone's median tick measured in the same run, on wall time
and on CPU time (on a loaded machine a long fleet tick is preempted far more often than a
75 us lone tick, so the wall ratio then understates the fleet).

``--against REV`` also builds every fleet with ``drone_emulator/fleet.py`` as it was at git
revision REV (loaded from ``git show``, the rest of the package as it is now) and times both
in the same run, alternating repeat by repeat, so that the load is shared: the last columns
give that version's CPU median and the ratio (this / REV) of the per-repeat CPU medians
(median, and the spread over repeats), and that the two ended in the same true states.

Not a test: figures depend on the machine and its load; the suite keeps no timing bound.
"""

from __future__ import annotations

import argparse
import importlib.util
import os
import platform
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from drone_emulator.config import EmulatorConfig  # noqa: E402
from drone_emulator.drone import TICK, Drone  # noqa: E402
from drone_emulator.fleet import Fleet  # noqa: E402
from protocol.auth import CommandCodec  # noqa: E402
from protocol.messages import Command  # noqa: E402


def _cfg(i: int) -> EmulatorConfig:
    return EmulatorConfig.from_dict({
        "drone": {"id": f"b{i:03d}", "key": f"{i % 256:02x}" * 32},
        "plant": {"z0": 1.0, "x0": float(i % 20), "y0": float(i // 20),
                  "x_range": [-500.0, 500.0], "y_range": [-500.0, 500.0]},
    })


class _Commands:
    """A level command every 6 ticks for each drone (pre-encoded bytes)."""

    def __init__(self, cfgs: list[EmulatorConfig]) -> None:
        self.codecs = [CommandCodec(c.drone.id, bytes.fromhex(c.drone.key)) for c in cfgs]
        self.seq = 0

    def due(self, k: int) -> list[bytes] | None:
        if k % 6:
            return None
        self.seq += 1
        return [c.encode(Command(self.seq, k * TICK, 0.0, 0.0)) for c in self.codecs]


def _time_ticks(tick, deliver, k0: int, n: int) -> tuple[list[float], list[float], int]:
    wall: list[float] = []
    cpu: list[float] = []
    k = k0
    for _ in range(n):
        k += 1
        deliver(k)
        t0, c0 = time.perf_counter(), time.thread_time()
        tick(k * TICK)
        c1, t1 = time.thread_time(), time.perf_counter()
        wall.append(t1 - t0)
        cpu.append(c1 - c0)
    return wall, cpu, k


def bench_single(ticks: int, repeats: int) -> dict[str, float]:
    cfg = _cfg(0)
    d = Drone(cfg, np.random.default_rng(0))
    cmds = _Commands([cfg])

    def deliver(k: int) -> None:
        b = cmds.due(k)
        if b is not None:
            d.receive_command(k * TICK, b[0])

    _, _, k = _time_ticks(d.tick, deliver, 0, 200)  # warm-up, jitter buffer streaming
    wall: list[float] = []
    cpu: list[float] = []
    for _ in range(repeats):
        w, c, k = _time_ticks(d.tick, deliver, k, ticks * 4)
        wall += w
        cpu += c
    if d.mode != "flight":
        raise SystemExit(f"lone drone left flight mode ({d.mode}): figures invalid")
    return {"median_us": 1e6 * statistics.median(wall), "cpu_us": 1e6 * statistics.median(cpu)}


def load_fleet_at(rev: str) -> ModuleType:
    """``drone_emulator/fleet.py`` as it was at git revision ``rev``, as a module."""
    root = Path(__file__).resolve().parents[1]
    text = subprocess.run(["git", "show", f"{rev}:drone_emulator/fleet.py"], cwd=root,
                          check=True, capture_output=True, text=True).stdout
    path = Path(tempfile.mkdtemp(prefix="bench_fleet_")) / f"fleet_{rev.replace('/', '_')}.py"
    path.write_text(text)
    spec = importlib.util.spec_from_file_location(f"fleet_at_{abs(hash(rev))}", path)
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


class _Run:
    """One fleet of n hovering drones with its command stream."""

    def __init__(self, fleet_cls: Any, n: int) -> None:
        cfgs = [_cfg(i) for i in range(n)]
        self.f = fleet_cls(cfgs, [np.random.default_rng(i) for i in range(n)], batch=True)
        self.cmds = _Commands(cfgs)
        self.k = 0
        _, _, self.k = _time_ticks(self.f.tick, self.deliver, 0, 200)

    def deliver(self, k: int) -> None:
        b = self.cmds.due(k)
        if b is not None:
            for d, data in zip(self.f.drones, b, strict=True):
                d.receive_command(k * TICK, data)

    def run(self, ticks: int) -> tuple[list[float], list[float]]:
        w, c, self.k = _time_ticks(self.f.tick, self.deliver, self.k, ticks)
        return w, c


def bench_fleet(n: int, ticks: int, repeats: int, against: ModuleType | None = None) -> dict[str, float]:
    runs = [_Run(Fleet, n)] + ([_Run(against.Fleet, n)] if against is not None else [])
    wall: list[float] = []
    cpu: list[float] = []
    medians = []
    cpu_meds: list[list[float]] = [[] for _ in runs]
    for _ in range(repeats):
        for j, r in enumerate(runs):  # alternating: both versions see the same load
            w, c = r.run(ticks)
            cpu_meds[j].append(statistics.median(c))
            if j == 0:
                medians.append(statistics.median(w))
                wall += w
                cpu += c
    for r in runs:
        modes = {d.mode for d in r.f.drones}
        if modes != {"flight"}:
            raise SystemExit(f"fleet drones left flight mode ({modes}): figures invalid")
    wall.sort()
    out = {"median_us": 1e6 * statistics.median(wall), "p99_us": 1e6 * wall[int(0.99 * len(wall))],
           "spread_lo": 1e6 * min(medians), "spread_hi": 1e6 * max(medians),
           "cpu_us": 1e6 * statistics.median(cpu), "cpu_p10_us": 1e6 * sorted(cpu)[len(cpu) // 10]}
    if against is not None:
        ratios = [a / b for a, b in zip(cpu_meds[0], cpu_meds[1], strict=True)]
        out.update(ref_cpu_us=1e6 * statistics.median(cpu_meds[1]), ratio=statistics.median(ratios),
                   ratio_lo=min(ratios), ratio_hi=max(ratios),
                   same_states=float(np.array_equal(runs[0].f.true_states(), runs[1].f.true_states())))
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,10,50,100,200")
    ap.add_argument("--ticks", type=int, default=400, help="timed ticks per repeat")
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--against", metavar="REV", help="also time fleet.py at this git revision")
    a = ap.parse_args(argv)
    sizes = [int(s) for s in a.sizes.split(",")]
    ref = load_fleet_at(a.against) if a.against else None
    single = bench_single(a.ticks, a.repeats)
    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cpus, "
          f"load {os.getloadavg()[0]:.2f}; python {platform.python_version()}, numpy {np.__version__}")
    print(f"lone Drone.tick (hover, commands streaming): median {single['median_us']:.1f} us wall, "
          f"{single['cpu_us']:.1f} us cpu\n")
    head = ("| N | fleet tick median (ms) | p99 (ms) | repeat medians (ms) | cpu median / p10 (ms) "
            "| per drone (us) | of 5 ms | N x Drone.tick (ms) | speed-up | speed-up (cpu) |")
    if ref is not None:
        head += f" cpu at {a.against} (ms) | cpu ratio (spread) | same states |"
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for n in sizes:
        r = bench_fleet(n, a.ticks, a.repeats, ref)
        solo = n * single["median_us"]
        line = (f"| {n} | {r['median_us'] / 1e3:.3f} | {r['p99_us'] / 1e3:.3f} | "
                f"{r['spread_lo'] / 1e3:.3f}-{r['spread_hi'] / 1e3:.3f} | {r['cpu_us'] / 1e3:.3f} / {r['cpu_p10_us'] / 1e3:.3f} | "
                f"{r['median_us'] / n:.1f} | {100 * r['median_us'] / (TICK * 1e6):.0f} % | "
                f"{solo / 1e3:.3f} | {solo / r['median_us']:.2f}x | "
                f"{n * single['cpu_us'] / r['cpu_us']:.2f}x |")
        if ref is not None:
            line += (f" {r['ref_cpu_us'] / 1e3:.3f} | {r['ratio']:.2f} ({r['ratio_lo']:.2f}-{r['ratio_hi']:.2f}) | "
                     f"{'yes' if r['same_states'] else 'NO'} |")
        print(line, flush=True)
    print(f"\nload at the end {os.getloadavg()[0]:.2f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
