"""Rotor layer: mixer from (U_coll, U_phi, U_theta, U_psi) to four rotor thrusts and back.

Not in the paper (it works with the four generalized inputs of eq. (1)); the geometry comes
from the MathWorks Parrot Minidrone model (see :mod:`mambo.vehicle.params`).

X configuration, world/body z up, body x forward, y left. Rotor i at body position
(x_i, y_i) = l * (sx_i, sy_i) with l = arm / sqrt(2), spin sign s_i (+1 CCW seen from above,
reaction torque on the body +k_tau T_i about +z for a CW-spinning... we simply define the
yaw torque contribution as s_i k_tau T_i):

====  ==============  =====  =====  =====
 i    position        sx     sy     s_i
====  ==============  =====  =====  =====
 0    front right     +1     -1     +1
 1    rear right      -1     -1     -1
 2    rear left       -1     +1     +1
 3    front left      +1     +1     -1
====  ==============  =====  =====  =====

Torque of a thrust T e_z at r = (x, y, 0) is r x F = (y T, -x T, 0), hence

    U_coll  = sum T_i
    U_phi   = l * sum sy_i T_i
    U_theta = -l * sum sx_i T_i
    U_psi   = k_tau * sum s_i T_i
"""

from __future__ import annotations

import math

from mambo.vehicle.params import NOMINAL, VehicleParams

SX = (1.0, -1.0, -1.0, 1.0)
SY = (-1.0, -1.0, 1.0, 1.0)
SPIN = (1.0, -1.0, 1.0, -1.0)


def forces(thrusts: tuple[float, float, float, float], p: VehicleParams = NOMINAL
           ) -> tuple[float, float, float, float]:
    """Rotor thrusts (N) to generalized inputs (U_coll N, U_phi, U_theta, U_psi N m)."""
    l = p.arm / math.sqrt(2.0)
    t0, t1, t2, t3 = thrusts
    return (
        t0 + t1 + t2 + t3,
        l * (SY[0] * t0 + SY[1] * t1 + SY[2] * t2 + SY[3] * t3),
        -l * (SX[0] * t0 + SX[1] * t1 + SX[2] * t2 + SX[3] * t3),
        p.k_tau * (SPIN[0] * t0 + SPIN[1] * t1 + SPIN[2] * t2 + SPIN[3] * t3),
    )


def mix(u_coll: float, u_phi: float, u_theta: float, u_psi: float,
        p: VehicleParams = NOMINAL) -> tuple[float, float, float, float]:
    """Generalized inputs to the four rotor thrusts (N), *unsaturated* (exact inverse).

    The inverse of :func:`forces`: T_i = U_coll/4 + sy_i U_phi/(4l) - sx_i U_theta/(4l)
    + s_i U_psi/(4 k_tau).
    """
    l = p.arm / math.sqrt(2.0)
    a = u_coll * 0.25
    b = u_phi / (4.0 * l)
    c = u_theta / (4.0 * l)
    d = u_psi / (4.0 * p.k_tau)
    return (
        a + SY[0] * b - SX[0] * c + SPIN[0] * d,
        a + SY[1] * b - SX[1] * c + SPIN[1] * d,
        a + SY[2] * b - SX[2] * c + SPIN[2] * d,
        a + SY[3] * b - SX[3] * c + SPIN[3] * d,
    )


def saturate(thrusts: tuple[float, float, float, float], p: VehicleParams = NOMINAL
             ) -> tuple[tuple[float, float, float, float], bool]:
    """Clip thrusts to [T_min, T_max] keeping roll/pitch authority where possible.

    First the common (collective) part is shifted so that the largest and smallest demand
    fit in the band if their spread allows (attitude has priority over altitude, as in
    PX4's mixer); what still does not fit is clipped. Returns the thrusts and whether any
    limit was active.
    """
    lo, hi = p.T_min, p.T_max
    tmax, tmin = max(thrusts), min(thrusts)
    if tmin >= lo and tmax <= hi:
        return thrusts, False
    shift = 0.0
    if tmax - tmin <= hi - lo:
        shift = (hi - tmax) if tmax > hi else (lo - tmin)
    t0, t1, t2, t3 = thrusts
    out = (
        min(hi, max(lo, t0 + shift)),
        min(hi, max(lo, t1 + shift)),
        min(hi, max(lo, t2 + shift)),
        min(hi, max(lo, t3 + shift)),
    )
    return out, True
