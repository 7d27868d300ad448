"""Linear models of the Parrot Mambo at hover: paper eqs. (3), (4), (6), (8), (9).

All models are derived here from :class:`mambo.vehicle.params.VehicleParams` (never from
repeated numbers). Conventions: world z up, Z-Y-X Euler angles (see :mod:`mambo.frames`),
so at hover ``xddot = g theta`` and ``yddot = -g phi`` (eq. (3)).

=============  ===================================================================
function       paper
=============  ===================================================================
hover_model    eqs. (3)-(4): 12 states, 4 inputs, deviations from hover x^e, u^e
inner_model    eq. (6): attitude + altitude subsystem of (3)
outer_model    eq. (8): horizontal subsystem of (3), inputs (phi_r, theta_r)
outer_augmented eq. (9): (8) plus the two integral-of-error states
zoh            zero-order-hold discretization (Sec. IV eq. (5), Sec. V-C eq. (11))
=============  ===================================================================
"""

from __future__ import annotations

import numpy as np
import scipy.linalg
from numpy.typing import NDArray

from mambo.design import _validate as v
from mambo.errors import ConfigError
from mambo.vehicle.params import NOMINAL, VehicleParams

HOVER_STATES: tuple[str, ...] = (
    "x", "y", "z", "phi", "theta", "psi",
    "xdot", "ydot", "zdot", "phidot", "thetadot", "psidot",
)
"""State order of eq. (2)/(4)."""
HOVER_INPUTS: tuple[str, ...] = ("U_coll", "U_phi", "U_theta", "U_psi")
"""Input order of eq. (2)/(4) (in (4) U_coll is the deviation Delta U_coll = U_coll - m g)."""
INNER_STATES: tuple[str, ...] = ("z", "phi", "theta", "psi", "zdot", "phidot", "thetadot", "psidot")
"""State order x_i of eq. (6)."""
INNER_INPUTS: tuple[str, ...] = ("dU_coll", "U_phi", "U_theta", "U_psi")
"""Input order u_i of eq. (6)."""
OUTER_STATES: tuple[str, ...] = ("x", "y", "xdot", "ydot")
"""State order x_o of eq. (8)."""
OUTER_INPUTS: tuple[str, ...] = ("phi_r", "theta_r")
"""Input order u_oc of eq. (8)."""
OUTER_AUG_STATES: tuple[str, ...] = ("x", "y", "xdot", "ydot", "e_ix", "e_iy")
"""State order x_eo of eq. (9)."""


def _params(params: object) -> VehicleParams:
    if not isinstance(params, VehicleParams):
        raise ConfigError("params", f"must be a VehicleParams, got {type(params).__name__}")
    return params


def hover_model(params: VehicleParams = NOMINAL) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Linearization (3)-(4) of model (1) at the hover equilibrium.

    Parameters
    ----------
    params
        Vehicle parameters (m, g, I_x, I_y, I_z are used).

    Returns
    -------
    A : ndarray, shape (12, 12)
    B : ndarray, shape (12, 4)
        ``xdot_l = A x_l + B u_l`` (eq. (4)) with ``x_l = x - x^e``, ``u_l = u - u^e``,
        state order :data:`HOVER_STATES`, input order :data:`HOVER_INPUTS`;
        ``xddot = g theta``, ``yddot = -g phi``, ``zddot = dU_coll/m``,
        ``phiddot = U_phi/I_x``, ``thetaddot = U_theta/I_y``, ``psiddot = U_psi/I_z`` (eq. (3)).
    """
    p = _params(params)
    A = np.zeros((12, 12))
    A[0:6, 6:12] = np.eye(6)
    A[6, 4] = p.g  # xddot = g theta
    A[7, 3] = -p.g  # yddot = -g phi
    B = np.zeros((12, 4))
    B[8, 0] = 1.0 / p.m
    B[9, 1] = 1.0 / p.I_x
    B[10, 2] = 1.0 / p.I_y
    B[11, 3] = 1.0 / p.I_z
    return A, B


def inner_model(params: VehicleParams = NOMINAL) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Attitude/altitude subsystem (6) of (3): ``xdot_i = A_i x_i + B_i u_i``.

    Returns
    -------
    A_i : ndarray, shape (8, 8)
    B_i : ndarray, shape (8, 4)
        state order :data:`INNER_STATES`, input order :data:`INNER_INPUTS`.
    """
    A, B = hover_model(params)
    idx = [HOVER_STATES.index(s) for s in INNER_STATES]
    return A[np.ix_(idx, idx)].copy(), B[idx, :].copy()


def outer_model(params: VehicleParams = NOMINAL) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Horizontal subsystem (8): ``xdot_o = A_o x_o + B_o u_oc``, inner loop assumed ideal.

    Returns
    -------
    A_o : ndarray, shape (4, 4)
    B_o : ndarray, shape (4, 2)
        state :data:`OUTER_STATES`, input ``u_oc = [phi_r, theta_r]``; ``xddot = g theta_r``,
        ``yddot = -g phi_r``.
    """
    p = _params(params)
    A = np.zeros((4, 4))
    A[0, 2] = A[1, 3] = 1.0
    B = np.zeros((4, 2))
    B[2, 1] = p.g
    B[3, 0] = -p.g
    return A, B


def outer_augmented(
    params: VehicleParams = NOMINAL
) -> tuple[NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]]:
    """Integral-augmented outer model (9), exactly as printed in the paper.

    ``xdot_eo = A_eo x_eo + B_eo u_oc + B_r r`` with ``x_eo = [x, y, xdot, ydot, e_ix, e_iy]``,
    ``e_ix = int (x_r - x) dt``, ``e_iy = int (y_r - y) dt``, ``r = [x_r, y_r]``.

    Returns
    -------
    A_eo : ndarray, shape (6, 6)
    B_eo : ndarray, shape (6, 2)
    B_r : ndarray, shape (6, 2)
    """
    A_o, B_o = outer_model(params)
    A = np.zeros((6, 6))
    A[:4, :4] = A_o
    A[4, 0] = -1.0
    A[5, 1] = -1.0
    B = np.zeros((6, 2))
    B[:4, :] = B_o
    Br = np.zeros((6, 2))
    Br[4, 0] = 1.0
    Br[5, 1] = 1.0
    return A, B, Br


def zoh(A: object, B: object, Ts: float) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Zero-order-hold discretization ``(A, B) -> (A_d, B_d)`` at sample time ``Ts``.

    The matrix exponential of the augmented matrix ``[[A, B], [0, 0]] Ts``
    (:func:`scipy.linalg.expm`), as for (5) and (11): what :func:`control.c2d` with method
    ``'zoh'`` computes (through :func:`scipy.signal.cont2discrete`), bit for bit
    (``tests/test_linear.py``), without importing python-control and scipy.signal at every
    station and emulator start (1.2-1.6 s of CPU against 0.3 s for scipy.linalg).

    Parameters
    ----------
    A : array_like, shape (n, n)
    B : array_like, shape (n, m)
    Ts : float
        Sample time (s), > 0.
    """
    Ts = v.sample_time(Ts, "Ts")
    try:
        A = np.array(A, dtype=float)
        B = np.array(B, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ConfigError("A/B", "must be numeric matrices") from exc
    if A.ndim != 2 or A.shape[0] != A.shape[1]:
        raise ConfigError("A", f"must be square, got shape {A.shape}")
    if B.ndim != 2 or B.shape[0] != A.shape[0]:
        raise ConfigError("B", f"must have {A.shape[0]} rows, got shape {B.shape}")
    n, m = B.shape
    em = np.block([[A, B], [np.zeros((m, n)), np.zeros((m, m))]]) * Ts
    ms = scipy.linalg.expm(em)
    return np.asarray(ms[:n, :n], dtype=float), np.asarray(ms[:n, n:], dtype=float)
