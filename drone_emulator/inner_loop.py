"""Inner loop of Sec. V-A, every T_s^i = 5 ms: the LQR of eq. (7) on the estimates.

    u_i = -K_i (x_i - [z_r, phi_r, theta_r, psi_r, 0, 0, 0, 0]),   psi_r = 0
    U_coll = m g + dU_coll          (Sec. II-B, nominal m)

with x_i = [z, phi, theta, psi, zdot, phidot, thetadot, psidot] from the estimator, z_r from
the flight mode logic, phi_r/theta_r from the jitter buffer (clipped to +-``tilt_max``).

Saturation: the four rotor thrusts of :func:`mambo.vehicle.rotors.mix` are limited by
:func:`mambo.vehicle.rotors.saturate` to the *nominal* rotor band (attitude has priority
over collective thrust); the controller reports the inputs actually commanded after
saturation (:func:`mambo.vehicle.rotors.forces`) so the estimator is fed the drone's real
commands.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING

import numpy as np
import numpy.typing as npt

from drone_emulator import kernels as kn
from mambo.vehicle.params import VehicleParams
from mambo.vehicle.rotors import forces, mix, saturate

if TYPE_CHECKING:
    from drone_emulator.estimator import Estimator


class InnerLoop:
    """LQR (7) + mixer + saturation. ``step(x_i, z_r, phi_r, theta_r) -> thrusts``.

    The arithmetic is :func:`drone_emulator.kernels.inner_step` (compiled, the operations of
    :func:`_step_py`, bit for bit)."""

    __slots__ = ("K", "p", "tilt_max", "tilt_comp", "saturated", "n_saturated", "_rows",
                 "_E", "_X", "_REF", "_IP", "_STEP", "_T", "_U", "_SAT", "_tail")

    def __init__(self, K: npt.ArrayLike, params: VehicleParams, tilt_max: float,
                 tilt_compensation: bool = False) -> None:
        K = np.asarray(K, dtype=float)
        if K.shape != (4, 8):
            raise ValueError(f"inner gain must be 4x8, got {K.shape}")
        self.K = np.ascontiguousarray(K)
        self._rows = tuple(tuple(float(v) for v in row) for row in K)
        self.p = params
        self.tilt_max = tilt_max
        self.tilt_comp = tilt_compensation
        self._E = np.zeros((13, 1))
        self._X = np.zeros((kn.NX, 1))
        self._REF = np.zeros((4, 1))
        self._IP = kn.inner_params(params, tilt_max, tilt_compensation)
        self._STEP = np.ones(1)
        self._T = np.zeros((4, 1))
        self._U = np.zeros((4, 1))
        self._SAT = np.zeros(1)
        self._tail = (self._IP, self._STEP, self._T, self._U, self._SAT)
        """The arrays of kn.inner_step after K, in its order (never rebound)."""
        self.saturated = False
        self.n_saturated = 0

    @property
    def u(self) -> tuple[float, float, float, float]:
        """(dU_coll, U_phi, U_theta, U_psi) actually commanded after saturation."""
        a, b, c, d = self._U[:, 0].tolist()
        return (a, b, c, d)

    @u.setter
    def u(self, v: tuple[float, float, float, float]) -> None:
        self._U[:, 0] = v

    def step(self, xi: Sequence[float], z_r: float, phi_r: float, theta_r: float, psi_r: float = 0.0
             ) -> tuple[float, float, float, float]:
        """Rotor thrusts (N) for the estimate ``xi`` and the references."""
        E = self._E
        E[0:3, 0] = xi[0:3]
        self._X[kn.X_PSI, 0] = xi[3]
        E[5:9, 0] = xi[4:8]
        return self._step(E, self._X, z_r, phi_r, theta_r, psi_r)

    def step_estimate(self, est: Estimator, z_r: float, phi_r: float, theta_r: float,
                      psi_r: float = 0.0) -> tuple[float, float, float, float]:
        """``step(est.inner, ...)`` read straight from the estimator's arrays."""
        return self._step(est._E, est._X, z_r, phi_r, theta_r, psi_r)

    def _step(self, E: npt.NDArray[np.float64], X: npt.NDArray[np.float64], z_r: float,
              phi_r: float, theta_r: float, psi_r: float) -> tuple[float, float, float, float]:
        R = self._REF
        R[0, 0] = z_r
        R[1, 0] = phi_r
        R[2, 0] = theta_r
        R[3, 0] = psi_r
        sat = kn.inner_step(E, X, R, self.K, *self._tail)
        self.saturated = bool(sat)
        if sat:
            self.n_saturated += 1
        a, b, c, d = self._T[:, 0].tolist()
        return (a, b, c, d)


def _step_py(K: npt.NDArray[np.float64], p: VehicleParams, tilt_max: float, tilt_comp: bool,
             xi: Sequence[float], z_r: float, phi_r: float, theta_r: float, psi_r: float = 0.0
             ) -> tuple[tuple[float, float, float, float], tuple[float, float, float, float], bool]:
    """The inner loop in Python floats (the reference of the kernel): (T, u, saturated)."""
    tm = tilt_max
    phi_r = min(tm, max(-tm, phi_r))
    theta_r = min(tm, max(-tm, theta_r))
    e = (xi[0] - z_r, xi[1] - phi_r, xi[2] - theta_r, xi[3] - psi_r,
         xi[4], xi[5], xi[6], xi[7])
    k0, k1, k2, k3 = (tuple(float(v) for v in row) for row in K)
    du = -sum(a * b for a, b in zip(k0, e, strict=False))
    uphi = -sum(a * b for a, b in zip(k1, e, strict=False))
    uth = -sum(a * b for a, b in zip(k2, e, strict=False))
    upsi = -sum(a * b for a, b in zip(k3, e, strict=False))
    ucoll = p.m * p.g + du
    if tilt_comp:
        c = math.cos(xi[1]) * math.cos(xi[2])
        ucoll = ucoll / max(c, 0.5)
    T, sat = saturate(mix(ucoll, uphi, uth, upsi, p), p)
    if sat:
        f = forces(T, p)
        return T, (f[0] - p.m * p.g, f[1], f[2], f[3]), True
    return T, (ucoll - p.m * p.g, uphi, uth, upsi), False


class VelocityHold:
    """Onboard PI velocity hold of the command-loss failsafe (``modes.failsafe_hold``).

    Per tick, on the estimated heading-frame velocity (xdot_hat, ydot_hat of the filter)::

        theta_r = -(kp xdot_hat + ki X),   phi_r = kp ydot_hat + ki Y

    (``xddot = g theta``, ``yddot = -g phi``), each clipped to +-``tilt_max``; X, Y integrate
    the estimated velocity (forward Euler, T_s^i) except while that output is saturated and
    integrating would drive it further (anti-windup). :meth:`start` sets X, Y so that the
    hold begins at a trim attitude (bumpless; the station's wind trim). Gains:
    :func:`mambo.design.velocity_hold.design_velocity_hold`.
    """

    __slots__ = ("kp", "ki", "tilt_max", "Ts", "X", "Y")

    def __init__(self, kp: float, ki: float, tilt_max: float, period: float) -> None:
        self.kp = kp
        self.ki = ki
        self.tilt_max = tilt_max
        self.Ts = period
        self.X = 0.0
        self.Y = 0.0

    def start(self, phi_trim: float = 0.0, theta_trim: float = 0.0) -> None:
        """Begin a hold whose output at zero velocity is (phi_trim, theta_trim)."""
        ki = self.ki
        self.X = -theta_trim / ki if ki > 0.0 else 0.0
        self.Y = phi_trim / ki if ki > 0.0 else 0.0

    def step(self, vx: float, vy: float) -> tuple[float, float]:
        """(phi_r, theta_r) for the estimated heading-frame velocity (m/s)."""
        tm = self.tilt_max
        th = -(self.kp * vx + self.ki * self.X)
        ph = self.kp * vy + self.ki * self.Y
        th_c = min(tm, max(-tm, th))
        ph_c = min(tm, max(-tm, ph))
        Ts = self.Ts
        # integrate unless saturated and the integral would push further out
        if th_c == th or (th > tm) == (vx > 0.0):
            self.X += Ts * vx
        if ph_c == ph or (ph > tm) == (vy < 0.0):
            self.Y += Ts * vy
        return ph_c, th_c
