"""Must show: with commands cut mid-flight the drone enters the level tier T_level after the
last command, holds its velocity at zero on its own optical-flow estimate (``modes.failsafe_hold``)
and lands after T_land with the hold still active, drifting <= 10 cm from the station's loss
to touchdown (also in 0.3 m/s of wind) and touching down slower than the documented
touchdown speed; with the hold off it only levels (the old behaviour). Plus the mode machine."""

from __future__ import annotations

import math
from dataclasses import replace

import pytest
from emulator_sim import deg, make_sim, report

from drone_emulator.config import EmulatorConfig


def _tilted_sim(seed=11):
    """Hover with commands streaming; the test-only hold is given a 3 deg roll offset so that
    levelling is visible."""
    sim = make_sim(seed=seed)
    sim.takeoff()
    sim.run_for(3.0)
    return sim


def test_failsafe_timeline_without_hold_levels():
    """``modes.failsafe_hold = false``: the level tier only levels (references exactly 0)."""
    cfg = EmulatorConfig()
    cfg = cfg.replace(modes=cfg.modes.replace(failsafe_hold=False))
    T_level, T_land = cfg.modes.t_level, cfg.modes.t_land
    sim = make_sim(cfg, seed=11)
    d = sim.drone
    sim.takeoff()
    # stream commands that hold a 4 deg roll (and the true position drifts, that's fine)
    orig = sim.codec.encode

    def tilted(cmd):
        return orig(replace(cmd, phi_r=math.radians(4.0), theta_r=0.0))

    sim.codec.encode = tilted
    sim.run_for(3.0)
    assert abs(d.phi_r - math.radians(4.0)) < 1e-3 and d.failsafe == ""
    t_cut = sim.t
    sim.cut_commands_at = t_cut
    sim.record = True
    sim.log.clear()
    assert sim.run_until(lambda: d.mode == "landed", 30.0), d.mode
    sim.run_for(1.0)
    log = sim.log
    t_last = d.last_command_time  # the last command sent before the cut took effect tau later
    t_level = next(e[0] for e in log if e[5] == "level")
    t_landing = next(e[0] for e in log if e[4] == "landing")
    t_landed = next(e[0] for e in log if e[4] == "landed")
    phi_at = {round(e[0], 3): e[1][3] for e in log}
    phi_after = max(abs(e[1][3]) for e in log if t_level + 0.5 <= e[0] <= t_landing)
    z_at_landing = next(e[1][2] for e in log if e[0] >= t_landing)
    v_td = d.plant.last_touchdown_speed
    max_descent = max(-e[1][8] for e in log)
    lines = ["failsafe timeline without the velocity hold (s after the cut):"]
    lines.append(f"  cut at t={t_cut:.3f} s, roll {deg(phi_at[round(t_cut + 0.005, 3)]):.2f} deg")
    lines.append(f"  last command took effect at +{t_last - t_cut:.3f} s (jitter buffer tau = "
          f"{cfg.link.tau} s): the watchdog counts from there")
    lines.append(f"  level tier at +{t_level - t_cut:.3f} s (T_level = {T_level} s); |roll| from "
          f"+{t_level - t_cut + 0.5:.1f} s on <= {deg(phi_after):.2f} deg")
    lines.append(f"  landing at +{t_landing - t_cut:.3f} s (T_level + T_land = {T_level + T_land} s), "
          f"from z = {z_at_landing:.3f} m")
    lines.append(f"  landed at +{t_landed - t_cut:.3f} s; touchdown speed {v_td:.3f} m/s (bound "
          f"{cfg.modes.touchdown_speed} m/s, crash above {cfg.plant.crash_speed} m/s); max "
          f"descent rate {max_descent:.3f} m/s; mode {d.mode}, crashed {d.crashed}")
    report("\n".join(lines))
    assert t_cut < t_last <= t_cut + cfg.link.tau + 0.001
    assert t_last + T_level - 0.001 <= t_level <= t_last + T_level + 0.011
    # levelled = references zero from the level tier on; the true roll then only carries the
    # roll-estimation error (same 2 deg bound as the hover)
    assert all(e[6] == 0.0 and e[7] == 0.0 for e in log if e[0] >= t_level)
    assert phi_after < math.radians(2.0)
    assert t_last + T_level + T_land - 0.001 <= t_landing <= t_last + T_level + T_land + 0.011
    assert not d.crashed
    assert v_td is not None and v_td <= cfg.modes.touchdown_speed
    assert d.true_state[2] == 0.0 and not d.modes.motors_on


def _cut_and_land(seed, wind=0.0, settle=8.0):
    """Hover under the test-only position hold, cut the commands, run to touchdown; returns
    the sim, the cut time and the true state at the cut."""
    cfg = EmulatorConfig()
    if wind:
        cfg = cfg.replace(wind=cfg.wind.replace(mean=(wind, 0.0, 0.0)))
    sim = make_sim(cfg, seed=seed)
    d = sim.drone
    sim.takeoff()
    sim.run_for(settle)
    t_cut, s0 = sim.t, d.true_state
    sim.cut_commands_at = t_cut
    sim.record = True
    sim.log.clear()
    assert sim.run_until(lambda: d.mode in ("landed", "crashed"), 30.0), d.mode
    return sim, t_cut, s0


def test_failsafe_timeline_holds_velocity():
    cfg = EmulatorConfig()
    T_level, T_land = cfg.modes.t_level, cfg.modes.t_land
    assert cfg.modes.failsafe_hold
    sim, t_cut, s0 = _cut_and_land(11)
    d = sim.drone
    log = sim.log
    t_last = d.last_command_time
    t_level = next(e[0] for e in log if e[5] == "level")
    t_landing = next(e[0] for e in log if e[4] == "landing")
    t_landed = next(e[0] for e in log if e[4] == "landed")
    hold = [e for e in log if t_level <= e[0] < t_landed]
    drift = math.hypot(d.true_state[0] - s0[0], d.true_state[1] - s0[1])
    # RMS: the estimate carries short spikes from the optical flow's wrong matches
    above = [e for e in hold if e[1][2] > 0.3]
    v_est = math.sqrt(sum(e[2][6] ** 2 + e[2][7] ** 2 for e in above) / len(above))
    v_true = max(math.hypot(e[1][6], e[1][7]) for e in hold if e[1][2] > 0.3)
    v_td = d.plant.last_touchdown_speed
    report("\n".join([
        "failsafe with the velocity hold (s after the cut):",
        f"  last command took effect at +{t_last - t_cut:.3f} s; level tier + hold at "
        f"+{t_level - t_cut:.3f} s; landing at +{t_landing - t_cut:.3f} s; landed at "
        f"+{t_landed - t_cut:.3f} s",
        f"  above 0.3 m: estimated |v| RMS {v_est:.3f} m/s, true max {v_true:.3f} m/s; drift from "
        f"the cut to touchdown {100 * drift:.1f} cm; touchdown speed {v_td:.3f} m/s",
    ]))
    assert t_cut < t_last <= t_cut + cfg.link.tau + 0.001
    assert t_last + T_level - 0.001 <= t_level <= t_last + T_level + 0.011
    assert t_last + T_level + T_land - 0.001 <= t_landing <= t_last + T_level + T_land + 0.011
    # the hold commands the references from the level tier through the whole descent
    assert all(e[5] in ("level", "land") for e in hold)
    assert any(e[6] != 0.0 or e[7] != 0.0 for e in hold)
    assert all(abs(e[6]) <= cfg.inner.tilt_max and abs(e[7]) <= cfg.inner.tilt_max for e in hold)
    assert v_est < 0.05 and v_true < 0.1
    assert drift <= 0.10
    assert not d.crashed and v_td is not None and v_td <= cfg.modes.touchdown_speed
    assert d.true_state[2] == 0.0 and not d.modes.motors_on and not d.holding


@pytest.mark.parametrize("seed,wind", [(1, 0.0), (3, 0.0), (1, 0.3), (3, 0.3)])
def test_failsafe_drift_bound(seed, wind):
    """Station loss to touchdown drifts <= 10 cm, also leaning into a 0.3 m/s wind (the hold
    starts from the station's trim; its integral keeps it)."""
    sim, _t_cut, s0 = _cut_and_land(seed, wind)
    d = sim.drone
    drift = math.hypot(d.true_state[0] - s0[0], d.true_state[1] - s0[1])
    report(f"failsafe drift seed {seed}, wind {wind} m/s: {100 * drift:.1f} cm")
    assert d.mode == "landed" and not d.crashed
    assert drift <= 0.10


def test_velocity_hold_design_matches_config():
    """The configured gains are mambo.design.velocity_hold's (omega 1.2 rad/s, zeta 0.9)
    and the sampled cascade around the inner LQR is stable with a well-damped dominant pair."""
    from mambo.design.velocity_hold import design_velocity_hold

    cfg = EmulatorConfig().modes
    g = design_velocity_hold()
    assert abs(g.kp - cfg.failsafe_hold_kp) < 5e-4 and abs(g.ki - cfg.failsafe_hold_ki) < 5e-4
    assert g.stable
    slow = sorted(g.poles_s, key=lambda p: p.real)[-3:]
    poles = ", ".join(f"{p.real:.2f}{p.imag:+.2f}j" for p in slow)
    report(f"velocity hold: kp {g.kp:.3f} rad/(m/s), ki {g.ki:.3f} rad/m; cascade poles {poles} rad/s")
    assert -1.3 < g.dominant.real < -1.0
    zeta = [-p.real / abs(p) for p in slow if abs(p.imag) > 1e-6]
    assert zeta and min(zeta) > 0.5


def test_commands_back_clear_level_tier():
    sim = _tilted_sim()
    d = sim.drone
    sim.cut_commands_at = sim.t
    sim.run_for(1.0)
    assert d.failsafe == "level"
    assert d.holding
    sim.cut_commands_at = None
    sim.run_for(0.5)
    assert d.failsafe == "" and d.mode == "flight" and not d.holding


def test_no_commands_ever_means_level_hover():
    """The watchdog arms with the first command of a flight: without an outer loop the drone
    hovers level (the take-off-and-hover case)."""
    sim = make_sim(seed=4, hold=False)
    sim.takeoff()
    sim.run_for(5.0)
    assert sim.drone.mode == "flight" and sim.drone.failsafe == ""


def test_operator_land_and_estop():
    sim = make_sim(seed=8)
    d = sim.drone
    sim.takeoff()
    sim.run_for(1.0)
    assert d.operator(sim.t, "land").ok
    assert sim.run_until(lambda: d.mode == "landed", 15.0)
    assert not d.crashed and d.plant.last_touchdown_speed <= d.config.modes.touchdown_speed
    # take off again, then emergency stop at 1 m: motors off, the fall is a crash
    assert d.operator(sim.t, "arm").ok and d.operator(sim.t, "takeoff").ok
    assert sim.run_until(lambda: d.mode == "flight", 15.0)
    assert d.operator(sim.t, "estop").ok
    t_stop = sim.t
    assert sim.run_until(lambda: d.crashed, 2.0)
    report(f"estop at z=1 m: crash after {d.crash_time - t_stop:.3f} s: {d.plant.crash_reason}")
    assert d.mode == "crashed"
    assert 0.3 < d.crash_time - t_stop < 0.6
    assert not d.operator(sim.t, "takeoff").ok


@pytest.mark.parametrize("op,mode", [("takeoff", "idle"), ("disarm", "idle")])
def test_refusals(op, mode):
    sim = make_sim(seed=1)
    sim.run_for(0.1)
    rep = sim.drone.operator(sim.t, op)
    assert sim.drone.mode == mode
    if op == "takeoff":
        assert not rep.ok and "not armed" in rep.message
    assert not sim.drone.operator(sim.t, "fly-to-the-moon").ok
    assert not sim.drone.operator(sim.t, "takeoff", z=float("nan")).ok


def test_battery_limit_lands():
    cfg = EmulatorConfig()
    cfg = cfg.replace(modes=cfg.modes.replace(flight_time_limit=8.0))
    sim = make_sim(cfg, seed=9, hold=False)
    d = sim.drone
    sim.takeoff()
    assert sim.run_until(lambda: d.mode == "landing", 10.0)
    assert d.failsafe == "battery"
    assert sim.run_until(lambda: d.mode == "landed", 15.0) and not d.crashed


def test_command_flags_drive_the_modes():
    from protocol.messages import Command
    from protocol.vocab import CommandFlags

    ARM, TAKEOFF, LAND = CommandFlags.ARM, CommandFlags.TAKEOFF, CommandFlags.LAND
    HOLD, ESTOP = CommandFlags.HOLD, CommandFlags.ESTOP

    sim = make_sim(seed=12, hold=False)
    d = sim.drone
    sim.run_for(1.0)
    seq = [0]

    def send(flags, phi=0.0, z=None, n=1):
        for _ in range(n):
            seq[0] += 1
            d.receive_command(sim.t, sim.codec.encode(Command(seq[0], sim.t, phi, 0.0, z, flags)))
            sim.run_for(0.03)

    send(ARM | TAKEOFF, z=0.8, n=10)
    assert d.mode == "takeoff" and d.modes.z_target == 0.8
    assert sim.run_until(lambda: (send(ARM, z=0.8) or d.mode == "flight"), 15.0)
    send(ARM | HOLD, phi=0.2, z=0.8, n=10)
    # HOLD: attitude references ignored; the drone holds its velocity at zero on its own
    # estimate (as in its watchdog tiers) instead of only levelling
    assert d.holding and abs(d.phi_r) < 0.02, d.phi_r
    send(ARM, phi=0.05, z=0.8, n=10)
    assert abs(d.phi_r - 0.05) < 1e-9
    send(ARM | LAND, n=10)
    assert d.mode == "landing"
    assert sim.run_until(lambda: (send(ARM | LAND) or d.mode == "landed"), 15.0)
    assert not d.crashed
    # ESTOP acts at arrival, before the jitter buffer's playout (tau later)
    send(ARM | TAKEOFF, z=0.8, n=3)
    assert sim.run_until(lambda: (send(ARM) or d.mode == "flight"), 15.0)
    seq[0] += 1
    d.receive_command(sim.t, sim.codec.encode(Command(seq[0], sim.t, 0.0, 0.0, None, ESTOP)))
    assert not d.modes.motors_on and d.failsafe == "estop"


def test_watchdog_forgets_commands_of_a_previous_flight():
    sim = make_sim(seed=13)
    d = sim.drone
    sim.takeoff()
    sim.run_for(2.0)
    assert d.operator(sim.t, "land").ok
    assert sim.run_until(lambda: d.mode == "landed", 15.0)
    sim.hold = False  # the station is gone; the operator flies again without an outer loop
    sim.run_for(5.0)
    assert d.operator(sim.t, "arm").ok and d.operator(sim.t, "takeoff").ok
    assert sim.run_until(lambda: d.mode == "flight", 15.0)
    sim.run_for(3.0)
    assert d.mode == "flight" and d.failsafe == ""
