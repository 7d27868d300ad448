"""``groundstation run``: the ground-station daemon (see :mod:`groundstation.daemon`)."""

from __future__ import annotations

import argparse

from groundstation.config import DEFAULT_LISTEN, load
from mambo.cli_util import add_zenoh_session, endpoint, existing_file, int_in, output_file

DESCRIPTION = """\
Run the ground-station daemon: every 30 ms, for each configured drone, take the newest
motion-capture frame, run the outer LQR (10) behind the filtered Smith predictor and send
the command; serve the operator commands (takeoff, goto, ...) and publish telemetry.
SIGINT/SIGTERM lands every flying drone before exiting."""

EXAMPLES = """\
examples:
  groundstation run                                   # defaults: drone 1, tcp/127.0.0.1:7447
  groundstation run --config deploy/groundstation.toml --record flight.mcap
  groundstation run --listen tcp/0.0.0.0:7447 --json-logs
  groundstation run --foxglove 8765                   # then open ws://127.0.0.1:8765 in Foxglove
  groundstation run --standby --listen tcp/127.0.0.1:7457 --connect tcp/127.0.0.1:7447   # a standby station"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EXAMPLES
    parser.add_argument(
        "--config",
        metavar="FILE",
        type=existing_file,
        help="TOML configuration (default: the packaged defaults, one drone with id 1, emulated "
        "mocap over zenoh; see deploy/groundstation.toml)",
    )
    parser.add_argument(
        "--listen",
        action="append",
        metavar="ENDPOINT",
        type=endpoint,
        help=f"zenoh endpoint to listen on (repeatable; default: the config's, {', '.join(DEFAULT_LISTEN)})",
    )
    parser.add_argument(
        "--connect", action="append", metavar="ENDPOINT", type=endpoint,
        help="zenoh endpoint (router or peer) to connect to (repeatable; default: the config's, none)",
    )
    parser.add_argument("--record", metavar="FILE.mcap", type=output_file,
                        help="record every telemetry sample to this MCAP file (default: the config's "
                        "record / record_path, off)")
    parser.add_argument("--foxglove", metavar="PORT", type=int_in(1, 65535),
                        help="serve live telemetry to Foxglove / Lichtblick (ws://HOST:PORT, the recording's "
                        "channels; layout in deploy/foxglove/) on the config's foxglove_host "
                        "(default: the config's foxglove_port, off)")
    add_zenoh_session(parser)
    parser.add_argument("--json-logs", action="store_true",
                        help="structured logs as JSON lines (default: key=value text)")
    parser.add_argument("--standby", action="store_true",
                        help="run as a standby station (same config): mirror the active station's state "
                        "and take over when it stops (groundstation.standby, docs/faults.md)")
    parser.add_argument("--realtime", action="store_true",
                        help="real-time scheduling at start-up as in the config's [realtime] section "
                        "(SCHED_FIFO, memory locked; mambo.rt); what the host refuses is logged in one "
                        "line and the station runs on (default: the config's realtime.enabled, off)")


def run(args: argparse.Namespace) -> int:
    # the configuration first: a bad file is one error line before anything starts
    cfg = load(args.config).with_endpoints(args.listen, args.connect).with_session(args.mode, args.zenoh_config)
    if args.record:
        cfg = cfg.replace(record=True, record_path=str(args.record))
    if args.json_logs:
        cfg = cfg.replace(log_format="json")
    if args.foxglove:
        cfg = cfg.replace(foxglove_port=args.foxglove)

    from groundstation.daemon import run_daemon
    from mambo.rt import start as start_realtime

    start_realtime(cfg.realtime, args.realtime)  # before the zenoh session: its threads inherit
    return run_daemon(cfg, standby=args.standby)
