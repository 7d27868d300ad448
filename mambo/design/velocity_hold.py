"""Onboard velocity hold of the command-loss failsafe (not in the paper; issue 13).

When the ground station falls silent the drone holds its horizontal velocity at zero on its
own optical-flow estimate (xdot, ydot of the Sec. IV filter, heading frame), as the stock
Mambo firmware does, instead of only levelling. Per axis a PI loop on the estimated velocity
commands the inner LQR (7)::

    theta_r = -(k_p xdot_hat + k_i X_hat),     phi_r = +(k_p ydot_hat + k_i Y_hat)
    X_hat = integral of xdot_hat since the hold started (+ a bumpless trim term)

saturated at the inner tilt limit (anti-windup: the integral stops while saturated).

Design (ideal inner loop, linear drag ``D`` of the plant): ``xddot = g theta - (D/m) xdot``
gives the closed-loop polynomial ``s^2 + (g k_p + D/m) s + g k_i``, so for a natural
frequency ``omega`` and damping ``zeta``::

    k_p = (2 zeta omega - D/m) / g,     k_i = omega^2 / g.

``omega`` must stay well below the inner attitude poles (slowest -3.55 rad/s with the paper's
Q_i, R_i): the check is the actual closed-loop poles of the sampled cascade (the 8-state
inner LQR loop at T_s^i, the velocity and its integral), reported in
:class:`VelocityHoldDesign`. The integral term is what makes the drift bounded in wind
(a P loop leaves ``v = D w / (m g k_p + D)``, e.g. 5 cm/s for 0.3 m/s of wind).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mambo import paper
from mambo.design.inner_lqr import InnerDesign, design_inner
from mambo.errors import ConfigError
from mambo.vehicle.params import NOMINAL, VehicleParams

OMEGA = 1.2
"""Default natural frequency (rad/s) of the velocity loop: a third of the slowest inner
attitude pole (-3.55 rad/s)."""
ZETA = 0.9
"""Default damping of the velocity loop."""


@dataclass(frozen=True, eq=False)
class VelocityHoldDesign:
    """Result of :func:`design_velocity_hold`.

    Attributes
    ----------
    kp : float
        Proportional gain (rad per m/s).
    ki : float
        Integral gain (rad per m of integrated estimated velocity).
    omega, zeta : float
        Requested natural frequency (rad/s) and damping of the ideal-inner design.
    poles_ideal : ndarray, shape (2,)
        Roots of ``s^2 + (g k_p + D/m) s + g k_i`` (rad/s).
    poles_s : ndarray, shape (4,)
        Continuous equivalents ``log(z)/Ts`` of the sampled cascade (the inner LQR's tilt
        channel of the slower axis + velocity + integral), rad/s.
    dominant : complex
        The pole of ``poles_s`` with the largest real part.
    Ts : float
        Sample time of the loop (the inner tick).
    """

    kp: float
    ki: float
    omega: float
    zeta: float
    poles_ideal: NDArray[np.complex128]
    poles_s: NDArray[np.complex128]
    dominant: complex
    Ts: float

    @property
    def stable(self) -> bool:
        """All cascade poles in the open left half plane."""
        return bool(np.all(self.poles_s.real < 0.0))


def cascade_poles(kp: float, ki: float, inner: InnerDesign, params: VehicleParams = NOMINAL,
                  axis: str = "x") -> NDArray[np.complex128]:
    """Closed-loop poles (rad/s, ``log(z)/Ts``) of the sampled velocity PI around the inner LQR.

    Parameters
    ----------
    kp, ki : float
        Velocity-loop gains.
    inner : InnerDesign
        The inner loop (its ``A_d``, ``B_d``, ``K`` and ``Ts``).
    params : VehicleParams
        ``g``, ``m`` and the horizontal ``drag`` are used.
    axis : {"x", "y"}
        ``x`` acts through theta (I_y), ``y`` through phi (I_x).

    Returns
    -------
    ndarray, shape (4,)
        Tilt angle and rate (the inner LQR's tilt channel, exactly decoupled since K_i is
        block diagonal), velocity, integral.
    """
    if axis not in ("x", "y"):
        raise ConfigError("axis", f"must be 'x' or 'y', got {axis!r}")
    Ts = inner.Ts
    col = 2 if axis == "x" else 1  # theta or phi in x_i
    sign = 1.0 if axis == "x" else -1.0  # xddot = g theta, yddot = -g phi
    # K_i is block diagonal: the tilt channel [att, attdot] is an exact 2-state subsystem
    idx = [col, col + 4]
    Acl = (inner.A_d - inner.B_d @ inner.K)[np.ix_(idx, idx)]
    b_ref = (inner.B_d @ inner.K[:, col])[idx]
    A = np.zeros((4, 4))
    A[:2, :2] = Acl
    # attitude reference = -sign (kp v + ki X)
    A[:2, 2] = -sign * kp * b_ref
    A[:2, 3] = -sign * ki * b_ref
    a = params.drag / params.m
    A[2, 0] = sign * params.g * Ts  # v+ = v + Ts (g att - a v)
    A[2, 2] = 1.0 - a * Ts
    A[3, 2] = Ts  # X+ = X + Ts v
    A[3, 3] = 1.0
    pz = np.linalg.eigvals(A).astype(complex)
    ps: NDArray[np.complex128] = np.log(pz) / Ts
    return ps


def design_velocity_hold(omega: float = OMEGA, zeta: float = ZETA,
                         params: VehicleParams = NOMINAL,
                         inner: InnerDesign | None = None) -> VelocityHoldDesign:
    """Gains of the failsafe velocity hold by pole placement on the ideal-inner model.

    Parameters
    ----------
    omega : float
        Natural frequency (rad/s) of ``s^2 + (g k_p + D/m) s + g k_i``; must be > 0.
    zeta : float
        Damping (> 0).
    params : VehicleParams
        Nominal vehicle (m, g, drag).
    inner : InnerDesign, optional
        Inner loop for the cascade check (default: :func:`design_inner` with the paper's
        weights and ``params``).

    Returns
    -------
    VelocityHoldDesign

    Raises
    ------
    ConfigError
        ``omega`` or ``zeta`` not positive and finite, or a damping so low that ``k_p``
        would be negative (the drag alone damps more).
    """
    if not (math.isfinite(omega) and omega > 0.0):
        raise ConfigError("omega", f"must be > 0 rad/s, got {omega}")
    if not (math.isfinite(zeta) and zeta > 0.0):
        raise ConfigError("zeta", f"must be > 0, got {zeta}")
    a = params.drag / params.m
    kp = (2.0 * zeta * omega - a) / params.g
    if kp <= 0.0:
        raise ConfigError("zeta", f"2 zeta omega must exceed D/m = {a:.3f} 1/s")
    ki = omega * omega / params.g
    inner = inner if inner is not None else design_inner(Ts=paper.T_s_i, params=params)
    ideal = np.roots([1.0, params.g * kp + a, params.g * ki]).astype(complex)
    px = cascade_poles(kp, ki, inner, params, "x")
    py = cascade_poles(kp, ki, inner, params, "y")
    ps = np.concatenate([px, py])
    dom = complex(ps[np.argmax(ps.real)])
    return VelocityHoldDesign(kp=kp, ki=ki, omega=omega, zeta=zeta, poles_ideal=ideal,
                              poles_s=px if px.real.max() >= py.real.max() else py,
                              dominant=dom, Ts=inner.Ts)
