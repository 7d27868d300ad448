"""Inner-loop (attitude + altitude) LQR, paper eqs. (6)-(7), weights Q_i, R_i of Sec. VI.

Continuous vs discrete (our decision)
-------------------------------------
The implemented gain ``K`` is the **discrete** LQR (as :func:`control.dlqr`) of the ZOH
discretization of (6) at the loop's own sample time T_s^i = 5 ms, with the paper's Q_i, R_i
unchanged. The inner controller runs sampled on the drone, so the discrete design guarantees
stability of the sampled closed loop (eigenvalues of A_d - B_d K inside the unit circle);
with Q, R unchanged the discrete gain tends to the continuous one as Ts -> 0. The continuous
LQR gain (as :func:`control.lqr`) is reported as ``K_continuous`` for comparison. Poles are
reported both as z-plane values and as continuous equivalents ``log(z)/Ts`` (rad/s). The
gains come from :mod:`mambo.design._riccati` (scipy.linalg, bit for bit control's): python-control
is imported only by the analysis functions returning its systems (:func:`attitude_loop`,
:func:`attitude_tf`), not by every process that designs a loop.

Control law (7): ``u_i = -K_i (x_i - [z_r, phi_r, theta_r, psi_r, 0, 0, 0, 0])``.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from mambo import paper
from mambo.design import _riccati
from mambo.design import _validate as v
from mambo.errors import ConfigError, DesignError
from mambo.vehicle.linear import INNER_STATES, hover_model, inner_model, zoh
from mambo.vehicle.params import NOMINAL, VehicleParams

if TYPE_CHECKING:
    import control


@dataclass(frozen=True, eq=False)
class InnerDesign:
    """Result of :func:`design_inner`.

    Attributes
    ----------
    K : ndarray, shape (4, 8)
        Implemented discrete gain of (7), ``u_i[k] = -K e_i[k]``.
    K_continuous : ndarray, shape (4, 8)
        Continuous LQR gain with the same Q, R (comparison only).
    poles_z : ndarray, shape (8,)
        Eigenvalues of ``A_d - B_d K``.
    poles_s : ndarray, shape (8,)
        Continuous equivalents ``log(poles_z)/Ts`` (rad/s).
    poles_continuous : ndarray, shape (8,)
        Eigenvalues of ``A_i - B_i K_continuous`` (rad/s).
    Ts : float
    Q, R : ndarray
    A_d, B_d : ndarray
        ZOH model of (6) at Ts.
    params : VehicleParams
    """

    K: NDArray[np.float64]
    K_continuous: NDArray[np.float64]
    poles_z: v.Eigenvalues
    poles_s: NDArray[np.complex128]
    poles_continuous: v.Eigenvalues
    Ts: float
    Q: NDArray[np.float64]
    R: NDArray[np.float64]
    A_d: NDArray[np.float64]
    B_d: NDArray[np.float64]
    params: VehicleParams

    def __post_init__(self) -> None:
        for f in ("K", "K_continuous", "poles_z", "poles_s", "poles_continuous", "Q", "R", "A_d", "B_d"):
            getattr(self, f).flags.writeable = False

    @property
    def spectral_radius(self) -> float:
        """max |poles_z| (< 1: stable)."""
        return float(np.max(np.abs(self.poles_z)))


def _z_to_s(pz: v.Eigenvalues, Ts: float) -> NDArray[np.complex128]:
    ps: NDArray[np.complex128] = np.log(pz.astype(complex)) / Ts
    return ps


def design_inner(
    Q: object = paper.Q_i,
    R: object = paper.R_i,
    Ts: float = paper.T_s_i,
    params: VehicleParams = NOMINAL,
) -> InnerDesign:
    """Design the inner LQR gain K_i of (7) for model (6).

    Parameters
    ----------
    Q : array_like
        State weight Q_i: diagonal of 8 (Sec. VI) or 8x8 symmetric PSD.
    R : array_like
        Input weight R_i: diagonal of 4 or 4x4 symmetric PD.
    Ts : float
        Inner sample time T_s^i (s).
    params : VehicleParams

    Returns
    -------
    InnerDesign

    Raises
    ------
    ConfigError
        Bad Q, R, Ts or params (message names the argument).
    DesignError
        (A_d, B_d) not stabilizable.
    """
    Qm = v.weight(Q, 8, "Q", definite=False)
    Rm = v.weight(R, 4, "R", definite=True)
    Ts = v.sample_time(Ts, "Ts")
    A, B = inner_model(params)
    Ad, Bd = zoh(A, B, Ts)
    v.stabilizable(Ad, Bd, discrete=True, what="inner loop (6)")
    K = _riccati.dlqr(Ad, Bd, Qm, Rm)
    Kc = _riccati.lqr(A, B, Qm, Rm)
    pz = np.linalg.eigvals(Ad - Bd @ K)
    return InnerDesign(
        K=K,
        K_continuous=np.asarray(Kc, dtype=float),
        poles_z=pz,
        poles_s=_z_to_s(pz, Ts),
        poles_continuous=np.linalg.eigvals(A - B @ np.asarray(Kc)),
        Ts=Ts,
        Q=Qm,
        R=Rm,
        A_d=Ad,
        B_d=Bd,
        params=params,
    )


def _check_design(design: object) -> None:
    if not isinstance(design, InnerDesign):
        raise ConfigError("design", f"must be an InnerDesign, got {type(design).__name__}")


def _ratio(Ts_out: float, Ts_in: float) -> int:
    n = Ts_out / Ts_in
    k = round(n)
    if k < 1 or not math.isclose(n, k, rel_tol=1e-9):
        raise ConfigError("Ts", f"must be an integer multiple of the inner sample time {Ts_in}, got {Ts_out}")
    return int(k)


def _lift(
    Acl: NDArray[np.float64], Bcl: NDArray[np.float64], n: int
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Reference held for n inner ticks: x[k+n] = Acl^n x + sum_j Acl^j Bcl r."""
    An = np.eye(Acl.shape[0])
    Bn = np.zeros_like(Bcl)
    for _ in range(n):
        Bn = Acl @ Bn + Bcl
        An = Acl @ An
    return An, Bn


def attitude_loop(design: InnerDesign, Ts: float | None = None) -> control.StateSpace:
    """Closed inner loop from (phi_r, theta_r) to (phi, theta) as a discrete state space.

    The loop is ``x_i[k+1] = (A_d - B_d K) x_i[k] + B_d K E r[k]`` with ``E`` selecting phi
    and theta in the reference vector of (7) (z_r = psi_r = 0 deviations).

    Parameters
    ----------
    design : InnerDesign
    Ts : float, optional
        Sample time of the returned model: ``None`` = T_s^i; otherwise an integer multiple
        of T_s^i (e.g. T_s^o = 30 ms), the reference being held over the outer period.

    Returns
    -------
    control.StateSpace
        8 states, inputs (phi_r, theta_r), outputs (phi, theta), ``dt`` = the sample time.
        Use :func:`control.ss2tf` on a channel (``sys[i, j]``) for a transfer function.
    """
    import control

    _check_design(design)
    Acl = design.A_d - design.B_d @ design.K
    E = np.zeros((8, 2))
    E[INNER_STATES.index("phi"), 0] = 1.0
    E[INNER_STATES.index("theta"), 1] = 1.0
    Bcl = design.B_d @ design.K @ E
    C = E.T.copy()
    dt = design.Ts
    if Ts is not None:
        Ts = v.sample_time(Ts, "Ts")
        n = _ratio(Ts, design.Ts)
        Acl, Bcl = _lift(Acl, Bcl, n)
        dt = Ts
    return control.ss(Acl, Bcl, C, np.zeros((2, 2)), dt, inputs=["phi_r", "theta_r"], outputs=["phi", "theta"])


def attitude_tf(design: InnerDesign, Ts: float | None = None) -> dict[str, control.TransferFunction]:
    """Minimal SISO transfer functions phi_r -> phi and theta_r -> theta of :func:`attitude_loop`.

    K_i is decoupled (:func:`decoupling_residual` ~ 0), so each channel is the 2-state
    (angle, rate) block of the closed loop; the result is second order (no numerical
    pole-zero cancellation involved).

    Raises
    ------
    DesignError
        If K_i couples the channels (non-diagonal weights): use :func:`attitude_loop`.
    """
    import control

    _check_design(design)
    if decoupling_residual(design.K) > 1e-9:
        raise DesignError("attitude_tf: K_i couples the channels; use attitude_loop()")
    sys = attitude_loop(design, Ts)
    A, B, C = np.asarray(sys.A), np.asarray(sys.B), np.asarray(sys.C)
    out = {}
    for j, name in enumerate(("phi", "theta")):
        idx = list(CHANNELS[name])
        sub = control.ss(A[np.ix_(idx, idx)], B[idx, j : j + 1], C[j : j + 1, idx], 0.0, sys.dt)
        out[name] = control.ss2tf(sub)
    return out


def lifted_channel(
    design: InnerDesign, axis: str, Ts: float
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Reference -> position channel, inner loop closed, lifted to ``Ts``.

    States ``[angle, rate, position, velocity]`` (theta, thetadot, x, xdot for ``axis='x'``;
    phi, phidot, y, ydot for ``'y'``); the continuous model is taken from (3), discretized by
    ZOH at T_s^i, the U row of K restricted to (angle, rate) (K_i is decoupled), and the
    reference held for ``Ts / T_s^i`` inner ticks. Returns ``(A, B, C)`` with C selecting
    the position. The lower-right 2x2 block is exactly the lifted double integrator.
    """
    _check_design(design)
    if axis not in ("x", "y"):
        raise ConfigError("axis", f"must be 'x' or 'y', got {axis!r}")
    n = _ratio(v.sample_time(Ts, "Ts"), design.Ts)
    A12, B12 = hover_model(design.params)
    if axis == "x":
        idx = [4, 10, 0, 6]  # theta, thetadot, x, xdot
        ui, ang, rate = 2, INNER_STATES.index("theta"), INNER_STATES.index("thetadot")
    else:
        idx = [3, 9, 1, 7]  # phi, phidot, y, ydot
        ui, ang, rate = 1, INNER_STATES.index("phi"), INNER_STATES.index("phidot")
    A = A12[np.ix_(idx, idx)]
    B = B12[idx, ui : ui + 1]
    Ad, Bd = zoh(A, B, design.Ts)
    # exact structure of the double-integrator block (ZOH of [[0,1],[0,0]])
    Ad[2:, 2:] = np.array([[1.0, design.Ts], [0.0, 1.0]])
    Ad[:2, 2:] = 0.0
    k = np.zeros((1, 4))
    k[0, 0] = design.K[ui, ang]
    k[0, 1] = design.K[ui, rate]
    Acl = Ad - Bd @ k
    Bcl = Bd * design.K[ui, ang]
    An, Bn = _lift(Acl, Bcl, n)
    An[2:, 2:] = np.array([[1.0, n * design.Ts], [0.0, 1.0]])
    An[:2, 2:] = 0.0
    C = np.array([[0.0, 0.0, 1.0, 0.0]])
    return An, Bn, C


def decoupling_residual(K: NDArray[np.float64]) -> float:
    """Largest |K_i entry| coupling one channel (z, phi, theta, psi) into another, relative to max|K|."""
    K = np.asarray(K, dtype=float)
    if K.shape != (4, 8):
        raise ConfigError("K", f"must be 4x8, got shape {K.shape}")
    mask = np.ones_like(K, dtype=bool)
    for ch in range(4):
        mask[ch, ch] = False
        mask[ch, ch + 4] = False
    return float(np.max(np.abs(K[mask])) / np.max(np.abs(K)))


CHANNELS: dict[str, tuple[int, int]] = {"z": (0, 4), "phi": (1, 5), "theta": (2, 6), "psi": (3, 7)}
"""Inner-loop channels: (position/angle index, rate index) in x_i."""


def channel_poles(design: InnerDesign) -> dict[str, NDArray[np.complex128]]:
    """Closed-loop poles (rad/s, continuous equivalents) per decoupled channel z, phi, theta, psi.

    Computed on the 2x2 diagonal blocks of ``A_d - B_d K`` (valid because K_i is decoupled,
    see :func:`decoupling_residual`).
    """
    _check_design(design)
    Acl = design.A_d - design.B_d @ design.K
    out = {}
    for name, (i, j) in CHANNELS.items():
        blk = Acl[np.ix_([i, j], [i, j])]
        out[name] = np.sort_complex(_z_to_s(np.linalg.eigvals(blk), design.Ts))
    return out
