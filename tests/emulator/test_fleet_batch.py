"""Batched fleet commands (issue 14.3): the emulator fleet's runtime subscribes its fleet's
batch key, splits each sample and hands every command to its member's own receive path
(link stage, codec, jitter buffer). In process, over zenoh on loopback: a member's good
commands accepted, a forged entry refused for its member alone, an entry for an id not of
the fleet counted, a malformed sample one counted rejection; and the station's transport
batching the commands of fleet members it learned from their fleet mocap bodies, a lone
drone on its own key."""

from __future__ import annotations

import asyncio
import time

from drone_emulator.config import EmulatorConfig
from drone_emulator.fleet_runtime import FleetRuntime
from protocol.auth import CommandCodec, generate_key, pack_fleet_commands
from protocol.keys import fleet_cmd_key, member_key
from protocol.messages import Command


def test_fleet_runtime_splits_command_batches() -> None:
    asyncio.run(_batches())


async def _batches() -> None:
    from protocol.zenoh_transport import command_publisher, free_tcp_port, open_session

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    cfg = EmulatorConfig.from_dict({"drone": {"id": "bt"}, "runtime": {"listen": [ep], "connect": []}})
    fk = generate_key()
    rt = FleetRuntime(cfg, 3, fleet_key=fk, seed=3)
    assert rt.fleet_cmd_key == "mambo/fleet/bt/cmd" == fleet_cmd_key("mambo", "bt")
    task = asyncio.create_task(rt.run(duration=30.0))
    await asyncio.sleep(1.0)
    session = open_session(connect=[ep])
    try:
        pub = command_publisher(session, fleet_cmd_key("mambo", "bt"))
        await asyncio.sleep(0.5)
        ids = rt.ids
        good = CommandCodec(ids[1], member_key(fk, ids[1]), boot=rt.drones[1].codec.boot)
        forged = CommandCodec(ids[0], member_key(fk, ids[1]), boot=rt.drones[0].codec.boot)  # wrong key
        n = 20
        t0 = time.monotonic()
        for s in range(1, n + 1):
            t = time.monotonic() - t0 + 1.0
            entries = [(ids[0], forged.encode(Command(s, t, 0.0, 0.0))),
                       (ids[1], good.encode(Command(s, t, 0.0, 0.0))),
                       ("xx-999", good.encode(Command(s, t, 0.0, 0.0)))]
            (data,) = pack_fleet_commands(entries)
            pub.put(data)
            if s % 4 == 0:
                pub.put(data[:-5])  # cut short: not a fleet command sample
            await asyncio.sleep(0.03)
        t_end = time.monotonic() + 10.0
        ex = rt.stats.extra
        while time.monotonic() < t_end and ex["cmd_batches_in"] + ex["cmd_batches_malformed"] < n + n // 4:
            await asyncio.sleep(0.05)
        assert ex["cmd_batches_in"] == n and ex["cmd_batches_malformed"] == n // 4, ex
        assert ex["unknown_in"] == n
        assert rt.drones[1].codec.stats.accepted == n and rt.drones[1].rejected == 0
        assert rt.drones[0].codec.stats.accepted == 0 and rt.drones[0].rejected == n
        assert rt.drones[2].codec.stats.accepted == 0 and rt.drones[2].rejected == 0
        assert rt.stats.tick_errors == 0
    finally:
        rt.stop()
        await task
        session.close()


def test_station_transport_batches_fleet_members_only() -> None:
    asyncio.run(_station_side())


async def _station_side() -> None:
    """ZenohStationTransport.put_commands: the members it was told of (``note_fleet_member``,
    from their authentic fleet mocap bodies) in one sample on their fleet's key, a lone
    drone whose id looks like a member's and a member whose bodies stopped more than
    FLEET_CMD_HOLD ago on their own keys; ``batch_commands=False`` sends every one alone."""
    from groundstation.transport import FLEET_CMD_HOLD, ZenohStationTransport
    from protocol.auth import open_fleet_commands
    from protocol.zenoh_transport import free_tcp_port, open_session

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    ids = ["fx-000", "fx-001", "fx-002", "lone-001"]
    got: list[tuple[str, bytes]] = []
    listener = open_session(listen=[ep])
    sub = listener.declare_subscriber("mambo/**", lambda s: got.append((str(s.key_expr), s.payload.to_bytes())))
    tr = ZenohStationTransport(listen=[], connect=[ep])
    try:
        await tr.open(ids, [])
        await asyncio.sleep(0.5)
        now = 100.0
        for d in ("fx-000", "fx-001", "fx-002"):
            tr.note_fleet_member(d, "mambo/fleet/fx/mocap", now)
        tr.note_fleet_member("fx-002", "mambo/fleet/fx/mocap", now - 2 * FLEET_CMD_HOLD)  # gone quiet
        tr.note_fleet_member("lone-001", "mambo/fleet/fx/mocap", now)  # not <fx>-NNN: never a member
        items = [(d, bytes([k]) * 20) for k, d in enumerate(ids)]
        assert tr.put_commands(items, now) == []
        assert tr.command_path("fx-000") == "zenoh fleet fx" and tr.command_path("lone-001") == "zenoh"
        tr.batch_commands = False
        assert tr.put_commands(items, now) == []
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and len([k for k, _ in got if k.endswith("/cmd")]) < 8:
            await asyncio.sleep(0.05)
        cmds = [(k, p) for k, p in got if k.endswith("/cmd")]
        assert sorted(cmds[:3]) == [("mambo/fleet/fx/cmd", pack_fleet_commands(items[:2])[0]),
                                    ("mambo/fx-002/cmd", items[2][1]), ("mambo/lone-001/cmd", items[3][1])]
        assert open_fleet_commands(pack_fleet_commands(items[:2])[0]) == items[:2]
        assert sorted(cmds[3:]) == sorted((f"mambo/{d}/cmd", p) for d, p in items)
        assert tr.batches == 1
    finally:
        tr.close()
        sub.undeclare()
        listener.close()
