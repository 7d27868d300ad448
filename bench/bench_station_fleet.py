"""The station serving a fleet on the real path: real processes on loopback (issue 14.3/14.6).

    python bench/bench_station_fleet.py [--sizes 1,10,50,100,200] [--hover 25] [--profile]
        [--fleet-mocap frame|members] [--telemetry compact|full] [--realtime none|station|both]
        [--no-mirror] [--no-batch] [--flight-time S]

Issue 14.3's goal at N = 100 (p99 <= 2 ms, 0 missed ticks) was met once, in a 25 s hover,
with ``--realtime both --no-mirror --telemetry compact`` (fleet mocap frames; load 7.2-7.7:
p99 1.16 ms, p99.9 2.39 ms, 0 missed, station 0.82 cores, emulator 0.70); with the standby
mirror on (the default ``station.mirror``) the same run missed 404 ticks (p99 66 ms, load
2.3-14). Since the mirror's one state sample per tick, the batched fleet commands and the
fleet defaults (frame mocap, compact downlink), ``--realtime both`` with the mirror on
(2026-12-15, four 25 s hovers, load 4.2-22): p99 0.43 / 0.10 / 1.36 / 0.45 ms, p99.9
7.5 / 1.0 / 2.8 / 1.8 ms, 0 missed ticks in every run, station 0.71-0.78 cores, emulator
0.47-0.51; commands per drone (``--no-batch``, same hour, load 4.8-16.6): p99 0.08 / 8.98 /
- / 0.08 ms, one run of three collapsed (189 missed ticks at load 10-16.6), station
0.71-0.89 cores, emulator 0.54-0.69. Batched is therefore the default. The 10 minutes
(``--hover 600``, the emulated battery lengthened to 720 s, ``--flight-time``; load 2.5-5):
all 100 flying throughout, p99 0.32 ms, p99.9 9.17 ms, max 91 ms, 9 missed ticks, every one
in five gaps of 34-91 ms at wall-clock two-minute marks (13:35:00, 13:37:00, 13:39:00 twice,
13:43:00; an earlier 600 s run: 13:19:00, 13:21:00, 13:23:00) in which the emulator stalled
too (765 overruns, max 100 ms): the host, not the station (its full collections: 153, the
longest 9.1 ms). The issue's 0 missed ticks over 10 minutes is not met on this shared host.

The station's per-drone cost (issue 14.5; 2026-12-15 16:01-16:32 UTC, ``--sizes 100 --hover 20
--realtime both``, four pairs alternating the tree before that work, f3e7912^, and the tree
after it, load 3.5-12): station main thread 0.66 / 0.67 / 0.62 / 0.67 -> 0.57 / 0.52 / 0.61 /
0.57 cores (median ~200 -> ~171 us CPU per drone per 30 ms tick, -14 %), 0 missed ticks in
all eight; with the fleet frame parsed once (b4564b5; 16:46-16:49 UTC, load 3.7-6.4, two
pairs): 0.57 / 0.62 -> 0.48 / 0.51 cores (~180 -> ~150 us per drone per tick, -17 %). Most of it is ``station.telemetry_every = 3`` in the fleet config (10 Hz station
telemetry per drone, spread over the ticks) and the mirror's cheaper state packing; not the
3x of the issue. Where the main thread's time goes now (cProfile, 15 s hover): ingest 48 %
(fleet mocap bodies 29 %: split, MAC, decode, gate, ~10 us per body, 3.45 bodies per drone per
tick; drone telemetry 16 %), the nodes' ticks 43 % (DroneStation.step 18 %, health 9 %), the
mirror 13 %.

For each N: ``groundstation fleet-config --drones N`` writes the station config (derived
keys), then ``drone-emulator run --fleet N --fleet-key-file F`` and ``groundstation run
--config <it>`` run as two processes on one loopback zenoh endpoint. Every drone is taken off
through the project's operator client (``groundstation.commands.operator.request``, what
``groundstation takeoff`` sends: authenticated, bound to the station's epoch; a few threads
in parallel), the bench waits until the station reports each in ``flight`` (or gives up after
60 s + 0.3 s per drone), lets the fleet hover ``--hover`` s, then reads ``groundstation status
--json`` (the real CLI, one drone; the loop timing is the station's, for all drones: lateness
p50/p99/p99.9/max over every tick since start, overruns = missed ticks), every drone's mode
(operator client), the CPU seconds (``/proc/<pid>/stat`` utime+stime; the station's split by
thread from ``/proc/<pid>/task``) and RSS of each process over the hover window, and for 3 s
after it the station's outgoing message rate (a ``mambo/**`` subscriber in the bench
process, samples/s and kB/s: commands, station telemetry and state; the emulator's samples go
to the station only in peer mode, so the drones' rate is the emulator's own counters,
telemetry + mocap samples per second of its run; the subscriber loads the machine too, so it
comes after the timing snapshot). Then every drone lands and both processes get SIGTERM; the emulator's own tick
statistics (its last JSON line) are read.

``--profile``: one more run with the station under cProfile (``--hover`` s) at
``--profile-n``, else at the largest N that kept every drone flying with no missed tick (a
collapsed run profiles the collapse, not the work); top functions by own time printed (py-spy
is not installed here).

Not a test: the figures depend on the machine and its load (record ``uptime`` with them).
"""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import secrets
import signal
import subprocess
import sys
import tempfile
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from groundstation.commands.operator import request  # noqa: E402
from groundstation.config import StationConfig  # noqa: E402
from protocol.zenoh_transport import free_tcp_port, open_session  # noqa: E402

PY = sys.executable
CLK = os.sysconf("SC_CLK_TCK")


def cpu_s(pid: int, task: str | None = None) -> float:
    """utime + stime (s) of a process (or one of its threads)."""
    p = f"/proc/{pid}/task/{task}/stat" if task else f"/proc/{pid}/stat"
    f = Path(p).read_text().rsplit(")", 1)[1].split()
    return (int(f[11]) + int(f[12])) / CLK


def rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def threads_cpu(pid: int) -> dict[str, float]:
    """CPU s per thread name (threads of one name summed)."""
    out: dict[str, float] = {}
    for t in os.listdir(f"/proc/{pid}/task"):
        with contextlib.suppress(OSError, ValueError, IndexError):
            name = Path(f"/proc/{pid}/task/{t}/comm").read_text().strip()
            name = "main" if t == str(pid) else name.rstrip("0123456789-_ ") or name
            out[name] = out.get(name, 0.0) + cpu_s(pid, t)
    return out


def kind_of(key: str) -> str:
    """``cmd``, ``telemetry/station``, ... of a drone's key; ``fleet/cmd`` (a fleet's
    batched commands), ``fleet/mocap``, ``station/fleet/state`` (the mirror's fleet sample)."""
    parts = key.split("/")
    if len(parts) > 3 and parts[1] == "fleet":
        return "fleet/" + "/".join(parts[3:])
    if parts[1:] == ["station", "fleet", "state"]:
        return "station/fleet/state"
    return "/".join(parts[2:]) if len(parts) > 2 else key


def measure_rates(session: Any, seconds: float) -> dict[str, tuple[float, float]]:
    """samples/s and kB/s by key kind (cmd, mocap, telemetry/drone, ...) on ``mambo/**``."""
    counts: dict[str, list[int]] = {}
    lock = threading.Lock()

    def cb(s: Any) -> None:
        k = kind_of(str(s.key_expr))
        n = len(s.payload.to_bytes())
        with lock:
            c = counts.setdefault(k, [0, 0])
            c[0] += 1
            c[1] += n

    sub = session.declare_subscriber("mambo/**", cb)
    time.sleep(seconds)
    sub.undeclare()
    with lock:
        return {k: (c[0] / seconds, c[1] / seconds / 1e3) for k, c in sorted(counts.items())}


def run_one(n: int, hover: float, *, profile: Path | None = None, say: Any = print,
            fleet_mocap: str = "frame", realtime: str = "none", mirror: bool = True,
            telemetry: str = "compact", batch: bool = True, flight_time: float = 0.0) -> dict[str, Any]:
    tmp = Path(tempfile.mkdtemp(prefix=f"bench_sf{n}_"))
    kf = tmp / "fleet.key"
    kf.write_text(secrets.token_hex(32))
    out = tmp / "station.toml"
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    os.environ["MAMBO_KEY_DIR"] = env["MAMBO_KEY_DIR"]  # the client's operator seq files, here too
    subprocess.run([PY, "-m", "groundstation.cli", "fleet-config", "--drones", str(n), "--id-prefix", "b",
                    "--fleet-key-file", str(kf), "--out", str(out)], check=True, env=env, cwd=tmp,
                   capture_output=True, text=True, timeout=120)
    station = ([] if mirror else ["mirror = false"]) + ([] if batch else ["batch_commands = false"])
    if station:  # no state samples for a standby (station.mirror); every command on its own key
        # into the generated [station] section (a second [station] table is not TOML)
        out.write_text(out.read_text().replace("[station]\n", "[station]\n" + "\n".join(station) + "\n", 1))
    cfg = StationConfig.from_toml(out)
    ids = list(cfg.drones)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    gs_cmd = [PY, "-m", "groundstation.cli", "--log-level", "WARNING", "run", "--config", str(out), "--listen", ep,
              *(["--realtime"] if realtime in ("station", "both") else [])]
    if profile is not None:
        gs_cmd = [PY, "-m", "cProfile", "-o", str(profile), *gs_cmd[1:]]
    gs_err = open(tmp / "gs.err", "w")  # noqa: SIM115 - closed below
    emu_err = open(tmp / "emu.err", "w")  # noqa: SIM115
    gs = subprocess.Popen(gs_cmd, cwd=tmp, env=env, stdout=subprocess.DEVNULL, stderr=gs_err)
    emu_toml = tmp / "emulator.toml"  # frame and compact: a fleet's defaults (members and full before)
    emu_toml.write_text(f'[runtime]\nfleet_mocap = "{fleet_mocap}"\ntelemetry_form = "{telemetry}"\n'
                        + (f"[modes]\nflight_time_limit = {flight_time:g}\n" if flight_time > 0 else ""))
    emu = subprocess.Popen([PY, "-m", "drone_emulator", "run", "--fleet", str(n), "--id", "b",
                            "--config", str(emu_toml),
                            "--fleet-key-file", str(kf), "--connect", ep, "--log-level", "WARNING",
                            *(["--realtime"] if realtime == "both" else [])],
                           cwd=tmp, env=env, stdout=subprocess.PIPE, stderr=emu_err, text=True)
    res: dict[str, Any] = {"n": n, "fleet_mocap": fleet_mocap, "realtime": realtime, "mirror": mirror,
                           "telemetry": telemetry, "batch": batch, "flight_time": flight_time}
    session = None
    try:
        session = open_session(connect=[ep])

        def ask(d: str, op: str) -> tuple[int, Any]:
            return request(d, op, {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)

        t_end = time.monotonic() + 30.0 + 0.2 * n  # one deadline for all take-offs

        def take_off(d: str) -> bool:
            while time.monotonic() < t_end:
                if gs.poll() is not None or emu.poll() is not None:
                    return False
                code, _ = ask(d, "takeoff")
                if code == 0:
                    return True
                time.sleep(0.5)
            return False

        def mode(d: str) -> str:
            code, r = ask(d, "status")
            if code != 0:
                res.setdefault("status_failures", []).append(f"{d}: rc {code}: {r if isinstance(r, str) else r.message}")
            return str(r.data.get("mode")) if code == 0 else "?"

        t0 = time.monotonic()
        with ThreadPoolExecutor(max_workers=8) as pool:
            accepted = sum(pool.map(take_off, ids))
            res["takeoff_accepted"] = accepted
            end = time.monotonic() + 60.0 + 0.3 * n
            modes: list[str] = []
            while time.monotonic() < end:
                modes = list(pool.map(mode, ids))
                if all(m == "flight" for m in modes) or all(m not in ("takeoff",) for m in modes):
                    break
                time.sleep(1.0)
            res["airborne_s"] = round(time.monotonic() - t0, 1)
            res["in_flight_after_takeoff"] = sum(m == "flight" for m in modes)
            say(f"  N={n}: {accepted} take-offs accepted, {res['in_flight_after_takeoff']} in flight "
                f"after {res['airborne_s']} s")
            res["load_hover_start"] = round(os.getloadavg()[0], 2)
            c_gs, c_emu, th0 = cpu_s(gs.pid), cpu_s(emu.pid), threads_cpu(gs.pid)
            code, st0 = ask(ids[0], "status")
            h0 = time.monotonic()
            time.sleep(hover)
            code1, st1 = ask(ids[0], "status")
            dt = time.monotonic() - h0
            res["load_hover_end"] = round(os.getloadavg()[0], 2)
            res["cpu_station"] = (cpu_s(gs.pid) - c_gs) / dt
            res["cpu_emulator"] = (cpu_s(emu.pid) - c_emu) / dt
            th1 = threads_cpu(gs.pid)
            res["station_threads"] = {k: round((th1[k] - th0.get(k, 0.0)) / dt, 3) for k in th1
                                      if th1[k] - th0.get(k, 0.0) > 0.005 * dt}
            res["rss_station_mb"] = rss_mb(gs.pid)
            res["rss_emulator_mb"] = rss_mb(emu.pid)
            r = subprocess.run([PY, "-m", "groundstation.cli", "status", "--drone", ids[0], "--config", str(out),
                                "--connect", ep, "--json", "--timeout", "10"], env=env, cwd=tmp,
                               capture_output=True, text=True, timeout=60)
            st = json.loads(r.stdout)["data"] if r.returncode == 0 else {}
            res["status"] = {k: st.get(k) for k in ("ticks", "overruns", "gaps", "late_p50_ms", "late_p99_ms",
                                                    "late_p999_ms", "late_max_ms", "settles", "settle_superseded",
                                                    "settle_over_budget", "command_path", "gc_full",
                                                    "gc_full_max_ms")}
            if code == 0 and code1 == 0:
                d0, d1 = st0.data, st1.data
                res["hover_ticks"] = int(d1.get("ticks", 0)) - int(d0.get("ticks", 0))
                res["hover_overruns"] = int(d1.get("overruns", 0)) - int(d0.get("overruns", 0))
                res["hover_expected_ticks"] = round(dt / cfg.period)
            modes = list(pool.map(mode, ids))
            res["in_flight_after_hover"] = sum(m == "flight" for m in modes)
            res["modes_after_hover"] = {m: modes.count(m) for m in sorted(set(modes))}
            if profile is None:
                res["rates"] = measure_rates(session, 3.0)
            list(pool.map(lambda d: ask(d, "land"), ids))
            end = time.monotonic() + 20.0
            while time.monotonic() < end:
                modes = list(pool.map(mode, ids))
                if not any(m in ("takeoff", "flight", "landing") for m in modes):
                    break
                time.sleep(1.0)
            res["modes_after_land"] = {m: modes.count(m) for m in sorted(set(modes))}
    finally:
        if session is not None:
            session.close()
        for p in (gs, emu):  # the station first (it lands what still flies), then the drones
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
                with contextlib.suppress(subprocess.TimeoutExpired):
                    p.wait(timeout=15)
        try:
            o, _ = emu.communicate(timeout=20)
            lines = [ln for ln in (o or "").splitlines() if ln.startswith("{")]
            res["emulator"] = json.loads(lines[-1]) if lines else {}
        except subprocess.TimeoutExpired:
            emu.kill()
            emu.communicate()
        try:
            gs.wait(timeout=20)
        except subprocess.TimeoutExpired:
            gs.kill()
            gs.wait()
        gs_err.close()
        emu_err.close()
        res["rc"] = (gs.returncode, emu.returncode)
        res["stderr_tail"] = [(tmp / f).read_text().strip().splitlines()[-3:] for f in ("gs.err", "emu.err")]
    return res


def table(rows: list[dict[str, Any]]) -> str:
    out = ["| N | in flight (after take-off / after hover) | station late p50 / p99 / p99.9 / max (ms) | "
           "missed ticks (overruns): run / hover | hover ticks run / due | station CPU (cores) | station CPU per drone-tick (us) | "
           "station CPU by thread (cores) | emulator CPU (cores) | emulator late mean / max (ms), overruns / skipped | "
           "RSS station / emulator (MB) | msgs/s: station out (kB/s) + drones out | load (1 min) hover start / end |",
           "|---|---|---|---|---|---|---|---|---|---|---|---|---|"]
    for r in rows:
        s = r.get("status", {})
        e = r.get("emulator", {})
        rates = r.get("rates", {})
        tot = st_out = sum(v[0] for v in rates.values())
        kb = sum(v[1] for v in rates.values())
        th = ", ".join(f"{k} {v:.2f}" for k, v in sorted(r.get("station_threads", {}).items(), key=lambda kv: -kv[1])[:3])
        run_s = e.get("ticks", 0) * 0.005 or float("nan")
        moc = e.get("mocap_out", 0)  # bodies; in frame mode one sample carries every body
        tot += (e.get("telemetry_out", 0) + (moc / r["n"] if r.get("fleet_mocap") == "frame" else moc)) / run_s
        out.append(
            f"| {r['n']} | {r.get('in_flight_after_takeoff', '?')} / {r.get('in_flight_after_hover', '?')} | "
            f"{s.get('late_p50_ms')} / {s.get('late_p99_ms')} / {s.get('late_p999_ms')} / {s.get('late_max_ms')} | "
            f"{s.get('overruns')} / {r.get('hover_overruns', '?')} | {r.get('hover_ticks', '?')} / "
            f"{r.get('hover_expected_ticks', '?')} | {r.get('cpu_station', float('nan')):.2f} | "
            f"{1e6 * r.get('cpu_station', float('nan')) * 0.030 / r['n']:.0f} | {th} | "
            f"{r.get('cpu_emulator', float('nan')):.2f} | {e.get('mean_late_ms', '?')} / {e.get('max_late_ms', '?')}, "
            f"{e.get('overruns', '?')} / {e.get('skipped_ticks', '?')} | {r.get('rss_station_mb', float('nan')):.0f} / "
            f"{r.get('rss_emulator_mb', float('nan')):.0f} | {st_out:.0f} ({kb:.0f}) + {tot - st_out:.0f} | "
            f"{r.get('load_hover_start', '?')} / {r.get('load_hover_end', '?')} |")
    return "\n".join(out)


def verdict(rows: list[dict[str, Any]]) -> str:
    """The largest N that kept the budget (issue 14.3: p99 <= 2 ms, no missed tick, all flying)."""
    ok = [r["n"] for r in rows if "n" in r and r.get("in_flight_after_hover") == r["n"]
          and r.get("hover_overruns") == 0 and (r.get("status", {}).get("late_p99_ms") or 99.0) <= 2.0]
    bad = [r["n"] for r in rows if "n" in r and r["n"] not in ok]
    return (f"Largest N keeping the budget (every drone flying after the hover, 0 missed ticks in the "
            f"hover, station late p99 <= 2 ms over the run): {max(ok) if ok else 'none'}"
            + (f"; not kept at N = {', '.join(map(str, bad))}" if bad else "") + ".")


def top_costs(profile: Path, k: int = 12) -> str:
    import pstats

    st = pstats.Stats(str(profile))
    idle = ("'poll' of 'select.epoll'", "time.sleep")  # the loop waiting: not work
    items = st.stats.items()  # type: ignore[attr-defined]
    waits = sum(v[2] for (_f, _l, name), v in items if any(w in name for w in idle))
    rows = sorted(((key, v) for key, v in items if not any(w in key[2] for w in idle)),
                  key=lambda kv: -kv[1][2])[:k]
    total = sum(v[2] for v in st.stats.values()) - waits  # type: ignore[attr-defined]
    out = [f"(main thread only; {waits:.1f} s waiting in epoll/sleep left out; shares of the {total:.1f} s "
           "of work, start-up imports included)", "",
           "| function | own time (s) | share | calls |", "|---|---|---|---|"]
    for (fn, line, name), (_cc, nc, tt, _ct, _callers) in rows:
        short = fn.replace(str(ROOT) + "/", "").split("site-packages/")[-1]
        out.append(f"| `{short}:{line} {name}` | {tt:.2f} | {100 * tt / total:.1f} % | {nc} |")
    return "\n".join(out)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--sizes", default="1,10,50,100,200")
    ap.add_argument("--hover", type=float, default=25.0, help="hover seconds measured per N")
    ap.add_argument("--profile", action="store_true",
                    help="also profile the station: at --profile-n, else the largest N that kept the budget")
    ap.add_argument("--profile-n", type=int, default=0, help="N of the profiled run (default: see --profile)")
    ap.add_argument("--json", metavar="FILE", help="also write the raw results here")
    ap.add_argument("--fleet-mocap", choices=["frame", "members"], default="frame",
                    help="the emulator fleet's mocap: one fleet frame per capture instant (default) "
                         "or one sample per member (runtime.fleet_mocap)")
    ap.add_argument("--realtime", choices=["none", "station", "both"], default="none",
                    help="start the station (and the emulator) with --realtime ([realtime] of their "
                         "configs: SCHED_FIFO 50, memory locked), as the deploy/ units do")
    ap.add_argument("--telemetry", choices=["full", "compact"], default="compact",
                    help="the members' downlink (runtime.telemetry_form): compact at 20 Hz (a fleet's "
                         "default) or full at 10 Hz")
    ap.add_argument("--no-mirror", action="store_true",
                    help="station.mirror = false: no state samples for a standby")
    ap.add_argument("--no-batch", action="store_true",
                    help="every command on its drone's own key (station.batch_commands = false), not one sample "
                         "per tick for the fleet")
    ap.add_argument("--flight-time", type=float, default=-1.0,
                    help="the emulated battery (modes.flight_time_limit, s; the Mambo's ~2 min by default): "
                         "default the hover + 120 s when the hover is longer than 100 s, else the emulator's")
    a = ap.parse_args(argv)
    if a.flight_time < 0:
        a.flight_time = a.hover + 120.0 if a.hover > 100.0 else 0.0
    sizes = [int(s) for s in a.sizes.split(",")]
    print(f"load average before: {os.getloadavg()}; fleet mocap {a.fleet_mocap}, realtime {a.realtime}, "
          f"mirror {'off' if a.no_mirror else 'on'}, telemetry {a.telemetry}, "
          f"commands {'per drone' if a.no_batch else 'batched'}",
          file=sys.stderr)
    rows = []
    for n in sizes:
        t = time.monotonic()
        rows.append(run_one(n, a.hover, say=lambda m: print(m, file=sys.stderr), fleet_mocap=a.fleet_mocap,
                            realtime=a.realtime, mirror=not a.no_mirror, telemetry=a.telemetry,
                            batch=not a.no_batch, flight_time=a.flight_time))
        print(f"  N={n}: {time.monotonic() - t:.0f} s, rc {rows[-1]['rc']}, load {os.getloadavg()[0]:.2f}",
              file=sys.stderr)
    print(table(rows))
    print("\n" + verdict(rows))
    if a.profile:
        prof = Path(tempfile.mkdtemp(prefix="bench_sf_prof_")) / "station.prof"
        kept = [r["n"] for r in rows if r.get("in_flight_after_hover") == r["n"] and r.get("hover_overruns") == 0]
        pn = a.profile_n or (max(kept) if kept else min(sizes))
        r = run_one(pn, a.hover, profile=prof, say=lambda m: print(m, file=sys.stderr), fleet_mocap=a.fleet_mocap,
                   realtime=a.realtime, mirror=not a.no_mirror, telemetry=a.telemetry,
                   batch=not a.no_batch, flight_time=a.flight_time)
        rows.append({"profile": r})
        print(f"\nStation under cProfile at N = {pn} ({a.hover:g} s hover; cProfile slows it: "
              f"late p99 {r.get('status', {}).get('late_p99_ms')} ms, CPU {r.get('cpu_station', 0):.2f} cores), "
              "top functions by own time over the whole run:\n")
        print(top_costs(prof))
    print(f"\nload average after: {os.getloadavg()}", file=sys.stderr)
    if a.json:
        Path(a.json).write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    sys.exit(main())
