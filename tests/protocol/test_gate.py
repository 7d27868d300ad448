"""Issue 12, flood resistance past the MAC: the pre-queue gate of AsyncSubscriber on a sealed
key (one authentic source): replayed authentic samples and an authentic sender above the
rate cap never take a queue slot. Two real zenoh sessions on loopback."""

from __future__ import annotations

import asyncio
import contextlib
import time

import pytest

from protocol.auth import SealCodec, seal_counter, seal_counter0
from protocol.messages import MocapFrame
from protocol.zenoh_transport import AsyncSubscriber, free_tcp_port, open_session

KEY = bytes(range(32))
pytestmark = pytest.mark.timeout(60)


@contextlib.contextmanager
def pair():
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a = open_session(listen=[ep])
    b = open_session(connect=[ep])
    try:
        yield a, b
    finally:
        b.close()
        a.close()


async def _settle(sub: AsyncSubscriber, n: int, timeout: float = 5.0) -> None:
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end and sub.received + sub.stale + sub.rate_limited + sub.refused < n:
        await asyncio.sleep(0.02)
    await asyncio.sleep(0.2)


async def test_replayed_authentic_samples_take_no_queue_slot():
    seal = SealCodec(MocapFrame, "1", KEY, counter0=seal_counter0(time.time()))
    frames = [seal.encode(MocapFrame(i, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)) for i in range(40)]
    with pair() as (a, b):
        sub = AsyncSubscriber(a, "mambo/1/mocap", maxsize=8, loop=asyncio.get_running_loop(),
                              accept=SealCodec(MocapFrame, "1", KEY).verify, counter=seal_counter)
        pub = b.declare_publisher("mambo/1/mocap")
        await asyncio.sleep(0.5)
        for f in frames[:20]:
            pub.put(f)
        await _settle(sub, 20)
        got = [seal_counter(r.payload) for r in sub.drain()]
        for f in frames[:20] * 3:  # replays of what was live: 60, queue of 8
            pub.put(f)
        pub.put(frames[20])  # then the live stream goes on
        await _settle(sub, 81)
        after = [seal_counter(r.payload) for r in sub.drain()]
        print(f"\ngate: {len(got)} live queued, {sub.stale} replays refused before the queue, then {after}")
        assert len(got) == 8 and sub.stale == 60 and sub.dropped == 12  # only the live overflow dropped
        assert after == [seal_counter(frames[20])], "the live sample is not pushed out by replays"
        sub.close()


async def test_an_authentic_sender_above_the_rate_cap_is_cut():
    seal = SealCodec(MocapFrame, "1", KEY, counter0=seal_counter0(time.time()))
    with pair() as (a, b):
        sub = AsyncSubscriber(a, "mambo/1/mocap", maxsize=4096, loop=asyncio.get_running_loop(),
                              accept=SealCodec(MocapFrame, "1", KEY).verify, counter=seal_counter,
                              rate=100.0, burst=50.0)
        pub = b.declare_publisher("mambo/1/mocap")
        await asyncio.sleep(0.5)
        t0 = time.monotonic()
        for i in range(1000):
            pub.put(seal.encode(MocapFrame(i, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)))
        await _settle(sub, 1000)
        dt = time.monotonic() - t0
        n = len(sub.drain())
        print(f"\nrate cap: 1000 sent in {dt:.2f} s, {n} queued, {sub.rate_limited} cut")
        assert n + sub.rate_limited == 1000
        assert 50 <= n <= 50 + 100 * dt + 1
        sub.close()
