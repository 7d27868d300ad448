"""``python bench/takeover_series.py [N] [--out DIR]``: N standby takeovers with real processes
as deployed (``--realtime``: station, standby and emulator), alternating SIGSTOP and kill -9 of
whichever station is active, in one hover at 1 m (re-taking off before the emulator's 120 s
battery limit). Per takeover: takeover time on the drone's clock (``Rig.takeover``) and as
received here, worst 3-D deviation over 2.5 s after the fault, the same over the 2.5 s of
undisturbed hover just before; then min / median / max. The figures of docs/faults.md
("Goals of issue 13.4"). Not a test: the figures depend on the machine's load."""

from __future__ import annotations

import argparse
import json
import math
import os
import signal
import statistics
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from experiments.soak import Rig  # noqa: E402

LOGS = {"gs": "groundstation", "sb": "standby"}


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n", nargs="?", type=int, default=24, help="takeovers (default 24)")
    ap.add_argument("--out", type=Path, default=None, help="folder for configs and logs (default: a temporary one)")
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix="takeovers-"))
    print(f"takeover series: {a.n} takeovers, logs in {out}, load {os.getloadavg()[0]:.1f}", flush=True)
    rows: list[dict[str, float | str]] = []
    with Rig(out, standby=True, realtime=True) as rig:
        ref = rig.takeoff()
        x, y, z = float(ref["x"]), float(ref["y"]), float(ref["z"])
        t_up = time.monotonic()
        rig.pump(3.0)
        for i in range(a.n):
            if time.monotonic() - t_up > 85.0:  # the emulator's battery lands it after 120 s
                rig.land()
                rig.pump(2.0)
                rig.takeoff()
                t_up = time.monotonic()
                rig.pump(8.0)  # the take-off's transient settles
            kind = "kill" if i % 2 else "stop"
            tb = time.monotonic()
            rig.pump(2.5)
            base = rig.deviation(x, y, z, tb, tb + 2.5)
            old = rig.active_station()
            t0 = time.monotonic()
            if kind == "stop":
                rig.signal(old, signal.SIGSTOP)
                try:
                    fig = rig.takeover(x, y, z, t0, settle=2.5)
                finally:
                    rig.signal(old, signal.SIGCONT)
                rig.pump(3.0)
            else:
                rig.kill(old)
                fig = rig.takeover(x, y, z, t0, settle=2.5)
                n_sb = len(rig.log_events(LOGS[old], "standby station="))
                if old == "sb":
                    rig.restart("sb")
                else:
                    rig.start_station(standby=True)
                # the restarted one must be up, a standby again, before the next fault
                if not rig.wait(lambda o=old, n=n_sb: len(rig.log_events(LOGS[o], "standby station=")) > n, 60.0):
                    print(f"the restarted {old} station did not come up within 60 s; stop", flush=True)
                    break
                rig.pump(3.0)
            row: dict[str, float | str] = {
                "i": i, "kind": kind, "old": old, "take_ms": 1e3 * fig["takeover_s"],
                "take_rx_ms": 1e3 * fig["takeover_rx_s"], "dev_cm": 100 * fig["deviation_m"],
                "base_cm": 100 * base, "mode": rig.drone_mode(), "load": os.getloadavg()[0]}
            rows.append(row)
            print(json.dumps(row), flush=True)
            if rig.drone_mode() != "flight":
                print("the drone is not in flight any more; stop", flush=True)
                break
        rig.land()
    for key in ("take_ms", "take_rx_ms", "dev_cm", "base_cm"):
        v = sorted(float(r[key]) for r in rows if math.isfinite(float(r[key])))
        if v:
            print(f"{key}: n={len(v)} min={v[0]:.1f} median={statistics.median(v):.1f} max={v[-1]:.1f}")
    over = [r for r in rows if float(r["dev_cm"]) >= 3.0]
    print(f">= 3 cm: {len(over)} of {len(rows)}; excess over the undisturbed hover: "
          + " ".join(f"{float(r['dev_cm']) - float(r['base_cm']):+.1f}" for r in rows))
    return 0 if len(rows) == a.n else 1


if __name__ == "__main__":
    raise SystemExit(main())
