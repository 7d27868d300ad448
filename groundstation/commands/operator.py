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
import re
import sys
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from groundstation.config import DEFAULT_LISTEN, StationConfig, client_endpoints, load, resolve_key
from mambo.cli_util import (
    add_zenoh_session,
    checked,
    endpoint,
    existing_file,
    float_in,
    non_negative_int,
    positive_float,
)
from mambo.errors import ConfigError
from protocol.ids import check_drone_id
from protocol.keys import FLEET_MAX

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
        "groundstation takeoff --drone 1 --z 0.8 --no-wait\n"
        "groundstation takeoff --config station.toml --drone all",
    ),
    "land": (
        "Ask the running daemon to land a drone: it holds x, y and descends; returns once the\n"
        "station accepted (follow it with 'groundstation status' or 'telemetry').",
        "groundstation land --drone 1\n"
        "groundstation land --config station.toml --drone fc-000..fc-004,fc-007",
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
        "groundstation scenario --drone 1 deploy/scenario-paper.toml\n"
        "groundstation scenario --config station.toml --drone all 'plans/{id}.toml'",
    ),
    "estop": (
        "Emergency stop: the station sends ESTOP and the drone cuts its motors at once (it\n"
        "falls). Use 'land' unless that is what you want.",
        "groundstation estop --drone 1\n"
        "groundstation estop --config station.toml --drone all",
    ),
    "status": (
        "Query the daemon for a drone's state: station and drone mode, mocap tier, age and\n"
        "rate, references, rejected input, health warnings, link statistics, loop timing.",
        "groundstation status --drone 1\n"
        "groundstation status --drone 1 --json\n"
        "groundstation status --config station.toml --drone all   # the fleet view (groundstation fleet)",
    ),
    "reset": (
        "Acknowledge a crash: after one the station refuses take-off until this is sent.",
        "groundstation reset --drone 1",
    ),
    "fleet": (
        "The fleet view: one row per drone (station mode, drone mode, mocap tier, position\n"
        "error, link loss, station lateness, alarms), the worst first. The same as\n"
        "'groundstation status --drone all'; --drone narrows it to a list.",
        "groundstation fleet --config station.toml\n"
        "groundstation fleet --config station.toml --watch 1\n"
        "groundstation fleet --config station.toml --drone fc-000..fc-009 --json",
    ),
}

MANY = """\
several drones (--drone all, --drone 1,2,5, --drone fc-000..fc-009): the request goes to each
drone at once (one line per drone; the worst exit code wins: 3 > 2 > 1 > 0), within --timeout
overall (take-off: then up to the take-off wait); goto is refused for several (one target
would put them on one point), a scenario must name one per drone with {id}."""


drone_id = checked(check_drone_id, "drone_id")
"""``type=`` of a single drone id: the one drone-id rule (:func:`protocol.ids.check_drone_id`)."""

ALL = "all"
"""``--drone all``: every drone the reachable ground stations serve."""


@dataclass(frozen=True, slots=True)
class Selection:
    """The drones ``--drone`` names: ``ids`` in the order given (no duplicates), or
    ``every`` drone the reachable stations serve (``--drone all``)."""

    ids: tuple[str, ...] = ()
    every: bool = False

    @property
    def single(self) -> str | None:
        """The one drone named, if exactly one was (the single-drone output)."""
        return self.ids[0] if not self.every and len(self.ids) == 1 else None

    def __str__(self) -> str:
        return ALL if self.every else ",".join(self.ids)


_RANGE_END = re.compile(r"(.*?)(\d+)")


def _expand(a: str, b: str) -> list[str]:
    """``fc-000..fc-009`` -> the ten ids (same prefix, numbers ascending, the width of
    ``a``'s digits kept)."""
    ma, mb = _RANGE_END.fullmatch(a), _RANGE_END.fullmatch(b)
    if ma is None or mb is None or ma.group(1) != mb.group(1):
        raise ConfigError("drone", f"range {a}..{b}: both ends must be the same prefix followed by a "
                          "number (e.g. fc-000..fc-009)")
    lo, hi = int(ma.group(2)), int(mb.group(2))
    if lo > hi:
        raise ConfigError("drone", f"range {a}..{b} is empty (its first number is the larger)")
    if hi - lo + 1 > FLEET_MAX:
        raise ConfigError("drone", f"range {a}..{b} names {hi - lo + 1} drones (at most {FLEET_MAX})")
    width = len(ma.group(2))
    return [check_drone_id(f"{ma.group(1)}{i:0{width}d}", "drone") for i in range(lo, hi + 1)]


def parse_selection(text: str) -> Selection:
    """``--drone``: one id, ``all``, a comma-separated list of ids and ranges
    ``<prefix><n>..<prefix><m>`` (``1,2,5``, ``fc-000..fc-004,fc-007``); ConfigError naming
    what is wrong otherwise."""
    if text == ALL:
        return Selection(every=True)
    ids: list[str] = []
    for item in text.split(","):
        if item == ALL:
            raise ConfigError("drone", f"{text!r}: 'all' cannot be combined with other ids")
        if not item:
            raise ConfigError("drone", f"{text!r}: an empty id between commas")
        if ".." in item:
            a, _, b = item.partition("..")
            ids += _expand(check_drone_id(a, "drone"), check_drone_id(b, "drone"))
        else:
            ids.append(check_drone_id(item, "drone"))
    unique = tuple(dict.fromkeys(ids))
    if len(unique) > FLEET_MAX:
        raise ConfigError("drone", f"{len(unique)} drones named (at most {FLEET_MAX})")
    return Selection(unique)


drone_selection = checked(parse_selection, "drone_selection")
"""``type=`` of ``--drone``: :func:`parse_selection`."""

coordinate = float_in(-COORD_MAX, COORD_MAX)
"""``type=`` of ``--x/--y/--z``: a finite number of m, |v| <= COORD_MAX."""


def configure(parser: argparse.ArgumentParser, name: str) -> None:
    desc, examples = HELP.get(name, ("", ""))
    parser.description = desc or parser.description
    parser.epilog = ("examples:\n" + "".join(f"  {e}\n" for e in examples.splitlines()) + "\n" + EXIT_CODES
                     + "\n" + MANY)
    fleet = name == "fleet"
    parser.add_argument("--drone", default=Selection(every=True) if fleet else Selection(("1",)),
                        metavar="ID|all|LIST", type=drone_selection,
                        help="drone id (1 to 32 characters of A-Z a-z 0-9 _ -), 'all' (every drone the "
                        "reachable stations serve) or a list of ids and ranges: 1,2,5 or fc-000..fc-009 "
                        "(several: one line per drone, the worst outcome is the exit code; default: "
                        + ("all)" if fleet else "1)"))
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
    if name in ("status", "fleet"):
        parser.add_argument("--per-drone", action="store_true",
                            help="several drones: one status request per drone (default: one fleet_status "
                            "request per station, per-drone polls only against a station without it)")
        parser.add_argument("--watch", type=positive_float, default=None, metavar="S",
                            help="refresh the fleet view every S s until ^C or --count (default: once)")
        parser.add_argument("--count", type=non_negative_int, default=0, metavar="N",
                            help="with --watch: stop after N views (default: 0, until ^C)")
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
            "of a file in the station's scenario_dir; for several drones it must contain {id}, "
            "replaced by each drone's id (one scenario per drone: plans/{id}.toml)"
        )
    parser.set_defaults(_op="status" if fleet else name, _fleet=fleet)


def _check_coord(name: str, v: float | None) -> None:
    if v is None:
        return
    if not math.isfinite(v):
        raise ConfigError(f"--{name}", f"must be a finite number of m, got {v}")
    if abs(v) > COORD_MAX:
        raise ConfigError(f"--{name}", f"{v:g} m is absurd (|{name}| <= {COORD_MAX:g} m)")


def check_several(args: argparse.Namespace) -> None:
    """Refuse, before anything is sent, what makes no sense for several drones."""
    sel: Selection = args.drone
    if sel.single is not None:
        return
    n = "all drones" if sel.every else f"{len(sel.ids)} drones"
    if args._op == "goto":
        raise ConfigError("--drone", f"one go-to target for {n} would send them all to the same point: "
                          "give one drone per goto")
    if args._op == "scenario" and "{id}" not in (args.name or ""):
        raise ConfigError("--drone", f"one scenario for {n} would fly them all on the same absolute "
                          "points: name one per drone with {id} (e.g. plans/{id}.toml)")


def build_args(args: argparse.Namespace, drone: str | None = None) -> dict[str, Any]:
    """The request's arguments; ``drone``: the drone they are for (replaces ``{id}`` in a
    scenario name)."""
    op = args._op
    out: dict[str, Any] = {}
    if op in ("goto", "takeoff"):
        for k in ("x", "y", "z"):
            v = getattr(args, k, None)
            _check_coord(k, v)
            if v is not None:
                out[k] = float(v)
    name = args.name if op == "scenario" else None
    if name and drone is not None:
        name = name.replace("{id}", drone)
    if name:
        # a file that exists here travels as points (the station reads no file named by a
        # remote caller); any other name is looked up in the station's scenario directory
        p = Path(name)
        if name != "paper" and (p.suffix in (".csv", ".toml", ".txt") or p.is_file()):
            from groundstation.references import Scenario
            from groundstation.scenarios import MAX_INLINE_POINTS, scenario_points

            sc = Scenario.from_file(p)
            if len(sc.points) > MAX_INLINE_POINTS:
                raise ConfigError("scenario", f"{p}: {len(sc.points)} points; a request carries at most "
                                  f"{MAX_INLINE_POINTS} (put the file in the station's scenario_dir "
                                  "and give its name)")
            out.update(scenario_points(sc))
        else:
            out["name"] = name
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
    served: set[str] | None = None,
    deadline: float | None = None,
    sign: Callable[[Any], Any] | None = None,
    binding: dict[str, tuple[int, float, float]] | None = None,
) -> tuple[int, Any]:
    """Send one request; (exit code, OperatorReply or error text).

    First contact comes first: a station must be reachable (rc 3 within ``PROBE`` s) and
    serve ``drone`` (rc 2 with the ids it serves) before the key is even looked up.
    ``served``: the drone ids already found served (a fan-out probes once for all);
    ``deadline``: a ``time.monotonic()`` instant after which no reply is awaited (a fan-out's
    shared bound; default: ``timeout`` s from now). ``sign``: applied to the request
    before it is authenticated (a formation's per-drone tags); ``binding``: a cache (drone
    id -> the station's epoch, its clock and ours when it said so) filled by the ``status``
    that binds a request, used to bind the next one without asking again (a watched fleet
    view: one request per refresh); a refusal as bound to another instance or expired
    drops it and asks again."""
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
        end = t0 + timeout if deadline is None else deadline
        if served is None:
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
            req = OperatorRequest(seq, time.monotonic(), op_, args, bind, expires)
            if sign is not None and op_ != "status":
                req = sign(req)
            payload = codec.encode(req)
            out = []
            left = max(0.5 if deadline is None else 0.05, end - time.monotonic())
            for rep in session.get(ks.ctl, payload=payload, timeout=left, target=zenoh.QueryTarget.ALL,
                                   encoding=encoding_of("OperatorRequest")):
                if rep.ok is None:
                    continue
                try:
                    out.append(decode_message(OperatorReply, rep.ok.payload.to_bytes()))
                except Exception:  # noqa: BLE001 - a bad reply is just ignored
                    continue
            return out

        from protocol.auth import REQUEST_TTL

        replies: list[Any] = []
        cached = binding.get(drone) if binding is not None and op != "status" else None
        if cached is not None:  # bound as the last status said, its clock carried on by ours
            ep, st_now, ours = cached
            replies = ask(op, op_args, ep, st_now + (time.monotonic() - ours) + REQUEST_TTL)
            if not any(r.ok for r in replies) and (
                    not replies or any(r.data.get("code") in ("other_instance", "expired") for r in replies)):
                assert binding is not None
                binding.pop(drone, None)  # a restarted station, a stale clock: ask again
                cached = None
        if cached is None:
            t_ask = time.monotonic()
            replies = ask("status", {})  # unbound: tells the station's epoch and clock
            if op != "status":
                # issue 12: bind the request to the active station's epoch, expiring on its clock
                # (the status reply is not authenticated: a forged one only gets this request refused)
                live = [r for r in replies if r.ok and isinstance(r.data.get("epoch"), int)
                        and isinstance(r.data.get("now"), (int, float))]
                live.sort(key=lambda r: (r.data.get("role") == "standby", -int(r.data["epoch"])))
                if live:
                    st = live[0].data
                    if binding is not None:
                        binding[drone] = (int(st["epoch"]), float(st["now"]), t_ask)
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


def airborne(data: dict[str, Any]) -> tuple[int, str] | None:
    """From a status reply after an accepted take-off: (rc 0, how) once the station confirms
    the drone airborne, (rc 1, the station's reason) once it says the take-off failed, None
    while it is still taking off."""
    mode = data.get("mode")
    if mode == "flight":
        return EXIT_OK, f"airborne at z = {data.get('z')} m ({data.get('reason')})"
    if mode != "takeoff":
        why = data.get("failure") or data.get("reason") or mode
        return EXIT_REFUSED, f"{why} (station now {mode})"
    return None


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
                done = airborne(r.data)
                if done is not None:
                    return done
                if say is not None:
                    d = r.data
                    say(f"drone {drone}: taking off... (drone reports {d.get('drone_mode')}, z = {d.get('z')} m)")
            time.sleep(0.5)
        return EXIT_REFUSED, f"not confirmed airborne within {wait:g} s"
    finally:
        session.close()


# -- several drones at once ---------------------------------------------------------------------

WORKERS = 16
"""Requests in flight at once in a fan-out (each is a few ms on loopback)."""


def fan_out(ids: list[str], op: str, op_args: dict[str, dict[str, Any]], *, cfg: StationConfig,
            connect: list[str], session: Any, served: set[str], timeout: float) -> dict[str, tuple[int, Any]]:
    """One request per drone, ``WORKERS`` at a time on one zenoh session, all bounded by
    ``timeout`` s from now; drone id -> (exit code, OperatorReply or error text), in the
    order of ``ids``. ``op_args``: each drone's arguments."""
    deadline = time.monotonic() + timeout
    out: dict[str, tuple[int, Any]] = {}

    def one(did: str) -> tuple[int, Any]:
        if time.monotonic() >= deadline:
            return EXIT_UNREACHABLE, f"no reply from the ground station for drone {did} within {timeout:g} s"
        try:
            return request(did, op, op_args[did], cfg=cfg, connect=connect, timeout=timeout, session=session,
                           served=served, deadline=deadline)
        except ConfigError as exc:  # e.g. its key file unreadable: this drone's line only
            return EXIT_USAGE, f"error: {exc}"

    with ThreadPoolExecutor(max_workers=max(1, min(WORKERS, len(ids)))) as ex:
        for did, res in zip(ids, ex.map(one, ids), strict=True):
            out[did] = res
    return out


def wait_airborne_many(ids: list[str], *, cfg: StationConfig, connect: list[str], session: Any,
                       served: set[str], timeout: float, wait: float = TAKEOFF_WAIT) -> dict[str, tuple[int, str]]:
    """:func:`wait_airborne` for several drones: their status polled together every 0.5 s
    until each is confirmed airborne or failed, or ``wait`` s passed."""
    deadline = time.monotonic() + wait
    pending = list(ids)
    out: dict[str, tuple[int, str]] = {}
    while pending and time.monotonic() < deadline:
        got = fan_out(pending, "status", {d: {} for d in pending}, cfg=cfg, connect=connect, session=session,
                      served=served, timeout=min(timeout, max(0.5, deadline - time.monotonic())))
        for did, (code, r) in got.items():
            done = airborne(r.data) if code == EXIT_OK else None
            if done is not None:
                out[did] = done
        pending = [d for d in pending if d not in out]
        if pending:
            time.sleep(0.5)
    for did in pending:
        out[did] = (EXIT_REFUSED, f"not confirmed airborne within {wait:g} s")
    return {d: out[d] for d in ids}


def _line(did: str, op: str, code: int, r: Any) -> tuple[bool, str]:
    """(to stdout?, the one line) of one drone's outcome."""
    if isinstance(r, str):
        return False, f"drone {did}: {op}: FAILED: {r}"
    if r.ok:
        return True, f"drone {did}: {op}: {r.message}"
    return False, f"drone {did}: {op}: REFUSED: {r.message}"


def _as_json(did: str, code: int, r: Any) -> dict[str, Any]:
    if isinstance(r, str):
        return {"drone": did, "rc": code, "ok": False, "message": r, "data": {}}
    return {"drone": did, "rc": code, "ok": bool(r.ok), "message": r.message, "data": dict(r.data)}


def _fleet_view(ids: list[str], got: dict[str, tuple[int, Any]], as_json: bool) -> str:
    from groundstation.fleet_view import fleet_rows, render, summary

    replies = {d: (dict(r.data) if not isinstance(r, str) and r.ok
                   else r if isinstance(r, str) else f"REFUSED: {r.message}") for d, (_c, r) in got.items()}
    rows = fleet_rows(replies)
    if not as_json:
        return render(rows)
    return json.dumps({"ok": all(c == EXIT_OK for c, _ in got.values()), "summary": summary(rows),
                       "drones": [dict(_as_json(rw.drone, *got[rw.drone]), row=rw.as_dict()) for rw in rows]})


@dataclass(frozen=True, slots=True)
class _Row:
    """A drone's row of a ``fleet_status`` reply (a reply-like outcome for the view)."""

    data: dict[str, Any]
    message: str = "ok"
    ok: bool = True


def poll_fleet(ids: list[str], ask_fleet: Callable[[str, int], tuple[int, Any]],
               ask_each: Callable[[list[str]], dict[str, tuple[int, Any]]]) -> dict[str, tuple[int, Any]]:
    """The fleet view's statuses of ``ids``: one ``fleet_status`` request (and its pages)
    per station, through the first drone not yet covered (``ask_fleet(via, offset)``: exit
    code, reply); the drones it did not cover, and all of them from the first station that
    refuses the op (an older station: 'unsupported', or a malformed request), or a reply that
    does not unpack, by per-drone ``status`` polls (``ask_each``). Drone id -> (exit code,
    reply-like), in the order of ``ids``."""
    from groundstation.fleet_ops import unpack_status

    got: dict[str, tuple[int, Any]] = {}
    pending = list(ids)
    while pending:
        via = pending[0]
        rows: dict[str, dict[str, Any]] = {}
        off: Any = 0
        ok = True
        while isinstance(off, int):
            code, r = ask_fleet(via, off)
            if code != EXIT_OK or isinstance(r, str):
                ok = False
                break
            try:
                rows.update(unpack_status(r.data))
            except ConfigError:
                ok = False
                break
            nxt = r.data.get("next")
            off = nxt if isinstance(nxt, int) and nxt > off else None
        if not ok or via not in rows:
            break
        for d in pending:
            if d in rows:
                got[d] = (EXIT_OK, _Row(rows[d]))
        pending = [d for d in pending if d not in got]
    if pending:
        got.update(ask_each(pending))
    return {d: got[d] for d in ids}


def run_many(args: argparse.Namespace, cfg: StationConfig, connect: list[str]) -> int:
    """``--drone all`` / a list: the fan-out, one line per drone, the worst exit code."""
    from protocol.keys import KeySpace
    from protocol.zenoh_transport import open_session

    op, sel = args._op, args.drone
    cmd = "fleet" if args._fleet else op
    try:
        session = open_session(connect=connect, mode=cfg.zenoh_mode, config_file=cfg.zenoh_config or None)
    except ConfigError as exc:
        if cfg.zenoh_mode == "client" and "cannot open" in str(exc):
            print(f"groundstation {cmd}: no zenoh router reachable at {', '.join(connect)} (client mode): "
                  "start one with `groundstation router`", file=sys.stderr)
            return EXIT_UNREACHABLE
        raise
    try:
        probe = min(PROBE, args.timeout)
        served = _stations(session, KeySpace("x").prefix, time.monotonic() + probe)
        if not served:
            print(f"groundstation {cmd}: no ground station running at {', '.join(connect)} (nothing answered "
                  f"within {probe:g} s): start one with `groundstation run`", file=sys.stderr)
            return EXIT_UNREACHABLE
        ids = sorted(served) if sel.every else list(sel.ids)
        per: dict[str, dict[str, Any]] = {}
        early: dict[str, tuple[int, Any]] = {}
        for did in ids:
            if did not in served:
                early[did] = (EXIT_USAGE, f"no ground station serves drone {did!r}; the reachable ones serve: "
                              f"{', '.join(sorted(served))}")
                continue
            try:
                per[did] = build_args(args, did)
            except ConfigError as exc:
                early[did] = (EXIT_USAGE, f"error: {exc}")
        shown = 0
        binding: dict[str, tuple[int, float, float]] = {}
        while True:
            asked = [d for d in ids if d in per]
            if op == "status" and not getattr(args, "per_drone", False):
                # the fleet view: one fleet_status per station and refresh (per-drone polls
                # against a station that does not have it)
                deadline = time.monotonic() + args.timeout

                def ask_fleet(via: str, off: int, dl: float = deadline) -> tuple[int, Any]:
                    return request(via, "fleet_status", {"offset": off} if off else {}, cfg=cfg, connect=connect,
                                   timeout=args.timeout, session=session, served=served, deadline=dl,
                                   binding=binding)

                def ask_each(rest: list[str], dl: float = deadline) -> dict[str, tuple[int, Any]]:
                    return fan_out(rest, "status", per, cfg=cfg, connect=connect, session=session,
                                   served=served, timeout=max(0.5, dl - time.monotonic()))

                got = poll_fleet(asked, ask_fleet, ask_each) if asked else {}
            else:
                got = fan_out(asked, op, per, cfg=cfg, connect=connect, session=session,
                              served=served, timeout=args.timeout)
            got = {d: early[d] if d in early else got[d] for d in ids}
            if op != "status":
                break
            text = _fleet_view(ids, got, args.json)
            if args.watch is None:
                print(text)
                break
            if sys.stdout.isatty() and not args.json:
                text = "\x1b[H\x1b[2J" + text  # home, clear: the view refreshes in place
            print(text, flush=True)
            shown += 1
            if args.count and shown >= args.count:
                break
            try:
                time.sleep(args.watch)
            except KeyboardInterrupt:
                break
        if op == "takeoff" and not args.no_wait:
            flying = [d for d in ids if got[d][0] == EXIT_OK]
            done = wait_airborne_many(flying, cfg=cfg, connect=connect, session=session, served=served,
                                      timeout=args.timeout)
            for did, (code, msg) in done.items():
                got[did] = (code, _Confirmed(msg) if code == EXIT_OK else f"not airborne: {msg}")
    finally:
        session.close()
    if op != "status":
        if args.json:
            print(json.dumps({"ok": all(c == EXIT_OK for c, _ in got.values()),
                              "drones": [_as_json(d, *got[d]) for d in ids]}))
        else:
            for did in ids:
                code, r = got[did]
                to_out, text = _line(did, op, code, r)
                print(text, file=sys.stdout if to_out else sys.stderr)
    bad = [d for d in ids if got[d][0] != EXIT_OK]
    if bad and not args.json:
        print(f"groundstation {cmd}: {len(bad)} of {len(ids)} drones failed: {', '.join(bad)}", file=sys.stderr)
    return max((got[d][0] for d in ids), default=EXIT_OK)


@dataclass(frozen=True, slots=True)
class _Confirmed:
    """A take-off the station confirmed (a reply-like outcome for :func:`_line`)."""

    message: str
    ok: bool = True

    @property
    def data(self) -> dict[str, Any]:
        return {}


def status_table(drone: str, data: dict[str, Any]) -> str:
    """``status`` as an aligned two-column table (keys as the JSON has them)."""
    rows = [(k, "-" if v is None else str(v)) for k, v in data.items() if k not in ("by", "code")]
    w = max((len(k) for k, _ in rows), default=0)
    return "\n".join([f"drone {drone}"] + [f"  {k:<{w}}  {v}" for k, v in rows])


def run(args: argparse.Namespace) -> int:
    # several drones, the fleet command, or a watched status: the fan-out and the fleet view
    many = args.drone.single is None or args._fleet or getattr(args, "watch", None) is not None
    try:
        check_several(args)
        op_args = {} if many else build_args(args)
        cfg = load(args.config).with_session(args.mode, args.zenoh_config)
        if not (isinstance(args.timeout, float) and math.isfinite(args.timeout) and args.timeout > 0):
            raise ConfigError("--timeout", "must be a positive number of s")
    except ConfigError as exc:
        print(f"groundstation {'fleet' if args._fleet else args._op}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    connect = args.connect or client_endpoints(cfg)
    if many:
        return run_many(args, cfg, connect)
    drone = args.drone.single
    try:
        code, r = request(drone, args._op, op_args, cfg=cfg, connect=connect, timeout=args.timeout)
    except ConfigError as exc:
        print(f"groundstation {'fleet' if args._fleet else args._op}: error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    if isinstance(r, str):
        print(f"groundstation {args._op}: {r}", file=sys.stderr)
        return code
    data = dict(r.data)
    if args.json:
        print(json.dumps({"ok": r.ok, "message": r.message, "data": data}))
    elif r.ok:
        if args._op == "status":
            print(status_table(drone, data))
        else:
            print(f"drone {drone}: {args._op}: {r.message}")
    else:
        print(f"drone {drone}: {args._op}: REFUSED: {r.message}", file=sys.stderr)
    if code == EXIT_OK and args._op == "takeoff" and not args.no_wait:
        code, msg = wait_airborne(drone, cfg=cfg, connect=connect, timeout=args.timeout,
                                  say=None if args.json else lambda m: print(m, file=sys.stderr))
        if code == EXIT_OK:
            print(f"drone {drone}: {msg}")
        else:
            print(f"drone {drone}: take-off FAILED: {msg}", file=sys.stderr)
    return code
