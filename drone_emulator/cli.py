"""``drone-emulator`` command line.

    drone-emulator run [--config FILE] [--id ID] [--listen ENDPOINT]... [--connect ENDPOINT]...
                       [--seed N] [--duration S] [--natnet PORT] [--natnet-bind ADDR]
                       [--natnet-multicast [GROUP]] [--natnet-version {3.0,4.1}]
                       [--natnet-up {y,z}] [--log-level LEVEL]
    drone-emulator check [--config FILE]      validate a configuration and print it
    drone-emulator --version

A bad argument is one line on stderr naming it, exit code 2 (:mod:`mambo.cli_util`), as
for ``groundstation`` and ``mambo-lab``; so is a bad configuration (its dotted key).

The authentication key comes from ``drone.key`` / ``drone.key_file`` of the config, else the
environment (``MAMBO_DRONE_KEY_<ID>``, ``MAMBO_DRONE_KEY``, hex), else the per-user key file
``$MAMBO_KEY_DIR/drone-<id>.key`` (default ``~/.config/mambo-gs/keys``, created 0600 if
absent, the same file the ground station reads). The key is never printed.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import logging
import sys
from typing import Any

from drone_emulator.config import EmulatorConfig, defaults
from mambo.cli_util import (
    LOG_LEVELS,
    ArgumentParser,
    add_log_level,
    add_version,
    add_zenoh_session,
    checked,
    endpoint,
    existing_file,
    int_in,
    positive_float,
)
from mambo.errors import ConfigError, MamboError
from protocol.auth_keys import resolve_drone_key
from protocol.ids import check_drone_id


def resolve_key(cfg: EmulatorConfig, env: dict[str, str] | None = None) -> bytes:
    """The drone key by the one rule of :mod:`protocol.auth_keys` (the per-user key file is
    created when absent); raises ConfigError naming the source."""
    d = cfg.drone
    return resolve_drone_key(d.id, key=d.key, key_file=d.key_file, prefix="drone", env=env,
                             create=True)


def _override(option: str, build: Any) -> Any:
    """``build()``, a ConfigError re-keyed to the command-line option that caused it."""
    try:
        return build()
    except ConfigError as e:
        raise ConfigError(option, e.message) from None


def load_config(args: argparse.Namespace) -> EmulatorConfig:
    """``--config`` (default: the packaged defaults, drone_emulator/defaults.toml) with the
    command-line overrides, validated."""
    cfg = EmulatorConfig.from_toml(args.config) if args.config is not None else defaults()
    rt = cfg.runtime
    if getattr(args, "listen", None):
        rt = _override("--listen", lambda: rt.replace(listen=tuple(args.listen)))
    if getattr(args, "connect", None):
        rt = _override("--connect", lambda: rt.replace(connect=tuple(args.connect)))
    if getattr(args, "mode", None):
        rt = _override("--mode", lambda: rt.replace(zenoh_mode=args.mode))
    if getattr(args, "zenoh_config", None):
        rt = _override("--zenoh-config", lambda: rt.replace(zenoh_config=str(args.zenoh_config.resolve())))
    drone = cfg.drone
    if getattr(args, "id", None):
        drone = _override("--id", lambda: drone.replace(id=args.id))
    seed = cfg.seed
    if getattr(args, "seed", None) is not None:
        seed = _override("--seed", lambda: cfg.replace(seed=args.seed)).seed
    return cfg.replace(runtime=rt, drone=drone, seed=seed)


DESCRIPTION = """\
Emulated Parrot Mambo: nonlinear plant, imperfect sensors, onboard Kalman filter, 5 ms inner
LQR, flight modes and watchdog, over zenoh; the ground station (groundstation run) flies it."""

EPILOG = """\
examples:
  drone-emulator run                                  # drone 1, connects to tcp/127.0.0.1:7447
  drone-emulator run --config deploy/emulator.toml --id 2 --seed 7
  drone-emulator check --config deploy/emulator.toml  # validate, print the configuration

'drone-emulator COMMAND --help' describes a command and its options.
Exit codes: 0 done, 1 failed, 2 bad arguments or configuration, 130 interrupted."""

RUN_DESCRIPTION = """\
Run one emulated drone in real time: the plant and the onboard loop every 5 ms, commands in
(mambo/<id>/cmd), telemetry (50 Hz) and mocap frames (120 Hz) out, operator requests on
mambo/<id>/ctl/drone; optionally an OptiTrack NatNet server for the mocap frames.
SIGINT/SIGTERM (or --duration) stop it and print one JSON line of statistics."""

RUN_EPILOG = """\
examples:
  drone-emulator run                                  # defaults: drone 1, tcp/127.0.0.1:7447
  drone-emulator run --connect tcp/10.0.0.5:7447 --id 2 --seed 7 --duration 60
  drone-emulator run --natnet 1510 --natnet-version 4.1   # also a NatNet server (Motive's port)"""

CHECK_DESCRIPTION = """\
Validate a configuration (the packaged defaults without --config) and print it as JSON, the
key hidden; a bad file is one line naming the dotted key, exit code 2."""

CHECK_EPILOG = """\
examples:
  drone-emulator check                                # the packaged defaults
  drone-emulator check --config deploy/emulator.toml"""

CONFIG_HELP = "TOML configuration (default: the packaged defaults, like deploy/emulator.toml)"


def _add_log_level(parser: argparse.ArgumentParser) -> None:
    """``--log-level`` after the command too (``drone-emulator run --log-level WARNING``); not
    given there, the top-level one holds."""
    parser.add_argument("--log-level", type=str.upper, choices=LOG_LEVELS, default=argparse.SUPPRESS,
                        metavar="LEVEL", help=f"logging level: {', '.join(LOG_LEVELS)} (default: "
                        "the one before the command, INFO)")


def build_parser() -> argparse.ArgumentParser:
    p = ArgumentParser(prog="drone-emulator", description=DESCRIPTION, epilog=EPILOG)
    add_version(p)
    add_log_level(p)
    sub = p.add_subparsers(dest="cmd", metavar="COMMAND", required=True)
    r = sub.add_parser("run", help="run one emulated drone in real time",
                       description=RUN_DESCRIPTION, epilog=RUN_EPILOG)
    r.add_argument("--config", metavar="FILE", type=existing_file, help=CONFIG_HELP)
    r.add_argument("--id", metavar="ID", type=checked(check_drone_id, "drone_id"),
                   help="drone id, 1 to 32 characters of A-Z a-z 0-9 _ - (default: the config's "
                   "drone.id, 1)")
    r.add_argument("--listen", action="append", metavar="ENDPOINT", type=endpoint,
                   help="zenoh endpoint to listen on, e.g. udp/127.0.0.1:7447 (repeatable; "
                   "default: the config's runtime.listen, none)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT", type=endpoint,
                   help="zenoh endpoint to connect to (repeatable; default: the config's "
                   "runtime.connect, tcp/127.0.0.1:7447)")
    add_zenoh_session(r)
    r.add_argument("--seed", metavar="N", type=int_in(0, 2**63 - 1),
                   help="random seed, 0 to 2**63-1 (default: the config's seed, 0)")
    r.add_argument("--duration", metavar="S", type=positive_float,
                   help="stop after this many seconds (default: run until SIGINT/SIGTERM)")
    _add_log_level(r)
    r.add_argument("--natnet", type=int_in(0, 65535), metavar="PORT",
                   help="also serve the mocap frames as an OptiTrack NatNet server on PORT "
                        "(command port; Motive's is 1510; 0: any free port; default: off)")
    r.add_argument("--natnet-bind", metavar="ADDR", default="127.0.0.1",
                   help="NatNet server address (Motive's Local Interface)")
    r.add_argument("--natnet-multicast", nargs="?", const="239.255.42.99", metavar="GROUP",
                   help="stream NatNet frames by multicast to GROUP (239.255.42.99 when GROUP is "
                        "omitted, data port 1511) instead of unicast to each client (default: "
                        "unicast)")
    r.add_argument("--natnet-version", choices=["3.0", "4.1"], default="3.0",
                   help="NatNet stream version (frame layout) announced")
    r.add_argument("--natnet-up", choices=["y", "z"], default="z",
                   help="up axis of the NatNet stream: z = the project frame, y = Motive's usual "
                        "setting")
    r.add_argument("--realtime", action="store_true",
                   help="real-time scheduling at start-up as in the config's [realtime] section "
                        "(SCHED_FIFO, memory locked; mambo.rt); what the host refuses is logged in "
                        "one line and the emulator runs on (default: the config's realtime.enabled, off)")
    r.add_argument("--fleet", type=int_in(1, 1000), metavar="N",
                   help="emulate N drones in this process (drone_emulator.fleet_runtime): ids "
                        "<id>-000 .. <id>-<N-1>, homes on a grid around plant.x0/y0 (default: one "
                        "drone)")
    r.add_argument("--fleet-spacing", type=positive_float, default=1.0, metavar="M",
                   help="grid spacing of the fleet's home positions (m)")
    r.add_argument("--fleet-key-file", type=existing_file, metavar="FILE",
                   help="hex fleet key; each member's key is derived from it "
                        "(fleet_runtime.member_key; default: the config's drone.key / key_file "
                        "as the fleet key, else each member's own key by the usual rule)")
    c = sub.add_parser("check", help="validate a configuration and print it as JSON",
                       description=CHECK_DESCRIPTION, epilog=CHECK_EPILOG)
    c.add_argument("--config", metavar="FILE", type=existing_file, help=CONFIG_HELP)
    _add_log_level(c)
    return p


def main(argv: list[str] | None = None) -> int:
    """Exit codes: 0 done, 1 failed, 2 bad arguments or configuration (one line on stderr
    naming the argument or the dotted key), 130 interrupted."""
    try:
        args = build_parser().parse_args(argv)
    except SystemExit as exc:  # a usage error (its one line is printed), --help, --version
        return exc.code if isinstance(exc.code, int) else 2 if exc.code else 0
    logging.basicConfig(level=getattr(logging, args.log_level, logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    prog = f"drone-emulator {args.cmd}"
    try:
        cfg = load_config(args)
        if args.cmd == "check":
            d = cfg.model_dump(mode="json")
            d["drone"]["key"] = "***" if d["drone"]["key"] else ""
            print(json.dumps(d, indent=1, default=str))
            return 0
        from drone_emulator import kernels

        kernels.warm_up()  # compile (once per checkout, ~10 s) or load the kernels before the 5 ms loop
        natnet_options = {"bind": args.natnet_bind, "version": args.natnet_version,
                          "up": args.natnet_up}
        if args.natnet_multicast:
            natnet_options["multicast"] = args.natnet_multicast
        if getattr(args, "fleet", None):
            return _run_fleet(cfg, args, natnet_options)
        key = resolve_key(cfg)
        from drone_emulator.runtime import EmulatorRuntime
        from mambo.rt import start as start_realtime

        start_realtime(cfg.realtime, args.realtime)  # before the zenoh session: its threads inherit
        rt = EmulatorRuntime(cfg, key, natnet=args.natnet, natnet_options=natnet_options)
        stats = asyncio.run(rt.run(args.duration))
        print(json.dumps({"ticks": stats.ticks, "overruns": stats.overruns,
                          "skipped_ticks": stats.skipped_ticks,
                          "max_late_ms": round(stats.max_late_ms, 3),
                          "mean_late_ms": round(stats.mean_late_ms, 3),
                          "commands_in": stats.commands_in,
                          "commands_rejected": rt.drone.rejected,
                          "commands_dropped": stats.commands_dropped,
                          "commands_oversize": stats.commands_oversize,
                          "operator_in": stats.operator_in,
                          "operator_rejected": stats.operator_rejected,
                          "telemetry_out": stats.telemetry_out, "mocap_out": stats.mocap_out,
                          "publish_errors": stats.publish_errors,
                          "tick_errors": stats.tick_errors,
                          "mode": rt.drone.mode}), flush=True)
        return 0
    except ConfigError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 2
    except MamboError as e:
        print(f"{prog}: error: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


def _run_fleet(cfg: EmulatorConfig, args: argparse.Namespace, natnet_options: dict[str, str]) -> int:
    """``run --fleet N``: the fleet shell (``--natnet PORT``: one NatNet server streaming
    every member as a rigid body); one JSON line of statistics at the end."""
    from drone_emulator.fleet_runtime import FleetRuntime, read_fleet_key
    from mambo.rt import start as start_realtime

    fleet_key = read_fleet_key(args.fleet_key_file) if args.fleet_key_file else None
    start_realtime(cfg.realtime, args.realtime)
    rt = FleetRuntime(cfg, args.fleet, fleet_key=fleet_key, spacing=args.fleet_spacing,
                      natnet=args.natnet, natnet_options=natnet_options)
    stats = asyncio.run(rt.run(args.duration))
    modes: dict[str, int] = {}
    for d in rt.drones:
        modes[d.mode] = modes.get(d.mode, 0) + 1
    print(json.dumps({"fleet": len(rt.drones), "ticks": stats.ticks, "overruns": stats.overruns,
                      "skipped_ticks": stats.skipped_ticks,
                      "max_late_ms": round(stats.max_late_ms, 3),
                      "mean_late_ms": round(stats.mean_late_ms, 3),
                      "commands_in": stats.commands_in,
                      "commands_rejected": sum(d.rejected for d in rt.drones),
                      "commands_dropped": stats.commands_dropped,
                      "commands_oversize": stats.commands_oversize,
                      "unknown_in": stats.extra.get("unknown_in", 0),
                      "operator_in": stats.operator_in,
                      "operator_rejected": stats.operator_rejected,
                      "telemetry_out": stats.telemetry_out, "mocap_out": stats.mocap_out,
                      "publish_errors": stats.publish_errors, "tick_errors": stats.tick_errors,
                      "modes": modes}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
