"""Issue 12: the attack suite. A real station and emulator as processes (experiments.soak.Rig),
hovering; the attacker is another process with its own plain zenoh session (not the
project's client) on the same network. Figures are printed (``SECURITY ...`` lines) for
docs/security.md; the asserts are generous (a shared machine), the counts exact."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import textwrap
import time

import pytest

from experiments.soak import Rig
from protocol.auth import OperatorCodec
from protocol.messages import OperatorRequest

ATTACKER = textwrap.dedent('''
    import json, os, sys, time
    import msgpack, zenoh
    mode, eps, arg = sys.argv[1], json.loads(sys.argv[2]), json.loads(sys.argv[3])
    conf = zenoh.Config()
    conf.insert_json5("mode", '"peer"')
    conf.insert_json5("connect/endpoints", json.dumps(eps))
    conf.insert_json5("scouting/multicast/enabled", "false")
    s = zenoh.open(conf)
    out = {}

    def ready():  # the session talks to the rig's peers: their liveliness tokens answer
        t_end = time.monotonic() + 10.0
        while time.monotonic() < t_end:
            if any(r.ok is not None for r in s.liveliness().get("mambo/1/alive/*", timeout=1.0)):
                return
            time.sleep(0.02)

    def route(decl):  # a publisher / querier once zenoh routes it to a subscriber / queryable
        t_end = time.monotonic() + 10.0  # (not routed by then: the test's counts say so)
        while not decl.matching_status.matching and time.monotonic() < t_end:
            time.sleep(0.005)
        return decl

    ready()

    def paced(pub, make, n, rate):
        t0 = time.monotonic()
        for i in range(n):
            pub.put(make(i))
            time.sleep(max(0.0, t0 + (i + 1) / rate - time.monotonic()))
        return n

    if mode == "spoof_mocap":  # frames 30 cm off: plain, another key, another drone's key
        from protocol.auth import SealCodec
        from protocol.messages import MocapFrame
        from protocol.wire import encode_message
        x, y, z = arg["pos"]
        pub = route(s.declare_publisher("mambo/1/mocap"))
        frame = lambda i: MocapFrame(10**6 + i, time.monotonic(), x + 0.3, y, z, 1.0, 0.0, 0.0, 0.0)
        other = SealCodec(MocapFrame, "1", os.urandom(32), counter0=2**63)
        drone2 = SealCodec(MocapFrame, "2", bytes.fromhex(arg["key2"]), counter0=2**63)
        out["plain"] = paced(pub, lambda i: encode_message(frame(i)), 240, 240)
        out["other_key"] = paced(pub, lambda i: other.encode(frame(i)), 240, 240)
        out["other_drone"] = paced(pub, lambda i: drone2.encode(frame(i)), 240, 240)
    elif mode == "forged_telemetry":  # the drone "crashed" / "landed": plain and another key
        from protocol.auth import SealCodec
        from protocol.messages import DroneTelemetry
        from protocol.wire import encode_message
        pub = route(s.declare_publisher("mambo/1/telemetry/drone"))
        tel = lambda i, m: DroneTelemetry(1e6 + i, m, *([0.0] * 13))
        other = SealCodec(DroneTelemetry, "1", os.urandom(32), counter0=2**63)
        out["plain"] = paced(pub, lambda i: encode_message(tel(i, "crashed")), 150, 100)
        out["other_key"] = paced(pub, lambda i: other.encode(tel(i, "landed")), 150, 100)
    elif mode == "replay":  # captured requests, replayed where they were not meant to go
        res, codes = [], []
        for key, hexp in arg["requests"]:
            q = route(s.declare_querier(key, timeout=3.0))
            reps = [msgpack.unpackb(r.ok.payload.to_bytes())
                    for r in q.get(payload=bytes.fromhex(hexp)) if r.ok is not None]
            q.undeclare()
            res.append([r[2] for r in reps])
            codes.append([r[4].get("code") for r in reps])
        out["replies"], out["codes"] = res, codes
    elif mode == "record":  # sniff commands, mocap and drone telemetry (no key needed)
        got = {"cmd": [], "mocap": [], "tel": []}
        subs = [s.declare_subscriber(k, lambda smp, n=n: got[n].append(smp.payload.to_bytes().hex()))
                for n, k in (("cmd", "mambo/1/cmd"), ("mocap", "mambo/1/mocap"),
                             ("tel", "mambo/1/telemetry/drone"))]
        time.sleep(arg["seconds"])
        for sub in subs:
            sub.undeclare()
        json.dump(got, open(arg["path"], "w"))
        out = {k: len(v) for k, v in got.items()}
    elif mode == "put":  # replay recorded samples on a key, paced
        rec = json.load(open(arg["path"]))[arg["what"]]
        pub = route(s.declare_publisher(arg["key"]))
        out["sent"] = paced(pub, lambda i: bytes.fromhex(rec[i]), len(rec), arg["rate"])
    elif mode == "station":  # a station that holds the key, with its own epoch (old or new)
        from protocol.auth import CommandCodec
        from protocol.messages import Command
        c = CommandCodec("1", bytes.fromhex(arg["key"]), boot=arg["boot"])
        pub = route(s.declare_publisher("mambo/1/cmd"))
        seq0, t0 = arg["seq0"], time.monotonic()
        out["sent"] = paced(pub, lambda i: c.encode(Command(
            seq0 + i, time.monotonic() - t0, 0.0, 0.0, arg["z"], arg["flags"], epoch=arg["epoch"])),
            arg["n"], 33.0)
    elif mode == "flood":  # random bytes, or random bytes behind a valid header (the MAC path)
        pub = route(s.declare_publisher("mambo/1/mocap"))
        head = bytes.fromhex(arg.get("prefix", ""))
        junk = [head + os.urandom(arg.get("size", 40) - len(head)) for _ in range(1000)]
        n, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < arg["seconds"]:
            for p in junk:
                pub.put(p)
            n += 1000
        out["garbage"] = n
        out["garbage_rate"] = n / (time.monotonic() - t0)
    elif mode == "oversize":  # paced, so that they arrive (the publisher drops on congestion)
        pub = route(s.declare_publisher("mambo/1/mocap"))
        big = os.urandom(65536)
        out["oversize"] = paced(pub, lambda i: big, arg["big"], 500)
    elif mode == "queries":
        route(s.declare_querier("mambo/1/ctl")).undeclare()
        q, t0 = 0, time.monotonic()
        while time.monotonic() - t0 < 2.0:
            s.get("mambo/1/ctl", payload=os.urandom(40), handler=lambda r: None)
            q += 1
            time.sleep(max(0.0, t0 + q / 2000 - time.monotonic()))
        out["queries"] = q
        out["query_rate"] = q / (time.monotonic() - t0)
    s.close()  # sends what is queued first (3000 paced puts then close: all 3000 arrived)
    print(json.dumps(out))
''')


def _attack(rig: Rig, mode: str, **arg: object) -> dict:
    script = rig.out / "attacker.py"
    script.write_text(ATTACKER)
    r = subprocess.run([sys.executable, str(script), mode, json.dumps([rig.ep, rig.ep_drone]), json.dumps(arg)],
                       env=rig.env, capture_output=True, text=True, timeout=120)
    assert r.returncode == 0, r.stderr
    return json.loads(r.stdout.strip().splitlines()[-1])


def _rss(pid: int) -> float:
    """Resident set size of a process (MiB), from /proc."""
    for ln in open(f"/proc/{pid}/status"):
        if ln.startswith("VmRSS:"):
            return int(ln.split()[1]) / 1024
    return float("nan")


def _log_lines(rig: Rig) -> int:
    return sum(1 for _ in open(rig.out / "groundstation.log", errors="replace"))


def _settled(rig: Rig, done, timeout: float = 15.0) -> dict:
    """The station's status once ``done(status)`` holds (the counters of an attack that just
    ended have caught up; polled every 0.1 s while collecting telemetry), or the last one after
    ``timeout`` s: the exact asserts on it then fail and say what was counted."""
    end = time.monotonic() + timeout
    while True:
        rig.pump(0.0)  # what arrived meanwhile (deviation, modes)
        st = rig.status()
        if (st and done(st)) or time.monotonic() >= end:
            rig.pump(0.0)
            return st
        rig.pump(0.1)


def _report(name: str, **kv: object) -> None:
    print(f"\nSECURITY {name}: " + ", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}"
                                            for k, v in kv.items()))


@pytest.fixture
def rig(tmp_path):
    # as deployed (deploy/systemd: --realtime): SCHED_FIFO where the host allows it, else the
    # processes say why and run on. Without it, a garbage flood on a machine already loaded
    # by other work starved the loop (tick p99 over the last 5 s 234 ms, 18 cm, mocap stale:
    # measured at load average 15); with it, 0.6 ms and 1.5 cm on the same machine.
    r = Rig(tmp_path / "rig", realtime=True)
    r.start()
    try:
        yield r
    finally:
        r.close()


def test_attacks_while_hovering(rig: Rig) -> None:
    ref = rig.takeoff()
    rig.pump(2.0)
    pos = (float(ref["x"]), float(ref["y"]), float(ref["z"]))
    key = bytes.fromhex(rig.key)

    def flying() -> None:
        assert rig.drone_mode() == "flight" and rig.station_mode() == "flight", rig.status()

    # 1. spoofed mocap: no key, another key, another drone's key
    st0, t0 = rig.status(), time.monotonic()
    out = _attack(rig, "spoof_mocap", pos=pos, key2=os.urandom(32).hex())
    rig.pump(1.0)
    st1 = rig.status()
    sent = sum(out.values())
    refused = st1["bad_mocap"] - st0["bad_mocap"]
    dev = rig.deviation(*pos, t0)
    _report("spoofed mocap", sent=sent, refused=refused, accepted=sent - refused, worst_deviation_m=dev)
    assert refused == sent  # every one refused: 0 accepted
    assert dev < 0.1 and st1["mocap"] == "fresh"
    flying()

    # 2. forged drone telemetry (crashed / landed)
    st0 = rig.status()
    out = _attack(rig, "forged_telemetry")
    sent = sum(out.values())
    st1 = _settled(rig, lambda st: st["bad_telemetry"] - st0["bad_telemetry"] >= sent)
    refused = st1["bad_telemetry"] - st0["bad_telemetry"]
    _report("forged drone telemetry", sent=sent, refused=refused, accepted=sent - refused)
    assert refused == sent
    flying()

    # 3. replays: the operator's estop for the station at the drone's queryable, a request
    # for the drone at the station, a drone request replayed at the drone
    seq = int(time.time()) + 10_000
    estop_station = OperatorCodec("1", key).encode(OperatorRequest(seq, 0.0, "estop"))
    land_drone = OperatorCodec("1", key, target="drone").encode(OperatorRequest(seq + 1, 0.0, "land"))
    status_drone = OperatorCodec("1", key, target="drone").encode(OperatorRequest(seq + 2, 0.0, "status"))
    out = _attack(rig, "replay", requests=[
        ("mambo/1/ctl/drone", estop_station.hex()), ("mambo/1/ctl", land_drone.hex()),
        ("mambo/1/ctl/drone", status_drone.hex()), ("mambo/1/ctl/drone", status_drone.hex())])
    rig.pump(1.0)
    _report("replays", replies=json.dumps(out["replies"]))
    assert out["replies"] == [[False], [False], [True], [False]]  # only the fresh status
    flying()

    # 4. garbage floods on the mocap key (as fast as a Python publisher goes): random 40-byte
    # samples (refused by the header check), then 116-byte ones behind a valid header (each
    # costs the callback a MAC). The lateness figures of docs/security.md are bench_flood's
    # (several attackers, 0.5 M puts/s); here the behaviour, with a sanity bound on timing.
    from protocol.messages import MocapFrame
    from protocol.wire import wire_prefix

    for what, arg in (("garbage flood", {"seconds": 5.0}),
                      ("header+garbage flood", {"seconds": 3.0, "size": 116, "prefix": wire_prefix(MocapFrame).hex()})):
        lines0, st0, t0 = _log_lines(rig), rig.status(), time.monotonic()
        out = _attack(rig, "flood", **arg)
        rig.pump(1.0)
        lines1, st1 = _log_lines(rig), rig.status()
        dev = rig.deviation(*pos, t0)
        forged = st1["mocap_forged"] - st0["mocap_forged"]
        _report(what, sent=out["garbage"], rate_per_s=out["garbage_rate"], reached_station=forged,
                accepted=0 if st1["bad_mocap"] - st0["bad_mocap"] == forged else "?",
                log_lines=lines1 - lines0, worst_deviation_m=dev, ticks=st1["ticks"] - st0["ticks"],
                late_p99_last_5s_ms=st1["late_p99_recent_ms"], late_max_last_5s_ms=st1["late_max_recent_ms"],
                mocap=st1["mocap"])
        assert forged > 0 and st1["bad_mocap"] - st0["bad_mocap"] == forged  # all refused: 0 accepted
        assert lines1 - lines0 < 50  # throttled, not one per rejected sample
        assert dev < 0.05 and st1["mocap"] == "fresh"  # issue 12: < 5 cm during every attack
        # the loop ticked on: no long gap (a sanity bound; bench/bench_flood.py measures p99)
        assert st1["ticks"] - st0["ticks"] > 0.8 * (time.monotonic() - t0) / 0.03
        assert st1["late_p99_recent_ms"] < 30.0
        flying()

    # 5. 64 KiB payloads: never copied out of zenoh nor queued by us; two bursts from two
    # attacker connections
    rss_n = _rss(rig.gs.pid)
    _attack(rig, "replay", requests=[])  # a peer that connects and leaves: the baseline
    rig.pump(1.0)
    rss0, st0 = _rss(rig.gs.pid), rig.status()
    deltas = []
    for _ in range(2):
        r0 = _rss(rig.gs.pid)
        out = _attack(rig, "oversize", big=2000)
        rig.pump(1.0)
        deltas.append(_rss(rig.gs.pid) - r0)
    rss1, st1 = _rss(rig.gs.pid), rig.status()
    over = st1["mocap_oversize"] - st0["mocap_oversize"]
    _report("oversize", sent=2 * out["oversize"], refused_by_us=over, peer_session_mib=rss0 - rss_n,
            first_burst_mib=deltas[0], second_burst_mib=deltas[1], rss_after_mib=rss1)
    assert st1["bad_mocap"] - st0["bad_mocap"] == over  # none accepted
    # the goal (issue 12): RSS back within 2 MiB. Shared memory off (protocol.zenoh_transport):
    # zenoh's own max_message_size (32 KiB) then drops them in its receive path; with SHM on,
    # each connecting attacker's pool was mapped and kept (+19 MiB per burst).
    assert max(deltas) < 2.0
    flying()

    # 6. a query flood (garbage at ~2000/s): answered or dropped, one throttled line
    lines0, st0 = _log_lines(rig), rig.status()
    out = _attack(rig, "queries")
    rig.pump(1.0)
    lines1, st1 = _log_lines(rig), rig.status()
    _report("query flood", sent=out["queries"], rate_per_s=out["query_rate"],
            refused=st1["bad_requests"] - st0["bad_requests"],
            dropped=st1["requests_dropped"] - st0["requests_dropped"], log_lines=lines1 - lines0,
            late_p99_ms=st1["late_p99_ms"])
    assert lines1 - lines0 < 20
    flying()
    assert rig.land()


def _log_with(rig: Rig, text: str) -> list[str]:
    return [ln for ln in open(rig.out / "groundstation.log", errors="replace") if text in ln]


def _drone_status(rig: Rig) -> dict:
    """The emulator's own status (``ctl/drone``; unbound, read-only): its boot id and clock."""
    from protocol.messages import OperatorReply
    from protocol.wire import decode_message

    op = OperatorCodec("1", bytes.fromhex(rig.key), target="drone")
    for _ in range(50):
        req = op.encode(OperatorRequest(int(time.time() * 1000) & 0xFFFFFFFF, 0.0, "status"))
        for r in rig.session.get("mambo/1/ctl/drone", payload=req, timeout=2.0):
            if r.ok is not None:
                rep = decode_message(OperatorReply, r.ok.payload.to_bytes())
                if rep.ok:
                    return dict(rep.data)
        time.sleep(0.2)
    raise AssertionError("no status from the emulator")


def _link(rig: Rig) -> dict:
    """The drone's command counters as its newest telemetry reports them (via the station)."""
    st = rig.status()
    return {k: int(st.get(k) or 0) for k in ("drone_accepted", "drone_bad_mac", "drone_replayed", "drone_fenced")}


@pytest.fixture
def zrig(tmp_path):
    """A rig whose commands go over zenoh (``command_udp = ""``): what an attacker on the
    zenoh network can record without privileges."""
    r = Rig(tmp_path / "rig")
    r.emu_cfg.write_text(r.emu_cfg.read_text().replace('command_udp = "auto"', 'command_udp = ""'))
    r.start()
    try:
        yield r
    finally:
        r.close()


def test_replays_across_restarts_and_fencing(zrig: Rig) -> None:
    """Issue 12 item 2: nothing recorded before a restart of either side is accepted after
    it; an older station is fenced off while a newer one flies; requests are bound to the
    instance and expire."""
    from protocol.vocab import CommandFlags

    rig = zrig

    key = bytes.fromhex(rig.key)
    ref = rig.takeoff()
    pos = (float(ref["x"]), float(ref["y"]), float(ref["z"]))
    rec = str(rig.out / "recorded.json")
    st = rig.status()
    epoch0, t_st = int(st["epoch"]), float(st["now"])
    # an authentic operator request, bound to this station and still valid: captured
    seq = int(time.time()) - 40  # inside the station's replay window, below the CLI's next seqs
    ops = OperatorCodec("1", key)
    # (a seq a minute ahead: still new to the restarted station's window when replayed there)
    captured_land = ops.encode(OperatorRequest(seq + 100, 0.0, "land", {}, epoch0, t_st + 55.0))
    n = _attack(rig, "record", seconds=3.0, path=rec)
    t_recorded = time.monotonic()
    _report("recorded", **n)
    assert n["cmd"] > 50 and n["mocap"] > 200 and n["tel"] > 20

    # 1. an old station (a lower epoch, holding the key, the drone's real boot id) while this one flies
    boot0 = int(_drone_status(rig)["boot"])
    l0, t0 = _link(rig), time.monotonic()
    out = _attack(rig, "station", key=rig.key, boot=boot0, epoch=epoch0 - 3600, seq0=seq, z=0.3,
                  flags=int(CommandFlags.ARM | CommandFlags.LAND), n=100)
    # the drone's counters reach the station in its telemetry (50 Hz) and status
    _settled(rig, lambda st: int(st.get("drone_fenced") or 0) - l0["drone_fenced"] >= out["sent"])
    l1 = _link(rig)
    dev = rig.deviation(*pos, t0)
    fenced = l1["drone_fenced"] - l0["drone_fenced"]
    _report("old station (lower epoch)", sent=out["sent"], fenced=fenced, accepted=out["sent"] - fenced,
            worst_deviation_m=dev, late_p99_ms=rig.status().get("late_p99_ms"))
    assert fenced == out["sent"]
    assert rig.drone_mode() == "flight" and rig.station_mode() == "flight" and dev < 0.1
    assert int(rig.status()["drone_epoch"]) == epoch0  # the drone follows this station

    # 2. an expired request and a request made for this station replayed at the drone. The
    # expired one (expiry before the capture's station clock) gets its seq now: 40 s below the
    # CLI's, it must still be inside the station's 64-seq window when it arrives (taken at the
    # capture, the steps above left it outside on a loaded host: refused as "auth", a replay)
    expired = ops.encode(OperatorRequest(int(time.time()) - 40, 0.0, "land", {}, epoch0, t_st - 1.0))
    out = _attack(rig, "replay", requests=[("mambo/1/ctl", expired.hex()),
                                           ("mambo/1/ctl/drone", captured_land.hex())])
    _report("expired / cross-target", codes=json.dumps(out["codes"]))
    assert out["replies"] == [[False], [False]] and out["codes"][0] == ["expired"]
    assert rig.drone_mode() == "flight"

    # 3. a NEWER station takes the drone over: the drone follows it, this one steps down
    epoch1 = epoch0
    out = _attack(rig, "station", key=rig.key, boot=boot0, epoch=epoch1 + 1, seq0=seq, z=float(ref["z"]),
                  flags=int(CommandFlags.ARM), n=30)
    rig.pump(0.5)
    down = _log_with(rig, f"stepped_down drone=1 epoch={epoch1} drone_epoch={epoch1 + 1} mode=flight")
    _report("newer station", sent=out["sent"], stepped_down_events=len(down),
            station_mode=rig.station_mode(), log=down[0].strip()[24:] if down else None)
    assert len(down) == 1 and rig.station_mode() == "idle"
    # it stopped commanding the drone; it may now serve as a standby (groundstation.standby),
    # which withdraws its liveliness token: either way a take-off through it is refused
    code, rep = rig.ask("takeoff")
    assert code != 0, rep
    # with nobody commanding it any more, the drone's own watchdog lands it
    assert rig.wait(lambda: rig.drone_mode() in ("landing", "landed", "idle"), 10.0)

    # 4. replay to a RESTARTED station: recorded mocap and telemetry, the captured request
    # the recording is older than the station's freshness bound (steps 1-3 took most of it)
    time.sleep(max(0.0, t_recorded + SEAL_GAP - time.monotonic()))
    rig.kill("gs")
    rig.restart("gs")
    assert rig.wait(lambda: bool(rig.status()), 30.0), "restarted station not up"
    st0 = rig.status()
    assert int(st0["epoch"]) > epoch0
    m = _attack(rig, "put", path=rec, what="mocap", key="mambo/1/mocap", rate=240)
    t = _attack(rig, "put", path=rec, what="tel", key="mambo/1/telemetry/drone", rate=100)
    out = _attack(rig, "replay", requests=[("mambo/1/ctl", captured_land.hex())])
    st1 = _settled(rig, lambda st: st["bad_mocap"] + st["mocap_stale"] - st0["bad_mocap"] - st0["mocap_stale"]
                   >= m["sent"] and st["bad_telemetry"] + st["telemetry_stale"] - st0["bad_telemetry"]
                   - st0["telemetry_stale"] >= t["sent"])
    # refused in the zenoh callback (counter not above the live stream's: no queue slot) or by
    # the node (below the start floor or the high-water mark)
    moc_ref = {k: st1[k] - st0[k] for k in ("bad_mocap", "mocap_stale")}
    tel_ref = {k: st1[k] - st0[k] for k in ("bad_telemetry", "telemetry_stale")}
    _report("replay to a restarted station", mocap_sent=m["sent"], mocap_refused=json.dumps(moc_ref),
            telemetry_sent=t["sent"], telemetry_refused=json.dumps(tel_ref), request=json.dumps(out["codes"]))
    assert sum(moc_ref.values()) == m["sent"]  # every one refused
    assert sum(tel_ref.values()) == t["sent"]
    assert out["codes"] == [["other_instance"]]
    assert st1["mode"] == "idle" and st1["mocap"] == "fresh" and not st1.get("stepped_down")

    # 5. replay of recorded commands to a RESTARTED emulator (the station idle: sends nothing)
    rig.kill("em")
    rig.restart("em")
    assert rig.wait(lambda: int(_drone_status(rig)["boot"]) != boot0, 30.0)
    rig.pump(1.0)
    l0 = _link(rig)
    c = _attack(rig, "put", path=rec, what="cmd", key="mambo/1/cmd", rate=33)
    _settled(rig, lambda st: int(st.get("drone_bad_mac") or 0) + int(st.get("drone_accepted") or 0)
             - l0["drone_bad_mac"] - l0["drone_accepted"] >= c["sent"])
    rig.pump(0.2)  # the mode after the last command
    l1 = _link(rig)
    _report("replay to a restarted emulator", sent=c["sent"],
            bad_mac=l1["drone_bad_mac"] - l0["drone_bad_mac"], accepted=l1["drone_accepted"] - l0["drone_accepted"],
            drone_mode=rig.drone_mode())
    assert l1["drone_accepted"] == l0["drone_accepted"] == 0
    assert l1["drone_bad_mac"] - l0["drone_bad_mac"] == c["sent"]
    assert rig.drone_mode() == "idle"


SEAL_GAP = 2.5
"""Seconds between the recording and the station's restart: more than SEAL_FRESHNESS."""



async def test_header_gate_refuses_garbage_before_the_mac() -> None:
    """The cheapest reject (issue 12, flood): a sample without the fixed header of a sealed
    mocap frame is refused before its MAC is computed; one with the header but a wrong MAC
    by the MAC; an authentic frame passes. Two real zenoh sessions on loopback."""
    import asyncio

    from protocol.auth import SealCodec, seal_counter, seal_counter0
    from protocol.messages import MocapFrame
    from protocol.wire import wire_prefix
    from protocol.zenoh_transport import AsyncSubscriber, free_tcp_port, open_session

    key = bytes(range(32))
    seal = SealCodec(MocapFrame, "1", key, counter0=seal_counter0(time.time()))
    verify = SealCodec(MocapFrame, "1", key).verify
    macs = []

    def accept(data: bytes) -> bool:
        macs.append(len(data))
        return verify(data)

    head = wire_prefix(MocapFrame)
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    a, b = open_session(listen=[ep]), open_session(connect=[ep])
    try:
        sub = AsyncSubscriber(a, "mambo/1/mocap", loop=asyncio.get_running_loop(), max_bytes=512,
                              accept=accept, counter=seal_counter, prefix=head)
        pub = b.declare_publisher("mambo/1/mocap")
        t_end = time.monotonic() + 10.0
        while not pub.matching_status.matching and time.monotonic() < t_end:  # routed to the subscriber
            await asyncio.sleep(0.005)
        good = [seal.encode(MocapFrame(i, 0.0, 0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0)) for i in range(10)]
        assert all(g.startswith(head) for g in good)
        for i in range(100):
            pub.put(os.urandom(40))
            pub.put(head + os.urandom(113))
            if i % 10 == 0:
                pub.put(good[i // 10])
        t_end = time.monotonic() + 5.0
        while time.monotonic() < t_end and sub.refused + sub.received < 210:
            await asyncio.sleep(0.02)
        got = sub.drain()
        _report("header gate", refused=sub.refused, macs_computed=len(macs), queued=len(got))
        assert sub.refused == 200 and len(got) == 10
        assert len(macs) == 110  # the 100 header-less samples cost no MAC
        sub.close()
    finally:
        b.close()
        a.close()


def test_zenoh_source_info_is_the_publishers_claim() -> None:
    """Why the flood limit is not per zenoh source (docs/security.md, "Per-source rate
    limit"): a sample's ``source_info`` is None unless the publisher sets it, and a third
    session can set another session's publisher id; the receiver cannot tell."""
    from protocol.zenoh_transport import free_tcp_port, open_session

    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    rx, honest, mallory = open_session(listen=[ep]), open_session(connect=[ep]), open_session(connect=[ep])
    try:
        import zenoh

        got: list = []
        sub = rx.declare_subscriber("mambo/1/mocap", lambda s: got.append((bytes(s.payload), s.source_info)))
        pub_h = honest.declare_publisher("mambo/1/mocap")
        pub_m = mallory.declare_publisher("mambo/1/mocap")
        t_end = time.monotonic() + 10.0
        while not (pub_h.matching_status.matching and pub_m.matching_status.matching) and time.monotonic() < t_end:
            time.sleep(0.005)
        pub_h.put(b"x")
        pub_m.put(b"y", source_info=zenoh.SourceInfo(pub_h.id, 1))
        t_end = time.monotonic() + 5.0
        while len(got) < 2 and time.monotonic() < t_end:
            time.sleep(0.02)
        by = dict(got)  # the two sessions' samples may arrive in either order
        assert len(got) == 2 and by[b"x"] is None  # nothing by default
        assert str(by[b"y"].source_id) == str(pub_h.id) != str(pub_m.id)  # the honest one's id, forged
        sub.undeclare()
    finally:
        for s in (mallory, honest, rx):
            s.close()


def test_late_below_counts_give_window_quantiles() -> None:
    """``status``'s ``late_below_ms`` (the flood bench's windowed lateness): cumulative tick
    counts below each edge, exact at the histogram's bins, above 10 ms too."""
    from groundstation.daemon import late_below
    from groundstation.pacing import LatenessStats

    st = LatenessStats()
    for late in [0.00005] * 90 + [0.0015] * 8 + [0.004, 0.025]:
        st.add(late)
    got = dict(kv.split(":") for kv in late_below(st).split())
    assert got["0.1"] == "90" and got["1"] == "90" and got["2"] == "98" and got["5"] == "99"
    assert got["20"] == "99" and got["30"] == "100" and got["1000"] == "100"
