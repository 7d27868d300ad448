"""Start-up time of the command-line entry points (median and spread of repeated runs).

    python bench/bench_startup.py [--repeat 10]

Measures, in one run and on the same machine: ``drone-emulator --help``, ``groundstation
--help``, ``groundstation status --help``, ``groundstation estop --help`` and ``groundstation
status`` with no daemon running (it fails fast: that is the point of the measurement), and
prints a Markdown table. Not a test: wall-clock figures belong here, not in the suite.
"""

from __future__ import annotations

import argparse
import os
import shutil
import statistics
import subprocess
import sys
import tempfile
import time

CASES = [
    ("drone-emulator --help", ["drone-emulator", "--help"]),
    ("groundstation --help", ["groundstation", "--help"]),
    ("groundstation status --help", ["groundstation", "status", "--help"]),
    ("groundstation estop --help", ["groundstation", "estop", "--help"]),
    ("groundstation status (no daemon)", ["groundstation", "status", "--connect", "tcp/127.0.0.1:9"]),
    ("groundstation estop (no daemon)", ["groundstation", "estop", "--connect", "tcp/127.0.0.1:9"]),
]


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=10)
    a = ap.parse_args()
    bindir = os.path.dirname(sys.executable)
    env = dict(os.environ, MAMBO_KEY_DIR=tempfile.mkdtemp(), MAMBO_DRONE_KEY="ab" * 32)
    rows = []
    for name, argv in CASES:
        exe = shutil.which(argv[0], path=bindir) or argv[0]
        ts = []
        for _ in range(a.repeat):
            t0 = time.perf_counter()
            subprocess.run([exe, *argv[1:]], capture_output=True, env=env, timeout=60)
            ts.append(time.perf_counter() - t0)
        rows.append((name, statistics.median(ts), min(ts), max(ts)))
    base = rows[0][1]
    print("| command | median (s) | min-max (s) | vs `drone-emulator --help` |\n|---|---|---|---|")
    for name, med, lo, hi in rows:
        print(f"| `{name}` | {med:.3f} | {lo:.3f}-{hi:.3f} | {med / base:.2f}x |")
    return 0


if __name__ == "__main__":
    sys.exit(main())
