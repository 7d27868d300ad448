"""``station.foxglove_port``: the real daemon (memory transport, wall clock) serves its
live channels to a Foxglove WebSocket client, which decodes station samples as they come."""

from __future__ import annotations

import asyncio
import json
import socket
import struct
import time

import websockets

from groundstation.config import StationConfig
from groundstation.daemon import Daemon
from groundstation.transport import MemoryStationTransport
from protocol.auth import SealCodec, seal_counter0
from protocol.messages import MocapFrame

KEY = "ab" * 32


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


async def test_daemon_serves_live_station_samples_to_a_foxglove_client() -> None:
    port = _free_port()
    cfg = StationConfig.from_dict({"station": {"status_every": 0.0, "foxglove_port": port, "command_udp": ""},
                                   "drones": {"1": {"key": KEY}}})
    tr = MemoryStationTransport()
    d = Daemon(cfg, transport=tr, handle_signals=False)
    # sealed as the emulator does: counters are send times (µs), above the daemon's start floor
    seal = SealCodec(MocapFrame, "1", bytes.fromhex(KEY), counter0=seal_counter0(time.time()))
    run = asyncio.create_task(d.run())
    got: list[dict] = []
    try:
        for _ in range(200):  # the server is up once the daemon opened
            try:
                ws = await websockets.connect(f"ws://127.0.0.1:{port}",
                                              subprotocols=["foxglove.sdk.v1", "foxglove.websocket.v1"])
                break
            except OSError:
                await asyncio.sleep(0.05)
        async with ws:
            chans: dict[int, str] = {}
            while "/mambo/1/station" not in chans.values():
                m = await asyncio.wait_for(ws.recv(), 20)
                if isinstance(m, str) and json.loads(m).get("op") == "advertise":
                    chans.update({c["id"]: c["topic"] for c in json.loads(m)["channels"]})
            cid = next(i for i, t in chans.items() if t == "/mambo/1/station")
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": [{"id": 7, "channelId": cid}]}))
            t = d.clock.now()
            for k in range(10):  # mocap so that the samples carry a position
                tr.push_mocap("1", t + 0.01 * k, seal.encode(MocapFrame(k, t, 0.2, -0.1, 0.0, 1, 0, 0, 0)))
            while len(got) < 3:
                m = await asyncio.wait_for(ws.recv(), 20)
                if isinstance(m, bytes) and m[0] == 1:
                    sub, log_ns = struct.unpack_from("<IQ", m, 1)
                    assert sub == 7 and log_ns > 1.6e18  # Unix time, not the monotonic clock
                    got.append(json.loads(m[13:]))
    finally:
        d.request_stop("test")
        await asyncio.wait_for(run, 20)
    assert all(g["source"] == "station" and g["drone"] == "1" and g["mode"] == "idle" for g in got)
    assert any(g.get("x") == 0.2 for g in got)
