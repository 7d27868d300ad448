"""``mambo-lab demo``: the README's main job.

Flies the paper's Sec. VI scenario in **wall time across processes** on loopback zenoh:

1. starts ``drone-emulator run`` (a subprocess; its in-process Bluetooth link stage and
   jitter buffer enforce tau = n_tau * 30 ms) and ``groundstation run`` (the daemon, a
   subprocess, recording the flight to MCAP), on free loopback ports, with a fresh random
   drone key (never written to the repository);
2. asks the daemon to take off and to play the paper scenario (the operator requests of
   ``groundstation takeoff`` / ``scenario``), shows live telemetry in the terminal;
3. after the scenario, lands, stops both processes (SIGTERM), and writes under ``--out``:
   ``fig_demo.png`` (x, y vs references), ``metrics.json`` / ``metrics.md`` with the
   real-time metrics next to the virtual-time run of the same case, the MCAP recording, and
   the two processes' logs.

Exit code 0 when the flight completed without crash and the real-time metrics agree with
virtual time within the stated tolerance (:data:`IAE_TOLERANCE`), 1 otherwise.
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
from pathlib import Path

IAE_TOLERANCE = 0.15
"""Relative tolerance on IAE x and IAE y between the wall-time flight and the virtual-time
run of the same case (different noise realizations and real scheduling jitter: seeds alone
move IAE by ~5-10 %)."""

TAKEOFF_SETTLE = 0.0
"""The scenario clock starts at take-off, as in the virtual-time experiment."""


def configure(parser: argparse.ArgumentParser) -> None:
    from experiments.variants import RECOMMENDED, VARIANTS
    from mambo import paper

    parser.add_argument("--delay", type=int, default=4, help="n_tau (default 4: tau = 120 ms)")
    parser.add_argument("--compensation", choices=["fsp", "none"], default="fsp",
                        help="filtered Smith predictor or none (default fsp)")
    parser.add_argument("--variant", default=RECOMMENDED, choices=sorted(VARIANTS),
                        help=f"design variant (default {RECOMMENDED})")
    parser.add_argument("--seed", type=int, default=1, help="emulator seed (default 1)")
    parser.add_argument("--t-end", type=float, default=paper.SCENARIO_END,
                        help=f"scenario end (s, default {paper.SCENARIO_END:g})")
    parser.add_argument("--out", type=Path, default=Path("out/demo"), help="output folder (default out/demo)")
    parser.add_argument("--no-view", action="store_true", help="no live view (progress lines only)")
    parser.add_argument("--no-compare", action="store_true", help="skip the virtual-time comparison run")


def _free_tcp() -> int:
    from protocol.zenoh_transport import free_tcp_port

    return free_tcp_port()


def _write_private(path: Path, text: str) -> None:
    """Write a file only its owner can read (the demo's configs hold the drone key)."""
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    os.fchmod(fd, 0o600)  # an existing file keeps its mode otherwise
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        fh.write(text)


def _write_configs(out: Path, args, variant, key_hex: str, ep: str) -> tuple[Path, Path, Path]:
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
    logs = {n: open(out / f"{n}.log", "w") for n in ("emulator", "groundstation")}
    say = _Say(sys.stderr)
    say(f"demo: n_tau={args.delay} ({args.delay * 30} ms), compensation={args.compensation}, "
        f"variant={args.variant}; zenoh {ep}; output {out}/")
    gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "run", "--config", str(gs_cfg)],
                          env=env, stdout=logs["groundstation"], stderr=subprocess.STDOUT)
    em = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--config", str(emu_cfg),
                           "--log-level", "WARNING"],
                          env=env, stdout=logs["emulator"], stderr=subprocess.STDOUT)
    procs = [em, gs]
    try:
        flight = _fly(args, ep, gs_cfg, say, procs)
    finally:
        for p in procs:
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=10)
            except subprocess.TimeoutExpired:
                p.kill()
        for f in logs.values():
            f.close()
    if flight is None:
        return 1
    return _report(args, flight, out, rec, say)


class _Say:
    def __init__(self, stream) -> None:
        self.stream = stream

    def __call__(self, msg: str) -> None:
        self.stream.write(msg + "\n")
        self.stream.flush()


def _fly(args, ep: str, gs_cfg: Path, say, procs) -> dict | None:
    """Take off, play the scenario, collect telemetry, land. Returns the collected samples."""
    from groundstation.commands.operator import request
    from groundstation.commands.telemetry import parse_sample, render
    from groundstation.config import load
    from protocol.zenoh_transport import open_session

    cfg = load(gs_cfg)
    q: queue.SimpleQueue = queue.SimpleQueue()
    session = open_session(connect=[ep])

    def cb(sample) -> None:  # zenoh thread: hand over only
        q.put((str(sample.key_expr), sample.payload.to_bytes()))

    sub = session.declare_subscriber("mambo/1/telemetry/**", cb)
    station: list[dict] = []
    drone: list[dict] = []
    seen: set = set()
    state: dict = {}
    tty = sys.stdout.isatty() and not args.no_view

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
                if tty:
                    sys.stdout.write("\x1b[H\x1b[2J" + render(state, 0) + f"\n\n{show}\n")
                    sys.stdout.flush()
            if any(p.poll() is not None for p in procs):
                raise RuntimeError("a demo process exited early (see its log in the output folder)")

    try:
        # wait for fresh mocap at the station, then take off
        deadline = time.monotonic() + 30
        say("demo: waiting for the emulator and the daemon ...")
        while True:
            drain(time.monotonic() + 0.5, "starting")
            code, rep = request("1", "takeoff", {}, cfg=cfg, connect=[ep], timeout=3.0)
            if code == 0:
                break
            if time.monotonic() > deadline:
                say(f"demo: take-off refused: {getattr(rep, 'message', rep)}")
                return None
        t0 = time.monotonic()
        say(f"demo: {rep.message}")
        code, rep = request("1", "scenario", {"name": "paper"}, cfg=cfg, connect=[ep], timeout=3.0)
        if code != 0:
            say(f"demo: scenario refused: {getattr(rep, 'message', rep)}")
            return None
        say(f"demo: {rep.message}; flying {args.t_end:g} s in real time")
        t_end = t0 + args.t_end
        while time.monotonic() < t_end:
            el = time.monotonic() - t0
            drain(min(t_end, time.monotonic() + 5.0), f"scenario: {el:5.1f} / {args.t_end:g} s")
            if not tty:
                s = state.get("1", {}).get("station", {})
                say(f"  t={time.monotonic() - t0:5.1f}s x={_fmt(s.get('x'))} y={_fmt(s.get('y'))} "
                    f"x_ref={_fmt(s.get('x_ref'))} y_ref={_fmt(s.get('y_ref'))} mode={s.get('mode')}")
        code, rep = request("1", "land", {}, cfg=cfg, connect=[ep], timeout=3.0)
        say(f"demo: land: {getattr(rep, 'message', rep)}")
        drain(time.monotonic() + 4.0, "landing")
    except RuntimeError as exc:
        say(f"demo: {exc}")
        return None
    finally:
        sub.undeclare()
        session.close()
    return {"station": station, "drone": drone, "t_takeoff": t0}


def _fmt(v) -> str:
    return f"{v:+.3f}" if isinstance(v, (int, float)) and math.isfinite(v) else "   -  "


def flight_trace(flight: dict, t_end: float) -> dict:
    """The flight on the station's ticks: mocap position (the paper's "measured output",
    sub-millimetre noise) and references, both from the station telemetry (one clock).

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
    yr = np.array([s["y_ref"] for s in st])
    step = np.nonzero((np.abs(np.diff(xr)) > 1e-6) & (xr[1:] < -0.5))[0]
    t_first = paper.SCENARIO_STEPS[1][0]  # the first x step (25 s)
    t_step = ts[step[0] + 1] if len(step) else flight["t_takeoff"] + t_first
    t_anchor = t_step - t_first
    m = (ts >= t_anchor) & (ts <= t_anchor + t_end)
    t = ts[m] - t_anchor
    return {"t": t.tolist(), "x": np.array([s["x"] for s in st])[m].tolist(),
            "y": np.array([s["y"] for s in st])[m].tolist(),
            "x_ref": xr[m].tolist(), "y_ref": yr[m].tolist(),
            "late_ms": [s.get("late_ms") for s, k in zip(st, m, strict=False) if k]}


def _report(args, flight: dict, out: Path, rec: Path, say) -> int:
    from dataclasses import replace

    import numpy as np

    from experiments.closed_loop import Case, run_case
    from experiments.metrics import axis_metrics
    from experiments.plots import tracking_figure

    if len(flight["station"]) < 100 or len(flight["drone"]) < 100:
        say(f"demo: too little telemetry received (station {len(flight['station'])}, "
            f"drone {len(flight['drone'])})")
        return 1
    tr = flight_trace(flight, args.t_end)
    mx = axis_metrics(tr["t"], tr["x"], tr["x_ref"])
    my = axis_metrics(tr["t"], tr["y"], tr["y_ref"])
    crashed = any(d.get("mode") == "crashed" for d in flight["drone"])
    late = np.array([v for v in tr["late_ms"] if isinstance(v, (int, float))])
    rt = {"iae_x": mx.iae, "iae_y": my.iae, "overshoot_x_pct": mx.overshoot_pct,
          "overshoot_y_pct": my.overshoot_pct, "settling_x_s": mx.settling_s,
          "settling_y_s": my.settling_s, "ss_error_x": mx.ss_error, "ss_error_y": my.ss_error,
          "crashed": crashed,
          "late_ms_p50": float(np.percentile(late, 50)) if len(late) else None,
          "late_ms_p99": float(np.percentile(late, 99)) if len(late) else None,
          "station_samples": len(flight["station"]), "drone_samples": len(flight["drone"])}
    runs = [{**tr, "label": f"real time ({args.compensation}, {args.variant})", "style": "solid"}]
    doc: dict = {"delay": args.delay, "compensation": args.compensation, "variant": args.variant,
                 "real_time": rt, "tolerance_rel_iae": IAE_TOLERANCE}
    ok = not crashed
    if not args.no_compare:
        say("demo: running the same case in virtual time for comparison ...")
        vr = run_case(replace(Case(delay=args.delay, compensation=args.compensation,
                                   variant=args.variant, seed=args.seed), t_end=args.t_end))
        vt = vr.summary()
        vt.pop("stats", None)
        doc["virtual_time"] = vt
        agree = {ax: abs(rt[f"iae_{ax}"] - vt[f"iae_{ax}"]) <= IAE_TOLERANCE * vt[f"iae_{ax}"]
                 for ax in ("x", "y")}
        doc["agree"] = agree
        ok = ok and all(agree.values()) and not vt["crashed"]
        runs.append({"t": vr.trace.t, "x": vr.trace.x, "y": vr.trace.y, "x_ref": vr.trace.x_ref,
                     "y_ref": vr.trace.y_ref, "label": "virtual time (same case)", "style": "dashed"})
    tracking_figure(out / "fig_demo.png",
                    f"demo: n_tau = {args.delay}, {args.compensation}, {args.variant} (wall time)", runs)
    doc["recording"] = str(rec)
    doc["ok"] = ok
    (out / "metrics.json").write_text(json.dumps(doc, indent=2))
    md = ["| run | IAE x | IAE y | OS x % | OS y % | crashed |", "|---|---|---|---|---|---|",
          f"| real time | {rt['iae_x']:.3f} | {rt['iae_y']:.3f} | {rt['overshoot_x_pct']:.1f} | "
          f"{rt['overshoot_y_pct']:.1f} | {'yes' if crashed else 'no'} |"]
    if "virtual_time" in doc:
        vt = doc["virtual_time"]
        md.append(f"| virtual time | {vt['iae_x']:.3f} | {vt['iae_y']:.3f} | {vt['overshoot_x_pct']:.1f} | "
                  f"{vt['overshoot_y_pct']:.1f} | {'yes' if vt['crashed'] else 'no'} |")
    (out / "metrics.md").write_text("\n".join(md) + "\n")
    print("\n".join(md))
    if rt["late_ms_p50"] is not None:
        print(f"\nstation tick lateness: p50 {rt['late_ms_p50']:.2f} ms, p99 {rt['late_ms_p99']:.2f} ms")
    verdict = "agree" if ok else "DO NOT agree (or the flight failed)"
    print(f"real-time and virtual-time metrics {verdict} within {IAE_TOLERANCE:.0%} on IAE; "
          f"figure {out / 'fig_demo.png'}, recording {rec}")
    return 0 if ok else 1
