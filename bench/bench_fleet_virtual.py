"""Speed of the fleet in virtual time (experiments.fleet, issue 14.5): the real station nodes
and the batched emulator core, take-off, hover and the first part of the formation tour.

    python bench/bench_fleet_virtual.py [--sizes 10,100] [--t-stop 20] [--dwell 40]
                                        [--repeats 3] [--profile N]

Each repeat runs ``run_fleet(FleetCase(n, dwell=...), t_stop=...)``: take-off at 0.5 s, the
tour requested at 7.5 s (the guard's check of the whole move included), cut at ``t_stop``
simulated seconds (construction not timed). Prints per size the median over repeats of the
speed (simulated s per wall s, and per CPU s of the process, which a loaded machine
inflates less), the CPU us per drone per 30 ms station tick, and the load average before
and after. ``--profile N``: one cProfile run at N drones instead, the top functions by
total and by cumulative time.

Not a test: figures depend on the machine and its load.

Measured (13:40-13:45 UTC, 2 shared cores, load 2.6-5.0; ``--min-separation 0.2``: the
default 100-drone tour was then refused by the guard's new plan margin, since fixed by a
larger circle): the tree without
this session's fleet speed-ups (station.py, health.py, jitter_buffer.py, fleet.py, node.py,
experiments/fleet.py as before them, everything else as at 9f70176) against 9f70176,
alternating run by run, 5 pairs each, process CPU during the run:

    N = 100, 12 simulated s: CPU 8.03 -> 7.37 s (median; per-pair ratio 0.92, 0.86-0.95):
              1.49x -> 1.63x per CPU s (~200 -> ~184 us CPU per drone per 30 ms tick);
              the two pairs not preempted: 1.75 / 1.81x -> 1.91 / 1.96x real time
    N = 10,  30 simulated s: CPU 2.58 -> 2.25 s (per-pair ratio 0.87, 0.81-0.95):
              11.6x -> 13.3x per CPU s; wall 11.0x -> 11.6x (medians)

Where the time goes at N = 100 now (wall shares, wrappers timing each part): the emulator
fleet tick 34 % (the members' own Python logic about two thirds of it), the station nodes'
ticks 26 % (DroneStation.tick: outer loop, Smith predictor, command encode, telemetry;
health), the separation guard 6.5 %, command reception on the drones 6 % (decode, jitter
buffer), mocap ingest 6 % and sampling 5 %, drone telemetry 5 %, the uplink model 2 %:
~180 us of Python per drone per 30 ms tick against the ~30 us that 10x real time needs.

Measured (19:22-19:27 UTC, load 1.4-1.7): the emulator side's changes of 717bc08..aeabf4c
(the uplinks delivered at the inner ticks, experiments.vtime.FleetUplink; the jitter buffer's
usual take inlined; cheaper telemetry; run_fleet's closest approach on (n, n) arrays; the link
model's plain send; the TAKEOFF-flag shortcut; count_nonzero masks; inline mocap frames)
against the same tree with drone_emulator/, jitter_buffer.py, link.py, wire.py, vtime.py and
experiments/fleet.py as at 148cca7, alternating run by run, 5 pairs, N = 100, 20 simulated s,
process CPU per drone per 30 ms tick: 93.3 -> 84.2 us (medians; per-pair ratio 0.90,
0.84-0.95), 3.15x -> 3.57x real time (wall, medians). ``bench/bench_fleet_emulator.py
--against`` (12 s, 4 repeats, load 1.0-1.8): the emulator side 46.2 -> 41.5 us (fleet tick
21.9 -> 19.3, telemetry 6.0 -> 4.6, mocap 4.5 -> 4.2, command reception 9.3 -> 9.1, uplink
link model 4.5 -> 4.4; ~1 us per wrapped call included), the process 97.7 -> 89.0. Of the
fleet tick's 19-20 us the compiled kernels are ~11 (plant 7.6), the jitter-buffer stage ~5,
the numpy glue between the kernels ~4; of command reception the codec's decode ~5
(protocol/auth.py).
"""

from __future__ import annotations

import argparse
import cProfile
import pstats
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.fleet import FleetCase, run_fleet  # noqa: E402
from mambo import paper  # noqa: E402


def _load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", default="10,100")
    ap.add_argument("--t-stop", type=float, default=20.0)
    ap.add_argument("--dwell", type=float, default=40.0,
                    help="seconds between the tour's steps (default 40: the 100-drone circle move takes ~34 s)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--min-separation", type=float, default=FleetCase().min_separation)
    ap.add_argument("--profile", type=int, default=0)
    ap.add_argument("--top", type=int, default=40)
    a = ap.parse_args()
    if a.profile:
        case = FleetCase(n=a.profile, dwell=a.dwell, min_separation=a.min_separation)
        run_fleet(FleetCase(n=3, dwell=a.dwell), t_stop=1.0)  # kernels loaded (n >= 3: the batched ones too)
        pr = cProfile.Profile()
        pr.enable()
        res = run_fleet(case, t_stop=a.t_stop)
        pr.disable()
        print(f"N = {a.profile}: {res.sim_seconds:.1f} s simulated in {res.wall_seconds:.1f} s "
              f"(profiled), load {_load()}")
        st = pstats.Stats(pr)
        st.sort_stats("tottime").print_stats(a.top)
        st.sort_stats("cumulative").print_stats(a.top)
        return
    run_fleet(FleetCase(n=3, dwell=a.dwell), t_stop=1.0)  # the batched kernels loaded (n >= 3)
    for n in (int(s) for s in a.sizes.split(",")):
        speeds, cpus = [], []
        l0 = _load()
        for _ in range(a.repeats):
            res = run_fleet(FleetCase(n=n, dwell=a.dwell, min_separation=a.min_separation), t_stop=a.t_stop)
            speeds.append(res.speed)
            cpus.append(res.sim_seconds / res.cpu_seconds)
            if res.crashed:
                print(f"  N = {n}: crashed {res.crashed}")
        sp, cs = statistics.median(speeds), statistics.median(cpus)
        us = 1e6 * paper.T_s_o / (cs * n)
        print(f"N = {n:4d}: {sp:6.2f}x real time (wall), {cs:6.2f}x per CPU s "
              f"(~{us:.0f} us CPU per drone per {1e3 * paper.T_s_o:.0f} ms tick), repeats {len(speeds)}: "
              f"{', '.join(f'{s:.2f}' for s in speeds)}; load {l0} -> {_load()}")


if __name__ == "__main__":
    main()
