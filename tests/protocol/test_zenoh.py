"""Real zenoh sessions on loopback: commands, rogue client, relay with loss/delay, liveliness.

Every session is opened and closed by its test, on 127.0.0.1 and free ports only."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import random
import signal
import subprocess
import sys
import textwrap
import time
from pathlib import Path

import pytest
import zenoh

from mambo.errors import AuthError, ProtocolError
from protocol.auth import CommandCodec, generate_key
from protocol.keys import KeySpace
from protocol.messages import Command
from protocol.zenoh_transport import (
    AsyncQueryable,
    AsyncSubscriber,
    LivelinessWatcher,
    command_publisher,
    declare_token,
    free_tcp_port,
    free_udp_port,
    open_session,
)

ROOT = Path(__file__).resolve().parents[2]
pytestmark = pytest.mark.timeout(60)


@contextlib.contextmanager
def sessions(*specs):
    opened = []
    try:
        for spec in specs:
            opened.append(open_session(**spec))
        yield opened
    finally:
        for s in reversed(opened):
            s.close()


async def wait_until(pred, timeout, step=0.01):
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        if pred():
            return True
        await asyncio.sleep(step)
    return pred()


async def probe(pub, sub, timeout=5.0):
    """Publish probes until the subscriber sees one (routes established); drain."""
    t_end = time.monotonic() + timeout
    while time.monotonic() < t_end:
        pub.put(b"probe")
        await asyncio.sleep(0.02)
        if sub.drain():
            return True
    return False


def test_keyspace():
    ks = KeySpace("d1")
    assert ks.cmd == "mambo/d1/cmd" and ks.link_cmd == "mambo/d1/link/cmd"
    assert ks.telemetry_drone == "mambo/d1/telemetry/drone" and ks.ctl == "mambo/d1/ctl"
    assert ks.liveliness("ground") == "mambo/d1/alive/ground"
    assert zenoh.KeyExpr(ks.liveliness_all).intersects(zenoh.KeyExpr(ks.liveliness("drone")))
    from mambo.errors import ConfigError

    for bad in ("", "a/b", "*", "x" * 40):
        with pytest.raises(ConfigError):
            KeySpace(bad)


async def test_commands_over_udp_and_queryable():
    ks = KeySpace("d1")
    port = free_udp_port()
    key = generate_key()
    with sessions(
        {"listen": [f"udp/127.0.0.1:{port}"]}, {"connect": [f"udp/127.0.0.1:{port}"]}
    ) as (ground, drone):
        sub = AsyncSubscriber(drone, ks.cmd, maxsize=1024)
        pub = command_publisher(ground, ks.cmd)
        assert await probe(pub, sub)
        small = AsyncSubscriber(drone, ks.cmd, maxsize=5)  # never consumed: drop-oldest
        enc, dec = CommandCodec("d1", key, history=1), CommandCodec("d1", key)
        for k in range(100):
            pub.put(enc.encode(Command(k, time.monotonic(), 0.001 * k, 0.0, 1.0)))
            await asyncio.sleep(0.002)
        await wait_until(lambda: sub.qsize() >= 100, 2.0)
        got = []
        for r in sub.drain():
            with contextlib.suppress(ProtocolError):
                got.append(dec.decode(r.payload).seq)
        assert len(got) >= 95 and got == sorted(got)
        assert small.qsize() == 5 and small.dropped == small.received - 5 and small.received >= 95
        assert dec.decode(small.drain()[-1].payload, check_replay=False).seq >= 95  # newest kept
        small.close()
        # ctl queryable answered from the asyncio loop
        qbl = AsyncQueryable(ground, ks.ctl)

        async def serve():
            q = await qbl.get()
            q.reply(q.key_expr, b"pong:" + q.payload.to_bytes())
            q.drop()

        server = asyncio.create_task(serve())
        await asyncio.sleep(0.2)
        replies = await asyncio.to_thread(
            lambda: [
                r.ok.payload.to_bytes()
                for r in drone.get(ks.ctl, payload=b"ping", timeout=2.0)
                if r.ok
            ]
        )
        await server
        assert replies == [b"pong:ping"]
        qbl.close()
        sub.close()
        pub.undeclare()


async def test_rogue_client_accepts_nothing():
    """A rogue zenoh client sends forged commands, replays of captured real commands,
    tampered copies and commands for another drone: 0 accepted out of >= 10 000."""
    ks, ks2 = KeySpace("d1"), KeySpace("d2")
    key, key2 = generate_key(), generate_key()
    port = free_tcp_port()
    ep = f"tcp/127.0.0.1:{port}"
    with sessions({"listen": [ep]}, {"connect": [ep]}, {"connect": [ep], "mode": "client"}) as (
        drone,
        ground,
        rogue,
    ):
        sub = AsyncSubscriber(drone, ks.cmd, maxsize=65536)
        captured: list[bytes] = []
        rogue_sub = rogue.declare_subscriber(
            ks.cmd, lambda s: captured.append(s.payload.to_bytes())
        )
        pub = ground.declare_publisher(
            ks.cmd, congestion_control=zenoh.CongestionControl.BLOCK, express=True
        )
        rpub = rogue.declare_publisher(ks.cmd, congestion_control=zenoh.CongestionControl.BLOCK)
        assert await probe(pub, sub)
        await wait_until(lambda: len(captured) > 0, 2.0)
        captured.clear()
        dec = CommandCodec("d1", key)
        accepted: list[int] = []

        def consume():
            for r in sub.drain():
                with contextlib.suppress(ProtocolError):
                    accepted.append(dec.decode(r.payload).seq)

        enc = CommandCodec("d1", key, history=2)
        n_real = 200
        for k in range(n_real):
            pub.put(enc.encode(Command(k, 0.03 * k, 0.1, -0.1, 1.0)))
        await wait_until(lambda: len(captured) >= n_real and sub.qsize() >= n_real, 5.0)
        consume()
        assert accepted == list(range(n_real))
        real = list(captured)
        rng = random.Random(1)
        forged_codec = CommandCodec("d1", generate_key())  # right drone, wrong key
        other = [
            CommandCodec("d2", key),
            CommandCodec("d2", key2),
        ]  # another drone (shared / own key)
        n_each = 2500
        t0 = dec.stats.bad_mac + dec.stats.replayed + dec.stats.malformed
        for i in range(n_each):
            # forged: random bytes, or well-formed with a wrong key and a fresh seq
            if i % 2:
                rpub.put(rng.randbytes(rng.randrange(0, 60)))
            else:
                rpub.put(forged_codec.encode(Command(n_real + i, 99.0, 0.5, 0.5, 2.0)))
            rpub.put(rng.choice(real))  # replay
            b = bytearray(rng.choice(real))  # tampered copy: flip one bit, or raise the seq
            b[rng.randrange(len(b))] ^= 1 << rng.randrange(8)
            rpub.put(bytes(b))
            rpub.put(other[i % 2].encode(Command(n_real + i, 99.0, 0.5, 0.5, 2.0)))  # other drone
            if i % 250 == 0:
                consume()
                await asyncio.sleep(0)
        n_rogue = 4 * n_each
        await wait_until(
            lambda: (
                dec.stats.bad_mac + dec.stats.replayed + dec.stats.malformed - t0 + sub.qsize()
                >= n_rogue
            ),
            10.0,
        )
        consume()
        s = dec.stats
        rejected = s.bad_mac + s.replayed + s.malformed - t0
        print(
            f"\nrogue: sent {n_rogue}, accepted {len(accepted) - n_real}, rejected {rejected} ({s.as_dict()}), subscriber drops {sub.dropped}"
        )
        assert accepted == list(range(n_real))  # 0 rogue accepted
        assert sub.dropped == 0 and rejected == n_rogue  # every rogue packet counted
        assert s.replayed >= n_each
        ks2  # noqa: B018 - the other drone's key space is only used for addressing
        rogue_sub.undeclare()
        sub.close()


async def test_two_sessions_through_relay_with_loss_and_delay():
    ks = KeySpace("d1")
    key = generate_key()
    p_ground, p_relay = free_tcp_port(), free_tcp_port()
    delay, loss = 0.05, 0.2
    with sessions({"listen": [f"tcp/127.0.0.1:{p_ground}"]}) as (ground,):
        proc = subprocess.Popen(
            [sys.executable, "-m", "protocol.relay", "--drone", "d1", "--profile", "ideal", "--set", f"delay={delay}",
             "--set", f"loss={loss}", "--listen", f"tcp/127.0.0.1:{p_relay}", "--connect", f"tcp/127.0.0.1:{p_ground}",
             "--seed", "3", "--duration", "30"],
            cwd=ROOT, stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)},
        )  # fmt: skip
        try:
            line = await asyncio.to_thread(proc.stdout.readline)
            assert json.loads(line)["ready"]
            with sessions({"connect": [f"tcp/127.0.0.1:{p_relay}"]}) as (drone,):
                sub = AsyncSubscriber(drone, ks.link_cmd, maxsize=4096)
                direct = AsyncSubscriber(drone, ks.cmd, maxsize=4096)
                pub = command_publisher(ground, ks.cmd)
                assert await probe(pub, sub, timeout=10.0)
                enc, dec = CommandCodec("d1", key), CommandCodec("d1", key)
                n = 400
                for k in range(n):
                    pub.put(enc.encode(Command(k, time.monotonic(), 0.0, 0.0)))
                    await asyncio.sleep(0.003)
                await asyncio.sleep(delay + 0.3)
                delays = []
                for r in sub.drain():
                    with contextlib.suppress(ProtocolError):
                        cmd = dec.decode(r.payload)
                        delays.append(r.t_rx - cmd.t_send)
                delays.sort()
                frac = len(delays) / n
                med = delays[len(delays) // 2]
                print(f"\nrelay: delivered {frac:.3f} (expected {1 - loss}), delay median {med * 1e3:.1f} ms, "
                      f"min {delays[0] * 1e3:.1f} ms, max {delays[-1] * 1e3:.1f} ms (configured {delay * 1e3:.0f} ms)")  # fmt: skip
                assert abs(frac - (1 - loss)) < 0.07
                assert delay <= delays[0] and med < delay + 0.025
                sub.close()
                direct.close()
                pub.undeclare()
        finally:
            proc.send_signal(signal.SIGTERM)
            out, _ = await asyncio.to_thread(proc.communicate, timeout=10)
        stats = json.loads(out.strip().splitlines()[-1])["stats"]
        assert stats["sent"] >= 400 and abs(stats["drop_loss"] / stats["sent"] - loss) < 0.07
        assert proc.returncode == 0


PEER = textwrap.dedent(
    """
    import sys, time
    from protocol.zenoh_transport import open_session, declare_token
    s = open_session(connect=[sys.argv[1]])
    tok = declare_token(s, sys.argv[2])
    print("ready", flush=True)
    time.sleep(60)
    """
)


@pytest.mark.parametrize("proto", ["udp", "tcp"])
async def test_liveliness_reports_killed_peer(proto):
    ks = KeySpace("d1")
    port = free_udp_port() if proto == "udp" else free_tcp_port()
    ep = f"{proto}/127.0.0.1:{port}"
    with sessions({"listen": [ep]}) as (ground,):
        mine = declare_token(ground, ks.liveliness("ground"))
        watch = LivelinessWatcher(ground, ks.liveliness_all)
        proc = subprocess.Popen([sys.executable, "-c", PEER, ep, ks.liveliness("drone")], cwd=ROOT, stdout=subprocess.PIPE, text=True,
                                env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
        try:
            assert (await asyncio.to_thread(proc.stdout.readline)).strip() == "ready"
            assert await wait_until(lambda: ks.liveliness("drone") in watch.alive, 5.0)
            watch.drain()
            t_kill = time.monotonic()
            proc.kill()  # SIGKILL: no goodbye on the wire
            gone = await wait_until(
                lambda: ks.liveliness("drone") not in watch.alive, 5.0, step=0.005
            )
            dt = time.monotonic() - t_kill
            ev = [e for e in watch.drain() if not e.alive]
            print(f"\nliveliness ({proto}): killed peer reported gone after {dt * 1e3:.0f} ms")
            assert gone and ev and ev[0].key == ks.liveliness("drone")
            assert dt < 1.6
            assert ks.liveliness("ground") in watch.alive  # our own token is seen too
        finally:
            proc.kill()
            proc.wait(timeout=5)
            watch.close()
            mine.undeclare()


def test_auth_errors_are_protocol_errors():
    assert issubclass(AuthError, ProtocolError)


# -- zenoh as deployed: config files, the router, clients (docs/protocol.md "Deployment") ----

ROUTER_JSON5 = ROOT / "deploy" / "zenoh" / "router.json5"


def _json(conf, key):
    return json.loads(conf.get_json(key))


def test_config_file_is_the_base_and_our_settings_go_on_top(tmp_path):
    from protocol.zenoh_transport import make_config

    f = tmp_path / "z.json5"
    f.write_text(textwrap.dedent("""\
        // a json5 file: comments, unquoted keys, trailing commas
        {
          mode: "router",
          connect: { endpoints: ["tcp/10.0.0.1:7447"] },
          transport: { link: { tx: { lease: 3000 } } },
          queries_default_timeout: 1234,
        }
        """))
    c = make_config(mode="client", config_file=f)
    assert _json(c, "mode") == "client"  # the mode is always ours
    assert _json(c, "connect/endpoints") == ["tcp/10.0.0.1:7447"]  # none given: the file's
    assert _json(c, "listen/endpoints") == []  # the file is silent: none (not zenoh's tcp/[::]:0)
    assert _json(c, "transport/link/tx/lease") == 3000  # the file's, not our 1 s
    assert _json(c, "transport/link/tx/keep_alive") == 4
    assert _json(c, "scouting/multicast/enabled") is False  # project default where it is silent
    assert _json(c, "scouting/gossip/enabled") is False
    assert _json(c, "queries_default_timeout") == 1234
    c = make_config(connect=["tcp/127.0.0.1:1"], config_file=str(f),
                    extra={"transport/link/tx/lease": 500})
    assert _json(c, "connect/endpoints") == ["tcp/127.0.0.1:1"]  # given: replaces the file's
    assert _json(c, "mode") == "peer" and _json(c, "transport/link/tx/lease") == 500  # extra last
    # without a file (or with ""): exactly the old defaults
    for cf in (None, ""):
        c = make_config(config_file=cf)
        assert _json(c, "listen/endpoints") == [] and _json(c, "transport/link/tx/lease") == 1000
    # the deployed router file: router mode, the project's lease, nothing scouted
    c = make_config(mode="router", config_file=ROUTER_JSON5)
    assert _json(c, "listen/endpoints") == ["tcp/0.0.0.0:7447"]
    assert _json(c, "transport/link/tx/lease") == 1000
    assert _json(c, "scouting/multicast/enabled") is False and _json(c, "scouting/gossip/enabled") is False


@pytest.mark.parametrize("text,needle", [
    (None, "no such file"),
    ("{ mode: 'peer', ", "line 1, column 17: expected"),
    ("{ modee: 'peer' }", "unknown field `modee`"),
    ("{ transport: { link: { tx: { lease: 'soon' } } } }", "line 1, column"),
])
def test_config_file_errors_name_the_file(tmp_path, text, needle):
    from mambo.errors import ConfigError
    from protocol.zenoh_transport import make_config

    f = tmp_path / "bad.json5"
    if text is not None:
        f.write_text(text)
    with pytest.raises(ConfigError) as ei:
        make_config(config_file=f)
    msg = str(ei.value)
    assert str(f) in msg and needle in msg and "\n" not in msg and ".rs:" not in msg, msg


def _exchanged(a, b, n=100):
    got = []
    sub = b.declare_subscriber("mambo/t/x", lambda s: got.append(1))
    pub = a.declare_publisher("mambo/t/x")
    t_end = time.monotonic() + 5  # routes established when a probe arrives
    while time.monotonic() < t_end and not got:
        pub.put(b"probe")
        time.sleep(0.02)
    time.sleep(0.2)
    got.clear()
    for _ in range(n):
        pub.put(b"x")
        time.sleep(0.002)
    time.sleep(0.5)
    sub.undeclare()
    pub.undeclare()
    return len(got)


def test_through_the_deployed_router_clients_exchange_everything_peers_nothing():
    """Why the deployment uses clients: since zenoh 1.9 a router does not forward between
    two peers of its south region (they should meet directly; ours neither gossip nor
    listen). If this starts failing on the peer side, zenoh changed: revisit the docs."""
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_session(listen=[ep], mode="router", config_file=ROUTER_JSON5)
    try:
        with sessions({"connect": [ep], "mode": "client"}, {"connect": [ep], "mode": "client"}) as (a, b):
            assert _exchanged(a, b) == 100
        with sessions({"connect": [ep]}, {"connect": [ep]}) as (a, b):
            assert _exchanged(a, b, n=20) == 0
    finally:
        router.close()


CLIENT = textwrap.dedent(
    """
    import sys, time
    from protocol.zenoh_transport import open_session, declare_token
    s = open_session(connect=[sys.argv[1]], mode="client")
    tok = declare_token(s, sys.argv[2])
    print("ready", flush=True)
    time.sleep(60)
    """
)


async def test_frozen_client_gone_through_the_router_within_its_lease():
    """A client that stops answering (SIGSTOP: the socket stays open, no keep-alives) is
    declared gone by the router after the client's own 1 s lease (open_session's default):
    its liveliness token disappears for the others within about a second."""
    ks = KeySpace("d1")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    router = open_session(listen=[ep], mode="router", config_file=ROUTER_JSON5)
    proc = None
    try:
        with sessions({"connect": [ep], "mode": "client"}) as (ground,):
            watch = LivelinessWatcher(ground, ks.liveliness_all)
            proc = subprocess.Popen([sys.executable, "-c", CLIENT, ep, ks.liveliness("drone")], cwd=ROOT,
                                    stdout=subprocess.PIPE, text=True, env={**os.environ, "PYTHONPATH": str(ROOT)})  # fmt: skip
            assert (await asyncio.to_thread(proc.stdout.readline)).strip() == "ready"
            assert await wait_until(lambda: ks.liveliness("drone") in watch.alive, 5.0)
            t_stop = time.monotonic()
            proc.send_signal(signal.SIGSTOP)
            gone = await wait_until(lambda: ks.liveliness("drone") not in watch.alive, 5.0, step=0.005)
            dt = time.monotonic() - t_stop
            print(f"\nthrough the router: frozen client reported gone after {dt * 1e3:.0f} ms")
            assert gone and 0.5 < dt < 2.0
            watch.close()
    finally:
        if proc is not None:
            proc.kill()
            proc.wait(timeout=5)
        router.close()


async def test_frozen_router_noticed_within_its_lease(tmp_path):
    """router.json5 sets the 1 s lease: when the router stops answering (SIGSTOP of
    ``groundstation router``), its clients drop the link after about a second, and every
    token seen through it disappears (zenoh's default lease: 10 s)."""
    ks = KeySpace("d1")
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    router = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "router", "--config",
                               str(ROUTER_JSON5), "--listen", ep], cwd=ROOT, env=env,
                              stdout=subprocess.PIPE, text=True)
    try:
        line = await asyncio.to_thread(router.stdout.readline)
        assert "ready" in line and ep in line, line
        with sessions({"connect": [ep], "mode": "client"}, {"connect": [ep], "mode": "client"}) as (ground, drone):
            watch = LivelinessWatcher(ground, ks.liveliness_all)
            tok = declare_token(drone, ks.liveliness("drone"))
            assert await wait_until(lambda: ks.liveliness("drone") in watch.alive, 5.0)
            t_stop = time.monotonic()
            router.send_signal(signal.SIGSTOP)
            gone = await wait_until(lambda: ks.liveliness("drone") not in watch.alive, 5.0, step=0.005)
            dt = time.monotonic() - t_stop
            print(f"\nfrozen router noticed after {dt * 1e3:.0f} ms")
            assert gone and 0.5 < dt < 2.0
            router.send_signal(signal.SIGCONT)
            tok.undeclare()
            watch.close()
        router.send_signal(signal.SIGTERM)
        assert router.wait(timeout=10) == 0
    finally:
        if router.poll() is None:
            router.kill()
            router.wait(timeout=5)


def test_zenoh_settings_in_both_tomls(tmp_path):
    """station.zenoh_mode/zenoh_config and runtime.zenoh_mode/zenoh_config: the mode is peer
    or client, a relative file is relative to the TOML file, the CLI behind a router
    connects to the station's connect endpoints."""
    from drone_emulator.config import EmulatorConfig
    from groundstation.config import StationConfig, client_endpoints
    from mambo.errors import ConfigError

    (tmp_path / "gs.toml").write_text('[station]\nlisten = []\nconnect = ["tls/10.0.0.1:7447"]\n'
                                      'zenoh_mode = "client"\nzenoh_config = "z/client.json5"\n')
    (tmp_path / "emu.toml").write_text('[runtime]\nzenoh_mode = "client"\nzenoh_config = "c.json5"\n')
    gs = StationConfig.from_toml(tmp_path / "gs.toml")
    assert gs.zenoh_mode == "client" and gs.zenoh_config == str(tmp_path / "z" / "client.json5")
    assert client_endpoints(gs) == ["tls/10.0.0.1:7447"]
    assert client_endpoints(StationConfig()) == ["tcp/127.0.0.1:7447"]
    rt = EmulatorConfig.from_toml(tmp_path / "emu.toml").runtime
    assert rt.zenoh_mode == "client" and rt.zenoh_config == str(tmp_path / "c.json5")
    assert EmulatorConfig().runtime.zenoh_config == StationConfig().zenoh_config == ""
    with pytest.raises(ConfigError, match="station.zenoh_mode"):
        StationConfig.from_dict({"station": {"zenoh_mode": "router"}})
    with pytest.raises(ConfigError, match="runtime.zenoh_mode"):
        EmulatorConfig.from_dict({"runtime": {"zenoh_mode": "broker"}})
