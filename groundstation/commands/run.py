"""``groundstation run``: the ground-station daemon (see :mod:`groundstation.daemon`)."""

from __future__ import annotations

import argparse

from groundstation.config import DEFAULT_LISTEN, load


def configure(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--config",
        metavar="FILE",
        help="TOML configuration (default: the packaged defaults, one drone with id 1, emulated "
        "mocap over zenoh; see deploy/groundstation.toml)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        help=f"zenoh endpoint to listen on (repeatable; default {', '.join(DEFAULT_LISTEN)})",
    )
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", help="zenoh endpoint to connect to (repeatable)"
    )
    parser.add_argument("--record", metavar="FILE.mcap", help="record every telemetry sample to this MCAP file")
    parser.add_argument("--json-logs", action="store_true", help="structured logs as JSON lines")


def run(args: argparse.Namespace) -> int:
    # the configuration first: a bad file is one error line before anything starts
    cfg = load(args.config).with_endpoints(args.listen, args.connect)
    if args.record:
        cfg = cfg.replace(record=True, record_path=args.record)
    if args.json_logs:
        cfg = cfg.replace(log_format="json")

    from groundstation.daemon import run_daemon

    return run_daemon(cfg)
