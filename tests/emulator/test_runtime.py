"""Must show: the running process never dies on anything that arrives from the network.

A real ``drone-emulator run`` subprocess (``python -m drone_emulator``, the console script's
module) listens on a free loopback port; a real zenoh session floods its command key and its
operator queryable with junk, forged and malformed packets, then flies it with valid
authenticated requests and commands, and finally stops it with SIGTERM.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import zenoh
from emulator_sim import report

from drone_emulator.runtime import LateStats, drone_ctl_key
from mambo.schedule import DeadlineSchedule
from protocol.auth import CommandCodec, OperatorCodec, SealCodec, generate_key
from protocol.keys import KeySpace
from protocol.messages import (
    Command,
    DroneTelemetry,
    MocapFrame,
    OperatorReply,
    OperatorRequest,
)
from protocol.wire import decode_message, encode_message
from protocol.zenoh_transport import free_tcp_port, open_session

ROOT = Path(__file__).resolve().parents[2]


def test_scheduler_absolute_deadlines_skip_and_count():
    """The runtime's 5 ms loop on the shared DeadlineSchedule: a tick 23 ms late is one
    overrun with 4 deadlines skipped, and the drone time stays on the grid."""
    s, lat = DeadlineSchedule(0.005, 100.0), LateStats()
    w = s.wake(100.0001)
    lat.add(w, 0.005)
    assert w.k * 0.005 == 0.0
    assert abs(s.next_deadline() - 100.005) < 1e-12
    w = s.wake(100.005 + 0.023)
    lat.add(w, 0.005)
    assert lat.overruns == 1 and lat.skipped == 4
    assert abs(w.k * 0.005 - 0.025) < 1e-12
    assert abs(lat.max_late - 0.023) < 1e-12  # the whole stall, not only the residue
    assert abs(s.next_deadline() - 100.030) < 1e-12


@pytest.fixture
def emulator(tmp_path):
    port = free_tcp_port()
    key = generate_key()
    env = dict(os.environ, MAMBO_DRONE_KEY=key.hex(), MAMBO_KEY_DIR=str(tmp_path),
               PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    proc = subprocess.Popen(
        [sys.executable, "-m", "drone_emulator", "run", "--id", "t1", "--seed", "3",
         "--listen", f"tcp/127.0.0.1:{port}", "--log-level", "WARNING"],
        cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        yield proc, port, key
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)


def _query(session, key, payload, timeout=2.0):
    out = []
    for r in session.get(key, payload=payload, timeout=timeout):
        if r.ok is not None:
            out.append(decode_message(OperatorReply, r.ok.payload.to_bytes()))
    return out


def test_process_survives_network_garbage(emulator):
    proc, port, key = emulator
    ks = KeySpace("t1")
    session = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    tel: list[DroneTelemetry] = []
    lock = threading.Lock()

    def on_tel(sample):
        with lock:
            tel.append(SealCodec(DroneTelemetry, "t1", key).decode(sample.payload.to_bytes()))

    sub = session.declare_subscriber(ks.telemetry_drone, on_tel)
    frames: list[MocapFrame] = []

    def on_mocap(sample):
        with lock:
            frames.append(SealCodec(MocapFrame, "t1", key).decode(sample.payload.to_bytes()))

    sub_m = session.declare_subscriber(ks.mocap, on_mocap)
    try:
        t_end = time.monotonic() + 20.0
        while not tel and time.monotonic() < t_end:
            assert proc.poll() is None, proc.stderr.read()
            time.sleep(0.05)
        assert tel, "no telemetry from the emulator"
        alive = list(session.liveliness().get(ks.liveliness("drone"), timeout=2.0))
        assert any(r.ok is not None for r in alive)

        rng = np.random.default_rng(0)
        with lock:
            boot = tel[-1].boot  # issue 12: command MACs cover the emulator's boot id
        good = CommandCodec("t1", key, boot=boot)
        forged = CommandCodec("t1", generate_key())
        other = CommandCodec("t2", key)
        # blocking congestion control: zenoh itself drops nothing of the burst, so every
        # junk sample reaches the emulator (where a flood may overflow its bounded queue)
        pub = session.declare_publisher(ks.cmd, congestion_control=zenoh.CongestionControl.BLOCK)
        junk = []
        for _ in range(600):
            junk.append(rng.bytes(int(rng.integers(0, 64))))
        for i in range(200):
            c = Command(10_000 + i, 1.0 + 0.03 * i, 0.01, -0.01)
            w = good.encode(c)
            junk += [forged.encode(c), other.encode(c), w[: int(rng.integers(0, len(w)))],
                     bytes(b ^ 0xFF for b in w)]
        junk += [b"", b"\x00" * 60000, b"\x93\x01\x02\x03", encode_message(OperatorReply(True, "x"))]
        for j in junk:
            pub.put(j)
        # the operator queryable: junk, unauthenticated and forged requests
        ctl = drone_ctl_key(ks)
        bad_replies = []
        for payload in (b"", b"garbage", rng.bytes(300),
                        encode_message(OperatorRequest(1, 0.0, "estop")),
                        OperatorCodec("t1", generate_key()).encode(OperatorRequest(2, 0.0, "arm"))):
            bad_replies += _query(session, ctl, payload)
        assert bad_replies and all(not r.ok for r in bad_replies)
        time.sleep(0.5)
        assert proc.poll() is None, proc.stderr.read()

        # now fly it properly: authenticated operator requests and commands
        assert _query(session, ctl, OperatorCodec("t1", key).encode(  # made for the station
            OperatorRequest(1, 0.0, "status")))[0].ok is False
        op = OperatorCodec("t1", key, target="drone")
        st = _query(session, ctl, op.encode(OperatorRequest(1, 0.0, "status")))[0]
        assert st.ok and st.data["boot"] == boot
        exp = float(st.data["now"]) + 10.0  # issue 12: bound to this boot, expiring
        unbound = _query(session, ctl, op.encode(OperatorRequest(2, 0.0, "arm")))[0]
        assert not unbound.ok and unbound.data["code"] == "other_instance"
        assert _query(session, ctl, op.encode(OperatorRequest(3, 0.0, "arm", {}, boot, exp)))[0].ok
        rep = _query(session, ctl, op.encode(OperatorRequest(4, 0.0, "takeoff", {"z": 0.5}, boot, exp)))
        assert rep[0].ok, rep[0].message
        replay = _query(session, ctl, op.encode(OperatorRequest(4, 0.0, "estop", {}, boot, exp)))
        assert replay and not replay[0].ok  # replayed seq refused
        t0 = time.monotonic()
        for i in range(60):
            pub.put(good.encode(Command(i + 1, time.monotonic() - t0 + 1.0, 0.0, 0.0)))
            for _ in range(3):
                pub.put(rng.bytes(20))
            time.sleep(0.03)
        with lock:
            last = tel[-1]
        assert proc.poll() is None
        report(f"after {len(junk)} junk packets: mode {last.mode}, z {last.z:.2f} m, "
              f"link {dict(last.link)}")
        assert last.mode in ("takeoff", "flight")
        assert last.z > 0.2
        assert last.link["codec_accepted"] >= 30
        # what the telemetry saw so far; the exact account (with the queue's drops) is below
        assert last.link["rejected"] > 0
        with lock:
            fr = list(frames)
        assert len(fr) > 100 and fr[-1].z > 0.2  # the direct mocap path sees the flight
        assert all(b.seq > a.seq for a, b in zip(fr, fr[1:], strict=False))
    finally:
        sub_m.undeclare()
        sub.undeclare()
        session.close()
    proc.send_signal(signal.SIGTERM)
    out, err = proc.communicate(timeout=20)
    assert proc.returncode == 0, err
    stats = json.loads(out.strip().splitlines()[-1])
    report(f"process stats after SIGTERM: {stats}")
    # every junk sample is accounted for: rejected by the codec, or dropped unread by the
    # bounded command queue in the flood (drop-oldest), or refused for its size
    assert (stats["commands_rejected"] + stats["commands_dropped"]
            + stats["commands_oversize"]) >= len(junk), stats
    assert stats["operator_rejected"] >= 5
    assert stats["ticks"] > 400
    assert stats["publish_errors"] == 0


async def test_realtime_schedule_in_process():
    """2 s of real time: every 5 ms deadline is either ticked or counted as skipped."""
    from drone_emulator.config import EmulatorConfig
    from drone_emulator.runtime import EmulatorRuntime

    cfg = EmulatorConfig.from_dict({"drone": {"id": "rt1"},
                                    "runtime": {"listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]}})
    rt = EmulatorRuntime(cfg, generate_key())
    t0 = time.monotonic()
    st = await rt.run(duration=2.0)
    wall = time.monotonic() - t0
    report(f"in-process runtime, 2 s: {st.ticks} ticks, {st.overruns} overruns "
           f"({st.skipped_ticks} skipped), lateness mean {st.mean_late_ms:.2f} ms max {st.max_late_ms:.2f} ms, wall {wall:.3f} s, "
           f"{st.telemetry_out} telemetry, {st.mocap_out} mocap frames")
    assert st.ticks + st.skipped_ticks == 400
    assert 1.99 < wall < 30.0  # a sanity bound only (the figures live in bench/): holds under a CPU hog
    # telemetry every 4th tick (50 Hz), mocap at 120 Hz with ~3 % frames lost: counted on the
    # ticks that ran (a stall on a loaded machine skips ticks, and their samples with them;
    # the missed ticks run late to catch up send one telemetry sample for the whole wake-up;
    # each of the at most overruns + 1 runs of ticks loses at most 3 of its 4-tick phases)
    runs = st.overruns + 1
    on_time = st.ticks - st.extra.get("caught_up_ticks", 0)
    assert (on_time - 3 * runs) / 4 <= st.telemetry_out <= 101, st
    assert 200 * st.ticks / 400 - 3 * runs <= st.mocap_out <= 241


async def test_runtime_no_task_per_tick_and_stop_within_one_tick():
    """The wait for each 5 ms deadline is a plain sleep (it used to be
    ``wait_for(stop.wait())``: one new task per tick), and stop() still ends the loop
    within one tick."""
    import asyncio

    from drone_emulator.config import EmulatorConfig
    from drone_emulator.runtime import EmulatorRuntime

    cfg = EmulatorConfig.from_dict({"drone": {"id": "rt2"},
                                    "runtime": {"listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]}})
    rt = EmulatorRuntime(cfg, generate_key())
    loop = asyncio.get_running_loop()
    created = []

    def factory(loop, coro, **kw):
        created.append(getattr(coro, "__qualname__", repr(coro)))
        return asyncio.Task(coro, loop=loop, **kw)

    loop.set_task_factory(factory)
    try:
        task = asyncio.ensure_future(rt.run())
        await asyncio.sleep(1.0)
        ticks_at_stop = rt.stats.ticks
        t_stop = time.monotonic()
        rt.stop()
        st = await asyncio.wait_for(task, 10.0)
        dt = time.monotonic() - t_stop
    finally:
        loop.set_task_factory(None)
    report(f"runtime stop: {st.ticks} ticks, {st.ticks - ticks_at_stop} after stop(), "
           f"run() returned {dt * 1e3:.1f} ms later (incl. closing zenoh), "
           f"{len(created)} tasks created: {created}")
    assert ticks_at_stop >= 20  # it was ticking (startup incl. the zenoh session eats part of the 1 s)
    assert st.ticks - ticks_at_stop <= 1
    assert len(created) <= 2, created  # the run() task itself, not one per tick


async def test_an_emulator_without_station_says_so(monkeypatch, caplog):
    """No ground station: every QUIET_LOG seconds one warning says that no command came."""
    from drone_emulator import runtime
    from drone_emulator.config import EmulatorConfig

    monkeypatch.setattr(runtime, "QUIET_LOG", 0.5)
    cfg = EmulatorConfig.from_dict({"drone": {"id": "rt3"},
                                    "runtime": {"listen": [f"tcp/127.0.0.1:{free_tcp_port()}"]}})
    with caplog.at_level("WARNING", logger="drone_emulator"):
        await runtime.EmulatorRuntime(cfg, generate_key()).run(duration=1.3)
    said = [r.getMessage() for r in caplog.records if "no commands from a ground station" in r.getMessage()]
    assert len(said) == 2, said
    assert "waiting on mambo/rt3/cmd via tcp/127.0.0.1:" in said[0] and "mode idle" in said[0]
