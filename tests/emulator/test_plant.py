"""Plant: RK4 sub-steps, ground contact, take-off, crashes, uncertainty knobs, wind, gusts."""

from __future__ import annotations

import math

import numpy as np
import pytest

from drone_emulator.config import EmulatorConfig
from drone_emulator.plant import Plant
from mambo.vehicle.dynamics import rk4_step
from mambo.vehicle.rotors import mix

MG = 0.063 * 9.81


def _plant(**sections):
    cfg = EmulatorConfig.from_dict(sections)  # validated, like a TOML file
    return Plant(cfg, np.random.default_rng(0)), cfg


def _run(pl, thrusts, seconds, t0=None, dt=0.005):
    t = pl.t if t0 is None else t0
    for _ in range(int(round(seconds / dt))):
        t += dt
        pl.advance(t, thrusts)
    return t


def test_rests_on_ground_and_never_sinks():
    pl, _ = _plant()
    _run(pl, mix(0.5 * MG, 0.0, 0.0, 0.0), 1.0)
    assert pl.landed and pl.state[2] == 0.0 and pl.state[8] == 0.0
    assert pl.specific_force == (0.0, 0.0, 9.81)


def test_takeoff_when_thrust_exceeds_weight_and_matches_rk4():
    pl, cfg = _plant(vehicle={"tau_motor": 0.0}, plant={"drag_z": 0.0})
    T = mix(1.2 * MG, 0.0, 0.0, 0.0)
    _run(pl, T, 0.5)
    assert not pl.landed
    # 0.2 g upwards for 0.5 s (no lag, no vertical drag): z = 0.5 * 0.2 g * t^2
    assert math.isclose(pl.state[2], 0.5 * 0.2 * 9.81 * 0.25, rel_tol=1e-6)
    # same as mambo's rk4_step with 1 ms steps
    s = (0.0,) * 12
    for _ in range(500):
        s = rk4_step(s, (1.2 * MG, 0.0, 0.0, 0.0), 0.001, cfg.true_vehicle)
    assert math.isclose(s[2], pl.state[2], rel_tol=1e-9)


def test_substeps_at_most_dt():
    """0.0123 s with dt = 0.5 ms: 25 sub-steps of 0.492 ms, each the Python RK4 of
    :func:`drone_emulator.plant._rk4` bit for bit (the compiled kernel's operations)."""
    import drone_emulator.plant as pm
    from mambo.vehicle.rotors import forces

    pl, cfg = _plant(plant={"dt": 0.0005}, vehicle={"tau_motor": 0.0})
    pl.landed = False
    pl.state = (0.0, 0.0, 1.0) + (0.0,) * 9
    T = mix(MG, 1e-4, -2e-4, 1e-5)
    f = pl._drag_force(pl.state)
    pl.advance(0.0123, T)
    s = (0.0, 0.0, 1.0) + (0.0,) * 9
    h = 0.0123 / 25
    assert h <= 0.0005
    for _ in range(25):
        s = pm._rk4(s, forces(T, cfg.true_vehicle), h, cfg.true_vehicle, f)
    assert pl.state == s
    s24 = (0.0, 0.0, 1.0) + (0.0,) * 9
    for _ in range(24):  # 24 sub-steps of 0.5125 ms would differ
        s24 = pm._rk4(s24, forces(T, cfg.true_vehicle), 0.0123 / 24, cfg.true_vehicle, f)
    assert pl.state != s24


def test_motor_lag_first_order():
    pl, cfg = _plant()
    pl.landed = False
    pl.state = (0.0, 0.0, 2.0) + (0.0,) * 9
    T = mix(MG, 0.0, 0.0, 0.0)
    pl.advance(cfg.vehicle.tau_motor, T)
    assert math.isclose(pl.thrust[0], T[0] * (1 - math.exp(-1.0)), rel_tol=1e-9)


def test_saturation_and_thrust_scale():
    pl, cfg = _plant(uncertainty={"thrust_scale": 0.5})
    _run(pl, (1.0, 1.0, 1.0, 1.0), 0.2)  # far above T_max
    assert all(t <= cfg.true_vehicle.T_max + 1e-12 for t in pl.thrust)
    assert math.isclose(cfg.true_vehicle.T_max, 0.165)


def test_mass_uncertainty_changes_hover_thrust():
    pl, cfg = _plant(uncertainty={"mass_scale": 1.2}, vehicle={"tau_motor": 0.0})
    assert math.isclose(cfg.true_vehicle.m, 0.063 * 1.2)
    _run(pl, mix(1.1 * MG, 0.0, 0.0, 0.0), 1.0)  # 10 % above nominal weight: stays down
    assert pl.landed


def test_hard_impact_is_a_crash_with_time():
    pl, cfg = _plant()
    pl.landed = False
    pl.state = (0.0, 0.0, 1.0) + (0.0,) * 9
    _run(pl, (0.0,) * 4, 1.0, t0=0.0)
    assert pl.crashed and "hard impact" in pl.crash_reason
    assert math.isclose(pl.crash_time, math.sqrt(2 / 9.81), abs_tol=0.01)  # + vertical drag
    s = pl.state
    _run(pl, mix(2 * MG, 0, 0, 0), 0.5)
    assert pl.state == s  # frozen


def test_soft_touchdown_lands():
    pl, _ = _plant()
    pl.landed = False
    pl.state = (0.0, 0.0, 0.01, 0.0, 0.0, 0.0, 0.0, 0.0, -0.3, 0.0, 0.0, 0.0)
    _run(pl, mix(MG, 0, 0, 0), 0.2)
    assert pl.landed and not pl.crashed and pl.last_touchdown_speed < 0.5


def test_tilt_crash():
    pl, _ = _plant()
    pl.landed = False
    pl.state = (0.0, 0.0, 1.0) + (0.0,) * 9
    _run(pl, mix(MG, 2e-3, 0.0, 0.0), 1.0)
    assert pl.crashed and "tilt" in pl.crash_reason


@pytest.mark.parametrize("start,reason", [((3.99, 0.0, 1.0), "flight volume"), ((0.0, 0.0, 2.99), "flight volume")])
def test_leaving_the_volume_is_a_crash(start, reason):
    pl, _ = _plant()
    pl.landed = False
    pl.state = start + (0.0, 0.0, 0.0, 0.5, 0.0, 0.5, 0.0, 0.0, 0.0)
    _run(pl, mix(MG, 0, 0, 0), 0.5)
    assert pl.crashed and reason in pl.crash_reason


def test_constant_wind_drags_the_drone():
    pl, cfg = _plant(wind={"mean": (1.0, 0.0, 0.0)})
    pl.landed = False
    pl.state = (0.0, 0.0, 1.0) + (0.0,) * 9
    _run(pl, mix(MG, 0, 0, 0), 1.0)
    # a_x ~ drag/m * 1 m/s at first
    assert pl.state[6] > 0.3 and pl.specific_force[0] > 0.0


def test_dryden_gust_statistics():
    pl, _ = _plant(wind={"gust_sigma": (0.5, 0.5, 0.2), "gust_length": 2.0, "gust_airspeed": 2.0})
    g = []
    t = 0.0
    pl.landed = True
    for _ in range(40000):
        t += 0.005
        pl.advance(t, (0.0,) * 4)
        g.append(pl.gust)
    G = np.asarray(g)
    std = G.std(axis=0)
    assert abs(std[0] - 0.5) < 0.08 and abs(std[2] - 0.2) < 0.04
    # correlation time L/V = 1 s: lag-1 s autocorrelation ~ e^-1
    x = G[:, 0] - G[:, 0].mean()
    r = float(np.dot(x[:-200], x[200:]) / np.dot(x, x))
    assert 0.2 < r < 0.55


def test_airborne_start_hovers():
    from drone_emulator.drone import Drone

    cfg = EmulatorConfig.from_dict({"plant": {"z0": 1.0, "x0": 0.5}})
    d = Drone(cfg, np.random.default_rng(0))
    assert d.mode == "flight" and not d.plant.landed
    zmax = 0.0
    for k in range(1, 2001):
        d.tick(k * 0.005)
        zmax = max(zmax, abs(d.true_state[2] - 1.0))
    assert d.mode == "flight" and zmax < 0.05 and abs(d.estimate[0] - 0.5) < 0.5


def test_unrolled_rotation_matches_mambo_frames():
    """The plant unrolls R_WB for speed; it must stay mambo.frames.rotation exactly."""
    from mambo.frames import rotation

    pl, cfg = _plant(wind={"mean": (0.7, -0.4, 0.2)})
    rng = np.random.default_rng(4)
    m = cfg.true_vehicle.m
    for _ in range(200):
        phi, theta, psi = rng.uniform(-0.9, 0.9, 2).tolist() + [float(rng.uniform(-3.1, 3.1))]
        v = rng.uniform(-2.0, 2.0, 3).tolist()
        s = (0.1, -0.2, 1.0, phi, theta, psi, *v, 0.0, 0.0, 0.0)
        R = rotation(phi, theta, psi)
        rel = [v[i] - pl.wind[i] - pl.gust[i] for i in range(3)]
        body = [sum(R[j][i] * rel[j] for j in range(3)) for i in range(3)]  # R^T v
        fb = [-pl._drag * body[0], -pl._drag * body[1], -pl._drag_z * body[2]]
        want = [sum(R[i][j] * fb[j] for j in range(3)) for i in range(3)]  # R f_B
        assert pl._drag_force(s) == pytest.approx(want, rel=1e-12, abs=1e-15)
    # specific force of a flying plant: R^T (f_drag / m) + (0, 0, U_coll / m)
    pl, _ = _plant(plant={"z0": 1.0}, wind={"mean": (0.5, 0.3, 0.0)})
    pl.state = pl.state[:3] + (0.2, -0.1, 0.4) + pl.state[6:]
    pl.advance(0.005, mix(MG, 0.0, 0.0, 0.0))
    assert not pl.landed
    R = rotation(*pl.state[3:6])
    fw = pl._drag_force(pl.state)
    want = [sum(R[j][i] * fw[j] / m for j in range(3)) for i in range(3)]
    want[2] += pl.u[0] / m
    assert pl.specific_force == pytest.approx(want, rel=1e-12, abs=1e-15)
