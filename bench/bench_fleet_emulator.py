"""The emulator side of the fleet in virtual time (issue 14.5): what ``experiments.fleet.run_fleet``
spends in the emulator's parts, per drone per 30 ms station tick.

    python bench/bench_fleet_emulator.py [--n 100] [--t-stop 12] [--repeats 3]
                                         [--against DIR]

One ``run_fleet(FleetCase(n, dwell=40), t_stop)`` per repeat (take-off at 0.5 s, hover, the
tour from 7.5 s), with the emulator's entry points wrapped to take the thread CPU time of
each call: the batched fleet tick (``Fleet.tick``), mocap sampling (``FleetMocap.sample``),
drone telemetry (``Drone.telemetry``), command reception (``Drone.receive_command``) and the
uplink link model (``LinkModel.send`` / ``poll`` / ``next_due``). Prints per part the median
over repeats of the CPU us per drone per 30 ms tick, the emulator side's sum, the whole run's
process CPU per drone per tick, and the load average. The wrappers add ~1 us per call (the
same on both sides of a comparison).

``--against DIR``: the same in a subprocess on the source tree DIR (e.g. an older revision
unpacked with ``git archive REV | tar -x -C DIR``), alternating run by run with this tree
(the order swapped every repeat), so that both see the same load; then the ratio (this / DIR) of each part's medians.

Not a test: figures depend on the machine and its load.

Measured (16:46-16:52 UTC, 2 shared cores, load 3.9-5.9, 4 repeats alternating) at d2d56f5
against b6438db (before the compiled member logic and draws; the rest of the tree as it was
then, so "process" also holds the station's changes of the same hours), us CPU per drone per
30 ms tick: fleet tick 20.8 vs 53.3 (0.39), mocap sampling 4.3 vs 8.5 (0.50), telemetry 6.0
vs 7.0 (0.86), command reception 9.3 vs 9.2 (1.01), uplink link model 4.6 vs 4.9 (0.95);
the emulator side 45.0 vs 82.8 (0.54); the whole process 107.7 vs 160.6 (0.67).

Measured (19:25 UTC, load 1.0-1.8, 4 repeats) at aeabf4c against the same tree with the
emulator side's files as at 148cca7 (bench_fleet_virtual.py's docstring lists the changes):
fleet tick 19.3 vs 21.9 (0.88), mocap sampling 4.2 vs 4.5 (0.94), telemetry 4.6 vs 6.0
(0.77), command reception 9.1 vs 9.3 (0.98), uplink link model 4.4 vs 4.5 (0.98); the
emulator side 41.5 vs 46.2 (0.90); the process 89.0 vs 97.7 (0.91). Not in these parts: the
clock events of the uplink deliveries (gone: experiments.vtime.FleetUplink) and run_fleet's
closest approach (in the run: 2.9 -> 0.45 us since it is compiled over the pairs, a425f7e).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

PARTS = ("fleet_tick", "mocap_sample", "telemetry", "receive_command", "uplink_link")


def _wrap(cls: Any, name: str, acc: dict[str, float], part: str) -> None:
    fn = getattr(cls, name)
    clock = time.thread_time

    def wrapped(*a: Any, **k: Any) -> Any:
        c0 = clock()
        try:
            return fn(*a, **k)
        finally:
            acc[part] += clock() - c0

    setattr(cls, name, wrapped)


def one_run(n: int, t_stop: float) -> dict[str, float]:
    """One run in this process: CPU seconds per part and of the process."""
    from drone_emulator.drone import Drone
    from drone_emulator.fleet import Fleet, FleetMocap
    from experiments.fleet import FleetCase, run_fleet
    from protocol.link import LinkModel

    run_fleet(FleetCase(n=3, dwell=40.0), t_stop=1.0)  # kernels loaded (n >= 3: the batched ones too)
    acc = dict.fromkeys(PARTS, 0.0)
    _wrap(Fleet, "tick", acc, "fleet_tick")
    _wrap(FleetMocap, "sample", acc, "mocap_sample")
    classes = [Drone]
    try:
        from drone_emulator.fleet_members import Member

        classes.append(Member)
    except ImportError:
        pass
    for cls in classes:
        if "telemetry" in cls.__dict__:
            _wrap(cls, "telemetry", acc, "telemetry")
        if "receive_command" in cls.__dict__:
            _wrap(cls, "receive_command", acc, "receive_command")
    for name in ("send", "poll", "next_due"):
        _wrap(LinkModel, name, acc, "uplink_link")
    c0 = time.process_time()
    res = run_fleet(FleetCase(n=n, dwell=40.0), t_stop=t_stop)
    out = dict(acc)
    out["process"] = time.process_time() - c0
    out["sim"] = res.sim_seconds
    return out


def _per_tick(cpu_s: float, sim_s: float, n: int) -> float:
    return 1e6 * cpu_s / (sim_s / 0.03) / n


def _load() -> str:
    return Path("/proc/loadavg").read_text().split()[0] if Path("/proc/loadavg").exists() else "?"


def _spawn(root: Path, n: int, t_stop: float) -> dict[str, float]:
    env = dict(os.environ, PYTHONPATH=str(root))
    out = subprocess.run([sys.executable, str(root / "bench" / Path(__file__).name) if
                          (root / "bench" / Path(__file__).name).exists() else __file__,
                          "--one", "--n", str(n), "--t-stop", str(t_stop), "--root", str(root)],
                         env=env, cwd=root, check=True, capture_output=True, text=True).stdout
    return json.loads(out.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--n", type=int, default=100)
    ap.add_argument("--t-stop", type=float, default=12.0)
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--against", type=Path, help="another source tree, run alternately")
    ap.add_argument("--one", action="store_true", help=argparse.SUPPRESS)
    ap.add_argument("--root", type=Path, default=Path(__file__).resolve().parents[1], help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.one:  # only that tree's modules (an editable install may put another on the path)
        others = {str(Path(__file__).resolve().parents[1]), str(Path.cwd())} - {str(a.root)}
        sys.path[:] = [str(a.root)] + [p for p in sys.path if str(Path(p or ".").resolve()) not in others]
        sys.meta_path[:] = [f for f in sys.meta_path if "editable" not in getattr(f, "__module__", "")
                            and "editable" not in type(f).__module__]
        print(json.dumps(one_run(a.n, a.t_stop)))
        return
    here = Path(__file__).resolve().parents[1]
    trees = [here] + ([a.against.resolve()] if a.against else [])
    runs: list[list[dict[str, float]]] = [[] for _ in trees]
    l0 = _load()
    for r in range(a.repeats):  # alternating, the order swapped every repeat (ABBA...)
        order = list(enumerate(trees))
        for j, root in (order if r % 2 == 0 else order[::-1]):
            runs[j].append(_spawn(root, a.n, a.t_stop))
    l1 = _load()
    keys = [*PARTS, "emulator side", "process"]

    def med(rs: list[dict[str, float]], k: str) -> float:
        if k == "emulator side":
            return statistics.median(_per_tick(sum(r[p] for p in PARTS), r["sim"], a.n) for r in rs)
        return statistics.median(_per_tick(r[k], r["sim"], a.n) for r in rs)

    head = "| part (us CPU per drone per 30 ms tick) | this tree |"
    if a.against:
        head += f" {a.against} | ratio |"
    print(f"N = {a.n}, {a.t_stop:g} simulated s, {a.repeats} repeats (medians), load {l0} -> {l1}\n")
    print(head)
    print("|---" * (head.count("|") - 1) + "|")
    for k in keys:
        v = med(runs[0], k)
        line = f"| {k} | {v:.1f} |"
        if a.against:
            w = med(runs[1], k)
            line += f" {w:.1f} | {v / w:.2f} |" if w else " 0 | - |"
        print(line)


if __name__ == "__main__":
    main()
