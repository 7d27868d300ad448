"""Operator commands to the running daemon: ``groundstation takeoff|land|goto|scenario|estop|status|reset``.

Each sends one authenticated :class:`protocol.messages.OperatorRequest` to the daemon's
queryable ``mambo/<id>/ctl`` and prints the reply. Exit codes: 0 accepted, 1 refused by the
station (the reason is printed), 2 bad arguments (checked here before anything is sent),
3 no ground station reachable / no reply within ``--timeout``.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path
from typing import Any

from groundstation.config import DEFAULT_LISTEN, StationConfig, client_endpoints, load, resolve_key
from mambo.cli_util import (
    add_zenoh_session,
    checked,
    endpoint,
    existing_file,
    float_in,
    positive_float,
)
from mambo.errors import ConfigError
from protocol.ids import check_drone_id

EXIT_OK, EXIT_REFUSED, EXIT_USAGE, EXIT_UNREACHABLE = 0, 1, 2, 3
COORD_MAX = 1000.0
SEQ_MAX = 2**32 - 1


def next_operator_seq(state_file: Path | None, wall_time: float) -> int:
    """Sequence number of the next operator request (the daemon's replay window accepts
    only seqs above what it has seen, less its 64-wide window).

    ``max(floor(wall_time), last + 1)``: coarse wall time in whole Unix seconds (uint32 until
    the year 2106, so it does not wrap) as the floor, plus a per-host counter persisted in
    ``state_file`` (``drone-<id>.opseq`` next to the per-user key file, under an exclusive
    lock) so that two requests within the same second, from concurrent CLI processes, or
    after the wall clock stepped back, still get strictly increasing seqs. Without a usable
    state file the wall time alone is used (two requests within one second then collide: the
    second is refused as a replay and can simply be repeated)."""
    seq = int(wall_time) & SEQ_MAX
    if state_file is None:
        return seq
    try:
        import fcntl
        import os

        state_file.parent.mkdir(parents=True, exist_ok=True, mode=0o700)
        fd = os.open(state_file, os.O_RDWR | os.O_CREAT, 0o600)
        with os.fdopen(fd, "r+") as fh:
            fcntl.flock(fh, fcntl.LOCK_EX)
            try:
                last = int(fh.read().strip() or -1)
            except ValueError:
                last = -1
            if 0 <= last < SEQ_MAX:
                seq = max(seq, last + 1)
            fh.seek(0)
            fh.truncate()
            fh.write(f"{seq}\n")
            fh.flush()
    except (OSError, ImportError):
        pass
    return seq


def seq_file(drone: str) -> Path:
    """The per-host operator seq counter of a drone (next to its default key file)."""
    from groundstation.config import default_key_file

    kf = default_key_file(drone)
    return kf.with_name(kf.stem + ".opseq")


EXIT_CODES = """\
exit codes: 0 accepted, 1 refused by the station (the reason on stderr), 2 bad arguments or
unknown drone, 3 no ground station reachable / no reply within --timeout."""

#: operator command -> (description, examples)
HELP: dict[str, tuple[str, str]] = {
    "takeoff": (
        "Ask the running daemon to take off a drone to --z, then wait until the station\n"
        "confirms it airborne (the drone's reported mode or mocap). Refused without fresh mocap,\n"
        "outside the flight volume, or after a crash until 'groundstation reset'.",
        "groundstation takeoff --drone 1\n"
        "groundstation takeoff --drone 1 --z 0.8 --no-wait",
    ),
    "land": (
        "Ask the running daemon to land a drone: it holds x, y and descends; returns once the\n"
        "station accepted (follow it with 'groundstation status' or 'telemetry').",
        "groundstation land --drone 1",
    ),
    "goto": (
        "Send a go-to target (world frame, m) to a flying drone; a target outside the flight\n"
        "volume is refused. Negative values are plain values: --x -0.5 (or --x=-0.5).",
        "groundstation goto --drone 1 --x -0.5 --y 0.3\n"
        "groundstation goto --drone 1 --x 0 --y 0 --z 1.2",
    ),
    "scenario": (
        "Start a reference scenario on a flying drone: 'paper' (the steps of Sec. VI, 45 s), a\n"
        "CSV/TOML file on this machine (its points travel in the request, at most 16), or the\n"
        "name of a file in the station's scenario_dir.",
        "groundstation scenario --drone 1 paper\n"
        "groundstation scenario --drone 1 deploy/scenario-paper.toml",
    ),
    "estop": (
        "Emergency stop: the station sends ESTOP and the drone cuts its motors at once (it\n"
        "falls). Use 'land' unless that is what you want.",
        "groundstation estop --drone 1",
    ),
    "status": (
        "Query the daemon for a drone's state: station and drone mode, mocap tier, age and\n"
        "rate, references, rejected input, health warnings, link statistics, loop timing.",
        "groundstation status --drone 1\n"
        "groundstation status --drone 1 --json",
    ),
    "reset": (
        "Acknowledge a crash: after one the station refuses take-off until this is sent.",
        "groundstation reset --drone 1",
    ),
}


drone_id = checked(check_drone_id, "drone_id")
"""``type=`` of ``--drone``: the one drone-id rule (:func:`protocol.ids.check_drone_id`)."""

coordinate = float_in(-COORD_MAX, COORD_MAX)
"""``type=`` of ``--x/--y/--z``: a finite number of m, |v| <= COORD_MAX."""


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    desc, examples = HELP.get(name, ("", ""))
    parser.description = desc or parser.description
    parser.epilog = "examples:\n" + "".join(f"  {e}\n" for e in examples.splitlines()) + "\n" + EXIT_CODES
    parser.add_argument("--drone", default="1", metavar="ID", type=drone_id,
                        help="drone id (1 to 32 characters of A-Z a-z 0-9 _ -)")
    parser.add_argument("--config", metavar="FILE", type=existing_file,
                        help="station config, for the drone key and the daemon's endpoint (default: the "
                        "packaged defaults)")
    parser.add_argument(
        "--connect",
        action="append",
        metavar="ENDPOINT",
        type=endpoint,
        help=f"zenoh endpoint of the daemon (repeatable; default: the config's listen endpoint, "
        f"{DEFAULT_LISTEN[0]})",
    )
    add_zenoh_session(parser)
    parser.add_argument("--timeout", type=positive_float, default=5.0, metavar="S",
                        help="seconds to wait for the daemon's reply")
    parser.add_argument("--json", action="store_true", help="print the reply as one JSON object (default: text)")
    if name == "goto":
        parser.add_argument("--x", type=coordinate, required=True, metavar="M",
                            help=f"target x (m, world frame, |x| <= {COORD_MAX:g}; required)")
        parser.add_argument("--y", type=coordinate, required=True, metavar="M",
                            help=f"target y (m, |y| <= {COORD_MAX:g}; required)")
        parser.add_argument("--z", type=coordinate, default=None, metavar="M",
                            help="target z (m; default: keep the altitude reference)")
    elif name == "takeoff":
        parser.add_argument("--z", type=coordinate, default=None, metavar="M",
                            help="altitude (m; default: z_r of the config, 1 m)")
        parser.add_argument("--no-wait", action="store_true",
                            help=f"return once the station accepted the take-off (default: wait up to "
                            f"{TAKEOFF_WAIT:g} s until it confirms the drone airborne, rc 1 if it fails)")
    elif name == "scenario":
        parser.add_argument(
            "name", nargs="?", default=None, metavar="NAME|FILE",
            help="'paper' (Sec. VI steps), a CSV/TOML file here (its points are sent), or the name "
            "of a file in the station's scenario_dir"
        )
    parser.set_defaults(_op=name)


def _check_coord(name: str, v: float | None) -> None:
    if v is None:
        return
    if not math.isfinite(v):
        raise ConfigError(f"--{name}", f"must be a finite number of m, got {v}")
    if abs(v) > COORD_MAX:
        raise ConfigError(f"--{name}", f"{v:g} m is absurd (|{name}| <= {COORD_MAX:g} m)")


def build_args(args: argparse.Namespace) -> dict[str, Any]:
    op = args._op
    out: dict[str, Any] = {}
    if op in ("goto", "takeoff"):
        for k in ("x", "y", "z"):
            v = getattr(args, k, None)
            _check_coord(k, v)
            if v is not None:
                out[k] = float(v)
    if op == "scenario" and args.name:
        # a file that exists here travels as points (the station reads no file named by a
        # remote caller); any other name is looked up in the station's scenario directory
        p = Path(args.name)
        if args.name != "paper" and (p.suffix in (".csv", ".toml", ".txt") or p.is_file()):
            from groundstation.references import Scenario
            from groundstation.scenarios import MAX_INLINE_POINTS, scenario_points

            sc = Scenario.from_file(p)
            if len(sc.points) > MAX_INLINE_POINTS:
                raise ConfigError("scenario", f"{p}: {len(sc.points)} points; a request carries at most "
                                  f"{MAX_INLINE_POINTS} (put the file in the station's scenario_dir "
                                  "and give its name)")
            out.update(scenario_points(sc))
        else:
            out["name"] = args.name
    return out


PROBE = 1.5
"""Seconds the CLI looks for a ground station before it says none is running."""


def _stations(session: Any, prefix: str, deadline: float) -> set[str]:
    """Drone ids served by the ground stations reachable through ``session`` (their
    liveliness tokens ``<prefix>/<id>/alive/ground``), looking until ``deadline``."""
    served: set[str] = set()
    while True:
        for rep in session.liveliness().get(f"{prefix}/*/alive/ground", timeout=0.3):
            if rep.ok is not None:
                served.add(str(rep.ok.key_expr).split("/")[-3])
        if served or time.monotonic() >= deadline:
            return served
        time.sleep(0.05)


def request(
    drone: str,
    op: str,
    op_args: dict[str, Any],
    *,
    cfg: StationConfig,
    connect: list[str],
    timeout: float = 5.0,
    session: Any = None,
) -> tuple[int, Any]:
    """Send one request; (exit code, OperatorReply or error text).

    First contact comes first: a station must be reachable (rc 3 within ``PROBE`` s) and
    serve ``drone`` (rc 2 with the ids it serves) before the key is even looked up."""
    import zenoh

    from protocol.auth import OperatorCodec
    from protocol.keys import KeySpace
    from protocol.messages import OperatorReply, OperatorRequest
    from protocol.wire import decode_message
    from protocol.zenoh_transport import encoding_of, open_session

    ks = KeySpace(drone)
    own = session is None
    if own:
        try:
            session = open_session(connect=connect, mode=cfg.zenoh_mode, config_file=cfg.zenoh_config or None)
        except ConfigError as exc:
            if cfg.zenoh_mode == "client" and "cannot open" in str(exc):  # nothing to connect to
                return EXIT_UNREACHABLE, (f"no zenoh router reachable at {', '.join(connect)} (client mode): "
                                          "start one with `groundstation router`")
            raise
    try:
        t0 = time.monotonic()
        served = _stations(session, ks.prefix, t0 + min(PROBE, timeout))
        if not served:
            return EXIT_UNREACHABLE, (
                f"no ground station running at {', '.join(connect)} (nothing answered within "
                f"{min(PROBE, timeout):g} s): start one with `groundstation run`"
            )
        if drone not in served:
            return EXIT_USAGE, (
                f"no ground station serves drone {drone!r}; the reachable ones serve: {', '.join(sorted(served))}"
            )
        dcfg = cfg.drones.get(drone)
        if dcfg is None:
            from groundstation.config import DroneConfig

            dcfg = DroneConfig(id=drone)
        key = resolve_key(dcfg)
        codec = OperatorCodec(drone, key)

        def ask(op_: str, args: dict[str, Any], bind: int = 0, expires: float = math.inf) -> list[Any]:
            seq = next_operator_seq(seq_file(drone), time.time())
            payload = codec.encode(OperatorRequest(seq, time.monotonic(), op_, args, bind, expires))
            out = []
            left = max(0.5, t0 + timeout - time.monotonic())
            for rep in session.get(ks.ctl, payload=payload, timeout=left, target=zenoh.QueryTarget.ALL,
                                   encoding=encoding_of("OperatorRequest")):
                if rep.ok is None:
                    continue
                try:
                    out.append(decode_message(OperatorReply, rep.ok.payload.to_bytes()))
                except Exception:  # noqa: BLE001 - a bad reply is just ignored
                    continue
            return out

        replies = ask("status", {})  # unbound: tells the station's epoch and clock
        if op != "status":
            # issue 12: bind the request to the active station's epoch, expiring on its clock
            # (the status reply is not authenticated: a forged one only gets this request refused)
            live = [r for r in replies if r.ok and isinstance(r.data.get("epoch"), int)
                    and isinstance(r.data.get("now"), (int, float))]
            live.sort(key=lambda r: (r.data.get("role") == "standby", -int(r.data["epoch"])))
            if live:
                from protocol.auth import REQUEST_TTL

                st = live[0].data
                replies = ask(op, op_args, int(st["epoch"]), float(st["now"]) + REQUEST_TTL)
            elif not [r for r in replies if not r.ok]:  # no usable status: unbound (refused, says why)
                replies = ask(op, op_args)
        if not replies:
            return EXIT_UNREACHABLE, f"no reply from the ground station for drone {drone} within {timeout:g} s"
        # prefer the reply of a station that serves this drone
        replies.sort(key=lambda r: (r.data.get("code") == "unknown_drone", not r.ok))
        r = replies[0]
        code = r.data.get("code")
        if r.ok:
            return EXIT_OK, r
        return (EXIT_USAGE if code == "bad_request" else EXIT_REFUSED), r
    finally:
        if own:
            session.close()


TAKEOFF_WAIT = 17.0
"""Seconds ``takeoff`` waits for the station to confirm (its take-off timeout is 15 s)."""


def wait_airborne(drone: str, *, cfg: StationConfig, connect: list[str], timeout: float,
                  wait: float = TAKEOFF_WAIT, say: Any = None) -> tuple[int, str]:
    """After an accepted take-off: poll ``status`` until the station confirms the drone is
    airborne (rc 0) or says the take-off failed (rc 1, with the station's reason)."""
    from protocol.zenoh_transport import open_session

    session = open_session(connect=connect, mode=cfg.zenoh_mode, config_file=cfg.zenoh_config or None)
    try:
        deadline = time.monotonic() + wait
        while time.monotonic() < deadline:
            code, r = request(drone, "status", {}, cfg=cfg, connect=connect, timeout=timeout, session=session)
            if code == EXIT_OK:
                d = r.data
                mode = d.get("mode")
                if mode == "flight":
                    return EXIT_OK, f"airborne at z = {d.get('z')} m ({d.get('reason')})"
                if mode != "takeoff":
                    why = d.get("failure") or d.get("reason") or mode
                    return EXIT_REFUSED, f"{why} (station now {mode})"
                if say is not None:
                    say(f"drone {drone}: taking off... (drone reports {d.get('drone_mode')}, z = {d.get('z')} m)")
            time.sleep(0.5)
        return EXIT_REFUSED, f"not confirmed airborne within {wait:g} s"
    finally:
        session.close()


def status_table(drone: str, data: dict[str, Any]) -> str:
    """``status`` as an aligned two-column table (keys as the JSON has them)."""
    rows = [(k, "-" if v is None else str(v)) for k, v in data.items() if k not in ("by", "code")]
    w = max((len(k) for k, _ in rows), default=0)
    return "\n".join([f"drone {drone}"] + [f"  {k:<{w}}  {v}" for k, v in rows])


def run(args: argparse.Namespace) -> int:
    try:
        op_args = build_args(args)
        cfg = load(args.config).with_session(args.mode, args.zenoh_config)
        if not (isinstance(args.timeout, float) and math.isfinite(args.timeout) and args.timeout > 0):
            raise ConfigError("--timeout", "must be a positive number of s")
    except ConfigError as exc:
        print(f"groundstation {args._op}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    connect = args.connect or client_endpoints(cfg)
    try:
        code, r = request(args.drone, args._op, op_args, cfg=cfg, connect=connect, timeout=args.timeout)
    except ConfigError as exc:
        print(f"groundstation {args._op}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(r, str):
        print(f"groundstation {args._op}: {r}", file=sys.stderr)
        return code
    data = dict(r.data)
    if args.json:
        print(json.dumps({"ok": r.ok, "message": r.message, "data": data}))
    elif r.ok:
        if args._op == "status":
            print(status_table(args.drone, data))
        else:
            print(f"drone {args.drone}: {args._op}: {r.message}")
    else:
        print(f"drone {args.drone}: {args._op}: REFUSED: {r.message}", file=sys.stderr)
    if code == EXIT_OK and args._op == "takeoff" and not args.no_wait:
        code, msg = wait_airborne(args.drone, cfg=cfg, connect=connect, timeout=args.timeout,
                                  say=None if args.json else lambda m: print(m, file=sys.stderr))
        if code == EXIT_OK:
            print(f"drone {args.drone}: {msg}")
        else:
            print(f"drone {args.drone}: take-off FAILED: {msg}", file=sys.stderr)
    return code
