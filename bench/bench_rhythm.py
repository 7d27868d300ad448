"""Rhythm under load: the station's 30 ms wake-up lateness with a CPU hog on every core.

Each case runs in its own process (``--child``) for ``--duration`` s: a 30 ms loop doing
the station's real per-tick work for one drone (120 Hz sealed mocap frames decoded into the
gate, ``StationNode.tick``: outer LQR, filtered Smith predictor, command encoding + MAC,
health, telemetry encoding; the command and telemetry published on zenoh), while a feeder
process publishes 120 Hz mocap-sized samples to it over loopback zenoh (the receive path:
zenoh runtime threads -> ``call_soon_threadsafe`` -> the loop). Cases:

- ``asyncio``: stock ``await asyncio.sleep(deadline - now)`` on absolute deadlines;
- ``pacer``: the project's :class:`groundstation.pacing.Pacer` on :class:`mambo.clock.WallClock`
  (asyncio sleep until 1.5 ms before the deadline, then a ``sleep(0)`` spin);

each without real-time scheduling and with :func:`mambo.rt.apply` (SCHED_FIFO 50, memory
locked, gc frozen; ``threads = "inherit"``: the zenoh threads too, or ``"main"``: the loop
thread only), and one case without ``gc.freeze``. The hog: one ``sh -c 'while :; do :; done'``
per CPU, started before the first case and killed after the last (``--no-hog``: none).

The host's floor: while each case runs, ``cyclictest`` (rt-tests, the standard Linux wake-up
latency tool; ``apt install rt-tests``) runs beside it, one thread pinned to each CPU at
``SCHED_FIFO`` 90 (above the case, so nothing of ours delays it), memory locked, waking every
30 ms like the station, the system left as it is (``--default-system``: no
``/dev/cpu_dma_latency`` change that would help the case too). What it sees late is the host's
(hypervisor, kernel, interrupts), not Python's nor ours: a case cannot be expected to beat it.
Without cyclictest the floor columns say so (``--no-floor``: not run).

Prints a markdown table (lateness p50/p99/p99.9/max, the wake-ups more than 2 ms late and
how many of them saw the host's steal counter advance (``/proc/stat``: the hypervisor ran
something else), overruns, the receive latency of the zenoh samples p50/p99/max, the
longest gc pause, the host's steal time during the case, the floor's p99/p99.9/max and wake-ups
over 2 ms, per CPU) and with ``--json`` one JSON object per case. A benchmark, not a test: the figures depend on the machine and its other load.

    python bench/bench_rhythm.py                       # all cases, 90 s each, hog on
    python bench/bench_rhythm.py --duration 20 --cases pacer,pacer-rt --json
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import json
import math
import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

CASES: dict[str, dict[str, object]] = {
    "asyncio": {"sleeper": "asyncio", "rt": None},
    "pacer": {"sleeper": "pacer", "rt": None},
    "asyncio-rt": {"sleeper": "asyncio", "rt": {"threads": "inherit"}},
    "pacer-rt-main": {"sleeper": "pacer", "rt": {"threads": "main"}},
    "pacer-rt": {"sleeper": "pacer", "rt": {"threads": "inherit"}},
    "pacer-rt-nogcfreeze": {"sleeper": "pacer", "rt": {"threads": "inherit", "gc_freeze": False}},
}
"""Case name -> how the child runs (``rt``: the [realtime] settings applied, None: none)."""


def steal_ticks() -> int:
    """Steal time of the host's CPUs (USER_HZ ticks, /proc/stat): time the hypervisor ran
    something else while this guest's vCPUs wanted to run; 0 when not available."""
    try:
        with open("/proc/stat") as f:
            return int(f.readline().split()[8])
    except (OSError, IndexError, ValueError):
        return 0


def _q(xs: list[float], p: float) -> float:
    """Nearest-rank p-quantile of sorted ``xs`` (nan when empty)."""
    if not xs:
        return math.nan
    return xs[min(len(xs) - 1, max(0, math.ceil(p * len(xs)) - 1))]


# -- the child: one case ---------------------------------------------------------------------


async def _child(case: dict[str, object], duration: float, feed_ep: str, floor: bool = True) -> dict[str, object]:
    from groundstation.config import DroneConfig, HealthConfig, StationConfig
    from groundstation.node import StationNode
    from groundstation.pacing import Pacer
    from mambo.clock import WallClock
    from mambo.design.outer_lqr import design_outer
    from protocol.auth import SealCodec
    from protocol.keys import KeySpace
    from protocol.messages import DroneTelemetry, MocapFrame
    from protocol.zenoh_transport import command_publisher, open_session, telemetry_publisher

    cfg = StationConfig()
    period = cfg.period
    design = design_outer(Ts=period)
    key = os.urandom(32)
    node = StationNode(DroneConfig(id="1", n_tau=4), key, design, HealthConfig(), period=period)
    seal = SealCodec(MocapFrame, "1", key)
    loop = asyncio.get_running_loop()
    rx: list[float] = []

    def on_loop(t_sent: float) -> None:
        rx.append(time.monotonic() - t_sent)

    def cb(sample: object) -> None:  # zenoh thread: hand over only
        t_sent = float.fromhex(bytes(sample.payload.to_bytes()[:24]).decode().strip())  # type: ignore[attr-defined]
        loop.call_soon_threadsafe(on_loop, t_sent)

    rt_line = "off"
    rt = case.get("rt")
    if isinstance(rt, dict):  # before the session, as the shells do: its threads inherit
        from mambo.rt import RealtimeConfig, apply

        rt_line = apply(RealtimeConfig(enabled=True, **rt)).line()
    session = open_session(connect=[feed_ep])
    sub = session.declare_subscriber("bench/rhythm/mocap", cb)
    ks = KeySpace("1")
    pub_cmd = command_publisher(session, ks.cmd)
    pub_tel = telemetry_publisher(session, ks.telemetry_station)
    # the pauses of the collector (a full collection walks every live object)
    gc_pause = [0.0, 0.0]  # start, max
    gc_n = [0]

    def gc_cb(phase: str, info: dict[str, int]) -> None:
        if phase == "start":
            gc_pause[0] = time.perf_counter()
        else:
            gc_n[0] += 1
            gc_pause[1] = max(gc_pause[1], time.perf_counter() - gc_pause[0])

    gc.callbacks.append(gc_cb)

    t_start = time.monotonic()
    for k in range(12):
        t = t_start - 0.1 + k / 120
        node.on_mocap(t, MocapFrame(k, t, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0))
    node.station.on_drone_telemetry(t_start, DroneTelemetry(t_start, "idle", *([math.nan] * 13), {}, {}))
    node.station.operator(t_start, "takeoff")  # a station takes off only a drone it heard
    late: list[float] = []
    worst = [0.0, 0.0]  # the latest wake-up (s) and when (s after the first deadline)
    late_steal = [0, 0]  # wake-ups > 2 ms late: with the host's steal counter advancing meanwhile, without
    late_cpu: dict[str, int] = {}  # wake-ups > 2 ms late by the CPU the loop woke on (the floor's are per CPU)
    import ctypes

    getcpu = ctypes.CDLL(None, use_errno=True).sched_getcpu
    st_prev = steal_ticks()
    overruns = 0
    seq = 0
    t_mocap = t_start
    pacer = Pacer(period, WallClock(cfg.spin, cfg.spin_yield))
    k = 0
    await asyncio.sleep(0.5)  # the subscription settles
    fjson = Path(tempfile.mkstemp(prefix="rhythm-floor-", suffix=".json")[1])
    floor_proc = _floor_start(duration, fjson) if floor else None  # over the measured span
    t0 = time.monotonic()
    while True:
        if case["sleeper"] == "pacer":
            now, lt = await pacer.wait()
        else:
            k += 1
            deadline = t0 + k * period
            await asyncio.sleep(max(0.0, deadline - time.monotonic()))
            now = time.monotonic()
            lt = now - deadline
            if lt >= period:  # skip the missed deadlines, as the pacer does
                missed = int(lt // period)
                overruns += missed
                k += missed
        late.append(lt if case["sleeper"] == "asyncio" else lt + (pacer.wake.missed if pacer.wake else 0) * period)
        if late[-1] > worst[0]:
            worst[:] = [late[-1], now - t0]
        st = steal_ticks()
        if late[-1] > 2e-3:
            late_steal[0 if st > st_prev else 1] += 1
            c = str(getcpu())
            late_cpu[c] = late_cpu.get(c, 0) + 1
        st_prev = st
        if now - t0 >= duration:
            break
        while t_mocap <= now:
            seq += 1
            x, y = 0.3 * math.cos(0.5 * t_mocap), 0.3 * math.sin(0.5 * t_mocap)
            node.on_mocap_payload(t_mocap, seal.encode(MocapFrame(seq, t_mocap, x, y, 1.0, 1.0, 0.0, 0.0, 0.0)))
            t_mocap += 1 / 120
        node.station.on_drone_telemetry(now, DroneTelemetry(now, "flight", *([math.nan] * 13), {}, {}))
        out = node.tick(now, lt)
        if out.command is not None:
            pub_cmd.put(out.command)
        if out.telemetry_payload is not None:
            pub_tel.put(out.telemetry_payload)
    if case["sleeper"] == "pacer":
        overruns = pacer.overruns
    gc.callbacks.remove(gc_cb)
    sub.undeclare()
    session.close()
    fres = _floor_finish(floor_proc, fjson) if floor else {"floor": "not run (--no-floor)"}
    fjson.unlink(missing_ok=True)
    late.sort()
    rx.sort()
    return {
        "ticks": len(late), "overruns": overruns,
        "late_p50_ms": 1e3 * _q(late, 0.5), "late_p99_ms": 1e3 * _q(late, 0.99),
        "late_p999_ms": 1e3 * _q(late, 0.999), "late_max_ms": 1e3 * (late[-1] if late else math.nan),
        "late_max_at_s": worst[1], "late_over_2ms": sum(1 for v in late if v > 2e-3),
        "late_over_2ms_with_steal": late_steal[0], "late_over_2ms_without_steal": late_steal[1],
        "late_over_2ms_per_cpu": late_cpu,
        "rx_n": len(rx), "rx_p50_ms": 1e3 * _q(rx, 0.5), "rx_p99_ms": 1e3 * _q(rx, 0.99),
        "rx_max_ms": 1e3 * (rx[-1] if rx else math.nan),
        "gc_collections": gc_n[0], "gc_pause_max_ms": 1e3 * gc_pause[1], "realtime": rt_line,
        **fres,
    }


# -- the feeder: 120 Hz samples stamped with their send time --------------------------------


def _feeder(listen: str) -> None:
    from mambo.rt import RealtimeConfig, apply
    from protocol.zenoh_transport import command_publisher, open_session

    # the same for every case: SCHED_FIFO 40 (below the station's 50) so that its own delay
    # under the hog does not count in the receive latency of the case
    apply(RealtimeConfig(enabled=True, priority=40, lock_memory=False))
    session = open_session(listen=[listen])
    pub = command_publisher(session, "bench/rhythm/mocap")
    t_next = time.monotonic()
    pad = b" " * 40  # ~64 B, a sealed mocap frame's size
    with contextlib.suppress(KeyboardInterrupt):
        while True:
            t_next += 1 / 120
            dt = t_next - time.monotonic()
            if dt > 0:
                time.sleep(dt)
            pub.put(time.monotonic().hex().ljust(24).encode() + pad)


# -- the host's floor: cyclictest beside the case ----------------------------------------------

FLOOR_PRIORITY = 90
"""SCHED_FIFO priority of the floor's threads: above every case (50) and the feeder (40)."""


def _floor_start(duration: float, out: Path) -> subprocess.Popen[bytes] | None:
    """cyclictest for ``duration`` s, one thread per CPU, 30 ms like the station; None when
    it is not installed."""
    exe = shutil.which("cyclictest")
    if exe is None:
        return None
    n = os.cpu_count() or 1
    cmd = [exe, "--default-system", "-m", "-q", "-p", str(FLOOR_PRIORITY), "-i", "30000",
           "-t", str(n), "-a", f"0-{n - 1}", "-h", "100000", "-D", str(max(1, math.ceil(duration))),
           f"--json={out}"]
    return subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)


def floor_stats(doc: dict[str, object]) -> dict[str, object]:
    """Wake-up lateness of cyclictest's JSON result (``--json``, histograms in us): all threads
    together (p50/p99/p99.9/max ms, wake-ups over 2 ms) and per CPU (p99.9 ms, over 2 ms).
    A wake-up beyond the histogram (100 ms) counts at the thread's max."""
    threads = doc.get("thread")
    if not isinstance(threads, dict) or not threads:
        raise ValueError("cyclictest JSON without threads")
    lat: list[float] = []
    per_cpu: dict[str, dict[str, float]] = {}
    for t in threads.values():
        hist = {int(k): int(v) for k, v in t["histogram"].items()}
        mine = [us / 1e3 for us, c in sorted(hist.items()) for _ in range(c)]
        mine += [t["max"] / 1e3] * max(0, int(t["cycles"]) - len(mine))  # overflows
        mine.sort()
        per_cpu[str(t["cpu"])] = {"ticks": len(mine), "p999_ms": _q(mine, 0.999),
                                  "max_ms": t["max"] / 1e3, "over_2ms": sum(v > 2.0 for v in mine)}
        lat += mine
    lat.sort()
    return {"floor_ticks": len(lat), "floor_p50_ms": _q(lat, 0.5), "floor_p99_ms": _q(lat, 0.99),
            "floor_p999_ms": _q(lat, 0.999), "floor_max_ms": lat[-1] if lat else math.nan,
            "floor_over_2ms": sum(v > 2.0 for v in lat), "floor_per_cpu": per_cpu}


def _floor_finish(proc: subprocess.Popen[bytes] | None, out: Path) -> dict[str, object]:
    if proc is None:
        return {"floor": "none: cyclictest not installed (apt install rt-tests)"}
    try:
        _, err = proc.communicate(timeout=30)
    except subprocess.TimeoutExpired:
        _stop([proc])
        return {"floor": "none: cyclictest did not end"}
    try:
        res = floor_stats(json.loads(out.read_text()))
    except (OSError, ValueError, KeyError, TypeError) as e:
        why = (err or b"").decode(errors="replace").strip().splitlines()[-1:] or [str(e)]
        return {"floor": f"none: cyclictest rc {proc.returncode}: {why[0][:200]}"}
    res["floor"] = f"cyclictest SCHED_FIFO {FLOOR_PRIORITY}, 30 ms, one thread per CPU"
    return res


# -- the parent --------------------------------------------------------------------------------


def _hogs(n: int) -> list[subprocess.Popen[bytes]]:
    return [subprocess.Popen(["sh", "-c", "while :; do :; done"], start_new_session=True) for _ in range(n)]


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in procs:
        with contextlib.suppress(ProcessLookupError):
            os.killpg(p.pid, signal.SIGKILL)
        p.wait(10)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--duration", type=float, default=90.0, help="seconds per case (default 90)")
    p.add_argument("--cases", default=",".join(CASES), help=f"comma-separated, of {', '.join(CASES)}")
    p.add_argument("--no-hog", action="store_true", help="no CPU hog")
    p.add_argument("--json", action="store_true", help="one JSON object per case")
    p.add_argument("--no-floor", action="store_true", help="no cyclictest beside the cases")
    p.add_argument("--child", help=argparse.SUPPRESS)
    p.add_argument("--feeder", help=argparse.SUPPRESS)
    p.add_argument("--feed", help=argparse.SUPPRESS)
    a = p.parse_args(argv)
    if a.feeder:
        _feeder(a.feeder)
        return 0
    if a.child:
        print(json.dumps(asyncio.run(_child(CASES[a.child], a.duration, a.feed, not a.no_floor))), flush=True)
        return 0
    names = [c for c in a.cases.split(",") if c]
    bad = [c for c in names if c not in CASES]
    if bad or a.duration <= 0:
        p.error(f"unknown case {bad[0]!r} (choose from {', '.join(CASES)})" if bad else "need --duration > 0")
    from protocol.zenoh_transport import free_tcp_port

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    me = [sys.executable, str(Path(__file__).resolve())]
    feeder = subprocess.Popen([*me, "--feeder", ep], start_new_session=True)
    hogs = [] if a.no_hog else _hogs(os.cpu_count() or 1)
    rows = []
    try:
        time.sleep(1.0)
        for name in names:
            load0 = os.getloadavg()[0]
            steal0 = steal_ticks()
            r = subprocess.run([*me, "--child", name, "--duration", str(a.duration), "--feed", ep,
                                *(["--no-floor"] if a.no_floor else [])],
                               capture_output=True, text=True, timeout=a.duration + 120)
            if r.returncode != 0:
                print(f"case {name} failed (rc {r.returncode}): {r.stderr.strip()[-400:]}", file=sys.stderr)
                continue
            res = json.loads(r.stdout.strip().splitlines()[-1])
            res.update(case=name, hog=not a.no_hog, load1=round(load0, 2), duration_s=a.duration,
                       steal_ms=10 * (steal_ticks() - steal0))
            rows.append(res)
            if a.json:
                print(json.dumps(res), flush=True)
    finally:
        _stop(hogs)
        _stop([feeder])
    if not a.json:
        print(f"hog: {'one busy loop per CPU' if not a.no_hog else 'none'}, {os.cpu_count()} CPUs, "
              f"{a.duration:g} s per case\n")
        print("| case | ticks | late p50 / p99 / p99.9 / max (ms) | > 2 ms late (steal / none) [CPU woken on] | overruns "
              "| host floor p99 / p99.9 / max (ms), > 2 ms of ticks [per CPU] "
              "| zenoh rx p50 / p99 / max (ms) | gc max pause (ms) | host steal (ms) | load1 |")
        print("|---|---|---|---|---|---|---|---|---|---|")
        for r in rows:
            print(f"| {r['case']} | {r['ticks']} | {r['late_p50_ms']:.3f} / {r['late_p99_ms']:.3f} / "
                  f"{r['late_p999_ms']:.3f} / {r['late_max_ms']:.3f} | {r['late_over_2ms']} "
                  f"({r['late_over_2ms_with_steal']} / {r['late_over_2ms_without_steal']}) "
                  f"[{_per_cpu(r['late_over_2ms_per_cpu'])}] | {r['overruns']} | "
                  f"{_floor_cell(r)} | "
                  f"{r['rx_p50_ms']:.3f} / {r['rx_p99_ms']:.3f} / {r['rx_max_ms']:.3f} | "
                  f"{r['gc_pause_max_ms']:.2f} | {r['steal_ms']} | {r['load1']} |")
        for r in rows:
            print(f"\n{r['case']}: {r['realtime']}; floor: {r['floor']}")
    return 0


def _per_cpu(d: object) -> str:
    """``{"0": 3, "1": 1}`` -> ``cpu0 3, cpu1 1`` (the wake-ups over 2 ms by CPU)."""
    return ", ".join(f"cpu{c} {n}" for c, n in sorted(d.items())) if isinstance(d, dict) and d else "-"


def _floor_cell(r: dict[str, object]) -> str:
    if "floor_ticks" not in r:
        return "-"
    per = r["floor_per_cpu"]
    assert isinstance(per, dict)
    cpus = ", ".join(f"cpu{c}: {v['p999_ms']:.2f} / {v['over_2ms']}" for c, v in sorted(per.items()))
    return (f"{r['floor_p99_ms']:.3f} / {r['floor_p999_ms']:.3f} / {r['floor_max_ms']:.2f}, "
            f"{r['floor_over_2ms']} of {r['floor_ticks']} [{cpus}]")


if __name__ == "__main__":
    sys.exit(main())
