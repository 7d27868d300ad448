"""Outer-loop (XY position) LQR with integral action and feed-forward, eqs. (8)-(10), Remark 2.

Continuous vs discrete (our decision)
-------------------------------------
The implemented gain ``K`` (2x6) is the **discrete** LQR (as :func:`control.dlqr`; computed by
:mod:`mambo.design._riccati`, scipy.linalg, bit for bit control's) at
T_s^o = 30 ms of the discretized augmented system (9), with Q_eo, R_eo unchanged:

* plant states ``[x, y, xdot, ydot]``: exact ZOH of (8) (phi_r, theta_r held over a period);
* integrator states, **forward Euler**, exactly what the runtime does::

      e_ix[k+1] = e_ix[k] + Ts * (x_r[k] - x[k])
      e_iy[k+1] = e_iy[k] + Ts * (y_r[k] - y[k])

  (the runtime uses the measured, or FSP-predicted, position at tick k and the reference at
  tick k; the command at tick k uses e_i[k], i.e. the integral *before* adding the error of
  tick k).

The outer loop runs on the ground station at 30 ms, where the continuous approximation is
poorest, and the discrete design keeps A_d - B_d K stable by construction. ``K_continuous``
(as :func:`control.lqr` on (9)) is reported for comparison.

Control law (10) = Remark 2::

    u_oc[k] = -K x_eo[k] + delta * N r[k],   N = K[:, 0:2]  (the position columns)

with ``u_oc = [phi_r, theta_r]``. Its per-axis PID-with-feed-forward form (Sec. V-C) is
:class:`AxisPID`.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from mambo import paper
from mambo.design import _riccati
from mambo.design import _validate as v
from mambo.errors import ConfigError
from mambo.vehicle.linear import outer_augmented, outer_model, zoh
from mambo.vehicle.params import NOMINAL, VehicleParams


@dataclass(frozen=True)
class AxisPID:
    """Per-axis PID with feed-forward equivalent to (10) (Sec. V-C), derivative on measurement.

    ``u = sign * (kp * (r - p) + ki * e_i - kd * pdot + kff * r)`` with
    ``e_i[k+1] = e_i[k] + Ts (r[k] - p[k])``; for the x axis ``u = theta_r``, ``p = x``,
    ``sign = +1``; for the y axis ``u = phi_r``, ``p = y``, ``sign = -1`` (yddot = -g phi).
    kp, ki, kd > 0 for a stabilizing design; ``kff = (delta - 1) kp`` (the law (10) feeds
    ``delta`` of the position gain forward; the error form already feeds ``kp r``).
    """

    kp: float
    ki: float
    kd: float
    kff: float
    sign: int
    Ts: float

    def output(self, r: float, p: float, pdot: float, e_i: float) -> float:
        """Evaluate the law at one tick (pure floats)."""
        return self.sign * (self.kp * (r - p) + self.ki * e_i - self.kd * pdot + self.kff * r)


@dataclass(frozen=True, eq=False)
class OuterDesign:
    """Result of :func:`design_outer`.

    Attributes
    ----------
    K : ndarray, shape (2, 6)
        Discrete gain on ``x_eo = [x, y, xdot, ydot, e_ix, e_iy]``, rows (phi_r, theta_r).
    K_continuous : ndarray, shape (2, 6)
    poles_z, poles_s : ndarray, shape (6,)
        Eigenvalues of ``A_d - B_d K`` and their ``log(z)/Ts`` (rad/s).
    poles_continuous : ndarray
        Eigenvalues of ``A_eo - B_eo K_continuous``.
    delta : float
    N : ndarray, shape (2, 2)
        Feed-forward matrix of Remark 2: ``u = -K x_eo + delta N r``.
    pid_x, pid_y : AxisPID
    decoupling_residual : float
        max |cross-axis entry of K| / max |K| (theta_r must depend only on x, xdot, e_ix;
        phi_r only on y, ydot, e_iy).
    A_d, B_d, B_r_d : ndarray
        Discrete augmented model: ``x_eo[k+1] = A_d x_eo + B_d u + B_r_d r``.
    """

    K: NDArray[np.float64]
    K_continuous: NDArray[np.float64]
    poles_z: v.Eigenvalues
    poles_s: NDArray[np.complex128]
    poles_continuous: v.Eigenvalues
    delta: float
    N: NDArray[np.float64]
    pid_x: AxisPID
    pid_y: AxisPID
    decoupling_residual: float
    Ts: float
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    A_d: NDArray[np.float64]
    B_d: NDArray[np.float64]
    B_r_d: NDArray[np.float64]

    def __post_init__(self) -> None:
        for f in ("K", "K_continuous", "poles_z", "poles_s", "poles_continuous", "N", "Q", "R", "A_d", "B_d", "B_r_d"):
            getattr(self, f).flags.writeable = False

    @property
    def spectral_radius(self) -> float:
        """max |poles_z| (< 1: stable)."""
        return float(np.max(np.abs(self.poles_z)))

    @property
    def is_decoupled(self) -> bool:
        """True if the cross-axis entries of K vanish to rounding (< 1e-9 relative)."""
        return self.decoupling_residual < 1e-9

    def control(self, x_eo: object, r: object) -> NDArray[np.float64]:
        """u_oc = -K x_eo + delta N r (Remark 2), as [phi_r, theta_r]."""
        u: NDArray[np.float64] = (
            -self.K @ np.asarray(x_eo, dtype=float) + self.delta * self.N @ np.asarray(r, dtype=float)
        )
        return u


def discrete_augmented(
    Ts: float, params: VehicleParams = NOMINAL
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Discrete (9) at ``Ts``: ZOH of (8) + forward-Euler integrators (module docstring)."""
    Ts = v.sample_time(Ts, "Ts")
    A_o, B_o = outer_model(params)
    Aod, Bod = zoh(A_o, B_o, Ts)
    A = np.eye(6)
    A[:4, :4] = Aod
    A[4, 0] = -Ts
    A[5, 1] = -Ts
    B = np.zeros((6, 2))
    B[:4, :] = Bod
    Br = np.zeros((6, 2))
    Br[4, 0] = Ts
    Br[5, 1] = Ts
    return A, B, Br


def design_outer(
    Q: object = paper.Q_eo,
    R: object = paper.R_eo,
    delta: float = paper.delta,
    Ts: float = paper.T_s_o,
    params: VehicleParams = NOMINAL,
) -> OuterDesign:
    """Design the outer LQR gain K_eo of (10) for the augmented model (9), r = 0.

    Parameters
    ----------
    Q : array_like
        Q_eo, diagonal of 6 or 6x6 symmetric PSD.
    R : array_like
        R_eo, diagonal of 2 or 2x2 symmetric PD.
    delta : float
        Feed-forward weight of (10), > 0 (paper: 0.5).
    Ts : float
        Outer sample time T_s^o (s).
    params : VehicleParams

    Raises
    ------
    ConfigError
        Bad argument (named). DesignError: pair not stabilizable.
    """
    Qm = v.weight(Q, 6, "Q", definite=False)
    Rm = v.weight(R, 2, "R", definite=True)
    delta = v.positive_float(delta, "delta")
    Ts = v.sample_time(Ts, "Ts")
    Ad, Bd, Brd = discrete_augmented(Ts, params)
    v.stabilizable(Ad, Bd, discrete=True, what="outer loop (9)")
    K = _riccati.dlqr(Ad, Bd, Qm, Rm)
    A, B, _ = outer_augmented(params)
    Kc = _riccati.lqr(A, B, Qm, Rm)
    pz = np.linalg.eigvals(Ad - Bd @ K)
    # decoupling: row 0 (phi_r) must not use x-axis states (0, 2, 4); row 1 (theta_r) not y (1, 3, 5)
    cross = np.concatenate([K[0, [0, 2, 4]], K[1, [1, 3, 5]]])
    resid = float(np.max(np.abs(cross)) / np.max(np.abs(K)))
    N = K[:, 0:2].copy()
    kx = (float(K[1, 0]), float(-K[1, 4]), float(K[1, 2]))
    ky = (float(-K[0, 1]), float(K[0, 5]), float(-K[0, 3]))
    pid_x = AxisPID(kp=kx[0], ki=kx[1], kd=kx[2], kff=(delta - 1.0) * kx[0], sign=1, Ts=Ts)
    pid_y = AxisPID(kp=ky[0], ki=ky[1], kd=ky[2], kff=(delta - 1.0) * ky[0], sign=-1, Ts=Ts)
    for name, pid in (("pid_x", pid_x), ("pid_y", pid_y)):
        if min(pid.kp, pid.ki, pid.kd) <= 0:
            raise ConfigError(name, f"unexpected gain signs {pid} (check Q, R)")
    return OuterDesign(
        K=K,
        K_continuous=Kc,
        poles_z=pz,
        poles_s=np.log(pz.astype(complex)) / Ts,
        poles_continuous=np.linalg.eigvals(A - B @ Kc),
        delta=delta,
        N=N,
        pid_x=pid_x,
        pid_y=pid_y,
        decoupling_residual=resid,
        Ts=Ts,
        Q=Qm,
        R=Rm,
        A_d=Ad,
        B_d=Bd,
        B_r_d=Brd,
    )


def check_decoupled(design: OuterDesign, tol: float = 1e-9) -> None:
    """Raise ConfigError('Q'/'R') if K_eo couples the axes beyond ``tol`` (relative)."""
    if design.decoupling_residual > tol:
        raise ConfigError("Q", f"outer gain couples the x and y axes (residual {design.decoupling_residual:.3g}); use diagonal weights")
