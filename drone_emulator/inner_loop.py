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

import numpy as np
import numpy.typing as npt

from mambo.vehicle.params import VehicleParams
from mambo.vehicle.rotors import forces, mix, saturate


class InnerLoop:
    """LQR (7) + mixer + saturation. ``step(x_i, z_r, phi_r, theta_r) -> thrusts``."""

    __slots__ = ("K", "p", "tilt_max", "tilt_comp", "u", "saturated", "n_saturated", "_rows")

    def __init__(self, K: npt.ArrayLike, params: VehicleParams, tilt_max: float,
                 tilt_compensation: bool = False) -> None:
        K = np.asarray(K, dtype=float)
        if K.shape != (4, 8):
            raise ValueError(f"inner gain must be 4x8, got {K.shape}")
        self.K = K
        self._rows = tuple(tuple(float(v) for v in row) for row in K)
        self.p = params
        self.tilt_max = tilt_max
        self.tilt_comp = tilt_compensation
        self.u = (0.0, 0.0, 0.0, 0.0)
        """(dU_coll, U_phi, U_theta, U_psi) actually commanded after saturation."""
        self.saturated = False
        self.n_saturated = 0

    def step(self, xi: Sequence[float], z_r: float, phi_r: float, theta_r: float, psi_r: float = 0.0
             ) -> tuple[float, float, float, float]:
        """Rotor thrusts (N) for the estimate ``xi`` and the references."""
        tm = self.tilt_max
        phi_r = min(tm, max(-tm, phi_r))
        theta_r = min(tm, max(-tm, theta_r))
        e = (xi[0] - z_r, xi[1] - phi_r, xi[2] - theta_r, xi[3] - psi_r,
             xi[4], xi[5], xi[6], xi[7])
        k0, k1, k2, k3 = self._rows
        du = -sum(a * b for a, b in zip(k0, e, strict=False))
        uphi = -sum(a * b for a, b in zip(k1, e, strict=False))
        uth = -sum(a * b for a, b in zip(k2, e, strict=False))
        upsi = -sum(a * b for a, b in zip(k3, e, strict=False))
        p = self.p
        ucoll = p.m * p.g + du
        if self.tilt_comp:
            c = math.cos(xi[1]) * math.cos(xi[2])
            ucoll = ucoll / max(c, 0.5)
        T, sat = saturate(mix(ucoll, uphi, uth, upsi, p), p)
        self.saturated = sat
        if sat:
            self.n_saturated += 1
            f = forces(T, p)
            self.u = (f[0] - p.m * p.g, f[1], f[2], f[3])
        else:
            self.u = (ucoll - p.m * p.g, uphi, uth, upsi)
        return T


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
