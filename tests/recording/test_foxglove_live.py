"""The live Foxglove WebSocket server: a client speaking the Foxglove WebSocket protocol
(``websockets`` as the client) sees the recording's channels advertised with schemas that
Foxglove's parser accepts, subscribes, and decodes the live samples and derived poses.

Protocol (foxglove/ws-protocol ``docs/spec.md``; foxglove-sdk names it ``foxglove.sdk.v1``):
text ``serverInfo`` then ``advertise`` ``{op, channels: [{id, topic, encoding, schemaName,
schema, schemaEncoding}]}``; the client sends ``{"op": "subscribe", "subscriptions": [{id,
channelId}]}``; each message is a binary frame ``0x01 | u32 subscription id | u64 log time
(ns) | payload``, little-endian.
"""

from __future__ import annotations

import asyncio
import json
import math
import socket
import struct
import time
from typing import Any

import websockets  # noqa: E402 - a declared test dependency
from foxglove_jsonschema import check_message, parse_channel

from groundstation.foxglove_live import FoxgloveLive
from groundstation.recording import drone_topics

SUBPROTOCOLS = ["foxglove.sdk.v1", "foxglove.websocket.v1"]  # what current viewers offer
OFFSET = 1_750_000_000.0
DEADLINE = 20.0  # s, generous for a loaded 2-core machine


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def _station(k: int) -> dict[str, Any]:
    t = 10.0 + 0.03 * k
    return {"drone": "1", "source": "station", "t": t, "x": 0.1 * math.sin(k), "y": None,
            "z": 1.0, "x_ref": 0.5, "y_ref": 0.0, "z_ref": 1.0, "phi_r": 0.01, "theta_r": float("nan"),
            "seq": 100 + k, "late_ms": 0.2, "mode": "flight", "sent": True}


def _mocap(k: int) -> dict[str, Any]:
    return {"seq": k, "t": 10.0 + 0.03 * k, "x": 0.1 * k, "y": -0.2, "z": 1.0,
            "qw": 1.0, "qx": 0.0, "qy": 0.0, "qz": 0.0}


async def _recv_json(ws: Any) -> dict[str, Any]:
    while True:
        m = await ws.recv()
        if isinstance(m, str):
            return dict(json.loads(m))


async def test_live_server_publishes_the_recording_channels() -> None:
    live = FoxgloveLive(_free_port(), drones=["1"], clock_offset=OFFSET)
    try:
        expected = set(drone_topics("1")) | {"/mambo/events"}
        assert set(live.topics) == expected
        async with websockets.connect(f"ws://127.0.0.1:{live.port}", subprotocols=SUBPROTOCOLS,
                                      open_timeout=DEADLINE, compression=None, max_size=None) as ws:
            assert ws.subprotocol in SUBPROTOCOLS
            info = await asyncio.wait_for(_recv_json(ws), DEADLINE)
            assert info["op"] == "serverInfo" and info["name"] == "mambo-gs"
            channels: dict[str, dict[str, Any]] = {}
            t_end = time.monotonic() + DEADLINE
            while set(channels) != expected:  # advertisements may come in several messages
                m = await asyncio.wait_for(_recv_json(ws), max(0.1, t_end - time.monotonic()))
                if m["op"] == "advertise":
                    channels.update({c["topic"]: c for c in m["channels"]})
            datatypes = {}
            for topic, c in channels.items():  # Foxglove's parser accepts every advertisement
                assert c["encoding"] == "json" and c["schemaEncoding"] == "jsonschema", topic
                datatypes[topic] = parse_channel("json", c["schemaName"], "jsonschema", c["schema"].encode())
            assert channels["/mambo/1/pose"]["schemaName"] == "foxglove.PoseInFrame"
            assert channels["/mambo/1/tf"]["schemaName"] == "foxglove.FrameTransform"

            sub_topic = {}
            subs = []
            for i, (topic, c) in enumerate(sorted(channels.items())):
                subs.append({"id": i, "channelId": c["id"]})
                sub_topic[i] = topic
            await ws.send(json.dumps({"op": "subscribe", "subscriptions": subs}))
            t_end = time.monotonic() + DEADLINE
            while not all(live.has_subscribers(t) for t in expected):
                assert time.monotonic() < t_end, "the server never saw the subscriptions"
                await asyncio.sleep(0.02)

            got: dict[str, list[tuple[int, dict[str, Any]]]] = {}
            k = 0
            t_end = time.monotonic() + DEADLINE
            want = {"/mambo/1/station", "/mambo/1/mocap", "/mambo/1/pose", "/mambo/1/pose_ref",
                    "/mambo/1/tf", "/mambo/1/drone", "/mambo/events"}
            while not want <= set(got):
                assert time.monotonic() < t_end, f"live samples missing: {want - set(got)}"
                live.write("/mambo/1/mocap", 10.0 + 0.03 * k, _mocap(k))
                live.write("/mambo/1/station", 10.0 + 0.03 * k, _station(k))
                live.write("/mambo/1/drone", 10.0 + 0.03 * k, {"drone": "1", "source": "drone", "z": 1.0,
                                                               "mode": "flight", "link": {"jb_lost": 0.0}})
                live.write("/mambo/events", 10.0 + 0.03 * k, {"event": "mode", "drone": "1", "old": "idle",
                                                              "new": "flight", "reason": "operator"})
                k += 1
                try:
                    while True:
                        frame = await asyncio.wait_for(ws.recv(), 0.05)
                        if isinstance(frame, bytes):
                            op, sub, ns = struct.unpack_from("<BIQ", frame)
                            assert op == 0x01
                            got.setdefault(sub_topic[sub], []).append((ns, json.loads(frame[13:])))
                except TimeoutError:
                    pass
    finally:
        live.close()

    for topic, msgs in got.items():  # every live message matches its advertised schema
        name, dt = datatypes[topic]
        for _ns, m in msgs:
            assert check_message(dt, name, m) == [], (topic, m)
    ns, st = got["/mambo/1/station"][0]
    j = st["seq"] - 100
    assert ns == round((10.0 + 0.03 * j) * 1e9) + round(OFFSET * 1e9)  # Unix log time
    assert "y" not in st and "theta_r" not in st and st["x_ref"] == 0.5  # unknowns omitted
    ns, pose = got["/mambo/1/pose"][0]
    assert pose["frame_id"] == "world" and pose["timestamp"]["sec"] == ns // 10**9
    mocap_by_ns = dict(got["/mambo/1/mocap"])
    assert pose["pose"]["position"]["x"] == mocap_by_ns[ns]["x"]  # the same sample, same time
    _ns, ref = got["/mambo/1/pose_ref"][0]
    assert ref["pose"]["position"] == {"x": 0.5, "y": 0.0, "z": 1.0}
    _ns, tf = got["/mambo/1/tf"][0]
    assert tf["child_frame_id"] == "mambo/1"
    assert live.stats()["published"] >= sum(len(v) for v in got.values())
    print(f"\nlive: {live.stats()}, received per topic: { {t: len(v) for t, v in got.items()} }")


def test_nothing_is_serialised_without_a_client_and_bad_input_never_raises() -> None:
    with FoxgloveLive(0, drones=["7"]) as live:
        assert live.port > 0
        for k in range(50):
            live.write("/mambo/7/station", 0.03 * k, _station(k))
        live.write("/mambo/7/mocap", float("nan"), _mocap(0))  # bad time
        live.write("/mambo/7/mocap", "soon", _mocap(0))  # type: ignore[arg-type]
        live.write("/other", 1.0, {"obj": object(), "v": [1, 2]})  # new topic, inferred schema
        live.write("/mambo/8/mocap", 1.0, _mocap(1))  # a drone seen later gets its channels
        live.write("/mambo/status/text", 1.0, {"v": 1.0})  # not a drone topic: no drone "status"
        st = live.stats()
    assert st["published"] == 0 and st["unsubscribed"] >= 50 and st["rejected"] == 2
    assert st["errors"] == 0
    assert set(drone_topics("8")) <= set(live.topics) and "/other" in live.topics
    assert "/mambo/status/pose" not in live.topics and "/mambo/status/text" in live.topics
    live.write("/mambo/7/station", 1.0, _station(1))  # after close: ignored
