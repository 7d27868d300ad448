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
import numpy.typing as npt

from drone_emulator import kernels as kn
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
    """All onboard sensors. ``sample(now, plant, motors_on) -> Readings``.

    The per-tick arithmetic is :func:`drone_emulator.kernels.sensors_sample` (compiled, the
    operations of the Python sampler it replaced, bit for bit); the draws are made here, in
    its order, from ``rng``. The state lives in one-column arrays; the attributes (``T``,
    ``onset``, ``us_val``, ...) read and write them."""

    def __init__(self, cfg: EmulatorConfig, rng: np.random.Generator, period: float = paper.T_s_i) -> None:
        self.rng = rng
        self.period = period
        sc = cfg.sensors
        self.ideal = not sc.enabled
        on = 0.0 if self.ideal else 1.0
        self.g = cfg.true_vehicle.g
        a, gy, te, us, fl, ba = sc.accel, sc.gyro, sc.temperature, sc.ultrasound, sc.flow, sc.baro
        self._SS = np.zeros((kn.NS, 1))
        self._C = np.zeros(kn.NC)
        C = self._C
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
        self.T_amb = te.ambient
        self.T = te.ambient
        self.T_rise = te.rise * on
        self.e_heat = math.exp(-period / te.heat_time_constant)
        self.e_cool = math.exp(-period / te.cool_time_constant)
        self.T_noise = te.noise_std * on
        self.us = us
        self.us_noise = us.noise_std * on
        self.us_drop = us.dropout_prob * on
        self.us_period = 1.0 / us.rate
        self.us_next = 0.0
        self.fl = fl
        self.fl_noise = fl.noise_std * on
        self.fl_scale = 1.0 + fl.scale_error * on
        self.fl_out = fl.outlier_prob * on
        self.fl_period = 1.0 / fl.rate
        self.fl_next = 0.0
        self.ba_noise = ba.noise_std * on
        self.ba_walk_step = ba.walk * math.sqrt(period) * on
        self.ba_period = 1.0 / ba.rate
        self.ba_next = 0.0
        C[kn.C_ACCN], C[kn.C_GYRN], C[kn.C_ROLL], C[kn.C_EONSET] = (
            self.acc_noise, self.gyro_noise, self.roll_bias, self.e_onset)
        C[kn.C_TC0:kn.C_TC2 + 1] = self.gyro_tc
        C[kn.C_GWS], C[kn.C_TAMB], C[kn.C_TRISE] = self.gyro_walk_step, self.T_amb, self.T_rise
        C[kn.C_EHEAT], C[kn.C_ECOOL], C[kn.C_TN] = self.e_heat, self.e_cool, self.T_noise
        C[kn.C_USN], C[kn.C_USDROP] = self.us_noise, self.us_drop
        C[kn.C_USMIN], C[kn.C_USMAX] = us.min_range, us.max_range
        C[kn.C_FLN], C[kn.C_FLK], C[kn.C_FLOUT] = self.fl_noise, self.fl_scale, self.fl_out
        C[kn.C_FLMINH], C[kn.C_FLMAXV], C[kn.C_FLMAXR] = fl.min_height, fl.max_speed, fl.max_rate
        C[kn.C_BAN], C[kn.C_BAWS] = self.ba_noise, self.ba_walk_step
        self.us_spike = us.spike_prob * on
        self._SB = np.array([[*self.acc_bias, *self.gyro_bias0]], dtype=float).T.copy()

        def nd(d: float) -> int:
            return 0 if self.ideal else int(round(d / period))

        self.delays = (nd(a.delay), nd(gy.delay), nd(us.delay), nd(fl.delay), nd(ba.delay))
        """Delay lines (ticks) of the accelerometer, gyroscope, ultrasound, flow, barometer."""
        self._DB = delay_buffers(self.delays, 1)
        self._DC = np.array([[d, 0, 0] for d in self.delays], dtype=np.int64)
        self._RD = np.zeros((kn.NR, 1))
        self._MON = np.zeros(1)
        self._draw = (np.zeros((1, 12)), np.zeros((1, 3)), np.zeros((1, 2)), np.zeros((1, 3)),
                      np.zeros(1))
        """This tick's draws (12 normals, ultrasound uniforms, flow normals and uniforms,
        the baro normal), written in place; stale rows are not read by the kernel."""
        self._n12r, self._uur, self._frr, self._fur = (a[0] for a in self._draw[:4])
        self._tail = (self._SS, self._SB, self._C, *self._DB, self._DC, self._RD)
        """The arrays of kn.sensors_sample after the flags, in its order (never rebound)."""
        self._at = (0.0, False, False)
        """(now, us_new, fl_new) of the last :meth:`sample_rd`."""

    # -- state attributes over the arrays ------------------------------------------------------
    def _get(self, k: int) -> float:
        return float(self._SS[k, 0])

    @property
    def T(self) -> float:
        """IMU temperature (degC), true."""
        return self._get(kn.S_T)

    @T.setter
    def T(self, v: float) -> None:
        self._SS[kn.S_T, 0] = v

    @property
    def onset(self) -> float:
        return self._get(kn.S_ONSET)

    @onset.setter
    def onset(self, v: float) -> None:
        self._SS[kn.S_ONSET, 0] = v

    @property
    def gyro_walk(self) -> list[float]:
        """Gyro bias random walk (rad/s, a copy)."""
        out: list[float] = self._SS[kn.S_GW0:kn.S_GW2 + 1, 0].tolist()
        return out

    @property
    def ba_walk(self) -> float:
        return self._get(kn.S_BAW)

    @property
    def us_val(self) -> float:
        return self._get(kn.S_USV)

    @us_val.setter
    def us_val(self, v: float) -> None:
        self._SS[kn.S_USV, 0] = v

    @property
    def us_valid(self) -> bool:
        return bool(self._SS[kn.S_USOK, 0])

    @property
    def fl_val(self) -> tuple[float, float]:
        return (self._get(kn.S_FL0), self._get(kn.S_FL1))

    @property
    def fl_valid(self) -> bool:
        return bool(self._SS[kn.S_FLOK, 0])

    @property
    def ba_val(self) -> float:
        return self._get(kn.S_BA)

    @property
    def us_spike(self) -> float:
        """Probability of a false ultrasound echo per update."""
        return float(self._C[kn.C_USSPIKE])

    @us_spike.setter
    def us_spike(self, v: float) -> None:
        self._C[kn.C_USSPIKE] = v

    def gyro_bias(self) -> tuple[float, float, float]:
        """Current true gyro bias (rad/s): fixed + temperature drift + random walk."""
        dT = self.T - self.T_amb
        b0, tc, w = self.gyro_bias0, self.gyro_tc, self.gyro_walk
        return (b0[0] + self.roll_bias * self.onset + tc[0] * dT + w[0], b0[1] + tc[1] * dT + w[1], b0[2] + tc[2] * dT + w[2])

    def schedule(self, now: float) -> tuple[bool, bool, bool]:
        """(ultrasound, flow, barometer) updates due at ``now`` (advances their clocks)."""
        us_new = now + 1e-9 >= self.us_next
        if us_new:
            self.us_next += self.us_period
            if self.us_next < now:
                self.us_next = now + self.us_period
        fl_new = now + 1e-9 >= self.fl_next
        if fl_new:
            self.fl_next += self.fl_period
            if self.fl_next < now:
                self.fl_next = now + self.fl_period
        ba_new = now + 1e-9 >= self.ba_next
        if ba_new:
            self.ba_next += self.ba_period
            if self.ba_next < now:
                self.ba_next = now + self.ba_period
        return us_new, fl_new, ba_new

    def sample(self, now: float, plant: Plant, motors_on: bool) -> Readings:
        """Sample every sensor at ``now`` from the true plant (after ``plant.advance(now)``)."""
        self.sample_rd(now, plant, motors_on)
        return self.readings()

    def sample_rd(self, now: float, plant: Plant, motors_on: bool) -> None:
        """:meth:`sample` leaving the readings in their array only (``_RD``, rows
        ``drone_emulator.kernels.R_*``); :meth:`readings` makes the Readings of it."""
        rng = self.rng
        n12, uu, fr, fu, bn = self._draw
        rng.standard_normal(out=self._n12r)  # in place, the same draws
        us_new, fl_new, ba_new = self.schedule(now)
        if us_new:
            rng.random(out=self._uur)
        if fl_new:
            rng.standard_normal(out=self._frr)
            rng.random(out=self._fur)
        if ba_new:
            rng.standard_normal(out=bn)
        S = getattr(plant, "_S", None)
        if S is None:  # any object with state and specific_force
            S = np.array([plant.state], dtype=float).T
            SF = np.array([plant.specific_force], dtype=float).T
        else:
            SF = plant._SF
        MON = self._MON
        MON[0] = motors_on
        RD = self._RD
        kn.sensors_sample(S, SF, MON, n12, uu, fr, fu, bn, us_new, fl_new, ba_new, *self._tail)
        RD[kn.R_USN, 0] = us_new
        RD[kn.R_FLN, 0] = fl_new
        self._at = (now, us_new, fl_new)

    def readings(self) -> Readings:
        """The Readings of the last :meth:`sample_rd` (read from its array now)."""
        now, us_new, fl_new = self._at
        ax, ay, az, gp, gq, gr, temp, zus, usv, _, vx, vy, flv, _, baro = self._RD[:, 0].tolist()
        return Readings(now, (ax, ay, az), (gp, gq, gr), temp, zus, usv != 0.0, us_new,
                        vx, vy, flv != 0.0, fl_new, baro)


def delay_buffers(delays: tuple[int, ...], n: int) -> tuple[npt.NDArray[np.float64], ...]:
    """Buffers of the five delay lines of :func:`drone_emulator.kernels.sensors_sample` for
    ``n`` drones: (ticks, width, n) each (at least one row)."""
    return tuple(np.zeros((max(1, d), w, n)) for d, w in zip(delays, (3, 3, 1, 5, 1), strict=True))
