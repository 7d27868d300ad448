"""``groundstation formation``: move several drones into a formation on one clock, all or none.

One request (:mod:`groundstation.fleet_ops`, op ``formation``) to the station through the
first drone's queryable, authenticated with its key and carrying a tag from every other
drone's key; the station plans it from every drone's reference now, checks it as a whole
(flying, flight volumes, separation: a swap that is safe only together passes) and starts
one minimum-jerk scenario per drone at the same tick, or refuses the whole request.
Output: one line per drone and a summary; exit codes as the other operator commands (0
started, 1 refused, 2 bad arguments, 3 no station).
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import sys
from pathlib import Path
from typing import Any

from groundstation.commands.operator import (
    ALL,
    EXIT_CODES,
    EXIT_OK,
    EXIT_REFUSED,
    EXIT_UNREACHABLE,
    EXIT_USAGE,
    PROBE,
    Selection,
    _stations,
    drone_selection,
    request,
)
from groundstation.config import DEFAULT_LISTEN, client_endpoints, load, resolve_key
from mambo import paper
from mambo.cli_util import (
    add_zenoh_session,
    endpoint,
    existing_file,
    float_in,
    int_in,
    positive_float,
)
from mambo.errors import ConfigError

KINDS = ("grid", "circle", "line", "tour")

EXAMPLES = """\
examples:
  groundstation formation --drone all circle --radius 1.2
  groundstation formation --drone all grid --spacing 0.8 --center 0,0
  groundstation formation --drone fc-000..fc-009 line --spacing 0.6 --heading 90 --rows 2
  groundstation formation --drone all tour --dwell 12          # grid -> circle -> line -> grid
  groundstation formation --drone all --plan tour.toml         # timed steps ([[step]] t, formation, ...)
  groundstation formation --drone all --points targets.csv     # one point per drone: id,x,y[,z]
"""


def _xy(text: str) -> tuple[float, float]:
    parts = text.split(",")
    if len(parts) != 2:
        raise argparse.ArgumentTypeError(f"expected X,Y (m), got {text!r}")
    try:
        x, y = float(parts[0]), float(parts[1])
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected X,Y (m), got {text!r}") from None
    if not (math.isfinite(x) and math.isfinite(y) and abs(x) <= 1000 and abs(y) <= 1000):
        raise argparse.ArgumentTypeError(f"X,Y must be finite and within 1000 m, got {text!r}")
    return x, y


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = (
        "Move several drones into a formation (grid, circle, line; a tour grid -> circle -> line\n"
        "-> grid; timed steps from a file; or one point per drone) on one clock. The station plans\n"
        "it from where the drones' references are, checks it as a whole (every drone flying, flight\n"
        "volumes, station.min_separation at every instant) and starts all or none.")
    parser.epilog = EXAMPLES + "\n" + EXIT_CODES
    parser.formatter_class = argparse.RawDescriptionHelpFormatter
    parser.add_argument("kind", nargs="?", choices=KINDS, default=None,
                        help="the formation (not with --plan or --points)")
    parser.add_argument("--drone", default=Selection(every=True), metavar="ID|all|LIST", type=drone_selection,
                        help="the drones of the move: 'all' (default: every drone the reachable station "
                        "serves), a list 1,2,5 or ranges fc-000..fc-009; one station must serve them all")
    parser.add_argument("--spacing", type=float_in(0.0, 100.0, open_lo=True), default=0.8, metavar="M",
                        help="slot spacing of a grid or line (m, default 0.8)")
    parser.add_argument("--radius", type=float_in(0.0, 100.0, open_lo=True), default=1.5, metavar="M",
                        help="radius of a circle (m, default 1.5)")
    parser.add_argument("--center", type=_xy, default=None, metavar="X,Y",
                        help="centre (m, world frame; default: the drones' centroid now)")
    parser.add_argument("--z", type=float_in(0.0, 100.0, open_lo=True), default=None, metavar="M",
                        help="altitude of every slot (m; default: the drones' mean reference altitude)")
    parser.add_argument("--heading", type=float_in(-360.0, 360.0), default=0.0, metavar="DEG",
                        help="direction of a line (degrees from the x axis)")
    parser.add_argument("--rows", type=int_in(1, 64), default=1, metavar="N", help="ranks of a line (default 1)")
    parser.add_argument("--dwell", type=float_in(0.0, 3600.0, open_lo=True), default=12.0, metavar="S",
                        help="tour: seconds between its steps (default 12)")
    parser.add_argument("--speed", type=float_in(0.0, 5.0, open_lo=True), default=0.5, metavar="M/S",
                        help="peak horizontal speed of any drone (default 0.5)")
    parser.add_argument("--accel", type=float_in(0.0, 10.0, open_lo=True), default=None, metavar="M/S2",
                        help="peak acceleration (default: half of what the tilt limit allows)")
    parser.add_argument("--plan", type=existing_file, default=None, metavar="FILE",
                        help="a fleet scenario (TOML: [[step]] t, formation, spacing, radius, center, z, "
                        "heading, rows): absolute centres")
    parser.add_argument("--points", type=existing_file, default=None, metavar="FILE",
                        help="one target per drone, CSV id,x,y[,z] (z default: the drone's z_r)")
    parser.add_argument("--config", metavar="FILE", type=existing_file,
                        help="station config, for the drones' keys and the daemon's endpoint")
    parser.add_argument("--connect", action="append", metavar="ENDPOINT", type=endpoint,
                        help=f"zenoh endpoint of the daemon (repeatable; default: the config's listen "
                        f"endpoint, {DEFAULT_LISTEN[0]})")
    add_zenoh_session(parser)
    parser.add_argument("--timeout", type=positive_float, default=5.0, metavar="S",
                        help="seconds to wait for the daemon's reply")
    parser.add_argument("--json", action="store_true", help="print the outcome as one JSON object")


def _points(path: Path, ids: list[str], z_of: dict[str, float]) -> list[tuple[float, float, float]]:
    """One (x, y, z) per drone of ``ids`` from a CSV ``id,x,y[,z]`` (header optional)."""
    got: dict[str, tuple[float, float, float]] = {}
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as exc:
        raise ConfigError(str(path), f"cannot read: {exc}") from None
    for i, row in enumerate(csv.reader(text.splitlines())):
        cells = [c.strip() for c in row]
        if not cells or not cells[0] or cells[0].startswith("#") or (i == 0 and cells[0].lower() == "id"):
            continue
        if len(cells) not in (3, 4):
            raise ConfigError(f"{path.name}:{i + 1}", "expected id,x,y[,z]")
        try:
            vals = [float(c) for c in cells[1:]]
        except ValueError:
            raise ConfigError(f"{path.name}:{i + 1}", "x, y, z must be numbers") from None
        if not all(math.isfinite(v) for v in vals):
            raise ConfigError(f"{path.name}:{i + 1}", "x, y, z must be finite")
        z = vals[2] if len(vals) == 3 else z_of.get(cells[0], paper.z_r)
        got[cells[0]] = (vals[0], vals[1], z)
    missing = [d for d in ids if d not in got]
    if missing:
        raise ConfigError(str(path), f"no point for drone {missing[0]} ({len(missing)} missing)")
    return [got[d] for d in ids]


def build(args: argparse.Namespace, ids: list[str], z_of: dict[str, float]) -> dict[str, Any]:
    """The request's arguments (without the tags); ConfigError naming a bad argument."""
    from groundstation.fleet_ops import formation_args
    from groundstation.formation import FleetScenario

    given = [k for k, v in (("a formation", args.kind), ("--plan", args.plan), ("--points", args.points)) if v]
    if len(given) != 1:
        raise ConfigError("formation", "give one of: a formation (grid, circle, line, tour), --plan FILE, "
                          f"--points FILE (got {', '.join(given) or 'none'})")
    if type(args.rows) is not int or args.rows < 1:
        raise ConfigError("--rows", f"must be an int >= 1, got {args.rows!r}")
    common: dict[str, Any] = {"speed": args.speed, "accel": args.accel}
    if args.points:
        return formation_args(ids, points=_points(Path(args.points), ids, z_of), name="points", **common)
    if args.plan:
        fs = FleetScenario.from_file(args.plan)
        steps = [{"t": s.t, "shape": str(s.shape), "spacing": s.spacing, "radius": s.radius, "heading": s.heading,
                  "rows": s.rows, "center": s.center, "z": s.z} for s in fs.steps]
        return formation_args(ids, steps=steps, relative=False, name=fs.name or "plan", **common)
    step: dict[str, Any] = {"spacing": args.spacing, "radius": args.radius, "heading": math.radians(args.heading),
                            "rows": args.rows, "center": args.center or (0.0, 0.0), "z": args.z}
    if args.kind == "tour":
        d = args.dwell
        steps = [dict(step, t=k * d, shape=sh) for k, sh in enumerate(("grid", "circle", "line", "grid"))]
    else:
        steps = [dict(step, t=0.0, shape=args.kind)]
    return formation_args(ids, steps=steps, relative=args.center is None, name=args.kind, **common)


def run(args: argparse.Namespace) -> int:
    from groundstation.config import DroneConfig
    from groundstation.fleet_ops import read_floats, sign_formation
    from protocol.keys import KeySpace
    from protocol.zenoh_transport import open_session

    try:
        cfg = load(args.config).with_session(args.mode, args.zenoh_config)
        if args.kind is None and not (args.plan or args.points):
            raise ConfigError("formation", "name a formation (grid, circle, line, tour), --plan FILE or --points FILE")
    except ConfigError as exc:
        print(f"groundstation formation: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    connect = args.connect or client_endpoints(cfg)
    try:
        session = open_session(connect=connect, mode=cfg.zenoh_mode, config_file=cfg.zenoh_config or None)
    except ConfigError as exc:
        print(f"groundstation formation: error: {exc}", file=sys.stderr)
        return EXIT_UNREACHABLE if "cannot open" in str(exc) else EXIT_USAGE
    import time

    try:
        probe = min(PROBE, args.timeout)
        served = _stations(session, KeySpace("x").prefix, time.monotonic() + probe)
        if not served:
            print(f"groundstation formation: no ground station running at {', '.join(connect)} (nothing "
                  f"answered within {probe:g} s): start one with `groundstation run`", file=sys.stderr)
            return EXIT_UNREACHABLE
        sel: Selection = args.drone
        ids = sorted(served) if sel.every else list(sel.ids)
        absent = [d for d in ids if d not in served]
        if absent:
            print(f"groundstation formation: error: no ground station serves drone {absent[0]!r} "
                  f"({len(absent)} of {len(ids)} not served; served: {', '.join(sorted(served))})", file=sys.stderr)
            return EXIT_USAGE
        try:
            dcfgs = {d: cfg.drones.get(d) or DroneConfig(id=d) for d in ids}
            keys = {d: resolve_key(c) for d, c in dcfgs.items()}
            fargs = build(args, ids, {d: c.z_r for d, c in dcfgs.items()})
        except ConfigError as exc:
            print(f"groundstation formation: error: {exc}", file=sys.stderr)
            return EXIT_USAGE
        code, r = request(ids[0], "formation", fargs, cfg=cfg, connect=connect, timeout=args.timeout,
                          session=session, served=served, sign=lambda q: sign_formation(q, keys, ids))
    finally:
        session.close()
    if isinstance(r, str):
        print(f"groundstation formation: {r}", file=sys.stderr)
        return code
    goals = read_floats(r.data, "goal") if r.ok else []
    duration = r.data.get("duration")
    per: list[dict[str, Any]] = []
    for i, d in enumerate(ids):
        g = goals[3 * i:3 * i + 3]
        per.append({"drone": d, "rc": code, "ok": r.ok, "message": r.message,
                    "goal": g if len(g) == 3 else None})
    if args.json:
        print(json.dumps({"ok": r.ok, "message": r.message, "data": dict(r.data), "drones": per}))
        return code
    for p in per:
        if r.ok and p["goal"] is not None:
            x, y, z = p["goal"]
            print(f"drone {p['drone']}: formation: to ({x:.2f}, {y:.2f}, {z:.2f}) by t = {duration} s")
        else:
            print(f"drone {p['drone']}: formation: REFUSED: {r.message}", file=sys.stderr)
    n = len(ids)
    if r.ok:
        print(f"groundstation formation: {r.message}")
    else:
        print(f"groundstation formation: refused for all {n} drone{'s' if n != 1 else ''} (all or none)",
              file=sys.stderr)
    return code if code in (EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_UNREACHABLE) else EXIT_REFUSED


__all__ = ["ALL", "build", "configure", "run"]
