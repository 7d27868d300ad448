"""The compiled kernels (drone_emulator.kernels) against the Python forms they replace,
bit for bit on random inputs (numba compiles without fast-math; libm's sin/cos/exp)."""

from __future__ import annotations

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


def test_drag_is_the_plants_python_drag() -> None:
    cfg = EmulatorConfig.from_dict({"wind": {"mean": [0.3, -0.2, 0.05]}})
    pl = Plant(cfg, np.random.default_rng(0))
    pl.gust = (0.1, 0.05, -0.02)
    w = tuple(a + b for a, b in zip(pl.wind, pl.gust, strict=True))
    for s in _states(200, 2):
        got = kn.drag_force(np.array(s), *w, pl._drag, pl._drag_z)
        assert got == pl._drag_force(s)  # type: ignore[arg-type]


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
