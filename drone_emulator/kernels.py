"""Compiled numerical kernels of the emulated drone (numba, ``cache=True``), shared by the
lone drone (arrays with one column) and the batched fleet (one column per drone).

Every kernel is the scalar code it replaces, written in the same operation order: numba
compiles without fast-math (no reassociation, no FMA contraction) and its ``math.sin``,
``cos``, ``exp``, ``pow`` are the C library's, so a kernel gives the Python floats' results
bit for bit (tests/emulator/test_kernels.py checks it against the pure-Python forms). The
same compiled code runs for one drone and for a fleet, so each fleet member is the lone
drone exactly.

Arrays are (rows, N) float64, one column per drone; ``P`` holds the shared parameters
(indices ``P_*``), ``B`` the plant's per-drone flags and event outputs (``B_*``).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from llvmlite import ir  # type: ignore[import-untyped]
from numba import njit, types
from numba.extending import intrinsic
from numba.np.random import _constants as _zc

# -- plant parameters P ---------------------------------------------------------------------
(P_M, P_G, P_IX, P_IY, P_IZ, P_L, P_KTAU, P_TMIN, P_TMAX, P_KS, P_TAU, P_DT, P_DRAG,
 P_DRAGZ, P_WX, P_WY, P_WZ, P_ZMAX, P_TILT, P_VCR) = range(20)
NP = 20
# -- per-drone plant flags / outputs B ------------------------------------------------------
B_LANDED, B_CRASHED, B_IMPACT, B_TOUCH, B_EVENT, B_ET, B_EZ = range(7)
NB = 7
"""landed (0/1), crashed (0/1), impact_speed, last_touchdown_speed (nan: None), event of
this advance (EV_*), its time, the altitude integrated at a crash (before the clamp)."""
EV_NONE, EV_IMPACT, EV_TILT, EV_VOLUME, EV_NONFINITE, EV_TOUCHDOWN = range(6)


def warm_up() -> None:
    """Compile every kernel (or load it from numba's cache: ~0.3 s; a first compile in a
    fresh checkout is ~10 s): one tick of an airborne default drone and of a fleet of 3."""
    from drone_emulator.config import EmulatorConfig
    from drone_emulator.drone import Drone
    from drone_emulator.fleet import Fleet, FleetMocap

    cfgs = [EmulatorConfig.from_dict({"drone": {"id": f"w{i}"}, "plant": {"z0": 1.0}})
            for i in range(3)]
    Drone(cfgs[0], np.random.default_rng(0)).tick(0.005)
    f = Fleet(cfgs, [np.random.default_rng(i) for i in range(3)], batch=True)
    f.tick(0.005)
    FleetMocap(cfgs, [np.random.default_rng(i) for i in range(3)]).sample(0.005, f.S)


def plant_params(p: Any, thrust_scale: float, dt: float, drag_z: float,
                 wind: tuple[float, ...], z_max: float, crash_tilt: float,
                 crash_speed: float) -> np.ndarray:
    """The parameter array ``P`` of :func:`plant_advance` (``p``: VehicleParams)."""
    P = np.zeros(NP)
    P[P_M], P[P_G], P[P_IX], P[P_IY], P[P_IZ] = p.m, p.g, p.I_x, p.I_y, p.I_z
    P[P_L] = p.arm / math.sqrt(2.0)
    P[P_KTAU], P[P_TMIN], P[P_TMAX] = p.k_tau, p.T_min, p.T_max
    P[P_KS], P[P_TAU], P[P_DT], P[P_DRAG], P[P_DRAGZ] = thrust_scale, p.tau_motor, dt, p.drag, drag_z
    P[P_WX], P[P_WY], P[P_WZ] = wind
    P[P_ZMAX], P[P_TILT], P[P_VCR] = z_max, crash_tilt, crash_speed
    return P


@njit(cache=True, inline="always")
def _clip_thrust(c: float, ks: float, lo: float, hi: float) -> float:
    # min(hi, max(lo, ks * c)) if c > 0.0 else 0.0, as Python's min/max pick
    if not c > 0.0:
        return 0.0
    v = ks * c
    v = v if v > lo else lo
    return v if v < hi else hi


@njit(cache=True, inline="always")
def _forces(t0: float, t1: float, t2: float, t3: float, l: float, ktau: float
            ) -> tuple[float, float, float, float]:
    # mambo.vehicle.rotors.forces (SX, SY, SPIN written out)
    return (t0 + t1 + t2 + t3,
            l * (-1.0 * t0 + -1.0 * t1 + 1.0 * t2 + 1.0 * t3),
            -l * (1.0 * t0 + -1.0 * t1 + -1.0 * t2 + 1.0 * t3),
            ktau * (1.0 * t0 + -1.0 * t1 + 1.0 * t2 + -1.0 * t3))


@njit(cache=True)
def drag_force(s: np.ndarray, wx: float, wy: float, wz: float, drag: float,
               drag_z: float) -> tuple[float, float, float]:
    """:meth:`drone_emulator.plant.Plant._drag_force` (``w*`` wind + gust)."""
    vx, vy, vz = s[6] - wx, s[7] - wy, s[8] - wz
    if drag == 0.0 and drag_z == 0.0:
        return (0.0, 0.0, 0.0)
    phi, theta, psi = s[3], s[4], s[5]
    cf, sf = math.cos(phi), math.sin(phi)
    ct, st = math.cos(theta), math.sin(theta)
    cp, sp = math.cos(psi), math.sin(psi)
    r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
    r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
    r20, r21, r22 = -st, sf * ct, cf * ct
    bx = r00 * vx + r10 * vy + r20 * vz
    by = r01 * vx + r11 * vy + r21 * vz
    bz = r02 * vx + r12 * vy + r22 * vz
    fx, fy, fz = -drag * bx, -drag * by, -drag_z * bz
    return (r00 * fx + r01 * fy + r02 * fz,
            r10 * fx + r11 * fy + r12 * fz,
            r20 * fx + r21 * fy + r22 * fz)


@njit(cache=True)
def derivatives(s: np.ndarray, k: np.ndarray, u_coll: float, tx: float, ty: float,
                tz: float, m: float, g: float, Ix: float, Iy: float, Iz: float,
                f0: float, f1: float, f2: float) -> None:
    """k = :func:`mambo.vehicle.dynamics.derivatives` (s, u, p, f_ext), same operations."""
    phi, theta, psi = s[3], s[4], s[5]
    xd, yd, zd, phid, thetad, psid = s[6], s[7], s[8], s[9], s[10], s[11]
    sf, cf = math.sin(phi), math.cos(phi)
    st, ct = math.sin(theta), math.cos(theta)
    sp, cp = math.sin(psi), math.cos(psi)
    a = u_coll / m
    xdd = (cf * st * cp + sf * sp) * a + f0 / m
    ydd = (cf * st * sp - sf * cp) * a + f1 / m
    zdd = -g + cf * ct * a + f2 / m
    wx = phid - st * psid
    wy = cf * thetad + sf * ct * psid
    wz = -sf * thetad + cf * ct * psid
    wxd = (tx - (Iz - Iy) * wy * wz) / Ix
    wyd = (ty - (Ix - Iz) * wz * wx) / Iy
    wzd = (tz - (Iy - Ix) * wx * wy) / Iz
    c0 = -ct * thetad * psid
    c1 = -sf * phid * thetad + (cf * ct * phid - sf * st * thetad) * psid
    c2 = -cf * phid * thetad + (-sf * ct * phid - cf * st * thetad) * psid
    r0, r1, r2 = wxd - c0, wyd - c1, wzd - c2
    tt = st / ct
    k[0], k[1], k[2], k[3], k[4], k[5] = xd, yd, zd, phid, thetad, psid
    k[6], k[7], k[8] = xdd, ydd, zdd
    k[9] = r0 + sf * tt * r1 + cf * tt * r2
    k[10] = cf * r1 - sf * r2
    k[11] = (sf * r1 + cf * r2) / ct


@njit(cache=True)
def rk4(s: np.ndarray, out: np.ndarray, w: np.ndarray, u0: float, u1: float, u2: float,
        u3: float, h: float, m: float, g: float, Ix: float, Iy: float, Iz: float,
        f0: float, f1: float, f2: float) -> None:
    """out = :func:`drone_emulator.plant._rk4` (s, u, h, p, f_ext); ``w`` (5, 12) scratch."""
    k1, k2, k3, k4, y = w[0], w[1], w[2], w[3], w[4]
    derivatives(s, k1, u0, u1, u2, u3, m, g, Ix, Iy, Iz, f0, f1, f2)
    hh = 0.5 * h
    for j in range(12):
        y[j] = s[j] + hh * k1[j]
    derivatives(y, k2, u0, u1, u2, u3, m, g, Ix, Iy, Iz, f0, f1, f2)
    for j in range(12):
        y[j] = s[j] + hh * k2[j]
    derivatives(y, k3, u0, u1, u2, u3, m, g, Ix, Iy, Iz, f0, f1, f2)
    for j in range(12):
        y[j] = s[j] + h * k3[j]
    derivatives(y, k4, u0, u1, u2, u3, m, g, Ix, Iy, Iz, f0, f1, f2)
    h6 = h / 6.0
    for j in range(12):
        out[j] = s[j] + h6 * (k1[j] + 2.0 * (k2[j] + k3[j]) + k4[j])


@njit(cache=True)
def plant_advance(now: float, t0: float, S: np.ndarray, TH: np.ndarray,
                  CMD: np.ndarray, U: np.ndarray, SF: np.ndarray, G: np.ndarray,
                  B: np.ndarray, XY: np.ndarray, P: np.ndarray) -> int:
    """:meth:`drone_emulator.plant.Plant.advance` from ``t0`` to ``now`` for every column.

    S (12, N) state, TH (4, N) lagged rotor thrusts, CMD (4, N) commanded thrusts, U (4, N)
    generalized inputs of the last sub-step, SF (3, N) specific force, G (3, N) gusts (already
    drawn for this tick), B (NB, N) flags and events, XY (4, N) x/y flight-volume bounds.
    Crashed columns are skipped. An event (crash, touchdown) sets ``B[B_EVENT]`` and
    ``B[B_ET]`` (its time); a crash also leaves the column as ``Plant._crash`` does. Returns
    the number of columns with an event.
    """
    dt_total = now - t0
    n = S.shape[1]
    for i in range(n):
        B[B_EVENT, i] = EV_NONE
    if not dt_total > 0.0:
        return 0
    m, g, Ix, Iy, Iz = P[P_M], P[P_G], P[P_IX], P[P_IY], P[P_IZ]
    l, ktau, lo, hi, ks = P[P_L], P[P_KTAU], P[P_TMIN], P[P_TMAX], P[P_KS]
    tau, drag, dragz = P[P_TAU], P[P_DRAG], P[P_DRAGZ]
    zmax, tilt, vcr = P[P_ZMAX], P[P_TILT], P[P_VCR]
    nsub = max(1, math.ceil(dt_total / P[P_DT] - 1e-9))
    h = dt_total / nsub
    lag = tau > 0.0
    if lag:
        e = math.exp(-h / tau)
        mf = (1.0 - e) * tau / h
    else:
        e = 0.0
        mf = 0.0
    en = e ** float(nsub)
    mg = m * g
    s = np.empty(12)
    sn = np.empty(12)
    w = np.empty((5, 12))
    nev = 0
    for i in range(n):
        if B[B_CRASHED, i] != 0.0:
            continue
        tc0 = _clip_thrust(CMD[0, i], ks, lo, hi)
        tc1 = _clip_thrust(CMD[1, i], ks, lo, hi)
        tc2 = _clip_thrust(CMD[2, i], ks, lo, hi)
        tc3 = _clip_thrust(CMD[3, i], ks, lo, hi)
        for j in range(12):
            s[j] = S[j, i]
        wx = P[P_WX] + G[0, i]
        wy = P[P_WY] + G[1, i]
        wz = P[P_WZ] + G[2, i]
        uc0, uc1, uc2, uc3 = _forces(tc0, tc1, tc2, tc3, l, ktau)
        if lag:
            uk0, uk1, uk2, uk3 = _forces(TH[0, i], TH[1, i], TH[2, i], TH[3, i], l, ktau)
        else:
            uk0, uk1, uk2, uk3 = uc0, uc1, uc2, uc3
        landed = B[B_LANDED, i] != 0.0
        if landed:
            f0 = f1 = f2 = 0.0
        else:
            f0, f1, f2 = drag_force(s, wx, wy, wz, drag, dragz)
        impulse = 0.0
        t = t0
        u0, u1, u2, u3 = U[0, i], U[1, i], U[2, i], U[3, i]
        ev = EV_NONE
        for _ in range(nsub):
            if lag:
                u0 = uc0 + (uk0 - uc0) * mf
                u1 = uc1 + (uk1 - uc1) * mf
                u2 = uc2 + (uk2 - uc2) * mf
                u3 = uc3 + (uk3 - uc3) * mf
                uk0 = uc0 + (uk0 - uc0) * e
                uk1 = uc1 + (uk1 - uc1) * e
                uk2 = uc2 + (uk2 - uc2) * e
                uk3 = uc3 + (uk3 - uc3) * e
            else:
                u0, u1, u2, u3 = uc0, uc1, uc2, uc3
            t += h
            if landed:
                if u0 > mg:
                    landed = False
                    f0, f1, f2 = drag_force(s, wx, wy, wz, drag, dragz)
                else:
                    s[2] = s[3] = s[4] = 0.0
                    for j in range(6, 12):
                        s[j] = 0.0
                    continue
            rk4(s, sn, w, u0, u1, u2, u3, h, m, g, Ix, Iy, Iz, f0, f1, f2)
            for j in range(12):
                s[j] = sn[j]
            if s[2] < 0.0:
                v_imp = -s[8]
                B[B_IMPACT, i] = v_imp
                if v_imp > vcr:
                    ev = EV_IMPACT
                    break
                B[B_TOUCH, i] = v_imp
                landed = True
                impulse += v_imp
                s[2] = s[3] = s[4] = 0.0
                for j in range(6, 12):
                    s[j] = 0.0
                ev = EV_TOUCHDOWN
                continue
            if abs(s[3]) > tilt or abs(s[4]) > tilt:
                ev = EV_TILT
                break
            if not (XY[0, i] <= s[0] <= XY[1, i] and XY[2, i] <= s[1] <= XY[3, i]
                    and s[2] <= zmax):
                ev = EV_VOLUME
                break
        B[B_LANDED, i] = 1.0 if landed else 0.0
        if ev == EV_IMPACT or ev == EV_TILT or ev == EV_VOLUME:
            _crash_col(S, TH, U, B, i, s, t, ev)
            nev += 1
            continue
        if not (math.isfinite(s[2]) and math.isfinite(s[3]) and math.isfinite(s[4])
                and math.isfinite(s[0]) and math.isfinite(s[1])):
            for j in range(12):
                s[j] = S[j, i]
            _crash_col(S, TH, U, B, i, s, now, EV_NONFINITE)
            nev += 1
            continue
        for j in range(12):
            S[j, i] = s[j]
        U[0, i], U[1, i], U[2, i], U[3, i] = u0, u1, u2, u3
        if lag:
            TH[0, i] = tc0 + (TH[0, i] - tc0) * en
            TH[1, i] = tc1 + (TH[1, i] - tc1) * en
            TH[2, i] = tc2 + (TH[2, i] - tc2) * en
            TH[3, i] = tc3 + (TH[3, i] - tc3) * en
        else:
            TH[0, i], TH[1, i], TH[2, i], TH[3, i] = tc0, tc1, tc2, tc3
        if ev == EV_TOUCHDOWN:
            B[B_EVENT, i] = EV_TOUCHDOWN
            B[B_ET, i] = t
            nev += 1
        if landed:
            SF[0, i] = 0.0
            SF[1, i] = 0.0
            SF[2, i] = g + impulse / dt_total
        else:
            fw0, fw1, fw2 = drag_force(s, wx, wy, wz, drag, dragz)
            phi, theta, psi = s[3], s[4], s[5]
            cf, sf = math.cos(phi), math.sin(phi)
            ct, st = math.cos(theta), math.sin(theta)
            cp, sp = math.cos(psi), math.sin(psi)
            r00, r01, r02 = ct * cp, sf * st * cp - cf * sp, cf * st * cp + sf * sp
            r10, r11, r12 = ct * sp, sf * st * sp + cf * cp, cf * st * sp - sf * cp
            r20, r21, r22 = -st, sf * ct, cf * ct
            im = 1.0 / m
            fx, fy, fz = fw0 * im, fw1 * im, fw2 * im
            SF[0, i] = r00 * fx + r10 * fy + r20 * fz
            SF[1, i] = r01 * fx + r11 * fy + r21 * fz
            SF[2, i] = r02 * fx + r12 * fy + r22 * fz + u0 * im
    return nev


@njit(cache=True)
def _crash_col(S: np.ndarray, TH: np.ndarray, U: np.ndarray, B: np.ndarray, i: int,
               s: np.ndarray, t: float, ev: int) -> None:
    # Plant._crash: frozen where it crashed (z >= 0), rates and rotors stopped
    for j in range(12):
        S[j, i] = s[j] if j < 6 else 0.0
    S[2, i] = s[2] if s[2] > 0.0 else 0.0
    for j in range(4):
        TH[j, i] = 0.0
        U[j, i] = 0.0
    B[B_CRASHED, i] = 1.0
    B[B_EZ, i] = s[2]
    B[B_EVENT, i] = ev
    B[B_ET, i] = t


# -- inner loop ---------------------------------------------------------------------------------
(I_M, I_G, I_L, I_KTAU, I_TMIN, I_TMAX, I_TILT, I_COMP) = range(8)
NI = 8


def inner_params(p: Any, tilt_max: float, tilt_compensation: bool) -> np.ndarray:
    """The parameter array of :func:`inner_step` (``p``: the nominal VehicleParams)."""
    return np.array([p.m, p.g, p.arm / math.sqrt(2.0), p.k_tau, p.T_min, p.T_max, tilt_max,
                     1.0 if tilt_compensation else 0.0])


@njit(cache=True)
def inner_step(E: np.ndarray, X: np.ndarray, REF: np.ndarray, K: np.ndarray,
               IP: np.ndarray, STEP: np.ndarray, T: np.ndarray, U: np.ndarray,
               SAT: np.ndarray) -> int:
    """:meth:`drone_emulator.inner_loop.InnerLoop.step` for the columns with ``STEP != 0``.

    The inner state x_i = [z, phi, theta, psi, zdot, phidot, thetadot, psidot] is read from
    the estimator's arrays E (13, N) and X (NX, N) (psi in row X_PSI); REF (4, N) holds
    z_r, phi_r, theta_r, psi_r. Writes the rotor
    thrusts T (4, N), the commanded inputs U (4, N) and SAT (N, 0/1). Returns how many of
    the stepped columns saturated.
    """
    m, g, l, ktau, lo, hi, tm = IP[I_M], IP[I_G], IP[I_L], IP[I_KTAU], IP[I_TMIN], IP[I_TMAX], IP[I_TILT]
    comp = IP[I_COMP] != 0.0
    nsat = 0
    e = np.empty(8)
    v = np.empty(4)
    for i in range(E.shape[1]):
        if STEP[i] == 0.0:
            continue
        ph = REF[1, i]
        ph = ph if ph > -tm else -tm
        ph = ph if ph < tm else tm
        th = REF[2, i]
        th = th if th > -tm else -tm
        th = th if th < tm else tm
        e[0] = E[0, i] - REF[0, i]
        e[1] = E[1, i] - ph
        e[2] = E[2, i] - th
        e[3] = X[X_PSI, i] - REF[3, i]
        for j in range(4, 8):
            e[j] = E[j + 1, i]
        for r in range(4):
            acc = 0.0  # Python's sum() from 0: 0 + x is x (and -0.0 becomes 0.0 in both)
            for j in range(8):
                acc = acc + K[r, j] * e[j]
            v[r] = -acc
        du, uphi, uth, upsi = v[0], v[1], v[2], v[3]
        mg = m * g
        ucoll = mg + du
        if comp:
            c = math.cos(E[1, i]) * math.cos(E[2, i])
            c = 0.5 if 0.5 > c else c
            ucoll = ucoll / c
        # mambo.vehicle.rotors.mix
        a = ucoll * 0.25
        b = uphi / (4.0 * l)
        cc = uth / (4.0 * l)
        d = upsi / (4.0 * ktau)
        t0 = a + -1.0 * b - 1.0 * cc + 1.0 * d
        t1 = a + -1.0 * b - -1.0 * cc + -1.0 * d
        t2 = a + 1.0 * b - -1.0 * cc + 1.0 * d
        t3 = a + 1.0 * b - 1.0 * cc + -1.0 * d
        # mambo.vehicle.rotors.saturate (Python's max/min picks)
        tmax = t0
        tmax = t1 if t1 > tmax else tmax
        tmax = t2 if t2 > tmax else tmax
        tmax = t3 if t3 > tmax else tmax
        tmin = t0
        tmin = t1 if t1 < tmin else tmin
        tmin = t2 if t2 < tmin else tmin
        tmin = t3 if t3 < tmin else tmin
        if tmin >= lo and tmax <= hi:
            T[0, i], T[1, i], T[2, i], T[3, i] = t0, t1, t2, t3
            U[0, i], U[1, i], U[2, i], U[3, i] = ucoll - m * g, uphi, uth, upsi
            SAT[i] = 0.0
            continue
        shift = 0.0
        if tmax - tmin <= hi - lo:
            shift = (hi - tmax) if tmax > hi else (lo - tmin)
        t0 = _clip(t0 + shift, lo, hi)
        t1 = _clip(t1 + shift, lo, hi)
        t2 = _clip(t2 + shift, lo, hi)
        t3 = _clip(t3 + shift, lo, hi)
        T[0, i], T[1, i], T[2, i], T[3, i] = t0, t1, t2, t3
        f0, f1, f2, f3 = _forces(t0, t1, t2, t3, l, ktau)
        U[0, i], U[1, i], U[2, i], U[3, i] = f0 - m * g, f1, f2, f3
        SAT[i] = 1.0
        nsat += 1
    return nsat


@njit(cache=True, inline="always")
def _clip(x: float, lo: float, hi: float) -> float:
    # min(hi, max(lo, x)) as Python picks
    x = x if x > lo else lo
    return x if x < hi else hi


# -- estimator ----------------------------------------------------------------------------------
(X_GO0, X_GO1, X_GO2, X_CS0, X_CS1, X_CS2, X_CN, X_T0, X_SPIKES, X_RESYNCS, X_INNOV, X_USOK,
 X_VAR, X_NREJ, X_REJHEAD, X_X, X_Y, X_PSI) = range(18)
NX = 18
"""Rows of the estimator's per-drone aux array: gyro offset (3), calibration sum (3) and
count, T0 (nan: None), spikes rejected, resyncs, last z innovation, ultrasound verdict,
variant (0 full, 1 takeoff, 2 ground), rejected readings kept and the ring's head, x, y, psi."""
(R_AX, R_AY, R_AZ, R_GP, R_GQ, R_GR, R_TEMP, R_ZUS, R_USV, R_USN, R_VX, R_VY, R_FLV, R_FLN,
 R_BARO) = range(15)
NR = 15
"""Rows of a readings array (:class:`drone_emulator.sensors.Readings` per drone)."""
(E_G, E_SWITCH, E_YAWC, E_SPIKE, E_NRES, E_TOL, E_TS, E_TOV) = range(8)
NE = 8


def affine_csr(M: np.ndarray, extra: np.ndarray | None = None
               ) -> tuple[list[int], list[int], list[float]]:
    """Row pointers, columns and coefficients of ``M @ x (+ extra @ u)`` on ``[x, u]``,
    exact zeros skipped, in the order of :func:`drone_emulator.estimator.compile_affine`."""
    ptr, idx, cf = [0], [], []
    for i in range(M.shape[0]):
        for j in range(M.shape[1]):
            if M[i, j] != 0.0:
                idx.append(j)
                cf.append(float(M[i, j]))
        if extra is not None:
            for j in range(extra.shape[1]):
                if extra[i, j] != 0.0:
                    idx.append(M.shape[1] + j)
                    cf.append(float(extra[i, j]))
        ptr.append(len(idx))
    return ptr, idx, cf


def kalman_tables(designs: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]]
                  ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(PTR (V, 3, 14), IDX, CF) of the predict / output / gain maps of V variants
    ``(A_d, B_d, C_d, K)`` for :func:`estimator_step` (offsets absolute into IDX, CF)."""
    for A, B, C, K in designs:
        if K.shape != (13, 9) or A.shape != (13, 13) or B.shape != (13, 4) or C.shape != (9, 13):
            raise ValueError("Kalman design must have K 13x9, A_d 13x13, B_d 13x4, C_d 9x13")
    PTR = np.zeros((len(designs), 3, 14), dtype=np.int64)
    idx_all: list[int] = []
    cf_all: list[float] = []
    for v, (A, B, C, K) in enumerate(designs):
        for k, (M, X) in enumerate(((A, B), (C, None), (K, None))):
            ptr, idx, cf = affine_csr(M, X)
            off = len(idx_all)
            PTR[v, k, :len(ptr)] = [off + q for q in ptr]
            idx_all += idx
            cf_all += cf
    return PTR, np.array(idx_all, dtype=np.int64), np.array(cf_all, dtype=float)


@njit(cache=True, inline="always")
def _affine_row(PTR: np.ndarray, IDX: np.ndarray, CF: np.ndarray, v: int, k: int, r: int,
                z: np.ndarray) -> float:
    a, b = PTR[v, k, r], PTR[v, k, r + 1]
    if a == b:
        return 0.0
    acc: float = CF[a] * z[IDX[a]]
    for q in range(a + 1, b):
        acc = acc + CF[q] * z[IDX[q]]
    return acc


@njit(cache=True)
def estimator_step(E: np.ndarray, X: np.ndarray, REJ: np.ndarray, RD: np.ndarray,
                   UP: np.ndarray, FL: np.ndarray, PTR: np.ndarray, IDX: np.ndarray,
                   CF: np.ndarray, EP: np.ndarray) -> None:
    """:meth:`drone_emulator.estimator.Estimator.step` for every column.

    E (13, N) filter state, X (NX, N) the rest of the estimator's state, REJ (2 n_resync, N)
    the ring of rejected ultrasound readings, RD (NR, N) readings, UP (4, N) the previous
    command, FL (3, N) on_ground, calibrate, taking_off (0/1); PTR, IDX, CF from
    :func:`kalman_tables` (variant 0 full, 1 take-off); EP the parameters (``E_*``).
    """
    g, sw, yawc, thr = EP[E_G], EP[E_SWITCH], EP[E_YAWC], EP[E_SPIKE]
    nres = int(EP[E_NRES])
    tol, Ts, tov = EP[E_TOL], EP[E_TS], EP[E_TOV] != 0.0
    nring = 2 * nres
    z = np.empty(17)
    sp = np.empty(13)
    yh = np.empty(9)
    inn = np.empty(9)
    for i in range(E.shape[1]):
        on_ground = FL[0, i] != 0.0
        gp, gq, gr, temp = RD[R_GP, i], RD[R_GQ, i], RD[R_GR, i], RD[R_TEMP, i]
        if FL[1, i] != 0.0:
            X[X_CS0, i] += gp
            X[X_CS1, i] += gq
            X[X_CS2, i] += gr
            X[X_CN, i] += 1.0
            cn = X[X_CN, i]
            X[X_GO0, i] = X[X_CS0, i] / cn
            X[X_GO1, i] = X[X_CS1, i] / cn
            X[X_GO2, i] = X[X_CS2, i] / cn
            X[X_T0, i] = temp
        if math.isnan(X[X_T0, i]):
            X[X_T0, i] = temp
        p = gp - X[X_GO0, i]
        q = gq - X[X_GO1, i]
        rr = gr - X[X_GO2, i] - yawc * (temp - X[X_T0, i])
        use_to = tov and FL[2, i] != 0.0 and E[0, i] < sw
        v = 1 if use_to else 0
        X[X_VAR, i] = 2.0 if on_ground else (1.0 if use_to else 0.0)
        for j in range(13):
            z[j] = E[j, i]
        for j in range(4):
            z[13 + j] = UP[j, i]
        for r in range(13):
            sp[r] = _affine_row(PTR, IDX, CF, v, 0, r, z)
        for r in range(9):
            yh[r] = _affine_row(PTR, IDX, CF, v, 1, r, sp)
        e_us = 0.0
        if RD[R_USV, i] != 0.0 and not on_ground and not use_to:
            zus = RD[R_ZUS, i]
            e = zus - yh[0]
            X[X_INNOV, i] = e
            if RD[R_USN, i] != 0.0:
                ok = abs(e) <= thr
                if not ok:
                    nk = int(X[X_NREJ, i])
                    hd = int(X[X_REJHEAD, i])
                    REJ[(hd + nk) % nring, i] = zus
                    if nk < nring:
                        nk += 1
                    else:
                        hd = (hd + 1) % nring
                    X[X_NREJ, i] = nk
                    X[X_REJHEAD, i] = hd
                    cnt = 0
                    for qq in range(nk):
                        if abs(REJ[(hd + qq) % nring, i] - zus) <= tol:
                            cnt += 1
                    if cnt >= nres:
                        ok = True
                        X[X_RESYNCS, i] += 1.0
                    else:
                        X[X_SPIKES, i] += 1.0
                if ok:
                    X[X_NREJ, i] = 0.0
                    X[X_REJHEAD, i] = 0.0
                X[X_USOK, i] = 1.0 if ok else 0.0
            if X[X_USOK, i] != 0.0:
                e_us = e
        if RD[R_FLV, i] != 0.0 and not on_ground:
            e_vx = RD[R_VX, i] - yh[1]
            e_vy = RD[R_VY, i] - yh[2]
        else:
            e_vx = 0.0
            e_vy = 0.0
        inn[0], inn[1], inn[2] = e_us, e_vx, e_vy
        inn[3], inn[4], inn[5] = p - yh[3], q - yh[4], rr - yh[5]
        inn[6] = RD[R_AX, i] - yh[6]
        inn[7] = RD[R_AY, i] - yh[7]
        inn[8] = RD[R_AZ, i] - g - yh[8]
        for r in range(13):
            E[r, i] = sp[r] + _affine_row(PTR, IDX, CF, v, 2, r, inn)
        if on_ground:
            E[0, i] = E[5, i] = E[11, i] = 0.0   # z, zdot, zddot
            E[3, i] = E[4, i] = E[9, i] = E[10, i] = 0.0  # xdot, ydot, xddot, yddot
        psi = X[X_PSI, i] + Ts * E[8, i]
        X[X_PSI, i] = psi
        cps, sps = math.cos(psi), math.sin(psi)
        X[X_X, i] = X[X_X, i] + Ts * (cps * E[3, i] - sps * E[4, i])
        X[X_Y, i] = X[X_Y, i] + Ts * (sps * E[3, i] + cps * E[4, i])


# -- sensors ------------------------------------------------------------------------------------
(S_T, S_ONSET, S_GW0, S_GW1, S_GW2, S_BAW, S_USV, S_USOK, S_FL0, S_FL1, S_FLOK, S_BA) = range(12)
NS = 12
"""Rows of the sensors' per-drone state: temperature, roll-bias onset, gyro walk (3), baro
walk, ultrasound value and validity, flow values (2) and validity, baro value."""
(C_ACCN, C_GYRN, C_ROLL, C_EONSET, C_TC0, C_TC1, C_TC2, C_GWS, C_TAMB, C_TRISE, C_EHEAT,
 C_ECOOL, C_TN, C_USN, C_USDROP, C_USSPIKE, C_USMIN, C_USMAX, C_FLN, C_FLK, C_FLOUT, C_FLMINH,
 C_FLMAXV, C_FLMAXR, C_BAN, C_BAWS) = range(26)
NC = 26
D_ACC, D_GYRO, D_US, D_FL, D_BA = range(5)
"""Delay lines (rows of the counters ``DC``: n, filled, head)."""


@njit(cache=True, inline="always")
def _delay_io(buf: np.ndarray, DC: np.ndarray, d: int, i: int, w: int, x: np.ndarray,
              y: np.ndarray) -> None:
    # drone_emulator.sensors._Delay for column i (the counters advance in _delay_tick)
    n, c, h = DC[d, 0], DC[d, 1], DC[d, 2]
    if n == 0:
        for j in range(w):
            y[j] = x[j]
    elif c < n:
        for j in range(w):
            buf[c, j, i] = x[j]
            y[j] = buf[0, j, i]
    else:
        for j in range(w):
            y[j] = buf[h, j, i]
            buf[h, j, i] = x[j]


@njit(cache=True, inline="always")
def _delay_tick(DC: np.ndarray, d: int) -> None:
    n = DC[d, 0]
    if n > 0:
        if DC[d, 1] < n:
            DC[d, 1] += 1
        else:
            DC[d, 2] = (DC[d, 2] + 1) % n


@njit(cache=True)
def sensors_sample(S: np.ndarray, SF: np.ndarray, MON: np.ndarray, N12: np.ndarray,
                   UU: np.ndarray, FR: np.ndarray, FU: np.ndarray, BN: np.ndarray,
                   us_new: bool, fl_new: bool, ba_new: bool, SS: np.ndarray, SB: np.ndarray,
                   C: np.ndarray, DBA: np.ndarray, DBG: np.ndarray, DBU: np.ndarray,
                   DBF: np.ndarray, DBB: np.ndarray, DC: np.ndarray, RD: np.ndarray) -> None:
    """:meth:`drone_emulator.sensors.Sensors.sample` for every column, with the draws made
    by the caller in the lone sensor's order: N12 (N, 12) normals; at an ultrasound update
    UU (N, 3) uniforms; at a flow update FR (N, 2) normals and FU (N, 3) uniforms; at a baro
    update BN (N) normals. S (12, N) true states, SF (3, N) specific forces, MON (N) motors
    on; SS (NS, N) sensor state; SB (6, N) accelerometer biases and gyro biases at power-on;
    C shared constants (``C_*``); DB* delay buffers (n, width, N) and DC their counters;
    writes the readings RD (NR, N) except the ``*_new`` rows."""
    x = np.empty(5)
    y = np.empty(5)
    for i in range(S.shape[1]):
        s2, s3, s4, s5 = S[2, i], S[3, i], S[4, i], S[5, i]
        if MON[i] != 0.0:
            e = C[C_EHEAT]
            target = C[C_TAMB] + C[C_TRISE]
            ob = 1.0
        else:
            e = C[C_ECOOL]
            target = C[C_TAMB]
            ob = 0.0
        T = target + (SS[S_T, i] - target) * e
        SS[S_T, i] = T
        onset = ob + (SS[S_ONSET, i] - ob) * C[C_EONSET]
        SS[S_ONSET, i] = onset
        ws = C[C_GWS]
        SS[S_GW0, i] += ws * N12[i, 6]
        SS[S_GW1, i] += ws * N12[i, 7]
        SS[S_GW2, i] += ws * N12[i, 8]
        SS[S_BAW, i] += C[C_BAWS] * N12[i, 9]
        # IMU
        x[0], x[1], x[2] = SF[0, i], SF[1, i], SF[2, i]
        _delay_io(DBA, DC, D_ACC, i, 3, x, y)
        an = C[C_ACCN]
        RD[R_AX, i] = y[0] + SB[0, i] + an * N12[i, 0]
        RD[R_AY, i] = y[1] + SB[1, i] + an * N12[i, 1]
        RD[R_AZ, i] = y[2] + SB[2, i] + an * N12[i, 2]
        sf, cf, st, ct = math.sin(s3), math.cos(s3), math.sin(s4), math.cos(s4)
        x[0] = S[9, i] - st * S[11, i]
        x[1] = cf * S[10, i] + sf * ct * S[11, i]
        x[2] = -sf * S[10, i] + cf * ct * S[11, i]
        _delay_io(DBG, DC, D_GYRO, i, 3, x, y)
        dT = T - C[C_TAMB]
        gb0 = SB[3, i] + C[C_ROLL] * onset + C[C_TC0] * dT + SS[S_GW0, i]
        gb1 = SB[4, i] + C[C_TC1] * dT + SS[S_GW1, i]
        gb2 = SB[5, i] + C[C_TC2] * dT + SS[S_GW2, i]
        gn = C[C_GYRN]
        RD[R_GP, i] = y[0] + gb0 + gn * N12[i, 3]
        RD[R_GQ, i] = y[1] + gb1 + gn * N12[i, 4]
        RD[R_GR, i] = y[2] + gb2 + gn * N12[i, 5]
        RD[R_TEMP, i] = T + C[C_TN] * N12[i, 10]
        # slow sensors
        cc = math.cos(s3) * math.cos(s4)
        x[0] = s2 / cc if cc > 0.1 else 1e9
        _delay_io(DBU, DC, D_US, i, 1, x, y)
        slant_d = y[0]
        x[0], x[1], x[2], x[3] = S[6, i], S[7, i], s2, s5
        x[4] = abs(S[9, i]) + abs(S[10, i]) + abs(S[11, i])
        _delay_io(DBF, DC, D_FL, i, 5, x, y)
        vx, vy, zf, psi, rate = y[0], y[1], y[2], y[3], y[4]
        x[0] = s2
        _delay_io(DBB, DC, D_BA, i, 1, x, y)
        z_d = y[0]
        if us_new:
            lo, hi = C[C_USMIN], C[C_USMAX]
            if UU[i, 0] < C[C_USDROP]:
                SS[S_USOK, i] = 0.0
            elif UU[i, 1] < C[C_USSPIKE]:
                SS[S_USOK, i] = 1.0
                SS[S_USV, i] = lo + (hi - lo) * UU[i, 2]
            elif lo <= slant_d <= hi:
                SS[S_USOK, i] = 1.0
                SS[S_USV, i] = slant_d + C[C_USN] * N12[i, 11]
            else:
                SS[S_USOK, i] = 0.0
        if fl_new:
            cp, sp = math.cos(psi), math.sin(psi)
            hx, hy = cp * vx + sp * vy, -sp * vx + cp * vy
            vmax = C[C_FLMAXV]
            if zf < C[C_FLMINH] or math.hypot(hx, hy) > vmax or rate > C[C_FLMAXR]:
                SS[S_FLOK, i] = 0.0
            elif FU[i, 0] < C[C_FLOUT]:
                SS[S_FLOK, i] = 1.0
                SS[S_FL0, i] = (2 * FU[i, 1] - 1) * vmax
                SS[S_FL1, i] = (2 * FU[i, 2] - 1) * vmax
            else:
                SS[S_FLOK, i] = 1.0
                k = C[C_FLK]
                SS[S_FL0, i] = k * hx + C[C_FLN] * FR[i, 0]
                SS[S_FL1, i] = k * hy + C[C_FLN] * FR[i, 1]
        if ba_new:
            SS[S_BA, i] = z_d + SS[S_BAW, i] + C[C_BAN] * BN[i]
        RD[R_ZUS, i] = SS[S_USV, i]
        RD[R_USV, i] = SS[S_USOK, i]
        RD[R_VX, i] = SS[S_FL0, i]
        RD[R_VY, i] = SS[S_FL1, i]
        RD[R_FLV, i] = SS[S_FLOK, i]
        RD[R_BARO, i] = SS[S_BA, i]
    for d in range(5):
        _delay_tick(DC, d)


# -- the members' discrete logic (drone_emulator.fleet) ---------------------------------------
(L_MODE, L_MON, L_FS, L_ZR, L_ZT, L_TTO, L_SETTLE, L_TOUCH, L_WA, L_PHI, L_TH, L_TRP, L_TRT,
 L_HOLDING, L_HX, L_HY, L_LV, L_JT, L_IPHI, L_ITH, L_IZ, L_IZN, L_IST, L_IHOLD, L_RPHI, L_RTH,
 L_RZ, L_RZN, L_RST, L_RHOLD, L_RUSE, L_Q, L_SKIP, L_PY, L_CUSTOM, L_T, L_TICKS, L_DT
 ) = range(38)
NL = 38
"""Rows of the fleet's per-member logic array (one column per member). The member's own
state, read and written by its objects through properties: flight mode (code: 0 idle,
1 landed, 2 crashed, 3 takeoff, 4 flight, 5 landing), motors on, failsafe (0 none, 1 level,
2 land, 3 battery, 4 estop), z_r, z_target, t_takeoff (nan: None), the take-off settle and
touchdown timers, watchdog armed (``drone_emulator.modes.FlightModes``); phi_r, theta_r, the
trim low-pass (2), holding, the velocity hold's integrals X, Y, the last valid command time
(nan: None) (``drone_emulator.drone.Drone``). The jitter buffer: the drone-clock instant
before which its ``current`` only returns the setpoint in force (``JitterBuffer.quiet_until``)
and that setpoint (phi_r, theta_r, z_r, has z_r, status code 0 none 1 fresh 2 recovered
3 held, HOLD flag); this tick's setpoint when it is not that one (held: the same six) and
whether it is; this tick: quiet (the buffer was not asked: its setpoint in force, aged,
applies), skip (handled in Python), Python needed
(an event: written by :func:`member_logic`), custom (a patched method: always Python); the
tick's time, the tick count, the drone-clock instant of the tick."""
(K_TLEVEL, K_TLAND, K_LIMIT, K_CLIMB, K_DESCENT, K_TS, K_TOL, K_ZCAP, K_HOLD, K_TRIMA,
 K_LANDEDZR, K_KP, K_KI, K_TILT, K_TRIMMAX, K_HTS) = range(16)
NK = 16


@njit(cache=True, inline="always")
def _pmin(a: float, b: float) -> float:
    # Python's min(a, b): b only if b < a
    return b if b < a else a


@njit(cache=True, inline="always")
def _pmax(a: float, b: float) -> float:
    # Python's max(a, b): b only if b > a
    return b if b > a else a


@njit(cache=True)
def member_logic(now: float, L: np.ndarray, E: np.ndarray, REF: np.ndarray, STEP: np.ndarray,
                 KP: np.ndarray) -> int:
    """The discrete part of :meth:`drone_emulator.drone.Drone.tick` after the jitter buffer,
    for every column without ``L_SKIP``: the watchdog's command age, ``FlightModes.update``,
    the velocity hold and the attitude references (the same statements, Python's min/max
    picks), writing the members' state rows and the inner loop's references REF (4, N) and
    STEP (N). A column where ``update`` would fire an event (a mode change, a watchdog tier
    entered or left, the battery limit) is left untouched with ``L_PY`` set: the caller runs
    the Python statements for it. E (13, N): the estimates (z row 0, the heading-frame
    velocities rows 3, 4, zdot row 5). Returns the number of such columns."""
    t_level, t_land, limit = KP[K_TLEVEL], KP[K_TLAND], KP[K_LIMIT]
    climb, descent, Ts, tol, zcap = KP[K_CLIMB], KP[K_DESCENT], KP[K_TS], KP[K_TOL], KP[K_ZCAP]
    has_hold = KP[K_HOLD] != 0.0
    ta, landed_zr = KP[K_TRIMA], KP[K_LANDEDZR]
    kp, ki, tm, tmax, hts = KP[K_KP], KP[K_KI], KP[K_TILT], KP[K_TRIMMAX], KP[K_HTS]
    npy = 0
    for i in range(L.shape[1]):
        L[L_PY, i] = 0.0
        if L[L_SKIP, i] != 0.0:
            continue
        if L[L_RUSE, i] == 0.0:
            sphi, sth, sz, szn, sst, shold = (L[L_IPHI, i], L[L_ITH, i], L[L_IZ, i], L[L_IZN, i],
                                              L[L_IST, i], L[L_IHOLD, i])
        else:
            sphi, sth, sz, szn, sst, shold = (L[L_RPHI, i], L[L_RTH, i], L[L_RZ, i], L[L_RZN, i],
                                              L[L_RST, i], L[L_RHOLD, i])
        mode = L[L_MODE, i]
        fs = L[L_FS, i]
        lv = L[L_LV, i]
        tto = L[L_TTO, i]
        has_tto = not math.isnan(tto)
        has_age = not (math.isnan(lv) or (has_tto and lv < tto - t_level))
        cmd_age = now - lv if has_age else 0.0
        zr, zt = L[L_ZR, i], L[L_ZT, i]
        settle, touch = L[L_SETTLE, i], L[L_TOUCH, i]
        wa = L[L_WA, i] != 0.0
        # FlightModes.update
        ev = False
        if mode <= 2.0:
            use = False
        else:
            use = True
            if has_age:
                wa = True
            flying = mode == 3.0 or mode == 4.0
            if wa and flying:
                age = cmd_age if has_age else math.inf
                if age > t_level + t_land:
                    ev = True
                elif age > t_level:
                    if fs != 1.0:
                        ev = True
                    use = False
                elif fs == 1.0:
                    ev = True
            if not ev and flying and has_tto and now - tto > limit:
                ev = True
            if not ev:
                if mode == 3.0:
                    zr = _pmin(zt, zr + climb * Ts)
                    zh, zd = E[0, i], E[5, i]
                    if zr >= zt and (abs(zh - zt) < tol or abs(zd) < 0.05):
                        settle = settle + Ts
                        if settle >= 0.5:
                            ev = True
                    else:
                        settle = 0.0
                elif mode == 4.0:
                    if fs != 1.0:
                        d = zt - zr
                        step = climb * Ts
                        zr += _pmax(-step, _pmin(step, d))
                else:
                    if fs == 2.0 or fs == 3.0:
                        use = False
                    zr -= descent * Ts
                    if zr < landed_zr:
                        ev = True
                    elif zr < E[0, i] - 0.1 and abs(E[5, i]) < 0.1:
                        touch = touch + Ts
                        if touch >= 0.2:
                            ev = True
                    else:
                        touch = 0.0
            use = use and not (fs == 1.0 or fs == 2.0 or fs == 3.0)
        if ev:
            L[L_PY, i] = 1.0
            npy += 1
            continue
        # the references (Drone.tick after modes.update)
        mon = L[L_MON, i] != 0.0
        holding = L[L_HOLDING, i] != 0.0
        trp, trt = L[L_TRP, i], L[L_TRT, i]
        if use and sst != 0.0 and shold == 0.0:
            phi, th = sphi, sth
            if szn != 0.0 and mode == 4.0:
                zt = _pmin(zcap, _pmax(0.2, sz))
            if has_hold:
                trp, trt = trp + ta * (sphi - trp), trt + ta * (sth - trt)
            holding = False
        elif has_hold and mon and (fs == 1.0 or fs == 2.0 or (use and sst != 0.0)):
            hx, hy = L[L_HX, i], L[L_HY, i]
            if not holding:
                p0 = _pmin(tmax, _pmax(-tmax, trp))
                t0 = _pmin(tmax, _pmax(-tmax, trt))
                hx = -t0 / ki if ki > 0.0 else 0.0
                hy = p0 / ki if ki > 0.0 else 0.0
                holding = True
            vx, vy = E[3, i], E[4, i]
            thu = -(kp * vx + ki * hx)
            phu = kp * vy + ki * hy
            th = _pmin(tm, _pmax(-tm, thu))
            phi = _pmin(tm, _pmax(-tm, phu))
            if th == thu or (thu > tm) == (vx > 0.0):
                hx += hts * vx
            if phi == phu or (phu > tm) == (vy < 0.0):
                hy += hts * vy
            L[L_HX, i], L[L_HY, i] = hx, hy
        else:
            phi = th = 0.0
            holding = False
        L[L_ZR, i], L[L_ZT, i], L[L_SETTLE, i], L[L_TOUCH, i] = zr, zt, settle, touch
        L[L_WA, i] = 1.0 if wa else 0.0
        L[L_PHI, i], L[L_TH, i], L[L_TRP, i], L[L_TRT, i] = phi, th, trp, trt
        L[L_HOLDING, i] = 1.0 if holding else 0.0
        if mon:
            REF[0, i], REF[1, i], REF[2, i] = zr, phi, th
            STEP[i] = 1.0
    return npy


# -- the members' generators, drawn from compiled code ------------------------------------------
def _bitgen_typer(ret: Any, name: str) -> Any:
    """The typer of an intrinsic ``fn(state) -> ret`` for one of a bit generator's function
    pointers (``next_uint64``: ``types.uint64``, ``next_double``: ``types.double``)."""

    def typer(typingctx: Any, fn: Any, state: Any) -> Any:
        sig = ret(types.uintp, types.uintp)

        def codegen(context: Any, builder: Any, signature: Any, args: Any) -> Any:
            ll_uintp = context.get_value_type(types.uintp)
            fnty = ir.FunctionType(context.get_value_type(ret), (ll_uintp,))
            return builder.call(builder.inttoptr(args[0], fnty.as_pointer()), (args[1],))

        return sig, codegen

    typer.__name__ = typer.__qualname__ = name
    return typer


_bitgen_u64: Any = intrinsic(_bitgen_typer(types.uint64, "_bitgen_u64"))
_bitgen_double: Any = intrinsic(_bitgen_typer(types.double, "_bitgen_double"))
_WI, _KI, _FI = _zc.wi_double, _zc.ki_double, _zc.fi_double
_ZR, _ZIR = _zc.ziggurat_nor_r, _zc.ziggurat_nor_inv_r


def bitgen_table(rngs: list[np.random.Generator]) -> np.ndarray:
    """(N, 3) uint64: each generator's ``next_uint64`` and ``next_double`` function pointers
    and its state address (``BitGenerator.ctypes``), for :func:`draw_normals` and
    :func:`draw_uniforms`. The generators must outlive the table (the caller keeps them)."""
    import ctypes

    G = np.zeros((len(rngs), 3), dtype=np.uint64)
    for i, r in enumerate(rngs):
        ct = r.bit_generator.ctypes
        G[i, 0] = ctypes.cast(ct.next_uint64, ctypes.c_void_p).value or 0
        G[i, 1] = ctypes.cast(ct.next_double, ctypes.c_void_p).value or 0
        G[i, 2] = ct.state.value or 0
    return G


@njit(cache=True, inline="always")
def _normal(f64: Any, fd: Any, st: Any) -> Any:
    # numpy's random_standard_normal (distributions.c, the ziggurat), as numba's port of it
    while True:
        r = _bitgen_u64(f64, st)
        idx = r & 0xff
        r >>= 8
        sign = r & 0x1
        rabs = (r >> 1) & 0x000fffffffffffff
        x = rabs * _WI[idx]
        if sign & 0x1:
            x = -x
        if rabs < _KI[idx]:
            return x
        if idx == 0:
            while True:
                xx = -_ZIR * np.log1p(-_bitgen_double(fd, st))
                yy = -np.log1p(-_bitgen_double(fd, st))
                if yy + yy > xx * xx:
                    if (rabs >> 8) & 0x1:
                        return -(_ZR + xx)
                    return _ZR + xx
        elif ((_FI[idx - 1] - _FI[idx]) * _bitgen_double(fd, st) + _FI[idx]
              < np.exp(-0.5 * x * x)):
            return x


@njit(cache=True)
def draw_normals(G: np.ndarray, out: np.ndarray, rows: np.ndarray) -> None:
    """``rngs[i].standard_normal(out=out[i])`` for every i with ``rows[i] != 0`` (the same
    numbers: numpy's ziggurat on the generator's own bit stream). out (N, m) float64."""
    for i in range(out.shape[0]):
        if rows[i] == 0.0:
            continue
        f64, fd, st = G[i, 0], G[i, 1], G[i, 2]
        for j in range(out.shape[1]):
            out[i, j] = _normal(f64, fd, st)


@njit(cache=True)
def draw_uniforms(G: np.ndarray, out: np.ndarray, rows: np.ndarray) -> None:
    """``rngs[i].random(out=out[i])`` for every i with ``rows[i] != 0`` (``next_double``)."""
    for i in range(out.shape[0]):
        if rows[i] == 0.0:
            continue
        fd, st = G[i, 1], G[i, 2]
        for j in range(out.shape[1]):
            out[i, j] = _bitgen_double(fd, st)


@njit(cache=True)
def sensor_draws(G: np.ndarray, N12: np.ndarray, UU: np.ndarray, FR: np.ndarray,
                 FU: np.ndarray, BN: np.ndarray, us_new: bool, fl_new: bool,
                 ba_new: bool) -> None:
    """Every member's sensor draws of one tick in the lone sensor's order (12 normals,
    [3 uniforms], [2 normals, 3 uniforms], [1 normal]) from its own generator (G:
    :func:`bitgen_table`): ``Fleet._sample``'s ``standard_normal(out=...)`` and
    ``random(out=...)`` calls, the same numbers."""
    for i in range(N12.shape[0]):
        f64, fd, st = G[i, 0], G[i, 1], G[i, 2]
        for j in range(12):
            N12[i, j] = _normal(f64, fd, st)
        if us_new:
            for j in range(3):
                UU[i, j] = _bitgen_double(fd, st)
        if fl_new:
            for j in range(2):
                FR[i, j] = _normal(f64, fd, st)
            for j in range(3):
                FU[i, j] = _bitgen_double(fd, st)
        if ba_new:
            BN[i] = _normal(f64, fd, st)


@njit(cache=True)
def mocap_draws(G: np.ndarray, U: np.ndarray, NZ: np.ndarray, DU: np.ndarray, KEEP: np.ndarray,
                tc: float, dp: float, dm: float, lp: float) -> int:
    """One capture instant of ``FleetMocap``: each member's 3 uniforms, its dropout and loss
    decisions (a dropout's end in DU, ``tc - dm log(1 - u1)``), then its 6 normals if its
    frame is kept (KEEP 1; 2: a dropout started), from its own generator in the lone
    emulator's order. Returns the number kept."""
    nk = 0
    for i in range(U.shape[0]):
        fd, st = G[i, 1], G[i, 2]
        for j in range(3):
            U[i, j] = _bitgen_double(fd, st)
        KEEP[i] = 0.0
        if tc < DU[i]:
            continue
        if U[i, 0] < dp:
            DU[i] = tc - dm * math.log(1.0 - U[i, 1])
            KEEP[i] = 2.0
            continue
        if U[i, 2] < lp:
            continue
        KEEP[i] = 1.0
        nk += 1
        f64 = G[i, 0]
        for j in range(6):
            NZ[i, j] = _normal(f64, fd, st)
    return nk
