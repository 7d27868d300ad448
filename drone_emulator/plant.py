"""True plant of the emulated drone: nonlinear model (1) with rotors, wind, ground and crashes.

Everything the drone *is* physically, nothing it *knows*:

- rigid body: :func:`mambo.vehicle.dynamics.derivatives` (eq. (1)-(2), Euler-Lagrange
  rotation) integrated by classical RK4 in sub-steps of at most ``plant.dt`` (1 ms default)
  up to every tick time;
- rotors: commanded thrusts (already mixed and saturated by the flight controller against
  the *nominal* limits) are scaled by the uncertainty knob ``thrust_scale``, clipped to the
  true limits, and follow a first-order motor lag ``vehicle.tau_motor`` (integrated exactly;
  each RK4 sub-step holds the lagged thrust's mean over the sub-step), then
  :func:`mambo.vehicle.rotors.forces` gives (U_coll, U_phi, U_theta, U_psi) (both maps are
  linear, so the lag is propagated on the four generalized inputs directly);
- model uncertainty: mass, inertia and thrust scale (``[uncertainty]``);
- air: constant wind ``wind.mean`` plus first-order Dryden gusts per world axis
  (longitudinal Dryden form H(s) = sigma sqrt(2L/(pi V)) / (1 + s L/V), frozen-turbulence
  reference airspeed V = ``wind.gust_airspeed``, discretised exactly as an
  Ornstein-Uhlenbeck process with correlation time L/V and standard deviation sigma);
  rotor drag F_B = -diag(drag, drag, drag_z) R^T (v - w) acts on the air-relative
  velocity (body x/y ``vehicle.drag``, body z ``plant.drag_z``), evaluated at the start of
  each 5 ms tick and held over its sub-steps;
- ground: z never goes below 0. On the ground the drone rests level (``landed``), with
  zero velocity, until the thrust along the world vertical exceeds its weight (take-off).
  Touching the ground while flying lands it (the accelerometer feels the touchdown
  impulse, spread over that tick) if the vertical speed is at most
  ``plant.crash_speed`` (2 m/s, about a 20 cm free fall), otherwise it is a crash;
- crash detection: hard impact (> ``crash_speed``), tilt |phi| or |theta| > ``crash_tilt``
  (60 deg), or leaving the flight volume (``x_range``, ``y_range``, ``z_max``). A crashed
  plant is frozen where it crashed, rotors stopped; ``crash_time`` and ``crash_reason``
  say when and why.

The object is a pure step object: explicit state, time passed in, randomness only from the
passed-in generator, no I/O. Per-tick work is plain floats.
"""

from __future__ import annotations

import math

import numpy as np

from drone_emulator import kernels as kn
from drone_emulator.config import EmulatorConfig
from mambo.vehicle.dynamics import State, derivatives
from mambo.vehicle.params import VehicleParams

Vec4 = tuple[float, float, float, float]
"""Rotor thrusts (N) or the generalized inputs (U_coll, U_phi, U_theta, U_psi)."""


class Plant:
    """The true drone. ``advance(now, thrust_cmd)`` integrates from the last time to ``now``.

    The numbers live in one-column arrays that :func:`drone_emulator.kernels.plant_advance`
    (the compiled form of the sub-step loop below, same operations) updates in place; the
    attributes (``state``, ``thrust``, ``u``, ``landed``, ...) read and write them.
    """

    __slots__ = (
        "p", "cfg", "rng", "t", "crashed", "crash_time", "crash_reason", "wind",
        "_dt", "_drag", "_drag_z", "_tau", "_gust_tc", "_gust_sigma", "_gust_on",
        "_xr", "_yr", "_zmax", "_tilt", "_vcrash", "_lag_cache",
        "_S", "_TH", "_CMD", "_U", "_SF", "_G", "_B", "_XY", "_P", "_st", "_args",
    )

    def __init__(self, cfg: EmulatorConfig, rng: np.random.Generator) -> None:
        self.cfg = cfg
        self.rng = rng
        self.p = cfg.true_vehicle
        pc = cfg.plant
        self.t = 0.0
        self._S = np.zeros((12, 1))
        self._TH = np.zeros((4, 1))
        self._CMD = np.zeros((4, 1))
        self._U = np.zeros((4, 1))
        self._SF = np.zeros((3, 1))
        self._G = np.zeros((3, 1))
        self._B = np.zeros((kn.NB, 1))
        self._B[kn.B_TOUCH, 0] = math.nan
        self._XY = np.array([[pc.x_range[0]], [pc.x_range[1]], [pc.y_range[0]], [pc.y_range[1]]],
                            dtype=float)
        self._st: State | None = None
        self.state = (pc.x0, pc.y0, pc.z0, 0.0, 0.0, pc.psi0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
        self.thrust = (0.0, 0.0, 0.0, 0.0)
        if pc.z0 > 0.0:  # airborne start at hover thrust of the true vehicle
            h = self.p.m * self.p.g / 4.0
            self.thrust = (h, h, h, h)
        self.landed = pc.z0 <= 0.0
        self.crashed = False
        self.crash_time: float | None = None
        self.crash_reason = ""
        w = cfg.wind
        self.wind = tuple(w.mean)
        self._gust_sigma = tuple(w.gust_sigma)
        self._gust_on = any(s > 0 for s in w.gust_sigma)
        self._gust_tc = w.gust_length / w.gust_airspeed
        self.specific_force = (0.0, 0.0, self.p.g)
        self._dt = pc.dt
        self._drag = self.p.drag
        self._drag_z = pc.drag_z
        self._tau = self.p.tau_motor
        self._xr = pc.x_range
        self._yr = pc.y_range
        self._zmax = pc.z_max
        self._tilt = pc.crash_tilt
        self._vcrash = pc.crash_speed
        self._lag_cache: dict[float, tuple[float, float]] = {}
        self._P = kn.plant_params(self.p, cfg.uncertainty.thrust_scale, pc.dt, pc.drag_z,
                                  self.wind, pc.z_max, pc.crash_tilt, pc.crash_speed)
        self._args = (self._S, self._TH, self._CMD, self._U, self._SF, self._G, self._B,
                      self._XY, self._P)
        """The arrays of kn.plant_advance, in its order (a call with ``*`` of one tuple is
        ~0.5 us cheaper than nine attribute reads; the arrays are never rebound)."""

    # -- the numbers, as tuples ----------------------------------------------------------------
    @property
    def state(self) -> State:
        st = self._st
        if st is None:
            st = self._st = _as_state(self._S[:, 0].tolist())
        return st

    @state.setter
    def state(self, v: State) -> None:
        self._S[:, 0] = v
        self._st = _as_state(self._S[:, 0].tolist())

    @property
    def thrust(self) -> Vec4:
        a, b, c, d = self._TH[:, 0].tolist()
        return (a, b, c, d)

    @thrust.setter
    def thrust(self, v: Vec4) -> None:
        self._TH[:, 0] = v

    @property
    def u(self) -> Vec4:
        a, b, c, d = self._U[:, 0].tolist()
        return (a, b, c, d)

    @u.setter
    def u(self, v: Vec4) -> None:
        self._U[:, 0] = v

    @property
    def specific_force(self) -> tuple[float, float, float]:
        a, b, c = self._SF[:, 0].tolist()
        return (a, b, c)

    @specific_force.setter
    def specific_force(self, v: tuple[float, float, float]) -> None:
        self._SF[:, 0] = v

    @property
    def gust(self) -> tuple[float, float, float]:
        a, b, c = self._G[:, 0].tolist()
        return (a, b, c)

    @gust.setter
    def gust(self, v: tuple[float, float, float]) -> None:
        self._G[:, 0] = v

    @property
    def landed(self) -> bool:
        return bool(self._B[kn.B_LANDED, 0] != 0.0)

    @landed.setter
    def landed(self, v: bool) -> None:
        self._B[kn.B_LANDED, 0] = 1.0 if v else 0.0

    @property
    def impact_speed(self) -> float:
        return float(self._B[kn.B_IMPACT, 0])

    @impact_speed.setter
    def impact_speed(self, v: float) -> None:
        self._B[kn.B_IMPACT, 0] = v

    @property
    def last_touchdown_speed(self) -> float | None:
        v = float(self._B[kn.B_TOUCH, 0])
        return None if math.isnan(v) else v

    @last_touchdown_speed.setter
    def last_touchdown_speed(self, v: float | None) -> None:
        self._B[kn.B_TOUCH, 0] = math.nan if v is None else v

    # -- helpers ----------------------------------------------------------------------------
    def _lag(self, h: float) -> tuple[float, float]:
        """(e^{-h/tau}, mean factor) of the first-order motor lag for a sub-step h."""
        c = self._lag_cache.get(h)
        if c is None:
            if self._tau <= 0.0:
                c = (0.0, 0.0)
            else:
                e = math.exp(-h / self._tau)
                c = (e, (1.0 - e) * self._tau / h)
            if len(self._lag_cache) > 64:
                self._lag_cache.clear()
            self._lag_cache[h] = c
        return c

    def _drag_force(self, s: State) -> tuple[float, float, float]:
        """World-frame rotor drag on the air-relative velocity (the kernel the sub-steps use,
        :func:`drone_emulator.kernels.drag_force`)."""
        w, g = self.wind, self.gust
        return kn.drag_force(np.asarray(s, dtype=float), w[0] + g[0], w[1] + g[1], w[2] + g[2],
                             self._drag, self._drag_z)

    def _crash(self, t: float, reason: str) -> None:
        self.crashed = True
        self._B[kn.B_CRASHED, 0] = 1.0
        self.crash_time = t
        self.crash_reason = reason
        s = self.state
        self.state = (s[0], s[1], max(0.0, s[2]), s[3], s[4], s[5]) + (0.0,) * 6
        self.thrust = (0.0, 0.0, 0.0, 0.0)
        self.u = (0.0, 0.0, 0.0, 0.0)

    # -- step -------------------------------------------------------------------------------
    def advance(self, now: float, thrust_cmd: Vec4) -> None:
        """Integrate the plant from ``self.t`` to ``now`` with the commanded rotor thrusts
        (N, as computed by the flight controller against the nominal model) held.

        Sub-steps of at most ``plant.dt``; per sub-step the motor lag (exact), ground contact
        and crash checks, one RK4 step of eq. (1) (:func:`_rk4`'s operations); rotor drag
        evaluated once per tick; all in :func:`drone_emulator.kernels.plant_advance`."""
        dt_total = now - self.t
        if dt_total <= 0.0:
            return
        if self.crashed:
            self.t = now
            return
        if self._gust_on:
            a = math.exp(-dt_total / self._gust_tc)
            b = math.sqrt(max(0.0, 1.0 - a * a))
            n = self.rng.standard_normal(3)
            sg = self._gust_sigma
            G = self._G
            g0, g1, g2 = G[:, 0].tolist()
            G[0, 0] = a * g0 + sg[0] * b * float(n[0])
            G[1, 0] = a * g1 + sg[1] * b * float(n[1])
            G[2, 0] = a * g2 + sg[2] * b * float(n[2])
        self._CMD[:, 0] = thrust_cmd
        t0 = self.t
        self._st = None
        if kn.plant_advance(now, t0, *self._args):
            self._event(now)
        self.t = now

    def _event(self, now: float) -> None:
        B = self._B
        ev = int(B[kn.B_EVENT, 0])
        if ev == kn.EV_TOUCHDOWN or ev == kn.EV_NONE:
            return
        self.crashed = True
        self.crash_time = float(B[kn.B_ET, 0])
        s = self.state
        if ev == kn.EV_IMPACT:
            v = self.impact_speed
            self.crash_reason = f"hard impact at {v:.2f} m/s > {self._vcrash:.2f} m/s"
        elif ev == kn.EV_TILT:
            self.crash_reason = (f"tilt {math.degrees(max(abs(s[3]), abs(s[4]))):.0f} deg "
                                 f"> {math.degrees(self._tilt):.0f} deg")
        elif ev == kn.EV_VOLUME:
            z = float(B[kn.B_EZ, 0])
            self.crash_reason = f"left the flight volume at ({s[0]:.2f}, {s[1]:.2f}, {z:.2f}) m"
        else:
            self.crash_reason = "numerical divergence (non-finite state)"

    @property
    def airborne(self) -> bool:
        return not self.landed and not self.crashed

    def body_rates(self) -> tuple[float, float, float]:
        """Body angular rates nu = W_eta eta_dot (what a gyroscope measures)."""
        s = self.state
        phi, theta = s[3], s[4]
        sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
        return (s[9] - st * s[11], cf * s[10] + sf * ct * s[11], -sf * s[10] + cf * ct * s[11])


def _as_state(v: list[float]) -> State:
    a, b, c, d, e, f, g, h, i, j, k, m = v
    return (a, b, c, d, e, f, g, h, i, j, k, m)


def _rk4(s: State, u: Vec4, h: float, p: VehicleParams,
         f_ext: tuple[float, float, float]) -> State:
    """Classical RK4 of :func:`mambo.vehicle.dynamics.derivatives` (unrolled tuples)."""
    k1 = derivatives(s, u, p, f_ext)
    hh = 0.5 * h
    s2 = (s[0] + hh * k1[0], s[1] + hh * k1[1], s[2] + hh * k1[2], s[3] + hh * k1[3],
          s[4] + hh * k1[4], s[5] + hh * k1[5], s[6] + hh * k1[6], s[7] + hh * k1[7],
          s[8] + hh * k1[8], s[9] + hh * k1[9], s[10] + hh * k1[10], s[11] + hh * k1[11])
    k2 = derivatives(s2, u, p, f_ext)
    s3 = (s[0] + hh * k2[0], s[1] + hh * k2[1], s[2] + hh * k2[2], s[3] + hh * k2[3],
          s[4] + hh * k2[4], s[5] + hh * k2[5], s[6] + hh * k2[6], s[7] + hh * k2[7],
          s[8] + hh * k2[8], s[9] + hh * k2[9], s[10] + hh * k2[10], s[11] + hh * k2[11])
    k3 = derivatives(s3, u, p, f_ext)
    s4 = (s[0] + h * k3[0], s[1] + h * k3[1], s[2] + h * k3[2], s[3] + h * k3[3],
          s[4] + h * k3[4], s[5] + h * k3[5], s[6] + h * k3[6], s[7] + h * k3[7],
          s[8] + h * k3[8], s[9] + h * k3[9], s[10] + h * k3[10], s[11] + h * k3[11])
    k4 = derivatives(s4, u, p, f_ext)
    h6 = h / 6.0
    return (s[0] + h6 * (k1[0] + 2.0 * (k2[0] + k3[0]) + k4[0]),
            s[1] + h6 * (k1[1] + 2.0 * (k2[1] + k3[1]) + k4[1]),
            s[2] + h6 * (k1[2] + 2.0 * (k2[2] + k3[2]) + k4[2]),
            s[3] + h6 * (k1[3] + 2.0 * (k2[3] + k3[3]) + k4[3]),
            s[4] + h6 * (k1[4] + 2.0 * (k2[4] + k3[4]) + k4[4]),
            s[5] + h6 * (k1[5] + 2.0 * (k2[5] + k3[5]) + k4[5]),
            s[6] + h6 * (k1[6] + 2.0 * (k2[6] + k3[6]) + k4[6]),
            s[7] + h6 * (k1[7] + 2.0 * (k2[7] + k3[7]) + k4[7]),
            s[8] + h6 * (k1[8] + 2.0 * (k2[8] + k3[8]) + k4[8]),
            s[9] + h6 * (k1[9] + 2.0 * (k2[9] + k3[9]) + k4[9]),
            s[10] + h6 * (k1[10] + 2.0 * (k2[10] + k3[10]) + k4[10]),
            s[11] + h6 * (k1[11] + 2.0 * (k2[11] + k3[11]) + k4[11]))
