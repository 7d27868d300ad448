"""``mambo-lab demo``: the README's main job.

Flies the paper's Sec. VI scenario in **wall time across processes** on loopback zenoh:

1. starts ``drone-emulator run`` (a subprocess; its in-process Bluetooth link stage and
   jitter buffer enforce tau = n_tau * 30 ms) and ``groundstation run`` (the daemon, a
   subprocess, recording the flight to MCAP) on a free loopback port, with a fresh random
   drone key (never written to the repository; the two generated configs that hold it are
   mode 0600);
2. asks the daemon to take off and to play the paper scenario (the operator requests of
   ``groundstation takeoff`` / ``scenario``), waits until the station confirms the drone
   airborne, and shows live telemetry in the terminal;
3. after the scenario: asks for a landing and waits for the drone's own ``landed`` (its
   telemetry) and for the station to leave ``landing`` (``groundstation status``); prints
   the touchdown (time after the land request, position, descent speed at ground contact
   from the drone's true-z telemetry); then stops the **daemon first** (SIGTERM: nothing
   flies, so it exits at once, without a shutdown landing and its timeout) and **then the
   emulator** (SIGTERM), and prints that order;
4. runs the same case in virtual time for :data:`REFERENCE_SEEDS` seeds and writes under
   ``--out``: ``fig_demo.png`` (x, y against the references, real time minus virtual time
   over the seed-to-seed band, z, the attitude commands against the tilt limit, the
   metrics), ``metrics.json`` / ``metrics.md``, the MCAP recording and the two processes'
   logs.

Pass/fail (exit code 0 / 1), all of:

- the flight completed without crash, the drone reported ``landed`` before anything was
  stopped, and the daemon's log has no ``shutdown_timeout``;
- **IAE x + IAE y** of the wall-time flight lies within ``[(1 - m) min, (1 + m) max]`` of
  the same sum over the virtual-time runs of the same case with seeds ``seed ...
  seed + 4`` (:data:`REFERENCE_SEEDS` = 5, margin m = :data:`IAE_MARGIN` = 50 %);
- the steady-state error (mean |r - y| over the last 3 s) is at most
  :data:`SS_ERROR_MAX` = 3 cm on each axis.

Why this rule. A wall-time flight is one noise realization with real scheduling on top;
comparing it with *one* virtual-time run (the former rule: IAE within 15 % per axis of the
same-seed run) fails on seed noise alone. Over 40 virtual-time seeds of the default case
(n_tau = 4, fsp, inner-model) IAE x spans 1.25-2.14 m s and IAE y 1.02-1.41 m s, with a
heavy tail: in 3 of the 40 seeds one step overshoots by 45-75 %, and 4 of the 40 seeds are
more than 15 % off seed 1 on one axis (measured before the station bridged mocap dropouts,
4ab586b; since then: IAE x 1.27-1.61, y 1.00-1.19, one seed overshooting 46 %, one seed 15 %
off: docs/paper-reproduction.md). So the band is made of the
virtual-time runs themselves (their range over 5 seeds) plus a margin; the sum of the two
axes is judged because a tail event hits one step of one axis.

The margin is for CPU load, which does move the wall-time result: the real-time loops run
late (the emulator skips 5 ms ticks, mocap frames arrive in bursts) and the poorly damped
loop (damping 0.16, docs/paper-reproduction.md) oscillates more. Measured IAE x + IAE y
(seeds 1-5 in virtual time: 2.31-2.49): 2.44 and 2.52 on a machine busy with other tests,
2.89 and 2.99 with a busy loop on each of the 2 cores (+23 % and +28 % over seed 1; 6.8 %
and 2.7 % of the emulator's ticks skipped, at normal priority and at nice -10). With m = 50 %,
resampling the 40 seeds (5 as the reference, another one as "the flight"): seed noise alone
never fails (0 of 20 000), seed noise plus a +28 % load effect fails 2 % of the time; a
fault that doubles IAE (the predictor's delay 2 samples short, sweep ``mismatch``: x1.9) is
caught in 88 % of flights, no compensation (x3.8) always, a crash always. Smaller faults
(one sample of delay mismatch, +25 %) cannot be told from load in one flight: that is what
the virtual-time sweeps are for. The steady-state error has an absolute bound: the 40
virtual seeds stay below 8 mm, the loaded flights below 14 mm, an uncompensated or unstable
loop leaves 0.17-0.64 m (variant paper at n_tau = 4 and 8). Overshoot is reported next to IAE with the seeds' range but not
judged: of all the metrics it depends most on the seed (x: 5-58 % over the 40 seeds).
"""

from __future__ import annotations

import argparse
import json
import math
import os
import queue
import secrets
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import IO, Any

REFERENCE_SEEDS = 5
"""Virtual-time runs of the same case (seeds ``seed ... seed + 4``) that make the band."""

IAE_MARGIN = 0.5
"""Margin of the IAE band beyond the virtual-time seeds' range (relative, both sides)."""

SS_ERROR_MAX = 0.03
"""Bound on the steady-state error of each axis (m)."""

LAND_WAIT = 20.0
"""Seconds to wait for the drone's ``landed`` after the land request (a landing from 1 m at
0.3 m/s takes ~4 s)."""

STOP_WAIT = 10.0
"""Seconds a stopped process may take to exit before it is killed."""

FIGURE_FROM = 22.0
"""Start of the figure's time axis (s): 3 s before the first step, the hover before it is
cropped so that the steps use the width."""

FLYING_STATION_MODES = ("takeoff", "flight", "landing")
"""Station modes in which the daemon, when stopped, would land the drone first."""

NICE = -10
"""Nice increment of the emulator and the daemon where the system permits it (root,
CAP_SYS_NICE or RLIMIT_NICE), as ``deploy/systemd`` raises their priority: the 5 ms and
30 ms loops then keep their schedule on a loaded machine. Otherwise they run at normal
priority (the report says which)."""


def _raise_priority() -> None:
    """In the child, before exec: lower the nice value if permitted, else leave it."""
    try:
        os.nice(NICE)
    except OSError:
        pass


def _nice_of(pid: int) -> int | None:
    try:
        return os.getpriority(os.PRIO_PROCESS, pid)
    except OSError:
        return None


def configure(parser: argparse.ArgumentParser) -> None:
    from experiments.commands.experiment import DELAY_MAX, T_END_MIN, variant_help
    from experiments.variants import RECOMMENDED, VARIANTS
    from mambo import paper
    from mambo.cli_util import float_in, int_in, output_dir

    parser.description = (
        "Fly the paper's Sec. VI scenario in real time across processes on loopback zenoh: start\n"
        "drone-emulator and the ground-station daemon, take off, play the steps with live\n"
        "telemetry, land, then run the same case in virtual time for several seeds. Writes the\n"
        "figure, the MCAP recording, the metrics and both processes' logs under --out.\n"
        "Exit code 0 when the drone landed without crash, IAE x + IAE y lies in the range of\n"
        f"{REFERENCE_SEEDS} virtual-time seeds +-{IAE_MARGIN:.0%} and the steady-state error is "
        f"<= {SS_ERROR_MAX * 100:g} cm per axis;\n"
        "else 1.")
    parser.epilog = (
        "examples:\n"
        "  mambo-lab demo                               # n_tau = 4, fsp, recommended variant\n"
        "  mambo-lab demo --delay 8 --variant separated --out out/demo8\n"
        "  mambo-lab demo --t-end 30 --no-view --no-compare")
    parser.add_argument("--delay", type=int_in(0, DELAY_MAX), default=4, metavar="N",
                        help=f"n_tau, 0 to {DELAY_MAX} outer samples of 30 ms (default: 4, tau = 120 ms)")
    parser.add_argument("--compensation", choices=["fsp", "none"], default="fsp",
                        help="fsp (filtered Smith predictor) or none")
    parser.add_argument("--variant", default=RECOMMENDED, choices=list(VARIANTS), metavar="NAME",
                        help=variant_help(RECOMMENDED))
    parser.add_argument("--seed", type=int_in(0, 2**63 - 1), default=1, metavar="N",
                        help="emulator and virtual-time seed, >= 0")
    parser.add_argument("--t-end", type=float_in(T_END_MIN), default=paper.SCENARIO_END, metavar="S",
                        help=f"scenario end (s, >= {T_END_MIN:g}; default: {paper.SCENARIO_END:g}, the paper's)")
    parser.add_argument("--out", type=output_dir, default=Path("out/demo"), metavar="DIR",
                        help="output folder, created if missing")
    parser.add_argument("--no-view", action="store_true",
                        help="no live view, progress lines only (default: the live view on a terminal)")
    parser.add_argument("--no-compare", action="store_true",
                        help="skip the virtual-time comparison run (default: run it)")


def _free_tcp() -> int:
    from protocol.zenoh_transport import free_tcp_port

    return free_tcp_port()


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read (the demo's configs hold the drone key)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # an existing file keeps its mode otherwise
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


def _write_configs(out: Path, args: argparse.Namespace, variant: Any, key_hex: str,
                   ep: str) -> tuple[Path, Path, Path]:
    """The emulator's and the daemon's configs (both hold the key: both written 0600)."""
    from experiments.closed_loop import COMMAND_BYTES, Case, link_floor
    from experiments.variants import ATTITUDE_WEIGHT_SCALE
    from mambo import paper
    from protocol.link import LinkConfig

    emu = out / "emulator.toml"
    _write_private(emu,
        f"seed = {int(args.seed)}\n"
        f"[drone]\nid = \"1\"\nkey = \"{key_hex}\"\n"
        f"[inner]\nattitude_weight_scale = {ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0}\n"
        f"[link]\nprofile = \"bluetooth\"\ntau = {args.delay * paper.T_s_o}\n"
        f"grace = {paper.T_s_o if args.delay == 0 else 0.0}\n"
        f"d_min = {link_floor(LinkConfig.profile('bluetooth'), COMMAND_BYTES):.6f}\n"
        f"[runtime]\nconnect = [\"{ep}\"]\n")
    gs = out / "groundstation.toml"
    fsp = "true" if args.compensation == "fsp" and args.delay > 0 else "false"
    extra = ""
    if variant.inner_model:
        extra = (f"fsp_model = \"inner_loop\"\n"
                 f"inner_attitude_weight_scale = {ATTITUDE_WEIGHT_SCALE if variant.separated else 1.0}\n")
    _write_private(gs,
        f"[station]\nlisten = [\"{ep}\"]\nrecord = true\nrecord_path = \"{out / 'flight.mcap'}\"\n"
        f"status_every = 0.0\n"
        f"[drones.1]\nkey = \"{key_hex}\"\nn_tau = {args.delay}\nfsp = {fsp}\n"
        f"tilt_max = {Case().tilt_max}\n{extra}")
    return emu, gs, out / "flight.mcap"


def run(args: argparse.Namespace) -> int:
    from experiments.variants import get_variant

    variant = get_variant(args.variant)
    out: Path = args.out
    out.mkdir(parents=True, exist_ok=True)
    key_hex = secrets.token_hex(32)
    ep = f"tcp/127.0.0.1:{_free_tcp()}"
    emu_cfg, gs_cfg, rec = _write_configs(out, args, variant, key_hex, ep)
    env = dict(os.environ)
    env["MAMBO_KEY_DIR"] = str(out / "keys")
    # the subprocesses import the same packages as this process, installed or not
    import groundstation

    root = Path(groundstation.__file__).resolve().parents[1]
    env["PYTHONPATH"] = str(root) + os.pathsep + env.get("PYTHONPATH", "")
    logs = {n: open(out / f"{n}.log", "w") for n in ("emulator", "groundstation")}  # noqa: SIM115
    say = _Say(sys.stderr)
    say(f"demo: n_tau={args.delay} ({args.delay * 30} ms), compensation={args.compensation}, "
        f"variant={args.variant}; zenoh {ep}; output {out}/")
    gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(gs_cfg)],
                          env=env, stdout=logs["groundstation"], stderr=subprocess.STDOUT,
                          preexec_fn=_raise_priority)
    em = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--config", str(emu_cfg),
                           "--log-level", "WARNING"],
                          env=env, stdout=logs["emulator"], stderr=subprocess.STDOUT,
                          preexec_fn=_raise_priority)
    nice = {"daemon": _nice_of(gs.pid), "emulator": _nice_of(em.pid), "demo": _nice_of(os.getpid())}
    raised = all(v is not None and nice["demo"] is not None and v < nice["demo"]
                 for k, v in nice.items() if k != "demo")
    say(f"demo: emulator and daemon at nice {nice['emulator']} / {nice['daemon']}"
        + (" (priority raised, as deploy/systemd does)" if raised else
           " (normal priority: raising it needs root or CAP_SYS_NICE; under CPU load the "
           "real-time loops then run late, see the emulator's skipped ticks below)"))
    flight: dict[str, Any] | None = None
    try:
        flight = _fly(args, ep, gs_cfg, say, [em, gs])
    finally:
        # the daemon first (with nothing flying it exits at once), then the emulator: the
        # other order leaves a daemon without mocap and telemetry, landing a drone that is gone
        stops = _stop_in_order([("daemon", gs), ("emulator", em)])
        for f in logs.values():
            f.close()
    stop = {"order": stops, **_daemon_log(out / "groundstation.log")}
    emulator = {"nice": nice, "priority_raised": raised, **_emulator_stats(out / "emulator.log")}
    say("demo: " + _stop_line(stop))
    if flight is None:
        return 1
    flight["stop"] = stop
    flight["scheduling"] = emulator
    return _report(args, flight, out, rec, say)


class _Say:
    def __init__(self, stream: IO[str]) -> None:
        self.stream = stream

    def __call__(self, msg: str) -> None:
        self.stream.write(msg + "\n")
        self.stream.flush()


def _stop_in_order(procs: Sequence[tuple[str, subprocess.Popen[bytes]]]) -> list[dict[str, Any]]:
    """SIGTERM each process and wait for it to exit before the next one (killed after
    :data:`STOP_WAIT`); what happened to each, in order."""
    done = []
    for name, p in procs:
        entry: dict[str, Any] = {"process": name, "signal": None, "exit_s": None, "rc": p.poll(),
                                 "killed": False}
        if entry["rc"] is None:
            t = time.monotonic()
            p.send_signal(signal.SIGTERM)
            entry["signal"] = "SIGTERM"
            try:
                entry["rc"] = p.wait(timeout=STOP_WAIT)
            except subprocess.TimeoutExpired:
                p.kill()
                entry["rc"] = p.wait()
                entry["killed"] = True
            entry["exit_s"] = round(time.monotonic() - t, 3)
        done.append(entry)
    return done


def _daemon_log(path: Path) -> dict[str, Any]:
    """What the daemon's log says about its shutdown: a shutdown landing, a timeout, and the
    number of warnings."""
    try:
        text = path.read_text(errors="replace")
    except OSError:
        return {"shutdown_landing": None, "shutdown_timeout": None, "daemon_warnings": None}
    lines = text.splitlines()
    shut = [ln for ln in lines if ": shutdown " in ln or ln.rstrip().endswith(": shutdown")]
    return {"shutdown_landing": any("landing=True" in ln for ln in shut) if shut else None,
            "shutdown_timeout": any("shutdown_timeout" in ln for ln in lines),
            "daemon_warnings": sum("WARNING" in ln for ln in lines)}


def _emulator_stats(path: Path) -> dict[str, Any]:
    """The emulator's tick statistics (the JSON line it logs when it stops): how well its 5 ms
    loop kept real time."""
    keys = ("ticks", "overruns", "skipped_ticks", "max_late_ms", "mean_late_ms")
    try:
        lines = path.read_text(errors="replace").splitlines()
    except OSError:
        lines = []
    for ln in reversed(lines):
        try:
            d = json.loads(ln)
        except ValueError:
            continue
        if isinstance(d, dict) and "ticks" in d:
            return {f"emulator_{k}": d.get(k) for k in keys}
    return {f"emulator_{k}": None for k in keys}


def _scheduling_line(sch: dict[str, Any], rt: dict[str, Any]) -> str:
    nice = sch["nice"]
    out = (f"scheduling: emulator/daemon at nice {nice['emulator']}/{nice['daemon']}"
           f"{' (raised)' if sch['priority_raised'] else ' (normal priority)'}")
    ticks, skipped = sch.get("emulator_ticks"), sch.get("emulator_skipped_ticks")
    if isinstance(ticks, int) and isinstance(skipped, int):
        out += (f"; emulator 5 ms ticks: {skipped} of {ticks + skipped} skipped "
                f"({100 * skipped / max(1, ticks + skipped):.1f} %), max {sch['emulator_max_late_ms']:.1f} ms late")
    if rt["late_ms_p50"] is not None:
        out += (f"; station 30 ms ticks late: p50 {rt['late_ms_p50']:.2f} ms, p99 {rt['late_ms_p99']:.2f} ms, "
                f"max {rt['late_ms_max']:.1f} ms")
    return out


def _stop_line(stop: dict[str, Any]) -> str:
    parts = []
    for e in stop["order"]:
        if e["signal"] is None:
            parts.append(f"{e['process']} (had already exited, rc {e['rc']})")
        else:
            how = "killed after" if e["killed"] else "exited in"
            parts.append(f"{e['process']} ({e['signal']}, {how} {e['exit_s']:.2f} s, rc {e['rc']})")
    if stop.get("shutdown_timeout"):
        note = "the daemon's log has a shutdown_timeout (a drone was still flying)"
    elif stop.get("shutdown_landing"):
        note = "the daemon landed a drone before it exited"
    elif stop.get("shutdown_landing") is False:
        note = "nothing was flying: no shutdown landing, no shutdown timeout"
    else:
        note = "the daemon's log has no shutdown line"
    return "stopped " + ", then ".join(parts) + f"; {note}"


def _fly(args: argparse.Namespace, ep: str, gs_cfg: Path, say: Callable[[str], None],
         procs: Sequence[subprocess.Popen[bytes]]) -> dict[str, Any] | None:
    """Take off, play the scenario, collect telemetry, land and wait for the drone's
    ``landed``. Returns the collected samples and the landing, None if the flight failed."""
    from groundstation.commands.operator import request, wait_airborne
    from groundstation.commands.telemetry import parse_sample, table
    from groundstation.config import load
    from protocol.zenoh_transport import open_session

    cfg = load(gs_cfg)
    q: queue.SimpleQueue[tuple[str, bytes]] = queue.SimpleQueue()
    session = open_session(connect=[ep])

    def cb(sample: Any) -> None:  # zenoh thread: hand over only
        q.put((str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber("mambo/1/telemetry/**", cb)
    station: list[dict[str, Any]] = []
    drone: list[dict[str, Any]] = []
    seen: set[Any] = set()
    state: dict[str, dict[str, dict[str, Any]]] = {}
    tty = sys.stdout.isatty() and not args.no_view
    live: Any = None
    if tty:  # the live view: a rich table above the phase line, refreshed in place
        from rich.console import Group
        from rich.live import Live
        from rich.text import Text

        def view(show: str) -> Any:
            return Group(table(state, 0), Text(show))

        live = Live(view("starting"), refresh_per_second=4)
        live.start()

    def ask(op: str, op_args: dict[str, Any] | None = None) -> tuple[int, Any]:
        return request("1", op, op_args or {}, cfg=cfg, connect=[ep], timeout=3.0, session=session)

    def drain(until: float, show: str = "") -> None:
        last = 0.0
        while time.monotonic() < until:
            try:
                k, payload = q.get(timeout=0.05)
            except queue.Empty:
                continue
            try:
                line = parse_sample(k, payload)
            except Exception:  # noqa: BLE001 - malformed sample: skipped
                continue
            if line is None:
                continue
            line["rx"] = time.monotonic()
            if line["source"] == "drone":
                tag = line["t"]
                if tag in seen:
                    continue
                seen.add(tag)
                drone.append(line)
            else:
                station.append(line)
            state.setdefault("1", {})[line["source"]] = line
            now = time.monotonic()
            if now - last > 0.25:
                last = now
                if live is not None:
                    live.update(view(show))
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("a demo process exited early (see its log in the output folder)")

    try:
        # wait for fresh mocap at the station, then take off
        deadline = time.monotonic() + 30
        say("demo: waiting for the emulator and the daemon ...")
        while True:
            drain(time.monotonic() + 0.5, "starting")
            code, rep = ask("takeoff")
            if code == 0:
                break
            if time.monotonic() > deadline:
                say(f"demo: take-off refused: {getattr(rep, 'message', rep)}")
                return None
        t0 = time.monotonic()
        say(f"demo: {rep.message}")
        # the scenario clock starts at take-off, as in the virtual-time experiment
        code, rep = ask("scenario", {"name": "paper"})
        if code != 0:
            say(f"demo: scenario refused: {getattr(rep, 'message', rep)}")
            return None
        say(f"demo: {rep.message}; flying {args.t_end:g} s in real time")
        code, msg = wait_airborne("1", cfg=cfg, connect=[ep], timeout=3.0)
        if code != 0:
            say(f"demo: take-off FAILED: {msg}")
            return None
        say(f"demo: {msg}")
        t_end = t0 + args.t_end
        while time.monotonic() < t_end:
            el = time.monotonic() - t0
            drain(min(t_end, time.monotonic() + 5.0), f"scenario: {el:5.1f} / {args.t_end:g} s")
            if not tty:
                s = state.get("1", {}).get("station", {})
                say(f"  t={time.monotonic() - t0:5.1f}s x={_fmt(s.get('x'))} y={_fmt(s.get('y'))} "
                    f"x_ref={_fmt(s.get('x_ref'))} y_ref={_fmt(s.get('y_ref'))} mode={s.get('mode')}")
        t_land = time.monotonic()
        code, rep = ask("land")
        say(f"demo: land: {getattr(rep, 'message', rep)}")
        landing = _wait_landed(t_land, drone, drain, ask)
        landing["requested_at_s"] = round(t_land - t0, 3)
        say("demo: " + _landing_line(landing))
    except RuntimeError as exc:
        say(f"demo: {exc}")
        return None
    finally:
        if live is not None:
            live.stop()
        sub.undeclare()
        session.close()
    return {"station": station, "drone": drone, "t_takeoff": t0, "landing": landing}


def _wait_landed(t_land: float, drone: list[dict[str, Any]], drain: Callable[[float, str], None],
                 ask: Callable[[str], tuple[int, Any]]) -> dict[str, Any]:
    """After the land request: wait (at most :data:`LAND_WAIT`) until the drone's telemetry
    says ``landed`` and the station is no longer flying (``status``); the touchdown."""
    deadline = t_land + LAND_WAIT
    station_mode: str | None = None
    drone_mode: str | None = None
    while time.monotonic() < deadline:
        drain(time.monotonic() + 0.3, "landing")
        if not any(d.get("mode") == "landed" and d["rx"] >= t_land for d in drone):
            continue
        code, rep = ask("status")
        if code == 0:
            station_mode = str(rep.data.get("mode"))
            drone_mode = str(rep.data.get("drone_mode"))
            if station_mode not in FLYING_STATION_MODES:
                break
    td = touchdown(drone, t_land)
    td.update({"station_mode": station_mode, "station_drone_mode": drone_mode,
               "wait_s": round(time.monotonic() - t_land, 3)})
    td["complete"] = td["landed_after_s"] is not None and station_mode is not None \
        and station_mode not in FLYING_STATION_MODES
    return td


def touchdown(drone: list[dict[str, Any]], t_land: float) -> dict[str, Any]:
    """The touchdown from the drone's telemetry after a land request sent at monotonic time
    ``t_land`` (samples carry their receipt time ``rx``): ground contact (the true z reaches
    0) and the drone's ``landed``, in s after the request (on the drone's clock), the
    position when it reported landed and the descent speed just before contact (m/s, from
    the true z of the last two airborne samples, 20 ms apart at 50 Hz)."""
    out: dict[str, Any] = {"contact_after_s": None, "landed_after_s": None, "x": None, "y": None,
                           "z": None, "descent_speed": None}
    ds = sorted((d for d in drone if isinstance(d.get("t"), (int, float))), key=lambda d: d["t"])
    before = [d for d in ds if d["rx"] < t_land]
    after = [d for d in ds if d["rx"] >= t_land]
    if not after:
        return out
    t_req = before[-1]["t"] if before else after[0]["t"]

    def num(v: Any) -> bool:
        return isinstance(v, (int, float)) and math.isfinite(v)

    for i, d in enumerate(after):
        if num(d.get("z")) and d["z"] <= 1e-4:
            out["contact_after_s"] = round(d["t"] - t_req, 3)
            air = [a for a in ([*before[-2:], *after[:i]]) if num(a.get("z")) and a["z"] > 1e-4][-2:]
            if len(air) == 2 and air[1]["t"] > air[0]["t"]:
                out["descent_speed"] = round((air[0]["z"] - air[1]["z"]) / (air[1]["t"] - air[0]["t"]), 3)
            break
    for d in after:
        if d.get("mode") == "landed":
            out["landed_after_s"] = round(d["t"] - t_req, 3)
            out.update({k: d.get(k) for k in ("x", "y", "z")})
            break
    return out


def _landing_line(td: dict[str, Any]) -> str:
    if td["landed_after_s"] is None:
        return (f"the drone did NOT report landed within {LAND_WAIT:g} s of the land request "
                f"(station {td.get('station_mode')})")
    contact = ""
    if td["contact_after_s"] is not None:
        v = td["descent_speed"]
        contact = (f"ground contact {td['contact_after_s']:.2f} s after the land request"
                   + (f", descending at {v:.2f} m/s" if v is not None else "") + "; ")
    return (f"touchdown: {contact}the drone reported landed {td['landed_after_s']:.2f} s after the "
            f"request (scenario t = {td.get('requested_at_s', 0.0) + td['landed_after_s']:.1f} s) at "
            f"x = {_fmt(td['x'])} m, y = {_fmt(td['y'])} m, z = {_fmt(td['z'])} m; "
            f"station {td['station_mode']}")


def _fmt(v: Any) -> str:
    return f"{v:+.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else "   -  "


TRACE_KEYS = ("x", "y", "z", "x_ref", "y_ref", "z_ref", "phi_r", "theta_r")
"""Station-telemetry fields kept in the real-time trace."""


def flight_trace(flight: dict[str, Any], t_end: float) -> dict[str, list[Any]]:
    """The flight on the station's ticks: mocap position (the paper's "measured output",
    sub-millimetre noise), references and the commands sent, all from the station telemetry
    (one clock).

    The scenario clock is re-anchored on the first x-reference step (t = 25 s of the
    scenario), so that the request round trip does not shift the metrics.
    """
    import numpy as np

    from mambo import paper

    st = [s for s in flight["station"]
          if all(isinstance(s.get(k), (int, float)) and math.isfinite(s[k]) for k in ("x", "y", "x_ref", "y_ref"))]
    st.sort(key=lambda s: s["t"])
    ts = np.array([s["t"] for s in st])
    xr = np.array([s["x_ref"] for s in st])
    step = np.nonzero((np.abs(np.diff(xr)) > 1e-6) & (xr[1:] < -0.5))[0]
    t_first = paper.SCENARIO_STEPS[1][0]  # the first x step (25 s)
    t_step = ts[step[0] + 1] if len(step) else flight["t_takeoff"] + t_first
    t_anchor = t_step - t_first
    m = (ts >= t_anchor) & (ts <= t_anchor + t_end)
    kept = [s for s, k in zip(st, m, strict=True) if k]

    def col(key: str) -> list[float]:
        return [float(v) if isinstance(v := s.get(key), (int, float)) else math.nan for s in kept]

    return {"t": (ts[m] - t_anchor).tolist(), **{k: col(k) for k in TRACE_KEYS},
            "late_ms": [s.get("late_ms") for s in kept]}


def band(sums: Sequence[float], margin: float = IAE_MARGIN) -> tuple[float, float]:
    """The pass band of IAE x + IAE y: the virtual-time seeds' range widened by ``margin``."""
    return (1.0 - margin) * min(sums), (1.0 + margin) * max(sums)


def _rt_metrics(tr: dict[str, list[Any]], crashed: bool, flight: dict[str, Any]) -> dict[str, Any]:
    import numpy as np

    from experiments.metrics import axis_metrics

    mx = axis_metrics(tr["t"], tr["x"], tr["x_ref"])
    my = axis_metrics(tr["t"], tr["y"], tr["y_ref"])
    late = np.array([v for v in tr["late_ms"] if isinstance(v, (int, float))])
    return {"iae_x": mx.iae, "iae_y": my.iae, "overshoot_x_pct": mx.overshoot_pct,
            "overshoot_y_pct": my.overshoot_pct, "settling_x_s": mx.settling_s,
            "settling_y_s": my.settling_s, "ss_error_x": mx.ss_error, "ss_error_y": my.ss_error,
            "crashed": crashed,
            "late_ms_p50": float(np.percentile(late, 50)) if len(late) else None,
            "late_ms_p99": float(np.percentile(late, 99)) if len(late) else None,
            "late_ms_max": float(np.max(late)) if len(late) else None,
            "station_samples": len(flight["station"]), "drone_samples": len(flight["drone"])}


def _report(args: argparse.Namespace, flight: dict[str, Any], out: Path, rec: Path,
            say: Callable[[str], None]) -> int:
    from dataclasses import replace

    from experiments.closed_loop import Case
    from experiments.paper_experiment import run_many
    from experiments.plots import demo_figure
    from mambo import paper

    if len(flight["station"]) < 100 or len(flight["drone"]) < 100:
        say(f"demo: too little telemetry received (station {len(flight['station'])}, "
            f"drone {len(flight['drone'])})")
        return 1
    tr = flight_trace(flight, args.t_end)
    crashed = any(d.get("mode") == "crashed" for d in flight["drone"])
    rt = _rt_metrics(tr, crashed, flight)
    landing, stop = flight["landing"], flight["stop"]
    checks: dict[str, bool] = {
        "no crash": not crashed,
        "landed before the stop": bool(landing["complete"]),
        "no shutdown timeout": stop.get("shutdown_timeout") is False,
    }
    doc: dict[str, Any] = {
        "delay": args.delay, "compensation": args.compensation, "variant": args.variant,
        "seed": args.seed, "real_time": rt, "landing": landing, "stop": stop,
        "scheduling": flight["scheduling"],
        "rule": {"metric": "iae_x + iae_y", "reference_seeds": REFERENCE_SEEDS,
                 "margin": IAE_MARGIN, "ss_error_max_m": SS_ERROR_MAX},
    }
    vt: dict[str, Any] | None = None
    seeds: list[Any] = []
    if not args.no_compare:
        say(f"demo: running the same case in virtual time for seeds {args.seed}-"
            f"{args.seed + REFERENCE_SEEDS - 1} ...")
        base = replace(Case(delay=args.delay, compensation=args.compensation, variant=args.variant,
                            seed=args.seed), t_end=args.t_end)
        seeds = run_many([replace(base, seed=args.seed + k) for k in range(REFERENCE_SEEDS)],
                         label="virtual time")
        summaries = []
        for r in seeds:
            s = r.summary()
            s.pop("stats", None)
            summaries.append(s)
        vt = summaries[0]
        sums = [s["iae_x"] + s["iae_y"] for s in summaries]
        lo, hi = band(sums)
        rt_sum = rt["iae_x"] + rt["iae_y"]
        doc["virtual_time"] = vt
        doc["virtual_seeds"] = summaries
        doc["band"] = {"iae_sum_real": rt_sum, "iae_sum_seeds_min": min(sums),
                       "iae_sum_seeds_max": max(sums), "low": lo, "high": hi}
        checks["IAE x+y within the virtual-time band"] = lo <= rt_sum <= hi
        checks[f"steady-state error <= {SS_ERROR_MAX * 100:g} cm"] = max(rt["ss_error_x"], rt["ss_error_y"]) <= SS_ERROR_MAX
        checks["no virtual-time crash"] = not any(s["crashed"] for s in summaries)
    ok = all(checks.values())
    doc["checks"] = checks
    doc["ok"] = ok
    doc["recording"] = str(rec)
    lines = _table(rt, summaries=doc.get("virtual_seeds", []), seed=args.seed)
    verdict = _verdict_lines(doc)
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    (out / "metrics.md").write_text("\n".join(lines) + "\n\n" + "\n".join(f"- {v}" for v in verdict) + "\n")
    fig = out / "fig_demo.png"
    title = (f"mambo-lab demo: n_tau = {args.delay} (tau = {args.delay * paper.T_s_o * 1000:.0f} ms), "
             f"{args.compensation}, {args.variant}, seed {args.seed} — "
             f"{'PASS' if ok else 'FAIL'}")
    demo_figure(fig, title, tr,
                None if vt is None else _trace_dict(seeds[0].trace),
                [_trace_dict(r.trace) for r in seeds[1:]],
                tilt_max=Case().tilt_max, t_from=min(FIGURE_FROM, args.t_end - 1.0), t_to=args.t_end,
                notes=_figure_notes(doc), z_ref=paper.z_r)
    print("\n".join(lines))
    print()
    print("\n".join(verdict))
    print(f"figure {fig}, recording {rec}, metrics {out / 'metrics.json'}")
    return 0 if ok else 1


def _trace_dict(trace: Any) -> dict[str, list[float]]:
    return {k: list(getattr(trace, k)) for k in ("t", "x", "y", "z", "x_ref", "y_ref", "phi_r", "theta_r")}


def _table(rt: dict[str, Any], *, summaries: list[dict[str, Any]], seed: int) -> list[str]:
    """The metrics as a markdown table: the flight, the same-seed virtual run, the seeds."""
    def row(name: str, s: dict[str, Any]) -> str:
        return (f"| {name} | {s['iae_x']:.3f} | {s['iae_y']:.3f} | {s['iae_x'] + s['iae_y']:.3f} | "
                f"{s['overshoot_x_pct']:.1f} | {s['overshoot_y_pct']:.1f} | {1000 * s['ss_error_x']:.1f} | "
                f"{1000 * s['ss_error_y']:.1f} | {'yes' if s['crashed'] else 'no'} |")

    out = ["| run | IAE x (m s) | IAE y (m s) | IAE x+y (m s) | OS x % | OS y % | ss err x (mm) | "
           "ss err y (mm) | crashed |", "|---|---|---|---|---|---|---|---|---|",
           row("real time (wall clock, 3 processes)", rt)]
    if summaries:
        out.append(row(f"virtual time, seed {seed} (same case)", summaries[0]))

        def rng(key: str, scale: float = 1.0, fmt: str = "{:.3f}") -> str:
            vals = [scale * s[key] for s in summaries]
            return f"{fmt.format(min(vals))}-{fmt.format(max(vals))}"

        sums = [s["iae_x"] + s["iae_y"] for s in summaries]
        out.append(f"| virtual time, seeds {seed}-{seed + len(summaries) - 1} (range) | {rng('iae_x')} | "
                   f"{rng('iae_y')} | {min(sums):.3f}-{max(sums):.3f} | {rng('overshoot_x_pct', fmt='{:.1f}')} | "
                   f"{rng('overshoot_y_pct', fmt='{:.1f}')} | {rng('ss_error_x', 1000, '{:.1f}')} | "
                   f"{rng('ss_error_y', 1000, '{:.1f}')} | "
                   f"{sum(bool(s['crashed']) for s in summaries)} of {len(summaries)} |")
    return out


def _verdict_lines(doc: dict[str, Any]) -> list[str]:
    rt, landing, stop = doc["real_time"], doc["landing"], doc["stop"]
    lines = [_scheduling_line(doc["scheduling"], rt), _landing_line(landing)]
    lines.append(_stop_line(stop))
    if "band" in doc:
        b = doc["band"]
        n = doc["rule"]["reference_seeds"]
        lines.append(
            f"rule: IAE x + IAE y of the flight within [{1 - IAE_MARGIN:g} x min, {1 + IAE_MARGIN:g} x max] of "
            f"{n} virtual-time seeds of the same case = [{b['low']:.3f}, {b['high']:.3f}] m s "
            f"(seeds {b['iae_sum_seeds_min']:.3f}-{b['iae_sum_seeds_max']:.3f}); flight {b['iae_sum_real']:.3f} m s; "
            f"steady-state error <= {SS_ERROR_MAX * 100:g} cm per axis; overshoot reported, not judged "
            "(why: experiments/commands/demo.py)")
    failed = [k for k, v in doc["checks"].items() if not v]
    lines.append("PASS: " + ", ".join(doc["checks"]) if doc["ok"] else "FAIL: " + ", ".join(failed))
    return lines


def _figure_notes(doc: dict[str, Any]) -> list[str]:
    rt = doc["real_time"]

    def row(name: str, s: dict[str, Any]) -> str:
        return (f"{name:<21} {s['iae_x']:7.3f} {s['iae_y']:7.3f} {s['iae_x'] + s['iae_y']:8.3f} | "
                f"{s['overshoot_x_pct']:5.1f} {s['overshoot_y_pct']:5.1f} | "
                f"{1000 * s['ss_error_x']:5.1f} {1000 * s['ss_error_y']:5.1f}")

    notes = [f"{'':<21} {'IAE x':>7} {'IAE y':>7} {'IAE x+y':>8} | {'OS x':>5} {'OS y':>5} | "
             f"{'ss x':>5} {'ss y':>5}", f"{'':<21} {'(m s)':>7} {'(m s)':>7} {'(m s)':>8} | {'(%)':>5} {'(%)':>5} | "
             f"{'(mm)':>5} {'(mm)':>5}", row("real time", rt)]
    if "band" in doc:
        vs = doc["virtual_seeds"]
        notes.append(row(f"virtual time, seed {doc['seed']}", vs[0]))
        b = doc["band"]
        os_x = [s["overshoot_x_pct"] for s in vs]
        os_y = [s["overshoot_y_pct"] for s in vs]
        notes.append(f"virtual, {len(vs)} seeds: IAE x+y {b['iae_sum_seeds_min']:.3f}-{b['iae_sum_seeds_max']:.3f}, "
                     f"OS x {min(os_x):.1f}-{max(os_x):.1f} %, OS y {min(os_y):.1f}-{max(os_y):.1f} %")
        verdict = "PASS" if doc["ok"] else "FAIL"
        notes.append(f"pass band for IAE x+y: [{b['low']:.3f}, {b['high']:.3f}] m s "
                     f"(seeds' range ±{IAE_MARGIN:.0%}); flight {b['iae_sum_real']:.3f}: {verdict}")
    sch = doc["scheduling"]
    ticks, skipped = sch.get("emulator_ticks"), sch.get("emulator_skipped_ticks")
    late = []
    if isinstance(ticks, int) and isinstance(skipped, int):
        late.append(f"emulator 5 ms ticks skipped {100 * skipped / max(1, ticks + skipped):.1f} %")
    if rt["late_ms_p50"] is not None:
        late.append(f"station ticks late p99 {rt['late_ms_p99']:.1f} ms")
    late.append(f"nice {sch['nice']['emulator']}")
    notes.append("real-time schedule: " + ", ".join(late))
    return notes
