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
raised to the flight's length in its config. With ``--realtime`` the emulator, a stand-in for
drones that fly their inner loops on their own boards, runs at ``--emulator-priority`` (40 by
default: below the station's 50, so that on this one computer the station's 30 ms tick is not
queued behind the 100 drones' 5 ms ticks; its own lateness and skipped ticks are reported).

Beside the flight, ``bench/host_stalls.py`` (``SCHED_FIFO`` 90, above everything of ours) is
the witness of host stalls: every station ``tick_gap`` (a wake-up more than two periods late)
is attributed to a host stall when the witness saw the machine stop at that time too. A
lateness-over-time figure (``fleetN-lateness.png``: the station's ``late_p99_recent_ms`` and
``late_max_recent_ms`` of its 10 s status lines, tour starts and host stalls marked) shows
the phases. Prints one summary table (markdown) and writes
``summary.json`` in ``--out``. Not a test: the figures depend on the machine and its load.
"""

from __future__ import annotations

import argparse
import contextlib
import json
import math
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
    ap.add_argument("--emulator-priority", type=int, default=40,
                    help="the emulator's SCHED_FIFO priority with --realtime (default 40, below the station's 50)")
    ap.add_argument("--no-stall-witness", action="store_true", help="do not run bench/host_stalls.py beside")
    ap.add_argument("--profile-tour", type=int, default=0,
                    help="sample the station with py-spy (on PATH; --nonblocking, 100 Hz, every thread) "
                         "through tour K (0: not); collapsed stacks in station-tourK.txt, top frames in the summary")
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
        cfg.write_text(cfg.read_text().replace("[station]\n", "[station]\nmirror = false\n", 1))
    runtime = '[runtime]\ntelemetry_form = "compact"\nfleet_mocap = "frame"\n' if a.compact else ""
    # the room: the emulator's flight volume (widened by its home grid) as large as the station's
    # (each drone's home +- reach): with the emulator's default +-4 m, a 9.5 m circle "crashed"
    # 60 of 100 drones out of the room the station had planned in
    prio = f"[realtime]\npriority = {a.emulator_priority}\n" if a.realtime else ""
    (out / "emulator.toml").write_text(f"[modes]\nflight_time_limit = {60.0 * a.minutes + 300.0:.0f}\n"
                                       f"[plant]\nx_range = [{-reach:.1f}, {reach:.1f}]\n"
                                       f"y_range = [{-reach:.1f}, {reach:.1f}]\n{runtime}{prio}")
    witness = None
    if not a.no_stall_witness:
        witness = subprocess.Popen([PY, str(ROOT / "bench" / "host_stalls.py"), "--duration",
                                    f"{60.0 * a.minutes + 600.0:.0f}", "--out", str(out / "stalls.jsonl")],
                                   cwd=out, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    logs = {k: open(out / f"{k}.log", "w") for k in ("groundstation", "emulator")}  # noqa: SIM115
    station = subprocess.Popen([PY, "-m", "groundstation.cli", "run", "--config", str(cfg), "--listen", ep, *rt],
                               env=env, cwd=out, stdout=logs["groundstation"], stderr=subprocess.STDOUT)
    emulator = subprocess.Popen([PY, "-m", "drone_emulator", "run", "--fleet", str(a.drones), "--id", "f",
                                 "--fleet-spacing", str(a.spacing), "--config", str(out / "emulator.toml"),
                                 "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING", *rt],
                                env=env, cwd=out, stdout=logs["emulator"], stderr=subprocess.STDOUT)
    summary: dict[str, Any] = {"drones": a.drones, "minutes": a.minutes, "realtime": a.realtime,
                               "mirror": not a.no_mirror, "compact": a.compact,
                               "emulator_priority": a.emulator_priority if a.realtime else None,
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
            summary.setdefault("tour_starts", []).append(time.time())
            if tours == a.profile_tour:
                prof = out / f"station-tour{tours}.txt"
                spy = subprocess.run(["py-spy", "record", "--nonblocking", "-r", "100", "-t", "-f", "raw",
                                      "-d", f"{dur:.0f}", "-p", str(station.pid), "-o", str(prof)],
                                     capture_output=True, text=True, timeout=dur + 60)
                summary["profile"] = top_frames(prof) if prof.exists() else spy.stderr[-300:]
                time.sleep(3.0)
                continue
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
                                            "late_p999_ms", "late_max_ms", "work_p50_ms", "work_p99_ms",
                                            "work_max_ms", "gc_full", "gc_full_max_ms")} if data else {}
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
        for p in (station, emulator, *([witness] if witness else [])):
            p.terminate()
        for p in (station, emulator, *([witness] if witness else [])):
            try:
                p.wait(20)
            except subprocess.TimeoutExpired:
                p.kill()
        log = (out / "groundstation.log").read_text(errors="replace").splitlines()
        emu = (out / "emulator.log").read_text(errors="replace").splitlines()
        with contextlib.suppress(ValueError, IndexError):
            summary["emulator_exit"] = {k: v for k, v in json.loads(emu[-1]).items() if k != "modes"}
        summary["stalls"] = attribute_gaps(log, out / "stalls.jsonl")
        try:
            summary.setdefault("figures", []).append(
                lateness_figure(log, out / "stalls.jsonl", summary.get("tour_starts", []),
                                out / f"fleet{a.drones}-lateness.png"))
        except (OSError, ValueError) as exc:
            say(f"no lateness figure: {exc}")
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
    st = summary["stalls"]
    print(f"\nstation tick work (wall, ms) p50 / p99 / max: {lp.get('work_p50_ms')} / {lp.get('work_p99_ms')} / "
          f"{lp.get('work_max_ms')}; full gc collections {lp.get('gc_full')}, longest {lp.get('gc_full_max_ms')} ms")
    print(f"station tick gaps (wake-ups > 2 periods late): {st['tick_gaps']}, of which during a host stall "
          f"seen by the witness: {st['during_host_stall']}; host stalls > 10 ms: {st['host_stalls']} "
          f"(> 30 ms: {st['host_stalls_30ms']}, longest {st['longest_ms']} ms, witness fifo: {st['witness_fifo']})")
    em = summary.get("emulator_exit") or {}
    print(f"emulator: {em.get('ticks')} ticks, {em.get('overruns')} overruns ({em.get('skipped_ticks')} skipped), "
          f"late mean {em.get('mean_late_ms')} / max {em.get('max_late_ms')} ms")
    return rc


def top_frames(path: Path, n: int = 25) -> dict[str, Any]:
    """From py-spy's collapsed stacks (``thread;frame;frame ... count``): samples per thread,
    and of the main thread's samples the share of each function's own (leaf) time and of
    its inclusive time, the n largest."""
    threads: dict[str, int] = {}
    leaf: dict[str, int] = {}
    incl: dict[str, int] = {}
    main_n = 0
    for line in path.read_text().splitlines():
        stack, _, cnt = line.rpartition(" ")
        if not cnt.isdigit():
            continue
        c = int(cnt)
        frames = stack.split(";")
        th = frames[0]
        threads[th] = threads.get(th, 0) + c
        if not any(k in th for k in ("MainThread", "main")):
            continue
        main_n += c
        leaf[frames[-1]] = leaf.get(frames[-1], 0) + c
        for f in set(frames[1:]):
            incl[f] = incl.get(f, 0) + c
    def pct(d: dict[str, int]) -> list[tuple[str, float]]:
        return [(k, round(100.0 * v / max(main_n, 1), 1)) for k, v in sorted(d.items(), key=lambda kv: -kv[1])[:n]]
    return {"samples_by_thread": dict(sorted(threads.items(), key=lambda kv: -kv[1])[:12]),
            "main_samples": main_n, "main_own": pct(leaf), "main_inclusive": pct(incl)}


def _log_time(line: str) -> float | None:
    """Unix time of a text log line (``2026-12-15 14:11:01,736 ...``, local time), or None."""
    try:
        stamp, ms = line[:23].split(",")
        return time.mktime(time.strptime(stamp, "%Y-%m-%d %H:%M:%S")) + int(ms) / 1e3
    except ValueError:
        return None


def _stalls(path: Path) -> tuple[list[tuple[float, float]], bool | None]:
    """The witness's gaps as (end time, gap s), and whether it ran at SCHED_FIFO (None: no file)."""
    if not path.exists():
        return [], None
    gaps, fifo = [], None
    for line in path.read_text().splitlines():
        with contextlib.suppress(ValueError):
            d = json.loads(line)
            if d.get("start") or d.get("done"):
                fifo = bool(d.get("fifo"))
            elif "gap_ms" in d:
                gaps.append((float(d["t"]), 1e-3 * float(d["gap_ms"])))
    return gaps, fifo


def attribute_gaps(log: list[str], stalls: Path, slack: float = 0.06) -> dict[str, Any]:
    """Each station ``tick_gap`` line (logged after the settle that follows a stall of
    ``stall_ms``) is "during a host stall" when a witness gap overlaps the stall's interval
    (widened by ``slack`` s on each side for the two clocks' logging)."""
    gaps, fifo = _stalls(stalls)
    ticks = []
    for ln in log:
        if " tick_gap " in ln:
            t = _log_time(ln)
            with contextlib.suppress(ValueError, IndexError):
                stall = 1e-3 * float(ln.split("stall_ms=")[1].split()[0])
                settle = 1e-3 * float(ln.split("settle_ms=")[1].split()[0])
                if t is not None:
                    ticks.append((t - settle - stall, t - settle))
    host = sum(1 for a, b in ticks if any(e - g - slack <= b and e + slack >= a for e, g in gaps))
    return {"tick_gaps": len(ticks), "during_host_stall": host, "host_stalls": len(gaps),
            "host_stalls_30ms": sum(1 for _, g in gaps if g > 0.03),
            "longest_ms": round(1e3 * max((g for _, g in gaps), default=0.0), 1), "witness_fifo": fifo,
            "unexplained": [time.strftime("%H:%M:%S", time.localtime(b)) for a, b in ticks
                            if not any(e - g - slack <= b and e + slack >= a for e, g in gaps)][:20]}


def lateness_figure(log: list[str], stalls: Path, tours: list[float], path: Path) -> str:
    """The station's lateness over the run from its status lines (every 10 s: p99 and max of
    the last 10 s; the longest tick's own work in them), tour starts (dotted) and the
    witness's host stalls > 30 ms (red ticks)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = []
    for ln in log:
        if " status ticks=" in ln and "late_p99_recent_ms=" in ln:
            t = _log_time(ln)
            with contextlib.suppress(ValueError, IndexError):
                p99 = float(ln.split("late_p99_recent_ms=")[1].split()[0])
                mx = float(ln.split("late_max_recent_ms=")[1].split()[0])
                wk = (float(ln.split("work_max_recent_ms=")[1].split()[0])
                      if "work_max_recent_ms=" in ln else math.nan)
                if t is not None:
                    rows.append((t, p99, mx, wk))
    if len(rows) < 2:
        raise ValueError("fewer than 2 status lines in the station's log")
    t0 = rows[0][0]
    fig, ax = plt.subplots(figsize=(10, 3.8))
    ax.plot([(r[0] - t0) / 60 for r in rows], [r[2] for r in rows], color="C1", lw=1, label="max of the last 10 s")
    ax.plot([(r[0] - t0) / 60 for r in rows], [r[1] for r in rows], color="C0", lw=1.4, label="p99 of the last 10 s")
    if any(r[3] == r[3] for r in rows):
        ax.plot([(r[0] - t0) / 60 for r in rows], [r[3] for r in rows], color="C2", lw=1,
                label="longest tick's own work in the last 10 s")
    ax.axhline(2.0, color="0.4", ls="--", lw=0.8, label="goal p99 2 ms")
    for i, ts in enumerate(tours):
        ax.axvline((ts - t0) / 60, color="0.6", ls=":", lw=1, label="tour start" if i == 0 else None)
    big = [(e - t0) / 60 for e, g in _stalls(stalls)[0] if g > 0.03]
    if big:
        ax.plot(big, [0.5] * len(big), "|", color="C3", ms=14, mew=2, label="host stall > 30 ms (witness)")
    ax.set_yscale("log")
    ax.set_xlabel("minutes since the station's first status line")
    ax.set_ylabel("tick lateness, tick work (ms)")
    ax.legend(loc="upper center", bbox_to_anchor=(0.5, -0.2), fontsize=8, ncol=3)
    ax.grid(alpha=0.3, which="both")
    fig.savefig(path, dpi=110, bbox_inches="tight")
    plt.close(fig)
    return str(path)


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
