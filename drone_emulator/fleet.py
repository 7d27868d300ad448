"""A fleet of emulated drones in one pure step object, batched over a fleet axis (issue 14.1).

``Fleet(configs, rngs).tick(now)`` advances N drones by one inner tick (T_s^i = 5 ms of
true time). Each member is a real :class:`drone_emulator.drone.Drone` (built with its own
config and generator, so every init-time draw is the single-drone one); the fleet takes
over its numerical parts and leaves it its discrete logic:

- batched over the fleet axis (arrays of shape (n, N), one column per drone), through the
  compiled kernels of :mod:`drone_emulator.kernels` that the lone drone runs on its
  one-column arrays: the plant (motor lag, rotor drag, RK4 sub-steps of eq. (1), ground
  contact, crash checks), the sensors (noise, biases, heating, delays, slow-sensor
  sampling), the steady-state Kalman update of Sec. IV, and the inner LQR (7) + mixer +
  saturation;
- the members' discrete logic (``Drone.tick`` after the estimator: the watchdog's command
  age, ``FlightModes.update``, the velocity hold, the attitude references) in one compiled
  pass, :func:`drone_emulator.kernels.member_logic`, on the members' state kept in the
  fleet's array ``_L`` (:mod:`drone_emulator.fleet_members`: each member is still its
  ``Drone``, ``FlightModes`` and ``VelocityHold``, whose per-tick attributes are properties
  onto that array). Per member in Python only what is rare or per packet: the jitter
  buffer when it may act this tick (a command due, recovered or missing:
  ``JitterBuffer.quiet_until``; else its setpoint in force applies, made on read), a tick
  with an event (a mode change, a watchdog tier entered or left: the same statements in
  Python, ``Fleet._member_rest``), a member whose method was replaced (all in Python); the
  link stage, the codec, ``receive_command``, ``operator`` and ``telemetry`` are the
  single-drone objects'.

Random numbers: each drone's generators (spawned by ``Drone``) are drawn in the order the
single-drone path draws them: the plant generator for the gusts (only while not crashed),
the sensor generator for 12 normals per tick, then 3 uniforms at an ultrasound update,
2 normals + 3 uniforms at an optical-flow update, one normal at a barometer update.

Equivalence (tests/emulator/test_fleet.py): for the same seeds and the same inputs each
member's true state and estimate equal the single-drone path's every tick, bit for bit (the
same compiled code runs for a fleet column and for a lone drone; the issue asks 1e-9).

All members must share one configuration except ``drone.*`` (id, key) and the plant's
start pose and flight volume (``plant.x0``, ``y0``, ``z0``, ``psi0``, ``x_range``,
``y_range``). Views: ``fleet.drones[i]`` is the member; its ``plant``, ``sensors``,
``estimator`` and ``inner`` attributes are views onto the batch (hot values direct, the
rest synced into the member's own objects on first read of an attribute).

Cost (``bench/bench_fleet.py``: hovering, commands streaming; 2-core machine at load 7-9,
medians of 5 repeats, before the compiled member logic): 0.035 / 0.091 / 0.48 / 0.98 /
2.3 ms wall (thread CPU 0.034 / 0.091 / 0.47 / 0.85 / 1.65 ms) per fleet tick for N = 1 /
10 / 50 / 100 / 200; the members' own discrete logic was then ~3.8 us per member in Python
and the draws from N generators ~1 us per member. With the member logic and the draws
compiled (``--against b6438db``, the former fleet.py timed alternately in the same run,
load 6.3): CPU 0.044 / 0.204 / 0.401 ms against 0.089 / 0.676 / 1.559 ms for N = 10 /
100 / 200 (ratios 0.50 / 0.30 / 0.26); at N = 100 the plant kernel is now the largest part.
In the fleet in virtual time (``bench/bench_fleet_emulator.py``, N = 100, load 6-7) the
fleet tick costs 29 us CPU per drone per 30 ms station tick against 66 before.

Pure step object: explicit state, ``now`` passed in, generators passed in, no I/O, no clock.
"""

from __future__ import annotations

import math
from collections import deque
from collections.abc import Sequence
from typing import Any

import numpy as np
import numpy.typing as npt

from drone_emulator import kernels as kn
from drone_emulator.config import EmulatorConfig
from drone_emulator.drone import (
    _APPLIED,
    _HOLD_BIT,
    _HOLD_TIERS,
    _SP_NONE,
    TICK,
    TRIM_TAU,
    Drone,
    _int_and,
)
from drone_emulator.estimator import (
    IB,
    IPD,
    IPHI,
    IPSD,
    ITD,
    ITH,
    IXD,
    IYD,
    IZ,
    IZD,
)
from drone_emulator.fleet_members import Member, adopt, set_rows
from drone_emulator.inner_loop import InnerLoop
from drone_emulator.modes import LANDED_ZR
from drone_emulator.plant import Plant
from drone_emulator.sensors import Sensors, delay_buffers
from mambo.errors import ConfigError
from protocol.jitter_buffer import Setpoint
from protocol.vocab import DroneMode, SetpointStatus

Arr = npt.NDArray[np.float64]
BArr = npt.NDArray[np.bool_]

_SP_HELD = SetpointStatus.HELD
_PER_DRONE_PLANT = ("x0", "y0", "z0", "psi0", "x_range", "y_range")
_GROUND = (DroneMode.IDLE, DroneMode.LANDED, DroneMode.CRASHED)
_VARIANTS = ("full", "takeoff", "ground")
_ZERO4 = (0.0, 0.0, 0.0, 0.0)
_nnz = np.count_nonzero
"""``a.any()`` is ``_nnz(a) != 0`` and ``a.all()`` ``_nnz(a) == a.size`` (NaN counts as true
in both) without ndarray.any/all's Python-level wrapper (~1.5 us each, 7 per tick)."""
BATCH_MIN = 3
"""Fleets from this size on batch their numerics by default (bench/bench_fleet.py, load
~4.5: one batched tick 33 / 40 / 47 us for N = 1 / 2 / 3 against N lone ticks of 18 us)."""


def _shared_part(cfg: EmulatorConfig) -> dict[str, Any]:
    d = cfg.model_dump()
    d.pop("drone", None)
    d.pop("seed", None)
    d.pop("runtime", None)
    d.pop("realtime", None)
    d.pop("mocap", None)
    for k in _PER_DRONE_PLANT:
        d["plant"].pop(k, None)
    return d


class Fleet:
    """N drones, one ``tick(now)`` for all (pure step object).

    Parameters
    ----------
    configs : sequence of EmulatorConfig
        One per drone (equal but for ``drone.*`` and the plant's start pose / volume).
    rngs : sequence of numpy.random.Generator
        One per drone, used exactly as ``Drone(config, rng)`` uses it.
    clock_offsets, clock_drifts, keys, boots : optional sequences, one entry per drone
        As the arguments ``clock_offset``, ``clock_drift``, ``key``, ``boot`` of :class:`Drone`.
    batch : bool, optional
        Batch the numerics (default: from ``BATCH_MIN`` drones on; below, each member ticks
        on its own, which costs less for a few drones: bench/bench_fleet.py).
    """

    def __init__(self, configs: Sequence[EmulatorConfig], rngs: Sequence[np.random.Generator], *,
                 clock_offsets: Sequence[float] | None = None,
                 clock_drifts: Sequence[float] | None = None,
                 keys: Sequence[bytes | None] | None = None,
                 boots: Sequence[int] | None = None, batch: bool | None = None) -> None:
        n = len(configs)
        if n == 0:
            raise ConfigError("fleet", "needs at least one drone")
        if len(rngs) != n:
            raise ConfigError("fleet", f"{n} configs but {len(rngs)} generators")
        base = _shared_part(configs[0])
        for i, c in enumerate(configs[1:], 1):
            if _shared_part(c) != base:
                diff = sorted(k for k in base if _shared_part(c).get(k) != base[k])
                raise ConfigError("fleet", f"drone {i} differs from drone 0 in [{', '.join(diff)}]; "
                                  "only drone.* and plant start pose / volume may differ")
        ids = [c.drone.id for c in configs]
        if len(set(ids)) != n:
            raise ConfigError("fleet", "drone ids must be distinct")
        offs = list(clock_offsets) if clock_offsets is not None else [0.0] * n
        drifts = list(clock_drifts) if clock_drifts is not None else [0.0] * n
        ks = list(keys) if keys is not None else [None] * n
        bts = list(boots) if boots is not None else [0] * n
        for name, seq in (("clock_offsets", offs), ("clock_drifts", drifts), ("keys", ks),
                          ("boots", bts)):
            if len(seq) != n:
                raise ConfigError("fleet", f"{n} configs but {len(seq)} {name}")
        self.n = n
        self.config = configs[0]
        self.drones = [Drone(c, r, clock_offset=o, clock_drift=dr, key=k, boot=b)
                       for c, r, o, dr, k, b in zip(configs, rngs, offs, drifts, ks, bts, strict=True)]
        self.t = 0.0
        self.batched = n >= BATCH_MIN if batch is None else bool(batch)
        """False: every member ticks its own plant, sensors, estimator and inner loop."""
        self.tick_errors = [0] * n
        """Per member: exceptions its ``Drone.tick`` raised (counted; the others fly on)."""
        self._init_plant(configs)
        self._init_sensors()
        self._init_estimator()
        self._init_inner()
        self._readings: list[_ReadingsView] = []
        mc = configs[0].modes
        self._t_level = mc.t_level
        self._trim_max = mc.failsafe_hold_trim_max
        self._z_cap = configs[0].plant.z_max - 0.5
        if not self.batched:
            return
        for i, d in enumerate(self.drones):
            d.plant = _PlantView(self, i, d.plant)  # type: ignore[assignment]
            d.sensors = _SensorsView(self, i, d.sensors)  # type: ignore[assignment]
            d.estimator = _EstimatorView(self, i, d.estimator)  # type: ignore[assignment]
            d.inner = _InnerView(self, i, d.inner)  # type: ignore[assignment]
        self._readings = [d.sensors._readings for d in self.drones]  # type: ignore[attr-defined]
        self._started = False
        self._L: Arr = np.zeros((kn.NL, n))
        """The members' discrete state and this tick's flags (``drone_emulator.kernels.L_*``),
        read and written by the members' objects through properties (fleet_members)."""
        self._mem = [adopt(self, i, d, self._L) for i, d in enumerate(self.drones)]
        self.drones = list(self._mem)
        self._isp: list[Setpoint | None] = [d.jitter.setpoint_in_force for d in self._mem]
        """Per member: the setpoint in force whose values its rows hold."""
        self._OFF: Arr = np.array(offs, dtype=float)
        self._DRIFT1: Arr = 1.0 + np.array(drifts, dtype=float)
        d0 = self.drones[0]
        hold = d0.hold
        KP = np.zeros(kn.NK)
        KP[kn.K_TLEVEL], KP[kn.K_TLAND], KP[kn.K_LIMIT] = mc.t_level, mc.t_land, mc.flight_time_limit
        KP[kn.K_CLIMB], KP[kn.K_DESCENT], KP[kn.K_TS] = mc.climb_rate, mc.descent_rate, d0.modes.Ts
        KP[kn.K_TOL], KP[kn.K_ZCAP], KP[kn.K_TRIMA] = mc.takeoff_tolerance, self._z_cap, TICK / TRIM_TAU
        KP[kn.K_LANDEDZR], KP[kn.K_TRIMMAX] = LANDED_ZR, self._trim_max
        if hold is not None:
            KP[kn.K_HOLD], KP[kn.K_KP], KP[kn.K_KI] = 1.0, hold.kp, hold.ki
            KP[kn.K_TILT], KP[kn.K_HTS] = hold.tilt_max, hold.Ts
        self._KP = KP

    # -- construction ----------------------------------------------------------------------
    def _init_plant(self, configs: Sequence[EmulatorConfig]) -> None:
        pls: list[Plant] = [d.plant for d in self.drones]
        p0 = pls[0]
        self.p = p0.p
        cat = np.concatenate
        self.S: Arr = cat([pl._S for pl in pls], axis=1)
        """True states (12, N), one column per drone (updated in place)."""
        self.thrust: Arr = cat([pl._TH for pl in pls], axis=1)
        self.u: Arr = cat([pl._U for pl in pls], axis=1)
        self.gust: Arr = cat([pl._G for pl in pls], axis=1)
        self.sforce: Arr = cat([pl._SF for pl in pls], axis=1)
        self._B: Arr = cat([pl._B for pl in pls], axis=1)
        """Plant flags and events per drone (``drone_emulator.kernels.B_*``)."""
        self._XY: Arr = cat([pl._XY for pl in pls], axis=1)
        self._P = p0._P
        self._CMD: Arr = np.zeros((4, self.n))
        self.thrust_cmd: Arr = np.array([d.thrust_cmd for d in self.drones], dtype=float).T.copy()
        self.u_prev: Arr = np.zeros((4, self.n))
        self._prng = [pl.rng for pl in pls]
        self._pG = kn.bitgen_table(self._prng)
        """The plant generators for compiled draws (``kernels.draw_normals``)."""
        self._gdraw: Arr = np.zeros((self.n, 3))
        self._ones: Arr = np.ones(self.n)
        self._gust_on = p0._gust_on
        self._gust_sigma = np.array(p0._gust_sigma, dtype=float)
        self._gust_tc = p0._gust_tc

    @property
    def landed(self) -> BArr:
        """Per drone: resting on the ground."""
        out: BArr = self._B[kn.B_LANDED] != 0.0
        return out

    @property
    def crashed(self) -> BArr:
        """Per drone: the plant has crashed."""
        out: BArr = self._B[kn.B_CRASHED] != 0.0
        return out

    def _init_sensors(self) -> None:
        ss: list[Sensors] = [d.sensors for d in self.drones]
        s0 = ss[0]
        n = self.n
        self.s0 = s0
        self._srng = [s.rng for s in ss]
        self._sG = kn.bitgen_table(self._srng)
        """The sensor generators for compiled draws (``kernels.sensor_draws``)."""
        cat = np.concatenate
        self._SS: Arr = cat([s._SS for s in ss], axis=1)
        """Sensor state per drone (``drone_emulator.kernels.S_*``)."""
        self._SB: Arr = cat([s._SB for s in ss], axis=1)
        self._C = s0._C
        self._DB = delay_buffers(s0.delays, n)
        self._DC = s0._DC.copy()
        self._MON: Arr = np.zeros(n)
        self._RD: Arr = np.zeros((kn.NR, n))
        """The readings of this tick (``drone_emulator.kernels.R_*``)."""
        self._draws = (np.zeros((n, 12)), np.zeros((n, 3)), np.zeros((n, 2)), np.zeros((n, 3)),
                       np.zeros(n))
        """This tick's draws per drone: 12 normals, ultrasound uniforms, flow normals and
        uniforms, the baro normal (rows filled in place by each drone's generator)."""
        self.us_next = s0.us_next
        self.fl_next = s0.fl_next
        self.ba_next = s0.ba_next
        self.us_new = False
        self.fl_new = False

    def _init_estimator(self) -> None:
        es = [d.estimator for d in self.drones]
        e0 = es[0]
        n = self.n
        cat = np.concatenate
        self.E: Arr = cat([e._E for e in es], axis=1)
        """Filter states (13, N), updated in place."""
        self._X: Arr = cat([e._X for e in es], axis=1)
        """The rest of each estimator's state (``drone_emulator.kernels.X_*``)."""
        self._REJ: Arr = cat([e._REJ for e in es], axis=1)
        self._FL: Arr = np.zeros((3, n))
        self._tables = e0._tables
        self._EP = e0._EP
        self._tick_no = 0

    @property
    def ex(self) -> Arr:
        """Estimated x (m) per drone."""
        out: Arr = self._X[kn.X_X]
        return out

    @property
    def ey(self) -> Arr:
        """Estimated y (m) per drone."""
        out: Arr = self._X[kn.X_Y]
        return out

    @property
    def epsi(self) -> Arr:
        """Estimated psi (rad) per drone."""
        out: Arr = self._X[kn.X_PSI]
        return out

    def _init_inner(self) -> None:
        il: InnerLoop = self.drones[0].inner
        n = self.n
        self.K_i: Arr = il.K
        self._IP = il._IP
        self.n_sat = [0] * n
        self._REF: Arr = np.zeros((4, n))
        self._STEP: Arr = np.zeros(n)
        self._T: Arr = np.zeros((4, n))
        self._IU: Arr = np.zeros((4, n))
        """Each member's ``inner.u`` (kept where its inner loop did not step)."""
        self._SAT: Arr = np.zeros(n)

    # -- the tick --------------------------------------------------------------------------
    def tick(self, now: float) -> None:
        """Advance every drone to true time ``now`` (called every T_s^i)."""
        drones = self.drones
        if not self.batched:
            for i, d in enumerate(drones):
                try:
                    d.tick(now)
                except Exception:  # noqa: BLE001 - one member's bug must not stop the others
                    self.tick_errors[i] += 1
            self.t = now
            return
        L = self._L
        mon = L[kn.L_MON] != 0.0
        self._advance(now, mon)
        crashed = self.crashed
        if np.count_nonzero(crashed):
            for i in np.flatnonzero(crashed).tolist():  # Drone.tick's crash check, before
                m = drones[i].modes                     # the batched sensors
                if m.mode != DroneMode.CRASHED:
                    m.crash(now, drones[i].plant._plant.crash_reason)  # type: ignore[attr-defined]
            mon = L[kn.L_MON] != 0.0  # FlightModes.crash stops the motors
        code = L[kn.L_MODE]
        ground = (code <= 2.0) | ~mon
        calib = (code == 0.0) & np.isnan(L[kn.L_TTO]) & ~mon
        taking_off = code == 3.0
        self._sample(now, mon)
        self._estimate(ground, calib, taking_off)
        self._members(now)
        self._inner()
        self.t = now

    def _members(self, now: float) -> None:
        """``Drone.tick``'s statements after the estimator for every member: in Python the
        jitter buffers that may change this tick (a command due, recovered or missing) and the
        members with an event (:meth:`_member_rest`); the rest in one compiled pass
        (:func:`drone_emulator.kernels.member_logic`, the same statements)."""
        L = self._L
        drones = self._mem
        if not self._started:  # the readings views (None before the first tick, as a lone drone)
            for d, r in zip(drones, self._readings, strict=True):
                d.readings = r  # type: ignore[assignment]
            self._started = True
        L[kn.L_T] = now
        L[kn.L_TICKS] += 1.0
        DT = L[kn.L_DT]
        np.multiply(self._DRIFT1, now, out=DT)
        DT += self._OFF  # each member's drone clock: offset + (1 + drift) now
        Q = DT < L[kn.L_JT]
        custom = L[kn.L_CUSTOM] != 0.0
        if _nnz(custom):
            Q &= ~custom
        L[kn.L_Q] = Q
        L[kn.L_SKIP] = 0.0
        L[kn.L_RUSE] = 0.0
        STEP = self._STEP
        STEP[:] = 0.0
        if _nnz(Q) != self.n:
            js = self._jitter_stage
            cust = custom.tolist()
            dts = DT.tolist()
            for i in np.flatnonzero(~Q).tolist():
                d = drones[i]
                try:
                    if cust[i]:
                        L[kn.L_SKIP, i] = 1.0
                        self._member_tick(i, d, now)
                    else:
                        js(i, d, now, dts[i])
                except Exception:  # noqa: BLE001 - one member's bug must not stop the others
                    L[kn.L_SKIP, i] = 1.0
                    self.tick_errors[i] += 1
        if kn.member_logic(now, L, self.E, self._REF, STEP, self._KP):
            for i in np.flatnonzero(L[kn.L_PY]).tolist():
                d = drones[i]
                try:
                    self._member_rest(i, d, now, d.setpoint)  # type: ignore[arg-type]
                except Exception:  # noqa: BLE001
                    self.tick_errors[i] += 1

    def _jitter_stage(self, i: int, d: Member, now: float, dt: float) -> None:
        """``Drone.tick`` from the link stage to the flags of a command taking effect, for a
        member whose buffer may change at drone time ``dt``."""
        link = d.link
        if link is not None:
            for data in link.poll(now):
                d._deliver(now, data)
        jb = d.jitter
        sp = jb.current_due(dt)  # (not quiet: current's shortcut would not apply)
        d._sp_obj = sp  # d.setpoint (not quiet: L_Q is 0)
        st = sp.status
        L = self._L
        if st in _APPLIED and sp.seq != d._last_seq:
            d._last_seq = sp.seq
            L[kn.L_LV, i] = now  # d._last_valid
            if sp.flags:
                d._flags(now, sp.flags, sp.z_r)
        isp = jb.setpoint_in_force
        if isp is not self._isp[i]:  # a command taken: the rows of the setpoint in force
            set_rows(L, i, kn.L_IPHI, isp)
            self._isp[i] = isp
        if st is _SP_HELD:  # this tick's setpoint is not the one in force
            set_rows(L, i, kn.L_RPHI, sp)
            L[kn.L_RUSE, i] = 1.0
        L[kn.L_JT, i] = jb.quiet_until() if link is None else -math.inf

    def _member_tick(self, i: int, d: Member, now: float) -> None:
        """:meth:`drone_emulator.drone.Drone.tick` of batched member ``i`` after the batched
        numerics, all in Python (a member with a patched method); the compiled pass runs the
        same statements for the others (tests/emulator/test_fleet.py checks the members
        against lone drones)."""
        self._jitter_stage(i, d, now, d.clock_offset + (1.0 + d.clock_drift) * now)
        self._member_rest(i, d, now, d.setpoint)  # type: ignore[arg-type]

    def _member_rest(self, i: int, d: Member, now: float, sp: Setpoint) -> None:
        """``Drone.tick`` from the watchdog's command age to the inner loop's references."""
        m = d.modes
        lv = d._last_valid
        tto = m.t_takeoff
        if lv is None or (tto is not None and lv < tto - self._t_level):
            cmd_age = None
        else:
            cmd_age = now - lv
        E = self.E
        use_cmd = m.update(now, float(E[0, i]), float(E[5, i]), cmd_age)
        hold = d.hold
        if use_cmd and sp.status != _SP_NONE and not _int_and(sp.flags, _HOLD_BIT):
            d.phi_r, d.theta_r = sp.phi_r, sp.theta_r
            if sp.z_r is not None:
                m.follow_altitude(min(self._z_cap, max(0.2, sp.z_r)))
            if hold is not None:
                a = TICK / TRIM_TAU
                tp, tt = d._trim
                d._trim = (tp + a * (sp.phi_r - tp), tt + a * (sp.theta_r - tt))
            d.holding = False
        elif hold is not None and m.motors_on and (
                m.failsafe in _HOLD_TIERS or (use_cmd and sp.status != _SP_NONE)):
            if not d.holding:
                tmax = self._trim_max
                tp, tt = d._trim
                hold.start(min(tmax, max(-tmax, tp)), min(tmax, max(-tmax, tt)))
                d.holding = True
            d.phi_r, d.theta_r = hold.step(float(E[IXD, i]), float(E[IYD, i]))
        else:
            d.phi_r = d.theta_r = 0.0
            d.holding = False
        if m.motors_on:
            REF = self._REF
            REF[0, i] = m.z_r
            REF[1, i] = d.phi_r
            REF[2, i] = d.theta_r
            self._STEP[i] = 1.0

    # -- plant -----------------------------------------------------------------------------
    def _advance(self, now: float, mon: BArr) -> None:
        """:meth:`drone_emulator.plant.Plant.advance` for every drone (the same compiled
        kernel, one column per drone)."""
        dt_total = now - self.t
        if dt_total <= 0.0:
            return
        B = self._B
        crashed = B[kn.B_CRASHED] != 0.0
        if _nnz(crashed) == self.n:
            return
        if self._gust_on:
            a = math.exp(-dt_total / self._gust_tc)
            b = math.sqrt(max(0.0, 1.0 - a * a))
            sgb = self._gust_sigma * b
            G = self.gust
            if not _nnz(crashed):
                kn.draw_normals(self._pG, self._gdraw, self._ones)  # each rng.standard_normal(3)
                np.multiply(G, a, G)
                G += sgb[:, None] * self._gdraw.T
            else:
                ia = np.flatnonzero(~crashed)
                NN = np.array([self._prng[i].standard_normal(3) for i in ia.tolist()]).T
                G[:, ia] = a * G[:, ia] + sgb[:, None] * NN
        CMD = self._CMD
        if _nnz(mon) == self.n:
            np.copyto(CMD, self.thrust_cmd)
        else:
            np.multiply(self.thrust_cmd, mon, CMD)
        if kn.plant_advance(now, self.t, self.S, self.thrust, CMD, self.u, self.sforce,
                            self.gust, B, self._XY, self._P):
            for i in np.flatnonzero(B[kn.B_EVENT] != kn.EV_NONE).tolist():
                self._plant_event(i)

    def _plant_event(self, i: int) -> None:
        view = self.drones[i].plant
        pl: Plant = view._plant  # type: ignore[attr-defined]
        B = self._B
        ev = int(B[kn.B_EVENT, i])
        if ev == kn.EV_TOUCHDOWN:
            return
        S = self.S
        cp = self.config.plant
        if ev == kn.EV_IMPACT:
            v = float(B[kn.B_IMPACT, i])
            reason = f"hard impact at {v:.2f} m/s > {cp.crash_speed:.2f} m/s"
        elif ev == kn.EV_TILT:
            th = max(abs(float(S[3, i])), abs(float(S[4, i])))
            reason = f"tilt {math.degrees(th):.0f} deg > {math.degrees(cp.crash_tilt):.0f} deg"
        elif ev == kn.EV_VOLUME:
            reason = (f"left the flight volume at ({S[0, i]:.2f}, {S[1, i]:.2f}, "
                      f"{B[kn.B_EZ, i]:.2f}) m")
        else:
            reason = "numerical divergence (non-finite state)"
        t = float(B[kn.B_ET, i])
        pl.crashed = view.crashed = True
        pl.crash_time = view.crash_time = t
        pl.crash_reason = view.crash_reason = reason

    # -- sensors ---------------------------------------------------------------------------
    def _sample(self, now: float, mon: BArr) -> None:
        """:meth:`drone_emulator.sensors.Sensors.sample` for every drone (the same compiled
        kernel; the draws from each drone's own generator in the lone sensor's order:
        12 normals, [3 uniforms], [2 normals, 3 uniforms], [1 normal])."""
        s0 = self.s0
        us_new = now + 1e-9 >= self.us_next
        if us_new:
            self.us_next += s0.us_period
            if self.us_next < now:
                self.us_next = now + s0.us_period
        fl_new = now + 1e-9 >= self.fl_next
        if fl_new:
            self.fl_next += s0.fl_period
            if self.fl_next < now:
                self.fl_next = now + s0.fl_period
        ba_new = now + 1e-9 >= self.ba_next
        if ba_new:
            self.ba_next += s0.ba_period
            if self.ba_next < now:
                self.ba_next = now + s0.ba_period
        n12, uu, fr, fu, bn = self._draws
        kn.sensor_draws(self._sG, n12, uu, fr, fu, bn, us_new, fl_new, ba_new)
        MON = self._MON
        MON[:] = mon
        RD = self._RD
        DBA, DBG, DBU, DBF, DBB = self._DB
        kn.sensors_sample(self.S, self.sforce, MON, n12, uu, fr, fu, bn, us_new, fl_new, ba_new,
                          self._SS, self._SB, self._C, DBA, DBG, DBU, DBF, DBB, self._DC, RD)
        RD[kn.R_USN] = us_new
        RD[kn.R_FLN] = fl_new
        self.us_new = us_new
        self.fl_new = fl_new

    # -- estimator -------------------------------------------------------------------------
    def _estimate(self, ground: BArr, calib: BArr, taking_off: BArr) -> None:
        """:meth:`drone_emulator.estimator.Estimator.step` for every drone (the same
        compiled kernel)."""
        RD = self._RD
        F = self._FL
        F[0] = ground
        F[1] = calib
        F[2] = taking_off
        PTR, IDX, CF = self._tables
        kn.estimator_step(self.E, self._X, self._REJ, RD, self.u_prev, F, PTR, IDX, CF,
                          self._EP)
        self._tick_no += 1

    # -- inner loop ------------------------------------------------------------------------
    def _inner(self) -> None:
        """:meth:`drone_emulator.inner_loop.InnerLoop.step` for the drones whose Drone.tick
        called it this tick (motors on): the same compiled kernel."""
        STEP = self._STEP
        if not _nnz(STEP):
            self.thrust_cmd = np.zeros((4, self.n))
            self.u_prev = np.zeros((4, self.n))
            return
        T, U = self._T, self._IU
        if kn.inner_step(self.E, self._X, self._REF, self.K_i, self._IP, STEP, T, U, self._SAT):
            for i in np.flatnonzero(self._SAT * STEP).tolist():
                self.n_sat[i] += 1
        if _nnz(STEP) == self.n:  # the members' thrust_cmd and u_prev read these (fleet_members)
            self.thrust_cmd = T.copy()
            self.u_prev = U.copy()
            return
        stepped = STEP != 0.0
        self.thrust_cmd = np.where(stepped, T, 0.0)
        self.u_prev = np.where(stepped, U, 0.0)

    # -- views -----------------------------------------------------------------------------
    def true_state(self, i: int) -> tuple[float, ...]:
        """True 12-state of drone ``i``."""
        if not self.batched:
            return self.drones[i].true_state
        return tuple(self.S[:, i].tolist())

    def estimate(self, i: int) -> tuple[float, ...]:
        """Onboard estimate of drone ``i`` in the plant's 12-state order."""
        if not self.batched:
            return self.drones[i].estimate
        s = self.E[:, i].tolist()
        return (float(self.ex[i]), float(self.ey[i]), s[IZ], s[IPHI], s[ITH], float(self.epsi[i]),
                s[IXD], s[IYD], s[IZD], s[IPD], s[ITD], s[IPSD])

    def true_state_rows(self) -> list[list[float]]:
        """Every drone's true 12-state as a list of floats (one conversion per tick)."""
        if not self.batched:
            return [list(d.true_state) for d in self.drones]
        rows: list[list[float]] = self.S.T.tolist()
        return rows

    def true_states(self) -> Arr:
        """(N, 12) copy of the true states."""
        if not self.batched:
            return np.array([d.true_state for d in self.drones], dtype=float)
        return self.S.T.copy()

    def _sync_plant(self, i: int, pl: Plant) -> None:
        pl.t = self.t
        pl.state = tuple(self.S[:, i].tolist())
        pl.thrust = tuple(self.thrust[:, i].tolist())
        pl.u = tuple(self.u[:, i].tolist())
        pl._B[:, 0] = self._B[:, i]
        pl.gust = tuple(self.gust[:, i].tolist())
        pl.specific_force = tuple(self.sforce[:, i].tolist())

    def _sync_estimator(self, i: int, es: Any) -> None:
        es._E[:, 0] = self.E[:, i]
        es._X[:, 0] = self._X[:, i]
        es._REJ[:, 0] = self._REJ[:, i]
        es._s = None

    def _sync_sensors(self, i: int, se: Any) -> None:
        se._SS[:, 0] = self._SS[:, i]
        for mine, theirs in zip(self._DB, se._DB, strict=True):
            theirs[:, :, 0] = mine[:, :, i]
        se._DC[:] = self._DC
        se.us_next, se.fl_next, se.ba_next = self.us_next, self.fl_next, self.ba_next

class _PlantView:
    """``drone.plant`` of a fleet member: ``advance`` is done by the fleet; the crash facts
    are plain attributes (set by the fleet when it happens, also in the member's own Plant);
    the rest is synced into the member's Plant on read."""

    __slots__ = ("_fleet", "_i", "_plant", "crashed", "crash_reason", "crash_time")

    def __init__(self, fleet: Fleet, i: int, plant: Plant) -> None:
        self._fleet = fleet
        self._i = i
        self._plant = plant
        self.crashed = plant.crashed
        self.crash_reason = plant.crash_reason
        self.crash_time = plant.crash_time

    def advance(self, now: float, thrust_cmd: object) -> None:
        """Done by :meth:`Fleet.tick` for the whole fleet."""

    @property
    def state(self) -> tuple[float, ...]:
        return self._fleet.true_state(self._i)

    def __getattr__(self, name: str) -> Any:
        self._fleet._sync_plant(self._i, self._plant)
        return getattr(self._plant, name)


class _ReadingsView:
    """``drone.readings`` of a fleet member: the fleet's latest sample of drone i."""

    __slots__ = ("_f", "_i")

    def __init__(self, fleet: Fleet, i: int) -> None:
        self._f = fleet
        self._i = i

    def _r(self, k: int) -> float:
        return float(self._f._RD[k, self._i])

    @property
    def t(self) -> float:
        return self._f.t

    @property
    def accel(self) -> tuple[float, ...]:
        return tuple(self._f._RD[kn.R_AX:kn.R_AZ + 1, self._i].tolist())

    @property
    def gyro(self) -> tuple[float, ...]:
        return tuple(self._f._RD[kn.R_GP:kn.R_GR + 1, self._i].tolist())

    @property
    def temperature(self) -> float:
        return self._r(kn.R_TEMP)

    @property
    def z_us(self) -> float:
        return self._r(kn.R_ZUS)

    @property
    def us_valid(self) -> bool:
        return self._r(kn.R_USV) != 0.0

    @property
    def us_new(self) -> bool:
        return self._f.us_new

    @property
    def vx_of(self) -> float:
        return self._r(kn.R_VX)

    @property
    def vy_of(self) -> float:
        return self._r(kn.R_VY)

    @property
    def flow_valid(self) -> bool:
        return self._r(kn.R_FLV) != 0.0

    @property
    def flow_new(self) -> bool:
        return self._f.fl_new

    @property
    def baro(self) -> float:
        return self._r(kn.R_BARO)


class _SensorsView:
    """``drone.sensors`` of a fleet member: ``sample`` returns the fleet's batched sample."""

    __slots__ = ("_fleet", "_i", "_sensors", "_readings")

    def __init__(self, fleet: Fleet, i: int, sensors: Sensors) -> None:
        self._fleet = fleet
        self._i = i
        self._sensors = sensors
        self._readings = _ReadingsView(fleet, i)

    def sample(self, now: float, plant: object, motors_on: bool) -> _ReadingsView:
        return self._readings

    def __getattr__(self, name: str) -> Any:
        self._fleet._sync_sensors(self._i, self._sensors)
        return getattr(self._sensors, name)


class _EstimatorView:
    """``drone.estimator`` of a fleet member: ``step`` is done by the fleet; ``s`` is the
    fleet's current estimate column (read on access); the rest is synced into the member's
    Estimator on read."""

    __slots__ = ("_fleet", "_i", "_est", "inner", "_s", "_s_of")

    def __init__(self, fleet: Fleet, i: int, est: Any) -> None:
        self._fleet = fleet
        self._i = i
        self._est = est
        self.inner = None
        """Not used: the fleet's inner loop reads the batched estimate."""
        self._s: list[float] = []
        self._s_of = -1

    def step(self, r: object, u_prev: object, *, on_ground: bool, calibrate: bool,
             taking_off: bool) -> None:
        """Done by :meth:`Fleet.tick` for the whole fleet."""

    @property
    def psi(self) -> float:
        return float(self._fleet.epsi[self._i])

    @property
    def s(self) -> list[float]:
        f = self._fleet
        if self._s_of != f._tick_no:  # a new estimate every tick
            self._s = f.E[:, self._i].tolist()
            self._s_of = f._tick_no
        return self._s

    @property
    def b(self) -> float:
        return float(self._fleet.E[IB, self._i])

    @property
    def state12(self) -> tuple[float, ...]:
        return self._fleet.estimate(self._i)

    @property
    def variant(self) -> str:
        return _VARIANTS[int(self._fleet._X[kn.X_VAR, self._i])]

    @property
    def spikes_rejected(self) -> int:
        return int(self._fleet._X[kn.X_SPIKES, self._i])

    def __getattr__(self, name: str) -> Any:
        self._fleet._sync_estimator(self._i, self._est)
        return getattr(self._est, name)


class _InnerView:
    """``drone.inner`` of a fleet member: ``step`` records the references; the fleet
    computes every member's thrusts after all ``Drone.tick`` calls."""

    __slots__ = ("_fleet", "_i", "_inner", "u")

    def __init__(self, fleet: Fleet, i: int, inner: InnerLoop) -> None:
        self._fleet = fleet
        self._i = i
        self._inner = inner
        self.u = _ZERO4
        """Placeholder read by Drone.tick; the fleet then writes the member's ``u_prev``."""

    def step(self, xi: object, z_r: float, phi_r: float, theta_r: float, psi_r: float = 0.0
             ) -> tuple[float, float, float, float]:
        f, i = self._fleet, self._i
        f._REF[0, i] = z_r
        f._REF[1, i] = phi_r
        f._REF[2, i] = theta_r
        f._STEP[i] = 1.0
        return _ZERO4

    @property
    def n_saturated(self) -> int:
        return self._fleet.n_sat[self._i]

    @property
    def saturated(self) -> bool:
        return bool(self._fleet._SAT[self._i])

    def __getattr__(self, name: str) -> Any:
        return getattr(self._inner, name)


class FleetMocap:
    """:class:`drone_emulator.mocap.MocapEmulator` for every member of a fleet at once (pure
    step object): the same capture grid, interpolation, noise, losses and dropouts, each
    member drawing from its own generator in the lone emulator's order (3 uniforms per
    capture instant, then 6 normals for a kept frame), so member i's frames are those of
    ``MocapEmulator(config_i, rngs[i])`` fed the same states (tests/emulator/test_fleet.py).

    ``sample(now, S)`` takes the (12, N) true states and returns the frames due at ``now``,
    at most one per member (the newest; older due ones count in ``dropped_overrun``), as
    ``(i, seq, t, [x, y, z, qw, qx, qy, qz])`` with plain floats.
    """

    def __init__(self, configs: Sequence[EmulatorConfig], rngs: Sequence[np.random.Generator]) -> None:
        n = len(configs)
        if n == 0 or len(rngs) != n:
            raise ConfigError("fleet", f"{n} configs but {len(rngs)} mocap generators")
        mc = configs[0].mocap
        if any(c.mocap != mc for c in configs[1:]):
            raise ConfigError("fleet", "every member needs the same [mocap] section")
        self.n = n
        self.cfg = mc
        self.rngs = list(rngs)
        self._G = kn.bitgen_table(self.rngs)
        """The generators for compiled draws (``kernels.mocap_draws``)."""
        self.period = 1.0 / mc.rate
        self.k = 0
        """Index of the next capture instant k * period (the same for every member)."""
        self.prev_t: float | None = None
        self.prev: Arr = np.zeros((6, n))
        self.queue: deque[tuple[float, int, list[int], list[list[float]]]] = deque()
        """Captured, not yet delivered: (t, seq, members kept, their poses)."""
        self.dropout_until = [-math.inf] * n
        self._DU: Arr = np.full(n, -math.inf)
        """``dropout_until`` as an array (the same values)."""
        self._U: Arr = np.zeros((n, 3))
        self._N: Arr = np.zeros((n, 6))
        self._KEEP: Arr = np.zeros(n)
        self._all = list(range(n))
        self.n_captured = 0
        """Capture instants so far (every member's ``captured``)."""
        self.lost = [0] * n
        self.delivered = [0] * n
        self.dropped_overrun = [0] * n

    def _capture(self, tc: float, now: float, S: Arr) -> None:
        c = self.cfg
        du, lost = self.dropout_until, self.lost
        dp, dm, lp = c.dropout_prob, c.dropout_mean, c.loss_prob
        # every member's 3 uniforms in place (each generator: its 3 uniforms, then its 6
        # normals if its frame is kept: the lone emulator's order); the decisions over the
        # fleet axis, a dropout's length with math.log as the lone emulator computes it
        KEEP = self._KEEP
        nk = kn.mocap_draws(self._G, self._U, self._N, self._DU, KEEP, tc, dp, dm, lp)
        if nk == self.n:
            kept = self._all
        else:
            kept = np.flatnonzero(KEEP == 1.0).tolist()
            DU = self._DU
            for i in np.flatnonzero(KEEP != 1.0).tolist():
                lost[i] += 1
                if KEEP[i] == 2.0:  # a dropout started
                    du[i] = float(DU[i])
        self.n_captured += 1
        if not kept:
            return
        every = nk == self.n  # (then the columns themselves: the same values, no gather)
        s = S[0:6] if every else S[0:6, kept]
        t0 = self.prev_t
        if t0 is not None and t0 < now:
            a = min(1.0, max(0.0, (tc - t0) / (now - t0)))
            s0 = self.prev if every else self.prev[:, kept]
            s = s0 + a * (s - s0)
        nz = self._N.T if every else self._N[kept].T
        sn, an = c.noise_std, c.angle_noise_std
        h = 0.5 * (s[3:6] + an * nz[3:6])
        cs, sn_ = np.cos(h), np.sin(h)
        cr, cp, cy = cs[0], cs[1], cs[2]
        sr, sp, sy = sn_[0], sn_[1], sn_[2]
        out = np.array([s[0] + sn * nz[0], s[1] + sn * nz[1], s[2] + sn * nz[2],
                        cr * cp * cy + sr * sp * sy, sr * cp * cy - cr * sp * sy,
                        cr * sp * cy + sr * cp * sy, cr * cp * sy - sr * sp * cy])
        self.queue.append((tc, self.k - 1, kept, out.T.tolist()))

    def sample(self, now: float, S: Arr) -> list[tuple[int, int, float, list[float]]]:
        """Capture every frame instant up to ``now``; the newest frame due by ``now`` of
        each member that has one."""
        while self.k * self.period <= now + 1e-12:
            tc = self.k * self.period
            self.k += 1
            self._capture(tc, now, S)
        self.prev_t = now
        np.copyto(self.prev, S[0:6])
        lat = self.cfg.latency
        q = self.queue
        if not q or q[0][0] + lat > now + 1e-12:
            return []
        if len(q) == 1 or q[1][0] + lat > now + 1e-12:  # one instant due (the usual): in order
            tc, seq, kept, poses = q.popleft()
            dl = self.delivered
            for i in kept:
                dl[i] += 1
            return [(i, seq, tc, pose) for i, pose in zip(kept, poses, strict=True)]
        due: dict[int, tuple[int, int, float, list[float]]] = {}
        while q and q[0][0] + lat <= now + 1e-12:
            tc, seq, kept, poses = q.popleft()
            for i, pose in zip(kept, poses, strict=True):
                if i in due:
                    self.dropped_overrun[i] += 1
                due[i] = (i, seq, tc, pose)
        for i in due:
            self.delivered[i] += 1
        return list(due.values())

    def stats(self, i: int) -> dict[str, int]:
        """Member i's counters, as :attr:`MocapEmulator.stats`."""
        return {"captured": self.n_captured, "lost": self.lost[i], "delivered": self.delivered[i],
                "dropped_overrun": self.dropped_overrun[i]}
