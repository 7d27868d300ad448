"""The compiled kernels (drone_emulator.kernels) against the Python forms they replace,
bit for bit on random inputs (numba compiles without fast-math; libm's sin/cos/exp)."""

from __future__ import annotations

import math

import numpy as np

from drone_emulator import kernels as kn
from drone_emulator.config import EmulatorConfig
from drone_emulator.plant import Plant, _rk4
from mambo.vehicle.dynamics import derivatives


def _states(n: int, seed: int = 0) -> list[tuple[float, ...]]:
    r = np.random.default_rng(seed)
    scale = np.array([3, 3, 2, 0.8, 0.8, 3.1, 2, 2, 1, 4, 4, 2])
    return [tuple((scale * r.standard_normal(12)).tolist()) for _ in range(n)]


def test_derivatives_and_rk4_are_the_python_ones_bit_for_bit() -> None:
    p = EmulatorConfig().true_vehicle
    r = np.random.default_rng(1)
    k = np.empty(12)
    out = np.empty(12)
    w = np.empty((5, 12))
    for s in _states(300):
        u = tuple((np.array([0.6, 1e-3, 1e-3, 1e-4]) * r.standard_normal(4)).tolist())
        f = tuple((0.01 * r.standard_normal(3)).tolist())
        kn.derivatives(np.array(s), k, *u, p.m, p.g, p.I_x, p.I_y, p.I_z, *f)
        assert tuple(k.tolist()) == derivatives(s, u, p, f)  # type: ignore[arg-type]
        kn.rk4(np.array(s), out, w, *u, 0.001, p.m, p.g, p.I_x, p.I_y, p.I_z, *f)
        assert tuple(out.tolist()) == _rk4(s, u, 0.001, p, f)  # type: ignore[arg-type]


def _drag_py(s: tuple[float, ...], w: tuple[float, ...], drag: float, drag_z: float) -> tuple[float, float, float]:
    """The plant's Python drag the kernel replaced (R_WB = mambo.frames.rotation unrolled)."""
    vx, vy, vz = s[6] - w[0], s[7] - w[1], s[8] - w[2]
    if drag == 0.0 and drag_z == 0.0:
        return (0.0, 0.0, 0.0)
    cf, sf = math.cos(s[3]), math.sin(s[3])
    ct, st = math.cos(s[4]), math.sin(s[4])
    cp, sp = math.cos(s[5]), math.sin(s[5])
    r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    r20, r21, r22 = -st, sf * ct, cf * ct
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    fx, fy, fz = -drag * bx, -drag * by, -drag_z * bz
    return (r00 * fx + r01 * fy + r02 * fz, r10 * fx + r11 * fy + r12 * fz, r20 * fx + r21 * fy + r22 * fz)


def test_drag_is_the_plants_former_python_drag() -> None:
    cfg = EmulatorConfig.from_dict({"wind": {"mean": [0.3, -0.2, 0.05]}})
    pl = Plant(cfg, np.random.default_rng(0))
    pl.gust = (0.1, 0.05, -0.02)
    w = tuple(a + b for a, b in zip(pl.wind, pl.gust, strict=True))
    for s in _states(200, 2):
        got = kn.drag_force(np.array(s), *w, pl._drag, pl._drag_z)
        assert got == _drag_py(s, w, pl._drag, pl._drag_z)  # type: ignore[arg-type]
        assert pl._drag_force(s) == got  # type: ignore[arg-type]


def test_inner_loop_is_the_python_one_bit_for_bit() -> None:
    from drone_emulator.drone import Drone
    from drone_emulator.inner_loop import InnerLoop, _step_py

    cfg = EmulatorConfig()
    K = Drone(cfg, np.random.default_rng(0)).inner_design.K
    p = cfg.vehicle
    r = np.random.default_rng(3)
    n_sat = 0
    for comp in (False, True):
        il = InnerLoop(K, p, cfg.inner.tilt_max, comp)
        for k in range(400):
            sc = 1.0 if k % 2 else 0.02
            xi = tuple((sc * np.array([1, 0.3, 0.3, 0.5, 1, 3, 3, 1]) * r.standard_normal(8)).tolist())
            ref = tuple((sc * np.array([1, 0.4, 0.4, 0.1]) * r.standard_normal(4)).tolist())
            T = il.step(xi, *ref)
            T_py, u_py, sat = _step_py(np.asarray(K), p, cfg.inner.tilt_max, comp, xi, *ref)
            assert (T, il.u, il.saturated) == (T_py, u_py, sat)
            n_sat += sat
    assert 50 < n_sat < 750 and il.n_saturated > 0  # both branches taken


class _PyEstimator:
    """The Python estimator the kernel replaced (drone_emulator.estimator before numba)."""

    def __init__(self, full, to, cfg, g: float, Ts: float) -> None:
        from drone_emulator.estimator import _Compiled

        self.f_full, self.f_to = _Compiled(full), _Compiled(to)
        self.cfg, self.g, self.Ts = cfg, g, Ts
        self.s = (0.0,) * 13
        self.x = self.y = self.psi = 0.0
        self.variant = "ground"
        self.gyro_offset = (0.0, 0.0, 0.0)
        self._cal_sum = [0.0, 0.0, 0.0]
        self._cal_n = 0
        self.T0 = None
        self.spikes_rejected = self.resyncs = 0
        self.last_innovation_z = 0.0
        self._us_ok = False
        self._rejected: list[float] = []

    def step(self, r, u_prev, *, on_ground, calibrate, taking_off) -> None:
        import math

        gp, gq, gr = r.gyro
        if calibrate:
            cs = self._cal_sum
            cs[0] += gp
            cs[1] += gq
            cs[2] += gr
            self._cal_n += 1
            n = self._cal_n
            self.gyro_offset = (cs[0] / n, cs[1] / n, cs[2] / n)
            self.T0 = r.temperature
        if self.T0 is None:
            self.T0 = r.temperature
        go = self.gyro_offset
        p, q = gp - go[0], gq - go[1]
        rr = gr - go[2] - self.cfg.yaw_temp_coeff * (r.temperature - self.T0)
        use_to = self.cfg.takeoff_variant and taking_off and self.s[0] < self.cfg.switch_height
        f = self.f_to if use_to else self.f_full
        self.variant = "ground" if on_ground else ("takeoff" if use_to else "full")
        sp = f.predict(self.s, u_prev)
        yh = f.output(sp)
        ax, ay, az = r.accel
        e_us = 0.0
        if r.us_valid and not on_ground and not use_to:
            e = r.z_us - yh[0]
            self.last_innovation_z = e
            if r.us_new:
                ok = abs(e) <= self.cfg.spike_threshold
                if not ok:
                    rej = self._rejected
                    rej.append(r.z_us)
                    n = self.cfg.resync_updates
                    del rej[:-2 * n]
                    tol = self.cfg.resync_tolerance
                    if sum(1 for v in rej if abs(v - r.z_us) <= tol) >= n:
                        ok = True
                        self.resyncs += 1
                    else:
                        self.spikes_rejected += 1
                if ok:
                    self._rejected.clear()
                self._us_ok = ok
            if self._us_ok:
                e_us = e
        if r.flow_valid and not on_ground:
            e_vx, e_vy = r.vx_of - yh[1], r.vy_of - yh[2]
        else:
            e_vx = e_vy = 0.0
        inn = (e_us, e_vx, e_vy, p - yh[3], q - yh[4], rr - yh[5],
               ax - yh[6], ay - yh[7], az - self.g - yh[8])
        ds = f.gain(inn)
        s = [a + b for a, b in zip(sp, ds, strict=False)]
        if on_ground:
            s[0] = s[5] = s[11] = 0.0
            s[3] = s[4] = s[9] = s[10] = 0.0
        self.s = tuple(s)
        Ts = self.Ts
        self.psi += Ts * s[8]
        cps, sps = math.cos(self.psi), math.sin(self.psi)
        self.x += Ts * (cps * s[3] - sps * s[4])
        self.y += Ts * (sps * s[3] + cps * s[4])


def test_estimator_is_the_python_one_bit_for_bit() -> None:
    """Random readings through calibration, take-off variant, flight with ultrasound spikes
    (rejections and resyncs), flow dropouts and the ground clamp."""
    from drone_emulator.drone import _designs
    from drone_emulator.estimator import Estimator
    from drone_emulator.sensors import Readings

    cfg = EmulatorConfig()
    _, full, to = _designs(cfg.vehicle, cfg.estimator.design, cfg.inner.attitude_weight_scale)
    ref = _PyEstimator(full, to, cfg.estimator, cfg.vehicle.g, 0.005)
    est = Estimator(full, to, cfg.estimator, cfg.vehicle.g, 0.005)
    r = np.random.default_rng(4)
    z = 0.0
    for k in range(6000):
        phase = k // 1000  # 0 idle, 1 take-off, 2-4 flight, 5 landed
        on_ground = phase in (0, 5)
        z = 0.0 if on_ground else min(1.0, z + 0.002)
        n = r.standard_normal(12)
        spike = r.random() < (0.3 if phase == 3 else 0.02)
        z_us = z + 0.005 * n[7] + (0.2 + 0.01 * n[8] if spike or phase == 4 and k % 300 < 150 else 0.0)
        rd = Readings(k * 0.005, tuple((0.1 * n[0:3] + [0, 0, 9.81]).tolist()),
                      tuple((0.01 * n[3:6]).tolist()), 22.0 + 0.05 * n[6], float(z_us),
                      bool(z > 0.1 and r.random() > 0.02), k % 8 == 0, float(0.05 * n[9]),
                      float(0.05 * n[10]), bool(z > 0.2 and r.random() > 0.1), k % 3 == 0,
                      float(z + 0.08 * n[11]))
        u = tuple((np.array([0.05, 1e-4, 1e-4, 1e-5]) * r.standard_normal(4)).tolist())
        kw = {"on_ground": on_ground, "calibrate": phase == 0, "taking_off": phase == 1}
        ref.step(rd, u, **kw)
        est.step(rd, u, **kw)
        for name in ("s", "x", "y", "psi", "variant", "gyro_offset", "T0", "spikes_rejected",
                     "resyncs", "last_innovation_z", "_us_ok", "_rejected"):
            assert getattr(est, name) == getattr(ref, name), (k, name)
    assert ref.spikes_rejected > 20 and ref.resyncs > 0


class _PySensors:
    """The Python sampler the kernel replaced (drone_emulator.sensors before numba), on the
    constants of a real Sensors (made with the same generator, so the same power-on draws)."""

    def __init__(self, ref, rng) -> None:
        from drone_emulator.sensors import _Delay

        for k in ("acc_noise", "acc_bias", "gyro_noise", "roll_bias", "e_onset", "gyro_bias0",
                  "gyro_tc", "gyro_walk_step", "T_amb", "T_rise", "e_heat", "e_cool", "T_noise",
                  "us", "us_noise", "us_drop", "us_spike", "us_period", "fl", "fl_noise",
                  "fl_scale", "fl_out", "fl_period", "ba_noise", "ba_walk_step", "ba_period"):
            setattr(self, k, getattr(ref, k))
        self.rng = rng
        self.T, self.onset, self.gyro_walk, self.ba_walk = ref.T_amb, 0.0, [0.0, 0.0, 0.0], 0.0
        self.us_next = self.fl_next = self.ba_next = 0.0
        self.us_val, self.us_valid, self.fl_val, self.fl_valid, self.ba_val = 0.0, False, (0.0, 0.0), False, 0.0
        self.d_acc, self.d_gyro, self.d_us, self.d_fl, self.d_ba = (_Delay(d) for d in ref.delays)

    def sample(self, now, plant, motors_on):
        import math

        n = self.rng.standard_normal(12).tolist()
        s = plant.state
        e, target = (self.e_heat, self.T_amb + self.T_rise) if motors_on else (self.e_cool, self.T_amb)
        self.T = target + (self.T - target) * e
        ob = 1.0 if motors_on else 0.0
        self.onset = ob + (self.onset - ob) * self.e_onset
        w, ws = self.gyro_walk, self.gyro_walk_step
        w[0] += ws * n[6]
        w[1] += ws * n[7]
        w[2] += ws * n[8]
        self.ba_walk += self.ba_walk_step * n[9]
        f = self.d_acc(plant.specific_force)
        an, ab = self.acc_noise, self.acc_bias
        accel = (f[0] + ab[0] + an * n[0], f[1] + ab[1] + an * n[1], f[2] + ab[2] + an * n[2])
        om = self.d_gyro(plant.body_rates())
        dT = self.T - self.T_amb
        b0, tc = self.gyro_bias0, self.gyro_tc
        gb = (b0[0] + self.roll_bias * self.onset + tc[0] * dT + w[0], b0[1] + tc[1] * dT + w[1],
              b0[2] + tc[2] * dT + w[2])
        gn = self.gyro_noise
        gyro = (om[0] + gb[0] + gn * n[3], om[1] + gb[1] + gn * n[4], om[2] + gb[2] + gn * n[5])
        temp = self.T + self.T_noise * n[10]
        cc = math.cos(s[3]) * math.cos(s[4])
        slant_d = self.d_us(s[2] / cc if cc > 0.1 else 1e9)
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
                self.us_valid, self.us_val = True, us.min_range + (us.max_range - us.min_range) * u[2]
            elif us.min_range <= slant_d <= us.max_range:
                self.us_valid, self.us_val = True, slant_d + self.us_noise * n[11]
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
        return (now, accel, gyro, temp, self.us_val, self.us_valid, us_new, self.fl_val[0],
                self.fl_val[1], self.fl_valid, fl_new, self.ba_val)


def test_sensors_are_the_python_ones_bit_for_bit() -> None:
    """Random true states (flow valid and not), frequent dropouts, false echoes and flow
    outliers, motors on and off: every reading and the sensor state, every tick."""
    import dataclasses

    from drone_emulator.sensors import Sensors

    cfg = EmulatorConfig.from_dict({"sensors": {
        "ultrasound": {"spike_prob": 0.1, "dropout_prob": 0.1}, "flow": {"outlier_prob": 0.1}}})
    pl = Plant(cfg, np.random.default_rng(0))
    new = Sensors(cfg, np.random.default_rng(5))
    g0 = np.random.default_rng(5)
    g0.standard_normal(6)  # the power-on draws
    ref = _PySensors(new, g0)
    r = np.random.default_rng(9)
    scale = np.array([1, 1, 1.5, 0.3, 0.3, 3, 0.6, 0.6, 0.5, 1, 1, 1])
    for k in range(3000):
        t = (k + 1) * 0.005
        st = (scale * r.standard_normal(12)).tolist()
        st[2] = abs(st[2])
        pl.state = tuple(st)  # type: ignore[assignment]
        pl.specific_force = tuple((r.standard_normal(3) + [0, 0, 9.81]).tolist())  # type: ignore[assignment]
        mon = (k // 700) % 2 == 0
        assert dataclasses.astuple(new.sample(t, pl, mon)) == ref.sample(t, pl, mon), k
        for name in ("T", "onset", "gyro_walk", "ba_walk", "us_val", "us_valid", "fl_val",
                     "fl_valid", "ba_val", "us_next", "fl_next", "ba_next"):
            assert getattr(new, name) == getattr(ref, name), (k, name)
    assert new.rng.random() == ref.rng.random()  # the same draws


def test_compiled_draws_are_the_generators_own() -> None:
    """kernels.draw_normals / draw_uniforms / sensor_draws read each generator's own bit
    stream (its BitGenerator's C functions): the numbers numpy's Generator gives, in the same
    order, and the generator continues from there (1.2 M normals: the ziggurat's rejection
    and tail branches taken)."""
    n = 40
    mine = [np.random.default_rng(100 + i) for i in range(n)]
    ref = [np.random.default_rng(100 + i) for i in range(n)]
    G = kn.bitgen_table(mine)
    out = np.zeros((n, 30_000))
    kn.draw_normals(G, out, np.ones(n))
    assert np.array_equal(out, np.array([r.standard_normal(30_000) for r in ref]))
    rows = (np.arange(n) % 3 == 0).astype(float)
    u = np.zeros((n, 7))
    kn.draw_uniforms(G, u, rows)
    for i, r in enumerate(ref):
        if rows[i]:
            assert np.array_equal(u[i], r.random(7))
    n12, uu, fr, fu, bn = np.zeros((n, 12)), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros((n, 3)), np.zeros(n)
    for us, fl, ba in ((True, False, True), (False, True, False), (True, True, True)):
        kn.sensor_draws(G, n12, uu, fr, fu, bn, us, fl, ba)
        for i, r in enumerate(ref):
            assert np.array_equal(n12[i], r.standard_normal(12))
            if us:
                assert np.array_equal(uu[i], r.random(3))
            if fl:
                assert np.array_equal(fr[i], r.standard_normal(2))
                assert np.array_equal(fu[i], r.random(3))
            if ba:
                assert bn[i] == r.standard_normal()
    for a, b in zip(mine, ref, strict=True):  # the generators went on from the same state
        assert a.standard_normal() == b.standard_normal() and a.random() == b.random()
