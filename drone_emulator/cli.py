"""``drone-emulator`` command line.

    drone-emulator run [--config FILE] [--id ID] [--listen EP] [--connect EP] [--seed N]
                       [--duration S] [--natnet PORT [--natnet-bind ADDR]
                       [--natnet-multicast [GROUP]] [--natnet-version 3.0|4.1]
                       [--natnet-up y|z]] [--log-level L]
    drone-emulator check [--config FILE]      validate a configuration and print it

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
from pathlib import Path
from typing import Any

from drone_emulator.config import EmulatorConfig, defaults
from mambo.errors import ConfigError, MamboError
from protocol.auth_keys import resolve_drone_key


def resolve_key(cfg: EmulatorConfig, env: dict | None = None) -> bytes:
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
    drone = cfg.drone
    if getattr(args, "id", None):
        drone = _override("--id", lambda: drone.replace(id=args.id))
    seed = cfg.seed
    if getattr(args, "seed", None) is not None:
        seed = _override("--seed", lambda: cfg.replace(seed=args.seed)).seed
    return cfg.replace(runtime=rt, drone=drone, seed=seed)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="drone-emulator",
        description="Emulated Parrot Mambo: nonlinear plant, imperfect sensors, onboard Kalman "
                    "filter, 5 ms inner LQR, flight modes and watchdog, over zenoh.")
    p.add_argument("--log-level", default="INFO")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run one emulated drone in real time")
    r.add_argument("--config", type=Path,
                   help="TOML file (default: the packaged defaults, like deploy/emulator.toml)")
    r.add_argument("--id", help="drone id (overrides drone.id)")
    r.add_argument("--listen", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to listen on, e.g. udp/127.0.0.1:7447 (repeatable)")
    r.add_argument("--connect", action="append", metavar="ENDPOINT",
                   help="zenoh endpoint to connect to (repeatable)")
    r.add_argument("--seed", type=int, help="random seed (overrides seed)")
    r.add_argument("--duration", type=float, help="stop after this many seconds")
    r.add_argument("--log-level", default=argparse.SUPPRESS, help="logging level")
    r.add_argument("--natnet", type=int, metavar="PORT",
                   help="also serve the mocap frames as an OptiTrack NatNet server on PORT "
                        "(command port; Motive's is 1510)")
    r.add_argument("--natnet-bind", metavar="ADDR", default="127.0.0.1",
                   help="NatNet server address (Motive's Local Interface; default 127.0.0.1)")
    r.add_argument("--natnet-multicast", nargs="?", const="239.255.42.99", metavar="GROUP",
                   help="stream NatNet frames by multicast to GROUP (default 239.255.42.99, "
                        "data port 1511) instead of unicast to each client")
    r.add_argument("--natnet-version", choices=["3.0", "4.1"], default="3.0",
                   help="NatNet stream version (frame layout) announced (default 3.0)")
    r.add_argument("--natnet-up", choices=["y", "z"], default="z",
                   help="up axis of the NatNet stream: z = project frame (default), "
                        "y = Motive's default")
    c = sub.add_parser("check", help="validate a configuration and print it as JSON")
    c.add_argument("--config", type=Path)
    return p


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    logging.basicConfig(level=getattr(logging, str(args.log_level).upper(), logging.INFO),
                        format="%(asctime)s %(name)s %(levelname)s %(message)s")
    try:
        cfg = load_config(args)
        if args.cmd == "check":
            d = cfg.model_dump(mode="json")
            d["drone"]["key"] = "***" if d["drone"]["key"] else ""
            print(json.dumps(d, indent=1, default=str))
            return 0
        key = resolve_key(cfg)
        from drone_emulator.runtime import EmulatorRuntime
        natnet_options = {"bind": args.natnet_bind, "version": args.natnet_version,
                          "up": args.natnet_up}
        if args.natnet_multicast:
            natnet_options["multicast"] = args.natnet_multicast
        rt = EmulatorRuntime(cfg, key, natnet=args.natnet, natnet_options=natnet_options)
        stats = asyncio.run(rt.run(args.duration))
        print(json.dumps({"ticks": stats.ticks, "overruns": stats.overruns,
                          "skipped_ticks": stats.skipped_ticks,
                          "max_late_ms": round(stats.max_late_ms, 3),
                          "mean_late_ms": round(stats.mean_late_ms, 3),
                          "commands_in": stats.commands_in,
                          "commands_rejected": rt.drone.rejected,
                          "operator_in": stats.operator_in,
                          "operator_rejected": stats.operator_rejected,
                          "telemetry_out": stats.telemetry_out, "mocap_out": stats.mocap_out,
                          "publish_errors": stats.publish_errors,
                          "tick_errors": stats.tick_errors,
                          "mode": rt.drone.mode}), flush=True)
        return 0
    except ConfigError as e:
        print(f"drone-emulator: configuration error: {e}", file=sys.stderr)
        return 2
    except MamboError as e:
        print(f"drone-emulator: {e}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
