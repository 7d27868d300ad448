"""Nonlinear rigid-body model of the drone, paper eq. (1)-(2).

State (eq. (2)), a plain tuple of 12 floats, world frame z up (see :mod:`mambo.frames`)::

    x = (x, y, z, phi, theta, psi, xdot, ydot, zdot, phidot, thetadot, psidot)

Input u = (U_coll, U_phi, U_theta, U_psi): collective thrust (N) and **body** torques (N m)
produced by the rotors (:mod:`mambo.vehicle.rotors`).

Translation (eq. (1), first three rows)::

    [xddot, yddot, zddot] = R_WB(eta) e_z U_coll/m - g e_z + F_ext/m

Rotation, Euler-Lagrange form (eq. (1), last row; Luukkonen 2011, "Modelling and control of
quadcopter", Sec. 2.4)::

    eta_ddot = J(eta)^-1 (tau_eta - C(eta, eta_dot) eta_dot)

with W_eta the map from Euler rates to body rates (nu = W_eta eta_dot), the Jacobian
J = W_eta^T I W_eta, the generalized torques tau_eta = W_eta^T tau_B, and the Coriolis
matrix C = W_eta^T (I dW_eta/dt + [nu]x I W_eta), which is the exact Euler-Lagrange
equation of the kinetic energy 1/2 nu^T I nu. At hover W_eta = identity and tau_eta = tau_B =
(U_phi, U_theta, U_psi), which gives the paper's linearization (3).

:func:`jacobian` and :func:`coriolis` return the matrices (numpy, for analysis and tests);
:func:`derivatives` evaluates the same equations with plain floats via the equivalent
Newton-Euler route (nu_dot = I^-1 (tau_B - nu x I nu), eta_ddot = W^-1 (nu_dot - W_dot
eta_dot)) because it runs 1000 times per simulated second per drone.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Sequence

import numpy as np
from numpy.typing import NDArray

from mambo.vehicle.params import NOMINAL, VehicleParams

State = tuple[float, float, float, float, float, float, float, float, float, float, float, float]

STATE_NAMES = ("x", "y", "z", "phi", "theta", "psi",
               "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot")
INPUT_NAMES = ("U_coll", "U_phi", "U_theta", "U_psi")


def _as_state(v: Iterable[float]) -> State:
    """The 12 floats of ``v`` as a :data:`State` (ValueError unless exactly 12)."""
    x, y, z, phi, theta, psi, xd, yd, zd, phid, thetad, psid = v
    return (x, y, z, phi, theta, psi, xd, yd, zd, phid, thetad, psid)


def w_eta(phi: float, theta: float) -> NDArray[np.float64]:
    """W_eta: Euler rates to body rates, nu = W_eta eta_dot (Z-Y-X Euler)."""
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([[1.0, 0.0, -st], [0.0, cf, sf * ct], [0.0, -sf, cf * ct]], dtype=np.float64)


def w_eta_dot(phi: float, theta: float, phid: float, thetad: float) -> NDArray[np.float64]:
    """Time derivative of W_eta."""
    sf, cf, st, ct = math.sin(phi), math.cos(phi), math.sin(theta), math.cos(theta)
    return np.array([
        [0.0, 0.0, -ct * thetad],
        [0.0, -sf * phid, cf * ct * phid - sf * st * thetad],
        [0.0, -cf * phid, -sf * ct * phid - cf * st * thetad],
    ], dtype=np.float64)


def jacobian(eta: Sequence[float], p: VehicleParams = NOMINAL) -> NDArray[np.float64]:
    """J(eta) = W_eta^T I W_eta of eq. (1) (kg m^2)."""
    W = w_eta(eta[0], eta[1])
    return W.T @ np.diag([p.I_x, p.I_y, p.I_z]) @ W


def coriolis(eta: Sequence[float], eta_dot: Sequence[float], p: VehicleParams = NOMINAL
             ) -> NDArray[np.float64]:
    """C(eta, eta_dot) of eq. (1): C = W^T (I W_dot + [nu]x I W), nu = W eta_dot."""
    W = w_eta(eta[0], eta[1])
    Wd = w_eta_dot(eta[0], eta[1], eta_dot[0], eta_dot[1])
    I = np.diag([p.I_x, p.I_y, p.I_z])
    nu = W @ np.asarray(eta_dot, dtype=float)
    nux = np.array([[0.0, -nu[2], nu[1]], [nu[2], 0.0, -nu[0]], [-nu[1], nu[0], 0.0]])
    return W.T @ (I @ Wd + nux @ I @ W)


def eta_ddot_lagrange(eta: Sequence[float], eta_dot: Sequence[float], tau_body: Sequence[float],
                      p: VehicleParams = NOMINAL) -> NDArray[np.float64]:
    """eta_ddot = J^-1 (W^T tau_B - C eta_dot): the literal Euler-Lagrange form (numpy)."""
    W = w_eta(eta[0], eta[1])
    rhs = W.T @ np.asarray(tau_body, float) - coriolis(eta, eta_dot, p) @ np.asarray(eta_dot, float)
    return np.linalg.solve(jacobian(eta, p), rhs)


def derivatives(s: State, u: tuple[float, float, float, float], p: VehicleParams = NOMINAL,
                f_ext: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> State:
    """x_dot = f(x, u) of eq. (2), plain floats.

    Parameters
    ----------
    s : state tuple (12 floats), see module docstring.
    u : (U_coll [N], U_phi, U_theta, U_psi [N m]) body-frame inputs.
    p : vehicle parameters.
    f_ext : external force in the world frame (N), e.g. drag and wind.
    """
    _, _, _, phi, theta, psi, xd, yd, zd, phid, thetad, psid = s
    u_coll, tx, ty, tz = u
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    a = u_coll / p.m
    xdd = (cf * st * cp + sf * sp) * a + f_ext[0] / p.m
    ydd = (cf * st * sp - sf * cp) * a + f_ext[1] / p.m
    zdd = -p.g + cf * ct * a + f_ext[2] / p.m
    # body rates nu = W eta_dot
    wx = phid - st * psid
    wy = cf * thetad + sf * ct * psid
    wz = -sf * thetad + cf * ct * psid
    Ix, Iy, Iz = p.I_x, p.I_y, p.I_z
    # Euler's equations: I nu_dot = tau - nu x I nu
    wxd = (tx - (Iz - Iy) * wy * wz) / Ix
    wyd = (ty - (Ix - Iz) * wz * wx) / Iy
    wzd = (tz - (Iy - Ix) * wx * wy) / Iz
    # W_dot eta_dot
    c0 = -ct * thetad * psid
    c1 = -sf * phid * thetad + (cf * ct * phid - sf * st * thetad) * psid
    c2 = -cf * phid * thetad + (-sf * ct * phid - cf * st * thetad) * psid
    r0, r1, r2 = wxd - c0, wyd - c1, wzd - c2
    # eta_ddot = W^-1 (nu_dot - W_dot eta_dot)
    tt = st / ct
    phidd = r0 + sf * tt * r1 + cf * tt * r2
    thetadd = cf * r1 - sf * r2
    psidd = (sf * r1 + cf * r2) / ct
    return (xd, yd, zd, phid, thetad, psid, xdd, ydd, zdd, phidd, thetadd, psidd)


def rk4_step(s: State, u: tuple[float, float, float, float], dt: float, p: VehicleParams = NOMINAL,
             f_ext: tuple[float, float, float] = (0.0, 0.0, 0.0)) -> State:
    """One classical Runge-Kutta 4 step of :func:`derivatives` with u, f_ext held."""
    k1 = derivatives(s, u, p, f_ext)
    s2 = _as_state(a + 0.5 * dt * b for a, b in zip(s, k1, strict=False))
    k2 = derivatives(s2, u, p, f_ext)
    s3 = _as_state(a + 0.5 * dt * b for a, b in zip(s, k2, strict=False))
    k3 = derivatives(s3, u, p, f_ext)
    s4 = _as_state(a + dt * b for a, b in zip(s, k3, strict=False))
    k4 = derivatives(s4, u, p, f_ext)
    h = dt / 6.0
    return _as_state(a + h * (b1 + 2.0 * b2 + 2.0 * b3 + b4)
                     for a, b1, b2, b3, b4 in zip(s, k1, k2, k3, k4, strict=False))


def hover_state(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> State:
    """Equilibrium x^e of Sec. II-B at position (x, y, z)."""
    return (x, y, z, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0)
