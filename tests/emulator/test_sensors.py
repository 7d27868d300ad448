"""Sensors: documented noise levels, biases, heating, ranges, dropouts, spikes, delays."""

from __future__ import annotations

import math

import numpy as np
from emulator_sim import report

from drone_emulator.config import EmulatorConfig
from drone_emulator.plant import Plant
from drone_emulator.sensors import Sensors


def _setup(z=1.0, sensors=None, seed=0):
    cfg = EmulatorConfig()
    if sensors:
        cfg = cfg.replace(sensors=sensors(cfg.sensors))
    pl = Plant(cfg, np.random.default_rng(seed))
    if z > 0:
        pl.landed = False
        pl.state = (0.0, 0.0, z) + (0.0,) * 9
        pl.specific_force = (0.0, 0.0, 9.81)
    return cfg, pl, Sensors(cfg, np.random.default_rng(seed + 1))


def _collect(sens, pl, n, motors_on=True, t0=0.0):
    out = []
    for k in range(n):
        out.append(sens.sample(t0 + (k + 1) * 0.005, pl, motors_on))
    return out


def test_imu_noise_and_bias_levels():
    cfg, pl, s = _setup(z=0.0)
    r = _collect(s, pl, 4000, motors_on=False)
    A = np.array([x.accel for x in r])
    G = np.array([x.gyro for x in r])
    assert np.allclose(A.std(axis=0), cfg.sensors.accel.noise_std, rtol=0.1)
    assert np.allclose(G.std(axis=0), cfg.sensors.gyro.noise_std, rtol=0.15)
    assert abs(A[:, 2].mean() - 9.81) < 0.15  # specific force at rest: +g (plus residual bias)
    report(f"accel std {A.std(axis=0).round(4)} m/s^2, gyro std {G.std(axis=0).round(5)} rad/s")


def test_temperature_heats_and_drives_gyro_bias():
    cfg, pl, s = _setup()
    b0 = s.gyro_bias()
    _collect(s, pl, int(60 / 0.005))
    dT = s.T - cfg.sensors.temperature.ambient
    assert math.isclose(dT, cfg.sensors.temperature.rise * (1 - math.exp(-1)), rel_tol=0.02)
    b1 = s.gyro_bias()
    # yaw bias drifts with temperature, roll gets the in-flight bias on top
    assert math.isclose(b1[2] - b0[2], cfg.sensors.gyro.temp_coeff[2] * dT, abs_tol=5e-4)
    assert abs(b1[0] - b0[0] - cfg.sensors.gyro.roll_bias) < 0.005


def test_ultrasound_range_dropouts_spikes():
    cfg, pl, s = _setup(z=1.0)
    r = _collect(s, pl, 40000)
    ups = [x for x in r if x.us_new]
    n = len(ups)
    assert abs(n - 200 * cfg.sensors.ultrasound.rate) < 3  # 200 s at 25 Hz
    invalid = sum(1 for x in ups if not x.us_valid) / n
    spikes = sum(1 for x in ups if x.us_valid and abs(x.z_us - 1.0) > 0.05) / n
    good = np.array([x.z_us for x in ups if x.us_valid and abs(x.z_us - 1.0) <= 0.05])
    report(f"ultrasound: {n} updates, invalid {100 * invalid:.2f} %, false echoes "
          f"{100 * spikes:.2f} %, noise {1000 * good.std():.2f} mm")
    assert abs(invalid - cfg.sensors.ultrasound.dropout_prob) < 0.01
    assert abs(spikes - cfg.sensors.ultrasound.spike_prob) < 0.006
    assert abs(good.std() - cfg.sensors.ultrasound.noise_std) < 0.001
    # on the ground: below the minimum range, invalid
    _, pl0, s0 = _setup(z=0.0)
    assert not any(x.us_valid for x in _collect(s0, pl0, 400, motors_on=False) if x.us_new)


def test_optical_flow_scale_and_invalid_regimes():
    cfg, pl, s = _setup(z=1.0)
    pl.state = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 0.0, 0.0, 0.0)
    r = [x for x in _collect(s, pl, 4000) if x.flow_new and x.flow_valid]
    vx = np.array([x.vx_of for x in r])
    med = float(np.median(vx))
    assert abs(med - 0.5 * (1 + cfg.sensors.flow.scale_error)) < 0.01
    # too low, too fast: invalid
    pl.state = (0.0, 0.0, 0.1) + (0.0,) * 9
    assert not any(x.flow_valid for x in _collect(s, pl, 100, t0=30.0)[20:] if x.flow_new)
    pl.state = (0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 3.0, 0.0, 0.0, 0.0, 0.0, 0.0)
    assert not any(x.flow_valid for x in _collect(s, pl, 100, t0=40.0)[20:] if x.flow_new)


def test_sample_delays():
    cfg, pl, s = _setup(z=1.0, sensors=lambda sc: sc.replace(
        ultrasound=sc.ultrasound.replace(dropout_prob=0.0, spike_prob=0.0)))
    _collect(s, pl, 50)
    pl.state = (0.0, 0.0, 1.5) + (0.0,) * 9
    r = _collect(s, pl, 40, t0=50 * 0.005)
    first = next(k for k, x in enumerate(r) if x.us_valid and abs(x.z_us - 1.5) < 0.05)
    # 20 ms sensor delay + up to one 40 ms update period
    assert 4 <= first + 1 <= 4 + 8 + 1


def test_ideal_sensors():
    cfg, pl, s = _setup(z=1.0, sensors=lambda sc: sc.replace(enabled=False))
    r = _collect(s, pl, 400)
    assert all(x.gyro == (0.0, 0.0, 0.0) and x.accel == (0.0, 0.0, 9.81) for x in r)
    assert all(x.z_us == 1.0 for x in r if x.us_valid)
