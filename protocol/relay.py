"""Lossy relay: republishes samples from one key expression to another through a LinkModel
driven in wall time (time.monotonic), so real processes can be put behind an emulated link.

    python -m protocol.relay --drone d1 --profile bluetooth --connect tcp/127.0.0.1:7447 --seed 1

subscribes ``mambo/d1/cmd`` and publishes to ``mambo/d1/link/cmd`` (override with --src/--dst,
tweak the profile with ``--set loss=0.1 --set delay=0.05``). On exit (SIGINT/SIGTERM or
--duration) it prints one JSON line with the link statistics.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import logging
import math
import signal
import sys
import time
from collections.abc import Callable

import numpy as np
import zenoh

from mambo.errors import ConfigError

from .keys import KeySpace
from .link import LinkConfig, LinkModel
from .zenoh_transport import (
    AsyncSubscriber,
    command_publisher,
    declare_token,
    encoding_of,
    open_session,
)

log = logging.getLogger(__name__)


class Relay:
    """Relay ``src_key`` -> ``dst_key`` on ``session`` through ``link`` (wall time); the
    relayed samples declare the encoding of ``message_type`` (a command by default)."""

    def __init__(
        self,
        session: zenoh.Session,
        src_key: str,
        dst_key: str,
        link: LinkModel,
        clock: Callable[[], float] = time.monotonic,
        message_type: str = "Command",
    ) -> None:
        if src_key == dst_key:
            raise ConfigError("dst_key", "must differ from src_key (the relay would loop)")
        self.session, self.src_key, self.dst_key = session, src_key, dst_key
        self.encoding = encoding_of(message_type)
        self.link = link
        self.clock = clock
        self.forwarded = 0

    async def run(self, stop: asyncio.Event) -> None:
        """Relay until ``stop`` is set."""
        sub = AsyncSubscriber(self.session, self.src_key, maxsize=4096)
        pub = command_publisher(self.session, self.dst_key, self.encoding)
        stopper = asyncio.ensure_future(stop.wait())
        try:
            while not stop.is_set():
                due = self.link.next_due()
                timeout = None if due is None else max(0.0, due - self.clock())
                getter = asyncio.ensure_future(sub.get())
                done, _ = await asyncio.wait(
                    {getter, stopper}, timeout=timeout, return_when=asyncio.FIRST_COMPLETED
                )
                if getter in done:
                    for r in (getter.result(), *sub.drain()):
                        # reception time in the zenoh thread when it is our clock (less loop lag)
                        self.link.send(
                            r.t_rx if self.clock is time.monotonic else self.clock(), r.payload
                        )
                else:
                    getter.cancel()
                    with contextlib.suppress(asyncio.CancelledError, StopAsyncIteration):
                        await getter
                for p in self.link.poll(self.clock()):
                    pub.put(p)
                    self.forwarded += 1
        finally:
            stopper.cancel()
            sub.close()
            pub.undeclare()


def parse_set(items: list[str]) -> dict[str, object]:
    """``--set KEY=VALUE`` items -> {key: JSON value or the string}."""
    out: dict[str, object] = {}
    for it in items:
        if "=" not in it:
            raise ConfigError("--set", f"expected key=value, got {it!r}")
        k, v = it.split("=", 1)
        try:
            out[k] = json.loads(v)
        except json.JSONDecodeError:
            out[k] = v
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(
        prog="python -m protocol.relay",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    ap.add_argument("--drone", required=True, help="drone id")
    ap.add_argument("--prefix", default="mambo")
    ap.add_argument("--profile", default="bluetooth", help="ideal | wifi | bluetooth")
    ap.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="KEY=VALUE",
        help="override a LinkConfig field",
    )
    ap.add_argument("--src", help="source key (default: KeySpace.cmd)")
    ap.add_argument("--dst", help="destination key (default: KeySpace.link_cmd)")
    ap.add_argument(
        "--listen", action="append", default=[], help="zenoh endpoint, e.g. udp/127.0.0.1:7447"
    )
    ap.add_argument("--connect", action="append", default=[], help="zenoh endpoint")
    ap.add_argument("--mode", default="peer", choices=("peer", "client"),
                    help="zenoh session mode (client: behind a zenoh router)")
    ap.add_argument("--zenoh-config", metavar="FILE.json5",
                    help="zenoh configuration file (e.g. TLS), under --listen/--connect/--mode")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=math.inf, help="exit after this many seconds")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO if args.verbose else logging.WARNING, stream=sys.stderr)
    try:
        ks = KeySpace(args.drone, args.prefix)
        cfg = LinkConfig.from_dict({"profile": args.profile, **parse_set(args.set)})
        session = open_session(listen=args.listen, connect=args.connect, mode=args.mode,
                               config_file=args.zenoh_config)
    except ConfigError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    link = LinkModel(cfg, np.random.default_rng(args.seed))
    relay = Relay(session, args.src or ks.cmd, args.dst or ks.link_cmd, link)

    async def amain() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if math.isfinite(args.duration):
            loop.call_later(args.duration, stop.set)
        token = declare_token(session, ks.liveliness("relay"))
        print(json.dumps({"ready": True, "src": relay.src_key, "dst": relay.dst_key}), flush=True)
        try:
            await relay.run(stop)
        finally:
            token.undeclare()

    try:
        asyncio.run(amain())
    finally:
        print(json.dumps({"stats": link.stats.as_dict(), "forwarded": relay.forwarded}), flush=True)
        session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
