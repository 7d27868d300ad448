"""``groundstation telemetry [--drone ID] [--json] [--count N]``: live telemetry.

Subscribes to ``mambo/<id>/telemetry/**`` (every drone without ``--drone``): station samples,
drone samples seen directly and as forwarded by the station (one kept per drone time ``t``).
``--json``: one JSON object per line (the contract in docs/groundstation.md: ``drone``,
``source`` ("station" | "drone"), ``t`` (s); station lines ``x, y, x_ref, y_ref, phi_r,
theta_r, seq, late_ms, ...``; drone lines ``x, y, z, mode, ...``). Without ``--json``: a
view refreshing in place (positions vs references, modes, link health).
Malformed samples are counted and skipped, never fatal.
"""

from __future__ import annotations

import argparse
import json
import math
import queue
import sys
import time
from collections import deque
from typing import Any

from groundstation.config import DEFAULT_LISTEN, client_endpoints, load
from mambo.cli_util import (
    add_zenoh_session,
    checked,
    endpoint,
    existing_file,
    non_negative_float,
    non_negative_int,
)
from protocol.ids import check_drone_id

DESCRIPTION = """\
Subscribe to live telemetry: the station's samples (every 30 ms tick) and the drones' own
(seen directly and as forwarded by the station, one kept per drone time t). Without --json
a table refreshing in place, one row per drone, the worst first (positions vs references,
modes, mocap tier, lateness, command loss; 'groundstation fleet' for alarms and position
errors); with --json one JSON object per line (a contract: docs/groundstation.md)."""

EXAMPLES = """\
examples:
  groundstation telemetry --drone 1
  groundstation telemetry --drone 1 --json --source station --count 100 > samples.jsonl
  groundstation telemetry --timeout 5          # exit code 3 if nothing arrives within 5 s"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EXAMPLES
    parser.add_argument("--drone", default=None, metavar="ID", type=checked(check_drone_id, "drone_id"),
                        help="only this drone (default: all)")
    parser.add_argument("--json", action="store_true",
                        help="JSON lines (a contract, see docs/groundstation.md; default: a live table)")
    add_zenoh_session(parser)
    parser.add_argument("--count", type=non_negative_int, default=0, metavar="N",
                        help="stop after N samples (default: 0, run until ^C)")
    parser.add_argument("--source", choices=("station", "drone"), default=None,
                        help="only one source (default: both)")
    parser.add_argument("--config", metavar="FILE", type=existing_file,
                        help="station config, for its listen endpoint (default: the packaged defaults)")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", type=endpoint,
                        help=f"zenoh endpoint of the daemon (repeatable; default: the config's listen "
                        f"endpoint, {DEFAULT_LISTEN[0]})")
    parser.add_argument("--timeout", type=non_negative_float, default=0.0, metavar="S",
                        help="exit with code 3 if no sample arrives within S s (default: 0, wait forever)")


def parse_sample(key: str, payload: bytes) -> dict[str, Any] | None:
    """A JSON-contract dict from one telemetry sample, or None if it is not one."""
    from groundstation.station import drone_line, station_line
    from protocol.messages import DroneTelemetry, StationTelemetry
    from protocol.wire import decode_message

    parts = key.split("/")
    if "telemetry" not in parts[1:]:
        return None
    i = parts.index("telemetry", 1)
    drone, src = parts[i - 1], parts[-1]
    if src == "station":
        return station_line(drone, decode_message(StationTelemetry, payload))
    if src == "drone":  # sealed by the drone; shown unverified (this view has no key)
        from protocol.auth import sealed_body

        return drone_line(drone, decode_message(DroneTelemetry, sealed_body(payload)))
    return None


def _f(v: Any, w: int = 7, p: int = 3) -> str:
    if isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v):
        return f"{v:{w}.{p}f}"
    return f"{'-':>{w}}"


COLUMNS = (
    ("drone", "id"), ("station", "mode"), ("drone", "mode"), ("mocap", "tier"), ("x", "m"), ("x_ref", "m"),
    ("y", "m"), ("y_ref", "m"), ("z", "m"), ("phi_r", "rad"), ("theta_r", "rad"), ("late", "ms"),
    ("loss", "%"),
)
"""The live view's columns: (name, unit)."""


MODE_RANK = {"estop": 3, "landing": 2, "takeoff": 1}
"""How bad a station mode is for the view's order (others 0)."""
TIER_RANK = {"land": 4, "level": 3, "hold": 2, "none": 1}
"""How bad a mocap tier is for the view's order (``fresh`` 0)."""


def rows(state: dict[str, dict[str, dict]]) -> list[list[str]]:
    """One row of formatted cells per drone (the columns of :data:`COLUMNS`), the worst
    first: mocap tier (land > level > hold > none > fresh), then station mode (estop >
    landing > takeoff), then command loss, then the id (a fleet's trouble on top)."""
    out = []
    keys = []
    for did in sorted(state):
        s = state[did].get("station", {})
        d = state[did].get("drone", {})
        link = d.get("link") or {}
        lost = link.get("jb_lost", link.get("lost"))
        ok = (link.get("jb_applied", link.get("applied")) or 0) + (link.get("jb_recovered", link.get("recovered")) or 0)
        known = isinstance(lost, (int, float)) and lost + ok > 0
        frac = lost / (lost + ok) if known else 0.0
        loss = f"{100 * frac:.1f}" if known else "-"
        keys.append((-TIER_RANK.get(str(s.get("mocap")), 0), -MODE_RANK.get(str(s.get("mode")), 0), -frac, did))
        out.append([
            did, str(s.get("mode", "-")), str(d.get("mode", "-")), str(s.get("mocap", "-")),
            _f(s.get("x")).strip(), _f(s.get("x_ref")).strip(), _f(s.get("y")).strip(), _f(s.get("y_ref")).strip(),
            _f(d.get("z", s.get("z"))).strip(), _f(s.get("phi_r")).strip(), _f(s.get("theta_r")).strip(),
            _f(s.get("late_ms"), 6, 2).strip(), loss,
        ])
    return [r for _k, r in sorted(zip(keys, out, strict=True), key=lambda kr: kr[0])]


def render(state: dict[str, dict[str, dict]], bad: int) -> str:
    """The view as plain text (aligned columns, units under the names)."""
    body = rows(state)
    heads = [n for n, _ in COLUMNS]
    units = [u for _, u in COLUMNS]
    widths = [max(len(h), len(u), *(len(r[i]) for r in body)) for i, (h, u) in enumerate(zip(heads, units, strict=True))]
    fmt = "  ".join(f"{{:>{w}}}" for w in widths)
    lines = ["mambo-gs telemetry  (^C to quit)", "", fmt.format(*heads), fmt.format(*units)]
    lines += [fmt.format(*r) for r in body]
    lines += ["", f"malformed samples skipped: {bad}"]
    return "\n".join(lines)


def table(state: dict[str, dict[str, dict]], bad: int) -> Any:
    """The live view as a rich Table (units in the headers)."""
    from rich.table import Table

    t = Table(title="mambo-gs telemetry", caption=f"malformed samples skipped: {bad}   (^C to quit)")
    for i, (name, unit) in enumerate(COLUMNS):
        t.add_column(f"{name}\n[dim]{unit}[/dim]", justify="left" if i < 4 else "right")
    for r in rows(state):
        style = "red" if r[1] in ("landing", "estop") or r[3] in ("level", "land") else None
        t.add_row(*r, style=style)
    return t


def _who(session: Any) -> str:
    """Which ground stations and drones are reachable (their liveliness tokens)."""
    found: dict[str, list[str]] = {"ground": [], "drone": []}
    try:
        for rep in session.liveliness().get("mambo/*/alive/*", timeout=0.3):
            if rep.ok is not None:
                parts = str(rep.ok.key_expr).split("/")
                found.setdefault(parts[-1], []).append(parts[-3])
    except Exception:  # noqa: BLE001 - a hint only
        return "reachability unknown"
    g, d = sorted(found["ground"]), sorted(found["drone"])
    return (f"ground stations for drones: {', '.join(g) or 'none'}; drones: {', '.join(d) or 'none'}")


def run(args: argparse.Namespace) -> int:
    from protocol.zenoh_transport import open_session

    cfg = load(args.config).with_session(args.mode, args.zenoh_config)
    connect = args.connect or client_endpoints(cfg)
    # direct samples and the ones the station forwards (telemetry/forwarded/drone)
    key = f"mambo/{args.drone or '*'}/telemetry/**"
    q: queue.SimpleQueue = queue.SimpleQueue()

    def cb(sample: Any) -> None:  # zenoh thread: hand over only
        q.put((str(sample.key_expr), sample.payload.to_bytes()))

    session = open_session(connect=connect, mode=cfg.zenoh_mode, config_file=cfg.zenoh_config or None)
    sub = session.declare_subscriber(key, cb)
    n = 0
    bad = 0
    state: dict[str, dict[str, dict]] = {}
    seen: set = set()
    seen_order: deque = deque()
    last_draw = 0.0
    t_start = time.monotonic()
    next_note = 0.0
    tty = sys.stdout.isatty()
    live: Any = None
    if tty and not args.json:
        from rich.live import Live

        live = Live(table(state, bad), refresh_per_second=5, transient=False)
        live.start()
    try:
        while args.count <= 0 or n < args.count:
            try:
                k, payload = q.get(timeout=0.2)
            except queue.Empty:
                waited = time.monotonic() - t_start
                if args.timeout and n == 0 and waited > args.timeout:
                    print(f"groundstation telemetry: no sample on {key} within {args.timeout:g} s", file=sys.stderr)
                    return 3
                if n == 0 and waited >= next_note:
                    next_note += 5.0
                    print(f"groundstation telemetry: waiting for {key} at {', '.join(connect)} "
                          f"({waited:.0f} s; {_who(session)})", file=sys.stderr)
                continue
            try:
                line = parse_sample(k, payload)
            except Exception:  # noqa: BLE001 - malformed sample: counted, never fatal
                bad += 1
                continue
            if line is None or (args.source and line["source"] != args.source):
                continue
            if line["source"] == "drone":  # seen directly and forwarded: keep one
                tag = (line["drone"], line["t"])
                if tag in seen:
                    continue
                seen.add(tag)
                seen_order.append(tag)
                if len(seen_order) > 2000:
                    seen.discard(seen_order.popleft())
            n += 1
            if args.json:
                sys.stdout.write(json.dumps(line) + "\n")
                sys.stdout.flush()
            else:
                state.setdefault(line["drone"], {})[line["source"]] = line
                now = time.monotonic()
                if live is not None:
                    if now - last_draw > 0.2:
                        last_draw = now
                        live.update(table(state, bad))
                elif now - last_draw > 1.0:  # not a terminal: one line per drone per second
                    last_draw = now
                    for r in rows(state):
                        sys.stdout.write("  ".join(f"{n}={v}" for (n, _u), v in zip(COLUMNS, r, strict=True)) + "\n")
                    sys.stdout.flush()
    except KeyboardInterrupt:
        pass
    except BrokenPipeError:
        return 0
    finally:
        if live is not None:
            live.stop()
        try:
            sub.undeclare()
        except Exception:  # noqa: BLE001
            pass
        session.close()
    return 0
