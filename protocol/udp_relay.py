"""A lossy UDP relay: the project's own impairment on the command path when the kernel has no
``sch_netem`` (this sandbox's has none).

    python -m protocol.udp_relay --listen 127.0.0.1:7460 --upstream 10.211.0.1:7448 \\
        --profile wifi --set loss=0.1 --set delay=0.04 --set jitter=0.015 --set reorder=0.05

The drone sends its hellos to ``--listen``; the relay forwards them to the station's command
port ``--upstream`` (unimpaired) from its own socket, so the station sends the drone's
commands back to the relay, which passes each datagram through a
:class:`protocol.link.LinkModel` (loss, Gilbert-Elliott bursts, jitter, reordering,
duplicates, corruption, rate) in wall time and then on to the drone. On exit it prints one
JSON line with the link statistics.
"""

from __future__ import annotations

import argparse
import asyncio
import json
import math
import signal
import sys
import time
from collections.abc import Callable

import numpy as np

from mambo.errors import ConfigError

from .command_udp import parse_hostport
from .link import LinkConfig, LinkModel
from .relay import parse_set


class _P(asyncio.DatagramProtocol):
    def __init__(self, cb: Callable[[bytes, tuple[str, int]], None]) -> None:
        self.cb = cb

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        self.cb(data, addr)


class UdpRelay:
    """Drone <-> relay <-> station; ``link`` impairs the station -> drone direction."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int], link: LinkModel) -> None:
        self.listen, self.upstream, self.link = listen, upstream, link
        self.drone: tuple[str, int] | None = None
        self.down: asyncio.DatagramTransport | None = None
        self.up: asyncio.DatagramTransport | None = None
        self.to_station = 0
        self.to_drone = 0
        self._wake = asyncio.Event()

    async def open(self) -> None:
        loop = asyncio.get_running_loop()
        self.down, _ = await loop.create_datagram_endpoint(lambda: _P(self._from_drone), local_addr=self.listen)
        self.up, _ = await loop.create_datagram_endpoint(lambda: _P(self._from_station), remote_addr=self.upstream)

    def _from_drone(self, data: bytes, addr: tuple[str, int]) -> None:
        self.drone = addr
        assert self.up is not None
        self.up.sendto(data)
        self.to_station += 1

    def _from_station(self, data: bytes, _addr: tuple[str, int]) -> None:
        self.link.send(time.monotonic(), data)
        self._wake.set()

    async def run(self, stop: asyncio.Event) -> None:
        while not stop.is_set():
            due = self.link.next_due()
            timeout = 0.5 if due is None else max(0.0, due - time.monotonic())
            self._wake.clear()
            try:
                await asyncio.wait_for(self._wake.wait(), timeout)
            except TimeoutError:
                pass
            for p in self.link.poll(time.monotonic()):
                if self.drone is not None and self.down is not None:
                    self.down.sendto(p, self.drone)
                    self.to_drone += 1


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m protocol.udp_relay", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--listen", required=True, help="host:port the drone sends its hellos to")
    ap.add_argument("--upstream", required=True, help="the station's command port host:port")
    ap.add_argument("--profile", default="ideal", help="LinkConfig profile (ideal | wifi | bluetooth)")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="override a LinkConfig field")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=float, default=math.inf)
    a = ap.parse_args(argv)
    try:
        cfg = LinkConfig.from_dict({"profile": a.profile, **parse_set(a.set)})
        listen, upstream = parse_hostport(a.listen, "--listen"), parse_hostport(a.upstream, "--upstream")
    except ConfigError as e:
        print(f"python -m protocol.udp_relay: error: {e}", file=sys.stderr)
        return 2
    relay = UdpRelay(listen, upstream, LinkModel(cfg, np.random.default_rng(a.seed)))

    async def amain() -> None:
        stop = asyncio.Event()
        loop = asyncio.get_running_loop()
        for sig in (signal.SIGINT, signal.SIGTERM):
            loop.add_signal_handler(sig, stop.set)
        if math.isfinite(a.duration):
            loop.call_later(a.duration, stop.set)
        await relay.open()
        print(json.dumps({"ready": True}), flush=True)
        await relay.run(stop)

    asyncio.run(amain())
    print(json.dumps({"stats": relay.link.stats.as_dict(), "to_drone": relay.to_drone,
                      "to_station": relay.to_station}), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
