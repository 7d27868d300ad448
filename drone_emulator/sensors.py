"""Onboard sensors of the emulated Mambo, sampled every 5 ms (200 Hz) from the true plant.

Each sensor has seeded noise from the passed-in generator and the imperfections of Sec. II-A
and IV of the paper. Default levels (``[sensors.*]`` in ``deploy/emulator.toml``):

==============  ========================================================================
accelerometer   body specific force f_B = R^T (a - g) (includes rotor drag), 200 Hz,
                white noise 0.08 m/s^2 per axis (MPU-6000 class: 400 ug/sqrt(Hz) at
                ~100 Hz bandwidth is 0.04 m/s^2, doubled for propeller vibration), residual
                bias N(0, 0.03 m/s^2) per axis drawn at power-on plus an optional fixed bias.
gyroscope       body rates (p, q, r), 200 Hz, white noise 1.5e-3 rad/s (0.005 deg/s/sqrt(Hz)
                plus vibration), bias = in-flight roll bias on p (0.02 rad/s = 1.1 deg/s, the
                "large roll error" of Sec. IV, appearing with a 5 s time constant once the
                motors run, so the ground calibration cannot remove it) + N(0, 1e-3) per
                axis (removed by the ground calibration) + temp_coeff (T - T_0) with
                (2e-4, 5e-5, 1e-3) rad/s/degC for (p, q, r) + a random walk 2e-5 rad/s/sqrt(s).
temperature     heats from ambient (22 degC) by 15 degC with a 60 s time constant while the
                motors run, cools with 180 s; 0.05 degC noise.
ultrasound      slant range z / (cos phi cos theta), 25 Hz updates held between updates,
                20 ms delay, 5 mm noise, valid in [0.1, 3] m (invalid on the ground), 2 %
                dropouts, 1 % false echoes uniform in the range (Sec. IV "random false
                measurements").
optical flow    heading-frame velocities (xdot, ydot) rotated by -psi, 60 Hz, 50 ms delay,
                0.05 m/s noise, +5 % scale error, invalid below 0.2 m, above 1.5 m/s or
                when rotating faster than 3 rad/s, 1 % wrong matches (Sec. II-A iii).
barometer       pressure altitude z + random walk 5e-3 m/sqrt(s) + 0.08 m noise, 25 Hz.
==============  ========================================================================

``sensors.enabled = false`` makes every sensor ideal (for debugging the estimator).
Delays are whole ticks (``round(delay / 5 ms)``) of the true signal.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from typing import Generic, TypeVar

import numpy as np

from drone_emulator.config import EmulatorConfig
from drone_emulator.plant import Plant
from mambo import paper

_V = TypeVar("_V")
_Vec3 = tuple[float, float, float]


@dataclass(slots=True)
class Readings:
    """One 200 Hz sample of every sensor, as the flight software reads it."""

    t: float
    accel: tuple[float, float, float]
    """Body specific force (m/s^2); at rest level it reads (0, 0, +g)."""
    gyro: tuple[float, float, float]
    """Body rates p, q, r (rad/s)."""
    temperature: float
    """IMU temperature (degC)."""
    z_us: float
    """Ultrasound range (m), last update (held)."""
    us_valid: bool
    us_new: bool
    """True on the tick where a new ultrasound update arrived."""
    vx_of: float
    vy_of: float
    flow_valid: bool
    flow_new: bool
    baro: float
    """Pressure altitude (m) relative to power-on."""


class _Delay(Generic[_V]):
    """Fixed delay line of n ticks (n = 0: pass-through)."""

    __slots__ = ("n", "q")

    def __init__(self, n: int) -> None:
        self.n = n
        self.q: deque[_V] = deque()

    def __call__(self, v: _V) -> _V:
        if self.n == 0:
            return v
        self.q.append(v)
        if len(self.q) > self.n:
            return self.q.popleft()
        return self.q[0]


class Sensors:
    """All onboard sensors. ``sample(now, plant, motors_on) -> Readings``."""

    def __init__(self, cfg: EmulatorConfig, rng: np.random.Generator, period: float = paper.T_s_i) -> None:
        self.rng = rng
        self.period = period
        sc = cfg.sensors
        self.ideal = not sc.enabled
        on = 0.0 if self.ideal else 1.0
        self.g = cfg.true_vehicle.g
        a, gy, te, us, fl, ba = sc.accel, sc.gyro, sc.temperature, sc.ultrasound, sc.flow, sc.baro
        n0 = rng.standard_normal(6)
        self.acc_noise = a.noise_std * on
        self.acc_bias = tuple(on * (a.bias[i] + a.bias_std * float(n0[i])) for i in range(3))
        self.gyro_noise = gy.noise_std * on
        self.roll_bias = on * gy.roll_bias
        self.e_onset = math.exp(-period / gy.roll_bias_onset)
        self.onset = 0.0
        """0..1: how much of the in-flight roll bias is present."""
        self.gyro_bias0 = (on * gy.bias_std * float(n0[3]),
                           on * gy.bias_std * float(n0[4]), on * gy.bias_std * float(n0[5]))
        self.gyro_tc = tuple(on * c for c in gy.temp_coeff)
        self.gyro_walk_step = gy.bias_walk * math.sqrt(period) * on
        self.gyro_walk = [0.0, 0.0, 0.0]
        self.T_amb = te.ambient
        self.T = te.ambient
        self.T_rise = te.rise * on
        self.e_heat = math.exp(-period / te.heat_time_constant)
        self.e_cool = math.exp(-period / te.cool_time_constant)
        self.T_noise = te.noise_std * on
        self.us = us
        self.us_noise = us.noise_std * on
        self.us_drop = us.dropout_prob * on
        self.us_spike = us.spike_prob * on
        self.us_period = 1.0 / us.rate
        self.us_next = 0.0
        self.us_val = 0.0
        self.us_valid = False
        self.fl = fl
        self.fl_noise = fl.noise_std * on
        self.fl_scale = 1.0 + fl.scale_error * on
        self.fl_out = fl.outlier_prob * on
        self.fl_period = 1.0 / fl.rate
        self.fl_next = 0.0
        self.fl_val = (0.0, 0.0)
        self.fl_valid = False
        self.ba_noise = ba.noise_std * on
        self.ba_walk_step = ba.walk * math.sqrt(period) * on
        self.ba_walk = 0.0
        self.ba_period = 1.0 / ba.rate
        self.ba_next = 0.0
        self.ba_val = 0.0

        def nd(d: float) -> int:
            return 0 if self.ideal else int(round(d / period))

        self.d_acc: _Delay[_Vec3] = _Delay(nd(a.delay))
        self.d_gyro: _Delay[_Vec3] = _Delay(nd(gy.delay))
        self.d_us: _Delay[float] = _Delay(nd(us.delay))
        self.d_fl: _Delay[tuple[float, float, float, float, float]] = _Delay(nd(fl.delay))
        self.d_ba: _Delay[float] = _Delay(nd(ba.delay))

    def gyro_bias(self) -> tuple[float, float, float]:
        """Current true gyro bias (rad/s): fixed + temperature drift + random walk."""
        dT = self.T - self.T_amb
        b0, tc, w = self.gyro_bias0, self.gyro_tc, self.gyro_walk
        return (b0[0] + self.roll_bias * self.onset + tc[0] * dT + w[0], b0[1] + tc[1] * dT + w[1], b0[2] + tc[2] * dT + w[2])

    def sample(self, now: float, plant: Plant, motors_on: bool) -> Readings:
        """Sample every sensor at ``now`` from the true plant (after ``plant.advance(now)``)."""
        n = self.rng.standard_normal(12).tolist()
        s = plant.state
        # temperature: first-order heating while the motors run
        if motors_on:
            e = self.e_heat
            target = self.T_amb + self.T_rise
        else:
            e = self.e_cool
            target = self.T_amb
        self.T = target + (self.T - target) * e
        ob = 1.0 if motors_on else 0.0
        self.onset = ob + (self.onset - ob) * self.e_onset
        w = self.gyro_walk
        ws = self.gyro_walk_step
        w[0] += ws * n[6]
        w[1] += ws * n[7]
        w[2] += ws * n[8]
        self.ba_walk += self.ba_walk_step * n[9]
        # IMU
        f = self.d_acc(plant.specific_force)
        an, ab = self.acc_noise, self.acc_bias
        accel = (f[0] + ab[0] + an * n[0], f[1] + ab[1] + an * n[1], f[2] + ab[2] + an * n[2])
        om = self.d_gyro(plant.body_rates())
        gb = self.gyro_bias()
        gn = self.gyro_noise
        gyro = (om[0] + gb[0] + gn * n[3], om[1] + gb[1] + gn * n[4], om[2] + gb[2] + gn * n[5])
        temp = self.T + self.T_noise * n[10]
        # slow sensors (delayed true signals, sampled at their own rates, held)
        cphi_cth = math.cos(s[3]) * math.cos(s[4])
        slant = s[2] / cphi_cth if cphi_cth > 0.1 else 1e9
        slant_d = self.d_us(slant)
        vel = self.d_fl((s[6], s[7], s[2], s[5], abs(s[9]) + abs(s[10]) + abs(s[11])))
        z_d = self.d_ba(s[2])
        us_new = fl_new = False
        if now + 1e-9 >= self.us_next:
            self.us_next += self.us_period
            if self.us_next < now:
                self.us_next = now + self.us_period
            us_new = True
            u = self.rng.random(3).tolist()
            us = self.us
            if u[0] < self.us_drop:
                self.us_valid = False
            elif u[1] < self.us_spike:
                self.us_valid = True
                self.us_val = us.min_range + (us.max_range - us.min_range) * u[2]
            elif us.min_range <= slant_d <= us.max_range:
                self.us_valid = True
                self.us_val = slant_d + self.us_noise * n[11]
            else:
                self.us_valid = False
        if now + 1e-9 >= self.fl_next:
            self.fl_next += self.fl_period
            if self.fl_next < now:
                self.fl_next = now + self.fl_period
            fl_new = True
            r = self.rng.standard_normal(2).tolist()
            u = self.rng.random(3).tolist()
            vx, vy, zf, psi, rate = vel
            cp, sp = math.cos(psi), math.sin(psi)
            hx, hy = cp * vx + sp * vy, -sp * vx + cp * vy
            fl = self.fl
            if zf < fl.min_height or math.hypot(hx, hy) > fl.max_speed or rate > fl.max_rate:
                self.fl_valid = False
            elif u[0] < self.fl_out:
                self.fl_valid = True
                self.fl_val = ((2 * u[1] - 1) * fl.max_speed, (2 * u[2] - 1) * fl.max_speed)
            else:
                self.fl_valid = True
                k = self.fl_scale
                self.fl_val = (k * hx + self.fl_noise * r[0], k * hy + self.fl_noise * r[1])
        if now + 1e-9 >= self.ba_next:
            self.ba_next += self.ba_period
            if self.ba_next < now:
                self.ba_next = now + self.ba_period
            self.ba_val = z_d + self.ba_walk + self.ba_noise * float(self.rng.standard_normal())
        return Readings(now, accel, gyro, temp, self.us_val, self.us_valid, us_new,
                        self.fl_val[0], self.fl_val[1], self.fl_valid, fl_new, self.ba_val)
