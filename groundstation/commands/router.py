"""``groundstation router [--listen ENDPOINT ...] [--config FILE.json5]``: a zenoh router.

The router of a deployment across hosts (docs/protocol.md "Deployment", deploy/zenoh/): the
station, the emulators and the CLI connect to it in **client** mode and it routes every
sample, query and liveliness token between them. It runs the router of the eclipse-zenoh
Python package (``zenoh.open`` in mode "router"; no ``zenohd`` needed) until SIGINT/SIGTERM,
and prints one line on stdout once it is listening.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
from typing import Any

from mambo.cli_util import endpoint, existing_file
from mambo.errors import ConfigError

DESCRIPTION = """\
Run a zenoh router (the eclipse-zenoh package's own; no zenohd needed) between the hosts of
a deployment: the station, the drone emulators and the CLI connect to it as zenoh clients
(station.zenoh_mode / runtime.zenoh_mode = "client", connect = the router's endpoint) and it
routes everything between them. Prints one line when ready; runs until SIGINT/SIGTERM.
TLS: a --config file with the certificate (deploy/zenoh/router.json5, deploy/zenoh/README.md)."""

EXAMPLES = """\
examples:
  groundstation router --listen tcp/0.0.0.0:7447
  groundstation router --config deploy/zenoh/router.json5
  groundstation router --config deploy/zenoh/router-tls.json5 --listen tls/0.0.0.0:7447"""


def configure(parser: argparse.ArgumentParser) -> None:
    parser.description = DESCRIPTION
    parser.epilog = EXAMPLES
    parser.add_argument("--listen", action="append", metavar="ENDPOINT", type=endpoint,
                        help="zenoh endpoint to listen on (repeatable; default: the --config "
                        "file's listen/endpoints; one of the two is required)")
    parser.add_argument("--config", metavar="FILE.json5", type=existing_file,
                        help="zenoh router configuration (json5; e.g. TLS certificate and key); "
                        "--listen replaces its endpoints (default: none, project defaults: no "
                        "scouting, 1 s lease)")


def listen_endpoints(conf: Any) -> list[str]:
    """The router's listen endpoints in a zenoh.Config (a list, or per mode)."""
    eps = json.loads(conf.get_json("listen/endpoints"))
    if isinstance(eps, dict):
        eps = eps.get("router") or []
    return [str(e) for e in eps or ()]


def run(args: argparse.Namespace) -> int:
    import zenoh

    from protocol.zenoh_transport import error_text, make_config

    conf = make_config(listen=args.listen or (), mode="router", config_file=args.config)
    eps = listen_endpoints(conf)
    if not eps:
        raise ConfigError("--listen", "no endpoint to listen on: give --listen (e.g. "
                          "tcp/0.0.0.0:7447) or a --config file with listen/endpoints")
    stop = threading.Event()
    previous = {sig: signal.signal(sig, lambda *_: stop.set())
                for sig in (signal.SIGINT, signal.SIGTERM)}
    try:
        try:
            session = zenoh.open(conf)
        except zenoh.ZError as e:
            raise ConfigError("--listen", f"cannot start the router on {', '.join(eps)}: {error_text(e)}") from None
        try:
            print(f"groundstation router: ready, zid {session.info.zid()}, listening on "
                  f"{', '.join(eps)}", flush=True)
            while not stop.wait(0.5):
                pass
        finally:
            session.close()
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
    print("groundstation router: stopped", file=sys.stderr, flush=True)
    return 0
