"""``python -m bench [--quick] [--only NAME,...] [--hog] [--no-write]``: run the benchmarks and
write their tables to docs/benchmarks.md (issue 14.6).

Each benchmark runs as its own process (``python bench/<file>.py ...``, one after the other),
its stdout is kept as it prints it (a markdown table and a few lines), with its wall time,
exit code and the load average before and after. The generated part of docs/benchmarks.md is
between the markers ``<!-- bench:begin -->`` and ``<!-- bench:end -->`` (appended at the end
the first time); the rest of the file (e.g. the hand-written "Rhythm under load" section) is
left as it is. ``--only`` runs a subset and then replaces only those benchmarks' subsections.

Not a test: figures depend on the machine and its load, which the page records.
"""

from __future__ import annotations

import argparse
import os
import platform
import re
import subprocess
import sys
import time
from datetime import UTC, datetime
from importlib import metadata
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "benchmarks.md"
BEGIN, END = "<!-- bench:begin -->", "<!-- bench:end -->"

#: name -> (file, title, full arguments, --quick arguments, what it measures)
BENCHES: dict[str, tuple[str, str, list[str], list[str], str]] = {
    "station_fleet": (
        "bench_station_fleet.py", "Station serving a fleet (real processes)",
        ["--sizes", "1,10,20,50,100,200", "--hover", "20", "--realtime", "both", "--profile"],
        ["--sizes", "1,10", "--hover", "8"],
        "`groundstation run` with a generated fleet config (`groundstation fleet-config`) and "
        "`drone-emulator run --fleet N` on loopback zenoh, both as deployed (`--realtime`: SCHED_FIFO, "
        "memory locked), every default on (standby mirror, batched commands, frame mocap, compact downlink); every drone taken off through the "
        "operator client, a hover, then `groundstation status --json` (station tick lateness over "
        "the whole run, missed ticks), CPU (cores, from /proc over the hover) and RSS per process, "
        "message rates; cProfile of the station at the largest N that kept the budget."),
    "fleet": (
        "bench_fleet.py", "Emulator fleet core vs N lone drones",
        ["--sizes", "1,10,50,100,200", "--ticks", "400", "--repeats", "5"],
        ["--sizes", "1,10,100", "--ticks", "100", "--repeats", "2"],
        "the batched `drone_emulator.fleet.Fleet.tick` (all N drones, one 5 ms tick) against N x "
        "a lone `Drone.tick` measured in the same run; medians and the spread of per-repeat medians."),
    "emulator": (
        "bench_emulator.py", "Emulator core and virtual-time speed",
        ["--seconds", "20", "--drones", "10"], ["--seconds", "5", "--drones", "10"],
        "one drone's tick and its parts, the virtual-time speed factor, a fleet of 10."),
    "fleet_virtual": (
        "bench_fleet_virtual.py", "Fleet in virtual time",
        ["--sizes", "10,100", "--t-stop", "20", "--dwell", "40", "--repeats", "3"],
        ["--sizes", "10", "--t-stop", "5", "--dwell", "40", "--repeats", "1"],
        "the formation-tour experiment (`experiments.fleet`: the real station nodes and the "
        "batched emulator core, a link model per drone) cut after 20 simulated s (take-off, hover, "
        "the tour's start); simulated s per wall s and per CPU s, CPU per drone per 30 ms tick "
        "(issue 14.5's goal: >= 10x real time at N = 100)."),
    "rotorpy": (
        "bench_rotorpy.py", "Closed loop vs rotorpy (virtual time)",
        ["--repeats", "3"], ["--seconds", "3", "--repeats", "1"],
        "this project's whole closed loop (station node + emulator core, the paper case), the "
        "real daemon in virtual time, the emulator core alone and the plant alone (the same "
        "flight's packets and thrusts replayed), against rotorpy's stock multirotor and SE3 "
        "controller over the same simulated time (`pip install -e '.[bench]'`; without rotorpy "
        "its rows are left out); simulated seconds per wall second, medians over repeats."),
    "loop_timing": (
        "bench_loop_timing.py", "Station pacer and tick work (short)",
        ["--duration", "30", "--drones", "1", "--zenoh"], ["--duration", "10", "--drones", "1", "--zenoh"],
        "the station's pacer and per-tick work for one drone with zenoh publishing (no receive path: "
        "see the fleet table above for the real path)."),
    "rhythm": (
        "bench_rhythm.py", "Rhythm (this run)",
        ["--duration", "30", "--cases", "asyncio,pacer,pacer-rt"], ["--duration", "10", "--cases", "pacer,pacer-rt"],
        "the station's 30 ms wake-up lateness per pacing case (each in its own process, a feeder "
        "sending 120 Hz mocap over zenoh); without `--hog` no CPU hog is added (the machine's own "
        "load only; the hog runs are in \"Rhythm under load\")."),
}


def machine() -> list[str]:
    model = "?"
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    u = platform.uname()
    vers = []
    for pkg in ("numpy", "scipy", "eclipse-zenoh", "pydantic", "control", "rotorpy"):
        try:
            vers.append(f"{pkg} {metadata.version(pkg)}")
        except metadata.PackageNotFoundError:
            vers.append(f"{pkg} (not installed)")
    mem = "?"
    try:
        kb = int(Path("/proc/meminfo").read_text().split()[1])
        mem = f"{kb / 2**20:.0f} GB"
    except (OSError, ValueError, IndexError):
        pass
    return [f"- CPU: {model}, {os.cpu_count()} logical CPUs, {mem} RAM",
            f"- kernel: {u.system} {u.release} ({u.version})",
            f"- Python {platform.python_version()} ({sys.executable}); " + ", ".join(vers)]


def run_bench(name: str, quick: bool, hog: bool) -> str:
    file, title, full, short, what = BENCHES[name]
    args = list(short if quick else full)
    if name == "rhythm" and not hog:
        args.append("--no-hog")
    cmd = [sys.executable, str(ROOT / "bench" / file), *args]
    load0 = os.getloadavg()
    t0 = time.monotonic()
    print(f"bench: {name}: {' '.join(cmd[1:])}", file=sys.stderr, flush=True)
    r = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=3600)
    dt = time.monotonic() - t0
    load1 = os.getloadavg()
    print(f"bench: {name}: rc {r.returncode} in {dt:.0f} s", file=sys.stderr, flush=True)
    rel = f"bench/{file} {' '.join(args)}"
    body = r.stdout.strip() or "(no output)"
    out = [f"<!-- bench:{name} -->", f"### {title}", "",
           f"`python {rel}` ({dt:.0f} s wall, exit code {r.returncode}; load average "
           f"{load0[0]:.2f} before, {load1[0]:.2f} after): {what}", "", body, ""]
    if r.returncode != 0:
        out += ["stderr (last lines):", "", "```", *r.stderr.strip().splitlines()[-8:], "```", ""]
    out.append(f"<!-- /bench:{name} -->")
    return "\n".join(out)


def merge(doc: str, header: str, sections: dict[str, str]) -> str:
    """The page with the generated block replaced (or appended); within it, the header and the
    named subsections replaced, other subsections of an earlier run kept."""
    if BEGIN in doc and END in doc:
        pre, rest = doc.split(BEGIN, 1)
        block, post = rest.split(END, 1)
    else:
        pre, block, post = doc.rstrip() + "\n\n", "", "\n"
    old = {m.group(1): m.group(0) for m in
           re.finditer(r"<!-- bench:(\w+) -->.*?<!-- /bench:\1 -->", block, flags=re.S)}
    old.update(sections)
    order = [n for n in BENCHES if n in old]
    body = "\n\n".join([header, *[old[n] for n in order]])
    return f"{pre}{BEGIN}\n{body}\n{END}{post}"


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m bench", description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="short runs and small N (a few minutes)")
    ap.add_argument("--only", default=",".join(BENCHES), help=f"comma-separated, of {', '.join(BENCHES)}")
    ap.add_argument("--hog", action="store_true", help="bench_rhythm with its CPU hog on every core")
    ap.add_argument("--no-write", action="store_true", help="print the block, leave docs/benchmarks.md")
    a = ap.parse_args(argv)
    names = [n for n in a.only.split(",") if n]
    bad = [n for n in names if n not in BENCHES]
    if bad:
        ap.error(f"unknown benchmark {bad[0]!r} (choose from {', '.join(BENCHES)})")
    start = datetime.now(UTC)
    load0 = os.getloadavg()
    sections = {n: run_bench(n, a.quick, a.hog) for n in names}
    load1 = os.getloadavg()
    end = datetime.now(UTC)
    header = "\n".join([
        "## Generated by `python -m bench`" + (" --quick" if a.quick else ""), "",
        f"Last run {start:%Y-%m-%d %H:%M}-{end:%H:%M} UTC (benchmarks: {', '.join(names)}), one after "
        "the other on this machine:", "", *machine(),
        f"- load average (1/5/15 min) before: {load0[0]:.2f} / {load0[1]:.2f} / {load0[2]:.2f}; after: "
        f"{load1[0]:.2f} / {load1[1]:.2f} / {load1[2]:.2f}. Other sessions' work shares these cores; a "
        "load above the CPU count means every figure below is inflated by it (lateness most).", "",
        "Each subsection: the command, its wall time, the load around it and its output as printed "
        "(tables in markdown). Ratios in a table are measured in the same run.",
    ])
    if a.no_write:
        print(merge("", header, sections))
        return 0
    doc = DOC.read_text(encoding="utf-8") if DOC.exists() else "# Benchmarks\n"
    DOC.write_text(merge(doc, header, sections), encoding="utf-8")
    print(f"bench: wrote {DOC.relative_to(ROOT)}", file=sys.stderr)
    return 0


if __name__ == "__main__":
    sys.exit(main())
