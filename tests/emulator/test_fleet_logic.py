"""The fleet members' discrete logic batched over the fleet axis (drone_emulator.kernels.
member_logic, drone_emulator.fleet_members) against lone drones, every tick, exactly.

Four members and four lone twins (same configs, seeds, clock offsets and drifts) receive the
same bytes at the same instants, each member its own story: the TAKEOFF flag on the ground
and altitude commands; a lossy, reordered, duplicated stream (held and recovered setpoints)
with the HOLD flag for a while, replays refused; a link cut long enough for the watchdog's level tier, then
commands back, then a longer cut (the landing tier, touchdown); operator take-off without
commands, the LAND flag, an ESTOP flag on the ground. With the velocity hold on and off, and
through each drone's own emulated link (``link.profile``).
Every tick: the true state, the estimate and every piece of discrete state the members keep
in the fleet's arrays equal the lone drone's, and so does their telemetry.
"""

from __future__ import annotations

import numpy as np
import pytest

from drone_emulator import kernels as kn
from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import TICK, Drone
from drone_emulator.fleet import Fleet
from drone_emulator.fleet_members import Member
from protocol.auth import CommandCodec
from protocol.messages import Command
from protocol.vocab import CommandFlags, DroneMode

N = 4
OFFSETS = [0.0, 3.25, -1.5, 100.0]
DRIFTS = [0.0, 50e-6, -80e-6, 20e-6]


def _cfg(i: int, hold: bool, link: str) -> EmulatorConfig:
    return EmulatorConfig.from_dict({
        "link": {"profile": link},
        "drone": {"id": f"g{i}", "key": f"{i + 7:02x}" * 32},
        "plant": {"x0": 1.0 * i - 1.5, "y0": -0.5 * i},
        "wind": {"mean": [0.1, -0.05, 0.0], "gust_sigma": [0.1, 0.1, 0.03]},
        "modes": {"failsafe_hold": hold},
    })


def _state(d: Drone) -> tuple[object, ...]:
    m = d.modes
    return (m.mode, m.motors_on, m.failsafe, m.z_r, m.z_target, m.t_takeoff, m._settle,
            m._touch, m.watchdog_armed, m.armed, d.phi_r, d.theta_r, d._trim, d.holding,
            d._last_valid, d._last_seq, d.t, d.ticks, d.thrust_cmd, d.u_prev, d.setpoint,
            None if d.hold is None else (d.hold.X, d.hold.Y), d.rejected, d.operator_rejected,
            d.jitter.stats.as_dict(), tuple(m.events))


def _command(i: int, seq: int, t: float, s: tuple[float, ...], z: float | None,
             flags: CommandFlags) -> Command:
    th = max(-0.2, min(0.2, -(0.2 * (s[0] - 1.0 * i + 1.5) + 0.3 * s[6])))
    ph = max(-0.2, min(0.2, 0.2 * (s[1] + 0.5 * i) + 0.3 * s[7]))
    return Command(seq, t, round(ph, 4), round(th, 4), z, flags, history=((ph, th), (ph, th)))


@pytest.mark.parametrize(("hold", "link"), [(True, ""), (False, ""), (True, "bluetooth")])
def test_batched_member_logic_is_the_lone_drones(hold: bool, link: str) -> None:
    cfgs = [_cfg(i, hold, link) for i in range(N)]
    seeds = [31, 32, 33, 34]
    lone = [Drone(c, np.random.default_rng(s), clock_offset=o, clock_drift=dr)
            for c, s, o, dr in zip(cfgs, seeds, OFFSETS, DRIFTS, strict=True)]
    fleet = Fleet(cfgs, [np.random.default_rng(s) for s in seeds], clock_offsets=OFFSETS,
                  clock_drifts=DRIFTS, batch=True)
    members = fleet.drones
    assert all(isinstance(d, Member) for d in members)
    codecs = [CommandCodec(c.drone.id, bytes.fromhex(c.drone.key)) for c in cfgs]
    rng = np.random.default_rng(5)
    seqs = [0] * N
    late: list[tuple[int, int, bytes]] = []  # (due tick, member, bytes): reordered packets
    modes_seen: list[set[str]] = [set() for _ in range(N)]
    fs_seen: list[set[str]] = [set() for _ in range(N)]
    py_ticks = 0
    n_ticks = int(round(22.0 / TICK))

    def both(i: int, fn: str, *args: object) -> None:
        a = getattr(lone[i], fn)(*args)
        b = getattr(members[i], fn)(*args)
        assert a == b, (i, fn, a, b)

    for a, b in zip(lone, members, strict=True):  # before the first tick: no readings yet
        assert a.telemetry(0.0) == b.telemetry(0.0)
    for k in range(1, n_ticks + 1):
        t = k * TICK
        if k == 100:  # member 2: operator take-off, then flies without commands until 6 s
            both(2, "operator", t, "arm")
            both(2, "operator", t, "takeoff")
        if k == 300:
            both(3, "operator", t, "arm")
            both(3, "operator", t, "takeoff")
        for d in lone:
            d.tick(t)
        fleet.tick(t)
        py_ticks += int(fleet._L[kn.L_PY].sum())
        while late and late[0][0] <= k:
            _, i, data = late.pop(0)
            both(i, "receive_command", t, data)
        if k % 6 == 0:
            for i in range(N):
                z: float | None = None
                flags = CommandFlags(0)
                send = True
                if i == 0:  # take-off by flag, then altitude steps
                    if t < 0.6:
                        continue
                    flags = CommandFlags.TAKEOFF if t < 1.0 else CommandFlags(0)
                    z = 0.8 if t < 8.0 else 1.3
                    if 15.0 <= t < 15.1:
                        flags = CommandFlags.LAND
                elif i == 1:  # lossy, reordered; take-off by flag; HOLD for a while
                    if t < 0.3:
                        continue
                    flags = CommandFlags.TAKEOFF if t < 0.6 else CommandFlags(0)
                    if 9.0 <= t < 11.0:
                        flags |= CommandFlags.HOLD
                    u = rng.random()
                    send = u > 0.15 and not 12.0 <= t < 12.2  # lost (a burst at 12 s: held)
                    if 0.15 < u < 0.33:  # late by one to three ticks, or by 200 ms (recovered by then)
                        seqs[i] += 1
                        c = _command(i, seqs[i], t, lone[i].true_state, z, flags)
                        late.append((k + (1 + int(10 * u) % 3 if u < 0.3 else 40), i,
                                     codecs[i].encode(c)))
                        late.sort(key=lambda e: e[0])
                        continue
                elif i == 2:  # commands from 6 s; cut at 9-10.2 s (level tier, back), 13 s on
                    if t < 6.0 or 9.0 <= t < 10.2 or t >= 13.0:
                        continue
                else:  # member 3: streaming from 2 s, ESTOP flag once on the ground
                    if t < 1.0:
                        continue
                    if t < 1.1:
                        flags = CommandFlags.ESTOP
                    if t >= 12.0:
                        continue
                seqs[i] += 1
                c = _command(i, seqs[i], t, lone[i].true_state, z, flags)
                data = codecs[i].encode(c)
                if send:
                    both(i, "receive_command", t, data)
                    if i == 1 and rng.random() < 0.1:
                        both(i, "receive_command", t, data)  # a duplicate
        for i in range(N):
            a, b = lone[i], members[i]
            assert a.true_state == b.true_state, (i, t)
            assert a.estimate == b.estimate, (i, t)
            sa, sb = _state(a), _state(b)
            assert sa == sb, (i, t, [(x, y) for x, y in zip(sa, sb, strict=True) if x != y])
            if k % 40 == 0:
                assert a.telemetry(t) == b.telemetry(t), (i, t)
            modes_seen[i].add(a.mode)
            fs_seen[i].add(a.failsafe)
    for i in range(N):
        ta, tb = lone[i].telemetry(22.0), members[i].telemetry(22.0)
        assert ta == tb, i
    # the stories went where they should
    assert {DroneMode.TAKEOFF, DroneMode.FLIGHT, DroneMode.LANDING, DroneMode.LANDED} <= modes_seen[0]
    assert {DroneMode.TAKEOFF, DroneMode.FLIGHT} <= modes_seen[1]
    assert {"level", "land"} <= fs_seen[2] and DroneMode.LANDED in modes_seen[2]
    assert DroneMode.LANDING in modes_seen[3]
    js = lone[1].jitter.stats
    assert js.held > 0 and js.recovered > 0 and js.lost > 0 and js.duplicates > 0
    assert lone[1].rejected > 0
    # the common tick is the compiled pass: events only in Python
    assert 0 < py_ticks < 0.01 * N * n_ticks, py_ticks


def test_jitter_buffer_quiet_until_and_steady() -> None:
    """What the fleet relies on to skip a member's jitter buffer: before ``quiet_until()``,
    ``current(now)`` changes nothing and returns ``steady(now)``; on a lossy, reordered,
    jittery stream (held, recovered, late packets, a station restart)."""
    from protocol.jitter_buffer import JitterBuffer

    jb = JitterBuffer(0.12, grace=0.0)
    rng = np.random.default_rng(9)
    pending: list[tuple[float, Command]] = []
    seq, base = 0, 0.0
    quiet = 0
    for k in range(1, 6001):
        now = k * TICK
        if k % 6 == 0:
            seq += 1
            if k == 3000:  # the station restarts: a new time base
                seq, base = 1, -now + 5.0
            c = Command(seq, now + base, 0.01 * (seq % 7), -0.01 * (seq % 5), 1.0,
                        history=((0.0, 0.0),) if seq % 2 else ())
            if rng.random() > 0.1:
                pending.append((now + 0.005 + 0.03 * rng.random() ** 3, c))
        pending.sort(key=lambda p: p[0])
        due = [p for p in pending if p[0] <= now]
        pending = [p for p in pending if p[0] > now]
        for t_arr, cmd in due:
            jb.push(t_arr, cmd)
        q = jb.quiet_until()
        before = (jb.stats.as_dict(), jb._next, dict(jb._pending), jb.setpoint_in_force, jb.in_force)
        sp = jb.current(now)
        if now < q:
            quiet += 1
            assert sp == jb.steady(now)
            assert before == (jb.stats.as_dict(), jb._next, dict(jb._pending),
                              jb.setpoint_in_force, jb.in_force)
    st = jb.stats
    assert quiet > 2000 and st.held > 0 and st.recovered > 0 and jb.resyncs == 1, (quiet, st)
