"""``python bench/host_stalls.py --duration S [--out stalls.jsonl]``: an independent witness of
host stalls, to run beside a real-time flight (bench/fleet_flight.py starts it).

A loop at ``SCHED_FIFO`` priority 90 (above every process of the project, whose default is 50)
sleeps 1 ms at a time and records every gap longer than ``--gap`` ms (default 10) between two
of its wake-ups: nothing of ours can delay it, so such a gap means the whole machine did not
run it: the hypervisor took the vCPUs away (then the host's steal counter in ``/proc/stat``
usually advances; it counts in 10 ms ticks, so shorter steals may not show) or the kernel
itself was busy. One JSON object per gap: ``t`` (Unix time at the end of the gap, s),
``gap_ms``, ``steal_ms`` (the steal counter's advance over the gap and up to 1 s before it). A last line
``{"done": true, "gaps": n, ...}`` ends a run that was not stopped by a signal; the first line
``{"start": true, "fifo": bool, "why": ...}`` says whether the priority was granted: without
it the witness is no better than any other process and says so.

Not a test: what it sees depends on the host.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time


def steal_ms() -> int:
    """The host's steal time (ms) from /proc/stat (all CPUs; USER_HZ = 100); 0 when absent."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
        return 10 * int(fields[8]) if len(fields) > 8 else 0
    except OSError:
        return 0


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--duration", type=float, required=True, help="seconds to watch")
    ap.add_argument("--gap", type=float, default=10.0, help="record gaps longer than this (ms, default 10)")
    ap.add_argument("--priority", type=int, default=90, help="SCHED_FIFO priority (default 90)")
    ap.add_argument("--out", default="-", help="JSON lines file (default: stdout)")
    a = ap.parse_args()
    out = sys.stdout if a.out == "-" else open(a.out, "w")  # noqa: SIM115
    why = ""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(a.priority))
    except (OSError, AttributeError) as e:
        why = f"SCHED_FIFO {a.priority} refused: {e}"
    # said at once (the witness is usually ended by a signal, before its last line)
    out.write(json.dumps({"start": True, "fifo": not why, "why": why}) + "\n")
    out.flush()
    limit = a.gap * 1e-3
    t_end = time.monotonic() + a.duration
    last = time.monotonic()
    s0, t_s = steal_ms(), last
    n = 0
    while last < t_end:
        time.sleep(0.001)
        now = time.monotonic()
        if now - t_s > 1.0 and now - last <= limit:
            s0, t_s = steal_ms(), now
        if now - last > limit:
            s1 = steal_ms()
            out.write(json.dumps({"t": round(time.time(), 4), "gap_ms": round(1e3 * (now - last), 2),
                                  "steal_ms": s1 - s0}) + "\n")
            out.flush()
            s0, t_s = s1, now
            n += 1
        last = now
    out.write(json.dumps({"done": True, "gaps": n, "fifo": not why, "why": why}) + "\n")
    out.flush()
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
