"""The batched fleet (drone_emulator.fleet) against the single-drone path (issue 14.1).

Each member of a fleet, given the same seed and the same inputs as a lone ``Drone``, must
follow the same trajectory (true state and onboard estimate, every tick, to 1e-9) through
idle calibration, take-off, hover on authenticated commands, command loss (watchdog level,
then failsafe landing) and touchdown, with gusts drawn from the plant generators; one
member is emergency-stopped at altitude and crashes on impact while the others fly on.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import TICK, Drone
from drone_emulator.fleet import Fleet
from mambo.errors import ConfigError
from protocol.auth import CommandCodec
from protocol.messages import Command
from protocol.vocab import DroneMode

N = 3
HOME = [(0.0, 0.0), (1.0, -0.5), (-0.8, 0.7)]
TOL = 1e-9


def _cfg(i: int, **extra: object) -> EmulatorConfig:
    d: dict[str, object] = {
        "drone": {"id": f"f{i}", "key": f"{i:02x}" * 32},
        "plant": {"x0": HOME[i][0], "y0": HOME[i][1]},
        "wind": {"mean": [0.1, -0.05, 0.0], "gust_sigma": [0.15, 0.15, 0.05]},
    }
    d.update(extra)
    return EmulatorConfig.from_dict(d)


def _max_abs(a: tuple[float, ...], b: tuple[float, ...]) -> float:
    return max(abs(x - y) for x, y in zip(a, b, strict=True))


def test_fleet_members_follow_the_single_drone_path() -> None:
    cfgs = [_cfg(i) for i in range(N)]
    seeds = [11, 12, 13]
    singles = [Drone(c, np.random.default_rng(s)) for c, s in zip(cfgs, seeds, strict=True)]
    fleet = Fleet(cfgs, [np.random.default_rng(s) for s in seeds], batch=True)
    assert fleet.batched
    members = fleet.drones
    codecs = [CommandCodec(c.drone.id, bytes.fromhex(c.drone.key)) for c in cfgs]
    t_takeoff, t_estop, t_cut, t_end = 1.0, 4.5, 6.0, 13.0
    worst_state = worst_est = 0.0
    seen: set[DroneMode] = set()
    seq = 0
    n_ticks = int(round(t_end / TICK))
    for k in range(1, n_ticks + 1):
        t = k * TICK
        if k == int(round(t_takeoff / TICK)):
            for a, b in zip(singles, members, strict=True):
                for d in (a, b):
                    assert d.operator(t, "arm").ok
                    assert d.operator(t, "takeoff").ok
        if k == int(round(t_estop / TICK)):  # drone 2: motors off at altitude -> hard impact
            assert singles[2].operator(t, "estop").ok and members[2].operator(t, "estop").ok
        for d in singles:
            d.tick(t)
        fleet.tick(t)
        if k % 6 == 0 and t < t_cut:  # a weak position hold on the true state, 30 ms
            seq += 1
            for i in range(N):
                s = singles[i].true_state
                th = max(-0.3, min(0.3, -(0.1 * (s[0] - HOME[i][0]) + 0.15 * s[6])))
                ph = max(-0.3, min(0.3, 0.1 * (s[1] - HOME[i][1]) + 0.15 * s[7]))
                data = codecs[i].encode(Command(seq, t, ph, th))
                assert singles[i].receive_command(t, data) == members[i].receive_command(t, data)
        for i in range(N):
            a, b = singles[i], members[i]
            ds = _max_abs(a.true_state, b.true_state)
            de = _max_abs(a.estimate, b.estimate)
            assert ds <= TOL and de <= TOL, (
                f"drone {i} diverged at t={t:.3f} s: state {ds:.3g}, estimate {de:.3g}")
            assert a.mode == b.mode and a.failsafe == b.failsafe, (i, t, a.mode, b.mode)
            worst_state, worst_est = max(worst_state, ds), max(worst_est, de)
            seen.add(a.mode)
    # the scenario went where it should
    assert {DroneMode.TAKEOFF, DroneMode.FLIGHT, DroneMode.LANDING, DroneMode.LANDED} <= seen
    assert [d.mode for d in members] == [DroneMode.LANDED, DroneMode.LANDED, DroneMode.CRASHED]
    assert members[2].crash_time == singles[2].crash_time
    assert members[2].plant.crash_reason == singles[2].plant.crash_reason
    assert "hard impact" in members[2].plant.crash_reason
    # the views: telemetry and the synced objects agree with the single drone
    ta, tb = singles[0].telemetry(t_end), members[0].telemetry(t_end)
    assert (ta.mode, ta.z_r) == (tb.mode, tb.z_r)
    assert math.isclose(ta.x, tb.x, abs_tol=TOL) and math.isclose(ta.z_est, tb.z_est, abs_tol=TOL)
    for key in ("b_est", "temperature", "baro", "u_coll", "saturated", "spikes_rejected"):
        va, vb = ta.extra[key], tb.extra[key]
        assert isinstance(va, (int, float)) and isinstance(vb, (int, float)), key
        assert math.isclose(va, vb, rel_tol=0.0, abs_tol=TOL), (key, va, vb)
    assert ta.link == tb.link
    assert members[1].estimator.spikes_rejected == singles[1].estimator.spikes_rejected
    assert members[1].sensors.T == pytest.approx(singles[1].sensors.T, abs=TOL)
    print(f"\nfleet vs single drones over {t_end:.0f} s: worst |state| diff {worst_state:.2e}, "
          f"worst |estimate| diff {worst_est:.2e}")
    # the same compiled kernels run for a fleet column and a lone drone: bit for bit
    assert worst_state == 0.0 and worst_est == 0.0


def test_fleet_refuses_members_that_differ_beyond_id_and_pose() -> None:
    a = _cfg(0)
    b = _cfg(1, vehicle={"m": 0.07})
    with pytest.raises(ConfigError) as e:
        Fleet([a, b], [np.random.default_rng(1), np.random.default_rng(2)])
    assert "vehicle" in str(e.value) and "drone 1" in str(e.value)
    with pytest.raises(ConfigError, match="distinct"):
        Fleet([a, _cfg(0)], [np.random.default_rng(1), np.random.default_rng(2)])
    with pytest.raises(ConfigError, match="generators"):
        Fleet([a], [])


def test_fleet_process_flies_one_member_and_keeps_the_others_apart(tmp_path) -> None:
    """``drone-emulator run --fleet 3`` as a real process over zenoh on loopback: sealed
    telemetry of every member under its own derived key (compact: a fleet's default), the
    members' mocap in one fleet frame per instant (the default); one member armed, taken off
    and commanded while the others stay idle; a command made with another member's key is
    refused."""
    import json
    import os
    import signal
    import subprocess
    import sys
    import threading
    import time
    from pathlib import Path

    from drone_emulator.fleet_runtime import member_key
    from drone_emulator.runtime import drone_ctl_key
    from protocol.auth import OperatorCodec, SealCodec, generate_key
    from protocol.keys import KeySpace, fleet_mocap_key
    from protocol.messages import DroneTelemetry, MocapFrame, OperatorReply, OperatorRequest
    from protocol.wire import decode_message
    from protocol.zenoh_transport import free_tcp_port, open_session

    root = Path(__file__).resolve().parents[2]
    fleet_key = generate_key()
    kf = tmp_path / "fleet.key"
    kf.write_text(fleet_key.hex())
    port = free_tcp_port()
    env = dict(os.environ, MAMBO_KEY_DIR=str(tmp_path),
               PYTHONPATH=str(root) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    env.pop("MAMBO_DRONE_KEY", None)
    proc = subprocess.Popen(
        [sys.executable, "-m", "drone_emulator", "run", "--fleet", "3", "--id", "fl",
         "--fleet-key-file", str(kf), "--seed", "5", "--listen", f"tcp/127.0.0.1:{port}",
         "--log-level", "WARNING"],
        cwd=root, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    ids = ["fl-000", "fl-001", "fl-002"]
    keys = {i: member_key(fleet_key, i) for i in ids}
    session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    tel: dict[str, list[DroneTelemetry]] = {i: [] for i in ids}
    moc: dict[str, list[MocapFrame]] = {i: [] for i in ids}
    lock = threading.Lock()
    subs = []

    def on_tel(i: str):
        codec = SealCodec(DroneTelemetry, i, keys[i])

        def cb(sample) -> None:
            with lock:
                tel[i].append(codec.decode(sample.payload.to_bytes()))
        return cb

    moc_codecs = {i: SealCodec(MocapFrame, i, keys[i]) for i in ids}

    def on_fleet_moc(sample) -> None:  # a fleet's mocap: one frame per instant (the default)
        from protocol.auth import open_fleet_mocap

        with lock:
            for i, body in open_fleet_mocap(sample.payload.to_bytes()):
                moc[i].append(moc_codecs[i].decode(body))

    def query(key: str, payload: bytes) -> OperatorReply:
        for r in session.get(key, payload=payload, timeout=3.0):
            if r.ok is not None:
                return decode_message(OperatorReply, r.ok.payload.to_bytes())
        raise AssertionError(f"no reply from {key}")

    try:
        for i in ids:
            subs.append(session.declare_subscriber(KeySpace(i).telemetry_drone, on_tel(i)))
        subs.append(session.declare_subscriber(fleet_mocap_key("mambo", "fl"), on_fleet_moc))
        t_end = time.monotonic() + 30.0
        while time.monotonic() < t_end:
            assert proc.poll() is None, proc.stderr.read() if proc.stderr else ""
            with lock:
                if all(tel[i] for i in ids):
                    break
            time.sleep(0.05)
        with lock:
            assert all(tel[i] for i in ids), {i: len(v) for i, v in tel.items()}
            boots = {i: tel[i][-1].boot for i in ids}
            homes = {i: (tel[i][-1].x, tel[i][-1].y) for i in ids}
        assert len({homes[i] for i in ids}) == 3  # a grid, not one spot
        fly = "fl-001"
        ctl = drone_ctl_key(KeySpace(fly))
        op = OperatorCodec(fly, keys[fly], target="drone")
        st = query(ctl, op.encode(OperatorRequest(1, 0.0, "status")))
        assert st.ok and st.data["boot"] == boots[fly]
        exp = float(st.data["now"]) + 10.0
        assert query(ctl, op.encode(OperatorRequest(2, 0.0, "arm", {}, boots[fly], exp))).ok
        rep = query(ctl, op.encode(OperatorRequest(3, 0.0, "takeoff", {"z": 0.6}, boots[fly], exp)))
        assert rep.ok, rep.message
        # another member's key does not open fl-000's queryable
        wrong = OperatorCodec("fl-000", keys[fly], target="drone")
        assert not query(drone_ctl_key(KeySpace("fl-000")),
                         wrong.encode(OperatorRequest(1, 0.0, "status"))).ok
        good = CommandCodec(fly, keys[fly], boot=boots[fly])
        forged = CommandCodec("fl-000", keys[fly], boot=boots["fl-000"])
        pub = session.declare_publisher(KeySpace(fly).cmd)
        pub0 = session.declare_publisher(KeySpace("fl-000").cmd)
        t0 = time.monotonic()
        for s in range(80):
            t = time.monotonic() - t0 + 1.0
            pub.put(good.encode(Command(s + 1, t, 0.0, 0.0)))
            pub0.put(forged.encode(Command(s + 1, t, 0.0, 0.0)))
            time.sleep(0.03)
        with lock:
            last = {i: tel[i][-1] for i in ids}
        assert last[fly].mode in ("takeoff", "flight") and last[fly].z > 0.2, last[fly]
        with lock:  # mocap (one fleet frame per instant) sees each member where it is
            frames = {i: moc[i][-1] for i in ids}
        assert abs(frames[fly].z - last[fly].z) < 0.1, (frames[fly], last[fly])
        for i in ("fl-000", "fl-002"):
            assert abs(frames[i].z) < 0.01 and abs(frames[i].x - homes[i][0]) < 0.01
        assert last["fl-000"].mode == "idle" and last["fl-002"].mode == "idle"
        assert last[fly].link["codec_accepted"] >= 30
        assert last["fl-000"].link["codec_accepted"] == 0
        assert last["fl-000"].link["rejected"] >= 30
    finally:
        for s in subs:
            s.undeclare()
        session.close()
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=30)
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    print(f"\nfleet process stats: {stats}")
    assert stats["fleet"] == 3 and stats["tick_errors"] == 0 and stats["publish_errors"] == 0
    assert stats["commands_in"] >= 150
    assert stats["modes"].get("idle") == 2


def test_fleet_member_ids_keys_and_homes(tmp_path) -> None:
    from drone_emulator.fleet_runtime import member_configs, member_ids, member_key, member_keys

    base = EmulatorConfig.from_dict({"drone": {"id": "sw"}})
    ids = member_ids("sw", 5)
    assert ids == ["sw-000", "sw-001", "sw-002", "sw-003", "sw-004"]
    with pytest.raises(ConfigError, match="outside"):
        member_ids("sw", 0)
    fk = bytes(range(32))
    derived = member_keys(base, ids, fk, env={})
    assert len(set(derived)) == 5 and derived[1] == member_key(fk, "sw-001")
    # the generic environment key is a fleet key, never one key shared by every member
    env = {"MAMBO_DRONE_KEY": fk.hex(), "MAMBO_KEY_DIR": str(tmp_path)}
    assert member_keys(base, ids, env=env) == derived
    # no fleet key anywhere: each member's own key file (created 0600), distinct
    own = member_keys(base, ids, env={"MAMBO_KEY_DIR": str(tmp_path)})
    assert len(set(own)) == 5
    assert (tmp_path / "drone-sw-003.key").read_text().strip() == own[3].hex()
    cfgs = member_configs(base, 5, spacing=2.0)
    homes = {(c.plant.x0, c.plant.y0) for c in cfgs}
    assert len(homes) == 5 and all(c.drone.key == "" for c in cfgs)
    xs, ys = sorted({c.plant.x0 for c in cfgs}), sorted({c.plant.y0 for c in cfgs})
    for c in cfgs:  # one room: the config's volume (+-4 m) widened by the grid, the same for all
        assert c.plant.x_range == cfgs[0].plant.x_range and c.plant.y_range == cfgs[0].plant.y_range
        assert c.plant.x_range == (xs[0] - 4.0, xs[-1] + 4.0) and c.plant.y_range == (ys[0] - 4.0, ys[-1] + 4.0)


def test_a_failing_member_does_not_stop_the_others() -> None:
    cfgs = [_cfg(i) for i in range(N)]
    f = Fleet(cfgs, [np.random.default_rng(i) for i in range(N)], batch=True)
    for k in range(1, 201):
        f.tick(k * TICK)
    for d in f.drones:
        d.operator(200 * TICK, "arm")
        d.operator(200 * TICK, "takeoff")

    def broken(now: float) -> None:
        raise RuntimeError("member bug")

    f.drones[1].modes.update = broken  # type: ignore[method-assign, assignment]
    for k in range(201, 601):
        f.tick(k * TICK)
    assert f.tick_errors == [0, 400, 0]
    assert f.drones[0].true_state[2] > 0.5 and f.drones[2].true_state[2] > 0.5


def test_fleet_mocap_gives_each_member_the_lone_emulators_frames() -> None:
    """FleetMocap over N members = N MocapEmulators with the same generators and states
    (losses and dropouts made frequent so that every branch is taken)."""
    from drone_emulator.fleet import FleetMocap
    from drone_emulator.mocap import MocapEmulator

    cfgs = [_cfg(i, mocap={"loss_prob": 0.1, "dropout_prob": 0.05, "dropout_mean": 0.05})
            for i in range(N)]
    fleet = Fleet(cfgs, [np.random.default_rng(20 + i) for i in range(N)], batch=True)
    for d in fleet.drones:
        assert d.operator(0.0, "arm").ok and d.operator(0.0, "takeoff").ok
    fm = FleetMocap(cfgs, [np.random.default_rng(40 + i) for i in range(N)])
    lone = [MocapEmulator(c, np.random.default_rng(40 + i)) for i, c in enumerate(cfgs)]
    got = 0
    for k in range(1, 801):
        t = k * TICK
        fleet.tick(t)
        frames = {i: (seq, tc, pose) for i, seq, tc, pose in fm.sample(t, fleet.S)}
        for i, (m, row) in enumerate(zip(lone, fleet.true_state_rows(), strict=True)):
            fr = m.sample(t, row)
            if fr is None:
                assert i not in frames, (k, i)
                continue
            seq, tc, pose = frames[i]
            assert (seq, tc) == (fr.seq, fr.t)
            want = (fr.x, fr.y, fr.z, fr.qw, fr.qx, fr.qy, fr.qz)
            assert max(abs(a - b) for a, b in zip(pose, want, strict=True)) <= 1e-12
            got += 1
    assert got > 0.5 * N * 800 * 120 * TICK  # 3 x 480 captures, ~30 % lost here
    for i, m in enumerate(lone):
        assert fm.stats(i) == m.stats
    assert sum(fm.lost) > 10


def test_mocap_sealer_is_byte_identical_to_the_seal_codec() -> None:
    from drone_emulator.fleet_runtime import MocapSealer
    from mambo.errors import ProtocolError
    from protocol.auth import SealCodec
    from protocol.messages import MocapFrame

    ids = ["m-000", "m-001"]
    keys = [bytes(range(32)), bytes(range(1, 33))]
    fast = MocapSealer(ids, keys, counter0=1000)
    ref = [SealCodec(MocapFrame, i, k, counter0=1000) for i, k in zip(ids, keys, strict=True)]
    rng = np.random.default_rng(3)
    for n in range(200):
        i = n % 2
        q = rng.standard_normal(4)
        q /= np.linalg.norm(q)
        pose = [*(rng.standard_normal(3) * 5).tolist(), *q.tolist()]
        t = float(rng.uniform(0, 1e6))
        floor = 5000 if n == 50 else 0
        frame = MocapFrame(n, t, *pose, True)
        assert fast.encode(i, n, t, pose, floor) == ref[i].encode(frame, floor=floor)
    dec = SealCodec(MocapFrame, ids[0], keys[0])
    assert dec.decode(fast.encode(0, 7, 1.0, [0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])).z == 1.0
    with pytest.raises(ProtocolError):  # what a receiver refuses is never sent
        fast.encode(0, 8, 1.0, [math.nan, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0])
    with pytest.raises(ProtocolError):
        fast.encode(0, 9, 1.0, [0.0, 0.0, 1.0, 2.0, 0.0, 0.0, 0.0])
