"""Fleet mocap frames (issue 14.2): every rigid body of one capture instant in one sample,
each body authenticated for its own drone (docs/protocol.md section 3b).

The codec (pure), then real processes on loopback: ``drone-emulator run --fleet 3`` with
``runtime.fleet_mocap = "frame"`` and ``groundstation run`` of a generated fleet config (its
commands batched per tick, docs/protocol.md 2b); a third session forges one body of a
frame: a counted rejection for that drone alone.
"""

from __future__ import annotations

import json
import math
import os
import secrets
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

from mambo.errors import AuthError, ProtocolError
from protocol.auth import (
    FLEET_BODIES_MAX,
    FLEET_BODY_LEN,
    FleetMocapSealer,
    SealCodec,
    fleet_counter,
    open_fleet_mocap,
    parse_fleet_mocap,
    seal_counter0,
)
from protocol.keys import member_key
from protocol.messages import MocapFrame

ROOT = Path(__file__).resolve().parents[2]
KEY = bytes(range(32))
Q = (0.9, 0.1, 0.2, 0.3)
_N = math.sqrt(sum(q * q for q in Q))
POSE = [0.1, -0.2, 1.0, *(q / _N for q in Q)]


def _keys(ids: list[str]) -> list[bytes]:
    return [member_key(KEY, i) for i in ids]


def _outcome(fn, *args):  # type: ignore[no-untyped-def]
    try:
        return ("ok", fn(*args))
    except AuthError as exc:
        return ("auth", str(exc))
    except ProtocolError as exc:
        return ("malformed", str(exc))


def test_a_member_decoded_from_the_parsed_frame_is_its_body_decoded() -> None:
    """SealCodec.decode_fleet_member (the daemon's path: the frame parsed once, no body
    built) gives what decode of the body gives, with the same counters: good bodies, a
    replayed and an older frame, a forged tag, a tampered pose, a wrong key, an untracked
    body, a body beyond the position range."""
    ids = ["d-000", "d-001", "d-002"]
    keys = _keys(ids)
    s = FleetMocapSealer(ids, keys, counter0=1_700_000_000_000_000)
    good = [s.encode(k, 0.01 * k, [(0, POSE), (1, POSE), (2, [1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0])])
            for k in range(4)]
    forged = bytearray(good[3])
    forged[-1] ^= 1  # the last body's tag
    tampered = bytearray(good[2])
    tampered[len(tampered) - 3 * 16 - 10] ^= 1  # in the last body's pose
    untracked = s.encode(9, 0.09, [(0, POSE), (1, POSE)], valid=False)
    frames = [good[0], good[1], good[1], good[0], bytes(forged), bytes(tampered), good[3], untracked]
    for member_keys in (keys, [keys[0], keys[2], keys[1]]):  # right keys, then two swapped
        by_body = [SealCodec(MocapFrame, d, k) for d, k in zip(ids, member_keys, strict=True)]
        by_frame = [SealCodec(MocapFrame, d, k) for d, k in zip(ids, member_keys, strict=True)]
        by_body[0].min_counter = by_frame[0].min_counter = 1_700_000_000_000_001  # the first is stale
        for data in frames:
            f = parse_fleet_mocap(data)
            assert [d for d, _ in open_fleet_mocap(data)] == f.ids
            for k, (did, body) in enumerate(open_fleet_mocap(data)):
                assert body == f.body(k)
                i = ids.index(did)
                assert _outcome(by_frame[i].decode_fleet_member, f, k) == _outcome(by_body[i].decode, body)
                assert by_frame[i].stats == by_body[i].stats
    assert by_body[0].stats.accepted > 0 and by_body[1].stats.bad_mac > 0


def test_bodies_decode_as_each_drones_mocap() -> None:
    ids = ["d-000", "d-001", "d-002"]
    keys = _keys(ids)
    s = FleetMocapSealer(ids, keys, counter0=1_700_000_000_000_000)
    frame = s.encode(7, 1.25, [(0, POSE), (2, [1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0])])
    bodies = open_fleet_mocap(frame)
    assert [d for d, _ in bodies] == ["d-000", "d-002"]
    assert all(len(b) == FLEET_BODY_LEN for _, b in bodies)
    assert fleet_counter(frame) == 1_700_000_000_000_000
    got = {d: SealCodec(MocapFrame, d, k).decode(b)
           for (d, b), k in zip(bodies, [keys[0], keys[2]], strict=True)}
    assert got["d-000"] == MocapFrame(7, 1.25, *POSE, True)
    assert got["d-002"] == MocapFrame(7, 1.25, 1.0, 2.0, 0.5, 1.0, 0.0, 0.0, 0.0, True)
    # 3 bodies of 5-character ids: 71 B per body (id 6, pose 57, tag 8) + 30 B per frame
    assert len(s.encode(8, 1.3, [(i, POSE) for i in range(3)])) == 3 + 2 + 20 + 1 + 2 + 2 + 3 * 71


def test_wire_golden() -> None:
    """The layout, pinned: [1, 7, header, ids, poses, tags] (docs/protocol.md 3b)."""
    s = FleetMocapSealer(["d1"], [KEY], counter0=1_700_000_000_000_000)
    frame = s.encode(7, 1.25, [(0, [0.1, -0.2, 1.0, 1.0, 0.0, 0.0, 0.0])])
    assert frame.hex() == (
        "960107c414" "00060a24181e4000" "00000007" "3ff4000000000000"   # counter, seq, t
        "91a26431"                                                    # ids ["d1"]
        "c439" "3fb999999999999a" "bfc999999999999a" "3ff0000000000000"  # x, y, z
        "3ff0000000000000" "0000000000000000" "0000000000000000" "0000000000000000" "01"
        "c408" + frame[-8:].hex())
    # BLAKE2b-64(key, person "mambo-fmocap-v1") over 02 "d1" c1 || header || pose
    assert frame[-8:].hex() == "7c6b43e6464d47a4"


def test_one_forged_body_is_that_drones_rejection_only() -> None:
    ids = ["d-000", "d-001", "d-002"]
    keys = _keys(ids)
    wrong = list(keys)
    wrong[1] = bytes(32)
    frame = FleetMocapSealer(ids, wrong, counter0=10).encode(3, 0.5, [(i, POSE) for i in range(3)])
    codecs = {d: SealCodec(MocapFrame, d, k) for d, k in zip(ids, keys, strict=True)}
    out = {}
    for d, b in open_fleet_mocap(frame):
        try:
            out[d] = codecs[d].decode(b)
        except AuthError:
            out[d] = None
    assert out["d-000"] is not None and out["d-002"] is not None and out["d-001"] is None
    assert codecs["d-001"].stats.bad_mac == 1 and codecs["d-000"].stats.bad_mac == 0
    # a body given to another drone's codec fails its MAC (the id is authenticated)
    b0 = open_fleet_mocap(frame)[0][1]
    with pytest.raises(AuthError):
        codecs["d-002"].decode(b0)


def test_freshness_and_replay_as_sealed_frames() -> None:
    s = FleetMocapSealer(["d1"], [KEY], counter0=100)
    dec = SealCodec(MocapFrame, "d1", KEY)
    f1 = s.encode(1, 0.1, [(0, POSE)])
    f2 = s.encode(2, 0.2, [(0, POSE)])
    b1, b2 = open_fleet_mocap(f1)[0][1], open_fleet_mocap(f2)[0][1]
    dec.decode(b2)
    with pytest.raises(AuthError, match="replayed"):
        dec.decode(b1)  # older than the last accepted
    with pytest.raises(AuthError, match="replayed"):
        dec.decode(b2)  # the same again
    # the station's start floor (seal_floor): a frame sealed before it is stale
    late = SealCodec(MocapFrame, "d1", KEY)
    late.min_counter = 10**9
    with pytest.raises(AuthError, match="stale"):
        late.decode(b1)
    # a per-drone sealed frame and a fleet body share the window (one source of mocap)
    mixed = SealCodec(MocapFrame, "d1", KEY)
    mixed.decode(b2)
    old = SealCodec(MocapFrame, "d1", KEY, counter0=50).encode(MocapFrame(1, 0.1, *POSE))
    with pytest.raises(AuthError):
        mixed.decode(old)
    assert mixed.stats.replayed == 1


def test_malformed_frames_and_bodies() -> None:
    s = FleetMocapSealer(["d1"], [KEY], counter0=1)
    good = s.encode(1, 0.1, [(0, POSE)])
    for bad in (b"", b"\x96\x01\x07", good[:-1], good + b"\x00", b"\x96\x01\x02" + good[3:],
                bytes(40), "text", None):
        with pytest.raises(ProtocolError):
            open_fleet_mocap(bad)  # type: ignore[arg-type]
    dec = SealCodec(MocapFrame, "d1", KEY)
    body = open_fleet_mocap(good)[0][1]
    with pytest.raises(ProtocolError):
        dec.decode(body[:-1])
    assert dec.stats.malformed == 1
    # the sender leaves out what the receiver would refuse
    frame = s.encode(2, 0.2, [(0, [math.nan, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0]),
                              (0, [0.0, 0.0, 2000.0, 1.0, 0.0, 0.0, 0.0]),
                              (0, [0.0, 0.0, 0.0, 2.0, 0.0, 0.0, 0.0])])
    assert open_fleet_mocap(frame) == [] and s.refused == 3
    # an untracked body is not range-checked
    frame = s.encode(3, 0.3, [(0, [math.nan] * 7)], valid=False)
    f = dec.decode(open_fleet_mocap(frame)[0][1])
    assert not f.valid and math.isnan(f.x)


def test_large_fleet_split_into_frames() -> None:
    ids = [f"m-{i:03d}" for i in range(600)]
    s = FleetMocapSealer(ids, [KEY] * 600, counter0=1)
    frames = s.encode_all(5, 0.5, [(i, POSE) for i in range(600)])
    assert len(frames) == 3 and max(len(f) for f in frames) < 32768
    assert sum(len(open_fleet_mocap(f)) for f in frames) == 600
    assert len(open_fleet_mocap(frames[0])) == FLEET_BODIES_MAX
    with pytest.raises(ProtocolError):
        s.encode(5, 0.5, [(i, POSE) for i in range(FLEET_BODIES_MAX + 1)])


# --------------------------------------------------------------------------------------------
# real processes: a fleet emulator publishing frames, the station ingesting them
# --------------------------------------------------------------------------------------------


def test_station_ingests_fleet_frames_from_the_emulator_fleet(tmp_path: Path) -> None:
    from groundstation.commands.operator import request
    from groundstation.config import StationConfig
    from protocol.zenoh_transport import free_tcp_port, open_session

    kf = tmp_path / "fleet.key"
    fleet_key = secrets.token_bytes(32)
    kf.write_text(fleet_key.hex())
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path / "keys"),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    os.environ["MAMBO_KEY_DIR"] = env["MAMBO_KEY_DIR"]
    st_toml = tmp_path / "station.toml"
    subprocess.run([sys.executable, "-m", "groundstation.cli", "fleet-config", "--drones", "3",
                    "--id-prefix", "fm", "--fleet-key-file", str(kf), "--out", str(st_toml)],
                   check=True, env=env, cwd=tmp_path, capture_output=True, text=True, timeout=60)
    emu_toml = tmp_path / "emu.toml"
    emu_toml.write_text('[runtime]\nfleet_mocap = "frame"\ntelemetry_form = "compact"\n')
    cfg = StationConfig.from_toml(st_toml)
    ids = list(cfg.drones)
    assert ids == ["fm-000", "fm-001", "fm-002"]
    ep = f"tcp/127.0.0.1:{free_tcp_port()}"
    gs = subprocess.Popen([sys.executable, "-m", "groundstation.cli", "--log-level", "WARNING", "run",
                           "--config", str(st_toml), "--listen", ep], cwd=tmp_path, env=env,
                          stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    session = open_session(connect=[ep])

    def status(d: str) -> dict[str, object]:
        code, r = request(d, "status", {}, cfg=cfg, connect=[ep], timeout=5.0, session=session)
        return dict(r.data) if code == 0 else {}

    t_end = time.monotonic() + 30.0
    while not status(ids[0]) and time.monotonic() < t_end:  # the station listens: then the drones
        assert gs.poll() is None
        time.sleep(0.2)
    emu = subprocess.Popen([sys.executable, "-m", "drone_emulator", "run", "--fleet", "3", "--id", "fm",
                            "--config", str(emu_toml), "--fleet-key-file", str(kf), "--connect", ep,
                            "--log-level", "WARNING"], cwd=tmp_path, env=env,
                           stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        t_end = time.monotonic() + 40.0
        rates: dict[str, float] = {}
        while time.monotonic() < t_end:
            assert gs.poll() is None and emu.poll() is None
            rates = {d: float(status(d).get("mocap_rate_hz") or 0.0) for d in ids}
            if all(r > 60.0 for r in rates.values()):
                break
            time.sleep(0.2)
        assert all(r > 60.0 for r in rates.values()), rates  # 120 Hz frames, all three drones
        for d in ids:  # the compact downlink: the station follows each drone from it
            st = status(d)
            assert st["drone_mode"] == "idle" and float(st["drone_seen_s"]) < 1.0, st  # type: ignore[arg-type]
            # members known from their fleet bodies: their commands go in one sample per tick
            assert st["command_path"] == "zenoh fleet fm", st
        before = {d: status(d) for d in ids}
        # a third party holding fm-000's and fm-002's keys but not fm-001's: one frame
        keys = [member_key(fleet_key, i) for i in ids]
        forged = FleetMocapSealer(ids, [keys[0], bytes(32), keys[2]])
        pub = session.declare_publisher("mambo/fleet/fm/mocap")
        time.sleep(0.5)  # the publisher's route to the station (a first sample could be lost)
        for k in range(3):
            pose = [[-1.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0], [0.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                    [1.0, -1.0, 0.0, 1.0, 0.0, 0.0, 0.0]]
            pub.put(forged.encode(k, 0.0, [(i, pose[i]) for i in range(3)],
                                  floor=seal_counter0(time.time())))
            time.sleep(0.05)
        # and frames of nobody's key: refused before queueing
        stranger = FleetMocapSealer(ids, [bytes(32)] * 3)
        for k in range(3):
            pub.put(stranger.encode(k, 0.0, [(i, POSE) for i in range(3)],
                                    floor=seal_counter0(time.time())))
        time.sleep(0.3)
        after = {d: status(d) for d in ids}
        bad = {d: int(after[d]["bad_mocap"]) - int(before[d]["bad_mocap"]) for d in ids}  # type: ignore[call-overload]
        assert bad["fm-001"] >= 2 and bad["fm-000"] == 0 and bad["fm-002"] == 0, bad
        assert int(after["fm-000"]["fleet_mocap_forged"]) >= 2  # type: ignore[call-overload]
        assert all(float(after[d]["mocap_rate_hz"]) > 60.0 for d in ids), after  # type: ignore[arg-type]
        assert int(after["fm-000"]["fleet_mocap_frames"]) > 100  # type: ignore[call-overload]
    finally:
        session.close()
        for p in (gs, emu):
            if p.poll() is None:
                p.send_signal(signal.SIGTERM)
        out, err = emu.communicate(timeout=30)
        _, gs_err = gs.communicate(timeout=30)
    assert emu.returncode == 0, err
    assert gs.returncode == 0, gs_err
    stats = out.strip().splitlines()[-1]
    assert '"publish_errors": 0' in stats, stats
    assert json.loads(stats)["commands_rejected"] == 0, stats  # (idle drones get no command)


def test_mocap_fast_decode_accepts_only_what_the_schema_path_accepts() -> None:
    """protocol.wire's inline MocapFrame check (the common case) against the schema path,
    on frames at and beyond every bound: it may decline (then the schema path decides), but
    whatever it accepts the schema path accepts, equal."""
    import random

    from protocol.wire import TYPE_MOCAP, _mocap_fast, schema_of

    sch = schema_of(MocapFrame, TYPE_MOCAP)  # the schema path alone
    rng = random.Random(3)
    edge = [0.0, 1.0, -1.0, 999.9, 1000.0, 1000.0001, 1.1, 1.0999, 1.1001, 0.9, math.nan,
            math.inf, -math.inf, 5, True, None, "x", 2**40, 0.5]
    accepted = 0
    for _ in range(20000):
        q = [rng.uniform(-1.0, 1.0) for _ in range(4)]
        n = math.sqrt(sum(c * c for c in q)) / rng.uniform(0.88, 1.12)  # near the norm bounds
        q = [rng.choice(edge) if rng.random() < 0.05 else c / n for c in q]
        p = [rng.choice(edge) if rng.random() < 0.15 else rng.uniform(-1001, 1001) for _ in range(3)]
        seq = rng.choice([0, 7, 2**32 - 1, 2**32, -1, 1.0, True])
        t = rng.choice([0.5, math.nan, math.inf, 3, 1e9])
        valid = rng.choice([True, True, True, False, 1])
        f = [seq, t, *p, *q, valid]
        fast = _mocap_fast(list(f))
        try:
            slow = sch.decode(list(f))
        except ProtocolError:
            slow = None
        if fast is not None:
            accepted += 1
            assert slow == fast, f
    assert accepted > 500
