"""``python bench/fleet_flight.py [--drones 100] [--minutes 10] [--realtime]``: a fleet flown as a
user flies one, through the project's own commands only (issue 14, "Must show").

1. ``groundstation fleet-config --drones N`` writes the station config (per-member keys derived
   from one fleet key, homes on the emulator's grid, flight volumes wide enough for the tour);
2. ``groundstation run`` and ``drone-emulator run --fleet N`` start on one loopback zenoh
   endpoint (``--realtime``: both as deployed, SCHED_FIFO and memory locked);
3. ``groundstation takeoff --drone all``, wait until ``groundstation fleet --json`` shows every
   drone in flight;
4. ``groundstation formation --drone all tour`` (grid -> circle -> line -> grid, the
   separation guard checks it as a whole), repeated until ``--minutes`` of flight are over;
   Meanwhile ``groundstation fleet --json --watch 1`` (the operator's fleet view, one
   ``fleet_status`` a second) is kept in ``watch.jsonl``: a top-down figure and an
   error-vs-time figure (``fleetN-topdown.png``, ``fleetN-error.png``) are drawn from it;
5. ``groundstation status --drone all --json``: the station's tick lateness p99 / p99.9 /
   max and missed ticks over its whole run, and per drone the worst formation error of its
   last tour (``track_err_max_m``); then ``groundstation land --drone all``, waiting (60 s at
   most) until ``fleet --json`` shows every drone on the ground; separation alarms and crashes
   counted from the two logs.

The emulator's battery limit (``modes.flight_time_limit``, 120 s as the paper's Mambo) is
raised to the flight's length in its config. Prints one summary table (markdown) and writes
``summary.json`` in ``--out``. Not a test: the figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import json
import os
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from protocol.zenoh_transport import free_tcp_port  # noqa: E402

PY = sys.executable


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--drones", type=int, default=100, help="fleet size (default 100)")
    ap.add_argument("--minutes", type=float, default=10.0, help="minutes of flight (default 10)")
    ap.add_argument("--spacing", type=float, default=1.0, help="home grid spacing (m, default 1)")
    ap.add_argument("--dwell", type=float, default=15.0, help="seconds between the tour's steps (default 15)")
    ap.add_argument("--radius", type=float, default=None, help="the tour's circle radius (m; default: the CLI's)")
    ap.add_argument("--rows", type=int, default=None, help="ranks of the tour's line (default: the CLI's, 1)")
    ap.add_argument("--realtime", action="store_true", help="both processes with --realtime (as deployed)")
    ap.add_argument("--no-mirror", action="store_true",
                    help="station.mirror = false: no state samples for a standby (at N = 100 the mirror "
                         "costs the station its budget)")
    ap.add_argument("--compact", action="store_true",
                    help="the emulator's compact downlink and one mocap frame for all bodies "
                         "(runtime.telemetry_form = compact, fleet_mocap = frame)")
    ap.add_argument("--out", type=Path, default=None, help="folder for configs, logs, summary")
    a = ap.parse_args()
    out = a.out or Path(tempfile.mkdtemp(prefix=f"fleet{a.drones}-"))
    out.mkdir(parents=True, exist_ok=True)
    env = dict(os.environ, MAMBO_KEY_DIR=str(out / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    kf = out / "fleet.key"
    kf.write_text(secrets.token_hex(32))
    kf.chmod(0o600)
    cfg = out / "station.toml"
    reach = a.spacing * a.drones ** 0.5 + 3.0  # the tour's circle and line leave the home cells
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    rt = ["--realtime"] if a.realtime else []

    def gs(*args: str, timeout: float = 120.0) -> tuple[int, Any]:
        r = subprocess.run([PY, "-m", "groundstation.cli", *args[:1], *args[1:], "--config", str(cfg),
                            "--connect", ep], env=env, cwd=out, capture_output=True, text=True, timeout=timeout)
        try:
            return r.returncode, json.loads(r.stdout)
        except ValueError:
            return r.returncode, r.stdout + r.stderr

    def say(msg: str) -> None:
        print(f"[{time.strftime('%H:%M:%S')}] {msg}", flush=True)

    subprocess.run([PY, "-m", "groundstation.cli", "fleet-config", "--drones", str(a.drones), "--id-prefix", "f",
                    "--spacing", str(a.spacing), "--reach", f"{reach:.1f}", "--fleet-key-file", str(kf),
                    "--out", str(cfg), "--force"], check=True, env=env, cwd=out, capture_output=True, timeout=120)
    if a.no_mirror:
        cfg.write_text(cfg.read_text() + "\n[station]\nmirror = false\n")
    runtime = '[runtime]\ntelemetry_form = "compact"\nfleet_mocap = "frame"\n' if a.compact else ""
    # the room: the emulator's flight volume (widened by its home grid) as large as the station's
    # (each drone's home +- reach): with the emulator's default +-4 m, a 9.5 m circle "crashed"
    # 60 of 100 drones out of the room the station had planned in
    (out / "emulator.toml").write_text(f"[modes]\nflight_time_limit = {60.0 * a.minutes + 300.0:.0f}\n"
                                       f"[plant]\nx_range = [{-reach:.1f}, {reach:.1f}]\n"
                                       f"y_range = [{-reach:.1f}, {reach:.1f}]\n{runtime}")
    logs = {k: open(out / f"{k}.log", "w") for k in ("groundstation", "emulator")}  # noqa: SIM115
    station = subprocess.Popen([PY, "-m", "groundstation.cli", "run", "--config", str(cfg), "--listen", ep, *rt],
                               env=env, cwd=out, stdout=logs["groundstation"], stderr=subprocess.STDOUT)
    emulator = subprocess.Popen([PY, "-m", "drone_emulator", "run", "--fleet", str(a.drones), "--id", "f",
                                 "--fleet-spacing", str(a.spacing), "--config", str(out / "emulator.toml"),
                                 "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING", *rt],
                                env=env, cwd=out, stdout=logs["emulator"], stderr=subprocess.STDOUT)
    summary: dict[str, Any] = {"drones": a.drones, "minutes": a.minutes, "realtime": a.realtime,
                               "mirror": not a.no_mirror, "compact": a.compact,
                               "load_start": os.getloadavg()[0]}
    rc = 1
    try:
        say(f"{a.drones} drones: station and emulator started (logs in {out})")
        t_end = time.monotonic() + 90.0 + 0.5 * a.drones
        while True:
            code, rep = gs("takeoff", "--drone", "all", "--json", "--timeout", "10")
            if code == 0 or time.monotonic() > t_end:
                break
            time.sleep(2.0)
        summary["takeoff_rc"] = code
        t_up = time.monotonic()
        while time.monotonic() < t_end:
            code, rep = gs("fleet", "--json", "--timeout", "10")
            rows = [d.get("row", {}) for d in rep.get("drones", [])] if isinstance(rep, dict) else []
            flying = sum(1 for r in rows if r.get("mode") == "flight")
            if rows and flying == len(rows):
                break
            time.sleep(2.0)
        summary["airborne_s"] = round(time.monotonic() - t_up, 1)
        say(f"take-off: rc {summary['takeoff_rc']}, all in flight after {summary['airborne_s']} s")
        # the fleet view once a second, as an operator watches it (one fleet_status per refresh)
        watch_out = open(out / "watch.jsonl", "w")  # noqa: SIM115
        watcher = subprocess.Popen([PY, "-m", "groundstation.cli", "fleet", "--json", "--watch", "1",
                                    "--timeout", "5", "--config", str(cfg), "--connect", ep],
                                   env=env, cwd=out, stdout=watch_out, stderr=subprocess.DEVNULL)
        t_fly = time.monotonic()
        tours = 0
        while time.monotonic() - t_fly < 60.0 * a.minutes:
            shape = [*(["--radius", str(a.radius)] if a.radius else []), *(["--rows", str(a.rows)] if a.rows else [])]
            code, rep = gs("formation", "--drone", "all", "tour", "--dwell", str(a.dwell), *shape, "--json",
                           "--timeout", "20")
            if code != 0:
                summary.setdefault("formation_refusals", []).append(str(rep)[:300])
                say(f"formation refused: {str(rep)[:200]}")
                break
            tours += 1
            dur = float((rep.get("data") or {}).get("duration") or 4 * a.dwell) if isinstance(rep, dict) else 4 * a.dwell
            say(f"tour {tours} started ({dur:.0f} s)")
            time.sleep(dur + 3.0)
        summary["tours"] = tours
        watcher.terminate()
        watcher.wait(10)
        watch_out.close()
        try:
            summary["figures"] = figures(out / "watch.jsonl", out / f"fleet{a.drones}")
        except (OSError, ValueError) as exc:
            say(f"no figures: {exc}")
        code, st = gs("status", "--drone", "all", "--per-drone", "--json", "--timeout", "30")
        data = [d.get("data", {}) for d in st.get("drones", [])] if isinstance(st, dict) else []
        loop = {k: data[0].get(k) for k in ("ticks", "overruns", "gaps", "late_p50_ms", "late_p99_ms",
                                            "late_p999_ms", "late_max_ms")} if data else {}
        errs = sorted(((float(d.get("track_err_max_m") or 0.0), str(d.get("drone"))) for d in data), reverse=True)
        summary.update(loop=loop, worst_formation_error=errs[:5], drones_reporting=len(data),
                       in_flight=sum(1 for d in data if d.get("mode") == "flight"), load_end=os.getloadavg()[0])
        code, _ = gs("land", "--drone", "all", "--json", "--timeout", "10")
        summary["land_rc"] = code
        t_land, landed = time.monotonic(), 0
        while time.monotonic() - t_land < 60.0:
            time.sleep(3.0)
            code, rep = gs("fleet", "--json", "--timeout", "10")
            rows = [d.get("row", {}) for d in rep.get("drones", [])] if isinstance(rep, dict) else []
            landed = sum(1 for r in rows if r.get("mode") in ("idle", "landed"))
            if rows and landed == len(rows):
                break
        summary["landed"] = landed
        summary["landed_after_s"] = round(time.monotonic() - t_land, 1)
        say(f"land: {landed} of {a.drones} on the ground after {summary['landed_after_s']} s")
        rc = 0 if (summary.get("tours") and summary["in_flight"] == a.drones and landed == a.drones) else 1
    finally:
        for p in (station, emulator):
            p.terminate()
        for p in (station, emulator):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        log = (out / "groundstation.log").read_text(errors="replace").splitlines()
        summary["separation_alarms"] = sum(1 for ln in log if " separation drone=" in ln)
        summary["crashed"] = len({ln.split(" drone=")[1].split()[0] for ln in log
                                  if 'reason="drone crashed' in ln and " drone=" in ln})
        (out / "summary.json").write_text(json.dumps(summary, indent=1, default=str))
    lp = summary.get("loop", {})
    print(f"\n| drones | flight | tours | station late p99 / p99.9 / max (ms) | missed ticks | in flight at the end "
          f"| landed | crashed | separation alarms | worst formation error | load |\n|---|---|---|---|---|---|---|---|---|---|---|\n"
          f"| {a.drones} | {a.minutes:g} min | {summary.get('tours')} | {lp.get('late_p99_ms')} / {lp.get('late_p999_ms')}"
          f" / {lp.get('late_max_ms')} | {lp.get('overruns')} | {summary.get('in_flight')} of {a.drones} | "
          f"{summary.get('landed')} | {summary.get('crashed')} | {summary.get('separation_alarms')} | "
          + (f"{100 * summary['worst_formation_error'][0][0]:.1f} cm ({summary['worst_formation_error'][0][1]})"
             if summary.get("worst_formation_error") else "-")
          + f" | {summary['load_start']:.1f} -> {summary.get('load_end', float('nan')):.1f} |")
    return rc


def figures(watch: Path, prefix: Path) -> list[str]:
    """A top-down figure (references grey, measured positions in colour) and an
    error-vs-time figure (|measured - reference| per drone: worst, median) from the fleet
    view's refreshes (one ``fleet --json`` document a second); their paths."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    keys = ("x", "y", "z", "x_ref", "y_ref", "z_ref")
    frames: list[dict[str, list[float]]] = []
    for line in watch.read_text().splitlines():
        try:
            doc = json.loads(line)
        except ValueError:
            continue
        row = {}
        for d in doc.get("drones", []):
            v = [d.get("data", {}).get(k) for k in keys]
            if all(isinstance(x, (int, float)) for x in v):
                row[str(d["drone"])] = [float(x) for x in v]
        if row:
            frames.append(row)
    if len(frames) < 2:
        raise ValueError(f"{watch}: fewer than 2 fleet views")
    ids = sorted(set().union(*frames))
    arr = np.full((len(frames), len(ids), 6), np.nan)
    for k, fr in enumerate(frames):
        for i, did in enumerate(ids):
            if did in fr:
                arr[k, i] = fr[did]
    t = np.arange(len(frames), dtype=float)  # one refresh a second
    fig, ax = plt.subplots(figsize=(7, 7))
    for i in range(len(ids)):
        ax.plot(arr[:, i, 3], arr[:, i, 4], color="0.75", lw=0.8)
        ax.plot(arr[:, i, 0], arr[:, i, 1], lw=0.8)
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(f"{len(ids)} drones, real processes (grey: reference; colour: measured, 1 s samples)")
    p1 = f"{prefix}-topdown.png"
    fig.savefig(p1, dpi=110, bbox_inches="tight")
    plt.close(fig)
    err = 100.0 * np.linalg.norm(arr[:, :, :3] - arr[:, :, 3:], axis=2)
    fig, ax = plt.subplots(figsize=(9, 3.5))
    ax.plot(t, err, color="0.6", lw=0.4)
    ax.plot(t, np.nanmax(err, axis=1), color="C3", lw=1.2, label="worst drone")
    ax.plot(t, np.nanmedian(err, axis=1), color="C0", lw=1.2, label="median drone")
    ax.set_xlabel("time in flight (s, one fleet view a second)")
    ax.set_ylabel("|measured - reference| (cm)")
    ax.legend(loc="upper right")
    ax.grid(alpha=0.3)
    p2 = f"{prefix}-error.png"
    fig.savefig(p2, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return [p1, p2]


if __name__ == "__main__":
    raise SystemExit(main())
